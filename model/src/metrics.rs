//! Intersection over union, accumulated over images, and a model's IoU inside the LiDAR field
//! of view and over the whole image ([`evaluate_regions`]).

use std::borrow::Borrow;

use burn::module::Module;

use crate::error::ModelError;
use crate::inference::argmax_masks;
use crate::loss::masked_cross_entropy_sum;
use crate::model::FastScnn;
use crate::train::{Sample, make_batch};

/// Per-class intersection and union pixel counts over any number of images.
///
/// A pixel counts if its label is a class (`< classes`; [`crate::IGNORE_LABEL`] and any other
/// value are skipped) and, when a mask is given, the mask is true there (e.g. inside the LiDAR
/// field of view). Use one accumulator per region ("inside the field-of-view mask", "whole
/// image").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IouAccumulator {
    intersection: Vec<u64>,
    union: Vec<u64>,
    pixels: u64,
}

impl IouAccumulator {
    /// An empty accumulator for `classes` classes.
    pub fn new(classes: usize) -> Self {
        IouAccumulator { intersection: vec![0; classes], union: vec![0; classes], pixels: 0 }
    }

    /// Adds one image (or a batch, concatenated): predicted and true labels per pixel, and an
    /// optional mask of the pixels to count.
    ///
    /// # Panics
    ///
    /// Panics if the lengths differ.
    pub fn update(&mut self, predictions: &[u8], labels: &[u8], mask: Option<&[bool]>) {
        assert_eq!(predictions.len(), labels.len(), "predictions and labels must have one value per pixel");
        if let Some(mask) = mask {
            assert_eq!(mask.len(), labels.len(), "the mask must have one value per pixel");
        }
        let classes = self.intersection.len();
        for (i, (&p, &l)) in predictions.iter().zip(labels).enumerate() {
            let (p, l) = (p as usize, l as usize);
            if l >= classes || mask.is_some_and(|m| !m[i]) {
                continue;
            }
            self.pixels += 1;
            self.union[l] += 1;
            if p == l {
                self.intersection[l] += 1;
            } else if p < classes {
                self.union[p] += 1;
            }
        }
    }

    /// Adds another accumulator's counts (e.g. one per worker).
    ///
    /// # Panics
    ///
    /// Panics if the class counts differ.
    pub fn merge(&mut self, other: &IouAccumulator) {
        assert_eq!(self.intersection.len(), other.intersection.len(), "class counts differ");
        for c in 0..self.intersection.len() {
            self.intersection[c] += other.intersection[c];
            self.union[c] += other.union[c];
        }
        self.pixels += other.pixels;
    }

    /// IoU per class; `None` for a class that appears in neither predictions nor labels.
    pub fn iou(&self) -> Vec<Option<f64>> {
        self.intersection
            .iter()
            .zip(&self.union)
            .map(|(&i, &u)| if u == 0 { None } else { Some(i as f64 / u as f64) })
            .collect()
    }

    /// Mean IoU over the classes that appear; `None` if no pixel was counted.
    pub fn miou(&self) -> Option<f64> {
        let present: Vec<f64> = self.iou().into_iter().flatten().collect();
        if present.is_empty() { None } else { Some(present.iter().sum::<f64>() / present.len() as f64) }
    }

    /// Pixels counted so far.
    pub fn pixels(&self) -> u64 {
        self.pixels
    }

    /// Per-class (intersection, union) counts.
    pub fn counts(&self) -> Vec<(u64, u64)> {
        self.intersection.iter().copied().zip(self.union.iter().copied()).collect()
    }
}

/// A model's loss and IoU on frames, over the whole image and inside the field-of-view mask.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionEvaluation {
    /// Mean cross-entropy over all labelled pixels (0 if there are none).
    pub loss: f64,
    pub labelled_pixels: u64,
    /// IoU over the labelled pixels of the whole images.
    pub full: IouAccumulator,
    /// IoU over the labelled pixels inside the field of view, of the frames that have a mask.
    pub fov: IouAccumulator,
    /// Frames that had a field-of-view mask.
    pub fov_frames: usize,
}

/// Evaluates `model` on `samples` in batches of `batch_size` (inference mode, no augmentation):
/// loss, IoU over whole images, and IoU inside `fov[i]` for the frames that have one (`fov` is
/// empty or has one entry per sample; `None` frames count for the whole image only).
pub fn evaluate_regions<S: Borrow<Sample>>(
    model: &FastScnn,
    samples: &[S],
    fov: &[Option<&[bool]>],
    batch_size: usize,
) -> Result<RegionEvaluation, ModelError> {
    if !fov.is_empty() && fov.len() != samples.len() {
        return Err(ModelError::input(format!("{} FOV masks for {} samples", fov.len(), samples.len())));
    }
    let model = model.valid();
    let device = model.device();
    let classes = model.num_classes();
    let mut evaluation = RegionEvaluation {
        loss: 0.0,
        labelled_pixels: 0,
        full: IouAccumulator::new(classes),
        fov: IouAccumulator::new(classes),
        fov_frames: 0,
    };
    let mut loss_sum = 0f64;
    let batch_size = batch_size.max(1);
    for (b, chunk) in samples.chunks(batch_size).enumerate() {
        let batch = make_batch(chunk, None, &device)?;
        let logits = model.forward(batch.images);
        let (sum, count) = masked_cross_entropy_sum(logits.clone(), batch.labels);
        loss_sum += sum.into_scalar::<f32>() as f64;
        evaluation.labelled_pixels += count.into_scalar::<f32>() as u64;
        for (i, (prediction, sample)) in argmax_masks(logits).iter().zip(chunk).enumerate() {
            let labels = &sample.borrow().labels;
            evaluation.full.update(prediction, labels, None);
            if let Some(Some(mask)) = fov.get(b * batch_size + i) {
                if mask.len() != labels.len() {
                    return Err(ModelError::input(format!(
                        "FOV mask {} has {} pixels, its sample {}",
                        b * batch_size + i,
                        mask.len(),
                        labels.len()
                    )));
                }
                evaluation.fov.update(prediction, labels, Some(mask));
                evaluation.fov_frames += 1;
            }
        }
    }
    if evaluation.labelled_pixels > 0 {
        evaluation.loss = loss_sum / evaluation.labelled_pixels as f64;
    }
    Ok(evaluation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_counts_labelled_masked_pixels_only() {
        let mut acc = IouAccumulator::new(2);
        // pixel:        0  1  2  3    4  5
        let predicted = [0, 0, 1, 1, 1, 0];
        let labels = [0, 1, 1, 1, 255, 0];
        let mask = [true, true, true, true, true, false];
        acc.update(&predicted, &labels, Some(&mask));
        // class 0: intersection {0}, union {0, 1} -> 1/2; class 1: intersection {2, 3}, union {1, 2, 3} -> 2/3
        assert_eq!(acc.counts(), vec![(1, 2), (2, 3)]);
        assert_eq!(acc.pixels(), 4);
        let miou = acc.miou().unwrap();
        assert!((miou - (0.5 + 2.0 / 3.0) / 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_class_absent_everywhere_is_left_out_of_the_mean() {
        let mut acc = IouAccumulator::new(2);
        acc.update(&[0, 0], &[0, 0], None);
        assert_eq!(acc.iou(), vec![Some(1.0), None]);
        assert_eq!(acc.miou(), Some(1.0));
        assert_eq!(IouAccumulator::new(2).miou(), None);
    }

    #[test]
    fn merging_equals_updating_with_both() {
        let (p1, l1, p2, l2) = ([0, 1, 1], [0, 0, 1], [1, 1], [1, 0]);
        let mut a = IouAccumulator::new(2);
        a.update(&p1, &l1, None);
        let mut b = IouAccumulator::new(2);
        b.update(&p2, &l2, None);
        a.merge(&b);
        let mut both = IouAccumulator::new(2);
        both.update(&[0, 1, 1, 1, 1], &[0, 0, 1, 1, 0], None);
        assert_eq!(a, both);
    }

    #[test]
    fn region_evaluation_agrees_with_evaluate_over_the_image_and_counts_only_the_fov_inside_it() {
        use crate::{FastScnnConfig, cpu_device, evaluate, segment};
        let (h, w) = (32, 64);
        let model = FastScnnConfig::new().with_input_height(h).with_input_width(w).init(&cpu_device());
        let frames: Vec<Sample> = (0..3)
            .map(|k| Sample {
                rgb: (0..h * w * 3).map(|i| ((i * (k + 3)) % 251) as u8).collect(),
                labels: (0..h * w)
                    .map(|p| {
                        if p % w < 20 {
                            1
                        } else if p % 7 == 0 {
                            255
                        } else {
                            0
                        }
                    })
                    .collect(),
                height: h,
                width: w,
            })
            .collect();
        let left_half: Vec<bool> = (0..h * w).map(|p| p % w < w / 2).collect();
        let fov = [Some(left_half.as_slice()), None, Some(left_half.as_slice())];
        let regions = evaluate_regions(&model, &frames, &fov, 2).unwrap();
        let plain = evaluate(&model, &frames, 3).unwrap();
        assert_eq!(regions.full, plain.iou);
        assert!((regions.loss - plain.loss).abs() < 1e-5 * plain.loss.max(1.0));
        assert_eq!(regions.fov_frames, 2);
        let images: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_slice()).collect();
        let masks = segment(&model, &images, h, w).unwrap();
        let mut expected = IouAccumulator::new(2);
        for k in [0, 2] {
            expected.update(&masks[k], &frames[k].labels, Some(&left_half));
        }
        assert_eq!(regions.fov, expected);
        assert!(evaluate_regions(&model, &frames, &fov[..2], 2).is_err());
    }
}
