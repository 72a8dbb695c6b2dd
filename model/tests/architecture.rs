//! The network's shape: parameter count, input sizes, outputs.

mod common;

use planloc_model::{FastScnnConfig, PAPER_PARAMETER_COUNT, cpu_device, make_batch, trainable_parameter_count};

#[test]
fn the_network_has_the_papers_1_775_110_trainable_parameters() {
    let model = FastScnnConfig::new().init(&cpu_device());
    let count = trainable_parameter_count(&model);
    println!("trainable parameters: {count} (paper: {PAPER_PARAMETER_COUNT})");
    let relative = (count as f64 - PAPER_PARAMETER_COUNT as f64).abs() / PAPER_PARAMETER_COUNT as f64;
    assert!(relative < 0.05, "{count} parameters is {:.1} % off the paper", relative * 100.0);
    assert_eq!(count, PAPER_PARAMETER_COUNT, "the Keras layout gives the paper's count exactly");
}

#[test]
fn logits_match_the_input_size_and_features_are_an_eighth_of_it() {
    let device = cpu_device();
    let model = FastScnnConfig::new().init(&device);
    for (h, w) in [(64, 64), (96, 128)] {
        let frames = common::synthetic_frames(2, h, w);
        let batch = make_batch(&frames, None, &device).unwrap();
        let (logits, features) = model.forward_with_features(batch.images);
        assert_eq!(logits.dims(), [2, 2, h, w]);
        assert_eq!(features.dims(), [2, 128, h / 8, w / 8]);
        assert!(common::values(logits).iter().all(|v| v.is_finite()));
    }
}

#[test]
fn the_same_seed_gives_the_same_initial_weights_and_another_seed_others() {
    let device = cpu_device();
    let frames = common::synthetic_frames(1, 64, 64);
    let batch = make_batch(&frames, None, &device).unwrap();
    let out = |seed| common::values(FastScnnConfig::new().with_seed(seed).init(&device).forward(batch.images.clone()));
    assert_eq!(out(3), out(3));
    assert_ne!(out(3), out(4));
}

#[test]
#[should_panic(expected = "multiple of 32")]
fn an_input_that_is_not_a_multiple_of_32_is_refused() {
    let device = cpu_device();
    let model = FastScnnConfig::new().init(&device);
    let _ = model.forward(planloc_model::Tensor::zeros([1, 3, 48, 64], &device));
}
