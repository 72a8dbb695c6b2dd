//! Cross-entropy over labelled pixels only.

use burn::prelude::*;
use burn::tensor::activation::log_softmax;

/// The label of pixels without a label (pseudolabels the projection did not reach).
pub const IGNORE_LABEL: u8 = 255;

/// Mean cross-entropy over the labelled pixels.
///
/// `logits`: `[N, C, H, W]` class scores; `labels`: `[N, H, W]` class indices. A pixel whose
/// label is not a class (`>= C`, by convention [`IGNORE_LABEL`]) counts neither in the sum nor
/// in the mean and gets no gradient: its logits may be anything, NaN and infinity included.
/// With no labelled pixel the loss is 0 (and so is its gradient), never NaN.
///
/// Only the labels are ignored: the image at an ignored pixel still reaches labelled pixels
/// through the receptive field and the group-norm statistics, as it should.
pub fn masked_cross_entropy(logits: Tensor<4>, labels: Tensor<3, Int>) -> Tensor<1> {
    let (sum, count) = masked_cross_entropy_sum(logits, labels);
    sum / count.clamp_min(1.0)
}

/// The sum of the per-pixel cross-entropy over labelled pixels, and their count (both `[1]`), to
/// average over several batches exactly.
pub fn masked_cross_entropy_sum(logits: Tensor<4>, labels: Tensor<3, Int>) -> (Tensor<1>, Tensor<1>) {
    let [n, classes, h, w] = logits.dims();
    assert_eq!(labels.dims(), [n, h, w], "labels must be [N, H, W] of logits [N, C, H, W]");
    let ignored = labels.clone().greater_equal_elem(classes as i64).bool_or(labels.clone().lower_elem(0));
    let safe_labels = labels.mask_fill(ignored.clone(), 0);
    // Ignored logits are replaced before the softmax, so a NaN there cannot reach the sum.
    let logits = logits.mask_fill(ignored.clone().unsqueeze_dim::<4>(1).expand([n, classes, h, w]), 0.0);
    let picked: Tensor<3> = log_softmax(logits, 1).gather(1, safe_labels.unsqueeze_dim(1)).squeeze_dim(1);
    let nll = picked.neg().mask_fill(ignored.clone(), 0.0);
    let count = ignored.bool_not().float().sum();
    (nll.sum(), count)
}
