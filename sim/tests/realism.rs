//! Realism levels: `easy` is the world of before, every effect of `paper` is there and seeded.

use planloc_bag::messages::{Image, PointCloud2, TFMessage};
use planloc_bag::{BagReader, decode};
use planloc_sim::{Effects, Realism, SimConfig, Style, WorldInfo};
use sha2::{Digest, Sha256};
use std::path::Path;

fn tiny(style: Style, seed: u64, realism: Realism, frames: usize) -> SimConfig {
    let mut config = SimConfig {
        style,
        seed,
        trajectories: 1,
        frames,
        image_height: 24,
        image_width: 32,
        realism,
        ..SimConfig::default()
    };
    config.lidar.rings = 4;
    config.lidar.steps_per_revolution = 64;
    config
}

fn bag_sha256(dir: &Path) -> String {
    let bytes = std::fs::read(dir.join("drive-0").join("drive-0.mcap")).unwrap();
    hex(&Sha256::digest(&bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn easy_worlds_are_byte_for_byte_those_of_planloc_before_realism_levels() {
    // SHA-256 of the bag `planloc sim --style S --seed 5 --trajectories 1 --frames 3
    // --image-size 24x32 --lidar 4x64` wrote before realism levels existed (commit fc1720c).
    let before = [
        (Style::Garage, "3e986f0b3281af8d4a59c2f2d2ac207ff02244d31c96dc464abc7c95ea51b699"),
        (Style::Office, "0d192bee6bb4e2242477706f645608e474d5fc18222a2ae991276e6af8d20726"),
        (Style::Construction, "356e2afe6e48c53300e6f88e5c646f9cc400aa8c87e0d77e2e718d372f84cb95"),
        (Style::Source, "e107cef3e8993afc928f8c547eb3bb692537e6cbd0fc7da4302cf677c837152a"),
    ];
    for (style, sha256) in before {
        let dir = tempfile::tempdir().unwrap();
        let world = planloc_sim::simulate(&tiny(style, 5, Realism::Easy, 3), dir.path(), &|_, _| {}).unwrap();
        assert_eq!(bag_sha256(dir.path()), sha256, "{style}: the easy world changed");
        assert!(world.effects.is_easy());
    }
}

#[test]
fn the_same_seed_gives_the_same_paper_world_and_another_seed_another() {
    let run = |seed| {
        let dir = tempfile::tempdir().unwrap();
        planloc_sim::simulate(&tiny(Style::Office, seed, Realism::Paper, 4), dir.path(), &|_, _| {}).unwrap();
        bag_sha256(dir.path())
    };
    assert_eq!(run(9), run(9));
    assert_ne!(run(9), run(10));
}

/// Every point cloud and every cam0 image of a drive.
fn read_drive(dir: &Path) -> (Vec<PointCloud2>, Vec<Image>) {
    let bag = BagReader::open(&dir.join("drive-0")).unwrap();
    let (mut clouds, mut images) = (Vec::new(), Vec::new());
    for message in bag.messages() {
        let message = message.unwrap();
        match message.topic {
            "/lidar/points" => clouds.push(decode::<PointCloud2>(&message.data).unwrap()),
            "/cam0/image_raw" => images.push(decode::<Image>(&message.data).unwrap()),
            _ => {}
        }
    }
    (clouds, images)
}

#[test]
fn a_paper_world_has_every_effect_and_records_its_knobs() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = tiny(Style::Office, 5, Realism::Paper, 6);
    config.lidar.steps_per_revolution = 256;
    let world = planloc_sim::simulate(&config, dir.path(), &|_, _| {}).unwrap();
    let built = &world.building.as_built;
    for (effect, count) in [
        ("missing walls", built.missing_walls),
        ("glass walls", built.glass_walls),
        ("doors open or closed", built.open_doors + built.closed_doors),
        ("unplanned columns", built.unplanned_columns),
        ("furniture against walls", built.wall_furniture),
        ("ceiling ducts, trays and lamps", built.ceiling_objects),
        ("mirrors", built.mirrors),
    ] {
        assert!(count > 0, "no {effect} in a paper office: {built:?}");
    }
    assert!(world.building.max_wall_shift_m > 0.05, "walls within {} m of the plan", world.building.max_wall_shift_m);
    assert_eq!(world.walkers, 3);
    assert_eq!(world.effects, Realism::Paper.effects());
    // world.json says which level and which knobs.
    let json: WorldInfo = serde_json::from_slice(&std::fs::read(dir.path().join("world.json")).unwrap()).unwrap();
    assert_eq!((json.config.realism, &json.effects), (Realism::Paper, &world.effects));

    let (clouds, images) = read_drive(dir.path());
    // Points are stamped along the 200 ms sweep, as a real driver stamps them.
    let (_, times) = clouds[2].read_xyz_times().unwrap();
    let times = times.expect("a time per point");
    let latest = times.iter().copied().fold(0.0f32, f32::max);
    assert!(times.iter().all(|t| (0.0..0.2).contains(t)) && latest > 0.15, "times up to {latest} s");
    // Images are stamped 20 ms after their scan.
    let offset_ns = images[0].header.stamp.to_ns() as i64 - clouds[0].header.stamp.to_ns() as i64;
    assert_eq!(offset_ns, 20_000_000);
    // Wheel odometry on /tf: odom -> lidar at 50 Hz over the drive (5 scan periods of 10
    // samples and the last scan's), each sample written before the scan it leads up to.
    assert_eq!(world.topics.odometry.as_deref(), Some("/tf"));
    let bag = BagReader::open(&dir.path().join("drive-0")).unwrap();
    let mut odometry_ns = Vec::new();
    let mut last_scan_ns = 0;
    for message in bag.messages() {
        let message = message.unwrap();
        match message.topic {
            "/tf" => {
                let tf = decode::<TFMessage>(&message.data).unwrap();
                assert_eq!(
                    (tf.transforms[0].header.frame_id.as_str(), tf.transforms[0].child_frame_id.as_str()),
                    ("odom", "lidar")
                );
                odometry_ns.push(tf.transforms[0].header.stamp.to_ns());
            }
            "/lidar/points" => {
                last_scan_ns = decode::<PointCloud2>(&message.data).unwrap().header.stamp.to_ns();
                assert!(odometry_ns.iter().any(|t| t.abs_diff(last_scan_ns) < 1000), "no odometry at the scan");
            }
            _ => {}
        }
    }
    assert_eq!(odometry_ns.len(), 51);
    assert!(odometry_ns.windows(2).all(|w| w[1] > w[0]) && odometry_ns.last().unwrap().abs_diff(last_scan_ns) < 1000);
}

#[test]
fn each_effect_changes_the_recording_on_its_own() {
    let base = tiny(Style::Office, 5, Realism::Easy, 3);
    let record = |effects: Effects| {
        let dir = tempfile::tempdir().unwrap();
        let config = SimConfig { effects: Some(effects), ..base.clone() };
        planloc_sim::simulate(&config, dir.path(), &|_, _| {}).unwrap();
        read_drive(dir.path())
    };
    let (easy_clouds, easy_images) = record(Effects::default());
    let paper = Realism::Paper.effects();
    // The sensor effects alone leave the building as it is and change only their sensor.
    let camera = record(Effects { camera: paper.camera.clone(), ..Effects::default() });
    assert!(camera.0 == easy_clouds, "camera effects changed the scans");
    assert!(camera.1 != easy_images, "camera effects left the images as they were");
    let lidar = record(Effects { lidar: paper.lidar.clone(), ..Effects::default() });
    assert!(lidar.0 != easy_clouds, "LiDAR effects left the scans as they were");
    assert!(lidar.1 == easy_images, "LiDAR effects changed the images");
    let calibration = Effects {
        calibration: planloc_sim::realism::CalibrationEffects {
            camera_time_offset_ms: 0.0,
            ..paper.calibration.clone()
        },
        ..Effects::default()
    };
    let mounted = record(calibration);
    assert!(mounted.0 == easy_clouds, "calibration effects changed the scans");
    assert!(mounted.1 != easy_images, "cameras off their calibration see the same");
    let odometry = record(Effects { odometry: paper.odometry.clone(), ..Effects::default() });
    assert!(odometry == (easy_clouds, easy_images), "odometry changed the scans or the images");
}
