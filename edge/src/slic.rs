//! SLIC superpixels (Achanta et al., TPAMI 2012) as scikit-image's `skimage.segmentation.slic`
//! computes them for an RGB image, which the paper uses to vote projected LiDAR labels per
//! superpixel (appendix "Pseudolabel Parameters": about 400 superpixels, compactness 10,
//! Gaussian sigma 0.2).
//!
//! Plain functions on plain data; no files. Start at [`slic`]; [`metrics`] scores a label map
//! against ground truth (boundary recall, undersegmentation error, achievable accuracy).
//!
//! What is matched to scikit-image 0.26 (`slic_superpixels.py`, `_slic.pyx`), step by step:
//! 1. the image is scaled to floats in \[0, 1\] (`img_as_float`, divide by 255) and then
//!    stretched so its darkest channel value is 0 and its brightest 1 (`slic` rescales the whole
//!    image by its min and max before anything else);
//! 2. `rgb2lab`: sRGB companding (0.04045 / 12.92 / 2.4), skimage's `xyz_from_rgb` matrix, D65
//!    2° white (0.95047, 1, 1.08883), the CIE f (0.008856 / 7.787 / 16/116), L = 116 fy - 16,
//!    a = 500 (fx - fy), b = 200 (fy - fz);
//! 3. Gaussian smoothing of the *Lab* image (skimage smooths after the conversion), per channel,
//!    separable, scipy's `gaussian_filter` kernel (radius `int(4 sigma + 0.5)`, normalised) and
//!    its `reflect` border (`d c b a | a b c d`);
//! 4. colours scaled by `1 / compactness`, so the distance is
//!    `dist_lab^2 / compactness^2 + dist_xy^2 / step^2` (the brief's
//!    `dist_lab^2 + (compactness / step)^2 dist_xy^2`, divided by `compactness^2`);
//! 5. seeds on skimage's `regular_grid` (step `round(sqrt(N / n))`, offset `floor(step / 2)`, with
//!    its handling of thin images), seed colours 0 (so the first assignment is purely spatial), the
//!    search window `[c - 2 s, c + 2 s + 1)` truncated to integers with `s` from `regular_grid`
//!    over the number of seeds, ties to the lower seed index, `max_iterations` assignment passes
//!    with a centre update between them; a pixel no window reaches keeps its previous label;
//! 6. connectivity as `_enforce_label_connectivity_cython`: a raster-order breadth-first search
//!    (neighbours right, left, down, up) that caps a segment at `max_size_factor` x the mean size
//!    and gives a segment under `min_size_factor` x the mean size the label of the last
//!    neighbouring segment it touched, labels numbered from 0 in raster order.
//!
//! Differences: colours and distances are `f32` (skimage: `f64`) and the distance uses fused
//! multiply-adds, so near-ties may break the other way (exact geometric ties, as in the first pass,
//! still go to the lower seed); centre sums are `f32` partial sums added up in `f64`; a seed that
//! loses all its pixels is dropped (skimage divides by zero and the NaN centre never wins again,
//! which is the same outcome). On a small test card the labels equal skimage's exactly; on the
//! five real frames 99.9% or more of the pixels fall in corresponding superpixels and the counts
//! agree within one (`ops/bench/README.md`). Applied to skimage's own k-means labels, the
//! connectivity step here reproduces skimage's output exactly.
//!
//! Speed (about 20x skimage on two cores): the assignment runs rows in parallel with AVX-512 or
//! AVX2 + FMA kernels picked at run time (a scalar build otherwise, bit-identical, see `isa.rs`),
//! the centre sums are taken per row while it is in cache, and the connectivity step finds pieces
//! from runs in parallel and searches pixel by pixel only where skimage's search order matters.
//! The result does not depend on the number of threads.

mod assign;
mod connectivity;
mod grid;
mod isa;
mod kernel;
mod lab;
pub mod metrics;
#[cfg(test)]
mod tests;

pub use metrics::{achievable_segmentation_accuracy, boundary_recall, undersegmentation_error};

/// Parameters of [`slic`]; the defaults are the paper's (and skimage's where the paper is silent).
#[derive(Debug, Clone, PartialEq)]
pub struct SlicParams {
    /// Superpixels asked for (skimage `n_segments`); the grid gives about this many seeds.
    pub superpixels: usize, // 400
    /// Weight of space against colour: higher gives squarer superpixels (skimage `compactness`).
    pub compactness: f64, // 10
    /// Standard deviation of the Gaussian pre-smoothing, pixels; 0 turns it off (skimage `sigma`).
    pub sigma_px: f64, // 0.2
    /// k-means assignment passes (skimage `max_num_iter`).
    pub max_iterations: usize, // 10
    /// Merge small disconnected pieces so every superpixel is one 4-connected region.
    pub enforce_connectivity: bool, // true
    /// Pieces smaller than this times the mean superpixel size are merged into a neighbour.
    pub min_size_factor: f64, // 0.5
    /// Connected regions are cut at this times the mean superpixel size.
    pub max_size_factor: f64, // 3
}

impl Default for SlicParams {
    fn default() -> Self {
        SlicParams {
            superpixels: 400,
            compactness: 10.0,
            sigma_px: 0.2,
            max_iterations: 10,
            enforce_connectivity: true,
            min_size_factor: 0.5,
            max_size_factor: 3.0,
        }
    }
}

/// A superpixel label per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Superpixels {
    pub width: usize,
    pub height: usize,
    /// Row-major, one per pixel, each in `0..count`; every label is used.
    pub labels: Vec<u32>,
    /// Number of superpixels.
    pub count: usize,
}

/// Why [`slic`] refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SlicError {
    #[error("image is {width}x{height} pixels: SLIC needs at least one pixel")]
    EmptyImage { width: usize, height: usize },
    #[error("image is {width}x{height} pixels, too many to label with u32")]
    TooLarge { width: usize, height: usize },
    #[error("RGB buffer has {len} bytes but a {width}x{height} image needs {expected} (3 bytes a pixel, row-major)")]
    BufferLength { len: usize, width: usize, height: usize, expected: usize },
    #[error("superpixels is 0: ask for at least one")]
    ZeroSuperpixels,
    #[error("max_iterations is 0: SLIC needs at least one assignment pass")]
    ZeroIterations,
    #[error("compactness is {0}: it must be finite and above 0")]
    Compactness(f64),
    #[error("sigma_px is {0}: it must be finite and at least 0 (0 turns smoothing off)")]
    Sigma(f64),
    #[error("min_size_factor {min} / max_size_factor {max}: both must be finite and at least 0")]
    SizeFactors { min: f64, max: f64 },
}

/// SLIC superpixels of an 8-bit RGB image (`rgb`: row-major, 3 bytes a pixel, `width * height`
/// pixels), as `skimage.segmentation.slic(rgb, n_segments, compactness, max_num_iter, sigma,
/// enforce_connectivity=..., min_size_factor, max_size_factor, start_label=0)`; see the module
/// documentation for what is matched.
///
/// Any image of at least one pixel works, tiny ones included (an image with no more pixels than
/// `superpixels` seeds every pixel). Uses the rayon thread pool it is called in; the result does
/// not depend on the number of threads.
pub fn slic(rgb: &[u8], width: usize, height: usize, params: &SlicParams) -> Result<Superpixels, SlicError> {
    slic_with(isa::Isa::detect(), rgb, width, height, params)
}

/// [`slic`] with the hot loops compiled for `isa` (tests compare the builds).
fn slic_with(
    isa: isa::Isa,
    rgb: &[u8],
    width: usize,
    height: usize,
    params: &SlicParams,
) -> Result<Superpixels, SlicError> {
    check(rgb, width, height, params)?;
    let n = width * height;

    let mut image = lab::rgb_to_scaled_lab(isa, rgb, width, height, 1.0 / params.compactness);
    if params.sigma_px > 0.0 {
        image.smooth(params.sigma_px);
    }

    let shape = [1, height, width];
    let seeds_grid = grid::regular_grid(&shape, params.superpixels);
    let seeds = grid::grid_points(&shape, &seeds_grid);
    let step = seeds_grid.iter().map(|&(_, step)| step).max().unwrap_or(1) as f64;
    let window_grid = grid::regular_grid(&shape, seeds.len());
    let window = [window_grid[1].1, window_grid[2].1];

    let raw = assign::kmeans(isa, &image, &seeds, step, window, params.max_iterations);

    let (labels, count) = if params.enforce_connectivity {
        let segment_size = n as f64 / seeds.len() as f64;
        let min_size = (params.min_size_factor * segment_size) as usize;
        let max_size = (params.max_size_factor * segment_size) as usize;
        connectivity::enforce(raw, width, height, min_size, max_size)
    } else {
        connectivity::compact(&raw)
    };
    Ok(Superpixels { width, height, labels, count })
}

fn check(rgb: &[u8], width: usize, height: usize, params: &SlicParams) -> Result<(), SlicError> {
    if width == 0 || height == 0 {
        return Err(SlicError::EmptyImage { width, height });
    }
    let n = width.checked_mul(height).filter(|&n| n < u32::MAX as usize);
    let Some(expected) = n.and_then(|n| n.checked_mul(3)) else {
        return Err(SlicError::TooLarge { width, height });
    };
    if rgb.len() != expected {
        return Err(SlicError::BufferLength { len: rgb.len(), width, height, expected });
    }
    if params.superpixels == 0 {
        return Err(SlicError::ZeroSuperpixels);
    }
    if params.max_iterations == 0 {
        return Err(SlicError::ZeroIterations);
    }
    if !(params.compactness.is_finite() && params.compactness > 0.0) {
        return Err(SlicError::Compactness(params.compactness));
    }
    if !(params.sigma_px.is_finite() && params.sigma_px >= 0.0) {
        return Err(SlicError::Sigma(params.sigma_px));
    }
    let (min, max) = (params.min_size_factor, params.max_size_factor);
    if !(min.is_finite() && max.is_finite() && min >= 0.0 && max >= 0.0) {
        return Err(SlicError::SizeFactors { min, max });
    }
    Ok(())
}
