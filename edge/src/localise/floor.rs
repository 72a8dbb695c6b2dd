//! The floor under the robot, measured in each raw scan: the LiDAR's height above it and its
//! tilt. A robot on its floor has both from its mount, so with `tracking.floor_from_scan` (default)
//! every fit starts at them, and tracking in x, y and yaw only ([`planloc_config::Dof::Three`])
//! takes them from here outright. ICP alone cannot pin
//! them once segmentation drops the floor: a weak network called the floor foreground, and the
//! fitted LiDAR rode anywhere from 0.1 to 2.6 m (truly 1.0 m), tilted up to 10 degrees and slid
//! into lookalike rooms unnoticed (office seed 7, 3,000 scans: BENCHMARKS.md "The floor under
//! the robot"). LeGO-LOAM splits its pose the same way: z, roll and pitch from the ground, x, y
//! and yaw from the rest.
//!
//! The raw scan is used, before segmentation: the floor is the lowest level surface in it, which
//! no clutter hides everywhere.

use nalgebra::{Matrix3, Point3, UnitQuaternion, Vector3};

/// The floor as one scan sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorUnder {
    /// The LiDAR's height above the floor plane, metres.
    pub height_m: f64,
    /// The rotation that levels the LiDAR's frame (takes the floor's normal, in the LiDAR's
    /// frame, to +z), with no turn about the vertical.
    pub level_from_lidar: UnitQuaternion<f64>,
    /// Returns on the floor plane.
    pub points: usize,
}

/// Floor returns needed for a measurement.
const MIN_FLOOR_POINTS: usize = 40;

/// Floor returns are taken this far out horizontally, metres: near the robot its own body and
/// feet, far out the grazing rays are few and noisy.
const FLOOR_RANGE_M: std::ops::Range<f64> = 0.5..12.0;

/// The floor's returns lie within a band this thick in the roughly levelled scan (a few
/// degrees of tilt over the floor range), metres.
const FLOOR_BAND_M: f64 = 0.15;

/// A return within this of the fitted plane is on it, metres.
const FLOOR_INLIER_M: f64 = 0.05;

/// A floor steeper than this in the levelled frame is not a floor (or the guess is far off).
const MAX_FLOOR_SLOPE: f64 = 0.2;

/// Measures the floor in a raw scan. `level_guess` levels the scan roughly (the last pose's
/// roll and pitch, or identity): returns are sought below the sensor in that frame. `None` when
/// too few returns lie on one level plane below the sensor.
pub fn measure_floor(points_lidar: &[Point3<f64>], level_guess: &UnitQuaternion<f64>) -> Option<FloorUnder> {
    let below: Vec<Point3<f64>> = points_lidar
        .iter()
        .map(|p| level_guess * p)
        .filter(|p| p.z < -0.2 && FLOOR_RANGE_M.contains(&p.xy().coords.norm()))
        .collect();
    if below.len() < MIN_FLOOR_POINTS {
        return None;
    }
    // The floor is the lowest band that holds `MIN_FLOOR_POINTS` returns: desks and seats are
    // higher (and may be most of what is below the sensor among desks: a percentile of the
    // heights put an office's floor on its desks), stray returns below the floor are few.
    let mut heights: Vec<f64> = below.iter().map(|p| p.z).collect();
    heights.sort_by(f64::total_cmp);
    let low = heights.windows(MIN_FLOOR_POINTS).find(|w| w[MIN_FLOOR_POINTS - 1] - w[0] < FLOOR_BAND_M)?[0];
    let mut on_floor: Vec<&Point3<f64>> =
        below.iter().filter(|p| p.z >= low - 0.05 && p.z <= low + FLOOR_BAND_M + 0.05).collect();
    let mut plane = None;
    // Least squares z = a x + b y + c, then again on the returns close to it.
    for _ in 0..3 {
        if on_floor.len() < MIN_FLOOR_POINTS {
            return None;
        }
        let fitted = fit_plane(&on_floor)?;
        on_floor = below.iter().filter(|p| (p.z - plane_z(&fitted, p)).abs() < FLOOR_INLIER_M).collect();
        plane = Some(fitted);
    }
    let [a, b, c] = plane?;
    if on_floor.len() < MIN_FLOOR_POINTS || a.hypot(b) > MAX_FLOOR_SLOPE || c >= 0.0 {
        return None;
    }
    // The plane's upward normal in the guessed level frame, then in the LiDAR's frame.
    let normal_level = Vector3::new(-a, -b, 1.0).normalize();
    let normal_lidar = level_guess.inverse() * normal_level;
    let level_from_lidar = UnitQuaternion::rotation_between(&normal_lidar, &Vector3::z())?;
    Some(FloorUnder { height_m: -c * normal_level.z, level_from_lidar, points: on_floor.len() })
}

fn plane_z([a, b, c]: &[f64; 3], p: &Point3<f64>) -> f64 {
    a * p.x + b * p.y + c
}

/// The least-squares plane z = a x + b y + c through `points`.
fn fit_plane(points: &[&Point3<f64>]) -> Option<[f64; 3]> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in points {
        let row = Vector3::new(p.x, p.y, 1.0);
        ata += row * row.transpose();
        atb += row * p.z;
    }
    let x = ata.cholesky()?.solve(&atb);
    Some([x[0], x[1], x[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A floor `height_m` under a LiDAR tilted by `roll` and `pitch`, with a desk top 0.75 m
    /// above the floor covering a third of the returns and a few stray returns below.
    fn scan(height_m: f64, roll: f64, pitch: f64) -> Vec<Point3<f64>> {
        let lidar_from_level = UnitQuaternion::from_euler_angles(roll, pitch, 0.0).inverse();
        let mut points = Vec::new();
        for ring in 0..8 {
            let range = 2.0 + 1.3 * ring as f64;
            for step in 0..360 {
                let a = (step as f64).to_radians();
                let z = if step < 120 && ring < 3 { -height_m + 0.75 } else { -height_m };
                points.push(lidar_from_level * Point3::new(range * a.cos(), range * a.sin(), z));
            }
        }
        points.push(lidar_from_level * Point3::new(3.0, 0.0, -height_m - 1.0));
        points.push(lidar_from_level * Point3::new(0.0, 3.0, -height_m - 0.7));
        // Walls: above the floor and not level.
        for k in 0..200 {
            points.push(lidar_from_level * Point3::new(6.0, -5.0 + 0.05 * k as f64, 0.3));
        }
        points
    }

    #[test]
    fn the_floor_gives_the_height_and_tilt_despite_desks_and_strays() {
        for (height, roll, pitch) in [(1.0, 0.0, 0.0), (0.45, 0.03, -0.02), (1.8, -0.05, 0.04)] {
            let points = scan(height, roll, pitch);
            let floor = measure_floor(&points, &UnitQuaternion::identity()).unwrap();
            assert!((floor.height_m - height).abs() < 1e-6, "height {} for {height}", floor.height_m);
            // Levelled, every floor return lies `height` below the sensor.
            let levelled: Vec<f64> = points.iter().map(|p| (floor.level_from_lidar * p).z).collect();
            let on_floor = levelled.iter().filter(|z| (**z + height).abs() < 1e-6).count();
            assert!(on_floor >= 8 * 360 - 3 * 120, "{on_floor} floor returns level at -{height} m");
            let (r, p, _) = floor.level_from_lidar.euler_angles();
            assert!((r - roll).abs() < 2e-3 && (p - pitch).abs() < 2e-3, "tilt ({r}, {p}) for ({roll}, {pitch})");
        }
    }

    #[test]
    fn no_floor_is_no_measurement() {
        let walls_only: Vec<Point3<f64>> = (0..500).map(|k| Point3::new(5.0, -5.0 + 0.02 * k as f64, 0.5)).collect();
        assert_eq!(measure_floor(&walls_only, &UnitQuaternion::identity()), None);
        assert_eq!(measure_floor(&[], &UnitQuaternion::identity()), None);
    }
}
