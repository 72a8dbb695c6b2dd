//! `planloc train --sequence`: the paper's forgetting experiment (section 4, "Transfer into
//! multiple environments", and the appendix's cross-domain forgetting table).
//!
//! The first task is the pretraining set, trained on its ground truth; each next task is a
//! building the model adapts to on its pseudolabels with one continual-learning strategy
//! ([`planloc_cloud::run_stage`]). After every stage the model is scored on the hold-out frames
//! of every task: mIoU against the pseudolabels and against the ground truth (inside the LiDAR's
//! field of view where the frames have one, as the paper evaluates). Each task's hold-out is
//! drawn once, seeded, and is the same for every stage and every strategy.
//!
//! Buildings given by style name are generated in the working folder ([`planloc_sim::simulate`])
//! and pseudolabelled in-process by the edge pipeline ([`PseudolabelRun`]), at the scans'
//! ground-truth poses or at poses localised with the pretrained model. The pretrained model is
//! kept in the working folder under a digest of its data and settings, so a second run with
//! another strategy starts from the very same weights.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Isometry3;
use planloc_cloud::{StageData, StageEpoch, TaskSamples, adaptation_config, memory_for_strategy, run_stage};
use planloc_config::{CloudConfig, ContinualConfig, EdgeConfig, Strategy, TrainingConfig};
use planloc_data::{DatasetKind, LabelChoice, ReadOptions, read_dataset};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::tracking::TrackingState;
use planloc_edge::localise::{InitialPose, LocaliseOptions, Segmentation, localise_bag};
use planloc_edge::pseudolabel::run::{PoseSource, PseudolabelRun, PseudolabelSummary};
use planloc_edge::segmenter::ModelSegmenter;
use planloc_edge::sensors::BagSensors;
use planloc_model::{
    FastScnn, FastScnnConfig, Sample, TrainConfig, cpu_device, evaluate_regions, holdout_split, no_extra_loss,
    resize_labels_nearest, resize_rgb_bilinear,
};
use planloc_sim::{Realism, SimConfig, Style, WorldInfo};
use serde::Serialize;
use serde_json::json;

use crate::{parse_size, save_atomic, write_json};

/// Where the scans of a building were when it is pseudolabelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PosesArg {
    /// The bags' ground-truth poses.
    GroundTruth,
    /// Localise each bag first (point-to-plane ICP on the points the pretrained model calls
    /// background), as a robot deployed with the pretrained model would, finding its start by
    /// searching the plan.
    Localise,
    /// As `localise`, from the drive's first ground-truth pose given as an operator gives it
    /// (generated garages are symmetric: a search can stay ambiguous there).
    LocaliseFromStart,
}

/// The `--sequence` flags of `planloc train` (the shared ones, --size, --epochs, --lr, --seed,
/// --batch-size, --patience, --validation-fraction, --no-augment, --init, --out, --json and
/// --config, are `planloc train`'s).
#[derive(Debug, Args)]
pub struct SequenceArgs {
    /// Continual learning over buildings, instead of --data: the tasks in order, comma
    /// separated, e.g. `source,garage,office`. The first is the pretraining set, trained on its
    /// ground truth; the model then adapts to each next building on its pseudolabels with
    /// --strategy, and after every stage it is scored on the hold-out frames of every task (the
    /// paper's forgetting table, printed and written to --json). A task is a building style
    /// (source, garage, construction, office: generated in --work at the preset's size) or a
    /// path: a `planloc sim` folder (pseudolabelled here, from its bags), a `planloc
    /// pseudolabel` folder (its pseudolabels, and its gt/ for the ground-truth column), or, for
    /// the first task, any labelled set --data reads. Write ./garage for a folder named like a
    /// style.
    #[arg(long, value_delimiter = ',', value_name = "TASK,TASK,...")]
    pub sequence: Vec<String>,
    /// Continual-learning strategy of the stages after pretraining: finetune, replay,
    /// replay-ratio, output-distillation, feature-distillation or ewc (default: the --config's
    /// continual.strategy, replay).
    #[arg(long, value_parser = Strategy::from_str, conflicts_with = "data")]
    pub strategy: Option<Strategy>,
    /// A small run of a few minutes on 2 cores: 64x96 images, short drives, few epochs.
    #[arg(long, conflicts_with = "data")]
    pub quick: bool,
    /// Working folder: generated buildings, the pretrained model (a later run with the same
    /// source and settings, e.g. with another --strategy, starts from it) and every stage's
    /// weights (`<strategy>/stage-N.plnw`).
    #[arg(long, value_name = "DIR", conflicts_with = "data")]
    pub work: Option<PathBuf>,
    /// Poses at which sim buildings are pseudolabelled.
    #[arg(long, value_enum, conflicts_with = "data")]
    pub poses: Option<PosesArg>,
    /// Most epochs of pretraining on the first task (default: the preset's; --epochs sets
    /// those of the adaptation stages).
    #[arg(long, value_name = "N", conflicts_with = "data")]
    pub pretrain_epochs: Option<usize>,
    /// Learning rate of pretraining (default: the preset's; --lr sets the adaptation rate).
    #[arg(long, value_name = "LR", conflicts_with = "data")]
    pub pretrain_lr: Option<f64>,
    /// Replay: share of each past task's training frames in its memory buffer (default: the
    /// --config's continual.replay_fraction, 0.1 as in the paper).
    #[arg(long, value_name = "SHARE", conflicts_with = "data")]
    pub replay_fraction: Option<f64>,
    /// Generated buildings: camera image size HEIGHTxWIDTH (default: the network size).
    #[arg(long, value_parser = parse_size, value_name = "HxW", conflicts_with = "data")]
    pub image_size: Option<(usize, usize)>,
    /// Generated buildings: drives (trajectories) per building.
    #[arg(long, value_name = "N", conflicts_with = "data")]
    pub drives: Option<usize>,
    /// Generated buildings: LiDAR scans per drive of the first task.
    #[arg(long, value_name = "N", conflicts_with = "data")]
    pub source_scans: Option<usize>,
    /// Generated buildings: LiDAR scans per drive of the other tasks.
    #[arg(long, value_name = "N", conflicts_with = "data")]
    pub scans: Option<usize>,
    /// Pseudolabel every N-th scan (default: the preset's; the paper labels every 3rd).
    #[arg(long, value_name = "N", conflicts_with = "data")]
    pub pseudolabel_every: Option<usize>,
    /// Robot config whose [pseudolabel], [icp] and [sensors] sections are used (default: the
    /// paper's values).
    #[arg(long, value_name = "FILE", conflicts_with = "data")]
    pub edge_config: Option<PathBuf>,
    /// Generated buildings: realism level, easy, paper or hard (see `planloc sim --help`;
    /// default easy, the worlds the sequence's figures in BENCHMARKS.md were measured in).
    #[arg(long, value_parser = Realism::from_str, conflicts_with = "data")]
    pub realism: Option<Realism>,
    /// Generated buildings: LiDAR rings and steps per revolution, RINGSxSTEPS (default: the
    /// preset's).
    #[arg(long, value_parser = parse_lidar, value_name = "RINGSxSTEPS", conflicts_with = "data")]
    pub lidar: Option<(usize, usize)>,
}

fn parse_lidar(s: &str) -> Result<(usize, usize), String> {
    let (rings, steps) = s.split_once('x').ok_or_else(|| format!("{s:?} is not RINGSxSTEPS, e.g. 16x1024"))?;
    let parse = |v: &str| v.trim().parse::<usize>().map_err(|_| format!("{v:?} in {s:?} is not a whole number"));
    let (rings, steps) = (parse(rings)?, parse(steps)?);
    if !(1..=512).contains(&rings) || !(1..=16384).contains(&steps) {
        return Err(format!("{s:?}: between 1x1 and 512x16384"));
    }
    Ok((rings, steps))
}

/// The flags of `planloc train` that a sequence shares with plain training: each `None` (or
/// empty) keeps the preset's or the config's value.
#[derive(Debug, Clone, Default)]
pub struct TrainOverrides {
    /// Cloud config: its [training] and [continual] sections.
    pub config: Option<PathBuf>,
    /// Network input (height, width).
    pub size: Option<(usize, usize)>,
    pub epochs: Option<usize>,
    pub batch_size: Option<usize>,
    pub lr: Option<f64>,
    pub seed: Option<u64>,
    pub patience: Option<usize>,
    pub validation_fraction: Option<f64>,
    pub no_augment: bool,
    /// Keep every n-th frame of the datasets read from disk.
    pub every_nth: u64,
    /// NYU folders: class names that are background besides wall, floor and ceiling.
    pub background_class: Vec<String>,
    /// Start from these weights instead of pretraining on the first task.
    pub init: Option<PathBuf>,
    /// Write the last stage's weights here.
    pub out: Option<PathBuf>,
    /// Write the report here.
    pub json: Option<PathBuf>,
}

/// The sizes and schedule of a run: `--quick` or the default, each flag overriding its part.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct Preset {
    /// Camera images of generated buildings.
    image: (usize, usize),
    /// Network input.
    network: (usize, usize),
    /// LiDAR rings x steps of generated buildings.
    lidar: (usize, usize),
    drives: usize,
    source_scans: usize,
    scans: usize,
    pseudolabel_every: usize,
    pretrain_epochs: usize,
    pretrain_lr: f64,
    epochs: usize,
    lr: f64,
    /// Early-stopping patience, pretraining and stages.
    patience: usize,
    validation_fraction: f64,
}

/// A few minutes on 2 cores: about 1.5 minutes for the first strategy, under 1 for each next.
const QUICK: Preset = Preset {
    image: (64, 96),
    network: (64, 96),
    lidar: (16, 360),
    drives: 1,
    source_scans: 30,
    scans: 24,
    pseudolabel_every: 1,
    pretrain_epochs: 8,
    pretrain_lr: 3e-3,
    epochs: 5,
    lr: 5e-4,
    patience: 100,
    validation_fraction: 0.2,
};

/// The default: larger images, two drives per building, longer schedules; about 11 minutes for
/// the first strategy on 2 busy cores (7 of them pretraining, which the next strategy reuses)
/// and 4 for each next one.
const FULL: Preset = Preset {
    image: (96, 128),
    network: (96, 128),
    lidar: (16, 1024),
    drives: 2,
    source_scans: 40,
    scans: 40,
    pseudolabel_every: 2,
    pretrain_epochs: 25,
    pretrain_lr: 2e-3,
    epochs: 12,
    lr: 3e-4,
    patience: 8,
    validation_fraction: 0.1,
};

impl Preset {
    fn with_flags(mut self, args: &SequenceArgs, train: &TrainOverrides) -> Preset {
        if let Some(size) = train.size {
            self.network = size;
            self.image = size;
        }
        self.image = args.image_size.unwrap_or(self.image);
        self.drives = args.drives.unwrap_or(self.drives);
        self.lidar = args.lidar.unwrap_or(self.lidar);
        self.source_scans = args.source_scans.unwrap_or(self.source_scans);
        self.scans = args.scans.unwrap_or(self.scans);
        self.pseudolabel_every = args.pseudolabel_every.unwrap_or(self.pseudolabel_every);
        self.pretrain_epochs = args.pretrain_epochs.unwrap_or(self.pretrain_epochs);
        self.pretrain_lr = args.pretrain_lr.unwrap_or(self.pretrain_lr);
        self.epochs = train.epochs.unwrap_or(self.epochs);
        self.lr = train.lr.unwrap_or(self.lr);
        self.patience = train.patience.unwrap_or(self.patience);
        self.validation_fraction = train.validation_fraction.unwrap_or(self.validation_fraction);
        self
    }
}

/// One task as given on the command line.
#[derive(Debug, Clone, PartialEq)]
enum TaskSpec {
    Style(Style),
    Path(PathBuf),
}

impl TaskSpec {
    /// A building style name is a style; anything else must be an existing path.
    fn parse(item: &str) -> Result<TaskSpec> {
        let item = item.trim();
        if item.is_empty() {
            bail!("--sequence has an empty task (two commas in a row?)");
        }
        if let Ok(style) = item.parse::<Style>() {
            return Ok(TaskSpec::Style(style));
        }
        let path = PathBuf::from(item);
        if !path.exists() {
            bail!(
                "--sequence task {item:?} is neither a building style (source, garage, construction, office) \
                 nor an existing folder"
            );
        }
        Ok(TaskSpec::Path(path))
    }

    fn name(&self) -> String {
        match self {
            TaskSpec::Style(style) => style.name().to_owned(),
            TaskSpec::Path(path) => path
                .canonicalize()
                .ok()
                .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                .unwrap_or_else(|| path.display().to_string()),
        }
    }
}

/// The frames of one task: training frames and the fixed hold-out, with pseudolabels and
/// ground truth.
struct Task {
    name: String,
    /// What it was read from, for the report.
    info: serde_json::Value,
    /// The frames trained on: ground truth for the first task, pseudolabels for the others.
    train: Vec<Sample>,
    /// The hold-out with the labels trained on (the first task: ground truth).
    holdout: Vec<Sample>,
    /// The hold-out against ground truth, with field-of-view masks where known; `None` when
    /// the task has no ground truth.
    holdout_gt: Option<Vec<Sample>>,
    holdout_fov: Vec<Option<Vec<bool>>>,
    /// Whether `holdout` is pseudolabels (false for the first task).
    pseudo: bool,
}

/// One labelled frame before the split.
struct Frame {
    /// Labels trained on (pseudolabels, or ground truth for the source).
    labelled: Sample,
    gt: Option<Sample>,
    fov: Option<Vec<bool>>,
}

impl Task {
    /// Splits `frames` into training frames and the hold-out `holdout_split(len, fraction, seed)`.
    fn from_frames(
        name: String,
        info: serde_json::Value,
        frames: Vec<Frame>,
        pseudo: bool,
        fraction: f64,
        seed: u64,
    ) -> Result<Task> {
        if frames.len() < 2 {
            bail!(
                "task {name}: {} labelled frame(s), a task needs at least 2 (one to train on, one held out)",
                frames.len()
            );
        }
        let (train_idx, holdout_idx) = holdout_split(frames.len(), fraction, seed);
        let has_gt = frames.iter().all(|f| f.gt.is_some());
        let mut frames: Vec<Option<Frame>> = frames.into_iter().map(Some).collect();
        let mut take = |i: usize| frames[i].take().expect("invariant: split indices are distinct");
        let train = train_idx.iter().map(|&i| take(i).labelled).collect();
        let (mut holdout, mut holdout_gt, mut holdout_fov) = (Vec::new(), Vec::new(), Vec::new());
        for &i in &holdout_idx {
            let frame = take(i);
            holdout.push(frame.labelled);
            if let Some(gt) = frame.gt {
                holdout_gt.push(gt);
            }
            holdout_fov.push(frame.fov);
        }
        Ok(Task { name, info, train, holdout, holdout_gt: has_gt.then_some(holdout_gt), holdout_fov, pseudo })
    }
}

/// mIoU of one task after one stage (fractions, 0..1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TaskMiou {
    /// Against ground truth: inside the LiDAR's field of view where the frames have one (the
    /// paper's measure), over the whole image otherwise.
    pub gt: Option<f64>,
    /// Against the pseudolabels, over their labelled pixels; `None` for the first task (it has
    /// ground truth only).
    pub pseudo: Option<f64>,
    /// Against ground truth over the whole image.
    pub gt_full: Option<f64>,
}

fn evaluate_task(model: &FastScnn, task: &Task, batch_size: usize) -> Result<TaskMiou> {
    let pseudo = if task.pseudo {
        evaluate_regions(model, &task.holdout, &[], batch_size)
            .with_context(|| format!("evaluating on {}'s pseudolabels", task.name))?
            .full
            .miou()
    } else {
        None
    };
    let (gt, gt_full) = match &task.holdout_gt {
        Some(gt) => {
            let fov: Vec<Option<&[bool]>> = task.holdout_fov.iter().map(|f| f.as_deref()).collect();
            let evaluation = evaluate_regions(model, gt, &fov, batch_size)
                .with_context(|| format!("evaluating on {}'s ground truth", task.name))?;
            let full = evaluation.full.miou();
            let fov_miou = if evaluation.fov_frames > 0 { evaluation.fov.miou() } else { full };
            (fov_miou, full)
        }
        None => (None, None),
    };
    Ok(TaskMiou { gt, pseudo, gt_full })
}

/// FNV-1a, 64 bit: a stable digest for cache keys and per-task seeds.
fn fnv1a(hash: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(hash, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01B3))
}
const FNV_OFFSET: u64 = 0xCBF2_9CE4_8422_2325;

fn bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(&format!("{what:<32} [{{bar:25}}] {{pos}}/{{len}} {{elapsed}} {{msg}}"))
            .expect("invariant: valid template")
            .progress_chars("=> "),
    );
    bar
}

/// Generates a building of `style` in `dir`, or reuses the one there if it was made with the
/// same configuration.
pub(crate) fn generated_building(style: Style, config: &SimConfig, dir: &Path) -> Result<WorldInfo> {
    let world_path = dir.join(planloc_data::sim::WORLD_FILE);
    if let Ok(text) = std::fs::read_to_string(&world_path)
        && let Ok(world) = serde_json::from_str::<WorldInfo>(&text)
        && serde_json::to_value(&world.config).ok() == serde_json::to_value(config).ok()
    {
        tracing::info!("{}: using the building generated by an earlier run", dir.display());
        return Ok(world);
    }
    let mut partial = dir.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    for stale in [dir, partial.as_path()] {
        if stale.exists() {
            std::fs::remove_dir_all(stale).with_context(|| format!("clearing {}", stale.display()))?;
        }
    }
    let progress = bar((config.frames * config.trajectories) as u64, &format!("simulating {}", style.name()));
    let world = planloc_sim::simulate(config, &partial, &|done, _| progress.set_position(done as u64))
        .with_context(|| format!("simulating a {} building in {}", style.name(), partial.display()))?;
    progress.finish_and_clear();
    std::fs::rename(&partial, dir).with_context(|| format!("renaming {} to {}", partial.display(), dir.display()))?;
    Ok(world)
}

fn sim_config(style: Style, seed: u64, preset: &Preset, scans: usize, realism: Realism) -> SimConfig {
    let mut config = SimConfig {
        style,
        seed,
        trajectories: preset.drives,
        frames: scans,
        image_height: preset.image.0 as u32,
        image_width: preset.image.1 as u32,
        realism,
        ..SimConfig::default()
    };
    config.lidar.rings = preset.lidar.0;
    config.lidar.steps_per_revolution = preset.lidar.1;
    config
}

/// Where a task's frames come from once buildings are generated.
enum Source {
    /// A sim folder to pseudolabel (generated or given).
    Sim { dir: PathBuf, world: Box<WorldInfo>, generated: bool },
    /// Any dataset `read_dataset` reads.
    Dataset { path: PathBuf },
}

fn resolve(spec: &TaskSpec, first: bool, seed: u64, preset: &Preset, work: &Path, realism: Realism) -> Result<Source> {
    match spec {
        TaskSpec::Style(style) => {
            let scans = if first { preset.source_scans } else { preset.scans };
            let config = sim_config(*style, seed, preset, scans, realism);
            let (h, w) = preset.image;
            let dir = work.join("buildings").join(format!(
                "{}-{realism}-seed{seed}-{h}x{w}-{}x{}-lidar{}x{}",
                style.name(),
                preset.drives,
                scans,
                preset.lidar.0,
                preset.lidar.1
            ));
            let world = generated_building(*style, &config, &dir)?;
            Ok(Source::Sim { dir, world: Box::new(world), generated: true })
        }
        TaskSpec::Path(path) => {
            let kind = DatasetKind::detect(path).with_context(|| format!("--sequence task {}", path.display()))?;
            if kind == DatasetKind::SimFolder && !first {
                let world_path = path.join(planloc_data::sim::WORLD_FILE);
                let text = std::fs::read_to_string(&world_path)
                    .with_context(|| format!("reading {}", world_path.display()))?;
                let world: WorldInfo = serde_json::from_str(&text)
                    .with_context(|| format!("{} is not a planloc sim world.json", world_path.display()))?;
                return Ok(Source::Sim { dir: path.clone(), world: Box::new(world), generated: false });
            }
            if !first && kind != DatasetKind::Pseudolabels {
                bail!(
                    "--sequence task {}: a {} folder has no pseudolabels to adapt to; give a `planloc sim` \
                     folder (pseudolabelled here) or a `planloc pseudolabel` folder",
                    path.display(),
                    kind.name()
                );
            }
            Ok(Source::Dataset { path: path.clone() })
        }
    }
}

/// The first task's frames with their ground truth.
fn read_source(
    source: &Source,
    size: (usize, usize),
    train: &TrainOverrides,
) -> Result<(Vec<Frame>, serde_json::Value)> {
    let (path, generated) = match source {
        Source::Sim { dir, generated, .. } => (dir.as_path(), *generated),
        Source::Dataset { path, .. } => (path.as_path(), false),
    };
    let options = ReadOptions {
        size: Some(size),
        every_nth: train.every_nth as usize,
        labels: LabelChoice::GroundTruth,
        extra_background_classes: train.background_class.clone(),
    };
    let dataset = read_dataset(path, &options).with_context(|| format!("reading {}", path.display()))?;
    let info = json!({
        "path": dataset.path, "kind": dataset.kind, "generated": generated, "dataset": dataset.name,
        "floorplan_id": dataset.floorplan_id, "labels": "ground-truth", "frames": dataset.frames.len(),
    });
    let frames = dataset
        .frames
        .into_iter()
        .map(|f| Frame { labelled: f.sample.clone(), gt: Some(f.sample), fov: f.fov })
        .collect();
    Ok((frames, info))
}

/// A pseudolabel folder's frames: pseudolabels, and ground truth where every frame has it.
fn read_pseudolabel_folder(
    path: &Path,
    size: (usize, usize),
    train: &TrainOverrides,
) -> Result<(Vec<Frame>, serde_json::Value)> {
    let options = |labels| ReadOptions {
        size: Some(size),
        every_nth: train.every_nth as usize,
        labels,
        extra_background_classes: Vec::new(),
    };
    let pseudo =
        read_dataset(path, &options(LabelChoice::Pseudo)).with_context(|| format!("reading {}", path.display()))?;
    let gt = read_dataset(path, &options(LabelChoice::GroundTruthIfPresent))
        .with_context(|| format!("reading {}", path.display()))?;
    let has_gt = gt.labels == planloc_data::LabelKind::GroundTruth;
    let info = json!({
        "path": pseudo.path, "kind": pseudo.kind, "generated": false, "dataset": pseudo.name,
        "floorplan_id": pseudo.floorplan_id, "frames": pseudo.frames.len(), "ground_truth": has_gt,
    });
    let frames = pseudo
        .frames
        .into_iter()
        .zip(gt.frames)
        .map(|(p, g)| Frame { labelled: p.sample, gt: has_gt.then_some(g.sample), fov: p.fov })
        .collect();
    Ok((frames, info))
}

/// Pseudolabels every drive of a sim folder with the edge pipeline, in memory, at the network size.
/// How sim buildings are pseudolabelled.
struct Labelling<'a> {
    /// Pseudolabel, ICP and sensor parameters.
    edge: &'a EdgeConfig,
    poses: PosesArg,
    /// The segmentation ICP uses with [`PosesArg::Localise`] (none: every point).
    segmenter: Option<&'a Arc<ModelSegmenter>>,
    /// Network input size the frames are resized to.
    size: (usize, usize),
    /// Where the poses a robot trusted on each drive are kept for a later run, and a digest of
    /// the segmenter's weights ([`trusted_poses_file`]).
    poses_cache: Option<(&'a Path, u64)>,
}

/// The file of the poses a robot trusted on `bag` with these settings. Localising a 300-scan
/// drive of a paper world with a weak network takes minutes, and the paper bench localises each
/// building with the same pretrained model in both strategies' sequences; localisation is
/// deterministic, so the second reads what the first found. The key holds planloc's version,
/// the weights, what localisation reads of the edge configuration (ICP, tracking, sensors: not
/// the pseudolabels', so a run that labels other scans reads the same poses), how the poses
/// are found, and each bag file's name, length and modification time (a building generated
/// again is localised again).
fn trusted_poses_file(
    work: &Path,
    name: &str,
    bag: &Path,
    weights_digest: u64,
    labelling: &Labelling<'_>,
) -> Result<PathBuf> {
    let settings = json!({
        "version": env!("CARGO_PKG_VERSION"), "icp": labelling.edge.icp, "tracking": labelling.edge.tracking,
        "sensors": labelling.edge.sensors, "poses": labelling.poses, "size": labelling.size, "weights": weights_digest,
    });
    let mut digest = fnv1a(FNV_OFFSET, settings.to_string().as_bytes());
    let mut files: Vec<_> = std::fs::read_dir(bag)
        .with_context(|| format!("reading {}", bag.display()))?
        .collect::<std::io::Result<_>>()
        .with_context(|| format!("reading {}", bag.display()))?;
    files.sort_by_key(|entry| entry.file_name());
    for entry in files {
        let meta = entry.metadata().with_context(|| format!("reading {}", entry.path().display()))?;
        let modified = meta.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
        digest = fnv1a(digest, entry.file_name().as_encoded_bytes());
        digest = fnv1a(digest, &meta.len().to_le_bytes());
        digest = fnv1a(digest, &modified.map_or(0, |d| d.as_nanos()).to_le_bytes());
    }
    let drive = bag.file_name().map_or("drive".into(), |n| n.to_string_lossy().into_owned());
    Ok(work.join("poses").join(format!("{name}-{drive}-{digest:016x}.json")))
}

/// What [`trusted_poses_file`] holds: the poses a robot trusted (scan index -> map_from_lidar)
/// and its localisation report.
#[derive(Serialize, serde::Deserialize)]
struct TrustedPoses {
    trusted: BTreeMap<usize, Isometry3<f64>>,
    report: serde_json::Value,
}

/// The poses kept in `path`; `None` (localise again) when there is none, or it cannot be read
/// or holds a pose that is not a finite rigid transform.
fn read_trusted_poses(path: &Path) -> Option<TrustedPoses> {
    let text = std::fs::read_to_string(path).ok()?;
    let kept: TrustedPoses = serde_json::from_str(&text)
        .map_err(|e| tracing::warn!("{}: unreadable ({e}); localising again", path.display()))
        .ok()?;
    let rigid = |pose: &Isometry3<f64>| {
        pose.translation.vector.iter().all(|x| x.is_finite()) && (pose.rotation.norm() - 1.0).abs() < 1e-9
    };
    if !kept.trusted.values().all(rigid) {
        tracing::warn!("{}: a pose is not a rigid transform; localising again", path.display());
        return None;
    }
    Some(kept)
}

fn write_trusted_poses(path: &Path, kept: &TrustedPoses) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    write_json(path, &serde_json::to_value(kept).expect("invariant: poses are plain data"))
}

fn pseudolabel_sim(
    name: &str,
    dir: &Path,
    world: &WorldInfo,
    generated: bool,
    labelling: &Labelling<'_>,
) -> Result<(Vec<Frame>, serde_json::Value)> {
    let Labelling { edge, poses, segmenter, size, poses_cache } = *labelling;
    let floorplan_path = dir.join(&world.floorplan);
    let plan =
        Floorplan::load(&floorplan_path).with_context(|| format!("loading floorplan {}", floorplan_path.display()))?;
    let mut summary = PseudolabelSummary::default();
    let mut frames = Vec::new();
    let mut localised = Vec::new();
    for trajectory in &world.trajectories {
        let bag = dir.join(&trajectory.bag);
        let sensors =
            BagSensors::open(&bag, &edge.sensors).with_context(|| format!("opening bag {}", bag.display()))?;
        if sensors.cameras().is_empty() {
            bail!("{} has no usable camera: nothing to pseudolabel", bag.display());
        }
        if !sensors.has_ground_truth_pose {
            bail!("{} has no ground-truth pose to pseudolabel at or to start localising from", bag.display());
        }
        let pose_source = match poses {
            PosesArg::GroundTruth => PoseSource::GroundTruth,
            PosesArg::Localise | PosesArg::LocaliseFromStart => 'localised: {
                let cache = match poses_cache {
                    Some((work, weights)) => Some(trusted_poses_file(work, name, &bag, weights, labelling)?),
                    None => None,
                };
                if let Some(TrustedPoses { trusted, report }) = cache.as_deref().and_then(read_trusted_poses) {
                    tracing::info!(
                        "{name}/{}: the poses localised by an earlier run with the same model and settings ({})",
                        trajectory.name,
                        cache.as_deref().map_or(String::new(), |c| c.display().to_string())
                    );
                    localised.push(json!({"drive": trajectory.name, "report": report, "reused": true}));
                    break 'localised PoseSource::Given(trusted);
                }
                let segmentation = match segmenter {
                    Some(s) => Segmentation::Model(Arc::clone(s)),
                    None => Segmentation::None,
                };
                let options = LocaliseOptions {
                    icp: edge.icp.clone(),
                    tracking: edge.tracking.clone(),
                    segmentation,
                    initial: if poses == PosesArg::Localise { InitialPose::Search } else { InitialPose::GroundTruth },
                };
                let progress = bar(sensors.scan_count(), &format!("localising {name}/{}", trajectory.name));
                // Only poses the tracker trusts: a wrong pose makes wrong labels.
                let mut trusted = BTreeMap::new();
                let report = localise_bag(&plan, &sensors, &options, |p| {
                    progress.inc(1);
                    if p.failure.is_none() && p.health.state == TrackingState::Tracking {
                        trusted.insert(p.index, p.map_from_lidar);
                    }
                })
                .with_context(|| format!("localising {}", bag.display()))?;
                progress.finish_and_clear();
                tracing::info!(
                    "{name}/{}: localised {} scans, {} failed",
                    trajectory.name,
                    report.frames,
                    report.failures
                );
                let kept = TrustedPoses {
                    trusted,
                    report: serde_json::to_value(&report).expect("invariant: reports are plain data"),
                };
                if let Some(cache) = &cache {
                    write_trusted_poses(cache, &kept)?;
                }
                localised.push(json!({"drive": trajectory.name, "report": kept.report}));
                PoseSource::Given(kept.trusted)
            }
        };
        let every = edge.pseudolabel.every_nth_frame.max(1) as u64;
        let progress =
            bar(sensors.scan_count().div_ceil(every), &format!("pseudolabelling {name}/{}", trajectory.name));
        for frame in PseudolabelRun::new(&plan.index, &sensors, &pose_source, &edge.pseudolabel) {
            progress.inc(1);
            let frame = match frame {
                Ok(frame) => frame,
                Err(e) => {
                    tracing::warn!("{name}/{}: skipping: {e}", trajectory.name);
                    summary.skip();
                    continue;
                }
            };
            summary.add(&frame);
            for image in &frame.images {
                let (h, w) = (image.image.height as usize, image.image.width as usize);
                let at_size = |what: &str, e: planloc_model::ModelError| {
                    anyhow::anyhow!(
                        "{name}/{} scan {} {}: resizing the {what}: {e}",
                        trajectory.name,
                        frame.index,
                        image.camera
                    )
                };
                let rgb =
                    resize_rgb_bilinear(&image.image.rgb, h, w, size.0, size.1).map_err(|e| at_size("image", e))?;
                let labels = resize_labels_nearest(image.pseudolabel.labels.labels(), h, w, size.0, size.1)
                    .map_err(|e| at_size("pseudolabels", e))?;
                let gt = match &image.image.gt_labels {
                    Some(gt) => {
                        Some(resize_labels_nearest(gt, h, w, size.0, size.1).map_err(|e| at_size("ground truth", e))?)
                    }
                    None => None,
                };
                let fov: Vec<u8> = image.pseudolabel.fov_mask.iter().map(|&v| u8::from(v != 0)).collect();
                let fov = resize_labels_nearest(&fov, h, w, size.0, size.1).map_err(|e| at_size("field of view", e))?;
                let sample = |labels| Sample { rgb: rgb.clone(), labels, height: size.0, width: size.1 };
                frames.push(Frame {
                    labelled: sample(labels),
                    gt: gt.map(sample),
                    fov: Some(fov.iter().map(|&v| v == 1).collect()),
                });
            }
        }
        progress.finish_and_clear();
    }
    let report = summary.report();
    tracing::info!(
        "{name}: {} pseudolabelled images, pseudolabel mIoU {} against ground truth, {} of the field of view labelled",
        report.images,
        report.pseudolabel_miou.map_or("-".into(), |m| format!("{m:.3}")),
        report.coverage.map_or("-".into(), |c| format!("{c:.3}")),
    );
    let info = json!({
        "path": dir, "kind": "sim-folder", "generated": generated, "floorplan_id": world.floorplan_id,
        "style": world.config.style.name(), "seed": world.config.seed, "drives": world.trajectories.len(),
        "poses": poses, "localisation": localised, "pseudolabels": report, "frames": frames.len(),
    });
    Ok((frames, info))
}

/// Pretrains on the first task's training frames (its hold-out is the validation set), or loads
/// the model an earlier run pretrained on the same frames with the same settings.
fn pretrained(
    work: &Path,
    samples: &[Sample],
    config: &TrainConfig,
    size: (usize, usize),
) -> Result<(FastScnn, serde_json::Value)> {
    let settings = json!({
        "size": size, "batch_size": config.batch_size, "learning_rate": config.learning_rate,
        "max_epochs": config.max_epochs, "early_stopping_patience": config.early_stopping_patience,
        "validation_fraction": config.validation_fraction, "plateau": [config.plateau_patience, config.plateau_factor],
        "seed": config.seed, "augment": [config.flip, config.brightness_jitter, config.hue_jitter],
        "frames": samples.len(),
    });
    let mut digest = fnv1a(FNV_OFFSET, settings.to_string().as_bytes());
    for sample in samples {
        digest = fnv1a(fnv1a(digest, &sample.rgb), &sample.labels);
    }
    let path = work.join(format!("pretrained-{digest:016x}.plnw"));
    if path.is_file() {
        match planloc_model::load(&path, &cpu_device()) {
            Ok(model) => {
                tracing::info!(
                    "using the model pretrained by an earlier run with the same data and settings ({})",
                    path.display()
                );
                return Ok((model, json!({"weights": path, "reused": true, "settings": settings})));
            }
            Err(e) => tracing::warn!("{}: {e}; pretraining again", path.display()),
        }
    }
    let model = FastScnnConfig::new()
        .with_input_height(size.0)
        .with_input_width(size.1)
        .with_seed(config.seed)
        .init(&cpu_device());
    let started = Instant::now();
    let progress = bar(config.max_epochs as u64, "pretraining on the first task");
    let (model, report) = planloc_model::train(model, samples, config, &no_extra_loss, &mut |stats| {
        progress.set_position(stats.epoch as u64);
        let message = format!(
            "loss {:.4}, val loss {:.4}, val mIoU {:.3}",
            stats.train_loss,
            stats.val_loss.unwrap_or(f64::NAN),
            stats.val_miou.unwrap_or(f64::NAN)
        );
        if progress.is_hidden() {
            tracing::info!("pretraining epoch {}: {message}", stats.epoch);
        }
        progress.set_message(message);
        ControlFlow::Continue(())
    })?;
    progress.finish_and_clear();
    save_atomic(&model, &path).with_context(|| format!("writing {}", path.display()))?;
    let info = json!({
        "weights": path, "reused": false, "settings": settings, "epochs": report.epochs,
        "best_epoch": report.best_epoch, "best_val_loss": report.best_val_loss,
        "train_frames": report.train_frames, "val_frames": report.val_frames,
        "duration_secs": started.elapsed().as_secs_f64(),
    });
    Ok((model, info))
}

/// One row of the forgetting table.
struct StageRow {
    trained_on: Vec<String>,
    miou: BTreeMap<String, TaskMiou>,
    unseen: BTreeMap<String, TaskMiou>,
    extra: serde_json::Value,
}

/// Runs the sequence of `args` with the shared training flags of `train`.
pub fn run(train: &TrainOverrides, args: &SequenceArgs) -> Result<()> {
    run_sequence(train, args).map(|_| ())
}

/// [`run`], returning the report it writes to --json: per stage, its weights and every task's
/// mIoU.
pub fn run_sequence(train: &TrainOverrides, args: &SequenceArgs) -> Result<serde_json::Value> {
    let started = Instant::now();
    let cloud = match &train.config {
        Some(path) => planloc_config::load_cloud(path)?,
        None => CloudConfig::default(),
    };
    let mut edge = match &args.edge_config {
        Some(path) => planloc_config::load_edge(path)?,
        None => EdgeConfig::default(),
    };
    let preset = if args.quick { QUICK } else { FULL }.with_flags(args, train);
    edge.pseudolabel.every_nth_frame = preset.pseudolabel_every;
    if let Err(problem) = edge.pseudolabel.validate() {
        bail!("`{}` {}", problem.key, problem.reason);
    }
    let mut continual: ContinualConfig = cloud.continual.clone();
    if let Some(strategy) = args.strategy {
        continual.strategy = strategy;
    }
    if let Some(fraction) = args.replay_fraction {
        continual.replay_fraction = fraction;
    }
    if let Err(problem) = continual.validate() {
        bail!("`{}` {}", problem.key, problem.reason);
    }
    let seed = train.seed.unwrap_or(cloud.training.seed);
    let training = TrainingConfig {
        batch_size: train.batch_size.unwrap_or(cloud.training.batch_size),
        pretrain_learning_rate: preset.pretrain_lr,
        adapt_learning_rate: preset.lr,
        max_epochs: preset.epochs,
        early_stopping_patience: preset.patience,
        validation_fraction: preset.validation_fraction,
        input_height: preset.network.0 as u32,
        input_width: preset.network.1 as u32,
        flip: cloud.training.flip && !train.no_augment,
        brightness_jitter: if train.no_augment { 0.0 } else { cloud.training.brightness_jitter },
        hue_jitter: if train.no_augment { 0.0 } else { cloud.training.hue_jitter },
        seed,
        ..cloud.training.clone()
    };
    if let Err(problem) = training.validate() {
        bail!("`{}` {}", problem.key, problem.reason);
    }
    let adapt = adaptation_config(&training);
    let pretrain = adapt
        .clone()
        .with_learning_rate(preset.pretrain_lr)
        .with_max_epochs(preset.pretrain_epochs)
        .with_early_stopping_patience(preset.patience);
    adapt.check()?;
    pretrain.check()?;

    let specs: Vec<TaskSpec> = args.sequence.iter().map(|s| TaskSpec::parse(s)).collect::<Result<_>>()?;
    if specs.len() < 2 {
        bail!(
            "--sequence needs at least two tasks: the pretraining set and a building to adapt to (e.g. source,garage)"
        );
    }
    let names: Vec<String> = specs.iter().map(TaskSpec::name).collect();
    for (i, name) in names.iter().enumerate() {
        if names[..i].contains(name) {
            bail!("--sequence names {name} twice: each task is a different building");
        }
    }
    let work = args.work.clone().unwrap_or_else(|| PathBuf::from("planloc-sequence"));
    std::fs::create_dir_all(&work).with_context(|| format!("creating --work {}", work.display()))?;
    let poses = args.poses.unwrap_or(PosesArg::GroundTruth);
    let realism = args.realism.unwrap_or(Realism::Easy);
    let size = preset.network;
    tracing::info!(
        "sequence {} with {}: network {}x{}, {} epochs per stage at lr {:e} (pretraining {} at {:e}), seed {seed}",
        names.join(" > "),
        continual.strategy.name(),
        size.0,
        size.1,
        preset.epochs,
        preset.lr,
        preset.pretrain_epochs,
        preset.pretrain_lr
    );

    // Buildings first (generated or reused), then the source set and the pretrained model.
    let sources: Vec<Source> = specs
        .iter()
        .enumerate()
        .map(|(i, spec)| resolve(spec, i == 0, seed, &preset, &work, realism))
        .collect::<Result<_>>()?;
    let (source_frames, source_info) = read_source(&sources[0], size, train)?;
    let source_all: Vec<Sample> = source_frames.iter().map(|f| f.labelled.clone()).collect();
    // The source's hold-out is exactly the validation split `planloc_model::train` makes of
    // `source_all` with the same fraction and seed.
    let source = Task::from_frames(
        names[0].clone(),
        source_info,
        source_frames,
        false,
        pretrain.validation_fraction,
        pretrain.seed,
    )?;
    let (model, pretrain_info) = match &train.init {
        Some(path) => {
            let model = planloc_model::load(path, &cpu_device())
                .with_context(|| format!("loading --init {}", path.display()))?;
            (model.with_input_size(size.0, size.1), json!({"weights": path, "init": true}))
        }
        None => pretrained(&work, &source_all, &pretrain, size)?,
    };
    drop(source_all);

    let localises = matches!(poses, PosesArg::Localise | PosesArg::LocaliseFromStart);
    let segmenter = localises.then(|| Arc::new(ModelSegmenter::new(model.clone(), size.0, size.1)));
    // The weights as stored: the pretrained model's file, or --init's.
    let weights_digest = match (localises, pretrain_info["weights"].as_str()) {
        (true, Some(path)) => {
            let bytes = std::fs::read(path).with_context(|| format!("reading {path}"))?;
            Some(fnv1a(FNV_OFFSET, &bytes))
        }
        _ => None,
    };
    let poses_cache = weights_digest.map(|digest| (work.as_path(), digest));
    let labelling = Labelling { edge: &edge, poses, segmenter: segmenter.as_ref(), size, poses_cache };
    let mut tasks = vec![source];
    for (i, source) in sources.iter().enumerate().skip(1) {
        let name = &names[i];
        let (frames, info) = match source {
            Source::Sim { dir, world, generated } => pseudolabel_sim(name, dir, world, *generated, &labelling)?,
            Source::Dataset { path, .. } => read_pseudolabel_folder(path, size, train)?,
        };
        let task_seed = fnv1a(seed ^ FNV_OFFSET, name.as_bytes());
        tasks.push(Task::from_frames(name.clone(), info, frames, true, training.validation_fraction, task_seed)?);
    }
    for task in &tasks {
        tracing::info!("{}: {} training frames, {} held out", task.name, task.train.len(), task.holdout.len());
    }

    let batch = adapt.batch_size;
    let evaluate_all =
        |model: &FastScnn, seen: usize| -> Result<(BTreeMap<String, TaskMiou>, BTreeMap<String, TaskMiou>)> {
            let (mut miou, mut unseen) = (BTreeMap::new(), BTreeMap::new());
            for (i, task) in tasks.iter().enumerate() {
                let m = evaluate_task(model, task, batch)?;
                if i < seen {
                    miou.insert(task.name.clone(), m)
                } else {
                    unseen.insert(task.name.clone(), m)
                };
            }
            Ok((miou, unseen))
        };
    let (miou, unseen) = evaluate_all(&model, 1)?;
    let mut rows = vec![StageRow { trained_on: vec![names[0].clone()], miou, unseen, extra: pretrain_info }];

    let runs_dir = work.join(continual.strategy.name());
    std::fs::create_dir_all(&runs_dir).with_context(|| format!("creating {}", runs_dir.display()))?;
    let mut model = model;
    for k in 1..tasks.len() {
        let stage_started = Instant::now();
        let past: Vec<TaskSamples> =
            tasks[..k].iter().map(|t| TaskSamples::new(t.name.as_str(), t.train.clone())).collect();
        let memory = memory_for_strategy(&continual, past, seed);
        let data = StageData { current: &tasks[k].train, holdout: &tasks[k].holdout, memory: &memory, cancel: None };
        let progress =
            bar(adapt.max_epochs as u64, &format!("stage {k}: {} on {}", continual.strategy.name(), tasks[k].name));
        let mut on_epoch = |e: &StageEpoch| {
            progress.set_position(e.epoch as u64);
            let message = format!(
                "loss {:.4}{}, val loss {:.4}, val mIoU {:.3}",
                e.train_loss,
                e.extra_loss.map_or(String::new(), |x| format!(" + {x:.4}")),
                e.val_loss.unwrap_or(f64::NAN),
                e.val_miou.unwrap_or(f64::NAN)
            );
            if progress.is_hidden() {
                tracing::info!("stage {k} epoch {}: {message}", e.epoch);
            }
            progress.set_message(message);
            ControlFlow::Continue(())
        };
        let (next, report) = run_stage(model, data, &continual, &adapt, &mut on_epoch)
            .with_context(|| format!("stage {k}: adapting to {}", tasks[k].name))?;
        progress.finish_and_clear();
        model = next;
        let weights = runs_dir.join(format!("stage-{k}.plnw"));
        save_atomic(&model, &weights).with_context(|| format!("writing {}", weights.display()))?;
        let (miou, unseen) = evaluate_all(&model, k + 1)?;
        let replayed: usize = memory.iter().map(|t| t.samples.len()).sum();
        rows.push(StageRow {
            trained_on: names[..=k].to_vec(),
            miou,
            unseen,
            extra: json!({
                "weights": weights, "epochs": report.epochs, "best_epoch": report.best_epoch,
                "best_val_loss": report.best_loss, "memory_frames": replayed,
                "replayed_frames_per_epoch": report.history.first().map(|e| e.replayed_frames),
                "fisher_frames": report.fisher_frames,
                "duration_secs": stage_started.elapsed().as_secs_f64(),
            }),
        });
    }
    if let Some(out) = &train.out {
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
        }
        save_atomic(&model, out).with_context(|| format!("writing --out {}", out.display()))?;
    }

    let duration_secs = started.elapsed().as_secs_f64();
    print_table(continual.strategy, &names, &rows);
    println!("{:.0} s; stage weights in {}", duration_secs, runs_dir.display());
    let stages: Vec<serde_json::Value> = rows
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let mut stage = json!({
                "stage": i, "trained_on": row.trained_on, "miou": row.miou, "miou_unseen": row.unseen,
            });
            if let (Some(stage), Some(extra)) = (stage.as_object_mut(), row.extra.as_object()) {
                stage.extend(extra.clone());
            }
            stage
        })
        .collect();
    let report = json!({
        "strategy": continual.strategy.name(),
        "stages": stages,
        "tasks": tasks.iter().map(|t| {
            let mut info = t.info.clone();
            info["name"] = t.name.clone().into();
            info["train_frames"] = t.train.len().into();
            info["holdout_frames"] = t.holdout.len().into();
            info
        }).collect::<Vec<_>>(),
        "sizes": preset,
        "quick": args.quick,
        "continual": continual,
        "training": training,
        "work": work,
        "duration_secs": duration_secs,
    });
    if let Some(path) = &train.json {
        write_json(path, &report)?;
    }
    Ok(report)
}

/// The forgetting table, the paper's layout: a row per stage, per task its ground-truth and
/// pseudolabel mIoU in percent; tasks not trained on yet in brackets.
fn print_table(strategy: Strategy, names: &[String], rows: &[StageRow]) {
    let percent = |v: Option<f64>, seen: bool| match (v, seen) {
        (Some(v), true) => format!("{:.1}", v * 100.0),
        (Some(v), false) => format!("({:.1})", v * 100.0),
        (None, _) => "-".to_owned(),
    };
    let trained = |row: &StageRow| row.trained_on.join(">");
    let first_width = rows.iter().map(|r| trained(r).len()).max().unwrap_or(0).max("trained on".len());
    println!(
        "\nforgetting table, strategy {}: mIoU [%] on each task's hold-out after each stage \
         (gt: ground truth, in the LiDAR field of view where known; pseudo: pseudolabels; (x): not trained on yet)",
        strategy.name()
    );
    let mut header = format!("{:<5} {:<first_width$}", "stage", "trained on");
    let mut sub = format!("{:<5} {:<first_width$}", "", "");
    for (i, name) in names.iter().enumerate() {
        if i == 0 {
            header.push_str(&format!(" | {name:>8}"));
            sub.push_str(&format!(" | {:>8}", "gt"));
        } else {
            header.push_str(&format!(" | {name:^17}"));
            sub.push_str(&format!(" | {:>8} {:>8}", "gt", "pseudo"));
        }
    }
    println!("{header}\n{sub}");
    for (k, row) in rows.iter().enumerate() {
        let mut line = format!("{k:<5} {:<first_width$}", trained(row));
        for (i, name) in names.iter().enumerate() {
            let (m, seen) = match (row.miou.get(name), row.unseen.get(name)) {
                (Some(m), _) => (Some(m), true),
                (None, m) => (m, false),
            };
            let gt = percent(m.and_then(|m| m.gt), seen);
            if i == 0 {
                line.push_str(&format!(" | {gt:>8}"));
            } else {
                line.push_str(&format!(" | {gt:>8} {:>8}", percent(m.and_then(|m| m.pseudo), seen)));
            }
        }
        println!("{line}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn frame(k: u8) -> Frame {
        let sample = |label| Sample { rgb: vec![k; 3], labels: vec![label], height: 1, width: 1 };
        Frame { labelled: sample(1), gt: Some(sample(0)), fov: None }
    }

    #[test]
    fn a_tasks_hold_out_is_the_split_planloc_model_train_makes_with_the_same_seed() {
        let task = Task::from_frames("t".into(), json!({}), (0..20).map(frame).collect(), true, 0.2, 7).unwrap();
        let (train, holdout) = holdout_split(20, 0.2, 7);
        let ids = |samples: &[Sample]| samples.iter().map(|s| s.rgb[0] as usize).collect::<Vec<_>>();
        assert_eq!(ids(&task.train), train);
        assert_eq!(ids(&task.holdout), holdout);
        assert_eq!(ids(task.holdout_gt.as_ref().unwrap()), holdout, "ground truth of the same frames");
        assert!(task.holdout_gt.unwrap().iter().all(|s| s.labels == [0]));
        assert!(Task::from_frames("t".into(), json!({}), vec![frame(0)], true, 0.2, 7).is_err());
    }

    /// Kept poses read back exactly, a changed bag or model is a new key, and a damaged file is
    /// localised again rather than trusted.
    #[test]
    fn trusted_poses_are_kept_exactly_and_keyed_by_bag_model_and_settings() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("drive-0");
        std::fs::create_dir(&bag).unwrap();
        std::fs::write(bag.join("drive-0_0.mcap"), b"scans").unwrap();
        let edge = EdgeConfig::default();
        let labelling = Labelling {
            edge: &edge,
            poses: PosesArg::LocaliseFromStart,
            segmenter: None,
            size: (64, 96),
            poses_cache: None,
        };
        let path = trusted_poses_file(dir.path(), "office", &bag, 7, &labelling).unwrap();
        assert_eq!(path, trusted_poses_file(dir.path(), "office", &bag, 7, &labelling).unwrap());
        assert_ne!(path, trusted_poses_file(dir.path(), "office", &bag, 8, &labelling).unwrap(), "other weights");
        let other_size = Labelling { size: (32, 32), ..labelling };
        assert_ne!(path, trusted_poses_file(dir.path(), "office", &bag, 7, &other_size).unwrap(), "other size");
        let mut other_icp = EdgeConfig::default();
        other_icp.icp.max_iterations += 1;
        let other_icp = Labelling { edge: &other_icp, ..labelling };
        assert_ne!(path, trusted_poses_file(dir.path(), "office", &bag, 7, &other_icp).unwrap(), "other ICP");
        // Labelling other scans does not move the robot.
        let mut every_fifth = EdgeConfig::default();
        every_fifth.pseudolabel.every_nth_frame = 5;
        let every_fifth = Labelling { edge: &every_fifth, ..labelling };
        assert_eq!(path, trusted_poses_file(dir.path(), "office", &bag, 7, &every_fifth).unwrap());
        let poses: BTreeMap<usize, Isometry3<f64>> = (0..5)
            .map(|i| {
                let rotation = UnitQuaternion::from_euler_angles(0.01 * i as f64, -0.02, 1.0 / 3.0 + i as f64);
                (i * 3, Isometry3::from_parts(Translation3::new(0.1 * i as f64, 1.0 / 7.0, 1.0), rotation))
            })
            .collect();
        let kept = TrustedPoses { trusted: poses.clone(), report: json!({"frames": 5}) };
        write_trusted_poses(&path, &kept).unwrap();
        let TrustedPoses { trusted: read, report } = read_trusted_poses(&path).unwrap();
        assert_eq!(report["frames"], 5);
        assert_eq!(read.keys().collect::<Vec<_>>(), poses.keys().collect::<Vec<_>>());
        for (a, b) in read.values().zip(poses.values()) {
            assert_eq!(a.translation, b.translation);
            assert!(a.rotation.angle_to(&b.rotation) < 1e-15);
        }
        std::fs::write(bag.join("drive-0_0.mcap"), b"other scans").unwrap();
        assert_ne!(path, trusted_poses_file(dir.path(), "office", &bag, 7, &labelling).unwrap(), "another bag");
        std::fs::write(&path, "{\"trusted\": [[1, 2]]}").unwrap();
        assert!(read_trusted_poses(&path).is_none(), "a damaged file is not trusted");
        let mut stretched = serde_json::to_value(&kept).unwrap();
        stretched["trusted"]["0"]["rotation"] = json!([0.0, 0.0, 0.0, 2.0]);
        std::fs::write(&path, stretched.to_string()).unwrap();
        assert!(read_trusted_poses(&path).is_none(), "a rotation that is not unit is not trusted");
    }

    #[test]
    fn a_style_name_is_a_generated_building_and_anything_else_must_exist() {
        assert_eq!(TaskSpec::parse(" garage ").unwrap(), TaskSpec::Style(Style::Garage));
        assert!(TaskSpec::parse("").is_err());
        let err = TaskSpec::parse("no/such/folder").unwrap_err().to_string();
        assert!(err.contains("no/such/folder") && err.contains("building style"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        let spec = TaskSpec::parse(dir.path().to_str().unwrap()).unwrap();
        assert_eq!(spec.name(), dir.path().file_name().unwrap().to_string_lossy());
    }
}
