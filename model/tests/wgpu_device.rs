//! With the `wgpu` feature: on the GPU device the network runs burn's own operations (planloc's
//! CPU kernels are for the flex device only), gives the CPU's outputs and learns. Needs a wgpu
//! adapter: a GPU, or Mesa's lavapipe (`apt-get install mesa-vulkan-drivers`, which
//! `ops/test.sh` does); without one each test prints why and passes as skipped.
//!
//! ```sh
//! cargo test --release -p planloc-model --features wgpu --test wgpu_device
//! ```
#![cfg(feature = "wgpu")]

mod common;

use planloc_model::fast_ops::uses_cpu_kernels;
use planloc_model::{
    Device, FastScnnConfig, Module, Tensor, adam, cpu_device, evaluate, from_bytes, images_to_tensor, make_batch,
    no_extra_loss, to_bytes, train_step, wgpu_device,
};

/// The GPU device, or `None` (printed) where the machine has no adapter.
fn gpu_or_skip() -> Option<Device> {
    match wgpu_device() {
        Ok(device) => Some(device),
        Err(e) => {
            eprintln!("skipped: {e}");
            None
        }
    }
}

#[test]
fn the_gpu_device_uses_burns_operations_and_matches_the_cpu() {
    let Some(gpu) = gpu_or_skip() else { return };
    assert!(!uses_cpu_kernels(&gpu));
    let cpu_model = FastScnnConfig::new().with_input_height(64).with_input_width(96).with_seed(3).init(&cpu_device());
    let gpu_model = from_bytes(&to_bytes(&cpu_model).unwrap(), &gpu).unwrap();
    let images: Vec<Vec<u8>> =
        (0..2).map(|n| (0..64 * 96 * 3).map(|i| ((i * 7 + n * 31) % 251) as u8).collect()).collect();
    let on_cpu: Tensor<4> = cpu_model.forward(images_to_tensor(&images, 64, 96, &cpu_device()).unwrap());
    let on_gpu: Tensor<4> = gpu_model.forward(images_to_tensor(&images, 64, 96, &gpu).unwrap());
    let a: Vec<f32> = on_cpu.into_data().try_to_vec().unwrap();
    let b: Vec<f32> = on_gpu.into_data().try_to_vec().unwrap();
    assert_eq!(a.len(), b.len());
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    assert!(worst < 1e-3, "largest difference between CPU kernels and burn on wgpu: {worst}");
}

#[test]
fn a_few_training_steps_on_the_gpu_lower_the_loss() {
    let Some(gpu) = gpu_or_skip() else { return };
    let frames = common::synthetic_frames(4, 64, 64);
    let mut model = FastScnnConfig::new().with_seed(1).with_input_height(64).with_input_width(64).init(&gpu);
    let before = evaluate(&model, &frames, 4).unwrap().loss;
    let batch = make_batch(&frames, None, &gpu.clone().autodiff()).unwrap();
    let mut optimizer = adam();
    for _ in 0..8 {
        let (trained, outcome) = train_step(model, &mut optimizer, &batch, 1e-2, &no_extra_loss);
        assert!(outcome.cross_entropy.is_finite(), "loss {}", outcome.cross_entropy);
        model = trained;
    }
    let model = model.valid();
    assert_eq!(model.device(), gpu, "training stays on the GPU");
    let after = evaluate(&model, &frames, 4).unwrap().loss;
    println!("cross-entropy on wgpu: {before:.4} before, {after:.4} after 8 steps");
    assert!(after < 0.8 * before, "8 Adam steps at 1e-2 must lower the loss: {before:.4} -> {after:.4}");
}
