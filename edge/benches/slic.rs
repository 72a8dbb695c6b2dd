//! SLIC superpixels (paper parameters) on the five real 640x480 frames of
//! `data/real-rgbd/color/`; `ops/bench/slic_skimage.py` times scikit-image on the same.
//!
//! `cargo bench -p planloc-edge --bench slic`

use criterion::{Criterion, criterion_group, criterion_main};
use planloc_edge::slic::{SlicParams, slic};
use std::hint::black_box;
use std::path::PathBuf;

fn frames() -> Vec<(String, Vec<u8>, usize, usize)> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/real-rgbd/color");
    let mut frames = Vec::new();
    for i in 1..=5 {
        let path = dir.join(format!("{i}.png"));
        match image::open(&path) {
            Ok(img) => {
                let rgb = img.to_rgb8();
                let (w, h) = (rgb.width() as usize, rgb.height() as usize);
                frames.push((format!("{i}.png"), rgb.into_raw(), w, h));
            }
            Err(e) => eprintln!("skipping {}: {e}", path.display()),
        }
    }
    frames
}

fn bench_slic(c: &mut Criterion) {
    let frames = frames();
    if frames.is_empty() {
        eprintln!("no frames under data/real-rgbd/color: nothing to bench");
        return;
    }
    let params = SlicParams::default();
    let mut group = c.benchmark_group("slic_480x640");
    group.sample_size(30);
    for (name, rgb, w, h) in &frames {
        group.bench_function(name.as_str(), |b| b.iter(|| slic(black_box(rgb), *w, *h, &params).unwrap()));
    }
    group.finish();
}

criterion_group!(benches, bench_slic);
criterion_main!(benches);
