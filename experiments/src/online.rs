//! `planloc online`: learning while the robot drives, the paper's online experiment (its
//! Figure "Online Learning on the construction site"). One robot drives one long mission in a
//! generated building at the recorded pace (5 Hz), streaming pseudolabels to a cloud in online
//! mode (`online.enabled`: a step per arriving batch of frames, a version whenever the hold-out
//! improves), and takes each new version between scans. Afterwards every version it ran is
//! scored on a second drive of the building (the paper's reference data): mIoU inside the
//! LiDAR's field of view and x-y error, against the time the robot took it.

use crate::demo::{Building, FULL, QUICK, bar, cloud_config, evaluate, pretrained, robot_config, row, simulate};
use anyhow::{Context, Result, bail};
use clap::Args;
use planloc_cloud::node::CloudNode;
use planloc_config::Strategy;
use planloc_config::session::free_loopback_endpoint;
use planloc_data::{ReadOptions, read_dataset};
use planloc_edge::mission::Pace;
use planloc_edge::node::EdgeNode;
use planloc_edge::segmenter::ModelSegmenter;
use planloc_edge::update::Installed;
use planloc_model::cpu_device;
use planloc_sim::Style;
use serde_json::json;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Learn online during one long mission and report mIoU and x-y error against time.
#[derive(Debug, Args)]
pub struct OnlineArgs {
    /// Everything goes here: the building, the pretrained model, the cloud's store and
    /// registry, the robot's outbox and report.json. The pretrained model is kept.
    #[arg(long, default_value = "planloc-online")]
    out: PathBuf,
    /// A small run (tiny images, a 30-scan mission): a check that everything works.
    #[arg(long)]
    quick: bool,
    /// Scans in the mission (at 5 Hz: 600 is two minutes). Default: 600, or 30 with --quick.
    #[arg(long)]
    scans: Option<usize>,
    /// The building's style.
    #[arg(long, default_value = "construction", value_parser = Style::from_str)]
    style: Style,
    /// Seed of the building and of training.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Learning rate of each online step (the paper's 1e-5 barely moves these small networks
    /// in a few minutes; the demo's rounds use 3e-4 for the same reason).
    #[arg(long, default_value_t = 3e-4)]
    learning_rate: f64,
    /// The hold-out is scored (and a version may be published) after this many steps.
    /// Default: 5, or 1 with --quick.
    #[arg(long)]
    evaluate_every_steps: Option<usize>,
}

pub fn run(args: OnlineArgs) -> Result<()> {
    let started = Instant::now();
    let size = if args.quick { QUICK } else { FULL };
    let scans = args.scans.unwrap_or(if args.quick { 30 } else { 600 });
    let evaluate_every_steps = args.evaluate_every_steps.unwrap_or(if args.quick { 1 } else { 5 }).max(1);
    if scans < 10 {
        bail!("--scans {scans}: a mission needs at least 10 scans to learn anything online");
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    for stale in ["cloud", "robot-1"] {
        let path = args.out.join(stale);
        if path.exists() {
            std::fs::remove_dir_all(&path).with_context(|| format!("clearing {}", path.display()))?;
        }
    }
    let source_dir = args.out.join("source");
    simulate(Style::Source, args.seed, &size, size.source_scans, 1, &source_dir)?;
    let dir = args.out.join(args.style.name());
    // Drive 0 is the mission, drive 1 the reference every version is scored on.
    let world = simulate(args.style, args.seed, &size, scans, 2, &dir)?;
    let building = Building { name: args.style.name(), dir, world };
    let pretrained = pretrained(&args.out, &source_dir, &size, args.seed, &planloc_model::cpu_device())?;
    let source = read_dataset(&source_dir, &ReadOptions { size: Some(size.network), ..ReadOptions::default() })?;

    let endpoint = free_loopback_endpoint()?;
    let mut cloud_config = cloud_config(&args.out, &endpoint, &size, Strategy::Replay, args.seed);
    cloud_config.online.enabled = true;
    cloud_config.online.learning_rate = args.learning_rate;
    cloud_config.online.evaluate_every_steps = evaluate_every_steps;
    if args.quick {
        // A few dozen frames: hold out more of them, and score as soon as three are held out,
        // or a short drive ends before the hold-out can be scored.
        cloud_config.training.validation_fraction = 0.25;
        cloud_config.online.min_holdout_frames = 3;
    }
    let holdout_fraction = cloud_config.training.validation_fraction;
    let cloud = CloudNode::start(cloud_config, source.samples().cloned().collect(), Some(pretrained.clone()), true)
        .context("starting the cloud")?;
    let robot = EdgeNode::start(robot_config(&args.out, "robot-1", &building, &endpoint, &size))
        .context("starting the robot")?;

    // The mission at the recorded pace, while a sampler notes when each version came into use.
    let mission_started = Instant::now();
    let done = AtomicBool::new(false);
    let (mission, taken) = std::thread::scope(|scope| {
        let sampler = scope.spawn(|| {
            let mut taken: Vec<(Option<u64>, f64)> = vec![(robot.model_version(), 0.0)];
            // Bounded by the mission: it ends when the mission does.
            while !done.load(Ordering::Relaxed) {
                let version = robot.model_version();
                if taken.last().is_some_and(|(v, _)| *v != version) {
                    taken.push((version, mission_started.elapsed().as_secs_f64()));
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            taken
        });
        let progress = bar(1, &format!("online mission ({scans} scans)"));
        let mission = robot.run_mission_from(&building.bag(0), Pace::Recorded, building.start(0));
        progress.finish();
        done.store(true, Ordering::Relaxed);
        (mission, sampler.join().expect("invariant: the sampler does not panic"))
    });
    let mission = mission?;
    let mission_secs = mission_started.elapsed().as_secs_f64();
    let steps = cloud.counters().online_steps.load(Ordering::Relaxed);
    let stored = cloud.counters().stored.load(Ordering::Relaxed);
    let skipped = cloud.counters().online_skipped.load(Ordering::Relaxed);
    tracing::info!("mission done in {mission_secs:.0} s: {stored} frames stored, {steps} online steps");

    // Every version the robot ran, scored on the reference drive.
    let edge = robot_config(&args.out, "eval", &building, &endpoint, &size);
    let progress = bar(taken.len() as u64, "scoring versions on drive 1");
    let mut rows = Vec::new();
    for (version, at_secs) in &taken {
        let model = match version {
            Some(v) => planloc_model::from_bytes(&cloud.weights(*v)?, &cpu_device())?,
            None => pretrained.clone(),
        };
        let installed = Installed {
            version: *version,
            segmenter: Arc::new(ModelSegmenter::new(model, size.network.0, size.network.1)),
        };
        let reference = evaluate(&building, &edge, Some(installed))?;
        progress.inc(1);
        rows.push(json!({"version": version, "taken_at_secs": at_secs, "reference": row(&reference)}));
    }
    progress.finish();
    let none = evaluate(&building, &edge, None)?;
    let report = json!({
        "building": building.name,
        "scans": scans,
        "mission": row(&mission),
        "mission_secs": mission_secs,
        "frames_stored": stored,
        "frames_dropped_by_robot": mission.frames_dropped,
        "online_steps": steps,
        "frames_the_learner_skipped": skipped,
        "versions": rows,
        "no_segmentation": row(&none),
        "learning_rate": args.learning_rate,
        "evaluate_every_steps": evaluate_every_steps,
        "holdout_fraction": holdout_fraction,
        "versions_published": cloud.latest().map_or(0, |m| m.version),
        "size": size,
        "duration_secs": started.elapsed().as_secs_f64(),
    });
    let path = args.out.join("report.json");
    crate::write_json(&path, &report)?;
    print_table(&report);
    println!("report: {}", path.display());
    Ok(())
}

fn print_table(report: &serde_json::Value) {
    println!(
        "online in {} ({} scans, {} steps): reference drive, by the version the robot ran",
        report["building"], report["scans"], report["online_steps"]
    );
    println!("{:>8} {:>10} {:>10} {:>12} {:>12}", "version", "taken at s", "mIoU fov", "x-y mean mm", "x-y p95 mm");
    let f = |v: &serde_json::Value| v.as_f64().map_or("-".to_string(), |x| format!("{x:.3}"));
    for row in report["versions"].as_array().into_iter().flatten() {
        let r = &row["reference"];
        println!(
            "{:>8} {:>10} {:>10} {:>12} {:>12}",
            row["version"].as_u64().map_or("start".to_string(), |v| v.to_string()),
            f(&row["taken_at_secs"]),
            f(&r["miou_fov"]),
            f(&r["xy_error_mm"]["mean"]),
            f(&r["xy_error_mm"]["p95"])
        );
    }
    let n = &report["no_segmentation"]["xy_error_mm"];
    println!("no segmentation: x-y mean {} / p95 {} mm", f(&n["mean"]), f(&n["p95"]));
}
