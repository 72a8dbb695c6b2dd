//! Pretraining on the source style: the network learns background and foreground on source
//! frames it has not seen, and does worse on the deployment styles (garage, construction,
//! office) than on source: the domain shift the paper starts from.
//!
//! Small: 96x128 images, one source building (one drive to train on, another held out) and one
//! short drive per target style. Run with `--nocapture` to see the figures.

use std::sync::OnceLock;
use std::time::Instant;

use planloc_data::{Dataset, ReadOptions, class_pixels, constant_predictor_miou, read_dataset};
use planloc_model::{FastScnnConfig, TrainConfig, cpu_device, evaluate_regions, no_extra_loss, train};
use planloc_sim::Style;

const HEIGHT: usize = 96;
const WIDTH: usize = 128;

struct Figures {
    /// mIoU of the pretrained model on held-out source frames, and of the best constant predictor there.
    source_miou: f64,
    source_constant_miou: f64,
    /// (style, mIoU) for garage, construction, office.
    targets: Vec<(Style, f64)>,
}

fn simulate(style: Style, seed: u64, trajectories: usize, frames: usize, dir: &std::path::Path) {
    let mut config = planloc_sim::SimConfig {
        style,
        seed,
        trajectories,
        frames,
        image_height: HEIGHT as u32,
        image_width: WIDTH as u32,
        realism: planloc_sim::Realism::Easy,
        ..planloc_sim::SimConfig::default()
    };
    config.lidar.steps_per_revolution = 90;
    config.lidar.rings = 4;
    planloc_sim::simulate(&config, dir, &|_, _| {}).expect("simulate");
}

fn read(path: &std::path::Path) -> Dataset {
    read_dataset(path, &ReadOptions { size: Some((HEIGHT, WIDTH)), ..ReadOptions::default() }).expect("read dataset")
}

fn miou(model: &planloc_model::FastScnn, dataset: &Dataset) -> f64 {
    let samples: Vec<_> = dataset.samples().collect();
    evaluate_regions(model, &samples, &[], 10).unwrap().full.miou().unwrap()
}

/// Simulates, pretrains and evaluates once for all tests of this file.
fn figures() -> &'static Figures {
    static FIGURES: OnceLock<Figures> = OnceLock::new();
    FIGURES.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let start = Instant::now();
        let source_dir = dir.path().join("source");
        simulate(Style::Source, 1, 2, 30, &source_dir);
        let targets: Vec<(Style, Dataset)> = [Style::Garage, Style::Construction, Style::Office]
            .into_iter()
            .map(|style| {
                let out = dir.path().join(style.name());
                simulate(style, 1, 1, 10, &out);
                (style, read(&out))
            })
            .collect();
        let train_set = read(&source_dir.join("drive-0"));
        let held_out = read(&source_dir.join("drive-1"));
        let simulated_secs = start.elapsed().as_secs_f64();

        // `planloc train --size 96x128 --epochs 10 --lr 3e-3` (seed 0): a higher rate and fewer
        // epochs than the paper's, for a test.
        let model = FastScnnConfig::new().with_input_height(HEIGHT).with_input_width(WIDTH).init(&cpu_device());
        let config = TrainConfig::new().with_learning_rate(3e-3).with_max_epochs(10);
        let samples: Vec<_> = train_set.samples().collect();
        let start = Instant::now();
        let (model, report) = train(model, &samples, &config, &no_extra_loss, &mut |e| {
            let (val_loss, val_miou) = (e.val_loss.unwrap_or(f64::NAN), e.val_miou.unwrap_or(f64::NAN));
            println!("epoch {}: loss {:.4}, val loss {val_loss:.4}, val mIoU {val_miou:.3}", e.epoch, e.train_loss);
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
        let trained_secs = start.elapsed().as_secs_f64();

        let figures = Figures {
            source_miou: miou(&model, &held_out),
            source_constant_miou: constant_predictor_miou(class_pixels(&held_out.frames)).unwrap(),
            targets: targets.iter().map(|(style, d)| (*style, miou(&model, d))).collect(),
        };
        println!(
            "pretrained on {} source frames at {HEIGHT}x{WIDTH} ({} epochs, best {}, {trained_secs:.0} s; sim {simulated_secs:.0} s)",
            samples.len(),
            report.epochs,
            report.best_epoch
        );
        println!(
            "held-out source ({} frames): mIoU {:.3} (constant predictor {:.3})",
            held_out.frames.len(),
            figures.source_miou,
            figures.source_constant_miou
        );
        for (style, m) in &figures.targets {
            println!("{style}: mIoU {m:.3}");
        }
        figures
    })
}

#[test]
fn pretraining_on_source_beats_chance_clearly_on_held_out_source_frames() {
    let f = figures();
    // The constant predictor scores at most 0.5; a coin flip about 0.33.
    assert!(
        f.source_miou > 0.6 && f.source_miou > f.source_constant_miou + 0.15,
        "held-out source mIoU {:.3}, constant predictor {:.3}",
        f.source_miou,
        f.source_constant_miou
    );
}

#[test]
fn the_pretrained_model_does_worse_on_garage_construction_and_office_than_on_source() {
    let f = figures();
    for (style, miou) in &f.targets {
        assert!(*miou < f.source_miou, "{style}: mIoU {miou:.3}, held-out source {:.3}", f.source_miou);
    }
}
