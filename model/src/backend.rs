//! Where the network runs. burn 0.22 dispatches backends at run time through [`Device`]: a
//! tensor's backend is its device's, so the network has no backend type parameter and these
//! functions take the place of backend type aliases.

use burn::tensor::Device;

/// Name of the CPU backend [`cpu_device`] returns (the faster one in `model/README.md`).
pub const CPU_BACKEND: &str = "flex";

/// The CPU device for inference: burn's pure-Rust `flex` backend (measured faster than the
/// deprecated `ndarray` backend for this network; numbers in `model/README.md`).
pub fn cpu_device() -> Device {
    Device::flex()
}

/// The CPU device with autodiff, for training. A model built on [`cpu_device`] is moved here by
/// `model.train()`, which [`crate::train`] does itself; use this to build a model for training
/// directly or to create tensors that need gradients.
pub fn cpu_autodiff_device() -> Device {
    cpu_device().autodiff()
}

/// The GPU device (wgpu: Vulkan, Metal, DirectX or WebGPU, whichever the machine offers; the
/// best adapter it finds, or the one `CUBECL_WGPU_DEFAULT_DEVICE` names).
#[cfg(feature = "wgpu")]
pub fn gpu_device() -> Device {
    Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)
}

/// [`gpu_device`] with autodiff, for training on the GPU.
#[cfg(feature = "wgpu")]
pub fn gpu_autodiff_device() -> Device {
    gpu_device().autodiff()
}
