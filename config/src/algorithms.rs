//! Parameters of the algorithms, with the paper's values (its appendix) as defaults.

use crate::{Problem, require_positive, require_range};
use serde::{Deserialize, Serialize};

/// Degrees of freedom ICP solves for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Dof {
    /// x, y, z, roll, pitch, yaw.
    #[serde(rename = "6")]
    Six,
    /// x, y, z, yaw (roll and pitch kept): the paper's option for very cluttered sites.
    #[serde(rename = "4")]
    Four,
    /// x, y, yaw, for a robot on its floor: the LiDAR's height and tilt come from the floor
    /// under it, measured in every raw scan (as LeGO-LOAM takes z, roll and pitch from the
    /// ground), so segmentation that drops the floor cannot let the pose float up or tilt.
    #[serde(rename = "3")]
    Three,
}

/// Point-to-plane ICP against the floorplan (paper appendix, "Localisation Parameters").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IcpConfig {
    /// Scans with fewer points than this (after semantic filtering) are rejected.
    pub min_points: usize,
    /// Subsampling: at most this many scan points per cubic metre.
    pub max_density_points_per_m3: f64,
    /// Associations farther than this from the plan are dropped, metres.
    pub max_association_distance_m: f64,
    /// Share of associations kept, closest first (the farthest 20 % are outliers).
    pub trimmed_ratio: f64,
    /// Neighbours used to estimate each scan point's normal.
    pub normal_neighbours: usize,
    /// Largest angle between scan normal and plan normal for an association, radians.
    pub max_normal_angle_rad: f64,
    /// `"6"`, `"4"` (x, y, z, yaw) or `"3"` (x, y, yaw; height and tilt from the floor).
    pub dof: Dof,
    /// Iteration limit per scan.
    pub max_iterations: usize,
    /// Converged when one update rotates less than this, radians ...
    pub min_rotation_step_rad: f64,
    /// ... and translates less than this, metres.
    pub min_translation_step_m: f64,
    /// A pose that moves farther than this from the previous scan's is a failure, metres.
    pub max_pose_jump_m: f64,
    /// A pose that turns more than this from the previous scan's is a failure, radians.
    pub max_pose_jump_rad: f64,
    /// Treat the plan's triangles as seen from both sides in the normal test. Off (default):
    /// the plan's normals point out of its solids (as `planloc sim` writes them) and a scan
    /// point may not match the back of a wall; turn on for plans with inconsistent winding.
    pub two_sided_plan: bool,
    /// A direction of translation that the associations' plan normals face less than this
    /// much (the sum of cos^2 of their angles to it, in associations) is held at the prediction
    /// instead of solved (a corridor's length: noise would slide the pose along it), and the
    /// pose is reported weak along it. 30 points with centimetre noise pin a direction to
    /// about 2 mm.
    pub min_direction_weight: f64,
}

impl Default for IcpConfig {
    fn default() -> Self {
        IcpConfig {
            min_points: 500,
            max_density_points_per_m3: 10_000.0,
            max_association_distance_m: 2.0,
            trimmed_ratio: 0.8,
            normal_neighbours: 10,
            max_normal_angle_rad: 1.5,
            dof: Dof::Six,
            max_iterations: 40,
            min_rotation_step_rad: 0.001,
            min_translation_step_m: 0.01,
            // Walking speed is ~1.5 m/s, so at 5 Hz a real step is ~0.3 m and a few degrees.
            max_pose_jump_m: 1.0,
            max_pose_jump_rad: 0.5,
            two_sided_plan: false,
            min_direction_weight: 30.0,
        }
    }
}

impl IcpConfig {
    pub fn validate(&self) -> Result<(), Problem> {
        if self.min_points < 6 {
            return Err(Problem::new("icp.min_points", "must be at least 6 (a pose has 6 unknowns)"));
        }
        require_positive("icp.max_density_points_per_m3", self.max_density_points_per_m3)?;
        require_positive("icp.max_association_distance_m", self.max_association_distance_m)?;
        require_range("icp.trimmed_ratio", self.trimmed_ratio, 0.01..=1.0)?;
        // Upper bounds too: each is a size allocated or a loop run per scan.
        if !(3..=100).contains(&self.normal_neighbours) {
            return Err(Problem::new("icp.normal_neighbours", "must be 3 to 100 (at least 3 to fit a plane)"));
        }
        require_range("icp.max_normal_angle_rad", self.max_normal_angle_rad, 0.0..=std::f64::consts::PI)?;
        if !(1..=1000).contains(&self.max_iterations) {
            return Err(Problem::new("icp.max_iterations", "must be 1 to 1000"));
        }
        require_positive("icp.min_rotation_step_rad", self.min_rotation_step_rad)?;
        require_positive("icp.min_translation_step_m", self.min_translation_step_m)?;
        require_positive("icp.max_pose_jump_m", self.max_pose_jump_m)?;
        require_positive("icp.max_pose_jump_rad", self.max_pose_jump_rad)?;
        require_range("icp.min_direction_weight", self.min_direction_weight, 0.0..=1e6)?;
        Ok(())
    }
}

/// Tracking health and recovery: when a robot knows it is lost and how it finds itself again
/// (`planloc_edge::localise::tracking`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingConfig {
    /// A scan point within this distance of the plan after registration is an inlier, metres.
    pub inlier_distance_m: f64,
    /// A scan whose inlier share is below this fits the plan badly.
    pub min_inlier_share: f64,
    /// ... and so does one whose share falls below this fraction of the recent good scans'
    /// median (clutter lowers every scan's share; a loss lowers it suddenly).
    pub min_inlier_share_of_recent: f64,
    /// Below this fraction of the recent median a scan is tracked on but flagged `suspect`:
    /// a pose sliding off the plan shows first as a sagging share.
    pub confident_inlier_share_of_recent: f64,
    /// After this many bad scans in a row the robot is lost and searches for itself.
    pub lost_after_bad_scans: usize,
    /// Local recovery windows around the last good pose, tried in order before a global search:
    /// half-widths in metres (each grows by `recovery_growth_m_per_scan` for every scan since
    /// that pose) ...
    pub recovery_radii_m: Vec<f64>,
    /// ... and the yaw half-ranges that go with them, degrees.
    pub recovery_yaw_deg: Vec<f64>,
    /// How far a robot may move in one scan period, for widening the windows, metres ...
    pub recovery_growth_m_per_scan: f64,
    /// ... or, where odometry carries the last good pose along while the robot is lost, the
    /// share of the odometry's distance since that pose the windows grow by (its drift). Their
    /// yaw range is then 0.25 rad plus 0.05 rad per metre driven (at most `recovery_yaw_deg`):
    /// odometry keeps the heading well.
    pub recovery_growth_share_of_odometry: f64,
    /// A lost robot searches the whole plan at the first lost scan, then after 1, 3, 7, ...
    /// scans, doubling, at most this many scans apart: a search of an office's plan can take
    /// seconds on two cores, and the windows near the last pose are searched at every scan.
    /// 0 searches the plan at every lost scan.
    pub max_global_search_interval_scans: usize,
    /// The motion model's limits: a step between two scans faster than these is cut to them
    /// before it predicts the next scan (a slide along a corridor must not snowball), m/s ...
    pub max_speed_mps: f64,
    /// ... and degrees per second.
    pub max_turn_rate_deg_s: f64,
    /// Candidates checked by ICP (the best-scoring distinct poses) from each level of a search:
    /// the nearest windows around every hypothesis, the wider ones, the plan.
    pub search_candidates: usize,
    /// The first scan's pose in the plan, `[x_m, y_m, z_m, yaw_deg]`; without it the robot
    /// localises globally (as after a loss). A wrong one is detected and searched around.
    pub initial_pose: Option<[f64; 4]>,
    /// Search the whole plan when the windows around the last pose find nothing, and when no
    /// initial pose is given. Off (as AMCL runs by default), a lost robot only searches near
    /// where it was, and one that never knew waits for an operator's pose (`/initialpose`):
    /// for plans too big to search in a scan period.
    pub global_search: bool,
    /// Measure the floor under the robot in every raw scan (before segmentation). Once fits
    /// have agreed with the measurements on the LiDAR's height above the floor, every fit
    /// starts at that height and the measured tilt, and a fit that leaves the floor and is not
    /// confident is redone in x, y and yaw: a robot on its floor. Off, the height and tilt
    /// are whatever ICP made of the last scan, and a network that drops the floor lets them
    /// wander (BENCHMARKS.md "The floor under the robot"). `icp.dof = "3"` measures the floor
    /// whatever this says.
    pub floor_from_scan: bool,
    /// Predict each scan's pose by the odometry's motion since the last scan, where the bag or
    /// the robot has odometry (`sensors.tf`, `odom_frame` -> `base_frame`), as AMCL does. Off,
    /// or without odometry, the robot is assumed to move on as it did over the last scan.
    pub use_odometry: bool,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        TrackingConfig {
            inlier_distance_m: 0.1,
            min_inlier_share: 0.3,
            min_inlier_share_of_recent: 0.6,
            confident_inlier_share_of_recent: 0.85,
            lost_after_bad_scans: 2,
            recovery_radii_m: vec![1.5, 5.0],
            recovery_yaw_deg: vec![45.0, 180.0],
            recovery_growth_m_per_scan: 0.4,
            recovery_growth_share_of_odometry: 0.2,
            max_global_search_interval_scans: 16,
            max_speed_mps: 3.0,
            max_turn_rate_deg_s: 180.0,
            search_candidates: 32,
            initial_pose: None,
            global_search: true,
            floor_from_scan: true,
            use_odometry: true,
        }
    }
}

impl TrackingConfig {
    pub fn validate(&self) -> Result<(), Problem> {
        require_positive("tracking.inlier_distance_m", self.inlier_distance_m)?;
        require_range("tracking.min_inlier_share", self.min_inlier_share, 0.0..=1.0)?;
        require_range("tracking.min_inlier_share_of_recent", self.min_inlier_share_of_recent, 0.0..=1.0)?;
        require_range(
            "tracking.confident_inlier_share_of_recent",
            self.confident_inlier_share_of_recent,
            self.min_inlier_share_of_recent..=1.0,
        )?;
        if !(1..=100).contains(&self.lost_after_bad_scans) {
            return Err(Problem::new("tracking.lost_after_bad_scans", "must be 1 to 100"));
        }
        if self.recovery_radii_m.len() != self.recovery_yaw_deg.len() || self.recovery_radii_m.len() > 10 {
            return Err(Problem::new(
                "tracking.recovery_radii_m",
                "needs one yaw range in recovery_yaw_deg per radius, at most 10",
            ));
        }
        for r in &self.recovery_radii_m {
            require_range("tracking.recovery_radii_m", *r, 0.1..=1000.0)?;
        }
        for y in &self.recovery_yaw_deg {
            require_range("tracking.recovery_yaw_deg", *y, 0.0..=180.0)?;
        }
        require_range("tracking.recovery_growth_m_per_scan", self.recovery_growth_m_per_scan, 0.0..=10.0)?;
        require_range(
            "tracking.recovery_growth_share_of_odometry",
            self.recovery_growth_share_of_odometry,
            0.0..=10.0,
        )?;
        if self.max_global_search_interval_scans > 10_000 {
            return Err(Problem::new("tracking.max_global_search_interval_scans", "must be 0 to 10000"));
        }
        require_positive("tracking.max_speed_mps", self.max_speed_mps)?;
        require_positive("tracking.max_turn_rate_deg_s", self.max_turn_rate_deg_s)?;
        if !(1..=100).contains(&self.search_candidates) {
            return Err(Problem::new("tracking.search_candidates", "must be 1 to 100"));
        }
        if let Some(pose) = &self.initial_pose
            && !pose.iter().all(|v| v.is_finite())
        {
            return Err(Problem::new("tracking.initial_pose", "must be four finite numbers [x_m, y_m, z_m, yaw_deg]"));
        }
        Ok(())
    }
}

/// Self-supervised labels from the localised scan (paper section 3.2, appendix "Pseudolabel
/// Parameters").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PseudolabelConfig {
    /// A scan point farther than this from the plan is foreground, metres (delta).
    pub distance_threshold_m: f64,
    /// SLIC: roughly this many superpixels per image.
    pub superpixels: usize,
    /// SLIC compactness (scikit-image's meaning).
    pub compactness: f64,
    /// SLIC: Gaussian smoothing before segmentation, pixels.
    pub smoothing_sigma_px: f64,
    /// Superpixels whose projected depths spread more than this are ignored, metres
    /// (the paper used 1.0 in its cluttered office).
    pub max_depth_spread_m: f64,
    /// Label every n-th frame (the paper labels every 3rd).
    pub every_nth_frame: usize,
    /// Each superpixel takes the majority of its points' labels (the paper's SLIC voting).
    /// Off, each point labels only the pixel it projects to: the ablation of the paper's Table 3.
    pub superpixel_voting: bool,
}

impl Default for PseudolabelConfig {
    fn default() -> Self {
        PseudolabelConfig {
            distance_threshold_m: 0.1,
            superpixels: 400,
            compactness: 10.0,
            smoothing_sigma_px: 0.2,
            max_depth_spread_m: 0.5,
            every_nth_frame: 3,
            superpixel_voting: true,
        }
    }
}

impl PseudolabelConfig {
    pub fn validate(&self) -> Result<(), Problem> {
        require_positive("pseudolabel.distance_threshold_m", self.distance_threshold_m)?;
        if self.superpixels < 2 {
            return Err(Problem::new("pseudolabel.superpixels", "must be at least 2"));
        }
        require_positive("pseudolabel.compactness", self.compactness)?;
        require_range("pseudolabel.smoothing_sigma_px", self.smoothing_sigma_px, 0.0..=100.0)?;
        require_positive("pseudolabel.max_depth_spread_m", self.max_depth_spread_m)?;
        if self.every_nth_frame == 0 {
            return Err(Problem::new("pseudolabel.every_nth_frame", "must be at least 1"));
        }
        Ok(())
    }
}

/// Where the network trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrainingDevice {
    /// burn's `flex` CPU backend with planloc's CPU kernels (the default everywhere).
    #[default]
    Cpu,
    /// The GPU through wgpu (Vulkan, Metal, DirectX), burn's own operations. Needs a planloc
    /// built with the `wgpu` feature and an adapter (a GPU, or Mesa's lavapipe).
    Wgpu,
}

impl TrainingDevice {
    /// The name, as in the config and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            TrainingDevice::Cpu => "cpu",
            TrainingDevice::Wgpu => "wgpu",
        }
    }
}

impl std::str::FromStr for TrainingDevice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(TrainingDevice::Cpu),
            "wgpu" => Ok(TrainingDevice::Wgpu),
            other => Err(format!("unknown training device {other:?}: cpu or wgpu")),
        }
    }
}

/// Supervised training of the segmentation network (paper appendix, "Segmentation Training").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainingConfig {
    pub batch_size: usize,
    /// Adam learning rate when pretraining on the source set.
    pub pretrain_learning_rate: f64,
    /// Adam learning rate when adapting to a building.
    pub adapt_learning_rate: f64,
    pub max_epochs: usize,
    /// Stop after this many epochs without a better validation loss.
    pub early_stopping_patience: usize,
    /// Share of frames held out for validation.
    pub validation_fraction: f64,
    /// Multiply the learning rate by this when the validation loss plateaus ...
    pub plateau_factor: f64,
    /// ... for this many epochs.
    pub plateau_patience: usize,
    /// Network input, pixels (multiples of 32). The paper used 480x640.
    pub input_height: u32,
    pub input_width: u32,
    /// Augmentation: random left-right flips.
    pub flip: bool,
    /// Augmentation: brightness jitter, up to this share of full scale.
    pub brightness_jitter: f64,
    /// Augmentation: hue jitter, up to this share of the hue circle.
    pub hue_jitter: f64,
    /// Seed for shuffling, hold-out split and augmentation: same seed, same run.
    pub seed: u64,
    /// Where training runs: the CPU, or the GPU through wgpu.
    pub device: TrainingDevice,
}

impl Default for TrainingConfig {
    fn default() -> Self {
        TrainingConfig {
            batch_size: 10,
            pretrain_learning_rate: 1e-4,
            adapt_learning_rate: 1e-5,
            max_epochs: 100,
            early_stopping_patience: 20,
            validation_fraction: 0.1,
            plateau_factor: 0.5,
            plateau_patience: 5,
            input_height: 480,
            input_width: 640,
            flip: true,
            brightness_jitter: 0.2,
            hue_jitter: 0.05,
            seed: 0,
            device: TrainingDevice::Cpu,
        }
    }
}

impl TrainingConfig {
    pub fn validate(&self) -> Result<(), Problem> {
        if self.batch_size == 0 {
            return Err(Problem::new("training.batch_size", "must be at least 1"));
        }
        require_range("training.pretrain_learning_rate", self.pretrain_learning_rate, 1e-12..=1.0)?;
        require_range("training.adapt_learning_rate", self.adapt_learning_rate, 1e-12..=1.0)?;
        if self.max_epochs == 0 {
            return Err(Problem::new("training.max_epochs", "must be at least 1"));
        }
        require_range("training.validation_fraction", self.validation_fraction, 0.0..=0.5)?;
        require_range("training.plateau_factor", self.plateau_factor, 1e-6..=1.0)?;
        for (key, size) in [("training.input_height", self.input_height), ("training.input_width", self.input_width)] {
            if size == 0 || size % 32 != 0 {
                return Err(Problem::new(key, format!("is {size}, must be a positive multiple of 32")));
            }
        }
        require_range("training.brightness_jitter", self.brightness_jitter, 0.0..=1.0)?;
        require_range("training.hue_jitter", self.hue_jitter, 0.0..=0.5)?;
        Ok(())
    }
}

/// How the cloud learns a new building without forgetting the earlier ones (paper section 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    /// Train on the new building only.
    Finetune,
    /// Mix in a random share of each past building's frames (and the source set).
    Replay,
    /// Fill batches at a fixed new:past ratio from the full past sets.
    ReplayRatio,
    /// Keep the previous model's outputs (cross-entropy to them).
    OutputDistillation,
    /// Keep the previous model's features before the classifier (L2).
    FeatureDistillation,
    /// Elastic weight consolidation with a diagonal Fisher.
    Ewc,
}

impl Strategy {
    pub const ALL: [Strategy; 6] = [
        Strategy::Finetune,
        Strategy::Replay,
        Strategy::ReplayRatio,
        Strategy::OutputDistillation,
        Strategy::FeatureDistillation,
        Strategy::Ewc,
    ];

    /// The name in config files, reports and manifests, e.g. `replay-ratio`.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Finetune => "finetune",
            Strategy::Replay => "replay",
            Strategy::ReplayRatio => "replay-ratio",
            Strategy::OutputDistillation => "output-distillation",
            Strategy::FeatureDistillation => "feature-distillation",
            Strategy::Ewc => "ewc",
        }
    }

    pub fn from_name(name: &str) -> Option<Strategy> {
        Strategy::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// Parses a [`Strategy::name`]; the error lists the names (command-line flags use it).
impl std::str::FromStr for Strategy {
    type Err = String;

    fn from_str(s: &str) -> Result<Strategy, String> {
        Strategy::from_name(s).ok_or_else(|| {
            let names: Vec<&str> = Strategy::ALL.iter().map(|s| s.name()).collect();
            format!("{s:?} is not a strategy ({})", names.join(", "))
        })
    }
}

/// Continual learning across buildings (paper section 4 and its ablation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContinualConfig {
    /// One of finetune, replay, replay-ratio, output-distillation, feature-distillation, ewc.
    pub strategy: Strategy,
    /// Replay: share of each past task's frames kept in its memory buffer.
    pub replay_fraction: f64,
    /// Replay-ratio: new-building frames per past frame in a batch (4 means 4:1).
    pub replay_ratio: f64,
    /// Weight of the distillation term.
    pub distillation_lambda: f64,
    /// Weight of the EWC term.
    pub ewc_lambda: f64,
    /// Frames used to estimate the diagonal Fisher information.
    pub ewc_fisher_frames: usize,
}

impl Default for ContinualConfig {
    fn default() -> Self {
        ContinualConfig {
            strategy: Strategy::Replay,
            replay_fraction: 0.1,
            replay_ratio: 4.0,
            distillation_lambda: 1.0,
            ewc_lambda: 100.0,
            ewc_fisher_frames: 50,
        }
    }
}

impl ContinualConfig {
    pub fn validate(&self) -> Result<(), Problem> {
        require_range("continual.replay_fraction", self.replay_fraction, 0.0..=1.0)?;
        require_positive("continual.replay_ratio", self.replay_ratio)?;
        require_range("continual.distillation_lambda", self.distillation_lambda, 0.0..=1e6)?;
        require_range("continual.ewc_lambda", self.ewc_lambda, 0.0..=1e12)?;
        if self.ewc_fisher_frames == 0 {
            return Err(Problem::new("continual.ewc_fisher_frames", "must be at least 1"));
        }
        Ok(())
    }
}

/// The paper's online mode: learn while the robots drive, one small step per arriving frame,
/// instead of rounds (the cloud's `[rounds]` is then not used). A version is published when
/// the building's hold-out improves by `publish_margin`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnlineLearningConfig {
    /// Learn online instead of in rounds.
    pub enabled: bool,
    /// Buffered pseudolabelled frames added to each step.
    pub buffered_frames_per_step: usize,
    /// Source frames added to each step.
    pub source_frames_per_step: usize,
    pub learning_rate: f64,
    /// When the buffer holds more than this many frames ...
    pub buffer_max_frames: usize,
    /// ... it is cut at random to this many.
    pub buffer_cut_to_frames: usize,
    /// The hold-out is scored after this many steps.
    pub evaluate_every_steps: usize,
    /// A version is published when the hold-out's mIoU is this much above the last published
    /// (or the starting model's).
    pub publish_margin: f64,
    /// The hold-out needs this many frames of the building before it is scored.
    pub min_holdout_frames: usize,
    /// The newest hold-out frames kept per building.
    pub max_holdout_frames: usize,
}

impl Default for OnlineLearningConfig {
    fn default() -> Self {
        OnlineLearningConfig {
            enabled: false,
            buffered_frames_per_step: 9,
            source_frames_per_step: 1,
            learning_rate: 1e-5,
            buffer_max_frames: 500,
            buffer_cut_to_frames: 250,
            evaluate_every_steps: 25,
            publish_margin: 0.01,
            min_holdout_frames: 5,
            max_holdout_frames: 100,
        }
    }
}

impl OnlineLearningConfig {
    pub fn validate(&self) -> Result<(), Problem> {
        require_range("online.learning_rate", self.learning_rate, 1e-12..=1.0)?;
        require_range("online.publish_margin", self.publish_margin, 0.0..=1.0)?;
        // Every frame of a step is a batch row, and the buffer and hold-out are kept in memory.
        for (key, value, max) in [
            ("online.buffered_frames_per_step", self.buffered_frames_per_step, 64),
            ("online.source_frames_per_step", self.source_frames_per_step, 64),
            ("online.buffer_max_frames", self.buffer_max_frames, 100_000),
            ("online.max_holdout_frames", self.max_holdout_frames, 10_000),
            ("online.evaluate_every_steps", self.evaluate_every_steps, 1_000_000),
        ] {
            if value > max {
                return Err(Problem::new(key, format!("is {value}, at most {max}")));
            }
        }
        if self.evaluate_every_steps == 0 {
            return Err(Problem::new("online.evaluate_every_steps", "must be at least 1"));
        }
        if self.min_holdout_frames == 0 || self.min_holdout_frames > self.max_holdout_frames {
            return Err(Problem::new(
                "online.min_holdout_frames",
                format!(
                    "is {}, must be at least 1 and at most max_holdout_frames ({})",
                    self.min_holdout_frames, self.max_holdout_frames
                ),
            ));
        }
        if self.buffer_cut_to_frames == 0 || self.buffer_cut_to_frames >= self.buffer_max_frames {
            return Err(Problem::new(
                "online.buffer_cut_to_frames",
                format!(
                    "is {}, must be at least 1 and below buffer_max_frames ({})",
                    self.buffer_cut_to_frames, self.buffer_max_frames
                ),
            ));
        }
        Ok(())
    }
}
