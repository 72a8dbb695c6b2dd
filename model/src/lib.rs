//! The segmentation network: Fast-SCNN with group normalisation, in burn 0.22. It tells
//! background (what the floorplan has: walls, floor, ceiling; class 0) from foreground
//! (clutter; class 1) in camera images. The crate builds the network, runs it on camera bytes,
//! trains it (masked cross-entropy that ignores label 255, Adam, early stopping,
//! reduce-on-plateau, augmentation), measures IoU and reads and writes weight files.
//!
//! It never touches the network, Zenoh or any file other than the weight files it is told to
//! read or write; it never loads images from disk or resizes on its own; it never reads burn's
//! process-wide random generator (initialisation, split, shuffling and augmentation are seeded
//! explicitly), so runs are reproducible.
//!
//! Start at [`FastScnnConfig::init`] (a new network on [`cpu_device`]), [`segment`] (camera
//! images to label masks), [`train`] (the paper's recipe; [`train_step`] for custom loops with
//! extra loss terms), and [`save`]/[`load`] (weight files, format in [`weights`]).
//!
//! ```no_run
//! use planloc_model::{FastScnnConfig, cpu_device, segment};
//! let model = FastScnnConfig::new().init(&cpu_device());
//! let images = vec![vec![0u8; 480 * 640 * 3]; 3]; // three cameras, interleaved RGB
//! let masks = segment(&model, &images, 480, 640)?; // 0 background, 1 foreground
//! # Ok::<(), planloc_model::ModelError>(())
//! ```
//!
//! burn 0.22 has no backend type parameter: a tensor's backend is its [`Device`]'s, chosen at
//! run time ([`cpu_device`], [`cpu_autodiff_device`], [`wgpu_device`]: the GPU, where the build has the
//! `wgpu` feature and the machine an adapter).

pub mod backend;
pub mod error;
pub mod fast_ops;
pub mod inference;
pub mod kernels;
pub mod loss;
pub mod metrics;
pub mod model;
mod rng;
pub mod train;
pub mod weights;

pub use backend::{
    CPU_BACKEND, cpu_autodiff_device, cpu_device, release_freed_memory, retain_freed_memory, wgpu_device,
};
#[cfg(feature = "wgpu")]
pub use backend::{gpu_autodiff_device, gpu_device};
/// burn itself, so dependants need no burn dependency of their own (and cannot pick another version).
pub use burn;
pub use burn::module::Module;
pub use burn::optim::ModuleOptimizer;
pub use burn::tensor::{Device, Int, Tensor};
pub use error::ModelError;
pub use inference::{
    MAX_MASK_PIXELS, Segmentation, argmax_masks, images_to_tensor, resize_labels_nearest, resize_rgb_bilinear, segment,
    segment_to_sizes, segment_with_probabilities,
};
pub use loss::{IGNORE_LABEL, masked_cross_entropy, masked_cross_entropy_sum};
pub use metrics::{IouAccumulator, RegionEvaluation, evaluate_regions};
pub use model::{
    ARCHITECTURE, FastScnn, FastScnnConfig, INPUT_MULTIPLE, PAPER_PARAMETER_COUNT, trainable_parameter_count,
};
pub use train::{
    Augmenter, Batch, EpochStats, Evaluation, ExtraLoss, ReduceOnPlateau, Sample, StepContext, StepOutcome, StopReason,
    TrainConfig, TrainReport, adam, evaluate, holdout_split, make_batch, no_extra_loss, train, train_observing,
    train_step,
};
pub use weights::{WeightsManifest, from_bytes, load, read_manifest, save, to_bytes};
