//! Unit tests: CDR round trips and known answers, definitions, point cloud and image helpers,
//! writer -> reader round trips and corrupt input.

use std::fmt::Debug;
use std::path::Path;

use proptest::prelude::*;

use crate::*;

fn header(sec: i32, frame: &str) -> Header {
    Header { stamp: Time { sec, nanosec: 500_000_000 }, frame_id: frame.to_string() }
}

fn transform_stamped() -> TransformStamped {
    TransformStamped {
        header: header(7, "map"),
        child_frame_id: "base_link".into(),
        transform: Transform {
            translation: Vector3 { x: 1.5, y: -2.0, z: 0.25 },
            rotation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: std::f64::consts::FRAC_1_SQRT_2,
                w: std::f64::consts::FRAC_1_SQRT_2,
            },
        },
    }
}

fn camera_info() -> CameraInfo {
    CameraInfo {
        header: header(3, "camera"),
        height: 480,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![0.1, -0.2, 0.001, 0.002, 0.0],
        k: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [500.0, 0.0, 320.0, 0.0, 0.0, 500.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 1,
        binning_y: 2,
        roi: RegionOfInterest { x_offset: 10, y_offset: 20, height: 100, width: 200, do_rectify: true },
    }
}

fn cloud() -> PointCloud2 {
    PointCloud2::from_xyz(header(5, "lidar"), &[[1.0, 2.0, 3.0], [-4.0, 5.5, 6.25]])
}

fn image() -> Image {
    Image::rgb8(header(4, "camera"), 2, 1, vec![1, 2, 3, 4, 5, 6]).unwrap()
}

fn round_trip<M: RosMessage + PartialEq + Debug>(message: &M) {
    let bytes = encode(message);
    assert_eq!(&bytes[..4], &[0, 1, 0, 0], "{} header", M::TYPE);
    let back: M = decode(&bytes).unwrap();
    assert_eq!(&back, message, "{} round trip", M::TYPE);
    // Every strict prefix is missing a field, so it must fail (and not panic).
    for len in 0..bytes.len() {
        assert!(decode::<M>(&bytes[..len]).is_err(), "{} truncated to {len} of {} bytes decoded", M::TYPE, bytes.len());
    }
}

#[test]
fn every_message_type_round_trips_and_truncations_fail() {
    round_trip(&Time { sec: -3, nanosec: 999_999_999 });
    round_trip(&header(1, "base_link"));
    round_trip(&header(0, ""));
    round_trip(&PointField { name: "intensity".into(), offset: 16, datatype: PointField::FLOAT32, count: 1 });
    round_trip(&cloud());
    round_trip(&image());
    round_trip(&CompressedImage {
        header: header(2, "camera"),
        format: "jpeg".into(),
        data: vec![0xff, 0xd8, 0xff, 0xe0, 0, 1, 2],
    });
    round_trip(&RegionOfInterest { x_offset: 1, y_offset: 2, height: 3, width: 4, do_rectify: false });
    round_trip(&camera_info());
    round_trip(&Vector3 { x: 1.0, y: 2.0, z: 3.0 });
    round_trip(&Quaternion::default());
    round_trip(&Point { x: -1.0, y: 0.5, z: 1e9 });
    round_trip(&Pose {
        position: Point { x: 1.0, y: 2.0, z: 3.0 },
        orientation: Quaternion { x: 0.5, y: 0.5, z: 0.5, w: 0.5 },
    });
    round_trip(&transform_stamped().transform);
    round_trip(&transform_stamped());
    round_trip(&PoseStamped { header: header(9, "map"), pose: Pose::default() });
    round_trip(&TFMessage { transforms: vec![transform_stamped(), TransformStamped::default()] });
    round_trip(&TFMessage::default());
}

#[test]
fn header_encodes_to_hand_computed_bytes() {
    let h = Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "ab".into() };
    let expected = [
        0x00, 0x01, 0x00, 0x00, // CDR_LE, options
        0x01, 0x00, 0x00, 0x00, // sec
        0x02, 0x00, 0x00, 0x00, // nanosec
        0x03, 0x00, 0x00, 0x00, // frame_id length, NUL included
        b'a', b'b', 0x00,
    ];
    assert_eq!(encode(&h), expected);
}

#[test]
fn alignment_counts_from_the_end_of_the_header() {
    // Header with a 1-char frame: 4 + 4 + 4 + 2 = 14 payload bytes, so the first float64
    // of the pose pads to 16.
    let p = PoseStamped {
        header: Header { stamp: Time { sec: 0, nanosec: 0 }, frame_id: "m".into() },
        pose: Pose::default(),
    };
    let bytes = encode(&p);
    assert_eq!(bytes.len(), 4 + 16 + 7 * 8);
    assert_eq!(&bytes[4 + 14..4 + 16], &[0, 0]);
    assert_eq!(&bytes[bytes.len() - 8..], &1.0f64.to_le_bytes());
}

#[test]
fn big_endian_cdr_decodes() {
    let mut be = vec![0x00, 0x00, 0x00, 0x00];
    be.extend_from_slice(&1i32.to_be_bytes());
    be.extend_from_slice(&2u32.to_be_bytes());
    be.extend_from_slice(&3u32.to_be_bytes());
    be.extend_from_slice(b"ab\0");
    let h: Header = decode(&be).unwrap();
    assert_eq!(h.stamp, Time { sec: 1, nanosec: 2 });
    assert_eq!(h.frame_id, "ab");
}

#[test]
fn garbage_cdr_gives_typed_errors() {
    let err = decode::<Header>(&[0x07, 0x07, 0, 0, 1, 2, 3, 4]).unwrap_err();
    assert!(matches!(err, BagError::Cdr { field: "encapsulation header", .. }), "{err}");
    // A sequence count far beyond the bytes present must fail before allocating.
    let mut bytes = encode(&image());
    let len_at = bytes.len() - 6 - 4;
    bytes[len_at..len_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let err = decode::<Image>(&bytes).unwrap_err();
    assert!(matches!(err, BagError::Cdr { field: "data", .. }), "{err}");
    let text = err.at("/camera/image", 42).to_string();
    assert!(text.starts_with("sensor_msgs/msg/Image CDR on /camera/image at 42 ns: field data"), "{text}");
    // A string without its NUL.
    let mut bytes = encode(&header(1, "ab"));
    let last = bytes.len() - 1;
    bytes[last] = b'c';
    assert!(matches!(decode::<Header>(&bytes), Err(BagError::Cdr { field: "frame_id", .. })));
}

#[test]
fn time_converts_to_and_from_ns() {
    let t = Time::from_ns(1_700_000_000_123_456_789);
    assert_eq!(t, Time { sec: 1_700_000_000, nanosec: 123_456_789 });
    assert_eq!(t.to_ns(), 1_700_000_000_123_456_789);
    assert_eq!(Time::from_ns(u64::MAX).sec, i32::MAX);
    assert_eq!(Time { sec: -1, nanosec: 0 }.to_ns(), 0);
}

/// Every field type named in every section of a definition is a primitive or has a section.
#[test]
fn definitions_are_self_contained_ros2msg_texts() {
    const PRIMITIVES: &[&str] = &[
        "bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "float32",
        "float64", "string",
    ];
    let separator = format!("\n{}\nMSG: ", "=".repeat(80));
    let definitions = [
        (Time::TYPE, Time::DEFINITION),
        (Header::TYPE, Header::DEFINITION),
        (PointField::TYPE, PointField::DEFINITION),
        (PointCloud2::TYPE, PointCloud2::DEFINITION),
        (Image::TYPE, Image::DEFINITION),
        (CompressedImage::TYPE, CompressedImage::DEFINITION),
        (RegionOfInterest::TYPE, RegionOfInterest::DEFINITION),
        (CameraInfo::TYPE, CameraInfo::DEFINITION),
        (Vector3::TYPE, Vector3::DEFINITION),
        (Quaternion::TYPE, Quaternion::DEFINITION),
        (Point::TYPE, Point::DEFINITION),
        (Pose::TYPE, Pose::DEFINITION),
        (Transform::TYPE, Transform::DEFINITION),
        (TransformStamped::TYPE, TransformStamped::DEFINITION),
        (PoseStamped::TYPE, PoseStamped::DEFINITION),
        (TFMessage::TYPE, TFMessage::DEFINITION),
    ];
    for (type_name, text) in definitions {
        let mut sections = text.split(separator.as_str());
        let root = sections.next().unwrap();
        let root_pkg = type_name.split('/').next().unwrap().to_string();
        let mut parts = vec![(root_pkg, type_name.replace("/msg/", "/"), root.to_string())];
        for s in sections {
            let (name, body) = s.split_once('\n').unwrap();
            assert!(!name.contains("/msg/"), "{type_name}: MSG: {name}");
            let pkg = name.split('/').next().unwrap().to_string();
            parts.push((pkg, name.to_string(), body.to_string()));
        }
        let defined: Vec<&str> = parts.iter().map(|p| p.1.as_str()).collect();
        let mut unique = defined.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), defined.len(), "{type_name}: a section repeats");
        for (pkg, name, body) in &parts {
            assert!(body.ends_with('\n'), "{type_name}: {name} lacks final newline");
            for line in body.lines() {
                let field_type = line.split_whitespace().next().unwrap();
                let base = field_type.split('[').next().unwrap();
                if PRIMITIVES.contains(&base) {
                    continue;
                }
                let full = if base.contains('/') { base.to_string() } else { format!("{pkg}/{base}") };
                assert!(defined.contains(&full.as_str()), "{type_name}: {name} uses {full}, which has no MSG: section");
            }
        }
    }
    let expected_cloud = format!(
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n\
         bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n\
         \n{eq}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
         \n{eq}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n\
         \n{eq}\nMSG: sensor_msgs/PointField\nuint8 INT8 = 1\nuint8 UINT8 = 2\n\
         uint8 INT16 = 3\nuint8 UINT16 = 4\nuint8 INT32 = 5\nuint8 UINT32 = 6\n\
         uint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\nstring name\nuint32 offset\nuint8 datatype\n\
         uint32 count\n",
        eq = "=".repeat(80)
    );
    assert_eq!(PointCloud2::DEFINITION, expected_cloud);
}

/// A cloud laid out as intensity, z, x, y with 4 bytes of padding per point and per row.
fn odd_cloud(points: &[[f32; 3]], width: u32, big_endian: bool) -> PointCloud2 {
    let field = |name: &str, offset| PointField { name: name.into(), offset, datatype: PointField::FLOAT32, count: 1 };
    let point_step = 24;
    let row_step = width * point_step + 4;
    let height = points.len() as u32 / width;
    let mut data = vec![0xAA; (row_step * height) as usize];
    for (i, p) in points.iter().enumerate() {
        let (row, col) = (i as u32 / width, i as u32 % width);
        let base = (row * row_step + col * point_step) as usize;
        for (value, offset) in [(99.0, 0), (p[2], 4), (p[0], 12), (p[1], 16)] {
            let bytes: [u8; 4] = if big_endian { f32::to_be_bytes(value) } else { f32::to_le_bytes(value) };
            data[base + offset..base + offset + 4].copy_from_slice(&bytes);
        }
    }
    PointCloud2 {
        header: header(1, "lidar"),
        height,
        width,
        fields: vec![field("intensity", 0), field("z", 4), field("x", 12), field("y", 16)],
        is_bigendian: big_endian,
        point_step,
        row_step,
        data,
        is_dense: false,
    }
}

#[test]
fn read_xyz_handles_any_layout_and_skips_non_finite_points() {
    let points = [
        [1.0, 2.0, 3.0],
        [f32::NAN, 0.0, 0.0],
        [4.0, 5.0, 6.0],
        [7.0, f32::INFINITY, 9.0],
        [-1.0, -2.0, -3.0],
        [0.5, 0.25, 0.125],
    ];
    let finite = vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [-1.0, -2.0, -3.0], [0.5, 0.25, 0.125]];
    for big_endian in [false, true] {
        let c = odd_cloud(&points, 3, big_endian);
        assert_eq!(c.height, 2);
        assert_eq!(c.read_xyz().unwrap(), finite, "big_endian {big_endian}");
        // And the same after a CDR round trip.
        let back: PointCloud2 = decode(&encode(&c)).unwrap();
        assert_eq!(back.read_xyz().unwrap(), finite);
    }
    let c = cloud();
    assert_eq!(c.read_xyz().unwrap(), vec![[1.0, 2.0, 3.0], [-4.0, 5.5, 6.25]]);
    assert!(c.is_dense);
    assert!(!PointCloud2::from_xyz(Header::default(), &[[f32::NAN, 0.0, 0.0]]).is_dense);
}

#[test]
fn read_xyz_rejects_broken_clouds_with_typed_errors() {
    let mut c = cloud();
    c.point_step = 8;
    let err = c.read_xyz().unwrap_err();
    assert!(
        matches!(
            &err,
            BagError::PointCloud {
                problem: PointCloudProblem::PointStepTooSmall {
                    point_step: 8,
                    needed: 12,
                    field
                },
                ..
            } if field == "z"
        ),
        "{err}"
    );
    let text = err.at("/lidar/points", 123).to_string();
    assert!(text.starts_with("PointCloud2 on /lidar/points at 123 ns: point_step 8 but fields need 12"), "{text}");

    let mut c = cloud();
    c.data.truncate(20);
    let err = c.read_xyz().unwrap_err();
    assert!(
        matches!(
            err,
            BagError::PointCloud { problem: PointCloudProblem::DataTruncated { data_len: 20, needed: 24, .. }, .. }
        ),
        "{err}"
    );

    let mut c = cloud();
    c.row_step = 12;
    let err = c.read_xyz().unwrap_err();
    assert!(
        matches!(err, BagError::PointCloud { problem: PointCloudProblem::RowStepTooSmall { row_bytes: 24, .. }, .. }),
        "{err}"
    );

    let mut c = cloud();
    c.fields.retain(|f| f.name != "y");
    let err = c.read_xyz().unwrap_err();
    assert!(
        matches!(
            &err,
            BagError::PointCloud {
                problem: PointCloudProblem::MissingField { field: "y", available },
                ..
            } if available == "x, z"
        ),
        "{err}"
    );

    let mut c = cloud();
    c.fields[0].datatype = 4; // UINT16
    let err = c.read_xyz().unwrap_err();
    assert!(
        matches!(
            err,
            BagError::PointCloud {
                problem: PointCloudProblem::FieldNotFloat { field: "x", datatype: 4, datatype_name: "UINT16" },
                ..
            }
        ),
        "{err}"
    );
}

/// A cloud as a driver lays it out: `fields` (name, datatype, offset) per point, each point's
/// values written by `write(point index, field index, bytes)`.
fn driver_cloud(
    fields: &[(&str, u8, u32)],
    point_step: u32,
    height: u32,
    width: u32,
    big_endian: bool,
    values: &[[f64; 3]],
) -> PointCloud2 {
    let mut data = vec![0u8; (point_step * height * width) as usize];
    for (i, p) in values.iter().enumerate() {
        for (axis, name) in ["x", "y", "z"].iter().enumerate() {
            let &(_, datatype, offset) = fields.iter().find(|f| f.0 == *name).unwrap();
            let at = i * point_step as usize + offset as usize;
            let bytes: Vec<u8> = match (datatype, big_endian) {
                (PointField::FLOAT64, false) => p[axis].to_le_bytes().to_vec(),
                (PointField::FLOAT64, true) => p[axis].to_be_bytes().to_vec(),
                (_, false) => (p[axis] as f32).to_le_bytes().to_vec(),
                (_, true) => (p[axis] as f32).to_be_bytes().to_vec(),
            };
            data[at..at + bytes.len()].copy_from_slice(&bytes);
        }
    }
    PointCloud2 {
        header: Header::default(),
        height,
        width,
        fields: fields
            .iter()
            .map(|&(name, datatype, offset)| PointField { name: name.into(), offset, datatype, count: 1 })
            .collect(),
        is_bigendian: big_endian,
        point_step,
        row_step: point_step * width,
        data,
        is_dense: false,
    }
}

#[test]
fn read_xyz_reads_the_layouts_of_common_lidar_drivers() {
    let values = [[1.5, -2.25, 0.125], [10.0, 20.0, -3.0], [f64::NAN, 0.0, 0.0], [-0.5, 7.75, 1.0]];
    let expected: Vec<[f32; 3]> = vec![[1.5, -2.25, 0.125], [10.0, 20.0, -3.0], [-0.5, 7.75, 1.0]];
    const F32: u8 = PointField::FLOAT32;
    const F64: u8 = PointField::FLOAT64;
    // Ouster (ouster-ros): x y z, 4 bytes pad, intensity, t, reflectivity, ring, ambient, range;
    // organised 2 x 2 with a beam without a return (NaN).
    let ouster = [
        ("x", F32, 0),
        ("y", F32, 4),
        ("z", F32, 8),
        ("intensity", F32, 16),
        ("t", 6, 20),
        ("reflectivity", 4, 24),
        ("ring", 4, 26),
        ("ambient", 4, 28),
        ("range", 6, 32),
    ];
    // Velodyne (velodyne_pointcloud): x y z intensity ring time.
    let velodyne =
        [("x", F32, 0), ("y", F32, 4), ("z", F32, 8), ("intensity", F32, 12), ("ring", 4, 16), ("time", F32, 18)];
    // Hesai (HesaiLidar_ROS_2.0): x y z intensity ring timestamp(float64).
    let hesai =
        [("x", F32, 0), ("y", F32, 4), ("z", F32, 8), ("intensity", F32, 12), ("ring", 4, 16), ("timestamp", F64, 18)];
    // Livox (livox_ros_driver2 PointCloud2): x y z intensity tag line timestamp.
    let livox = [
        ("x", F32, 0),
        ("y", F32, 4),
        ("z", F32, 8),
        ("intensity", F32, 12),
        ("tag", 2, 16),
        ("line", 2, 17),
        ("timestamp", F64, 18),
    ];
    // float64 coordinates without a ring field, fields out of order (PCL's PointXYZ as double).
    let doubles = [("intensity", F32, 0), ("z", F64, 20), ("y", F64, 12), ("x", F64, 4)];
    for (name, fields, step, big_endian) in [
        ("ouster", &ouster[..], 48, false),
        ("velodyne", &velodyne[..], 22, false),
        ("hesai", &hesai[..], 26, false),
        ("livox", &livox[..], 26, true),
        ("float64", &doubles[..], 28, false),
    ] {
        let cloud = driver_cloud(fields, step, 2, 2, big_endian, &values);
        assert_eq!(cloud.read_xyz().unwrap(), expected, "{name}");
        // The same bytes survive CDR.
        let back: PointCloud2 = decode(&encode(&cloud)).unwrap();
        assert_eq!(back.read_xyz().unwrap(), expected, "{name} after CDR");
    }
    // A float64 field that runs past point_step is refused, naming it.
    let mut cut = driver_cloud(&doubles, 28, 1, 1, false, &values[..1]);
    cut.point_step = 24;
    let err = cut.read_xyz().unwrap_err().to_string();
    assert!(err.contains("field z ends at byte 28"), "{err}");
}

#[test]
fn images_convert_to_rgb8() {
    let h = Header::default();
    let rgb = Image::rgb8(h.clone(), 2, 1, vec![1, 2, 3, 4, 5, 6]).unwrap();
    assert_eq!(rgb.step, 6);
    assert_eq!(rgb.to_rgb8().unwrap(), (2, 1, vec![1, 2, 3, 4, 5, 6]));

    // bgr8 with 2 bytes of padding per row.
    let bgr = Image {
        header: h.clone(),
        height: 2,
        width: 1,
        encoding: "bgr8".into(),
        is_bigendian: 0,
        step: 5,
        data: vec![3, 2, 1, 0xEE, 0xEE, 6, 5, 4, 0xEE, 0xEE],
    };
    assert_eq!(bgr.to_rgb8().unwrap(), (1, 2, vec![1, 2, 3, 4, 5, 6]));

    let mono = Image::mono8(h.clone(), 3, 1, vec![0, 128, 255]).unwrap();
    assert_eq!(mono.step, 3);
    assert_eq!(mono.to_rgb8().unwrap(), (3, 1, vec![0, 0, 0, 128, 128, 128, 255, 255, 255]));

    let mut short = bgr.clone();
    short.data.pop();
    assert!(matches!(
        short.to_rgb8(),
        Err(BagError::Image { problem: ImageProblem::DataTooShort { needed: 10, data_len: 9, .. }, .. })
    ));
    let mut narrow = bgr.clone();
    narrow.step = 2;
    assert!(matches!(
        narrow.to_rgb8(),
        Err(BagError::Image { problem: ImageProblem::StepTooSmall { min_step: 3, .. }, .. })
    ));
    let mut bayer = bgr;
    bayer.encoding = "bayer_rggb8".into();
    let err = bayer.to_rgb8().unwrap_err();
    assert!(err.to_string().contains("bayer_rggb8"), "{err}");
    assert!(matches!(
        Image::rgb8(h, 2, 2, vec![0; 11]),
        Err(BagError::Image { problem: ImageProblem::WrongPixelCount { expected: 12, .. }, .. })
    ));
}

fn check_never_panics<M: RosMessage>(bytes: &[u8]) {
    let _ = decode::<M>(bytes);
    let mut with_header = vec![0, 1, 0, 0];
    with_header.extend_from_slice(bytes);
    let _ = decode::<M>(&with_header);
}

fn all_types_never_panic(bytes: &[u8]) {
    check_never_panics::<Time>(bytes);
    check_never_panics::<Header>(bytes);
    check_never_panics::<PointField>(bytes);
    check_never_panics::<PointCloud2>(bytes);
    check_never_panics::<Image>(bytes);
    check_never_panics::<CompressedImage>(bytes);
    check_never_panics::<RegionOfInterest>(bytes);
    check_never_panics::<CameraInfo>(bytes);
    check_never_panics::<Vector3>(bytes);
    check_never_panics::<Quaternion>(bytes);
    check_never_panics::<Point>(bytes);
    check_never_panics::<Pose>(bytes);
    check_never_panics::<Transform>(bytes);
    check_never_panics::<TransformStamped>(bytes);
    check_never_panics::<PoseStamped>(bytes);
    check_never_panics::<TFMessage>(bytes);
}

proptest! {
    #[test]
    fn decode_never_panics_on_random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        all_types_never_panic(&bytes);
    }

    #[test]
    fn decode_never_panics_on_mutated_encodings(
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        cut in any::<usize>(),
    ) {
        let encodings = [
            encode(&cloud()),
            encode(&camera_info()),
            encode(&TFMessage { transforms: vec![transform_stamped()] }),
            encode(&image()),
        ];
        for mut bytes in encodings {
            for &(at, value) in &flips {
                let i = at % bytes.len();
                bytes[i] = value;
            }
            bytes.truncate(cut % (bytes.len() + 1));
            all_types_never_panic(&bytes);
        }
    }

    #[test]
    fn random_clouds_and_camera_infos_round_trip(
        frame in "[a-z_/]{0,12}",
        points in proptest::collection::vec(proptest::array::uniform3(-1e6f32..1e6), 0..40),
        d in proptest::collection::vec(-10.0f64..10.0, 0..9),
        k in proptest::array::uniform9(-1e3f64..1e3),
    ) {
        let c = PointCloud2::from_xyz(header(1, &frame), &points);
        let back: PointCloud2 = decode(&encode(&c)).unwrap();
        prop_assert_eq!(&back, &c);
        prop_assert_eq!(back.read_xyz().unwrap(), points);
        let mut info = camera_info();
        info.header.frame_id = frame;
        info.d = d;
        info.k = k;
        let back: CameraInfo = decode(&encode(&info)).unwrap();
        prop_assert_eq!(back, info);
    }
}

/// A bag with three topics written out of log-time order.
fn write_sample_bag(dir: &Path) -> BagSummary {
    let mut w = BagWriter::create(dir).unwrap();
    w.write("/lidar/points", 300, &cloud()).unwrap();
    w.write("/camera/image", 100, &image()).unwrap();
    w.write("/tf", 200, &TFMessage { transforms: vec![transform_stamped()] }).unwrap();
    let mut second = cloud();
    second.header.stamp.sec = 6;
    w.write("/lidar/points", 150, &second).unwrap();
    w.write("/camera/info", 100, &camera_info()).unwrap();
    w.finish().unwrap()
}

#[test]
fn writer_then_reader_round_trips() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run1");
    let summary = write_sample_bag(&dir);
    assert_eq!(summary.message_count, 5);
    assert_eq!(summary.log_time_range_ns, Some((100, 300)));
    assert_eq!(summary.mcap_path, dir.join("run1.mcap"));
    let expected_topics = vec![
        TopicInfo { name: "/camera/image".into(), message_type: "sensor_msgs/msg/Image".into(), message_count: 1 },
        TopicInfo { name: "/camera/info".into(), message_type: "sensor_msgs/msg/CameraInfo".into(), message_count: 1 },
        TopicInfo {
            name: "/lidar/points".into(),
            message_type: "sensor_msgs/msg/PointCloud2".into(),
            message_count: 2,
        },
        TopicInfo { name: "/tf".into(), message_type: "tf2_msgs/msg/TFMessage".into(), message_count: 1 },
    ];
    assert_eq!(summary.topics, expected_topics);

    for path in [dir.clone(), dir.join("run1.mcap")] {
        let bag = BagReader::open(&path).unwrap();
        assert!(!bag.reads_by_scan());
        assert_eq!(bag.topics(), expected_topics);
        let order: Vec<(String, u64)> =
            bag.messages().map(|m| m.map(|m| (m.topic.to_string(), m.log_time_ns))).collect::<Result<_, _>>().unwrap();
        assert_eq!(
            order,
            [
                ("/camera/image".to_string(), 100),
                ("/camera/info".to_string(), 100),
                ("/lidar/points".to_string(), 150),
                ("/tf".to_string(), 200),
                ("/lidar/points".to_string(), 300),
            ]
        );
        let first = bag.messages().next().unwrap().unwrap();
        assert_eq!(first.message_type, "sensor_msgs/msg/Image");
        assert_eq!(first.data, encode(&image()));

        let clouds: Vec<Stamped<PointCloud2>> =
            bag.read_topic("/lidar/points").unwrap().collect::<Result<_, _>>().unwrap();
        assert_eq!(clouds.len(), 2);
        assert_eq!(clouds[0].log_time_ns, 150);
        assert_eq!(clouds[0].message.header.stamp.sec, 6);
        assert_eq!(clouds[1].message, cloud());
        let infos: Vec<Stamped<CameraInfo>> =
            bag.read_topic("/camera/info").unwrap().collect::<Result<_, _>>().unwrap();
        assert_eq!(infos[0].message, camera_info());

        let err = bag.read_topic::<Image>("/lidar/points").err().unwrap();
        let text = err.to_string();
        assert!(matches!(err, BagError::WrongType { .. }), "{text}");
        assert!(
            text.contains("/lidar/points")
                && text.contains("sensor_msgs/msg/PointCloud2")
                && text.contains("sensor_msgs/msg/Image"),
            "{text}"
        );
        let err = bag.read_topic::<Image>("/nope").err().unwrap();
        assert!(matches!(err, BagError::UnknownTopic { .. }), "{err}");
    }

    // rosbag2 metadata the way ROS 2 tools and rosbags look for it.
    let yaml = std::fs::read_to_string(dir.join("metadata.yaml")).unwrap();
    for needle in [
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n",
        "  duration:\n    nanoseconds: 200\n",
        "  starting_time:\n    nanoseconds_since_epoch: 100\n",
        "  message_count: 5\n",
        "        name: \"/lidar/points\"\n        type: \"sensor_msgs/msg/PointCloud2\"\n        \
         serialization_format: cdr\n        offered_qos_profiles: \"\"\n      message_count: 2\n",
        "  relative_file_paths:\n    - \"run1.mcap\"\n",
    ] {
        assert!(yaml.contains(needle), "metadata.yaml lacks {needle:?}:\n{yaml}");
    }
}

#[test]
fn same_input_gives_identical_files() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    write_sample_bag(&a.path().join("bag"));
    write_sample_bag(&b.path().join("bag"));
    for name in ["bag/bag.mcap", "bag/metadata.yaml"] {
        let x = std::fs::read(a.path().join(name)).unwrap();
        let y = std::fs::read(b.path().join(name)).unwrap();
        assert!(x == y, "{name} differs between identical runs");
    }
}

#[test]
fn writer_rejects_type_change_and_non_empty_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bag");
    let mut w = BagWriter::create(&dir).unwrap();
    w.write("/a", 1, &header(1, "x")).unwrap();
    let err = w.write("/a", 2, &image()).unwrap_err();
    assert!(
        matches!(
            err,
            BagError::TopicTypeConflict { existing: "std_msgs/msg/Header", requested: "sensor_msgs/msg/Image", .. }
        ),
        "{err}"
    );
    let summary = w.finish().unwrap();
    assert_eq!(summary.message_count, 1);
    assert!(matches!(BagWriter::create(&dir), Err(BagError::Bag { .. })));
    // An existing empty directory is fine (e.g. one made by the caller).
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let summary = BagWriter::create(&empty).unwrap().finish().unwrap();
    assert_eq!(summary.log_time_range_ns, None);
    let bag = BagReader::open(&empty).unwrap();
    assert!(bag.topics().is_empty());
    assert_eq!(bag.messages().count(), 0);
}

#[test]
fn reader_finds_the_mcap_without_metadata_and_reads_other_yaml_styles() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bag");
    write_sample_bag(&dir);
    // rosbags (ruamel) style: sequences not indented, plain scalars.
    let yaml = "rosbag2_bagfile_information:\n  compression_format: ''\n  relative_file_paths:\n  \
                - bag.mcap\n  storage_identifier: mcap\n  version: 9\n";
    std::fs::write(dir.join("metadata.yaml"), yaml).unwrap();
    assert_eq!(BagReader::open(&dir).unwrap().topics().len(), 4);
    let yaml = "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n  \
                relative_file_paths: [bag_0.db3]\n";
    std::fs::write(dir.join("metadata.yaml"), yaml).unwrap();
    let err = BagReader::open(&dir).err().unwrap();
    assert!(err.to_string().contains("lists \"bag_0.db3\", which is not a file"), "{err}");
    let yaml = "rosbag2_bagfile_information:\n  storage_identifier: rosbag_v2\n  relative_file_paths: [bag.mcap]\n";
    std::fs::write(dir.join("metadata.yaml"), yaml).unwrap();
    let err = BagReader::open(&dir).err().unwrap();
    assert!(err.to_string().contains("storage \"rosbag_v2\""), "{err}");
    let yaml = "rosbag2_bagfile_information:\n  compression_format: zstd\n  compression_mode: FILE\n  \
                relative_file_paths: [bag.mcap.zstd]\n";
    std::fs::write(dir.join("metadata.yaml"), yaml).unwrap();
    let err = BagReader::open(&dir).err().unwrap();
    assert!(err.to_string().contains("compressed (zstd, mode FILE)"), "{err}");
    let yaml = "rosbag2_bagfile_information:\n  relative_file_paths: []\n";
    std::fs::write(dir.join("metadata.yaml"), yaml).unwrap();
    let err = BagReader::open(&dir).err().unwrap();
    assert!(err.to_string().contains("lists 0 files"), "{err}");
    std::fs::remove_file(dir.join("metadata.yaml")).unwrap();
    assert_eq!(BagReader::open(&dir).unwrap().topics().len(), 4);
    let err = BagReader::open(tmp.path()).err().unwrap();
    assert!(err.to_string().contains("0 .mcap or .db3 files"), "{err}");
}

#[test]
fn reader_scans_a_file_without_summary() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("raw.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .emit_summary_records(false)
        .emit_summary_offsets(false)
        .create(file)
        .unwrap();
    let schema = w.add_schema(Header::TYPE, "ros2msg", Header::DEFINITION.as_bytes()).unwrap();
    let channel = w.add_channel(schema, "/h", "cdr", &Default::default()).unwrap();
    for (sec, log_time) in [(1, 30u64), (2, 10), (3, 20)] {
        let header =
            mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time, publish_time: log_time };
        w.write_to_known_channel(&header, &encode(&self::header(sec, "f"))).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let bag = BagReader::open(&path).unwrap();
    assert!(bag.reads_by_scan());
    assert_eq!(bag.topics(), [TopicInfo { name: "/h".into(), message_type: Header::TYPE.into(), message_count: 3 }]);
    let secs: Vec<i32> = bag.read_topic::<Header>("/h").unwrap().map(|m| m.unwrap().message.stamp.sec).collect();
    assert_eq!(secs, [2, 3, 1]);
}

/// Opens and reads everything, returning whether it all succeeded.
fn read_everything(path: &Path) -> bool {
    let Ok(bag) = BagReader::open(path) else {
        return false;
    };
    let mut ok = true;
    for m in bag.messages() {
        ok &= m.is_ok();
    }
    for t in bag.topics() {
        if t.message_type == PointCloud2::TYPE {
            match bag.read_topic::<PointCloud2>(&t.name) {
                Ok(messages) => messages.for_each(|m| ok &= m.is_ok()),
                Err(_) => ok = false,
            }
        }
    }
    ok
}

#[test]
fn truncated_and_garbage_files_give_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let summary = write_sample_bag(&tmp.path().join("bag"));
    let bytes = std::fs::read(&summary.mcap_path).unwrap();
    let cut = tmp.path().join("cut.mcap");
    // Every cut-off length: the end magic is gone, so opening must fail.
    for len in (0..bytes.len()).step_by(7).chain([bytes.len() - 1]) {
        std::fs::write(&cut, &bytes[..len]).unwrap();
        let result = BagReader::open(&cut);
        assert!(result.is_err(), "file cut to {len} of {} bytes opened", bytes.len());
    }
    std::fs::write(&cut, b"not an mcap file at all, just some text that is long enough").unwrap();
    let err = BagReader::open(&cut).err().unwrap();
    assert!(err.to_string().contains("MCAP magic"), "{err}");
    let err = BagReader::open(&tmp.path().join("missing.mcap")).err().unwrap();
    assert!(matches!(err, BagError::Io { action: "open", .. }), "{err}");
}

/// A string length in a record is checked against the record before mcap reads it: mcap
/// reserves the declared length first, so these files made it allocate 4 GiB for a topic name
/// (found by `tests/fuzz.rs`; under `ulimit -v 2000000` the process aborted).
#[test]
fn a_string_longer_than_its_record_is_refused_before_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    let summary = write_sample_bag(&tmp.path().join("bag"));
    let bytes = std::fs::read(&summary.mcap_path).unwrap();
    // The last "/tf" topic name is the channel record's in the summary.
    let topic = bytes.windows(7).rposition(|w| w == b"\x03\0\0\0/tf").unwrap();
    let mut broken = bytes.clone();
    broken[topic..topic + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let path = tmp.path().join("broken.mcap");
    std::fs::write(&path, &broken).unwrap();
    let err = BagReader::open(&path).err().unwrap();
    assert!(err.to_string().contains("declares a 4294967295-byte string"), "{err}");

    // The same in a file without a summary, read by a linear scan.
    let path = tmp.path().join("raw.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .emit_summary_records(false)
        .emit_summary_offsets(false)
        .create(file)
        .unwrap();
    let schema = w.add_schema(Header::TYPE, "ros2msg", Header::DEFINITION.as_bytes()).unwrap();
    w.add_channel(schema, "/h", "cdr", &Default::default()).unwrap();
    w.finish().unwrap();
    drop(w);
    let mut raw = std::fs::read(&path).unwrap();
    let topic = raw.windows(6).position(|w| w == b"\x02\0\0\0/h").unwrap();
    raw[topic..topic + 4].copy_from_slice(&0xffff_fff0u32.to_le_bytes());
    std::fs::write(&path, &raw).unwrap();
    let err = BagReader::open(&path).err().unwrap();
    assert!(err.to_string().contains("declares a 4294967280-byte string"), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn corrupted_files_never_panic(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        // One bag per process, reused: the bytes are deterministic.
        static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        let bytes = BYTES.get_or_init(|| {
            let tmp = tempfile::tempdir().unwrap();
            let summary = write_sample_bag(&tmp.path().join("bag"));
            std::fs::read(summary.mcap_path).unwrap()
        });
        let mut bytes = bytes.clone();
        for (at, value) in flips {
            let i = at % bytes.len();
            bytes[i] = value;
        }
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("flipped.mcap");
        std::fs::write(&path, &bytes).unwrap();
        read_everything(&path);
    }
}

/// A bag from another writer: Python `rosbags` (metadata version 9, uncompressed chunks, its
/// own schema layout); regenerate with bag/testdata/make_rosbags_fixture.py.
#[test]
fn reads_a_bag_written_by_rosbags() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/rosbags_written");
    let bag = BagReader::open(&dir).unwrap();
    assert!(!bag.reads_by_scan());
    assert_eq!(
        bag.topics(),
        [
            TopicInfo { name: "/image".into(), message_type: Image::TYPE.into(), message_count: 1 },
            TopicInfo { name: "/points".into(), message_type: PointCloud2::TYPE.into(), message_count: 1 },
        ]
    );
    let raw: Vec<RawMessage<'_>> = bag.messages().collect::<Result<_, _>>().unwrap();
    assert_eq!(raw.len(), 2);
    assert_eq!((raw[0].topic, raw[0].log_time_ns), ("/image", 500));
    assert_eq!((raw[1].topic, raw[1].log_time_ns), ("/points", 1000));

    let cloud = bag.read_topic::<PointCloud2>("/points").unwrap().next().unwrap().unwrap();
    assert_eq!(cloud.message.header.frame_id, "lidar");
    assert_eq!(cloud.message.read_xyz().unwrap(), vec![[1.0, 3.0, 5.0], [2.0, 4.0, 6.0]]);
    // Our encoder reproduces rosbags' bytes exactly.
    assert_eq!(encode(&cloud.message), raw[1].data);

    let image = bag.read_topic::<Image>("/image").unwrap().next().unwrap().unwrap();
    assert_eq!(image.message.to_rgb8().unwrap(), (2, 2, vec![2, 1, 0, 5, 4, 3, 10, 9, 8, 13, 12, 11]));
    assert_eq!(encode(&image.message), raw[0].data);
}

#[test]
fn log_time_order_holds_across_overlapping_chunks() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("big");
    let mut w = BagWriter::create(&dir).unwrap();
    // 700 kB each: the 1 MiB chunks close after two messages, so the chunks overlap in time.
    let times = [50u64, 10, 40, 20, 30, 0];
    for (i, &t) in times.iter().enumerate() {
        let data = vec![i as u8; 700_000];
        w.write("/c", t, &CompressedImage { header: header(i as i32, "cam"), format: "png".into(), data }).unwrap();
    }
    let summary = w.finish().unwrap();
    let bytes = std::fs::read(&summary.mcap_path).unwrap();
    let chunks = mcap::Summary::read(&bytes).unwrap().unwrap().chunk_indexes;
    assert_eq!(chunks.len(), 3, "the test needs several chunks");
    let bag = BagReader::open(&dir).unwrap();
    let got: Vec<(u64, u8)> = bag
        .read_topic::<CompressedImage>("/c")
        .unwrap()
        .map(|m| m.map(|m| (m.log_time_ns, m.message.data[0])))
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(got, [(0, 5), (10, 1), (20, 3), (30, 4), (40, 2), (50, 0)]);
}

#[test]
fn read_xyz_times_reads_each_drivers_point_times_relative_to_the_stamp() {
    const F32: u8 = PointField::FLOAT32;
    const F64: u8 = PointField::FLOAT64;
    let values = [[1.0, 0.0, 0.0], [f64::NAN, 0.0, 0.0], [0.0, 2.0, 0.0]];
    // Seconds after the stamp of points 0 and 2 (point 1 has no return and is skipped).
    let expected = [0.0125f32, 0.09];
    let stamp_ns: u64 = 1_700_000_000_500_000_000;
    let write = |cloud: &mut PointCloud2, offset: usize, bytes_of: &dyn Fn(f64) -> Vec<u8>| {
        for (i, t) in [0.0125, 0.05, 0.09].iter().enumerate() {
            let at = i * cloud.point_step as usize + offset;
            let bytes = bytes_of(*t);
            cloud.data[at..at + bytes.len()].copy_from_slice(&bytes);
        }
    };
    let xyz = [("x", F32, 0), ("y", F32, 4), ("z", F32, 8)];
    // Each driver's name, time field and how it writes a time (seconds after the stamp).
    type TimeBytes = Box<dyn Fn(f64) -> Vec<u8>>;
    let layouts: [(&str, (&str, u8, u32), TimeBytes); 4] = [
        ("velodyne", ("time", F32, 12), Box::new(|t| (t as f32).to_le_bytes().to_vec())),
        ("ouster", ("t", 6, 12), Box::new(|t| ((t * 1e9).round() as u32).to_le_bytes().to_vec())),
        ("hesai", ("timestamp", F64, 12), Box::new(move |t| (stamp_ns as f64 * 1e-9 + t).to_le_bytes().to_vec())),
        ("livox", ("timestamp", F64, 12), Box::new(move |t| (stamp_ns as f64 + t * 1e9).to_le_bytes().to_vec())),
    ];
    for (name, time, bytes_of) in &layouts {
        let fields = [xyz[0], xyz[1], xyz[2], *time];
        let mut cloud = driver_cloud(&fields, 20, 1, 3, false, &values);
        cloud.header.stamp = Time::from_ns(stamp_ns);
        write(&mut cloud, 12, bytes_of.as_ref());
        let (points, times) = cloud.read_xyz_times().unwrap();
        assert_eq!(points.len(), 2, "{name}");
        let times = times.unwrap_or_else(|| panic!("{name}: no times"));
        for (got, want) in times.iter().zip(expected) {
            // Absolute float64 seconds keep about 0.2 µs near 1.7e9 s.
            assert!((got - want).abs() < 1e-5, "{name}: {got} s, expected {want} s");
        }
    }
    // No time field, or times a driver cannot mean: no times rather than wrong ones.
    let plain = driver_cloud(&xyz, 12, 1, 3, false, &values);
    assert_eq!(plain.read_xyz_times().unwrap().1, None);
    let mut far = driver_cloud(&[xyz[0], xyz[1], xyz[2], ("time", F32, 12)], 16, 1, 3, false, &values);
    write(&mut far, 12, &|t| ((t * 100.0) as f32).to_le_bytes().to_vec());
    assert_eq!(far.read_xyz_times().unwrap().1, None);
}
