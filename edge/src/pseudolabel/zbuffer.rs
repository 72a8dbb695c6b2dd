//! A scan in one camera image, through a z-buffer of point footprints.
//!
//! LiDAR returns are sparse in an image (16 rings 2° apart are about 11 pixels apart at 480x640),
//! so a one-pixel z-buffer would let a far point that the camera cannot see (it looks past an
//! edge only the LiDAR, mounted elsewhere, sees around) fall between the pixels of a nearer
//! surface's points and vote. Each point therefore covers a footprint: the part of its LiDAR cell
//! (one azimuth step by one elevation step, centred on it) of [`FOOTPRINT_STEPS`] steps either
//! side, mapped into the image by projecting its neighbours one step away (so distortion, the
//! image position and the camera's offset from the LiDAR are accounted for), as the bounding box
//! of that parallelogram. Footprints of neighbouring returns overlap, so a surface leaves no gaps,
//! but stop short of the neighbours' own pixels, so a receding surface (a floor seen at a grazing
//! angle) does not hide itself. A point is hidden when a footprint nearer by more than
//! [`HIDDEN_MARGIN_M`] plus [`HIDDEN_MARGIN_RELATIVE`] of its range covers its pixel. The pixels
//! any footprint covers are the LiDAR's field of view in that image.

use super::LidarResolution;
use crate::localise::projection::LidarToCamera;
use nalgebra::Point3;

/// Half the footprint of a point, in LiDAR steps: over 0.5 so neighbours' footprints overlap,
/// under 1 so they do not reach a neighbour's pixel.
pub const FOOTPRINT_STEPS: f64 = 0.6;
/// A point is hidden when something covers its pixel nearer by more than this ...
pub const HIDDEN_MARGIN_M: f64 = 0.1;
/// ... plus this share of the point's range (neighbours on a surface at a grazing angle differ
/// in range by a few per cent).
pub const HIDDEN_MARGIN_RELATIVE: f64 = 0.1;
/// Footprints are capped at this share of the image width and height (a point right in front of
/// the lens would otherwise cover everything).
const MAX_FOOTPRINT_SHARE: f64 = 0.25;

/// A scan point in one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImagePoint {
    /// Index into the scan.
    pub point: u32,
    /// Row-major pixel index (row * width + column) of the point's own pixel.
    pub pixel: u32,
    /// Distance from the camera centre, metres.
    pub range_m: f32,
}

/// Where the points of a scan land in one camera image.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraProjection {
    pub width: u32,
    pub height: u32,
    /// The points the camera sees (they vote), in scan order.
    pub visible: Vec<ImagePoint>,
    /// Points in the image but hidden behind a nearer surface.
    pub hidden: usize,
    /// The z-buffer: range of the nearest footprint over each pixel, infinite where none reaches.
    pub nearest_range_m: Vec<f32>,
}

impl CameraProjection {
    /// 255 where a scan point's footprint reaches (the LiDAR's field of view), 0 elsewhere.
    pub fn fov_mask(&self) -> Vec<u8> {
        self.nearest_range_m.iter().map(|r| if r.is_finite() { 255 } else { 0 }).collect()
    }
}

/// Projects a scan (LiDAR frame) into one camera and z-buffers it (see the module docs).
pub fn project_points(
    points_lidar: &[Point3<f64>],
    projector: &LidarToCamera,
    resolution: &LidarResolution,
) -> CameraProjection {
    let (width, height) = (projector.camera.width, projector.camera.height);
    let mut nearest_range_m = vec![f32::INFINITY; width as usize * height as usize];
    let mut in_image: Vec<ImagePoint> = Vec::new();
    let steps = Steps {
        azimuth: resolution.azimuth_step_rad.sin_cos(),
        elevation: resolution.elevation_step_rad.sin_cos(),
        centre_px: [
            projector.camera.fx * resolution.azimuth_step_rad,
            projector.camera.fy * resolution.elevation_step_rad,
        ],
    };
    // At least the point's own pixel, also in images a pixel or two across.
    let (max_half_width, max_half_height) =
        ((MAX_FOOTPRINT_SHARE * width as f64).max(0.5), (MAX_FOOTPRINT_SHARE * height as f64).max(0.5));
    for (i, p_lidar) in points_lidar.iter().enumerate() {
        let Some(([u, v], p_camera)) = projector.project(p_lidar) else { continue };
        let range_m = p_camera.coords.norm() as f32;
        let [half_width, half_height] = footprint_px(projector, p_lidar, [u, v], &steps);
        let (half_width, half_height) =
            (half_width.clamp(0.5, max_half_width), half_height.clamp(0.5, max_half_height));
        // Pixel centres within the footprint; it always holds the point's own pixel.
        let col0 = (u - half_width).ceil().max(0.0) as usize;
        let col1 = ((u + half_width).floor() as usize).min(width as usize - 1);
        let row0 = (v - half_height).ceil().max(0.0) as usize;
        let row1 = ((v + half_height).floor() as usize).min(height as usize - 1);
        if col0 > col1 || row0 > row1 {
            continue;
        }
        for row in row0..=row1 {
            for nearest in &mut nearest_range_m[row * width as usize + col0..=row * width as usize + col1] {
                *nearest = nearest.min(range_m);
            }
        }
        let (col, row) = ((u + 0.5).floor() as u32, (v + 0.5).floor() as u32);
        if col < width && row < height {
            in_image.push(ImagePoint { point: i as u32, pixel: row * width + col, range_m });
        }
    }
    let before = in_image.len();
    in_image.retain(|p| {
        let nearest = nearest_range_m[p.pixel as usize] as f64;
        let range = p.range_m as f64;
        nearest + HIDDEN_MARGIN_M + HIDDEN_MARGIN_RELATIVE * range >= range
    });
    CameraProjection { width, height, hidden: before - in_image.len(), visible: in_image, nearest_range_m }
}

/// Sines and cosines of the LiDAR's steps, once per scan.
struct Steps {
    azimuth: (f64, f64),
    elevation: (f64, f64),
    /// The steps in pixels at the image centre, for neighbours that do not project.
    centre_px: [f64; 2],
}

/// Half width and half height in pixels of a point's footprint: the bounding box of
/// ±[`FOOTPRINT_STEPS`] azimuth and elevation steps around it, as projected.
fn footprint_px(projector: &LidarToCamera, p: &Point3<f64>, uv: [f64; 2], steps: &Steps) -> [f64; 2] {
    let fallback = steps.centre_px;
    let horizontal = p.x.hypot(p.y);
    if horizontal < 1e-9 {
        return [FOOTPRINT_STEPS * fallback[0], FOOTPRINT_STEPS * fallback[1]];
    }
    // The neighbours at the same range one step away: rotated about the spin axis, and about
    // the horizontal axis across the point's azimuth (`up` is range times the unit vector of
    // growing elevation).
    let (sin_a, cos_a) = steps.azimuth;
    let (sin_e, cos_e) = steps.elevation;
    let up = [-p.z * p.x / horizontal, -p.z * p.y / horizontal, horizontal];
    let along_ring = |sign: f64| Point3::new(p.x * cos_a - sign * p.y * sin_a, sign * p.x * sin_a + p.y * cos_a, p.z);
    let across_rings = |sign: f64| {
        Point3::new(
            p.x * cos_e + sign * up[0] * sin_e,
            p.y * cos_e + sign * up[1] * sin_e,
            p.z * cos_e + sign * up[2] * sin_e,
        )
    };
    // Pixel offset to a neighbour (the one on the other side if the first leaves the image).
    let offset = |neighbour: &dyn Fn(f64) -> Point3<f64>| {
        [1.0, -1.0].into_iter().find_map(|sign| {
            let ([u, v], _) = projector.project(&neighbour(sign))?;
            Some([(u - uv[0]).abs(), (v - uv[1]).abs()])
        })
    };
    let a = offset(&along_ring).unwrap_or([fallback[0], 0.0]);
    let e = offset(&across_rings).unwrap_or([0.0, fallback[1]]);
    [FOOTPRINT_STEPS * (a[0] + e[0]), FOOTPRINT_STEPS * (a[1] + e[1])]
}
