//! Semantic filtering: only scan points that a camera sees as background go into ICP.

use crate::localise::projection::LidarToCamera;
use crate::sensors::CameraCalibration;
use nalgebra::Point3;
use planloc_protocol::LabelMask;

/// A background/foreground mask of one camera image, at any resolution.
pub struct MaskView<'a> {
    pub width: u32,
    pub height: u32,
    pub labels: &'a [u8],
}

/// Keeps the points whose pixel is background in at least one camera that sees them. Points
/// that no camera with a mask sees are dropped (as the paper's code does): nothing says they
/// are background. Masks may be smaller than the camera images (network resolution).
pub fn keep_background(
    points_lidar: &[Point3<f64>],
    cameras: &[CameraCalibration],
    masks: &[Option<MaskView>],
) -> Vec<Point3<f64>> {
    let projectors: Vec<_> = cameras.iter().map(LidarToCamera::new).collect();
    points_lidar
        .iter()
        .filter(|p| {
            projectors.iter().zip(masks).any(|(projector, mask)| {
                let Some(mask) = mask else { return false };
                let Some((col, row)) = projector.pixel_of(p) else {
                    return false;
                };
                let c = (col as u64 * mask.width as u64 / projector.camera.width as u64) as usize;
                let r = (row as u64 * mask.height as u64 / projector.camera.height as u64) as usize;
                mask.labels.get(r * mask.width as usize + c) == Some(&LabelMask::BACKGROUND)
            })
        })
        .copied()
        .collect()
}

/// For each camera, whether any of `points_lidar` projects into its image. A camera that sees
/// none decides nothing in [`keep_background`], so its image need not be segmented.
pub fn cameras_seeing_points(points_lidar: &[Point3<f64>], cameras: &[CameraCalibration]) -> Vec<bool> {
    cameras
        .iter()
        .map(|camera| {
            let projector = LidarToCamera::new(camera);
            points_lidar.iter().any(|p| projector.pixel_of(p).is_some())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, UnitQuaternion, Vector3};
    use planloc_protocol::PinholeCamera;

    /// A camera looking along the LiDAR's +x axis.
    fn forward_camera() -> CameraCalibration {
        let optical = UnitQuaternion::from_basis_unchecked(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
        CameraCalibration {
            name: "cam0".into(),
            camera: PinholeCamera::from_horizontal_fov(4, 2, 90f64.to_radians()),
            lidar_from_camera: Isometry3::from_parts(Default::default(), optical),
        }
    }

    #[test]
    fn background_points_pass_foreground_and_unseen_points_do_not() {
        let camera = forward_camera();
        // Left half of the image background, right half foreground.
        let labels = [0, 0, 1, 1, 0, 0, 1, 1];
        let mask = MaskView { width: 4, height: 2, labels: &labels };
        let left = Point3::new(5.0, 1.0, 0.0); // +y is left, so it lands in the left columns
        let right = Point3::new(5.0, -1.0, 0.0);
        let behind = Point3::new(-5.0, 0.0, 0.0);
        let kept = keep_background(&[left, right, behind], &[camera], &[Some(mask)]);
        assert_eq!(kept, vec![left]);
    }

    /// A camera looking along the LiDAR's -x axis.
    fn backward_camera() -> CameraCalibration {
        let mut camera = forward_camera();
        let turn = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI);
        camera.lidar_from_camera = Isometry3::from_parts(Default::default(), turn) * camera.lidar_from_camera;
        camera
    }

    #[test]
    fn a_camera_that_no_point_reaches_is_not_needed() {
        let cameras = [forward_camera(), backward_camera()];
        let ahead = [Point3::new(5.0, 1.0, 0.0), Point3::new(5.0, -1.0, 0.0)];
        assert_eq!(cameras_seeing_points(&ahead, &cameras), vec![true, false]);
        assert_eq!(cameras_seeing_points(&[Point3::new(-5.0, 0.0, 0.0)], &cameras), vec![false, true]);
        // Without the unseen camera's mask the same points are kept.
        let labels = [0u8; 8];
        let mask = || Some(MaskView { width: 4, height: 2, labels: &labels });
        assert_eq!(keep_background(&ahead, &cameras, &[mask(), mask()]), ahead.to_vec());
        assert_eq!(keep_background(&ahead, &cameras, &[mask(), None]), ahead.to_vec());
    }

    #[test]
    fn a_camera_without_a_mask_sees_nothing() {
        let kept = keep_background(&[Point3::new(5.0, 1.0, 0.0)], &[forward_camera()], &[None]);
        assert!(kept.is_empty());
    }
}
