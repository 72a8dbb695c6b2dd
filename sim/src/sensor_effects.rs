//! The realism effects on the robot's sensors and its surroundings while it drives: cameras
//! mounted off their calibration, auto-exposure and white balance that wander, and people
//! walking through the building.

use crate::building::{Building, ROBOT_RADIUS_M};
use crate::realism::{CalibrationEffects, CameraEffects, PeopleEffects, stream_seed};
use crate::render::{CameraFrame, Walker};
use crate::rig::CameraMount;
use crate::style::{Material, Texture};
use crate::trajectory::{DriveConfig, FreeSpace, drive};
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The cameras as mounted: each turned and moved from its calibration by up to the effect's
/// bounds (the calibration itself is what the bag's /tf_static says).
pub fn mounted_cameras(calibrated: &[CameraMount], effects: &CalibrationEffects, seed: u64) -> Vec<CameraMount> {
    if effects.rotation_max_deg <= 0.0 && effects.translation_max_m <= 0.0 {
        return calibrated.to_vec();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, "calibration"));
    calibrated
        .iter()
        .map(|mount| {
            let axis = random_unit(&mut rng);
            let angle = rng.random_range(0.0..=effects.rotation_max_deg).to_radians();
            let shift = random_unit(&mut rng).into_inner() * rng.random_range(0.0..=effects.translation_max_m);
            let error = Isometry3::from_parts(
                Translation3::from(shift),
                UnitQuaternion::from_scaled_axis(axis.into_inner() * angle),
            );
            let lidar_from_camera = mount.lidar_from_camera() * error;
            CameraMount {
                lidar_from_camera: planloc_protocol::Pose::from_isometry(&lidar_from_camera),
                ..mount.clone()
            }
        })
        .collect()
}

fn random_unit(rng: &mut ChaCha8Rng) -> nalgebra::Unit<Vector3<f64>> {
    loop {
        let v = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        if v.norm() > 0.1 && v.norm() <= 1.0 {
            return nalgebra::Unit::new_normalize(v);
        }
    }
}

/// One person's walk: where they are at every scan.
pub struct WalkerPath {
    positions: Vec<Point2<f64>>,
    radius_m: f64,
    floor_m: f64,
    height_m: f64,
    material: Material,
}

impl WalkerPath {
    /// The person at scan `k`.
    pub fn at(&self, k: usize) -> Option<Walker> {
        let center = *self.positions.get(k)?;
        Some(Walker {
            center,
            radius_m: self.radius_m,
            z_min_m: self.floor_m,
            z_max_m: self.floor_m + self.height_m,
            material: self.material,
        })
    }
}

const CLOTHES: [[f32; 3]; 6] =
    [[0.1, 0.12, 0.3], [0.55, 0.1, 0.1], [0.2, 0.2, 0.22], [0.75, 0.7, 0.6], [0.15, 0.35, 0.2], [0.8, 0.55, 0.1]];

/// People walking between random spots of the robot's free space during one drive, each at
/// their own pace.
pub fn walkers_for_drive(
    space: &FreeSpace,
    effects: &PeopleEffects,
    building: &Building,
    robot: &DriveConfig,
    seed: u64,
) -> Vec<WalkerPath> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..effects.walkers)
        .filter_map(|_| {
            let speed_mps = effects.walking_speed_mps * rng.random_range(0.7..1.3);
            let config = DriveConfig { speed_mps, min_goal_distance_m: 3.0, ..*robot };
            let poses = drive(space, &config, &mut rng)?;
            let rgb = CLOTHES[rng.random_range(0..CLOTHES.len())];
            Some(WalkerPath {
                positions: poses.iter().map(|p| Point2::new(p.translation.x, p.translation.y)).collect(),
                radius_m: ROBOT_RADIUS_M * 0.75,
                floor_m: building.floor_m,
                height_m: rng.random_range(1.6..1.9),
                material: Material::new(rgb, Texture::Plain { noise: 0.04 }),
            })
        })
        .collect()
}

/// Each camera's auto-exposure (a slow random walk) and white balance (off by a fixed amount
/// for the drive) while one drive is recorded.
pub struct CameraDrift {
    effects: CameraEffects,
    exposure: Vec<f64>,
    white_balance: Vec<[f64; 3]>,
    rng: ChaCha8Rng,
}

impl CameraDrift {
    pub fn new(effects: &CameraEffects, cameras: usize, seed: u64, drive: u64) -> CameraDrift {
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed ^ drive, "camera"));
        let j = effects.white_balance_jitter;
        let white_balance = (0..cameras)
            .map(|_| std::array::from_fn(|_| if j > 0.0 { 1.0 + rng.random_range(-j..=j) } else { 1.0 }))
            .collect();
        CameraDrift { effects: effects.clone(), exposure: vec![1.0; cameras], white_balance, rng }
    }

    /// Camera `c`'s effects for the next frame; `turn_px_per_s` is how fast the image sweeps
    /// sideways as the robot turns.
    pub fn frame<'a>(&mut self, c: usize, turn_px_per_s: f64, walkers: &'a [Walker]) -> CameraFrame<'a> {
        let e = &self.effects;
        if e.exposure_jitter > 0.0 {
            let step = self.rng.random_range(-1.0..=1.0) * e.exposure_jitter / 3.0;
            self.exposure[c] = (self.exposure[c] + step).clamp(1.0 - e.exposure_jitter, 1.0 + e.exposure_jitter);
        }
        CameraFrame {
            exposure: self.exposure[c],
            white_balance: self.white_balance[c],
            vignetting: e.vignetting,
            noise_scale: if e.noise_scale > 0.0 { e.noise_scale } else { 1.0 },
            blur_px: turn_px_per_s * e.exposure_time_ms / 1e3,
            walkers,
        }
    }
}
