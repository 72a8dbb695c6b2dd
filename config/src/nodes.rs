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

/// Topic names in the robot's recordings (defaults: those `planloc sim` writes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorTopics {
    pub lidar_points: String,
    /// Camera names; each has `/<name>/image_raw` and `/<name>/camera_info`.
    pub cameras: Vec<String>,
    pub tf_static: String,
    /// Images further than this from a scan's stamp are not matched to it, milliseconds.
    pub image_tolerance_ms: f64,
}

impl Default for SensorTopics {
    fn default() -> Self {
        SensorTopics {
            lidar_points: "/lidar/points".into(),
            cameras: vec!["cam0".into(), "cam1".into(), "cam2".into()],
            tf_static: "/tf_static".into(),
            image_tolerance_ms: 50.0,
        }
    }
}

/// Which points go into ICP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentationConfig {
    /// Network input size, pixels (multiples of 32); camera images are resized to it.
    pub input_height: u32,
    pub input_width: u32,
    /// Weights to start with (a pretrained model); without it the robot uses every point until
    /// the cloud sends a model.
    pub initial_model: Option<PathBuf>,
}

impl Default for SegmentationConfig {
    fn default() -> Self {
        SegmentationConfig { input_height: 480, input_width: 640, initial_model: None }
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
        if self.sensors.cameras.is_empty() {
            return Err(Problem::new("sensors.cameras", "is empty; name at least one camera"));
        }
        // The wire carries camera names of 1 to 64 characters (a longer one would be refused by
        // the cloud, frame after frame).
        if let Some(name) = self.sensors.cameras.iter().find(|name| name.is_empty() || name.len() > 64) {
            return Err(Problem::new(
                "sensors.cameras",
                format!("{name:?} has {} characters; a camera name has 1 to 64", name.len()),
            ));
        }
        require_range("sensors.image_tolerance_ms", self.sensors.image_tolerance_ms, 0.0..=10_000.0)?;
        let s = &self.segmentation;
        for (key, size) in [("segmentation.input_height", s.input_height), ("segmentation.input_width", s.input_width)]
        {
            if size == 0 || size % 32 != 0 {
                return Err(Problem::new(key, format!("is {size}, must be a positive multiple of 32")));
            }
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

/// When the cloud trains.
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
