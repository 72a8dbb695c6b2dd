//! Camera bytes in, label masks and probabilities out.

mod common;

use planloc_model::{FastScnnConfig, ModelError, Module, cpu_device, segment, segment_with_probabilities};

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
