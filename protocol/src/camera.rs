//! A pinhole camera with the ROS `CameraInfo` distortion model `plumb_bob`.
//!
//! Camera frame is the ROS optical frame: x right, y down, z forward. Pixel coordinates put the
//! centre of pixel (column i, row j) at (u, v) = (i, j), as OpenCV and ROS do.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Lens distortion, as named in `sensor_msgs/CameraInfo.distortion_model`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Distortion {
    /// An ideal pinhole (an empty distortion model, or all coefficients zero).
    #[default]
    None,
    /// Radial k1, k2, k3 and tangential p1, p2 (Brown-Conrady), ROS `plumb_bob`.
    PlumbBob { k1: f64, k2: f64, p1: f64, p2: f64, k3: f64 },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("camera image size {width}x{height} is empty")]
    EmptyImage { width: u32, height: u32 },
    #[error("camera intrinsics fx={fx} fy={fy} cx={cx} cy={cy} are not finite positive focal lengths")]
    BadIntrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    #[error("distortion model {model:?} is not supported (use \"plumb_bob\" or leave it empty)")]
    UnsupportedDistortion { model: String },
    #[error("plumb_bob distortion needs 5 coefficients (k1 k2 p1 p2 k3), got {count}")]
    WrongCoefficientCount { count: usize },
}

/// Intrinsics of one camera and the size of its images.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

impl PinholeCamera {
    /// A camera with the given horizontal field of view, principal point at the image centre.
    pub fn from_horizontal_fov(width: u32, height: u32, horizontal_fov_rad: f64) -> Self {
        let fx = 0.5 * width as f64 / (0.5 * horizontal_fov_rad).tan();
        PinholeCamera {
            width,
            height,
            fx,
            fy: fx,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            distortion: Distortion::None,
        }
    }

    /// Builds the model from the fields of a ROS `sensor_msgs/CameraInfo` (`k` row-major 3x3).
    pub fn from_camera_info(
        width: u32,
        height: u32,
        k: &[f64; 9],
        distortion_model: &str,
        d: &[f64],
    ) -> Result<Self, CameraError> {
        let distortion = match distortion_model {
            "" if d.iter().all(|c| *c == 0.0) => Distortion::None,
            "" | "plumb_bob" => {
                if d.len() != 5 {
                    return Err(CameraError::WrongCoefficientCount { count: d.len() });
                }
                if d.iter().all(|c| *c == 0.0) {
                    Distortion::None
                } else {
                    Distortion::PlumbBob { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d[4] }
                }
            }
            other => {
                return Err(CameraError::UnsupportedDistortion { model: other.to_owned() });
            }
        };
        let camera = PinholeCamera { width, height, fx: k[0], fy: k[4], cx: k[2], cy: k[5], distortion };
        camera.validate()?;
        Ok(camera)
    }

    /// `(distortion_model, d, k)` as a ROS `CameraInfo` holds them.
    pub fn to_camera_info(&self) -> (&'static str, Vec<f64>, [f64; 9]) {
        let d = match self.distortion {
            Distortion::None => vec![0.0; 5],
            Distortion::PlumbBob { k1, k2, p1, p2, k3 } => vec![k1, k2, p1, p2, k3],
        };
        let k = [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0];
        ("plumb_bob", d, k)
    }

    pub fn validate(&self) -> Result<(), CameraError> {
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::EmptyImage { width: self.width, height: self.height });
        }
        let ok = |v: f64| v.is_finite();
        if !(ok(self.fx) && ok(self.fy) && ok(self.cx) && ok(self.cy) && self.fx > 0.0 && self.fy > 0.0) {
            return Err(CameraError::BadIntrinsics { fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy });
        }
        Ok(())
    }

    /// The same camera for images resized to `width` x `height`.
    pub fn scaled(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        PinholeCamera {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            // Scale about the image corner (pixel edges), not the first pixel's centre.
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            distortion: self.distortion,
        }
    }

    /// Applies the lens distortion to normalised image coordinates (x/z, y/z).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        match self.distortion {
            Distortion::None => (x, y),
            Distortion::PlumbBob { k1, k2, p1, p2, k3 } => {
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                (xd, yd)
            }
        }
    }

    /// Inverts [`PinholeCamera::distort`] by fixed-point iteration (as OpenCV's undistortPoints).
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        match self.distortion {
            Distortion::None => (xd, yd),
            Distortion::PlumbBob { k1, k2, p1, p2, k3 } => {
                let (mut x, mut y) = (xd, yd);
                for _ in 0..20 {
                    let r2 = x * x + y * y;
                    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                    let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                    let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                    x = (xd - dx) / radial;
                    y = (yd - dy) / radial;
                }
                (x, y)
            }
        }
    }

    /// Pixel coordinates (u, v) of a point in the camera frame, or `None` when the point is not
    /// in front of the camera (z <= 1 mm) or falls outside the image.
    pub fn project(&self, p_camera: &Vector3<f64>) -> Option<[f64; 2]> {
        // NaN compares false, so a non-finite point is refused here too.
        if p_camera.z.is_nan() || p_camera.z <= 1e-3 {
            return None;
        }
        let (xd, yd) = self.distort(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        let u = self.fx * xd + self.cx;
        let v = self.fy * yd + self.cy;
        let inside = u > -0.5 && v > -0.5 && u < self.width as f64 - 0.5 && v < self.height as f64 - 0.5;
        inside.then_some([u, v])
    }

    /// The pixel (column, row) a camera-frame point falls on, if any.
    pub fn pixel_of(&self, p_camera: &Vector3<f64>) -> Option<(u32, u32)> {
        let [u, v] = self.project(p_camera)?;
        let col = (u + 0.5).floor() as u32;
        let row = (v + 0.5).floor() as u32;
        (col < self.width && row < self.height).then_some((col, row))
    }

    /// Unit direction, in the camera frame, of the ray through pixel coordinates (u, v).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let (x, y) = self.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        Vector3::new(x, y, 1.0).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distorted_camera() -> PinholeCamera {
        let k = [500.0, 0.0, 319.5, 0.0, 505.0, 239.5, 0.0, 0.0, 1.0];
        PinholeCamera::from_camera_info(640, 480, &k, "plumb_bob", &[-0.28, 0.07, 0.001, -0.0005, 0.0]).unwrap()
    }

    #[test]
    fn a_point_on_the_optical_axis_projects_to_the_principal_point() {
        let camera = distorted_camera();
        let [u, v] = camera.project(&Vector3::new(0.0, 0.0, 2.0)).unwrap();
        assert!((u - 319.5).abs() < 1e-9 && (v - 239.5).abs() < 1e-9);
        assert_eq!(camera.pixel_of(&Vector3::new(0.0, 0.0, 2.0)), Some((320, 240)));
    }

    #[test]
    fn points_behind_or_outside_do_not_project() {
        let camera = distorted_camera();
        assert!(camera.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(camera.project(&Vector3::new(50.0, 0.0, 1.0)).is_none());
        assert!(camera.project(&Vector3::new(f64::NAN, 0.0, 1.0)).is_none());
    }

    #[test]
    fn ray_inverts_projection_with_distortion() {
        let camera = distorted_camera();
        for (u, v) in [(10.0, 20.0), (600.0, 470.0), (319.5, 100.0), (250.0, 300.0)] {
            let ray = camera.ray(u, v);
            let [u2, v2] = camera.project(&(ray * 3.0)).unwrap();
            assert!((u - u2).abs() < 1e-3 && (v - v2).abs() < 1e-3, "({u},{v}) -> ({u2},{v2})");
        }
    }

    #[test]
    fn plumb_bob_moves_corner_points_inwards_for_barrel_distortion() {
        let camera = distorted_camera();
        let (xd, yd) = camera.distort(0.5, 0.4);
        assert!(xd < 0.5 && yd < 0.4);
    }

    #[test]
    fn camera_info_errors_name_the_problem() {
        let k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0];
        assert_eq!(
            PinholeCamera::from_camera_info(640, 480, &k, "equidistant", &[0.0; 4]),
            Err(CameraError::UnsupportedDistortion { model: "equidistant".into() })
        );
        assert_eq!(
            PinholeCamera::from_camera_info(640, 480, &k, "plumb_bob", &[0.1, 0.0]),
            Err(CameraError::WrongCoefficientCount { count: 2 })
        );
        let bad_k = [0.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0];
        assert!(matches!(
            PinholeCamera::from_camera_info(640, 480, &bad_k, "", &[]),
            Err(CameraError::BadIntrinsics { .. })
        ));
        assert!(matches!(PinholeCamera::from_camera_info(0, 480, &k, "", &[]), Err(CameraError::EmptyImage { .. })));
    }

    #[test]
    fn scaling_keeps_the_field_of_view() {
        let camera = PinholeCamera::from_horizontal_fov(640, 480, 90f64.to_radians());
        let small = camera.scaled(320, 240);
        let p = Vector3::new(0.3, -0.2, 1.0);
        let [u, v] = camera.project(&p).unwrap();
        let [us, vs] = small.project(&p).unwrap();
        assert!(((u + 0.5) / 2.0 - (us + 0.5)).abs() < 1e-9);
        assert!(((v + 0.5) / 2.0 - (vs + 0.5)).abs() < 1e-9);
    }
}
