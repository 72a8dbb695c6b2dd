//! `planloc sim` recordings are what a real robot's bags would be: foreign tools read them, and
//! their geometry, calibration and labels agree with the floorplan.

use nalgebra::{Isometry3, Point3};
use planloc_bag::messages::{CameraInfo, Image, PointCloud2, PoseStamped, TFMessage};
use planloc_mesh::{MeshIndex, load_mesh};
use planloc_protocol::PinholeCamera;
use planloc_sim::Style;
use planloc_tests::{read_all, run_python, simulate_small};

/// Points of a cloud with the simulator's ground-truth label (the extra `gt_label` field).
fn labelled_points(cloud: &PointCloud2) -> Vec<(Point3<f64>, u8)> {
    let offset = |name: &str| cloud.fields.iter().find(|f| f.name == name).map(|f| f.offset as usize).expect(name);
    let (x, y, z, label) = (offset("x"), offset("y"), offset("z"), offset("gt_label"));
    let f = |p: &[u8], o: usize| f32::from_le_bytes(p[o..o + 4].try_into().unwrap()) as f64;
    cloud
        .data
        .chunks_exact(cloud.point_step as usize)
        .map(|p| (Point3::new(f(p, x), f(p, y), f(p, z)), p[label]))
        .collect()
}

fn map_from_lidar(pose: &PoseStamped) -> Isometry3<f64> {
    pose.pose.to_isometry().expect("a rigid ground-truth pose")
}

#[test]
fn python_rosbags_opens_a_generated_bag_with_every_topic_and_count() {
    let dir = tempfile::tempdir().unwrap();
    let frames = 5;
    let world = simulate_small(Style::Garage, 2, frames, dir.path());
    let bag = dir.path().join(&world.trajectories[0].bag);
    let out: serde_json::Value = serde_json::from_str(&run_python("read_bag.py", &[bag.to_str().unwrap()])).unwrap();
    let topics = &out["rosbags"]["topics"];
    let mut expected = vec![
        ("/lidar/points".to_string(), "sensor_msgs/msg/PointCloud2", frames),
        ("/ground_truth/pose".to_string(), "geometry_msgs/msg/PoseStamped", frames),
        ("/tf_static".to_string(), "tf2_msgs/msg/TFMessage", 1),
    ];
    for cam in ["cam0", "cam1", "cam2"] {
        expected.push((format!("/{cam}/image_raw"), "sensor_msgs/msg/Image", frames));
        expected.push((format!("/{cam}/camera_info"), "sensor_msgs/msg/CameraInfo", frames));
        expected.push((format!("/ground_truth/{cam}/labels"), "sensor_msgs/msg/Image", frames));
    }
    assert_eq!(topics.as_object().unwrap().len(), expected.len(), "{topics}");
    for (topic, msgtype, count) in expected {
        let seen = &topics[topic.as_str()];
        assert_eq!(seen["msgtype"], msgtype, "{topic}");
        assert_eq!(seen["message_count"], count, "{topic}");
        assert_eq!(seen["reserialized_identical"], true, "{topic}");
        // /tf_static is latched: a replay must offer it transient-local, or tf2 misses it.
        let durability =
            if topic == "/tf_static" { serde_json::json!(["TRANSIENT_LOCAL"]) } else { serde_json::json!([]) };
        assert_eq!(seen["durability"], durability, "{topic}");
    }
    let cloud = &out["rosbags"]["point_cloud2"];
    assert!(cloud["width"].as_u64().unwrap() > 1000, "{cloud}");
    assert_eq!(
        cloud["len_data"].as_u64().unwrap(),
        cloud["width"].as_u64().unwrap() * cloud["point_step"].as_u64().unwrap()
    );
    let image = &out["rosbags"]["image"];
    assert_eq!(image["width"], world.config.image_width);
    assert_eq!(image["height"], world.config.image_height);
    assert_eq!(image["len_data"], (world.config.image_width * world.config.image_height * 3) as u64);
    assert_eq!(out["mcap"]["drive-0.mcap"]["profile"], "ros2");
}

#[test]
fn lidar_points_on_structure_lie_on_the_plan_and_clutter_points_off_it() {
    let dir = tempfile::tempdir().unwrap();
    let world = simulate_small(Style::Office, 3, 4, dir.path());
    let plan = MeshIndex::new(&load_mesh(&dir.path().join("floorplan.ply")).unwrap().mesh).unwrap();
    let bag = dir.path().join(&world.trajectories[0].bag);
    let poses: Vec<PoseStamped> = read_all(&bag, "/ground_truth/pose");
    let clouds: Vec<PointCloud2> = read_all(&bag, "/lidar/points");
    let (mut planned, mut clutter) = (Vec::new(), Vec::new());
    for (pose, cloud) in poses.iter().zip(&clouds) {
        let map_from_lidar = map_from_lidar(pose);
        for (p, label) in labelled_points(cloud) {
            let d = plan.distance_m(&(map_from_lidar * p));
            if label == 0 { planned.push(d) } else { clutter.push(d) }
        }
    }
    planned.sort_by(f64::total_cmp);
    let sigma = world.config.lidar.range_noise_std_m;
    let median = planned[planned.len() / 2];
    let p99 = planned[planned.len() * 99 / 100];
    assert!(median < 2.0 * sigma, "median distance of structure points {median} m");
    assert!(p99 < world.building.max_wall_shift_m + 4.0 * sigma, "99th percentile {p99} m");
    assert!(clutter.len() > 100, "the office has clutter in view");
    let far = clutter.iter().filter(|d| **d > 0.1).count() as f64 / clutter.len() as f64;
    eprintln!("structure points: median {median:.4} m, p99 {p99:.4} m; clutter points over 0.1 m: {far:.3}");
    assert!(far > 0.8, "only {far:.2} of clutter points are over 0.1 m from the plan");
}

#[test]
fn a_lidar_point_projects_onto_a_pixel_labelled_with_what_it_hit() {
    let dir = tempfile::tempdir().unwrap();
    let world = simulate_small(Style::Construction, 4, 3, dir.path());
    let bag = dir.path().join(&world.trajectories[0].bag);
    let tf: Vec<TFMessage> = read_all(&bag, "/tf_static");
    let clouds: Vec<PointCloud2> = read_all(&bag, "/lidar/points");
    let (mut agree, mut total) = (0, 0);
    for cam in ["cam0", "cam1", "cam2"] {
        let info: Vec<CameraInfo> = read_all(&bag, &format!("/{cam}/camera_info"));
        let labels: Vec<Image> = read_all(&bag, &format!("/ground_truth/{cam}/labels"));
        let c = &info[0];
        let camera = PinholeCamera::from_camera_info(c.width, c.height, &c.k, &c.distortion_model, &c.d).unwrap();
        let mount = tf[0].transforms.iter().find(|t| t.child_frame_id == format!("{cam}_optical")).unwrap();
        let camera_from_lidar = mount.transform.to_isometry().expect("a rigid mount").inverse();
        for (cloud, label_image) in clouds.iter().zip(&labels) {
            for (p, label) in labelled_points(cloud) {
                if let Some((col, row)) = camera.pixel_of(&(camera_from_lidar * p).coords) {
                    total += 1;
                    agree += usize::from(label_image.data[(row * label_image.width + col) as usize] == label);
                }
            }
        }
    }
    assert!(total > 500, "only {total} points project into the cameras");
    let share = agree as f64 / total as f64;
    eprintln!("{agree} of {total} projected points agree with the label image");
    // Disagreement only at object edges, where a pixel covers both surfaces.
    assert!(share > 0.95, "{share:.3} of projected points agree with the label image");
}

#[test]
fn styles_differ_in_clutter_and_colour() {
    let share_and_colour = |style| {
        let dir = tempfile::tempdir().unwrap();
        let world = simulate_small(style, 5, 6, dir.path());
        (world.foreground_share, world.mean_rgb)
    };
    let (garage, garage_rgb) = share_and_colour(Style::Garage);
    let (construction, construction_rgb) = share_and_colour(Style::Construction);
    let (office, office_rgb) = share_and_colour(Style::Office);
    let (_, source_rgb) = share_and_colour(Style::Source);
    eprintln!("foreground share: garage {garage:.3}, construction {construction:.3}, office {office:.3}");
    eprintln!(
        "mean rgb: garage {garage_rgb:?} construction {construction_rgb:?} office {office_rgb:?} source {source_rgb:?}"
    );
    assert!(
        garage < construction && garage < office,
        "foreground: garage {garage}, construction {construction}, office {office}"
    );
    for (name, rgb) in [("garage", garage_rgb), ("construction", construction_rgb), ("office", office_rgb)] {
        let distance: f64 = rgb.iter().zip(&source_rgb).map(|(a, b)| (a - b).abs()).sum();
        assert!(distance > 15.0, "{name} mean colour {rgb:?} is too close to source {source_rgb:?}");
    }
}

#[test]
fn the_same_seed_and_flags_give_the_same_bag() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    simulate_small(Style::Source, 9, 3, a.path());
    simulate_small(Style::Source, 9, 3, b.path());
    let read = |d: &tempfile::TempDir, f: &str| std::fs::read(d.path().join(f)).unwrap();
    assert_eq!(read(&a, "drive-0/drive-0.mcap"), read(&b, "drive-0/drive-0.mcap"));
    assert_eq!(read(&a, "floorplan.ply"), read(&b, "floorplan.ply"));
    assert_eq!(read(&a, "world.json"), read(&b, "world.json"));
}
