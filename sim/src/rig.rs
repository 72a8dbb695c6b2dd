//! The robot's sensors: a spinning LiDAR and three cameras, and where they sit.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use planloc_protocol::{Distortion, PinholeCamera};
use serde::{Deserialize, Serialize};

/// A spinning multi-beam LiDAR (defaults: a 16-beam sensor like the paper's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LidarConfig {
    pub rings: usize,
    pub steps_per_revolution: usize,
    /// Lowest and highest beam elevation, degrees.
    pub vertical_fov_deg: [f64; 2],
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Std of the Gaussian range noise, metres.
    pub range_noise_std_m: f64,
    pub rotation_hz: f64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        LidarConfig {
            rings: 16,
            steps_per_revolution: 1024,
            vertical_fov_deg: [-15.0, 15.0],
            min_range_m: 0.3,
            max_range_m: 100.0,
            range_noise_std_m: 0.01,
            rotation_hz: 5.0,
        }
    }
}

/// One camera: its name, model and mounting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraMount {
    /// e.g. `cam0`; topics are `/<name>/image_raw` and `/<name>/camera_info`.
    pub name: String,
    pub camera: PinholeCamera,
    /// Pose of the camera's optical frame (z forward, x right, y down) in the LiDAR frame.
    pub lidar_from_camera: planloc_protocol::Pose,
}

impl CameraMount {
    pub fn lidar_from_camera(&self) -> Isometry3<f64> {
        self.lidar_from_camera.to_isometry().expect("invariant: mounts are built from rigid transforms")
    }
}

/// Optical frame axes in a body frame that looks along +x: optical z = body x, optical x = body
/// -y, optical y = body -z.
fn body_from_optical() -> UnitQuaternion<f64> {
    let m = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// Three cameras around the LiDAR (front, back-left, back-right), tilted 10 degrees down, 90
/// degree horizontal field of view, mild barrel distortion.
pub fn default_cameras(width: u32, height: u32) -> Vec<CameraMount> {
    let mut camera = PinholeCamera::from_horizontal_fov(width, height, 90f64.to_radians());
    camera.distortion = Distortion::PlumbBob { k1: -0.05, k2: 0.01, p1: 0.0, p2: 0.0, k3: 0.0 };
    [0.0f64, 120.0, -120.0]
        .iter()
        .enumerate()
        .map(|(i, yaw_deg)| {
            let yaw = yaw_deg.to_radians();
            let rotation = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
                * UnitQuaternion::from_euler_angles(0.0, 10f64.to_radians(), 0.0)
                * body_from_optical();
            let translation = Translation3::new(0.1 * yaw.cos(), 0.1 * yaw.sin(), -0.12);
            CameraMount {
                name: format!("cam{i}"),
                camera,
                lidar_from_camera: planloc_protocol::Pose::from_isometry(&Isometry3::from_parts(translation, rotation)),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    #[test]
    fn the_front_camera_looks_forward_and_a_little_down() {
        let cams = default_cameras(640, 480);
        let lidar_from_cam0 = cams[0].lidar_from_camera();
        let forward = lidar_from_cam0.rotation * Vector3::z();
        assert!(forward.x > 0.95 && forward.z < -0.1 && forward.z > -0.2, "{forward:?}");
        // A point 5 m ahead of the robot at lidar height projects to the upper half of cam0.
        let p_cam = lidar_from_cam0.inverse() * Point3::new(5.0, 0.0, 0.0);
        let [u, v] = cams[0].camera.project(&p_cam.coords).unwrap();
        assert!((u - 319.5).abs() < 1.0 && v < 239.5, "({u}, {v})");
    }
}
