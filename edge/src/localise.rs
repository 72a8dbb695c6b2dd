//! The localisation pipeline over a recording: segment, filter, ICP against the plan from the
//! predicted pose, and the error report against ground truth where the bag has it.

use crate::filter::{MaskView, keep_background};
use crate::floorplan::Floorplan;
use crate::icp::{IcpFailure, prepare_scan, register};
use crate::segmenter::ModelSegmenter;
use crate::sensors::{BagSensors, SensorFrame};
use nalgebra::Isometry3;
use planloc_config::IcpConfig;
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;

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
    pub icp_ms: f64,
    pub failure: Option<String>,
}

impl FramePose {
    /// Distance in the x-y plane to the ground truth, millimetres (the paper's error measure).
    pub fn xy_error_mm(&self) -> Option<f64> {
        let gt = self.gt_map_from_lidar?;
        Some((self.map_from_lidar.translation.vector - gt.translation.vector).xy().norm() * 1000.0)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub median: f64,
    pub std: f64,
}

impl Stats {
    pub fn of(values: &[f64]) -> Option<Stats> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        Some(Stats { mean, median: percentile(values, 0.5), std })
    }
}

/// The `q` quantile (0..1) by nearest rank.
pub fn percentile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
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
    pub xy_error_mm: Option<Stats>,
    pub icp_ms: Option<Timing>,
    /// Time the network took for all cameras of a scan (model segmentation only).
    pub segmentation_ms: Option<Timing>,
}

#[derive(Debug, thiserror::Error)]
pub enum LocaliseError {
    #[error("no initial pose: the bag has no ground truth; give one with --initial-pose")]
    NoInitialPose,
    #[error("--segmentation {0} needs camera images, but the bag has no usable camera")]
    NoCameras(&'static str),
    #[error("segmentation network failed: {0}")]
    Model(#[from] planloc_model::ModelError),
}

/// Where to start and how to localise.
#[derive(Debug, Clone)]
pub struct LocaliseOptions {
    pub icp: IcpConfig,
    pub segmentation: Segmentation,
    /// The pose of the first scan; `None` takes the bag's first ground-truth pose.
    pub initial_map_from_lidar: Option<Isometry3<f64>>,
}

/// The points ICP uses for one frame. A network that fails on the frame's images (they do not
/// fit its input) is an error for the whole run: every frame would fail the same way.
pub fn segment_points(
    frame: &SensorFrame,
    sensors: &BagSensors,
    segmentation: &Segmentation,
) -> Result<Vec<nalgebra::Point3<f64>>, planloc_model::ModelError> {
    let masks: Vec<Option<Vec<u8>>> = match segmentation {
        Segmentation::None => return Ok(frame.points_lidar.clone()),
        Segmentation::GroundTruth => {
            frame.images.iter().map(|image| image.as_ref().and_then(|image| image.gt_labels.clone())).collect()
        }
        Segmentation::Model(segmenter) => segmenter.segment(&frame.images)?,
    };
    Ok(keep_background_by_masks(frame, sensors.cameras(), &masks))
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

/// Localisation scan by scan, for a node that gets its scans one at a time: ICP from a
/// constant-velocity prediction of the last two poses (the paper starts from the previous pose;
/// the prediction halves the distance ICP must cover at walking speed).
#[derive(Debug, Clone)]
pub struct Localiser {
    icp: IcpConfig,
    initial_map_from_lidar: Option<Isometry3<f64>>,
    previous: Option<Isometry3<f64>>,
    /// previous_from_current of the last step.
    velocity: Isometry3<f64>,
}

impl Localiser {
    /// `initial_map_from_lidar`: the first scan's pose; `None` takes the first frame's ground truth.
    pub fn new(icp: IcpConfig, initial_map_from_lidar: Option<Isometry3<f64>>) -> Localiser {
        Localiser { icp, initial_map_from_lidar, previous: None, velocity: Isometry3::identity() }
    }

    /// Localises one scan from `points_lidar` (the points segmentation kept).
    pub fn step(
        &mut self,
        plan: &Floorplan,
        frame: &SensorFrame,
        points_lidar: &[nalgebra::Point3<f64>],
    ) -> Result<FramePose, LocaliseError> {
        let prediction = match self.previous {
            Some(previous) => previous * self.velocity,
            None => self.initial_map_from_lidar.or(frame.gt_map_from_lidar).ok_or(LocaliseError::NoInitialPose)?,
        };
        let started = Instant::now();
        let scan = prepare_scan(points_lidar, &self.icp);
        let prepare_ms = started.elapsed().as_secs_f64() * 1e3;
        let result = register(&plan.index, &scan, &prediction, &self.icp);
        let icp_ms = started.elapsed().as_secs_f64() * 1e3;
        tracing::debug!(
            "scan {}: {} points, {} after subsampling, prepare {prepare_ms:.1} ms, {} iterations in {:.1} ms, rms {:.3} m, {:?}",
            frame.index,
            points_lidar.len(),
            scan.points_lidar.len(),
            result.iterations,
            icp_ms - prepare_ms,
            result.rms_residual_m,
            result.failure
        );
        // A failed registration keeps the prediction, unless ICP merely ran out of iterations.
        let map_from_lidar = match &result.failure {
            None | Some(IcpFailure::NoConvergence { .. }) => result.map_from_lidar,
            Some(_) => prediction,
        };
        if let Some(previous) = self.previous {
            self.velocity = previous.inverse() * map_from_lidar;
        }
        self.previous = Some(map_from_lidar);
        Ok(FramePose {
            index: frame.index,
            stamp_ns: frame.stamp_ns,
            map_from_lidar,
            gt_map_from_lidar: frame.gt_map_from_lidar,
            points_used: points_lidar.len(),
            icp_iterations: result.iterations,
            icp_ms,
            failure: result.failure.map(|f| f.to_string()),
        })
    }
}

/// Localises every scan of a bag in the plan. `on_frame` sees each result as it is made (for
/// progress and streaming output).
pub fn localise_bag(
    plan: &Floorplan,
    sensors: &BagSensors,
    options: &LocaliseOptions,
    mut on_frame: impl FnMut(&FramePose),
) -> Result<(Vec<FramePose>, LocaliseReport), LocaliseError> {
    if !matches!(options.segmentation, Segmentation::None) && sensors.cameras().is_empty() {
        return Err(LocaliseError::NoCameras(options.segmentation.name()));
    }
    let mut poses: Vec<FramePose> = Vec::new();
    let mut skipped = 0;
    let mut segment_ms: Vec<f64> = Vec::new();
    let mut localiser = Localiser::new(options.icp.clone(), options.initial_map_from_lidar);
    for frame in sensors.frames() {
        let frame = match frame {
            Ok(frame) => frame,
            Err(e) => {
                tracing::warn!("skipping: {e}");
                skipped += 1;
                continue;
            }
        };
        let segment_started = Instant::now();
        let points = segment_points(&frame, sensors, &options.segmentation)?;
        if matches!(options.segmentation, Segmentation::Model(_)) {
            segment_ms.push(segment_started.elapsed().as_secs_f64() * 1e3);
        }
        let pose = localiser.step(plan, &frame, &points)?;
        on_frame(&pose);
        poses.push(pose);
    }
    let errors: Vec<f64> = poses.iter().filter_map(FramePose::xy_error_mm).collect();
    let times: Vec<f64> = poses.iter().map(|p| p.icp_ms).collect();
    let report = LocaliseReport {
        segmentation: options.segmentation.name().into(),
        frames: poses.len(),
        failures: poses.iter().filter(|p| p.failure.is_some()).count(),
        skipped_frames: skipped,
        xy_error_mm: Stats::of(&errors),
        icp_ms: Timing::of(&times),
        segmentation_ms: Timing::of(&segment_ms),
    };
    Ok((poses, report))
}
