//! Training: the network learns synthetic frames, and a seeded run repeats exactly.

mod common;

use std::ops::ControlFlow;
use std::time::Instant;

use planloc_model::{
    EpochStats, FastScnn, FastScnnConfig, StopReason, TrainConfig, cpu_device, evaluate, holdout_split, no_extra_loss,
    segment, train,
};

fn small_model(seed: u64) -> FastScnn {
    FastScnnConfig::new().with_seed(seed).with_input_height(64).with_input_width(64).init(&cpu_device())
}

#[test]
fn four_synthetic_frames_are_learned_to_a_miou_above_0_9() {
    let frames = common::synthetic_frames(4, 64, 64);
    let untrained = evaluate(&small_model(1), &frames, 4).unwrap().iou.miou().unwrap();
    let config = TrainConfig::new()
        .with_batch_size(4)
        .with_learning_rate(1e-2)
        .with_max_epochs(80)
        .with_early_stopping_patience(80)
        .with_plateau_patience(80)
        .with_validation_fraction(0.0)
        .with_flip(false)
        .with_brightness_jitter(0.0)
        .with_hue_jitter(0.0);
    let start = Instant::now();
    // One step per epoch; stop once the fit is good.
    let mut progress = |stats: &EpochStats| {
        if stats.train_loss < 0.15 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    };
    let (model, report) = train(small_model(1), &frames, &config, &no_extra_loss, &mut progress).unwrap();
    let evaluation = evaluate(&model, &frames, 4).unwrap();
    let miou = evaluation.iou.miou().unwrap();
    println!(
        "untrained mIoU {untrained:.3}; {} steps in {:.1} s; loss {:.4}, mIoU {miou:.4}",
        report.epochs,
        start.elapsed().as_secs_f64(),
        evaluation.loss
    );
    assert!(untrained < 0.75, "the untrained network must not already know the frames (mIoU {untrained})");
    assert!(miou > 0.9, "mIoU {miou} after {} steps", report.epochs);

    // segment() agrees with the evaluation's predictions on the same frames.
    let images: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_slice()).collect();
    let mut iou = planloc_model::IouAccumulator::new(2);
    for (mask, frame) in segment(&model, &images, 64, 64).unwrap().iter().zip(&frames) {
        iou.update(mask, &frame.labels, None);
    }
    assert_eq!(iou, evaluation.iou);
}

fn short_run(seed: u64) -> (Vec<EpochStats>, Vec<f32>) {
    let frames = common::synthetic_frames(5, 64, 64);
    let config = TrainConfig::new()
        .with_batch_size(2)
        .with_learning_rate(1e-3)
        .with_max_epochs(3)
        .with_validation_fraction(0.2)
        .with_seed(seed);
    let (model, report) =
        train(small_model(2), &frames, &config, &no_extra_loss, &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((report.train_frames, report.val_frames), (4, 1));
    let batch = planloc_model::make_batch(&frames, None, &cpu_device()).unwrap();
    (report.history, common::values(model.forward(batch.images)))
}

#[test]
fn the_same_seed_gives_the_same_run_bit_for_bit_and_another_seed_another() {
    let (history_a, out_a) = short_run(7);
    let (history_b, out_b) = short_run(7);
    assert_eq!(history_a, history_b, "losses, learning rates and improvements must repeat exactly");
    assert!(out_a == out_b, "the trained weights must repeat exactly");
    let (history_c, _) = short_run(8);
    assert_ne!(history_a[0].train_loss, history_c[0].train_loss, "the seed drives split, order and augmentation");
}

#[test]
fn early_stopping_returns_the_best_epochs_weights_and_the_plateau_rule_lowers_the_rate() {
    // The held-out frame has its labels inverted: the better the network fits the training
    // frames, the worse its validation loss, so the run stops `patience` epochs after its best.
    let mut frames = common::synthetic_frames(4, 64, 64);
    let config = TrainConfig::new()
        .with_batch_size(3)
        .with_learning_rate(2e-3)
        .with_max_epochs(15)
        .with_early_stopping_patience(2)
        .with_plateau_patience(1)
        .with_plateau_factor(0.5)
        .with_validation_fraction(0.25)
        .with_seed(3);
    let (train_idx, val_idx) = holdout_split(4, 0.25, 3);
    assert_eq!((train_idx.len(), val_idx.len()), (3, 1));
    for label in &mut frames[val_idx[0]].labels {
        if *label < 2 {
            *label = 1 - *label;
        }
    }
    let (model, report) =
        train(small_model(3), &frames, &config, &no_extra_loss, &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(report.stop, StopReason::EarlyStopping, "{report:#?}");
    assert_eq!(report.epochs, report.best_epoch + 2);
    let best = &report.history[report.best_epoch - 1];
    assert!(best.improved);
    assert_eq!(Some(report.best_val_loss), best.val_loss);
    assert!(report.history.iter().all(|e| e.val_loss.unwrap() >= report.best_val_loss));
    for pair in report.history.windows(2) {
        let expected = if pair[0].improved { pair[0].learning_rate } else { pair[0].learning_rate * 0.5 };
        assert_eq!(pair[1].learning_rate, expected, "{report:#?}");
    }
    // The returned weights are the best epoch's, not the last one's.
    let val_loss = evaluate(&model, &[&frames[val_idx[0]]], 3).unwrap().loss;
    assert_eq!(val_loss, report.best_val_loss);
}

#[test]
fn the_progress_callback_can_stop_training() {
    let frames = common::synthetic_frames(2, 64, 64);
    let config = TrainConfig::new().with_max_epochs(50).with_validation_fraction(0.0);
    let (_, report) = train(small_model(4), &frames, &config, &no_extra_loss, &mut |_| ControlFlow::Break(())).unwrap();
    assert_eq!((report.epochs, report.stop), (1, StopReason::Cancelled));
}

#[test]
fn an_extra_loss_term_is_added_and_reported() {
    use planloc_model::{StepContext, Tensor, adam, make_batch, train_step};
    let frames = common::synthetic_frames(2, 64, 64);
    let device = cpu_device();
    let batch = make_batch(&frames, None, &device).unwrap();
    // A feature-magnitude penalty, the shape a distillation term takes.
    let penalty =
        |ctx: &StepContext<'_>| -> Option<Tensor<1>> { Some(ctx.features.clone().powf_scalar(2.0).mean() * 0.1) };
    let mut optimizer = adam();
    let (_, outcome) = train_step(small_model(5), &mut optimizer, &batch, 1e-4, &penalty);
    let extra = outcome.extra.expect("the hook returned a term");
    assert!(extra > 0.0 && outcome.total() > outcome.cross_entropy);
    assert_eq!(
        outcome.labelled_pixels as usize,
        frames.iter().map(|f| f.labels.iter().filter(|&&l| l < 2).count()).sum::<usize>()
    );
}

#[test]
fn bad_samples_are_refused_with_a_clear_error() {
    let mut frames = common::synthetic_frames(2, 64, 64);
    frames[1].labels.pop();
    let err = train(small_model(6), &frames, &TrainConfig::new(), &no_extra_loss, &mut |_| ControlFlow::Continue(()))
        .unwrap_err();
    assert!(err.to_string().contains("training sample 1"), "{err}");
    let none: Vec<planloc_model::Sample> = Vec::new();
    assert!(
        train(small_model(6), &none, &TrainConfig::new(), &no_extra_loss, &mut |_| ControlFlow::Continue(())).is_err()
    );
}
