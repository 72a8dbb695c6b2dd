//! Other languages can read the wire: Python's cbor2 decodes a pseudolabel frame.

use planloc_protocol::{FloorplanId, LabelMask, Pose, PseudolabelFrame, WIRE_SCHEMA, encode};
use planloc_tests::run_python;

#[test]
fn python_cbor2_decodes_a_pseudolabel_frame_field_by_field() {
    let labels: Vec<u8> = (0..32 * 24).map(|i| [0u8, 1, 255][i % 3]).collect();
    let label_png = LabelMask::from_raw(32, 24, labels).unwrap().to_png();
    let frame = PseudolabelFrame {
        schema: WIRE_SCHEMA,
        robot: "rover-7".into(),
        incarnation: 0xfeed_beef_0000_0001,
        seq: 123_456,
        floorplan: FloorplanId::from_mesh_bytes(b"a garage"),
        stamp_ns: 1_765_000_000_987_654_321,
        camera: "cam2".into(),
        map_from_camera: Pose { translation_m: [12.5, -3.25, 1.0], rotation_xyzw: [0.0, 0.0, 0.6, 0.8] },
        model_version: Some(4),
        rgb_png: vec![0x89, b'P', b'N', b'G', 0, 1, 2, 3, 4],
        label_png: label_png.clone(),
        fov_mask_png: Vec::new(),
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.cbor");
    std::fs::write(&path, encode(&frame).unwrap()).unwrap();

    let out: serde_json::Value =
        serde_json::from_str(&run_python("decode_frame.py", &[path.to_str().unwrap()])).unwrap();
    assert_eq!(out["schema"], WIRE_SCHEMA);
    assert_eq!(out["robot"], "rover-7");
    assert_eq!(out["incarnation"], 0xfeed_beef_0000_0001u64);
    assert_eq!(out["seq"], 123_456);
    assert_eq!(out["floorplan"], frame.floorplan.as_str());
    assert_eq!(out["stamp_ns"], 1_765_000_000_987_654_321u64);
    assert_eq!(out["camera"], "cam2");
    assert_eq!(out["translation_m"], serde_json::json!([12.5, -3.25, 1.0]));
    assert_eq!(out["rotation_xyzw"], serde_json::json!([0.0, 0.0, 0.6, 0.8]));
    assert_eq!(out["model_version"], 4);
    assert_eq!(out["rgb_png_is_bytes"], true, "images travel as CBOR byte strings, not arrays");
    assert_eq!(out["rgb_png_len"], 9);
    assert_eq!(out["label_png_signature"], "89504e470d0a1a0a");
    assert_eq!(out["label_png_len"], label_png.len());
    let fields: Vec<&str> = out["fields"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(
        fields,
        [
            "camera",
            "floorplan",
            "fov_mask_png",
            "incarnation",
            "label_png",
            "map_from_camera",
            "model_version",
            "rgb_png",
            "robot",
            "schema",
            "seq",
            "stamp_ns"
        ]
    );
}

/// The type hashes planloc puts in the keys it publishes on are those of ROS 2 Jazzy, as Python's
/// rosbags computes them from the type descriptions: a wrong one and no ROS 2 subscriber hears.
#[test]
fn type_hashes_match_rosbags() {
    let types: Vec<&str> = planloc_ros2::JAZZY_TYPE_HASHES.iter().map(|(name, _)| *name).collect();
    let out: serde_json::Value = serde_json::from_str(&run_python("type_hashes.py", &types)).unwrap();
    for (name, hash) in planloc_ros2::JAZZY_TYPE_HASHES {
        assert_eq!(out[name], *hash, "{name}");
        assert_eq!(planloc_ros2::type_hash(planloc_ros2::RosDistro::Jazzy, name), Some(*hash));
    }
}
