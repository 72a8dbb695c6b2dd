//! From camera bytes to label masks: conversion, segmentation, resizing.

use std::borrow::Cow;

use burn::prelude::*;
use burn::tensor::activation::softmax;

use crate::error::ModelError;
use crate::kernels::resize::bilinear_forward;
use crate::model::{FastScnn, INPUT_MULTIPLE};

/// One image's segmentation.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// The most likely class per pixel, row-major `height * width` (0 background, 1 foreground).
    pub labels: Vec<u8>,
    /// Class probabilities, class-major: `probabilities[c * height * width + y * width + x]`.
    pub probabilities: Vec<f32>,
}

/// Checks that `images` are interleaved RGB of `height` x `width` (both positive multiples of 32).
fn check_images<I: AsRef<[u8]>>(images: &[I], height: usize, width: usize) -> Result<(), ModelError> {
    if images.is_empty() {
        return Err(ModelError::input("no images given"));
    }
    if height == 0 || width == 0 || !height.is_multiple_of(INPUT_MULTIPLE) || !width.is_multiple_of(INPUT_MULTIPLE) {
        return Err(ModelError::input(format!(
            "network input is {height}x{width}, each side must be a positive multiple of {INPUT_MULTIPLE} \
             (resize first, e.g. with resize_rgb_bilinear)"
        )));
    }
    for (i, image) in images.iter().enumerate() {
        let len = image.as_ref().len();
        if len != height * width * 3 {
            return Err(ModelError::input(format!(
                "image {i} has {len} bytes, {height}x{width} RGB needs {}",
                height * width * 3
            )));
        }
    }
    Ok(())
}

/// Converts interleaved 8-bit RGB images (row-major, `height * width * 3` bytes each) into the
/// network input `[N, 3, height, width]`, values in `0..=1`.
pub fn images_to_tensor<I: AsRef<[u8]>>(
    images: &[I],
    height: usize,
    width: usize,
    device: &Device,
) -> Result<Tensor<4>, ModelError> {
    check_images(images, height, width)?;
    let plane = height * width;
    let mut values = vec![0f32; images.len() * 3 * plane];
    for (n, image) in images.iter().enumerate() {
        let out = &mut values[n * 3 * plane..(n + 1) * 3 * plane];
        for (p, rgb) in image.as_ref().chunks_exact(3).enumerate() {
            for c in 0..3 {
                out[c * plane + p] = rgb[c] as f32 / 255.0;
            }
        }
    }
    Ok(Tensor::from_data(TensorData::new(values, [images.len(), 3, height, width]), device))
}

/// The label mask (argmax) of each image: `height * width` class indices, row-major.
///
/// `images` are interleaved 8-bit RGB at the network size (e.g. the three camera images of one
/// step, as one batch); resizing is the caller's ([`resize_rgb_bilinear`]). Runs on the
/// model's device; a model in training mode is evaluated without recording gradients.
pub fn segment<I: AsRef<[u8]>>(
    model: &FastScnn,
    images: &[I],
    height: usize,
    width: usize,
) -> Result<Vec<Vec<u8>>, ModelError> {
    let logits = logits_for(model, images, height, width)?;
    Ok(argmax_masks(logits))
}

/// The label mask of each image at `out_sizes[i]` (height, width; the camera's own size, say),
/// row-major.
///
/// Like [`segment`] followed by a resize of the labels, without the full-size scores: the
/// network's 1/8-size class scores are resized bilinearly straight to each output size and the
/// best class taken there. With two classes only their difference is resized (bilinear
/// resizing is linear, so its sign is the argmax of the resized scores). At the network's own
/// size this gives [`segment`]'s labels (up to rounding where the two scores tie); at another
/// size the labels follow the scores' smooth boundary instead of a nearest-neighbour resize.
pub fn segment_to_sizes<I: AsRef<[u8]>>(
    model: &FastScnn,
    images: &[I],
    height: usize,
    width: usize,
    out_sizes: &[(usize, usize)],
) -> Result<Vec<Vec<u8>>, ModelError> {
    if out_sizes.len() != images.len() {
        return Err(ModelError::input(format!("{} images but {} output sizes", images.len(), out_sizes.len())));
    }
    if let Some((h, w)) = out_sizes.iter().find(|&&(h, w)| h == 0 || w == 0 || h * w > MAX_MASK_PIXELS) {
        return Err(ModelError::input(format!(
            "output size {h}x{w}: masks must have between 1 and {MAX_MASK_PIXELS} pixels"
        )));
    }
    let coarse = run_for_inference(model, images, height, width, FastScnn::forward_coarse)?;
    let [_, classes, coarse_h, coarse_w] = coarse.dims();
    let scores: Vec<f32> = coarse.into_data().convert::<f32>().try_into_vec::<f32>().expect("converted to f32");
    let plane = coarse_h * coarse_w;
    Ok(scores
        .chunks_exact(classes * plane)
        .zip(out_sizes)
        .map(|(scores, &(out_h, out_w))| {
            let resize =
                |planes: &[f32], count: usize| bilinear_forward(planes, count, [coarse_h, coarse_w], [out_h, out_w]);
            if classes == 2 {
                let margin: Vec<f32> = scores[plane..].iter().zip(&scores[..plane]).map(|(f, b)| f - b).collect();
                resize(&margin, 1).iter().map(|&m| u8::from(m > 0.0)).collect()
            } else {
                best_class_per_pixel(&resize(scores, classes), classes, out_h * out_w)
            }
        })
        .collect())
}

/// The largest mask [`segment_to_sizes`] makes (a 16-megapixel camera), so that a wrong size
/// is an error and not an allocation of any size.
pub const MAX_MASK_PIXELS: usize = 4096 * 4096;

/// Argmax over `classes` class-major planes of `plane` values: the first class wins ties.
fn best_class_per_pixel(scores: &[f32], classes: usize, plane: usize) -> Vec<u8> {
    let mut best = vec![0u8; plane];
    let mut best_score = scores[..plane].to_vec();
    for class in 1..classes {
        for ((b, s), &v) in best.iter_mut().zip(&mut best_score).zip(&scores[class * plane..(class + 1) * plane]) {
            if v > *s {
                *s = v;
                *b = class as u8;
            }
        }
    }
    best
}

/// Like [`segment`], with the class probabilities as well.
pub fn segment_with_probabilities<I: AsRef<[u8]>>(
    model: &FastScnn,
    images: &[I],
    height: usize,
    width: usize,
) -> Result<Vec<Segmentation>, ModelError> {
    let logits = logits_for(model, images, height, width)?;
    let [n, classes, h, w] = logits.dims();
    let probabilities =
        softmax(logits.clone(), 1).into_data().convert::<f32>().try_into_vec::<f32>().expect("converted to f32");
    let per_image = classes * h * w;
    Ok(argmax_masks(logits)
        .into_iter()
        .enumerate()
        .take(n)
        .map(|(i, labels)| Segmentation {
            labels,
            probabilities: probabilities[i * per_image..(i + 1) * per_image].to_vec(),
        })
        .collect())
}

fn logits_for<I: AsRef<[u8]>>(
    model: &FastScnn,
    images: &[I],
    height: usize,
    width: usize,
) -> Result<Tensor<4>, ModelError> {
    run_for_inference(model, images, height, width, FastScnn::forward)
}

/// `forward` on the images as one batch, by the model's copy without autodiff when it is in
/// training mode (no gradients are recorded).
fn run_for_inference<I: AsRef<[u8]>>(
    model: &FastScnn,
    images: &[I],
    height: usize,
    width: usize,
    forward: impl FnOnce(&FastScnn, Tensor<4>) -> Tensor<4>,
) -> Result<Tensor<4>, ModelError> {
    let model = if model.device().is_autodiff() { Cow::Owned(model.valid()) } else { Cow::Borrowed(model) };
    let input = images_to_tensor(images, height, width, &model.device())?;
    Ok(forward(&model, input))
}

/// Argmax over classes of `[N, C, H, W]` logits: one row-major mask per image (the first class
/// wins ties).
pub fn argmax_masks(logits: Tensor<4>) -> Vec<Vec<u8>> {
    let [n, classes, h, w] = logits.dims();
    let scores: Vec<f32> = logits.into_data().convert::<f32>().try_into_vec::<f32>().expect("converted to f32");
    scores.chunks_exact(classes * h * w).take(n).map(|image| best_class_per_pixel(image, classes, h * w)).collect()
}

/// Resizes interleaved 8-bit RGB (bilinear, pixel centres aligned as OpenCV's `INTER_LINEAR`).
pub fn resize_rgb_bilinear(
    rgb: &[u8],
    height: usize,
    width: usize,
    out_height: usize,
    out_width: usize,
) -> Result<Vec<u8>, ModelError> {
    if rgb.len() != height * width * 3 || height == 0 || width == 0 {
        return Err(ModelError::input(format!(
            "RGB buffer has {} bytes, {height}x{width} needs {}",
            rgb.len(),
            height * width * 3
        )));
    }
    let axis = |out: usize, size: usize| -> Vec<(usize, usize, f32)> {
        let scale = size as f32 / out as f32;
        (0..out)
            .map(|o| {
                let s = ((o as f32 + 0.5) * scale - 0.5).clamp(0.0, (size - 1) as f32);
                let i0 = s.floor() as usize;
                let i1 = (i0 + 1).min(size - 1);
                (i0, i1, s - i0 as f32)
            })
            .collect()
    };
    let (ys, xs) = (axis(out_height, height), axis(out_width, width));
    let mut out = Vec::with_capacity(out_height * out_width * 3);
    for &(y0, y1, fy) in &ys {
        for &(x0, x1, fx) in &xs {
            for c in 0..3 {
                let at = |y: usize, x: usize| rgb[(y * width + x) * 3 + c] as f32;
                let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
                let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
                out.push((top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    Ok(out)
}

/// Resizes a label mask (nearest neighbour: labels are never blended).
pub fn resize_labels_nearest(
    labels: &[u8],
    height: usize,
    width: usize,
    out_height: usize,
    out_width: usize,
) -> Result<Vec<u8>, ModelError> {
    if labels.len() != height * width || height == 0 || width == 0 {
        return Err(ModelError::input(format!(
            "label mask has {} bytes, {height}x{width} needs {}",
            labels.len(),
            height * width
        )));
    }
    let nearest =
        |o: usize, out: usize, size: usize| (((o as f64 + 0.5) * size as f64 / out as f64) as usize).min(size - 1);
    let mut out = Vec::with_capacity(out_height * out_width);
    for oy in 0..out_height {
        let y = nearest(oy, out_height, height);
        for ox in 0..out_width {
            out.push(labels[y * width + nearest(ox, out_width, width)]);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resizing_to_the_same_size_changes_nothing() {
        let rgb: Vec<u8> = (0..4 * 6 * 3).map(|v| (v * 7 % 256) as u8).collect();
        assert_eq!(resize_rgb_bilinear(&rgb, 4, 6, 4, 6).unwrap(), rgb);
        let labels: Vec<u8> = (0..24).map(|v| (v % 3) as u8).collect();
        assert_eq!(resize_labels_nearest(&labels, 4, 6, 4, 6).unwrap(), labels);
    }

    #[test]
    fn halving_a_constant_image_keeps_it_constant_and_labels_stay_labels() {
        let rgb = vec![200u8; 8 * 8 * 3];
        assert!(resize_rgb_bilinear(&rgb, 8, 8, 4, 4).unwrap().iter().all(|&v| v == 200));
        let labels: Vec<u8> = (0..64).map(|i| if i % 8 < 4 { 0 } else { 255 }).collect();
        let small = resize_labels_nearest(&labels, 8, 8, 4, 4).unwrap();
        assert_eq!(&small[..4], &[0, 0, 255, 255]);
        assert!(resize_rgb_bilinear(&rgb, 8, 9, 4, 4).is_err());
    }
}
