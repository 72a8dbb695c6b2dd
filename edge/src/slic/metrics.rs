//! Superpixel quality against a ground-truth segmentation, both given as one label a pixel
//! (row-major, `width * height`; label values are arbitrary `u32`s).
//!
//! The definitions follow the superpixel benchmark of Stutz, Hermans and Leibe (CVIU 2018):
//! a pixel is a *boundary pixel* of a label map when its right or lower neighbour has another
//! label (one pixel a boundary, not two), and a tolerance is a square (Chebyshev) neighbourhood.
//! `ops/bench/slic_skimage.py` computes the same three figures in numpy.
//!
//! Each function panics if a map does not hold `width * height` labels.

/// Marks the boundary pixels of `labels`: those whose right or lower neighbour differs.
pub fn boundary_pixels(labels: &[u32], width: usize, height: usize) -> Vec<bool> {
    assert_eq!(labels.len(), width * height, "one label a pixel");
    let mut out = vec![false; labels.len()];
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            out[i] =
                (x + 1 < width && labels[i + 1] != labels[i]) || (y + 1 < height && labels[i + width] != labels[i]);
        }
    }
    out
}

/// Share of ground-truth boundary pixels with a superpixel boundary pixel within `tolerance_px`
/// (Chebyshev distance: a `(2 t + 1)^2` square). 1 when the ground truth has no boundary.
pub fn boundary_recall(labels: &[u32], gt_labels: &[u32], width: usize, height: usize, tolerance_px: usize) -> f64 {
    assert_eq!(gt_labels.len(), width * height, "one ground-truth label a pixel");
    let ours = dilate(&boundary_pixels(labels, width, height), width, height, tolerance_px);
    let truth = boundary_pixels(gt_labels, width, height);
    let total = truth.iter().filter(|&&t| t).count();
    if total == 0 {
        return 1.0;
    }
    let hit = truth.iter().zip(&ours).filter(|&(&t, &o)| t && o).count();
    hit as f64 / total as f64
}

/// Undersegmentation error as corrected by Neubert and Protzel (2012), the form the Stutz et al.
/// benchmark uses: `1/N * sum over ground-truth segments G, over superpixels S meeting G, of
/// min(|S ∩ G|, |S \ G|)`. Each superpixel is charged, for each segment it overlaps, the smaller
/// of its parts inside and outside that segment: 0 is a perfect fit, and a superpixel split a : b
/// over two segments costs 2 min(a, b).
pub fn undersegmentation_error(labels: &[u32], gt_labels: &[u32], width: usize, height: usize) -> f64 {
    let overlaps = overlaps(labels, gt_labels, width, height);
    let mut error = 0u64;
    for group in overlaps.chunk_by(|p, q| p.0 == q.0) {
        let size: u64 = group.iter().map(|o| o.2).sum();
        error += group.iter().map(|o| o.2.min(size - o.2)).sum::<u64>();
    }
    error as f64 / labels.len().max(1) as f64
}

/// Achievable segmentation accuracy: the share of pixels labelled right when every superpixel
/// takes the ground-truth segment it overlaps most (`1/N * sum over S of max_G |S ∩ G|`).
pub fn achievable_segmentation_accuracy(labels: &[u32], gt_labels: &[u32], width: usize, height: usize) -> f64 {
    let overlaps = overlaps(labels, gt_labels, width, height);
    let best: u64 = overlaps.chunk_by(|p, q| p.0 == q.0).map(|g| g.iter().map(|o| o.2).max().unwrap_or(0)).sum();
    best as f64 / labels.len().max(1) as f64
}

/// `(superpixel, segment, pixels in both)` for every pair that overlaps, sorted.
fn overlaps(labels: &[u32], gt_labels: &[u32], width: usize, height: usize) -> Vec<(u32, u32, u64)> {
    assert_eq!(labels.len(), width * height, "one label a pixel");
    assert_eq!(gt_labels.len(), width * height, "one ground-truth label a pixel");
    let mut keys: Vec<u64> = labels.iter().zip(gt_labels).map(|(&s, &g)| (s as u64) << 32 | g as u64).collect();
    keys.sort_unstable();
    keys.chunk_by(|p, q| p == q).map(|run| ((run[0] >> 32) as u32, run[0] as u32, run.len() as u64)).collect()
}

/// True where `mask` has a true pixel within Chebyshev distance `radius`.
fn dilate(mask: &[bool], width: usize, height: usize, radius: usize) -> Vec<bool> {
    if radius == 0 {
        return mask.to_vec();
    }
    // Along rows, then along columns, each with a running count over the window.
    let along = |get: &dyn Fn(usize) -> bool, len: usize, out: &mut dyn FnMut(usize, bool)| {
        let mut count = (0..radius.min(len)).filter(|&i| get(i)).count();
        for i in 0..len {
            if i + radius < len && get(i + radius) {
                count += 1;
            }
            if i > radius && get(i - radius - 1) {
                count -= 1;
            }
            out(i, count > 0);
        }
    };
    let mut rows = vec![false; mask.len()];
    for y in 0..height {
        along(&|x| mask[y * width + x], width, &mut |x, v| rows[y * width + x] = v);
    }
    let mut out = vec![false; mask.len()];
    for x in 0..width {
        along(&|y| rows[y * width + x], height, &mut |y, v| out[y * width + x] = v);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_map_scores_perfectly_against_itself() {
        let labels: Vec<u32> = (0..48).map(|i| (i % 8 / 3 + i / 8 / 2 * 3) as u32).collect();
        assert_eq!(boundary_recall(&labels, &labels, 8, 6, 0), 1.0);
        assert_eq!(undersegmentation_error(&labels, &labels, 8, 6), 0.0);
        assert_eq!(achievable_segmentation_accuracy(&labels, &labels, 8, 6), 1.0);
    }

    #[test]
    fn a_boundary_one_pixel_off_is_recalled_only_with_tolerance() {
        // Ground truth split between columns 3 and 4, superpixels between 4 and 5.
        let gt: Vec<u32> = (0..80).map(|i| u32::from(i % 10 >= 4)).collect();
        let sp: Vec<u32> = (0..80).map(|i| u32::from(i % 10 >= 5)).collect();
        assert_eq!(boundary_recall(&sp, &gt, 10, 8, 0), 0.0);
        assert_eq!(boundary_recall(&sp, &gt, 10, 8, 1), 1.0);
        // One column of 8 pixels (of 80) is on the wrong side, charged on both sides.
        assert!((undersegmentation_error(&sp, &gt, 10, 8) - 16.0 / 80.0).abs() < 1e-12);
        assert!((achievable_segmentation_accuracy(&sp, &gt, 10, 8) - 72.0 / 80.0).abs() < 1e-12);
    }

    #[test]
    fn one_superpixel_over_two_equal_segments_has_error_one() {
        let gt: Vec<u32> = (0..16).map(|i| u32::from(i >= 8)).collect();
        let sp = vec![5u32; 16];
        // Each half is charged min(8, 8): the whole image once.
        assert_eq!(undersegmentation_error(&sp, &gt, 4, 4), 1.0);
        assert_eq!(achievable_segmentation_accuracy(&sp, &gt, 4, 4), 0.5);
        assert_eq!(boundary_recall(&sp, &gt, 4, 4, 3), 0.0);
    }

    #[test]
    fn dilation_reaches_exactly_the_radius() {
        let mut mask = vec![false; 49];
        mask[3 * 7 + 3] = true;
        let out = dilate(&mask, 7, 7, 2);
        for y in 0..7usize {
            for x in 0..7usize {
                let near = y.abs_diff(3) <= 2 && x.abs_diff(3) <= 2;
                assert_eq!(out[y * 7 + x], near, "({y}, {x})");
            }
        }
    }
}
