//! The network's CPU kernels: plain functions over NCHW `f32` slices, for the operations that
//! burn's `flex` backend runs slowly in this network (measured in `BENCHMARKS.md`, "network"):
//! convolutions (1x1 as a matrix product, 3x3 depthwise directly, other dense ones through
//! im2col), group normalisation with the ReLU after it, and bilinear resizing, each with its
//! backward pass. `crate::fast_ops` connects them to burn (forward and autodiff) on the CPU
//! device; on other devices the network keeps burn's own operations.
//!
//! Work is split into independent tasks (an image, a band of output rows, a channel plane or a
//! normalisation group) run on rayon's pool; sums across tasks are added in a fixed order, so
//! results do not depend on the thread count or scheduling.

pub mod conv;
pub mod norm;
pub mod resize;

mod matmul;
