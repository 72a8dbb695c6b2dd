//! `planloc demo`: the whole loop on one machine. Two generated buildings, a pretrained model,
//! a cloud and two robots over Zenoh peers on loopback; a first mission per robot streams
//! pseudolabels, the cloud learns each building as a task (replaying the earlier ones), pushes
//! signed weights back, and a second mission shows what the robots learned (the paper's
//! Table 1: no segmentation, the pretrained model, the self-improved model).

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use planloc_cloud::node::{CloudNode, training_device};
use planloc_config::session::free_loopback_endpoint;
use planloc_config::{CloudConfig, EdgeConfig, Strategy, TrainingDevice};
use planloc_data::{ReadOptions, read_dataset};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::Stats;
use planloc_edge::mission::{FixedModel, MissionReport, Pace, run_mission};
use planloc_edge::node::EdgeNode;
use planloc_edge::segmenter::ModelSegmenter;
use planloc_edge::sensors::BagSensors;
use planloc_edge::update::Installed;
use planloc_model::{Device, FastScnn, FastScnnConfig, Module, TrainConfig, cpu_device, no_extra_loss};
use planloc_sim::{SimConfig, Style, WorldInfo};
use serde_json::json;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Run the whole system on the embedded default: generate two buildings, pretrain, start a
/// cloud and two robots over Zenoh on loopback, run two missions each with training and a
/// weight roll-out between them, and print localisation error and mIoU before and after.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Everything goes here: buildings, models, the cloud's store and registry, the robots'
    /// outboxes, report.json and plot.png. The pretrained model is kept for the next run.
    #[arg(long, default_value = "planloc-demo")]
    out: PathBuf,
    /// A small run of under a minute (tiny images, few scans): a check that everything works.
    #[arg(long)]
    quick: bool,
    /// Continual-learning strategy of the cloud.
    #[arg(long, default_value = "replay", value_parser = Strategy::from_str)]
    strategy: Strategy,
    /// Seed of the buildings and of training.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Where pretraining and the cloud's rounds train: cpu, or wgpu (the GPU; a planloc built
    /// with `--features wgpu`). The robots segment on the CPU either way.
    #[arg(long, default_value = "cpu", value_name = "cpu|wgpu")]
    device: TrainingDevice,
}

/// The sizes of a demo run.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub(crate) struct Size {
    pub(crate) image: (u32, u32),
    pub(crate) network: (usize, usize),
    pub(crate) lidar_steps: usize,
    pub(crate) scans_per_mission: usize,
    pub(crate) source_scans: usize,
    pub(crate) pretrain_epochs: usize,
    pub(crate) round_epochs: usize,
}

pub(crate) const FULL: Size = Size {
    image: (96, 128),
    network: (96, 128),
    lidar_steps: 512,
    // One minute of driving at 5 Hz: long enough for tracking errors to compound.
    scans_per_mission: 300,
    source_scans: 40,
    pretrain_epochs: 12,
    round_epochs: 8,
};

pub(crate) const QUICK: Size = Size {
    image: (48, 64),
    network: (64, 64),
    lidar_steps: 360,
    scans_per_mission: 8,
    source_scans: 12,
    pretrain_epochs: 4,
    round_epochs: 3,
};

pub(crate) struct Building {
    pub(crate) name: &'static str,
    pub(crate) dir: PathBuf,
    pub(crate) world: WorldInfo,
}

impl Building {
    /// Where the robot starts a mission, as an operator gives it (`[x, y, z, yaw_deg]`, from the
    /// drive's first ground-truth pose): the generated garages are symmetric, so a robot that
    /// searched for itself would stay ambiguous, and an ambiguous robot labels nothing.
    pub(crate) fn start(&self, mission: usize) -> Option<[f64; 4]> {
        let poses: Vec<planloc_bag::messages::PoseStamped> = planloc_bag::BagReader::open(&self.bag(mission))
            .ok()?
            .read_topic("/ground_truth/pose")
            .ok()?
            .filter_map(|m| m.ok().map(|m| m.message))
            .take(1)
            .collect();
        Some(planloc_edge::localise::tracking::xyz_yaw_of(&poses.first()?.pose.to_isometry()?))
    }

    pub(crate) fn bag(&self, mission: usize) -> PathBuf {
        self.dir.join(&self.world.trajectories[mission].bag)
    }
    pub(crate) fn floorplan(&self) -> PathBuf {
        self.dir.join("floorplan.ply")
    }
}

pub(crate) fn bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(&format!("{what:<28} [{{bar:30}}] {{pos}}/{{len}} {{elapsed}} {{msg}}"))
            .expect("invariant: valid template")
            .progress_chars("=> "),
    );
    bar
}

pub(crate) fn simulate(
    style: Style,
    seed: u64,
    size: &Size,
    scans: usize,
    trajectories: usize,
    out: &Path,
) -> Result<WorldInfo> {
    let mut config = SimConfig {
        style,
        seed,
        trajectories,
        frames: scans,
        image_height: size.image.0,
        image_width: size.image.1,
        realism: planloc_sim::Realism::Easy,
        ..SimConfig::default()
    };
    config.lidar.steps_per_revolution = size.lidar_steps;
    let progress = bar((scans * trajectories) as u64, &format!("simulating {}", style.name()));
    let world = planloc_sim::simulate(&config, out, &|done, _| progress.set_position(done as u64))
        .with_context(|| format!("simulating a {} building in {}", style.name(), out.display()))?;
    progress.finish();
    Ok(world)
}

/// Pretrains on the source building's ground truth on `device`, or loads the model a previous
/// run made with the same settings. The model comes back on the CPU, where robots run it.
pub(crate) fn pretrained(out: &Path, source: &Path, size: &Size, seed: u64, device: &Device) -> Result<FastScnn> {
    let path = out.join("pretrained.plnw");
    let settings_path = out.join("pretrained.json");
    let settings = json!({"size": size, "seed": seed}).to_string();
    if path.is_file() && std::fs::read_to_string(&settings_path).ok().as_deref() == Some(settings.as_str()) {
        tracing::info!("using the pretrained model of an earlier run ({})", path.display());
        return Ok(planloc_model::load(&path, &cpu_device())?);
    }
    let options = ReadOptions { size: Some(size.network), ..ReadOptions::default() };
    let dataset = read_dataset(source, &options).context("reading the source building's ground truth")?;
    let samples: Vec<&planloc_model::Sample> = dataset.samples().collect();
    let config = TrainConfig::new()
        .with_batch_size(10)
        .with_learning_rate(1e-3)
        .with_max_epochs(size.pretrain_epochs)
        .with_early_stopping_patience(size.pretrain_epochs)
        .with_seed(seed);
    let model = FastScnnConfig::new()
        .with_input_height(size.network.0)
        .with_input_width(size.network.1)
        .with_seed(seed)
        .init(device);
    let progress = bar(size.pretrain_epochs as u64, "pretraining on source");
    let (model, report) = planloc_model::train(model, &samples, &config, &no_extra_loss, &mut |stats| {
        progress.set_position(stats.epoch as u64);
        progress.set_message(format!("loss {:.3}", stats.train_loss));
        ControlFlow::Continue(())
    })?;
    progress.finish();
    tracing::info!("pretrained on {} source images, best epoch {}", samples.len(), report.best_epoch);
    planloc_model::save(&model, &path)?;
    std::fs::write(&settings_path, settings)?;
    Ok(model.to_device(&cpu_device()))
}

pub(crate) fn robot_config(out: &Path, id: &str, building: &Building, endpoint: &str, size: &Size) -> EdgeConfig {
    let mut config = EdgeConfig::default();
    config.fleet.name = "demo".into();
    config.fleet.zenoh.listen = vec!["tcp/127.0.0.1:0".into()];
    config.fleet.zenoh.connect = vec![endpoint.into()];
    config.robot.id = id.into();
    config.robot.data_dir = out.join(id);
    config.robot.floorplan = Some(building.floorplan());
    config.robot.cloud_public_key = Some(out.join("cloud").join("signing.key.pub"));
    config.segmentation.input_height = Some(size.network.0 as u32);
    config.segmentation.input_width = Some(size.network.1 as u32);
    config.segmentation.initial_model = Some(out.join("pretrained.plnw"));
    config.outbox.resend_after_secs = 1.0;
    config
}

pub(crate) fn cloud_config(out: &Path, endpoint: &str, size: &Size, strategy: Strategy, seed: u64) -> CloudConfig {
    let mut config = CloudConfig::default();
    config.fleet.name = "demo".into();
    config.fleet.zenoh.listen = vec![endpoint.into()];
    config.cloud.data_dir = out.join("cloud");
    config.cloud.signing_key = out.join("cloud").join("signing.key");
    config.training.input_height = size.network.0 as u32;
    config.training.input_width = size.network.1 as u32;
    config.training.max_epochs = size.round_epochs;
    config.training.early_stopping_patience = size.round_epochs;
    // Few epochs on few frames: the paper's 1e-5 would barely move the weights here.
    config.training.adapt_learning_rate = 3e-4;
    config.training.seed = seed;
    config.continual.strategy = strategy;
    config
}

/// One row of the table: x-y error and the network's mIoU inside the LiDAR's field of view.
pub(crate) fn row(report: &MissionReport) -> serde_json::Value {
    let error = |s: Option<Stats>| {
        s.map(|s| json!({"mean": s.mean, "median": s.median, "std": s.std, "p95": s.p95, "max": s.max}))
    };
    let t = &report.tracking;
    json!({"xy_error_mm": error(report.xy_error_mm), "miou_fov": report.miou_fov,
           "share_over_100mm": t.share_over_100mm, "losses_flagged": t.losses_flagged,
           "unnoticed_losses": t.unnoticed_losses, "scans": report.scans})
}

pub(crate) fn evaluate(building: &Building, edge: &EdgeConfig, model: Option<Installed>) -> Result<MissionReport> {
    let plan = Floorplan::load(&building.floorplan())?;
    let sensors = BagSensors::open(&building.bag(1), &edge.sensors)?;
    let mut edge = edge.clone();
    edge.tracking.initial_pose = building.start(1);
    Ok(run_mission(&plan, &sensors, &edge, Pace::Fastest, &mut FixedModel(model))?)
}

pub fn run(args: DemoArgs) -> Result<()> {
    let started = Instant::now();
    let size = if args.quick { QUICK } else { FULL };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    // A fresh fleet every run (the pretrained model and the buildings are kept).
    for stale in ["cloud", "robot-1", "robot-2"] {
        let path = args.out.join(stale);
        if path.exists() {
            std::fs::remove_dir_all(&path).with_context(|| format!("clearing {}", path.display()))?;
        }
    }

    let source_dir = args.out.join("source");
    simulate(Style::Source, args.seed, &size, size.source_scans, 1, &source_dir)?;
    let mut buildings = Vec::new();
    for (name, style) in [("garage", Style::Garage), ("office", Style::Office)] {
        let dir = args.out.join(name);
        let world = simulate(style, args.seed, &size, size.scans_per_mission, 2, &dir)?;
        buildings.push(Building { name, dir, world });
    }
    let device = training_device(args.device).context("--device")?;
    let pretrained = pretrained(&args.out, &source_dir, &size, args.seed, &device)?;
    let source = read_dataset(&source_dir, &ReadOptions { size: Some(size.network), ..ReadOptions::default() })?;
    let source_samples: Vec<planloc_model::Sample> = source.samples().cloned().collect();

    let endpoint = free_loopback_endpoint()?;
    let mut cloud_config = cloud_config(&args.out, &endpoint, &size, args.strategy, args.seed);
    cloud_config.training.device = args.device;
    let cloud = CloudNode::start(cloud_config, source_samples, Some(pretrained.clone()), false)
        .context("starting the cloud")?;
    let robots: Vec<EdgeNode> = buildings
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let id = format!("robot-{}", i + 1);
            EdgeNode::start(robot_config(&args.out, &id, b, &endpoint, &size)).with_context(|| format!("starting {id}"))
        })
        .collect::<Result<_>>()?;

    // Mission 1: both robots at once, with the pretrained model, labelling as they go.
    let progress = bar(robots.len() as u64, "mission 1 (pretrained)");
    let first: Vec<MissionReport> = std::thread::scope(|scope| {
        let runs: Vec<_> = robots
            .iter()
            .zip(&buildings)
            .map(|(robot, b)| scope.spawn(|| robot.run_mission_from(&b.bag(0), Pace::Fastest, b.start(0))))
            .collect();
        runs.into_iter()
            .map(|run| {
                let report = run.join().map_err(|_| anyhow::anyhow!("a mission thread panicked"))?;
                progress.inc(1);
                Ok(report?)
            })
            .collect::<Result<Vec<_>>>()
    })?;
    progress.finish();
    for robot in &robots {
        if !robot.flush(Duration::from_secs(60)) {
            bail!("{}: the cloud did not ack its pseudolabels within 60 s", robot.robot());
        }
    }

    // The cloud learns each building as a task, in order: the second replays the first.
    let progress = bar(buildings.len() as u64, "cloud training rounds");
    let mut rounds = Vec::new();
    for robot in &robots {
        let round = cloud.train_round(robot.floorplan_id()).context("a training round")?;
        progress.inc(1);
        progress.set_message(format!("version {}", round.manifest.version));
        rounds.push(round);
    }
    progress.finish();
    let latest = rounds.last().map(|r| r.manifest.version).unwrap_or(0);
    let deadline = Instant::now() + Duration::from_secs(30);
    while robots.iter().any(|r| r.model_version() != Some(latest)) {
        if Instant::now() > deadline {
            bail!("robots did not take version {latest} within 30 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }

    // Mission 2 on another trajectory, with the self-improved model.
    let progress = bar(robots.len() as u64, "mission 2 (self-improved)");
    let second: Vec<MissionReport> = std::thread::scope(|scope| {
        let runs: Vec<_> = robots
            .iter()
            .zip(&buildings)
            .map(|(robot, b)| scope.spawn(|| robot.run_mission_from(&b.bag(1), Pace::Fastest, b.start(1))))
            .collect();
        runs.into_iter()
            .map(|run| {
                let report = run.join().map_err(|_| anyhow::anyhow!("a mission thread panicked"))?;
                progress.inc(1);
                Ok(report?)
            })
            .collect::<Result<Vec<_>>>()
    })?;
    progress.finish();

    // The baselines on the same second trajectory.
    let pretrained_model = Installed {
        version: None,
        segmenter: Arc::new(ModelSegmenter::new(pretrained, size.network.0, size.network.1)),
    };
    let progress = bar(2 * buildings.len() as u64, "baselines (none, pretrained)");
    let mut table = serde_json::Map::new();
    for (i, building) in buildings.iter().enumerate() {
        let edge = robot_config(&args.out, "eval", building, &endpoint, &size);
        let none = evaluate(building, &edge, None)?;
        progress.inc(1);
        let before = evaluate(building, &edge, Some(pretrained_model.clone()))?;
        progress.inc(1);
        let mut none_row = row(&none);
        none_row.as_object_mut().expect("a JSON object").remove("miou_fov");
        table.insert(
            building.name.into(),
            json!({"none": none_row, "pretrained": row(&before), "self_improving": row(&second[i])}),
        );
    }
    progress.finish();

    let robots_json: Vec<_> = robots
        .iter()
        .zip(&buildings)
        .zip(first.iter().zip(&second))
        .map(|((robot, b), (m1, m2))| {
            let mut versions: Vec<Option<u64>> = m1.model_versions.iter().chain(&m2.model_versions).copied().collect();
            versions.dedup();
            let swaps = robot.announce_to_swap_secs();
            json!({"id": robot.robot(), "building": b.name, "model_versions": versions,
                   "announce_to_swap_secs": swaps, "pseudolabel_miou": m1.pseudolabel_miou})
        })
        .collect();
    // The cloud names tasks by floorplan ID; the demo knows which building each one is.
    let named = |text: &str| {
        robots.iter().zip(&buildings).fold(text.to_owned(), |text, (robot, b)| {
            let id = robot.floorplan_id();
            text.replace(id.as_str(), b.name).replace(id.short(), b.name)
        })
    };
    let report = json!({
        "buildings": table,
        "robots": robots_json,
        "strategy": args.strategy.name(),
        "training_device": args.device.name(),
        "size": size,
        "rounds": rounds.iter().map(|r| {
            let metrics: serde_json::Map<String, serde_json::Value> = r.manifest.metrics.iter()
                .map(|(key, value)| (named(key), json!(value))).collect();
            json!({"version": r.manifest.version, "trained_on": named(r.trained_on.as_str()),
                   "floorplan_id": r.trained_on.as_str(), "frames": r.frames, "epochs": r.epochs,
                   "duration_secs": r.duration_secs, "metrics": metrics})
        }).collect::<Vec<_>>(),
        "duration_secs": started.elapsed().as_secs_f64(),
    });
    let report_path = args.out.join("report.json");
    std::fs::write(&report_path, serde_json::to_string_pretty(&report)?)?;
    let labels: Vec<String> =
        robots.iter().zip(&buildings).map(|(r, b)| format!("{} ({})", r.robot(), b.name)).collect();
    crate::plot::write_plot(&args.out.join("plot.png"), &labels, &first, &second)?;
    print_table(&report);
    println!("report: {}, plot: {}", report_path.display(), args.out.join("plot.png").display());
    Ok(())
}

fn print_table(report: &serde_json::Value) {
    println!(
        "\n{:<8} {:<15} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9}",
        "building", "segmentation", "mean mm", "median mm", "std mm", "p95 mm", "max mm", "unnoticed", "mIoU fov"
    );
    if let Some(buildings) = report["buildings"].as_object() {
        for (name, rows) in buildings {
            for kind in ["none", "pretrained", "self_improving"] {
                let r = &rows[kind];
                let e = &r["xy_error_mm"];
                let number = |v: &serde_json::Value| v.as_f64().map_or("-".to_string(), |v| format!("{v:.1}"));
                let miou = r["miou_fov"].as_f64().map_or("-".to_string(), |v| format!("{v:.3}"));
                let unnoticed = r["unnoticed_losses"].as_u64().map_or("-".to_string(), |v| v.to_string());
                println!(
                    "{name:<8} {kind:<15} {:>10} {:>10} {:>10} {:>10} {:>10} {unnoticed:>9} {miou:>9}",
                    number(&e["mean"]),
                    number(&e["median"]),
                    number(&e["std"]),
                    number(&e["p95"]),
                    number(&e["max"])
                );
            }
        }
    }
    if let Some(robots) = report["robots"].as_array() {
        for robot in robots {
            println!("{} in {}: model versions {}", robot["id"], robot["building"], robot["model_versions"]);
        }
    }
}
