//! The realism effects on structure: a building as built, not as planned. Walls stand off their
//! planned line and turned, some were never built, doors stand open or closed, glass walls,
//! columns and partitions the plan lacks, furniture flush against walls, mirrors, and ducts,
//! cable trays and lamps under the ceiling. All of it draws from its own random stream.

use super::{Builder, DOOR_HEIGHT_M, Object, Part, Placed, Rect, Surface, WALL_T};
use crate::realism::{GlassEffects, StructureEffects};
use crate::shapes::Shape;
use crate::style::{Material, Optics, Palette, Texture};
use nalgebra::Point2;
use rand::Rng;
use rand::seq::IndexedRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// What the effects added to a building, for world.json and the tests.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AsBuiltStats {
    pub missing_walls: usize,
    pub glass_walls: usize,
    pub closed_doors: usize,
    pub open_doors: usize,
    pub unplanned_columns: usize,
    pub wall_furniture: usize,
    pub ceiling_objects: usize,
    pub mirrors: usize,
}

/// One face of a wall that looks into a room: where furniture and mirrors can stand.
#[derive(Debug, Clone, Copy)]
struct WallFace {
    along_x: bool,
    /// The face's coordinate across the wall (y for walls along x).
    face_m: f64,
    from_m: f64,
    to_m: f64,
    /// +1 when the room is on the side of larger coordinates.
    into_room: f64,
}

/// The realism effects on structure while a building is generated.
pub struct AsBuilt {
    structure: StructureEffects,
    glass: GlassEffects,
    detail: f32,
    rng: ChaCha8Rng,
    /// Full-height interior wall pieces (part indices): some are left unbuilt.
    wall_pieces: Vec<usize>,
    faces: Vec<WallFace>,
    stats: AsBuiltStats,
}

const GLASS: Material = Material {
    rgb: [0.55, 0.65, 0.7],
    texture: Texture::Plain { noise: 0.0 },
    reflectivity: 0.1,
    optics: Optics::Glass,
    detail: 0.0,
};
const MIRROR: Material = Material {
    rgb: [0.9, 0.9, 0.9],
    texture: Texture::Plain { noise: 0.0 },
    reflectivity: 0.9,
    optics: Optics::Mirror,
    detail: 0.0,
};
const DOOR: Material = Material::new([0.5, 0.36, 0.22], Texture::Wood { rings_per_m: 10.0 });
const DUCT: Material = Material::new([0.62, 0.63, 0.66], Texture::Plain { noise: 0.03 });
const TRAY: Material = Material::new([0.45, 0.45, 0.47], Texture::Plain { noise: 0.02 });
const LAMP: Material = Material::new([0.95, 0.95, 0.92], Texture::Plain { noise: 0.01 });

impl AsBuilt {
    pub fn new(structure: StructureEffects, glass: GlassEffects, detailed_textures: f64, rng: ChaCha8Rng) -> AsBuilt {
        AsBuilt {
            structure,
            glass,
            detail: detailed_textures as f32,
            rng,
            wall_pieces: Vec::new(),
            faces: Vec::new(),
            stats: AsBuiltStats::default(),
        }
    }

    /// Detailed textures: posters and stains on structure and clutter, and clutter in the
    /// colours of structure, so that colour alone no longer tells them apart.
    pub(super) fn restyle(&self, palette: &mut Palette) {
        if self.detail <= 0.0 {
            return;
        }
        for material in [&mut palette.wall, &mut palette.pillar] {
            material.detail = self.detail;
        }
        palette.floor.detail = self.detail / 2.0;
        for material in &mut palette.clutter {
            material.detail = self.detail;
        }
        let lookalikes = (3.0 * self.detail).round() as usize;
        let structure = [palette.wall, palette.pillar, palette.floor];
        for material in structure.iter().cycle().take(lookalikes) {
            let mut lookalike = *material;
            lookalike.rgb = lookalike.rgb.map(|c| (c * 0.92).min(1.0));
            lookalike.detail = self.detail;
            palette.clutter.push(lookalike);
        }
    }

    pub(super) fn add_outer_faces(&mut self, w: f64, d: f64) {
        let face = |along_x, face_m, to_m, into_room| WallFace { along_x, face_m, from_m: 0.0, to_m, into_room };
        self.faces.extend([
            face(true, 0.0, w, 1.0),
            face(true, d, w, -1.0),
            face(false, 0.0, d, 1.0),
            face(false, w, d, -1.0),
        ]);
    }

    /// This wall's extra shift off its planned line (metres) and turn (radians).
    pub(super) fn displacement(&mut self) -> (f64, f64) {
        let s = &self.structure;
        if s.wall_shift_max_m <= 0.0 || !self.rng.random_bool(s.wall_shift_share) {
            return (0.0, 0.0);
        }
        let shift = self.rng.random_range(-s.wall_shift_max_m..=s.wall_shift_max_m);
        let max_yaw = s.wall_rotation_max_deg.to_radians();
        let yaw = if max_yaw > 0.0 { self.rng.random_range(-max_yaw..=max_yaw) } else { 0.0 };
        (shift, yaw)
    }

    /// A door in a doorway: closed (in the doorway), open (turned into the room) or none.
    pub(super) fn door_leaf(&mut self, along_x: bool, line_m: f64, door_start_m: f64, width_m: f64) -> Option<Part> {
        let s = &self.structure;
        let height = DOOR_HEIGHT_M - 0.01;
        let shape = if self.rng.random_bool(s.closed_door_share) {
            self.stats.closed_doors += 1;
            let mid = door_start_m + width_m / 2.0;
            let (center, size) = if along_x {
                ([mid, line_m], [width_m, 0.04, height])
            } else {
                ([line_m, mid], [0.04, width_m, height])
            };
            Shape::standing_box(center, size, 0.0, 0.0)
        } else if self.rng.random_bool(s.open_door_share) {
            self.stats.open_doors += 1;
            let side = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let out = line_m + side * (WALL_T / 2.0 + width_m / 2.0);
            let hinge = door_start_m + 0.03;
            let (center, size) =
                if along_x { ([hinge, out], [0.04, width_m, height]) } else { ([out, hinge], [width_m, 0.04, height]) };
            Shape::standing_box(center, size, 0.0, 0.0)
        } else {
            return None;
        };
        Some(Part { shape, surface: Surface::Unplanned, material: DOOR })
    }

    /// Records a full-height interior wall piece (its part index and both faces).
    pub(super) fn add_wall_piece(&mut self, part: usize, along_x: bool, line_m: f64, from_m: f64, to_m: f64) {
        self.wall_pieces.push(part);
        for side in [-1.0, 1.0] {
            self.faces.push(WallFace { along_x, face_m: line_m + side * WALL_T / 2.0, from_m, to_m, into_room: side });
        }
    }

    /// The material of the next full-height wall piece: glass for some.
    pub(super) fn wall_material(&mut self, wall: Material) -> Material {
        if self.glass.glass_wall_share > 0.0 && self.rng.random_bool(self.glass.glass_wall_share) {
            self.stats.glass_walls += 1;
            return GLASS;
        }
        wall
    }

    /// A random spot on a wall face with at least `length_m` of room: (face, position along it).
    fn spot_on_face(&mut self, length_m: f64) -> Option<(WallFace, f64)> {
        let fitting: Vec<WallFace> =
            self.faces.iter().filter(|f| f.to_m - f.from_m > length_m + 0.4).copied().collect();
        let face = *fitting.choose(&mut self.rng)?;
        let half = length_m / 2.0 + 0.2;
        Some((face, self.rng.random_range(face.from_m + half..face.to_m - half)))
    }
}

/// The centre of a box of `depth_m` standing flush against `face` at `along_m`, and its yaw.
fn against(face: &WallFace, along_m: f64, depth_m: f64) -> ([f64; 2], f64) {
    let across = face.face_m + face.into_room * (depth_m / 2.0 + 0.01);
    if face.along_x { ([along_m, across], 0.0) } else { ([across, along_m], std::f64::consts::FRAC_PI_2) }
}

/// The effects that come once the rooms and clutter stand: walls left unbuilt, partitions,
/// columns, mirrors, furniture against walls and ceiling clutter. Nothing without effects.
pub(super) fn finish_as_built(b: &mut Builder, interior: Rect) {
    let Some(mut fx) = b.as_built.take() else { return };
    let area_m2 = (interior[2] - interior[0]) * (interior[3] - interior[1]);
    for _ in 0..fx.structure.extra_partitions {
        super::add_partition(b, interior);
    }
    for _ in 0..fx.structure.unplanned_columns {
        for _ in 0..100 {
            let x = fx.rng.random_range(interior[0]..interior[2]);
            let y = fx.rng.random_range(interior[1]..interior[3]);
            let size = fx.rng.random_range(0.35..0.55);
            let column: Object =
                vec![(Shape::standing_box([x, y], [size, size, b.ceiling_m], 0.0, 0.0), b.palette.pillar)];
            if b.try_place(column, Placed::Column) {
                break;
            }
        }
    }
    for _ in 0..fx.glass.mirrors {
        let width = fx.rng.random_range(0.8..1.4);
        let Some((face, along)) = fx.spot_on_face(width) else { break };
        let (center, yaw) = against(&face, along, 0.02);
        let shape = Shape::standing_box(center, [width, 0.02, 1.3], 0.55, yaw);
        b.block(&shape);
        b.parts.push(Part { shape, surface: Surface::Unplanned, material: MIRROR });
        fx.stats.mirrors += 1;
    }
    let furniture = (fx.structure.wall_furniture_per_100m2 * area_m2 / 100.0).round() as usize;
    let mut placed = 0;
    for _ in 0..furniture * 20 {
        if placed == furniture {
            break;
        }
        // Half are shelves reaching the ceiling, half cabinets.
        let tall = fx.rng.random_bool(0.5);
        let (length, depth, height) = if tall {
            (fx.rng.random_range(1.0..2.0), 0.4, b.ceiling_m - 0.02)
        } else {
            (fx.rng.random_range(0.6..1.6), 0.5, fx.rng.random_range(0.7..1.3))
        };
        let Some((face, along)) = fx.spot_on_face(length) else { break };
        let (center, yaw) = against(&face, along, depth);
        let material = *b.palette.clutter.choose(&mut fx.rng).expect("invariant: palettes have clutter materials");
        let object: Object = vec![(Shape::standing_box(center, [length, depth, height], 0.0, yaw), material)];
        if b.try_place(object, Placed::AgainstWall) {
            placed += 1;
        }
    }
    let ceiling_objects = (fx.structure.ceiling_clutter_per_100m2 * area_m2 / 100.0).round() as usize;
    for _ in 0..ceiling_objects {
        let along_x = fx.rng.random_bool(0.5);
        let (lo, hi) = if along_x { (interior[0], interior[2]) } else { (interior[1], interior[3]) };
        let (across_lo, across_hi) = if along_x { (interior[1], interior[3]) } else { (interior[0], interior[2]) };
        let length = fx.rng.random_range(2.0..8.0f64).min(hi - lo);
        let start = fx.rng.random_range(lo..=hi - length);
        let across = fx.rng.random_range(across_lo..across_hi);
        let mid = start + length / 2.0;
        let center = if along_x { [mid, across] } else { [across, mid] };
        let yaw = if along_x { 0.0 } else { std::f64::consts::FRAC_PI_2 };
        let top = b.ceiling_m;
        let mut object: Vec<(Shape, Material)> = match fx.rng.random_range(0..3) {
            0 => vec![(Shape::standing_box(center, [length, 0.5, 0.35], top - 0.4, yaw), DUCT)],
            1 => vec![(Shape::standing_box(center, [length, 0.3, 0.06], top - 0.45, yaw), TRAY)],
            _ => vec![(Shape::standing_box(center, [1.2, 0.25, 0.08], top - 0.55, yaw), LAMP)],
        };
        // Hangers from the ceiling down to trays and lamps.
        if object[0].0.z_range_m().1 < top - 0.1 {
            let (_, z_top) = object[0].0.z_range_m();
            let hanger = Shape::Prism {
                center: Point2::new(center[0], center[1]),
                radius_m: 0.01,
                z_min_m: z_top,
                z_max_m: top,
                sides: 4,
            };
            object.push((hanger, TRAY));
        }
        for (shape, material) in object {
            let shape = if b.floor_m == 0.0 { shape } else { shape.lifted(b.floor_m) };
            b.parts.push(Part { shape, surface: Surface::Unplanned, material });
        }
        fx.stats.ceiling_objects += 1;
    }
    // Walls never built: last, so every index recorded above is still valid.
    let mut missing: Vec<usize> = Vec::new();
    for _ in 0..fx.structure.missing_walls {
        let candidates: Vec<usize> = fx.wall_pieces.iter().copied().filter(|p| !missing.contains(p)).collect();
        let Some(&piece) = candidates.choose(&mut fx.rng) else { break };
        missing.push(piece);
    }
    fx.stats.missing_walls = missing.len();
    let mut index = 0;
    b.parts.retain(|_| {
        index += 1;
        !missing.contains(&(index - 1))
    });
    b.stats.as_built = AsBuiltStats {
        unplanned_columns: b.stats.as_built.unplanned_columns,
        wall_furniture: b.stats.as_built.wall_furniture,
        ..fx.stats.clone()
    };
}
