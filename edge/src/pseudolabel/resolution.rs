//! The angular resolution of a spinning multi-beam LiDAR, read off one of its scans.

use nalgebra::Point3;

/// Angle between neighbouring returns: along a ring (azimuth) and between rings (elevation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarResolution {
    pub azimuth_step_rad: f64,
    pub elevation_step_rad: f64,
}

/// Sorted elevations closer than this belong to one ring (rings of real sensors are 0.3° or more
/// apart; the beams of one ring share their elevation to well under this).
const RING_GAP_RAD: f64 = 0.2 * std::f64::consts::PI / 180.0;

/// Rings with fewer returns than this share of the fullest ring are noise, not rings.
const MIN_RING_SHARE: f64 = 0.05;

impl LidarResolution {
    /// Estimates the resolution of a spinning LiDAR from one scan (LiDAR frame): rings are the
    /// clusters of point elevations; the elevation step is the median gap between neighbouring
    /// rings, the azimuth step the median gap between neighbouring returns of the fullest ring
    /// (medians, so missing returns do not matter). A one-ring scan gets its azimuth step as
    /// elevation step. `None` for a scan with fewer than 16 usable points.
    pub fn estimate(points_lidar: &[Point3<f64>]) -> Option<LidarResolution> {
        let mut angles: Vec<(f64, f64)> = points_lidar
            .iter()
            .filter(|p| p.coords.iter().all(|c| c.is_finite()))
            .filter_map(|p| {
                let horizontal = p.x.hypot(p.y);
                (horizontal > 1e-6).then(|| (p.z.atan2(horizontal), p.y.atan2(p.x)))
            })
            .collect();
        if angles.len() < 16 {
            return None;
        }
        angles.sort_by(|a, b| a.0.total_cmp(&b.0));
        // Rings as index ranges of the sorted elevations.
        let mut rings: Vec<std::ops::Range<usize>> = Vec::new();
        let mut start = 0;
        for i in 1..=angles.len() {
            if i == angles.len() || angles[i].0 - angles[i - 1].0 > RING_GAP_RAD {
                rings.push(start..i);
                start = i;
            }
        }
        let fullest = rings.iter().map(|r| r.len()).max()?;
        rings.retain(|r| r.len() as f64 >= MIN_RING_SHARE * fullest as f64);
        let fullest_ring = rings.iter().max_by_key(|r| r.len())?.clone();

        let mut azimuths: Vec<f64> = angles[fullest_ring].iter().map(|a| a.1).collect();
        azimuths.sort_by(f64::total_cmp);
        let mut gaps: Vec<f64> = azimuths.windows(2).map(|w| w[1] - w[0]).filter(|g| *g > 1e-9).collect();
        let wrap = azimuths[0] + std::f64::consts::TAU - azimuths[azimuths.len() - 1];
        if wrap > 1e-9 {
            gaps.push(wrap);
        }
        let azimuth_step_rad = median(&mut gaps)?;

        let mut centres: Vec<f64> =
            rings.iter().map(|r| angles[r.clone()].iter().map(|a| a.0).sum::<f64>() / r.len() as f64).collect();
        centres.sort_by(f64::total_cmp);
        let mut ring_gaps: Vec<f64> = centres.windows(2).map(|w| w[1] - w[0]).collect();
        let elevation_step_rad = median(&mut ring_gaps).unwrap_or(azimuth_step_rad);
        Some(LidarResolution { azimuth_step_rad, elevation_step_rad })
    }
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some(values[values.len() / 2])
}
