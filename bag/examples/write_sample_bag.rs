//! Writes a small bag with every message type planloc-bag knows, for checking it with other
//! readers: `cargo run --release -p planloc-bag --example write_sample_bag -- /tmp/sample_bag`
//! then `python3 tests/python/read_bag.py /tmp/sample_bag`.

use std::path::PathBuf;
use std::process::ExitCode;

use planloc_bag::*;

fn write(bag_dir: &std::path::Path) -> Result<BagSummary, BagError> {
    let t0_ns: u64 = 1_700_000_000_000_000_000;
    let header =
        |i: u64, frame: &str| Header { stamp: Time::from_ns(t0_ns + i * 100_000_000), frame_id: frame.to_string() };
    let mut bag = BagWriter::create(bag_dir)?;
    for i in 0..3u64 {
        let log_time_ns = t0_ns + i * 100_000_000;
        let points: Vec<[f32; 3]> = (0..50).map(|k| [k as f32 * 0.1, i as f32, 1.0 - k as f32 * 0.01]).collect();
        bag.write("/lidar/points", log_time_ns, &PointCloud2::from_xyz(header(i, "lidar"), &points))?;
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|v| (v * 7 + i as usize) as u8).collect();
        bag.write("/camera/image", log_time_ns + 1, &Image::rgb8(header(i, "camera"), 4, 3, rgb)?)?;
        bag.write(
            "/camera/mono",
            log_time_ns + 2,
            &Image::mono8(header(i, "camera"), 5, 1, vec![0, 60, 120, 180, 240])?,
        )?;
        bag.write(
            "/camera/compressed",
            log_time_ns + 3,
            &CompressedImage { header: header(i, "camera"), format: "jpeg".into(), data: vec![0xff, 0xd8, 0xff, 0xd9] },
        )?;
        let transform = TransformStamped {
            header: header(i, "map"),
            child_frame_id: "base_link".into(),
            transform: Transform {
                translation: Vector3 { x: i as f64, y: 0.5, z: 0.0 },
                rotation: Quaternion::default(),
            },
        };
        bag.write("/tf", log_time_ns + 4, &TFMessage { transforms: vec![transform] })?;
        bag.write(
            "/pose",
            log_time_ns + 5,
            &PoseStamped {
                header: header(i, "map"),
                pose: Pose { position: Point { x: i as f64, y: 1.0, z: 2.0 }, orientation: Quaternion::default() },
            },
        )?;
    }
    bag.write(
        "/camera/camera_info",
        t0_ns,
        &CameraInfo {
            header: header(0, "camera"),
            height: 3,
            width: 4,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.05, 0.0, 0.0, 0.0],
            k: [2.0, 0.0, 2.0, 0.0, 2.0, 1.5, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [2.0, 0.0, 2.0, 0.0, 0.0, 2.0, 1.5, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        },
    )?;
    bag.finish()
}

fn main() -> ExitCode {
    let Some(bag_dir) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: write_sample_bag BAG_DIR (a new or empty directory)");
        return ExitCode::from(2);
    };
    match write(&bag_dir) {
        Ok(summary) => {
            for t in &summary.topics {
                println!("{} {} {}", t.name, t.message_type, t.message_count);
            }
            println!("wrote {}", summary.mcap_path.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
