//! The k-means of `_slic_cython`: assignment passes within a window around each centre, centre
//! updates between them.
//!
//! skimage loops over centres and, inside, over the pixels of each window. Here the loop is turned
//! inside out so rows can run in parallel: each row visits, in centre order, the centres whose
//! window covers it, and a pixel moves to a centre only when strictly nearer. That is the same
//! sequence of comparisons per pixel, so the same labels, ties included.
//!
//! A row's labels are final once its centres are done, so its sums for the centre update are taken
//! right away, while the row is in cache, into one [`Tally`] per fixed band of rows (fixed, so the
//! sums and hence the result do not depend on how many threads run the bands). The centre update
//! then runs in parallel over centres, adding the bands up in band order.

use super::isa::Isa;
use super::kernel::{self, LANES, Probe, Row, Tally};
use super::lab::Lab;
use rayon::prelude::*;

/// A pixel no window has reached yet.
pub(super) const UNSET: u32 = u32::MAX;
/// Rows are processed in this many bands (fewer for short images).
const BANDS: usize = 16;

/// A centre as one assignment pass needs it.
#[derive(Debug, Clone, Copy, Default)]
struct Centre {
    y: f32,
    x: f32,
    l: f32,
    a: f32,
    b: f32,
    /// Window rows `[y0, y1)` and columns `[x0, x1)` (skimage's truncation and clipping).
    y0: u32,
    y1: u32,
    x0: u32,
    x1: u32,
}

/// One band's working memory, kept across passes.
struct Band {
    /// The distances of the row being processed.
    dist: Vec<f32>,
    /// The centres whose window reaches into the band, in index order.
    seeds: Vec<u32>,
    tally: Tally,
}

/// What every band reads in one assignment pass.
struct Pass<'a> {
    isa: Isa,
    image: &'a Lab,
    xs: &'a [f32],
    centres: &'a [Centre],
    /// `1 / step^2`.
    spatial_weight: f32,
    /// Take the sums for the centre update (not after the last pass).
    accumulate: bool,
}

/// SLIC k-means from `seeds` (`(y, x)`, colour 0 as skimage starts them): `iterations`
/// assignment passes with `dist = dist_xy^2 / step^2 + dist_lab^2` (the image is already scaled by
/// `1 / compactness`) within `[c - 2 window, c + 2 window + 1)` per axis. Returns the seed index
/// of every pixel, row-major with `image.width` columns.
pub(super) fn kmeans(
    isa: Isa,
    image: &Lab,
    seeds: &[[f64; 2]],
    step: f64,
    window: [usize; 2],
    iterations: usize,
) -> Vec<u32> {
    let (w, h, stride) = (image.width, image.height, image.stride);
    let n_seg = seeds.len();
    // f64 centres as skimage keeps them: y, x, L, a, b.
    let mut centres: Vec<[f64; 5]> = seeds.iter().map(|&[y, x]| [y, x, 0.0, 0.0, 0.0]).collect();
    let mut alive = vec![true; n_seg];
    let mut kernel = vec![Centre::default(); n_seg];
    // Padded to the stride like the image; the padding is never assigned.
    let mut labels = vec![UNSET; stride * h];
    let band_rows = h.div_ceil(BANDS.min(h));
    let bands = h.div_ceil(band_rows);
    let mut scratch: Vec<Band> = (0..bands)
        .map(|_| Band { dist: vec![0.0; stride], seeds: Vec::with_capacity(n_seg), tally: Tally::new(n_seg) })
        .collect();
    let xs: Vec<f32> = (0..stride).map(|x| x as f32).collect();
    let spatial_weight = (1.0 / (step * step)) as f32;
    let (wy, wx) = (2.0 * window[0] as f64, 2.0 * window[1] as f64);

    for iteration in 0..iterations {
        let accumulate = iteration + 1 < iterations;
        // Windows (as skimage: truncated to integers, clipped); a dropped centre gets none.
        for (k, c) in kernel.iter_mut().enumerate() {
            if !alive[k] {
                *c = Centre::default();
                continue;
            }
            let [cy, cx, cl, ca, cb] = centres[k];
            let y0 = (cy - wy).max(0.0) as usize;
            let y1 = ((cy + wy + 1.0).min(h as f64) as usize).max(y0);
            let x0 = (cx - wx).max(0.0) as usize;
            let x1 = ((cx + wx + 1.0).min(w as f64) as usize).max(x0);
            *c = Centre {
                y: cy as f32,
                x: cx as f32,
                l: cl as f32,
                a: ca as f32,
                b: cb as f32,
                y0: y0 as u32,
                y1: y1 as u32,
                x0: x0 as u32,
                x1: x1 as u32,
            };
        }

        let pass = Pass { isa, image, xs: &xs, centres: &kernel, spatial_weight, accumulate };
        labels
            .par_chunks_mut(band_rows * stride)
            .zip(scratch.par_iter_mut())
            .enumerate()
            .for_each(|(band, (labels, scratch))| process_band(&pass, band * band_rows, labels, scratch));
        if !accumulate {
            break;
        }

        // Centre update: the mean of each centre's pixels, summed band by band in band order.
        centres.par_iter_mut().zip(alive.par_iter_mut()).enumerate().for_each(|(k, (centre, alive))| {
            if !*alive {
                return;
            }
            let mut total = [0.0f64; 6];
            for tally in scratch.iter().map(|band| &band.tally).filter(|t| t.touched(k as u32)) {
                for (t, lanes) in total.iter_mut().zip(&tally.lanes[k]) {
                    *t += Tally::total(lanes.map(|v| v as f64));
                }
            }
            if total[0] == 0.0 {
                // skimage divides by zero here; the NaN centre never wins a pixel again.
                *alive = false;
                return;
            }
            for (c, t) in centre.iter_mut().zip(&total[1..]) {
                *c = t / total[0];
            }
        });
    }

    // Drop the row padding in place.
    for y in 1..h {
        labels.copy_within(y * stride..y * stride + w, y * w);
    }
    labels.truncate(w * h);
    let mut out = labels;
    // Reached by no window in any pass (skimage leaves such a pixel unlabelled; with grid seeds
    // the first pass covers every pixel, so this is a guard): the spatially nearest centre.
    if out.contains(&UNSET) {
        for (i, label) in out.iter_mut().enumerate().filter(|(_, l)| **l == UNSET) {
            let (y, x) = ((i / w) as f64, (i % w) as f64);
            let d = |k: usize| (centres[k][0] - y).powi(2) + (centres[k][1] - x).powi(2);
            let nearest = (0..n_seg).filter(|&k| alive[k]).min_by(|&p, &q| d(p).total_cmp(&d(q)));
            *label = nearest.unwrap_or(0) as u32;
        }
    }
    out
}

fn process_band(pass: &Pass, y_start: usize, labels: &mut [u32], band: &mut Band) {
    match pass.isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Isa::Avx2` is only detected on CPUs with AVX2 and FMA.
        Isa::Avx2 => unsafe { process_band_avx2(pass, y_start, labels, band) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Isa::Avx512` is only detected on CPUs with AVX-512F.
        Isa::Avx512 => unsafe { process_band_avx512(pass, y_start, labels, band) },
        Isa::Baseline => process_band_impl(pass, y_start, labels, band, kernel::span_scalar, kernel::tally_scalar),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn process_band_avx2(pass: &Pass, y_start: usize, labels: &mut [u32], band: &mut Band) {
    // Closures inherit the enclosing function's target features.
    process_band_impl(
        pass,
        y_start,
        labels,
        band,
        |row, x0, x1, p, dist, labels| kernel::x86::span_avx2(row, x0, x1, p, dist, labels),
        |y, labels, row, tally| kernel::x86::tally_avx2(y, labels, row, tally),
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn process_band_avx512(pass: &Pass, y_start: usize, labels: &mut [u32], band: &mut Band) {
    process_band_impl(
        pass,
        y_start,
        labels,
        band,
        |row, x0, x1, p, dist, labels| kernel::x86::span_avx512(row, x0, x1, p, dist, labels),
        |y, labels, row, tally| kernel::x86::tally_avx512(y, labels, row, tally),
    )
}

#[inline(always)]
fn process_band_impl<S, T>(pass: &Pass, y_start: usize, labels: &mut [u32], band: &mut Band, span: S, add_row: T)
where
    S: Fn(Row, usize, usize, &Probe, &mut [f32], &mut [u32]),
    T: Fn(usize, &[u32], Row, &mut Tally),
{
    let (w, stride) = (pass.image.width, pass.image.stride);
    let image = pass.image;
    let Band { dist, seeds, tally } = band;
    tally.clear();
    let y_end = y_start + labels.len() / stride;
    seeds.clear();
    seeds.extend((0..pass.centres.len() as u32).filter(|&k| {
        let c = &pass.centres[k as usize];
        (c.y0 as usize) < y_end && c.y1 as usize > y_start && c.x1 > c.x0
    }));
    for (r, labels) in labels.chunks_exact_mut(stride).enumerate() {
        let y = y_start + r;
        let pixels = y * stride..(y + 1) * stride;
        let row = Row { l: &image.l[pixels.clone()], a: &image.a[pixels.clone()], b: &image.b[pixels], xs: pass.xs };
        for d in dist.iter_mut() {
            *d = f32::MAX;
        }
        for &k in seeds.iter() {
            let c = &pass.centres[k as usize];
            if !(c.y0 as usize..c.y1 as usize).contains(&y) {
                continue;
            }
            let dy = c.y - y as f32;
            let p = Probe { x: c.x, l: c.l, a: c.a, b: c.b, dy2: dy * dy, sw: pass.spatial_weight, k };
            span(row, c.x0 as usize, c.x1 as usize, &p, dist, labels);
        }
        if pass.accumulate {
            add_row(y, &labels[..w.div_ceil(LANES) * LANES], row, tally);
        }
    }
}
