//! A rigid transform as plain data, for the wire and for files.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// A 6-DOF pose `target_from_source`: translation in metres and a unit quaternion (x, y, z, w),
/// the ROS convention. Name each field or variable for the frames it maps, e.g. `map_from_lidar`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub translation_m: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose { translation_m: [0.0; 3], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };

    pub fn from_isometry(target_from_source: &Isometry3<f64>) -> Self {
        let t = target_from_source.translation.vector;
        let q = target_from_source.rotation.quaternion();
        Pose { translation_m: [t.x, t.y, t.z], rotation_xyzw: [q.i, q.j, q.k, q.w] }
    }

    /// The transform, with the quaternion normalised. A zero or non-finite quaternion (possible in
    /// data from outside) gives `None`.
    pub fn to_isometry(&self) -> Option<Isometry3<f64>> {
        let [x, y, z, w] = self.rotation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        let finite = self.translation_m.iter().chain(self.rotation_xyzw.iter()).all(|v| v.is_finite());
        if !finite || norm < 1e-9 {
            return None;
        }
        let [tx, ty, tz] = self.translation_m;
        Some(Isometry3::from_parts(Translation3::new(tx, ty, tz), UnitQuaternion::from_quaternion(q)))
    }
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn isometry_round_trip_keeps_the_transform() {
        let map_from_lidar = Isometry3::new(Vector3::new(1.0, -2.0, 0.5), Vector3::new(0.1, 0.2, -0.3));
        let back = Pose::from_isometry(&map_from_lidar).to_isometry().unwrap();
        assert!((back.translation.vector - map_from_lidar.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&map_from_lidar.rotation) < 1e-12);
    }

    #[test]
    fn a_zero_or_nan_quaternion_is_refused() {
        let zero = Pose { translation_m: [0.0; 3], rotation_xyzw: [0.0; 4] };
        assert!(zero.to_isometry().is_none());
        let nan = Pose { translation_m: [f64::NAN, 0.0, 0.0], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };
        assert!(nan.to_isometry().is_none());
    }
}
