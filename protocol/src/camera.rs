//! A pinhole camera with the ROS `CameraInfo` distortion models `plumb_bob`,
//! `rational_polynomial` (both OpenCV's standard model) and `equidistant` (OpenCV's fisheye).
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
    /// Radial (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6) and tangential p1,
    /// p2, ROS `rational_polynomial` (OpenCV's 8 coefficients; wide-angle lenses).
    RationalPolynomial { k1: f64, k2: f64, p1: f64, p2: f64, k3: f64, k4: f64, k5: f64, k6: f64 },
    /// Fisheye: the angle from the axis theta maps to theta (1 + k1 theta^2 + ... + k4 theta^8),
    /// ROS `equidistant` (OpenCV's fisheye model). Only points in front of the camera project.
    Equidistant { k1: f64, k2: f64, k3: f64, k4: f64 },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("camera image size {width}x{height} is empty")]
    EmptyImage { width: u32, height: u32 },
    #[error("camera intrinsics fx={fx} fy={fy} cx={cx} cy={cy} are not finite positive focal lengths")]
    BadIntrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    #[error(
        "distortion model {model:?} is not supported (use \"plumb_bob\", \"rational_polynomial\", \"equidistant\" \
         or leave it empty)"
    )]
    UnsupportedDistortion { model: String },
    #[error("{model} distortion needs {expected} coefficients ({names}), got {count}")]
    WrongCoefficientCount { model: &'static str, expected: usize, names: &'static str, count: usize },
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
        // Exactly `expected` coefficients; OpenCV's longer vectors (thin prism, tilt) only when
        // the extra ones are zero.
        let coefficients = |model, expected, names| -> Result<&[f64], CameraError> {
            let wrong = CameraError::WrongCoefficientCount { model, expected, names, count: d.len() };
            match d.split_at_checked(expected) {
                Some((used, rest)) if rest.iter().all(|c| *c == 0.0) => Ok(used),
                _ => Err(wrong),
            }
        };
        let distortion = match distortion_model {
            // No distortion: an ideal pinhole (the fisheye model with zero coefficients is not).
            "" | "plumb_bob" | "rational_polynomial" if d.iter().all(|c| *c == 0.0) => {
                if distortion_model == "plumb_bob" {
                    coefficients("plumb_bob", 5, "k1 k2 p1 p2 k3")?;
                }
                Distortion::None
            }
            "" | "plumb_bob" => {
                let c = coefficients("plumb_bob", 5, "k1 k2 p1 p2 k3")?;
                Distortion::PlumbBob { k1: c[0], k2: c[1], p1: c[2], p2: c[3], k3: c[4] }
            }
            "rational_polynomial" => {
                let c = coefficients("rational_polynomial", 8, "k1 k2 p1 p2 k3 k4 k5 k6")?;
                Distortion::RationalPolynomial {
                    k1: c[0],
                    k2: c[1],
                    p1: c[2],
                    p2: c[3],
                    k3: c[4],
                    k4: c[5],
                    k5: c[6],
                    k6: c[7],
                }
            }
            "equidistant" => {
                let c = coefficients("equidistant", 4, "k1 k2 k3 k4")?;
                Distortion::Equidistant { k1: c[0], k2: c[1], k3: c[2], k4: c[3] }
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
        let (model, d) = match self.distortion {
            Distortion::None => ("plumb_bob", vec![0.0; 5]),
            Distortion::PlumbBob { k1, k2, p1, p2, k3 } => ("plumb_bob", vec![k1, k2, p1, p2, k3]),
            Distortion::RationalPolynomial { k1, k2, p1, p2, k3, k4, k5, k6 } => {
                ("rational_polynomial", vec![k1, k2, p1, p2, k3, k4, k5, k6])
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => ("equidistant", vec![k1, k2, k3, k4]),
        };
        let k = [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0];
        (model, d, k)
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
        let r2 = x * x + y * y;
        if let Some((scale, p1, p2)) = self.distortion.brown_conrady(r2) {
            let xd = x * scale + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let yd = y * scale + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            return (xd, yd);
        }
        match self.distortion {
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let r = r2.sqrt();
                if r < 1e-12 {
                    return (x, y);
                }
                let theta = r.atan();
                let t2 = theta * theta;
                let theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
                (x * theta_d / r, y * theta_d / r)
            }
            _ => (x, y),
        }
    }

    /// Inverts [`PinholeCamera::distort`] by fixed-point iteration (as OpenCV's undistortPoints),
    /// and for the fisheye model by Newton's method on the angle.
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        if self.distortion.brown_conrady(0.0).is_some() {
            let (mut x, mut y) = (xd, yd);
            for _ in 0..20 {
                let r2 = x * x + y * y;
                let (scale, p1, p2) = self.distortion.brown_conrady(r2).unwrap_or((1.0, 0.0, 0.0));
                let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                x = (xd - dx) / scale;
                y = (yd - dy) / scale;
            }
            return (x, y);
        }
        match self.distortion {
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let theta_d = (xd * xd + yd * yd).sqrt();
                if theta_d < 1e-12 {
                    return (xd, yd);
                }
                // theta_d = theta (1 + k1 theta^2 + ...): Newton from theta = theta_d, kept
                // below a right angle (only points in front of the camera).
                let mut theta = theta_d.min(1.5);
                for _ in 0..20 {
                    let t2 = theta * theta;
                    let f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d;
                    let df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
                    if df.abs() < 1e-12 {
                        break;
                    }
                    theta = (theta - f / df).clamp(0.0, 1.5);
                }
                let r = theta.tan();
                (xd * r / theta_d, yd * r / theta_d)
            }
            _ => (xd, yd),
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

impl Distortion {
    /// The radial scale at r^2 and the tangential p1, p2 of the Brown-Conrady models (`plumb_bob`
    /// and `rational_polynomial`, OpenCV's standard model); `None` for the others.
    fn brown_conrady(&self, r2: f64) -> Option<(f64, f64, f64)> {
        match *self {
            Distortion::PlumbBob { k1, k2, p1, p2, k3 } => Some((1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)), p1, p2)),
            Distortion::RationalPolynomial { k1, k2, p1, p2, k3, k4, k5, k6 } => {
                Some(((1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))), p1, p2))
            }
            Distortion::None | Distortion::Equidistant { .. } => None,
        }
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
            PinholeCamera::from_camera_info(640, 480, &k, "kannala_brandt_8", &[0.0; 8]),
            Err(CameraError::UnsupportedDistortion { model: "kannala_brandt_8".into() })
        );
        assert!(matches!(
            PinholeCamera::from_camera_info(640, 480, &k, "plumb_bob", &[0.1, 0.0]),
            Err(CameraError::WrongCoefficientCount { expected: 5, count: 2, .. })
        ));
        assert!(matches!(
            PinholeCamera::from_camera_info(640, 480, &k, "rational_polynomial", &[0.1, 0.0, 0.0, 0.0, 0.0]),
            Err(CameraError::WrongCoefficientCount { expected: 8, count: 5, .. })
        ));
        assert!(matches!(
            PinholeCamera::from_camera_info(640, 480, &k, "equidistant", &[0.1, 0.0]),
            Err(CameraError::WrongCoefficientCount { expected: 4, count: 2, .. })
        ));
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

    /// Cameras of every model, as their CameraInfo would give them (coefficients of real
    /// calibrations' size: a wide-angle RealSense-like lens and a fisheye).
    fn cameras_of_every_model() -> Vec<(&'static str, PinholeCamera)> {
        let k = [500.0, 0.0, 319.5, 0.0, 505.0, 239.5, 0.0, 0.0, 1.0];
        let models: [(&str, &[f64]); 3] = [
            ("plumb_bob", &[-0.28, 0.07, 0.001, -0.0005, 0.0]),
            ("rational_polynomial", &[0.8, -0.05, 0.0008, -0.0004, 0.001, 1.1, 0.1, 0.005]),
            ("equidistant", &[-0.013, 0.02, -0.011, 0.002]),
        ];
        models
            .iter()
            .map(|(model, d)| (*model, PinholeCamera::from_camera_info(640, 480, &k, model, d).unwrap()))
            .collect()
    }

    #[test]
    fn every_model_round_trips_through_camera_info_and_its_inverse() {
        for (model, camera) in cameras_of_every_model() {
            let (name, d, k) = camera.to_camera_info();
            assert_eq!(name, model);
            assert_eq!(PinholeCamera::from_camera_info(640, 480, &k, name, &d).unwrap(), camera);
            for (u, v) in [(10.0, 20.0), (600.0, 470.0), (319.5, 100.0), (250.0, 300.0), (319.5, 239.5)] {
                let ray = camera.ray(u, v);
                let [u2, v2] = camera.project(&(ray * 3.0)).unwrap();
                assert!((u - u2).abs() < 1e-6 && (v - v2).abs() < 1e-6, "{model}: ({u},{v}) -> ({u2},{v2})");
            }
        }
    }

    #[test]
    fn each_model_distorts_as_its_formula_says() {
        let [(_, _), (_, rational), (_, fisheye)] = cameras_of_every_model()[..] else { unreachable!() };
        // Rational: x (1 + k1 r2 + k2 r4 + k3 r6) / (1 + k4 r2 + k5 r4 + k6 r6) + tangential.
        let (x, y) = (0.3, -0.2);
        let r2: f64 = x * x + y * y;
        let scale = (1.0 + 0.8 * r2 - 0.05 * r2 * r2 + 0.001 * r2.powi(3))
            / (1.0 + 1.1 * r2 + 0.1 * r2 * r2 + 0.005 * r2.powi(3));
        let xd = x * scale + 2.0 * 0.0008 * x * y - 0.0004 * (r2 + 2.0 * x * x);
        assert!((rational.distort(x, y).0 - xd).abs() < 1e-12);
        // Fisheye: a point 45 degrees off the axis lands at theta_d = theta (1 + k1 theta^2 ...).
        let theta = std::f64::consts::FRAC_PI_4;
        let t2 = theta * theta;
        let theta_d = theta * (1.0 - 0.013 * t2 + 0.02 * t2 * t2 - 0.011 * t2.powi(3) + 0.002 * t2.powi(4));
        let (xd, yd) = fisheye.distort(1.0, 0.0);
        assert!((xd - theta_d).abs() < 1e-12 && yd.abs() < 1e-15);
        // 35 degrees off the axis: off the image for a pinhole of the same focal length, on it
        // for the fisheye.
        let point = Vector3::new(0.7, 0.0, 1.0);
        assert!(fisheye.project(&point).is_some());
        assert!(PinholeCamera { distortion: Distortion::None, ..fisheye }.project(&point).is_none());
    }

    /// The pixels OpenCV 5.1 gives for the same cameras and points (`cv2.projectPoints` with the
    /// 8 rational coefficients, `cv2.fisheye.projectPoints`), computed once with
    /// opencv-python-headless: a peer's numbers, not ours.
    #[test]
    fn projections_match_opencv() {
        let [(_, _), (_, rational), (_, fisheye)] = cameras_of_every_model()[..] else { unreachable!() };
        let points = [Vector3::new(0.3, -0.2, 1.0), Vector3::new(-0.5, 0.35, 2.0), Vector3::new(0.7, 0.1, 1.0)];
        let opencv_rational = [
            [463.9461607077677, 142.27459845676975],
            [197.73431549332406, 325.61279357121987],
            [627.4987941293138, 284.15625458151527],
        ];
        let opencv_fisheye = [
            [463.2787398658563, 142.68898182365675],
            [198.29742814223192, 325.190218303442],
            [623.3513710181419, 283.3414121040462],
        ];
        for (camera, expected) in [(rational, opencv_rational), (fisheye, opencv_fisheye)] {
            for (point, [u, v]) in points.iter().zip(expected) {
                let [u2, v2] = camera.project(point).unwrap();
                assert!(
                    (u - u2).abs() < 1e-6 && (v - v2).abs() < 1e-6,
                    "{:?}: OpenCV ({u}, {v}), ours ({u2}, {v2})",
                    camera.distortion
                );
            }
        }
    }
}
