//! `planloc pseudolabel`: self-supervised labels for a recording, written as image/label pairs.
//!
//! Output folder (a dataset reader depends on it):
//! `pseudolabels.jsonl` (one line per labelled camera image), `images/` (RGB PNG), `labels/`
//! (palette PNGs: index 0 background, 1 foreground, 255 ignore, shown black, white and grey),
//! `fov/` (255 inside the LiDAR's field of view), `gt/` (the bag's ground truth, where it has
//! one, as `labels/`), `report.json` and `LABELS.md`, which says all this to whoever opens it.

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use planloc_config::EdgeConfig;
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::tracking::TrackingState;
use planloc_edge::localise::{InitialPose, LocaliseOptions, Segmentation, localise_bag};
use planloc_edge::pseudolabel::run::{LabelledImage, PoseSource, PseudolabelRun, PseudolabelSummary, SkippedFrame};
use planloc_edge::pseudolabel::{gray_png, rgb_png};
use planloc_edge::segmenter::ModelSegmenter;
use planloc_edge::sensors::BagSensors;
use planloc_protocol::{LabelMask, Pose};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Where the scans were.
#[derive(Debug, Clone)]
enum PosesArg {
    /// The bag's ground-truth poses.
    GroundTruth,
    /// Localise the bag first (as `planloc localise`).
    Localise,
    /// A CSV as `planloc localise --poses` writes it.
    File(PathBuf),
}

fn parse_poses(s: &str) -> Result<PosesArg, String> {
    match s {
        "ground-truth" => Ok(PosesArg::GroundTruth),
        "localise" => Ok(PosesArg::Localise),
        "" => Err("--poses needs ground-truth, localise or a CSV file".into()),
        path => Ok(PosesArg::File(path.into())),
    }
}

/// Which points go into ICP with `--poses localise`.
#[derive(Debug, Clone)]
enum SegmentationArg {
    None,
    Model(PathBuf),
}

fn parse_segmentation(s: &str) -> Result<SegmentationArg, String> {
    match s {
        "none" => Ok(SegmentationArg::None),
        _ => match s.strip_prefix("model:") {
            Some(path) if !path.is_empty() => Ok(SegmentationArg::Model(path.into())),
            _ => Err(format!("{s:?} is not none or model:PATH")),
        },
    }
}

/// Make pseudolabels for a recording: label each localised scan point by its distance to the
/// floorplan, project the points into the cameras and vote per SLIC superpixel (paper section
/// 3.2). Writes image/label pairs, field-of-view masks and a report into a folder.
#[derive(Debug, Args)]
pub struct PseudolabelArgs {
    /// The floorplan mesh (PLY, OBJ, STL or OFF; metres, z up).
    #[arg(long)]
    floorplan: PathBuf,
    /// The recording: a rosbag2 folder (MCAP or sqlite3, split or not), an .mcap or a .db3.
    #[arg(long)]
    bag: PathBuf,
    /// Output folder (created; files of an earlier run are overwritten).
    #[arg(long)]
    out: PathBuf,
    /// Scan poses: ground-truth (the bag's), localise (run ICP over the bag first) or a CSV file
    /// as `planloc localise --poses` writes it. Scans whose localisation failed or that the
    /// tracker flagged (weak, suspect, ambiguous, lost) are skipped.
    #[arg(long, value_parser = parse_poses, default_value = "ground-truth")]
    poses: PosesArg,
    /// With `--poses localise`: the first scan's pose, X,Y,Z,YAW_DEG or gt (as `planloc
    /// localise --initial-pose`); default: found by searching the plan.
    #[arg(long, value_parser = crate::localise_cmd::parse_initial_pose, allow_hyphen_values = true)]
    initial_pose: Option<InitialPose>,
    /// Label every N-th scan (default: the config's, 3 as in the paper).
    #[arg(long)]
    every: Option<usize>,
    /// With `--poses localise`: none (every point goes into ICP) or model:PATH (the points the
    /// network calls background).
    #[arg(long, value_parser = parse_segmentation, default_value = "none")]
    segmentation: SegmentationArg,
    /// Robot config for the pseudolabel and ICP parameters and topic names (default: the
    /// paper's values).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the depth-spread limit of a superpixel, metres (paper: 0.5, 1 in its office).
    #[arg(long)]
    max_depth_spread_m: Option<f64>,
    /// Override delta, the distance from the plan beyond which a point is foreground, metres.
    #[arg(long)]
    distance_threshold_m: Option<f64>,
}

/// One line of `pseudolabels.jsonl`.
#[derive(Serialize)]
struct Line<'a> {
    frame: usize,
    stamp_ns: u64,
    camera: &'a str,
    floorplan_id: &'a str,
    map_from_camera: Pose,
    image: String,
    label: String,
    fov: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    gt_label: Option<String>,
}

/// Reads the poses `planloc localise --poses` writes, leaving out scans whose ICP failed.
fn read_poses_csv(path: &Path) -> Result<BTreeMap<usize, Isometry3<f64>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading poses {}", path.display()))?;
    let mut lines = text.lines().enumerate();
    // The columns are found by name: `planloc localise --poses` writes these and more (state,
    // inlier_share, xy_error_mm); older files lack `state`.
    const REQUIRED: [&str; 9] = ["index", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", "failure"];
    let header: Vec<&str> = lines.next().map_or(Vec::new(), |(_, h)| h.trim().split(',').collect());
    let column = |name: &str| header.iter().position(|h| *h == name);
    let Some(at) = REQUIRED.iter().map(|name| column(name)).collect::<Option<Vec<usize>>>() else {
        bail!(
            "{}: the first line must name the columns, at least {} ({} as `planloc localise --poses` writes)",
            path.display(),
            REQUIRED.join(","),
            crate::localise_cmd::POSES_CSV_HEADER
        );
    };
    let state_at = column("state");
    let mut poses = BTreeMap::new();
    for (n, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let bad =
            || format!("{} line {}: {line:?} does not match the header {:?}", path.display(), n + 1, header.join(","));
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != header.len() {
            bail!(bad());
        }
        let index: usize = fields[at[0]].trim().parse().with_context(bad)?;
        let v: Vec<f64> =
            at[1..8].iter().map(|&i| fields[i].trim().parse::<f64>()).collect::<Result<_, _>>().with_context(bad)?;
        // Failed and flagged poses label nothing: a wrong pose makes wrong labels.
        let flagged = state_at.is_some_and(|i| fields[i].trim() != "tracking");
        if !fields[at[8]].trim().is_empty() || flagged {
            continue;
        }
        let q = Quaternion::new(v[6], v[3], v[4], v[5]);
        if !v.iter().all(|x| x.is_finite()) || q.norm() < 1e-9 {
            bail!("{}: not a finite rigid pose", bad());
        }
        poses.insert(
            index,
            Isometry3::from_parts(Translation3::new(v[0], v[1], v[2]), UnitQuaternion::from_quaternion(q)),
        );
    }
    Ok(poses)
}

fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).with_context(|| format!("creating {}", path.display()))
}

/// What the files of an output folder hold, written beside them.
const LABELS_NOTE: &str = "\
# What these files hold

- `images/*.png`: the camera images, RGB.
- `labels/*.png`: the pseudolabels, palette PNGs. Each pixel's index is its label: 0 background
  (what the floorplan has), 1 foreground (clutter), 255 ignore (no label). Viewers show them
  black, white and grey; PIL and numpy read the indices.
- `gt/*.png`: the recording's ground-truth labels, where it has them, in the same form.
- `fov/*.png`: 8-bit grey, 255 inside the LiDAR's field of view, 0 outside.
- `pseudolabels.jsonl`: one line per image: its files, stamp, camera and camera pose in the map.
- `report.json`: how many images were labelled, and their scores where ground truth exists.
";

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// A camera name as part of a file name: ROS names such as `camera/color` keep their letters,
/// and anything but letters, digits, `-` and `.` becomes `_` (`camera_color`).
fn file_safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' }).collect()
}

/// Writes one image's files and returns its jsonl line.
fn write_image(out: &Path, frame: usize, stamp_ns: u64, floorplan_id: &str, image: &LabelledImage) -> Result<String> {
    let stem = format!("{frame:06}_{}", file_safe(&image.camera));
    let (w, h) = (image.image.width, image.image.height);
    let rgb = rgb_png(&image.image.rgb, w, h).with_context(|| format!("encoding image {stem}"))?;
    write(&out.join(format!("images/{stem}.png")), &rgb)?;
    write(&out.join(format!("labels/{stem}.png")), &image.pseudolabel.labels.to_palette_png())?;
    let fov = gray_png(&image.pseudolabel.fov_mask, w, h).with_context(|| format!("encoding fov mask {stem}"))?;
    write(&out.join(format!("fov/{stem}.png")), &fov)?;
    let gt_label = match &image.image.gt_labels {
        Some(gt) => {
            let gt = LabelMask::from_raw(w, h, gt.clone()).with_context(|| format!("ground truth {stem}"))?;
            write(&out.join(format!("gt/{stem}.png")), &gt.to_palette_png())?;
            Some(format!("gt/{stem}.png"))
        }
        None => None,
    };
    let line = Line {
        frame,
        stamp_ns,
        camera: &image.camera,
        floorplan_id,
        map_from_camera: Pose::from_isometry(&image.map_from_camera),
        image: format!("images/{stem}.png"),
        label: format!("labels/{stem}.png"),
        fov: format!("fov/{stem}.png"),
        gt_label,
    };
    Ok(serde_json::to_string(&line)?)
}

pub fn run(args: PseudolabelArgs) -> Result<()> {
    let config = match &args.config {
        Some(path) => planloc_config::load_edge(path)?,
        None => EdgeConfig::default(),
    };
    let mut pseudolabel = config.pseudolabel.clone();
    if let Some(n) = args.every {
        pseudolabel.every_nth_frame = n;
    }
    if let Some(m) = args.max_depth_spread_m {
        pseudolabel.max_depth_spread_m = m;
    }
    if let Some(m) = args.distance_threshold_m {
        pseudolabel.distance_threshold_m = m;
    }
    if let Err(problem) = pseudolabel.validate() {
        bail!("`{}` {}", problem.key, problem.reason);
    }
    let plan =
        Floorplan::load(&args.floorplan).with_context(|| format!("loading floorplan {}", args.floorplan.display()))?;
    let sensors =
        BagSensors::open(&args.bag, &config.sensors).with_context(|| format!("opening bag {}", args.bag.display()))?;
    for (camera, reason) in &sensors.layout.missing_cameras {
        tracing::warn!("camera {camera} left out: {reason}");
    }
    if sensors.cameras().is_empty() {
        bail!("{} has no usable camera: nothing to label", args.bag.display());
    }
    let poses = match &args.poses {
        PosesArg::GroundTruth => {
            if !sensors.has_ground_truth_pose {
                bail!("{} has no ground-truth pose; use --poses localise or --poses FILE.csv", args.bag.display());
            }
            PoseSource::GroundTruth
        }
        PosesArg::File(path) => PoseSource::Given(read_poses_csv(path)?),
        PosesArg::Localise => {
            let segmentation = match &args.segmentation {
                SegmentationArg::None => Segmentation::None,
                SegmentationArg::Model(path) => Segmentation::Model(Arc::new(
                    ModelSegmenter::load(path)
                        .with_context(|| format!("loading the segmentation model {}", path.display()))?,
                )),
            };
            let options = LocaliseOptions {
                icp: config.icp.clone(),
                tracking: config.tracking.clone(),
                segmentation,
                initial: args.initial_pose.unwrap_or(InitialPose::Search),
            };
            let bar = progress(sensors.scan_count(), "localise");
            // Only poses the tracker trusts: a wrong pose makes wrong labels.
            let mut trusted = BTreeMap::new();
            let report = localise_bag(&plan, &sensors, &options, |p| {
                bar.inc(1);
                if p.failure.is_none() && p.health.state == TrackingState::Tracking {
                    trusted.insert(p.index, p.map_from_lidar);
                }
            })?;
            bar.finish_and_clear();
            tracing::info!("localised {} scans, {} failed", report.frames, report.failures);
            PoseSource::Given(trusted)
        }
    };

    let out = &args.out;
    for sub in ["images", "labels", "fov", "gt"] {
        create_dir(&out.join(sub))?;
    }
    write(&out.join("LABELS.md"), LABELS_NOTE.as_bytes())?;
    let jsonl_path = out.join("pseudolabels.jsonl");
    let mut jsonl = std::fs::File::create(&jsonl_path).with_context(|| format!("creating {}", jsonl_path.display()))?;
    let floorplan_id = plan.id.as_str().to_owned();
    let mut summary = PseudolabelSummary::default();
    let mut ended_early: Option<String> = None;
    let mut write_ms = Vec::new();
    let bar = progress(sensors.scan_count().div_ceil(pseudolabel.every_nth_frame as u64), "pseudolabel");
    for frame in PseudolabelRun::new(&plan.index, &sensors, &poses, &pseudolabel) {
        bar.inc(1);
        let frame = match frame {
            Ok(frame) => frame,
            Err(e) => {
                tracing::warn!("skipping: {e}");
                if matches!(e, SkippedFrame::Unreadable(planloc_edge::sensors::SensorError::Bag(_))) {
                    ended_early = Some(e.to_string());
                } else {
                    summary.skip();
                }
                continue;
            }
        };
        summary.add(&frame);
        let started = Instant::now();
        // PNG encoding dominates writing: one thread per camera.
        let lines: Vec<Result<String>> = std::thread::scope(|scope| {
            let handles: Vec<_> = frame
                .images
                .iter()
                .map(|image| scope.spawn(|| write_image(out, frame.index, frame.stamp_ns, &floorplan_id, image)))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap_or_else(|_| bail!("writing an image panicked"))).collect()
        });
        for line in lines {
            // One line at a time, flushed: a crash loses at most the line being written.
            writeln!(jsonl, "{}", line?)
                .and_then(|()| jsonl.flush())
                .with_context(|| format!("writing {}", jsonl_path.display()))?;
        }
        write_ms.push(started.elapsed().as_secs_f64() * 1e3);
    }
    bar.finish_and_clear();

    let report = summary.report();
    let mut json = serde_json::to_value(&report)?;
    json["poses"] = match &args.poses {
        PosesArg::GroundTruth => "ground-truth".into(),
        PosesArg::Localise => "localise".into(),
        PosesArg::File(path) => path.display().to_string().into(),
    };
    json["every_nth_frame"] = pseudolabel.every_nth_frame.into();
    json["floorplan_id"] = floorplan_id.into();
    json["write_ms_per_frame"] = serde_json::to_value(planloc_edge::localise::Timing::of(&write_ms))?;
    write(&out.join("report.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
    let fmt = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.3}"));
    tracing::info!(
        "{} scans, {} images, {} skipped; pseudolabel mIoU {} over labelled pixels, coverage {} of the field of view; {} ms per scan (median)",
        report.frames,
        report.images,
        report.skipped_frames,
        fmt(report.pseudolabel_miou),
        fmt(report.coverage),
        report.ms_per_frame.map_or("-".to_owned(), |t| format!("{:.1}", t.median)),
    );
    if report.frames == 0 {
        bail!("no scan could be labelled (see the warnings above)");
    }
    crate::localise_cmd::check_complete(report.frames, report.skipped_frames, ended_early.as_deref())
}

fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(&format!("{what} [{{bar:30}}] {{pos}}/{{len}} scans"))
            .expect("invariant: valid template"),
    );
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_names_with_slashes_make_file_names_inside_the_folder() {
        assert_eq!(file_safe("camera/color"), "camera_color");
        assert_eq!(file_safe("cam0"), "cam0");
        // No separator is left, so a name cannot reach outside images/ or labels/.
        assert_eq!(file_safe("../up"), ".._up");
        assert!(!file_safe("a/b\\c:d").contains(['/', '\\', ':']));
    }
}
