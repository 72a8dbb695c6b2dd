//! [`ClosestPointGrid`]: a voxel grid over a static mesh that lists, per cell, the few
//! triangles that can hold the closest point of a point in the cell (the voxel map of KISS-ICP,
//! kept exact). A query tests those triangles in `f64` instead of descending the BVH: ICP and
//! pseudolabelling ask for many closest points near a plan that never changes.
//!
//! Why the lists are exact. Take a box with centre `c` and half-diagonal `h`, and a triangle
//! `T`. For any point `p` of the box, `d(p, T)` is at least `d(c, T) - h`, at least the
//! distance between the box and `T`'s bounding box, and at least the distance from `T`'s plane
//! less the box's extent along `T`'s normal; and since `d(., T)` is convex, it is at most its
//! largest value over the box's corners. So with `upper` the largest corner distance to the
//! triangle nearest `c`, a triangle whose lower bounds exceed `upper` is never the closest for
//! a point of the box, and one whose lower bounds exceed the reach never answers a query
//! within it. Both tests still hold when `upper` is taken over any superset of the triangles
//! that can be closest, so the lists are built top-down: each block of cells filters its
//! parent's list, then splits in two.

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};

use crate::geometry::closest_point_on_triangle;
use crate::index::ClosestPoint;
use crate::mesh::triangle_normal;

/// More cells than this and the cell edge is doubled (4 bytes per cell, plus the lists).
const MAX_CELLS: usize = 1 << 22;

/// The grid covers the mesh's bounds grown by this (at most the reach): scan points farther
/// outside the plan are few, and the BVH answers them.
const MARGIN_M: f64 = 0.5;

/// A block whose list is this short is not split further: one more triangle per query is
/// cheaper than the time and memory to split it down to cells.
const SHORT_LIST: usize = 3;

/// The first levels of blocks are split in threads: 2^this of them.
const PARALLEL_DEPTH: u32 = 2;

/// A triangle as queries need it.
struct Triangle {
    /// Index into the input mesh's triangles.
    input: u32,
    corners: [Point3<f64>; 3],
    normal: Vector3<f64>,
}

pub(crate) struct ClosestPointGrid {
    /// Corner of cell (0, 0, 0).
    origin: Point3<f64>,
    cell_m: f64,
    /// Cells along x, y, z; cell (i, j, k) is number `(i * dims[1] + j) * dims[2] + k`.
    dims: [usize; 3],
    /// Queries up to this distance are answered by the grid.
    pub(crate) reach_m: f64,
    triangles: Vec<Triangle>,
    /// Cell `c` has list `cell_list[c]`: `candidates[starts[l]..starts[l + 1]]` for list `l`
    /// are indices into `triangles`. Cells share lists; list 0 is empty: no triangle within
    /// `reach_m` of the cell.
    cell_list: Vec<u32>,
    starts: Vec<u32>,
    candidates: Vec<u32>,
}

/// What a query found in the grid.
pub(crate) enum GridAnswer {
    /// Outside the grid: ask the BVH.
    Unknown,
    /// Nothing within the reach.
    Nothing,
    /// The closest point (its triangle as the input mesh numbers it).
    Closest(ClosestPoint),
}

/// Lists found while building: the block of cells `lo..hi` (indices) gets `lists[start..end]`.
#[derive(Default)]
struct Built {
    leaves: Vec<([usize; 3], [usize; 3], usize, usize)>,
    lists: Vec<u32>,
}

impl ClosestPointGrid {
    /// Builds the grid over `triangles` (input index and corners, none degenerate). `None` if
    /// there is nothing to index, the parameters are unusable, or the lists overflow `u32`.
    pub(crate) fn new(
        triangles: impl Iterator<Item = (u32, [Point3<f64>; 3])>,
        cell_m: f64,
        reach_m: f64,
    ) -> Option<ClosestPointGrid> {
        let triangles: Vec<Triangle> =
            triangles.map(|(input, corners)| Triangle { input, corners, normal: triangle_normal(&corners) }).collect();
        if triangles.is_empty() || !(cell_m > 0.0 && reach_m >= 0.0 && reach_m.is_finite()) {
            return None;
        }
        let (mut lo, mut hi) = bounds(&triangles[0]);
        for t in &triangles {
            let (t_lo, t_hi) = bounds(t);
            (lo, hi) = (lo.inf(&t_lo), hi.sup(&t_hi));
        }
        let margin = Vector3::repeat(MARGIN_M.min(reach_m));
        let (lo, hi) = (lo - margin, hi + margin);
        let mut cell_m = cell_m;
        let dims = loop {
            let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / cell_m).ceil() as usize).max(1));
            if dims.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).is_some_and(|n| n <= MAX_CELLS) {
                break dims;
            }
            cell_m *= 2.0;
        };
        let mut grid = ClosestPointGrid {
            origin: lo,
            cell_m,
            dims,
            reach_m,
            triangles,
            cell_list: vec![0; dims.iter().product()],
            starts: vec![0, 0],
            candidates: Vec::new(),
        };
        let mut stack: Vec<u32> = (0..grid.triangles.len() as u32).collect();
        let mut built = Built::default();
        grid.build_block([0; 3], dims, &mut stack, 0, PARALLEL_DEPTH, &mut built);
        // Neighbouring blocks often find the same triangles: store each list once.
        let mut seen: HashMap<&[u32], u32> = HashMap::new();
        for (lo, hi, start, end) in built.leaves {
            let list = built.lists[start..end].as_ref();
            let id = match seen.get(list) {
                Some(&id) => id,
                None => {
                    grid.candidates.extend_from_slice(list);
                    grid.starts.push(u32::try_from(grid.candidates.len()).ok()?);
                    let id = (grid.starts.len() - 2) as u32;
                    seen.insert(list, id);
                    id
                }
            };
            for i in lo[0]..hi[0] {
                for j in lo[1]..hi[1] {
                    let row = (i * dims[1] + j) * dims[2];
                    grid.cell_list[row + lo[2]..row + hi[2]].fill(id);
                }
            }
        }
        Some(grid)
    }

    /// Filters `stack[parent..]` (indices of a superset of the triangles that can answer in the
    /// block of cells `lo..hi`) for this block and pushes the kept ones onto `stack`, then
    /// splits the block in two along its longest side, down to cells or short lists; the
    /// halves in two threads for `parallel` more levels. One `stack` serves a whole descent, so
    /// that blocks allocate nothing.
    fn build_block(
        &self,
        lo: [usize; 3],
        hi: [usize; 3],
        stack: &mut Vec<u32>,
        parent: usize,
        parallel: u32,
        out: &mut Built,
    ) {
        let corner = |c: [usize; 3]| self.origin + Vector3::from(c.map(|i| i as f64)) * self.cell_m;
        let (box_lo, box_hi) = (corner(lo), corner(hi));
        let centre = nalgebra::center(&box_lo, &box_hi);
        let half_size = (box_hi - box_lo) / 2.0;
        let half_diagonal = half_size.norm();
        let to_centre = |t: &Triangle| (centre - closest_point_on_triangle(&centre, &t.corners)).norm();
        // The triangle nearest the centre; a bounding box farther than the best so far (a
        // cheap test) rules a triangle out.
        let end = stack.len();
        let mut nearest: Option<(&Triangle, f64)> = None;
        for &index in &stack[parent..end] {
            let t = &self.triangles[index as usize];
            let (t_lo, t_hi) = bounds(t);
            let to_bounds = (t_lo - centre).sup(&(centre - t_hi)).sup(&Vector3::zeros()).norm();
            if nearest.is_none_or(|(_, best)| to_bounds < best) {
                let d = to_centre(t);
                if nearest.is_none_or(|(_, best)| d < best) {
                    nearest = Some((t, d));
                }
            }
        }
        let Some((nearest, _)) = nearest else { return };
        let upper = (0..8)
            .map(|c| Point3::from(Vector3::from_fn(|a, _| if c >> a & 1 == 0 { box_lo[a] } else { box_hi[a] })))
            .map(|c| (c - closest_point_on_triangle(&c, &nearest.corners)).norm())
            .fold(0.0, f64::max);
        // Keep the triangles whose lower bounds are all within the limit (with slack for
        // rounding, so that lists err on the long side).
        let limit = upper.min(self.reach_m) + 1e-9 * (1.0 + self.reach_m + half_diagonal);
        for at in parent..end {
            let index = stack[at];
            let t = &self.triangles[index as usize];
            let (t_lo, t_hi) = bounds(t);
            let to_box = (t_lo - box_hi).sup(&(box_lo - t_hi)).sup(&Vector3::zeros()).norm();
            let to_plane = (centre - t.corners[0]).dot(&t.normal).abs() - half_size.dot(&t.normal.abs());
            if to_box.max(to_plane) <= limit && to_centre(t) - half_diagonal <= limit {
                stack.push(index);
            }
        }
        let kept = stack.len() - end;
        let sizes = [0, 1, 2].map(|a| hi[a] - lo[a]);
        if kept == 0 {
            // Nothing within reach: the cells keep the empty list.
        } else if sizes == [1, 1, 1] || kept <= SHORT_LIST {
            // Nearest the centre first: queries find the answer first and skip the rest. (The
            // bits of a non-negative float sort as the float.)
            let start = out.lists.len();
            out.lists.extend_from_slice(&stack[end..]);
            out.lists[start..].sort_by_cached_key(|&i| to_centre(&self.triangles[i as usize]).to_bits());
            out.leaves.push((lo, hi, start, out.lists.len()));
        } else {
            let axis = (0..3).max_by_key(|&a| sizes[a]).unwrap_or(0);
            let (mut left_hi, mut right_lo) = (hi, lo);
            left_hi[axis] = lo[axis] + sizes[axis] / 2;
            right_lo[axis] = left_hi[axis];
            if parallel == 0 {
                self.build_block(lo, left_hi, stack, end, 0, out);
                self.build_block(right_lo, hi, stack, end, 0, out);
            } else {
                let mut right_stack = stack[end..].to_vec();
                let right = std::thread::scope(|s| {
                    let right = s.spawn(|| {
                        let mut right = Built::default();
                        self.build_block(right_lo, hi, &mut right_stack, 0, parallel - 1, &mut right);
                        right
                    });
                    self.build_block(lo, left_hi, stack, end, parallel - 1, out);
                    right.join().expect("grid worker")
                });
                let offset = out.lists.len();
                out.lists.extend(right.lists);
                out.leaves.extend(right.leaves.into_iter().map(|(l, h, s, e)| (l, h, s + offset, e + offset)));
            }
        }
        stack.truncate(end);
    }

    /// A summary for `Debug`.
    pub(crate) fn describe(&self) -> String {
        format!(
            "{} cells of {} m, {} lists, {} candidates, reach {} m",
            self.cell_list.len(),
            self.cell_m,
            self.starts.len() - 1,
            self.candidates.len(),
            self.reach_m
        )
    }

    /// The closest point of the mesh to `p` (finite) if it is in the grid; `Nothing` if there
    /// is no triangle within the reach.
    pub(crate) fn closest(&self, p: &Point3<f64>) -> GridAnswer {
        let at = (p - self.origin) / self.cell_m;
        let mut cell = 0;
        for a in 0..3 {
            // Truncation is the floor here, and cheaper (`floor` is a libm call on baseline x86).
            if !(at[a] >= 0.0 && at[a] < self.dims[a] as f64) {
                return GridAnswer::Unknown;
            }
            cell = cell * self.dims[a] + at[a] as usize;
        }
        let list = self.cell_list[cell] as usize;
        let mut best: Option<(&Triangle, Point3<f64>, f64)> = None;
        for &index in &self.candidates[self.starts[list] as usize..self.starts[list + 1] as usize] {
            let t = &self.triangles[index as usize];
            // The distance to the plane is a lower bound, and cheap: most candidates stop here,
            // the nearest (listed first) having been found.
            let to_plane = (p - t.corners[0]).dot(&t.normal);
            if best.is_some_and(|(_, _, b)| to_plane * to_plane >= b) {
                continue;
            }
            let q = closest_point_on_triangle(p, &t.corners);
            let d2 = (p - q).norm_squared();
            if best.is_none_or(|(_, _, b)| d2 < b) {
                best = Some((t, q, d2));
            }
        }
        match best {
            Some((t, point, d2)) => {
                GridAnswer::Closest(ClosestPoint { point, distance_m: d2.sqrt(), triangle: t.input, normal: t.normal })
            }
            None => GridAnswer::Nothing,
        }
    }
}

/// A triangle's bounding box.
fn bounds(t: &Triangle) -> (Point3<f64>, Point3<f64>) {
    let [a, b, c] = &t.corners;
    (a.inf(b).inf(c), a.sup(b).sup(c))
}
