//! Sensors by ray casting against the built world: camera images with ground-truth labels, and
//! LiDAR scans. Both use the same BVH, so images and scans agree.

use crate::building::{Building, Surface};
use crate::rig::LidarConfig;
use crate::style::{Lighting, Material, palette};
use crate::texture::{albedo, gaussian, hash64, irradiance};
use nalgebra::{Isometry3, Point3, Vector3};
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
    /// The ground-truth label of the surface hit (0 planned structure, 1 not).
    pub label: u8,
}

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

    /// Renders one camera at `map_from_camera`; `noise_seed` makes the sensor noise repeatable.
    pub fn render(&self, camera: &PinholeCamera, map_from_camera: &Isometry3<f64>, noise_seed: u64) -> CameraImage {
        self.render_rays(camera, &camera_rays(camera), map_from_camera, noise_seed)
    }

    /// [`Scene::render`] with the camera's pixel rays computed once ([`camera_rays`]): undistorting
    /// every pixel is a good part of the cost of a frame.
    pub fn render_rays(
        &self,
        camera: &PinholeCamera,
        rays_camera: &[Vector3<f64>],
        map_from_camera: &Isometry3<f64>,
        noise_seed: u64,
    ) -> CameraImage {
        let (width, height) = (camera.width as usize, camera.height as usize);
        assert_eq!(rays_camera.len(), width * height, "invariant: one ray per pixel");
        let origin = Point3::from(map_from_camera.translation.vector);
        let lighting = &self.lighting;
        let mut rgb = vec![0u8; width * height * 3];
        let mut labels = vec![LabelMask::IGNORE; width * height];
        rgb.par_chunks_mut(width * 3).zip(labels.par_chunks_mut(width)).enumerate().for_each(
            |(row, (rgb_row, label_row))| {
                for col in 0..width {
                    let direction = map_from_camera.rotation * rays_camera[row * width + col];
                    let pixel_seed =
                        hash64(noise_seed ^ ((row * width + col) as u64).wrapping_mul(0x2545_F491_4F6C_DD1D));
                    let mut colour = [0.0; 3];
                    if let Some(hit) = self.index.cast_ray(&origin, &direction, 200.0) {
                        let part = self.part_of_triangle[hit.triangle as usize] as usize;
                        let (surface, material) = &self.parts[part];
                        label_row[col] = match surface {
                            Surface::Planned => LabelMask::BACKGROUND,
                            Surface::Unplanned => LabelMask::FOREGROUND,
                        };
                        let normal = hit.facing_normal();
                        let base = albedo(material, &hit.point, &normal);
                        let light = irradiance(lighting, &self.lamps, &hit.point, &normal);
                        for c in 0..3 {
                            colour[c] = base[c] * light * lighting.light_rgb[c] as f64;
                        }
                    }
                    for c in 0..3 {
                        // Exposure, a soft shoulder, display gamma, sensor noise.
                        let exposed = colour[c] * lighting.exposure as f64;
                        let toned = exposed / (1.0 + 0.25 * exposed);
                        let encoded = 255.0 * toned.clamp(0.0, 1.0).powf(1.0 / 2.2);
                        let noisy = encoded + lighting.noise_std as f64 * gaussian(pixel_seed.wrapping_add(c as u64));
                        rgb_row[col * 3 + c] = noisy.round().clamp(0.0, 255.0) as u8;
                    }
                }
            },
        );
        let labels =
            LabelMask::from_raw(camera.width, camera.height, labels).expect("invariant: only 0, 1 and 255 are written");
        CameraImage { width: camera.width, height: camera.height, rgb, labels }
    }

    /// One LiDAR revolution from `map_from_lidar` (the robot is treated as still during it).
    pub fn scan(&self, lidar: &LidarConfig, map_from_lidar: &Isometry3<f64>, noise_seed: u64) -> Vec<LidarPoint> {
        let origin = Point3::from(map_from_lidar.translation.vector);
        let [lowest, highest] = lidar.vertical_fov_deg;
        let rings = lidar.rings.max(1);
        (0..lidar.steps_per_revolution)
            .into_par_iter()
            .flat_map_iter(|step| {
                let azimuth = std::f64::consts::TAU * step as f64 / lidar.steps_per_revolution as f64;
                (0..rings).filter_map(move |ring| {
                    let elevation =
                        if rings == 1 { 0.0 } else { lowest + (highest - lowest) * ring as f64 / (rings - 1) as f64 }
                            .to_radians();
                    let d_lidar =
                        Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
                    let hit = self.index.cast_ray(&origin, &(map_from_lidar.rotation * d_lidar), lidar.max_range_m)?;
                    let seed = hash64(noise_seed ^ ((step * rings + ring) as u64).wrapping_mul(0x9E37_79B9));
                    let range = hit.distance_m + lidar.range_noise_std_m * gaussian(seed);
                    if range < lidar.min_range_m || range > lidar.max_range_m {
                        return None;
                    }
                    let part = self.part_of_triangle[hit.triangle as usize] as usize;
                    let (surface, material) = &self.parts[part];
                    let incidence = hit.facing_normal().dot(&-(map_from_lidar.rotation * d_lidar)).max(0.0);
                    let p = d_lidar * range;
                    Some(LidarPoint {
                        p_lidar: [p.x as f32, p.y as f32, p.z as f32],
                        intensity: (material.reflectivity as f64 * (0.3 + 0.7 * incidence)) as f32,
                        ring: ring as u16,
                        label: if *surface == Surface::Planned { LabelMask::BACKGROUND } else { LabelMask::FOREGROUND },
                    })
                })
            })
            .collect()
    }

    /// Distance to the first surface along a ray, for placing things and tests.
    pub fn cast(&self, origin: &Point3<f64>, direction: &Vector3<f64>, max_range_m: f64) -> Option<(f64, Surface)> {
        let hit = self.index.cast_ray(origin, direction, max_range_m)?;
        let part = self.part_of_triangle[hit.triangle as usize] as usize;
        Some((hit.distance_m, self.parts[part].0))
    }
}
