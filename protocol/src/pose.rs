//! A rigid transform as plain data, for the wire and for files, and the composition of rigid
//! transforms that stays rigid.
//!
//! nalgebra's `UnitQuaternion` trusts its caller: a product of two unit quaternions is taken as
//! unit without renormalising, and `inverse` is the conjugate, which inverts only a unit
//! quaternion. Rounding makes the norm drift; a tracker that composes its last pose with its
//! last motion every scan multiplies that drift (|q| grew 2.4x a scan and overflowed after a
//! few hundred scans). So every composition of poses in planloc goes through [`compose`] and
//! [`relative`], which renormalise.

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

    /// The transform as plain data, with the quaternion written at unit norm.
    pub fn from_isometry(target_from_source: &Isometry3<f64>) -> Self {
        let t = target_from_source.translation.vector;
        let q = renormalised(target_from_source).rotation.into_inner();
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

/// `target_from_middle * middle_from_source`, with the rotation renormalised.
pub fn compose(target_from_middle: &Isometry3<f64>, middle_from_source: &Isometry3<f64>) -> Isometry3<f64> {
    renormalised(&(target_from_middle * middle_from_source))
}

/// `a_from_b` for two poses in one frame, `world_from_a.inverse() * world_from_b`, with the
/// rotation renormalised (the inverse is taken of the renormalised `world_from_a`).
pub fn relative(world_from_a: &Isometry3<f64>, world_from_b: &Isometry3<f64>) -> Isometry3<f64> {
    renormalised(&(renormalised(world_from_a).inverse() * world_from_b))
}

/// The same transform with its quaternion scaled back to unit norm.
pub fn renormalised(transform: &Isometry3<f64>) -> Isometry3<f64> {
    let mut rotation = transform.rotation;
    rotation.renormalize();
    Isometry3::from_parts(transform.translation, rotation)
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

    /// A tracker's loop: predict with the last motion, correct by a small step, measure the
    /// motion. A million compositions keep every rotation at unit norm within 1e-12.
    #[test]
    fn a_million_compositions_stay_rigid() {
        // A small deterministic generator (no dependency): splitmix64.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut uniform = move || {
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let mut previous = Isometry3::identity();
        let mut current = Isometry3::new(Vector3::new(0.3, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.05));
        let mut worst: f64 = 0.0;
        for _ in 0..500_000 {
            let motion = relative(&previous, &current);
            let prediction = compose(&current, &motion);
            let step = Isometry3::new(
                Vector3::new(uniform(), uniform(), uniform()) * 0.1,
                Vector3::new(uniform(), uniform(), uniform()) * 0.2,
            );
            (previous, current) = (current, compose(&step, &prediction));
            for q in [motion.rotation, prediction.rotation, current.rotation] {
                worst = worst.max((q.quaternion().norm() - 1.0).abs());
            }
            assert!(current.translation.vector.iter().all(|v| v.is_finite()));
        }
        assert!(worst < 1e-12, "|q| - 1 reached {worst:e}");
        // The same loop on nalgebra's plain product and inverse leaves unit norm within a
        // hundred scans: what this test would catch.
        let (mut previous, mut current): (Isometry3<f64>, Isometry3<f64>) =
            (Isometry3::identity(), Isometry3::translation(0.3, 0.0, 0.0));
        let step = Isometry3::new(Vector3::new(0.01, 0.02, 0.0), Vector3::new(0.01, -0.02, 0.03));
        for _ in 0..100 {
            let prediction = current * (previous.inverse() * current);
            (previous, current) = (current, step * prediction);
        }
        let drift = (current.rotation.quaternion().norm() - 1.0).abs();
        assert!(drift.is_nan() || drift >= 1e-6, "the plain product stayed at unit norm ({drift:e})");
    }

    #[test]
    fn a_zero_or_nan_quaternion_is_refused() {
        let zero = Pose { translation_m: [0.0; 3], rotation_xyzw: [0.0; 4] };
        assert!(zero.to_isometry().is_none());
        let nan = Pose { translation_m: [f64::NAN, 0.0, 0.0], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };
        assert!(nan.to_isometry().is_none());
    }
}
