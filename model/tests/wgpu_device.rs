//! With the `wgpu` feature: the network on the GPU device runs burn's own operations (planloc's
//! CPU kernels are for the flex device only) and gives the CPU's outputs. Needs a wgpu adapter
//! (a GPU, or Mesa's lavapipe: `apt-get install mesa-vulkan-drivers`).
//!
//! ```sh
//! cargo test --release -p planloc-model --features wgpu --test wgpu_device
//! ```
#![cfg(feature = "wgpu")]

use planloc_model::fast_ops::uses_cpu_kernels;
use planloc_model::{FastScnnConfig, Tensor, cpu_device, from_bytes, gpu_device, images_to_tensor, to_bytes};

#[test]
fn the_gpu_device_uses_burns_operations_and_matches_the_cpu() {
    let gpu = gpu_device();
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
