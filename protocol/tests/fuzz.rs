//! Fuzzing the wire decoders: the CBOR messages, the PNGs in frames, and JPEG/PNG camera images
//! (what a robot decodes from a bag's `CompressedImage`). See `fuzz/harness.rs` for the
//! mutations. CI runs a slice of each; the `#[ignore]`d tests run 10^6 inputs each:
//!
//! `PLANLOC_FUZZ_INPUTS=1000000 cargo test --release -p planloc-protocol --test fuzz -- --ignored --test-threads 1`

#[path = "../../fuzz/harness.rs"]
mod harness;

use harness::{Mutator, fuzz, long_run_inputs, run};
use image::{DynamicImage, ImageFormat, RgbImage};
use planloc_protocol::{
    Ack, FloorplanId, LabelMask, LocalisationHealth, Message, ModelManifest, Pose, PseudolabelFrame, RobotStatus,
    WIRE_SCHEMA, decode, encode, load_image, load_png,
};
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;

const CI_INPUTS: u64 = 10_000;

// ---------------------------------------------------------------------------------------------
// Seeds.

/// A real camera image (`data/real-rgbd`, 640x480), cut to `w` x `h` at (`x`, `y`): real
/// content at a size that decodes in microseconds.
fn camera_crop(n: u32, x: u32, y: u32, w: u32, h: u32) -> RgbImage {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../data/real-rgbd/color/{n}.png"));
    let full = image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_rgb8();
    image::imageops::crop_imm(&full, x, y, w, h).to_image()
}

fn encoded(image: &DynamicImage, format: ImageFormat) -> Vec<u8> {
    let mut out = Vec::new();
    image.write_to(&mut Cursor::new(&mut out), format).unwrap();
    out
}

/// PNGs as a robot sends them: camera crops (RGB), a label mask and a FOV mask (8-bit grey),
/// and a 16-bit grey one (class indices).
fn png_seeds() -> Vec<Vec<u8>> {
    let mut labels = LabelMask::filled(24, 16, LabelMask::BACKGROUND);
    for col in 5..15 {
        for row in 3..12 {
            labels.set(col, row, if col < 9 { LabelMask::FOREGROUND } else { LabelMask::IGNORE });
        }
    }
    let fov = LabelMask::filled(24, 16, 255);
    let deep = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(16, 8, |x, y| image::Luma([(x * 40 + y) as u16]));
    vec![
        encoded(&camera_crop(1, 300, 200, 32, 24).into(), ImageFormat::Png),
        encoded(&camera_crop(3, 0, 0, 24, 16).into(), ImageFormat::Png),
        labels.to_png(),
        fov.to_png(),
        encoded(&deep.into(), ImageFormat::Png),
    ]
}

fn jpeg_seeds() -> Vec<Vec<u8>> {
    let grey = DynamicImage::from(camera_crop(4, 100, 100, 16, 16)).into_luma8();
    vec![
        encoded(&camera_crop(2, 320, 240, 32, 24).into(), ImageFormat::Jpeg),
        encoded(&camera_crop(5, 17, 9, 13, 7).into(), ImageFormat::Jpeg),
        encoded(&grey.into(), ImageFormat::Jpeg),
    ]
}

fn frame(seq: u64, rgb_png: Vec<u8>, label_png: Vec<u8>, fov_mask_png: Vec<u8>) -> PseudolabelFrame {
    PseudolabelFrame {
        schema: WIRE_SCHEMA,
        robot: "robot-1".into(),
        incarnation: 0x1234_5678_9abc,
        seq,
        floorplan: FloorplanId::from_mesh_bytes(b"office"),
        stamp_ns: 1_700_000_000_123_456_789,
        camera: "cam0".into(),
        map_from_camera: Pose { translation_m: [1.5, -2.0, 1.2], rotation_xyzw: [0.5, -0.5, 0.5, -0.5] },
        model_version: Some(3),
        rgb_png,
        label_png,
        fov_mask_png,
    }
}

fn manifest() -> ModelManifest {
    ModelManifest {
        schema: WIRE_SCHEMA,
        fleet: "default".into(),
        version: 4,
        parent: Some(3),
        created_ns: 1_700_000_000_000_000_000,
        architecture: "fast-scnn-gn/2".into(),
        input_height: 480,
        input_width: 640,
        parameter_count: 1_775_110,
        weights_sha256: "0f".repeat(32),
        weights_bytes: 7_104_612,
        floorplans: vec![FloorplanId::from_mesh_bytes(b"a"), FloorplanId::from_mesh_bytes(b"b")],
        strategy: "replay".into(),
        metrics: BTreeMap::from([("a/miou_pseudo".to_string(), 0.81), ("b/miou_pseudo".to_string(), 0.64)]),
        signature: vec![9; 64],
    }
}

fn status() -> RobotStatus {
    RobotStatus {
        floorplan: Some(FloorplanId::from_mesh_bytes(b"office")),
        map_from_lidar: Some(Pose { translation_m: [3.0, 4.0, 0.3], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] }),
        health: LocalisationHealth {
            frames: 900,
            failures: 3,
            last_failure: Some("ICP diverged".into()),
            state: Some("tracking".into()),
            losses: 1,
            relocalisations: 2,
        },
        model_version: Some(7),
        outbox_depth: 12,
        dead_letters: 1,
        ..RobotStatus::new("robot-2", 1_700_000_000_000_000_000)
    }
}

fn acks() -> Vec<Ack> {
    let mut many = Ack::stored("robot-1", 99, 1);
    many.stored = (0..20).map(|i| [i * 10 + 1, i * 10 + 5]).collect();
    many.signature = vec![7; 64];
    vec![Ack::stored("robot-1", 99, 17), Ack::refused("robot-2", 5, 3, "RGB PNG does not decode: bad CRC"), many]
}

/// Encodings of every message type: each target mutates its own kind and sees the others.
fn cbor_seeds() -> Vec<(&'static str, Vec<u8>)> {
    let pngs = png_seeds();
    let mut seeds = vec![
        (PseudolabelFrame::NAME, encode(&frame(17, pngs[0].clone(), pngs[2].clone(), pngs[3].clone())).unwrap()),
        (PseudolabelFrame::NAME, encode(&frame(1, pngs[1].clone(), pngs[2].clone(), Vec::new())).unwrap()),
        (ModelManifest::NAME, encode(&manifest()).unwrap()),
        (RobotStatus::NAME, encode(&status()).unwrap()),
        (RobotStatus::NAME, encode(&RobotStatus::new("r", 1)).unwrap()),
    ];
    seeds.extend(acks().iter().map(|a| (Ack::NAME, encode(a).unwrap())));
    seeds
}

/// CBOR keywords: map, array, text and byte-string heads of various lengths, null, true.
const CBOR_TOKENS: [&[u8]; 12] =
    [b"\xa0", b"\xbf", b"\x80", b"\x9f", b"\x60", b"\x40", b"\xf6", b"\xf5", b"\xff", b"\x1b", b"\x5a", b"\x7b"];

// ---------------------------------------------------------------------------------------------
// Targets.

fn fuzz_message<M: Message>(inputs: u64, after: impl Fn(&M)) {
    let all = cbor_seeds();
    // Its own encodings three times over, so most inputs start from the right kind.
    let mut seeds: Vec<Vec<u8>> = all.iter().filter(|(n, _)| *n == M::NAME).map(|(_, b)| b.clone()).collect();
    assert!(!seeds.is_empty());
    for seed in &seeds {
        decode::<M>(seed).unwrap_or_else(|e| panic!("the seed must decode: {e}"));
    }
    seeds = [seeds.clone(), seeds.clone(), seeds].concat();
    seeds.extend(all.into_iter().filter(|(n, _)| *n != M::NAME).map(|(_, b)| b));
    let mutator = Mutator::new(&seeds, &CBOR_TOKENS);
    let name = format!("cbor-{}", M::NAME.replace(' ', "-"));
    fuzz(&name, inputs, &mutator, |bytes| match decode::<M>(bytes) {
        Ok(message) => {
            after(&message);
            true
        }
        Err(_) => false,
    });
}

/// What the cloud does with a frame: decode the images too.
fn decode_frame_images(frame: &PseudolabelFrame) {
    let _ = load_png(&frame.rgb_png).map(DynamicImage::into_rgb8);
    let _ = LabelMask::from_png(&frame.label_png);
    if !frame.fov_mask_png.is_empty() {
        let _ = LabelMask::from_png(&frame.fov_mask_png);
    }
}

fn fuzz_cbor(inputs: u64) {
    fuzz_message::<PseudolabelFrame>(inputs, decode_frame_images);
    fuzz_message::<RobotStatus>(inputs, |_| {});
    fuzz_message::<Ack>(inputs, |_| {});
    fuzz_message::<ModelManifest>(inputs, |_| {});
}

/// A PNG's chunk CRCs recomputed, so a mutation reaches the chunk's decoder instead of stopping
/// at the CRC check.
fn fix_png_crcs(png: &mut [u8]) {
    let mut at = 8;
    while at + 12 <= png.len() {
        let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
        let Some(end) = (at + 8).checked_add(len).filter(|&e| e + 4 <= png.len()) else { return };
        let crc = crc32fast::hash(&png[at + 4..end]);
        png[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        at = end + 4;
    }
}

fn fuzz_png(inputs: u64) {
    let seeds = png_seeds();
    for seed in &seeds {
        load_png(seed).unwrap();
    }
    let mutator = Mutator::new(&seeds, &[b"IHDR", b"IDAT", b"IEND", b"PLTE", b"tRNS", b"gAMA", b"iCCP"]);
    let generate = |rng: &mut harness::Rng| {
        let mut png = mutator.input(rng);
        // Half with CRCs fixed: past the CRC check into zlib, filters and sizes.
        if rng.chance(2) {
            fix_png_crcs(&mut png);
        }
        png
    };
    run("png", inputs, harness::DEFAULT_BOUNDS, generate, |bytes| {
        let rgb = load_png(bytes).map(DynamicImage::into_rgb8);
        let _ = LabelMask::from_png(bytes);
        rgb.is_ok()
    });
}

fn fuzz_jpeg(inputs: u64) {
    let seeds = jpeg_seeds();
    for seed in &seeds {
        load_image(seed).unwrap();
    }
    // Marker bytes: SOI, SOF0, SOF2 (progressive), DHT, DQT, SOS, DRI, EOI.
    let markers: [&[u8]; 8] =
        [b"\xff\xd8", b"\xff\xc0", b"\xff\xc2", b"\xff\xc4", b"\xff\xdb", b"\xff\xda", b"\xff\xdd", b"\xff\xd9"];
    let mutator = Mutator::new(&seeds, &markers);
    fuzz("jpeg", inputs, &mutator, |bytes| load_image(bytes).map(DynamicImage::into_rgb8).is_ok());
}

#[test]
fn cbor_messages_ci_slice() {
    fuzz_cbor(CI_INPUTS);
}

#[test]
#[ignore = "10^6 inputs a message type: run by hand, see the module doc"]
fn cbor_messages_long() {
    fuzz_cbor(long_run_inputs());
}

#[test]
fn png_ci_slice() {
    fuzz_png(CI_INPUTS);
}

#[test]
#[ignore = "10^6 inputs: run by hand, see the module doc"]
fn png_long() {
    fuzz_png(long_run_inputs());
}

#[test]
fn jpeg_ci_slice() {
    fuzz_jpeg(CI_INPUTS);
}

#[test]
#[ignore = "10^6 inputs: run by hand, see the module doc"]
fn jpeg_long() {
    fuzz_jpeg(long_run_inputs());
}
