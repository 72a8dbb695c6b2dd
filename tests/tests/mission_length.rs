//! Localisation at the length of a mission: drives of hundreds of scans, where small errors
//! compound and a tracker that cannot tell it is lost goes on reporting nonsense. Counted: the
//! tail of the error, unit quaternions, and unnoticed losses (a pose more than 0.3 m off that
//! the tracker did not flag), which must be none. Also: a kidnapped robot, a robot with no
//! initial pose, and a corridor that constrains nothing along its length.

use nalgebra::Point3;
use planloc_bag::BagWriter;
use planloc_bag::messages::{Header, PointCloud2, PoseStamped, TFMessage, Time, Transform, TransformStamped};
use planloc_config::{IcpConfig, SensorTopics, TrackingConfig};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::tracking::TrackingState;
use planloc_edge::localise::{
    FramePose, InitialPose, LocaliseOptions, LocaliseReport, Localiser, Segmentation, Stats, TrackingSummary,
    localise_bag, localise_frame, segment_points,
};
use planloc_edge::sensors::BagSensors;
use planloc_mesh::TriangleMesh;
use planloc_sim::{SimConfig, Style};
use std::path::Path;

/// A recording at test size: a 16x512 LiDAR, 48x64 images.
fn record(style: Style, seed: u64, trajectories: usize, frames: usize, dir: &Path) {
    let mut config = SimConfig {
        style,
        seed,
        trajectories,
        frames,
        image_height: 48,
        image_width: 64,
        realism: planloc_sim::Realism::Easy,
        ..SimConfig::default()
    };
    config.lidar.steps_per_revolution = 512;
    planloc_sim::simulate(&config, dir, &|_, _| {}).expect("simulate");
}

fn localise(plan: &Path, bag: &Path, segmentation: Segmentation) -> (Vec<FramePose>, LocaliseReport) {
    localise_from(plan, bag, segmentation, InitialPose::Search)
}

fn localise_from(
    plan: &Path,
    bag: &Path,
    segmentation: Segmentation,
    initial: InitialPose,
) -> (Vec<FramePose>, LocaliseReport) {
    let plan = Floorplan::load(plan).unwrap();
    let sensors = BagSensors::open(bag, &SensorTopics::default()).unwrap();
    let options =
        LocaliseOptions { icp: IcpConfig::default(), tracking: TrackingConfig::default(), segmentation, initial };
    let mut poses = Vec::new();
    let report = localise_bag(&plan, &sensors, &options, |p| poses.push(p)).unwrap();
    (poses, report)
}

fn assert_unit_quaternions(poses: &[FramePose], what: &str) {
    for p in poses {
        let norm = p.map_from_lidar.rotation.quaternion().norm();
        assert!((norm - 1.0).abs() < 1e-12, "{what}: scan {} has |q| = {norm}", p.index);
    }
}

/// One drive of 600 scans (two minutes at 5 Hz) in `style`, localised from no initial pose
/// with oracle and with no segmentation: the problems found (unnoticed losses, a p95 x-y error
/// of 50 mm or more with oracle segmentation), none when the goal holds.
fn two_minute_drive(style: Style, seed: u64) -> Vec<String> {
    let mut problems = Vec::new();
    let dir = tempfile::tempdir().unwrap();
    record(style, seed, 1, 600, dir.path());
    for segmentation in [Segmentation::GroundTruth, Segmentation::None] {
        let name = segmentation.name();
        let (poses, report) = localise(&dir.path().join("floorplan.ply"), &dir.path().join("drive-0"), segmentation);
        let summary = &report.tracking;
        eprintln!("{style} seed {seed} {name}: {}", summary.describe());
        assert_eq!(report.frames, 600, "{style} {seed} {name}");
        assert_unit_quaternions(&poses, &format!("{style} {seed} {name}"));
        if summary.unnoticed_losses != Some(0) {
            problems.push(format!("{style} seed {seed} {name}: {}", summary.describe()));
        }
        let p95 = summary.xy_error_mm.unwrap().p95;
        if name == "gt" && (p95.is_nan() || p95 >= 50.0) {
            problems.push(format!("{style} seed {seed} gt: p95 x-y error {p95:.1} mm"));
        }
    }
    problems
}

/// A two-minute drive in each target style, two seeds each, with oracle and with no
/// segmentation: no unnoticed loss, unit quaternions, and with oracle segmentation a p95 x-y
/// error under 50 mm.
#[test]
fn two_minute_drives_hold_in_every_style_with_no_unnoticed_loss() {
    let problems: Vec<String> = [(Style::Garage, 101), (Style::Construction, 103), (Style::Office, 105)]
        .into_iter()
        .flat_map(|(style, seed)| two_minute_drive(style, seed))
        .collect();
    assert!(problems.is_empty(), "{problems:#?}");
}

/// The second seed of each style. Office seed 106 once lost itself for good here: with the floor
/// barely seen, a velocity in z carried the height away and the true hypothesis lost to its
/// mirror image (the motion model now keeps the robot on its floor).
#[test]
fn two_minute_drives_on_second_seeds() {
    let problems: Vec<String> = [(Style::Garage, 102), (Style::Construction, 104), (Style::Office, 106)]
        .into_iter()
        .flat_map(|(style, seed)| two_minute_drive(style, seed))
        .collect();
    assert!(problems.is_empty(), "{problems:#?}");
}

/// A network that calls the floor foreground (a weak one does) leaves ICP nothing below the
/// LiDAR to pin its height: the height then wandered from 0.1 to 2.6 m (truly 1.0 m) and the
/// pose slid into lookalike rooms unnoticed. The floor measured in each raw scan holds it: over
/// a two-minute office drive with every floor return dropped from ICP's points, no unnoticed
/// loss, and the LiDAR's height within 5 cm and its tilt within 1 degree on 95 % of the tracked
/// scans (ICP in six degrees of freedom can still tip one scan: the maximum is printed).
#[test]
fn the_floor_under_the_robot_holds_its_height_when_segmentation_drops_the_floor() {
    let dir = tempfile::tempdir().unwrap();
    record(Style::Office, 107, 1, 600, dir.path());
    let plan = Floorplan::load(&dir.path().join("floorplan.ply")).unwrap();
    let sensors = BagSensors::open(&dir.path().join("drive-0"), &SensorTopics::default()).unwrap();
    for floor_from_scan in [true, false] {
        let tracking = TrackingConfig { floor_from_scan, ..TrackingConfig::default() };
        let mut localiser = Localiser::new(IcpConfig::default(), tracking, None);
        let mut poses = Vec::new();
        let (mut height_errors_m, mut tilt_errors_deg) = (Vec::new(), Vec::new());
        for frame in sensors.frames() {
            let frame = frame.unwrap();
            let truth = frame.gt_map_from_lidar.unwrap();
            // Background by the labels, less every return within 10 cm of the floor (z = 0).
            let kept: Vec<Point3<f64>> = segment_points(&frame, &sensors, &Segmentation::GroundTruth)
                .unwrap()
                .kept
                .expect("segmented by the labels")
                .into_iter()
                .filter(|p| (truth * p).z > 0.1)
                .collect();
            let pose = localise_frame(&mut localiser, &plan, &frame, Some(&kept)).unwrap();
            if pose.health.state == TrackingState::Tracking {
                height_errors_m.push((pose.map_from_lidar.translation.z - truth.translation.z).abs());
                let up = |r: &nalgebra::UnitQuaternion<f64>| r.inverse() * nalgebra::Vector3::z();
                tilt_errors_deg.push(up(&pose.map_from_lidar.rotation).angle(&up(&truth.rotation)).to_degrees());
            }
            poses.push(pose);
        }
        let summary = TrackingSummary::of(&poses);
        // The p95 and the maximum.
        let tail = |v: &[f64]| Stats::of(v).map_or((f64::NAN, f64::NAN), |s| (s.p95, s.max));
        let (height, tilt) = (tail(&height_errors_m), tail(&tilt_errors_deg));
        eprintln!(
            "floor_from_scan = {floor_from_scan}: {}; {} tracked scans; height error p95 / max {:.3} / {:.3} m, tilt error p95 / max {:.2} / {:.2} deg",
            summary.describe(),
            height_errors_m.len(),
            height.0,
            height.1,
            tilt.0,
            tilt.1
        );
        if floor_from_scan {
            assert_eq!(summary.unnoticed_losses, Some(0), "{}", summary.describe());
            assert!(height_errors_m.len() > 300, "only {} of 600 scans tracked", height_errors_m.len());
            assert!(height.0 < 0.05, "height error p95 {:.3} m", height.0);
            assert!(tilt.0 < 1.0, "tilt error p95 {:.2} deg", tilt.0);
        }
    }
}

/// Two drives of one building spliced into one bag: at scan 150 the robot is carried elsewhere.
/// The tracker flags the loss within 3 scans and its pose is back under 50 mm within 10 (it may
/// still be flagged ambiguous while a repeated room fits as well).
#[test]
fn a_kidnapped_robot_notices_within_3_scans_and_recovers_within_10() {
    kidnap(Style::Office, 111, false);
}

/// The same in a garage, whose bays look alike: the pose after the kidnap fits passably, so the
/// tracker is only suspect, not lost, and it is a search of the plan after a run of suspect scans
/// that finds the robot again.
#[test]
fn a_kidnapped_robot_in_a_garage_notices_and_recovers() {
    kidnap(Style::Garage, 112, false);
}

/// Both kidnaps again with wheel odometry in the bag that goes on as if nothing happened (the
/// wheels do not know the robot was carried): the odometry's place is wrong from the splice on,
/// and the tracker, which lets the odometry win ties between places, must still take the true
/// place once it fits confidently.
#[test]
fn a_kidnapped_robot_with_wheel_odometry_notices_and_recovers() {
    kidnap(Style::Office, 111, true);
    kidnap(Style::Garage, 112, true);
}

fn kidnap(style: Style, seed: u64, odometry: bool) {
    {
        let dir = tempfile::tempdir().unwrap();
        record(style, seed, 2, 300, dir.path());
        let splice = 150;
        let spliced = dir.path().join("kidnapped");
        splice_drives(&dir.path().join("drive-0"), &dir.path().join("drive-1"), splice, &spliced, odometry);
        let (poses, report) = localise(&dir.path().join("floorplan.ply"), &spliced, Segmentation::None);
        eprintln!("{style} kidnapped (odometry {odometry}): {}", report.tracking.describe());
        assert_eq!(poses.len(), 300);
        let jump_m = (poses[splice].gt_map_from_lidar.unwrap().translation.vector
            - poses[splice - 1].gt_map_from_lidar.unwrap().translation.vector)
            .norm();
        assert!(jump_m > 2.0, "{style}: the splice moved the robot only {jump_m:.2} m");
        let flagged = poses[splice..].iter().position(|p| p.health.state.flagged()).expect("the loss is flagged");
        assert!(flagged < 3, "{style}: flagged {flagged} scans after the kidnap");
        let back = poses[splice..]
            .iter()
            .position(|p| p.health.state != TrackingState::Lost && p.xy_error_mm().unwrap() < 50.0)
            .expect("recovers");
        let after: Vec<(TrackingState, f64)> =
            poses[splice..splice + 12].iter().map(|p| (p.health.state, p.xy_error_mm().unwrap().round())).collect();
        eprintln!("{style} after the kidnap: {after:?}");
        assert!(back < 10, "{style}: back under 50 mm {back} scans after the kidnap");
        assert_eq!(report.tracking.unnoticed_losses, Some(0), "{style}: {}", report.tracking.describe());
    }
}

/// Scans `..splice` of `first` and `splice..` of `second` (LiDAR and ground truth), stamped
/// as one drive. With `odometry`, also wheel odometry on /tf (odom -> lidar) at every scan:
/// exact over each drive, and across the splice it carries on from the first drive's last pose
/// by the second drive's motion.
fn splice_drives(first: &Path, second: &Path, splice: usize, out: &Path, odometry: bool) {
    let clouds = |bag: &Path| planloc_tests::read_all::<PointCloud2>(bag, "/lidar/points");
    let truths = |bag: &Path| planloc_tests::read_all::<PoseStamped>(bag, "/ground_truth/pose");
    let (clouds_a, clouds_b, truth_a, truth_b) = (clouds(first), clouds(second), truths(first), truths(second));
    let mut bag = BagWriter::create(out).unwrap();
    let scans =
        clouds_a[..splice].iter().zip(&truth_a[..splice]).chain(clouds_b[splice..].iter().zip(&truth_b[splice..]));
    for (i, (cloud, truth)) in scans.enumerate() {
        let stamp_ns = clouds_a[0].header.stamp.to_ns() + i as u64 * 200_000_000;
        let (mut cloud, mut truth) = (cloud.clone(), truth.clone());
        cloud.header.stamp = Time::from_ns(stamp_ns);
        truth.header.stamp = Time::from_ns(stamp_ns);
        bag.write("/ground_truth/pose", stamp_ns, &truth).unwrap();
        if odometry {
            let pose = |truth: &PoseStamped| truth.pose.to_isometry().unwrap();
            let odom_from_lidar = if i < splice {
                pose(&truth_a[i])
            } else {
                pose(&truth_a[splice - 1]) * pose(&truth_b[splice - 1]).inverse() * pose(&truth_b[i])
            };
            let transform = TransformStamped {
                header: Header { stamp: Time::from_ns(stamp_ns), frame_id: "odom".into() },
                child_frame_id: "lidar".into(),
                transform: Transform::from_isometry(&odom_from_lidar),
            };
            bag.write("/tf", stamp_ns, &TFMessage { transforms: vec![transform] }).unwrap();
        }
        bag.write("/lidar/points", stamp_ns, &cloud).unwrap();
    }
    bag.finish().unwrap();
}

/// With no initial pose, the first scan is found by searching the whole plan, three seeds in
/// every style. A building of repeated rooms, or a symmetric one, fits one scan in several
/// places: the tracker then keeps them all as hypotheses, flags the pose ambiguous and lets
/// the drive tell them apart. Asserted: no pose more than 0.3 m off goes unflagged in the first
/// 25 scans of any run, and the truth (within 0.1 m in x-y and 2 degrees of yaw) is among the
/// hypotheses within the first 10 scans (2 s) in at least 8 of the 9 runs (32 candidates checked,
/// hypotheses kept within 0.15 of the best inlier share; with 0.1, 7 of 9; with 16 candidates, 6).
/// The goal is all 9: garage seed 122 misses it (the candidate nearest the truth, 0.8 m off along
/// a row of bays, slides to a neighbouring bay under ICP); see BENCHMARKS.md ("Localisation over a
/// whole mission").
#[test]
fn with_no_initial_pose_global_localisation_finds_the_first_scans() {
    let mut found = Vec::new();
    let mut times_ms = Vec::new();
    for style in [Style::Garage, Style::Construction, Style::Office] {
        for seed in [121, 122, 123] {
            let dir = tempfile::tempdir().unwrap();
            record(style, seed, 1, 25, dir.path());
            let plan = Floorplan::load(&dir.path().join("floorplan.ply")).unwrap();
            let sensors = BagSensors::open(&dir.path().join("drive-0"), &SensorTopics::default()).unwrap();
            let mut localiser = Localiser::new(IcpConfig::default(), TrackingConfig::default(), None);
            let mut poses = Vec::new();
            let mut truth_kept_from: Option<usize> = None;
            for frame in sensors.frames() {
                let frame = frame.unwrap();
                poses.push(localise_frame(&mut localiser, &plan, &frame, None).unwrap());
                let truth = frame.gt_map_from_lidar.unwrap();
                let kept = localiser.hypotheses().iter().any(|h| {
                    let xy = (h.translation.vector - truth.translation.vector).xy().norm();
                    let yaw = h.rotation.euler_angles().2 - truth.rotation.euler_angles().2;
                    xy < 0.1 && planloc_edge::localise::relocalise::normalise_angle(yaw).abs() < 2f64.to_radians()
                });
                if kept && truth_kept_from.is_none() {
                    truth_kept_from = Some(frame.index);
                }
            }
            let truth_kept = truth_kept_from.is_some_and(|scan| scan < 10);
            let search = poses[0].health.relocalisation.expect("the first scan is searched for");
            let summary = TrackingSummary::of(&poses);
            let resolved = poses.iter().position(|p| p.health.state == TrackingState::Tracking);
            eprintln!(
                "{style} seed {seed}: searched in {:.0} ms, truth among the hypotheses from scan {truth_kept_from:?}, one left from scan {resolved:?}",
                search.ms
            );
            assert_eq!(summary.unnoticed_losses, Some(0), "{style} seed {seed}: {}", summary.describe());
            found.push((style, seed, truth_kept));
            times_ms.push(search.ms);
        }
    }
    eprintln!("global search times (ms): {times_ms:.0?}");
    let kept = found.iter().filter(|f| f.2).count();
    assert!(kept >= 8, "the truth was among the hypotheses within 10 scans in only {kept} of 9: {found:?}");
}

/// A 100 m corridor, 2.4 m wide, seen by a LiDAR of 30 m range: in its middle nothing faces
/// along it. The tracker reports that direction as weak and never claims a pose it does not
/// have: no unnoticed loss, and poses it calls tracking are within 0.1 m. It starts from its
/// true pose: the corridor is symmetric end to end, so a search could not tell its ends apart
/// (that case is the global tests').
#[test]
fn in_a_featureless_corridor_the_weak_direction_is_reported_not_hidden() {
    let dir = tempfile::tempdir().unwrap();
    let plan_path = dir.path().join("corridor.ply");
    std::fs::write(&plan_path, corridor_ply(100.0, 2.4, 3.0)).unwrap();
    let mut config = SimConfig {
        style: Style::Office,
        seed: 131,
        trajectories: 1,
        frames: 400,
        image_height: 48,
        image_width: 64,
        floorplan: Some(plan_path.clone()),
        realism: planloc_sim::Realism::Easy,
        ..SimConfig::default()
    };
    config.lidar.steps_per_revolution = 512;
    config.lidar.max_range_m = 30.0;
    planloc_sim::simulate(&config, dir.path(), &|_, _| {}).expect("simulate the corridor");
    let (poses, report) =
        localise_from(&plan_path, &dir.path().join("drive-0"), Segmentation::GroundTruth, InitialPose::GroundTruth);
    eprintln!("corridor: {}", report.tracking.describe());
    let weak: Vec<&FramePose> = poses.iter().filter(|p| p.health.weak_direction_xy.is_some()).collect();
    assert!(!weak.is_empty(), "no scan was reported weak in the corridor: {}", report.tracking.describe());
    for p in &weak {
        let [dx, _] = p.health.weak_direction_xy.unwrap();
        assert!(
            dx.abs() > 0.95,
            "scan {}: weak direction {:?} is not along the corridor",
            p.index,
            p.health.weak_direction_xy
        );
    }
    // Where the robot is more than 35 m from both ends, no scan claims to be tracking.
    for p in &poses {
        let x = p.gt_map_from_lidar.unwrap().translation.x;
        if x > 35.0 && x < 65.0 {
            assert!(p.health.state.flagged(), "scan {} at x = {x:.1} m claims {:?}", p.index, p.health.state);
        }
        if p.health.state == TrackingState::Tracking {
            assert!(
                p.xy_error_mm().unwrap() < 100.0,
                "scan {} claims tracking {:.0} mm off",
                p.index,
                p.xy_error_mm().unwrap()
            );
        }
    }
    assert_eq!(report.tracking.unnoticed_losses, Some(0), "{}", report.tracking.describe());
}

/// A closed corridor along x from 0 to `length_m`: floor, ceiling, two side walls and two end
/// walls as 0.2 m thick slabs, normals out of the solids.
fn corridor_ply(length_m: f64, width_m: f64, height_m: f64) -> String {
    let t = 0.2;
    let slabs = [
        ([-t, -t, -t], [length_m + t, width_m + t, 0.0]),
        ([-t, -t, height_m], [length_m + t, width_m + t, height_m + t]),
        ([-t, -t, 0.0], [length_m + t, 0.0, height_m]),
        ([-t, width_m, 0.0], [length_m + t, width_m + t, height_m]),
        ([-t, 0.0, 0.0], [0.0, width_m, height_m]),
        ([length_m, 0.0, 0.0], [length_m + t, width_m, height_m]),
    ];
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    for (lo, hi) in slabs {
        let mesh = box_mesh(lo, hi);
        let base = vertices.len() as u32;
        vertices.extend(mesh.vertices_m);
        triangles.extend(mesh.triangles.into_iter().map(|t| t.map(|i| i + base)));
    }
    let mut ply = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        vertices.len(),
        triangles.len()
    );
    for v in &vertices {
        ply += &format!("{} {} {}\n", v.x, v.y, v.z);
    }
    for [a, b, c] in &triangles {
        ply += &format!("3 {a} {b} {c}\n");
    }
    ply
}

/// An axis-aligned box, triangles wound so normals point out.
fn box_mesh(lo: [f64; 3], hi: [f64; 3]) -> TriangleMesh {
    let corner =
        |i: usize| Point3::new([lo[0], hi[0]][i & 1], [lo[1], hi[1]][(i >> 1) & 1], [lo[2], hi[2]][(i >> 2) & 1]);
    let vertices: Vec<Point3<f64>> = (0..8).map(corner).collect();
    // Faces as quads (outward, counter-clockwise seen from outside).
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let triangles = quads.iter().flat_map(|[a, b, c, d]| [[*a, *b, *c], [*a, *c, *d]]).collect();
    let mesh = TriangleMesh::new(vertices, triangles).unwrap();
    let centre = Point3::new((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0);
    for t in 0..mesh.triangle_count() {
        let [a, _, _] = mesh.triangle(t);
        assert!(mesh.triangle_normal(t).dot(&(a - centre)) > 0.0, "box face {t} points in");
    }
    mesh
}
