//! Camera bytes in, label masks and probabilities out.

mod common;

use planloc_model::fast_ops::resize_bilinear;
use planloc_model::{
    FastScnnConfig, ModelError, Module, argmax_masks, cpu_device, images_to_tensor, segment, segment_to_sizes,
    segment_with_probabilities,
};

#[test]
fn three_camera_images_give_three_masks_and_probabilities_that_sum_to_one() {
    let model = FastScnnConfig::new().init(&cpu_device());
    let frames = common::synthetic_frames(3, 64, 96);
    let images: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_slice()).collect();
    let masks = segment(&model, &images, 64, 96).unwrap();
    assert_eq!(masks.len(), 3);
    assert!(masks.iter().all(|m| m.len() == 64 * 96 && m.iter().all(|&c| c < 2)));
    let full = segment_with_probabilities(&model, &images, 64, 96).unwrap();
    for (s, mask) in full.iter().zip(&masks) {
        assert_eq!(&s.labels, mask);
        let plane = 64 * 96;
        for p in 0..plane {
            let (p0, p1) = (s.probabilities[p], s.probabilities[plane + p]);
            assert!((p0 + p1 - 1.0).abs() < 1e-5);
            assert_eq!(s.labels[p], u8::from(p1 > p0), "argmax and probabilities agree at {p}");
        }
    }
}

#[test]
fn a_training_model_segments_like_its_inference_copy() {
    let model = FastScnnConfig::new().with_seed(9).init(&cpu_device());
    let frames = common::synthetic_frames(1, 64, 64);
    let images = [frames[0].rgb.clone()];
    assert_eq!(segment(&model.clone().train(), &images, 64, 64).unwrap(), segment(&model, &images, 64, 64).unwrap());
}

#[test]
fn wrong_sizes_are_refused() {
    let model = FastScnnConfig::new().init(&cpu_device());
    let err = segment(&model, &[vec![0u8; 64 * 64 * 3]], 64, 96).unwrap_err();
    assert!(matches!(err, ModelError::BadInput(_)), "{err}");
    assert!(segment(&model, &[vec![0u8; 50 * 64 * 3]], 50, 64).is_err());
    assert!(segment::<Vec<u8>>(&model, &[], 64, 64).is_err());
}

/// The robot's path (coarse scores resized straight to each camera's size, two classes by the
/// sign of their difference) gives the labels of resizing the coarse scores with the network's
/// own bilinear resize and taking the argmax: at the network's size (where that is `segment`)
/// and at other sizes, with two classes and with three.
#[test]
fn masks_at_camera_sizes_are_the_argmax_of_the_resized_scores() {
    let frames = common::synthetic_frames(2, 64, 96);
    let images: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_slice()).collect();
    for classes in [2, 3] {
        let model = FastScnnConfig { num_classes: classes, ..FastScnnConfig::new() }.with_seed(4).init(&cpu_device());
        let at_net_size = segment_to_sizes(&model, &images, 64, 96, &[(64, 96), (64, 96)]).unwrap();
        assert_eq!(at_net_size, segment(&model, &images, 64, 96).unwrap(), "{classes} classes");
        let sizes = [(120, 160), (48, 80)];
        let masks = segment_to_sizes(&model, &images, 64, 96, &sizes).unwrap();
        for (i, (&(h, w), mask)) in sizes.iter().zip(&masks).enumerate() {
            let input = images_to_tensor(&images[i..=i], 64, 96, &cpu_device()).unwrap();
            let expected = argmax_masks(resize_bilinear(model.forward_coarse(input), [h, w])).remove(0);
            assert_eq!(mask.len(), h * w);
            let differing = mask.iter().zip(&expected).filter(|(a, b)| a != b).count();
            // Only a pixel whose two scores tie to rounding may differ.
            assert!(differing * 1000 <= h * w, "{classes} classes, {h}x{w}: {differing} pixels differ");
            assert!(mask.iter().all(|&c| (c as usize) < classes));
        }
        let distinct: std::collections::BTreeSet<u8> = masks.iter().flatten().copied().collect();
        assert!(distinct.len() >= 2, "{classes} classes: the masks are not all one class: {distinct:?}");
    }
}

#[test]
fn masks_of_no_size_or_of_a_missing_image_are_refused() {
    let model = FastScnnConfig::new().init(&cpu_device());
    let image = [vec![0u8; 64 * 64 * 3]];
    for sizes in [vec![(0, 64)], vec![(64, 64), (64, 64)], vec![(100_000, 100_000)]] {
        let err = segment_to_sizes(&model, &image, 64, 64, &sizes).unwrap_err();
        assert!(matches!(err, ModelError::BadInput(_)), "{sizes:?}: {err}");
    }
}

#[test]
fn argmax_takes_the_first_of_tied_classes() {
    // One image, three classes, four pixels: class 1 wins, class 2 wins, a tie of 0 and 2, all
    // equal.
    let scores = [0.0, 0.0, 5.0, 1.0, 3.0, 0.0, 1.0, 1.0, 0.0, 2.0, 5.0, 1.0];
    let logits = planloc_model::Tensor::<4>::from_data(
        planloc_model::burn::tensor::TensorData::new(scores.to_vec(), [1, 3, 1, 4]),
        &cpu_device(),
    );
    assert_eq!(argmax_masks(logits), vec![vec![1, 2, 0, 0]]);
}
