//! What a robot sends: pseudolabelled frames and its status.

use crate::codec::{Invalid, Message, WIRE_SCHEMA};
use crate::floorplan::FloorplanId;
use crate::keys::validate_name;
use crate::pose::Pose;
use serde::{Deserialize, Serialize};

/// One camera image with the labels the robot made for it (key
/// `env/<floorplan>/robot/<robot>/pseudolabel/<seq>`). Sequence numbers start at 1 per robot
/// incarnation and grow by one per frame; (robot, incarnation, seq) names a frame for good.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PseudolabelFrame {
    pub schema: u16,
    pub robot: String,
    /// A random number the robot drew when its outbox was created: a robot whose data folder is
    /// wiped numbers its frames from 1 again under a new incarnation, and nothing is taken for a
    /// duplicate. 0 in frames from robots of before it.
    #[serde(default)]
    pub incarnation: u64,
    pub seq: u64,
    pub floorplan: FloorplanId,
    pub stamp_ns: u64,
    /// Camera name, e.g. `cam0`.
    pub camera: String,
    /// Where the camera was, from the robot's localisation.
    pub map_from_camera: Pose,
    /// Version of the segmentation model the robot ran (`None`: none yet).
    pub model_version: Option<u64>,
    /// The camera image, RGB PNG.
    #[serde(with = "serde_bytes")]
    pub rgb_png: Vec<u8>,
    /// Labels, 8-bit PNG: 0 background, 1 foreground, 255 ignore.
    #[serde(with = "serde_bytes")]
    pub label_png: Vec<u8>,
    /// Pixels any LiDAR point can reach (255) or not (0), 8-bit PNG; empty if not computed.
    #[serde(with = "serde_bytes")]
    pub fov_mask_png: Vec<u8>,
}

impl Message for PseudolabelFrame {
    const NAME: &'static str = "pseudolabel frame";
    const MAX_BYTES: usize = 16 << 20;
    fn schema(&self) -> u16 {
        self.schema
    }
    fn validate(&self) -> Result<(), Invalid> {
        validate_name("robot", &self.robot).map_err(|e| Invalid(e.to_string()))?;
        if self.seq == 0 {
            return Err(Invalid("seq starts at 1".into()));
        }
        if self.camera.is_empty() || self.camera.len() > 64 {
            return Err(Invalid("camera name must be 1 to 64 characters".into()));
        }
        if self.rgb_png.is_empty() || self.label_png.is_empty() {
            return Err(Invalid("image and label PNG must not be empty".into()));
        }
        if self.map_from_camera.to_isometry().is_none() {
            return Err(Invalid("map_from_camera is not a finite rigid transform".into()));
        }
        Ok(())
    }
}

/// How localisation is going on a robot.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LocalisationHealth {
    /// Scans localised since start.
    pub frames: u64,
    /// Scans where ICP failed (too few points, divergence, pose jump).
    pub failures: u64,
    /// Why the last failure happened, if any.
    pub last_failure: Option<String>,
    /// The tracker's state at the last scan: `tracking`, `weak` (a direction barely
    /// constrained), `suspect` (a bad scan) or `lost`. Absent from robots of before it.
    #[serde(default)]
    pub state: Option<String>,
    /// Times the robot declared itself lost.
    #[serde(default)]
    pub losses: u64,
    /// Times a search found it again (the initial one included).
    #[serde(default)]
    pub relocalisations: u64,
}

/// A robot's periodic status (key `robot/<robot>/status`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    pub schema: u16,
    pub robot: String,
    pub stamp_ns: u64,
    /// The building the robot is in, if it has a plan loaded.
    pub floorplan: Option<FloorplanId>,
    pub map_from_lidar: Option<Pose>,
    pub health: LocalisationHealth,
    pub model_version: Option<u64>,
    /// Frames waiting in the durable outbox for an ack.
    pub outbox_depth: u64,
    /// Frames the robot could not deliver and set aside (refused by the cloud, or too large to
    /// send), since the outbox was created: its `dead-letter/` folder says why.
    #[serde(default)]
    pub dead_letters: u64,
}

impl RobotStatus {
    pub fn new(robot: &str, stamp_ns: u64) -> Self {
        RobotStatus {
            schema: WIRE_SCHEMA,
            robot: robot.to_owned(),
            stamp_ns,
            floorplan: None,
            map_from_lidar: None,
            health: LocalisationHealth::default(),
            model_version: None,
            outbox_depth: 0,
            dead_letters: 0,
        }
    }
}

impl Message for RobotStatus {
    const NAME: &'static str = "robot status";
    const MAX_BYTES: usize = 64 << 10;
    fn schema(&self) -> u16 {
        self.schema
    }
    fn validate(&self) -> Result<(), Invalid> {
        validate_name("robot", &self.robot).map_err(|e| Invalid(e.to_string()))
    }
}
