//! `planloc train`: train the segmentation network offline on labelled images from disk.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use planloc_config::{TrainingConfig, TrainingDevice};
use planloc_data::{Dataset, LabelChoice, ReadOptions, read_dataset};
use planloc_experiments::sequence::{SequenceArgs, TrainOverrides};
pub use planloc_experiments::{parse_size, save_atomic, write_json};
use planloc_model::{EpochStats, FastScnn, FastScnnConfig, StopReason, TrainConfig, no_extra_loss};
use serde_json::json;

/// Which labels of a pseudolabel folder to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LabelsArg {
    /// The pseudolabels.
    Pseudo,
    /// The ground truth (gt_label); an error for a frame without one.
    Gt,
    /// Ground truth when every frame has it, the pseudolabels otherwise.
    Auto,
}

impl From<LabelsArg> for LabelChoice {
    fn from(arg: LabelsArg) -> LabelChoice {
        match arg {
            LabelsArg::Pseudo => LabelChoice::Pseudo,
            LabelsArg::Gt => LabelChoice::GroundTruth,
            LabelsArg::Auto => LabelChoice::GroundTruthIfPresent,
        }
    }
}

/// Where labelled images come from, shared by `train` and `eval`.
#[derive(Debug, Args)]
pub struct DataArgs {
    /// Labelled images: a `planloc sim` folder (world.json), a bag with ground-truth labels
    /// (folder or .mcap), a `planloc pseudolabel` folder (pseudolabels.jsonl) or a folder in
    /// NYU-Depth v2's layout (images/, labels/, classes.json or class_map.txt). Repeat for more;
    /// the kind is found by content.
    #[arg(long = "data", value_name = "PATH", required = true)]
    pub data: Vec<PathBuf>,
    /// Keep every n-th frame (per camera).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub every_nth: u64,
    /// NYU folders: a class name that is background besides wall, floor and ceiling (repeatable).
    #[arg(long = "background-class", value_name = "NAME")]
    pub background_class: Vec<String>,
}

/// Reads every `--data` path at `size`, logging what each held.
pub fn read_datasets(args: &DataArgs, size: (usize, usize), labels: LabelChoice) -> Result<Vec<Dataset>> {
    let options = ReadOptions {
        size: Some(size),
        every_nth: args.every_nth as usize,
        labels,
        extra_background_classes: args.background_class.clone(),
    };
    let mut datasets = Vec::new();
    for path in &args.data {
        let start = Instant::now();
        let dataset = read_dataset(path, &options).with_context(|| format!("reading --data {}", path.display()))?;
        tracing::info!(
            "{}: {} frames ({} {}, {} labels) in {:.1} s",
            path.display(),
            dataset.frames.len(),
            dataset.kind.name(),
            dataset.name,
            dataset.labels.name(),
            start.elapsed().as_secs_f64()
        );
        datasets.push(dataset);
    }
    Ok(datasets)
}

/// What a dataset was, for reports.
pub fn dataset_json(dataset: &Dataset) -> serde_json::Value {
    json!({
        "path": dataset.path,
        "kind": dataset.kind,
        "name": dataset.name,
        "floorplan_id": dataset.floorplan_id,
        "labels": dataset.labels,
        "frames": dataset.frames.len(),
    })
}

/// Train Fast-SCNN on labelled images (pretraining on a source set, or adapting a model to
/// pseudolabels with --init), with the paper's recipe: Adam, batch 10, a seeded 10 % hold-out,
/// early stopping on its loss (the best epoch's weights are kept), lr halved on plateaus,
/// flip/brightness/hue augmentation. The best weights so far are written to --out after every
/// improving epoch, so a stopped run leaves usable weights.
///
/// With --sequence instead of --data: continual learning over a sequence of buildings, scored
/// after every stage on every task (the paper's forgetting table), e.g.
/// `planloc train --sequence source,garage,office --strategy replay --quick --json report.json`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Labelled images: a `planloc sim` folder (world.json), a bag with ground-truth labels
    /// (folder or .mcap), a `planloc pseudolabel` folder (pseudolabels.jsonl) or a folder in
    /// NYU-Depth v2's layout (images/, labels/, classes.json or class_map.txt). Repeat for more;
    /// the kind is found by content.
    #[arg(long = "data", value_name = "PATH", required_unless_present = "sequence", conflicts_with = "sequence")]
    data: Vec<PathBuf>,
    /// Keep every n-th frame (per camera) of the datasets read from disk.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    every_nth: u64,
    /// NYU folders: a class name that is background besides wall, floor and ceiling (repeatable).
    #[arg(long = "background-class", value_name = "NAME")]
    background_class: Vec<String>,
    #[command(flatten)]
    sequence: Box<SequenceArgs>,
    /// Write the weights here (planloc weight file); with --sequence, the last stage's weights
    /// (optional: every stage's are in --work).
    #[arg(long, required_unless_present = "sequence")]
    out: Option<PathBuf>,
    /// Start from these weights instead of a fresh network (adaptation; the default learning
    /// rate is then the adaptation rate, 1e-5). With --sequence: instead of pretraining on the
    /// first task.
    #[arg(long, value_name = "WEIGHTS")]
    init: Option<PathBuf>,
    /// Cloud config whose [training] section gives the defaults (default: the paper's values).
    /// With --sequence its [continual] section too; sizes, epochs and learning rates then come
    /// from the preset (--quick or the default) and the flags.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Network input HEIGHTxWIDTH, multiples of 32; frames are resized to it (default: the
    /// --init weights' size, else the config's, 480x640).
    #[arg(long, value_parser = parse_size)]
    size: Option<(usize, usize)>,
    /// Most epochs (default 100).
    #[arg(long)]
    epochs: Option<usize>,
    /// Frames per Adam step (default 10).
    #[arg(long)]
    batch_size: Option<usize>,
    /// Initial learning rate (default 1e-4, or 1e-5 with --init).
    #[arg(long)]
    lr: Option<f64>,
    /// Seed of the initial weights, the hold-out split, shuffling and augmentation.
    #[arg(long)]
    seed: Option<u64>,
    /// Train on the CPU or on the GPU through wgpu (a planloc built with `--features wgpu`)
    /// (default: the config's training.device, cpu). Plain training only.
    #[arg(long, value_name = "cpu|wgpu", conflicts_with = "sequence")]
    device: Option<TrainingDevice>,
    /// Stop after this many epochs without a lower validation loss (default 20).
    #[arg(long)]
    patience: Option<usize>,
    /// Share of frames held out for validation (default 0.1).
    #[arg(long)]
    validation_fraction: Option<f64>,
    /// Turn augmentation (flip, brightness, hue) off.
    #[arg(long)]
    no_augment: bool,
    /// Pseudolabel folders: train on the pseudolabels or the ground truth.
    #[arg(long, value_enum, default_value = "pseudo", conflicts_with = "sequence")]
    labels: LabelsArg,
    /// Also write every epoch's weights here as epoch-NNNN.plnw.
    #[arg(long, value_name = "DIR", conflicts_with = "sequence")]
    checkpoint_dir: Option<PathBuf>,
    /// Write the report (epochs, losses, mIoU, stop reason, duration_secs) as JSON here. With
    /// --sequence: `{"strategy", "stages": [{"trained_on": [..], "miou": {TASK: {"gt", "pseudo"}}}]}`
    /// and more (hold-out sizes, pseudolabel quality, timings).
    #[arg(long)]
    json: Option<PathBuf>,
}

impl TrainArgs {
    /// The flags a `--sequence` run shares with plain training.
    fn overrides(&self) -> TrainOverrides {
        TrainOverrides {
            config: self.config.clone(),
            size: self.size,
            epochs: self.epochs,
            batch_size: self.batch_size,
            lr: self.lr,
            seed: self.seed,
            patience: self.patience,
            validation_fraction: self.validation_fraction,
            no_augment: self.no_augment,
            every_nth: self.every_nth,
            background_class: self.background_class.clone(),
            init: self.init.clone(),
            out: self.out.clone(),
            json: self.json.clone(),
        }
    }

    fn data_args(&self) -> DataArgs {
        DataArgs { data: self.data.clone(), every_nth: self.every_nth, background_class: self.background_class.clone() }
    }
}

/// The training recipe from the config file (or defaults) and the flags, its input size and
/// where it runs.
fn train_config(args: &TrainArgs) -> Result<(TrainConfig, (usize, usize), TrainingDevice)> {
    let training = match &args.config {
        Some(path) => planloc_config::load_cloud(path)?.training,
        None => TrainingConfig::default(),
    };
    let size = args.size.unwrap_or((training.input_height as usize, training.input_width as usize));
    let default_lr = if args.init.is_some() { training.adapt_learning_rate } else { training.pretrain_learning_rate };
    let augment = !args.no_augment;
    let config = TrainConfig::new()
        .with_batch_size(args.batch_size.unwrap_or(training.batch_size))
        .with_learning_rate(args.lr.unwrap_or(default_lr))
        .with_max_epochs(args.epochs.unwrap_or(training.max_epochs))
        .with_early_stopping_patience(args.patience.unwrap_or(training.early_stopping_patience))
        .with_validation_fraction(args.validation_fraction.unwrap_or(training.validation_fraction))
        .with_plateau_patience(training.plateau_patience)
        .with_plateau_factor(training.plateau_factor)
        .with_seed(args.seed.unwrap_or(training.seed))
        .with_flip(augment && training.flip)
        .with_brightness_jitter(if augment { training.brightness_jitter } else { 0.0 })
        .with_hue_jitter(if augment { training.hue_jitter } else { 0.0 });
    config.check()?;
    Ok((config, size, args.device.unwrap_or(training.device)))
}

fn stop_name(stop: StopReason) -> &'static str {
    match stop {
        StopReason::MaxEpochs => "max-epochs",
        StopReason::EarlyStopping => "early-stopping",
        StopReason::Cancelled => "cancelled",
    }
}

fn epoch_json(e: &EpochStats) -> serde_json::Value {
    json!({
        "epoch": e.epoch,
        "train_loss": e.train_loss,
        "val_loss": e.val_loss,
        "val_miou": e.val_miou,
        "learning_rate": e.learning_rate,
        "improved": e.improved,
    })
}

pub fn run(args: TrainArgs) -> Result<()> {
    if !args.sequence.sequence.is_empty() {
        return planloc_experiments::sequence::run(&args.overrides(), &args.sequence);
    }
    let Some(out) = args.out.clone() else { bail!("--out is required with --data") };
    let start = Instant::now();
    let (config, (mut height, mut width), device_kind) = train_config(&args)?;
    let device = planloc_cloud::node::training_device(device_kind).context("--device")?;
    if let Some(dir) = &args.checkpoint_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating --checkpoint-dir {}", dir.display()))?;
    }
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let model = match &args.init {
        Some(path) => {
            let model =
                planloc_model::load(path, &device).with_context(|| format!("loading --init {}", path.display()))?;
            if args.size.is_none() {
                // Adapting keeps the size the weights were trained at.
                (height, width) = (model.config().input_height, model.config().input_width);
            }
            model.with_input_size(height, width)
        }
        None => {
            FastScnnConfig::new().with_input_height(height).with_input_width(width).with_seed(config.seed).init(&device)
        }
    };
    let datasets = read_datasets(&args.data_args(), (height, width), args.labels.into())?;
    let samples: Vec<&planloc_model::Sample> = datasets.iter().flat_map(|d| d.samples()).collect();
    if samples.is_empty() {
        bail!("no frames to train on");
    }
    tracing::info!(
        "training on {} frames at {height}x{width} on the {}: batch {}, lr {:e}, up to {} epochs, seed {}",
        samples.len(),
        device_kind.name(),
        config.batch_size,
        config.learning_rate,
        config.max_epochs,
        config.seed
    );

    let bar = ProgressBar::new(config.max_epochs as u64);
    bar.set_style(
        ProgressStyle::with_template("epoch {pos}/{len} [{bar:25}] {elapsed_precise} eta {eta} {msg}")
            .expect("invariant: valid template")
            .progress_chars("=> "),
    );
    let mut checkpoint_error = None;
    let mut progress = |stats: &EpochStats, model: &FastScnn| {
        let val = match (stats.val_loss, stats.val_miou) {
            (Some(loss), Some(miou)) => format!(", val loss {loss:.4}, val mIoU {miou:.3}"),
            (Some(loss), None) => format!(", val loss {loss:.4}"),
            _ => String::new(),
        };
        let message = format!("loss {:.4}{val}, lr {:.1e}", stats.train_loss, stats.learning_rate);
        bar.set_position(stats.epoch as u64);
        bar.set_message(message.clone());
        if bar.is_hidden() {
            tracing::info!("epoch {}: {message}{}", stats.epoch, if stats.improved { " (best)" } else { "" });
        }
        let mut saved = Ok(());
        if stats.improved {
            saved = save_atomic(model, &out);
        }
        if let (Ok(()), Some(dir)) = (&saved, &args.checkpoint_dir) {
            saved = save_atomic(model, &dir.join(format!("epoch-{:04}.plnw", stats.epoch)));
        }
        match saved {
            Ok(()) => ControlFlow::Continue(()),
            Err(e) => {
                checkpoint_error = Some(e);
                ControlFlow::Break(())
            }
        }
    };
    let (best, report) = planloc_model::train_observing(model, &samples, &config, &no_extra_loss, &mut progress)?;
    bar.finish_and_clear();
    if let Some(e) = checkpoint_error {
        return Err(e.context(format!("writing a checkpoint to {}", out.display())));
    }
    save_atomic(&best, &out).with_context(|| format!("writing --out {}", out.display()))?;

    let best_stats = report.history.iter().find(|e| e.epoch == report.best_epoch);
    let last = report.history.last();
    let duration_secs = start.elapsed().as_secs_f64();
    println!(
        "trained {} epochs ({}), best epoch {}: val loss {:.4}, val mIoU {}; {:.0} s; weights in {}",
        report.epochs,
        stop_name(report.stop),
        report.best_epoch,
        report.best_val_loss,
        best_stats.and_then(|e| e.val_miou).map_or("-".to_string(), |m| format!("{m:.3}")),
        duration_secs,
        out.display()
    );
    if let Some(path) = &args.json {
        let report_json = json!({
            "out": out,
            "init": args.init,
            "size": [height, width],
            "datasets": datasets.iter().map(dataset_json).collect::<Vec<_>>(),
            "frames": samples.len(),
            "train_frames": report.train_frames,
            "val_frames": report.val_frames,
            "epochs": report.epochs,
            "best_epoch": report.best_epoch,
            "stop": stop_name(report.stop),
            "final_train_loss": last.map(|e| e.train_loss),
            "final_val_loss": last.and_then(|e| e.val_loss),
            "best_val_loss": report.best_val_loss,
            "best_val_miou": best_stats.and_then(|e| e.val_miou),
            "duration_secs": duration_secs,
            "config": {
                "batch_size": config.batch_size,
                "learning_rate": config.learning_rate,
                "max_epochs": config.max_epochs,
                "early_stopping_patience": config.early_stopping_patience,
                "validation_fraction": config.validation_fraction,
                "seed": config.seed,
                "flip": config.flip,
                "brightness_jitter": config.brightness_jitter,
                "hue_jitter": config.hue_jitter,
            },
            "history": report.history.iter().map(epoch_json).collect::<Vec<_>>(),
        });
        write_json(path, &report_json)?;
    }
    Ok(())
}
