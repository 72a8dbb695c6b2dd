//! Localisation at the length of a mission: drives of hundreds of scans, where small errors
//! compound and a tracker that cannot tell it is lost goes on reporting nonsense. Counted: the
//! tail of the error, unit quaternions, and unnoticed losses (a pose more than 0.3 m off that
//! the tracker did not flag), which must be none. Also: a kidnapped robot, a robot with no
//! initial pose, and a corridor that constrains nothing along its length.

use nalgebra::Point3;
use planloc_bag::BagWriter;
use planloc_bag::messages::{PointCloud2, PoseStamped, Time};
use planloc_config::{IcpConfig, SensorTopics, TrackingConfig};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::{FramePose, InitialPose, LocaliseOptions, LocaliseReport, Segmentation, localise_bag};
use planloc_edge::sensors::BagSensors;
use planloc_edge::tracking::TrackingState;
use planloc_mesh::TriangleMesh;
use planloc_sim::{SimConfig, Style};
use std::path::Path;

/// A recording at test size: a 16x512 LiDAR, 48x64 images.
fn record(style: Style, seed: u64, trajectories: usize, frames: usize, dir: &Path) {
    let mut config =
        SimConfig { style, seed, trajectories, frames, image_height: 48, image_width: 64, ..SimConfig::default() };
    config.lidar.steps_per_revolution = 512;
    planloc_sim::simulate(&config, dir, &|_, _| {}).expect("simulate");
}

fn localise(plan: &Path, bag: &Path, segmentation: Segmentation) -> (Vec<FramePose>, LocaliseReport) {
    let plan = Floorplan::load(plan).unwrap();
    let sensors = BagSensors::open(bag, &SensorTopics::default()).unwrap();
    let options = LocaliseOptions {
        icp: IcpConfig::default(),
        tracking: TrackingConfig::default(),
        segmentation,
        initial: InitialPose::Search,
    };
    localise_bag(&plan, &sensors, &options, |_| {}).unwrap()
}

fn assert_unit_quaternions(poses: &[FramePose], what: &str) {
    for p in poses {
        let norm = p.map_from_lidar.rotation.quaternion().norm();
        assert!((norm - 1.0).abs() < 1e-12, "{what}: scan {} has |q| = {norm}", p.index);
    }
}

/// 600 scans (two minutes at 5 Hz) in each target style, two seeds each, with oracle and with
/// no segmentation, from no initial pose: no unnoticed loss, unit quaternions, and with oracle
/// segmentation a p95 x-y error under 50 mm.
#[test]
fn two_minute_drives_hold_in_every_style_with_no_unnoticed_loss() {
    let mut failures = Vec::new();
    for (style, seeds) in [(Style::Garage, [101, 102]), (Style::Construction, [103, 104]), (Style::Office, [105, 106])]
    {
        for seed in seeds {
            let dir = tempfile::tempdir().unwrap();
            record(style, seed, 1, 600, dir.path());
            for segmentation in [Segmentation::GroundTruth, Segmentation::None] {
                let name = segmentation.name();
                let (poses, report) =
                    localise(&dir.path().join("floorplan.ply"), &dir.path().join("drive-0"), segmentation);
                let summary = &report.tracking;
                eprintln!("{style} seed {seed} {name}: {}", summary.describe());
                assert_eq!(report.frames, 600, "{style} {seed} {name}");
                assert_unit_quaternions(&poses, &format!("{style} {seed} {name}"));
                if summary.unnoticed_losses != Some(0) {
                    failures.push(format!("{style} seed {seed} {name}: {}", summary.describe()));
                }
                let p95 = summary.xy_error_mm.unwrap().p95;
                if name == "gt" && !(p95 < 50.0) {
                    failures.push(format!("{style} seed {seed} gt: p95 x-y error {p95:.1} mm"));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Two drives of one building spliced into one bag: at scan 150 the robot is carried elsewhere.
/// The tracker flags the loss within 3 scans and is back under 50 mm within 10.
#[test]
fn a_kidnapped_robot_notices_within_3_scans_and_recovers_within_10() {
    for (style, seed) in [(Style::Office, 111), (Style::Garage, 112)] {
        let dir = tempfile::tempdir().unwrap();
        record(style, seed, 2, 300, dir.path());
        let splice = 150;
        let spliced = dir.path().join("kidnapped");
        splice_drives(&dir.path().join("drive-0"), &dir.path().join("drive-1"), splice, &spliced);
        let (poses, report) = localise(&dir.path().join("floorplan.ply"), &spliced, Segmentation::None);
        eprintln!("{style} kidnapped: {}", report.tracking.describe());
        assert_eq!(poses.len(), 300);
        let jump_m = (poses[splice].gt_map_from_lidar.unwrap().translation.vector
            - poses[splice - 1].gt_map_from_lidar.unwrap().translation.vector)
            .norm();
        assert!(jump_m > 2.0, "{style}: the splice moved the robot only {jump_m:.2} m");
        let flagged = poses[splice..].iter().position(|p| p.health.state.flagged()).expect("the loss is flagged");
        assert!(flagged < 3, "{style}: flagged {flagged} scans after the kidnap");
        let back = poses[splice..]
            .iter()
            .position(|p| p.health.state == TrackingState::Tracking && p.xy_error_mm().unwrap() < 50.0)
            .expect("recovers");
        assert!(back < 10, "{style}: back under 50 mm {back} scans after the kidnap");
        assert_eq!(report.tracking.unnoticed_losses, Some(0), "{style}: {}", report.tracking.describe());
    }
}

/// Scans `..splice` of `first` and `splice..` of `second` (LiDAR and ground truth), stamped
/// as one drive.
fn splice_drives(first: &Path, second: &Path, splice: usize, out: &Path) {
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
        bag.write("/lidar/points", stamp_ns, &cloud).unwrap();
    }
    bag.finish().unwrap();
}

/// With no initial pose, the first scan is found by searching the whole plan: within 0.1 m and
/// 2 degrees in every style, three seeds each.
#[test]
fn with_no_initial_pose_global_localisation_finds_the_first_scan() {
    let mut times_ms = Vec::new();
    for style in [Style::Garage, Style::Construction, Style::Office] {
        for seed in [121, 122, 123] {
            let dir = tempfile::tempdir().unwrap();
            record(style, seed, 1, 3, dir.path());
            let (poses, report) =
                localise(&dir.path().join("floorplan.ply"), &dir.path().join("drive-0"), Segmentation::None);
            let first = &poses[0];
            let search = first.health.relocalisation.expect("the first scan is searched for");
            assert!(search.found, "{style} seed {seed}: not found ({})", report.tracking.describe());
            let (xy_mm, yaw_deg) = (first.xy_error_mm().unwrap(), first.yaw_error_deg().unwrap());
            eprintln!("{style} seed {seed}: found in {:.0} ms, {xy_mm:.1} mm, {yaw_deg:.2} deg", search.ms);
            assert!(xy_mm < 100.0 && yaw_deg < 2.0, "{style} seed {seed}: {xy_mm:.0} mm, {yaw_deg:.1} deg off");
            times_ms.push(search.ms);
        }
    }
    eprintln!("global localisation times (ms): {times_ms:.0?}");
}

/// A 100 m corridor, 2.4 m wide, seen by a LiDAR of 30 m range: in its middle nothing faces
/// along it. The tracker reports that direction as weak and never claims a pose it does not
/// have: no unnoticed loss, and poses it calls tracking are within 0.1 m.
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
        ..SimConfig::default()
    };
    config.lidar.steps_per_revolution = 512;
    config.lidar.max_range_m = 30.0;
    planloc_sim::simulate(&config, dir.path(), &|_, _| {}).expect("simulate the corridor");
    let (poses, report) = localise(&plan_path, &dir.path().join("drive-0"), Segmentation::GroundTruth);
    eprintln!("corridor: {}", report.tracking.describe());
    let weak: Vec<&FramePose> = poses.iter().filter(|p| p.health.state == TrackingState::Weak).collect();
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
