//! Where the network runs. burn 0.22 dispatches backends at run time through [`Device`]: a
//! tensor's backend is its device's, so the network has no backend type parameter and these
//! functions take the place of backend type aliases.

use crate::ModelError;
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

/// Makes the C allocator keep freed memory for reuse instead of handing it back to the system.
///
/// The network's activations are tens of megabytes (a 480x640 batch of ten: up to 100 MB per
/// tensor). glibc serves blocks above its largest mmap threshold (32 MB) with fresh mappings
/// and unmaps them on free, so every such tensor paid one page fault per 4 KiB page when first
/// written: a 640-channel 60x80 depthwise convolution of three images took 57 ms, 25 ms with
/// this (`BENCHMARKS.md`). After this call large blocks come from the heap and freed memory
/// stays there, so a process's footprint stays at its peak. Process-wide; call it once at the
/// start of a program that runs the network (the planloc binary and the benches do); a no-op
/// where the C library is not glibc.
pub fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator settings; it is called before heavy allocation.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX);
    }
}

/// Hands the memory freed so far back to the system (glibc's `malloc_trim`), against
/// [`retain_freed_memory`]'s keeping it: for after rare work with a large working set (a search
/// for the robot), so the process does not keep that peak for the rest of a mission. The next
/// network run faults its activations' pages in again, once. A no-op where the C library is not
/// glibc.
pub fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free pages of the allocator's arenas to the system.
    unsafe {
        libc::malloc_trim(0);
    }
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

/// The GPU device for training, checked: an error, not a panic at the first tensor, where this
/// build lacks the `wgpu` feature or the machine has no wgpu adapter (a GPU, or Mesa's lavapipe:
/// `apt-get install mesa-vulkan-drivers`). The autodiff device is `.autodiff()` of it.
pub fn wgpu_device() -> Result<Device, ModelError> {
    #[cfg(feature = "wgpu")]
    {
        // burn opens the adapter at the first tensor and panics if there is none: try one here,
        // once per process (the panic hook is process-wide), with the panic's report silenced,
        // so the caller gets a sentence instead.
        static OPENED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
        let opened = OPENED.get_or_init(|| {
            let report = std::panic::take_hook();
            std::panic::set_hook(Box::new(|_| {}));
            let opened = std::panic::catch_unwind(|| {
                let one = burn::tensor::Tensor::<1>::from_data(
                    burn::tensor::TensorData::new(vec![1.0f32], [1]),
                    &gpu_device(),
                );
                one.into_data();
            });
            std::panic::set_hook(report);
            opened.map_err(|panic| {
                panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default()
            })
        });
        match opened {
            Ok(()) => Ok(gpu_device()),
            Err(why) => Err(ModelError::NoDevice(format!(
                "no wgpu adapter on this machine (a GPU driver with Vulkan, Metal or DirectX, or Mesa's \
                 lavapipe: apt-get install mesa-vulkan-drivers): {why}"
            ))),
        }
    }
    #[cfg(not(feature = "wgpu"))]
    Err(ModelError::NoDevice(
        "training device \"wgpu\": this planloc was built without the wgpu feature (cargo build --release \
         --features wgpu)"
            .into(),
    ))
}
