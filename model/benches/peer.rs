//! The cases `ops/bench/fastscnn_torch.py` runs in PyTorch: a forward pass of three camera
//! images and one training step (forward, masked cross-entropy, backward, Adam) at batch 10,
//! at 480x640 and at the test size 96x128. Same inputs as the script.
//!
//! ```sh
//! cargo bench -p planloc-model --bench peer           # one JSON line per case
//! PLANLOC_BENCH_REPS=5 PLANLOC_BENCH_SIZES=96x128 cargo bench -p planloc-model --bench peer
//! ```
//!
//! Each case: one warm-up run, then the median and fastest of the repetitions.

use std::time::{Duration, Instant};

use planloc_model::{FastScnnConfig, Module, Sample, adam, cpu_device, make_batch, no_extra_loss, train_step};

/// RGB `(i * 31 + n * 97) % 251`, labels 0 on the top half and 1 below (the script's inputs).
fn frames(count: usize, height: usize, width: usize) -> Vec<Sample> {
    (0..count)
        .map(|n| Sample {
            rgb: (0..height * width * 3).map(|i| ((i * 31 + n * 97) % 251) as u8).collect(),
            labels: (0..height * width).map(|i| u8::from((i / width) * 2 >= height)).collect(),
            height,
            width,
        })
        .collect()
}

fn timed(reps: usize, mut f: impl FnMut()) -> (Duration, Duration) {
    f();
    let mut times: Vec<Duration> = (0..reps)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed()
        })
        .collect();
    times.sort();
    (times[times.len() / 2], times[0])
}

fn report(
    case: &str,
    batch: usize,
    (height, width): (usize, usize),
    reps: usize,
    (median, fastest): (Duration, Duration),
) {
    println!(
        "{{\"peer\": \"planloc\", \"case\": \"{case}\", \"batch\": {batch}, \"height\": {height}, \"width\": {width}, \
         \"median_ms\": {:.1}, \"fastest_ms\": {:.1}, \"reps\": {reps}}}",
        median.as_secs_f64() * 1e3,
        fastest.as_secs_f64() * 1e3
    );
}

fn main() {
    planloc_model::retain_freed_memory();
    let reps: usize = std::env::var("PLANLOC_BENCH_REPS").ok().and_then(|r| r.parse().ok()).unwrap_or(3).max(1);
    let sizes = std::env::var("PLANLOC_BENCH_SIZES").unwrap_or_else(|_| "96x128,480x640".into());
    let device = cpu_device();
    for size in sizes.split(',') {
        let Some((h, w)) = size.trim().split_once('x').and_then(|(h, w)| Some((h.parse().ok()?, w.parse().ok()?)))
        else {
            panic!("PLANLOC_BENCH_SIZES: {size:?} is not HxW");
        };
        let model = FastScnnConfig::new().with_input_height(h).with_input_width(w).init(&device);
        let images = make_batch(&frames(3, h, w), None, &device).expect("valid frames").images;
        let forward = timed(reps, || {
            let _ = model.forward(images.clone()).into_data();
        });
        report("forward", 3, (h, w), reps, forward);

        let batch = make_batch(&frames(10, h, w), None, &device).expect("valid frames");
        let mut training = Some(model.clone().train());
        let mut optimizer = adam();
        let step = timed(reps, || {
            let (next, outcome) = train_step(training.take().unwrap(), &mut optimizer, &batch, 1e-4, &no_extra_loss);
            assert!(outcome.cross_entropy.is_finite());
            training = Some(next);
        });
        report("train_step", 10, (h, w), reps, step);
    }
}
