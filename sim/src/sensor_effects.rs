//! The realism effects on the robot's sensors and its surroundings while it drives: cameras
//! mounted off their calibration, auto-exposure and white balance that wander, people walking
//! through the building, and the wheel odometry a robot's base publishes.

use crate::building::{Building, ROBOT_RADIUS_M};
use crate::realism::{CalibrationEffects, CameraEffects, OdometryEffects, PeopleEffects, stream_seed};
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

/// Wheel odometry along a drive: `(seconds after the first scan, odom_from_lidar)` at
/// `effects.rate_hz` from the first scan to the last, empty at rate 0. Each sample's true planar
/// step (the poses interpolated between scans, as the sweep moves) is integrated with the
/// drive's scale error and heading drift and a random error per step, so the odometry frame
/// drifts from the map as a real robot's does. Height, roll and pitch are not measured: the
/// odometry is planar, starting at the origin.
pub fn wheel_odometry(
    poses: &[Isometry3<f64>],
    scan_period_s: f64,
    effects: &OdometryEffects,
    seed: u64,
) -> Vec<(f64, Isometry3<f64>)> {
    if effects.rate_hz <= 0.0 || poses.is_empty() {
        return Vec::new();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, "odometry"));
    let scale = 1.0 + rng.random_range(-1.0..=1.0) * effects.scale_error_max;
    let drift_rad_per_m = rng.random_range(-1.0..=1.0) * effects.heading_drift_max_deg_per_m.to_radians();
    let planar = |pose: &Isometry3<f64>| (pose.translation.vector.xy(), pose.rotation.euler_angles().2);
    let duration_s = (poses.len() - 1) as f64 * scan_period_s;
    let samples = (duration_s * effects.rate_hz).floor() as usize + 1;
    let true_at = |t_s: f64| {
        let at = (t_s / scan_period_s).max(0.0);
        let k = (at.floor() as usize).min(poses.len() - 1);
        let (p0, yaw0) = planar(&poses[k]);
        let Some(next) = poses.get(k + 1) else { return (p0, yaw0) };
        let (p1, yaw1) = planar(next);
        let f = at - k as f64;
        (p0.lerp(&p1, f), yaw0 + wrap_angle(yaw1 - yaw0) * f)
    };
    let (mut x, mut y, mut yaw) = (0.0f64, 0.0f64, 0.0f64);
    let mut out = Vec::with_capacity(samples);
    let mut before = true_at(0.0);
    for i in 0..samples {
        let t_s = i as f64 / effects.rate_hz;
        let now = true_at(t_s);
        // The true step in the robot's frame of the sample before.
        let world_step = now.0 - before.0;
        let (sin, cos) = before.1.sin_cos();
        let forward = cos * world_step.x + sin * world_step.y;
        let left = -sin * world_step.x + cos * world_step.y;
        let turn = wrap_angle(now.1 - before.1);
        let length = world_step.norm();
        let noise = |rng: &mut ChaCha8Rng| crate::texture::gaussian(rng.random()) * effects.noise_per_step;
        let forward = forward * scale + noise(&mut rng) * length;
        let left = left * scale + noise(&mut rng) * length;
        let turn = turn + drift_rad_per_m * length + noise(&mut rng) * (turn.abs() + length);
        let (sin, cos) = yaw.sin_cos();
        x += cos * forward - sin * left;
        y += sin * forward + cos * left;
        yaw += turn;
        out.push((t_s, Isometry3::new(Vector3::new(x, y, 0.0), Vector3::new(0.0, 0.0, yaw))));
        before = now;
    }
    out
}

/// `angle` in (-pi, pi].
fn wrap_angle(angle: f64) -> f64 {
    let a = angle.rem_euclid(std::f64::consts::TAU);
    if a > std::f64::consts::PI { a - std::f64::consts::TAU } else { a }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::realism::Realism;

    /// A drive forward and round a bend at 5 Hz.
    fn bend() -> Vec<Isometry3<f64>> {
        (0..50)
            .map(|k| {
                let yaw = (k as f64 * 0.05).min(1.5);
                Isometry3::new(Vector3::new(0.2 * k as f64, 0.05 * k as f64, 1.0), Vector3::new(0.01, 0.0, yaw))
            })
            .collect()
    }

    /// The motion of the planar pose between two scans, as (forward, left, turn).
    fn step(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64, f64) {
        let (ya, yb) = (a.rotation.euler_angles().2, b.rotation.euler_angles().2);
        let d = b.translation.vector.xy() - a.translation.vector.xy();
        let (sin, cos) = ya.sin_cos();
        (cos * d.x + sin * d.y, -sin * d.x + cos * d.y, wrap_angle(yb - ya))
    }

    #[test]
    fn perfect_odometry_moves_as_the_robot_and_real_odometry_drifts_slowly() {
        let poses = bend();
        let perfect = OdometryEffects { rate_hz: 50.0, ..OdometryEffects::default() };
        let samples = wheel_odometry(&poses, 0.2, &perfect, 7);
        // 49 scan periods of 10 samples, and the last scan's stamp.
        assert_eq!(samples.len(), 491);
        for k in 0..poses.len() - 1 {
            let (t0, odom0) = samples[10 * k];
            assert!((t0 - 0.2 * k as f64).abs() < 1e-9);
            let (a, b) = (step(&poses[k], &poses[k + 1]), step(&odom0, &samples[10 * k + 10].1));
            assert!((a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9 && (a.2 - b.2).abs() < 1e-9, "{a:?} {b:?}");
        }
        // Paper odometry: each scan's step a few millimetres off, the whole drive drifting.
        let paper = Realism::Paper.effects().odometry;
        let samples = wheel_odometry(&poses, 0.2, &paper, 7);
        let mut worst_step_m: f64 = 0.0;
        for k in 0..poses.len() - 1 {
            let (a, b) = (step(&poses[k], &poses[k + 1]), step(&samples[10 * k].1, &samples[10 * k + 10].1));
            worst_step_m = worst_step_m.max(((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt());
        }
        assert!(worst_step_m > 1e-5 && worst_step_m < 0.02, "worst step error {worst_step_m} m");
        // Without odometry, nothing.
        assert!(wheel_odometry(&poses, 0.2, &OdometryEffects::default(), 7).is_empty());
    }
}
