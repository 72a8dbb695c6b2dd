//! The bag `planloc localise --out-bag` writes: a 3D scene for Foxglove (or rviz through `ros2
//! bag play`). Topics:
//! - `/planloc/floorplan`: the plan, a `visualization_msgs/Marker` TRIANGLE_LIST in the map
//!   frame, once at the first scan;
//! - `/tf`: map -> the LiDAR's frame at every scan (the localised pose);
//! - `/planloc/pose`: the same pose as `geometry_msgs/PoseStamped`;
//! - `/planloc/scan`: the scan in the LiDAR's frame, each point coloured by what segmentation
//!   made of it: blue went into ICP (background, what the plan has), orange did not;
//! - `/planloc/<camera>/labels`: with a segmentation that labels images (a model, or the
//!   ground truth), each camera image with its labels laid over it (foreground tinted orange).

use anyhow::{Context, Result};
use nalgebra::Point3;
use planloc_bag::messages::{
    Header, Image, Point, PointCloud2, PoseStamped, TFMessage, Time, Transform, TransformStamped,
};
use planloc_bag::{BagWriter, ColorRgba, Marker};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::FramePose;
use planloc_edge::sensors::SensorFrame;
use std::path::Path;

/// Points segmentation kept for ICP (background).
const KEPT_RGB: [u8; 3] = [70, 150, 255];
/// Points it dropped (foreground: clutter the plan lacks).
const DROPPED_RGB: [u8; 3] = [255, 120, 30];

pub struct ViewerBag {
    bag: BagWriter,
    map_frame: String,
    lidar_frame: String,
    floorplan: Option<Marker>,
}

impl ViewerBag {
    pub fn create(dir: &Path, plan: &Floorplan, map_frame: &str, lidar_frame: &str) -> Result<ViewerBag> {
        let bag = BagWriter::create(dir).with_context(|| format!("creating bag {}", dir.display()))?;
        Ok(ViewerBag {
            bag,
            map_frame: map_frame.into(),
            lidar_frame: lidar_frame.into(),
            floorplan: Some(floorplan_marker(plan, map_frame)),
        })
    }

    /// One scan: its pose (as tf and PoseStamped), its points coloured by segmentation, and
    /// each camera's label overlay where segmentation labelled the image.
    pub fn write_scan(
        &mut self,
        pose: &FramePose,
        frame: &SensorFrame,
        points_kept: &[Point3<f64>],
        masks: &[Option<Vec<u8>>],
        camera_names: &[String],
    ) -> Result<()> {
        let t = pose.stamp_ns;
        if let Some(mut marker) = self.floorplan.take() {
            marker.header.stamp = Time::from_ns(t);
            self.bag.write("/planloc/floorplan", t, &marker)?;
        }
        let tf = TransformStamped {
            header: Header { stamp: Time::from_ns(t), frame_id: self.map_frame.clone() },
            child_frame_id: self.lidar_frame.clone(),
            transform: Transform::from_isometry(&pose.map_from_lidar),
        };
        self.bag.write("/tf", t, &TFMessage { transforms: vec![tf] })?;
        self.bag.write("/planloc/pose", t, &PoseStamped::new(t, &self.map_frame, &pose.map_from_lidar))?;
        let (points, colors) = coloured_scan(&frame.points_lidar, points_kept);
        let header = Header { stamp: Time::from_ns(t), frame_id: self.lidar_frame.clone() };
        self.bag.write("/planloc/scan", t, &PointCloud2::from_xyz_rgb(header, &points, &colors))?;
        for ((image, mask), name) in frame.images.iter().zip(masks).zip(camera_names) {
            if let (Some(image), Some(mask)) = (image, mask) {
                let rgb = overlay(&image.rgb, mask);
                let header = Header { stamp: Time::from_ns(image.stamp_ns), frame_id: name.clone() };
                let topic = format!("/planloc/{}/labels", name.trim_matches('/'));
                self.bag.write(&topic, t, &Image::rgb8(header, image.width, image.height, rgb)?)?;
            }
        }
        Ok(())
    }

    pub fn finish(self) -> Result<()> {
        self.bag.finish()?;
        Ok(())
    }
}

/// The plan's triangles, light grey and half transparent so the scan shows through walls.
fn floorplan_marker(plan: &Floorplan, map_frame: &str) -> Marker {
    let mesh = plan.index.mesh();
    let points = mesh
        .triangles
        .iter()
        .flatten()
        .map(|&v| {
            let p = mesh.vertices_m[v as usize];
            Point { x: p.x, y: p.y, z: p.z }
        })
        .collect();
    Marker {
        header: Header { stamp: Time::default(), frame_id: map_frame.into() },
        ns: "floorplan".into(),
        id: 0,
        marker_type: Marker::TRIANGLE_LIST,
        action: Marker::ADD,
        scale: planloc_bag::messages::Vector3 { x: 1.0, y: 1.0, z: 1.0 },
        color: ColorRgba { r: 0.8, g: 0.8, b: 0.8, a: 0.5 },
        points,
        ..Marker::default()
    }
}

/// The image with its labels laid over it: foreground (1) pixels tinted orange, the rest as
/// they are. `mask` holds one label a pixel.
fn overlay(rgb: &[u8], mask: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .zip(mask)
        .flat_map(|(pixel, &label)| {
            if label == 1 {
                let tint = |c: u8, t: u8| ((u16::from(c) + u16::from(t)) / 2) as u8;
                [tint(pixel[0], DROPPED_RGB[0]), tint(pixel[1], DROPPED_RGB[1]), tint(pixel[2], DROPPED_RGB[2])]
            } else {
                [pixel[0], pixel[1], pixel[2]]
            }
        })
        .collect()
}

/// Every point of the scan, coloured by whether segmentation kept it. `kept` is an
/// order-keeping subset of `all` (the semantic filter drops points, never reorders them).
fn coloured_scan(all: &[Point3<f64>], kept: &[Point3<f64>]) -> (Vec<[f32; 3]>, Vec<[u8; 3]>) {
    let mut next_kept = kept.iter().peekable();
    all.iter()
        .map(|p| {
            let was_kept = next_kept.next_if(|k| *k == p).is_some();
            ([p.x as f32, p.y as f32, p.z as f32], if was_kept { KEPT_RGB } else { DROPPED_RGB })
        })
        .unzip()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scan_is_coloured_by_what_segmentation_kept() {
        let all: Vec<Point3<f64>> = (0..5).map(|i| Point3::new(f64::from(i), 0.0, 0.0)).collect();
        let kept = vec![all[0], all[2], all[3]];
        let (points, colors) = coloured_scan(&all, &kept);
        assert_eq!(points.len(), 5);
        assert_eq!(colors, [KEPT_RGB, DROPPED_RGB, KEPT_RGB, KEPT_RGB, DROPPED_RGB]);
    }

    #[test]
    fn foreground_pixels_are_tinted_and_the_rest_kept() {
        let rgb = [10, 20, 30, 200, 100, 0];
        let out = overlay(&rgb, &[0, 1]);
        assert_eq!(&out[..3], &rgb[..3]);
        assert_eq!(&out[3..], &[227, 110, 15]);
    }
}
