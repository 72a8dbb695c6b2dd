//! Finding the robot in the plan with no pose to start from: global localisation when a mission
//! starts, and the search a lost robot runs to find itself again.
//!
//! The choice: a branch-and-bound correlative scan matcher over (x, y, yaw), after Olson's
//! correlative matching (ICRA 2009) and Cartographer's branch and bound (Hess et al., ICRA 2016).
//! - The plan is a known, fixed map, so a search over the map needs no particles to keep alive
//!   and cannot lose the true pose by resampling (AMCL's weakness at start-up and after a
//!   kidnap). Branch and bound returns the best-scoring poses of the whole window exactly, at
//!   the grid's resolution, and its cost depends on how distinct the best pose is, not on the
//!   building's size: an office takes well under a second on two cores.
//! - Scan-context style descriptors need a database of places visited before; a plan gives
//!   none without rendering views, and they do not say how well a pose fits.
//! - A robot stands on the floor and its LiDAR is close to level, so roll, pitch and height
//!   are known well enough for ICP to finish from: only x, y and yaw are searched. The scan's
//!   returns on vertical surfaces (walls, columns, doors) are matched against the plan's
//!   vertical surfaces seen from above ([`WallMap`]). ICP against the full 3D plan then refines
//!   all six degrees of freedom, and the tracker accepts a candidate only if the refined pose
//!   fits the plan as a tracked scan does (`tracking.rs`).
//!
//! Local recovery is the same search in a window around the last good pose, widened step by
//! step; a global search is the window of the whole plan.

use crate::localise::icp::PreparedScan;
use nalgebra::{Point2, Point3, UnitQuaternion, Vector2};
use planloc_mesh::TriangleMesh;
use rayon::prelude::*;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Cell edge of the wall map, metres: ICP converges from a tenth of a metre, and a coarser grid
/// would merge a corridor's two walls.
pub const WALL_MAP_CELL_M: f64 = 0.1;

/// The spread of a wall's likelihood around it, metres: the map's cell plus the LiDAR's noise
/// and the plan's inaccuracy.
const WALL_SIGMA_M: f64 = 0.12;

/// Plan surfaces steeper than this (|normal z| below it) count as walls.
const MAX_WALL_NORMAL_Z: f64 = 0.5;

/// Walls are taken between these heights above the plan's lowest point, metres: a single
/// storey as a LiDAR on a robot sees it (parapets and kerbs below, roof structure above are
/// left out).
const WALL_BAND_M: (f64, f64) = (0.2, 2.5);

/// Coarsest level of the search: blocks of 2^6 cells (6.4 m).
const TOP_LEVEL: usize = 6;

/// At most this many scan points are scored (spread evenly over the scan).
const MAX_SEARCH_POINTS: usize = 800;

/// The plan's walls seen from above: each cell holds how likely a return from a vertical
/// surface is there (1 on a wall, a Gaussian of the distance to it), and level h holds the
/// maximum over the 2^h by 2^h cells from each cell up, which bounds every pose in a block.
pub struct WallMap {
    /// Corner of cell (0, 0), metres.
    origin: Point2<f64>,
    width: usize,
    height: usize,
    levels: Vec<Vec<f32>>,
    /// The plan's lowest point, where candidates of the search stand (a generated plan's slab
    /// bottom, 0.2 m under its floor: ICP in six degrees of freedom lifts them).
    pub floor_z_m: f64,
    /// The floor's surface ([`floor_level`]; the lowest point if no triangle faces up), where
    /// the floor measured in a scan puts the LiDAR (`tracking.floor_from_scan`). One storey.
    pub floor_surface_z_m: f64,
}

impl WallMap {
    /// Builds the map of `plan`'s vertical surfaces. `None` when the plan has none.
    pub fn new(plan: &TriangleMesh) -> Option<WallMap> {
        if plan.triangle_count() == 0 {
            return None;
        }
        let (min, max) = plan.bounds();
        let margin_m = 1.0;
        let origin = Point2::new(min.x - margin_m, min.y - margin_m);
        let width = (((max.x - min.x) + 2.0 * margin_m) / WALL_MAP_CELL_M).ceil() as usize + 1;
        let height = (((max.y - min.y) + 2.0 * margin_m) / WALL_MAP_CELL_M).ceil() as usize + 1;
        // Bound the allocation: a plan in millimetres by mistake would ask for terabytes.
        if width.checked_mul(height).is_none_or(|cells| cells > 50_000_000) {
            tracing::warn!("the plan spans {:.0} x {:.0} m: too large for the wall map", max.x - min.x, max.y - min.y);
            return None;
        }
        let (band_low, band_high) = (min.z + WALL_BAND_M.0, min.z + WALL_BAND_M.1);
        let mut wall = vec![false; width * height];
        let spacing = WALL_MAP_CELL_M / 2.0;
        for t in 0..plan.triangle_count() {
            if plan.triangle_normal(t).z.abs() >= MAX_WALL_NORMAL_Z {
                continue;
            }
            let [a, b, c] = plan.triangle(t);
            if a.z.max(b.z).max(c.z) < band_low || a.z.min(b.z).min(c.z) > band_high {
                continue;
            }
            let longest = (b - a).norm().max((c - a).norm()).max((c - b).norm());
            let n = ((longest / spacing).ceil() as usize).clamp(1, 100_000);
            for i in 0..=n {
                for j in 0..=(n - i) {
                    let p = a + (b - a) * (i as f64 / n as f64) + (c - a) * (j as f64 / n as f64);
                    if p.z < band_low || p.z > band_high {
                        continue;
                    }
                    let (cx, cy) =
                        (((p.x - origin.x) / WALL_MAP_CELL_M) as usize, ((p.y - origin.y) / WALL_MAP_CELL_M) as usize);
                    if cx < width && cy < height {
                        wall[cy * width + cx] = true;
                    }
                }
            }
        }
        if !wall.contains(&true) {
            return None;
        }
        let squared_cells = squared_distance_transform(&wall, width, height);
        let two_sigma_sq = 2.0 * (WALL_SIGMA_M / WALL_MAP_CELL_M).powi(2);
        let base: Vec<f32> = squared_cells.iter().map(|&d| (-d / two_sigma_sq).exp() as f32).collect();
        let mut levels = vec![base];
        for h in 1..=TOP_LEVEL {
            let below = &levels[h - 1];
            let s = 1 << (h - 1);
            let at = |x: usize, y: usize| if x < width && y < height { below[y * width + x] } else { 0.0 };
            let level: Vec<f32> = (0..width * height)
                .map(|i| {
                    let (x, y) = (i % width, i / width);
                    at(x, y).max(at(x + s, y)).max(at(x, y + s)).max(at(x + s, y + s))
                })
                .collect();
            levels.push(level);
        }
        let floor_surface_z_m = floor_level(plan).unwrap_or(min.z);
        Some(WallMap { origin, width, height, levels, floor_z_m: min.z, floor_surface_z_m })
    }

    /// The map's extent, metres: (min corner, max corner).
    pub fn bounds(&self) -> (Point2<f64>, Point2<f64>) {
        let size = Vector2::new(self.width as f64, self.height as f64) * WALL_MAP_CELL_M;
        (self.origin, self.origin + size)
    }

    /// The summed likelihood of the points at `offsets` from cell (cx, cy) at `level`: at level
    /// h, the most any pose in the block of 2^h cells from (cx, cy) up can score.
    fn score(&self, level: usize, cx: i64, cy: i64, offsets: &[(i64, i64)]) -> f32 {
        let grid = &self.levels[level];
        let (w, h) = (self.width as i64, self.height as i64);
        let block = 1i64 << level;
        // A block that starts below the map but reaches into it is bounded by the map's first
        // cell's block, which covers the part inside.
        let into_map =
            |v: i64, size: i64| if v < 0 && v + block > 0 { Some(0) } else { (0..size).contains(&v).then_some(v) };
        offsets
            .iter()
            .map(|&(ox, oy)| match (into_map(cx + ox, w), into_map(cy + oy, h)) {
                (Some(x), Some(y)) => grid[(y * w + x) as usize],
                _ => 0.0,
            })
            .sum()
    }
}

/// Exact squared Euclidean distance (in cells) from each cell to the nearest `true` one:
/// Felzenszwalb and Huttenlocher's lower envelope of parabolas, by columns then rows.
fn squared_distance_transform(occupied: &[bool], width: usize, height: usize) -> Vec<f64> {
    const FAR: f64 = 1e12;
    let mut grid: Vec<f64> = occupied.iter().map(|&o| if o { 0.0 } else { FAR }).collect();
    let mut line = Vec::new();
    for x in 0..width {
        line.clear();
        line.extend((0..height).map(|y| grid[y * width + x]));
        let out = distance_1d(&line);
        for (y, v) in out.into_iter().enumerate() {
            grid[y * width + x] = v;
        }
    }
    for y in 0..height {
        let out = distance_1d(&grid[y * width..(y + 1) * width]);
        grid[y * width..(y + 1) * width].copy_from_slice(&out);
    }
    grid
}

/// One line of the distance transform: min over q of (p - q)^2 + f(q).
fn distance_1d(f: &[f64]) -> Vec<f64> {
    let n = f.len();
    let mut out = vec![0.0; n];
    let mut vertices = vec![0usize; n];
    let mut bounds = vec![0.0f64; n + 1];
    let mut k = 0;
    bounds[0] = f64::NEG_INFINITY;
    bounds[1] = f64::INFINITY;
    let intersection =
        |q: usize, v: usize| ((f[q] + (q * q) as f64) - (f[v] + (v * v) as f64)) / (2.0 * q as f64 - 2.0 * v as f64);
    for q in 1..n {
        let mut s = intersection(q, vertices[k]);
        while s <= bounds[k] {
            k -= 1;
            s = intersection(q, vertices[k]);
        }
        k += 1;
        vertices[k] = q;
        bounds[k] = s;
        bounds[k + 1] = f64::INFINITY;
    }
    k = 0;
    for (q, value) in out.iter_mut().enumerate() {
        while bounds[k + 1] < q as f64 {
            k += 1;
        }
        let v = vertices[k];
        *value = (q as f64 - v as f64).powi(2) + f[v];
    }
    out
}

/// The height of the plan's floor: the lowest upward-facing level with at least half the area
/// of the largest one (a generated plan's slab is 0.2 m thick: its lowest point is not the
/// floor, and the top of its ceiling faces up as well). `None` when no triangle faces up.
pub fn floor_level(plan: &TriangleMesh) -> Option<f64> {
    const BIN_M: f64 = 0.05;
    let mut area_by_bin: std::collections::BTreeMap<i64, f64> = std::collections::BTreeMap::new();
    for t in 0..plan.triangle_count() {
        if plan.triangle_normal(t).z < 0.9 {
            continue;
        }
        let [a, b, c] = plan.triangle(t);
        let bin = ((a.z + b.z + c.z) / 3.0 / BIN_M).round() as i64;
        *area_by_bin.entry(bin).or_default() += plan.triangle_area(t);
    }
    let largest = area_by_bin.values().copied().fold(0.0, f64::max);
    let (bin, _) = area_by_bin.iter().find(|(_, area)| **area >= 0.5 * largest && largest > 0.0)?;
    Some(*bin as f64 * BIN_M)
}

/// The part of a scan the search scores: returns from vertical surfaces, seen from above in a
/// level frame (the LiDAR's frame with roll and pitch taken out).
#[derive(Debug, Clone)]
pub struct SearchScan {
    pub points_xy: Vec<Vector2<f64>>,
    /// Farthest point, metres (sets the yaw step).
    pub max_range_m: f64,
    /// The LiDAR's height above the floor it stands on, from the scan's floor returns.
    pub lidar_height_m: Option<f64>,
}

impl SearchScan {
    /// `level_from_lidar`: the LiDAR's roll and pitch (identity for a level sensor).
    pub fn new(scan: &PreparedScan, level_from_lidar: &UnitQuaternion<f64>) -> SearchScan {
        let mut walls = Vec::new();
        let mut floor_depths = Vec::new();
        for (p, n) in scan.points_lidar.iter().zip(&scan.normals_lidar) {
            let Some(n) = n else { continue };
            let (p, n) = (level_from_lidar * p, level_from_lidar * n);
            let range_xy = p.xy().coords.norm();
            if n.z.abs() < MAX_WALL_NORMAL_Z && range_xy > 0.3 {
                walls.push(p.xy().coords);
            } else if n.z.abs() > 0.9 && p.z < -0.2 {
                floor_depths.push(-p.z);
            }
        }
        // One point per map cell: a wall near the sensor would outweigh the rest.
        let mut seen = std::collections::HashSet::new();
        walls.retain(|p| seen.insert(((p.x / WALL_MAP_CELL_M).floor() as i64, (p.y / WALL_MAP_CELL_M).floor() as i64)));
        let stride = walls.len().div_ceil(MAX_SEARCH_POINTS).max(1);
        let points_xy: Vec<Vector2<f64>> = walls.into_iter().step_by(stride).collect();
        let max_range_m = points_xy.iter().map(|p| p.norm()).fold(0.0, f64::max);
        // The floor is the lowest level surface; desks and seats are higher (their median put a
        // LiDAR 0.23 m low in an office), a stray return below the floor is rare.
        let lidar_height_m = (!floor_depths.is_empty()).then(|| {
            floor_depths.sort_by(f64::total_cmp);
            floor_depths[floor_depths.len() * 9 / 10]
        });
        SearchScan { points_xy, max_range_m, lidar_height_m }
    }
}

/// Where to search: a square of `radius_m` around `center_xy` (infinite: the whole plan) and
/// yaws within `yaw_half_range_rad` of `yaw_rad` (pi: every heading).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchWindow {
    pub center_xy: Point2<f64>,
    pub radius_m: f64,
    pub yaw_rad: f64,
    pub yaw_half_range_rad: f64,
}

impl SearchWindow {
    pub const GLOBAL: SearchWindow = SearchWindow {
        center_xy: Point2::new(0.0, 0.0),
        radius_m: f64::INFINITY,
        yaw_rad: 0.0,
        yaw_half_range_rad: std::f64::consts::PI,
    };
}

/// A pose the search found: the LiDAR's position and heading, and the mean wall likelihood of
/// the scan's points there (0 to 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub xy: Point2<f64>,
    pub yaw_rad: f64,
    pub score: f64,
}

/// Candidates closer than this (and this much yaw) are one place.
const DISTINCT_M: f64 = 1.0;
const DISTINCT_RAD: f64 = 0.35;

/// The `keep` best distinct poses of `scan` in `window` scoring at least `min_score`, best
/// first.
pub fn search(map: &WallMap, scan: &SearchScan, window: &SearchWindow, keep: usize, min_score: f64) -> Vec<Candidate> {
    search_windows(map, scan, std::slice::from_ref(window), keep, min_score)
}

/// The `keep` best distinct poses of `scan` in any of `windows` scoring at least `min_score`,
/// best first. One search over all of them shares one pruning bound: a lost robot with ten
/// hypotheses prunes its ten windows by the best places of all, where ten searches would each
/// keep `keep` of their own.
pub fn search_windows(
    map: &WallMap,
    scan: &SearchScan,
    windows: &[SearchWindow],
    keep: usize,
    min_score: f64,
) -> Vec<Candidate> {
    let n = scan.points_xy.len();
    if n == 0 || keep == 0 || windows.is_empty() {
        return Vec::new();
    }
    // Yaw steps that move the farthest point by at most one cell (Hess et al., eq. 7).
    let range = scan.max_range_m.clamp(2.0 * WALL_MAP_CELL_M, 15.0);
    let yaw_step = (1.0 - WALL_MAP_CELL_M.powi(2) / (2.0 * range * range)).acos();
    let (lo, hi) = map.bounds();
    // Each window in cells (candidate positions are cell centres) and yaw steps.
    let cell_of = |v: f64, origin: f64| ((v - origin) / WALL_MAP_CELL_M).floor() as i64;
    let spans: Vec<WindowSpan> = windows
        .iter()
        .map(|window| {
            let half = window.yaw_half_range_rad.clamp(0.0, std::f64::consts::PI);
            let (yaw_count, first_yaw) = if half >= std::f64::consts::PI {
                ((std::f64::consts::TAU / yaw_step).ceil() as i64, 0.0)
            } else {
                let count = 2 * (half / yaw_step).ceil() as i64 + 1;
                (count, window.yaw_rad - (count / 2) as f64 * yaw_step)
            };
            let (c, r) = (window.center_xy, window.radius_m);
            let clamp_x = |v: f64| v.clamp(lo.x, hi.x - 1e-9);
            let clamp_y = |v: f64| v.clamp(lo.y, hi.y - 1e-9);
            WindowSpan {
                yaw_count,
                first_yaw,
                x_range: (cell_of(clamp_x(c.x - r), map.origin.x), cell_of(clamp_x(c.x + r), map.origin.x)),
                y_range: (cell_of(clamp_y(c.y - r), map.origin.y), cell_of(clamp_y(c.y + r), map.origin.y)),
            }
        })
        .collect();
    let yaws: Vec<(usize, i64)> =
        spans.iter().enumerate().flat_map(|(w, span)| (0..span.yaw_count).map(move |k| (w, k))).collect();

    // The answer is defined without regard to the order the threads meet the leaves: all
    // leaves sorted by (score, window, yaw, x, y), each kept unless it is the same place as a
    // better kept one, the first `keep`. Threads share a pruning threshold, the worst score of
    // `keep` leaves that are pairwise at least twice the same-place distance apart: each answer
    // leaf is the same place as at most one of them, so the answer's `keep`th leaf scores at
    // least the threshold, and pruning only bounds strictly below it loses no leaf of the answer.
    let threshold = AtomicU64::new((min_score * n as f64).to_bits());
    let spread: Mutex<Vec<Candidate>> = Mutex::new(Vec::new());
    let top = 1i64 << TOP_LEVEL;
    let mut leaves: Vec<(f32, usize, i64, i64, i64)> = yaws
        .into_par_iter()
        .flat_map_iter(|(w, k)| {
            let WindowSpan { first_yaw, x_range, y_range, .. } = spans[w];
            let yaw = first_yaw + k as f64 * yaw_step;
            let rotation = nalgebra::Rotation2::new(yaw);
            let offsets: Vec<(i64, i64)> = scan
                .points_xy
                .iter()
                .map(|p| {
                    let q = rotation * p / WALL_MAP_CELL_M;
                    (q.x.round() as i64, q.y.round() as i64)
                })
                .collect();
            let below_threshold = |bound: f32| f64::from(bound) < f64::from_bits(threshold.load(Ordering::Relaxed));
            let mut found: Vec<(f32, usize, i64, i64, i64)> = Vec::new();
            let mut tidy_at = 4096;
            // Depth first, best child first (Hess et al., algorithm 3).
            let mut stack: Vec<(usize, i64, i64, f32)> = Vec::new();
            let mut y = y_range.0;
            while y <= y_range.1 {
                let mut x = x_range.0;
                while x <= x_range.1 {
                    stack.push((TOP_LEVEL, x, y, map.score(TOP_LEVEL, x, y, &offsets)));
                    x += top;
                }
                y += top;
            }
            stack.sort_by(|a, b| a.3.total_cmp(&b.3));
            while let Some((level, x, y, bound)) = stack.pop() {
                if below_threshold(bound) {
                    continue;
                }
                if level == 0 {
                    found.push((bound, w, k, x, y));
                    let mut spread = spread.lock().expect("invariant: no panic while holding the lock");
                    insert_apart(&mut spread, leaf_candidate(map, bound, n, yaw, x, y), keep);
                    if spread.len() == keep {
                        let worst = spread.iter().map(|c| c.score).fold(f64::INFINITY, f64::min);
                        let floor = (worst * n as f64).max(min_score * n as f64);
                        threshold.fetch_max(floor.to_bits(), Ordering::Relaxed);
                    }
                    drop(spread);
                    // Leaves found before the threshold rose: drop the ones now below it.
                    if found.len() >= tidy_at {
                        found.retain(|leaf| !below_threshold(leaf.0));
                        tidy_at = (2 * found.len()).max(4096);
                    }
                    continue;
                }
                let s = 1i64 << (level - 1);
                let mut children: Vec<(usize, i64, i64, f32)> = [(0, 0), (s, 0), (0, s), (s, s)]
                    .into_iter()
                    .filter(|&(dx, dy)| x + dx <= x_range.1 && y + dy <= y_range.1)
                    .map(|(dx, dy)| (level - 1, x + dx, y + dy, map.score(level - 1, x + dx, y + dy, &offsets)))
                    .collect();
                children.sort_by(|a, b| a.3.total_cmp(&b.3));
                stack.extend(children);
            }
            found
        })
        .collect();
    leaves.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2, a.3, a.4).cmp(&(b.1, b.2, b.3, b.4))));
    let mut best: Vec<Candidate> = Vec::new();
    for &(bound, w, k, x, y) in &leaves {
        let candidate = leaf_candidate(map, bound, n, spans[w].first_yaw + k as f64 * yaw_step, x, y);
        if !best.iter().any(|c| same_place(c, &candidate, 1.0)) {
            best.push(candidate);
            if best.len() == keep {
                break;
            }
        }
    }
    best
}

/// One window of a search in the map's cells and the scan's yaw steps.
#[derive(Clone, Copy)]
struct WindowSpan {
    yaw_count: i64,
    first_yaw: f64,
    /// Candidate cells, inclusive.
    x_range: (i64, i64),
    y_range: (i64, i64),
}

/// The candidate at leaf cell (x, y) and `yaw` whose summed likelihood over `n` points is
/// `bound`.
fn leaf_candidate(map: &WallMap, bound: f32, n: usize, yaw: f64, x: i64, y: i64) -> Candidate {
    Candidate {
        xy: Point2::new(
            map.origin.x + (x as f64 + 0.5) * WALL_MAP_CELL_M,
            map.origin.y + (y as f64 + 0.5) * WALL_MAP_CELL_M,
        ),
        yaw_rad: normalise_angle(yaw),
        score: f64::from(bound) / n as f64,
    }
}

/// Whether `a` and `b` are closer than `scale` times the same-place distance and yaw.
fn same_place(a: &Candidate, b: &Candidate, scale: f64) -> bool {
    let (m, rad) = apart(a, b);
    m < scale * DISTINCT_M && rad < scale * DISTINCT_RAD
}

/// Whether ICP from candidates `a` and `b` starts in one place: two cells and a yaw step of
/// the search's grid apart at most (the same peak found by two searches).
pub fn same_start(a: &Candidate, b: &Candidate) -> bool {
    let (m, rad) = apart(a, b);
    m <= 2.0 * WALL_MAP_CELL_M && rad < 0.05
}

/// How far apart two candidates are: metres, and radians of yaw.
fn apart(a: &Candidate, b: &Candidate) -> (f64, f64) {
    ((a.xy - b.xy).norm(), normalise_angle(a.yaw_rad - b.yaw_rad).abs())
}

/// Adds `candidate` to at most `keep` leaves kept pairwise twice the same-place distance apart
/// (of two closer ones, the better stays).
fn insert_apart(kept: &mut Vec<Candidate>, candidate: Candidate, keep: usize) {
    let close: Vec<usize> = (0..kept.len()).filter(|&i| same_place(&kept[i], &candidate, 2.0)).collect();
    if !close.is_empty() {
        if close.iter().all(|&i| candidate.score > kept[i].score) {
            for &i in close.iter().rev() {
                kept.swap_remove(i);
            }
            kept.push(candidate);
        }
        return;
    }
    if kept.len() < keep {
        kept.push(candidate);
        return;
    }
    let (worst, worst_score) =
        kept.iter().enumerate().map(|(i, c)| (i, c.score)).min_by(|a, b| a.1.total_cmp(&b.1)).expect("keep > 0");
    if candidate.score > worst_score {
        kept[worst] = candidate;
    }
}

/// The angle in (-pi, pi].
pub fn normalise_angle(a: f64) -> f64 {
    let wrapped = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if wrapped <= -std::f64::consts::PI { wrapped + std::f64::consts::TAU } else { wrapped }
}

/// The LiDAR's 3D pose for a candidate: on the floor at the measured height (or `fallback_z_m`
/// if the scan saw no floor), level.
pub fn candidate_pose(
    map: &WallMap,
    scan: &SearchScan,
    candidate: &Candidate,
    fallback_z_m: f64,
) -> nalgebra::Isometry3<f64> {
    let z = scan.lidar_height_m.map_or(fallback_z_m, |h| map.floor_z_m + h);
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::from(Point3::new(candidate.xy.x, candidate.xy.y, z).coords),
        UnitQuaternion::from_euler_angles(0.0, 0.0, candidate.yaw_rad),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_distance_transform_is_exact() {
        let (w, h) = (23, 17);
        let occupied: Vec<bool> = (0..w * h).map(|i| i % 37 == 5 || i == 200).collect();
        let fast = squared_distance_transform(&occupied, w, h);
        for (i, fast) in fast.iter().enumerate() {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let brute = (0..w * h)
                .filter(|&j| occupied[j])
                .map(|j| (x - (j % w) as f64).powi(2) + (y - (j / w) as f64).powi(2))
                .fold(f64::INFINITY, f64::min);
            assert_eq!(*fast, brute, "cell {i}");
        }
    }

    /// Branch and bound is exact only if a block's score bounds every pose in it, at the map's
    /// edges too, where part of a block lies off the map.
    #[test]
    fn a_block_bounds_every_pose_in_it() {
        use crate::localise::icp::tests::office_plan;
        let walls = WallMap::new(office_plan().mesh()).expect("an office has walls");
        let offsets: Vec<(i64, i64)> = (0..40).map(|i| ((i * 37 % 90) - 45, (i * 53 % 70) - 35)).collect();
        for level in 1..=TOP_LEVEL {
            let size = 1i64 << level;
            let middle = (walls.width as i64 / 2, walls.height as i64 / 2);
            for (bx, by) in
                [(-size / 2, -size / 2), (-3, 10), (10, -size + 1), (40, 40), (walls.width as i64 - 2, 5), middle]
            {
                let bound = walls.score(level, bx, by, &offsets);
                for x in bx..bx + size {
                    for y in by..by + size {
                        let leaf = walls.score(0, x, y, &offsets);
                        assert!(
                            leaf <= bound,
                            "level {level} block ({bx}, {by}): leaf ({x}, {y}) scores {leaf} > {bound}"
                        );
                    }
                }
            }
        }
    }

    /// Where [`office_scan_at_truth`] scans from: x, y and yaw.
    const TRUTH: (f64, f64, f64) = (6.0, 7.0, 0.4);

    /// The generated office's wall map, and the part of a clean scan from [`TRUTH`] that the
    /// search scores.
    fn office_scan_at_truth() -> (WallMap, SearchScan) {
        use crate::localise::icp::tests::{office_plan, scan_of};
        use nalgebra::{Isometry3, Translation3};
        let plan = office_plan();
        let walls = WallMap::new(plan.mesh()).expect("an office has walls");
        let (x, y, yaw) = TRUTH;
        let truth =
            Isometry3::from_parts(Translation3::new(x, y, 1.0), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw));
        let scan = crate::localise::icp::prepare_scan(&scan_of(&plan, &truth), &planloc_config::IcpConfig::default());
        (walls, SearchScan::new(&scan, &UnitQuaternion::identity()))
    }

    /// Whether a candidate lies within 0.15 m and 0.05 rad of [`TRUTH`].
    fn holds_truth(candidates: &[Candidate]) -> bool {
        let (x, y, yaw) = TRUTH;
        candidates
            .iter()
            .any(|c| (c.xy - Point2::new(x, y)).norm() < 0.15 && normalise_angle(c.yaw_rad - yaw).abs() < 0.05)
    }

    /// The threads share a pruning bound and meet the leaves in any order; the answer must not
    /// depend on it (a robot's relocalisation and a replayed mission must be reproducible).
    #[test]
    fn the_search_gives_the_same_candidates_on_any_number_of_threads() {
        let (walls, search_scan) = office_scan_at_truth();
        let on_threads = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| search(&walls, &search_scan, &SearchWindow::GLOBAL, 16, 0.1))
        };
        let one = on_threads(1);
        assert_eq!(one.len(), 16);
        assert!(holds_truth(&one), "the true pose is not among {one:?}");
        for threads in [2, 3, 4, 4] {
            assert_eq!(on_threads(threads), one, "{threads} threads");
        }
    }

    /// Windows searched together share one bound: the answer's best is the best of either
    /// window's alone, and the truth in one of them is found whatever the other holds.
    #[test]
    fn windows_searched_together_find_the_best_of_each() {
        let (walls, search_scan) = office_scan_at_truth();
        let near_truth =
            SearchWindow { center_xy: Point2::new(6.4, 6.7), radius_m: 1.0, yaw_rad: 0.2, yaw_half_range_rad: 0.5 };
        let elsewhere =
            SearchWindow { center_xy: Point2::new(15.0, 3.0), radius_m: 3.0, yaw_rad: 0.0, yaw_half_range_rad: 3.2 };
        let together = search_windows(&walls, &search_scan, &[elsewhere, near_truth], 8, 0.1);
        let best_alone = [elsewhere, near_truth]
            .iter()
            .filter_map(|w| search(&walls, &search_scan, w, 8, 0.1).first().map(|c| c.score))
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(together[0].score, best_alone);
        assert!(holds_truth(&together), "the true pose is not among {together:?}");
    }

    #[test]
    fn angles_normalise_into_minus_pi_to_pi() {
        for (a, expected) in [(0.0, 0.0), (3.5, 3.5 - std::f64::consts::TAU), (-3.5, std::f64::consts::TAU - 3.5)] {
            assert!((normalise_angle(a) - expected).abs() < 1e-12);
        }
        assert_eq!(normalise_angle(-std::f64::consts::PI), std::f64::consts::PI);
    }
}
