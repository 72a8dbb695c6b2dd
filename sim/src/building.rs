//! Procedural buildings: a floorplan (structure only) and the world as built (the structure,
//! a little off the plan, plus an unplanned partition and the clutter the plan lacks). A user's
//! own floorplan is furnished the same way by [`from_floorplan`] (in `building/user_plan.rs`).

mod as_built;
mod user_plan;

pub use as_built::{AsBuilt, AsBuiltStats};
pub(crate) use user_plan::MIN_FREE_CELLS;
pub use user_plan::{Levels, PlanError, find_levels, from_floorplan};

use crate::shapes::Shape;
use crate::style::{Material, Palette, Style, palette};
use crate::trajectory::FreeSpace;
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use planloc_mesh::TriangleMesh;
use rand::Rng;
use rand::seq::IndexedRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Wall thickness, metres.
const WALL_T: f64 = 0.15;
/// Doors are this high; above is a lintel up to the ceiling.
const DOOR_HEIGHT_M: f64 = 2.1;
/// Objects lower than this (or higher than the robot) do not block the robot's path.
pub const ROBOT_HEIGHT_M: f64 = 1.3;
/// Half the robot's width, metres: its centre keeps this far from obstacles.
pub const ROBOT_RADIUS_M: f64 = 0.3;
/// Things lower than this above the floor do not block the robot.
const ROBOT_CLEARANCE_M: f64 = 0.05;

/// Whether the floorplan has a surface (ground-truth label 0) or not (label 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Surface {
    /// Structure that the plan has (it may stand a few cm off the plan).
    Planned,
    /// Clutter, or structure the plan lacks.
    Unplanned,
}

/// One solid of the built world.
#[derive(Debug, Clone)]
pub struct Part {
    pub shape: Shape,
    pub surface: Surface,
    pub material: Material,
}

/// What was generated, for world.json and the tests.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BuildingStats {
    pub size_m: [f64; 2],
    /// Height of the floor (0 for generated buildings) and of the ceiling, map frame.
    #[serde(default)]
    pub floor_m: f64,
    pub ceiling_m: f64,
    pub clutter_objects: usize,
    pub shifted_walls: usize,
    pub max_wall_shift_m: f64,
    pub unplanned_partitions: usize,
    /// What the realism effects added (all 0 in `easy` worlds; see [`crate::realism`]).
    #[serde(default)]
    pub as_built: AsBuiltStats,
}

/// A generated building, or a user's floorplan with clutter added.
#[derive(Debug, Clone)]
pub struct Building {
    pub style: Style,
    /// The floorplan as designed: floor, ceiling, walls, pillars (generated: their shapes'
    /// meshes in order; a user's plan: its triangles as loaded).
    pub plan: TriangleMesh,
    /// The world as built.
    pub parts: Vec<Part>,
    /// Interior extent, metres (a user's plan: its bounds).
    pub min_xy: [f64; 2],
    pub max_xy: [f64; 2],
    /// Height of the floor the robot drives on, map frame (0 for generated buildings).
    pub floor_m: f64,
    /// For a user's plan, which cells of [`crate::trajectory::Grid::over`] `[min_xy, max_xy]`
    /// are inside the building; `None` when everything in the extent is.
    pub interior: Option<Vec<bool>>,
    pub lamps: Vec<Point3<f64>>,
    pub stats: BuildingStats,
}

impl Building {
    /// The floorplan as one mesh.
    pub fn plan_mesh(&self) -> TriangleMesh {
        self.plan.clone()
    }

    /// The built world as one mesh, with the part index of every triangle.
    pub fn world_mesh(&self) -> (TriangleMesh, Vec<u32>) {
        let mut mesh = TriangleMesh { vertices_m: Vec::new(), triangles: Vec::new() };
        let mut part_of_triangle = Vec::new();
        for (index, part) in self.parts.iter().enumerate() {
            let part_mesh = part.shape.to_mesh();
            part_of_triangle.extend(std::iter::repeat_n(index as u32, part_mesh.triangles.len()));
            mesh.append(&part_mesh);
        }
        (mesh, part_of_triangle)
    }

    /// Footprints of everything that blocks a robot (walls, pillars, clutter at robot height).
    pub fn obstacles(&self) -> Vec<Vec<Point2<f64>>> {
        let (lo, hi) = (self.floor_m + ROBOT_CLEARANCE_M, self.floor_m + ROBOT_HEIGHT_M);
        self.parts.iter().flat_map(|part| part.shape.footprints_in_band(lo, hi)).collect()
    }

    /// Where a robot of `radius_m` can drive: inside, clear of [`Building::obstacles`], one
    /// connected region.
    pub fn free_space(&self, radius_m: f64) -> FreeSpace {
        FreeSpace::within(self.min_xy, self.max_xy, self.interior.as_deref(), &self.obstacles(), radius_m)
    }
}

/// An axis-aligned rectangle [x0, y0, x1, y1].
type Rect = [f64; 4];

fn overlaps(a: &Rect, b: &Rect, margin: f64) -> bool {
    a[0] - margin < b[2] && b[0] - margin < a[2] && a[1] - margin < b[3] && b[1] - margin < a[3]
}

fn bounding_rect(points: &[Point2<f64>]) -> Rect {
    let mut r = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for p in points {
        r = [r[0].min(p.x), r[1].min(p.y), r[2].max(p.x), r[3].max(p.y)];
    }
    r
}

/// One clutter object: shapes with their materials.
type Object = Vec<(Shape, Material)>;

/// Makes an object at a position with a heading.
type MakeObject = fn(&mut Builder, [f64; 2], f64) -> Object;

struct Builder {
    rng: ChaCha8Rng,
    palette: Palette,
    /// Ceiling height above the floor.
    ceiling_m: f64,
    /// Height of the floor in the map frame: objects are made standing on 0 and lifted by this.
    floor_m: f64,
    plan: TriangleMesh,
    parts: Vec<Part>,
    /// Footprint rectangles of what blocks placement (structure and clutter).
    taken: Vec<Rect>,
    /// Areas kept free so the building stays drivable (doorways, lanes).
    keep_clear: Vec<Rect>,
    /// A user's plan: where objects may stand and where the robot must still be able to drive.
    placement: Option<user_plan::Placement>,
    /// The realism effects on structure, where they are on.
    as_built: Option<Box<AsBuilt>>,
    stats: BuildingStats,
}

/// What a placed object counts as in [`BuildingStats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Placed {
    Clutter,
    Partition,
    /// A column the plan lacks.
    Column,
    /// Furniture flush against a wall: checked against other footprints without a margin.
    AgainstWall,
}

impl Builder {
    /// No structure yet: a floor at `floor_m`, a ceiling `ceiling_m` above it.
    fn empty(style: Style, rng: ChaCha8Rng, size_m: [f64; 2], floor_m: f64, ceiling_m: f64) -> Builder {
        Builder {
            rng,
            palette: palette(style),
            ceiling_m,
            floor_m,
            plan: TriangleMesh::default(),
            parts: Vec::new(),
            taken: Vec::new(),
            keep_clear: Vec::new(),
            placement: None,
            as_built: None,
            stats: BuildingStats { size_m, floor_m, ceiling_m: floor_m + ceiling_m, ..Default::default() },
        }
    }

    fn new(style: Style, rng: ChaCha8Rng, size_m: [f64; 2], ceiling_m: f64, as_built: Option<AsBuilt>) -> Builder {
        let mut b = Builder::empty(style, rng, size_m, 0.0, ceiling_m);
        if let Some(as_built) = as_built {
            as_built.restyle(&mut b.palette);
            b.as_built = Some(Box::new(as_built));
        }
        let [w, d] = size_m;
        let m = 0.5;
        let floor = b.palette.floor;
        let ceiling = b.palette.ceiling;
        b.structure(Shape::aabb([-m, -m, -0.2], [w + m, d + m, 0.0]), floor);
        b.structure(Shape::aabb([-m, -m, ceiling_m], [w + m, d + m, ceiling_m + 0.2]), ceiling);
        // Outer walls stand outside the interior rectangle.
        let t = WALL_T;
        let wall = b.palette.wall;
        for (min, max) in [
            ([-t, -t, 0.0], [w + t, 0.0, ceiling_m]),
            ([-t, d, 0.0], [w + t, d + t, ceiling_m]),
            ([-t, 0.0, 0.0], [0.0, d, ceiling_m]),
            ([w, 0.0, 0.0], [w + t, d, ceiling_m]),
        ] {
            b.structure(Shape::aabb(min, max), wall);
        }
        if let Some(as_built) = &mut b.as_built {
            as_built.add_outer_faces(w, d);
        }
        b
    }

    /// Structure exactly as planned.
    fn structure(&mut self, shape: Shape, material: Material) {
        self.block(&shape);
        self.plan.append(&shape.to_mesh());
        self.parts.push(Part { shape, surface: Surface::Planned, material });
    }

    /// Marks a shape's footprint as taken if it stands where clutter would (not floor or ceiling).
    fn block(&mut self, shape: &Shape) {
        let (z0, z1) = shape.z_range_m();
        if z0 < ROBOT_HEIGHT_M && z1 > 0.05 {
            self.taken.push(bounding_rect(&shape.footprint()));
        }
    }

    /// An interior wall from `a` to `b` (axis-aligned), with doorways `(offset from a, width)`.
    /// Some walls are built a few centimetres off the plan, as real ones are.
    fn wall(&mut self, a: [f64; 2], b: [f64; 2], doors: &[(f64, f64)], shift_probability: f64) {
        let along_x = (a[1] - b[1]).abs() < 1e-9;
        let (start, end) = if along_x { (a[0].min(b[0]), a[0].max(b[0])) } else { (a[1].min(b[1]), a[1].max(b[1])) };
        let line = if along_x { a[1] } else { a[0] };
        let shift_m: f64 = if self.rng.random_bool(shift_probability) {
            let magnitude: f64 = self.rng.random_range(0.01..0.04);
            if self.rng.random_bool(0.5) { magnitude } else { -magnitude }
        } else {
            0.0
        };
        let (extra_shift_m, yaw) = self.as_built.as_mut().map_or((0.0, 0.0), |a| a.displacement());
        let shift_m = shift_m + extra_shift_m;
        if shift_m != 0.0 {
            self.stats.shifted_walls += 1;
            self.stats.max_wall_shift_m = self.stats.max_wall_shift_m.max(shift_m.abs());
        }
        let mut doors: Vec<(f64, f64)> = doors.to_vec();
        doors.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut pieces: Vec<(f64, f64, f64, f64)> = Vec::new(); // (from, to, z0, z1)
        let mut cursor = start;
        for (offset, width) in doors {
            let door_start = start + offset;
            let door_end = door_start + width;
            if door_start > cursor {
                pieces.push((cursor, door_start, 0.0, self.ceiling_m));
            }
            pieces.push((door_start, door_end, DOOR_HEIGHT_M, self.ceiling_m));
            if let Some(as_built) = &mut self.as_built
                && let Some(leaf) = as_built.door_leaf(along_x, line + shift_m, door_start, width)
            {
                self.block(&leaf.shape);
                self.parts.push(leaf);
            }
            let clear = 1.2;
            self.keep_clear.push(if along_x {
                [door_start, line - clear, door_end, line + clear]
            } else {
                [line - clear, door_start, line + clear, door_end]
            });
            cursor = door_end;
        }
        if end > cursor {
            pieces.push((cursor, end, 0.0, self.ceiling_m));
        }
        let h = WALL_T / 2.0;
        let wall = self.palette.wall;
        let middle = (start + end) / 2.0;
        for (from, to, z0, z1) in pieces {
            let planned = if along_x {
                Shape::aabb([from, line - h, z0], [to, line + h, z1])
            } else {
                Shape::aabb([line - h, from, z0], [line + h, to, z1])
            };
            let built = if yaw != 0.0 {
                // Turned about the wall's middle: every piece stays on one straight line.
                let (s, c) = yaw.sin_cos();
                let along = (from + to) / 2.0 - middle;
                let (dx, dy) = if along_x { (along * c, along * s) } else { (-along * s, along * c) };
                let (cx, cy) =
                    if along_x { (middle + dx, line + shift_m + dy) } else { (line + shift_m + dx, middle + dy) };
                let size = if along_x { [to - from, WALL_T, z1 - z0] } else { [WALL_T, to - from, z1 - z0] };
                Shape::standing_box([cx, cy], size, z0, yaw)
            } else if along_x {
                Shape::aabb([from, line - h + shift_m, z0], [to, line + h + shift_m, z1])
            } else {
                Shape::aabb([line - h + shift_m, from, z0], [line + h + shift_m, to, z1])
            };
            self.block(&built);
            self.plan.append(&planned.to_mesh());
            let full_height = z0 == 0.0;
            let material = match &mut self.as_built {
                Some(as_built) if full_height => {
                    as_built.add_wall_piece(self.parts.len(), along_x, line + shift_m, from, to);
                    as_built.wall_material(wall)
                }
                _ => wall,
            };
            self.parts.push(Part { shape: built, surface: Surface::Planned, material });
        }
    }

    fn pillar(&mut self, center: [f64; 2], size_m: f64) {
        let h = size_m / 2.0;
        let pillar = self.palette.pillar;
        self.structure(
            Shape::aabb([center[0] - h, center[1] - h, 0.0], [center[0] + h, center[1] + h, self.ceiling_m]),
            pillar,
        );
    }

    /// Places an object if its footprint is free; returns whether it was placed.
    fn try_place(&mut self, object: Object, placed: Placed) -> bool {
        let rects: Vec<Rect> = object
            .iter()
            .filter(|(shape, _)| shape.z_range_m().0 < ROBOT_HEIGHT_M)
            .map(|(shape, _)| bounding_rect(&shape.footprint()))
            .collect();
        let margin = if placed == Placed::AgainstWall { 0.0 } else { 0.05 };
        let blocked = rects.iter().any(|r| {
            self.taken.iter().any(|t| overlaps(r, t, margin)) || self.keep_clear.iter().any(|k| overlaps(r, k, 0.0))
        });
        if blocked || object.is_empty() {
            return false;
        }
        if let Some(placement) = &mut self.placement
            && !placement.try_take(&object)
        {
            return false;
        }
        self.taken.extend(rects);
        for (shape, material) in object {
            let shape = if self.floor_m == 0.0 { shape } else { shape.lifted(self.floor_m) };
            self.parts.push(Part { shape, surface: Surface::Unplanned, material });
        }
        match placed {
            Placed::Clutter => self.stats.clutter_objects += 1,
            Placed::Partition => self.stats.unplanned_partitions += 1,
            Placed::Column => self.stats.as_built.unplanned_columns += 1,
            Placed::AgainstWall => self.stats.as_built.wall_furniture += 1,
        }
        true
    }

    /// Tries up to `attempts` random positions in `area` for objects made by `make`.
    fn scatter(&mut self, area: Rect, count: usize, attempts: usize, make: MakeObject) {
        self.scatter_with(area, count, attempts, make, false);
    }

    /// [`Builder::scatter`]; `aligned` turns objects to the nearest axis (cars in a garage).
    fn scatter_with(&mut self, area: Rect, count: usize, attempts: usize, make: MakeObject, aligned: bool) {
        let mut placed = 0;
        for _ in 0..attempts {
            if placed == count {
                break;
            }
            let x = self.rng.random_range(area[0]..area[2]);
            let y = self.rng.random_range(area[1]..area[3]);
            let mut yaw = self.rng.random_range(0.0..std::f64::consts::TAU);
            if aligned {
                let quarter = std::f64::consts::FRAC_PI_2;
                yaw = (yaw / quarter).round() * quarter + self.rng.random_range(-0.05..0.05);
            }
            let object = make(self, [x, y], yaw);
            if self.try_place(object, Placed::Clutter) {
                placed += 1;
            }
        }
    }

    fn clutter_material(&mut self) -> Material {
        *self.palette.clutter.choose(&mut self.rng).expect("invariant: palettes have clutter materials")
    }

    fn finish(self, style: Style, min_xy: [f64; 2], max_xy: [f64; 2], lamp_spacing_m: f64) -> Building {
        let mut lamps = Vec::new();
        let nx = ((max_xy[0] - min_xy[0]) / lamp_spacing_m).round().max(1.0) as usize;
        let ny = ((max_xy[1] - min_xy[1]) / lamp_spacing_m).round().max(1.0) as usize;
        for i in 0..nx {
            for j in 0..ny {
                let x = min_xy[0] + (i as f64 + 0.5) * (max_xy[0] - min_xy[0]) / nx as f64;
                let y = min_xy[1] + (j as f64 + 0.5) * (max_xy[1] - min_xy[1]) / ny as f64;
                lamps.push(Point3::new(x, y, self.floor_m + self.ceiling_m - 0.05));
            }
        }
        Building {
            style,
            plan: self.plan,
            parts: self.parts,
            min_xy,
            max_xy,
            floor_m: self.floor_m,
            interior: None,
            lamps,
            stats: self.stats,
        }
    }
}

// ---- clutter objects -------------------------------------------------------------------------

fn yawed(center: [f64; 2], yaw: f64, local: [f64; 2]) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [center[0] + c * local[0] - s * local[1], center[1] + s * local[0] + c * local[1]]
}

fn car(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let body = b.clutter_material();
    let dark = Material::new([0.05, 0.05, 0.06], crate::style::Texture::Plain { noise: 0.01 });
    let glass = Material::new([0.12, 0.16, 0.2], crate::style::Texture::Plain { noise: 0.01 });
    let mut object = vec![
        (Shape::standing_box(center, [4.3, 1.8, 0.75], 0.3, yaw), body),
        (Shape::standing_box(yawed(center, yaw, [-0.3, 0.0]), [2.3, 1.6, 0.5], 1.05, yaw), glass),
    ];
    for (lx, ly) in [(1.35, 0.8), (1.35, -0.8), (-1.35, 0.8), (-1.35, -0.8)] {
        object.push((Shape::standing_box(yawed(center, yaw, [lx, ly]), [0.65, 0.22, 0.62], 0.0, yaw), dark));
    }
    object
}

fn person(b: &mut Builder, center: [f64; 2], _yaw: f64) -> Object {
    let clothes = b.clutter_material();
    let skin = Material::new([0.75, 0.55, 0.42], crate::style::Texture::Plain { noise: 0.02 });
    let c = Point2::new(center[0], center[1]);
    vec![
        (Shape::Prism { center: c, radius_m: 0.2, z_min_m: 0.0, z_max_m: 1.45, sides: 10 }, clothes),
        (Shape::Prism { center: c, radius_m: 0.11, z_min_m: 1.45, z_max_m: 1.75, sides: 8 }, skin),
    ]
}

fn pile(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let material = b.clutter_material();
    let n = b.rng.random_range(3..7);
    (0..n)
        .map(|i| {
            let local = [b.rng.random_range(-0.6..0.6), b.rng.random_range(-0.6..0.6)];
            let size =
                Vector3::new(b.rng.random_range(0.3..1.0), b.rng.random_range(0.3..0.9), b.rng.random_range(0.15..0.5));
            let roll = b.rng.random_range(-0.3..0.3);
            let pitch = b.rng.random_range(-0.3..0.3);
            let xy = yawed(center, yaw, local);
            let z = size.z / 2.0 + 0.15 * i as f64;
            let shape = Shape::Box {
                map_from_box: Isometry3::from_parts(
                    Translation3::new(xy[0], xy[1], z),
                    UnitQuaternion::from_euler_angles(roll, pitch, yaw + b.rng.random_range(-0.5..0.5)),
                ),
                half_extents_m: size / 2.0,
            };
            (shape, material)
        })
        .collect()
}

fn scaffolding(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let steel = Material::new([0.55, 0.57, 0.6], crate::style::Texture::Plain { noise: 0.02 });
    let plank = b.clutter_material();
    let (len, depth, height) = (2.5, 0.8, b.ceiling_m - 0.4);
    let mut object = Vec::new();
    for (lx, ly) in
        [(len / 2.0, depth / 2.0), (len / 2.0, -depth / 2.0), (-len / 2.0, depth / 2.0), (-len / 2.0, -depth / 2.0)]
    {
        let xy = yawed(center, yaw, [lx, ly]);
        object.push((
            Shape::Prism { center: Point2::new(xy[0], xy[1]), radius_m: 0.04, z_min_m: 0.0, z_max_m: height, sides: 6 },
            steel,
        ));
    }
    for level in [0.9, 1.9] {
        if level + 0.05 < height {
            object.push((Shape::standing_box(center, [len, depth, 0.05], level, yaw), plank));
        }
    }
    object
}

fn barrel(b: &mut Builder, center: [f64; 2], _yaw: f64) -> Object {
    let material = b.clutter_material();
    vec![(
        Shape::Prism {
            center: Point2::new(center[0], center[1]),
            radius_m: 0.3,
            z_min_m: 0.0,
            z_max_m: 0.9,
            sides: 12,
        },
        material,
    )]
}

fn crate_stack(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let material = b.clutter_material();
    let levels = b.rng.random_range(1..4);
    (0..levels)
        .map(|i| (Shape::standing_box(center, [1.2, 0.8, 0.45], 0.45 * i as f64, yaw + 0.05 * i as f64), material))
        .collect()
}

fn desk_with_chair(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let top = b.clutter_material();
    let dark = Material::new([0.12, 0.12, 0.13], crate::style::Texture::Plain { noise: 0.02 });
    let mut object = vec![(Shape::standing_box(center, [1.4, 0.7, 0.04], 0.72, yaw), top)];
    for (lx, ly) in [(0.65, 0.3), (0.65, -0.3), (-0.65, 0.3), (-0.65, -0.3)] {
        object.push((Shape::standing_box(yawed(center, yaw, [lx, ly]), [0.05, 0.05, 0.72], 0.0, yaw), dark));
    }
    // A monitor on the desk, a chair in front of it.
    object.push((Shape::standing_box(yawed(center, yaw, [0.0, 0.2]), [0.55, 0.05, 0.35], 0.8, yaw), dark));
    let seat = yawed(center, yaw, [0.0, -0.65]);
    let chair = b.clutter_material();
    object.push((Shape::standing_box(seat, [0.48, 0.48, 0.08], 0.42, yaw), chair));
    object.push((Shape::standing_box(yawed(center, yaw, [0.0, -0.88]), [0.48, 0.06, 0.5], 0.5, yaw), chair));
    object.push((
        Shape::Prism { center: Point2::new(seat[0], seat[1]), radius_m: 0.05, z_min_m: 0.0, z_max_m: 0.42, sides: 6 },
        dark,
    ));
    object
}

fn shelf(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let material = b.clutter_material();
    let (len, depth, height) = (1.6, 0.4, 1.9);
    let mut object = Vec::new();
    for lx in [-len / 2.0, len / 2.0] {
        object.push((Shape::standing_box(yawed(center, yaw, [lx, 0.0]), [0.03, depth, height], 0.0, yaw), material));
    }
    for i in 0..5 {
        object.push((Shape::standing_box(center, [len, depth, 0.03], 0.05 + i as f64 * 0.45, yaw), material));
    }
    // Things on the shelves.
    let goods = b.clutter_material();
    for i in 0..4 {
        let lx = b.rng.random_range(-0.5..0.5);
        object.push((
            Shape::standing_box(yawed(center, yaw, [lx, 0.0]), [0.5, 0.3, 0.3], 0.08 + i as f64 * 0.45, yaw),
            goods,
        ));
    }
    object
}

fn cabinet(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let material = b.clutter_material();
    let height = b.rng.random_range(0.7..1.4);
    vec![(Shape::standing_box(center, [0.8, 0.5, height], 0.0, yaw), material)]
}

fn plant(b: &mut Builder, center: [f64; 2], _yaw: f64) -> Object {
    let pot = b.clutter_material();
    let leaves = Material::new([0.15, 0.4, 0.12], crate::style::Texture::Concrete { blotch: 0.3 });
    let c = Point2::new(center[0], center[1]);
    vec![
        (Shape::Prism { center: c, radius_m: 0.2, z_min_m: 0.0, z_max_m: 0.4, sides: 8 }, pot),
        (Shape::Prism { center: c, radius_m: 0.35, z_min_m: 0.4, z_max_m: 1.3, sides: 7 }, leaves),
    ]
}

fn sofa(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let material = b.clutter_material();
    vec![
        (Shape::standing_box(center, [1.9, 0.85, 0.45], 0.0, yaw), material),
        (Shape::standing_box(yawed(center, yaw, [0.0, -0.35]), [1.9, 0.2, 0.4], 0.45, yaw), material),
    ]
}

fn bed(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let frame = b.clutter_material();
    let sheet = b.clutter_material();
    vec![
        (Shape::standing_box(center, [2.0, 1.4, 0.35], 0.0, yaw), frame),
        (Shape::standing_box(center, [1.9, 1.3, 0.15], 0.35, yaw), sheet),
        (Shape::standing_box(yawed(center, yaw, [-1.0, 0.0]), [0.08, 1.4, 0.9], 0.0, yaw), frame),
    ]
}

fn table_with_chairs(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    let wood = b.clutter_material();
    let mut object = vec![(Shape::standing_box(center, [1.2, 0.8, 0.05], 0.72, yaw), wood)];
    for (lx, ly) in [(0.55, 0.35), (0.55, -0.35), (-0.55, 0.35), (-0.55, -0.35)] {
        object.push((Shape::standing_box(yawed(center, yaw, [lx, ly]), [0.06, 0.06, 0.72], 0.0, yaw), wood));
    }
    for ly in [-0.75, 0.75] {
        let seat = yawed(center, yaw, [0.0, ly]);
        object.push((Shape::standing_box(seat, [0.45, 0.45, 0.45], 0.0, yaw), wood));
    }
    object
}

fn partition(b: &mut Builder, center: [f64; 2], yaw: f64) -> Object {
    // A temporary wall the plan does not have: plywood, 2.2 m high, 2.5 to 4 m long.
    let material = Material::new([0.7, 0.55, 0.35], crate::style::Texture::Wood { rings_per_m: 6.0 });
    let len = b.rng.random_range(2.5..4.0);
    let yaw = (yaw / std::f64::consts::FRAC_PI_2).round() * std::f64::consts::FRAC_PI_2;
    vec![(Shape::standing_box(center, [len, 0.08, 2.2], 0.0, yaw), material)]
}

// ---- styles ----------------------------------------------------------------------------------

/// Generates a building of the given style; the same seed gives the same building.
pub fn generate(style: Style, rng: ChaCha8Rng) -> Building {
    generate_as_built(style, rng, None)
}

/// [`generate`] with the realism effects on structure (`None`: the building as planned, within
/// a few centimetres). The effects draw from their own stream, so the plan is that of
/// [`generate`] with the same seed; clutter may stand elsewhere (walls moved, doors in the way,
/// clutter colours added).
pub fn generate_as_built(style: Style, rng: ChaCha8Rng, as_built: Option<AsBuilt>) -> Building {
    match style {
        Style::Garage => garage(rng, as_built),
        Style::Construction => construction(rng, as_built),
        Style::Office => office(rng, as_built),
        Style::Source => source(rng, as_built),
    }
}

fn add_partition(b: &mut Builder, area: Rect) {
    for _ in 0..200 {
        let x = b.rng.random_range(area[0]..area[2]);
        let y = b.rng.random_range(area[1]..area[3]);
        let yaw = b.rng.random_range(0.0..std::f64::consts::TAU);
        let object = partition(b, [x, y], yaw);
        if b.try_place(object, Placed::Partition) {
            return;
        }
    }
}

/// A dimension drawn around `nominal_m`, rounded to half metres as architects do.
fn dimension(rng: &mut ChaCha8Rng, nominal_m: f64, spread: f64) -> f64 {
    (nominal_m * rng.random_range(1.0 - spread..1.0 + spread) * 2.0).round() / 2.0
}

fn garage(mut rng: ChaCha8Rng, as_built: Option<AsBuilt>) -> Building {
    let (w, d, h) = (dimension(&mut rng, 30.0, 0.12), dimension(&mut rng, 20.0, 0.1), 2.8);
    let mut b = Builder::new(Style::Garage, rng, [w, d], h, as_built);
    // Pillars on two rows; the drive lanes between rows stay clear.
    let rows = [d / 3.0, 2.0 * d / 3.0];
    for y in rows {
        let mut x = 5.0;
        while x < w - 2.0 {
            b.pillar([x, y], 0.5);
            x += 7.5;
        }
    }
    b.keep_clear.push([1.5, 5.0, w - 1.5, 6.2]);
    b.keep_clear.push([1.5, d - 6.2, w - 1.5, d - 5.0]);
    b.keep_clear.push([1.5, d / 2.0 - 0.6, w - 1.5, d / 2.0 + 0.6]);
    // Parked cars, nose to the wall or to the pillar line; under half the bays are taken.
    let bay_rows = [
        (2.4, std::f64::consts::FRAC_PI_2),
        (d - 2.4, std::f64::consts::FRAC_PI_2),
        (rows[0] + 2.4, std::f64::consts::FRAC_PI_2),
        (rows[1] - 2.4, std::f64::consts::FRAC_PI_2),
    ];
    for (y, yaw) in bay_rows {
        let mut x = 2.0;
        while x < w - 1.5 {
            if b.rng.random_bool(0.45) {
                let jitter = [b.rng.random_range(-0.15..0.15), b.rng.random_range(-0.2..0.2)];
                let yaw = yaw + b.rng.random_range(-0.05..0.05);
                let object = car(&mut b, [x + jitter[0], y + jitter[1]], yaw);
                b.try_place(object, Placed::Clutter);
            }
            x += 2.6;
        }
    }
    let interior = [0.6, 0.6, w - 0.6, d - 0.6];
    b.scatter(interior, 3, 200, person);
    b.scatter(interior, 3, 200, barrel);
    add_partition(&mut b, interior);
    as_built::finish_as_built(&mut b, interior);
    let spacing = b.palette.lighting.lamp_spacing_m;
    b.finish(Style::Garage, [0.0, 0.0], [w, d], spacing)
}

fn construction(mut rng: ChaCha8Rng, as_built: Option<AsBuilt>) -> Building {
    let (w, d, h) = (dimension(&mut rng, 22.0, 0.1), dimension(&mut rng, 16.0, 0.1), 3.0);
    let mut b = Builder::new(Style::Construction, rng, [w, d], h, as_built);
    // A 3 x 2 grid of rooms with wide openings.
    let xs = [w / 3.0, 2.0 * w / 3.0];
    for x in xs {
        let door = b.rng.random_range(1.0..d / 2.0 - 2.5);
        let door2 = b.rng.random_range(d / 2.0 + 0.5..d - 2.5) - 0.0;
        b.wall([x, 0.0], [x, d], &[(door, 1.4), (door2, 1.4)], 0.4);
    }
    for i in 0..3 {
        let (x0, x1) = (i as f64 * w / 3.0 + WALL_T / 2.0, (i + 1) as f64 * w / 3.0 - WALL_T / 2.0);
        let door = b.rng.random_range(0.8..(x1 - x0) - 2.2);
        b.wall([x0, d / 2.0], [x1, d / 2.0], &[(door, 1.4)], 0.4);
    }
    b.pillar([w / 6.0, d / 4.0], 0.45);
    b.pillar([5.0 * w / 6.0, 3.0 * d / 4.0], 0.45);
    let interior = [0.5, 0.5, w - 0.5, d - 0.5];
    add_partition(&mut b, interior);
    b.scatter(interior, 10, 400, pile);
    b.scatter(interior, 5, 300, scaffolding);
    b.scatter(interior, 8, 300, crate_stack);
    b.scatter(interior, 8, 300, barrel);
    b.scatter(interior, 6, 300, person);
    b.scatter(interior, 4, 300, cabinet);
    as_built::finish_as_built(&mut b, interior);
    let spacing = b.palette.lighting.lamp_spacing_m;
    b.finish(Style::Construction, [0.0, 0.0], [w, d], spacing)
}

fn office(mut rng: ChaCha8Rng, as_built: Option<AsBuilt>) -> Building {
    let (w, d, h) = (dimension(&mut rng, 24.0, 0.1), 14.0, 2.7);
    let mut b = Builder::new(Style::Office, rng, [w, d], h, as_built);
    let (corridor_lo, corridor_hi) = (6.0, 8.0);
    let rooms = (w / 4.0).round() as usize;
    let room_w = w / rooms as f64;
    // Corridor walls, one door per room.
    for y in [corridor_lo, corridor_hi] {
        let doors: Vec<(f64, f64)> =
            (0..rooms).map(|i| (i as f64 * room_w + b.rng.random_range(0.6..room_w - 1.6), 1.0)).collect();
        b.wall([0.0, y], [w, y], &doors, 0.3);
    }
    // Walls between rooms.
    for i in 1..rooms {
        let x = i as f64 * room_w;
        b.wall([x, 0.0], [x, corridor_lo - WALL_T / 2.0], &[], 0.3);
        b.wall([x, corridor_hi + WALL_T / 2.0], [x, d], &[], 0.3);
    }
    b.keep_clear.push([0.5, corridor_lo + 0.6, w - 0.5, corridor_hi - 0.6]);
    for i in 0..rooms {
        for (y0, y1) in [(0.0, corridor_lo), (corridor_hi, d)] {
            let area = [i as f64 * room_w + 0.6, y0 + 0.6, (i + 1) as f64 * room_w - 0.6, y1 - 0.6];
            let desks = b.rng.random_range(2..4);
            b.scatter(area, desks, 80, desk_with_chair);
            b.scatter(area, 2, 60, shelf);
            b.scatter(area, 2, 40, cabinet);
            b.scatter(area, 1, 30, plant);
            b.scatter(area, 2, 30, crate_stack);
            if b.rng.random_bool(0.4) {
                b.scatter(area, 1, 30, person);
            }
        }
    }
    let corridor = [0.5, corridor_lo + 0.3, w - 0.5, corridor_hi - 0.3];
    b.scatter(corridor, 4, 100, plant);
    b.scatter(corridor, 4, 100, cabinet);
    b.scatter(corridor, 3, 100, person);
    add_partition(&mut b, [0.5, 0.5, w - 0.5, corridor_lo - 0.5]);
    as_built::finish_as_built(&mut b, [0.5, 0.5, w - 0.5, d - 0.5]);
    let spacing = b.palette.lighting.lamp_spacing_m;
    b.finish(Style::Office, [0.0, 0.0], [w, d], spacing)
}

fn source(rng: ChaCha8Rng, as_built: Option<AsBuilt>) -> Building {
    let (w, d, h) = (16.0, 12.0, 2.6);
    let mut b = Builder::new(Style::Source, rng, [w, d], h, as_built);
    let (cols, rows) = (4usize, 3usize);
    let (room_w, room_d) = (w / cols as f64, d / rows as f64);
    // Every wall between two rooms has a door, so the whole flat is connected.
    for i in 1..cols {
        let x = i as f64 * room_w;
        for j in 0..rows {
            let door = b.rng.random_range(0.5..room_d - 1.5);
            b.wall([x, j as f64 * room_d], [x, (j + 1) as f64 * room_d], &[(door, 1.0)], 0.0);
        }
    }
    for j in 1..rows {
        let y = j as f64 * room_d;
        for i in 0..cols {
            let door = b.rng.random_range(0.5..room_w - 1.5);
            b.wall(
                [i as f64 * room_w + WALL_T / 2.0, y],
                [(i + 1) as f64 * room_w - WALL_T / 2.0, y],
                &[(door, 1.0)],
                0.0,
            );
        }
    }
    let makers: [MakeObject; 6] = [sofa, bed, table_with_chairs, shelf, cabinet, plant];
    for i in 0..cols {
        for j in 0..rows {
            let area = [
                i as f64 * room_w + 0.5,
                j as f64 * room_d + 0.5,
                (i + 1) as f64 * room_w - 0.5,
                (j + 1) as f64 * room_d - 0.5,
            ];
            let count = b.rng.random_range(2..5);
            for _ in 0..count {
                let make = *makers.choose(&mut b.rng).expect("invariant: non-empty");
                b.scatter(area, 1, 30, make);
            }
        }
    }
    as_built::finish_as_built(&mut b, [0.5, 0.5, w - 0.5, d - 0.5]);
    let spacing = b.palette.lighting.lamp_spacing_m;
    b.finish(Style::Source, [0.0, 0.0], [w, d], spacing)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_same_seed_gives_the_same_building() {
        for style in Style::ALL {
            let a = generate(style, ChaCha8Rng::seed_from_u64(7));
            let b = generate(style, ChaCha8Rng::seed_from_u64(7));
            assert_eq!(a.stats, b.stats);
            assert_eq!(a.plan, b.plan);
            let c = generate(style, ChaCha8Rng::seed_from_u64(8));
            assert_ne!(a.plan_mesh().vertices_m, c.plan_mesh().vertices_m, "{style}: seed has no effect");
        }
    }

    #[test]
    fn every_style_has_clutter_an_unplanned_partition_and_a_plan_without_them() {
        for style in Style::ALL {
            let building = generate(style, ChaCha8Rng::seed_from_u64(1));
            assert!(building.stats.clutter_objects >= 5, "{style}: {:?}", building.stats);
            let unplanned = building.parts.iter().filter(|p| p.surface == Surface::Unplanned).count();
            assert!(unplanned > building.stats.clutter_objects);
            let planned_triangles: usize = building
                .parts
                .iter()
                .filter(|p| p.surface == Surface::Planned)
                .map(|p| p.shape.to_mesh().triangles.len())
                .sum();
            assert_eq!(building.plan.triangles.len(), planned_triangles, "{style}: the plan is the planned structure");
            if style != Style::Source {
                assert_eq!(building.stats.unplanned_partitions, 1, "{style}");
            }
        }
    }

    #[test]
    fn garage_has_the_lightest_clutter() {
        let count = |style| generate(style, ChaCha8Rng::seed_from_u64(3)).stats;
        let garage = count(Style::Garage);
        let density = |s: BuildingStats| s.clutter_objects as f64 / (s.size_m[0] * s.size_m[1]);
        assert!(density(garage.clone()) < density(count(Style::Construction)));
        assert!(density(garage) < density(count(Style::Office)));
    }
}
