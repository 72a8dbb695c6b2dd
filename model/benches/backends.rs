//! CPU backends side by side on the full network: a forward pass of three camera images and one
//! training step (forward, backward, Adam) on the same three, at 256x320 and 480x640.
//!
//! ```sh
//! cargo bench -p planloc-model --bench backends                     # flex
//! cargo bench -p planloc-model --bench backends --features ndarray  # flex and ndarray
//! PLANLOC_BENCH_SIZES=480x640 PLANLOC_BENCH_REPS=3 cargo bench ...   # other sizes, repetitions
//! ```
//!
//! Prints the median and the fastest of the repetitions (after one warm-up run), per backend.

use std::time::{Duration, Instant};

use burn::tensor::Device;
use planloc_model::{FastScnnConfig, Module, Sample, adam, make_batch, no_extra_loss, train_step};

fn backends() -> Vec<(&'static str, Device)> {
    #[allow(unused_mut)]
    let mut list = vec![("flex", Device::flex())];
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)] // burn deprecates NdArray in favour of flex; this is the comparison.
    list.push(("ndarray", Device::ndarray()));
    list
}

fn sizes() -> Vec<(usize, usize)> {
    let spec = std::env::var("PLANLOC_BENCH_SIZES").unwrap_or_else(|_| "256x320,480x640".into());
    spec.split(',')
        .filter_map(|s| {
            let (h, w) = s.trim().split_once('x')?;
            Some((h.parse().ok()?, w.parse().ok()?))
        })
        .collect()
}

fn frames(height: usize, width: usize) -> Vec<Sample> {
    (0..3u32)
        .map(|n| Sample {
            rgb: (0..height * width * 3).map(|i| ((i as u32 * 31 + n * 97) % 251) as u8).collect(),
            labels: (0..height * width).map(|i| if (i / width) * 2 < height { 0 } else { 1 }).collect(),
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

fn main() {
    let reps: usize = std::env::var("PLANLOC_BENCH_REPS").ok().and_then(|r| r.parse().ok()).unwrap_or(5).max(1);
    println!("backend  size     what                      median      fastest   (3 images, {reps} reps)");
    for (height, width) in sizes() {
        let samples = frames(height, width);
        for (name, device) in backends() {
            let model = FastScnnConfig::new().init(&device);
            let batch = make_batch(&samples, None, &device).expect("valid frames");
            let (median, fastest) = timed(reps, || {
                let logits = model.forward(batch.images.clone());
                let _ = logits.into_data();
            });
            println!("{name:8} {height}x{width:<4} forward                   {median:>9.3?} {fastest:>9.3?}");

            // A backend may lack an operation's backward pass (ndarray: bilinear interpolation).
            let quiet = std::panic::take_hook();
            std::panic::set_hook(Box::new(|_| {}));
            let timing = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let mut training = Some(model.clone().train());
                let mut optimizer = adam();
                timed(reps, || {
                    let (next, outcome) =
                        train_step(training.take().unwrap(), &mut optimizer, &batch, 1e-4, &no_extra_loss);
                    assert!(outcome.cross_entropy.is_finite());
                    training = Some(next);
                })
            }));
            std::panic::set_hook(quiet);
            match timing {
                Ok((median, fastest)) => {
                    println!("{name:8} {height}x{width:<4} train step (fwd+bwd+Adam) {median:>9.3?} {fastest:>9.3?}")
                }
                Err(_) => println!(
                    "{name:8} {height}x{width:<4} train step (fwd+bwd+Adam) unsupported (the backend panicked)"
                ),
            }
        }
    }
}
