//! Drives through a building: an occupancy grid of free space, random goals reached by grid
//! search, smoothed, and sampled at the scan rate at walking speed.

use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

/// Grid resolution, metres.
pub const CELL_M: f64 = 0.1;

/// A grid of [`CELL_M`] cells over a rectangle; cells are numbered row by row from `min_xy`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    pub origin: Point2<f64>,
    pub nx: usize,
    pub ny: usize,
}

impl Grid {
    /// The cells covering `[min_xy, max_xy]`.
    pub fn over(min_xy: [f64; 2], max_xy: [f64; 2]) -> Grid {
        let size = |lo: f64, hi: f64| ((hi - lo) / CELL_M).ceil().max(0.0) as usize;
        Grid {
            origin: Point2::new(min_xy[0], min_xy[1]),
            nx: size(min_xy[0], max_xy[0]),
            ny: size(min_xy[1], max_xy[1]),
        }
    }

    pub fn len(&self) -> usize {
        self.nx * self.ny
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn center(&self, cell: usize) -> Point2<f64> {
        Point2::new(
            self.origin.x + ((cell % self.nx) as f64 + 0.5) * CELL_M,
            self.origin.y + ((cell / self.nx) as f64 + 0.5) * CELL_M,
        )
    }

    pub fn cell_of(&self, p: &Point2<f64>) -> Option<usize> {
        let i = ((p.x - self.origin.x) / CELL_M).floor();
        let j = ((p.y - self.origin.y) / CELL_M).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny)
            .then(|| j as usize * self.nx + i as usize)
    }
}

/// What blocking some cells did to the free space around them ([`FreeSpace::local_cut`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LocalCut {
    /// A region is now in several pieces.
    pub split: bool,
    /// Free cells now in pockets, cut off from the rest.
    pub pocket_cells: usize,
}

/// Free space for a robot of some radius: true where its centre may be.
#[derive(Debug, Clone)]
pub struct FreeSpace {
    grid: Grid,
    free: Vec<bool>,
}

/// Distance from `p` to a convex polygon (0 inside). Two points are a segment, one a point.
fn distance_to_convex(polygon: &[Point2<f64>], p: &Point2<f64>) -> f64 {
    if crate::shapes::inside_convex(polygon, p) {
        return 0.0;
    }
    let n = polygon.len();
    (0..n)
        .map(|i| {
            let (a, b) = (polygon[i], polygon[(i + 1) % n]);
            let ab = b - a;
            let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
            (p - (a + ab * t)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

impl FreeSpace {
    /// Cells inside `[min_xy, max_xy]` farther than `robot_radius_m` from every obstacle, kept to
    /// the largest connected region (so every goal is reachable).
    pub fn new(min_xy: [f64; 2], max_xy: [f64; 2], obstacles: &[Vec<Point2<f64>>], robot_radius_m: f64) -> FreeSpace {
        FreeSpace::within(min_xy, max_xy, None, obstacles, robot_radius_m)
    }

    /// [`FreeSpace::new`], but only where `interior` (one flag per cell of [`Grid::over`] the
    /// same rectangle) is true, and farther than `robot_radius_m` from any cell where it is not.
    ///
    /// Panics if `interior` has the wrong length.
    pub fn within(
        min_xy: [f64; 2],
        max_xy: [f64; 2],
        interior: Option<&[bool]>,
        obstacles: &[Vec<Point2<f64>>],
        robot_radius_m: f64,
    ) -> FreeSpace {
        let grid = Grid::over(min_xy, max_xy);
        let mut space = match interior {
            None => FreeSpace { grid, free: vec![true; grid.len()] },
            Some(inside) => {
                assert_eq!(inside.len(), grid.len(), "one interior flag per grid cell");
                let mut space = FreeSpace { grid, free: inside.to_vec() };
                space.erode_from_outside(inside, robot_radius_m);
                space
            }
        };
        for polygon in obstacles {
            space.block(polygon, robot_radius_m);
        }
        space.keep_largest_region();
        space
    }

    /// Every cell centre of [`Grid::over`] a rectangle, in cell order.
    pub fn cell_centres(min_xy: [f64; 2], max_xy: [f64; 2]) -> Vec<Point2<f64>> {
        let grid = Grid::over(min_xy, max_xy);
        (0..grid.len()).map(|c| grid.center(c)).collect()
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// Clears every cell closer than `radius_m` (centre to centre) to a cell outside `inside`.
    fn erode_from_outside(&mut self, inside: &[bool], radius_m: f64) {
        let (nx, ny) = (self.grid.nx as i64, self.grid.ny as i64);
        let reach = (radius_m / CELL_M).ceil() as i64;
        let offsets: Vec<(i64, i64)> = (-reach..=reach)
            .flat_map(|dj| (-reach..=reach).map(move |di| (di, dj)))
            .filter(|&(di, dj)| (((di * di + dj * dj) as f64).sqrt() * CELL_M) < radius_m)
            .collect();
        for cell in 0..inside.len() {
            if inside[cell] {
                continue;
            }
            let (i, j) = ((cell as i64) % nx, (cell as i64) / nx);
            let borders_inside = [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().any(|&(di, dj): &(i64, i64)| {
                let (ni, nj) = (i + di, j + dj);
                ni >= 0 && nj >= 0 && ni < nx && nj < ny && inside[(nj * nx + ni) as usize]
            });
            if !borders_inside {
                continue;
            }
            for &(di, dj) in &offsets {
                let (ni, nj) = (i + di, j + dj);
                if ni >= 0 && nj >= 0 && ni < nx && nj < ny {
                    self.free[(nj * nx + ni) as usize] = false;
                }
            }
        }
    }

    /// Clears the cells within `radius_m` of a convex polygon; returns those that were free.
    pub fn block(&mut self, polygon: &[Point2<f64>], radius_m: f64) -> Vec<usize> {
        let (origin, nx, ny) = (self.grid.origin, self.grid.nx, self.grid.ny);
        let mut blocked = Vec::new();
        if self.grid.is_empty() || polygon.is_empty() {
            return blocked;
        }
        let (mut lo, mut hi) =
            (Point2::new(f64::INFINITY, f64::INFINITY), Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY));
        for p in polygon {
            lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
        }
        let to_cell =
            |v: f64, o: f64, n: usize| (((v - o) / CELL_M).floor().max(0.0) as usize).min(n.saturating_sub(1));
        let (i0, i1) = (to_cell(lo.x - radius_m, origin.x, nx), to_cell(hi.x + radius_m, origin.x, nx));
        let (j0, j1) = (to_cell(lo.y - radius_m, origin.y, ny), to_cell(hi.y + radius_m, origin.y, ny));
        for j in j0..=j1 {
            for i in i0..=i1 {
                let cell = j * nx + i;
                if !self.free[cell] {
                    continue;
                }
                let c = Point2::new(origin.x + (i as f64 + 0.5) * CELL_M, origin.y + (j as f64 + 0.5) * CELL_M);
                if distance_to_convex(polygon, &c) < radius_m {
                    self.free[cell] = false;
                    blocked.push(cell);
                }
            }
        }
        blocked
    }

    /// Frees cells again (undoes [`FreeSpace::block`]).
    pub fn unblock(&mut self, cells: &[usize]) {
        for &cell in cells {
            self.free[cell] = true;
        }
    }

    /// Whether clearing `blocked` (already done) cut the free cells near them apart, looking
    /// `margin_m` around them: a region that reached the edge of that window in one piece now
    /// reaches it in several (a doorway or corridor was closed), or left pockets inside it.
    /// Conservative: a cut that is joined again farther away still counts.
    pub fn local_cut(&self, blocked: &[usize], margin_m: f64) -> LocalCut {
        let Grid { nx, ny, .. } = self.grid;
        let Some(&first) = blocked.first() else { return LocalCut::default() };
        let (mut i0, mut i1, mut j0, mut j1) = (first % nx, first % nx, first / nx, first / nx);
        for &c in blocked {
            (i0, i1, j0, j1) = (i0.min(c % nx), i1.max(c % nx), j0.min(c / nx), j1.max(c / nx));
        }
        let m = (margin_m / CELL_M).ceil() as usize;
        let (i0, i1, j0, j1) = (i0.saturating_sub(m), (i1 + m).min(nx - 1), j0.saturating_sub(m), (j1 + m).min(ny - 1));
        let (wn, wm) = (i1 - i0 + 1, j1 - j0 + 1);
        let local = |c: usize| (c / nx - j0) * wn + (c % nx - i0);
        let global = |l: usize| (j0 + l / wn) * nx + i0 + l % wn;
        let mut was_blocked = vec![false; wn * wm];
        for &c in blocked {
            was_blocked[local(c)] = true;
        }
        // Window cells that continue outside it (not on the grid's own edge).
        let on_border = |l: usize| {
            let (i, j) = (i0 + l % wn, j0 + l / wn);
            (i == i0 && i0 > 0) || (i == i1 && i1 < nx - 1) || (j == j0 && j0 > 0) || (j == j1 && j1 < ny - 1)
        };
        let label = |free: &dyn Fn(usize) -> bool| -> (Vec<usize>, Vec<bool>) {
            let mut id = vec![usize::MAX; wn * wm];
            let mut touches = Vec::new();
            let mut queue = VecDeque::new();
            for start in 0..wn * wm {
                if !free(start) || id[start] != usize::MAX {
                    continue;
                }
                let k = touches.len();
                touches.push(false);
                id[start] = k;
                queue.push_back(start);
                while let Some(l) = queue.pop_front() {
                    touches[k] |= on_border(l);
                    let (i, j) = ((l % wn) as i64, (l / wn) as i64);
                    for (di, dj) in [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, -1), (-1, 1), (1, 1)] {
                        let (ni, nj) = (i + di, j + dj);
                        if ni >= 0 && nj >= 0 && (ni as usize) < wn && (nj as usize) < wm {
                            let n = nj as usize * wn + ni as usize;
                            if free(n) && id[n] == usize::MAX {
                                id[n] = k;
                                queue.push_back(n);
                            }
                        }
                    }
                }
            }
            (id, touches)
        };
        let (before, before_touches) = label(&|l| self.free[global(l)] || was_blocked[l]);
        let (after, after_touches) = label(&|l| self.free[global(l)]);
        // Border-reaching pieces each earlier border-reaching region is in now.
        let mut pieces = vec![Vec::new(); before_touches.len()];
        let mut cut = LocalCut::default();
        for l in 0..wn * wm {
            let (b, a) = (before[l], after[l]);
            if a == usize::MAX || !before_touches[b] {
                continue;
            }
            if after_touches[a] {
                if !pieces[b].contains(&a) {
                    pieces[b].push(a);
                }
            } else {
                cut.pocket_cells += 1;
            }
        }
        cut.split = pieces.iter().any(|p| p.len() > 1);
        cut
    }

    /// Cells in the largest connected region of free cells.
    pub fn largest_region_cells(&self) -> usize {
        let (_, sizes) = self.regions();
        sizes.into_iter().max().unwrap_or(0)
    }

    /// Free area, square metres.
    pub fn area_m2(&self) -> f64 {
        self.free_cells() as f64 * CELL_M * CELL_M
    }

    /// `[x0, y0, x1, y1]` around the free cells, if any.
    pub fn free_bounds(&self) -> Option<[f64; 4]> {
        let mut bounds: Option<[f64; 4]> = None;
        for cell in (0..self.free.len()).filter(|&c| self.free[c]) {
            let c = self.grid.center(cell);
            let h = CELL_M / 2.0;
            let b = bounds.get_or_insert([c.x - h, c.y - h, c.x + h, c.y + h]);
            *b = [b[0].min(c.x - h), b[1].min(c.y - h), b[2].max(c.x + h), b[3].max(c.y + h)];
        }
        bounds
    }

    fn neighbours(&self, cell: usize) -> impl Iterator<Item = usize> + '_ {
        let (nx, ny) = (self.grid.nx, self.grid.ny);
        let (i, j) = ((cell % nx) as i64, (cell / nx) as i64);
        [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, -1), (-1, 1), (1, 1)].into_iter().filter_map(
            move |(di, dj)| {
                let (ni, nj) = (i + di, j + dj);
                (ni >= 0 && nj >= 0 && (ni as usize) < nx && (nj as usize) < ny).then(|| nj as usize * nx + ni as usize)
            },
        )
    }

    /// The connected region of every free cell (`usize::MAX` for blocked ones) and their sizes.
    fn regions(&self) -> (Vec<usize>, Vec<usize>) {
        let mut region = vec![usize::MAX; self.free.len()];
        let mut sizes = Vec::new();
        let mut queue = VecDeque::new();
        for start in 0..self.free.len() {
            if !self.free[start] || region[start] != usize::MAX {
                continue;
            }
            let id = sizes.len();
            let mut size = 0;
            queue.push_back(start);
            region[start] = id;
            while let Some(cell) = queue.pop_front() {
                size += 1;
                for n in self.neighbours(cell) {
                    if self.free[n] && region[n] == usize::MAX {
                        region[n] = id;
                        queue.push_back(n);
                    }
                }
            }
            sizes.push(size);
        }
        (region, sizes)
    }

    fn keep_largest_region(&mut self) {
        let (region, sizes) = self.regions();
        let largest = (0..sizes.len()).max_by_key(|&id| sizes[id]);
        for (cell, free) in self.free.iter_mut().enumerate() {
            *free = *free && Some(region[cell]) == largest;
        }
    }

    pub fn free_cells(&self) -> usize {
        self.free.iter().filter(|f| **f).count()
    }

    fn center(&self, cell: usize) -> Point2<f64> {
        self.grid.center(cell)
    }

    fn cell_of(&self, p: &Point2<f64>) -> Option<usize> {
        self.grid.cell_of(p)
    }

    pub fn is_free(&self, p: &Point2<f64>) -> bool {
        self.cell_of(p).is_some_and(|c| self.free[c])
    }

    /// Whether the straight segment a-b stays in free space.
    fn line_of_sight(&self, a: &Point2<f64>, b: &Point2<f64>) -> bool {
        let steps = ((b - a).norm() / (CELL_M * 0.5)).ceil().max(1.0) as usize;
        (0..=steps).all(|k| self.is_free(&(a + (b - a) * (k as f64 / steps as f64))))
    }

    /// Shortest 8-connected grid path from `start` to `goal` (cell centres), if any.
    fn grid_path(&self, start: usize, goal: usize) -> Option<Vec<Point2<f64>>> {
        let mut previous = vec![usize::MAX; self.free.len()];
        previous[start] = start;
        let mut queue = VecDeque::from([start]);
        while let Some(cell) = queue.pop_front() {
            if cell == goal {
                let mut path = vec![self.center(goal)];
                let mut c = goal;
                while c != start {
                    c = previous[c];
                    path.push(self.center(c));
                }
                path.reverse();
                return Some(path);
            }
            let next: Vec<usize> =
                self.neighbours(cell).filter(|&n| self.free[n] && previous[n] == usize::MAX).collect();
            for n in next {
                previous[n] = cell;
                queue.push_back(n);
            }
        }
        None
    }

    /// Removes corners that can be cut in a straight line (string pulling).
    fn shortcut(&self, path: Vec<Point2<f64>>) -> Vec<Point2<f64>> {
        if path.len() < 3 {
            return path;
        }
        let mut out = vec![path[0]];
        let mut anchor = 0;
        while anchor < path.len() - 1 {
            let mut far = anchor + 1;
            while far + 1 < path.len() && self.line_of_sight(&path[anchor], &path[far + 1]) {
                far += 1;
            }
            out.push(path[far]);
            anchor = far;
        }
        out
    }

    fn random_free_cell(&self, rng: &mut ChaCha8Rng) -> Option<usize> {
        let cells: Vec<usize> = (0..self.free.len()).filter(|&c| self.free[c]).collect();
        (!cells.is_empty()).then(|| cells[rng.random_range(0..cells.len())])
    }
}

/// Parameters of one drive.
#[derive(Debug, Clone, Copy)]
pub struct DriveConfig {
    pub frames: usize,
    pub scan_period_secs: f64,
    pub speed_mps: f64,
    pub lidar_height_m: f64,
    /// Goals are at least this far apart.
    pub min_goal_distance_m: f64,
    /// The speed wanders smoothly and turns start and end gradually (a real robot's inertia),
    /// instead of the speed jumping by up to 15 % from one scan to the next and the turn rate
    /// from nothing to its most (the drives of `easy` worlds).
    pub smooth_speed: bool,
}

/// `map_from_lidar` at every scan of one drive through free space.
pub fn drive(space: &FreeSpace, config: &DriveConfig, rng: &mut ChaCha8Rng) -> Option<Vec<Isometry3<f64>>> {
    let step_m = config.speed_mps * config.scan_period_secs;
    let mut current = space.random_free_cell(rng)?;
    let mut waypoints: Vec<Point2<f64>> = vec![space.center(current)];
    let mut length_m = 0.0;
    let needed_m = step_m * config.frames as f64 + 1.0;
    let mut attempts = 0;
    while length_m < needed_m {
        attempts += 1;
        if attempts > 500 {
            return None;
        }
        let goal = space.random_free_cell(rng)?;
        if (space.center(goal) - space.center(current)).norm() < config.min_goal_distance_m {
            continue;
        }
        let Some(path) = space.grid_path(current, goal) else { continue };
        let path = space.shortcut(path);
        for p in path.iter().skip(1) {
            length_m += (p - waypoints.last().expect("invariant: starts with one point")).norm();
            waypoints.push(*p);
        }
        current = goal;
    }
    if config.smooth_speed {
        return smooth_drive(&waypoints, config, rng);
    }
    // Sample the polyline every step (with a little speed variation).
    let mut positions = Vec::with_capacity(config.frames);
    let mut segment = 0;
    let mut along = 0.0;
    positions.push(waypoints[0]);
    while positions.len() < config.frames {
        let mut advance = step_m * rng.random_range(0.85..1.15);
        while segment + 1 < waypoints.len() {
            let len = (waypoints[segment + 1] - waypoints[segment]).norm();
            if along + advance <= len {
                along += advance;
                break;
            }
            advance -= len - along;
            along = 0.0;
            segment += 1;
        }
        if segment + 1 >= waypoints.len() {
            break;
        }
        let (a, b) = (waypoints[segment], waypoints[segment + 1]);
        positions.push(a + (b - a) * (along / (b - a).norm().max(1e-9)));
    }
    // Heading: towards a point a little ahead, turning at most ~25 degrees per scan.
    let mut poses = Vec::with_capacity(positions.len());
    let mut yaw: Option<f64> = None;
    let max_turn = 0.45;
    for (k, p) in positions.iter().enumerate() {
        let ahead = positions[(k + 3).min(positions.len() - 1)];
        let target = if (ahead - p).norm() > 1e-3 { (ahead.y - p.y).atan2(ahead.x - p.x) } else { yaw.unwrap_or(0.0) };
        let new_yaw = match yaw {
            None => target,
            Some(y) => {
                let diff = (target - y + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
                y + diff.clamp(-max_turn, max_turn)
            }
        };
        yaw = Some(new_yaw);
        poses.push(rocking_pose(p, new_yaw, k, config, rng));
    }
    (poses.len() == config.frames).then_some(poses)
}

/// The pose of a wheeled robot that rocks a little: about a degree of roll and pitch, a
/// centimetre of bounce.
fn rocking_pose(p: &Point2<f64>, yaw: f64, k: usize, config: &DriveConfig, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let s = k as f64 * config.scan_period_secs;
    let roll = 0.015 * (1.7 * s).sin() + 0.004 * rng.random_range(-1.0..1.0);
    let pitch = 0.015 * (1.3 * s + 0.5).sin() + 0.004 * rng.random_range(-1.0..1.0);
    let z = config.lidar_height_m + 0.01 * (2.1 * s).sin();
    Isometry3::from_parts(Translation3::new(p.x, p.y, z), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
}

/// A drive along `waypoints` as a wheeled robot makes it: the speed wanders slowly, turns
/// start and end gradually (at most 1.5 rad/s, changing by at most 3 rad/s²) and the robot
/// slows down while its heading is off the path, instead of sliding sideways.
fn smooth_drive(waypoints: &[Point2<f64>], config: &DriveConfig, rng: &mut ChaCha8Rng) -> Option<Vec<Isometry3<f64>>> {
    let mut cumulative = vec![0.0];
    for w in waypoints.windows(2) {
        cumulative.push(cumulative.last().expect("invariant: starts with 0") + (w[1] - w[0]).norm());
    }
    let total_m = *cumulative.last().expect("invariant: starts with 0");
    let point_at = |s: f64| -> Point2<f64> {
        let i = cumulative.partition_point(|&c| c <= s).clamp(1, waypoints.len().max(2) - 1);
        let (a, b) = (waypoints[i - 1], waypoints[(i).min(waypoints.len() - 1)]);
        let len = cumulative[i.min(cumulative.len() - 1)] - cumulative[i - 1];
        if len < 1e-9 { a } else { a + (b - a) * ((s - cumulative[i - 1]) / len).clamp(0.0, 1.0) }
    };
    let dt = config.scan_period_secs;
    let step_m = config.speed_mps * dt;
    let look_ahead_m = 3.0 * step_m;
    let (max_turn, max_turn_change) = (1.5 * dt, 3.0 * dt * dt);
    let heading_to = |from: &Point2<f64>, s: f64, fallback: f64| {
        let ahead = point_at((s + look_ahead_m).min(total_m));
        if (ahead - from).norm() > 1e-3 { (ahead.y - from.y).atan2(ahead.x - from.x) } else { fallback }
    };
    let (mut s, mut speed_factor, mut turn): (f64, f64, f64) = (0.0, 1.0, 0.0);
    let mut yaw = heading_to(&point_at(0.0), 0.0, 0.0);
    let mut poses = Vec::with_capacity(config.frames);
    for k in 0..config.frames {
        let p = point_at(s);
        poses.push(rocking_pose(&p, yaw, k, config, rng));
        let off = heading_to(&p, s, yaw) - yaw;
        let off = (off + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        // Close the heading gap in about three scans, within the turn rate and its change.
        turn += ((off / 3.0).clamp(-max_turn, max_turn) - turn).clamp(-max_turn_change, max_turn_change);
        yaw += turn;
        speed_factor = (speed_factor + (rng.random_range(0.85..1.15) - 1.0) * 0.15).clamp(0.85, 1.15);
        s += step_m * speed_factor * off.cos().max(0.15);
        if s > total_m {
            return None;
        }
    }
    Some(poses)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn square(cx: f64, cy: f64, h: f64) -> Vec<Point2<f64>> {
        vec![
            Point2::new(cx - h, cy - h),
            Point2::new(cx + h, cy - h),
            Point2::new(cx + h, cy + h),
            Point2::new(cx - h, cy + h),
        ]
    }

    #[test]
    fn a_drive_stays_in_free_space_at_walking_speed() {
        let obstacles = vec![square(5.0, 5.0, 1.0), square(2.0, 7.0, 0.5)];
        let space = FreeSpace::new([0.0, 0.0], [10.0, 10.0], &obstacles, 0.4);
        let config = DriveConfig {
            frames: 200,
            scan_period_secs: 0.2,
            speed_mps: 1.0,
            lidar_height_m: 1.0,
            min_goal_distance_m: 3.0,
            smooth_speed: false,
        };
        let poses = drive(&space, &config, &mut ChaCha8Rng::seed_from_u64(4)).expect("a drive");
        assert_eq!(poses.len(), 200);
        for pair in poses.windows(2) {
            let step = (pair[1].translation.vector - pair[0].translation.vector).xy().norm();
            assert!(step < 0.3, "step {step} m");
        }
        for pose in &poses {
            let p = Point2::new(pose.translation.x, pose.translation.y);
            assert!(distance_to_convex(&obstacles[0], &p) > 0.35, "{p:?} too close to an obstacle");
        }
    }

    #[test]
    fn free_space_is_one_connected_region() {
        // A wall across the room with no gap leaves two regions; only the larger is kept.
        let wall = vec![Point2::new(3.0, -1.0), Point2::new(3.2, -1.0), Point2::new(3.2, 11.0), Point2::new(3.0, 11.0)];
        let space = FreeSpace::new([0.0, 0.0], [10.0, 10.0], &[wall], 0.3);
        assert!(!space.is_free(&Point2::new(1.0, 5.0)));
        assert!(space.is_free(&Point2::new(7.0, 5.0)));
    }

    #[test]
    fn free_space_within_an_interior_keeps_the_radius_from_its_edge_and_blocking_can_be_undone() {
        // Inside: x < 5 only.
        let (min, max) = ([0.0, 0.0], [10.0, 4.0]);
        let inside: Vec<bool> = FreeSpace::cell_centres(min, max).iter().map(|c| c.x < 5.0).collect();
        let mut space = FreeSpace::within(min, max, Some(&inside), &[], 0.3);
        assert!(space.is_free(&Point2::new(4.6, 2.0)));
        assert!(!space.is_free(&Point2::new(4.86, 2.0)), "within the radius of the outside");
        assert!(!space.is_free(&Point2::new(6.0, 2.0)));
        let before = space.largest_region_cells();
        // A wall across the inside splits it; undoing it restores the region.
        let wall = vec![Point2::new(2.0, -1.0), Point2::new(2.0, 5.0)];
        let blocked = space.block(&wall, 0.3);
        assert!(!blocked.is_empty());
        assert!(space.largest_region_cells() < before - blocked.len());
        assert!(space.local_cut(&blocked, 1.0).split, "the wall splits the room");
        space.unblock(&blocked);
        assert_eq!(space.largest_region_cells(), before);
        // A post in the open splits nothing; one in a corner leaves a small pocket.
        let post = space.block(&[Point2::new(2.0, 2.0)], 0.3);
        assert_eq!(space.local_cut(&post, 1.0), LocalCut::default());
        space.unblock(&post);
        let corner = space.block(&[Point2::new(1.4, -0.2), Point2::new(-0.2, 1.4)], 0.2);
        let cut = space.local_cut(&corner, 1.0);
        assert!(!cut.split && cut.pocket_cells > 0, "{cut:?}");
        space.unblock(&corner);
        assert_eq!(space.free_cells(), before);
    }
}
