//! Seed placement: skimage's `skimage.util.regular_grid`, line by line.

/// `regular_grid(shape, n_points)`: for each axis a `(start, step)` of a slice `start::step`
/// that places about `n_points` points evenly. With no more elements than `n_points`, every
/// element (`(0, 1)` on each axis). Thin axes (shorter than the even step) get one point and the
/// other axes share the rest, as skimage does.
pub(super) fn regular_grid(shape: &[usize], n_points: usize) -> Vec<(usize, usize)> {
    let ndim = shape.len();
    let space_size: f64 = shape.iter().map(|&d| d as f64).product();
    if space_size <= n_points as f64 {
        return vec![(0, 1); ndim];
    }
    // np.argsort of three elements is an insertion sort, so stable, like this one.
    let mut order: Vec<usize> = (0..ndim).collect();
    order.sort_by_key(|&i| shape[i]);
    let sorted: Vec<f64> = order.iter().map(|&i| shape[i] as f64).collect();
    let n = n_points as f64;
    let mut steps = vec![(space_size / n).powf(1.0 / ndim as f64); ndim];
    if sorted.iter().zip(&steps).any(|(d, s)| d < s) {
        for dim in 0..ndim {
            steps[dim] = sorted[dim];
            let rest: f64 = sorted[dim + 1..].iter().product();
            let remaining = ndim - dim - 1;
            if remaining > 0 {
                let step = (rest / n).powf(1.0 / remaining as f64);
                steps[dim + 1..].iter_mut().for_each(|s| *s = step);
            }
            if sorted.iter().zip(&steps).all(|(d, s)| d >= s) {
                break;
            }
        }
    }
    let sorted_slices: Vec<(usize, usize)> =
        steps.iter().map(|&s| ((s / 2.0).floor() as usize, (s.round_ties_even() as usize).max(1))).collect();
    let mut slices = vec![(0, 1); ndim];
    for (rank, &axis) in order.iter().enumerate() {
        slices[axis] = sorted_slices[rank];
    }
    slices
}

/// The `(y, x)` of every grid point of a `[1, height, width]` shape, row-major (skimage's
/// `_get_grid_centroids`, depth 1).
pub(super) fn grid_points(shape: &[usize; 3], slices: &[(usize, usize)]) -> Vec<[f64; 2]> {
    let [_, height, width] = *shape;
    let (y0, sy) = slices[1];
    let (x0, sx) = slices[2];
    let mut points = Vec::new();
    for y in (y0..height).step_by(sy) {
        for x in (x0..width).step_by(sx) {
            points.push([y as f64, x as f64]);
        }
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regular_grid_matches_the_skimage_docstring() {
        assert_eq!(regular_grid(&[20, 40], 8), vec![(5, 10), (5, 10)]);
        assert_eq!(regular_grid(&[20, 40], 32), vec![(2, 5), (2, 5)]);
        assert_eq!(regular_grid(&[3, 20, 40], 8), vec![(1, 3), (5, 10), (5, 10)]);
    }

    #[test]
    fn a_480x640_image_gets_391_seeds_28_pixels_apart() {
        let shape = [1, 480, 640];
        let slices = regular_grid(&shape, 400);
        assert_eq!(slices, vec![(0, 1), (13, 28), (13, 28)]);
        assert_eq!(grid_points(&shape, &slices).len(), 17 * 23);
        // The search window comes from the grid over the seed count: same step, other start.
        assert_eq!(regular_grid(&shape, 391), vec![(0, 1), (14, 28), (14, 28)]);
    }

    #[test]
    fn an_image_with_fewer_pixels_than_seeds_seeds_every_pixel() {
        let shape = [1, 4, 4];
        let slices = regular_grid(&shape, 400);
        assert_eq!(slices, vec![(0, 1); 3]);
        assert_eq!(grid_points(&shape, &slices).len(), 16);
    }

    #[test]
    fn a_one_row_image_spreads_its_seeds_along_the_row() {
        let shape = [1, 1, 1000];
        let slices = regular_grid(&shape, 100);
        assert_eq!(slices, vec![(0, 1), (0, 1), (5, 10)]);
        assert_eq!(grid_points(&shape, &slices).len(), 100);
    }
}
