//! Majority vote of the visible points' labels per superpixel.

use super::ImagePoint;
use crate::slic::Superpixels;
use planloc_protocol::LabelMask;
use serde::Serialize;

/// What became of the superpixels of one image.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct VoteCounts {
    pub superpixels: usize,
    /// Labelled background or foreground.
    pub labelled: usize,
    /// No visible point fell in them.
    pub without_points: usize,
    /// Their points' ranges spread more than the limit.
    pub spread_out: usize,
    /// As many background as foreground votes.
    pub tied: usize,
}

#[derive(Clone, Copy, Default)]
struct Tally {
    background: u32,
    foreground: u32,
    range_sum_m: f64,
    range_sq_sum_m2: f64,
}

/// Labels each superpixel with the majority of the labels of the visible points in it
/// (`point_labels` by scan index; [`LabelMask::IGNORE`] points do not vote). A superpixel is
/// ignored when no point votes in it, when the vote is tied, or when the standard deviation of
/// its voters' ranges exceeds `max_depth_spread_m` (it straddles a depth edge: the paper's depth
/// variance filter).
pub fn vote_superpixels(
    superpixels: &Superpixels,
    visible: &[ImagePoint],
    point_labels: &[u8],
    max_depth_spread_m: f64,
) -> (LabelMask, VoteCounts) {
    let mut tallies = vec![Tally::default(); superpixels.count];
    for p in visible {
        let (Some(&label), Some(&superpixel)) =
            (point_labels.get(p.point as usize), superpixels.labels.get(p.pixel as usize))
        else {
            continue;
        };
        let Some(tally) = tallies.get_mut(superpixel as usize) else { continue };
        match label {
            LabelMask::BACKGROUND => tally.background += 1,
            LabelMask::FOREGROUND => tally.foreground += 1,
            _ => continue,
        }
        let range = p.range_m as f64;
        tally.range_sum_m += range;
        tally.range_sq_sum_m2 += range * range;
    }
    let mut counts = VoteCounts { superpixels: superpixels.count, ..VoteCounts::default() };
    let decided: Vec<u8> = tallies
        .iter()
        .map(|t| {
            let n = (t.background + t.foreground) as f64;
            if n == 0.0 {
                counts.without_points += 1;
                return LabelMask::IGNORE;
            }
            let mean = t.range_sum_m / n;
            let spread_m = (t.range_sq_sum_m2 / n - mean * mean).max(0.0).sqrt();
            if spread_m > max_depth_spread_m {
                counts.spread_out += 1;
                return LabelMask::IGNORE;
            }
            if t.background == t.foreground {
                counts.tied += 1;
                return LabelMask::IGNORE;
            }
            counts.labelled += 1;
            if t.foreground > t.background { LabelMask::FOREGROUND } else { LabelMask::BACKGROUND }
        })
        .collect();
    let (width, height) = (superpixels.width as u32, superpixels.height as u32);
    let pixel_label = |i: usize| {
        let superpixel = superpixels.labels.get(i).map(|&s| s as usize);
        superpixel.and_then(|s| decided.get(s)).copied().unwrap_or(LabelMask::IGNORE)
    };
    let labels = (0..width as usize * height as usize).map(pixel_label).collect();
    let mask = LabelMask::from_raw(width, height, labels).expect("invariant: width x height labels, each 0, 1 or 255");
    (mask, counts)
}
