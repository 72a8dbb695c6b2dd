//! The robot node on the fleet's Zenoh network: runs missions (segment, filter, localise,
//! pseudolabel), keeps pseudolabel frames in the outbox until the cloud acks them, publishes its
//! status and a liveliness token, and swaps in verified model updates.
//!
//! Threads, not async: the pipeline is CPU work, and zenoh's `Wait` API serves plain threads.
//! Subscriber callbacks only hand data over (an ack to the outbox, a manifest to the updater
//! thread), so zenoh's own threads are never blocked by a download or a model load.

use crate::floorplan::Floorplan;
use crate::localise::FramePose;
use crate::mission::{LabelledCamera, MissionHooks, MissionReport, Pace, ScanDone, run_mission, run_mission_on};
use crate::outbox::{Outbox, OutboxError, Pushed};
use crate::pseudolabel::{gray_png, rgb_png};
use crate::ros_out::{OperatorPoses, RosOutputs};
use crate::segmenter::ModelSegmenter;
use crate::sensors::BagSensors;
use crate::sensors::live::LiveSensors;
use crate::update::{
    GateFrame, HighestVersion, Installed, ModelSlot, Refused, check_manifest, choose_manifest, gate, load_bundle,
    read_public_key,
};
use ed25519_dalek::VerifyingKey;
use planloc_config::{EdgeConfig, ModelGateConfig};
use planloc_protocol::{
    Ack, Key, LocalisationHealth, ModelManifest, Pose, PseudolabelFrame, RobotStatus, WIRE_SCHEMA, decode, encode,
};
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

#[derive(Debug, thiserror::Error)]
pub enum EdgeError {
    #[error(transparent)]
    Session(#[from] planloc_config::session::SessionError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Outbox(#[from] OutboxError),
    #[error(transparent)]
    KeyFile(#[from] crate::update::KeyFileError),
    #[error(transparent)]
    VersionFile(#[from] crate::update::VersionFileError),
    #[error("initial model {path}: {source}")]
    InitialModel {
        path: PathBuf,
        #[source]
        source: planloc_model::ModelError,
    },
    #[error(transparent)]
    Floorplan(#[from] crate::floorplan::FloorplanError),
    #[error("robot config has no floorplan (robot.floorplan)")]
    NoFloorplan,
    #[error(transparent)]
    Sensors(#[from] crate::sensors::SensorError),
    #[error(transparent)]
    Localise(#[from] crate::localise::LocaliseError),
    #[error(transparent)]
    Ros2(#[from] planloc_ros2::LinkError),
}

fn zenoh_error(e: impl std::fmt::Display) -> EdgeError {
    EdgeError::Zenoh(e.to_string())
}

/// A model swap the robot made, with when it happened (for roll-out latency).
#[derive(Debug, Clone)]
pub struct ModelEvent {
    pub version: u64,
    /// When the manifest arrived and when the new model ran, since the node started.
    pub announced_secs: f64,
    pub swapped_secs: f64,
    pub outcome: Result<(), String>,
}

struct Shared {
    robot: String,
    fleet: String,
    started: Instant,
    session: zenoh::Session,
    outbox: Mutex<Outbox>,
    models: ModelSlot,
    events: Mutex<Vec<ModelEvent>>,
    gate: ModelGateConfig,
    /// `segmentation.input_height/width`: every model runs at this size where set.
    input_size: Option<(usize, usize)>,
    /// The last `gate.frames` pseudolabelled images, when the gate is on.
    recent: Mutex<VecDeque<GateFrame>>,
    /// When unacked frames go out again.
    resend: Mutex<ResendPacer>,
    /// The highest model version this robot ever verified and ran, kept on disk: an older one
    /// is refused after a restart too (a replayed manifest cannot downgrade the robot).
    highest_version: Mutex<HighestVersion>,
    /// When each unacked frame of this run was queued, and how long acks took.
    ack_times: Mutex<AckTimes>,
    /// What the updater has heard from the cloud, for a robot that waits for it.
    polls: Mutex<PollStatus>,
    stop: AtomicBool,
}

/// Frames whose queue time is kept for [`AckTimes`]; older ones are forgotten (a long outage).
const MAX_TIMED_FRAMES: usize = 100_000;

/// Frame-to-ack latency of this run's frames: queued (on disk) to acked as stored. Bounded:
/// at most [`MAX_TIMED_FRAMES`] queue times and as many latencies, the newest.
#[derive(Debug, Default)]
struct AckTimes {
    queued_at: BTreeMap<u64, Instant>,
    latencies_ms: VecDeque<f64>,
}

impl AckTimes {
    fn queued(&mut self, seq: u64) {
        self.queued_at.insert(seq, Instant::now());
        while self.queued_at.len() > MAX_TIMED_FRAMES {
            self.queued_at.pop_first();
        }
    }

    fn acked(&mut self, stored: &[[u64; 2]]) {
        for &[first, last] in stored {
            let acked: Vec<u64> = self.queued_at.range(first..=last).map(|(seq, _)| *seq).collect();
            for seq in acked {
                if let Some(at) = self.queued_at.remove(&seq) {
                    self.latencies_ms.push_back(at.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        while self.latencies_ms.len() > MAX_TIMED_FRAMES {
            self.latencies_ms.pop_front();
        }
    }
}

/// At most this many unacked frames, oldest first, are sent again at a time.
const RESEND_BATCH: usize = 32;
/// The longest wait between resends, seconds.
const MAX_RESEND_SECS: f64 = 60.0;
/// The wait before the next batch when the last one was acked, seconds.
const NEXT_BATCH_SECS: f64 = 0.2;

/// When to send unacked frames again: a batch every `resend_after_secs`; the next batch soon
/// ([`NEXT_BATCH_SECS`]) when the last one brought acks, so a backlog drains as fast as the
/// cloud answers; twice as long after each resend that brought none (up to
/// [`MAX_RESEND_SECS`]), so a cloud that is away or refuses is not sent the whole backlog again
/// and again.
struct ResendPacer {
    base_secs: f64,
    interval_secs: f64,
    last: Instant,
    acked_since_last: bool,
}

impl ResendPacer {
    fn new(base_secs: f64) -> ResendPacer {
        ResendPacer { base_secs, interval_secs: base_secs, last: Instant::now(), acked_since_last: false }
    }

    /// Whether a resend is due now; if so, the next one is scheduled.
    fn due(&mut self) -> bool {
        self.due_at(Instant::now())
    }

    fn due_at(&mut self, now: Instant) -> bool {
        if now.duration_since(self.last).as_secs_f64() < self.interval_secs {
            return false;
        }
        self.interval_secs = if self.acked_since_last {
            NEXT_BATCH_SECS.min(self.base_secs)
        } else {
            (self.interval_secs * 2.0).max(self.base_secs).min(MAX_RESEND_SECS.max(self.base_secs))
        };
        self.acked_since_last = false;
        self.last = now;
        true
    }
}

/// A running robot node. Dropping it stops its threads and closes its session.
pub struct EdgeNode {
    config: EdgeConfig,
    shared: Arc<Shared>,
    plan: Floorplan,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _alive: zenoh::liveliness::LivelinessToken,
    updater: Option<std::thread::JoinHandle<()>>,
}

impl EdgeNode {
    /// Joins the fleet: opens the session, loads the floorplan and initial model, declares the
    /// liveliness token and subscriptions, and asks for the newest model (a late robot gets it
    /// at start).
    pub fn start(config: EdgeConfig) -> Result<EdgeNode, EdgeError> {
        let plan = Floorplan::load(config.robot.floorplan.as_deref().ok_or(EdgeError::NoFloorplan)?)?;
        let initial = match &config.segmentation.initial_model {
            Some(path) => Some(Installed {
                version: None,
                segmenter: Arc::new(
                    ModelSegmenter::load(path)
                        .map_err(|source| EdgeError::InitialModel { path: path.clone(), source })?
                        .at_input_size(config.segmentation.input_size()),
                ),
            }),
            None => None,
        };
        let cloud_key = config.robot.cloud_public_key.as_deref().map(read_public_key).transpose()?;
        let outbox = Outbox::open(&config.robot.data_dir.join("outbox"), config.outbox.max_bytes)?;
        let session = planloc_config::session::open_session_blocking(&config.fleet)?;
        let shared = Arc::new(Shared {
            robot: config.robot.id.clone(),
            fleet: config.fleet.name.clone(),
            started: Instant::now(),
            session,
            outbox: Mutex::new(outbox),
            models: ModelSlot::new(initial),
            events: Mutex::new(Vec::new()),
            gate: config.model_gate.clone(),
            input_size: config.segmentation.input_size(),
            recent: Mutex::new(VecDeque::new()),
            resend: Mutex::new(ResendPacer::new(config.outbox.resend_after_secs)),
            highest_version: Mutex::new(HighestVersion::open(&config.robot.data_dir.join("highest_model_version"))?),
            ack_times: Mutex::new(AckTimes::default()),
            polls: Mutex::new(PollStatus::default()),
            stop: AtomicBool::new(false),
        });
        let (fleet, robot) = (shared.fleet.clone(), shared.robot.clone());
        let alive = shared
            .session
            .liveliness()
            .declare_token(Key::Alive { fleet: fleet.clone(), robot: robot.clone() }.to_string())
            .wait()
            .map_err(zenoh_error)?;

        let ack_shared = Arc::clone(&shared);
        let ack_key = cloud_key;
        if ack_key.is_none() {
            tracing::warn!(
                "{robot}: no robot.cloud_public_key: acks are taken unsigned and no model update is accepted"
            );
        }
        let acks = shared
            .session
            .declare_subscriber(Key::Ack { fleet: fleet.clone(), robot: robot.clone() }.to_string())
            .callback(move |sample| match decode::<Ack>(&sample.payload().to_bytes()) {
                // An ack deletes frames: only the cloud's counts.
                Ok(ack) if ack_key.is_some_and(|key| !ack_is_signed(&ack, &key)) => {
                    tracing::warn!("ack not signed by the cloud's key ignored")
                }
                Ok(ack) if ack.robot == ack_shared.robot => match lock(&ack_shared.outbox).apply(&ack) {
                    Ok(applied) => {
                        if applied.stored + applied.refused > 0 {
                            lock(&ack_shared.resend).acked_since_last = true;
                        }
                        lock(&ack_shared.ack_times).acked(&ack.stored);
                    }
                    Err(e) => tracing::warn!("outbox: {e}"),
                },
                Ok(ack) => tracing::warn!("ack for robot {} on our key ignored", ack.robot),
                Err(e) => tracing::warn!("undecodable ack ignored: {e}"),
            })
            .wait()
            .map_err(zenoh_error)?;

        let (manifest_tx, manifest_rx) = mpsc::channel::<(ModelManifest, f64)>();
        let tx = manifest_tx.clone();
        let manifest_shared = Arc::clone(&shared);
        let manifests = shared
            .session
            .declare_subscriber(Key::Manifest { fleet: fleet.clone() }.to_string())
            .callback(move |sample| match decode::<ModelManifest>(&sample.payload().to_bytes()) {
                Ok(manifest) => {
                    let _ = tx.send((manifest, manifest_shared.started.elapsed().as_secs_f64()));
                }
                Err(e) => tracing::warn!("undecodable model manifest ignored: {e}"),
            })
            .wait()
            .map_err(zenoh_error)?;

        let updater_shared = Arc::clone(&shared);
        let updater = std::thread::Builder::new()
            .name(format!("{robot}-updater"))
            .spawn(move || run_updater(&updater_shared, cloud_key, manifest_rx))
            .map_err(|e| EdgeError::Zenoh(format!("cannot start the updater thread: {e}")))?;

        Ok(EdgeNode {
            config,
            shared,
            plan,
            _subscribers: vec![acks, manifests],
            _alive: alive,
            updater: Some(updater),
        })
    }

    pub fn robot(&self) -> &str {
        &self.shared.robot
    }

    pub fn floorplan(&self) -> &Floorplan {
        &self.plan
    }

    pub fn floorplan_id(&self) -> &planloc_protocol::FloorplanId {
        &self.plan.id
    }

    /// The cloud version the robot runs (`None`: its initial model or none).
    pub fn model_version(&self) -> Option<u64> {
        self.shared.models.version()
    }

    /// Goes back to the model before the current one.
    pub fn rollback(&self) -> bool {
        self.shared.models.rollback()
    }

    /// Waits until the cloud has told the robot its newest version and the robot runs it. If
    /// `timeout` passes first (no cloud, a slow one, or a version the robot refuses), says what
    /// the robot heard and why it does not run the newest version.
    pub fn wait_for_newest_model(&self, timeout: Duration) -> Result<(), String> {
        let deadline = Instant::now() + timeout;
        while !self.runs_newest_heard() {
            if Instant::now() >= deadline {
                let polls = lock(&self.shared.polls).clone();
                let last_try = lock(&self.shared.events).last().and_then(|e| e.outcome.clone().err());
                return Err(match polls.newest_heard {
                    None => format!("the cloud answered none of {} manifest polls", polls.sent),
                    Some(v) => format!(
                        "the cloud names version {v} ({} of {} polls unanswered); the robot runs {:?}; last try: {}",
                        polls.unanswered,
                        polls.sent,
                        self.model_version(),
                        last_try.as_deref().unwrap_or("none")
                    ),
                });
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }

    /// Whether the cloud has named its newest version and the robot runs it (see [`caught_up`]).
    fn runs_newest_heard(&self) -> bool {
        let newest_heard = lock(&self.shared.polls).newest_heard;
        let highest = lock(&self.shared.highest_version).version();
        newest_heard.is_some_and(|v| caught_up(v, self.shared.models.version(), highest))
    }

    /// Seconds from each announcement to the swap it led to, of the updates the robot ran.
    pub fn announce_to_swap_secs(&self) -> Vec<f64> {
        lock(&self.shared.events)
            .iter()
            .filter(|e| e.outcome.is_ok())
            .map(|e| e.swapped_secs - e.announced_secs)
            .collect()
    }

    /// Every model update the robot saw, in order.
    pub fn model_events(&self) -> Vec<ModelEvent> {
        lock(&self.shared.events).clone()
    }

    pub fn outbox_depth(&self) -> u64 {
        lock(&self.shared.outbox).depth()
    }

    /// The outbox's numbering: this install's incarnation and the next frame's number (every
    /// frame so far is numbered below it).
    pub fn outbox_numbering(&self) -> (u64, u64) {
        let outbox = lock(&self.shared.outbox);
        (outbox.incarnation(), outbox.next_seq())
    }

    /// Milliseconds from queueing to the cloud's ack, of this run's acked frames (the newest
    /// 100,000).
    pub fn ack_latencies_ms(&self) -> Vec<f64> {
        lock(&self.shared.ack_times).latencies_ms.iter().copied().collect()
    }

    /// Frames set aside as undeliverable (see [`crate::outbox`]).
    pub fn dead_letters(&self) -> u64 {
        lock(&self.shared.outbox).dead_letters()
    }

    /// Waits until the outbox is empty (everything answered), resending what is pending as the
    /// pacer allows; false if `timeout` passed first.
    pub fn flush(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.outbox_depth() == 0 {
                return true;
            }
            self.resend_if_due();
            std::thread::sleep(Duration::from_millis(20));
        }
        self.outbox_depth() == 0
    }

    /// Runs one mission over a recording (see [`crate::mission`]): labels go into the outbox and
    /// out to the cloud, the status after every scan, pending frames again every
    /// `resend_after_secs`.
    pub fn run_mission(&self, bag: &Path, pace: Pace) -> Result<MissionReport, EdgeError> {
        self.run_mission_from(bag, pace, self.config.tracking.initial_pose)
    }

    /// A mission that starts from `initial_pose` (`[x_m, y_m, z_m, yaw_deg]`, as an operator
    /// gives it; `None`: found by searching the plan) instead of the config's.
    pub fn run_mission_from(
        &self,
        bag: &Path,
        pace: Pace,
        initial_pose: Option<[f64; 4]>,
    ) -> Result<MissionReport, EdgeError> {
        let sensors = BagSensors::open(bag, &self.config.sensors)?;
        let mut config = self.config.clone();
        config.tracking.initial_pose = initial_pose;
        let mut hooks = NodeHooks { node: self, observer: None };
        Ok(run_mission(&self.plan, &sensors, &config, pace, &mut hooks)?)
    }

    /// A mission over a recording that shows every scan to `observer` as it is done (a viewer's
    /// bag, a display).
    pub fn run_mission_showing(
        &self,
        bag: &Path,
        pace: Pace,
        observer: &mut dyn FnMut(&ScanDone<'_>, &crate::sensors::SensorLayout),
    ) -> Result<MissionReport, EdgeError> {
        let sensors = BagSensors::open(bag, &self.config.sensors)?;
        let mut show = |scan: &ScanDone<'_>| observer(scan, &sensors.layout);
        let mut hooks = NodeHooks { node: self, observer: Some(&mut show) };
        Ok(run_mission(&self.plan, &sensors, &self.config, pace, &mut hooks)?)
    }

    /// Runs one mission on a live robot (`planloc edge --live`): its sensors from its ROS 2
    /// graph over Zenoh (`[ros2]`), results published back to it, until `stop` is set, no scan
    /// has come for `ros2.idle_timeout_s`, or `max_scans` scans are done.
    /// Every scan is shown to `observer` as it is done.
    pub fn run_live(
        &self,
        stop: Arc<AtomicBool>,
        max_scans: Option<usize>,
        observer: &mut dyn FnMut(&ScanDone<'_>, &crate::sensors::SensorLayout),
    ) -> Result<MissionReport, EdgeError> {
        let link = planloc_ros2::RosLink::open(&self.config.ros2, &ros_node_name(&self.shared.robot))?;
        let mut sensors = LiveSensors::connect(&link, &self.config.sensors, &self.config.ros2, stop)?;
        for (camera, reason) in &sensors.layout.missing_cameras {
            tracing::warn!("camera {camera} left out: {reason}");
        }
        tracing::info!(
            "{}: live from {}: LiDAR frame {}, {} camera(s)",
            self.shared.robot,
            sensors.input(),
            sensors.layout.lidar_frame.as_deref().unwrap_or("?"),
            sensors.cameras().len()
        );
        let outputs = RosOutputs::new(&link, &self.config, &sensors.layout)?;
        let operator = OperatorPoses::subscribe(&link, &self.config, &sensors.layout)?;
        let layout = sensors.layout.clone();
        let dropped = Arc::clone(&sensors.dropped);
        let mut show = |scan: &ScanDone<'_>| observer(scan, &layout);
        let mut hooks = LiveHooks { node: NodeHooks { node: self, observer: Some(&mut show) }, outputs, operator };
        let frames = sensors.frames().take(max_scans.unwrap_or(usize::MAX));
        let report = run_mission_on(&self.plan, layout.cameras(), frames, &self.config, &mut hooks)?;
        let dropped = dropped.load(Ordering::Relaxed);
        if dropped > 0 {
            tracing::warn!("{dropped} messages were dropped: the pipeline fell behind the robot's topics");
        }
        Ok(report)
    }

    /// Queues one labelled image in the outbox and sends it; false if it was dropped.
    fn send_labelled(&self, camera: LabelledCamera<'_>) -> bool {
        let (image, label) = (camera.image, camera.label);
        if self.shared.gate.enabled {
            let mut recent = lock(&self.shared.recent);
            recent.push_back(GateFrame { image: image.clone(), labels: label.labels.labels().to_vec() });
            while recent.len() > self.shared.gate.frames {
                recent.pop_front();
            }
        }
        let (Ok(rgb), Ok(labels), Ok(fov)) = (
            rgb_png(&image.rgb, image.width, image.height),
            gray_png(label.labels.labels(), image.width, image.height),
            gray_png(&label.fov_mask, image.width, image.height),
        ) else {
            tracing::warn!("{}: PNG encoding failed for a {} image", self.shared.robot, camera.calibration.name);
            return false;
        };
        let incarnation = lock(&self.shared.outbox).incarnation();
        let message = |seq| PseudolabelFrame {
            schema: WIRE_SCHEMA,
            robot: self.shared.robot.clone(),
            incarnation,
            seq,
            floorplan: self.plan.id.clone(),
            stamp_ns: image.stamp_ns,
            camera: camera.calibration.name.clone(),
            map_from_camera: Pose::from_isometry(&camera.map_from_camera),
            model_version: camera.model_version,
            rgb_png: rgb.clone(),
            label_png: labels.clone(),
            fov_mask_png: fov.clone(),
        };
        let mut bytes = Vec::new();
        let pushed = lock(&self.shared.outbox).push(|seq| {
            bytes = encode(&message(seq)).map_err(|e| e.to_string())?;
            Ok(bytes.clone())
        });
        match pushed {
            Ok(Pushed::Queued { seq }) => {
                lock(&self.shared.ack_times).queued(seq);
                self.send_frame(seq, &bytes);
                true
            }
            Ok(Pushed::Dropped) => false,
            Ok(Pushed::DeadLetter { seq, reason }) => {
                tracing::warn!("{}: frame {seq} cannot be sent and is set aside: {reason}", self.shared.robot);
                false
            }
            Err(e) => {
                tracing::warn!("{}: {e}", self.shared.robot);
                false
            }
        }
    }

    fn frame_key(&self, seq: u64) -> String {
        Key::Pseudolabel {
            fleet: self.shared.fleet.clone(),
            floorplan: self.plan.id.clone(),
            robot: self.shared.robot.clone(),
            seq,
        }
        .to_string()
    }

    fn send_frame(&self, seq: u64, bytes: &[u8]) {
        // Block, not drop, under congestion: frames are big and each one matters.
        let put = self
            .shared
            .session
            .put(self.frame_key(seq), bytes.to_vec())
            .encoding(Encoding::APPLICATION_CBOR)
            .congestion_control(CongestionControl::Block)
            .wait();
        if let Err(e) = put {
            tracing::warn!("{}: sending frame {seq} failed (it stays queued): {e}", self.shared.robot);
        }
    }

    /// Sends the oldest unacked frames again if the pacer says so (at-least-once delivery: the
    /// cloud dedupes).
    fn resend_if_due(&self) {
        if !lock(&self.shared.resend).due() {
            return;
        }
        let outbox = lock(&self.shared.outbox);
        let pending: Vec<(u64, Result<Vec<u8>, OutboxError>)> =
            outbox.pending().take(RESEND_BATCH).map(|seq| (seq, outbox.read(seq))).collect();
        drop(outbox);
        for (seq, bytes) in pending {
            match bytes {
                Ok(bytes) => self.send_frame(seq, &bytes),
                Err(e) => tracing::warn!("{}: {e}", self.shared.robot),
            }
        }
    }

    fn publish_status(&self, pose: Option<&FramePose>, health: &LocalisationHealth) {
        let status = RobotStatus {
            schema: WIRE_SCHEMA,
            robot: self.shared.robot.clone(),
            stamp_ns: now_ns(),
            floorplan: Some(self.plan.id.clone()),
            map_from_lidar: pose.map(|p| Pose::from_isometry(&p.map_from_lidar)),
            health: health.clone(),
            model_version: self.model_version(),
            outbox_depth: self.outbox_depth(),
            dead_letters: self.dead_letters(),
        };
        let key = Key::Status { fleet: self.shared.fleet.clone(), robot: self.shared.robot.clone() }.to_string();
        if let Ok(bytes) = encode(&status)
            && let Err(e) = self.shared.session.put(key, bytes).encoding(Encoding::APPLICATION_CBOR).wait()
        {
            tracing::debug!("status not sent: {e}");
        }
    }
}

struct NodeHooks<'a> {
    node: &'a EdgeNode,
    observer: Option<&'a mut dyn FnMut(&ScanDone<'_>)>,
}

impl MissionHooks for NodeHooks<'_> {
    fn model(&self) -> Option<Installed> {
        self.node.shared.models.current()
    }

    fn labelled(&mut self, camera: LabelledCamera<'_>) -> bool {
        self.node.send_labelled(camera)
    }

    fn after_scan(&mut self, scan: &ScanDone<'_>) {
        self.node.publish_status(Some(scan.pose), scan.health);
        self.node.resend_if_due();
        if let Some(observer) = self.observer.as_mut() {
            observer(scan);
        }
    }
}

/// A live mission's hooks: the node's, plus what goes back to the robot's ROS 2 graph.
struct LiveHooks<'a> {
    node: NodeHooks<'a>,
    outputs: RosOutputs,
    operator: OperatorPoses,
}

impl MissionHooks for LiveHooks<'_> {
    fn model(&self) -> Option<Installed> {
        self.node.model()
    }

    fn labelled(&mut self, camera: LabelledCamera<'_>) -> bool {
        self.node.labelled(camera)
    }

    fn operator_pose(&mut self, scan_stamp_ns: u64) -> Option<nalgebra::Isometry3<f64>> {
        self.operator.for_scan(scan_stamp_ns)
    }

    fn after_scan(&mut self, scan: &ScanDone<'_>) {
        self.outputs.publish(scan);
        self.node.after_scan(scan);
    }
}

/// A ROS node name for a robot id: letters, digits and `_` only.
fn ros_node_name(robot: &str) -> String {
    let name: String = robot.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    format!("planloc_{name}")
}

impl Drop for EdgeNode {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(updater) = self.updater.take() {
            let _ = updater.join();
        }
        let _ = self.shared.session.close().wait();
    }
}

/// Whether the ack carries the cloud's signature.
fn ack_is_signed(ack: &Ack, cloud_key: &ed25519_dalek::VerifyingKey) -> bool {
    ed25519_dalek::Signature::from_slice(&ack.signature)
        .is_ok_and(|signature| cloud_key.verify_strict(&ack.signed_bytes(), &signature).is_ok())
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// How long a manifest poll waits for the cloud's answer (a cloud that trains on a loaded
/// machine can take more than a second).
const MANIFEST_QUERY_TIMEOUT: Duration = Duration::from_secs(5);

/// The cloud's newest manifest, if a cloud answers within [`MANIFEST_QUERY_TIMEOUT`].
fn query_manifest(session: &zenoh::Session, fleet: &str) -> Option<ModelManifest> {
    let replies =
        session.get(Key::Manifest { fleet: fleet.into() }.to_string()).timeout(MANIFEST_QUERY_TIMEOUT).wait().ok()?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            match decode::<ModelManifest>(&sample.payload().to_bytes()) {
                Ok(manifest) => return Some(manifest),
                Err(e) => tracing::warn!("undecodable manifest reply: {e}"),
            }
        }
    }
    None
}

/// A weight bundle is at most this large (Fast-SCNN is about 7 MB).
const MAX_WEIGHTS_BYTES: u64 = 256 << 20;

/// The bundle of `manifest`, refused before it is copied if its size is not the signed one.
fn fetch_weights(session: &zenoh::Session, fleet: &str, manifest: &ModelManifest) -> Result<Vec<u8>, String> {
    let version = manifest.version;
    if manifest.weights_bytes > MAX_WEIGHTS_BYTES {
        return Err(format!(
            "version {version}: {} bytes of weights, over {MAX_WEIGHTS_BYTES}",
            manifest.weights_bytes
        ));
    }
    let key = Key::Weights { fleet: fleet.into(), version }.to_string();
    let replies = session
        .get(&key)
        .congestion_control(CongestionControl::Block)
        .timeout(Duration::from_secs(10))
        .wait()
        .map_err(|e| e.to_string())?;
    match replies.recv() {
        Ok(reply) => match reply.result() {
            Ok(sample) if sample.payload().len() as u64 != manifest.weights_bytes => Err(format!(
                "{key}: {} bytes, the signed manifest says {}",
                sample.payload().len(),
                manifest.weights_bytes
            )),
            Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
            Err(e) => Err(format!("{key}: the cloud answered with an error: {:?}", e.payload().to_bytes())),
        },
        Err(_) => Err(format!("{key}: no answer within 10 s")),
    }
}

/// How often a robot asks the cloud for its newest manifest, besides hearing announcements: a
/// robot that was cut off when a version was announced, or that started before the cloud could
/// answer, still catches up.
const MANIFEST_POLL: Duration = Duration::from_secs(30);
/// Until the cloud first answers, the robot asks this often.
const MANIFEST_POLL_UNANSWERED: Duration = Duration::from_secs(2);

/// The updater's manifest polls so far.
#[derive(Debug, Clone, Default)]
struct PollStatus {
    sent: u64,
    unanswered: u64,
    /// The newest version the cloud named (`None`: it has not answered yet).
    newest_heard: Option<u64>,
}

/// Whether a robot that runs `running` (`None`: its initial model) and once ran `highest` has
/// caught up with the newest version the cloud named: it runs that version or a newer one, or
/// the cloud's is older than one it ran (a cloud restored from an old backup; it refuses that).
fn caught_up(newest_heard: u64, running: Option<u64>, highest: u64) -> bool {
    running.unwrap_or(0) >= newest_heard || newest_heard < highest
}

/// Whether a polled version is worth fetching: newer than the running one and not older than
/// the highest ever run (after a restart the robot runs its initial model, and fetches the
/// version it ran before again).
fn worth_fetching(version: u64, running: Option<u64>, highest: u64) -> bool {
    version > running.unwrap_or(0) && version >= highest
}

/// Takes manifests as they come (announced, or the answer to a poll), newest wins: checks,
/// fetches, loads and swaps in.
fn run_updater(shared: &Shared, cloud_key: Option<VerifyingKey>, manifests: mpsc::Receiver<(ModelManifest, f64)>) {
    let mut next_poll = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        let running = shared.models.version();
        let highest = lock(&shared.highest_version).version();
        let mut burst: Vec<(ModelManifest, f64)> = Vec::new();
        if Instant::now() >= next_poll {
            let polled = query_manifest(&shared.session, &shared.fleet);
            let newest_heard = {
                let mut polls = lock(&shared.polls);
                polls.sent += 1;
                match &polled {
                    Some(m) => polls.newest_heard = Some(m.version),
                    None => polls.unanswered += 1,
                }
                polls.newest_heard
            };
            next_poll = Instant::now() + if newest_heard.is_some() { MANIFEST_POLL } else { MANIFEST_POLL_UNANSWERED };
            // The version it runs comes back on every poll: not news.
            let news = polled.filter(|m| worth_fetching(m.version, running, highest));
            burst.extend(news.map(|m| (m, shared.started.elapsed().as_secs_f64())));
        }
        if burst.is_empty() {
            match manifests.recv_timeout(Duration::from_millis(100)) {
                Ok(announced) => burst.push(announced),
                Err(_) => continue,
            }
        }
        burst.extend(std::iter::from_fn(|| manifests.try_recv().ok()));
        let choice = choose_manifest(burst, cloud_key.as_ref(), &shared.fleet, running, highest, &shared.robot);
        for (version, announced_secs, why) in choice.refused {
            tracing::warn!("{}: model version {version} refused: {why}", shared.robot);
            let swapped_secs = shared.started.elapsed().as_secs_f64();
            lock(&shared.events).push(ModelEvent { version, announced_secs, swapped_secs, outcome: Err(why) });
        }
        let Some(chosen) = choice.chosen else { continue };
        let (manifest, announced_secs) = chosen;
        let mut fetch_failed = false;
        let outcome = (|| -> Result<(), String> {
            let key = cloud_key.as_ref().ok_or("no cloud public key configured (robot.cloud_public_key)")?;
            check_manifest(&manifest, key, &shared.fleet).map_err(|e| e.to_string())?;
            let weights =
                fetch_weights(&shared.session, &shared.fleet, &manifest).inspect_err(|_| fetch_failed = true)?;
            // Sized before the gate, which scores the model as it will run.
            let segmenter =
                load_bundle(&manifest, &weights).map_err(|e: Refused| e.to_string())?.at_input_size(shared.input_size);
            if shared.gate.enabled {
                let recent: Vec<GateFrame> = lock(&shared.recent).iter().cloned().collect();
                let current = shared.models.current();
                let scores = gate(
                    manifest.version,
                    &segmenter,
                    current.as_ref().map(|m| m.segmenter.as_ref()),
                    &recent,
                    shared.gate.max_miou_drop,
                )
                .map_err(|e| e.to_string())?;
                if let Some((new, current)) = scores {
                    tracing::info!(
                        "{}: model gate: version {} scores mIoU {new:.3} on {} recent pseudolabels, the running \
                         model {current:.3}",
                        shared.robot,
                        manifest.version,
                        recent.len()
                    );
                }
            }
            lock(&shared.highest_version).raise(manifest.version).map_err(|e| e.to_string())?;
            shared.models.install(Installed { version: Some(manifest.version), segmenter: Arc::new(segmenter) });
            Ok(())
        })();
        if fetch_failed {
            // Most likely the network or a busy cloud: ask again soon, not in MANIFEST_POLL.
            next_poll = Instant::now() + MANIFEST_POLL_UNANSWERED;
        }
        match &outcome {
            Ok(()) => tracing::info!("{}: running model version {}", shared.robot, manifest.version),
            Err(e) => tracing::warn!(
                "{}: model version {} refused, keeping the current one: {e}",
                shared.robot,
                manifest.version
            ),
        }
        lock(&shared.events).push(ModelEvent {
            version: manifest.version,
            announced_secs,
            swapped_secs: shared.started.elapsed().as_secs_f64(),
            outcome,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restarted_robot_fetches_the_version_it_ran_before_and_waits_for_nothing_older() {
        // Restarted after running version 3: it runs its initial model and fetches 3 again.
        assert!(worth_fetching(3, None, 3));
        assert!(!caught_up(3, None, 3));
        assert!(caught_up(3, Some(3), 3));
        // Never an older one (a replay), and a cloud behind the robot is not waited for.
        assert!(!worth_fetching(2, None, 3));
        assert!(caught_up(2, None, 3));
        // Running version 3: 3 is not news, 4 is.
        assert!(!worth_fetching(3, Some(3), 3));
        assert!(worth_fetching(4, Some(3), 3));
        assert!(!caught_up(4, Some(3), 3));
    }

    #[test]
    fn resends_back_off_while_nothing_is_acked_and_speed_up_when_acks_come() {
        let mut pacer = ResendPacer::new(5.0);
        let start = pacer.last;
        let at = |secs: f64| start + Duration::from_secs_f64(secs);
        assert!(!pacer.due_at(at(4.9)));
        assert!(pacer.due_at(at(5.0)));
        // No ack: 10 s, then 20 s, ... up to 60 s.
        assert!(!pacer.due_at(at(14.9)));
        assert!(pacer.due_at(at(15.0)));
        assert!(!pacer.due_at(at(34.9)));
        assert!(pacer.due_at(at(35.0)));
        for _ in 0..5 {
            let last = pacer.last;
            pacer.due_at(last + Duration::from_secs(1000));
        }
        assert_eq!(pacer.interval_secs, MAX_RESEND_SECS);
        // Acks came back: the next batch goes soon.
        pacer.acked_since_last = true;
        let last = pacer.last;
        assert!(pacer.due_at(last + Duration::from_secs(60)));
        assert_eq!(pacer.interval_secs, NEXT_BATCH_SECS);
    }
}
