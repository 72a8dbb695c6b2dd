//! Localisation in the floorplan, scan by scan. The parts, each plain functions on plain data:
//! [`icp`] (point-to-plane registration against the plan, through [`kdtree`] normals),
//! [`filter`] (only background points go into ICP), [`projection`] (LiDAR points into camera
//! pixels, to read the segmentation at each point), [`tracking`] (ICP from the predicted pose,
//! a health score per scan, recovery when lost) and [`relocalise`] (the search over x, y and
//! yaw that finds the robot with no pose to start from).
//!
//! This file is the pipeline over a recording: segment, filter, track, and the report against
//! ground truth where the bag has it, tails and unnoticed losses included. Start reading at
//! [`localise_bag`], then [`tracking::Localiser::localise`].

pub mod deskew;
pub mod filter;
pub mod floor;
pub mod icp;
pub mod kdtree;
pub mod projection;
pub mod relocalise;
pub mod tracking;

use crate::floorplan::Floorplan;
use crate::segmenter::ModelSegmenter;
use crate::sensors::{BagSensors, SensorFrame};
use filter::{MaskView, cameras_seeing_points, keep_background};
use nalgebra::Isometry3;
use planloc_config::{IcpConfig, TrackingConfig};
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;
pub use tracking::Localiser;
use tracking::{Relocalisation, ScanHealth, TrackingError, TrackingState};

/// A pose farther than this from the truth is lost; one not flagged is an unnoticed loss.
pub const LOSS_THRESHOLD_M: f64 = 0.3;

/// Which scan points go into ICP.
#[derive(Debug, Clone)]
pub enum Segmentation {
    /// Every point (the paper's "no segmentation" baseline).
    None,
    /// Points the bag's ground-truth labels call background: the oracle upper bound.
    GroundTruth,
    /// Points the network calls background: what a robot does.
    Model(Arc<ModelSegmenter>),
}

impl Segmentation {
    pub fn name(&self) -> &'static str {
        match self {
            Segmentation::None => "none",
            Segmentation::GroundTruth => "gt",
            Segmentation::Model(_) => "model",
        }
    }
}

/// The localisation of one scan.
#[derive(Debug, Clone, Serialize)]
pub struct FramePose {
    pub index: usize,
    pub stamp_ns: u64,
    #[serde(skip)]
    pub map_from_lidar: Isometry3<f64>,
    #[serde(skip)]
    pub gt_map_from_lidar: Option<Isometry3<f64>>,
    /// Points after segmentation, before subsampling.
    pub points_used: usize,
    pub icp_iterations: usize,
    /// Localisation time of the scan (registration, scoring and any search), milliseconds.
    pub icp_ms: f64,
    pub failure: Option<String>,
    pub health: ScanHealth,
}

impl FramePose {
    /// Distance in the x-y plane to the ground truth, millimetres (the paper's error measure).
    pub fn xy_error_mm(&self) -> Option<f64> {
        let gt = self.gt_map_from_lidar?;
        Some((self.map_from_lidar.translation.vector - gt.translation.vector).xy().norm() * 1000.0)
    }

    /// Heading error against the ground truth, degrees (0 to 180).
    pub fn yaw_error_deg(&self) -> Option<f64> {
        let gt = self.gt_map_from_lidar?;
        let (_, _, yaw) = self.map_from_lidar.rotation.euler_angles();
        let (_, _, gt_yaw) = gt.rotation.euler_angles();
        Some(crate::localise::relocalise::normalise_angle(yaw - gt_yaw).abs().to_degrees())
    }

    /// A pose more than [`LOSS_THRESHOLD_M`] from the truth that its health did not flag.
    pub fn unnoticed_loss(&self) -> Option<bool> {
        Some(self.xy_error_mm()? > LOSS_THRESHOLD_M * 1e3 && !self.health.state.flagged())
    }
}

/// A distribution's summary: centre, spread and tail.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub median: f64,
    pub std: f64,
    pub p95: f64,
    pub max: f64,
}

impl Stats {
    pub fn of(values: &[f64]) -> Option<Stats> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Some(Stats { mean, median: nearest_rank(&sorted, 0.5), std, p95: nearest_rank(&sorted, 0.95), max })
    }
}

/// A search for the robot at one scan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RelocalisationEvent {
    pub index: usize,
    #[serde(flatten)]
    pub search: Relocalisation,
}

/// How a drive went: error tails, the tracker's own view, and what it missed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackingSummary {
    /// x-y error, millimetres (ground truth only).
    pub xy_error_mm: Option<Stats>,
    /// Share of scans more than 100 mm off in x-y.
    pub share_over_100mm: Option<f64>,
    /// Heading error, degrees.
    pub yaw_error_deg: Option<Stats>,
    /// Scans in each state.
    pub scans_tracking: usize,
    pub scans_weak: usize,
    pub scans_suspect: usize,
    pub scans_ambiguous: usize,
    pub scans_lost: usize,
    /// Times the robot declared itself lost.
    pub losses_flagged: usize,
    /// Poses more than 0.3 m off that were not flagged: the worst outcome (ground truth only).
    pub unnoticed_losses: Option<usize>,
    /// The first of them (up to 20), by scan index.
    pub unnoticed_loss_scans: Vec<usize>,
    /// Searches for the robot, initial ones included.
    pub searches: usize,
    /// The first searches (up to 1000) and the time each took.
    pub relocalisations: Vec<RelocalisationEvent>,
}

/// Searches kept by name in a summary; later ones are only counted.
const MAX_SEARCHES_LISTED: usize = 1000;
/// Unnoticed losses listed by scan index in a summary; later ones are only counted.
const MAX_UNNOTICED_LISTED: usize = 20;

/// A drive's running totals, added to scan by scan, so that nothing keeps the poses: a mission
/// of hours must not grow the robot's memory. Per scan it keeps three numbers for the tails
/// (x-y error, yaw error, localisation time: 24 bytes, 0.4 MiB an hour at 5 Hz); the rest are
/// counts and the first searches.
#[derive(Debug, Clone, Default)]
pub struct TrackingTally {
    scans: usize,
    failures: usize,
    xy_errors_mm: Vec<f64>,
    yaw_errors_deg: Vec<f64>,
    icp_ms: Vec<f64>,
    /// Scans in each [`TrackingState`]: tracking, weak, suspect, ambiguous, lost.
    scans_in_state: [usize; 5],
    losses_flagged: usize,
    unnoticed_losses: usize,
    unnoticed_loss_scans: Vec<usize>,
    searches: usize,
    relocalisations: Vec<RelocalisationEvent>,
}

impl TrackingTally {
    pub fn add(&mut self, pose: &FramePose) {
        self.scans += 1;
        self.failures += usize::from(pose.failure.is_some());
        self.xy_errors_mm.extend(pose.xy_error_mm());
        self.yaw_errors_deg.extend(pose.yaw_error_deg());
        self.icp_ms.push(pose.icp_ms);
        self.scans_in_state[state_slot(pose.health.state)] += 1;
        self.losses_flagged += usize::from(pose.health.lost_declared);
        if pose.unnoticed_loss() == Some(true) {
            self.unnoticed_losses += 1;
            if self.unnoticed_loss_scans.len() < MAX_UNNOTICED_LISTED {
                self.unnoticed_loss_scans.push(pose.index);
            }
        }
        if let Some(search) = pose.health.relocalisation {
            self.searches += 1;
            if self.relocalisations.len() < MAX_SEARCHES_LISTED {
                self.relocalisations.push(RelocalisationEvent { index: pose.index, search });
            }
        }
    }

    pub fn scans(&self) -> usize {
        self.scans
    }

    pub fn failures(&self) -> usize {
        self.failures
    }

    /// x-y error of every scan with ground truth, in scan order, millimetres.
    pub fn xy_errors_mm(&self) -> &[f64] {
        &self.xy_errors_mm
    }

    /// Localisation time of every scan, milliseconds.
    pub fn icp_ms(&self) -> &[f64] {
        &self.icp_ms
    }

    pub fn summary(&self) -> TrackingSummary {
        let count = |state| self.scans_in_state[state_slot(state)];
        let errors = &self.xy_errors_mm;
        let has_truth = !errors.is_empty();
        TrackingSummary {
            xy_error_mm: Stats::of(errors),
            share_over_100mm: has_truth
                .then(|| errors.iter().filter(|&&e| e > 100.0).count() as f64 / errors.len() as f64),
            yaw_error_deg: Stats::of(&self.yaw_errors_deg),
            scans_tracking: count(TrackingState::Tracking),
            scans_weak: count(TrackingState::Weak),
            scans_suspect: count(TrackingState::Suspect),
            scans_ambiguous: count(TrackingState::Ambiguous),
            scans_lost: count(TrackingState::Lost),
            losses_flagged: self.losses_flagged,
            unnoticed_losses: has_truth.then_some(self.unnoticed_losses),
            unnoticed_loss_scans: self.unnoticed_loss_scans.clone(),
            searches: self.searches,
            relocalisations: self.relocalisations.clone(),
        }
    }
}

fn state_slot(state: TrackingState) -> usize {
    match state {
        TrackingState::Tracking => 0,
        TrackingState::Weak => 1,
        TrackingState::Suspect => 2,
        TrackingState::Ambiguous => 3,
        TrackingState::Lost => 4,
    }
}

impl TrackingSummary {
    pub fn of(poses: &[FramePose]) -> TrackingSummary {
        let mut tally = TrackingTally::default();
        for pose in poses {
            tally.add(pose);
        }
        tally.summary()
    }

    /// One line for the console: the tail, the flags, and any unnoticed loss by name.
    pub fn describe(&self) -> String {
        let mut line = match &self.xy_error_mm {
            Some(e) => format!(
                "x-y error mean {:.1} / median {:.1} / p95 {:.1} / max {:.1} mm, {:.1} % over 100 mm",
                e.mean,
                e.median,
                e.p95,
                e.max,
                100.0 * self.share_over_100mm.unwrap_or(0.0)
            ),
            None => "no ground truth".to_owned(),
        };
        if let Some(yaw) = &self.yaw_error_deg {
            line += &format!("; yaw p95 {:.2} / max {:.2} deg", yaw.p95, yaw.max);
        }
        let found: Vec<&RelocalisationEvent> = self.relocalisations.iter().filter(|r| r.search.found).collect();
        line += &format!(
            "; {} weak, {} suspect, {} ambiguous, {} lost scans; {} losses flagged; {} searches ({} found",
            self.scans_weak,
            self.scans_suspect,
            self.scans_ambiguous,
            self.scans_lost,
            self.losses_flagged,
            self.searches,
            found.len()
        );
        if let Some(slowest) = self.relocalisations.iter().map(|r| r.search.ms).reduce(f64::max) {
            line += &format!(", slowest {slowest:.0} ms");
        }
        line += ")";
        match self.unnoticed_losses {
            Some(0) => line += "; no unnoticed loss",
            Some(n) => {
                line += &format!(
                    "; UNNOTICED LOSSES: {n} scans more than 0.3 m off and not flagged, from scan {:?}",
                    self.unnoticed_loss_scans
                )
            }
            None => {}
        }
        line
    }
}

/// The `q` quantile (0..1) by nearest rank.
pub fn percentile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    nearest_rank(&sorted, q)
}

/// The `q` quantile of sorted, non-empty values by nearest rank.
fn nearest_rank(sorted: &[f64], q: f64) -> f64 {
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Timing {
    pub median: f64,
    pub p95: f64,
}

impl Timing {
    pub fn of(values_ms: &[f64]) -> Option<Timing> {
        (!values_ms.is_empty()).then(|| Timing { median: percentile(values_ms, 0.5), p95: percentile(values_ms, 0.95) })
    }
}

/// What `planloc localise --json` writes.
#[derive(Debug, Clone, Serialize)]
pub struct LocaliseReport {
    pub segmentation: String,
    /// Scans localised (bad scans excluded).
    pub frames: usize,
    /// Scans where ICP failed; the predicted pose was kept.
    pub failures: usize,
    /// Scans that could not be read (malformed messages).
    pub skipped_frames: usize,
    /// Why the bag stopped before its end (a corrupt chunk, a truncated file): the work is
    /// partial. `None`: read to the end.
    pub ended_early: Option<String>,
    /// Errors, tails, health and searches (`xy_error_mm` and the rest at the top level).
    #[serde(flatten)]
    pub tracking: TrackingSummary,
    pub icp_ms: Option<Timing>,
    /// Time the network took for all cameras of a scan (model segmentation only).
    pub segmentation_ms: Option<Timing>,
}

#[derive(Debug, thiserror::Error)]
pub enum LocaliseError {
    #[error("the bag has no ground-truth pose to start from")]
    NoGroundTruthStart,
    #[error(transparent)]
    Tracking(#[from] TrackingError),
    #[error("--segmentation {0} needs camera images, but the bag has no usable camera")]
    NoCameras(&'static str),
    #[error("segmentation network failed: {0}")]
    Model(#[from] planloc_model::ModelError),
}

/// Where the first scan's pose comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InitialPose {
    /// Found by searching the plan, as a robot must (or from `tracking.initial_pose`).
    Search,
    /// Given (an operator's estimate); checked against the scan and searched around if wrong.
    Given(Isometry3<f64>),
    /// The bag's first ground-truth pose: for experiments on tracking alone.
    GroundTruth,
}

/// Where to start and how to localise.
#[derive(Debug, Clone)]
pub struct LocaliseOptions {
    pub icp: IcpConfig,
    pub tracking: TrackingConfig,
    pub segmentation: Segmentation,
    pub initial: InitialPose,
}

/// What segmentation made of one frame: the points it kept as background (`None` for
/// `Segmentation::None`: ICP uses every point of the frame), and each camera's label mask (at
/// the image's size, 0 background and 1 foreground; `None` where the camera had no image, and
/// for `Segmentation::None`).
pub struct Segmented {
    pub kept: Option<Vec<nalgebra::Point3<f64>>>,
    pub masks: Vec<Option<Vec<u8>>>,
}

impl Segmented {
    /// The points ICP uses: those kept, or every point of `frame` where it was not segmented.
    pub fn points<'a>(&'a self, frame: &'a SensorFrame) -> &'a [nalgebra::Point3<f64>] {
        self.kept.as_deref().unwrap_or(&frame.points_lidar)
    }
}

/// Segments one frame. A network that fails on the frame's images (they do not fit its input)
/// is an error for the whole run: every frame would fail the same way.
pub fn segment_points(
    frame: &SensorFrame,
    sensors: &BagSensors,
    segmentation: &Segmentation,
) -> Result<Segmented, planloc_model::ModelError> {
    let masks: Vec<Option<Vec<u8>>> = match segmentation {
        Segmentation::None => {
            return Ok(Segmented { kept: None, masks: vec![None; frame.images.len()] });
        }
        Segmentation::GroundTruth => {
            frame.images.iter().map(|image| image.as_ref().and_then(|image| image.gt_labels.clone())).collect()
        }
        Segmentation::Model(segmenter) => {
            segmenter.segment_cameras(&frame.images, &cameras_seeing_points(&frame.points_lidar, sensors.cameras()))?
        }
    };
    Ok(Segmented { kept: Some(keep_background_by_masks(frame, sensors.cameras(), &masks)), masks })
}

/// The points of `frame` that one of its cameras' masks (at the image's size) calls background.
pub fn keep_background_by_masks(
    frame: &SensorFrame,
    cameras: &[crate::sensors::CameraCalibration],
    masks: &[Option<Vec<u8>>],
) -> Vec<nalgebra::Point3<f64>> {
    let views: Vec<Option<MaskView>> = frame
        .images
        .iter()
        .zip(masks)
        .map(|(image, mask)| {
            let (image, labels) = (image.as_ref()?, mask.as_deref()?);
            Some(MaskView { width: image.width, height: image.height, labels })
        })
        .collect();
    keep_background(&frame.points_lidar, cameras, &views)
}

/// Localises one frame with `localiser` from the points segmentation kept (`None`: the frame
/// was not segmented, and all of its points are registered).
pub fn localise_frame(
    localiser: &mut Localiser,
    plan: &Floorplan,
    frame: &SensorFrame,
    kept_lidar: Option<&[nalgebra::Point3<f64>]>,
) -> Result<FramePose, LocaliseError> {
    let started = Instant::now();
    let step = localiser.step(plan, frame.stamp_ns, frame.odom_from_lidar, kept_lidar, &frame.points_lidar)?;
    let points_lidar = kept_lidar.unwrap_or(&frame.points_lidar);
    let icp_ms = started.elapsed().as_secs_f64() * 1e3;
    tracing::debug!(
        "scan {}: {} points, {} registered, {} iterations, {icp_ms:.1} ms, {:?}, inliers {:.2}, through {:.2}, rms {:.3} m, constraint {:.0?}, {:?}",
        frame.index,
        points_lidar.len(),
        step.points_registered,
        step.icp_iterations,
        step.health.state,
        step.health.inlier_share,
        step.health.see_through_share,
        step.health.rms_residual_m,
        step.health.constraint,
        step.failure
    );
    Ok(FramePose {
        index: frame.index,
        stamp_ns: frame.stamp_ns,
        map_from_lidar: step.map_from_lidar,
        gt_map_from_lidar: frame.gt_map_from_lidar,
        points_used: points_lidar.len(),
        icp_iterations: step.icp_iterations,
        icp_ms,
        failure: step.failure.map(|f| f.to_string()),
        health: step.health,
    })
}

/// Localises every scan of a bag in the plan. `on_frame` gets each result as it is made (for
/// progress and streaming output); nothing here keeps the poses, so memory stays flat however
/// long the bag is.
pub fn localise_bag(
    plan: &Floorplan,
    sensors: &BagSensors,
    options: &LocaliseOptions,
    mut on_frame: impl FnMut(FramePose),
) -> Result<LocaliseReport, LocaliseError> {
    localise_bag_showing(plan, sensors, options, |pose, _, _| on_frame(pose))
}

/// [`localise_bag`], with each scan's frame and what segmentation made of it handed to
/// `on_frame` beside the pose (for a viewer's output).
/// After a search, its working memory (a few MiB in each worker thread) goes back to the
/// system: otherwise the process keeps every search's peak to the end of the mission.
pub fn release_after_search(pose: &FramePose) {
    if pose.health.relocalisation.is_some() {
        planloc_model::release_freed_memory();
    }
}

pub fn localise_bag_showing(
    plan: &Floorplan,
    sensors: &BagSensors,
    options: &LocaliseOptions,
    mut on_frame: impl FnMut(FramePose, &SensorFrame, &Segmented),
) -> Result<LocaliseReport, LocaliseError> {
    if !matches!(options.segmentation, Segmentation::None) && sensors.cameras().is_empty() {
        return Err(LocaliseError::NoCameras(options.segmentation.name()));
    }
    let mut tally = TrackingTally::default();
    let mut skipped = 0;
    let mut ended_early = None;
    let mut segment_ms: Vec<f64> = Vec::new();
    let mut localiser: Option<Localiser> = None;
    let mut deskewer = deskew::Deskewer::new(sensors.deskews());
    for frame in sensors.frames() {
        let mut frame = match frame {
            Ok(frame) => frame,
            Err(e) => {
                tracing::warn!("skipping: {e}");
                if matches!(e, crate::sensors::SensorError::Bag(_)) {
                    ended_early = Some(e.to_string());
                } else {
                    skipped += 1;
                }
                continue;
            }
        };
        deskewer.apply(&mut frame);
        let segment_started = Instant::now();
        let segmented = segment_points(&frame, sensors, &options.segmentation)?;
        if matches!(options.segmentation, Segmentation::Model(_)) {
            segment_ms.push(segment_started.elapsed().as_secs_f64() * 1e3);
        }
        let localiser = match &mut localiser {
            Some(localiser) => localiser,
            None => {
                let initial = match options.initial {
                    InitialPose::Search => None,
                    InitialPose::Given(pose) => Some(pose),
                    InitialPose::GroundTruth => Some(frame.gt_map_from_lidar.ok_or(LocaliseError::NoGroundTruthStart)?),
                };
                localiser.insert(Localiser::new(options.icp.clone(), options.tracking.clone(), initial))
            }
        };
        let pose = localise_frame(localiser, plan, &frame, segmented.kept.as_deref())?;
        release_after_search(&pose);
        deskewer.observe(&pose);
        tally.add(&pose);
        on_frame(pose, &frame, &segmented);
    }
    let tracking = tally.summary();
    if tracking.unnoticed_losses.is_some_and(|n| n > 0) {
        tracing::warn!("{}", tracking.describe());
    }
    Ok(LocaliseReport {
        segmentation: options.segmentation.name().into(),
        frames: tally.scans(),
        failures: tally.failures(),
        skipped_frames: skipped,
        ended_early,
        tracking,
        icp_ms: Timing::of(tally.icp_ms()),
        segmentation_ms: Timing::of(&segment_ms),
    })
}
