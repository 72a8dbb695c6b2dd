//! Synthetic frames: a room-like background (wall above, floor below, smooth shading and a
//! little texture) with foreground objects of a distinctive colour and checker texture.
#![allow(dead_code)]

use planloc_model::{IGNORE_LABEL, Sample};

/// A tiny deterministic generator for test data (xorshift64*).
pub struct TestRng(u64);

impl TestRng {
    pub fn new(seed: u64) -> Self {
        TestRng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    pub fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// One frame: 0 background, 1 foreground (two or three boxes), and the top two rows unlabelled.
pub fn synthetic_frame(seed: u64, height: usize, width: usize) -> Sample {
    let mut rng = TestRng::new(seed);
    let horizon = height / 2 + rng.below(height / 4);
    let mut rgb = vec![0u8; height * width * 3];
    let mut labels = vec![0u8; height * width];
    for y in 0..height {
        for x in 0..width {
            let p = y * width + x;
            let noise = rng.unit() * 12.0;
            let (r, g, b) = if y < horizon {
                let shade = 150.0 + 40.0 * (x as f32 / width as f32);
                (shade + noise, shade + noise, shade + 15.0 + noise)
            } else {
                let shade = 90.0 + 50.0 * ((y - horizon) as f32 / (height - horizon) as f32);
                (shade + 30.0 + noise, shade + 10.0 + noise, shade - 20.0 + noise)
            };
            rgb[p * 3..p * 3 + 3].copy_from_slice(&[r as u8, g as u8, b as u8]);
        }
    }
    // Boxes on the network's 8-pixel output grid, so that a perfect fit is possible.
    let cells = |n: usize| n / 8;
    for _ in 0..2 + rng.below(2) {
        let (h, w) = (8 * (2 + rng.below(cells(height) / 3)), 8 * (2 + rng.below(cells(width) / 3)));
        let (y0, x0) = (8 * rng.below(cells(height - h) + 1), 8 * rng.below(cells(width - w) + 1));
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                let p = y * width + x;
                let bright = if (x / 3 + y / 3) % 2 == 0 { 255 } else { 200 };
                rgb[p * 3..p * 3 + 3].copy_from_slice(&[bright, 60, 20]);
                labels[p] = 1;
            }
        }
    }
    for label in labels.iter_mut().take(2 * width) {
        *label = IGNORE_LABEL;
    }
    Sample { rgb, labels, height, width }
}

pub fn synthetic_frames(count: usize, height: usize, width: usize) -> Vec<Sample> {
    (0..count as u64).map(|s| synthetic_frame(s + 1, height, width)).collect()
}

/// Flattened f32 values of a tensor, for bit-exact comparisons.
pub fn values<const D: usize>(t: planloc_model::Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 data")
}
