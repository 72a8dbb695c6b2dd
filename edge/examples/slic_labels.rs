//! SLIC superpixels of one image, written as a raw label map for `ops/bench/slic_skimage.py`.
//!
//! ```sh
//! cargo run --release -p planloc-edge --example slic_labels -- IN.png OUT.u32 [--runs N]
//! ```
//!
//! Writes one little-endian u32 a pixel, row-major, and prints one JSON line:
//! `{"width":640,"height":480,"count":288,"median_ms":21.6,"runs":20}`; `median_ms` is the median
//! of `N` (default 20) timed runs in this process after one untimed warm-up, paper parameters.

use planloc_edge::slic::{SlicParams, slic};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: slic_labels IN.png OUT.u32 [--runs N]";
    let (input, output, runs) = match args.as_slice() {
        [i, o] => (i, o, 20),
        [i, o, flag, n] if flag == "--runs" => match n.parse::<usize>() {
            Ok(n) if n > 0 => (i, o, n),
            _ => exit(2, &format!("--runs {n}: give a whole number above 0")),
        },
        _ => exit(2, usage),
    };
    let img = image::open(input).unwrap_or_else(|e| exit(1, &format!("reading {input}: {e}"))).to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let rgb = img.into_raw();
    let params = SlicParams::default();
    let run = || slic(&rgb, w, h, &params).unwrap_or_else(|e| exit(1, &format!("{input}: {e}")));
    let sp = run();
    let mut ms: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(run());
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    let bytes: Vec<u8> = sp.labels.iter().flat_map(|l| l.to_le_bytes()).collect();
    std::fs::write(output, bytes).unwrap_or_else(|e| exit(1, &format!("writing {output}: {e}")));
    println!(
        "{{\"width\":{w},\"height\":{h},\"count\":{},\"median_ms\":{:.3},\"runs\":{runs}}}",
        sp.count,
        ms[runs / 2]
    );
}

fn exit(code: i32, message: &str) -> ! {
    eprintln!("slic_labels: {message}");
    std::process::exit(code)
}
