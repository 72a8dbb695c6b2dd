//! A static 3D k-d tree for k-nearest-neighbour queries on a scan (normal estimation).

use nalgebra::Point3;

/// Subtrees of at most this many points are leaves, scanned linearly: cheaper than descending
/// to single points, and the points of a leaf are contiguous in memory.
const LEAF_POINTS: usize = 16;

/// Subtrees of at least this many points are built in parallel (a scan has some 15k).
const PARALLEL_POINTS: usize = 4096;

/// A copy of the points reordered into a balanced tree: every subtree is a contiguous range
/// `lo..hi` of `points`; an internal node splits it at `mid = (lo + hi) / 2` on the axis of
/// largest spread, `points[lo..mid]` at or below the split value and `points[mid..hi]` at or
/// above it.
pub struct KdTree {
    points: Vec<Point3<f64>>,
    /// `index[i]` is the position of `points[i]` in the input.
    index: Vec<u32>,
    /// Split axis and value of the internal node whose middle is `i` (each middle belongs to
    /// one node).
    splits: Vec<(u8, f64)>,
}

impl KdTree {
    pub fn new(points: &[Point3<f64>]) -> KdTree {
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        let mut splits = vec![(0, 0.0); points.len()];
        build(points, &mut order, &mut splits, 0);
        KdTree { points: order.iter().map(|&i| points[i as usize]).collect(), index: order, splits }
    }

    /// Indices of the `k` points nearest to `query` (the query itself included if it is one of
    /// the points) with their squared distances, nearest first.
    pub fn nearest(&self, query: &Point3<f64>, k: usize, out: &mut Vec<(f64, u32)>) {
        self.nearest_within(query, k, f64::INFINITY, out);
    }

    /// [`KdTree::nearest`] among the points nearer than `sqrt(max_d2)` only (fewer than `k`
    /// if there are not so many): a bound known beforehand prunes from the first leaf on.
    pub fn nearest_within(&self, query: &Point3<f64>, k: usize, max_d2: f64, out: &mut Vec<(f64, u32)>) {
        out.clear();
        if k == 0 || self.points.is_empty() {
            return;
        }
        let mut best = Best { found: out, k, worst: max_d2 };
        self.search(0, self.points.len(), query, &mut [0.0; 3], 0.0, &mut best);
        for found in out.iter_mut() {
            found.1 = self.index[found.1 as usize];
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Adds the points of `lo..hi` nearer than the current `k`-th to `best` (positions in
    /// `points`; `nearest` maps them to input indices at the end). `offsets` is the query's
    /// distance to this subtree's cell per axis, and `cell_d2` their squared sum: a far child
    /// is skipped when its cell is farther than the `k`-th neighbour (Arya and Mount's
    /// incremental distance, which prunes more than the splitting plane alone).
    fn search(&self, lo: usize, hi: usize, query: &Point3<f64>, offsets: &mut [f64; 3], cell_d2: f64, best: &mut Best) {
        if hi - lo <= LEAF_POINTS {
            for (i, point) in self.points[lo..hi].iter().enumerate() {
                let d2 = (point - query).norm_squared();
                if d2 < best.worst {
                    best.insert(d2, (lo + i) as u32);
                }
            }
            return;
        }
        let mid = (lo + hi) / 2;
        let (axis, split) = self.splits[mid];
        let axis = axis as usize;
        let delta = query[axis] - split;
        let (near, far) = if delta < 0.0 { ((lo, mid), (mid, hi)) } else { ((mid, hi), (lo, mid)) };
        self.search(near.0, near.1, query, offsets, cell_d2, best);
        let old = offsets[axis];
        let far_d2 = cell_d2 - old * old + delta * delta;
        if far_d2 < best.worst {
            offsets[axis] = delta;
            self.search(far.0, far.1, query, offsets, far_d2, best);
            offsets[axis] = old;
        }
    }
}

/// k-nearest-neighbour queries in a row of nearby points (a scan in scan order), each bounded
/// from the last: if the previous query `q` had its `k`-th neighbour at `r`, the `k` points
/// within `r` of `q` are within `r + |p - q|` of `p`, which bounds the search for `p` from the
/// start instead of after the first leaves. The answers are those of [`KdTree::nearest`].
#[derive(Default)]
pub struct ChainedQueries {
    previous: Option<(Point3<f64>, f64)>,
}

impl ChainedQueries {
    pub fn nearest(&mut self, tree: &KdTree, query: &Point3<f64>, k: usize, out: &mut Vec<(f64, u32)>) {
        let bound = self.previous.map_or(f64::INFINITY, |(q, r)| {
            let r = r + (query - q).norm();
            // Loosened for rounding; an exact tie at the bound still gets in.
            r * r * (1.0 + 1e-9) + f64::MIN_POSITIVE
        });
        tree.nearest_within(query, k, bound, out);
        if out.len() < k.min(tree.len()) {
            tree.nearest(query, k, out); // Only if rounding beat the slack.
        }
        self.previous = out.last().map(|&(d2, _)| (*query, d2.sqrt()));
    }
}

/// The `k` nearest so far, sorted nearest first, and the distance a point must beat to join:
/// the `k`-th's once there are `k`, infinity before.
struct Best<'a> {
    found: &'a mut Vec<(f64, u32)>,
    k: usize,
    worst: f64,
}

impl Best<'_> {
    /// Inserts after any equal distance, the worst dropping out when full. An insertion step
    /// by hand: `k` is small.
    fn insert(&mut self, d2: f64, i: u32) {
        let found = &mut *self.found;
        if found.len() == self.k {
            found.pop();
        }
        found.push((d2, i));
        let mut at = found.len() - 1;
        while at > 0 && found[at - 1].0 > d2 {
            found[at] = found[at - 1];
            at -= 1;
        }
        found[at] = (d2, i);
        if found.len() == self.k {
            self.worst = found[self.k - 1].0;
        }
    }
}

fn build(points: &[Point3<f64>], order: &mut [u32], splits: &mut [(u8, f64)], depth: usize) {
    if order.len() <= LEAF_POINTS {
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
    splits[mid] = (axis as u8, points[order[mid] as usize][axis]);
    let parallel = order.len() >= PARALLEL_POINTS;
    let (left, right) = order.split_at_mut(mid);
    let (left_splits, right_splits) = splits.split_at_mut(mid);
    if parallel {
        rayon::join(|| build(points, left, left_splits, depth + 1), || build(points, right, right_splits, depth + 1));
    } else {
        build(points, left, left_splits, depth + 1);
        build(points, right, right_splits, depth + 1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn brute_force(points: &[Point3<f64>], q: &Point3<f64>, k: usize) -> Vec<f64> {
        let mut all: Vec<f64> = points.iter().map(|p| (p - q).norm_squared()).collect();
        all.sort_by(f64::total_cmp);
        all.truncate(k);
        all
    }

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
        for k in [1, 10, 40] {
            for _ in 0..100 {
                let q = Point3::new(
                    rng.random_range(-10.0..10.0),
                    rng.random_range(-10.0..10.0),
                    rng.random_range(-1.0..1.0),
                );
                tree.nearest(&q, k, &mut found);
                let got: Vec<f64> = found.iter().map(|f| f.0).collect();
                assert_eq!(got, brute_force(&points, &q, k));
                for &(d2, i) in &found {
                    assert_eq!(d2, (points[i as usize] - q).norm_squared());
                }
            }
        }
    }

    #[test]
    fn chained_queries_give_the_plain_answers() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        // A ring-like row of points, queried in order and at random.
        let points: Vec<Point3<f64>> = (0..3000)
            .map(|i| {
                let a = i as f64 * 0.01;
                Point3::new(5.0 * a.cos(), 5.0 * a.sin(), (i % 7) as f64 * 0.1 + rng.random_range(0.0..0.01))
            })
            .collect();
        let tree = KdTree::new(&points);
        let (mut chained, mut plain) = (Vec::new(), Vec::new());
        let mut chain = ChainedQueries::default();
        for k in [10, 40] {
            for i in (0..points.len()).chain((0..300).map(|_| rng.random_range(0..points.len()))) {
                chain.nearest(&tree, &points[i], k, &mut chained);
                tree.nearest(&points[i], k, &mut plain);
                assert_eq!(chained, plain);
            }
        }
    }

    #[test]
    fn small_and_duplicate_point_sets() {
        let mut found = Vec::new();
        KdTree::new(&[]).nearest(&Point3::origin(), 3, &mut found);
        assert!(found.is_empty());
        // More neighbours asked for than there are points, many at the same place.
        let points: Vec<Point3<f64>> = (0..30).map(|i| Point3::new((i % 3) as f64, 0.0, 0.0)).collect();
        let tree = KdTree::new(&points);
        tree.nearest(&Point3::new(0.1, 0.0, 0.0), 50, &mut found);
        assert_eq!(found.len(), 30);
        let got: Vec<f64> = found.iter().map(|f| f.0).collect();
        assert_eq!(got, brute_force(&points, &Point3::new(0.1, 0.0, 0.0), 50));
        let mut indices: Vec<u32> = found.iter().map(|f| f.1).collect();
        indices.sort();
        assert_eq!(indices, (0..30).collect::<Vec<u32>>());
    }
}
