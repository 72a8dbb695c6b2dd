//! One mission over a recording, as a robot runs it: each scan is segmented with the model of
//! that moment, filtered, localised, and every n-th one pseudolabelled. What happens to the
//! labels (the outbox, a folder, nothing) and where the model comes from are the caller's, so
//! the node and offline evaluation share one pipeline.
//!
//! A scan's pose comes first. It goes to `hooks.after_scan` (a live robot publishes it) as soon
//! as ICP has it, and the scan's pseudolabels are made on a thread of their own, at a lower
//! priority, while the next scans are localised (`Labeller`).

use crate::floorplan::Floorplan;
use crate::localise::filter::cameras_seeing_points;
use crate::localise::tracking::TrackingState;
use crate::localise::{
    FramePose, LocaliseError, Localiser, Stats, TrackingSummary, TrackingTally, keep_background_by_masks,
    localise_frame,
};
use crate::pseudolabel::{CameraPseudolabel, pseudolabel_frame, resolution::LidarResolution, rgb_images};
use crate::sensors::{BagSensors, CameraCalibration, CameraImage, SensorError, SensorFrame};
use crate::update::Installed;
use nalgebra::Isometry3;
use planloc_config::{EdgeConfig, PseudolabelConfig};
use planloc_model::IouAccumulator;
use planloc_protocol::LocalisationHealth;
use serde::Serialize;
use std::sync::mpsc::{Receiver, SyncSender, channel, sync_channel};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

/// How fast a mission plays its recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// Every scan, each at its recorded time or, when the robot is slower than the recording,
    /// as soon as it can (it falls behind, and the latency shows it).
    Recorded,
    /// At the recorded times, as a robot on the clock gets them: a scan that arrives while the
    /// robot is still busy replaces the one waiting, which is dropped and counted. The robot
    /// never falls behind.
    Realtime,
    /// Every scan, as fast as the robot can process it (offline evaluation).
    Fastest,
}

/// One pseudolabelled camera image of a localised scan.
pub struct LabelledCamera<'a> {
    pub calibration: &'a CameraCalibration,
    pub image: &'a CameraImage,
    pub label: &'a CameraPseudolabel,
    pub map_from_camera: Isometry3<f64>,
    /// The model version the scan was segmented with.
    pub model_version: Option<u64>,
}

/// What the pipeline asks of whoever runs it.
pub trait MissionHooks {
    /// The model to segment the next scan with (`None`: every point goes into ICP).
    fn model(&self) -> Option<Installed>;
    /// A labelled image; true if it was kept (queued), false if dropped.
    fn labelled(&mut self, camera: LabelledCamera<'_>) -> bool;
    /// A pose an operator gave (rviz's `/initialpose`), the LiDAR's in the map, for the scan
    /// stamped `scan_stamp_ns` (a pose stamped later waits for its scan: planloc may be working
    /// off scans that queued during a search): the localiser starts again around it.
    fn operator_pose(&mut self, _scan_stamp_ns: u64) -> Option<Isometry3<f64>> {
        None
    }
    /// After every scan (status, resends, what a live robot publishes): the scan, its pose, the
    /// mission's health so far and each camera's segmentation mask (1 = foreground) if a
    /// model ran.
    fn after_scan(&mut self, _scan: &ScanDone<'_>) {}
}

/// One scan as the pipeline finished it.
pub struct ScanDone<'a> {
    pub frame: &'a SensorFrame,
    /// The points that went into ICP (all of them without a model).
    pub points_kept: &'a [nalgebra::Point3<f64>],
    pub pose: &'a FramePose,
    pub health: &'a LocalisationHealth,
    pub masks: Option<&'a [Option<Vec<u8>>]>,
}

/// A mission logs a line of progress this often, in scans (a minute at 5 Hz is 300).
const PROGRESS_EVERY_SCANS: u64 = 100;

/// What one mission did.
#[derive(Debug, Clone)]
pub struct MissionReport {
    /// Scans localised.
    pub scans: usize,
    /// x-y error of every scan with ground truth, in order, millimetres (for plots).
    pub xy_errors_mm: Vec<f64>,
    pub xy_error_mm: Option<Stats>,
    /// Tails, health, searches and unnoticed losses.
    pub tracking: TrackingSummary,
    pub failures: usize,
    /// Scans that could not be read.
    pub skipped: usize,
    /// Scans that arrived while the robot was still busy with an older one and were replaced
    /// by a newer one before it took them (only in real time).
    pub scans_dropped: u64,
    /// Trusted n-th scans left unlabelled because the labeller was still busy (only in real
    /// time).
    pub scans_not_labelled: u64,
    /// Where each scan's time went.
    pub step: StepTimes,
    /// CPU time over wall time during the mission: 1.5 means one and a half cores busy.
    pub cpu_cores_busy: Option<f64>,
    /// The model versions the scans were segmented with, in order, each once per stretch of
    /// scans (`None`: no model or the initial one).
    pub model_versions: Vec<Option<u64>>,
    /// Network mIoU against the bag's ground truth inside the LiDAR's field of view, on the
    /// pseudolabelled scans (when a model ran and the bag has ground truth).
    pub miou_fov: Option<f64>,
    /// Pseudolabel mIoU against the ground truth over labelled pixels.
    pub pseudolabel_miou: Option<f64>,
    pub frames_queued: u64,
    pub frames_dropped: u64,
    /// Poses an operator gave (`/initialpose`) that the localiser started again from.
    pub operator_poses: usize,
    pub duration_secs: f64,
}

/// A mission with nothing done yet.
impl Default for MissionReport {
    fn default() -> MissionReport {
        MissionReport {
            scans: 0,
            xy_errors_mm: Vec::new(),
            xy_error_mm: None,
            tracking: TrackingSummary::of(&[]),
            failures: 0,
            skipped: 0,
            scans_dropped: 0,
            scans_not_labelled: 0,
            step: StepTimes::default(),
            cpu_cores_busy: None,
            model_versions: Vec::new(),
            miou_fov: None,
            pseudolabel_miou: None,
            frames_queued: 0,
            frames_dropped: 0,
            operator_poses: 0,
            duration_secs: 0.0,
        }
    }
}

/// Runs the pipeline over every scan of a recording, at `pace`.
pub fn run_mission(
    plan: &Floorplan,
    sensors: &BagSensors,
    config: &EdgeConfig,
    pace: Pace,
    hooks: &mut dyn MissionHooks,
) -> Result<MissionReport, LocaliseError> {
    let (cameras, frames) = (sensors.cameras(), sensors.frames());
    match pace {
        Pace::Fastest => run_mission_on(plan, cameras, frames, config, hooks),
        Pace::Recorded => std::thread::scope(|scope| {
            let labeller = Labeller::start(scope, plan, cameras, &config.pseudolabel, true);
            run_scans(plan, cameras, at_recorded_times(frames), config, hooks, labeller, None)
        }),
        Pace::Realtime => run_mission_in_real_time(plan, cameras, frames, config, hooks),
    }
}

/// Each frame when its recorded time comes (its stamp after the first), or at once when that
/// time has passed; a late frame's arrival is its recorded time, so its latency counts the wait.
fn at_recorded_times(frames: impl Iterator<Item = Result<SensorFrame, SensorError>>) -> impl Iterator<Item = Arrival> {
    let mut clock = RecordedClock::start();
    frames.map(move |frame| {
        let due = clock.due(&frame);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        Arrival { frame, at: due }
    })
}

/// When each frame of a recording is due, played from now: its stamp after the first, with
/// gaps bounded by [`MAX_RECORDED_GAP`]. An unreadable frame is due with the one before.
struct RecordedClock {
    due: Instant,
    previous_stamp_ns: Option<u64>,
}

impl RecordedClock {
    fn start() -> RecordedClock {
        RecordedClock { due: Instant::now(), previous_stamp_ns: None }
    }

    fn due(&mut self, frame: &Result<SensorFrame, SensorError>) -> Instant {
        if let Ok(frame) = frame {
            if let Some(previous) = self.previous_stamp_ns {
                self.due += Duration::from_nanos(frame.stamp_ns.saturating_sub(previous)).min(MAX_RECORDED_GAP);
            }
            self.previous_stamp_ns = Some(frame.stamp_ns);
        }
        self.due
    }
}

/// Runs the pipeline over every scan of `frames` as it comes: a recording read flat out, or a
/// live robot's topics (whose transport drops what a slow subscriber cannot take).
pub fn run_mission_on(
    plan: &Floorplan,
    cameras: &[CameraCalibration],
    frames: impl Iterator<Item = Result<SensorFrame, SensorError>>,
    config: &EdgeConfig,
    hooks: &mut dyn MissionHooks,
) -> Result<MissionReport, LocaliseError> {
    std::thread::scope(|scope| {
        // Every trusted n-th scan is labelled, whatever it costs.
        let labeller = Labeller::start(scope, plan, cameras, &config.pseudolabel, true);
        let arrivals = frames.map(|frame| Arrival { frame, at: Instant::now() });
        run_scans(plan, cameras, arrivals, config, hooks, labeller, None)
    })
}

/// Runs the pipeline over a recording played at its recorded times, as a robot's driver hands
/// scans over: into a one-scan slot ([`LatestScan`]), where a scan still waiting when the next
/// one arrives is dropped and counted. The robot always works on the newest scan and never
/// falls behind; a scan's labels are skipped (and counted) if the labeller is still busy.
pub fn run_mission_in_real_time(
    plan: &Floorplan,
    cameras: &[CameraCalibration],
    frames: impl Iterator<Item = Result<SensorFrame, SensorError>> + Send,
    config: &EdgeConfig,
    hooks: &mut dyn MissionHooks,
) -> Result<MissionReport, LocaliseError> {
    let slot = LatestScan::default();
    let slot = &slot;
    std::thread::scope(|scope| {
        let labeller = Labeller::start(scope, plan, cameras, &config.pseudolabel, false);
        scope.spawn(move || slot.play_at_recorded_times(frames));
        let report = run_scans(plan, cameras, std::iter::from_fn(|| slot.take()), config, hooks, labeller, Some(slot));
        // An error ends the mission early: the player stops too.
        slot.close();
        report
    })
}

/// A scan and when it reached the pipeline (for its latency).
struct Arrival {
    frame: Result<SensorFrame, SensorError>,
    at: Instant,
}

fn run_scans(
    plan: &Floorplan,
    cameras: &[CameraCalibration],
    arrivals: impl Iterator<Item = Arrival>,
    config: &EdgeConfig,
    hooks: &mut dyn MissionHooks,
    labeller: Labeller,
    slot: Option<&LatestScan>,
) -> Result<MissionReport, LocaliseError> {
    let started = Instant::now();
    let cpu_started = process_cpu_secs();
    // No ground truth, as on a robot: the first scan is found by searching the plan (or starts
    // from `tracking.initial_pose`).
    let mut localiser = Localiser::new(config.icp.clone(), config.tracking.clone(), None);
    let every = config.pseudolabel.every_nth_frame.max(1);
    let mut tally = TrackingTally::default();
    let mut times = StepTimeLog::default();
    let mut report = MissionReport::default();
    let mut scores = LabelScores { network: IouAccumulator::new(2), labels: IouAccumulator::new(2) };
    let mut resolution: Option<LidarResolution> = None;
    let mut health = LocalisationHealth::default();
    let mut deskewer = crate::localise::deskew::Deskewer::new(config.sensors.lidar.deskew);
    let mut progress_lines = 0;
    for arrival in arrivals {
        let mut frame = match arrival.frame {
            Ok(frame) => frame,
            Err(e) => {
                tracing::warn!("skipping a scan: {e}");
                report.skipped += 1;
                continue;
            }
        };
        deskewer.apply(&mut frame);
        // The model of this moment, for the whole scan: a swap lands between scans.
        let model = hooks.model();
        let segment_started = Instant::now();
        let masks = match &model {
            // A camera that sees none of the scan's points decides nothing.
            Some(installed) => {
                match installed
                    .segmenter
                    .segment_cameras(&frame.images, &cameras_seeing_points(&frame.points_lidar, cameras))
                {
                    Ok(masks) => Some(masks),
                    Err(e) => {
                        tracing::warn!("segmentation failed, using every point: {e}");
                        None
                    }
                }
            }
            None => None,
        };
        if model.is_some() {
            times.segment_ms.push(ms_since(segment_started));
        }
        let kept = masks.as_ref().map(|masks| keep_background_by_masks(&frame, cameras, masks));
        if let Some(pose) = hooks.operator_pose(frame.stamp_ns) {
            let t = pose.translation;
            tracing::info!("an operator's pose ({:.2}, {:.2}, {:.2}): localising around it", t.x, t.y, t.z);
            localiser.start_again_around(pose);
            report.operator_poses += 1;
        }
        let pose = localise_frame(&mut localiser, plan, &frame, kept.as_deref())?;
        times.localise_ms.push(pose.icp_ms as f32);
        times.latency_ms.push(ms_since(arrival.at));
        crate::localise::release_after_search(&pose);
        deskewer.observe(&pose);
        health.frames += 1;
        if let Some(failure) = &pose.failure {
            health.failures += 1;
            health.last_failure = Some(failure.clone());
        }
        health.state = Some(pose.health.state.name().into());
        health.losses += u64::from(pose.health.lost_declared);
        health.relocalisations += u64::from(pose.health.relocalisation.is_some_and(|r| r.found));
        if resolution.is_none() {
            resolution = LidarResolution::estimate(&frame.points_lidar);
        }
        let version = model.as_ref().and_then(|m| m.version);
        if report.model_versions.last() != Some(&version) {
            report.model_versions.push(version);
        }
        // The pose goes out before any labelling.
        hooks.after_scan(&ScanDone {
            frame: &frame,
            points_kept: kept.as_deref().unwrap_or(&frame.points_lidar),
            pose: &pose,
            health: &health,
            masks: masks.as_deref(),
        });
        tally.add(&pose);
        // The mission's scans so far: localised, dropped or unreadable.
        let seen = health.frames + slot.map_or(0, LatestScan::dropped) + report.skipped as u64;
        // Only a pose the tracker trusts labels images: a wrong pose makes wrong labels.
        let trusted = pose.failure.is_none() && pose.health.state == TrackingState::Tracking;
        if let Some(resolution) = resolution.filter(|_| trusted && frame.index % every == 0) {
            let job = LabelJob { frame, pose, masks, version, resolution };
            if !labeller.submit(job) {
                report.scans_not_labelled += 1;
            }
        }
        for done in labeller.finished() {
            deliver_labels(done, cameras, &mut scores, &mut times, &mut report, hooks);
        }
        // Progress in the mission's scans, dropped ones included: a robot that falls behind
        // still says where it is in the recording.
        if seen / PROGRESS_EVERY_SCANS > progress_lines {
            progress_lines = seen / PROGRESS_EVERY_SCANS;
            tracing::info!(
                "{seen} scans: {}, {} localised ({} dropped), {} labelled images queued ({} dropped), model {:?}",
                health.state.as_deref().unwrap_or("-"),
                health.frames,
                slot.map_or(0, LatestScan::dropped),
                report.frames_queued,
                report.frames_dropped,
                version
            );
        }
    }
    for done in labeller.finish() {
        deliver_labels(done, cameras, &mut scores, &mut times, &mut report, hooks);
    }
    report.scans = tally.scans();
    report.tracking = tally.summary();
    report.xy_errors_mm = tally.xy_errors_mm().to_vec();
    report.xy_error_mm = report.tracking.xy_error_mm;
    report.failures = health.failures as usize;
    report.miou_fov = scores.network.miou();
    report.pseudolabel_miou = scores.labels.miou();
    report.scans_dropped = slot.map_or(0, LatestScan::dropped);
    report.step = times.summary();
    report.duration_secs = started.elapsed().as_secs_f64();
    report.cpu_cores_busy = match (cpu_started, process_cpu_secs()) {
        (Some(before), Some(after)) if report.duration_secs > 0.0 => Some((after - before) / report.duration_secs),
        _ => None,
    };
    Ok(report)
}

fn ms_since(instant: Instant) -> f32 {
    (instant.elapsed().as_secs_f64() * 1e3) as f32
}

/// CPU time this process has used (user and system, all threads), seconds.
pub fn process_cpu_secs() -> Option<f64> {
    // SAFETY: getrusage writes into the struct it is given and reads nothing else.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return None;
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Some(secs(usage.ru_utime) + secs(usage.ru_stime))
}

/// How long each part of a scan took, milliseconds.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StepTimes {
    /// From the scan's arrival (read from the bag, or its recorded time) to its pose: what a
    /// robot waits for. At the recorded or real-time pace it includes the time the scan waited
    /// for the robot to finish the ones before.
    pub latency_ms: Option<Stats>,
    /// The network on the scan's images (when a model ran).
    pub segment_ms: Option<Stats>,
    /// ICP, and any search for the robot.
    pub localise_ms: Option<Stats>,
    /// Pseudolabels of one scan, on the labeller's thread (off the path to the pose).
    pub label_ms: Option<Stats>,
}

/// Every scan's stage times, f32 to keep an hour's scans in a few hundred KiB.
#[derive(Default)]
struct StepTimeLog {
    latency_ms: Vec<f32>,
    segment_ms: Vec<f32>,
    localise_ms: Vec<f32>,
    label_ms: Vec<f32>,
}

impl StepTimeLog {
    fn summary(&self) -> StepTimes {
        let stats = |values: &[f32]| Stats::of(&values.iter().map(|&v| f64::from(v)).collect::<Vec<_>>());
        StepTimes {
            latency_ms: stats(&self.latency_ms),
            segment_ms: stats(&self.segment_ms),
            localise_ms: stats(&self.localise_ms),
            label_ms: stats(&self.label_ms),
        }
    }
}

/// The one-scan hand-over between a recording played at its recorded times and the pipeline:
/// what a robot's LiDAR driver with a queue of one does.
#[derive(Default)]
struct LatestScan {
    state: Mutex<LatestState>,
    changed: Condvar,
}

#[derive(Default)]
struct LatestState {
    waiting: Option<Arrival>,
    /// The recording is played to its end.
    finished: bool,
    /// The pipeline has stopped (an error): the player stops too.
    closed: bool,
    /// Scans replaced before the pipeline took them.
    dropped: u64,
}

/// The longest wait between two scans of a recording, seconds: a pause or a bad stamp in a
/// bag does not stall the replay.
const MAX_RECORDED_GAP: Duration = Duration::from_secs(5);

impl LatestScan {
    fn lock(&self) -> std::sync::MutexGuard<'_, LatestState> {
        // The state is a few plain fields, valid whatever a panicking thread left.
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Hands each frame over at its stamp's time after the first (the gaps bounded by
    /// [`MAX_RECORDED_GAP`]), until the recording ends or the pipeline closes the slot.
    fn play_at_recorded_times(&self, frames: impl Iterator<Item = Result<SensorFrame, SensorError>>) {
        let mut clock = RecordedClock::start();
        for frame in frames {
            let due = clock.due(&frame);
            let mut state = self.lock();
            while let Some(wait) = due.checked_duration_since(Instant::now()).filter(|w| !w.is_zero()) {
                if state.closed {
                    return;
                }
                state = self.changed.wait_timeout(state, wait).map(|(s, _)| s).unwrap_or_else(|p| p.into_inner().0);
            }
            if state.closed {
                return;
            }
            if state.waiting.replace(Arrival { frame, at: Instant::now() }).is_some() {
                state.dropped += 1;
            }
            self.changed.notify_all();
        }
        self.lock().finished = true;
        self.changed.notify_all();
    }

    /// The newest scan, waiting for one; `None` once the recording is played out.
    fn take(&self) -> Option<Arrival> {
        let mut state = self.lock();
        loop {
            if let Some(arrival) = state.waiting.take() {
                return Some(arrival);
            }
            if state.finished || state.closed {
                return None;
            }
            state = self.changed.wait(state).unwrap_or_else(|poisoned| poisoned.into_inner());
        }
    }

    fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }

    fn dropped(&self) -> u64 {
        self.lock().dropped
    }
}

/// A localised scan to pseudolabel.
struct LabelJob {
    frame: SensorFrame,
    pose: FramePose,
    masks: Option<Vec<Option<Vec<u8>>>>,
    version: Option<u64>,
    resolution: LidarResolution,
}

/// A pseudolabelled scan, back from the labeller.
struct LabelDone {
    job: LabelJob,
    labelled: Result<Vec<Option<CameraPseudolabel>>, crate::pseudolabel::PseudolabelError>,
    ms: f32,
}

/// Pseudolabels scans on a thread of its own, in order, one at a time with one more queued.
struct Labeller {
    jobs: Option<SyncSender<LabelJob>>,
    done: Receiver<LabelDone>,
    wait_when_busy: bool,
}

impl Labeller {
    fn start<'scope, 'env>(
        scope: &'scope std::thread::Scope<'scope, 'env>,
        plan: &'env Floorplan,
        cameras: &'env [CameraCalibration],
        config: &'env PseudolabelConfig,
        wait_when_busy: bool,
    ) -> Labeller {
        let (jobs, queued) = sync_channel::<LabelJob>(1);
        let (finished, done) = channel();
        scope.spawn(move || {
            // Its own thread at a lower priority, not the shared pool: labels fill the time the
            // next scans leave, and never slow their segmentation and ICP.
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .thread_name(|_| "planloc-labeller".into())
                .start_handler(|_| lower_this_threads_priority())
                .build()
                .inspect_err(|e| tracing::warn!("labelling in the shared thread pool: {e}"))
                .ok();
            for job in queued {
                let started = Instant::now();
                let images = rgb_images(&job.frame.images);
                let label = || {
                    pseudolabel_frame(
                        &plan.index,
                        cameras,
                        &images,
                        &job.frame.points_lidar,
                        &job.pose.map_from_lidar,
                        &job.resolution,
                        config,
                    )
                };
                let labelled = match &pool {
                    Some(pool) => pool.install(label),
                    None => label(),
                };
                drop(images);
                if finished.send(LabelDone { job, labelled, ms: ms_since(started) }).is_err() {
                    return;
                }
            }
        });
        Labeller { jobs: Some(jobs), done, wait_when_busy }
    }

    /// Queues a scan; false if it was not taken (the labeller is busy and the pace cannot wait).
    fn submit(&self, job: LabelJob) -> bool {
        let Some(jobs) = &self.jobs else { return false };
        if self.wait_when_busy { jobs.send(job).is_ok() } else { jobs.try_send(job).is_ok() }
    }

    /// The scans labelled since the last call.
    fn finished(&self) -> impl Iterator<Item = LabelDone> + '_ {
        self.done.try_iter()
    }

    /// Waits for the scans still queued.
    fn finish(mut self) -> impl Iterator<Item = LabelDone> {
        self.jobs = None;
        self.done.into_iter()
    }
}

/// How much lower than the pipeline's the labeller runs: nice 10 weighs a tenth of nice 0 in
/// Linux's scheduler, so the labeller takes the cores only when the scan path leaves them.
const LABELLER_NICE: libc::c_int = 10;

fn lower_this_threads_priority() {
    // On Linux a thread's nice value is its own: PRIO_PROCESS with the thread's id.
    // SAFETY: both calls take plain integers and touch no memory of ours.
    let changed = unsafe {
        let thread = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, thread, LABELLER_NICE)
    };
    if changed != 0 {
        tracing::debug!("the labeller runs at the pipeline's priority: {}", std::io::Error::last_os_error());
    }
}

/// The network's and the pseudolabels' quality where the bag has ground truth (sim data).
struct LabelScores {
    /// The network inside the LiDAR's field of view.
    network: IouAccumulator,
    /// The pseudolabels over the pixels they label.
    labels: IouAccumulator,
}

/// Scores a labelled scan and hands each camera's labels to the hooks.
fn deliver_labels(
    done: LabelDone,
    cameras: &[CameraCalibration],
    scores: &mut LabelScores,
    times: &mut StepTimeLog,
    report: &mut MissionReport,
    hooks: &mut dyn MissionHooks,
) {
    times.label_ms.push(done.ms);
    let LabelJob { frame, pose, masks, version, .. } = &done.job;
    let labelled = match done.labelled {
        Ok(labelled) => labelled,
        Err(e) => {
            tracing::warn!("scan {} not pseudolabelled: {e}", frame.index);
            return;
        }
    };
    for (c, (calibration, label)) in cameras.iter().zip(labelled).enumerate() {
        let (Some(label), Some(image)) = (label, frame.images[c].as_ref()) else { continue };
        if let Some(gt) = image.gt_labels.as_ref().filter(|gt| gt.len() == label.fov_mask.len()) {
            if let Some(mask) = masks.as_ref().and_then(|m| m[c].as_ref()).filter(|m| m.len() == gt.len()) {
                let inside: Vec<bool> = label.fov_mask.iter().map(|&f| f != 0).collect();
                scores.network.update(mask, gt, Some(&inside));
            }
            let labels = label.labels.labels();
            let labelled: Vec<bool> = labels.iter().map(|&l| l != planloc_protocol::LabelMask::IGNORE).collect();
            scores.labels.update(labels, gt, Some(&labelled));
        }
        let camera = LabelledCamera {
            calibration,
            image,
            label: &label,
            map_from_camera: planloc_protocol::compose(&pose.map_from_lidar, &calibration.lidar_from_camera),
            model_version: *version,
        };
        if hooks.labelled(camera) {
            report.frames_queued += 1;
        } else {
            report.frames_dropped += 1;
        }
    }
}

/// Hooks for offline evaluation: one fixed model (or none), labels thrown away.
pub struct FixedModel(pub Option<Installed>);

impl MissionHooks for FixedModel {
    fn model(&self) -> Option<Installed> {
        self.0.clone()
    }
    fn labelled(&mut self, _camera: LabelledCamera<'_>) -> bool {
        true
    }
}
