//! `planloc localise`: run the robot's localisation offline over a recording.

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use planloc_bag::BagWriter;
use planloc_bag::messages::PoseStamped;
use planloc_config::{Dof, EdgeConfig, SensorTopics};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::{LocaliseOptions, Segmentation, localise_bag};
use planloc_edge::segmenter::ModelSegmenter;
use planloc_edge::sensors::BagSensors;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

/// `none` (every point), `gt` (the bag's ground-truth labels: the oracle upper bound) or
/// `model:PATH` (a weight file written by `planloc train`).
#[derive(Debug, Clone)]
enum SegmentationArg {
    None,
    Gt,
    Model(PathBuf),
}

fn parse_segmentation(s: &str) -> Result<SegmentationArg, String> {
    match s {
        "none" => Ok(SegmentationArg::None),
        "gt" => Ok(SegmentationArg::Gt),
        _ => match s.strip_prefix("model:") {
            Some(path) if !path.is_empty() => Ok(SegmentationArg::Model(path.into())),
            _ => Err(format!("{s:?} is not none, gt or model:PATH")),
        },
    }
}

/// Localise every scan of a ROS 2 bag in a floorplan by point-to-plane ICP, and report the error
/// against the bag's ground truth where it has one.
#[derive(Debug, Args)]
pub struct LocaliseArgs {
    /// The floorplan mesh (PLY, OBJ, STL or OFF; metres, z up).
    #[arg(long)]
    floorplan: PathBuf,
    /// The recording: a rosbag2 folder or an .mcap file.
    #[arg(long)]
    bag: PathBuf,
    /// Which points go into ICP: none (all), gt (the bag's ground-truth labels: the oracle
    /// upper bound) or model:PATH (the network in weight file PATH, as a robot runs it).
    #[arg(long, value_parser = parse_segmentation, default_value = "none")]
    segmentation: SegmentationArg,
    /// Robot config for the ICP parameters and topic names (default: the paper's values).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the degrees of freedom: 6, or 4 (x, y, z, yaw).
    #[arg(long, value_parser = ["6", "4"])]
    dof: Option<String>,
    /// Pose of the first scan, X,Y,Z,YAW_DEG in the plan's frame (default: the bag's first
    /// ground-truth pose).
    #[arg(long, value_parser = parse_initial_pose, allow_hyphen_values = true)]
    initial_pose: Option<Isometry3<f64>>,
    /// Write the report (frames, failures, xy_error_mm, icp_ms) as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the poses as CSV here.
    #[arg(long)]
    poses: Option<PathBuf>,
    /// Write the poses as a ROS 2 bag (topic /planloc/pose) into this new folder.
    #[arg(long)]
    out_bag: Option<PathBuf>,
}

fn parse_initial_pose(s: &str) -> Result<Isometry3<f64>, String> {
    let values: Vec<f64> = s
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{s:?} is not X,Y,Z,YAW_DEG"))?;
    match values.as_slice() {
        [x, y, z, yaw] if values.iter().all(|v| v.is_finite()) => Ok(Isometry3::from_parts(
            Translation3::new(*x, *y, *z),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw.to_radians()),
        )),
        _ => Err(format!("{s:?} is not X,Y,Z,YAW_DEG (four numbers)")),
    }
}

pub fn run(args: LocaliseArgs) -> Result<()> {
    let config = match &args.config {
        Some(path) => planloc_config::load_edge(path)?,
        None => EdgeConfig::default(),
    };
    let mut icp = config.icp.clone();
    if let Some(dof) = &args.dof {
        icp.dof = if dof == "4" { Dof::Four } else { Dof::Six };
    }
    let topics: SensorTopics = config.sensors.clone();
    let plan =
        Floorplan::load(&args.floorplan).with_context(|| format!("loading floorplan {}", args.floorplan.display()))?;
    let sensors =
        BagSensors::open(&args.bag, &topics).with_context(|| format!("opening bag {}", args.bag.display()))?;
    for (camera, reason) in &sensors.missing_cameras {
        tracing::warn!("camera {camera} left out: {reason}");
    }
    let segmentation = match &args.segmentation {
        SegmentationArg::None => Segmentation::None,
        SegmentationArg::Gt => Segmentation::GroundTruth,
        SegmentationArg::Model(path) => Segmentation::Model(Arc::new(
            ModelSegmenter::load(path).with_context(|| format!("loading the segmentation model {}", path.display()))?,
        )),
    };
    if args.initial_pose.is_none() && !sensors.has_ground_truth_pose {
        bail!(
            "{} has no ground-truth pose; give the first scan's pose with --initial-pose X,Y,Z,YAW_DEG",
            args.bag.display()
        );
    }
    let options = LocaliseOptions { icp, segmentation, initial_map_from_lidar: args.initial_pose };
    let bar = ProgressBar::new(sensors.scan_count());
    bar.set_style(
        ProgressStyle::with_template("localise [{bar:30}] {pos}/{len} scans {msg}").expect("invariant: valid template"),
    );
    let mut failures = 0;
    let (poses, report) = localise_bag(&plan, &sensors, &options, |pose| {
        failures += usize::from(pose.failure.is_some());
        bar.set_message(format!("{failures} failed"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    if let Some(path) = &args.poses {
        let mut file = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        );
        writeln!(file, "index,stamp_ns,x_m,y_m,z_m,qx,qy,qz,qw,failure")?;
        for p in &poses {
            let (t, q) = (p.map_from_lidar.translation.vector, p.map_from_lidar.rotation);
            let failure = p.failure.as_deref().unwrap_or("").replace(',', ";");
            writeln!(
                file,
                "{},{},{},{},{},{},{},{},{},{failure}",
                p.index, p.stamp_ns, t.x, t.y, t.z, q.i, q.j, q.k, q.w
            )?;
        }
        file.flush()?;
    }
    if let Some(dir) = &args.out_bag {
        let mut bag = BagWriter::create(dir).with_context(|| format!("creating bag {}", dir.display()))?;
        for p in &poses {
            bag.write("/planloc/pose", p.stamp_ns, &PoseStamped::new(p.stamp_ns, "map", &p.map_from_lidar))?;
        }
        bag.finish()?;
    }
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(path) = &args.json {
        std::fs::write(path, &json).with_context(|| format!("writing {}", path.display()))?;
    }
    match &report.xy_error_mm {
        Some(e) => tracing::info!(
            "{} scans, {} failures, {} skipped; x-y error mean {:.1} / median {:.1} / std {:.1} mm; ICP median {:.1} ms",
            report.frames,
            report.failures,
            report.skipped_frames,
            e.mean,
            e.median,
            e.std,
            report.icp_ms.map_or(0.0, |t| t.median)
        ),
        None => tracing::info!(
            "{} scans, {} failures, {} skipped (no ground truth)",
            report.frames,
            report.failures,
            report.skipped_frames
        ),
    }
    Ok(())
}
