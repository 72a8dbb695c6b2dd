//! Sensors by ray casting against the built world: camera images with ground-truth labels, and
//! LiDAR scans. Both use the same BVH, so images and scans agree.

use crate::building::{Building, Surface};
use crate::realism::{GlassEffects, LidarEffects};
use crate::rig::LidarConfig;
use crate::style::{Lighting, Material, Optics, palette};
use crate::texture::{albedo, gaussian, hash64, irradiance, unit};
use nalgebra::{Isometry3, Point2, Point3, Vector3};
use planloc_mesh::{MeshError, MeshIndex};
use planloc_protocol::{LabelMask, PinholeCamera};
use rayon::prelude::*;

/// The built world, ready for ray casting.
pub struct Scene {
    index: MeshIndex,
    part_of_triangle: Vec<u32>,
    parts: Vec<(Surface, Material)>,
    lamps: Vec<Point3<f64>>,
    lighting: Lighting,
}

/// Lamp power such that the floor in the middle of the building gets an irradiance of 1 (ambient
/// included): buildings with many lamps are not brighter, they are more even.
fn normalised_lighting(building: &Building) -> Lighting {
    let mut lighting = palette(building.style).lighting;
    let center = Point3::new(
        (building.min_xy[0] + building.max_xy[0]) / 2.0,
        (building.min_xy[1] + building.max_xy[1]) / 2.0,
        building.floor_m,
    );
    let unlit = Lighting { ambient: 0.0, lamp_power: 1.0, ..lighting };
    let reference = irradiance(&unlit, &building.lamps, &center, &Vector3::z());
    if reference > 1e-9 {
        lighting.lamp_power = lighting.lamp_power * (1.0 - lighting.ambient) / reference as f32;
    }
    lighting
}

/// The unit ray of every pixel in the camera frame, row-major.
pub fn camera_rays(camera: &PinholeCamera) -> Vec<Vector3<f64>> {
    let (width, height) = (camera.width as usize, camera.height as usize);
    (0..width * height).map(|i| camera.ray((i % width) as f64, (i / width) as f64)).collect()
}

/// One rendered camera image.
pub struct CameraImage {
    pub width: u32,
    pub height: u32,
    /// Row-major RGB, 8 bits a channel.
    pub rgb: Vec<u8>,
    /// 0 where the ray hit planned structure, 1 where it hit clutter or unplanned structure,
    /// 255 where it hit nothing.
    pub labels: LabelMask,
}

/// One LiDAR return in the LiDAR frame, with what it hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarPoint {
    pub p_lidar: [f32; 3],
    pub intensity: f32,
    pub ring: u16,
    /// The ground-truth label of the surface hit (0 planned structure, 1 not: clutter, people,
    /// reflections and mixed returns).
    pub label: u8,
    /// When the beam fired, seconds after the sweep began (0 for a LiDAR that stands still).
    pub time_s: f32,
}

/// One beam's return before noise.
struct Beam {
    range_m: f64,
    /// Cosine between the beam and the surface normal.
    incidence: f64,
    label: u8,
    material: Material,
}

/// Each row averaged over a window of `blur_px` pixels (motion blur of a turning camera).
fn blur_rows(linear: &[[f64; 3]], width: usize, blur_px: f64) -> Vec<[f64; 3]> {
    let half = (blur_px / 2.0).round().max(1.0) as usize;
    let mut out = vec![[0.0; 3]; linear.len()];
    out.par_chunks_mut(width).zip(linear.par_chunks(width)).for_each(|(out_row, row)| {
        for (col, out) in out_row.iter_mut().enumerate() {
            let (lo, hi) = (col.saturating_sub(half), (col + half).min(width - 1));
            let mut sum = [0.0; 3];
            for px in &row[lo..=hi] {
                for c in 0..3 {
                    sum[c] += px[c];
                }
            }
            *out = sum.map(|v| v / (hi - lo + 1) as f64);
        }
    });
    out
}

/// A person walking through the scene, where they are in this frame: a vertical cylinder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Walker {
    pub center: Point2<f64>,
    pub radius_m: f64,
    pub z_min_m: f64,
    pub z_max_m: f64,
    pub material: Material,
}

/// What the camera sees besides the world: this frame's camera effects (the identity by
/// default) and the people in the scene.
#[derive(Debug, Clone, Copy)]
pub struct CameraFrame<'a> {
    /// Gain of this frame's auto-exposure.
    pub exposure: f64,
    /// Per-channel gain of the white balance.
    pub white_balance: [f64; 3],
    /// Brightness lost in the corners, as a fraction.
    pub vignetting: f64,
    /// Sensor noise as a multiple of the style's.
    pub noise_scale: f64,
    /// Horizontal motion blur, pixels.
    pub blur_px: f64,
    pub walkers: &'a [Walker],
}

impl Default for CameraFrame<'_> {
    fn default() -> Self {
        CameraFrame {
            exposure: 1.0,
            white_balance: [1.0; 3],
            vignetting: 0.0,
            noise_scale: 1.0,
            blur_px: 0.0,
            walkers: &[],
        }
    }
}

/// One LiDAR sweep: where it starts and ends (the robot moves during it), its effects and the
/// people in the scene.
#[derive(Debug, Clone, Copy)]
pub struct Sweep<'a> {
    pub map_from_lidar_start: Isometry3<f64>,
    /// Where the LiDAR is when the sweep ends; `None`: it stands still.
    pub map_from_lidar_end: Option<Isometry3<f64>>,
    pub effects: &'a LidarEffects,
    pub glass: &'a GlassEffects,
    pub walkers: &'a [Walker],
}

/// The first surface a ray meets, static or walking.
struct Hit {
    distance_m: f64,
    point: Point3<f64>,
    /// Pointing back towards the ray's origin.
    normal: Vector3<f64>,
    surface: Surface,
    material: Material,
}

/// Where a ray from outside meets a vertical cylinder, if within `max_m`.
fn ray_cylinder(origin: &Point3<f64>, direction: &Vector3<f64>, walker: &Walker, max_m: f64) -> Option<Hit> {
    let (ox, oy) = (origin.x - walker.center.x, origin.y - walker.center.y);
    let r2 = walker.radius_m * walker.radius_m;
    if ox * ox + oy * oy <= r2 {
        return None; // The sensor inside a person: they step aside.
    }
    let a = direction.x * direction.x + direction.y * direction.y;
    if a < 1e-12 {
        return None;
    }
    let b = ox * direction.x + oy * direction.y;
    let disc = b * b - a * (ox * ox + oy * oy - r2);
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    let point = origin + direction * t;
    if t <= 0.0 || t > max_m || point.z < walker.z_min_m || point.z > walker.z_max_m {
        return None;
    }
    let normal = Vector3::new(point.x - walker.center.x, point.y - walker.center.y, 0.0) / walker.radius_m;
    Some(Hit { distance_m: t, point, normal, surface: Surface::Unplanned, material: walker.material })
}

/// The mirror image of a direction in a surface.
fn reflect(direction: &Vector3<f64>, normal: &Vector3<f64>) -> Vector3<f64> {
    direction - normal * (2.0 * direction.dot(normal))
}

/// Bounces through glass and mirrors before a ray gives up.
const MAX_BOUNCES: usize = 4;
/// A glass pane returns a beam only this close to normal incidence (cosine).
const GLASS_RETURN_COS: f64 = 0.97;

impl Scene {
    pub fn new(building: &Building) -> Result<Scene, MeshError> {
        let (mesh, part_of_triangle) = building.world_mesh();
        Ok(Scene {
            index: MeshIndex::new(&mesh)?,
            part_of_triangle,
            parts: building.parts.iter().map(|p| (p.surface, p.material)).collect(),
            lamps: building.lamps.clone(),
            lighting: normalised_lighting(building),
        })
    }

    fn first_hit(&self, origin: &Point3<f64>, direction: &Vector3<f64>, max_m: f64, walkers: &[Walker]) -> Option<Hit> {
        let fixed = self.index.cast_ray(origin, direction, max_m).map(|hit| {
            let (surface, material) = self.parts[self.part_of_triangle[hit.triangle as usize] as usize];
            Hit { distance_m: hit.distance_m, point: hit.point, normal: hit.facing_normal(), surface, material }
        });
        let reach = fixed.as_ref().map_or(max_m, |h| h.distance_m);
        let walking = walkers
            .iter()
            .filter_map(|w| ray_cylinder(origin, direction, w, reach))
            .min_by(|a, b| a.distance_m.total_cmp(&b.distance_m));
        walking.or(fixed)
    }

    /// Linear colour and label seen along a ray, through glass and in mirrors.
    fn trace(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        walkers: &[Walker],
        bounces: usize,
    ) -> ([f64; 3], u8) {
        let lighting = &self.lighting;
        let Some(hit) = self.first_hit(origin, direction, 200.0, walkers) else { return ([0.0; 3], LabelMask::IGNORE) };
        let label = match hit.surface {
            Surface::Planned => LabelMask::BACKGROUND,
            Surface::Unplanned => LabelMask::FOREGROUND,
        };
        let base = albedo(&hit.material, &hit.point, &hit.normal);
        let light = irradiance(lighting, &self.lamps, &hit.point, &hit.normal);
        let mut colour = [0.0; 3];
        for c in 0..3 {
            colour[c] = base[c] * light * lighting.light_rgb[c] as f64;
        }
        if bounces >= MAX_BOUNCES {
            return (colour, label);
        }
        let onward = hit.point + direction * 1e-4;
        match hit.material.optics {
            Optics::Opaque => (colour, label),
            // What is behind the pane shows through (and is what a person would label).
            Optics::Glass => {
                let (behind, behind_label) = self.trace(&onward, direction, walkers, bounces + 1);
                let label = if behind_label == LabelMask::IGNORE { label } else { behind_label };
                (std::array::from_fn(|c| 0.85 * behind[c] + 0.15 * colour[c]), label)
            }
            // The room in the mirror; the mirror itself is not in the plan.
            Optics::Mirror => {
                let bounced = reflect(direction, &hit.normal);
                let (mirrored, _) = self.trace(&(hit.point + bounced * 1e-4), &bounced, walkers, bounces + 1);
                (std::array::from_fn(|c| 0.9 * mirrored[c] + 0.05 * colour[c]), label)
            }
        }
    }

    /// Renders one camera at `map_from_camera`; `noise_seed` makes the sensor noise repeatable.
    pub fn render(&self, camera: &PinholeCamera, map_from_camera: &Isometry3<f64>, noise_seed: u64) -> CameraImage {
        self.render_rays(camera, &camera_rays(camera), map_from_camera, noise_seed, &CameraFrame::default())
    }

    /// [`Scene::render`] with the camera's pixel rays computed once ([`camera_rays`]): undistorting
    /// every pixel is a good part of the cost of a frame.
    pub fn render_rays(
        &self,
        camera: &PinholeCamera,
        rays_camera: &[Vector3<f64>],
        map_from_camera: &Isometry3<f64>,
        noise_seed: u64,
        frame: &CameraFrame,
    ) -> CameraImage {
        let (width, height) = (camera.width as usize, camera.height as usize);
        assert_eq!(rays_camera.len(), width * height, "invariant: one ray per pixel");
        let origin = Point3::from(map_from_camera.translation.vector);
        let lighting = &self.lighting;
        let mut linear = vec![[0.0f64; 3]; width * height];
        let mut labels = vec![LabelMask::IGNORE; width * height];
        linear.par_chunks_mut(width).zip(labels.par_chunks_mut(width)).enumerate().for_each(
            |(row, (colour_row, label_row))| {
                for col in 0..width {
                    let direction = map_from_camera.rotation * rays_camera[row * width + col];
                    (colour_row[col], label_row[col]) = self.trace(&origin, &direction, frame.walkers, 0);
                }
            },
        );
        if frame.blur_px >= 0.5 {
            linear = blur_rows(&linear, width, frame.blur_px);
        }
        let (half_w, half_h) = (width as f64 / 2.0, height as f64 / 2.0);
        let corner2 = half_w * half_w + half_h * half_h;
        let mut rgb = vec![0u8; width * height * 3];
        rgb.par_chunks_mut(width * 3).enumerate().for_each(|(row, rgb_row)| {
            for col in 0..width {
                let pixel_seed = hash64(noise_seed ^ ((row * width + col) as u64).wrapping_mul(0x2545_F491_4F6C_DD1D));
                let vignette = if frame.vignetting > 0.0 {
                    let (dx, dy) = (col as f64 + 0.5 - half_w, row as f64 + 0.5 - half_h);
                    1.0 - frame.vignetting * (dx * dx + dy * dy) / corner2
                } else {
                    1.0
                };
                let colour = linear[row * width + col];
                for c in 0..3 {
                    // Exposure, a soft shoulder, display gamma, sensor noise.
                    let gain = frame.exposure * frame.white_balance[c] * vignette;
                    let exposed = colour[c] * gain * lighting.exposure as f64;
                    let toned = exposed / (1.0 + 0.25 * exposed);
                    let encoded = 255.0 * toned.clamp(0.0, 1.0).powf(1.0 / 2.2);
                    let noise_std = lighting.noise_std as f64 * frame.noise_scale;
                    let noisy = encoded + noise_std * gaussian(pixel_seed.wrapping_add(c as u64));
                    rgb_row[col * 3 + c] = noisy.round().clamp(0.0, 255.0) as u8;
                }
            }
        });
        let labels =
            LabelMask::from_raw(camera.width, camera.height, labels).expect("invariant: only 0, 1 and 255 are written");
        CameraImage { width: camera.width, height: camera.height, rgb, labels }
    }

    /// One LiDAR revolution from `map_from_lidar` (the robot is treated as still during it).
    pub fn scan(&self, lidar: &LidarConfig, map_from_lidar: &Isometry3<f64>, noise_seed: u64) -> Vec<LidarPoint> {
        let (effects, glass) = (LidarEffects::default(), GlassEffects::default());
        let sweep = Sweep {
            map_from_lidar_start: *map_from_lidar,
            map_from_lidar_end: None,
            effects: &effects,
            glass: &glass,
            walkers: &[],
        };
        self.sweep(lidar, &sweep, noise_seed)
    }

    /// One LiDAR revolution. Each beam fires from where the LiDAR is at its moment of the sweep
    /// and its point is in the LiDAR's frame of that moment, as a real spinning LiDAR's are.
    pub fn sweep(&self, lidar: &LidarConfig, sweep: &Sweep, noise_seed: u64) -> Vec<LidarPoint> {
        let [lowest, highest] = lidar.vertical_fov_deg;
        let rings = lidar.rings.max(1);
        let fx = sweep.effects;
        let max_range_m = fx.max_range_m.map_or(lidar.max_range_m, |m| m.min(lidar.max_range_m));
        let sweep_secs = 1.0 / lidar.rotation_hz;
        (0..lidar.steps_per_revolution)
            .into_par_iter()
            .flat_map_iter(|step| {
                let fraction = step as f64 / lidar.steps_per_revolution as f64;
                let azimuth = std::f64::consts::TAU * fraction;
                let pose = match &sweep.map_from_lidar_end {
                    None => sweep.map_from_lidar_start,
                    Some(end) => sweep.map_from_lidar_start.try_lerp_slerp(end, fraction, 1e-9).unwrap_or(*end),
                };
                let origin = Point3::from(pose.translation.vector);
                let time_s = if sweep.map_from_lidar_end.is_some() { (fraction * sweep_secs) as f32 } else { 0.0 };
                (0..rings).filter_map(move |ring| {
                    let elevation =
                        if rings == 1 { 0.0 } else { lowest + (highest - lowest) * ring as f64 / (rings - 1) as f64 }
                            .to_radians();
                    let d_lidar =
                        Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
                    let direction = pose.rotation * d_lidar;
                    let seed = hash64(noise_seed ^ ((step * rings + ring) as u64).wrapping_mul(0x9E37_79B9));
                    let beam = self.beam(&origin, &direction, max_range_m, sweep, seed)?;
                    let noise_std = lidar.range_noise_std_m
                        + fx.range_noise_per_m * beam.range_m
                        + fx.incidence_noise_m * (1.0 - beam.incidence);
                    let mut range = beam.range_m + noise_std * gaussian(seed);
                    let mut label = beam.label;
                    if fx.mixed_pixel_probability > 0.0 && unit(hash64(seed ^ 0x4D49_5845)) < fx.mixed_pixel_probability
                    {
                        // The beam's footprint straddles a depth edge: the driver averages.
                        let half_step = std::f64::consts::PI / lidar.steps_per_revolution as f64;
                        let (s, c) = half_step.sin_cos();
                        let beside =
                            Vector3::new(d_lidar.x * c - d_lidar.y * s, d_lidar.x * s + d_lidar.y * c, d_lidar.z);
                        if let Some(other) =
                            self.first_hit(&origin, &(pose.rotation * beside), max_range_m, sweep.walkers)
                            && (other.distance_m - beam.range_m).abs() > 0.2
                        {
                            let mix = 0.2 + 0.6 * unit(hash64(seed ^ 0x4D49_5846));
                            range += mix * (other.distance_m - beam.range_m);
                            label = LabelMask::FOREGROUND;
                        }
                    }
                    if range < lidar.min_range_m || range > max_range_m {
                        return None;
                    }
                    if fx.dark_dropout > 0.0 {
                        let albedo = beam.material.rgb.iter().map(|&c| c as f64).sum::<f64>() / 3.0;
                        let lost = fx.dark_dropout * (1.0 - albedo / 0.25).max(0.0);
                        if unit(hash64(seed ^ 0x4452_4F50)) < lost {
                            return None;
                        }
                    }
                    let p = d_lidar * range;
                    Some(LidarPoint {
                        p_lidar: [p.x as f32, p.y as f32, p.z as f32],
                        intensity: (beam.material.reflectivity as f64 * (0.3 + 0.7 * beam.incidence)) as f32,
                        ring: ring as u16,
                        label,
                        time_s,
                    })
                })
            })
            .collect()
    }

    /// Where one beam returns from, through glass and by way of mirrors: the distance it
    /// travelled (a mirror puts its point behind the mirror), the surface and the incidence.
    fn beam(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        max_m: f64,
        sweep: &Sweep,
        seed: u64,
    ) -> Option<Beam> {
        let (mut from, mut towards) = (*origin, *direction);
        let (mut travelled, mut mirrored) = (0.0, false);
        for bounce in 0..MAX_BOUNCES {
            let hit = self.first_hit(&from, &towards, max_m - travelled, sweep.walkers)?;
            let incidence = hit.normal.dot(&-towards).max(0.0);
            let draw = unit(hash64(seed ^ (0x474C_4153 + bounce as u64)));
            let onward = match hit.material.optics {
                Optics::Opaque => None,
                Optics::Glass if incidence > GLASS_RETURN_COS && draw < 0.5 => None,
                Optics::Glass if draw < sweep.glass.pass_through_probability => Some(towards),
                Optics::Glass => return None,
                Optics::Mirror => {
                    mirrored = true;
                    Some(reflect(&towards, &hit.normal))
                }
            };
            let Some(onward) = onward else {
                let label = if mirrored || hit.surface == Surface::Unplanned {
                    LabelMask::FOREGROUND
                } else {
                    LabelMask::BACKGROUND
                };
                return Some(Beam { range_m: travelled + hit.distance_m, incidence, label, material: hit.material });
            };
            travelled += hit.distance_m;
            from = hit.point + onward * 1e-4;
            towards = onward;
        }
        None
    }

    /// Distance to the first surface along a ray, for placing things and tests.
    pub fn cast(&self, origin: &Point3<f64>, direction: &Vector3<f64>, max_range_m: f64) -> Option<(f64, Surface)> {
        let hit = self.index.cast_ray(origin, direction, max_range_m)?;
        let part = self.part_of_triangle[hit.triangle as usize] as usize;
        Some((hit.distance_m, self.parts[part].0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::building::{Building, BuildingStats, Part};
    use crate::realism::{GlassEffects, LidarEffects};
    use crate::shapes::Shape;
    use crate::style::{Style, Texture};

    /// A floor, a wall 6 m ahead (+x) and one 4 m behind, and a pane 3 m ahead.
    fn room(pane: Material) -> Scene {
        let wall = Material::new([0.8, 0.8, 0.8], Texture::Plain { noise: 0.0 });
        let planned = |shape, material| Part { shape, surface: Surface::Planned, material };
        let parts = vec![
            planned(Shape::aabb([-10.0, -10.0, -0.2], [10.0, 10.0, 0.0]), wall),
            planned(Shape::aabb([6.0, -10.0, 0.0], [6.2, 10.0, 3.0]), wall),
            planned(Shape::aabb([-4.2, -10.0, 0.0], [-4.0, 10.0, 3.0]), wall),
            Part { shape: Shape::aabb([3.0, -3.0, 0.0], [3.02, 3.0, 3.0]), surface: Surface::Planned, material: pane },
        ];
        let building = Building {
            style: Style::Office,
            plan: Default::default(),
            parts,
            min_xy: [-4.0, -10.0],
            max_xy: [6.0, 10.0],
            floor_m: 0.0,
            interior: None,
            lamps: vec![Point3::new(0.0, 0.0, 2.9)],
            stats: BuildingStats::default(),
        };
        Scene::new(&building).unwrap()
    }

    /// A level ring of beams from 1 m above the floor at the origin: (azimuth, range, label).
    fn ring(scene: &Scene, glass: &GlassEffects) -> Vec<(f64, f64, u8)> {
        let lidar =
            LidarConfig { rings: 1, steps_per_revolution: 720, range_noise_std_m: 0.0, ..LidarConfig::default() };
        let effects = LidarEffects::default();
        let sweep = Sweep {
            map_from_lidar_start: Isometry3::translation(0.0, 0.0, 1.0),
            map_from_lidar_end: None,
            effects: &effects,
            glass,
            walkers: &[],
        };
        let points = scene.sweep(&lidar, &sweep, 7);
        points
            .iter()
            .map(|p| {
                let (x, y) = (p.p_lidar[0] as f64, p.p_lidar[1] as f64);
                (y.atan2(x).to_degrees(), x.hypot(y), p.label)
            })
            .collect()
    }

    #[test]
    fn a_lidar_sees_through_glass_except_head_on_and_sometimes_not_at_all() {
        let glass = GlassEffects { glass_wall_share: 0.0, pass_through_probability: 0.8, mirrors: 0 };
        let pane = Material { optics: Optics::Glass, ..Material::new([0.5, 0.6, 0.7], Texture::Plain { noise: 0.0 }) };
        let points = ring(&room(pane), &glass);
        // Beams 20 to 40 degrees off the pane's normal: none from the pane, most from the wall.
        let oblique: Vec<&(f64, f64, u8)> = points.iter().filter(|(a, _, _)| (20.0..40.0).contains(&a.abs())).collect();
        let beams = 2.0 * 20.0 * 2.0; // two sides, 20 degrees, 2 beams a degree
        assert!(oblique.iter().all(|(a, r, label)| {
            let wall = 6.0 / a.to_radians().cos();
            (r - wall).abs() < 0.01 && *label == LabelMask::BACKGROUND
        }));
        let through = oblique.len() as f64 / beams;
        assert!((0.65..0.95).contains(&through), "{through:.2} of oblique beams went through");
        // Head on, about half come back from the pane itself.
        let head_on = points.iter().filter(|(a, _, _)| a.abs() < 5.0).filter(|(_, r, _)| (r - 3.0).abs() < 0.01);
        assert!(head_on.count() > 3);
    }

    #[test]
    fn a_mirror_puts_the_room_behind_it_as_foreground() {
        let glass = GlassEffects::default();
        let mirror =
            Material { optics: Optics::Mirror, ..Material::new([0.9, 0.9, 0.9], Texture::Plain { noise: 0.0 }) };
        let points = ring(&room(mirror), &glass);
        // 30 degrees off: 3 m to the mirror and 3 + 4 m back to the wall behind, along the beam.
        let (_, range, label) = points.iter().find(|(a, _, _)| (a - 30.0).abs() < 0.3).unwrap();
        let expected = 10.0 / 30f64.to_radians().cos();
        assert!((range - expected).abs() < 0.02, "{range} m, expected {expected} m");
        assert_eq!(*label, LabelMask::FOREGROUND);
    }

    #[test]
    fn a_walker_in_front_of_the_camera_is_foreground() {
        let wall = Material::new([0.8, 0.8, 0.8], Texture::Plain { noise: 0.0 });
        let scene = room(wall);
        let camera = PinholeCamera::from_horizontal_fov(32, 24, 90f64.to_radians());
        // Looking along +x from 1.2 m up (optical z forward, x right, y down).
        let rotation = nalgebra::UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
            nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0),
        ));
        let map_from_camera = Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, 1.2), rotation);
        let alone = scene.render_rays(&camera, &camera_rays(&camera), &map_from_camera, 1, &CameraFrame::default());
        let centre = 12 * 32 + 16;
        assert_eq!(alone.labels.labels()[centre], LabelMask::BACKGROUND);
        let person = Walker {
            center: Point2::new(2.0, 0.0),
            radius_m: 0.25,
            z_min_m: 0.0,
            z_max_m: 1.8,
            material: Material::new([0.5, 0.1, 0.1], Texture::Plain { noise: 0.0 }),
        };
        let frame = CameraFrame { walkers: std::slice::from_ref(&person), ..CameraFrame::default() };
        let with_person = scene.render_rays(&camera, &camera_rays(&camera), &map_from_camera, 1, &frame);
        assert_eq!(with_person.labels.labels()[centre], LabelMask::FOREGROUND);
    }
}
