//! `planloc localise`: run the robot's localisation offline over a recording.

use crate::viewer::ViewerBag;
use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use planloc_config::{Dof, EdgeConfig, SensorTopics};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::tracking::{TrackingState, pose_from_xyz_yaw};
use planloc_edge::localise::{FramePose, InitialPose, LocaliseOptions, Segmentation, localise_bag_showing};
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
    /// The recording: a rosbag2 folder (MCAP or sqlite3, split or not), an .mcap or a .db3.
    #[arg(long)]
    bag: PathBuf,
    /// Which points go into ICP: none (all), gt (the bag's ground-truth labels: the oracle
    /// upper bound) or model:PATH (the network in weight file PATH, as a robot runs it).
    #[arg(long, value_parser = parse_segmentation, default_value = "none")]
    segmentation: SegmentationArg,
    /// Robot config for the ICP parameters and topic names (default: the paper's values).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the degrees of freedom: 6, 4 (x, y, z, yaw) or 3 (x, y, yaw: the LiDAR's
    /// height and tilt measured from the floor in each scan).
    #[arg(long, value_parser = ["6", "4", "3"])]
    dof: Option<String>,
    /// Pose of the first scan: X,Y,Z,YAW_DEG in the plan's frame (checked against the scan and
    /// searched around if wrong), or `gt` for the bag's first ground-truth pose (to study
    /// tracking alone). Default: found by searching the whole plan, as a robot does, or the
    /// robot config's tracking.initial_pose.
    #[arg(long, value_parser = parse_initial_pose, allow_hyphen_values = true)]
    initial_pose: Option<InitialPose>,
    /// Write the report as JSON here: error mean/median/p95/max, yaw error, share over 100 mm,
    /// the tracker's states, flagged and unnoticed losses, every search and its time, ICP time,
    /// and memory: resident and live heap at the start and the end, and every 500 scans.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the poses as CSV here.
    #[arg(long)]
    poses: Option<PathBuf>,
    /// Write a ROS 2 bag (MCAP) for a viewer into this new folder: the plan as a mesh
    /// (/planloc/floorplan, a Marker), the pose as tf (map -> the LiDAR's frame) and as
    /// /planloc/pose, and each scan with its points coloured by segmentation (/planloc/scan:
    /// blue went into ICP, orange did not). Foxglove opens it as a 3D scene.
    #[arg(long)]
    out_bag: Option<PathBuf>,
    /// Write the poses as a TUM trajectory here (`stamp_s x y z qx qy qz qw` a line, what evo
    /// and other trajectory evaluation tools read): the LiDAR's pose in the plan.
    #[arg(long)]
    tum: Option<PathBuf>,
}

/// The columns of `--poses`: the pose, the tracker's state and inlier share, the x-y error
/// where the bag has ground truth, and ICP's failure if any.
/// How often the heap is sampled for the report's `rss_anon_mb_by_scan`.
const HEAP_SAMPLE_SCANS: usize = 500;

/// The poses CSV's columns. `weakest_constraint` is the smallest translation constraint weight
/// (in associations, as `ScanHealth::constraint` holds it): a corridor's length
/// scores low.
pub const POSES_CSV_HEADER: &str = "index,stamp_ns,x_m,y_m,z_m,qx,qy,qz,qw,state,inlier_share,rms_residual_mm,weakest_constraint,see_through_share,xy_error_mm,failure";

pub fn parse_initial_pose(s: &str) -> Result<InitialPose, String> {
    if s == "gt" {
        return Ok(InitialPose::GroundTruth);
    }
    let values: Vec<f64> = s
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{s:?} is not X,Y,Z,YAW_DEG"))?;
    match values.as_slice() {
        [x, y, z, yaw] if values.iter().all(|v| v.is_finite()) => {
            Ok(InitialPose::Given(pose_from_xyz_yaw([*x, *y, *z, *yaw])))
        }
        _ => Err(format!("{s:?} is not X,Y,Z,YAW_DEG (four numbers) or gt")),
    }
}

pub fn run(args: LocaliseArgs) -> Result<()> {
    let config = match &args.config {
        Some(path) => planloc_config::load_edge(path)?,
        None => EdgeConfig::default(),
    };
    let mut icp = config.icp.clone();
    if let Some(dof) = &args.dof {
        icp.dof = match dof.as_str() {
            "3" => Dof::Three,
            "4" => Dof::Four,
            _ => Dof::Six,
        };
    }
    let topics: SensorTopics = config.sensors.clone();
    let plan =
        Floorplan::load(&args.floorplan).with_context(|| format!("loading floorplan {}", args.floorplan.display()))?;
    let sensors =
        BagSensors::open(&args.bag, &topics).with_context(|| format!("opening bag {}", args.bag.display()))?;
    for (camera, reason) in &sensors.layout.missing_cameras {
        tracing::warn!("camera {camera} left out: {reason}");
    }
    let segmentation = match &args.segmentation {
        SegmentationArg::None => Segmentation::None,
        SegmentationArg::Gt => Segmentation::GroundTruth,
        SegmentationArg::Model(path) => Segmentation::Model(Arc::new(
            ModelSegmenter::load(path)
                .with_context(|| format!("loading the segmentation model {}", path.display()))?
                .at_input_size(config.segmentation.input_size()),
        )),
    };
    if args.initial_pose == Some(InitialPose::GroundTruth) && !sensors.has_ground_truth_pose {
        bail!("{} has no ground-truth pose for --initial-pose gt", args.bag.display());
    }
    let rss_mb_start = resident_memory_mb();
    let live_heap_mb_start = crate::heap::live_heap_mb();
    let options = LocaliseOptions {
        icp,
        tracking: config.tracking.clone(),
        segmentation,
        initial: args.initial_pose.unwrap_or(InitialPose::Search),
    };
    let bar = ProgressBar::new(sensors.scan_count());
    bar.set_style(
        ProgressStyle::with_template("localise [{bar:30}] {pos}/{len} scans {msg}").expect("invariant: valid template"),
    );
    // Poses go to the files as they are made: nothing keeps them, so memory stays flat.
    let mut poses_csv = args.poses.as_deref().map(|path| text_file(path, POSES_CSV_HEADER)).transpose()?;
    let mut tum = args.tum.as_deref().map(|path| text_file(path, TUM_HEADER)).transpose()?;
    let map_frame = config.sensors.map_frame.clone();
    let mut out_bag = match &args.out_bag {
        Some(dir) => {
            let lidar_frame = sensors.layout.lidar_frame.as_deref().unwrap_or(&config.sensors.base_frame);
            Some(ViewerBag::create(dir, &plan, &map_frame, lidar_frame)?)
        }
        None => None,
    };
    let mut write_error: Option<anyhow::Error> = None;
    let (mut failures, mut lost) = (0, 0);
    // The heap every HEAP_SAMPLE_SCANS scans, live and resident: a mission's memory must level
    // off, not climb.
    let mut heap_mb_by_scan: Vec<(usize, f64, f64)> = Vec::new();
    let camera_names: Vec<String> = sensors.cameras().iter().map(|c| c.name.clone()).collect();
    let report = localise_bag_showing(&plan, &sensors, &options, |pose, frame, segmented| {
        if pose.index % HEAP_SAMPLE_SCANS == 0 {
            let resident_heap_mb = resident_memory_mb().map_or(f64::NAN, |m| m.1);
            heap_mb_by_scan.push((pose.index, crate::heap::live_heap_mb(), resident_heap_mb));
        }
        failures += usize::from(pose.failure.is_some());
        lost += usize::from(pose.health.state == TrackingState::Lost);
        bar.set_message(format!("{failures} ICP failures, {lost} lost"));
        bar.inc(1);
        if write_error.is_none() {
            let written = write_pose(poses_csv.as_mut(), tum.as_mut(), &pose).and_then(|()| {
                out_bag.as_mut().map_or(Ok(()), |bag| {
                    bag.write_scan(&pose, frame, segmented.points(frame), &segmented.masks, &camera_names)
                })
            });
            write_error = written.err();
        }
    })?;
    bar.finish_and_clear();
    if let Some(e) = write_error {
        return Err(e.context("writing the poses"));
    }
    for file in [poses_csv, tum].into_iter().flatten() {
        file.into_inner().map_err(|e| e.into_error()).context("writing the poses")?.sync_all()?;
    }
    if let Some(bag) = out_bag {
        bag.finish()?;
    }
    let mut json = serde_json::to_value(&report)?;
    let rss_mb_end = resident_memory_mb();
    json["rss_mb_start"] = serde_json::json!(rss_mb_start.map(|m| m.0));
    json["rss_mb_end"] = serde_json::json!(rss_mb_end.map(|m| m.0));
    json["rss_anon_mb_start"] = serde_json::json!(rss_mb_start.map(|m| m.1));
    json["rss_anon_mb_end"] = serde_json::json!(rss_mb_end.map(|m| m.1));
    json["live_heap_mb_start"] = serde_json::json!(live_heap_mb_start);
    json["live_heap_mb_end"] = serde_json::json!(crate::heap::live_heap_mb());
    // [scan, live heap MiB, resident heap MiB]
    json["heap_mb_by_scan"] = serde_json::json!(heap_mb_by_scan);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    tracing::info!(
        "{} scans, {} ICP failures, {} skipped; {}; localisation median {:.1} / p95 {:.1} ms",
        report.frames,
        report.failures,
        report.skipped_frames,
        report.tracking.describe(),
        report.icp_ms.map_or(0.0, |t| t.median),
        report.icp_ms.map_or(0.0, |t| t.p95)
    );
    check_complete(report.frames, report.skipped_frames, report.ended_early.as_deref())
}

/// The first line of a `--tum` file (evo and TUM's own tools skip `#` lines).
const TUM_HEADER: &str = "# timestamp tx ty tz qx qy qz qw";

/// A new text file for streamed output, its first line written.
fn text_file(path: &std::path::Path, first_line: &str) -> Result<std::io::BufWriter<std::fs::File>> {
    let mut file =
        std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?);
    writeln!(file, "{first_line}")?;
    Ok(file)
}

/// One pose as a row of the poses CSV and a line of the TUM file (each where asked for).
fn write_pose(
    csv: Option<&mut std::io::BufWriter<std::fs::File>>,
    tum: Option<&mut std::io::BufWriter<std::fs::File>>,
    p: &FramePose,
) -> Result<()> {
    if let Some(file) = csv {
        let (t, q) = (p.map_from_lidar.translation.vector, p.map_from_lidar.rotation);
        let failure = p.failure.as_deref().unwrap_or("").replace(',', ";");
        writeln!(
            file,
            "{},{},{},{},{},{},{},{},{},{},{:.4},{:.1},{:.1},{:.4},{},{failure}",
            p.index,
            p.stamp_ns,
            t.x,
            t.y,
            t.z,
            q.i,
            q.j,
            q.k,
            q.w,
            p.health.state.name(),
            p.health.inlier_share,
            p.health.rms_residual_m * 1000.0,
            p.health.constraint[0],
            p.health.see_through_share,
            p.xy_error_mm().map_or(String::new(), |e| format!("{e:.1}"))
        )?;
    }
    if let Some(file) = tum {
        let (t, q) = (p.map_from_lidar.translation.vector, p.map_from_lidar.rotation);
        let (seconds, nanoseconds) = (p.stamp_ns / 1_000_000_000, p.stamp_ns % 1_000_000_000);
        writeln!(file, "{seconds}.{nanoseconds:09} {} {} {} {} {} {} {}", t.x, t.y, t.z, q.i, q.j, q.k, q.w)?;
    }
    Ok(())
}

/// The work is partial (the outputs hold what was done): an error, so the exit status says so.
pub fn check_complete(done: usize, skipped: usize, ended_early: Option<&str>) -> Result<()> {
    if let Some(why) = ended_early {
        bail!("partial: the bag ended early after {done} scans ({skipped} more skipped): {why}");
    }
    if done == 0 && skipped > 0 {
        bail!("no scan could be read: all {skipped} were skipped (see the warnings above)");
    }
    Ok(())
}

/// The process's resident memory, MiB: all of it (VmRSS) and the anonymous part (RssAnon, the
/// heap: the rest is the memory-mapped bag, file pages the kernel can drop). `None` where
/// /proc is not there.
fn resident_memory_mb() -> Option<(f64, f64)> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| -> Option<f64> {
        let kb: f64 =
            status.lines().find_map(|l| l.strip_prefix(name))?.trim().trim_end_matches("kB").trim().parse().ok()?;
        Some(kb / 1024.0)
    };
    Some((field("VmRSS:")?, field("RssAnon:")?))
}
