//! A user's own floorplan as the building (`planloc sim --floorplan`): the plan as loaded is the
//! planned structure, exactly; its floor, ceiling and inside are found by ray casting, and the
//! clutter of a style is scattered where the plan leaves room, so a deployment can be rehearsed
//! in the user's building.
//!
//! - Floor: the height with the most upward-facing horizontal area that has 1.5 to 12 m of
//!   headroom, or (plans without a ceiling) nothing above but walls all around 1 m up; so a
//!   roof, a wall top or the underside of a slab is never the floor. Ceiling: the height with
//!   the most downward-facing horizontal area straight above that floor.
//! - Inside: a cell whose centre, 1 m above the floor, has the floor (or something on it) right
//!   below and the plan above within a few metres, or, for plans without a ceiling, walls all
//!   around.
//! - Clutter stands in cells 0.1 m clear of the plan up to 2 m, never cuts the drivable space
//!   apart, and comes at about the density of the style's generated buildings.

use super::{
    Builder, MakeObject, Object, Part, ROBOT_CLEARANCE_M, ROBOT_HEIGHT_M, ROBOT_RADIUS_M, Surface, add_partition,
    barrel, bed, cabinet, car, crate_stack, desk_with_chair, person, pile, plant, scaffolding, shelf, sofa,
    table_with_chairs,
};
use crate::building::Building;
use crate::shapes::{Shape, inside_convex};
use crate::style::{Palette, Style};
use crate::trajectory::{FreeSpace, Grid};
use nalgebra::{Point2, Point3, Vector3};
use planloc_mesh::{MeshError, MeshIndex, TriangleMesh};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// A triangle is horizontal when its unit normal's z is at least this (about 10 degrees).
const HORIZONTAL_NZ: f64 = 0.985;
/// Surfaces facing up or down more steeply than this get the floor or ceiling material.
const FACING_NZ: f64 = 0.7;
/// Heights are binned this finely to find the floor and ceiling, metres.
const LEVEL_BIN_M: f64 = 0.05;
/// A floor has at least this much room above it, metres...
const MIN_HEADROOM_M: f64 = 1.5;
/// ...and something above it within this (a roof has nothing).
const MAX_HEADROOM_M: f64 = 12.0;
/// A floor has at least this much covered area, square metres.
const MIN_FLOOR_AREA_M2: f64 = 1.0;
/// Height above the floor where the inside of the building is probed, metres.
const PROBE_HEIGHT_M: f64 = 1.0;
/// Plan surfaces from the floor up to this height keep clutter out, metres.
const PLACEMENT_TOP_M: f64 = 2.0;
/// Clutter keeps this far from the plan (cell centre to surface), metres.
const PLACEMENT_CLEARANCE_M: f64 = 0.1;
/// Clutter must not cut the drivable space apart within this distance of it, metres...
const CUT_MARGIN_M: f64 = 1.5;
/// ...nor leave pockets of more than this many cells (0.5 m^2).
const MAX_POCKET_CELLS: usize = 50;
/// Fewer drivable cells than this is no free space (1 m^2).
pub(crate) const MIN_FREE_CELLS: usize = 100;
/// Larger grids are refused (500 m x 500 m at 0.1 m).
const MAX_CELLS: usize = 25_000_000;

/// Why a user's plan cannot be furnished and driven through.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error(
        "no floor found: no upward-facing horizontal surface of at least 1 m^2 with 1.5 to 12 m of \
         headroom or walls around it (the plan must be in metres with z up, its floors facing up)"
    )]
    NoFloor,
    #[error(
        "no free space: nowhere inside the building, on the floor at z = {floor_m:.2} m, is {radius_m} m \
         clear of the plan's surfaces over at least 1 m^2"
    )]
    NoFreeSpace { floor_m: f64, radius_m: f64 },
    #[error("the plan spans {x_m:.0} m x {y_m:.0} m; at most 500 m x 500 m is supported")]
    TooLarge { x_m: f64, y_m: f64 },
}

/// The heights found in a plan, map frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Levels {
    pub floor_m: f64,
    pub ceiling_m: f64,
    /// False when the plan has no ceiling over the floor and one was assumed (the top of the
    /// plan, 2 to 4 m above the floor).
    pub ceiling_found: bool,
}

/// Points spread over a triangle, about one per half square metre (1 to 36).
fn triangle_samples(t: &[Point3<f64>; 3], area_m2: f64) -> Vec<Point3<f64>> {
    let k = ((area_m2 / 0.5).sqrt().ceil() as usize).clamp(1, 8);
    let mut samples = Vec::with_capacity(k * (k + 1) / 2);
    for i in 0..k {
        for j in 0..k - i {
            let u = (i as f64 + 1.0 / 3.0) / k as f64;
            let v = (j as f64 + 1.0 / 3.0) / k as f64;
            samples.push(t[0] + (t[1] - t[0]) * u + (t[2] - t[0]) * v);
        }
    }
    samples
}

/// Horizontal area by height: `(z, area)` for every triangle facing `up` (or down) whose
/// samples pass `counts`, weighted by the share that does.
fn horizontal_area(mesh: &TriangleMesh, up: bool, counts: &(dyn Fn(&Point3<f64>) -> bool + Sync)) -> Vec<(f64, f64)> {
    (0..mesh.triangles.len())
        .into_par_iter()
        .filter_map(|t| {
            let nz = mesh.triangle_normal(t).z;
            if (up && nz < HORIZONTAL_NZ) || (!up && nz > -HORIZONTAL_NZ) {
                return None;
            }
            let corners = mesh.triangle(t);
            let area = mesh.triangle_area(t);
            let samples = triangle_samples(&corners, area);
            let passed = samples.iter().filter(|p| counts(p)).count();
            let z = (corners[0].z + corners[1].z + corners[2].z) / 3.0;
            (passed > 0).then(|| (z, area * passed as f64 / samples.len() as f64))
        })
        .collect()
}

/// The height with the most area (over three neighbouring bins, the lowest on a tie), as the
/// area-weighted mean height of the samples near it, and that area; `None` below `min_area_m2`.
fn dominant_level(samples: &[(f64, f64)], min_area_m2: f64) -> Option<(f64, f64)> {
    let mut bins: BTreeMap<i64, f64> = BTreeMap::new();
    for &(z, area) in samples {
        *bins.entry((z / LEVEL_BIN_M).floor() as i64).or_default() += area;
    }
    let window = |b: i64| (b - 1..=b + 1).map(|k| bins.get(&k).copied().unwrap_or(0.0)).sum::<f64>();
    let mut best: Option<(i64, f64)> = None;
    for &b in bins.keys() {
        let area = window(b);
        if best.is_none_or(|(_, best_area)| area > best_area) {
            best = Some((b, area));
        }
    }
    let (bin, area) = best?;
    if area < min_area_m2 {
        return None;
    }
    let centre = (bin as f64 + 0.5) * LEVEL_BIN_M;
    let (mut sum_area, mut sum_z) = (0.0, 0.0);
    for &(z, a) in samples.iter().filter(|(z, _)| (z - centre).abs() <= 1.5 * LEVEL_BIN_M) {
        sum_area += a;
        sum_z += a * z;
    }
    Some((sum_z / sum_area, area))
}

/// Whether rays in eight horizontal directions from `p` all hit the plan within `horizon_m`.
fn enclosed(index: &MeshIndex, p: &Point3<f64>, horizon_m: f64) -> bool {
    (0..8).all(|k| {
        let a = (k as f64 + 0.5) * std::f64::consts::FRAC_PI_4;
        index.cast_ray(p, &Vector3::new(a.cos(), a.sin(), 0.0), horizon_m).is_some()
    })
}

/// How far horizontal rays look for walls: across the whole plan.
fn horizon_m(mesh: &TriangleMesh) -> f64 {
    let (lo, hi) = mesh.bounds();
    (hi.x - lo.x).hypot(hi.y - lo.y) + 1.0
}

/// Finds the floor and the ceiling of a plan (see the module documentation).
pub fn find_levels(mesh: &TriangleMesh, index: &MeshIndex) -> Result<Levels, PlanError> {
    // Rays start this far off the surface they leave, so that it is not hit again.
    const LIFT_M: f64 = 0.01;
    let horizon = horizon_m(mesh);
    let headroom = |p: &Point3<f64>| match index.cast_ray(&(p + Vector3::z() * LIFT_M), &Vector3::z(), MAX_HEADROOM_M) {
        Some(hit) => hit.distance_m + LIFT_M >= MIN_HEADROOM_M,
        None => enclosed(index, &(p + Vector3::z() * PROBE_HEIGHT_M), horizon),
    };
    let floors = horizontal_area(mesh, true, &headroom);
    let (floor_m, floor_area_m2) = dominant_level(&floors, MIN_FLOOR_AREA_M2).ok_or(PlanError::NoFloor)?;
    let over_floor = |p: &Point3<f64>| {
        index.cast_ray(&(p - Vector3::z() * LIFT_M), &-Vector3::z(), MAX_HEADROOM_M).is_some_and(|hit| {
            hit.distance_m + LIFT_M >= MIN_HEADROOM_M && (hit.point.z - floor_m).abs() <= 2.0 * LEVEL_BIN_M
        })
    };
    let ceilings = horizontal_area(mesh, false, &over_floor);
    // A ceiling covers a good part of the floor (lintels and beams do not).
    Ok(match dominant_level(&ceilings, MIN_FLOOR_AREA_M2.max(0.2 * floor_area_m2)) {
        Some((ceiling_m, _)) => Levels { floor_m, ceiling_m, ceiling_found: true },
        None => {
            let top = mesh.bounds().1.z;
            Levels { floor_m, ceiling_m: top.clamp(floor_m + 2.0, floor_m + 4.0), ceiling_found: false }
        }
    })
}

/// Which cell centres are inside the building (see the module documentation).
fn interior_mask(index: &MeshIndex, centres: &[Point2<f64>], levels: &Levels, horizon_m: f64) -> Vec<bool> {
    let z = levels.floor_m + PROBE_HEIGHT_M;
    let up_reach = (levels.ceiling_m - z).max(0.0) + 3.0;
    centres
        .par_iter()
        .map(|c| {
            let p = Point3::new(c.x, c.y, z);
            if index.cast_ray(&p, &-Vector3::z(), PROBE_HEIGHT_M + 2.0 * LEVEL_BIN_M).is_none() {
                return false;
            }
            index.cast_ray(&p, &Vector3::z(), up_reach).is_some() || enclosed(index, &p, horizon_m)
        })
        .collect()
}

/// The plan's triangles split by the way they face: floor, ceiling and wall materials.
fn split_by_facing(plan: &TriangleMesh, palette: &Palette) -> Vec<Part> {
    let mut groups: [Vec<[u32; 3]>; 3] = Default::default();
    for (t, triangle) in plan.triangles.iter().enumerate() {
        let nz = plan.triangle_normal(t).z;
        let group = if nz > FACING_NZ {
            0
        } else if nz < -FACING_NZ {
            1
        } else {
            2
        };
        groups[group].push(*triangle);
    }
    groups
        .into_iter()
        .zip([palette.floor, palette.ceiling, palette.wall])
        .filter(|(triangles, _)| !triangles.is_empty())
        .map(|(triangles, material)| {
            let mut index_of = vec![u32::MAX; plan.vertices_m.len()];
            let mut vertices_m = Vec::new();
            let triangles = triangles
                .iter()
                .map(|t| {
                    t.map(|v| {
                        if index_of[v as usize] == u32::MAX {
                            index_of[v as usize] = vertices_m.len() as u32;
                            vertices_m.push(plan.vertices_m[v as usize]);
                        }
                        index_of[v as usize]
                    })
                })
                .collect();
            Part { shape: Shape::Mesh(TriangleMesh { vertices_m, triangles }), surface: Surface::Planned, material }
        })
        .collect()
}

/// Clutter of a style: what to make, how many per 100 m^2 of floor, and whether to turn it to
/// the axes. Densities match the style's generated buildings.
fn recipe(style: Style) -> Vec<(MakeObject, f64, bool)> {
    match style {
        Style::Garage => vec![(car, 1.4, true), (person, 0.5, false), (barrel, 0.5, false)],
        Style::Construction => vec![
            (scaffolding, 1.4, true),
            (pile, 2.8, false),
            (crate_stack, 2.3, false),
            (barrel, 2.3, false),
            (cabinet, 1.1, false),
            (person, 1.7, false),
        ],
        Style::Office => vec![
            (desk_with_chair, 7.0, true),
            (shelf, 4.0, true),
            (cabinet, 5.0, true),
            (crate_stack, 3.0, false),
            (plant, 4.0, false),
            (person, 2.0, false),
        ],
        Style::Source => vec![
            (bed, 1.9, true),
            (sofa, 1.9, true),
            (table_with_chairs, 1.9, false),
            (shelf, 1.9, true),
            (cabinet, 1.9, true),
            (plant, 1.9, false),
        ],
    }
}

/// Points covering a convex footprint: its corners, its edges every 5 cm and a 5 cm lattice
/// inside.
fn footprint_samples(polygon: &[Point2<f64>]) -> Vec<Point2<f64>> {
    const STEP_M: f64 = 0.05;
    let mut samples = polygon.to_vec();
    for i in 0..polygon.len() {
        let (a, b) = (polygon[i], polygon[(i + 1) % polygon.len()]);
        let steps = ((b - a).norm() / STEP_M).ceil() as usize;
        samples.extend((1..steps).map(|k| a + (b - a) * (k as f64 / steps as f64)));
    }
    let (mut lo, mut hi) =
        (Point2::new(f64::INFINITY, f64::INFINITY), Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY));
    for p in polygon {
        lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    let (nx, ny) = (((hi.x - lo.x) / STEP_M) as usize, ((hi.y - lo.y) / STEP_M) as usize);
    for j in 1..=ny {
        for i in 1..=nx {
            let p = Point2::new(lo.x + i as f64 * STEP_M, lo.y + j as f64 * STEP_M);
            if inside_convex(polygon, &p) {
                samples.push(p);
            }
        }
    }
    samples
}

/// Where clutter may go in a user's plan.
pub(super) struct Placement {
    /// Cells inside the building, [`PLACEMENT_CLEARANCE_M`] clear of the plan up to
    /// [`PLACEMENT_TOP_M`].
    clear: FreeSpace,
    /// Where the robot can drive, less the clutter placed so far.
    drive: FreeSpace,
}

impl Placement {
    /// Whether `object` (standing on z = 0) fits: everything of it below [`PLACEMENT_TOP_M`]
    /// stands in clear cells, and the robot can still reach nearly all it could before (a
    /// doorway is never blocked). If so, its footprint is taken from the drivable space.
    pub(super) fn try_take(&mut self, object: &Object) -> bool {
        let fits = object
            .iter()
            .filter(|(shape, _)| shape.z_range_m().0 < PLACEMENT_TOP_M)
            .all(|(shape, _)| footprint_samples(&shape.footprint()).iter().all(|p| self.clear.is_free(p)));
        if !fits {
            return false;
        }
        let mut blocked = Vec::new();
        for (shape, _) in object {
            for polygon in shape.footprints_in_band(ROBOT_CLEARANCE_M, ROBOT_HEIGHT_M) {
                blocked.extend(self.drive.block(&polygon, ROBOT_RADIUS_M));
            }
        }
        // Checked near the object only, so that large plans stay fast; a pocket of up to half a
        // square metre behind it may be lost.
        let cut = self.drive.local_cut(&blocked, CUT_MARGIN_M);
        if cut.split || cut.pocket_cells > MAX_POCKET_CELLS {
            self.drive.unblock(&blocked);
            return false;
        }
        true
    }
}

/// A building from a user's plan (metres, z up) with the clutter, materials and lighting of
/// `style`; the same plan and seed give the same building.
pub fn from_floorplan(style: Style, plan: TriangleMesh, rng: ChaCha8Rng) -> Result<Building, PlanError> {
    let index = MeshIndex::new(&plan)?;
    let levels = find_levels(&plan, &index)?;
    let (lo, hi) = plan.bounds();
    let (min_xy, max_xy) = ([lo.x, lo.y], [hi.x, hi.y]);
    let size_m = [hi.x - lo.x, hi.y - lo.y];
    if Grid::over(min_xy, max_xy).len() > MAX_CELLS {
        return Err(PlanError::TooLarge { x_m: size_m[0], y_m: size_m[1] });
    }
    let centres = FreeSpace::cell_centres(min_xy, max_xy);
    let interior = interior_mask(&index, &centres, &levels, horizon_m(&plan));
    let floor_m = levels.floor_m;
    let structure = Shape::Mesh(plan.clone());
    let surfaces_between = |lo: f64, hi: f64| structure.footprints_in_band(floor_m + lo, floor_m + hi);
    let drive = FreeSpace::within(
        min_xy,
        max_xy,
        Some(&interior),
        &surfaces_between(ROBOT_CLEARANCE_M, ROBOT_HEIGHT_M),
        ROBOT_RADIUS_M,
    );
    if drive.free_cells() < MIN_FREE_CELLS {
        return Err(PlanError::NoFreeSpace { floor_m, radius_m: ROBOT_RADIUS_M });
    }
    let clear = FreeSpace::within(
        min_xy,
        max_xy,
        Some(&interior),
        &surfaces_between(ROBOT_CLEARANCE_M, PLACEMENT_TOP_M),
        PLACEMENT_CLEARANCE_M,
    );
    let floor_area_m2 = clear.area_m2();
    let area = clear.free_bounds();

    let mut b = Builder::empty(style, rng, size_m, floor_m, levels.ceiling_m - floor_m);
    b.parts = split_by_facing(&plan, &b.palette);
    b.plan = plan;
    b.placement = Some(Placement { clear, drive });
    if let Some(area) = area {
        if style != Style::Source {
            add_partition(&mut b, area);
        }
        for (make, per_100_m2, aligned) in recipe(style) {
            let expected = per_100_m2 * floor_area_m2 / 100.0;
            let count = expected.floor() as usize + usize::from(b.rng.random_bool(expected.fract()));
            b.scatter_with(area, count, 20 * count + 20, make, aligned);
        }
    }
    let placement = b.placement.take().expect("invariant: set above");
    let spacing = b.palette.lighting.lamp_spacing_m;
    let mut building = b.finish(style, min_xy, max_xy, spacing);
    // Lamps only over the rooms (not over walls or outside), unless that leaves none.
    let lit: Vec<Point3<f64>> =
        building.lamps.iter().filter(|lamp| placement.clear.is_free(&Point2::new(lamp.x, lamp.y))).copied().collect();
    if !lit.is_empty() {
        building.lamps = lit;
    }
    building.interior = Some(interior);
    Ok(building)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{SimConfig, SimError, simulate};
    use planloc_bag::BagReader;
    use planloc_bag::messages::PoseStamped;
    use planloc_protocol::FloorplanId;
    use rand::SeedableRng;
    use std::path::{Path, PathBuf};

    /// A folder under the system temp dir, removed when dropped.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(name: &str) -> TempDir {
            let path = std::env::temp_dir().join(format!("planloc-sim-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&path);
            std::fs::create_dir_all(&path).unwrap();
            TempDir(path)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    const FLOOR_M: f64 = 2.0;
    const CEILING_M: f64 = FLOOR_M + 2.7;
    /// Room A (8 x 5 m) and, through a 1 m door in its north wall, room B (4 x 5 m) north of
    /// its west half: an L.
    const ROOM_A: [f64; 4] = [0.0, 0.0, 8.0, 4.925];
    const ROOM_B: [f64; 4] = [0.0, 5.075, 4.0, 10.0];
    const DOOR: [f64; 4] = [1.5, 4.925, 2.5, 5.075];

    fn in_rect(r: &[f64; 4], x: f64, y: f64) -> bool {
        (r[0]..=r[2]).contains(&x) && (r[1]..=r[3]).contains(&y)
    }

    fn in_the_rooms(x: f64, y: f64) -> bool {
        [ROOM_A, ROOM_B, DOOR].iter().any(|r| in_rect(r, x, y))
    }

    fn boxes(list: &[([f64; 3], [f64; 3])]) -> TriangleMesh {
        let mut mesh = TriangleMesh::default();
        for (min, max) in list {
            mesh.append(&Shape::aabb(*min, *max).to_mesh());
        }
        mesh
    }

    /// The L-shaped two-room building, floor slabs at z = 2.
    fn two_rooms() -> TriangleMesh {
        let c = CEILING_M;
        let mut plan = walls_and_floor();
        // Ceiling slabs, a little wider than the walls.
        plan.append(&boxes(&[([-0.2, -0.2, c], [8.2, 5.2, c + 0.2]), ([-0.2, 5.0, c], [4.2, 10.2, c + 0.2])]));
        plan
    }

    /// [`two_rooms`] without its ceiling.
    fn walls_and_floor() -> TriangleMesh {
        let (f, c, t) = (FLOOR_M, CEILING_M, 0.15);
        boxes(&[
            // Floor slabs, a little wider than the walls.
            ([-0.2, -0.2, f - 0.2], [8.2, 5.2, f]),
            ([-0.2, 5.0, f - 0.2], [4.2, 10.2, f]),
            // Outer walls.
            ([-t, -t, f], [8.0 + t, 0.0, c]),
            ([8.0, 0.0, f], [8.0 + t, 5.0, c]),
            ([4.0, 5.0, f], [8.0 + t, 5.0 + t, c]),
            ([4.0, 5.0, f], [4.0 + t, 10.0, c]),
            ([-t, 10.0, f], [4.0 + t, 10.0 + t, c]),
            ([-t, 0.0, f], [0.0, 10.0, c]),
            // The wall between the rooms, with a door and its lintel.
            ([0.0, 4.925, f], [1.5, 5.075, c]),
            ([2.5, 4.925, f], [4.0, 5.075, c]),
            ([1.5, 4.925, f + 2.1], [2.5, 5.075, c]),
        ])
    }

    fn write_plan(dir: &Path, name: &str, mesh: &TriangleMesh) -> PathBuf {
        let path = dir.join(name);
        planloc_mesh::write_obj(mesh, &path).unwrap();
        path
    }

    fn tiny_config(style: Style, floorplan: &Path) -> SimConfig {
        let mut config = SimConfig {
            style,
            seed: 5,
            trajectories: 1,
            frames: 8,
            image_height: 24,
            image_width: 32,
            floorplan: Some(floorplan.to_path_buf()),
            realism: crate::Realism::Easy,
            ..SimConfig::default()
        };
        config.lidar.rings = 8;
        config.lidar.steps_per_revolution = 64;
        config
    }

    #[test]
    fn the_floor_is_the_covered_upward_area_and_the_ceiling_is_over_it() {
        let plan = two_rooms();
        let levels = find_levels(&plan, &MeshIndex::new(&plan).unwrap()).unwrap();
        // The roof (the ceiling slabs' tops) has as much upward area, but nothing above it.
        assert!((levels.floor_m - FLOOR_M).abs() < 1e-9, "{levels:?}");
        assert!((levels.ceiling_m - CEILING_M).abs() < 1e-9, "{levels:?}");
        assert!(levels.ceiling_found);
        // Without a ceiling the floor is where walls stand all around (not their tops); the
        // ceiling is assumed at the top of the walls, and the inside is what they enclose.
        let open = walls_and_floor();
        let levels = find_levels(&open, &MeshIndex::new(&open).unwrap()).unwrap();
        assert!((levels.floor_m - FLOOR_M).abs() < 1e-9, "{levels:?}");
        assert!((levels.ceiling_m - CEILING_M).abs() < 1e-9 && !levels.ceiling_found, "{levels:?}");
        let building = from_floorplan(Style::Garage, open, ChaCha8Rng::seed_from_u64(1)).unwrap();
        assert_both_rooms_drivable(&building, "open plan");
    }

    /// The robot can reach both rooms, and never drives outside them.
    fn assert_both_rooms_drivable(building: &Building, what: &str) {
        let space = building.free_space(ROBOT_RADIUS_M);
        let cells = FreeSpace::cell_centres(building.min_xy, building.max_xy);
        let free: Vec<&Point2<f64>> = cells.iter().filter(|c| space.is_free(c)).collect();
        assert!(free.iter().any(|c| in_rect(&ROOM_A, c.x, c.y) && c.y < 4.5), "{what}: room A");
        assert!(free.iter().any(|c| in_rect(&ROOM_B, c.x, c.y) && c.y > 5.5), "{what}: room B");
        assert!(free.iter().all(|c| in_the_rooms(c.x, c.y)), "{what}: free space outside the rooms");
    }

    #[test]
    fn clutter_stands_on_the_floor_inside_the_rooms_and_leaves_both_rooms_drivable() {
        for style in Style::ALL {
            let building = from_floorplan(style, two_rooms(), ChaCha8Rng::seed_from_u64(11)).unwrap();
            assert_eq!(building.plan, two_rooms(), "{style}: the plan is the user's, unchanged");
            assert!((building.floor_m - FLOOR_M).abs() < 1e-9);
            assert!(building.stats.clutter_objects > 0, "{style}: {:?}", building.stats);
            if style != Style::Source {
                assert_eq!(building.stats.unplanned_partitions, 1, "{style}");
            }
            let planned: usize = building
                .parts
                .iter()
                .filter(|p| p.surface == Surface::Planned)
                .map(|p| p.shape.to_mesh().triangles.len())
                .sum();
            assert_eq!(planned, building.plan.triangles.len(), "{style}: the structure is the plan");
            for part in building.parts.iter().filter(|p| p.surface == Surface::Unplanned) {
                // Tilted boxes of a pile dip a little into the floor, as in generated buildings.
                let (z0, _) = part.shape.z_range_m();
                assert!(z0 >= FLOOR_M - 0.3, "{style}: clutter below the floor: {z0}");
                if z0 < FLOOR_M + PLACEMENT_TOP_M {
                    for p in part.shape.footprint() {
                        assert!(in_the_rooms(p.x, p.y), "{style}: clutter in a wall or outside at {p:?}");
                    }
                }
            }
            // Clutter never cuts the rooms apart.
            assert_both_rooms_drivable(&building, style.name());
            assert!(!building.lamps.is_empty());
            for lamp in &building.lamps {
                assert!(in_the_rooms(lamp.x, lamp.y) && (lamp.z - CEILING_M + 0.05).abs() < 1e-9, "{style}: {lamp:?}");
            }
            // Same plan and seed, same building.
            let again = from_floorplan(style, two_rooms(), ChaCha8Rng::seed_from_u64(11)).unwrap();
            assert_eq!(again.stats, building.stats);
            assert_eq!(again.world_mesh(), building.world_mesh());
        }
    }

    #[test]
    fn simulate_drives_through_a_users_plan_and_writes_it_as_the_floorplan() {
        let dir = TempDir::new("user-plan");
        let source = write_plan(&dir.0, "two_rooms.obj", &two_rooms());
        let config = tiny_config(Style::Construction, &source);
        let out = dir.0.join("out");
        let info = simulate(&config, &out, &|_, _| {}).unwrap();

        assert!((info.building.floor_m - FLOOR_M).abs() < 1e-9, "{:?}", info.building);
        // floorplan.ply and the world keep vertices as f32: 4.7 is 4.6999998.
        assert!((info.building.ceiling_m - CEILING_M).abs() < 1e-6, "{:?}", info.building);
        assert!(info.building.clutter_objects > 0);
        assert!(info.foreground_share > 0.0, "the cameras see clutter");
        // world.json says where the plan came from, and which floorplan.ply was written.
        let world: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("world.json")).unwrap()).unwrap();
        assert_eq!(world["config"]["floorplan"], source.to_str().unwrap());
        assert!(world["building"]["clutter_objects"].as_u64().unwrap() > 0);
        let source_id = FloorplanId::from_mesh_bytes(&std::fs::read(&source).unwrap());
        assert_eq!(world["source_floorplan"]["id"], source_id.as_str());
        let ply = std::fs::read(out.join("floorplan.ply")).unwrap();
        assert_eq!(info.floorplan_id, FloorplanId::from_mesh_bytes(&ply));
        // floorplan.ply is the user's plan: same triangles, area and bounds.
        let written = planloc_mesh::load_mesh(&out.join("floorplan.ply")).unwrap().mesh;
        let input = two_rooms();
        assert_eq!(written.triangles, input.triangles);
        assert!((written.total_area_m2() - input.total_area_m2()).abs() < 1e-4);
        let ((a0, a1), (b0, b1)) = (written.bounds(), input.bounds());
        assert!((a0 - b0).norm() < 1e-6 && (a1 - b1).norm() < 1e-6);
        // Every pose is in the rooms at floor + LiDAR height.
        let bag = out.join(&info.trajectories[0].bag);
        let reader = BagReader::open(&bag).unwrap();
        let poses: Vec<PoseStamped> =
            reader.read_topic::<PoseStamped>("/ground_truth/pose").unwrap().map(|m| m.unwrap().message).collect();
        assert_eq!(poses.len(), config.frames);
        for pose in &poses {
            let p = &pose.pose.position;
            assert!(in_the_rooms(p.x, p.y), "pose outside the rooms: {p:?}");
            assert!((p.z - (FLOOR_M + config.lidar_height_m)).abs() < 0.02, "pose height {}", p.z);
        }
        // Same seed and flags, same bags.
        let out2 = dir.0.join("out2");
        simulate(&config, &out2, &|_, _| {}).unwrap();
        let mcap = |o: &Path| std::fs::read(o.join("drive-0").join("drive-0.mcap")).unwrap();
        assert!(mcap(&out) == mcap(&out2), "the same config gave different bags");
    }

    #[test]
    fn empty_floorless_and_cramped_plans_are_refused_with_the_file_name() {
        let dir = TempDir::new("bad-plans");
        let empty = dir.0.join("empty.obj");
        std::fs::write(&empty, "# no faces\nv 0 0 0\n").unwrap();
        let walls_only = boxes(&[([0.0, 0.0, 0.0], [5.0, 0.15, 2.5]), ([0.0, 3.0, 0.0], [5.0, 3.15, 2.5])]);
        let closet = boxes(&[
            ([-1.0, -1.0, -0.2], [1.0, 1.0, 0.0]),
            ([-1.0, -1.0, 2.5], [1.0, 1.0, 2.7]),
            ([-0.6, -0.6, 0.0], [0.6, -0.4, 2.5]),
            ([-0.6, 0.4, 0.0], [0.6, 0.6, 2.5]),
            ([-0.6, -0.4, 0.0], [-0.4, 0.4, 2.5]),
            ([0.4, -0.4, 0.0], [0.6, 0.4, 2.5]),
        ]);
        let cases = [
            (empty.clone(), "no triangles"),
            (write_plan(&dir.0, "walls.obj", &walls_only), "no floor"),
            (write_plan(&dir.0, "closet.obj", &closet), "no free space"),
            (dir.0.join("missing.off"), "missing.off"),
        ];
        for (path, needle) in cases {
            let out = dir.0.join("out");
            let err = simulate(&tiny_config(Style::Office, &path), &out, &|_, _| {}).unwrap_err();
            let message = err.to_string();
            let name = path.file_name().unwrap().to_str().unwrap();
            assert!(message.contains(name), "{message}");
            assert!(message.contains(needle), "{message}");
            if needle != "no triangles" && needle != "missing.off" {
                assert!(matches!(err, SimError::Floorplan { .. }), "{err:?}");
            }
            assert!(!out.exists(), "nothing is written for a refused plan");
        }
    }
}
