//! One mission over a recording, as a robot runs it: each scan is segmented with the model of
//! that moment, filtered, localised, and every n-th one pseudolabelled. What happens to the
//! labels (the outbox, a folder, nothing) and where the model comes from are the caller's, so
//! the node and offline evaluation share one pipeline.

use crate::floorplan::Floorplan;
use crate::localise::tracking::TrackingState;
use crate::localise::{
    FramePose, LocaliseError, Localiser, Stats, TrackingSummary, TrackingTally, keep_background_by_masks,
    localise_frame,
};
use crate::pseudolabel::{CameraPseudolabel, RgbImage, pseudolabel_frame, resolution::LidarResolution};
use crate::sensors::{BagSensors, CameraCalibration, CameraImage, SensorError, SensorFrame};
use crate::update::Installed;
use nalgebra::Isometry3;
use planloc_config::EdgeConfig;
use planloc_model::IouAccumulator;
use planloc_protocol::LocalisationHealth;
use std::time::{Duration, Instant};

/// How fast a mission plays its recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// At the rate it was recorded (a live robot).
    Recorded,
    /// As fast as the robot can process it.
    Fastest,
}

/// One pseudolabelled camera image of a localised scan.
pub struct LabelledCamera<'a> {
    pub calibration: &'a CameraCalibration,
    pub image: &'a CameraImage,
    pub label: &'a CameraPseudolabel,
    pub map_from_camera: Isometry3<f64>,
    /// The model version the scan was segmented with.
    pub model_version: Option<u64>,
}

/// What the pipeline asks of whoever runs it.
pub trait MissionHooks {
    /// The model to segment the next scan with (`None`: every point goes into ICP).
    fn model(&self) -> Option<Installed>;
    /// A labelled image; true if it was kept (queued), false if dropped.
    fn labelled(&mut self, camera: LabelledCamera<'_>) -> bool;
    /// A pose an operator gave (rviz's `/initialpose`), the LiDAR's in the map, for the scan
    /// stamped `scan_stamp_ns` (a pose stamped later waits for its scan: planloc may be working
    /// off scans that queued during a search): the localiser starts again around it.
    fn operator_pose(&mut self, _scan_stamp_ns: u64) -> Option<Isometry3<f64>> {
        None
    }
    /// After every scan (status, resends, what a live robot publishes): the scan, its pose, the
    /// mission's health so far and each camera's segmentation mask (1 = foreground) if a
    /// model ran.
    fn after_scan(&mut self, _scan: &ScanDone<'_>) {}
}

/// One scan as the pipeline finished it.
pub struct ScanDone<'a> {
    pub frame: &'a SensorFrame,
    /// The points that went into ICP (all of them without a model).
    pub points_kept: &'a [nalgebra::Point3<f64>],
    pub pose: &'a FramePose,
    pub health: &'a LocalisationHealth,
    pub masks: Option<&'a [Option<Vec<u8>>]>,
}

/// A mission logs a line of progress this often, in scans (a minute at 5 Hz is 300).
const PROGRESS_EVERY_SCANS: u64 = 100;

/// What one mission did.
#[derive(Debug, Clone)]
pub struct MissionReport {
    /// Scans localised.
    pub scans: usize,
    /// x-y error of every scan with ground truth, in order, millimetres (for plots).
    pub xy_errors_mm: Vec<f64>,
    pub xy_error_mm: Option<Stats>,
    /// Tails, health, searches and unnoticed losses.
    pub tracking: TrackingSummary,
    pub failures: usize,
    /// Scans that could not be read.
    pub skipped: usize,
    /// The model versions the scans were segmented with, in order, each once per stretch of
    /// scans (`None`: no model or the initial one).
    pub model_versions: Vec<Option<u64>>,
    /// Network mIoU against the bag's ground truth inside the LiDAR's field of view, on the
    /// pseudolabelled scans (when a model ran and the bag has ground truth).
    pub miou_fov: Option<f64>,
    /// Pseudolabel mIoU against the ground truth over labelled pixels.
    pub pseudolabel_miou: Option<f64>,
    pub frames_queued: u64,
    pub frames_dropped: u64,
    /// Poses an operator gave (`/initialpose`) that the localiser started again from.
    pub operator_poses: usize,
    pub duration_secs: f64,
}

/// Runs the pipeline over every scan of a recording.
pub fn run_mission(
    plan: &Floorplan,
    sensors: &BagSensors,
    config: &EdgeConfig,
    pace: Pace,
    hooks: &mut dyn MissionHooks,
) -> Result<MissionReport, LocaliseError> {
    run_mission_on(plan, sensors.cameras(), sensors.frames(), config, pace, hooks)
}

/// Runs the pipeline over `frames` (a recording's or a live robot's) from `cameras`.
pub fn run_mission_on(
    plan: &Floorplan,
    cameras: &[CameraCalibration],
    frames: impl Iterator<Item = Result<SensorFrame, SensorError>>,
    config: &EdgeConfig,
    pace: Pace,
    hooks: &mut dyn MissionHooks,
) -> Result<MissionReport, LocaliseError> {
    let started = Instant::now();
    // No ground truth, as on a robot: the first scan is found by searching the plan (or starts
    // from `tracking.initial_pose`).
    let mut localiser = Localiser::new(config.icp.clone(), config.tracking.clone(), None);
    let every = config.pseudolabel.every_nth_frame.max(1);
    let mut tally = TrackingTally::default();
    let mut report = MissionReport {
        scans: 0,
        xy_errors_mm: Vec::new(),
        xy_error_mm: None,
        tracking: TrackingSummary::of(&[]),
        failures: 0,
        skipped: 0,
        model_versions: Vec::new(),
        miou_fov: None,
        pseudolabel_miou: None,
        frames_queued: 0,
        frames_dropped: 0,
        operator_poses: 0,
        duration_secs: 0.0,
    };
    let (mut network_iou, mut label_iou) = (IouAccumulator::new(2), IouAccumulator::new(2));
    let mut resolution: Option<LidarResolution> = None;
    let mut health = LocalisationHealth::default();
    let mut first_stamp_ns = None;
    let mut deskewer = crate::localise::deskew::Deskewer::new(config.sensors.lidar.deskew);
    for frame in frames {
        let mut frame = match frame {
            Ok(frame) => frame,
            Err(e) => {
                tracing::warn!("skipping a scan: {e}");
                report.skipped += 1;
                continue;
            }
        };
        if pace == Pace::Recorded {
            let first = *first_stamp_ns.get_or_insert(frame.stamp_ns);
            let due = Duration::from_nanos(frame.stamp_ns.saturating_sub(first));
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        deskewer.apply(&mut frame);
        // The model of this moment, for the whole scan: a swap lands between scans.
        let model = hooks.model();
        let masks = match &model {
            Some(installed) => match installed.segmenter.segment(&frame.images) {
                Ok(masks) => Some(masks),
                Err(e) => {
                    tracing::warn!("segmentation failed, using every point: {e}");
                    None
                }
            },
            None => None,
        };
        let points = match &masks {
            Some(masks) => keep_background_by_masks(&frame, cameras, masks),
            None => frame.points_lidar.clone(),
        };
        if let Some(pose) = hooks.operator_pose(frame.stamp_ns) {
            let t = pose.translation;
            tracing::info!("an operator's pose ({:.2}, {:.2}, {:.2}): localising around it", t.x, t.y, t.z);
            localiser.start_again_around(pose);
            report.operator_poses += 1;
        }
        let pose = localise_frame(&mut localiser, plan, &frame, &points)?;
        crate::localise::release_after_search(&pose);
        deskewer.observe(&pose);
        health.frames += 1;
        if let Some(failure) = &pose.failure {
            health.failures += 1;
            health.last_failure = Some(failure.clone());
        }
        health.state = Some(pose.health.state.name().into());
        health.losses += u64::from(pose.health.lost_declared);
        health.relocalisations += u64::from(pose.health.relocalisation.is_some_and(|r| r.found));
        if resolution.is_none() {
            resolution = LidarResolution::estimate(&frame.points_lidar);
        }
        let version = model.as_ref().and_then(|m| m.version);
        // Only a pose the tracker trusts labels images: a wrong pose makes wrong labels.
        let trusted = pose.failure.is_none() && pose.health.state == TrackingState::Tracking;
        if let Some(resolution) = resolution.filter(|_| trusted && frame.index % every == 0) {
            let scores = (&mut network_iou, &mut label_iou);
            let (queued, dropped) = pseudolabel_scan(
                plan,
                cameras,
                config,
                &frame,
                &pose,
                &resolution,
                version,
                masks.as_deref(),
                scores,
                hooks,
            );
            report.frames_queued += queued;
            report.frames_dropped += dropped;
        }
        if report.model_versions.last() != Some(&version) {
            report.model_versions.push(version);
        }
        hooks.after_scan(&ScanDone {
            frame: &frame,
            points_kept: &points,
            pose: &pose,
            health: &health,
            masks: masks.as_deref(),
        });
        tally.add(&pose);
        if health.frames.is_multiple_of(PROGRESS_EVERY_SCANS) {
            tracing::info!(
                "{} scans: {}, {} labelled images queued ({} dropped), model {:?}",
                health.frames,
                pose.health.state.name(),
                report.frames_queued,
                report.frames_dropped,
                version
            );
        }
    }
    report.scans = tally.scans();
    report.tracking = tally.summary();
    report.xy_errors_mm = tally.xy_errors_mm().to_vec();
    report.xy_error_mm = report.tracking.xy_error_mm;
    report.failures = health.failures as usize;
    report.miou_fov = network_iou.miou();
    report.pseudolabel_miou = label_iou.miou();
    report.duration_secs = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Pseudolabels one localised scan and hands each camera's labels to the hooks.
#[allow(clippy::too_many_arguments)]
fn pseudolabel_scan(
    plan: &Floorplan,
    cameras: &[CameraCalibration],
    config: &EdgeConfig,
    frame: &SensorFrame,
    pose: &FramePose,
    resolution: &LidarResolution,
    model_version: Option<u64>,
    masks: Option<&[Option<Vec<u8>>]>,
    (network_iou, label_iou): (&mut IouAccumulator, &mut IouAccumulator),
    hooks: &mut dyn MissionHooks,
) -> (u64, u64) {
    let images: Vec<Option<RgbImage>> = frame
        .images
        .iter()
        .map(|i| i.as_ref().map(|i| RgbImage { rgb: &i.rgb, width: i.width, height: i.height }))
        .collect();
    let labelled = match pseudolabel_frame(
        &plan.index,
        cameras,
        &images,
        &frame.points_lidar,
        &pose.map_from_lidar,
        resolution,
        &config.pseudolabel,
    ) {
        Ok(labelled) => labelled,
        Err(e) => {
            tracing::warn!("scan {} not pseudolabelled: {e}", frame.index);
            return (0, 0);
        }
    };
    let (mut queued, mut dropped) = (0, 0);
    for (c, (calibration, label)) in cameras.iter().zip(labelled).enumerate() {
        let (Some(label), Some(image)) = (label, frame.images[c].as_ref()) else { continue };
        if let Some(gt) = image.gt_labels.as_ref().filter(|gt| gt.len() == label.fov_mask.len()) {
            // Quality where it can be checked (sim data): the network inside the LiDAR's
            // field of view, the pseudolabels over the pixels they label.
            if let Some(mask) = masks.and_then(|m| m[c].as_ref()).filter(|m| m.len() == gt.len()) {
                let inside: Vec<bool> = label.fov_mask.iter().map(|&f| f != 0).collect();
                network_iou.update(mask, gt, Some(&inside));
            }
            let labels = label.labels.labels();
            let labelled: Vec<bool> = labels.iter().map(|&l| l != planloc_protocol::LabelMask::IGNORE).collect();
            label_iou.update(labels, gt, Some(&labelled));
        }
        let camera = LabelledCamera {
            calibration,
            image,
            label: &label,
            map_from_camera: planloc_protocol::compose(&pose.map_from_lidar, &calibration.lidar_from_camera),
            model_version,
        };
        if hooks.labelled(camera) {
            queued += 1;
        } else {
            dropped += 1;
        }
    }
    (queued, dropped)
}

/// Hooks for offline evaluation: one fixed model (or none), labels thrown away.
pub struct FixedModel(pub Option<Installed>);

impl MissionHooks for FixedModel {
    fn model(&self) -> Option<Installed> {
        self.0.clone()
    }
    fn labelled(&mut self, _camera: LabelledCamera<'_>) -> bool {
        true
    }
}
