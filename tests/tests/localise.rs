//! Localisation in the floorplan on simulated recordings: the accuracy the paper's pipeline
//! reaches with oracle segmentation, why segmenting matters, and bad bags.

use nalgebra::{Translation3, UnitQuaternion};
use planloc_config::{IcpConfig, SensorTopics, TrackingConfig};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::{InitialPose, LocaliseOptions, LocaliseReport, Segmentation, localise_bag};
use planloc_edge::sensors::BagSensors;
use planloc_sim::{SimConfig, Style};
use std::path::Path;

/// A recording at test size: 16x1024 LiDAR as the real sensor, small images.
fn record(style: Style, seed: u64, frames: usize, dir: &Path) {
    let config = SimConfig {
        style,
        seed,
        trajectories: 1,
        frames,
        image_height: 72,
        image_width: 96,
        realism: planloc_sim::Realism::Easy,
        ..SimConfig::default()
    };
    planloc_sim::simulate(&config, dir, &|_, _| {}).expect("simulate");
}

fn localise(dir: &Path, segmentation: Segmentation, initial: InitialPose) -> LocaliseReport {
    let plan = Floorplan::load(&dir.join("floorplan.ply")).unwrap();
    let sensors = BagSensors::open(&dir.join("drive-0"), &SensorTopics::default()).unwrap();
    let options =
        LocaliseOptions { icp: IcpConfig::default(), tracking: TrackingConfig::default(), segmentation, initial };
    let report = localise_bag(&plan, &sensors, &options, |_| {}).unwrap();
    eprintln!("{}: {report:?}", dir.display());
    report
}

#[test]
fn with_oracle_segmentation_the_median_xy_error_is_under_30_mm_in_every_target_style() {
    for (style, seed) in [(Style::Garage, 11), (Style::Construction, 12), (Style::Office, 13)] {
        let dir = tempfile::tempdir().unwrap();
        record(style, seed, 30, dir.path());
        let report = localise(dir.path(), Segmentation::GroundTruth, InitialPose::Search);
        assert_eq!(report.frames, 30, "{style}");
        assert_eq!(report.failures, 0, "{style}: {report:?}");
        let error = report.tracking.xy_error_mm.unwrap();
        assert!(error.median < 30.0, "{style}: median x-y error {} mm", error.median);
    }
}

#[test]
fn localisation_converges_from_a_start_0_3_m_and_5_degrees_off() {
    let dir = tempfile::tempdir().unwrap();
    record(Style::Office, 21, 15, dir.path());
    let sensors = BagSensors::open(&dir.path().join("drive-0"), &SensorTopics::default()).unwrap();
    let first_truth = sensors.frames().next().unwrap().unwrap().gt_map_from_lidar.unwrap();
    let start = Translation3::new(0.21, -0.21, 0.0)
        * first_truth
        * UnitQuaternion::from_euler_angles(0.0, 0.0, 5f64.to_radians());
    let report = localise(dir.path(), Segmentation::GroundTruth, InitialPose::Given(start));
    let error = report.tracking.xy_error_mm.unwrap();
    assert!(error.median < 30.0, "median x-y error {} mm after a 0.3 m / 5 degree start offset", error.median);
}

/// The height too: a sparse 16x360 LiDAR in a cluttered garage, where parked cars within 2 m of
/// the floor once pulled scans 0.2 to 0.33 m down (x-y stayed at millimetres, so only the
/// pseudolabels showed it). Every scan within 3 cm of the true height, with and without
/// segmentation.
#[test]
fn the_height_holds_in_a_cluttered_garage_seen_by_a_sparse_lidar() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = SimConfig {
        style: Style::Garage,
        seed: 5,
        trajectories: 1,
        frames: 6,
        image_height: 48,
        image_width: 64,
        realism: planloc_sim::Realism::Easy,
        ..SimConfig::default()
    };
    config.lidar.steps_per_revolution = 360;
    planloc_sim::simulate(&config, dir.path(), &|_, _| {}).expect("simulate");
    let plan = Floorplan::load(&dir.path().join("floorplan.ply")).unwrap();
    let sensors = BagSensors::open(&dir.path().join("drive-0"), &SensorTopics::default()).unwrap();
    for segmentation in [Segmentation::None, Segmentation::GroundTruth] {
        let name = segmentation.name();
        let options = LocaliseOptions {
            icp: IcpConfig::default(),
            tracking: TrackingConfig::default(),
            segmentation,
            initial: InitialPose::Search,
        };
        let mut poses = Vec::new();
        localise_bag(&plan, &sensors, &options, |p| poses.push(p)).unwrap();
        assert_eq!(poses.len(), 6);
        for pose in &poses {
            let truth = pose.gt_map_from_lidar.unwrap();
            let dz = pose.map_from_lidar.translation.z - truth.translation.z;
            assert!(dz.abs() < 0.03, "{name}, scan {}: height {dz:+.3} m off", pose.index);
        }
    }
}

#[test]
fn in_a_cluttered_building_no_segmentation_is_worse_than_oracle_segmentation() {
    let dir = tempfile::tempdir().unwrap();
    record(Style::Office, 31, 40, dir.path());
    let gt = localise(dir.path(), Segmentation::GroundTruth, InitialPose::GroundTruth);
    let none = localise(dir.path(), Segmentation::None, InitialPose::GroundTruth);
    let (gt_error, none_error) = (gt.tracking.xy_error_mm.unwrap(), none.tracking.xy_error_mm.unwrap());
    assert!(
        none_error.mean > 1.5 * gt_error.mean || none.failures > gt.failures,
        "none {none_error:?} ({} failures) vs gt {gt_error:?} ({} failures)",
        none.failures,
        gt.failures
    );
}

#[test]
fn malformed_and_empty_scans_are_counted_not_fatal_and_missing_cameras_are_named() {
    use planloc_bag::BagWriter;
    use planloc_bag::messages::{PointCloud2, PoseStamped};
    let dir = tempfile::tempdir().unwrap();
    record(Style::Garage, 41, 6, dir.path());
    let good = dir.path().join("drive-0");
    let clouds: Vec<PointCloud2> = planloc_tests::read_all(&good, "/lidar/points");
    let poses: Vec<PoseStamped> = planloc_tests::read_all(&good, "/ground_truth/pose");
    let broken = dir.path().join("broken");
    let mut bag = BagWriter::create(&broken).unwrap();
    for (i, (cloud, pose)) in clouds.iter().zip(&poses).enumerate() {
        let stamp_ns = cloud.header.stamp.to_ns();
        bag.write("/ground_truth/pose", stamp_ns, pose).unwrap();
        let mut cloud = cloud.clone();
        match i {
            2 => cloud.point_step = 8, // smaller than x, y, z need
            3 => cloud.data.truncate(cloud.data.len() / 2),
            4 => {
                cloud.width = 0;
                cloud.row_step = 0;
                cloud.data.clear();
            }
            _ => {}
        }
        bag.write("/lidar/points", stamp_ns, &cloud).unwrap();
    }
    bag.finish().unwrap();

    let plan = Floorplan::load(&dir.path().join("floorplan.ply")).unwrap();
    let sensors = BagSensors::open(&broken, &SensorTopics::default()).unwrap();
    assert_eq!(
        sensors.layout.missing_cameras.len(),
        3,
        "the bag has no camera topics: {:?}",
        sensors.layout.missing_cameras
    );
    assert!(sensors.layout.missing_cameras[0].1.contains("/cam0/image_raw"));
    let options = LocaliseOptions {
        icp: IcpConfig::default(),
        tracking: TrackingConfig::default(),
        segmentation: Segmentation::None,
        initial: InitialPose::GroundTruth,
    };
    let mut poses = Vec::new();
    let report = localise_bag(&plan, &sensors, &options, |p| poses.push(p)).unwrap();
    assert_eq!(report.skipped_frames, 2, "wrong point_step and truncated data are skipped: {report:?}");
    assert_eq!(report.frames, 4);
    let empty = poses.iter().find(|p| p.index == 4).unwrap();
    assert!(empty.failure.as_deref().unwrap_or("").contains("too few points"), "{:?}", empty.failure);
    // Oracle segmentation needs cameras: a clear error, not a panic.
    let options = LocaliseOptions { segmentation: Segmentation::GroundTruth, ..options };
    assert!(localise_bag(&plan, &sensors, &options, |_| {}).is_err());
}

/// A real robot's tf tree has several hops (base_link -> os_lidar, base_link -> camera_link ->
/// camera_color_optical_frame), spread over several `/tf_static` messages. Each camera's pose
/// in the LiDAR's frame is the chain through the tree, as with one hop; a camera with no path to
/// the LiDAR is left out with both frames named. Before, the last hop was taken for the whole.
#[test]
fn cameras_are_placed_through_a_tf_tree_of_several_hops_and_a_broken_tree_is_named() {
    use planloc_bag::BagWriter;
    use planloc_bag::messages::{CameraInfo, Header, Image, PointCloud2, TFMessage, Transform, TransformStamped};
    let dir = tempfile::tempdir().unwrap();
    record(Style::Garage, 43, 2, dir.path());
    let one_hop = dir.path().join("drive-0");
    let expected = BagSensors::open(&one_hop, &SensorTopics::default()).unwrap();
    assert_eq!(expected.cameras().len(), 3);

    let hop = |parent: &str, child: &str, parent_from_child: &nalgebra::Isometry3<f64>| TransformStamped {
        header: Header { frame_id: parent.into(), ..Header::default() },
        child_frame_id: child.into(),
        transform: Transform::from_isometry(parent_from_child),
    };
    let write = |bag_dir: &Path, keep_link_of: usize| {
        let mut bag = BagWriter::create(bag_dir).unwrap();
        let cloud: PointCloud2 = planloc_tests::read_all(&one_hop, "/lidar/points").remove(0);
        let stamp_ns = cloud.header.stamp.to_ns();
        bag.write("/lidar/points", stamp_ns, &cloud).unwrap();
        let base_from_lidar = nalgebra::Isometry3::new([0.1, -0.2, 0.6].into(), [0.0, 0.0, 0.4].into());
        // The LiDAR under base_link, in one message; each camera two hops under base_link, in another.
        let lidar_message = TFMessage { transforms: vec![hop("base_link", "lidar", &base_from_lidar)] };
        let mut cameras = TFMessage { transforms: Vec::new() };
        for (i, calibration) in expected.cameras().iter().enumerate() {
            let name = &calibration.name;
            let info: CameraInfo = planloc_tests::read_all(&one_hop, &format!("/{name}/camera_info")).remove(0);
            let image: Image = planloc_tests::read_all(&one_hop, &format!("/{name}/image_raw")).remove(0);
            bag.write(&format!("/{name}/camera_info"), stamp_ns, &info).unwrap();
            bag.write(&format!("/{name}/image_raw"), stamp_ns, &image).unwrap();
            let base_from_link = nalgebra::Isometry3::new([0.3, 0.1 * i as f64, 0.4].into(), [0.0, 0.1, -0.3].into());
            let link_from_optical = base_from_link.inverse() * base_from_lidar * calibration.lidar_from_camera;
            if i != keep_link_of {
                cameras.transforms.push(hop("base_link", &format!("{name}_link"), &base_from_link));
            }
            cameras.transforms.push(hop(&format!("{name}_link"), &info.header.frame_id, &link_from_optical));
        }
        bag.write("/tf_static", stamp_ns, &lidar_message).unwrap();
        bag.write("/tf_static", stamp_ns, &cameras).unwrap();
        bag.finish().unwrap();
    };

    let tree_bag = dir.path().join("tree");
    write(&tree_bag, usize::MAX);
    let sensors = BagSensors::open(&tree_bag, &SensorTopics::default()).unwrap();
    assert!(sensors.layout.missing_cameras.is_empty(), "{:?}", sensors.layout.missing_cameras);
    for (got, want) in sensors.cameras().iter().zip(expected.cameras()) {
        let difference = (got.lidar_from_camera.to_homogeneous() - want.lidar_from_camera.to_homogeneous()).norm();
        assert!(difference < 1e-9, "{}: {} off", got.name, difference);
    }

    // cam1's link to base_link missing: cam1 is left out, and the reason names both frames.
    let broken_bag = dir.path().join("broken-tree");
    write(&broken_bag, 1);
    let sensors = BagSensors::open(&broken_bag, &SensorTopics::default()).unwrap();
    assert_eq!(sensors.cameras().len(), 2);
    let (camera, reason) = &sensors.layout.missing_cameras[0];
    assert_eq!(camera, "cam1");
    assert!(reason.contains("\"lidar\"") && reason.contains("cam1_optical"), "{reason}");
}

/// A 2 m/s drive with the LiDAR's motion during each sweep (and nothing else of `paper`): the
/// last points of a sweep are 40 cm from where the first were measured. Deskewing with the
/// motion between the last poses must bring the error down.
#[test]
fn deskewing_lowers_the_error_of_a_fast_drive() {
    let dir = tempfile::tempdir().unwrap();
    let effects = planloc_sim::Effects {
        smooth_driving: true,
        lidar: planloc_sim::realism::LidarEffects { sweep_distortion: true, ..Default::default() },
        ..Default::default()
    };
    let mut config = SimConfig {
        style: Style::Office,
        seed: 3,
        trajectories: 1,
        frames: 80,
        image_height: 24,
        image_width: 32,
        speed_mps: 2.0,
        effects: Some(effects),
        ..SimConfig::default()
    };
    config.lidar.steps_per_revolution = 512;
    planloc_sim::simulate(&config, dir.path(), &|_, _| {}).expect("simulate");
    let plan = Floorplan::load(&dir.path().join("floorplan.ply")).unwrap();
    let median_mm = |deskew: bool| {
        let mut topics = SensorTopics::default();
        topics.lidar.deskew = deskew;
        let sensors = BagSensors::open(&dir.path().join("drive-0"), &topics).unwrap();
        let options = LocaliseOptions {
            icp: IcpConfig::default(),
            tracking: TrackingConfig::default(),
            segmentation: Segmentation::GroundTruth,
            initial: InitialPose::GroundTruth,
        };
        let report = localise_bag(&plan, &sensors, &options, |_| {}).unwrap();
        let error = report.tracking.xy_error_mm.unwrap();
        eprintln!("deskew {deskew}: x-y error {error:?}");
        error.median
    };
    let (skewed, deskewed) = (median_mm(false), median_mm(true));
    assert!(deskewed < 0.6 * skewed, "median x-y error {deskewed:.1} mm deskewed, {skewed:.1} mm not");
}

/// A `paper` office with wheel odometry on /tf (seed 1, 300 scans, ground-truth segmentation).
/// Its walls stand off the plan and its doors differ from it, and in one corridor the scans
/// fit the plan about as well some metres back: predicted by constant velocity, one fit that
/// slides there sets a velocity that carries the next scans further, unnoticed (107 scans
/// over 0.3 m unflagged when measured). Predicted by the odometry's motion, the robot must not
/// lose itself unnoticed, and its error tail must be far shorter.
#[test]
fn wheel_odometry_keeps_a_paper_drive_from_sliding_away_unnoticed() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = SimConfig {
        style: Style::Office,
        seed: 1,
        trajectories: 1,
        frames: 300,
        image_height: 48,
        image_width: 64,
        realism: planloc_sim::Realism::Paper,
        ..SimConfig::default()
    };
    config.lidar.steps_per_revolution = 512;
    let info = planloc_sim::simulate(&config, dir.path(), &|_, _| {}).expect("simulate");
    assert_eq!(info.topics.odometry.as_deref(), Some("/tf"), "a paper world has wheel odometry");
    let plan = Floorplan::load(&dir.path().join("floorplan.ply")).unwrap();
    let sensors = BagSensors::open(&dir.path().join("drive-0"), &SensorTopics::default()).unwrap();
    assert!(sensors.layout.odometry.is_ok(), "the bag's odometry is found: {:?}", sensors.layout.odometry);
    let run = |use_odometry: bool| {
        let options = LocaliseOptions {
            icp: IcpConfig::default(),
            tracking: TrackingConfig { use_odometry, ..TrackingConfig::default() },
            segmentation: Segmentation::GroundTruth,
            initial: InitialPose::GroundTruth,
        };
        let report = localise_bag(&plan, &sensors, &options, |_| {}).unwrap();
        let t = &report.tracking;
        eprintln!("odometry {use_odometry}: x-y error {:?}, unnoticed {:?}", t.xy_error_mm, t.unnoticed_losses);
        (t.xy_error_mm.unwrap(), t.unnoticed_losses.unwrap())
    };
    let ((with, unnoticed_with), (without, _)) = (run(true), run(false));
    assert_eq!(unnoticed_with, 0, "with odometry: {with:?}");
    assert!(
        with.p95 < 0.5 * without.p95,
        "p95 x-y error {:.0} mm with odometry, {:.0} mm without",
        with.p95,
        without.p95
    );
    assert!(with.median < 60.0, "median x-y error with odometry {:.1} mm", with.median);
}
