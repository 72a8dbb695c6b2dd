//! The two kinds of node: a robot (`planloc edge`) and the cloud (`planloc cloud`).

use crate::{
    ContinualConfig, FleetConfig, IcpConfig, OnlineLearningConfig, Problem, PseudolabelConfig, ResolvePaths,
    TrackingConfig, TrainingConfig, Validate, require_file, require_range, resolve,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A robot: `planloc edge --config robot.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct EdgeConfig {
    pub fleet: FleetConfig,
    pub robot: RobotConfig,
    pub sensors: SensorTopics,
    pub segmentation: SegmentationConfig,
    pub icp: IcpConfig,
    pub tracking: TrackingConfig,
    pub pseudolabel: PseudolabelConfig,
    pub outbox: OutboxConfig,
    pub model_gate: ModelGateConfig,
    pub ros2: Ros2Config,
}

/// Who the robot is and where it keeps its things.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Robot name, unique in the fleet: a chunk of its keys. A-Z a-z 0-9 _ - .
    pub id: String,
    /// Outbox, received models and logs live here; created if missing.
    pub data_dir: PathBuf,
    /// The building's floorplan mesh (PLY, OBJ, STL or OFF, metres, z up).
    pub floorplan: Option<PathBuf>,
    /// The cloud's ed25519 public key (32 bytes, hex in a text file): weights signed by any
    /// other key are refused. Without it the robot accepts no model updates.
    pub cloud_public_key: Option<PathBuf>,
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            id: "robot-1".into(),
            data_dir: PathBuf::from("planloc-data/robot-1"),
            floorplan: None,
            cloud_public_key: None,
        }
    }
}

/// The robot's sensors as its recordings (and its live topics) carry them. Defaults: what
/// `planloc sim` writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorTopics {
    /// The LiDAR's point clouds (sensor_msgs/PointCloud2: x, y, z as float32 or float64, any
    /// other fields).
    pub lidar_points: String,
    /// The cameras: a name (topics `/<name>/image_raw` and `/<name>/camera_info`), or a table
    /// `{ name = "camera/color", image = "/camera/color/image_raw/compressed", camera_info =
    /// "/camera/color/camera_info" }`. The image topic may carry raw images or compressed JPEG/PNG.
    pub cameras: Vec<CameraTopics>,
    /// The static transforms: where the LiDAR and the cameras sit on the robot.
    pub tf_static: String,
    /// The moving transforms (odometry: `odom -> base_link`); absent from a bag is fine.
    pub tf: String,
    /// The robot's body frame: odometry moves it, and the pose planloc publishes is its pose.
    /// `planloc sim` has no body apart from its LiDAR.
    pub base_frame: String,
    /// The odometry frame, the parent of `base_frame` in `/tf`.
    pub odom_frame: String,
    /// The floorplan's frame, as planloc names it in the poses and transforms it publishes.
    pub map_frame: String,
    /// Images further than this from a scan's stamp are not matched to it, milliseconds.
    pub image_tolerance_ms: f64,
    /// Which LiDAR returns are kept at all.
    pub lidar: LidarFilterConfig,
}

impl Default for SensorTopics {
    fn default() -> Self {
        SensorTopics {
            lidar_points: "/lidar/points".into(),
            cameras: ["cam0", "cam1", "cam2"].into_iter().map(CameraTopics::named).collect(),
            tf_static: "/tf_static".into(),
            tf: "/tf".into(),
            base_frame: "lidar".into(),
            odom_frame: "odom".into(),
            map_frame: "map".into(),
            image_tolerance_ms: 50.0,
            lidar: LidarFilterConfig::default(),
        }
    }
}

/// One camera's name and topics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraTopics {
    /// 1 to 64 characters; may hold `/` (file names made from it are made safe).
    pub name: String,
    /// sensor_msgs/Image or sensor_msgs/CompressedImage.
    pub image: String,
    /// sensor_msgs/CameraInfo: intrinsics, distortion, and the camera's frame in tf.
    pub camera_info: String,
}

impl CameraTopics {
    /// The camera `name` on the topics `/<name>/image_raw` and `/<name>/camera_info`.
    pub fn named(name: &str) -> CameraTopics {
        let name = name.trim_matches('/');
        CameraTopics {
            name: name.to_owned(),
            image: format!("/{name}/image_raw"),
            camera_info: format!("/{name}/camera_info"),
        }
    }
}

/// A camera as the config file may give it: only the name, or a table whose topics default to
/// those of the name.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraTable {
    name: String,
    image: Option<String>,
    camera_info: Option<String>,
}

impl<'de> Deserialize<'de> for CameraTopics {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = CameraTopics;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a camera name, or a table with name, image and camera_info")
            }
            fn visit_str<E: serde::de::Error>(self, name: &str) -> Result<CameraTopics, E> {
                Ok(CameraTopics::named(name))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<CameraTopics, A::Error> {
                let table = CameraTable::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
                let named = CameraTopics::named(&table.name);
                Ok(CameraTopics {
                    image: table.image.unwrap_or(named.image),
                    camera_info: table.camera_info.unwrap_or(named.camera_info),
                    name: named.name,
                })
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

/// Which LiDAR returns are kept: within a range, and outside the robot's own body (returns
/// from the robot's frame, mast or cables would otherwise look like clutter right beside it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarFilterConfig {
    /// Returns nearer than this are dropped, metres.
    pub min_range_m: f64,
    /// Returns further than this are dropped, metres.
    pub max_range_m: f64,
    /// Returns inside this box (in the LiDAR's frame, metres) are the robot itself: dropped.
    pub body_box: Option<BodyBox>,
    /// Undo the robot's motion during each sweep, where the cloud stamps its points (fields
    /// `time`, `t` or `timestamp`): every point is moved to where it would have been measured
    /// at the scan's stamp, with the motion between the last two poses (or the odometry).
    pub deskew: bool,
}

impl Default for LidarFilterConfig {
    fn default() -> Self {
        LidarFilterConfig { min_range_m: 0.0, max_range_m: 300.0, body_box: None, deskew: true }
    }
}

/// An axis-aligned box in the LiDAR's frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// Which points go into ICP.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentationConfig {
    /// Run the network at this input size, pixels (multiples of 32; both or neither), instead
    /// of the size its weights were trained at. Camera images are resized to it and the masks
    /// back. Smaller is faster and coarser (BENCHMARKS.md, "The whole edge step at full size").
    pub input_height: Option<u32>,
    pub input_width: Option<u32>,
    /// Weights to start with (a pretrained model); without it the robot uses every point until
    /// the cloud sends a model.
    pub initial_model: Option<PathBuf>,
}

impl SegmentationConfig {
    /// The input size the network should run at, if the config sets one.
    pub fn input_size(&self) -> Option<(usize, usize)> {
        Some((self.input_height? as usize, self.input_width? as usize))
    }
}

/// The durable queue of pseudolabel frames waiting for the cloud's ack.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutboxConfig {
    /// At most this many bytes on disk; when full, new frames are dropped (and counted), never
    /// frames already queued.
    pub max_bytes: u64,
    /// Unacked frames are sent again after this long, seconds.
    pub resend_after_secs: f64,
}

impl Default for OutboxConfig {
    fn default() -> Self {
        OutboxConfig { max_bytes: 2 << 30, resend_after_secs: 5.0 }
    }
}

/// Refuse a new model that does worse on the robot's own recent pseudolabels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelGateConfig {
    pub enabled: bool,
    /// Recent pseudolabelled camera images the two models are compared on (the newest ones;
    /// three per scan with three cameras).
    pub frames: usize,
    /// The new model's mIoU may be at most this much below the current one's.
    pub max_miou_drop: f64,
}

impl Default for ModelGateConfig {
    fn default() -> Self {
        ModelGateConfig { enabled: false, frames: 20, max_miou_drop: 0.02 }
    }
}

/// Live input from a robot running ROS 2 with rmw_zenoh (`planloc edge --live`): where its
/// Zenoh router is and how its topics are keyed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// Zenoh endpoints of the robot's router (rmw_zenohd listens on tcp/localhost:7447).
    pub connect: Vec<String>,
    /// The robot's ROS_DOMAIN_ID, the first chunk of every topic key.
    pub domain_id: u32,
    /// Which type hashes go into the keys planloc publishes on.
    pub distro: RosDistro,
    /// How long to wait at start for each camera's camera_info, the static transforms and a first
    /// scan, seconds.
    pub calibration_timeout_s: f64,
    /// End the mission when no scan has come for this long, seconds (0: run until stopped).
    pub idle_timeout_s: f64,
    /// Publish each camera's segmentation as `/planloc/<camera>/labels` (mono8, 255 where the
    /// network sees clutter the plan lacks).
    pub publish_labels: bool,
}

/// A ROS 2 distribution, as far as its keys differ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RosDistro {
    /// Type hashes `RIHS01_<sha256>` (Jazzy and later).
    Jazzy,
    /// `TypeHashNotSupported` in every key (rmw_zenoh on Humble).
    Humble,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Ros2Config {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            domain_id: 0,
            distro: RosDistro::Jazzy,
            calibration_timeout_s: 10.0,
            idle_timeout_s: 0.0,
            publish_labels: true,
        }
    }
}

impl Validate for Ros2Config {
    fn validate(&self) -> Result<(), Problem> {
        if self.connect.is_empty() {
            return Err(Problem::new(
                "ros2.connect",
                "is empty; name the robot's Zenoh router, e.g. \"tcp/127.0.0.1:7447\"",
            ));
        }
        for endpoint in &self.connect {
            if !endpoint.contains('/') || endpoint.len() > 256 {
                return Err(Problem::new(
                    "ros2.connect",
                    format!("{endpoint:?} is not a Zenoh endpoint like tcp/HOST:PORT"),
                ));
            }
        }
        // DDS's limit, kept by ROS 2 tools for every middleware.
        if self.domain_id > 232 {
            return Err(Problem::new("ros2.domain_id", format!("is {}, a ROS domain id is 0 to 232", self.domain_id)));
        }
        require_range("ros2.calibration_timeout_s", self.calibration_timeout_s, 0.1..=3600.0)?;
        require_range("ros2.idle_timeout_s", self.idle_timeout_s, 0.0..=86_400.0)?;
        Ok(())
    }
}

impl Validate for SensorTopics {
    fn validate(&self) -> Result<(), Problem> {
        if self.cameras.is_empty() {
            return Err(Problem::new("sensors.cameras", "is empty; name at least one camera"));
        }
        for (i, camera) in self.cameras.iter().enumerate() {
            // The wire carries camera names of 1 to 64 characters (a longer one would be refused
            // by the cloud, frame after frame).
            let name = &camera.name;
            if name.is_empty() || name.len() > 64 {
                return Err(Problem::new(
                    "sensors.cameras",
                    format!("{name:?} has {} characters; a camera name has 1 to 64", name.len()),
                ));
            }
            if self.cameras[..i].iter().any(|other| other.name == *name) {
                return Err(Problem::new("sensors.cameras", format!("camera {name:?} is named twice")));
            }
            for (what, topic) in [("image", &camera.image), ("camera_info", &camera.camera_info)] {
                require_topic(&format!("sensors.cameras ({name}: {what})"), topic)?;
            }
        }
        for (key, topic) in [
            ("sensors.lidar_points", &self.lidar_points),
            ("sensors.tf_static", &self.tf_static),
            ("sensors.tf", &self.tf),
        ] {
            require_topic(key, topic)?;
        }
        for (key, frame) in [
            ("sensors.base_frame", &self.base_frame),
            ("sensors.odom_frame", &self.odom_frame),
            ("sensors.map_frame", &self.map_frame),
        ] {
            if frame.is_empty() || frame.starts_with('/') {
                return Err(Problem::new(
                    key,
                    format!("is {frame:?}; a tf frame name is not empty and has no leading '/'"),
                ));
            }
        }
        require_range("sensors.image_tolerance_ms", self.image_tolerance_ms, 0.0..=10_000.0)?;
        let lidar = &self.lidar;
        require_range("sensors.lidar.min_range_m", lidar.min_range_m, 0.0..=1000.0)?;
        require_range("sensors.lidar.max_range_m", lidar.max_range_m, 0.0..=1000.0)?;
        if lidar.max_range_m <= lidar.min_range_m {
            return Err(Problem::new(
                "sensors.lidar.max_range_m",
                format!("is {}, must be above min_range_m ({})", lidar.max_range_m, lidar.min_range_m),
            ));
        }
        if let Some(body) = &lidar.body_box {
            for axis in 0..3 {
                require_range("sensors.lidar.body_box.min", body.min[axis], -100.0..=100.0)?;
                require_range("sensors.lidar.body_box.max", body.max[axis], -100.0..=100.0)?;
                if body.min[axis] >= body.max[axis] {
                    return Err(Problem::new(
                        "sensors.lidar.body_box",
                        format!("min {:?} is not below max {:?} on every axis", body.min, body.max),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// A ROS topic name: starts with `/`, no spaces.
fn require_topic(key: &str, topic: &str) -> Result<(), Problem> {
    if topic.len() < 2 || !topic.starts_with('/') || topic.chars().any(char::is_whitespace) || topic.len() > 256 {
        return Err(Problem::new(
            key,
            format!("is {topic:?}; a topic name starts with '/', has no spaces and at most 256 characters"),
        ));
    }
    Ok(())
}

impl Validate for EdgeConfig {
    fn validate(&self) -> Result<(), Problem> {
        self.fleet.validate()?;
        planloc_protocol::keys::validate_name("robot", &self.robot.id)
            .map_err(|e| Problem::new("robot.id", e.to_string()))?;
        if self.robot.data_dir.as_os_str().is_empty() {
            return Err(Problem::new("robot.data_dir", "is empty"));
        }
        if let Some(floorplan) = &self.robot.floorplan {
            require_file("robot.floorplan", floorplan)?;
        }
        if let Some(key) = &self.robot.cloud_public_key {
            require_file("robot.cloud_public_key", key)?;
        }
        self.sensors.validate()?;
        self.ros2.validate()?;
        let s = &self.segmentation;
        for (key, size) in [("segmentation.input_height", s.input_height), ("segmentation.input_width", s.input_width)]
        {
            match size {
                Some(size) if size == 0 || size % 32 != 0 || size > 4096 => {
                    return Err(Problem::new(key, format!("is {size}, must be a multiple of 32 from 32 to 4096")));
                }
                _ => {}
            }
        }
        if s.input_height.is_some() != s.input_width.is_some() {
            return Err(Problem::new(
                "segmentation.input_height",
                "and segmentation.input_width are set together or not at all",
            ));
        }
        if let Some(model) = &s.initial_model {
            require_file("segmentation.initial_model", model)?;
        }
        self.icp.validate()?;
        self.tracking.validate()?;
        self.pseudolabel.validate()?;
        if self.outbox.max_bytes < 1 << 20 {
            return Err(Problem::new("outbox.max_bytes", "must be at least 1 MiB"));
        }
        require_range("outbox.resend_after_secs", self.outbox.resend_after_secs, 0.01..=86_400.0)?;
        require_range("model_gate.max_miou_drop", self.model_gate.max_miou_drop, 0.0..=1.0)?;
        if self.model_gate.enabled && self.model_gate.frames == 0 {
            return Err(Problem::new("model_gate.frames", "must be at least 1 when the gate is enabled"));
        }
        Ok(())
    }
}

impl ResolvePaths for EdgeConfig {
    fn resolve_paths(&mut self, base_dir: &Path) {
        self.fleet.resolve_paths(base_dir);
        resolve(&mut self.robot.data_dir, base_dir);
        for path in [&mut self.robot.floorplan, &mut self.robot.cloud_public_key, &mut self.segmentation.initial_model]
            .into_iter()
            .flatten()
        {
            resolve(path, base_dir);
        }
    }
}

/// The cloud: `planloc cloud --config cloud.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct CloudConfig {
    pub fleet: FleetConfig,
    pub cloud: CloudNodeConfig,
    pub store: StoreConfig,
    pub rounds: RoundConfig,
    pub training: TrainingConfig,
    pub continual: ContinualConfig,
    pub online: OnlineLearningConfig,
}

/// A Zenoh router of the fleet: `planloc router --config router.toml`. Robots connect to it as
/// clients, the cloud as a client or peer; with access rules it is where they are enforced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RouterConfig {
    pub fleet: FleetConfig,
}

impl Default for RouterConfig {
    fn default() -> Self {
        let mut fleet = FleetConfig::default();
        fleet.zenoh.mode = crate::ZenohMode::Router;
        fleet.zenoh.listen = vec!["tcp/127.0.0.1:7447".into()];
        RouterConfig { fleet }
    }
}

impl Validate for RouterConfig {
    fn validate(&self) -> Result<(), Problem> {
        self.fleet.validate()?;
        if self.fleet.zenoh.mode != crate::ZenohMode::Router {
            return Err(Problem::new("fleet.zenoh.mode", "must be \"router\" for planloc router"));
        }
        if self.fleet.zenoh.listen.is_empty() {
            return Err(Problem::new("fleet.zenoh.listen", "is empty: a router nobody can reach routes nothing"));
        }
        Ok(())
    }
}

impl ResolvePaths for RouterConfig {
    fn resolve_paths(&mut self, base_dir: &Path) {
        self.fleet.resolve_paths(base_dir);
    }
}

/// Where the cloud keeps its data and keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CloudNodeConfig {
    /// Dataset store, replay buffers and weight registry live here; created if missing.
    pub data_dir: PathBuf,
    /// ed25519 secret key (32 bytes, hex in a text file) that signs every model version.
    pub signing_key: PathBuf,
    /// The pretrained source model the first round starts from, if any.
    pub initial_model: Option<PathBuf>,
}

impl Default for CloudNodeConfig {
    fn default() -> Self {
        CloudNodeConfig {
            data_dir: PathBuf::from("planloc-data/cloud"),
            signing_key: PathBuf::from("planloc-data/cloud/signing.key"),
            initial_model: None,
        }
    }
}

/// The cloud's dataset store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StoreConfig {
    /// Frames beyond this size on disk are refused (and not acked), bytes.
    pub max_bytes: u64,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig { max_bytes: 20 << 30 }
    }
}

/// When the cloud trains in rounds (not used with `online.enabled`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoundConfig {
    /// Train a building once this many new frames have arrived for it ...
    pub min_new_frames: usize,
    /// ... or, if any new frame arrived, after this long, seconds.
    pub interval_secs: f64,
}

impl Default for RoundConfig {
    fn default() -> Self {
        RoundConfig { min_new_frames: 100, interval_secs: 600.0 }
    }
}

impl Validate for CloudConfig {
    fn validate(&self) -> Result<(), Problem> {
        self.fleet.validate()?;
        if self.cloud.data_dir.as_os_str().is_empty() {
            return Err(Problem::new("cloud.data_dir", "is empty"));
        }
        if self.cloud.signing_key.as_os_str().is_empty() {
            return Err(Problem::new("cloud.signing_key", "is empty"));
        }
        if let Some(model) = &self.cloud.initial_model {
            require_file("cloud.initial_model", model)?;
        }
        if self.store.max_bytes < 1 << 20 {
            return Err(Problem::new("store.max_bytes", "must be at least 1 MiB"));
        }
        if self.rounds.min_new_frames == 0 {
            return Err(Problem::new("rounds.min_new_frames", "must be at least 1"));
        }
        require_range("rounds.interval_secs", self.rounds.interval_secs, 0.1..=1e7)?;
        self.training.validate()?;
        self.continual.validate()?;
        self.online.validate()?;
        Ok(())
    }
}

impl ResolvePaths for CloudConfig {
    fn resolve_paths(&mut self, base_dir: &Path) {
        self.fleet.resolve_paths(base_dir);
        resolve(&mut self.cloud.data_dir, base_dir);
        resolve(&mut self.cloud.signing_key, base_dir);
        if let Some(model) = &mut self.cloud.initial_model {
            resolve(model, base_dir);
        }
    }
}
