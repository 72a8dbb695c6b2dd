//! The network's CPU kernels: plain functions over NCHW `f32` slices, for the operations that
//! burn's `flex` backend runs slowly in this network (measured in `BENCHMARKS.md`, "network"):
//! convolutions (1x1 as a matrix product, 3x3 depthwise directly, other dense ones through
//! im2col), group normalisation with the ReLU after it, and bilinear resizing, each with its
//! backward pass. `crate::fast_ops` connects them to burn (forward and autodiff) on the CPU
//! device; on other devices the network keeps burn's own operations.
//!
//! Work is split into independent tasks (a band of an image's pixels, a block of output
//! channels, a channel's planes or a normalisation group) run on rayon's pool; task boundaries
//! depend only on shapes and the thread count, and sums across tasks are added in a fixed order,
//! so results do not depend on scheduling.

pub mod conv;
pub mod norm;
pub mod resize;

mod matmul;

/// Independent accumulators per sum, so the compiler can vectorise the loops (a plain `sum` of
/// floats is one long dependency chain: reordering is not allowed).
const LANES: usize = 16;

/// Values per f32 partial sum before it is added into the f64 total.
const BLOCK: usize = 4096;

/// `sum_i term(a[i], b[i])` over the common length: f32 lanes within blocks of 4096 values,
/// blocks added in f64. `term` is inlined, so each use compiles to its own vectorised loop.
#[inline(always)]
fn lane_sum(a: &[f32], b: &[f32], term: impl Fn(f32, f32) -> f32) -> f64 {
    let n = a.len().min(b.len());
    let mut total = 0f64;
    for (a, b) in a[..n].chunks(BLOCK).zip(b[..n].chunks(BLOCK)) {
        let mut lanes = [0f32; LANES];
        let (mut a_chunks, mut b_chunks) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
        for (x, y) in (&mut a_chunks).zip(&mut b_chunks) {
            for l in 0..LANES {
                lanes[l] += term(x[l], y[l]);
            }
        }
        let tail: f32 = a_chunks.remainder().iter().zip(b_chunks.remainder()).map(|(x, y)| term(*x, *y)).sum();
        total += (lanes.iter().sum::<f32>() + tail) as f64;
    }
    total
}

/// `sum_i a[i] * b[i]` over the common length.
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f64 {
    lane_sum(a, b, |x, y| x * y)
}

/// `sum_i a[i]`.
pub(crate) fn sum(a: &[f32]) -> f64 {
    lane_sum(a, a, |x, _| x)
}

/// `sum_i (a[i] - center)^2`.
pub(crate) fn squared_deviations(a: &[f32], center: f32) -> f64 {
    lane_sum(a, a, |x, _| (x - center) * (x - center))
}

/// A vector of `len` floats initialised in parallel, `chunk` values per task:
/// `fill(task, values)` must write every element of its chunk (`MaybeUninit::write`), which
/// spares the zeroing pass of `vec![0.0; len]` for outputs that are computed whole.
pub(crate) fn par_filled(
    len: usize,
    chunk: usize,
    fill: impl Fn(usize, &mut [std::mem::MaybeUninit<f32>]) + Sync + Send,
) -> Vec<f32> {
    use rayon::prelude::*;
    let mut out: Vec<f32> = Vec::with_capacity(len);
    if len > 0 {
        out.spare_capacity_mut()[..len].par_chunks_mut(chunk.max(1)).enumerate().for_each(|(i, c)| fill(i, c));
    }
    // SAFETY: every chunk of the first `len` elements was written by `fill` (its contract).
    unsafe { out.set_len(len) };
    out
}

/// `len` floats, each plane of `plane` values set to `value(plane index)`.
pub(crate) fn planes_filled(len: usize, plane: usize, value: impl Fn(usize) -> f32 + Sync + Send) -> Vec<f32> {
    par_filled(len, plane, |i, chunk| {
        let v = value(i);
        chunk.iter_mut().for_each(|c| {
            c.write(v);
        });
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn blocked_sums_agree_with_f64_sums() {
        let a: Vec<f32> = (0..10_007).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..10_007).map(|i| (i as f32 * 0.11).cos()).collect();
        let exact_dot: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
        let exact_sum: f64 = a.iter().map(|x| *x as f64).sum();
        let exact_sq: f64 = a.iter().map(|x| (*x as f64 - 0.25).powi(2)).sum();
        assert!((super::dot(&a, &b) - exact_dot).abs() < 1e-3);
        assert!((super::sum(&a) - exact_sum).abs() < 1e-3);
        assert!((super::squared_deviations(&a, 0.25) - exact_sq).abs() < 1e-3);
        assert_eq!(super::dot(&a[..5], &b), super::dot(&a[..5], &b[..5]));
    }
}
