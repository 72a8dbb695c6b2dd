//! The innermost step of the assignment: one centre against a run of pixels of one row, each
//! moving to the centre when strictly nearer (`_slic_cython`'s `distance > dist_center`).
//!
//! Three builds of the same arithmetic: scalar (the reference), AVX2 with FMA (8 lanes) and
//! AVX-512 (16 lanes), the last vector of a run masked. The distance
//! `dist_xy^2 / step^2 + dist_lab^2` is, per pixel and in this order,
//! `fma(tb, tb, fma(ta, ta, fma(tl, tl, fma(dx, dx, dy2) * sw)))` with `dx`, `dy` in pixels,
//! `sw = 1 / step^2` and `tl`, `ta`, `tb` the colour differences: single precision, each fused
//! multiply-add rounded once (`f32::mul_add` in the scalar build), so all three builds give
//! bit-identical results. Pixel offsets stay in pixels so that geometric ties (a pixel midway
//! between two seeds, common in the first pass, where all seed colours are 0) are exact ties, as
//! in skimage, and go to the lower seed index.

use super::assign::UNSET;

/// The widest vector, in pixels.
pub(super) const LANES: usize = 16;

/// Row stride for `width` pixels: a multiple of [`LANES`] with room for a whole vector starting
/// at any pixel of the row.
pub(super) fn stride(width: usize) -> usize {
    width.div_ceil(LANES) * LANES + LANES
}

/// One row of the image, each slice one stride long.
#[derive(Clone, Copy)]
pub(super) struct Row<'a> {
    pub l: &'a [f32],
    pub a: &'a [f32],
    pub b: &'a [f32],
    /// Column of each pixel as f32.
    pub xs: &'a [f32],
}

/// A centre as seen from one row.
#[derive(Debug, Clone, Copy)]
pub(super) struct Probe {
    pub x: f32,
    pub l: f32,
    pub a: f32,
    pub b: f32,
    /// `(centre y - row y)^2`.
    pub dy2: f32,
    /// `1 / step^2`.
    pub sw: f32,
    pub k: u32,
}

/// The SLIC distance of one pixel to a centre (image already scaled by `1 / compactness`).
#[inline(always)]
pub(super) fn distance(p: &Probe, x: f32, l: f32, a: f32, b: f32) -> f32 {
    let dx = p.x - x;
    let (tl, ta, tb) = (l - p.l, a - p.a, b - p.b);
    tb.mul_add(tb, ta.mul_add(ta, tl.mul_add(tl, dx.mul_add(dx, p.dy2) * p.sw)))
}

/// The reference: updates `dist`/`labels` (one stride long) on `x0..x1` where `p` is strictly
/// nearer.
#[inline(always)]
pub(super) fn span_scalar(row: Row, x0: usize, x1: usize, p: &Probe, dist: &mut [f32], labels: &mut [u32]) {
    for j in x0..x1 {
        let d = distance(p, row.xs[j], row.l[j], row.a[j], row.b[j]);
        if d < dist[j] {
            dist[j] = d;
            labels[j] = p.k;
        }
    }
}

/// Sums for the centre update, of one band of rows, kept lane by lane: for each centre, six
/// channels (pixels, y, x, L, a, b) of [`LANES`] partial sums, lane `j` taking the pixels whose
/// column is `j` modulo [`LANES`], in row order. Every build adds the same values in the same
/// order, and [`Tally::total`] adds the lanes up in a fixed tree, so the sums are bit-identical.
pub(super) struct Tally {
    pub lanes: Vec<[[f32; LANES]; 6]>,
    touched: Vec<bool>,
    /// The centres touched since the last [`Tally::clear`], in first-touch order.
    pub list: Vec<u32>,
}

impl Tally {
    pub(super) fn new(centres: usize) -> Tally {
        Tally { lanes: vec![[[0.0; LANES]; 6]; centres], touched: vec![false; centres], list: Vec::new() }
    }

    pub(super) fn clear(&mut self) {
        for &k in &self.list {
            self.touched[k as usize] = false;
        }
        self.list.clear();
    }

    /// Whether centre `k` has pixels in the band.
    pub(super) fn touched(&self, k: u32) -> bool {
        self.touched[k as usize]
    }

    /// The partial sums of centre `k`, zeroed on first touch.
    #[inline(always)]
    pub(super) fn slot(&mut self, k: u32) -> &mut [[f32; LANES]; 6] {
        if !self.touched[k as usize] {
            self.touched[k as usize] = true;
            self.list.push(k);
            self.lanes[k as usize] = [[0.0; LANES]; 6];
        }
        &mut self.lanes[k as usize]
    }

    /// The lanes added pairwise, halves first: `j + (j + 8)`, then `+ 4`, `+ 2`, `+ 1`.
    pub(super) fn total(lanes: [f64; LANES]) -> f64 {
        let mut v = lanes;
        let mut half = LANES / 2;
        while half > 0 {
            for j in 0..half {
                v[j] += v[j + half];
            }
            half /= 2;
        }
        v[0]
    }
}

/// The reference: adds row `y` (its labels, one stride long, UNSET past the width) to `tally`.
#[inline(always)]
pub(super) fn tally_scalar(y: usize, labels: &[u32], row: Row, tally: &mut Tally) {
    let yf = y as f32;
    for (x, &k) in labels.iter().enumerate() {
        if k == UNSET {
            continue;
        }
        let j = x % LANES;
        let slot = tally.slot(k);
        for (c, v) in [1.0, yf, row.xs[x], row.l[x], row.a[x], row.b[x]].into_iter().enumerate() {
            slot[c][j] += v;
        }
    }
}

#[cfg(target_arch = "x86_64")]
pub(super) mod x86 {
    use super::{LANES, Probe, Row, Tally, UNSET};
    use std::arch::x86_64::*;

    /// Checks what the vector loads and stores below rely on: whole vectors from `x0` up to
    /// `x1 + LANES - 1` stay inside every slice.
    #[inline(always)]
    fn check(row: &Row, x0: usize, x1: usize, dist: &[f32], labels: &[u32]) {
        let len = [row.l.len(), row.a.len(), row.b.len(), row.xs.len(), dist.len(), labels.len()];
        assert!(x0 <= x1 && len.iter().all(|&n| x1 + LANES <= n), "span {x0}..{x1} leaves a vector of room");
    }

    /// [`super::span_scalar`] with 8-lane AVX2 vectors.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(in super::super) fn span_avx2(row: Row, x0: usize, x1: usize, p: &Probe, dist: &mut [f32], labels: &mut [u32]) {
        check(&row, x0, x1, dist, labels);
        let (cx, cl, ca, cb) = (_mm256_set1_ps(p.x), _mm256_set1_ps(p.l), _mm256_set1_ps(p.a), _mm256_set1_ps(p.b));
        let (dy2, sw) = (_mm256_set1_ps(p.dy2), _mm256_set1_ps(p.sw));
        let k = _mm256_castsi256_ps(_mm256_set1_epi32(p.k as i32));
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mut s = x0;
        while s < x1 {
            // Lanes past `x1` are masked off (they belong to no window of this centre).
            let valid = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32((x1 - s) as i32), lane));
            // SAFETY: `check` keeps `s..s + 8` inside every slice for `s < x1`.
            unsafe {
                let dx = _mm256_sub_ps(cx, _mm256_loadu_ps(row.xs.as_ptr().add(s)));
                let tl = _mm256_sub_ps(_mm256_loadu_ps(row.l.as_ptr().add(s)), cl);
                let ta = _mm256_sub_ps(_mm256_loadu_ps(row.a.as_ptr().add(s)), ca);
                let tb = _mm256_sub_ps(_mm256_loadu_ps(row.b.as_ptr().add(s)), cb);
                let d = _mm256_mul_ps(_mm256_fmadd_ps(dx, dx, dy2), sw);
                let d = _mm256_fmadd_ps(tb, tb, _mm256_fmadd_ps(ta, ta, _mm256_fmadd_ps(tl, tl, d)));
                let old = _mm256_loadu_ps(dist.as_ptr().add(s));
                let nearer = _mm256_and_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(d, old), valid);
                _mm256_storeu_ps(dist.as_mut_ptr().add(s), _mm256_blendv_ps(old, d, nearer));
                let label_ptr = labels.as_mut_ptr().add(s) as *mut f32;
                _mm256_storeu_ps(label_ptr, _mm256_blendv_ps(_mm256_loadu_ps(label_ptr), k, nearer));
            }
            s += 8;
        }
    }

    /// [`super::tally_scalar`] with 8-lane AVX2 vectors: each half of a 16-pixel group, one
    /// masked add per centre present in it.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(in super::super) fn tally_avx2(y: usize, labels: &[u32], row: Row, tally: &mut Tally) {
        let len = [row.l.len(), row.a.len(), row.b.len(), row.xs.len(), labels.len()];
        assert!(labels.len().is_multiple_of(LANES) && len.iter().all(|&n| n >= labels.len()), "rows of whole vectors");
        let (one, yv, unset) = (_mm256_set1_ps(1.0), _mm256_set1_ps(y as f32), _mm256_set1_epi32(UNSET as i32));
        for s in (0..labels.len()).step_by(8) {
            // SAFETY: the assert keeps `s..s + 8` inside every slice.
            let (kv, values) = unsafe {
                let kv = _mm256_loadu_si256(labels.as_ptr().add(s) as *const __m256i);
                let load = |p: &[f32]| _mm256_loadu_ps(p.as_ptr().add(s));
                (kv, [one, yv, load(row.xs), load(row.l), load(row.a), load(row.b)])
            };
            let mut remaining = !_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(kv, unset))) & 0xff;
            let half = s % LANES;
            while remaining != 0 {
                let k = labels[s + remaining.trailing_zeros() as usize];
                let same = _mm256_castsi256_ps(_mm256_cmpeq_epi32(kv, _mm256_set1_epi32(k as i32)));
                remaining &= !_mm256_movemask_ps(same);
                let slot = tally.slot(k);
                for (c, v) in values.iter().enumerate() {
                    let lanes = &mut slot[c][half..half + 8];
                    // SAFETY: `lanes` holds exactly 8 floats.
                    unsafe {
                        let acc = _mm256_loadu_ps(lanes.as_ptr());
                        _mm256_storeu_ps(lanes.as_mut_ptr(), _mm256_blendv_ps(acc, _mm256_add_ps(acc, *v), same));
                    }
                }
            }
        }
    }

    /// [`super::tally_scalar`] with 16-lane AVX-512 vectors: one masked add per centre present
    /// in a 16-pixel group.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(in super::super) fn tally_avx512(y: usize, labels: &[u32], row: Row, tally: &mut Tally) {
        let len = [row.l.len(), row.a.len(), row.b.len(), row.xs.len(), labels.len()];
        assert!(labels.len().is_multiple_of(LANES) && len.iter().all(|&n| n >= labels.len()), "rows of whole vectors");
        let (one, yv, unset) = (_mm512_set1_ps(1.0), _mm512_set1_ps(y as f32), _mm512_set1_epi32(UNSET as i32));
        for s in (0..labels.len()).step_by(LANES) {
            // SAFETY: the assert keeps `s..s + 16` inside every slice.
            let (kv, values) = unsafe {
                let kv = _mm512_loadu_epi32(labels.as_ptr().add(s) as *const i32);
                let load = |p: &[f32]| _mm512_loadu_ps(p.as_ptr().add(s));
                (kv, [one, yv, load(row.xs), load(row.l), load(row.a), load(row.b)])
            };
            let mut remaining = !_mm512_cmpeq_epi32_mask(kv, unset);
            while remaining != 0 {
                let k = labels[s + remaining.trailing_zeros() as usize];
                let same = _mm512_cmpeq_epi32_mask(kv, _mm512_set1_epi32(k as i32));
                remaining &= !same;
                let slot = tally.slot(k);
                for (c, v) in values.iter().enumerate() {
                    let lanes = &mut slot[c];
                    // SAFETY: `lanes` holds exactly 16 floats.
                    unsafe {
                        let acc = _mm512_loadu_ps(lanes.as_ptr());
                        _mm512_storeu_ps(lanes.as_mut_ptr(), _mm512_mask_add_ps(acc, same, acc, *v));
                    }
                }
            }
        }
    }

    /// [`super::span_scalar`] with 16-lane AVX-512 vectors.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(in super::super) fn span_avx512(
        row: Row,
        x0: usize,
        x1: usize,
        p: &Probe,
        dist: &mut [f32],
        labels: &mut [u32],
    ) {
        check(&row, x0, x1, dist, labels);
        let (cx, cl, ca, cb) = (_mm512_set1_ps(p.x), _mm512_set1_ps(p.l), _mm512_set1_ps(p.a), _mm512_set1_ps(p.b));
        let (dy2, sw) = (_mm512_set1_ps(p.dy2), _mm512_set1_ps(p.sw));
        let k = _mm512_set1_epi32(p.k as i32);
        let mut s = x0;
        while s < x1 {
            // Lanes past `x1` are masked off (they belong to no window of this centre).
            let valid: __mmask16 = if x1 - s >= 16 { 0xffff } else { (1u16 << (x1 - s)) - 1 };
            // SAFETY: `check` keeps `s..s + 16` inside every slice for `s < x1`.
            unsafe {
                let dx = _mm512_sub_ps(cx, _mm512_loadu_ps(row.xs.as_ptr().add(s)));
                let tl = _mm512_sub_ps(_mm512_loadu_ps(row.l.as_ptr().add(s)), cl);
                let ta = _mm512_sub_ps(_mm512_loadu_ps(row.a.as_ptr().add(s)), ca);
                let tb = _mm512_sub_ps(_mm512_loadu_ps(row.b.as_ptr().add(s)), cb);
                let d = _mm512_mul_ps(_mm512_fmadd_ps(dx, dx, dy2), sw);
                let d = _mm512_fmadd_ps(tb, tb, _mm512_fmadd_ps(ta, ta, _mm512_fmadd_ps(tl, tl, d)));
                let old = _mm512_loadu_ps(dist.as_ptr().add(s));
                let nearer = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(valid, d, old);
                _mm512_storeu_ps(dist.as_mut_ptr().add(s), _mm512_mask_blend_ps(nearer, old, d));
                let label_ptr = labels.as_mut_ptr().add(s) as *mut i32;
                let new = _mm512_mask_blend_epi32(nearer, _mm512_loadu_epi32(label_ptr), k);
                _mm512_storeu_epi32(label_ptr, new);
            }
            s += 16;
        }
    }
}
