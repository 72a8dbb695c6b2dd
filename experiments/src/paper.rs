//! `planloc paper`: the paper's claims measured at mission length in worlds as hard as real
//! buildings, over several seeds, written to `report.md` beside the paper's own numbers.
//!
//! For every realism level and seed, in `DIR/<level>/seed-<n>/`:
//! - the continual-learning sequence source -> garage -> construction -> office
//!   ([`crate::sequence::run_sequence`]), each building pseudolabelled at the poses a robot
//!   with the pretrained model localises, with replay and (at the first level) finetuning;
//! - an evaluation drive per building, not trained on ([`SimConfig::first_trajectory`]);
//! - Table 1: that drive localised with no segmentation, the pretrained model and the model
//!   self-improved on the building (replay, the stage that learned it);
//! - Table 3: pseudolabel mIoU and coverage at ground-truth poses, with the depth-spread filter
//!   and with SLIC voting switched off in turn;
//! - Table 6 (first level): every task's mIoU after every stage, both strategies, with
//!   average forgetting and backward transfer;
//! - the loop over rounds (first level): in the office, each round localises with the last
//!   round's model, pseudolabels, trains, and is scored on the evaluation drive.
//!
//! Everything is computed here, nothing is copied: a missed target shows in the report as
//! measured.

use crate::sequence::{PosesArg, SequenceArgs, TrainOverrides, run_sequence};
use anyhow::{Context, Result, bail};
use clap::Args;
use planloc_config::{EdgeConfig, PseudolabelConfig, Strategy};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::mission::{FixedModel, MissionReport, Pace, run_mission};
use planloc_edge::pseudolabel::run::{PoseSource, PseudolabelRun, PseudolabelSummary};
use planloc_edge::segmenter::ModelSegmenter;
use planloc_edge::sensors::BagSensors;
use planloc_edge::update::Installed;
use planloc_model::cpu_device;
use planloc_sim::{Realism, SimConfig, Style};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::time::Instant;

/// Measure the paper's claims (its Tables 1, 3 and 6 and the loop over training rounds) in
/// generated buildings at the given realism levels, over several seeds, and write
/// DIR/report.md with tables and plots beside the paper's numbers. The default run is a
/// bench of tens of minutes on 2 cores per seed and level; --quick is a check of a few minutes.
#[derive(Debug, Args)]
pub struct PaperArgs {
    /// Everything goes here: one folder per level and seed (buildings, models, stage
    /// reports), report.md, report.json and the plots, rewritten after every seed. A seed that
    /// an earlier run with the same settings finished is taken from its seed-run.json, not run
    /// again, so a stopped bench goes on where it stopped.
    #[arg(long, default_value = "planloc-paper")]
    out: PathBuf,
    /// Tiny images, 12-scan drives, one epoch per stage, 2 seeds, paper level only: writes
    /// every table in a few minutes, numbers that mean nothing.
    #[arg(long)]
    quick: bool,
    /// Seeds 1..=N of buildings and training (default 5; --quick 2).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=50))]
    seeds: Option<u64>,
    /// Realism levels of Table 1, comma separated; Tables 3 and 6 and the rounds are measured
    /// at the first (default paper,hard; --quick paper).
    #[arg(long, value_delimiter = ',', value_parser = Realism::from_str)]
    realism: Vec<Realism>,
    /// Scans per drive, training and evaluation (default 300: a minute of driving).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(4..=100_000))]
    scans: Option<u64>,
    /// Training rounds in the office (at least 3 in the paper's sense of a loop).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=20))]
    rounds: Option<u64>,
}

/// Sizes and schedules of a run.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Size {
    /// Camera images and network input (multiples of 32).
    image: (usize, usize),
    lidar: (usize, usize),
    scans: usize,
    source_scans: usize,
    pseudolabel_every: usize,
    pretrain_epochs: usize,
    epochs: usize,
    rounds: usize,
}

const FULL: Size = Size {
    image: (64, 96),
    lidar: (16, 512),
    scans: 300,
    source_scans: 40,
    // The paper's every 3rd scan: every 10th left a garage task 35 training and 4 hold-out
    // frames, and its models 2 points of mIoU lower (BENCHMARKS, "frames per round").
    pseudolabel_every: 3,
    pretrain_epochs: 10,
    epochs: 6,
    rounds: 3,
};

const QUICK: Size = Size {
    image: (64, 64),
    lidar: (16, 512),
    scans: 20,
    source_scans: 8,
    pseudolabel_every: 2,
    pretrain_epochs: 1,
    epochs: 1,
    rounds: 3,
};

/// The buildings after the source, in the order learned.
const BUILDINGS: [Style; 3] = [Style::Garage, Style::Construction, Style::Office];

/// One building of the paper's Table 1: (mean, median, std) x-y error in mm for no
/// segmentation, NYU and self-improving, and mIoU (%) for NYU and self-improving.
type PaperRow = (&'static str, [[f64; 3]; 3], [f64; 2]);

const PAPER_TABLE_1: [PaperRow; 3] = [
    ("garage", [[50.0, 41.0, 37.0], [58.0, 41.0, 73.0], [43.0, 35.0, 31.0]], [33.9, 62.8]),
    ("construction", [[488.0, 183.0, 999.0], [126.0, 78.0, 129.0], [104.0, 68.0, 105.0]], [27.6, 48.2]),
    ("office", [[167.0, 168.0, 88.0], [196.0, 145.0, 202.0], [150.0, 138.0, 81.0]], [46.5, 53.9]),
];

/// The paper's pseudolabel mIoU (%, appendix): garage and construction site; none for the office.
const PAPER_PSEUDOLABEL_MIOU: [(&str, Option<f64>); 3] =
    [("garage", Some(68.4)), ("construction", Some(49.5)), ("office", None)];

pub fn run(args: PaperArgs) -> Result<()> {
    let started = Instant::now();
    let mut size = if args.quick { QUICK } else { FULL };
    if let Some(scans) = args.scans {
        size.scans = scans as usize;
    }
    if let Some(rounds) = args.rounds {
        size.rounds = rounds as usize;
    }
    let seeds = args.seeds.unwrap_or(if args.quick { 2 } else { 5 });
    let levels = match (args.realism.is_empty(), args.quick) {
        (false, _) => args.realism.clone(),
        (true, true) => vec![Realism::Paper],
        (true, false) => vec![Realism::Paper, Realism::Hard],
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut report = Report { size, seeds, levels: levels.clone(), runs: Vec::new(), duration_secs: 0.0 };
    for (l, &level) in levels.iter().enumerate() {
        for seed in 1..=seeds {
            let first_level = l == 0;
            // What a finished seed's seed-run.json must match to be taken as it is: only the
            // first level measures Tables 3 and 6 and the rounds.
            let settings = json!({"size": size, "quick": args.quick, "all_tables": first_level});
            tracing::info!("{level}, seed {seed} of {seeds}: {:.0} s so far", started.elapsed().as_secs_f64());
            let dir = args.out.join(level.name()).join(format!("seed-{seed}"));
            let saved = dir.join(SEED_RUN_FILE);
            if let Some(run) = finished_seed(&saved, &settings) {
                tracing::info!("{level}, seed {seed}: taken from {} (same settings)", saved.display());
                report.runs.push(run);
                continue;
            }
            // A seed that fails is a finding: the report names it and why, the others go on.
            match run_seed(&dir, level, seed, &size, args.quick, first_level) {
                Ok(run) => {
                    crate::write_json(&saved, &json!({"settings": settings, "run": run}))?;
                    report.runs.push(run);
                }
                Err(e) => {
                    tracing::warn!("{level}, seed {seed} failed: {e:#}");
                    report.runs.push(SeedRun::failed(level, seed, format!("{e:#}")));
                }
            }
            // The report so far: hours of bench are not lost to a stop before the end.
            report.duration_secs = started.elapsed().as_secs_f64();
            write_report(&args.out, &report)?;
        }
    }
    report.duration_secs = started.elapsed().as_secs_f64();
    let md_path = write_report(&args.out, &report)?;
    println!("{}", report.summary());
    println!("report: {} ({} s)", md_path.display(), report.duration_secs.round());
    Ok(())
}

/// Where a seed's finished measurements are kept, in its folder.
const SEED_RUN_FILE: &str = "seed-run.json";

/// A seed an earlier run finished with the same `settings`; `None` (run it) when there is
/// none, it failed, or it cannot be read.
fn finished_seed(path: &Path, settings: &Value) -> Option<SeedRun> {
    let text = std::fs::read_to_string(path).ok()?;
    let saved: Value = match serde_json::from_str(&text) {
        Ok(saved) => saved,
        Err(e) => {
            tracing::warn!("{}: unreadable ({e}); running the seed again", path.display());
            return None;
        }
    };
    if saved["settings"] != *settings {
        tracing::info!("{}: other settings; running the seed again", path.display());
        return None;
    }
    serde_json::from_value::<SeedRun>(saved["run"].clone()).ok().filter(|run| run.failure.is_none())
}

/// Writes report.json, the plots and report.md of the runs so far; returns report.md's path.
fn write_report(out: &Path, report: &Report) -> Result<PathBuf> {
    crate::write_json(&out.join("report.json"), &report.to_json())?;
    let plots = write_plots(out, report)?;
    let md_path = out.join("report.md");
    std::fs::write(&md_path, report.markdown(&plots)).with_context(|| format!("writing {}", md_path.display()))?;
    Ok(md_path)
}

/// What one seed at one level measured.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct SeedRun {
    level: Realism,
    seed: u64,
    /// Per building: "none", "pretrained", "self_improved" rows.
    table_1: BTreeMap<String, BTreeMap<String, Row>>,
    /// Per building: "default", "no_depth_filter", "no_slic" pseudolabel quality.
    table_3: BTreeMap<String, BTreeMap<String, LabelQuality>>,
    /// Per strategy: after each stage, each task's ground-truth mIoU (inside the FoV).
    table_6: BTreeMap<String, Vec<BTreeMap<String, f64>>>,
    /// mIoU and x-y error on the office's evaluation drive after each round (0: pretrained).
    rounds: Vec<Row>,
    /// Why this seed measured nothing, if it failed.
    failure: Option<String>,
}

impl SeedRun {
    fn failed(level: Realism, seed: u64, why: String) -> SeedRun {
        SeedRun {
            level,
            seed,
            table_1: BTreeMap::new(),
            table_3: BTreeMap::new(),
            table_6: BTreeMap::new(),
            rounds: Vec::new(),
            failure: Some(why),
        }
    }
}

/// A mission's localisation and segmentation.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Row {
    mean_mm: Option<f64>,
    median_mm: Option<f64>,
    std_mm: Option<f64>,
    p95_mm: Option<f64>,
    max_mm: Option<f64>,
    miou_fov: Option<f64>,
    unnoticed_losses: Option<usize>,
}

impl Row {
    fn of(report: &MissionReport) -> Row {
        let e = report.xy_error_mm;
        Row {
            mean_mm: e.map(|s| s.mean),
            median_mm: e.map(|s| s.median),
            std_mm: e.map(|s| s.std),
            p95_mm: e.map(|s| s.p95),
            max_mm: e.map(|s| s.max),
            miou_fov: report.miou_fov,
            unnoticed_losses: report.tracking.unnoticed_losses,
        }
    }
}

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct LabelQuality {
    miou: Option<f64>,
    coverage: Option<f64>,
}

fn run_seed(dir: &Path, level: Realism, seed: u64, size: &Size, quick: bool, first_level: bool) -> Result<SeedRun> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let tasks: Vec<String> = std::iter::once(Style::Source).chain(BUILDINGS).map(|s| s.name().to_owned()).collect();
    let strategies: &[Strategy] =
        if first_level { &[Strategy::Replay, Strategy::Finetune] } else { &[Strategy::Replay] };
    let mut sequences = BTreeMap::new();
    for &strategy in strategies {
        let report = run_sequence(
            &overrides(seed, size, None),
            &sequence_args(dir, tasks.clone(), strategy, size, quick, level),
        )
        .with_context(|| format!("{level} seed {seed}: the {} sequence", strategy.name()))?;
        sequences.insert(strategy.name().to_owned(), report);
    }
    let replay = &sequences["replay"];
    let weights = |stage: usize| -> Result<PathBuf> {
        let stages = replay["stages"].as_array().context("a sequence report has stages")?;
        let path = stages.get(stage).and_then(|s| s["weights"].as_str()).context("a stage without weights")?;
        Ok(PathBuf::from(path))
    };
    let pretrained = weights(0)?;
    let edge = EdgeConfig::default();
    let (mut table_1, mut table_3) = (BTreeMap::new(), BTreeMap::new());
    for (k, style) in BUILDINGS.into_iter().enumerate() {
        let eval = evaluation_drive(dir, style, seed, size, level)?;
        let mut rows = BTreeMap::new();
        rows.insert("none".to_owned(), evaluate(&eval, &edge, None, size)?);
        rows.insert("pretrained".to_owned(), evaluate(&eval, &edge, Some(&pretrained), size)?);
        rows.insert("self_improved".to_owned(), evaluate(&eval, &edge, Some(&weights(k + 1)?), size)?);
        table_1.insert(style.name().to_owned(), rows);
        if first_level {
            table_3.insert(style.name().to_owned(), label_quality(&eval, &edge.pseudolabel)?);
        }
    }
    let mut table_6 = BTreeMap::new();
    if first_level {
        for (name, report) in &sequences {
            table_6.insert(name.clone(), stage_mious(report)?);
        }
    }
    let rounds =
        if first_level { rounds_in_office(dir, seed, size, quick, level, &pretrained, &edge)? } else { Vec::new() };
    Ok(SeedRun { level, seed, table_1, table_3, table_6, rounds, failure: None })
}

fn overrides(seed: u64, size: &Size, init: Option<PathBuf>) -> TrainOverrides {
    TrainOverrides {
        seed: Some(seed),
        size: Some(size.image),
        epochs: Some(size.epochs),
        init,
        every_nth: 1,
        ..TrainOverrides::default()
    }
}

fn sequence_args(
    dir: &Path,
    tasks: Vec<String>,
    strategy: Strategy,
    size: &Size,
    quick: bool,
    level: Realism,
) -> SequenceArgs {
    SequenceArgs {
        sequence: tasks,
        strategy: Some(strategy),
        quick,
        work: Some(dir.join("sequence")),
        poses: Some(PosesArg::LocaliseFromStart),
        pretrain_epochs: Some(size.pretrain_epochs),
        pretrain_lr: None,
        replay_fraction: None,
        image_size: Some(size.image),
        drives: Some(1),
        source_scans: Some(size.source_scans),
        scans: Some(size.scans),
        pseudolabel_every: Some(size.pseudolabel_every),
        edge_config: None,
        realism: Some(level),
        lidar: Some(size.lidar),
    }
}

/// A drive through the sequence's building of `style` that nothing was trained on: drive 1
/// of the same seed and level (the building is the same whatever the drives).
fn evaluation_drive(dir: &Path, style: Style, seed: u64, size: &Size, level: Realism) -> Result<PathBuf> {
    let out = dir.join("evaluation").join(style.name());
    let mut config = SimConfig {
        style,
        seed,
        trajectories: 1,
        first_trajectory: 1,
        frames: size.scans,
        image_height: size.image.0 as u32,
        image_width: size.image.1 as u32,
        realism: level,
        ..SimConfig::default()
    };
    (config.lidar.rings, config.lidar.steps_per_revolution) = size.lidar;
    crate::sequence::generated_building(style, &config, &out)?;
    Ok(out)
}

/// The evaluation drive as a robot runs it: started from its first ground-truth pose (as an
/// operator gives it; generated garages are symmetric) and segmented with `weights`.
fn evaluate(eval: &Path, edge: &EdgeConfig, weights: Option<&Path>, size: &Size) -> Result<Row> {
    let plan = Floorplan::load(&eval.join("floorplan.ply"))?;
    let bag = eval.join("drive-1");
    let sensors = BagSensors::open(&bag, &edge.sensors)?;
    let first = sensors.frames().next().context("an empty evaluation drive")??;
    let truth = first.gt_map_from_lidar.context("an evaluation drive without ground truth")?;
    let mut edge = edge.clone();
    edge.tracking.initial_pose = Some(planloc_edge::localise::tracking::xyz_yaw_of(&truth));
    let model = match weights {
        Some(path) => {
            let model =
                planloc_model::load(path, &cpu_device()).with_context(|| format!("loading {}", path.display()))?;
            let segmenter = ModelSegmenter::new(model, size.image.0, size.image.1);
            Some(Installed { version: None, segmenter: Arc::new(segmenter) })
        }
        None => None,
    };
    let report = run_mission(&plan, &sensors, &edge, Pace::Fastest, &mut FixedModel(model))?;
    Ok(Row::of(&report))
}

/// Pseudolabels of the evaluation drive at its ground-truth poses: as configured, without the
/// depth-spread filter, and without SLIC voting.
fn label_quality(eval: &Path, config: &PseudolabelConfig) -> Result<BTreeMap<String, LabelQuality>> {
    let plan = Floorplan::load(&eval.join("floorplan.ply"))?;
    let sensors = BagSensors::open(&eval.join("drive-1"), &planloc_config::SensorTopics::default())?;
    let variants = [
        ("default", config.clone()),
        ("no_depth_filter", PseudolabelConfig { max_depth_spread_m: 1e9, ..config.clone() }),
        ("no_slic", PseudolabelConfig { superpixel_voting: false, ..config.clone() }),
    ];
    let mut out = BTreeMap::new();
    for (name, variant) in variants {
        let mut summary = PseudolabelSummary::default();
        for frame in PseudolabelRun::new(&plan.index, &sensors, &PoseSource::GroundTruth, &variant) {
            summary.add(&frame?);
        }
        let report = summary.report();
        out.insert(name.to_owned(), LabelQuality { miou: report.pseudolabel_miou, coverage: report.coverage });
    }
    Ok(out)
}

/// Each stage's ground-truth mIoU of every task learned so far (stage 0: the pretrained model
/// on the source).
fn stage_mious(report: &Value) -> Result<Vec<BTreeMap<String, f64>>> {
    let stages = report["stages"].as_array().context("a sequence report has stages")?;
    Ok(stages
        .iter()
        .map(|stage| {
            let seen = stage["miou"].as_object().into_iter().flatten();
            let unseen = stage["miou_unseen"].as_object().into_iter().flatten();
            seen.chain(unseen).filter_map(|(task, m)| Some((task.clone(), m["gt"].as_f64()?))).collect()
        })
        .collect())
}

/// The loop: round r localises the office's training drive with round r-1's model,
/// pseudolabels it there, adapts that model (replaying the source) and is scored on the
/// evaluation drive.
fn rounds_in_office(
    dir: &Path,
    seed: u64,
    size: &Size,
    quick: bool,
    level: Realism,
    pretrained: &Path,
    edge: &EdgeConfig,
) -> Result<Vec<Row>> {
    let eval = evaluation_drive(dir, Style::Office, seed, size, level)?;
    let mut rows = vec![evaluate(&eval, edge, Some(pretrained), size)?];
    let mut model = pretrained.to_path_buf();
    let tasks = vec![Style::Source.name().to_owned(), Style::Office.name().to_owned()];
    for round in 1..=size.rounds {
        let args = sequence_args(&dir.join("rounds"), tasks.clone(), Strategy::Replay, size, quick, level);
        let report = run_sequence(&overrides(seed, size, Some(model.clone())), &args)
            .with_context(|| format!("round {round} in the office"))?;
        let stage = report["stages"][1]["weights"].as_str().context("round without weights")?;
        let kept = dir.join(format!("round-{round}.plnw"));
        std::fs::copy(stage, &kept).with_context(|| format!("keeping {}", kept.display()))?;
        rows.push(evaluate(&eval, edge, Some(&kept), size)?);
        model = kept;
    }
    Ok(rows)
}

// ---- the report ------------------------------------------------------------------------------

struct Report {
    size: Size,
    seeds: u64,
    levels: Vec<Realism>,
    runs: Vec<SeedRun>,
    duration_secs: f64,
}

/// `mean ± std (v1, v2, ...)` with `digits` decimals; `-` for no values.
fn cell(values: &[f64], digits: usize) -> String {
    let Some((mean, std)) = crate::mean_and_std(values) else { return "-".into() };
    let each: Vec<String> = values.iter().map(|v| format!("{v:.digits$}")).collect();
    format!("{mean:.digits$} ± {std:.digits$} ({})", each.join(", "))
}

/// Average forgetting and backward transfer (Avalanche's measures) of one seed's stages: for
/// every task but the last, its mIoU right after it was learned against after the last stage.
fn forgetting(stages: &[BTreeMap<String, f64>], tasks: &[String]) -> Option<(f64, f64)> {
    let last = stages.last()?;
    let drops: Vec<f64> = tasks[..tasks.len() - 1]
        .iter()
        .enumerate()
        .filter_map(|(j, task)| Some(stages.get(j)?.get(task)? - last.get(task)?))
        .collect();
    let (mean, _) = crate::mean_and_std(&drops)?;
    Some((mean, -mean))
}

impl Report {
    fn task_names() -> Vec<String> {
        std::iter::once(Style::Source).chain(BUILDINGS).map(|s| s.name().to_owned()).collect()
    }

    fn runs_at(&self, level: Realism) -> impl Iterator<Item = &SeedRun> {
        self.runs.iter().filter(move |r| r.level == level)
    }

    fn table_1_values(&self, level: Realism, building: &str, method: &str, pick: fn(&Row) -> Option<f64>) -> Vec<f64> {
        self.runs_at(level).filter_map(|r| pick(r.table_1.get(building)?.get(method)?)).collect()
    }

    fn to_json(&self) -> Value {
        json!({"size": self.size, "seeds": self.seeds, "levels": self.levels, "runs": self.runs,
               "duration_secs": self.duration_secs})
    }

    /// The targets of issue 18, each as measured.
    fn targets(&self) -> Vec<String> {
        let mut lines = Vec::new();
        let first = self.levels[0];
        for run in self.runs_at(first) {
            for (building, variants) in &run.table_3 {
                if let Some(m) = variants.get("default").and_then(|q| q.miou) {
                    let ok = (0.55..=0.80).contains(&m);
                    lines.push(format!(
                        "{} pseudolabel mIoU in [0.55, 0.80] ({first}, {building}, seed {}): {m:.3}",
                        mark(ok),
                        run.seed
                    ));
                }
            }
        }
        for level in &self.levels {
            for run in self.runs_at(*level) {
                for (building, rows) in &run.table_1 {
                    let (Some(before), Some(after)) = (
                        rows.get("pretrained").and_then(|r| r.miou_fov),
                        rows.get("self_improved").and_then(|r| r.miou_fov),
                    ) else {
                        continue;
                    };
                    let gain = after / before.max(1e-9) - 1.0;
                    lines.push(format!(
                        "{} mIoU +50 % over pretrained ({level}, {building}, seed {}): {before:.3} -> {after:.3} ({:+.0} %)",
                        mark(gain >= 0.5),
                        run.seed,
                        gain * 100.0
                    ));
                    if building != "garage"
                        && let (Some(b), Some(a)) = (
                            rows.get("pretrained").and_then(|r| r.mean_mm),
                            rows.get("self_improved").and_then(|r| r.mean_mm),
                        )
                    {
                        let drop = 1.0 - a / b.max(1e-9);
                        lines.push(format!(
                            "{} x-y error -10 % ({level}, {building}, seed {}): {b:.1} -> {a:.1} mm ({:+.0} %)",
                            mark(drop >= 0.1),
                            run.seed,
                            -drop * 100.0
                        ));
                    }
                }
            }
        }
        for run in self.runs_at(first) {
            let (Some(replay), Some(finetune)) = (run.table_6.get("replay"), run.table_6.get("finetune")) else {
                continue;
            };
            let (Some(r), Some(f)) = (replay.last(), finetune.last()) else { continue };
            let tasks = Self::task_names();
            for task in &tasks[..tasks.len() - 1] {
                if let (Some(a), Some(b)) = (r.get(task), f.get(task)) {
                    lines.push(format!(
                        "{} replay beats finetuning on {task} ({first}, seed {}): {a:.3} vs {b:.3}",
                        mark(a > b),
                        run.seed
                    ));
                }
            }
        }
        lines
    }

    fn summary(&self) -> String {
        let targets = self.targets();
        let met = targets.iter().filter(|t| t.starts_with("met")).count();
        format!("{met} of {} target checks met (see report.md)", targets.len())
    }

    fn markdown(&self, plots: &[(String, String)]) -> String {
        let mut md = String::new();
        let s = &self.size;
        let _ = writeln!(md, "# planloc paper: the paper's claims in generated buildings\n");
        let _ = writeln!(
            md,
            "{} seed(s) per level, levels {}; drives of {} scans, images {}x{}, LiDAR {}x{}, pseudolabels every {} scans, \
             {} pretraining epochs, {} epochs per stage, {} rounds; {:.0} s. Every cell: mean ± std over seeds \
             (each seed's value). Written by `planloc paper`; report.json has every number.\n",
            self.seeds,
            self.levels.iter().map(|l| l.name()).collect::<Vec<_>>().join(", "),
            s.scans,
            s.image.0,
            s.image.1,
            s.lidar.0,
            s.lidar.1,
            s.pseudolabel_every,
            s.pretrain_epochs,
            s.epochs,
            s.rounds,
            self.duration_secs
        );
        let planned = self.seeds as usize * self.levels.len();
        if self.runs.len() < planned {
            let _ = writeln!(
                md,
                "**Unfinished: {} of {planned} seed runs so far.** Run the same command again to go on.\n",
                self.runs.len()
            );
        }
        let failed: Vec<&SeedRun> = self.runs.iter().filter(|r| r.failure.is_some()).collect();
        if !failed.is_empty() {
            let _ = writeln!(md, "## Seeds that failed (left out of every table)\n");
            for run in failed {
                let _ =
                    writeln!(md, "- {} seed {}: {}", run.level, run.seed, run.failure.as_deref().unwrap_or_default());
            }
            let _ = writeln!(md);
        }
        let _ = writeln!(md, "## Targets (issue 18), as measured\n");
        for line in self.targets() {
            let _ = writeln!(md, "- {line}");
        }
        let _ = writeln!(md, "\n## Table 1: deployment in a new building (evaluation drive, not trained on)\n");
        let _ = writeln!(
            md,
            "x-y error in mm; unnoticed scans: more than 0.3 m off and not flagged by the robot; mIoU inside the LiDAR's \
             field of view. Paper: its Table 1 (mean / median / std, % mIoU).\n"
        );
        let _ = writeln!(
            md,
            "| level | building | method | mean | median | std | p95 | max | unnoticed scans | mIoU FoV | paper |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|");
        for &level in &self.levels {
            for (name, paper_err, paper_miou) in &PAPER_TABLE_1 {
                for (m, method) in ["none", "pretrained", "self_improved"].into_iter().enumerate() {
                    let v = |pick: fn(&Row) -> Option<f64>| self.table_1_values(level, name, method, pick);
                    let paper = match m {
                        0 => format!("{:.0} / {:.0} / {:.0}", paper_err[0][0], paper_err[0][1], paper_err[0][2]),
                        _ => format!(
                            "{:.0} / {:.0} / {:.0}, {:.1} %",
                            paper_err[m][0],
                            paper_err[m][1],
                            paper_err[m][2],
                            paper_miou[m - 1]
                        ),
                    };
                    let _ = writeln!(
                        md,
                        "| {level} | {name} | {method} | {} | {} | {} | {} | {} | {} | {} | {paper} |",
                        cell(&v(|r| r.mean_mm), 1),
                        cell(&v(|r| r.median_mm), 1),
                        cell(&v(|r| r.std_mm), 1),
                        cell(&v(|r| r.p95_mm), 1),
                        cell(&v(|r| r.max_mm), 1),
                        // The worst failure: scans over 0.3 m off that the robot did not flag.
                        cell(&v(|r| r.unnoticed_losses.map(|n| n as f64)), 0),
                        if m == 0 { "-".into() } else { cell(&v(|r| r.miou_fov), 3) },
                    );
                }
            }
        }
        let first = self.levels[0];
        let _ = writeln!(md, "\n## Table 3: pseudolabels against ground truth ({first}, ground-truth poses)\n");
        let _ = writeln!(md, "mIoU over labelled pixels; coverage: labelled share of the LiDAR's field of view.\n");
        let _ = writeln!(md, "| building | variant | mIoU | coverage | paper mIoU |");
        let _ = writeln!(md, "|---|---|---|---|---|");
        for (name, paper) in PAPER_PSEUDOLABEL_MIOU {
            for variant in ["default", "no_depth_filter", "no_slic"] {
                let pick = |f: fn(&LabelQuality) -> Option<f64>| -> Vec<f64> {
                    self.runs_at(first).filter_map(|r| f(r.table_3.get(name)?.get(variant)?)).collect()
                };
                let paper = match (variant, paper) {
                    ("default", Some(p)) => format!("{p:.1} %"),
                    _ => "-".into(),
                };
                let _ = writeln!(
                    md,
                    "| {name} | {variant} | {} | {} | {paper} |",
                    cell(&pick(|q| q.miou), 3),
                    cell(&pick(|q| q.coverage), 3)
                );
            }
        }
        let tasks = Self::task_names();
        let _ = writeln!(md, "\n## Table 6: forgetting ({first}; ground-truth mIoU inside the FoV after each stage)\n");
        for strategy in ["replay", "finetune"] {
            let _ = writeln!(md, "| strategy | after | {} |", tasks.join(" | "));
            let _ = writeln!(md, "|---|---|{}", "---|".repeat(tasks.len()));
            for (stage, after) in tasks.iter().enumerate() {
                let cells: Vec<String> = tasks
                    .iter()
                    .map(|task| {
                        let values: Vec<f64> = self
                            .runs_at(first)
                            .filter_map(|r| r.table_6.get(strategy)?.get(stage)?.get(task).copied())
                            .collect();
                        cell(&values, 3)
                    })
                    .collect();
                let _ = writeln!(md, "| {strategy} | {after} | {} |", cells.join(" | "));
            }
            let measures: Vec<(f64, f64)> =
                self.runs_at(first).filter_map(|r| forgetting(r.table_6.get(strategy)?, &tasks)).collect();
            let forgetting_values: Vec<f64> = measures.iter().map(|m| m.0).collect();
            let bwt_values: Vec<f64> = measures.iter().map(|m| m.1).collect();
            let _ = writeln!(
                md,
                "\n{strategy}: average forgetting {}, backward transfer {}.\n",
                cell(&forgetting_values, 3),
                cell(&bwt_values, 3)
            );
        }
        let _ = writeln!(md, "## The loop over rounds ({first}, office, evaluation drive)\n");
        let _ = writeln!(md, "| round | mIoU FoV | x-y mean (mm) | x-y p95 (mm) | unnoticed losses |");
        let _ = writeln!(md, "|---|---|---|---|---|");
        for round in 0..=self.size.rounds {
            let pick = |f: fn(&Row) -> Option<f64>| -> Vec<f64> {
                self.runs_at(first).filter_map(|r| f(r.rounds.get(round)?)).collect()
            };
            let label = if round == 0 { "0 (pretrained)".to_owned() } else { round.to_string() };
            let _ = writeln!(
                md,
                "| {label} | {} | {} | {} | {} |",
                cell(&pick(|r| r.miou_fov), 3),
                cell(&pick(|r| r.mean_mm), 1),
                cell(&pick(|r| r.p95_mm), 1),
                cell(&pick(|r| r.unnoticed_losses.map(|n| n as f64)), 0)
            );
        }
        let _ = writeln!(md, "\n## Plots\n");
        for (title, file) in plots {
            let _ = writeln!(md, "![{title}]({file})\n");
        }
        md
    }
}

fn mark(ok: bool) -> &'static str {
    if ok { "met" } else { "MISSED" }
}

/// The plots of the report: per level, mIoU and x-y error per building and method; the
/// rounds. Returns (title, file name) pairs.
fn write_plots(out: &Path, report: &Report) -> Result<Vec<(String, String)>> {
    let mut plots = Vec::new();
    for &level in &report.levels {
        let groups: Vec<String> = BUILDINGS.iter().map(|b| b.name().to_owned()).collect();
        let methods = ["none", "pretrained", "self_improved"];
        let series = |pick: fn(&Row) -> Option<f64>, methods: &[&str]| -> Vec<(String, Vec<Vec<f64>>)> {
            methods
                .iter()
                .map(|m| {
                    let values = groups.iter().map(|b| report.table_1_values(level, b, m, pick)).collect();
                    ((*m).to_owned(), values)
                })
                .collect()
        };
        let file = format!("table1-miou-{level}.png");
        crate::plot::write_bars(
            &out.join(&file),
            &format!("mIoU inside the LiDAR's field of view ({level})"),
            ("building", "mIoU"),
            &groups,
            &series(|r| r.miou_fov, &methods[1..]),
        )?;
        plots.push((format!("Table 1 mIoU, {level}"), file));
        let file = format!("table1-error-{level}.png");
        crate::plot::write_bars(
            &out.join(&file),
            &format!("mean x-y error on the evaluation drive ({level})"),
            ("building", "x-y error [mm]"),
            &groups,
            &series(|r| r.mean_mm, &methods),
        )?;
        plots.push((format!("Table 1 x-y error, {level}"), file));
    }
    let first = report.levels[0];
    let rounds: Vec<String> = (0..=report.size.rounds).map(|r| r.to_string()).collect();
    let per_round = |pick: fn(&Row) -> Option<f64>| -> Vec<Vec<f64>> {
        (0..=report.size.rounds)
            .map(|round| report.runs_at(first).filter_map(|r| pick(r.rounds.get(round)?)).collect())
            .collect()
    };
    let file = "rounds-miou.png".to_owned();
    crate::plot::write_bars(
        &out.join(&file),
        &format!("office, {first}: mIoU after each training round (0: pretrained)"),
        ("round", "mIoU inside the FoV"),
        &rounds,
        &[("mIoU".to_owned(), per_round(|r| r.miou_fov))],
    )?;
    plots.push(("The loop over rounds: mIoU".to_owned(), file));
    let file = "rounds-error.png".to_owned();
    crate::plot::write_bars(
        &out.join(&file),
        &format!("office, {first}: x-y error after each training round (0: pretrained)"),
        ("round", "x-y error [mm]"),
        &rounds,
        &[("mean".to_owned(), per_round(|r| r.mean_mm)), ("p95".to_owned(), per_round(|r| r.p95_mm))],
    )?;
    plots.push(("The loop over rounds: x-y error".to_owned(), file));
    if report.runs.iter().all(|r| r.failure.is_some()) {
        bail!(
            "every seed failed: {}",
            report.runs.iter().filter_map(|r| r.failure.as_deref()).collect::<Vec<_>>().join("; ")
        );
    }
    Ok(plots)
}
