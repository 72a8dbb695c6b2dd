//! Small inputs for the unit tests.

use planloc_model::{FastScnn, FastScnnConfig, Sample, cpu_device};
use planloc_protocol::{FloorplanId, LabelMask, Pose, PseudolabelFrame, WIRE_SCHEMA};

/// A valid frame whose "PNG" is `png_bytes` bytes of filler (enough for the store).
pub fn frame(robot: &str, seq: u64, floorplan: &FloorplanId, png_bytes: usize) -> PseudolabelFrame {
    PseudolabelFrame {
        schema: WIRE_SCHEMA,
        robot: robot.into(),
        incarnation: 1,
        seq,
        floorplan: floorplan.clone(),
        stamp_ns: 1_000 * seq,
        camera: "cam0".into(),
        map_from_camera: Pose::IDENTITY,
        model_version: None,
        rgb_png: (0..png_bytes).map(|i| (i as u64 * 31 + seq) as u8).collect(),
        label_png: vec![1, 2, 3],
        fov_mask_png: Vec::new(),
    }
}

/// A frame with a real RGB PNG and label PNG (`width` x `height`): a bright box is foreground.
pub fn image_frame(
    robot: &str,
    seq: u64,
    floorplan: &FloorplanId,
    width: u32,
    height: u32,
    seed: u64,
) -> PseudolabelFrame {
    let sample = synthetic_sample(seed, height as usize, width as usize);
    let rgb = image::RgbImage::from_raw(width, height, sample.rgb).expect("size");
    let mut png = Vec::new();
    rgb.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).expect("encode");
    let labels = LabelMask::from_raw(width, height, sample.labels).expect("labels");
    PseudolabelFrame { rgb_png: png, label_png: labels.to_png(), ..frame(robot, seq, floorplan, 1) }
}

/// A tiny frame: grey-blue wall above, brown floor below, one red box (foreground); the top row
/// unlabelled. Any size.
pub fn synthetic_sample(seed: u64, height: usize, width: usize) -> Sample {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move |n: usize| {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        (state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 33) as usize % n.max(1)
    };
    let horizon = height / 2;
    let (bh, bw) = (height / 4 + next(height / 4), width / 4 + next(width / 4));
    let (by, bx) = (next(height - bh), next(width - bw));
    let mut rgb = vec![0u8; height * width * 3];
    let mut labels = vec![0u8; height * width];
    for y in 0..height {
        for x in 0..width {
            let p = y * width + x;
            let noise = next(10) as u8;
            let inside = (by..by + bh).contains(&y) && (bx..bx + bw).contains(&x);
            let px = if inside {
                labels[p] = 1;
                [230, 40 + noise, 30]
            } else if y < horizon {
                [150 + noise, 150 + noise, 170 + noise]
            } else {
                [120 + noise, 90 + noise, 60]
            };
            rgb[p * 3..p * 3 + 3].copy_from_slice(&px);
            if y == 0 {
                labels[p] = LabelMask::IGNORE;
            }
        }
    }
    Sample { rgb, labels, height, width }
}

pub fn samples(n: usize, first_seed: u64, size: usize) -> Vec<Sample> {
    (0..n as u64).map(|i| synthetic_sample(first_seed + i, size, size)).collect()
}

/// A network for 32x32 inputs.
pub fn tiny_model(seed: u64) -> FastScnn {
    FastScnnConfig::new().with_seed(seed).with_input_height(32).with_input_width(32).init(&cpu_device())
}
