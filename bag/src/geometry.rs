//! Rigid transforms between ROS messages and nalgebra, in one place: geometry_msgs stores a
//! quaternion as x, y, z, w; nalgebra's constructor takes w first, an easy thing to get wrong.

use nalgebra::{Isometry3, Quaternion as NaQuaternion, Translation3, UnitQuaternion};

use crate::messages::{Header, Point, Pose, PoseStamped, Quaternion, Time, Transform, Vector3};

impl Quaternion {
    /// The rotation as written to a bag, scaled to unit norm: nalgebra keeps whatever norm
    /// rounding left, and readers (tf2 among them) expect unit quaternions.
    pub fn from_unit(q: &UnitQuaternion<f64>) -> Quaternion {
        let mut q = *q;
        q.renormalize();
        Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }
    }

    /// The rotation, normalised; `None` for a zero or non-finite quaternion (data from outside).
    pub fn to_unit(&self) -> Option<UnitQuaternion<f64>> {
        let q = NaQuaternion::new(self.w, self.x, self.y, self.z);
        let finite = [self.x, self.y, self.z, self.w].iter().all(|v| v.is_finite());
        (finite && q.norm() > 1e-9).then(|| UnitQuaternion::from_quaternion(q))
    }
}

impl Pose {
    /// `target_from_source` as a pose of the source frame in the target frame.
    pub fn from_isometry(target_from_source: &Isometry3<f64>) -> Pose {
        let t = target_from_source.translation.vector;
        Pose {
            position: Point { x: t.x, y: t.y, z: t.z },
            orientation: Quaternion::from_unit(&target_from_source.rotation),
        }
    }

    /// `None` if any value is non-finite or the quaternion is zero.
    pub fn to_isometry(&self) -> Option<Isometry3<f64>> {
        let p = self.position;
        let rotation = self.orientation.to_unit()?;
        [p.x, p.y, p.z]
            .iter()
            .all(|v| v.is_finite())
            .then(|| Isometry3::from_parts(Translation3::new(p.x, p.y, p.z), rotation))
    }
}

impl PoseStamped {
    pub fn new(stamp_ns: u64, frame_id: &str, target_from_source: &Isometry3<f64>) -> PoseStamped {
        PoseStamped {
            header: Header { stamp: Time::from_ns(stamp_ns), frame_id: frame_id.into() },
            pose: Pose::from_isometry(target_from_source),
        }
    }
}

impl Transform {
    /// `parent_from_child`, as tf2 stores it.
    pub fn from_isometry(parent_from_child: &Isometry3<f64>) -> Transform {
        let t = parent_from_child.translation.vector;
        Transform {
            translation: Vector3 { x: t.x, y: t.y, z: t.z },
            rotation: Quaternion::from_unit(&parent_from_child.rotation),
        }
    }

    /// `None` if any value is non-finite or the quaternion is zero.
    pub fn to_isometry(&self) -> Option<Isometry3<f64>> {
        let t = self.translation;
        let rotation = self.rotation.to_unit()?;
        [t.x, t.y, t.z]
            .iter()
            .all(|v| v.is_finite())
            .then(|| Isometry3::from_parts(Translation3::new(t.x, t.y, t.z), rotation))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn isometries_round_trip_through_pose_and_transform() {
        let iso = Isometry3::new(nalgebra::Vector3::new(1.0, -2.0, 0.5), nalgebra::Vector3::new(0.1, -0.3, 2.0));
        let from_pose = Pose::from_isometry(&iso).to_isometry().unwrap();
        let from_transform = Transform::from_isometry(&iso).to_isometry().unwrap();
        for back in [from_pose, from_transform] {
            assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
            assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
        }
        // x, y, z, w order: a 90 degree yaw has z = w = sqrt(1/2).
        let yaw = Isometry3::rotation(nalgebra::Vector3::z() * std::f64::consts::FRAC_PI_2);
        let q = Pose::from_isometry(&yaw).orientation;
        assert!(q.x.abs() < 1e-12 && (q.z - q.w).abs() < 1e-12 && q.z > 0.7);
    }

    #[test]
    fn zero_or_non_finite_quaternions_are_refused() {
        let zero = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        assert!(zero.to_unit().is_none());
        let nan = Quaternion { x: f64::NAN, y: 0.0, z: 0.0, w: 1.0 };
        assert!(Pose { orientation: nan, ..Pose::default() }.to_isometry().is_none());
        let far = Pose {
            position: Point { x: f64::INFINITY, y: 0.0, z: 0.0 },
            orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
        };
        assert!(far.to_isometry().is_none());
    }
}
