//! The demo's plot, drawn with plain pixels (no font: the axes are explained in README.md).
//! Left: each robot's x-y error per scan over both missions (a grey line marks the model
//! roll-out between them). Right: each robot's network mIoU inside the LiDAR's field of view,
//! mission 1 (pretrained, light) beside mission 2 (self-improved, dark).

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use planloc_edge::mission::MissionReport;
use std::path::Path;

const WIDTH: u32 = 900;
const HEIGHT: u32 = 360;
const MARGIN: u32 = 20;
const COLOURS: [[u8; 3]; 4] = [[31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189]];

fn line(image: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), colour: Rgb<u8>) {
    let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < image.width() && (y as u32) < image.height() {
            image.put_pixel(x as u32, y as u32, colour);
        }
    }
}

fn rect(image: &mut RgbImage, x0: u32, y0: u32, x1: u32, y1: u32, colour: Rgb<u8>) {
    for y in y0.min(y1)..y0.max(y1) {
        for x in x0..x1 {
            if x < image.width() && y < image.height() {
                image.put_pixel(x, y, colour);
            }
        }
    }
}

fn frame(image: &mut RgbImage, x0: u32, x1: u32) {
    let black = Rgb([0, 0, 0]);
    let (top, bottom) = (MARGIN as f64, (HEIGHT - MARGIN) as f64);
    line(image, (x0 as f64, bottom), (x1 as f64, bottom), black);
    line(image, (x0 as f64, top), (x0 as f64, bottom), black);
}

pub fn write_plot(path: &Path, first: &[MissionReport], second: &[MissionReport]) -> Result<()> {
    let mut image = RgbImage::from_pixel(WIDTH, HEIGHT, Rgb([255, 255, 255]));
    let (top, bottom) = (MARGIN as f64, (HEIGHT - MARGIN) as f64);

    // Left panel: x-y error over scans.
    let (left, right) = (MARGIN, WIDTH * 2 / 3 - MARGIN);
    frame(&mut image, left, right);
    let series: Vec<Vec<f64>> = first
        .iter()
        .zip(second)
        .map(|(a, b)| a.xy_errors_mm.iter().chain(&b.xy_errors_mm).copied().collect())
        .collect();
    let longest = series.iter().map(Vec::len).max().unwrap_or(0).max(2);
    let highest = series.iter().flatten().copied().fold(1.0, f64::max);
    let x_of = |i: usize| left as f64 + (right - left) as f64 * i as f64 / (longest - 1) as f64;
    let y_of = |v: f64| bottom - (bottom - top) * (v / highest).min(1.0);
    if let Some(split) = first.first().map(|m| m.xy_errors_mm.len()) {
        line(&mut image, (x_of(split), top), (x_of(split), bottom), Rgb([170, 170, 170]));
    }
    for (values, colour) in series.iter().zip(COLOURS.iter().cycle()) {
        for (i, pair) in values.windows(2).enumerate() {
            line(&mut image, (x_of(i), y_of(pair[0])), (x_of(i + 1), y_of(pair[1])), Rgb(*colour));
        }
    }

    // Right panel: mIoU per robot, before and after.
    let (left, right) = (WIDTH * 2 / 3 + MARGIN, WIDTH - MARGIN);
    frame(&mut image, left, right);
    let slot = (right - left) / (first.len().max(1) as u32);
    for (r, ((a, b), colour)) in first.iter().zip(second).zip(COLOURS.iter().cycle()).enumerate() {
        let light = Rgb(colour.map(|c| ((c as u32 + 2 * 255) / 3) as u8));
        for (k, (miou, shade)) in [(a.miou_fov, light), (b.miou_fov, Rgb(*colour))].into_iter().enumerate() {
            let Some(miou) = miou else { continue };
            let x0 = left + r as u32 * slot + slot / 6 + k as u32 * slot / 3;
            let y0 = (bottom - (bottom - top) * miou.clamp(0.0, 1.0)) as u32;
            rect(&mut image, x0, y0, x0 + slot / 3, bottom as u32, shade);
        }
    }
    image.save(path).with_context(|| format!("writing the plot {}", path.display()))
}
