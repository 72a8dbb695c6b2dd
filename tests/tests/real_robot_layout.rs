//! A real robot's bag: the drive of a sim building rewritten by Python's `rosbags`
//! (`tests/python/real_layout_bag.py`) in a common real layout: `/ouster/points` in frame
//! `os_lidar` with float64 x, y, z and no ring field, cameras named `camera/color`, `left/color`
//! and `right/color` on `/NAME/image_raw/compressed` with `rational_polynomial` intrinsics, a
//! multi-hop tf (`base_link -> os_lidar -> camera_link -> camera_color_optical_frame`) in
//! several `/tf_static` messages, a dynamic `odom -> base_link` on `/tf`, and `.db3` storage.
//! Described in the robot config's `[sensors]`, it must localise and label as the sim's own bag
//! of the same drive does. Then the bad inputs such a bag can hold, each a clear error.

use nalgebra::Isometry3;
use planloc_bag::{
    BagWriter, CameraInfo, Header, Image, PointCloud2, RegionOfInterest, TFMessage, Time, Transform, TransformStamped,
};
use planloc_config::{CameraTopics, IcpConfig, PseudolabelConfig, SensorTopics, TrackingConfig};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::{InitialPose, LocaliseOptions, Segmentation, localise_bag};
use planloc_edge::pseudolabel::run::{PoseSource, PseudolabelRun};
use planloc_edge::sensors::{BagSensors, SensorError};
use planloc_sim::{SimConfig, Style};
use planloc_tests::run_python;
use std::collections::BTreeMap;
use std::path::Path;

/// The `[sensors]` of the robot `real_layout_bag.py` describes.
fn real_robot_sensors() -> SensorTopics {
    let camera = |name: &str| CameraTopics {
        name: name.into(),
        image: format!("/{name}/image_raw/compressed"),
        camera_info: format!("/{name}/camera_info"),
    };
    SensorTopics {
        lidar_points: "/ouster/points".into(),
        cameras: vec![camera("camera/color"), camera("left/color"), camera("right/color")],
        base_frame: "base_link".into(),
        ..SensorTopics::default()
    }
}

/// Every scan's pose, by scan index.
fn localise(plan: &Floorplan, bag: &Path, sensors: &SensorTopics) -> BTreeMap<usize, Isometry3<f64>> {
    let opened = BagSensors::open(bag, sensors).unwrap();
    assert!(opened.layout.missing_cameras.is_empty(), "{}: {:?}", bag.display(), opened.layout.missing_cameras);
    let options = LocaliseOptions {
        icp: IcpConfig::default(),
        // The real layout's bag has odometry (/tf odom -> base_link), the easy sim bag none:
        // predicted alike, both bags must give the same poses.
        tracking: TrackingConfig { use_odometry: false, ..TrackingConfig::default() },
        segmentation: Segmentation::None,
        initial: InitialPose::Search,
    };
    let mut poses = BTreeMap::new();
    let report = localise_bag(plan, &opened, &options, |pose| {
        poses.insert(pose.index, pose.map_from_lidar);
    })
    .unwrap();
    assert_eq!(report.skipped_frames, 0, "{}", bag.display());
    poses
}

/// Every labelled image's labels (0, 1 or 255 a pixel), by (scan index, camera index).
fn pseudolabels(
    plan: &Floorplan,
    bag: &Path,
    sensors: &SensorTopics,
    poses: &BTreeMap<usize, Isometry3<f64>>,
) -> BTreeMap<(usize, usize), Vec<u8>> {
    let opened = BagSensors::open(bag, sensors).unwrap();
    let source = PoseSource::Given(poses.clone());
    let mut labels = BTreeMap::new();
    for frame in PseudolabelRun::new(&plan.index, &opened, &source, &PseudolabelConfig::default()) {
        let frame = frame.unwrap();
        for (c, image) in frame.images.iter().enumerate() {
            labels.insert((frame.index, c), image.pseudolabel.labels.labels().to_vec());
        }
    }
    labels
}

/// Pixels labelled in both and labelled differently; pixels labelled in one only; all pixels.
fn compare_labels(
    a: &BTreeMap<(usize, usize), Vec<u8>>,
    b: &BTreeMap<(usize, usize), Vec<u8>>,
) -> (usize, usize, usize) {
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "the same images are labelled");
    let (mut contradicting, mut one_only, mut pixels) = (0, 0, 0);
    for (key, labels_a) in a {
        let labels_b = &b[key];
        assert_eq!(labels_a.len(), labels_b.len());
        for (&x, &y) in labels_a.iter().zip(labels_b) {
            pixels += 1;
            match (x == 255, y == 255) {
                (false, false) if x != y => contradicting += 1,
                (true, false) | (false, true) => one_only += 1,
                _ => {}
            }
        }
    }
    (contradicting, one_only, pixels)
}

#[test]
fn a_real_robots_bag_layout_localises_and_labels_as_the_sims_own_bag() {
    let tmp = tempfile::tempdir().unwrap();
    let mut config = SimConfig {
        style: Style::Office,
        seed: 71,
        trajectories: 1,
        frames: 45,
        image_height: 120,
        image_width: 160,
        realism: planloc_sim::Realism::Easy,
        ..SimConfig::default()
    };
    config.lidar.steps_per_revolution = 512;
    planloc_sim::simulate(&config, tmp.path(), &|_, _| {}).unwrap();
    let sim_bag = tmp.path().join("drive-0");
    let plan = Floorplan::load(&tmp.path().join("floorplan.ply")).unwrap();

    let sim_poses = localise(&plan, &sim_bag, &SensorTopics::default());
    assert_eq!(sim_poses.len(), 45);
    let sim_labels = pseudolabels(&plan, &sim_bag, &SensorTopics::default(), &sim_poses);
    let truth: Vec<Isometry3<f64>> = BagSensors::open(&sim_bag, &SensorTopics::default())
        .unwrap()
        .frames()
        .map(|f| f.unwrap().gt_map_from_lidar.unwrap())
        .collect();

    let sensors = real_robot_sensors();
    // sqlite3 with JPEG images, as most robots record; MCAP with lossless PNG, where the labels
    // must come out exactly the same.
    for (storage, image_format) in [("sqlite3", "jpeg"), ("mcap", "png")] {
        let real_bag = tmp.path().join(format!("real-{storage}"));
        let (sim_arg, real_arg) = (sim_bag.to_str().unwrap(), real_bag.to_str().unwrap());
        run_python("real_layout_bag.py", &[sim_arg, real_arg, "--storage", storage, "--image-format", image_format]);
        // The layout is what it claims (types, frames, QoS, float64 points), checked by rosbags.
        run_python("check_real_layout_bag.py", &[real_arg, sim_arg]);

        let opened = BagSensors::open(&real_bag, &sensors).unwrap();
        assert_eq!(opened.layout.lidar_frame.as_deref(), Some("os_lidar"));
        let sim_cameras = BagSensors::open(&sim_bag, &SensorTopics::default()).unwrap().cameras().to_vec();
        for (real, sim) in opened.cameras().iter().zip(&sim_cameras) {
            // Three hops of tf compose to the sim's one; rational_polynomial with k4..k6 = 0 is
            // the sim's plumb_bob.
            let offset = (real.lidar_from_camera.inverse() * sim.lidar_from_camera).translation.vector.norm();
            assert!(offset < 1e-9, "{}: {offset} m from the sim's mounting", real.name);
            let ray = nalgebra::Vector3::new(0.3, -0.2, 1.0);
            let (x, y) = (real.camera.project(&ray).unwrap(), sim.camera.project(&ray).unwrap());
            assert!((x[0] - y[0]).abs() < 1e-9 && (x[1] - y[1]).abs() < 1e-9, "{}: {x:?} vs {y:?}", real.name);
        }
        // Odometry: odom -> base_link from /tf (here the truth, odom = map), interpolated at each
        // scan and carried to the LiDAR through base_link -> os_lidar.
        let odometry: Vec<Option<Isometry3<f64>>> = opened.frames().map(|f| f.unwrap().odom_from_lidar).collect();
        assert_eq!(odometry.len(), truth.len());
        for (i, (odom_from_lidar, truth)) in odometry.iter().zip(&truth).enumerate() {
            let odom_from_lidar = odom_from_lidar.unwrap_or_else(|| panic!("{storage}: scan {i} has no odometry"));
            let error_m = (odom_from_lidar.inverse() * truth).translation.vector.norm();
            assert!(error_m < 1e-6, "{storage}: scan {i}: odometry {error_m} m from the truth");
        }

        let real_poses = localise(&plan, &real_bag, &sensors);
        assert_eq!(real_poses.keys().collect::<Vec<_>>(), sim_poses.keys().collect::<Vec<_>>());
        for (i, (real, sim)) in real_poses.values().zip(sim_poses.values()).enumerate() {
            let delta = real.inverse() * sim;
            let (metres, radians) = (delta.translation.vector.norm(), delta.rotation.angle());
            assert!(
                metres < 1e-3 && radians < 1e-4,
                "{storage}: scan {i}: {metres} m, {radians} rad from the sim bag's pose"
            );
        }

        let real_labels = pseudolabels(&plan, &real_bag, &sensors, &sim_poses);
        let (contradicting, one_only, pixels) = compare_labels(&sim_labels, &real_labels);
        eprintln!(
            "{storage} + {image_format}: {} images; {contradicting} pixels labelled differently, {one_only} labelled in \
             one bag only, of {pixels}",
            real_labels.len()
        );
        assert!(!real_labels.is_empty());
        if image_format == "png" {
            // The same pixels, but the camera placed through three hops and projected through
            // the rational model differ from the sim's in the last bits: a z-buffer border
            // pixel may fall the other way (38 of 864,000 when measured).
            assert_eq!(contradicting, 0, "lossless images: no pixel labelled differently");
            assert!(
                one_only * 10_000 <= pixels,
                "lossless images: {one_only} of {pixels} pixels labelled in one bag only"
            );
        } else {
            // JPEG moves superpixel borders, so labels move at their edges: a pixel labelled in both
            // bags must agree but for 1 in 100, and the labelled area must stay nearly the same.
            assert!(contradicting * 100 <= pixels, "{contradicting} of {pixels} pixels labelled differently");
            assert!(one_only * 10 <= pixels, "{one_only} of {pixels} pixels labelled in one bag only");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Bad input: a bag of one scan and one camera, broken one way at a time.

fn header(frame: &str) -> Header {
    Header { stamp: Time { sec: 10, nanosec: 0 }, frame_id: frame.into() }
}

fn camera_info(width: u32, height: u32, model: &str, d: Vec<f64>) -> CameraInfo {
    CameraInfo {
        header: header("cam_optical"),
        height,
        width,
        distortion_model: model.into(),
        d,
        k: [50.0, 0.0, f64::from(width) / 2.0, 0.0, 50.0, f64::from(height) / 2.0, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [50.0, 0.0, 16.0, 0.0, 0.0, 50.0, 12.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

fn hop(parent: &str, child: &str) -> TransformStamped {
    TransformStamped {
        header: header(parent),
        child_frame_id: child.into(),
        transform: Transform::from_isometry(&Isometry3::translation(0.1, 0.0, 0.0)),
    }
}

/// A bag at `dir`: one 32x24 camera `cam` (image of `image_size`, `info` if given) and one scan
/// in frame `lidar`, with `tf` on `/tf_static`.
fn tiny_bag(dir: &Path, info: Option<CameraInfo>, image_size: (u32, u32), tf: Vec<TransformStamped>) {
    let mut bag = BagWriter::create(dir).unwrap();
    let t = 10_000_000_000;
    bag.write("/tf_static", t, &TFMessage { transforms: tf }).unwrap();
    if let Some(info) = info {
        bag.write("/cam/camera_info", t, &info).unwrap();
    }
    let (w, h) = image_size;
    bag.write("/cam/image_raw", t, &Image::rgb8(header("cam_optical"), w, h, vec![90; (w * h * 3) as usize]).unwrap())
        .unwrap();
    bag.write("/lidar/points", t, &PointCloud2::from_xyz(header("lidar"), &[[2.0, 0.0, 0.0], [0.0, 2.0, 0.5]]))
        .unwrap();
    bag.finish().unwrap();
}

#[test]
fn a_real_bags_bad_parts_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let sensors = SensorTopics { cameras: vec![CameraTopics::named("cam")], ..SensorTopics::default() };
    let good_tf = vec![hop("base_link", "lidar"), hop("lidar", "cam_link"), hop("cam_link", "cam_optical")];
    let plumb_bob = || camera_info(32, 24, "plumb_bob", vec![0.0; 5]);

    // The good bag, for a baseline: the camera is placed through two hops.
    let good = tmp.path().join("good");
    tiny_bag(&good, Some(plumb_bob()), (32, 24), good_tf.clone());
    let opened = BagSensors::open(&good, &sensors).unwrap();
    assert_eq!(opened.cameras().len(), 1);
    assert!((opened.cameras()[0].lidar_from_camera.translation.x - 0.2).abs() < 1e-12);
    assert_eq!(opened.frames().filter(|f| f.is_ok()).count(), 1);

    // A camera without camera_info is left out, saying which topic it lacks.
    let no_info = tmp.path().join("no-info");
    tiny_bag(&no_info, None, (32, 24), good_tf.clone());
    let opened = BagSensors::open(&no_info, &sensors).unwrap();
    assert!(opened.cameras().is_empty());
    assert_eq!(
        opened.layout.missing_cameras,
        [("cam".to_string(), "no topic /cam/camera_info (calibration)".to_string())]
    );

    // A tf cycle.
    let cycle = tmp.path().join("cycle");
    tiny_bag(
        &cycle,
        Some(plumb_bob()),
        (32, 24),
        vec![hop("lidar", "cam_link"), hop("cam_link", "cam_optical"), hop("cam_optical", "lidar")],
    );
    let err = BagSensors::open(&cycle, &sensors).err().unwrap().to_string();
    assert!(err.contains("cycle through frame"), "{err}");

    // A camera frame with no path to the LiDAR names both frames.
    let apart = tmp.path().join("apart");
    tiny_bag(&apart, Some(plumb_bob()), (32, 24), vec![hop("base_link", "lidar"), hop("mast", "cam_optical")]);
    let opened = BagSensors::open(&apart, &sensors).unwrap();
    let reason = &opened.layout.missing_cameras[0].1;
    assert!(reason.contains("no tf path from frame \"lidar\" to frame \"cam_optical\""), "{reason}");

    // An unknown distortion model.
    let unknown = tmp.path().join("unknown-model");
    tiny_bag(&unknown, Some(camera_info(32, 24, "kannala_brandt", vec![0.0; 4])), (32, 24), good_tf.clone());
    let err = BagSensors::open(&unknown, &sensors).err().unwrap().to_string();
    assert!(err.contains("camera cam") && err.contains("kannala_brandt"), "{err}");

    // An image of another size than its camera_info: the frame comes without it, and the error
    // says both sizes.
    let wrong_size = tmp.path().join("wrong-size");
    tiny_bag(&wrong_size, Some(plumb_bob()), (64, 48), good_tf);
    let opened = BagSensors::open(&wrong_size, &sensors).unwrap();
    let items: Vec<Result<_, SensorError>> = opened.frames().collect();
    let errors: Vec<String> = items.iter().filter_map(|i| i.as_ref().err()).map(ToString::to_string).collect();
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(errors[0].contains("the image is 64x48 but its camera_info says 32x24"), "{}", errors[0]);
    let frame = items.into_iter().find_map(Result::ok).unwrap();
    assert!(frame.images[0].is_none());
}
