//! One stage of continual learning: adapt the model to the current task with the configured
//! strategy. The one place where batches ([`crate::replay`]) and loss terms
//! ([`crate::regularise`]) come together.
//!
//! The loop is the paper's recipe (model crate's [`planloc_model::train`]: Adam, early stopping
//! on the validation loss restoring the best weights, reduce-on-plateau, augmentation of every
//! frame, replayed ones too), with the strategy choosing the batches and the extra term.
//! Validation is on the current task's hold-out only, as in the paper's memory-replay algorithm.

use std::borrow::Borrow;
use std::collections::BTreeMap;
use std::ops::ControlFlow;

use planloc_config::{ContinualConfig, Strategy, TrainingConfig};
use planloc_model::{
    Augmenter, FastScnn, ModelError, Module, ReduceOnPlateau, Sample, StopReason, TrainConfig, adam, evaluate,
    make_batch, train_step,
};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::regularise::{Ewc, Regulariser};
use crate::replay::{BatchComposer, Composition, Pick};
use crate::samples::TaskSamples;

#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error("a stage needs at least one training frame of the current task")]
    NoCurrentFrames,
    #[error(
        "EWC needs frames of the previous tasks to estimate the Fisher information; pass the past tasks \
         (memory_for_strategy keeps them for ewc) or choose another continual.strategy"
    )]
    NoMemoryForEwc,
    #[error("continual configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// What one stage trains on.
#[derive(Debug, Clone, Copy)]
pub struct StageData<'a> {
    /// The current task's training frames.
    pub current: &'a [Sample],
    /// The current task's hold-out: early stopping and the learning-rate schedule watch its
    /// loss (with none, the training loss is watched).
    pub holdout: &'a [Sample],
    /// The past tasks (source set included), as [`crate::memory_for_strategy`] chose them for
    /// the strategy: memory buffers for `replay`, full sets for `replay-ratio` and `ewc`.
    pub memory: &'a [TaskSamples],
    /// Set (by a node shutting down) to end the stage between two batches, as `Cancelled`: an
    /// epoch over a large task takes minutes, too long to wait for at SIGTERM.
    pub cancel: Option<&'a std::sync::atomic::AtomicBool>,
}

/// One epoch of a stage.
#[derive(Debug, Clone, PartialEq)]
pub struct StageEpoch {
    /// 1-based.
    pub epoch: usize,
    /// Mean cross-entropy per labelled pixel over the epoch's steps (augmented frames).
    pub train_loss: f64,
    /// Mean extra term over the steps (distillation, EWC), if the strategy has one.
    pub extra_loss: Option<f64>,
    pub val_loss: Option<f64>,
    pub val_miou: Option<f64>,
    pub learning_rate: f64,
    pub improved: bool,
    /// Frames of the current task and of past tasks trained on this epoch.
    pub current_frames: usize,
    pub replayed_frames: usize,
}

/// What a stage did.
#[derive(Debug, Clone, PartialEq)]
pub struct StageReport {
    pub strategy: Strategy,
    pub epochs: usize,
    /// The epoch whose weights were returned (1-based).
    pub best_epoch: usize,
    /// Its monitored loss.
    pub best_loss: f64,
    pub history: Vec<StageEpoch>,
    pub stop: StopReason,
    /// Frames the EWC Fisher information was estimated on (0 for other strategies).
    pub fisher_frames: usize,
}

/// The model crate's training configuration for adapting to a building, from the cloud's
/// `[training]` section (learning rate `adapt_learning_rate`).
pub fn adaptation_config(training: &TrainingConfig) -> TrainConfig {
    TrainConfig::new()
        .with_batch_size(training.batch_size)
        .with_learning_rate(training.adapt_learning_rate)
        .with_max_epochs(training.max_epochs)
        .with_early_stopping_patience(training.early_stopping_patience)
        .with_validation_fraction(training.validation_fraction)
        .with_plateau_patience(training.plateau_patience)
        .with_plateau_factor(training.plateau_factor)
        .with_seed(training.seed)
        .with_flip(training.flip)
        .with_brightness_jitter(training.brightness_jitter)
        .with_hue_jitter(training.hue_jitter)
}

/// Up to `n` frames spread over the past tasks, seeded, for the Fisher estimate.
fn fisher_frames(memory: &[TaskSamples], n: usize, seed: u64) -> Vec<&Sample> {
    let mut all: Vec<&Sample> = memory.iter().flat_map(|t| t.samples.iter()).collect();
    all.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0xF15E));
    all.truncate(n);
    all
}

/// Adapts `model` to the current task with `continual.strategy` and returns the weights of the
/// epoch with the lowest monitored loss (inference mode) and a report. `train` gives the
/// optimiser, schedule, augmentation and seed (`validation_fraction` is not used: the caller
/// passes the hold-out); `progress` sees every epoch and may stop the stage.
///
/// The model as given is the teacher of the distillation strategies and the anchor of EWC.
pub fn run_stage(
    model: FastScnn,
    data: StageData<'_>,
    continual: &ContinualConfig,
    train: &TrainConfig,
    progress: &mut dyn FnMut(&StageEpoch) -> ControlFlow<()>,
) -> Result<(FastScnn, StageReport), StageError> {
    train.check()?;
    continual.validate().map_err(|p| StageError::Config(format!("{} {}", p.key, p.reason)))?;
    if data.current.is_empty() {
        return Err(StageError::NoCurrentFrames);
    }
    let regulariser = match continual.strategy {
        Strategy::OutputDistillation => {
            Regulariser::OutputDistillation { teacher: model.valid(), lambda: continual.distillation_lambda }
        }
        Strategy::FeatureDistillation => {
            Regulariser::FeatureDistillation { teacher: model.valid(), lambda: continual.distillation_lambda }
        }
        Strategy::Ewc => {
            let frames = fisher_frames(data.memory, continual.ewc_fisher_frames, train.seed);
            if frames.is_empty() {
                return Err(StageError::NoMemoryForEwc);
            }
            Regulariser::Ewc(Ewc::estimate(&model, &frames, continual.ewc_lambda)?)
        }
        Strategy::Finetune | Strategy::Replay | Strategy::ReplayRatio => Regulariser::None,
    };
    let fisher_frames = match &regulariser {
        Regulariser::Ewc(ewc) => ewc.frames(),
        _ => 0,
    };
    let composition = Composition::for_strategy(continual);
    let past_sizes: Vec<usize> = data.memory.iter().map(|t| t.samples.len()).collect();
    let mut composer = BatchComposer::new(composition, data.current.len(), &past_sizes, train.batch_size, train.seed);
    let extra = |ctx: &planloc_model::StepContext<'_>| regulariser.term(ctx);

    let mut augmenter = Augmenter::from_config(train);
    let mut optimizer = adam();
    let mut plateau = ReduceOnPlateau::new(train.plateau_factor, train.plateau_patience);
    let mut learning_rate = train.learning_rate;
    let mut model = model.train();
    let device = model.device();

    let mut best: Option<(FastScnn, usize, f64)> = None;
    let mut since_best = 0;
    let mut history = Vec::new();
    let mut stop = StopReason::MaxEpochs;
    for epoch in 1..=train.max_epochs {
        let (mut ce_sum, mut ce_pixels, mut extra_sum, mut extra_steps) = (0f64, 0u64, 0f64, 0usize);
        let (mut current_frames, mut replayed_frames) = (0, 0);
        let cancelled = || data.cancel.is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed));
        for picks in composer.epoch() {
            if cancelled() {
                break;
            }
            let frames: Vec<&Sample> = picks
                .iter()
                .map(|pick| match *pick {
                    Pick::Current(i) => {
                        current_frames += 1;
                        &data.current[i]
                    }
                    Pick::Past { task, index } => {
                        replayed_frames += 1;
                        &data.memory[task].samples[index]
                    }
                })
                .collect();
            let batch = make_batch(&frames, Some(&mut augmenter), &device)?;
            let (next, outcome) = train_step(model, &mut optimizer, &batch, learning_rate, &extra);
            model = next;
            ce_sum += outcome.cross_entropy * outcome.labelled_pixels as f64;
            ce_pixels += outcome.labelled_pixels;
            if let Some(e) = outcome.extra {
                extra_sum += e;
                extra_steps += 1;
            }
        }
        if cancelled() {
            stop = StopReason::Cancelled;
            break;
        }
        let train_loss = if ce_pixels == 0 { 0.0 } else { ce_sum / ce_pixels as f64 };
        let validation =
            if data.holdout.is_empty() { None } else { Some(evaluate(&model, data.holdout, train.batch_size)?) };
        let monitored = validation.as_ref().map_or(train_loss, |v| v.loss);
        let improved = best.as_ref().is_none_or(|(_, _, loss)| monitored < *loss);
        let stats = StageEpoch {
            epoch,
            train_loss,
            extra_loss: (extra_steps > 0).then(|| extra_sum / extra_steps as f64),
            val_loss: validation.as_ref().map(|v| v.loss),
            val_miou: validation.as_ref().and_then(|v| v.iou.miou()),
            learning_rate,
            improved,
            current_frames,
            replayed_frames,
        };
        if improved {
            best = Some((model.valid(), epoch, monitored));
            since_best = 0;
        } else {
            since_best += 1;
        }
        learning_rate = plateau.observe(monitored, learning_rate);
        tracing::debug!(?stats, "stage epoch");
        let flow = progress(&stats);
        history.push(stats);
        if flow.is_break() {
            stop = StopReason::Cancelled;
            break;
        }
        if since_best >= train.early_stopping_patience && !improved {
            stop = StopReason::EarlyStopping;
            break;
        }
    }
    let (best_model, best_epoch, best_loss) = best.unwrap_or_else(|| (model.valid(), 0, f64::NAN));
    let report = StageReport {
        strategy: continual.strategy,
        epochs: history.len(),
        best_epoch,
        best_loss,
        history,
        stop,
        fisher_frames,
    };
    Ok((best_model, report))
}

/// Hold-out figures of `model` on each task, as the registry records them:
/// `<name>/miou` (mean IoU of the two classes over labelled pixels) and `<name>/loss`.
/// Tasks without frames are left out.
pub fn evaluate_tasks<T: Borrow<TaskSamples>>(
    model: &FastScnn,
    tasks: &[T],
    batch_size: usize,
) -> Result<BTreeMap<String, f64>, ModelError> {
    let mut metrics = BTreeMap::new();
    for task in tasks {
        let task = task.borrow();
        if task.samples.is_empty() {
            continue;
        }
        let evaluation = evaluate(model, &task.samples, batch_size)?;
        if let Some(miou) = evaluation.iou.miou() {
            metrics.insert(format!("{}/miou", task.name), miou);
        }
        metrics.insert(format!("{}/loss", task.name), evaluation.loss);
    }
    Ok(metrics)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{samples, tiny_model};

    fn quick(epochs: usize) -> TrainConfig {
        TrainConfig::new()
            .with_batch_size(4)
            .with_learning_rate(5e-3)
            .with_max_epochs(epochs)
            .with_early_stopping_patience(epochs)
            .with_flip(false)
            .with_brightness_jitter(0.0)
            .with_hue_jitter(0.0)
            .with_seed(11)
    }

    fn continual(strategy: Strategy) -> ContinualConfig {
        ContinualConfig { strategy, ewc_fisher_frames: 4, ..ContinualConfig::default() }
    }

    #[test]
    fn replay_by_ratio_trains_on_the_configured_share_of_past_frames() {
        let current = samples(8, 0, 32);
        let memory = vec![TaskSamples::new("source", samples(6, 100, 32))];
        let data = StageData { current: &current, holdout: &[], memory: &memory, cancel: None };
        let config = ContinualConfig { replay_ratio: 3.0, ..continual(Strategy::ReplayRatio) };
        let (_, report) =
            run_stage(tiny_model(1), data, &config, &quick(1), &mut |_| ControlFlow::Continue(())).unwrap();
        let epoch = &report.history[0];
        assert_eq!((epoch.current_frames, epoch.replayed_frames), (8, 3), "{epoch:?}");
        assert_eq!(epoch.extra_loss, None);
    }

    #[test]
    fn a_cancelled_stage_stops_between_batches() {
        let current = samples(8, 0, 32);
        let cancel = std::sync::atomic::AtomicBool::new(true);
        let data = StageData { current: &current, holdout: &[], memory: &[], cancel: Some(&cancel) };
        let (_, report) = run_stage(tiny_model(1), data, &continual(Strategy::Finetune), &quick(5), &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!(report.stop, StopReason::Cancelled);
        assert!(report.history.is_empty(), "an epoch ran: {:?}", report.history);
    }

    #[test]
    fn every_strategy_runs_a_stage_and_the_regularisers_report_their_term() {
        let current = samples(4, 0, 32);
        let holdout = samples(2, 50, 32);
        let memory = vec![TaskSamples::new("source", samples(4, 100, 32))];
        for strategy in [
            Strategy::Finetune,
            Strategy::Replay,
            Strategy::ReplayRatio,
            Strategy::OutputDistillation,
            Strategy::FeatureDistillation,
            Strategy::Ewc,
        ] {
            let data = StageData { current: &current, holdout: &holdout, memory: &memory, cancel: None };
            let (model, report) =
                run_stage(tiny_model(1), data, &continual(strategy), &quick(2), &mut |_| ControlFlow::Continue(()))
                    .unwrap();
            assert_eq!(report.epochs, 2, "{strategy:?}");
            let regularised =
                matches!(strategy, Strategy::OutputDistillation | Strategy::FeatureDistillation | Strategy::Ewc);
            // The first epoch's first step starts at the teacher/anchor, later steps move away.
            assert_eq!(report.history[1].extra_loss.is_some_and(|e| e > 0.0), regularised, "{strategy:?}: {report:?}");
            let replays = matches!(strategy, Strategy::Replay | Strategy::ReplayRatio);
            assert_eq!(report.history[0].replayed_frames > 0, replays, "{strategy:?}");
            assert_eq!(report.fisher_frames, if strategy == Strategy::Ewc { 4 } else { 0 });
            let metrics = evaluate_tasks(&model, &memory, 4).unwrap();
            assert!(metrics.contains_key("source/miou") && metrics.contains_key("source/loss"), "{metrics:?}");
        }
    }

    #[test]
    fn ewc_without_past_frames_is_a_clear_error() {
        let current = samples(2, 0, 32);
        let data = StageData { current: &current, holdout: &[], memory: &[], cancel: None };
        let result =
            run_stage(tiny_model(1), data, &continual(Strategy::Ewc), &quick(1), &mut |_| ControlFlow::Continue(()));
        assert!(matches!(result, Err(StageError::NoMemoryForEwc)));
    }
}
