//! Self-supervised pseudolabels (paper section 3.2 and appendix "Pseudolabel Parameters"): a
//! localised LiDAR scan labels itself against the floorplan, and its labels are spread over the
//! camera images by SLIC superpixels.
//!
//! Plain functions on plain data; no files. Per frame, [`pseudolabel_frame`] composes:
//! 1. [`label_points_by_distance`]: a point farther than delta (0.1 m) from the plan's triangles
//!    (exact distance through the BVH) is foreground, else background;
//! 2. [`project_points`]: the scan into each camera with its calibration, through a z-buffer of
//!    point footprints so that a point behind a nearer surface does not vote (the paper's code has
//!    no z-buffer); the covered pixels are the LiDAR's field of view, [`CameraProjection::fov_mask`];
//! 3. [`crate::slic::slic`] superpixels (about 400, compactness 10, sigma 0.2) and
//!    [`vote_superpixels`]: the majority of the visible points' labels per superpixel; a
//!    superpixel with no point, a tie, or depths spread wider than `max_depth_spread_m` (a
//!    standard deviation, 0.5 m; the paper's office used 1 m) is ignored (255).
//!
//! [`run::PseudolabelRun`] does this over a recording and [`run::PseudolabelSummary`] scores it
//! (pseudolabel mIoU against ground truth over labelled pixels, as the paper's appendix, and the
//! labelled share of the field of view).

pub mod resolution;
pub mod run;
#[cfg(test)]
mod tests;
mod vote;
mod zbuffer;

pub use resolution::LidarResolution;
pub use vote::{VoteCounts, vote_superpixels};
pub use zbuffer::{
    CameraProjection, FOOTPRINT_STEPS, HIDDEN_MARGIN_M, HIDDEN_MARGIN_RELATIVE, ImagePoint, project_points,
};

use crate::localise::projection::LidarToCamera;
use crate::sensors::CameraCalibration;
use crate::slic::{SlicError, SlicParams, Superpixels, slic};
use nalgebra::{Isometry3, Point3};
use planloc_config::PseudolabelConfig;
use planloc_mesh::MeshIndex;
use planloc_protocol::LabelMask;
use rayon::prelude::*;

#[derive(Debug, thiserror::Error)]
pub enum PseudolabelError {
    #[error("pseudolabel config: `{key}` {reason}")]
    Config { key: String, reason: String },
    #[error("{images} image entries for {cameras} cameras: give one (or None) per camera, in calibration order")]
    CameraCount { images: usize, cameras: usize },
    #[error("camera {camera}: {source}")]
    Slic { camera: String, source: SlicError },
}

/// One camera image as [`pseudolabel_frame`] reads it: 8-bit RGB, row-major.
#[derive(Debug, Clone, Copy)]
pub struct RgbImage<'a> {
    pub rgb: &'a [u8],
    pub width: u32,
    pub height: u32,
}

/// A frame's camera images as [`pseudolabel_frame`] reads them (`None` stays `None`).
pub fn rgb_images(images: &[Option<crate::sensors::CameraImage>]) -> Vec<Option<RgbImage<'_>>> {
    images.iter().map(|i| i.as_ref().map(|i| RgbImage { rgb: &i.rgb, width: i.width, height: i.height })).collect()
}

/// The pseudolabels of one camera image.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraPseudolabel {
    /// 0 background, 1 foreground, 255 ignore.
    pub labels: LabelMask,
    /// 255 where a LiDAR point's footprint reaches, 0 elsewhere (the LiDAR's field of view).
    pub fov_mask: Vec<u8>,
    /// Scan points in the image that voted, and those hidden behind a nearer surface.
    pub points_visible: usize,
    pub points_hidden: usize,
    pub votes: VoteCounts,
}

impl CameraPseudolabel {
    /// Pixels inside the field of view, and those of them that carry a label.
    pub fn fov_coverage(&self) -> (u64, u64) {
        let (mut fov, mut labelled) = (0, 0);
        for (&f, &l) in self.fov_mask.iter().zip(self.labels.labels()) {
            if f != 0 {
                fov += 1;
                labelled += u64::from(l != LabelMask::IGNORE);
            }
        }
        (fov, labelled)
    }
}

/// [`LabelMask::BACKGROUND`] when the plan has a triangle within `distance_threshold_m` of the
/// point, [`LabelMask::FOREGROUND`] when it has none; [`LabelMask::IGNORE`] for a non-finite point.
pub fn label_point(plan: &MeshIndex, p_map: &Point3<f64>, distance_threshold_m: f64) -> u8 {
    if !p_map.coords.iter().all(|c| c.is_finite()) {
        return LabelMask::IGNORE;
    }
    // The bounded query prunes every BVH box beyond delta: cheaper than the full distance.
    match plan.closest_point_within(p_map, distance_threshold_m) {
        Some(_) => LabelMask::BACKGROUND,
        None => LabelMask::FOREGROUND,
    }
}

/// [`label_point`] for every point (map frame), in parallel.
pub fn label_points_by_distance(points_map: &[Point3<f64>], plan: &MeshIndex, distance_threshold_m: f64) -> Vec<u8> {
    points_map.par_iter().with_min_len(256).map(|p| label_point(plan, p, distance_threshold_m)).collect()
}

/// The SLIC parameters of a pseudolabel config.
pub fn slic_params(config: &PseudolabelConfig) -> SlicParams {
    SlicParams {
        superpixels: config.superpixels,
        compactness: config.compactness,
        sigma_px: config.smoothing_sigma_px,
        ..SlicParams::default()
    }
}

/// Pseudolabels for every camera of one localised scan. `images` has one entry per camera (same
/// order as `cameras`; `None` where that camera has no image), and the result likewise.
///
/// SLIC of the images runs in parallel with the projection and the distance queries (only points
/// that vote in some camera are queried), on the rayon pool it is called in.
pub fn pseudolabel_frame(
    plan: &MeshIndex,
    cameras: &[CameraCalibration],
    images: &[Option<RgbImage>],
    points_lidar: &[Point3<f64>],
    map_from_lidar: &Isometry3<f64>,
    resolution: &LidarResolution,
    config: &PseudolabelConfig,
) -> Result<Vec<Option<CameraPseudolabel>>, PseudolabelError> {
    config.validate().map_err(|p| PseudolabelError::Config { key: p.key, reason: p.reason })?;
    if images.len() != cameras.len() {
        return Err(PseudolabelError::CameraCount { images: images.len(), cameras: cameras.len() });
    }
    let params = slic_params(config);
    let (superpixels, (projections, point_labels)) = rayon::join(
        || -> Vec<Option<Result<Superpixels, SlicError>>> {
            images
                .par_iter()
                .map(|image| {
                    image.map(|i| {
                        let (width, height) = (i.width as usize, i.height as usize);
                        if config.superpixel_voting {
                            slic(i.rgb, width, height, &params)
                        } else {
                            // Without voting every pixel is a superpixel of its own.
                            Ok(Superpixels {
                                width,
                                height,
                                labels: (0..(width * height) as u32).collect(),
                                count: width * height,
                            })
                        }
                    })
                })
                .collect()
        },
        || {
            let projections: Vec<Option<CameraProjection>> = cameras
                .par_iter()
                .zip(images)
                .map(|(calibration, image)| {
                    let image = image.as_ref()?;
                    let projector = LidarToCamera::for_image(calibration, image.width, image.height);
                    Some(project_points(points_lidar, &projector, resolution))
                })
                .collect();
            let mut voting = vec![false; points_lidar.len()];
            for projection in projections.iter().flatten() {
                for p in &projection.visible {
                    voting[p.point as usize] = true;
                }
            }
            let point_labels: Vec<u8> = points_lidar
                .par_iter()
                .zip(&voting)
                .with_min_len(256)
                .map(|(p, &voting)| {
                    if voting {
                        label_point(plan, &(map_from_lidar * p), config.distance_threshold_m)
                    } else {
                        LabelMask::IGNORE
                    }
                })
                .collect();
            (projections, point_labels)
        },
    );
    let mut out = Vec::with_capacity(cameras.len());
    for ((calibration, superpixels), projection) in cameras.iter().zip(superpixels).zip(projections) {
        let (Some(superpixels), Some(projection)) = (superpixels, projection) else {
            out.push(None);
            continue;
        };
        let superpixels =
            superpixels.map_err(|source| PseudolabelError::Slic { camera: calibration.name.clone(), source })?;
        let (labels, votes) =
            vote_superpixels(&superpixels, &projection.visible, &point_labels, config.max_depth_spread_m);
        out.push(Some(CameraPseudolabel {
            labels,
            fov_mask: projection.fov_mask(),
            points_visible: projection.visible.len(),
            points_hidden: projection.hidden,
            votes,
        }));
    }
    Ok(out)
}

/// Encodes 8-bit RGB (row-major) as PNG.
pub fn rgb_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, image::ImageError> {
    encode_png(rgb, width, height, image::ExtendedColorType::Rgb8)
}

/// Encodes an 8-bit gray image (row-major) as PNG (label, ground-truth and field-of-view masks).
pub fn gray_png(gray: &[u8], width: u32, height: u32) -> Result<Vec<u8>, image::ImageError> {
    encode_png(gray, width, height, image::ExtendedColorType::L8)
}

fn encode_png(
    bytes: &[u8],
    width: u32,
    height: u32,
    color: image::ExtendedColorType,
) -> Result<Vec<u8>, image::ImageError> {
    use image::ImageEncoder;
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png).write_image(bytes, width, height, color)?;
    Ok(png)
}
