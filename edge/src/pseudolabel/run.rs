//! Pseudolabels over a recording: [`PseudolabelRun`] yields the labelled frames of a bag, and
//! [`PseudolabelSummary`] scores them (`planloc pseudolabel`'s report).

use super::{CameraPseudolabel, LidarResolution, PseudolabelError, pseudolabel_frame, rgb_images};
use crate::localise::Timing;
use crate::sensors::{BagSensors, CameraImage, Frames, SensorError};
use nalgebra::Isometry3;
use planloc_config::PseudolabelConfig;
use planloc_mesh::MeshIndex;
use planloc_model::IouAccumulator;
use planloc_protocol::LabelMask;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// Where each scan was: the bag's ground truth, or poses from elsewhere by scan index (a
/// localisation run; scans without a pose are skipped).
#[derive(Debug, Clone)]
pub enum PoseSource {
    GroundTruth,
    Given(BTreeMap<usize, Isometry3<f64>>),
}

/// One camera image with its pseudolabels.
#[derive(Debug, Clone)]
pub struct LabelledImage {
    /// Camera name, e.g. `cam0`.
    pub camera: String,
    pub map_from_camera: Isometry3<f64>,
    pub image: CameraImage,
    pub pseudolabel: CameraPseudolabel,
}

/// One labelled scan.
#[derive(Debug, Clone)]
pub struct LabelledFrame {
    pub index: usize,
    pub stamp_ns: u64,
    pub map_from_lidar: Isometry3<f64>,
    /// Cameras that had an image, in calibration order.
    pub images: Vec<LabelledImage>,
    /// Time of [`pseudolabel_frame`] for all cameras, milliseconds.
    pub pseudolabel_ms: f64,
}

/// Why a selected scan got no labels.
#[derive(Debug, thiserror::Error)]
pub enum SkippedFrame {
    #[error(transparent)]
    Unreadable(#[from] SensorError),
    #[error("scan {index}: no pose (no ground truth, or localisation failed there)")]
    NoPose { index: usize },
    #[error("scan {index}: no camera image within the time tolerance")]
    NoImage { index: usize },
    #[error("scan {index}: too few points to tell the LiDAR's resolution")]
    NoResolution { index: usize },
    #[error("scan {index}: {source}")]
    Failed { index: usize, source: PseudolabelError },
}

/// The labelled frames of a bag, every `every_nth_frame`-th scan (by index, from 0).
pub struct PseudolabelRun<'a> {
    plan: &'a MeshIndex,
    sensors: &'a BagSensors,
    frames: Frames<'a>,
    poses: &'a PoseSource,
    config: &'a PseudolabelConfig,
    /// Read off the first usable scan and kept: the sensor does not change.
    resolution: Option<LidarResolution>,
}

impl<'a> PseudolabelRun<'a> {
    pub fn new(
        plan: &'a MeshIndex,
        sensors: &'a BagSensors,
        poses: &'a PoseSource,
        config: &'a PseudolabelConfig,
    ) -> Self {
        PseudolabelRun { plan, sensors, frames: sensors.frames(), poses, config, resolution: None }
    }
}

impl Iterator for PseudolabelRun<'_> {
    type Item = Result<LabelledFrame, SkippedFrame>;

    fn next(&mut self) -> Option<Self::Item> {
        let every = self.config.every_nth_frame.max(1);
        loop {
            let frame = match self.frames.next()? {
                Ok(frame) => frame,
                // A broken scan that would not have been labelled anyway is no loss.
                Err(SensorError::BadFrame { index, .. }) if !index.is_multiple_of(every) => continue,
                Err(e) => return Some(Err(e.into())),
            };
            if !frame.index.is_multiple_of(every) {
                continue;
            }
            let index = frame.index;
            let map_from_lidar = match self.poses {
                PoseSource::GroundTruth => frame.gt_map_from_lidar,
                PoseSource::Given(poses) => poses.get(&index).copied(),
            };
            let Some(map_from_lidar) = map_from_lidar else { return Some(Err(SkippedFrame::NoPose { index })) };
            if frame.images.iter().all(Option::is_none) {
                return Some(Err(SkippedFrame::NoImage { index }));
            }
            if self.resolution.is_none() {
                self.resolution = LidarResolution::estimate(&frame.points_lidar);
            }
            let Some(resolution) = self.resolution else {
                return Some(Err(SkippedFrame::NoResolution { index }));
            };
            let images = rgb_images(&frame.images);
            let cameras = self.sensors.cameras();
            let started = Instant::now();
            let labels = pseudolabel_frame(
                self.plan,
                cameras,
                &images,
                &frame.points_lidar,
                &map_from_lidar,
                &resolution,
                self.config,
            );
            let pseudolabel_ms = started.elapsed().as_secs_f64() * 1e3;
            let labels = match labels {
                Ok(labels) => labels,
                Err(source) => return Some(Err(SkippedFrame::Failed { index, source })),
            };
            drop(images);
            let images = cameras
                .iter()
                .zip(frame.images)
                .zip(labels)
                .filter_map(|((calibration, image), pseudolabel)| {
                    Some(LabelledImage {
                        camera: calibration.name.clone(),
                        map_from_camera: planloc_protocol::compose(&map_from_lidar, &calibration.lidar_from_camera),
                        image: image?,
                        pseudolabel: pseudolabel?,
                    })
                })
                .collect();
            return Some(Ok(LabelledFrame { index, stamp_ns: frame.stamp_ns, map_from_lidar, images, pseudolabel_ms }));
        }
    }
}

/// Adds one image's pseudolabels to an IoU tally against ground truth, over the pixels that carry
/// a pseudolabel (and a ground-truth label): the paper's pseudolabel mIoU. Returns false (and
/// counts nothing) when the sizes differ.
pub fn add_agreement(iou: &mut IouAccumulator, labels: &LabelMask, gt_labels: &[u8]) -> bool {
    if gt_labels.len() != labels.labels().len() {
        return false;
    }
    let labelled: Vec<bool> = labels.labels().iter().map(|&l| l != LabelMask::IGNORE).collect();
    iou.update(labels.labels(), gt_labels, Some(&labelled));
    true
}

/// Running totals of a pseudolabel run.
pub struct PseudolabelSummary {
    iou: IouAccumulator,
    frames: usize,
    images: usize,
    gt_images: usize,
    skipped_frames: usize,
    pixels: u64,
    labelled_pixels: u64,
    fov_pixels: u64,
    labelled_fov_pixels: u64,
    points_visible: u64,
    points_hidden: u64,
    votes: super::VoteCounts,
    pseudolabel_ms: Vec<f64>,
}

impl Default for PseudolabelSummary {
    fn default() -> Self {
        PseudolabelSummary {
            iou: IouAccumulator::new(2),
            frames: 0,
            images: 0,
            gt_images: 0,
            skipped_frames: 0,
            pixels: 0,
            labelled_pixels: 0,
            fov_pixels: 0,
            labelled_fov_pixels: 0,
            points_visible: 0,
            points_hidden: 0,
            votes: super::VoteCounts::default(),
            pseudolabel_ms: Vec::new(),
        }
    }
}

/// What `planloc pseudolabel` writes to `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct PseudolabelReport {
    /// Scans labelled.
    pub frames: usize,
    /// Camera images labelled.
    pub images: usize,
    /// Selected scans that got no labels (unreadable, no pose, no image).
    pub skipped_frames: usize,
    /// Images with ground truth, which the IoU figures are over.
    pub gt_images: usize,
    /// Mean IoU of background and foreground against ground truth over labelled pixels.
    pub pseudolabel_miou: Option<f64>,
    pub iou_background: Option<f64>,
    pub iou_foreground: Option<f64>,
    /// Labelled share of the LiDAR field-of-view pixels.
    pub coverage: Option<f64>,
    /// Labelled share of all pixels (labels may reach past the field of view with their superpixel).
    pub labelled_share: Option<f64>,
    /// Share of the image's points hidden behind a nearer surface (they did not vote).
    pub hidden_point_share: Option<f64>,
    /// Superpixels over all images, and what became of them.
    pub superpixels: super::VoteCounts,
    /// Time of the pseudolabel step per scan (all cameras), milliseconds.
    pub ms_per_frame: Option<Timing>,
}

fn share(part: u64, whole: u64) -> Option<f64> {
    (whole > 0).then(|| part as f64 / whole as f64)
}

impl PseudolabelSummary {
    pub fn add(&mut self, frame: &LabelledFrame) {
        self.frames += 1;
        self.pseudolabel_ms.push(frame.pseudolabel_ms);
        for image in &frame.images {
            let labels = &image.pseudolabel.labels;
            self.images += 1;
            if let Some(gt) = &image.image.gt_labels
                && add_agreement(&mut self.iou, labels, gt)
            {
                self.gt_images += 1;
            }
            let (fov, labelled_fov) = image.pseudolabel.fov_coverage();
            self.fov_pixels += fov;
            self.labelled_fov_pixels += labelled_fov;
            self.pixels += labels.labels().len() as u64;
            self.labelled_pixels += labels.labels().iter().filter(|&&l| l != LabelMask::IGNORE).count() as u64;
            self.points_visible += image.pseudolabel.points_visible as u64;
            self.points_hidden += image.pseudolabel.points_hidden as u64;
            let (v, total) = (image.pseudolabel.votes, &mut self.votes);
            total.superpixels += v.superpixels;
            total.labelled += v.labelled;
            total.without_points += v.without_points;
            total.spread_out += v.spread_out;
            total.tied += v.tied;
        }
    }

    /// Counts a selected scan that got no labels.
    pub fn skip(&mut self) {
        self.skipped_frames += 1;
    }

    pub fn report(&self) -> PseudolabelReport {
        let iou = self.iou.iou();
        PseudolabelReport {
            frames: self.frames,
            images: self.images,
            skipped_frames: self.skipped_frames,
            gt_images: self.gt_images,
            pseudolabel_miou: self.iou.miou(),
            iou_background: iou.first().copied().flatten(),
            iou_foreground: iou.get(1).copied().flatten(),
            coverage: share(self.labelled_fov_pixels, self.fov_pixels),
            labelled_share: share(self.labelled_pixels, self.pixels),
            hidden_point_share: share(self.points_hidden, self.points_hidden + self.points_visible),
            superpixels: self.votes,
            ms_per_frame: Timing::of(&self.pseudolabel_ms),
        }
    }
}
