//! Undoing the robot's motion during a LiDAR sweep. A spinning LiDAR measures its points over a
//! whole revolution (200 ms at 5 Hz) while the robot drives on, each in the LiDAR's frame of its
//! own moment; at 1 m/s the last points of a sweep are 20 cm from where the first ones were
//! measured. Where the driver stamps each point, [`Deskewer::apply`] moves it into the LiDAR's
//! frame at the scan's stamp, assuming the robot moves as it did between its last two poses
//! (or as the odometry says, where the bag has it).

use crate::localise::FramePose;
use crate::localise::tracking::TrackingState;
use crate::sensors::SensorFrame;
use nalgebra::{Isometry3, Vector3};

/// Motions from poses further apart than this are not trusted to hold, nanoseconds.
const MAX_GAP_NS: u64 = 1_000_000_000;
/// Faster than this is a wrong pose, not a robot: no deskewing with it.
const MAX_SPEED_MPS: f64 = 5.0;
const MAX_TURN_RPS: f64 = 4.0;
/// Each new estimate moves the velocity this far (the rest is the previous one): a pose's
/// error of a few centimetres makes a velocity error of ten times that.
const SMOOTHING: f64 = 0.3;

/// The LiDAR's velocity in its own frame: metres and radians (scaled axis) per second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Velocity {
    pub linear_mps: Vector3<f64>,
    pub angular_rps: Vector3<f64>,
}

impl Velocity {
    /// The constant velocity that moves `from` to `to` in `dt_s`.
    pub fn between(from: &Isometry3<f64>, to: &Isometry3<f64>, dt_s: f64) -> Velocity {
        let delta = from.inverse() * to;
        Velocity { linear_mps: delta.translation.vector / dt_s, angular_rps: delta.rotation.scaled_axis() / dt_s }
    }

    /// Only the motion a robot on a floor makes: forward, sideways and turning. Its height,
    /// roll and pitch hardly move within a sweep, and are the noisiest part of a pose.
    pub fn planar(self) -> Velocity {
        Velocity {
            linear_mps: Vector3::new(self.linear_mps.x, self.linear_mps.y, 0.0),
            angular_rps: Vector3::new(0.0, 0.0, self.angular_rps.z),
        }
    }

    /// Whether a robot can move like this at all (a wrong pose can make any velocity).
    fn is_plausible(&self) -> bool {
        self.linear_mps.norm() <= MAX_SPEED_MPS && self.angular_rps.norm() <= MAX_TURN_RPS
    }

    /// Where the LiDAR is `t_s` after the stamp, in its frame at the stamp.
    pub fn motion(&self, t_s: f64) -> Isometry3<f64> {
        Isometry3::new(self.linear_mps * t_s, self.angular_rps * t_s)
    }
}

/// Keeps the latest motion estimate and deskews scans with it.
#[derive(Debug, Clone, Default)]
pub struct Deskewer {
    enabled: bool,
    /// The last trusted pose, its stamp and whether its scan was deskewed.
    last_pose: Option<(u64, Isometry3<f64>, bool)>,
    /// Whether the scan last handed to `apply` was deskewed.
    deskewed_last: bool,
    last_odometry: Option<(u64, Isometry3<f64>)>,
    velocity: Option<Velocity>,
    untrusted_in_a_row: usize,
}

/// Scans without a trusted pose after which the last motion is no longer assumed.
const KEEP_THROUGH_UNTRUSTED: usize = 3;

impl Deskewer {
    pub fn new(enabled: bool) -> Deskewer {
        Deskewer { enabled, ..Deskewer::default() }
    }

    /// Learns the motion from a localised scan. Only a pose the tracker trusts counts: after a
    /// doubtful one no motion is assumed until two good poses follow.
    pub fn observe(&mut self, pose: &FramePose) {
        let trusted = pose.failure.is_none() && pose.health.state == TrackingState::Tracking;
        if !trusted {
            // The motion goes on as it was for a few scans (a turn is when tracking is hardest),
            // then is forgotten.
            self.last_pose = None;
            self.untrusted_in_a_row += 1;
            if self.untrusted_in_a_row > KEEP_THROUGH_UNTRUSTED {
                self.velocity = None;
            }
            return;
        }
        self.untrusted_in_a_row = 0;
        // A scan not deskewed is localised about half a sweep's motion ahead of one that is:
        // a velocity across the two would be off by that much.
        if let Some((stamp_ns, previous, deskewed)) = self.last_pose
            && deskewed == self.deskewed_last
            && pose.stamp_ns > stamp_ns
            && pose.stamp_ns - stamp_ns <= MAX_GAP_NS
        {
            let dt_s = (pose.stamp_ns - stamp_ns) as f64 * 1e-9;
            let measured = Velocity::between(&previous, &pose.map_from_lidar, dt_s).planar();
            self.velocity = match self.velocity {
                _ if !measured.is_plausible() => None,
                Some(v) => Some(Velocity {
                    linear_mps: v.linear_mps.lerp(&measured.linear_mps, SMOOTHING),
                    angular_rps: v.angular_rps.lerp(&measured.angular_rps, SMOOTHING),
                }),
                None => Some(measured),
            };
        }
        self.last_pose = Some((pose.stamp_ns, pose.map_from_lidar, self.deskewed_last));
    }

    /// The motion to deskew `frame` with: the odometry's over the last scan where the bag has
    /// it, else the last two poses'.
    fn velocity_for(&mut self, frame: &SensorFrame) -> Option<Velocity> {
        let Some(odom_from_lidar) = frame.odom_from_lidar else { return self.velocity };
        let previous = self.last_odometry.replace((frame.stamp_ns, odom_from_lidar));
        match previous {
            Some((stamp_ns, before)) if frame.stamp_ns > stamp_ns && frame.stamp_ns - stamp_ns <= MAX_GAP_NS => {
                Some(Velocity::between(&before, &odom_from_lidar, (frame.stamp_ns - stamp_ns) as f64 * 1e-9))
            }
            _ => self.velocity,
        }
    }

    /// Moves every point of `frame` into the LiDAR's frame at the scan's stamp. Returns whether
    /// it did: not when deskewing is off, the cloud has no point times or no motion is known.
    pub fn apply(&mut self, frame: &mut SensorFrame) -> bool {
        self.deskewed_last = self.deskew(frame);
        self.deskewed_last
    }

    fn deskew(&mut self, frame: &mut SensorFrame) -> bool {
        if !self.enabled {
            return false;
        }
        let velocity = self.velocity_for(frame);
        let (Some(times), Some(velocity)) = (&frame.point_times_s, velocity) else { return false };
        if times.len() != frame.points_lidar.len() {
            return false;
        }
        deskew(&mut frame.points_lidar, times, &velocity);
        true
    }
}

/// Each point measured `times_s[i]` after the stamp, moved into the LiDAR's frame at the stamp.
pub fn deskew(points_lidar: &mut [nalgebra::Point3<f64>], times_s: &[f32], velocity: &Velocity) {
    for (p, &t) in points_lidar.iter_mut().zip(times_s) {
        *p = velocity.motion(f64::from(t)) * *p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};

    #[test]
    fn a_point_measured_later_is_moved_back_to_the_stamps_frame() {
        // Driving at 1 m/s along x while turning at 0.5 rad/s.
        let start = Isometry3::identity();
        let after_one_s = Isometry3::from_parts(
            nalgebra::Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
        );
        let velocity = Velocity::between(&start, &after_one_s, 1.0);
        // A wall point at (5, 0, 0) in the map, seen 0.1 s after the stamp from the LiDAR of then.
        let lidar_then = velocity.motion(0.1);
        let seen = lidar_then.inverse() * Point3::new(5.0, 0.0, 0.0);
        let mut points = vec![seen];
        deskew(&mut points, &[0.1], &velocity);
        assert!((points[0] - Point3::new(5.0, 0.0, 0.0)).norm() < 1e-3, "{:?}", points[0]);
        // At the stamp itself nothing moves.
        let mut at_stamp = vec![Point3::new(1.0, 2.0, 3.0)];
        deskew(&mut at_stamp, &[0.0], &velocity);
        assert_eq!(at_stamp[0], Point3::new(1.0, 2.0, 3.0));
    }
}
