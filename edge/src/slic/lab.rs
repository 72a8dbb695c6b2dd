//! RGB to CIELAB as `skimage.color.rgb2lab` (after `slic`'s min-max stretch), and scipy's
//! Gaussian filter with `reflect` borders.

use super::isa::Isa;
use super::kernel;
use rayon::prelude::*;

/// skimage's `xyz_from_rgb` (sRGB, D65).
const XYZ_FROM_RGB: [[f64; 3]; 3] =
    [[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169], [0.019334, 0.119193, 0.950227]];
/// skimage's D65 white for the 2° observer.
const WHITE_D65: [f64; 3] = [0.95047, 1.0, 1.08883];

/// An image in CIELAB, one plane a channel, each value times a scale (`1 / compactness`). Rows
/// are `stride` apart ([`kernel::stride`]); the padding after `width` is 0.
#[derive(Debug, Clone)]
pub(super) struct Lab {
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    pub l: Vec<f32>,
    pub a: Vec<f32>,
    pub b: Vec<f32>,
}

/// Linear-light value of each 8-bit level after the min-max stretch to \[0, 1\] that `slic`
/// applies over the whole image (`(v / 255 - lo / 255) / (hi / 255 - lo / 255)`), then sRGB
/// decompanding as `rgb2xyz`.
pub(super) fn linear_levels(lo: u8, hi: u8) -> [f32; 256] {
    let (lo, hi) = (lo as f64 / 255.0, hi as f64 / 255.0);
    let mut lut = [0.0f32; 256];
    for (v, out) in lut.iter_mut().enumerate() {
        let mut x = v as f64 / 255.0 - lo;
        if hi != lo {
            x /= hi - lo;
        }
        *out = if x > 0.04045 { ((x + 0.055) / 1.055).powf(2.4) } else { x / 12.92 } as f32;
    }
    lut
}

/// `rgb2lab` of an 8-bit RGB image, stretched by its own min and max first as `slic` does, every
/// value times `scale`.
pub(super) fn rgb_to_scaled_lab(isa: Isa, rgb: &[u8], width: usize, height: usize, scale: f64) -> Lab {
    let (lo, hi) = rgb.iter().fold((u8::MAX, u8::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let levels = linear_levels(lo, hi);
    let mut m = [[0.0f32; 3]; 3];
    for (row, (xyz, white)) in m.iter_mut().zip(XYZ_FROM_RGB.iter().zip(WHITE_D65)) {
        for (out, c) in row.iter_mut().zip(xyz) {
            *out = (c / white) as f32;
        }
    }
    let stride = kernel::stride(width);
    let n = stride * height;
    let (mut l, mut a, mut b) = (vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]);
    let scale = scale as f32;
    l.par_chunks_mut(stride)
        .zip(a.par_chunks_mut(stride))
        .zip(b.par_chunks_mut(stride))
        .zip(rgb.par_chunks(3 * width))
        .with_min_len(8)
        .for_each(|(((l, a), b), px)| {
            convert_row(isa, px, &levels, &m, scale, &mut l[..width], &mut a[..width], &mut b[..width])
        });
    Lab { width, height, stride, l, a, b }
}

#[allow(clippy::too_many_arguments)]
fn convert_row(
    isa: Isa,
    px: &[u8],
    levels: &[f32; 256],
    m: &[[f32; 3]; 3],
    scale: f32,
    l: &mut [f32],
    a: &mut [f32],
    b: &mut [f32],
) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Isa::Avx2` is only detected on CPUs with AVX2.
        Isa::Avx2 | Isa::Avx512 => unsafe { convert_row_avx2(px, levels, m, scale, l, a, b) },
        Isa::Baseline => convert_row_impl(px, levels, m, scale, l, a, b),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn convert_row_avx2(
    px: &[u8],
    levels: &[f32; 256],
    m: &[[f32; 3]; 3],
    scale: f32,
    l: &mut [f32],
    a: &mut [f32],
    b: &mut [f32],
) {
    convert_row_impl(px, levels, m, scale, l, a, b)
}

/// One row: the linear RGB levels go into the three planes first (a table look-up, scalar), then
/// one vectorisable pass turns them into Lab in place.
#[inline(always)]
fn convert_row_impl(
    px: &[u8],
    levels: &[f32; 256],
    m: &[[f32; 3]; 3],
    scale: f32,
    l: &mut [f32],
    a: &mut [f32],
    b: &mut [f32],
) {
    for (((p, r), g), bl) in px.chunks_exact(3).zip(l.iter_mut()).zip(a.iter_mut()).zip(b.iter_mut()) {
        *r = levels[p[0] as usize];
        *g = levels[p[1] as usize];
        *bl = levels[p[2] as usize];
    }
    for ((l, a), b) in l.iter_mut().zip(a.iter_mut()).zip(b.iter_mut()) {
        let (r, g, bl) = (*l, *a, *b);
        let fx = lab_f(m[0][0] * r + m[0][1] * g + m[0][2] * bl);
        let fy = lab_f(m[1][0] * r + m[1][1] * g + m[1][2] * bl);
        let fz = lab_f(m[2][0] * r + m[2][1] * g + m[2][2] * bl);
        *l = (116.0 * fy - 16.0) * scale;
        *a = (500.0 * (fx - fy)) * scale;
        *b = (200.0 * (fy - fz)) * scale;
    }
}

/// The CIE Lab companding `f(t)` as `xyz2lab` (threshold 0.008856, slope 7.787).
#[inline(always)]
pub(super) fn lab_f(t: f32) -> f32 {
    let linear = 7.787 * t + 16.0 / 116.0;
    let root = cbrt(t.max(f32::MIN_POSITIVE));
    if t > 0.008856 { root } else { linear }
}

/// Cube root of a positive normal `t`, branch-free so it vectorises: an exponent-thirding guess
/// and two Halley steps (cubic convergence: ~3% error, then ~1e-5, then below f32 precision).
#[inline(always)]
fn cbrt(t: f32) -> f32 {
    let mut y = f32::from_bits(t.to_bits() / 3 + 709_921_077);
    for _ in 0..2 {
        let y3 = y * y * y;
        y *= (y3 + 2.0 * t) / (2.0 * y3 + t);
    }
    y
}

/// scipy's `_gaussian_kernel1d` for order 0 with `truncate = 4`: radius `int(4 sigma + 0.5)`,
/// weights `exp(-x^2 / (2 sigma^2))` normalised to sum to 1.
pub(super) fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    let radius = (4.0 * sigma + 0.5) as i64;
    let weights: Vec<f64> = (-radius..=radius).map(|x| (-0.5 / (sigma * sigma) * (x * x) as f64).exp()).collect();
    let sum: f64 = weights.iter().sum();
    weights.iter().map(|w| w / sum).collect()
}

/// scipy's `reflect` border (`d c b a | a b c d | d c b a`): the source index of `i` on an axis
/// of `n` elements.
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let m = i.rem_euclid(2 * n);
    (if m < n { m } else { 2 * n - 1 - m }) as usize
}

impl Lab {
    /// Gaussian smoothing of each channel, as `gaussian(lab, sigma, mode='reflect')` in `slic`:
    /// along y, then along x.
    pub(super) fn smooth(&mut self, sigma: f64) {
        let kernel: Vec<f32> = gaussian_kernel(sigma).iter().map(|&w| w as f32).collect();
        if kernel.len() == 1 {
            return;
        }
        let mut out = vec![0.0f32; self.l.len()];
        for plane in [&mut self.l, &mut self.a, &mut self.b] {
            smooth_plane(plane, &mut out, self.width, self.height, self.stride, &kernel);
            std::mem::swap(plane, &mut out);
        }
    }
}

/// One plane through the separable filter into `out` (same layout; the padding stays 0), one
/// output row at a time: the column filter into a padded row buffer, then the row filter. Sums as scipy's symmetric `correlate1d`:
/// `centre * w0 + (left_j + right_j) * w_j` for j = 1, 2, ...
fn smooth_plane(src: &[f32], out: &mut [f32], w: usize, h: usize, stride: usize, kernel: &[f32]) {
    let r = kernel.len() / 2;
    out.par_chunks_mut(stride).enumerate().with_min_len(8).for_each_init(
        || vec![0.0f32; w + 2 * r],
        |padded, (y, out)| {
            let row = |dy: isize| &src[reflect(y as isize + dy, h) * stride..][..w];
            let mid = &mut padded[r..r + w];
            for (m, &v) in mid.iter_mut().zip(row(0)) {
                *m = v * kernel[r];
            }
            for j in 1..=r {
                for ((m, &up), &down) in mid.iter_mut().zip(row(-(j as isize))).zip(row(j as isize)) {
                    *m += (up + down) * kernel[r + j];
                }
            }
            for i in 0..r {
                padded[i] = padded[r + reflect(i as isize - r as isize, w)];
                padded[r + w + i] = padded[r + reflect((w + i) as isize, w)];
            }
            let out = &mut out[..w];
            for (o, &v) in out.iter_mut().zip(&padded[r..r + w]) {
                *o = v * kernel[r];
            }
            for j in 1..=r {
                for ((o, &left), &right) in out.iter_mut().zip(&padded[r - j..]).zip(&padded[r + j..]) {
                    *o += (left + right) * kernel[r + j];
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `rgb2lab` in f64 as skimage writes it, for one linear-light pixel.
    fn lab_f64(rgb: [f64; 3]) -> [f64; 3] {
        let lin = rgb.map(|x| if x > 0.04045 { ((x + 0.055) / 1.055).powf(2.4) } else { x / 12.92 });
        let mut f = [0.0; 3];
        for i in 0..3 {
            let t = (0..3).map(|j| XYZ_FROM_RGB[i][j] * lin[j]).sum::<f64>() / WHITE_D65[i];
            f[i] = if t > 0.008856 { t.cbrt() } else { 7.787 * t + 16.0 / 116.0 };
        }
        [116.0 * f[1] - 16.0, 500.0 * (f[0] - f[1]), 200.0 * (f[1] - f[2])]
    }

    #[test]
    fn lab_matches_skimage_formula_within_a_thousandth() {
        // Every level of each channel on a ramp, with black and white present so the min-max
        // stretch is the identity.
        let mut rgb = Vec::new();
        for v in 0..=255u8 {
            rgb.extend_from_slice(&[v, 255 - v, v / 2]);
            rgb.extend_from_slice(&[v, v, v]);
            rgb.extend_from_slice(&[v.wrapping_mul(37), v.wrapping_mul(101), v.wrapping_mul(7)]);
        }
        let lab = rgb_to_scaled_lab(Isa::detect(), &rgb, 3, 256, 1.0);
        assert_eq!(lab.stride, kernel::stride(3));
        for (i, p) in rgb.chunks_exact(3).enumerate() {
            let i = i / 3 * lab.stride + i % 3;
            let want = lab_f64([p[0] as f64 / 255.0, p[1] as f64 / 255.0, p[2] as f64 / 255.0]);
            let got = [lab.l[i], lab.a[i], lab.b[i]];
            for c in 0..3 {
                assert!((got[c] as f64 - want[c]).abs() < 1e-3, "pixel {p:?} channel {c}: {got:?} vs {want:?}");
            }
        }
        // White is L 100, a 0, b 0.
        let white = 255 * lab.stride + 1;
        assert!((lab.l[white] - 100.0).abs() < 1e-3 && lab.a[white].abs() < 1e-2 && lab.b[white].abs() < 1e-2);
    }

    #[test]
    fn the_stretch_maps_the_darkest_level_to_black_and_the_brightest_to_white() {
        let levels = linear_levels(50, 150);
        assert_eq!(levels[50], 0.0);
        assert!((levels[150] - 1.0).abs() < 1e-6);
        assert!(levels[100] > 0.2 && levels[100] < 0.22, "{}", levels[100]); // 0.5 decompanded
        // A flat image is only shifted to 0 (skimage divides by max - min only when it is not 0).
        assert_eq!(linear_levels(80, 80)[80], 0.0);
    }

    #[test]
    fn smoothing_matches_scipy_reflect_on_a_delta() {
        // skimage docstring: gaussian(delta3x3, sigma=1, mode='reflect').
        let (w, stride) = (3, kernel::stride(3));
        let mut lab = Lab {
            width: w,
            height: 3,
            stride,
            l: vec![0.0; 3 * stride],
            a: vec![0.0; 3 * stride],
            b: vec![0.0; 3 * stride],
        };
        lab.l[stride + 1] = 1.0;
        lab.smooth(1.0);
        let (corner, edge, centre) = (0.087_673_08, 0.120_750_24, 0.166_306_7);
        let want = [[corner, edge, corner], [edge, centre, edge], [corner, edge, corner]];
        for (y, want) in want.iter().enumerate() {
            for (x, want) in want.iter().enumerate() {
                let got = lab.l[y * stride + x];
                assert!((got - want).abs() < 1e-6, "({y}, {x}): {got} vs {want}");
            }
            assert!(lab.l[y * stride + w..(y + 1) * stride].iter().all(|&v| v == 0.0), "padding stays 0");
        }
    }

    #[test]
    fn the_paper_sigma_uses_a_three_tap_kernel() {
        let k = gaussian_kernel(0.2);
        assert_eq!(k.len(), 3);
        assert!((k[0] - (-12.5f64).exp() / (1.0 + 2.0 * (-12.5f64).exp())).abs() < 1e-15);
        assert_eq!(reflect(-1, 5), 0);
        assert_eq!(reflect(5, 5), 4);
        assert_eq!(reflect(-3, 2), 1);
        assert_eq!(reflect(0, 1), 0);
        assert_eq!(reflect(2, 1), 0);
    }
}
