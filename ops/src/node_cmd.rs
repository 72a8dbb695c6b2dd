//! `planloc edge` and `planloc cloud`: the fleet's two nodes as processes.

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use planloc_cloud::node::CloudNode;
use planloc_edge::mission::{MissionReport, Pace};
use planloc_edge::node::EdgeNode;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PaceArg {
    /// At the rate the bag was recorded, every scan: a robot slower than its recording falls
    /// behind (the report's latency shows by how much).
    Recorded,
    /// At the rate the bag was recorded, as a robot on the clock: a scan that comes while the
    /// robot is still busy replaces the one waiting (dropped, and counted in the report).
    Realtime,
    /// Every scan, as fast as the robot can process it.
    Fastest,
}

/// Run a robot: segment, localise and pseudolabel recorded missions (`--bag`) or a live robot's
/// sensors (`--live`), stream the labels to the cloud over Zenoh (kept in a durable outbox until
/// acked), and take the cloud's model updates.
///
/// Live, the robot runs ROS 2 with rmw_zenoh: planloc joins its Zenoh router (`[ros2]` in the
/// config, or --ros-connect), reads the `[sensors]` topics, and publishes /planloc/pose, /tf,
/// /diagnostics and /planloc/<camera>/labels back; rviz's "2D Pose Estimate" (/initialpose)
/// moves it. It runs until Ctrl-C, SIGTERM, --scans or ros2.idle_timeout_s.
#[derive(Debug, Args)]
pub struct EdgeArgs {
    /// Robot config (TOML; `planloc config defaults edge` prints one).
    #[arg(long)]
    config: PathBuf,
    /// Missions to run, one bag (rosbag2 folder, .mcap or .db3) each, in order.
    #[arg(long = "bag", required_unless_present = "live", conflicts_with = "live")]
    bags: Vec<PathBuf>,
    /// Take the sensors live from the robot's ROS 2 graph over Zenoh instead of from bags.
    #[arg(long)]
    live: bool,
    /// Live: the robot's Zenoh router, e.g. tcp/192.168.1.10:7447 (overrides ros2.connect).
    #[arg(long, requires = "live")]
    ros_connect: Option<String>,
    /// Live: the robot's ROS_DOMAIN_ID (overrides ros2.domain_id).
    #[arg(long, requires = "live")]
    ros_domain: Option<u32>,
    /// Live: end the mission after this many scans.
    #[arg(long, requires = "live")]
    scans: Option<usize>,
    /// Live: end the mission when no scan has come for this long, seconds (overrides
    /// ros2.idle_timeout_s; 0 runs until stopped).
    #[arg(long, requires = "live")]
    idle_secs: Option<f64>,
    #[arg(long, value_enum, default_value = "recorded")]
    pace: PaceArg,
    /// After the last mission, wait this long for the cloud to ack the outbox, seconds.
    #[arg(long, default_value_t = 60.0)]
    flush_secs: f64,
    /// The building's floorplan (overrides robot.floorplan).
    #[arg(long)]
    floorplan: Option<PathBuf>,
    /// The cloud's public key file, 64 hex digits (overrides robot.cloud_public_key; the cloud
    /// writes it beside its signing key as `<key>.pub`).
    #[arg(long)]
    cloud_public_key: Option<PathBuf>,
    /// Weights to start with (overrides segmentation.initial_model).
    #[arg(long)]
    initial_model: Option<PathBuf>,
    /// Write a JSON report here at the end: each mission's scans, tails and losses, the labelled
    /// images queued, frame-to-ack and announce-to-swap times, and the outbox and model at the
    /// end.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Before the first mission, wait up to this many seconds for the cloud's newest model
    /// (0: start at once, and take it when it comes).
    #[arg(long, default_value_t = 0.0)]
    wait_for_model_secs: f64,
    /// Write what each mission did as an MCAP for a viewer (Foxglove) into this new folder: the
    /// plan as a mesh, tf map -> the LiDAR, the pose, each scan coloured by segmentation and the
    /// label overlays (as `planloc localise --out-bag`). One sub-folder per mission.
    #[arg(long)]
    out_bag: Option<PathBuf>,
    /// Run the bags again and again, in order, until this many seconds have passed (the
    /// mission in progress then ends); without it each bag runs once. For soak tests.
    #[arg(long)]
    until_secs: Option<f64>,
}

pub fn run_edge(args: EdgeArgs) -> Result<()> {
    let mut config = planloc_config::load_edge(&args.config)?;
    if let Some(path) = args.floorplan {
        config.robot.floorplan = Some(path);
    }
    if let Some(path) = args.cloud_public_key {
        config.robot.cloud_public_key = Some(path);
    }
    if let Some(path) = args.initial_model {
        config.segmentation.initial_model = Some(path);
    }
    if let Some(endpoint) = &args.ros_connect {
        config.ros2.connect = vec![endpoint.clone()];
    }
    if let Some(domain) = args.ros_domain {
        config.ros2.domain_id = domain;
    }
    if let Some(idle) = args.idle_secs {
        config.ros2.idle_timeout_s = idle;
    }
    // What the flags changed is checked as the file was.
    planloc_config::Validate::validate(&config).map_err(|p| anyhow::anyhow!("{} {}", p.key, p.reason))?;
    let map_frame = config.sensors.map_frame.clone();
    let robot = EdgeNode::start(config).context("starting the robot node")?;
    let pace = match args.pace {
        PaceArg::Recorded => Pace::Recorded,
        PaceArg::Realtime => Pace::Realtime,
        PaceArg::Fastest => Pace::Fastest,
    };
    if args.wait_for_model_secs > 0.0
        && let Err(why) = robot.wait_for_newest_model(Duration::from_secs_f64(args.wait_for_model_secs))
    {
        tracing::warn!(
            "not on the cloud's newest model after {} s ({why}): starting with model {:?}",
            args.wait_for_model_secs,
            robot.model_version()
        );
    }
    let mut missions = Vec::new();
    let started = std::time::Instant::now();
    let live_heap_mb_start = crate::heap::live_heap_mb();
    if args.live {
        let stop = stop_on_signal()?;
        let mut viewer = Viewer::new(args.out_bag.as_ref().map(|dir| dir.join("live")), robot.floorplan(), &map_frame);
        let report =
            robot.run_live(stop, args.scans, &mut |scan, layout| viewer.show(scan, layout)).context("live mission")?;
        viewer.finish()?;
        tracing::info!(
            "live: {} scans, {} ICP failures; {}; {} labelled images queued ({} dropped), {} operator poses",
            report.scans,
            report.failures,
            report.tracking.describe(),
            report.frames_queued,
            report.frames_dropped,
            report.operator_poses
        );
        tracing::info!("live: {}", describe_step(&report));
        let mut mission = mission_json(&report);
        mission["live"] = true.into();
        mission["operator_poses"] = report.operator_poses.into();
        missions.push(mission);
    }
    // Each bag once, or round and round until `--until-secs`.
    let missions_to_run = if args.until_secs.is_some() && !args.live { usize::MAX } else { args.bags.len() };
    for bag in args.bags.iter().cycle().take(missions_to_run) {
        if args.until_secs.is_some_and(|s| started.elapsed().as_secs_f64() >= s) {
            break;
        }
        let name = format!("{}-{}", missions.len(), bag.file_stem().map_or("bag".into(), |s| s.to_string_lossy()));
        let mut viewer = Viewer::new(args.out_bag.as_ref().map(|dir| dir.join(name)), robot.floorplan(), &map_frame);
        let report = robot
            .run_mission_showing(bag, pace, &mut |scan, layout| viewer.show(scan, layout))
            .with_context(|| format!("mission {}", bag.display()))?;
        viewer.finish()?;
        tracing::info!(
            "{}: {} scans, {} ICP failures; {}; {} labelled images queued ({} dropped), model {:?}",
            bag.display(),
            report.scans,
            report.failures,
            report.tracking.describe(),
            report.frames_queued,
            report.frames_dropped,
            robot.model_version()
        );
        tracing::info!("{}: {}", bag.display(), describe_step(&report));
        let mut mission = mission_json(&report);
        mission["bag"] = bag.display().to_string().into();
        missions.push(mission);
    }
    let flushed = robot.flush(Duration::from_secs_f64(args.flush_secs));
    if flushed {
        tracing::info!("every frame acked by the cloud");
    } else {
        tracing::warn!("{} frames not acked yet; they stay in the outbox for the next run", robot.outbox_depth());
    }
    if let Some(path) = &args.report {
        let (incarnation, next_seq) = robot.outbox_numbering();
        let percentiles = |values: &[f64]| {
            planloc_edge::localise::Timing::of(values).map(|t| serde_json::json!({"p50": t.median, "p95": t.p95}))
        };
        let swaps = robot.announce_to_swap_secs();
        let acks = robot.ack_latencies_ms();
        // Every model version the robot tried, and why any was refused.
        let model_events: Vec<_> = robot
            .model_events()
            .iter()
            .map(|e| serde_json::json!({"version": e.version, "refused": e.outcome.as_ref().err()}))
            .collect();
        let report = serde_json::json!({
            "robot": robot.robot(),
            "missions": missions,
            "model_version": robot.model_version(),
            "frame_to_ack_ms": percentiles(&acks),
            "frames_acked": acks.len(),
            "announce_to_swap_secs": percentiles(&swaps),
            // Allocated and not freed (ops/src/heap.rs): flat over many missions, or a leak.
            "live_heap_mb": {"start": live_heap_mb_start, "end": crate::heap::live_heap_mb()},
            "swaps": swaps.len(),
            "model_events": model_events,
            "outbox": {
                "incarnation": incarnation,
                "next_seq": next_seq,
                "depth": robot.outbox_depth(),
                "dead_letters": robot.dead_letters(),
                "flushed": flushed,
            },
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Run the cloud: store the fleet's pseudolabels per floorplan, train in rounds with the
/// configured continual-learning strategy, sign and announce each version, serve the weights.
/// Runs until Ctrl-C or SIGTERM. `planloc cloud rollback --to N` republishes an old version.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CloudArgs {
    #[command(subcommand)]
    action: Option<CloudAction>,
    /// Cloud config (TOML; `planloc config defaults cloud` prints one).
    #[arg(long, required = true)]
    config: Option<PathBuf>,
    /// The model the first round starts from (overrides cloud.initial_model).
    #[arg(long)]
    initial_model: Option<PathBuf>,
    /// The pretraining set, replayed as a past task: a `planloc sim --style source` folder or
    /// any dataset `planloc train` reads (ground-truth labels).
    #[arg(long)]
    source: Option<PathBuf>,
    /// Make a new signing key if `cloud.signing_key` is missing, even though the registry holds
    /// versions signed with the lost one (without it, that is an error). Every robot then needs
    /// the new public key (`<key>.pub`).
    #[arg(long)]
    new_signing_key: bool,
}

#[derive(Debug, Subcommand)]
enum CloudAction {
    /// Publish version N's weights again as a new, newest version, signed, so that every robot
    /// goes back to them (robots never take a lower version number: a rollback is a new one).
    /// Run it while the cloud is stopped (the registry is locked while it runs); the cloud
    /// announces the new version when it starts.
    Rollback {
        /// Cloud config (TOML), as for `planloc cloud`.
        #[arg(long)]
        config: PathBuf,
        /// The version whose weights to publish again.
        #[arg(long)]
        to: u64,
    },
    /// Print what the cloud holds, as JSON: frames per building and per robot (incarnation,
    /// count, highest number), and every version in the registry. Run it while the cloud is
    /// stopped.
    Stats {
        /// Cloud config (TOML), as for `planloc cloud`.
        #[arg(long)]
        config: PathBuf,
    },
}

pub fn run_cloud(args: CloudArgs) -> Result<()> {
    match &args.action {
        Some(CloudAction::Rollback { config, to }) => return rollback(config, *to),
        Some(CloudAction::Stats { config }) => return stats(config),
        None => {}
    }
    let config_path = args.config.context("--config is required")?;
    let mut config = planloc_config::load_cloud(&config_path)?;
    if let Some(path) = args.initial_model {
        config.cloud.initial_model = Some(path);
    }
    let source = match &args.source {
        Some(path) => {
            let size = (config.training.input_height as usize, config.training.input_width as usize);
            let options = planloc_data::ReadOptions {
                size: Some(size),
                labels: planloc_data::LabelChoice::GroundTruthIfPresent,
                ..Default::default()
            };
            let dataset = planloc_data::read_dataset(path, &options)
                .with_context(|| format!("reading the source set {}", path.display()))?;
            dataset.frames.into_iter().map(|f| f.sample).collect()
        }
        None => Vec::new(),
    };
    if args.new_signing_key && !config.cloud.signing_key.exists() {
        let key = planloc_cloud::CloudKey::generate_at(&config.cloud.signing_key)?;
        tracing::warn!(
            "made a new signing key {}: give every robot its public key {}",
            config.cloud.signing_key.display(),
            key.public_hex()
        );
    }
    let cloud = CloudNode::start(config, source, None, true).context("starting the cloud node")?;
    tracing::info!("cloud running; robots need its public key {}", cloud.public_key_hex());
    tokio::runtime::Builder::new_current_thread().enable_all().build()?.block_on(until_stopped())?;
    tracing::info!(
        "stopping: {} frames stored; live heap {:.1} MiB",
        cloud.counters().stored.load(std::sync::atomic::Ordering::Relaxed),
        crate::heap::live_heap_mb()
    );
    Ok(())
}

/// A mission's viewer bag, where one was asked for: created at the first scan (when the LiDAR's
/// frame is known), written scan by scan; a write that fails stops the writing, not the robot.
struct Viewer<'a> {
    dir: Option<PathBuf>,
    plan: &'a planloc_edge::floorplan::Floorplan,
    map_frame: String,
    bag: Option<crate::viewer::ViewerBag>,
    error: Option<anyhow::Error>,
}

impl<'a> Viewer<'a> {
    fn new(dir: Option<PathBuf>, plan: &'a planloc_edge::floorplan::Floorplan, map_frame: &str) -> Viewer<'a> {
        Viewer { dir, plan, map_frame: map_frame.into(), bag: None, error: None }
    }

    fn show(&mut self, scan: &planloc_edge::mission::ScanDone<'_>, layout: &planloc_edge::sensors::SensorLayout) {
        let Some(dir) = &self.dir else { return };
        if self.error.is_some() {
            return;
        }
        let written = (|| {
            if self.bag.is_none() {
                // `--out-bag` names a folder for the missions' bags.
                if let Some(parent) = dir.parent() {
                    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
                }
                let lidar_frame = layout.lidar_frame.as_deref().unwrap_or("lidar");
                self.bag = Some(crate::viewer::ViewerBag::create(dir, self.plan, &self.map_frame, lidar_frame)?);
            }
            let names: Vec<String> = layout.cameras().iter().map(|c| c.name.clone()).collect();
            let bag = self.bag.as_mut().expect("created above");
            bag.write_scan(scan.pose, scan.frame, scan.points_kept, scan.masks.unwrap_or(&[]), &names)
        })();
        if let Err(e) = written {
            tracing::warn!("the viewer bag {} is left unfinished: {e:#}", dir.display());
            self.error = Some(e);
        }
    }

    fn finish(self) -> Result<()> {
        match (self.bag, self.error) {
            (_, Some(e)) => Err(e.context("writing the viewer bag")),
            (Some(bag), None) => bag.finish(),
            (None, None) => Ok(()),
        }
    }
}

/// A flag set at Ctrl-C or SIGTERM, for a pipeline running on this thread: a second thread
/// waits for the signal.
fn stop_on_signal() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    std::thread::Builder::new().name("signals".into()).spawn(move || {
        if let Err(e) = runtime.block_on(until_stopped()) {
            tracing::warn!("{e}");
        }
        tracing::info!("stopping: the mission ends after this scan");
        flag.store(true, std::sync::atomic::Ordering::Relaxed);
    })?;
    Ok(stop)
}

/// Returns at Ctrl-C (SIGINT) or SIGTERM (what `kill` and service managers send).
pub async fn until_stopped() -> Result<()> {
    let mut terminate =
        tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).context("listening for SIGTERM")?;
    tokio::select! {
        interrupted = tokio::signal::ctrl_c() => interrupted.context("waiting for Ctrl-C")?,
        _ = terminate.recv() => {}
    }
    Ok(())
}

/// `planloc cloud rollback --to N`: version N's weights as the newest version.
fn rollback(config_path: &std::path::Path, to: u64) -> Result<()> {
    let config = planloc_config::load_cloud(config_path)?;
    let mut registry = planloc_cloud::Registry::open_for(&config)
        .context("opening the registry (is the cloud still running? stop it first)")?;
    let newest = registry.latest().map(|m| m.version);
    let manifest = registry.rollback(to).with_context(|| format!("rolling back to version {to}"))?;
    tracing::info!(
        "version {} republishes version {to}'s weights (newest was {newest:?}); start the cloud to announce it",
        manifest.version
    );
    println!("{}", manifest.version);
    Ok(())
}

/// `planloc cloud stats`: the store and the registry, as JSON on stdout.
fn stats(config_path: &std::path::Path) -> Result<()> {
    let config = planloc_config::load_cloud(config_path)?;
    let store = planloc_cloud::DatasetStore::open_for(&config)
        .context("opening the store (is the cloud still running? stop it first)")?;
    let mut buildings = serde_json::Map::new();
    // (robot, incarnation) -> (frames, highest seq)
    let mut robots: std::collections::BTreeMap<(String, u64), (u64, u64)> = Default::default();
    for floorplan in store.floorplans() {
        let frames = store.frames(floorplan);
        buildings.insert(floorplan.as_str().to_owned(), serde_json::json!(frames.len()));
        for frame in frames {
            let entry = robots.entry((frame.key.robot.clone(), frame.key.incarnation)).or_default();
            entry.0 += 1;
            entry.1 = entry.1.max(frame.key.seq);
        }
    }
    let robots: Vec<_> = robots
        .into_iter()
        .map(|((robot, incarnation), (frames, highest_seq))| {
            serde_json::json!({"robot": robot, "incarnation": incarnation, "frames": frames, "highest_seq": highest_seq})
        })
        .collect();
    let registry = planloc_cloud::Registry::open_for(&config).context("opening the registry")?;
    let versions: Vec<_> = registry
        .entries()
        .map(|e| {
            let m = &e.manifest;
            serde_json::json!({"version": m.version, "parent": m.parent, "rollback_of": e.rollback_of,
                               "created_ns": m.created_ns, "floorplans": m.floorplans, "metrics": m.metrics})
        })
        .collect();
    let stats =
        serde_json::json!({"frames": store.len(), "buildings": buildings, "robots": robots, "versions": versions});
    println!("{}", serde_json::to_string_pretty(&stats)?);
    Ok(())
}

/// What `--report` says of one mission.
fn mission_json(report: &MissionReport) -> serde_json::Value {
    serde_json::json!({
        "scans": report.scans,
        "scans_dropped": report.scans_dropped,
        "scans_not_labelled": report.scans_not_labelled,
        "failures": report.failures,
        "skipped": report.skipped,
        "tracking": report.tracking,
        "step": report.step,
        "cpu_cores_busy": report.cpu_cores_busy,
        "miou_fov": report.miou_fov,
        "pseudolabel_miou": report.pseudolabel_miou,
        "frames_queued": report.frames_queued,
        "frames_dropped": report.frames_dropped,
        "model_versions": report.model_versions,
        "duration_secs": report.duration_secs,
        "live_heap_mb_after": crate::heap::live_heap_mb(),
    })
}

/// One line on where a mission's time went: the latency to each pose and its parts.
fn describe_step(report: &MissionReport) -> String {
    let stat = |name: &str, s: &Option<planloc_edge::localise::Stats>| {
        s.map(|s| format!("{name} {:.0}/{:.0}/{:.0}", s.median, s.p95, s.max))
    };
    let step = &report.step;
    let parts: Vec<String> = [
        stat("latency", &step.latency_ms),
        stat("segment", &step.segment_ms),
        stat("localise", &step.localise_ms),
        stat("label", &step.label_ms),
    ]
    .into_iter()
    .flatten()
    .collect();
    format!(
        "ms a scan (median/p95/max): {}; {} scans dropped, {} not labelled (labeller busy), {} cores busy",
        parts.join(", "),
        report.scans_dropped,
        report.scans_not_labelled,
        report.cpu_cores_busy.map_or("-".into(), |c| format!("{c:.2}"))
    )
}
