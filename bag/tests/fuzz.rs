//! Fuzzing the bag decoders: CDR for every ROS message type planloc reads (with
//! `PointCloud2::read_xyz` and `Image::to_rgb8`), and whole MCAP files through `BagReader`. See
//! `fuzz/harness.rs` for the mutations. CI runs a slice of each; the `#[ignore]`d tests run
//! 10^6 inputs each:
//!
//! `PLANLOC_FUZZ_INPUTS=1000000 cargo test --release -p planloc-bag --test fuzz -- --ignored --test-threads 1`

#[path = "../../fuzz/harness.rs"]
mod harness;

use std::path::{Path, PathBuf};

use harness::{Mutator, fuzz, long_run_inputs};
use planloc_bag::{
    BagReader, BagWriter, CameraInfo, CompressedImage, Header, Image, Point, PointCloud2, PointField, Pose,
    PoseStamped, Quaternion, RawMessage, RegionOfInterest, RosMessage, TFMessage, Time, Transform, TransformStamped,
    Vector3, decode, encode,
};

const CI_INPUTS: u64 = 5000;
const CI_MCAP_INPUTS: u64 = 2000;

// ---------------------------------------------------------------------------------------------
// Seeds: the messages `planloc sim` records, and a bag written by Python `rosbags`.

fn header(stamp_ns: u64, frame: &str) -> Header {
    Header { stamp: Time::from_ns(stamp_ns), frame_id: frame.into() }
}

/// A ring of a 4 x 16 LiDAR, as `planloc sim --lidar 4x16` records it.
fn scan(stamp_ns: u64) -> PointCloud2 {
    let points: Vec<[f32; 3]> = (0..64)
        .map(|i| {
            let (ring, col) = ((i / 16) as f32, (i % 16) as f32);
            let a = col * std::f32::consts::TAU / 16.0;
            let r = 2.0 + 0.3 * ring;
            [r * a.cos(), r * a.sin(), 0.1 * ring - 0.15]
        })
        .collect();
    PointCloud2::from_xyz(header(stamp_ns, "lidar"), &points)
}

fn camera_image(stamp_ns: u64) -> Image {
    let rgb: Vec<u8> = (0..8 * 6 * 3).map(|i| (i * 37 % 251) as u8).collect();
    Image::rgb8(header(stamp_ns, "cam0"), 8, 6, rgb).unwrap()
}

fn camera_info(stamp_ns: u64) -> CameraInfo {
    CameraInfo {
        header: header(stamp_ns, "cam0"),
        height: 6,
        width: 8,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [10.0, 0.0, 4.0, 0.0, 10.0, 3.0, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [10.0, 0.0, 4.0, 0.0, 0.0, 10.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

fn transform(child: &str, x: f64) -> TransformStamped {
    TransformStamped {
        header: header(1_000, "base_link"),
        child_frame_id: child.into(),
        transform: Transform {
            translation: Vector3 { x, y: 0.0, z: 0.5 },
            rotation: Quaternion { x: 0.5, y: -0.5, z: 0.5, w: -0.5 },
        },
    }
}

fn tf_static() -> TFMessage {
    TFMessage { transforms: vec![transform("lidar", 0.1), transform("cam0", 0.2)] }
}

fn pose(stamp_ns: u64) -> PoseStamped {
    PoseStamped {
        header: header(stamp_ns, "map"),
        pose: Pose {
            position: Point { x: 3.0, y: -1.5, z: 0.3 },
            orientation: Quaternion { x: 0.0, y: 0.0, z: 0.38268343, w: 0.92387953 },
        },
    }
}

fn compressed(stamp_ns: u64) -> CompressedImage {
    // The start of a JPEG: the image itself is fuzzed in planloc-protocol.
    let data = b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00\xff\xd9".to_vec();
    CompressedImage { header: header(stamp_ns, "cam0"), format: "jpeg".into(), data }
}

/// A cloud with every datatype, big endian, a padded point and a second row.
fn odd_cloud() -> PointCloud2 {
    let names = ["i8", "u8", "i16", "u16", "i32", "u32", "x", "y", "z", "f64"];
    let fields = names
        .iter()
        .enumerate()
        .map(|(k, name)| PointField { name: (*name).into(), offset: 4 * k as u32, datatype: k as u8 + 1, count: 1 })
        .collect();
    PointCloud2 {
        header: header(5, "lidar"),
        height: 2,
        width: 2,
        fields,
        is_bigendian: true,
        point_step: 48,
        row_step: 100,
        data: (0..200).map(|i| i as u8).collect(),
        is_dense: false,
    }
}

/// Messages of a bag written by Python `rosbags` (`bag/testdata`, see its generator script).
fn foreign_bag() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/rosbags_written/rosbags_written.mcap")
}

fn foreign_messages(message_type: &str) -> Vec<Vec<u8>> {
    let bag = BagReader::open(&foreign_bag()).unwrap();
    bag.messages().map(Result::unwrap).filter(|m| m.message_type == message_type).map(|m| m.data).collect()
}

/// Bytes of every message type, encoded here and (where it has them) by `rosbags`.
fn cdr_seeds<M: RosMessage>() -> Vec<Vec<u8>> {
    let ours: Vec<Vec<u8>> = match M::TYPE {
        PointCloud2::TYPE => vec![encode(&scan(7)), encode(&odd_cloud())],
        Image::TYPE => {
            let mono = Image::mono8(header(3, "cam1"), 5, 3, vec![9; 15]).unwrap();
            let mut bgr = camera_image(4);
            bgr.encoding = "bgr8".into();
            bgr.step = 8 * 3 + 4;
            bgr.data.resize(6 * bgr.step as usize, 0);
            vec![encode(&camera_image(2)), encode(&mono), encode(&bgr)]
        }
        CompressedImage::TYPE => vec![encode(&compressed(9))],
        CameraInfo::TYPE => vec![encode(&camera_info(3))],
        TFMessage::TYPE => vec![encode(&tf_static()), encode(&TFMessage::default())],
        PoseStamped::TYPE => vec![encode(&pose(11))],
        TransformStamped::TYPE => vec![encode(&transform("cam0", 0.2))],
        other => panic!("no seeds for {other}"),
    };
    let mut seeds = ours;
    seeds.extend(foreign_messages(M::TYPE));
    seeds
}

// ---------------------------------------------------------------------------------------------
// CDR.

/// Decodes `bytes` as every message type, and runs the helpers that read pixels and points.
/// True if it decoded as `M`.
fn decode_as_everything<M: RosMessage>(bytes: &[u8]) -> bool {
    let _ = decode::<Time>(bytes);
    let _ = decode::<Header>(bytes);
    let _ = decode::<PointField>(bytes);
    if let Ok(cloud) = decode::<PointCloud2>(bytes) {
        let _ = cloud.read_xyz();
    }
    if let Ok(image) = decode::<Image>(bytes) {
        let _ = image.to_rgb8();
    }
    let _ = decode::<CompressedImage>(bytes);
    let _ = decode::<RegionOfInterest>(bytes);
    let _ = decode::<CameraInfo>(bytes);
    let _ = decode::<Vector3>(bytes);
    let _ = decode::<Quaternion>(bytes);
    let _ = decode::<Point>(bytes);
    let _ = decode::<Pose>(bytes);
    let _ = decode::<Transform>(bytes);
    let _ = decode::<TransformStamped>(bytes);
    let _ = decode::<PoseStamped>(bytes);
    let _ = decode::<TFMessage>(bytes);
    decode::<M>(bytes).is_ok()
}

fn fuzz_cdr<M: RosMessage>(inputs: u64) {
    let seeds = cdr_seeds::<M>();
    for seed in &seeds {
        decode::<M>(seed).unwrap_or_else(|e| panic!("the seed must decode: {e}"));
    }
    let mutator = Mutator::new(&seeds, &[]);
    let name = format!("cdr-{}", M::TYPE.rsplit('/').next().unwrap_or(M::TYPE));
    fuzz(&name, inputs, &mutator, decode_as_everything::<M>);
}

fn fuzz_all_cdr(inputs: u64) {
    fuzz_cdr::<PointCloud2>(inputs);
    fuzz_cdr::<Image>(inputs);
    fuzz_cdr::<CompressedImage>(inputs);
    fuzz_cdr::<CameraInfo>(inputs);
    fuzz_cdr::<TFMessage>(inputs);
    fuzz_cdr::<PoseStamped>(inputs);
    fuzz_cdr::<TransformStamped>(inputs);
}

// ---------------------------------------------------------------------------------------------
// MCAP.

/// A bag as `planloc sim` writes it (zstd chunks, summary), shrunk to two scans.
fn sim_like_bag(dir: &Path) -> Vec<u8> {
    let bag_dir = dir.join("sim");
    let mut w = BagWriter::create(&bag_dir).unwrap();
    w.write("/tf_static", 1_000, &tf_static()).unwrap();
    w.write("/camera/cam0/camera_info", 1_000, &camera_info(1_000)).unwrap();
    for (k, t) in [100_000_000u64, 200_000_000].into_iter().enumerate() {
        w.write("/ground_truth/pose", t, &pose(t)).unwrap();
        w.write("/lidar/points", t, &scan(t)).unwrap();
        w.write("/camera/cam0/image", t + 5, &camera_image(t + 5)).unwrap();
        if k == 0 {
            w.write("/camera/cam1/image/compressed", t + 7, &compressed(t + 7)).unwrap();
        }
    }
    std::fs::read(w.finish().unwrap().mcap_path).unwrap()
}

/// The same kind of messages in an MCAP without compression, and optionally without a summary
/// (a recording cut off before its end is read by a linear scan).
fn plain_bag(dir: &Path, summary: bool) -> Vec<u8> {
    let path = dir.join(format!("plain-{summary}.mcap"));
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(None)
        .emit_summary_records(summary)
        .emit_summary_offsets(summary)
        .create(file)
        .unwrap();
    let put = |w: &mut mcap::Writer<_>, topic: &str, ty: &str, def: &str, t: u64, bytes: Vec<u8>| {
        let schema = w.add_schema(ty, "ros2msg", def.as_bytes()).unwrap();
        let channel = w.add_channel(schema, topic, "cdr", &Default::default()).unwrap();
        let header = mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time: t, publish_time: t };
        w.write_to_known_channel(&header, &bytes).unwrap();
    };
    put(&mut w, "/lidar/points", PointCloud2::TYPE, PointCloud2::DEFINITION, 30, encode(&scan(30)));
    put(&mut w, "/ground_truth/pose", PoseStamped::TYPE, PoseStamped::DEFINITION, 10, encode(&pose(10)));
    put(&mut w, "/camera/cam0/image", Image::TYPE, Image::DEFINITION, 20, encode(&camera_image(20)));
    w.finish().unwrap();
    drop(w);
    std::fs::read(&path).unwrap()
}

/// Opens a bag and reads everything in it, each topic as the type it names. True if all of it
/// read without an error.
fn read_everything(path: &Path) -> bool {
    let Ok(bag) = BagReader::open(path) else {
        return false;
    };
    let mut ok = true;
    for message in bag.messages() {
        match message {
            Ok(RawMessage { message_type, data, .. }) => ok &= decode_by_name(message_type, &data),
            Err(_) => ok = false,
        }
    }
    for topic in bag.topics() {
        ok &= match topic.message_type.as_str() {
            PointCloud2::TYPE => read_topic::<PointCloud2>(&bag, &topic.name, |c| c.read_xyz().is_ok()),
            Image::TYPE => read_topic::<Image>(&bag, &topic.name, |i| i.to_rgb8().is_ok()),
            PoseStamped::TYPE => read_topic::<PoseStamped>(&bag, &topic.name, |_| true),
            CameraInfo::TYPE => read_topic::<CameraInfo>(&bag, &topic.name, |_| true),
            CompressedImage::TYPE => read_topic::<CompressedImage>(&bag, &topic.name, |_| true),
            TFMessage::TYPE => read_topic::<TFMessage>(&bag, &topic.name, |_| true),
            // Another type (a mutated schema name): reading it as a cloud must be refused.
            _ => {
                let _ = read_topic::<PointCloud2>(&bag, &topic.name, |_| true);
                false
            }
        };
    }
    ok
}

fn read_topic<M: RosMessage>(bag: &BagReader, topic: &str, check: impl Fn(&M) -> bool) -> bool {
    match bag.read_topic::<M>(topic) {
        Ok(messages) => messages.fold(true, |ok, m| ok & m.is_ok_and(|m| check(&m.message))),
        Err(_) => false,
    }
}

fn decode_by_name(message_type: &str, data: &[u8]) -> bool {
    match message_type {
        PointCloud2::TYPE => decode::<PointCloud2>(data).is_ok_and(|c| c.read_xyz().is_ok()),
        Image::TYPE => decode::<Image>(data).is_ok_and(|i| i.to_rgb8().is_ok()),
        CompressedImage::TYPE => decode::<CompressedImage>(data).is_ok(),
        CameraInfo::TYPE => decode::<CameraInfo>(data).is_ok(),
        TFMessage::TYPE => decode::<TFMessage>(data).is_ok(),
        PoseStamped::TYPE => decode::<PoseStamped>(data).is_ok(),
        _ => false,
    }
}

fn fuzz_mcap(inputs: u64) {
    let tmp = tempfile::tempdir().unwrap();
    let seeds = vec![
        sim_like_bag(tmp.path()),
        plain_bag(tmp.path(), true),
        plain_bag(tmp.path(), false),
        std::fs::read(foreign_bag()).unwrap(),
    ];
    // BagReader maps a file: every input is written to the same path.
    let path = tmp.path().join("input.mcap");
    for seed in &seeds {
        std::fs::write(&path, seed).unwrap();
        assert!(read_everything(&path), "a seed must read without errors");
    }
    // MCAP opcodes (header, footer, schema, channel, message, chunk, message index, chunk
    // index, statistics, summary offset, data end) and the magic.
    let records: [&[u8]; 12] = [
        b"\x01",
        b"\x02",
        b"\x03",
        b"\x04",
        b"\x05",
        b"\x06",
        b"\x07",
        b"\x08",
        b"\x0b",
        b"\x0e",
        b"\x0f",
        b"\x89MCAP0\r\n",
    ];
    let mutator = Mutator::new(&seeds, &records);
    fuzz("mcap", inputs, &mutator, |bytes| {
        std::fs::write(&path, bytes).unwrap();
        read_everything(&path)
    });
}

#[test]
fn cdr_ci_slice() {
    fuzz_all_cdr(CI_INPUTS);
}

#[test]
#[ignore = "10^6 inputs a message type: run by hand, see the module doc"]
fn cdr_long() {
    fuzz_all_cdr(long_run_inputs());
}

#[test]
fn mcap_ci_slice() {
    fuzz_mcap(CI_MCAP_INPUTS);
}

#[test]
#[ignore = "10^6 inputs: run by hand, see the module doc"]
fn mcap_long() {
    fuzz_mcap(long_run_inputs());
}
