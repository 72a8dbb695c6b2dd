//! Training: the paper's recipe (Adam, batch 10, 10 % hold-out, early stopping with patience 20
//! restoring the best weights, reduce-on-plateau, flip/brightness/hue augmentation) as an epoch
//! loop, [`train`], built from pieces a caller can use on its own: [`make_batch`] (with an
//! [`Augmenter`]), [`train_step`] (one Adam step, with an optional extra loss term),
//! [`evaluate`], [`ReduceOnPlateau`].
//!
//! Continual learning adds terms through the extra-loss hook: it sees the model, the batch and
//! this step's logits and features, and returns a scalar to add (output or feature
//! distillation against a frozen teacher, an EWC penalty), or `None`. Replay is a matter of the
//! samples: pass the current and replayed frames together to [`train`], or compose batches
//! yourself and call [`train_step`].

use std::borrow::Borrow;
use std::ops::ControlFlow;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;

use crate::error::ModelError;
use crate::inference::argmax_masks;
use crate::loss::masked_cross_entropy_sum;
use crate::metrics::IouAccumulator;
use crate::model::{FastScnn, INPUT_MULTIPLE};
use crate::rng::SplitMix64;

/// How [`train`] trains (paper appendix, "Details on the Segmentation Training"; the fields and
/// defaults mirror planloc-config's `TrainingConfig`).
#[derive(Config, Debug)]
pub struct TrainConfig {
    /// Frames per Adam step.
    #[config(default = 10)]
    pub batch_size: usize,
    /// Initial learning rate: 1e-4 to pretrain, 1e-5 to adapt to a building.
    #[config(default = 1e-4)]
    pub learning_rate: f64,
    /// Upper bound on epochs.
    #[config(default = 100)]
    pub max_epochs: usize,
    /// Stop after this many epochs without a lower validation loss (the best weights are kept).
    #[config(default = 20)]
    pub early_stopping_patience: usize,
    /// Share of the frames held out for validation (at least one frame when positive and there
    /// are two or more). With no hold-out the training loss is monitored instead.
    #[config(default = 0.1)]
    pub validation_fraction: f64,
    /// Multiply the learning rate by `plateau_factor` after this many epochs without a lower
    /// validation loss.
    #[config(default = 5)]
    pub plateau_patience: usize,
    /// See `plateau_patience`.
    #[config(default = 0.5)]
    pub plateau_factor: f64,
    /// Seed of the hold-out split, the shuffling and the augmentation: same seed, same run.
    #[config(default = 0)]
    pub seed: u64,
    /// Augmentation: flip left-right with probability 1/2.
    #[config(default = true)]
    pub flip: bool,
    /// Augmentation: add a brightness offset uniform in +-this share of full scale.
    #[config(default = 0.2)]
    pub brightness_jitter: f64,
    /// Augmentation: rotate the hue by up to +-this share of the hue circle.
    #[config(default = 0.05)]
    pub hue_jitter: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig::new()
    }
}

impl TrainConfig {
    /// Checks the ranges; the message names the field.
    pub fn check(&self) -> Result<(), ModelError> {
        let bad = |field: &str, what: String| Err(ModelError::input(format!("TrainConfig.{field} {what}")));
        if self.batch_size == 0 {
            return bad("batch_size", "is 0, must be at least 1".into());
        }
        if self.max_epochs == 0 {
            return bad("max_epochs", "is 0, must be at least 1".into());
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad("learning_rate", format!("is {}, must be positive", self.learning_rate));
        }
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return bad("validation_fraction", format!("is {}, must be in [0, 1)", self.validation_fraction));
        }
        if !(self.plateau_factor > 0.0 && self.plateau_factor <= 1.0) {
            return bad("plateau_factor", format!("is {}, must be in (0, 1]", self.plateau_factor));
        }
        if !(0.0..=1.0).contains(&self.brightness_jitter) {
            return bad("brightness_jitter", format!("is {}, must be in [0, 1]", self.brightness_jitter));
        }
        if !(0.0..=0.5).contains(&self.hue_jitter) {
            return bad("hue_jitter", format!("is {}, must be in [0, 0.5]", self.hue_jitter));
        }
        Ok(())
    }
}

/// One labelled frame in memory: interleaved 8-bit RGB and one label per pixel (0 background,
/// 1 foreground, [`crate::IGNORE_LABEL`] unlabelled), row-major, `height` x `width` (positive
/// multiples of 32: the network size).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sample {
    pub rgb: Vec<u8>,
    pub labels: Vec<u8>,
    pub height: usize,
    pub width: usize,
}

impl Sample {
    fn check(&self) -> Result<(), String> {
        let (h, w) = (self.height, self.width);
        if h == 0 || w == 0 || !h.is_multiple_of(INPUT_MULTIPLE) || !w.is_multiple_of(INPUT_MULTIPLE) {
            return Err(format!("is {h}x{w}, each side must be a positive multiple of {INPUT_MULTIPLE}"));
        }
        if self.rgb.len() != h * w * 3 {
            return Err(format!("has {} RGB bytes, {h}x{w} needs {}", self.rgb.len(), h * w * 3));
        }
        if self.labels.len() != h * w {
            return Err(format!("has {} labels, {h}x{w} needs {}", self.labels.len(), h * w));
        }
        Ok(())
    }
}

/// Seeded random left-right flip, brightness offset and hue rotation, drawn per frame.
#[derive(Debug, Clone)]
pub struct Augmenter {
    flip: bool,
    brightness_jitter: f32,
    hue_jitter: f32,
    rng: SplitMix64,
}

impl Augmenter {
    /// An augmenter; `brightness_jitter` is a share of full scale, `hue_jitter` of the hue circle.
    pub fn new(flip: bool, brightness_jitter: f64, hue_jitter: f64, seed: u64) -> Self {
        Augmenter {
            flip,
            brightness_jitter: brightness_jitter as f32,
            hue_jitter: hue_jitter as f32,
            rng: SplitMix64::new(seed, 0xA46),
        }
    }

    /// The augmenter `config` asks for.
    pub fn from_config(config: &TrainConfig) -> Self {
        Augmenter::new(config.flip, config.brightness_jitter, config.hue_jitter, config.seed)
    }

    /// Writes one frame as network input (3 planes, `0..=1`) and labels, augmented.
    fn apply(&mut self, sample: &Sample, planes: &mut [f32], labels: &mut [i64]) {
        // Three draws per frame whatever is enabled, so a flag leaves the other draws alone.
        let flip = self.rng.next_f64() < 0.5 && self.flip;
        let brightness = self.rng.symmetric(1.0) as f32 * self.brightness_jitter;
        let hue = self.rng.symmetric(1.0) as f32 * self.hue_jitter;
        write_frame(sample, flip, brightness, hue, planes, labels);
    }
}

fn write_frame(sample: &Sample, flip: bool, brightness: f32, hue: f32, planes: &mut [f32], labels: &mut [i64]) {
    let (h, w) = (sample.height, sample.width);
    let plane = h * w;
    for y in 0..h {
        for x in 0..w {
            let src = y * w + if flip { w - 1 - x } else { x };
            let dst = y * w + x;
            let px = &sample.rgb[src * 3..src * 3 + 3];
            let mut rgb = [px[0] as f32 / 255.0, px[1] as f32 / 255.0, px[2] as f32 / 255.0];
            if hue != 0.0 {
                rgb = rotate_hue(rgb, hue);
            }
            for (c, v) in rgb.iter().enumerate() {
                planes[c * plane + dst] = (v + brightness).clamp(0.0, 1.0);
            }
            labels[dst] = sample.labels[src] as i64;
        }
    }
}

/// Rotates the hue of an RGB colour (`0..=1`) by `turns` of the hue circle, keeping its HSV
/// saturation and value.
fn rotate_hue([r, g, b]: [f32; 3], turns: f32) -> [f32; 3] {
    let max = r.max(g).max(b);
    let chroma = max - r.min(g).min(b);
    if chroma <= 0.0 {
        return [r, g, b];
    }
    let sector = if max == r {
        ((g - b) / chroma).rem_euclid(6.0)
    } else if max == g {
        (b - r) / chroma + 2.0
    } else {
        (r - g) / chroma + 4.0
    };
    let h = (sector + turns * 6.0).rem_euclid(6.0);
    let x = chroma * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r1, g1, b1) = match h as u32 {
        0 => (chroma, x, 0.0),
        1 => (x, chroma, 0.0),
        2 => (0.0, chroma, x),
        3 => (0.0, x, chroma),
        4 => (x, 0.0, chroma),
        _ => (chroma, 0.0, x),
    };
    let m = max - chroma;
    [r1 + m, g1 + m, b1 + m]
}

/// A batch on a device: images `[N, 3, H, W]` in `0..=1`, labels `[N, H, W]`.
#[derive(Debug, Clone)]
pub struct Batch {
    pub images: Tensor<4>,
    pub labels: Tensor<3, Int>,
}

/// Stacks frames (all the same size) into a batch on `device`, augmented if an augmenter is
/// given (training) and as they are otherwise (validation, evaluation).
pub fn make_batch<S: Borrow<Sample>>(
    samples: &[S],
    mut augmenter: Option<&mut Augmenter>,
    device: &Device,
) -> Result<Batch, ModelError> {
    let Some(first) = samples.first() else {
        return Err(ModelError::input("a batch needs at least one sample"));
    };
    let (h, w) = (first.borrow().height, first.borrow().width);
    let plane = h * w;
    let mut images = vec![0f32; samples.len() * 3 * plane];
    let mut labels = vec![0i64; samples.len() * plane];
    for (i, sample) in samples.iter().enumerate() {
        let sample = sample.borrow();
        sample.check().map_err(|e| ModelError::input(format!("sample {i} of the batch {e}")))?;
        if (sample.height, sample.width) != (h, w) {
            return Err(ModelError::input(format!(
                "sample {i} of the batch is {}x{}, the first is {h}x{w}",
                sample.height, sample.width
            )));
        }
        let out = &mut images[i * 3 * plane..(i + 1) * 3 * plane];
        let out_labels = &mut labels[i * plane..(i + 1) * plane];
        match augmenter.as_deref_mut() {
            Some(augmenter) => augmenter.apply(sample, out, out_labels),
            None => write_frame(sample, false, 0.0, 0.0, out, out_labels),
        }
    }
    let n = samples.len();
    Ok(Batch {
        images: Tensor::from_data(TensorData::new(images, [n, 3, h, w]), device),
        labels: Tensor::from_data(TensorData::new(labels, [n, h, w]), device),
    })
}

/// What an extra loss term sees: the model being trained, the batch, and this step's logits
/// and features (from [`FastScnn::forward_with_features`], tracked for gradients).
pub struct StepContext<'a> {
    pub model: &'a FastScnn,
    pub batch: &'a Batch,
    pub logits: &'a Tensor<4>,
    pub features: &'a Tensor<4>,
}

/// An extra loss term added to the cross-entropy (distillation, EWC, ...): a scalar `[1]`
/// tensor, or `None` for nothing this step.
pub type ExtraLoss<'a> = dyn Fn(&StepContext<'_>) -> Option<Tensor<1>> + 'a;

/// The extra loss of plain training: none.
pub fn no_extra_loss(_: &StepContext<'_>) -> Option<Tensor<1>> {
    None
}

/// The outcome of one [`train_step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Mean cross-entropy over the batch's labelled pixels (before the step).
    pub cross_entropy: f64,
    /// The extra term, if the hook returned one.
    pub extra: Option<f64>,
    /// Labelled pixels in the batch.
    pub labelled_pixels: u64,
}

impl StepOutcome {
    /// Cross-entropy plus the extra term: the loss that was minimised.
    pub fn total(&self) -> f64 {
        self.cross_entropy + self.extra.unwrap_or(0.0)
    }
}

/// Adam as the paper's Keras code uses it (betas 0.9/0.999, epsilon 1e-7).
pub fn adam() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-7).init()
}

/// One optimiser step on one batch: forward, masked cross-entropy (+ the extra term), backward,
/// Adam at `learning_rate`. Puts the model in training mode (autodiff) if it is not. A batch
/// without labelled pixels and without an extra term changes nothing.
pub fn train_step(
    model: FastScnn,
    optimizer: &mut ModuleOptimizer,
    batch: &Batch,
    learning_rate: f64,
    extra: &ExtraLoss<'_>,
) -> (FastScnn, StepOutcome) {
    let model = model.train();
    let (logits, features) = model.forward_with_features(batch.images.clone());
    let extra_term = extra(&StepContext { model: &model, batch, logits: &logits, features: &features });
    let (sum, count) = masked_cross_entropy_sum(logits, batch.labels.clone());
    let labelled_pixels = count.clone().into_scalar::<f32>() as u64;
    let cross_entropy = sum / count.clamp_min(1.0);
    let outcome = StepOutcome {
        cross_entropy: cross_entropy.clone().into_scalar::<f32>() as f64,
        extra: extra_term.as_ref().map(|e| e.clone().into_scalar::<f32>() as f64),
        labelled_pixels,
    };
    if labelled_pixels == 0 && extra_term.is_none() {
        return (model, outcome);
    }
    let loss = match extra_term {
        Some(term) => cross_entropy + term,
        None => cross_entropy,
    };
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    (optimizer.step(learning_rate, model, grads), outcome)
}

/// Loss and IoU of a model on frames, without augmentation.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Mean cross-entropy over all labelled pixels (0 if there are none).
    pub loss: f64,
    pub labelled_pixels: u64,
    /// IoU over the labelled pixels of the whole images.
    pub iou: IouAccumulator,
}

/// Evaluates `model` on `samples` in batches of `batch_size` (in inference mode).
pub fn evaluate<S: Borrow<Sample>>(
    model: &FastScnn,
    samples: &[S],
    batch_size: usize,
) -> Result<Evaluation, ModelError> {
    let model = model.valid();
    let device = model.device();
    let mut iou = IouAccumulator::new(model.num_classes());
    let (mut sum, mut pixels) = (0f64, 0u64);
    for chunk in samples.chunks(batch_size.max(1)) {
        let batch = make_batch(chunk, None, &device)?;
        let logits = model.forward(batch.images);
        let (s, c) = masked_cross_entropy_sum(logits.clone(), batch.labels);
        sum += s.into_scalar::<f32>() as f64;
        pixels += c.into_scalar::<f32>() as u64;
        for (prediction, sample) in argmax_masks(logits).iter().zip(chunk) {
            iou.update(prediction, &sample.borrow().labels, None);
        }
    }
    Ok(Evaluation { loss: if pixels == 0 { 0.0 } else { sum / pixels as f64 }, labelled_pixels: pixels, iou })
}

/// Keras' `ReduceLROnPlateau` (no cooldown, no minimum): after `patience` epochs without a
/// lower loss, multiply the learning rate by `factor`.
#[derive(Debug, Clone)]
pub struct ReduceOnPlateau {
    factor: f64,
    patience: usize,
    best: f64,
    waited: usize,
}

impl ReduceOnPlateau {
    pub fn new(factor: f64, patience: usize) -> Self {
        ReduceOnPlateau { factor, patience, best: f64::INFINITY, waited: 0 }
    }

    /// Takes an epoch's monitored loss and the current learning rate; returns the next one.
    pub fn observe(&mut self, loss: f64, learning_rate: f64) -> f64 {
        if loss < self.best {
            self.best = loss;
            self.waited = 0;
            return learning_rate;
        }
        self.waited += 1;
        if self.waited >= self.patience {
            self.waited = 0;
            learning_rate * self.factor
        } else {
            learning_rate
        }
    }
}

/// One epoch of [`train`].
#[derive(Debug, Clone, PartialEq)]
pub struct EpochStats {
    /// 1-based.
    pub epoch: usize,
    /// Mean cross-entropy of the epoch's training steps (per labelled pixel, augmented frames).
    pub train_loss: f64,
    /// Mean extra term over the steps that had one.
    pub extra_loss: Option<f64>,
    /// Cross-entropy on the hold-out after the epoch; `None` without a hold-out.
    pub val_loss: Option<f64>,
    /// Mean IoU on the hold-out after the epoch.
    pub val_miou: Option<f64>,
    /// The learning rate the epoch trained with.
    pub learning_rate: f64,
    /// Whether the monitored loss (validation, or training without a hold-out) was the best so far.
    pub improved: bool,
}

/// Why [`train`] stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    MaxEpochs,
    EarlyStopping,
    /// The progress callback asked to stop.
    Cancelled,
}

/// What [`train`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    /// Epochs run.
    pub epochs: usize,
    /// The epoch whose weights were returned (1-based).
    pub best_epoch: usize,
    /// Its monitored loss (validation loss, or training loss without a hold-out).
    pub best_val_loss: f64,
    /// Training frames and hold-out frames.
    pub train_frames: usize,
    pub val_frames: usize,
    pub history: Vec<EpochStats>,
    pub stop: StopReason,
}

/// The hold-out split [`train`] makes of `count` frames: (training indices, validation
/// indices), seeded. `round(count * fraction)` frames are held out, at least one when `fraction`
/// is positive and `count >= 2`, and never all of them.
pub fn holdout_split(count: usize, fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..count).collect();
    SplitMix64::new(seed, 0x5B1).shuffle(&mut order);
    let mut n_val = (count as f64 * fraction.clamp(0.0, 1.0)).round() as usize;
    if fraction > 0.0 && count >= 2 {
        n_val = n_val.clamp(1, count - 1);
    } else if count < 2 {
        n_val = 0;
    }
    let train = order.split_off(n_val);
    (train, order)
}

/// Trains `model` on `samples` (all the same size) as `config` says and returns the weights of
/// the epoch with the lowest validation loss (in inference mode; `.train()` continues), with a
/// report. `extra` adds a loss term per step ([`no_extra_loss`] for none); `progress` sees every
/// epoch and may stop the run with `ControlFlow::Break(())`.
///
/// Runs on the model's device. The hold-out split, shuffling and augmentation depend on
/// `config.seed` alone; on the CPU the same seed and model give the same run, bit for bit.
pub fn train<S: Borrow<Sample>>(
    model: FastScnn,
    samples: &[S],
    config: &TrainConfig,
    extra: &ExtraLoss<'_>,
    progress: &mut dyn FnMut(&EpochStats) -> ControlFlow<()>,
) -> Result<(FastScnn, TrainReport), ModelError> {
    train_observing(model, samples, config, extra, &mut |stats, _| progress(stats))
}

/// [`train`], with the model after each epoch passed to `progress` too (e.g. to write a
/// checkpoint when `stats.improved`: the best weights so far).
pub fn train_observing<S: Borrow<Sample>>(
    model: FastScnn,
    samples: &[S],
    config: &TrainConfig,
    extra: &ExtraLoss<'_>,
    progress: &mut dyn FnMut(&EpochStats, &FastScnn) -> ControlFlow<()>,
) -> Result<(FastScnn, TrainReport), ModelError> {
    config.check()?;
    let Some(first) = samples.first() else {
        return Err(ModelError::input("train needs at least one sample"));
    };
    let size = (first.borrow().height, first.borrow().width);
    for (i, sample) in samples.iter().enumerate() {
        let sample = sample.borrow();
        sample.check().map_err(|e| ModelError::input(format!("training sample {i} {e}")))?;
        if (sample.height, sample.width) != size {
            return Err(ModelError::input(format!(
                "training sample {i} is {}x{}, sample 0 is {}x{}",
                sample.height, sample.width, size.0, size.1
            )));
        }
    }

    let (mut train_idx, val_idx) = holdout_split(samples.len(), config.validation_fraction, config.seed);
    let val: Vec<&Sample> = val_idx.iter().map(|&i| samples[i].borrow()).collect();

    let mut shuffle = SplitMix64::new(config.seed, 0x5F1);
    let mut augmenter = Augmenter::from_config(config);
    let mut optimizer = adam();
    let mut plateau = ReduceOnPlateau::new(config.plateau_factor, config.plateau_patience);
    let mut learning_rate = config.learning_rate;
    let mut model = model.train();
    let device = model.device();

    let mut best: Option<(FastScnn, usize, f64)> = None;
    let mut since_best = 0;
    let mut history = Vec::new();
    let mut stop = StopReason::MaxEpochs;
    for epoch in 1..=config.max_epochs {
        shuffle.shuffle(&mut train_idx);
        let (mut ce_sum, mut ce_pixels, mut extra_sum, mut extra_steps) = (0f64, 0u64, 0f64, 0usize);
        for chunk in train_idx.chunks(config.batch_size) {
            let frames: Vec<&Sample> = chunk.iter().map(|&i| samples[i].borrow()).collect();
            let batch = make_batch(&frames, Some(&mut augmenter), &device)?;
            let (next, outcome) = train_step(model, &mut optimizer, &batch, learning_rate, extra);
            model = next;
            ce_sum += outcome.cross_entropy * outcome.labelled_pixels as f64;
            ce_pixels += outcome.labelled_pixels;
            if let Some(e) = outcome.extra {
                extra_sum += e;
                extra_steps += 1;
            }
        }
        let train_loss = if ce_pixels == 0 { 0.0 } else { ce_sum / ce_pixels as f64 };
        let validation = if val.is_empty() { None } else { Some(evaluate(&model, &val, config.batch_size)?) };
        let monitored = validation.as_ref().map_or(train_loss, |v| v.loss);
        let improved = best.as_ref().is_none_or(|(_, _, loss)| monitored < *loss);
        let stats = EpochStats {
            epoch,
            train_loss,
            extra_loss: (extra_steps > 0).then(|| extra_sum / extra_steps as f64),
            val_loss: validation.as_ref().map(|v| v.loss),
            val_miou: validation.as_ref().and_then(|v| v.iou.miou()),
            learning_rate,
            improved,
        };
        if improved {
            best = Some((model.valid(), epoch, monitored));
            since_best = 0;
        } else {
            since_best += 1;
        }
        learning_rate = plateau.observe(monitored, learning_rate);
        let flow = progress(&stats, &model);
        history.push(stats);
        if flow.is_break() {
            stop = StopReason::Cancelled;
            break;
        }
        if since_best >= config.early_stopping_patience && !improved {
            stop = StopReason::EarlyStopping;
            break;
        }
    }
    let (best_model, best_epoch, best_val_loss) = best.unwrap_or_else(|| (model.valid(), 0, f64::NAN));
    let report = TrainReport {
        epochs: history.len(),
        best_epoch,
        best_val_loss,
        train_frames: train_idx.len(),
        val_frames: val.len(),
        history,
        stop,
    };
    Ok((best_model, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hue_rotation_by_a_third_turns_red_into_green_and_grey_stays_grey() {
        let green = rotate_hue([1.0, 0.0, 0.0], 1.0 / 3.0);
        assert!((green[0]).abs() < 1e-6 && (green[1] - 1.0).abs() < 1e-6 && green[2].abs() < 1e-6, "{green:?}");
        assert_eq!(rotate_hue([0.4, 0.4, 0.4], 0.2), [0.4, 0.4, 0.4]);
        let back = rotate_hue(rotate_hue([0.2, 0.5, 0.9], 0.1), -0.1);
        assert!(back.iter().zip([0.2, 0.5, 0.9]).all(|(a, b)| (a - b).abs() < 1e-5), "{back:?}");
    }

    #[test]
    fn the_plateau_rule_reduces_after_patience_epochs_without_improvement() {
        let mut p = ReduceOnPlateau::new(0.5, 2);
        let mut lr = 1.0;
        for loss in [1.0, 0.9, 0.95, 0.95] {
            lr = p.observe(loss, lr);
        }
        assert_eq!(lr, 0.5);
        lr = p.observe(0.8, lr);
        assert_eq!(lr, 0.5);
    }

    #[test]
    fn flipping_mirrors_image_and_labels_together() {
        let (h, w) = (32, 32);
        let rgb: Vec<u8> = (0..h * w).flat_map(|p| [(p % w) as u8, 0, 0]).collect();
        let labels: Vec<u8> = (0..h * w).map(|p| u8::from(p % w < 4)).collect();
        let sample = Sample { rgb, labels, height: h, width: w };
        let mut planes = vec![0f32; 3 * h * w];
        let mut out = vec![0i64; h * w];
        write_frame(&sample, true, 0.0, 0.0, &mut planes, &mut out);
        assert_eq!(planes[0], 31.0 / 255.0);
        assert_eq!(out[w - 1], 1);
        assert_eq!(out[0], 0);
    }
}
