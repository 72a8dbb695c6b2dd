//! Where a LiDAR point lands in a camera image: the one place a scan meets an image, shared by
//! semantic filtering ([`crate::localise::filter`]) and pseudolabels ([`crate::pseudolabel`]).

use crate::sensors::CameraCalibration;
use nalgebra::{Isometry3, Point3};
use planloc_protocol::PinholeCamera;

/// One camera's intrinsics (for a given image size) and its pose relative to the LiDAR.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarToCamera {
    pub camera: PinholeCamera,
    pub camera_from_lidar: Isometry3<f64>,
}

impl LidarToCamera {
    /// For images of the calibrated size.
    pub fn new(calibration: &CameraCalibration) -> Self {
        LidarToCamera { camera: calibration.camera, camera_from_lidar: calibration.lidar_from_camera.inverse() }
    }

    /// For images of `width` x `height` (the intrinsics scaled when that is not the calibrated
    /// size, e.g. a resized image).
    pub fn for_image(calibration: &CameraCalibration, width: u32, height: u32) -> Self {
        let camera = if (width, height) == (calibration.camera.width, calibration.camera.height) {
            calibration.camera
        } else {
            calibration.camera.scaled(width, height)
        };
        LidarToCamera { camera, camera_from_lidar: calibration.lidar_from_camera.inverse() }
    }

    /// Pixel coordinates (u, v) and the camera-frame point, or `None` when the point is not in
    /// front of the camera or falls outside the image (see [`PinholeCamera::project`]).
    pub fn project(&self, p_lidar: &Point3<f64>) -> Option<([f64; 2], Point3<f64>)> {
        let p_camera = self.camera_from_lidar * p_lidar;
        Some((self.camera.project(&p_camera.coords)?, p_camera))
    }

    /// The pixel (column, row) a LiDAR point falls on, if any.
    pub fn pixel_of(&self, p_lidar: &Point3<f64>) -> Option<(u32, u32)> {
        self.camera.pixel_of(&(self.camera_from_lidar * p_lidar).coords)
    }
}
