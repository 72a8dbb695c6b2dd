//! The cloud node on the fleet's Zenoh network: ingests pseudolabel frames (decode, check the
//! sender, dedupe, store durably, then ack), trains in rounds per floorplan with the configured
//! strategy (or online, a step per arriving frame: [`crate::online`]), registers and signs each
//! version, announces it, and serves manifests and weights.
//!
//! Threads, not async, as on the robot: subscriber callbacks hand frames to the ingest thread;
//! training runs on its own thread so ingest and serving never wait for it.

use crate::curriculum::Curriculum;
use crate::memory::is_holdout;
use crate::online::OnlineLearner;
use crate::registry::{CloudKey, Lineage, Registry, RegistryError};
use crate::replay::memory_for_strategy;
use crate::samples::{TaskSamples, frame_to_sample};
use crate::stage::{StageData, StageError, adaptation_config, evaluate_tasks, run_stage};
use crate::store::{Appended, DatasetStore, FrameKey, StoreError};
use planloc_config::{CloudConfig, TrainingDevice};
use planloc_model::{FastScnn, Module, Sample, evaluate};
use planloc_protocol::{Ack, FloorplanId, Key, Message, ModelManifest, PseudolabelFrame, decode, encode, keys};
use std::collections::{BTreeMap, VecDeque};
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::Encoding;

#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    #[error(transparent)]
    Session(#[from] planloc_config::session::SessionError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Registry(#[from] RegistryError),
    #[error(transparent)]
    Key(#[from] crate::registry::KeyError),
    #[error(transparent)]
    Stage(#[from] StageError),
    #[error("model: {0}")]
    Model(#[from] planloc_model::ModelError),
    #[error("no model to start from: give cloud.initial_model or a pretrained model")]
    NoInitialModel,
    #[error("stopped before the round finished; it runs again at the next start")]
    Stopped,
}

/// The device `training.device` names: the CPU, or the GPU where this build has the `wgpu`
/// feature and the machine an adapter (an error that says which is missing, else).
pub fn training_device(kind: TrainingDevice) -> Result<planloc_model::Device, planloc_model::ModelError> {
    match kind {
        TrainingDevice::Cpu => Ok(planloc_model::cpu_device()),
        TrainingDevice::Wgpu => planloc_model::wgpu_device(),
    }
}

fn zenoh_error(e: impl std::fmt::Display) -> CloudError {
    CloudError::Zenoh(e.to_string())
}

/// Counters the node keeps (for status lines and tests).
#[derive(Debug, Default)]
pub struct IngestCounters {
    pub stored: AtomicU64,
    pub duplicates: AtomicU64,
    pub refused: AtomicU64,
    /// Stored frames the online learner was too far behind to take.
    pub online_skipped: AtomicU64,
    /// Online steps taken.
    pub online_steps: AtomicU64,
}

struct Shared {
    fleet: String,
    config: CloudConfig,
    session: zenoh::Session,
    store: Mutex<DatasetStore>,
    registry: Mutex<Registry>,
    /// The task order: floorplans in the order their first frame arrived.
    curriculum: Mutex<Curriculum>,
    /// Frames stored per floorplan since its last round.
    new_frames: Mutex<BTreeMap<FloorplanId, usize>>,
    /// The pretraining set, replayed like a past task.
    source: Vec<Sample>,
    /// The model rounds start from when the registry is empty.
    initial: Mutex<Option<FastScnn>>,
    /// Where rounds train (`training.device`).
    device: planloc_model::Device,
    counters: IngestCounters,
    /// Signs acks (the registry's key).
    ack_signer: CloudKey,
    stop: AtomicBool,
    training: Mutex<()>,
}

/// A running cloud node. Dropping it stops its threads and closes its session.
pub struct CloudNode {
    shared: Arc<Shared>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    _manifest_queryable: zenoh::query::Queryable<()>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

/// What one training round made.
#[derive(Debug, Clone)]
pub struct Round {
    pub manifest: ModelManifest,
    pub trained_on: FloorplanId,
    pub frames: usize,
    /// The past tasks replayed (memory buffers, source set included) and how many of their
    /// frames the round trained on, over all epochs.
    pub memory_tasks: Vec<String>,
    pub replayed_frames: usize,
    pub epochs: usize,
    pub duration_secs: f64,
}

impl CloudNode {
    /// Opens the store and registry, joins the fleet and starts ingest, serving and (when
    /// `automatic_rounds`) the round timer, or the online learner with `online.enabled`.
    /// `source` is the pretraining set replayed as a past task; `initial` the model the first
    /// round starts from (else `cloud.initial_model`).
    pub fn start(
        config: CloudConfig,
        source: Vec<Sample>,
        initial: Option<FastScnn>,
        automatic_rounds: bool,
    ) -> Result<CloudNode, CloudError> {
        let store = DatasetStore::open_for(&config)?;
        let registry_dir = config.cloud.data_dir.join("registry");
        let key = CloudKey::for_registry(&config.cloud.signing_key, &registry_dir, false)?;
        let ack_signer = key.clone();
        let registry = Registry::open(registry_dir, key, &config.fleet.name)?;
        let device = training_device(config.training.device)?;
        tracing::info!("rounds train on the {}", config.training.device.name());
        let initial = match (initial, &config.cloud.initial_model) {
            (Some(model), _) => Some(model.to_device(&device)),
            (None, Some(path)) => Some(planloc_model::load(path, &device)?),
            (None, None) => {
                tracing::warn!("no initial model: the first round starts from an untrained network");
                let (h, w) = (config.training.input_height as usize, config.training.input_width as usize);
                Some(planloc_model::FastScnnConfig::new().with_input_height(h).with_input_width(w).init(&device))
            }
        };
        let untrained = untrained_frames(&store, registry.latest());
        if !config.online.enabled {
            for (floorplan, n) in &untrained {
                tracing::info!("{n} stored frames of {} not trained yet: a round is due", floorplan.short());
            }
        }
        let curriculum = Curriculum::from_order(store.floorplans());
        let session = planloc_config::session::open_session_blocking(&config.fleet)?;
        let fleet = config.fleet.name.clone();
        let shared = Arc::new(Shared {
            fleet: fleet.clone(),
            config,
            session,
            store: Mutex::new(store),
            registry: Mutex::new(registry),
            curriculum: Mutex::new(curriculum),
            new_frames: Mutex::new(untrained),
            source,
            initial: Mutex::new(initial),
            device,
            counters: IngestCounters::default(),
            ack_signer,
            stop: AtomicBool::new(false),
            training: Mutex::new(()),
        });

        // Bounded in frames and, before a payload is copied, in its size: a frame over the limit
        // or past a full queue is let go, and its robot sends it again (it has no answer).
        let (frames_tx, frames_rx) = mpsc::sync_channel::<(String, Vec<u8>)>(INGEST_QUEUE_FRAMES);
        let subscriber = shared
            .session
            .declare_subscriber(keys::all_pseudolabels(&fleet))
            .callback(move |sample| {
                let key = sample.key_expr().to_string();
                if sample.payload().len() > PseudolabelFrame::MAX_BYTES {
                    tracing::warn!("frame on {key} refused: {} bytes, over the limit", sample.payload().len());
                    return;
                }
                if frames_tx.try_send((key, sample.payload().to_bytes().into_owned())).is_err() {
                    tracing::debug!("ingest queue full: a frame waits for its resend");
                }
            })
            .wait()
            .map_err(zenoh_error)?;

        let manifest_shared = Arc::clone(&shared);
        let manifest_queryable = shared
            .session
            .declare_queryable(Key::Manifest { fleet: fleet.clone() }.to_string())
            .callback(move |query| {
                let latest = lock(&manifest_shared.registry).latest().cloned();
                if let Some(bytes) = latest.and_then(|m| encode(&m).ok()) {
                    let _ = query.reply(query.key_expr().clone(), bytes).encoding(Encoding::APPLICATION_CBOR).wait();
                }
            })
            .wait()
            .map_err(zenoh_error)?;
        // Weight bundles are megabytes: served from a thread of their own, not from zenoh's.
        let weights_queryable =
            shared.session.declare_queryable(keys::all_weights(&fleet)).wait().map_err(zenoh_error)?;

        let mut threads = Vec::new();
        // Online, the learner hears of every stored frame; a full queue (the learner far behind)
        // leaves a frame to the buffer of the next start, counted.
        let (online_tx, online_rx) = if automatic_rounds && shared.config.online.enabled {
            let (tx, rx) = mpsc::sync_channel::<(FloorplanId, FrameKey)>(ONLINE_QUEUE_FRAMES);
            (Some(tx), Some(rx))
        } else {
            (None, None)
        };
        let ingest_shared = Arc::clone(&shared);
        threads.push(spawn("cloud-ingest", move || run_ingest(&ingest_shared, frames_rx, online_tx)));
        let weights_shared = Arc::clone(&shared);
        threads.push(spawn("cloud-weights", move || serve_weights(&weights_shared, weights_queryable)));
        if let Some(arrived) = online_rx {
            let online_shared = Arc::clone(&shared);
            threads.push(spawn("cloud-online", move || run_online(&online_shared, arrived)));
        } else if automatic_rounds {
            let round_shared = Arc::clone(&shared);
            threads.push(spawn("cloud-rounds", move || run_round_timer(&round_shared)));
        }
        Ok(CloudNode { shared, _subscriber: subscriber, _manifest_queryable: manifest_queryable, threads })
    }

    pub fn counters(&self) -> &IngestCounters {
        &self.shared.counters
    }

    /// Frames stored for each floorplan, in task order.
    pub fn frames_per_task(&self) -> Vec<(FloorplanId, usize)> {
        let store = lock(&self.shared.store);
        let tasks = lock(&self.shared.curriculum).tasks().to_vec();
        tasks.into_iter().map(|f| (f.clone(), store.frames(&f).len())).collect()
    }

    pub fn latest(&self) -> Option<ModelManifest> {
        lock(&self.shared.registry).latest().cloned()
    }

    /// The verified weight bundle of `version`.
    pub fn weights(&self, version: u64) -> Result<Vec<u8>, CloudError> {
        Ok(lock(&self.shared.registry).weights(version)?)
    }

    /// The cloud's public key, 64 hex digits, for the robots' `cloud_public_key`.
    pub fn public_key_hex(&self) -> String {
        hex::encode(lock(&self.shared.registry).verifying_key().to_bytes())
    }

    /// Trains one round on `floorplan` now (the timer does this on its own when enabled).
    pub fn train_round(&self, floorplan: &FloorplanId) -> Result<Round, CloudError> {
        train_round(&self.shared, floorplan)
    }

    /// Sends the newest manifest again (robots that missed the announcement also ask at start).
    pub fn announce(&self) {
        if let Some(manifest) = self.latest() {
            announce(&self.shared, &manifest);
        }
    }
}

impl Drop for CloudNode {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
        let _ = self.shared.session.close().wait();
    }
}

fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> std::thread::JoinHandle<()> {
    std::thread::Builder::new().name(name.into()).spawn(f).expect("invariant: the OS can start a thread")
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Frames received and not yet stored, at most (at 16 MiB a frame at most, 1 GiB).
const INGEST_QUEUE_FRAMES: usize = 64;

/// Stored frames the online learner has not taken yet, at most (keys only).
const ONLINE_QUEUE_FRAMES: usize = 4096;

/// Decodes, checks and stores each frame, then answers the robot: stored (now or before), or
/// refused for good with the reason. A frame that could not be stored for now (the store is
/// full, the disk failed) gets no answer: the robot keeps it and sends it again later.
fn run_ingest(
    shared: &Shared,
    frames: mpsc::Receiver<(String, Vec<u8>)>,
    online: Option<mpsc::SyncSender<(FloorplanId, FrameKey)>>,
) {
    while !shared.stop.load(Ordering::Relaxed) {
        let Ok((key, bytes)) = frames.recv_timeout(Duration::from_millis(100)) else { continue };
        // The key says who sent it (access control guards keys).
        let Ok(Key::Pseudolabel { robot, seq, floorplan, .. }) = Key::parse(&key) else {
            shared.counters.refused.fetch_add(1, Ordering::Relaxed);
            tracing::warn!("frame on {key} refused: not a pseudolabel key");
            continue;
        };
        let refuse = |incarnation: u64, why: String| {
            shared.counters.refused.fetch_add(1, Ordering::Relaxed);
            tracing::warn!("frame on {key} refused: {why}");
            send_ack(shared, &Ack::refused(&robot, incarnation, seq, &why));
        };
        let frame = match decode::<PseudolabelFrame>(&bytes) {
            Ok(frame) => frame,
            Err(e) => {
                refuse(0, e.to_string());
                continue;
            }
        };
        if robot != frame.robot || seq != frame.seq || floorplan != frame.floorplan {
            refuse(frame.incarnation, "the key does not match the frame's robot, seq and floorplan".into());
            continue;
        }
        // A frame that cannot be trained on is refused now, not found out at every round.
        if let Err(e) = crate::samples::decode_frame_images(&frame) {
            refuse(frame.incarnation, e.to_string());
            continue;
        }
        let mut store = lock(&shared.store);
        let appended = store.append(&frame);
        drop(store);
        match appended {
            Ok(Appended::Stored { .. }) => {
                shared.counters.stored.fetch_add(1, Ordering::Relaxed);
                lock(&shared.curriculum).observe(&frame.floorplan);
                *lock(&shared.new_frames).entry(frame.floorplan.clone()).or_default() += 1;
                if let Some(online) = &online
                    && online.try_send((frame.floorplan.clone(), FrameKey::of(&frame))).is_err()
                {
                    shared.counters.online_skipped.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!("online learner behind: frame {key} waits in the store");
                }
            }
            Ok(Appended::Duplicate) => {
                shared.counters.duplicates.fetch_add(1, Ordering::Relaxed);
            }
            Err(e @ (StoreError::Invalid { .. } | StoreError::Conflict { .. })) => {
                refuse(frame.incarnation, e.to_string());
                continue;
            }
            Err(e) => {
                // Not stored for now, so not answered: the robot sends it again.
                shared.counters.refused.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("frame on {key} not stored for now: {e}");
                continue;
            }
        }
        send_ack(shared, &Ack::stored(&frame.robot, frame.incarnation, frame.seq));
    }
}

fn send_ack(shared: &Shared, ack: &Ack) {
    let ack_key = Key::Ack { fleet: shared.fleet.clone(), robot: ack.robot.clone() }.to_string();
    let signed = Ack { signature: shared.ack_signer.sign(&ack.signed_bytes()).to_bytes().to_vec(), ..ack.clone() };
    match encode(&signed) {
        Ok(bytes) => {
            if let Err(e) = shared.session.put(ack_key, bytes).encoding(Encoding::APPLICATION_CBOR).wait() {
                tracing::warn!("ack to {} not sent: {e}", ack.robot);
            }
        }
        Err(e) => tracing::warn!("ack to {} not encodable: {e}", ack.robot),
    }
}

/// Answers `model/weights/<version>` with the verified bundle bytes.
fn serve_weights(
    shared: &Shared,
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
) {
    while !shared.stop.load(Ordering::Relaxed) {
        let query = match queryable.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(query)) => query,
            Ok(None) => continue,
            Err(_) => return,
        };
        let version = match Key::parse(query.key_expr().as_str()) {
            Ok(Key::Weights { version, .. }) => version,
            _ => continue,
        };
        let weights = lock(&shared.registry).weights(version);
        let sent = match weights {
            Ok(bytes) => query.reply(query.key_expr().clone(), bytes).wait(),
            Err(e) => query.reply_err(e.to_string()).wait(),
        };
        if let Err(e) = sent {
            tracing::warn!("weights {version}: reply failed: {e}");
        }
    }
}

/// Starts a round for a floorplan once enough new frames arrived, or after the interval if any did.
fn run_round_timer(shared: &Shared) {
    let rounds = shared.config.rounds.clone();
    let mut last_round = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(200));
        let due: Vec<FloorplanId> = lock(&shared.new_frames)
            .iter()
            .filter(|(_, n)| {
                **n >= rounds.min_new_frames || (**n > 0 && last_round.elapsed().as_secs_f64() >= rounds.interval_secs)
            })
            .map(|(f, _)| f.clone())
            .collect();
        for floorplan in due {
            match train_round(shared, &floorplan) {
                Ok(round) => tracing::info!(
                    "round on {}: version {} from {} frames in {:.0} s",
                    floorplan.short(),
                    round.manifest.version,
                    round.frames,
                    round.duration_secs
                ),
                Err(e) => tracing::warn!("round on {} failed: {e}", floorplan.short()),
            }
            last_round = Instant::now();
        }
    }
}

/// Online learning (`online.enabled`): a step on the frames stored since the last one (at
/// most a batch of them) as they arrive, and a new version whenever the building's hold-out
/// scores `publish_margin` above the last published model on the same hold-out frames. The
/// hold-out frames (by key, as in rounds) are never trained on.
fn run_online(shared: &Shared, arrived: mpsc::Receiver<(FloorplanId, FrameKey)>) {
    let (online, training) = (&shared.config.online, &shared.config.training);
    let (published, latest) = match starting_model(shared) {
        Ok(start) => start,
        Err(e) => {
            tracing::error!("online learning cannot start: {e}");
            return;
        }
    };
    let mut published = published.valid();
    let mut parent = latest.as_ref().map(|m| m.version);
    let mut floorplans: Vec<FloorplanId> = latest.map(|m| m.floorplans).unwrap_or_default();
    let mut learner = OnlineLearner::new(published.clone(), online, &adaptation_config(training), training.seed);
    let mut holdouts = restore_online(shared, &mut learner);
    tracing::info!("learning online from version {parent:?}, {} buffered frames", learner.buffered());
    let mut steps_since_scored = 0;
    while !shared.stop.load(Ordering::Relaxed) {
        let Ok(first) = arrived.recv_timeout(Duration::from_millis(100)) else { continue };
        let mut keys = vec![first];
        while keys.len() < training.batch_size
            && let Ok(next) = arrived.try_recv()
        {
            keys.push(next);
        }
        let mut live = Vec::new();
        let mut building = keys[0].0.clone();
        for (floorplan, key) in keys {
            let Some(sample) = stored_sample(shared, &key) else { continue };
            if is_holdout(&key, training.validation_fraction, training.seed) {
                hold_out(&mut holdouts, floorplan, sample, online.max_holdout_frames);
            } else {
                building = floorplan;
                live.push(sample);
            }
        }
        match learner.step(live, &shared.source) {
            Ok(Some(step)) => {
                shared.counters.online_steps.fetch_add(1, Ordering::Relaxed);
                steps_since_scored += 1;
                tracing::debug!(
                    "online step {}: {} live, {} buffered, {} source frames, loss {:.4}",
                    learner.steps(),
                    step.live_frames,
                    step.buffered_frames,
                    step.source_frames,
                    step.outcome.total()
                );
            }
            Ok(None) => continue,
            Err(e) => {
                tracing::warn!("online step failed: {e}");
                continue;
            }
        }
        if steps_since_scored < online.evaluate_every_steps {
            continue;
        }
        let Some(holdout) = holdouts.get(&building).filter(|h| h.len() >= online.min_holdout_frames) else { continue };
        steps_since_scored = 0;
        let holdout: Vec<&Sample> = holdout.iter().collect();
        let model = learner.model();
        let (now, before) = match (
            evaluate(&model, &holdout, training.batch_size),
            evaluate(&published, &holdout, training.batch_size),
        ) {
            (Ok(now), Ok(before)) => (now, before),
            (Err(e), _) | (_, Err(e)) => {
                tracing::warn!("online hold-out not scored: {e}");
                continue;
            }
        };
        let (Some(miou_now), Some(miou_before)) = (now.iou.miou(), before.iou.miou()) else { continue };
        tracing::info!(
            "online on {}: step {}, hold-out mIoU {miou_now:.3} ({} frames; published {miou_before:.3})",
            building.short(),
            learner.steps(),
            holdout.len()
        );
        if miou_now < miou_before + online.publish_margin {
            continue;
        }
        if !floorplans.contains(&building) {
            floorplans.push(building.clone());
        }
        let stored = lock(&shared.store).frames(&building).len();
        let metrics = BTreeMap::from([
            (format!("{}/miou", building.as_str()), miou_now),
            (format!("{}/loss", building.as_str()), now.loss),
            ("online/steps".to_string(), learner.steps() as f64),
            (frames_trained_metric(&building), stored as f64),
        ]);
        let lineage = Lineage { parent, floorplans: floorplans.clone(), strategy: "online".into(), metrics };
        let registered = lock(&shared.registry).register_model(&model, lineage);
        match registered {
            Ok(manifest) => {
                tracing::info!("online on {}: version {} published", building.short(), manifest.version);
                announce(shared, &manifest);
                parent = Some(manifest.version);
                published = model;
            }
            Err(e) => tracing::warn!("online version not registered: {e}"),
        }
    }
}

/// The model training starts from: the newest version, or the initial model.
fn starting_model(shared: &Shared) -> Result<(FastScnn, Option<ModelManifest>), CloudError> {
    let latest = lock(&shared.registry).latest().cloned();
    let model = match &latest {
        Some(manifest) => {
            let bytes = lock(&shared.registry).weights(manifest.version)?;
            planloc_model::from_bytes(&bytes, &shared.device.clone().autodiff())?
        }
        None => lock(&shared.initial)
            .clone()
            .ok_or(CloudError::NoInitialModel)?
            .with_input_size(shared.config.training.input_height as usize, shared.config.training.input_width as usize),
    };
    Ok((model, latest))
}

/// A stored frame as a sample at the training size (`None`, logged, if it is unreadable).
fn stored_sample(shared: &Shared, key: &FrameKey) -> Option<Sample> {
    let (h, w) = (shared.config.training.input_height as usize, shared.config.training.input_width as usize);
    let read = lock(&shared.store).read(key);
    match read.map(|frame| frame.map(|frame| frame_to_sample(&frame, h, w))) {
        Ok(Some(Ok(sample))) => Some(sample),
        Ok(None) => None,
        Ok(Some(Err(e))) => {
            tracing::warn!("stored frame {key:?} is no sample: {e}");
            None
        }
        Err(e) => {
            tracing::warn!("stored frame {key:?} unreadable: {e}");
            None
        }
    }
}

/// Keeps the newest `max` hold-out frames of each building.
fn hold_out(
    holdouts: &mut BTreeMap<FloorplanId, VecDeque<Sample>>,
    floorplan: FloorplanId,
    sample: Sample,
    max: usize,
) {
    let held = holdouts.entry(floorplan).or_default();
    held.push_back(sample);
    while held.len() > max {
        held.pop_front();
    }
}

/// What a restarted online learner had: the newest stored frames of each building go into its
/// buffer (at most `buffer_cut_to_frames` each) and hold-outs, so that it goes on where it was.
fn restore_online(shared: &Shared, learner: &mut OnlineLearner) -> BTreeMap<FloorplanId, VecDeque<Sample>> {
    let (online, training) = (&shared.config.online, &shared.config.training);
    let stored: Vec<(FloorplanId, Vec<FrameKey>)> = {
        let store = lock(&shared.store);
        store.floorplans().map(|f| (f.clone(), store.frames(f).iter().map(|s| s.key.clone()).collect())).collect()
    };
    let mut holdouts = BTreeMap::new();
    for (floorplan, keys) in stored {
        let (held, trained): (Vec<FrameKey>, Vec<FrameKey>) =
            keys.into_iter().partition(|k| is_holdout(k, training.validation_fraction, training.seed));
        for key in &held[held.len().saturating_sub(online.max_holdout_frames)..] {
            if let Some(sample) = stored_sample(shared, key) {
                hold_out(&mut holdouts, floorplan.clone(), sample, online.max_holdout_frames);
            }
        }
        for key in &trained[trained.len().saturating_sub(online.buffer_cut_to_frames)..] {
            if let Some(sample) = stored_sample(shared, key) {
                learner.remember(sample);
            }
        }
    }
    holdouts
}

/// A task's stored frames as samples, split into training and hold-out.
fn task_samples(shared: &Shared, floorplan: &FloorplanId) -> (Vec<Sample>, Vec<Sample>) {
    let (seed, fraction) = (shared.config.training.seed, shared.config.training.validation_fraction);
    let keys: Vec<FrameKey> = lock(&shared.store).frames(floorplan).iter().map(|s| s.key.clone()).collect();
    let (mut train, mut holdout) = (Vec::new(), Vec::new());
    for key in keys {
        let Some(sample) = stored_sample(shared, &key) else { continue };
        if is_holdout(&key, fraction, seed) { holdout.push(sample) } else { train.push(sample) }
    }
    (train, holdout)
}

/// The manifest metric that counts a building's stored frames when a version was trained on it.
fn frames_trained_metric(floorplan: &FloorplanId) -> String {
    format!("{}/frames_trained", floorplan.as_str())
}

/// Per building, the stored frames that the newest version was not trained on: after a restart
/// (a crash mid-round included) these are due for a round, as they were before.
fn untrained_frames(store: &DatasetStore, latest: Option<&ModelManifest>) -> BTreeMap<FloorplanId, usize> {
    store
        .floorplans()
        .filter_map(|floorplan| {
            let trained = latest
                .filter(|m| m.floorplans.contains(floorplan))
                .and_then(|m| m.metrics.get(&frames_trained_metric(floorplan)))
                .map_or(0, |n| *n as usize);
            let new = store.frames(floorplan).len().saturating_sub(trained);
            (new > 0).then(|| (floorplan.clone(), new))
        })
        .collect()
}

fn train_round(shared: &Shared, floorplan: &FloorplanId) -> Result<Round, CloudError> {
    let _one_at_a_time = lock(&shared.training);
    let started = Instant::now();
    let taken = lock(&shared.new_frames).remove(floorplan).unwrap_or(0);
    tracing::info!("round on {}: training, {taken} new frames", floorplan.short());
    let (model, latest) = starting_model(shared)?;
    // Past tasks: every floorplan trained before this one, plus the source set.
    let trained: Vec<FloorplanId> = latest.as_ref().map(|m| m.floorplans.clone()).unwrap_or_default();
    let mut past: Vec<TaskSamples> = Vec::new();
    if !shared.source.is_empty() {
        past.push(TaskSamples::new("source", shared.source.clone()));
    }
    let mut past_holdouts: Vec<TaskSamples> = Vec::new();
    for task in trained.iter().filter(|f| *f != floorplan) {
        let (train, holdout) = task_samples(shared, task);
        past.push(TaskSamples::new(task.as_str(), train));
        past_holdouts.push(TaskSamples::new(task.as_str(), holdout));
    }
    let stored = lock(&shared.store).frames(floorplan).len();
    let (current, holdout) = task_samples(shared, floorplan);
    if current.is_empty() {
        lock(&shared.new_frames).insert(floorplan.clone(), taken);
        return Err(StageError::NoCurrentFrames.into());
    }
    let frames = current.len() + holdout.len();
    let memory = memory_for_strategy(&shared.config.continual, past, shared.config.training.seed);
    let train = adaptation_config(&shared.config.training);
    // A stop (shutdown) ends the stage between two batches, through `cancel`.
    let data = StageData { current: &current, holdout: &holdout, memory: &memory, cancel: Some(&shared.stop) };
    let (model, report) = run_stage(model, data, &shared.config.continual, &train, &mut |_| ControlFlow::Continue(()))?;
    if shared.stop.load(Ordering::Relaxed) {
        // Shutting down mid-round: no half-trained version. The frames stay due (a restarted
        // cloud counts them again from the store).
        lock(&shared.new_frames).insert(floorplan.clone(), taken);
        return Err(CloudError::Stopped);
    }
    let memory_tasks = memory.iter().filter(|t| !t.samples.is_empty()).map(|t| t.name.clone()).collect();
    let replayed_frames = report.history.iter().map(|e| e.replayed_frames).sum();

    let mut holdouts = past_holdouts;
    holdouts.push(TaskSamples::new(floorplan.as_str(), holdout));
    let mut metrics = evaluate_tasks(&model, &holdouts, shared.config.training.batch_size)?;
    // What this version has seen of the building, so that a restarted cloud knows what is new.
    metrics.insert(frames_trained_metric(floorplan), stored as f64);
    let mut floorplans = trained;
    if !floorplans.contains(floorplan) {
        floorplans.push(floorplan.clone());
    }
    let lineage = Lineage {
        parent: latest.map(|m| m.version),
        floorplans,
        strategy: shared.config.continual.strategy.name().into(),
        metrics,
    };
    let manifest = lock(&shared.registry).register_model(&model, lineage)?;
    announce(shared, &manifest);
    Ok(Round {
        manifest,
        trained_on: floorplan.clone(),
        frames,
        memory_tasks,
        replayed_frames,
        epochs: report.epochs,
        duration_secs: started.elapsed().as_secs_f64(),
    })
}

fn announce(shared: &Shared, manifest: &ModelManifest) {
    let key = Key::Manifest { fleet: shared.fleet.clone() }.to_string();
    match encode(manifest) {
        Ok(bytes) => {
            if let Err(e) = shared.session.put(key, bytes).encoding(Encoding::APPLICATION_CBOR).wait() {
                tracing::warn!("announcing version {} failed: {e}", manifest.version);
            }
        }
        Err(e) => tracing::warn!("manifest of version {} does not encode: {e}", manifest.version),
    }
}
