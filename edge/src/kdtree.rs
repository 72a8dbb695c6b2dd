//! A static 3D k-d tree for k-nearest-neighbour queries on a scan (normal estimation).

use nalgebra::Point3;

/// Points reordered into a balanced tree: node `i`'s subtree is `order[lo..hi]` with the median
/// at the middle, split on the axis of largest spread.
pub struct KdTree<'a> {
    points: &'a [Point3<f64>],
    order: Vec<u32>,
    axes: Vec<u8>,
}

impl<'a> KdTree<'a> {
    pub fn new(points: &'a [Point3<f64>]) -> KdTree<'a> {
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        let mut axes = vec![0u8; points.len()];
        build(points, &mut order, &mut axes, 0);
        KdTree { points, order, axes }
    }

    /// Indices of the `k` points nearest to `query` (the query itself included if it is one of
    /// the points), nearest first.
    pub fn nearest(&self, query: &Point3<f64>, k: usize, out: &mut Vec<(f64, u32)>) {
        out.clear();
        if k == 0 || self.points.is_empty() {
            return;
        }
        self.search(0, self.order.len(), query, k, out);
    }

    fn search(&self, lo: usize, hi: usize, query: &Point3<f64>, k: usize, best: &mut Vec<(f64, u32)>) {
        if lo >= hi {
            return;
        }
        let mid = (lo + hi) / 2;
        let index = self.order[mid];
        let point = &self.points[index as usize];
        let d2 = (point - query).norm_squared();
        // `best` stays sorted, nearest first, so the worst is the last.
        if best.len() < k || d2 < best[best.len() - 1].0 {
            if best.len() == k {
                best.pop();
            }
            let at = best.partition_point(|(d, _)| *d <= d2);
            best.insert(at, (d2, index));
        }
        let axis = self.axes[mid] as usize;
        let delta = query[axis] - point[axis];
        let (near, far) = if delta < 0.0 { ((lo, mid), (mid + 1, hi)) } else { ((mid + 1, hi), (lo, mid)) };
        self.search(near.0, near.1, query, k, best);
        if best.len() < k || delta * delta < best[best.len() - 1].0 {
            self.search(far.0, far.1, query, k, best);
        }
    }
}

fn build(points: &[Point3<f64>], order: &mut [u32], axes: &mut [u8], depth: usize) {
    if order.len() <= 1 {
        return;
    }
    // Split on the axis with the largest spread: scans are flat in z, long in x and y.
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for &i in order.iter() {
        let p = &points[i as usize];
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(depth % 3);
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&a, &b| points[a as usize][axis].total_cmp(&points[b as usize][axis]));
    axes[mid] = axis as u8;
    let (left, right) = order.split_at_mut(mid);
    let (left_axes, right_axes) = axes.split_at_mut(mid);
    build(points, left, left_axes, depth + 1);
    build(points, &mut right[1..], &mut right_axes[1..], depth + 1);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn nearest_neighbours_match_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let points: Vec<Point3<f64>> = (0..2000)
            .map(|_| {
                Point3::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0), rng.random_range(-1.0..1.0))
            })
            .collect();
        let tree = KdTree::new(&points);
        let mut found = Vec::new();
        for _ in 0..100 {
            let q =
                Point3::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0), rng.random_range(-1.0..1.0));
            tree.nearest(&q, 10, &mut found);
            let mut brute: Vec<(f64, u32)> =
                points.iter().enumerate().map(|(i, p)| ((p - q).norm_squared(), i as u32)).collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0));
            let expected: Vec<f64> = brute[..10].iter().map(|b| b.0).collect();
            let got: Vec<f64> = found.iter().map(|f| f.0).collect();
            assert_eq!(got, expected);
        }
    }
}
