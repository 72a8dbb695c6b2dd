//! What a live robot's planloc says back to its ROS 2 graph after every scan: the pose with a
//! covariance (`/planloc/pose`), the tf that places the robot in the map (`map -> odom`, or
//! `map -> base_frame` where there is no odometry), its health (`/diagnostics`) and each
//! camera's segmentation (`/planloc/<camera>/labels`); and what it takes from it: the
//! operator's pose (`/initialpose`, rviz's "2D Pose Estimate").

use crate::localise::tracking::{ScanHealth, TrackingState};
use crate::mission::ScanDone;
use crate::sensors::SensorLayout;
use nalgebra::{Isometry3, Matrix2, Vector2};
use planloc_bag::messages::{Header, Image, TFMessage, Time, Transform, TransformStamped};
use planloc_bag::{DiagnosticArray, DiagnosticStatus, KeyValue, PoseWithCovarianceStamped, decode};
use planloc_config::EdgeConfig;
use planloc_ros2::{LinkError, RosLink, RosPublisher, TopicMessage};
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::sync::mpsc::{Receiver, sync_channel};

pub const POSE_TOPIC: &str = "/planloc/pose";
pub const DIAGNOSTICS_TOPIC: &str = "/diagnostics";
pub const INITIAL_POSE_TOPIC: &str = "/initialpose";
const TF_TOPIC: &str = "/tf";

/// The label image topic of a camera.
pub fn labels_topic(camera: &str) -> String {
    format!("/planloc/{camera}/labels")
}

/// Variance given where the tracker has no estimate at all (lost), m^2 or rad^2: rviz draws
/// the whole building.
const UNKNOWN_VARIANCE: f64 = 1e4;

/// Heading variance while tracking, rad^2 ((2 degrees)^2): ICP's rotation is not scored per
/// scan, and headings in the CI missions stay within a degree or two.
const TRACKING_YAW_VARIANCE: f64 = 1.2e-3;

/// The 6x6 covariance of a scan's pose (x, y, z, roll, pitch, yaw; row-major) from its health.
/// Position: point-to-plane ICP's, the squared residual over the constraint weight along each
/// direction (the weak direction of a corridor gets the smallest weight, so the largest
/// variance); a 1 cm floor on the residual keeps a perfect fit from claiming millimetres.
/// Flagged states are inflated: suspect and ambiguous poses by 100, a lost one is unknown.
pub fn pose_covariance(health: &ScanHealth) -> [f64; 36] {
    let mut c = [0.0; 36];
    if health.state == TrackingState::Lost {
        for i in 0..6 {
            c[i * 6 + i] = UNKNOWN_VARIANCE;
        }
        return c;
    }
    let sigma2 = health.rms_residual_m.max(0.01).powi(2);
    let [weakest, middle, strongest] = health.constraint.map(|w| w.max(1.0));
    // In x-y: the weakest weight along the weak direction where it is known, else everywhere.
    let xy = match health.weak_direction_xy {
        Some([dx, dy]) => {
            let d = Vector2::new(dx, dy).normalize();
            let across = Vector2::new(-d.y, d.x);
            d * d.transpose() * (sigma2 / weakest) + across * across.transpose() * (sigma2 / middle)
        }
        None => Matrix2::identity() * (sigma2 / weakest),
    };
    let inflate = match health.state {
        TrackingState::Suspect | TrackingState::Ambiguous => 100.0,
        _ => 1.0,
    };
    c[0] = xy[(0, 0)] * inflate;
    c[1] = xy[(0, 1)] * inflate;
    c[6] = xy[(1, 0)] * inflate;
    c[7] = xy[(1, 1)] * inflate;
    c[14] = sigma2 / strongest * inflate;
    c[21] = TRACKING_YAW_VARIANCE * inflate;
    c[28] = TRACKING_YAW_VARIANCE * inflate;
    c[35] = TRACKING_YAW_VARIANCE * inflate;
    c
}

/// The publishers of one live robot.
pub struct RosOutputs {
    pose: RosPublisher<PoseWithCovarianceStamped>,
    tf: RosPublisher<TFMessage>,
    diagnostics: RosPublisher<DiagnosticArray>,
    /// One per camera, in the layout's order (none when labels are not published).
    labels: Vec<(RosPublisher<Image>, String)>,
    map_frame: String,
    base_frame: String,
    odom_frame: String,
    base_from_lidar: Isometry3<f64>,
    robot: String,
}

impl RosOutputs {
    pub fn new(link: &RosLink, config: &EdgeConfig, layout: &SensorLayout) -> Result<RosOutputs, LinkError> {
        let mut labels = Vec::new();
        if config.ros2.publish_labels {
            for camera in layout.cameras() {
                // The labels name the camera as their frame: the optical frame the calibration
                // came from is not kept with it.
                labels.push((link.publisher::<Image>(&labels_topic(&camera.name))?, camera.name.clone()));
            }
        }
        Ok(RosOutputs {
            pose: link.publisher(POSE_TOPIC)?,
            tf: link.publisher(TF_TOPIC)?,
            diagnostics: link.publisher(DIAGNOSTICS_TOPIC)?,
            labels,
            map_frame: config.sensors.map_frame.clone(),
            base_frame: config.sensors.base_frame.clone(),
            odom_frame: config.sensors.odom_frame.clone(),
            base_from_lidar: layout.base_from_lidar,
            robot: config.robot.id.clone(),
        })
    }

    /// Publishes what one scan gave. A publication that fails is logged: the mission goes on.
    pub fn publish(&self, scan: &ScanDone<'_>) {
        let stamp = Time::from_ns(scan.frame.stamp_ns);
        let map_from_lidar = scan.pose.map_from_lidar;
        let map_from_base = map_from_lidar * self.base_from_lidar.inverse();
        let header = |frame: &str| Header { stamp, frame_id: frame.into() };
        let pose = PoseWithCovarianceStamped::new(
            scan.frame.stamp_ns,
            &self.map_frame,
            &map_from_base,
            pose_covariance(&scan.pose.health),
        );
        // tf2 wants a tree: the map is the odometry frame's parent where odometry exists.
        let (child, parent_from_child) = match scan.frame.odom_from_lidar {
            Some(odom_from_lidar) => (self.odom_frame.clone(), map_from_lidar * odom_from_lidar.inverse()),
            None => (self.base_frame.clone(), map_from_base),
        };
        let tf = TFMessage {
            transforms: vec![TransformStamped {
                header: header(&self.map_frame),
                child_frame_id: child,
                transform: Transform::from_isometry(&parent_from_child),
            }],
        };
        let diagnostics = DiagnosticArray { header: header(""), status: vec![diagnostic_status(&self.robot, scan)] };
        let sent = [self.pose.publish(&pose), self.tf.publish(&tf), self.diagnostics.publish(&diagnostics)];
        for error in sent.into_iter().filter_map(Result::err) {
            tracing::warn!("publishing to ROS 2: {error}");
        }
        let Some(masks) = scan.masks else { return };
        for ((publisher, frame_id), (mask, image)) in self.labels.iter().zip(masks.iter().zip(&scan.frame.images)) {
            let (Some(mask), Some(image)) = (mask, image) else { continue };
            let message = Image {
                header: Header { stamp: Time::from_ns(image.stamp_ns), frame_id: frame_id.clone() },
                height: image.height,
                width: image.width,
                encoding: "mono8".into(),
                is_bigendian: 0,
                step: image.width,
                // 255 where the network sees clutter: white on black in any image viewer.
                data: mask.iter().map(|&m| if m == 1 { 255 } else { 0 }).collect(),
            };
            if let Err(e) = publisher.publish(&message) {
                tracing::warn!("publishing to ROS 2: {e}");
            }
        }
    }
}

/// The localiser's health as one diagnostic status: OK while tracking, WARN while weak,
/// suspect or ambiguous, ERROR while lost.
fn diagnostic_status(robot: &str, scan: &ScanDone<'_>) -> DiagnosticStatus {
    let h = &scan.pose.health;
    let level = match h.state {
        TrackingState::Tracking => DiagnosticStatus::OK,
        TrackingState::Lost => DiagnosticStatus::ERROR,
        _ => DiagnosticStatus::WARN,
    };
    let value = |key: &str, value: String| KeyValue { key: key.into(), value };
    let mut values = vec![
        value("state", h.state.name().into()),
        value("scan", scan.frame.index.to_string()),
        value("inlier_share", format!("{:.3}", h.inlier_share)),
        value("rms_residual_m", format!("{:.4}", h.rms_residual_m)),
        value("constraint_weakest", format!("{:.1}", h.constraint[0])),
        value("scans", scan.health.frames.to_string()),
        value("failures", scan.health.failures.to_string()),
        value("losses", scan.health.losses.to_string()),
        value("relocalisations", scan.health.relocalisations.to_string()),
        value("localise_ms", format!("{:.1}", scan.pose.icp_ms)),
    ];
    if let Some([x, y]) = h.weak_direction_xy {
        values.push(value("weak_direction_xy", format!("{x:.3},{y:.3}")));
    }
    DiagnosticStatus {
        level,
        name: "planloc: localisation".into(),
        message: match &scan.pose.failure {
            Some(failure) => format!("{}: {failure}", h.state.name()),
            None => h.state.name().into(),
        },
        hardware_id: robot.into(),
        values,
    }
}

/// `/initialpose` as it comes: the robot base's pose in the map, turned into the LiDAR's.
pub struct OperatorPoses {
    receiver: Receiver<TopicMessage>,
    base_from_lidar: Isometry3<f64>,
    map_frame: String,
    /// The newest pose not taken yet: (its stamp, map_from_lidar).
    waiting: Option<(u64, Isometry3<f64>)>,
}

/// A pose stamped up to this much after a scan is that scan's (half a 5 Hz scan period).
const OPERATOR_POSE_EARLY_NS: u64 = 100_000_000;

impl OperatorPoses {
    pub fn subscribe(link: &RosLink, config: &EdgeConfig, layout: &SensorLayout) -> Result<OperatorPoses, LinkError> {
        // An operator clicks now and then: a few slots are plenty.
        let (sender, receiver) = sync_channel(8);
        link.subscribe(INITIAL_POSE_TOPIC, sender, Arc::new(AtomicU64::new(0)))?;
        Ok(OperatorPoses {
            receiver,
            base_from_lidar: layout.base_from_lidar,
            map_frame: config.sensors.map_frame.clone(),
            waiting: None,
        })
    }

    /// The operator's newest pose, as `map_from_lidar`, if it is for the scan stamped
    /// `scan_stamp_ns` or an earlier one; one stamped later waits for its scan, one without a
    /// stamp is taken at once.
    pub fn for_scan(&mut self, scan_stamp_ns: u64) -> Option<Isometry3<f64>> {
        if let Some(newest) = self.receive() {
            self.waiting = Some(newest);
        }
        match self.waiting {
            Some((stamp_ns, _)) if stamp_ns > scan_stamp_ns.saturating_add(OPERATOR_POSE_EARLY_NS) => None,
            _ => self.waiting.take().map(|(_, pose)| pose),
        }
    }

    /// The newest operator pose received since the last call: (stamp, map_from_lidar).
    fn receive(&self) -> Option<(u64, Isometry3<f64>)> {
        let mut latest = None;
        while let Ok(message) = self.receiver.try_recv() {
            match decode::<PoseWithCovarianceStamped>(&message.payload) {
                Ok(pose) if !pose.header.frame_id.is_empty() && pose.header.frame_id != self.map_frame => {
                    tracing::warn!(
                        "{INITIAL_POSE_TOPIC} in frame {} ignored: planloc takes poses in {}",
                        pose.header.frame_id,
                        self.map_frame
                    );
                }
                Ok(pose) => match pose.pose.pose.to_isometry() {
                    Some(map_from_base) => {
                        latest = Some((pose.header.stamp.to_ns(), map_from_base * self.base_from_lidar))
                    }
                    None => tracing::warn!("{INITIAL_POSE_TOPIC} with a non-finite pose ignored"),
                },
                Err(e) => tracing::warn!("undecodable {INITIAL_POSE_TOPIC} ignored: {e}"),
            }
        }
        latest
    }
}
