//! A static 3D k-d tree for k-nearest-neighbour queries on a scan (normal estimation).

use nalgebra::Point3;

/// Subtrees of at most this many points are leaves, scanned linearly: cheaper than descending
/// to single points, and the points of a leaf are contiguous in memory (32 measured faster
/// than 16 and 64 on a 16x1024 scan).
const LEAF_POINTS: usize = 32;
const _: () = assert!(LEAF_POINTS <= 64, "a leaf's mask is a u64");

/// Subtrees of at least this many points are built in parallel (a scan has some 15k).
const PARALLEL_POINTS: usize = 4096;

/// A copy of the points reordered into a balanced tree: every subtree is a contiguous range
/// `lo..hi` of the tree positions; an internal node splits it at `mid = (lo + hi) / 2` on the
/// axis of largest spread, `lo..mid` at or below the split value and `mid..hi` at or above it.
pub struct KdTree {
    /// Coordinates in tree order, one array per axis, so that a leaf's distances vectorise.
    coords: [Vec<f64>; 3],
    /// `index[i]` is the position in the input of the point at tree position `i`.
    index: Vec<u32>,
    /// Split axis and value of the internal node whose middle is `i` (each middle belongs to
    /// one node).
    splits: Vec<(u8, f64)>,
}

impl KdTree {
    pub fn new(points: &[Point3<f64>]) -> KdTree {
        // The points themselves are partitioned, not indices into them: memory read in order.
        let mut items: Vec<([f64; 3], u32)> =
            points.iter().enumerate().map(|(i, p)| (p.coords.into(), i as u32)).collect();
        let mut splits = vec![(0, 0.0); points.len()];
        build(&mut items, &mut splits, 0);
        let coords = std::array::from_fn(|a| items.iter().map(|item| item.0[a]).collect());
        KdTree { coords, index: items.iter().map(|item| item.1).collect(), splits }
    }

    /// Indices of the `k` points nearest to `query` (the query itself included if it is one of
    /// the points) with their squared distances, nearest first. Equal distances are ordered
    /// by the tree's own order of the points, so the answer depends on the query alone, and
    /// the first `j` of the `k` nearest are the `j` nearest.
    pub fn nearest(&self, query: &Point3<f64>, k: usize, out: &mut Vec<(f64, u32)>) {
        out.clear();
        if k > 0 && !self.is_empty() {
            let mut best = Best { found: out, k, worst: (f64::INFINITY, 0), members: None };
            self.search(0, self.len(), &query.coords.into(), &mut [0.0; 3], 0.0, &mut best);
        }
        self.to_input_indices(out);
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    fn to_input_indices(&self, found: &mut [(f64, u32)]) {
        for found in found {
            found.1 = self.index[found.1 as usize];
        }
    }

    /// Squared distance from `query` to the point at tree position `i`, bit for bit as the
    /// leaf scan computes it (a seed met again in its leaf must compare equal).
    fn distance2(&self, query: &[f64; 3], i: usize) -> f64 {
        let [xs, ys, zs] = &self.coords;
        squared_distance(xs[i] - query[0], ys[i] - query[1], zs[i] - query[2])
    }

    /// Adds the points of `lo..hi` that beat the current `k`-th to `best`. `offsets` is the
    /// query's distance to this subtree's cell per axis, and `cell_d2` their squared sum: a
    /// far child is skipped when its cell is farther than the `k`-th neighbour (Arya and
    /// Mount's incremental distance, which prunes more than the splitting plane alone).
    fn search(&self, lo: usize, hi: usize, query: &[f64; 3], offsets: &mut [f64; 3], cell_d2: f64, best: &mut Best) {
        if hi - lo <= LEAF_POINTS {
            self.scan_leaf(lo, hi, query, best);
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
        // Visited at an equal distance too (it may hold a point that wins the tie), and a
        // little beyond: the incremental sum rounds, and a point exactly on the cell's
        // boundary must not be pruned by its rounding, or ties would depend on the bound.
        if far_d2 <= best.worst.0 * (1.0 + 1e-12) {
            offsets[axis] = delta;
            self.search(far.0, far.1, query, offsets, far_d2, best);
            offsets[axis] = old;
        }
    }

    /// All distances of the leaf first, then a mask of the points that beat the `k`-th and are
    /// not in yet (loops that vectorise), then the few in the mask.
    fn scan_leaf(&self, lo: usize, hi: usize, query: &[f64; 3], best: &mut Best) {
        let n = hi - lo;
        let [xs, ys, zs] = &self.coords;
        let (xs, ys, zs) = (&xs[lo..hi], &ys[lo..hi], &zs[lo..hi]);
        let mut d2 = [0.0; LEAF_POINTS];
        for (i, d2) in d2[..n].iter_mut().enumerate() {
            *d2 = squared_distance(xs[i] - query[0], ys[i] - query[1], zs[i] - query[2]);
        }
        let worst = best.worst.0;
        let mut mask = 0u64;
        for (i, &d2) in d2[..n].iter().enumerate() {
            mask |= u64::from(d2 <= worst) << i;
        }
        if let Some(members) = &best.members {
            mask &= !members.get(lo, n);
        }
        while mask != 0 {
            let i = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            best.offer(d2[i], (lo + i) as u32);
        }
    }
}

fn squared_distance(dx: f64, dy: f64, dz: f64) -> f64 {
    dx * dx + dy * dy + dz * dz
}

/// k-nearest-neighbour queries in a row of nearby points (a scan in scan order), each started
/// from the last answer: the previous query's `k` nearest, at their distances from this
/// query, are `k` candidates that bound the search from the start, and as neighbourhoods of
/// successive points overlap most of them stay, so the search only inserts the few points
/// that come in (a plain search inserts every one of the `k`, which for 40 is most of its
/// time). The answers are those of [`KdTree::nearest`].
///
/// One chain serves several `k`: it keeps each `k`'s last answer, and an answer for `k` also
/// replaces those of smaller `k` (the 40 nearest of a point start its successor's 10).
#[derive(Default)]
pub struct ChainedQueries {
    last: Vec<Neighbourhood>,
}

/// The last answer for one `k`, in tree positions, with its members as a bit set (to skip
/// them when their leaf is scanned).
struct Neighbourhood {
    k: usize,
    found: Vec<(f64, u32)>,
    members: Members,
}

impl ChainedQueries {
    pub fn nearest(&mut self, tree: &KdTree, query: &Point3<f64>, k: usize, out: &mut Vec<(f64, u32)>) {
        if !query.coords.iter().all(|c| c.is_finite()) {
            // Its distances would be NaN, and the last answer would stay as if it were near.
            return tree.nearest(query, k, out);
        }
        out.clear();
        if k == 0 || tree.is_empty() {
            return;
        }
        let at = match self.last.iter().position(|last| last.k == k) {
            Some(at) => at,
            None => {
                let members = Members(vec![0; tree.len().div_ceil(64)]);
                self.last.push(Neighbourhood { k, found: Vec::with_capacity(k), members });
                self.last.len() - 1
            }
        };
        let q = query.coords.into();
        let Neighbourhood { found, members, .. } = &mut self.last[at];
        for candidate in found.iter_mut() {
            candidate.0 = tree.distance2(&q, candidate.1 as usize);
        }
        // Nearly sorted already: the order of the last query's distances.
        insertion_sort(found);
        let worst = if found.len() == k { found[k - 1] } else { (f64::INFINITY, 0) };
        let mut best = Best { found, k, worst, members: Some(members) };
        tree.search(0, tree.len(), &q, &mut [0.0; 3], 0.0, &mut best);
        out.extend_from_slice(found);
        for last in &mut self.last {
            if last.k < k && last.k <= out.len() {
                for &(_, i) in &last.found {
                    last.members.set(i as usize, false);
                }
                last.found.clear();
                last.found.extend_from_slice(&out[..last.k]);
                for &(_, i) in &last.found {
                    last.members.set(i as usize, true);
                }
            }
        }
        tree.to_input_indices(out);
    }
}

fn insertion_sort(found: &mut [(f64, u32)]) {
    for i in 1..found.len() {
        let key = found[i];
        let mut at = i;
        while at > 0 && before(key, found[at - 1]) {
            found[at] = found[at - 1];
            at -= 1;
        }
        found[at] = key;
    }
}

/// The order of neighbours: by distance, then by tree position.
fn before(a: (f64, u32), b: (f64, u32)) -> bool {
    a.0 < b.0 || (a.0 == b.0 && a.1 < b.1)
}

/// A set of tree positions.
struct Members(Vec<u64>);

impl Members {
    fn set(&mut self, i: usize, member: bool) {
        let bit = 1 << (i % 64);
        if member { self.0[i / 64] |= bit } else { self.0[i / 64] &= !bit }
    }

    /// Bit `j` is set if `lo + j` is a member, for `j < n <= 64`.
    fn get(&self, lo: usize, n: usize) -> u64 {
        let (word, shift) = (lo / 64, lo % 64);
        let mut bits = self.0[word] >> shift;
        if shift + n > 64 {
            bits |= self.0[word + 1] << (64 - shift);
        }
        bits & (u64::MAX >> (64 - n))
    }
}

/// The `k` nearest so far, sorted nearest first by `(distance, tree position)` (see
/// [`before`]), and the key a point must beat to join: the `k`-th's once there are `k`, a
/// given bound before; with the set of their positions where some were in from the start.
struct Best<'a> {
    found: &'a mut Vec<(f64, u32)>,
    k: usize,
    worst: (f64, u32),
    members: Option<&'a mut Members>,
}

impl Best<'_> {
    /// Inserts the point at tree position `position` if it beats the worst, which drops out
    /// when full. An insertion step by hand: `k` is small.
    fn offer(&mut self, d2: f64, position: u32) {
        let key = (d2, position);
        if !before(key, self.worst) {
            return;
        }
        if self.found.len() == self.k {
            let (_, out) = self.found.pop().expect("k > 0");
            if let Some(members) = &mut self.members {
                members.set(out as usize, false);
            }
        }
        if let Some(members) = &mut self.members {
            members.set(position as usize, true);
        }
        self.found.push(key);
        let found = self.found.as_mut_slice();
        let mut at = found.len() - 1;
        while at > 0 && before(key, found[at - 1]) {
            found[at] = found[at - 1];
            at -= 1;
        }
        found[at] = key;
        if found.len() == self.k {
            self.worst = found[self.k - 1];
        }
    }
}

fn build(items: &mut [([f64; 3], u32)], splits: &mut [(u8, f64)], depth: usize) {
    if items.len() <= LEAF_POINTS {
        return;
    }
    // Split on the axis with the largest spread: scans are flat in z, long in x and y.
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in items.iter() {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(depth % 3);
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]));
    splits[mid] = (axis as u8, items[mid].0[axis]);
    let parallel = items.len() >= PARALLEL_POINTS;
    let (left, right) = items.split_at_mut(mid);
    let (left_splits, right_splits) = splits.split_at_mut(mid);
    if parallel {
        rayon::join(|| build(left, left_splits, depth + 1), || build(right, right_splits, depth + 1));
    } else {
        build(left, left_splits, depth + 1);
        build(right, right_splits, depth + 1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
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
    fn chained_queries_of_mixed_k_give_the_plain_answers_among_ties() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        // A regular grid: many equal distances, and points on the splitting planes.
        let points: Vec<Point3<f64>> = (0..1500)
            .map(|i| Point3::new((i % 15) as f64 * 0.1, (i / 15 % 10) as f64 * 0.1, (i / 150) as f64 * 0.1))
            .collect();
        let tree = KdTree::new(&points);
        let (mut chained, mut plain) = (Vec::new(), Vec::new());
        let mut chain = ChainedQueries::default();
        // One chain for several k, as normal estimation uses it: in order, then jumps.
        let queries = (0..points.len()).chain((0..500).map(|_| rng.random_range(0..points.len())));
        for (step, i) in queries.enumerate() {
            let k = [10, 40, 40, 10, 3, 64][step % 6];
            let q = if step % 7 == 0 { points[i] + Vector3::new(0.03, -0.02, 0.01) } else { points[i] };
            chain.nearest(&tree, &q, k, &mut chained);
            tree.nearest(&q, k, &mut plain);
            assert_eq!(chained, plain, "query {step}");
            let got: Vec<f64> = chained.iter().map(|f| f.0).collect();
            assert_eq!(got, brute_force(&points, &q, k));
            for &(d2, i) in &chained {
                assert_eq!(d2, (points[i as usize] - q).norm_squared());
            }
        }
        // A query that is not a point at all leaves the chain usable.
        chain.nearest(&tree, &Point3::new(f64::NAN, 0.0, 0.0), 10, &mut chained);
        assert!(chained.is_empty());
        chain.nearest(&tree, &points[7], 10, &mut chained);
        tree.nearest(&points[7], 10, &mut plain);
        assert_eq!(chained, plain);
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
