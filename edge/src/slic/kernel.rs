//! The innermost step of the assignment: one centre against a run of pixels of one row, each
//! moving to the centre when strictly nearer (`_slic_cython`'s `distance > dist_center`).
//!
//! Three builds of the same arithmetic: scalar (the reference), AVX2 (8 lanes) and AVX-512 (16
//! lanes), the last vector of a run masked. Each computes, per pixel and in this order,
//! `(dy2 + dx * dx) * sw + ((tl * tl + ta * ta) + tb * tb)` with IEEE single-precision adds and
//! multiplies and no fused multiply-add, so all three give bit-identical results.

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
    (p.dy2 + dx * dx) * p.sw + (tl * tl + ta * ta + tb * tb)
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

#[cfg(target_arch = "x86_64")]
pub(super) mod x86 {
    use super::{LANES, Probe, Row};
    use std::arch::x86_64::*;

    /// Checks what the vector loads and stores below rely on: whole vectors from `x0` up to
    /// `x1 + LANES - 1` stay inside every slice.
    #[inline(always)]
    fn check(row: &Row, x0: usize, x1: usize, dist: &[f32], labels: &[u32]) {
        let len = [row.l.len(), row.a.len(), row.b.len(), row.xs.len(), dist.len(), labels.len()];
        assert!(x0 <= x1 && len.iter().all(|&n| x1 + LANES <= n), "span {x0}..{x1} leaves a vector of room");
    }

    /// [`super::span_scalar`] with 8-lane AVX2 vectors.
    #[target_feature(enable = "avx2")]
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
                let spatial = _mm256_mul_ps(_mm256_add_ps(dy2, _mm256_mul_ps(dx, dx)), sw);
                let tl = _mm256_sub_ps(_mm256_loadu_ps(row.l.as_ptr().add(s)), cl);
                let ta = _mm256_sub_ps(_mm256_loadu_ps(row.a.as_ptr().add(s)), ca);
                let tb = _mm256_sub_ps(_mm256_loadu_ps(row.b.as_ptr().add(s)), cb);
                let colour =
                    _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(tl, tl), _mm256_mul_ps(ta, ta)), _mm256_mul_ps(tb, tb));
                let d = _mm256_add_ps(spatial, colour);
                let old = _mm256_loadu_ps(dist.as_ptr().add(s));
                let nearer = _mm256_and_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(d, old), valid);
                _mm256_storeu_ps(dist.as_mut_ptr().add(s), _mm256_blendv_ps(old, d, nearer));
                let label_ptr = labels.as_mut_ptr().add(s) as *mut f32;
                _mm256_storeu_ps(label_ptr, _mm256_blendv_ps(_mm256_loadu_ps(label_ptr), k, nearer));
            }
            s += 8;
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
                let spatial = _mm512_mul_ps(_mm512_add_ps(dy2, _mm512_mul_ps(dx, dx)), sw);
                let tl = _mm512_sub_ps(_mm512_loadu_ps(row.l.as_ptr().add(s)), cl);
                let ta = _mm512_sub_ps(_mm512_loadu_ps(row.a.as_ptr().add(s)), ca);
                let tb = _mm512_sub_ps(_mm512_loadu_ps(row.b.as_ptr().add(s)), cb);
                let colour =
                    _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(tl, tl), _mm512_mul_ps(ta, ta)), _mm512_mul_ps(tb, tb));
                let d = _mm512_add_ps(spatial, colour);
                let old = _mm512_loadu_ps(dist.as_ptr().add(s));
                let nearer = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(valid, d, old);
                // Blend and store whole vectors, so the next centre's loads can be forwarded.
                _mm512_storeu_ps(dist.as_mut_ptr().add(s), _mm512_mask_blend_ps(nearer, old, d));
                let label_ptr = labels.as_mut_ptr().add(s) as *mut i32;
                let new = _mm512_mask_blend_epi32(nearer, _mm512_loadu_epi32(label_ptr), k);
                _mm512_storeu_epi32(label_ptr, new);
            }
            s += 16;
        }
    }
}
