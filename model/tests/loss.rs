//! The loss ignores unlabelled pixels (label 255): their predictions change neither the loss
//! nor any gradient.

mod common;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Distribution, Gradients, TensorData};
use planloc_model::{
    FastScnn, FastScnnConfig, IGNORE_LABEL, Int, Tensor, cpu_autodiff_device, make_batch, masked_cross_entropy,
};

/// Labels [2, 8, 8]: a checker of classes, with a block of 255 and a few other non-class values.
fn labels_with_holes(ignore: u8) -> Vec<i64> {
    (0..2 * 64)
        .map(|i| {
            let (y, x) = ((i % 64) / 8, i % 8);
            if (2..5).contains(&y) && x < 6 { ignore as i64 } else { ((x + y) % 2) as i64 }
        })
        .collect()
}

fn ignored_mask(labels: &[i64]) -> Vec<bool> {
    labels.iter().map(|&l| !(0..2).contains(&l)).collect()
}

#[test]
fn predictions_at_ignored_pixels_change_neither_loss_nor_gradient() {
    let device = cpu_autodiff_device();
    let labels = labels_with_holes(IGNORE_LABEL);
    let ignored = ignored_mask(&labels);
    let base = common::values(Tensor::<4>::random([2, 2, 8, 8], Distribution::Normal(0.0, 2.0), &device));
    // Same logits, except wild values (huge, infinite, NaN) at every ignored pixel.
    let mut wild = base.clone();
    for (i, v) in wild.iter_mut().enumerate() {
        let (n, p) = (i / 128, i % 64);
        if ignored[n * 64 + p] {
            *v = [1e30, f32::INFINITY, f32::NAN, -7.0][i % 4];
        }
    }
    let run = |values: Vec<f32>| {
        let logits = Tensor::<4>::from_data(TensorData::new(values, [2, 2, 8, 8]), &device).require_grad();
        let labels = Tensor::<3, Int>::from_data(TensorData::new(labels.clone(), [2, 8, 8]), &device);
        let loss = masked_cross_entropy(logits.clone(), labels);
        let grads = loss.backward();
        (common::values(loss), common::values(logits.grad(&grads).unwrap()))
    };
    let (loss_a, grad_a) = run(base);
    let (loss_b, grad_b) = run(wild);
    assert!(loss_a[0].is_finite() && loss_a[0] > 0.0);
    assert_eq!(loss_a, loss_b, "the loss must not see ignored pixels");
    assert_eq!(grad_a, grad_b, "nor must its gradient");
    for (i, g) in grad_a.iter().enumerate() {
        let (n, p) = (i / 128, i % 64);
        if ignored[n * 64 + p] {
            assert_eq!(*g, 0.0, "an ignored pixel gets no gradient");
        }
    }
}

#[test]
fn every_label_outside_the_classes_is_ignored_alike() {
    let device = cpu_autodiff_device();
    let logits = Tensor::<4>::random([2, 2, 8, 8], Distribution::Normal(0.0, 1.0), &device);
    let loss = |ignore: u8| {
        let labels = Tensor::<3, Int>::from_data(TensorData::new(labels_with_holes(ignore), [2, 8, 8]), &device);
        common::values(masked_cross_entropy(logits.clone(), labels))
    };
    assert_eq!(loss(IGNORE_LABEL), loss(2));
    assert_eq!(loss(IGNORE_LABEL), loss(254));
}

#[test]
fn the_loss_is_the_mean_over_labelled_pixels() {
    let device = cpu_autodiff_device();
    // One image, 1x3 pixels, logits (0, ln 3) -> p(class 1) = 3/4.
    let l3 = 3f32.ln();
    let logits = Tensor::<4>::from_data(TensorData::new(vec![0.0, 0.0, 0.0, l3, l3, l3], [1, 2, 1, 3]), &device);
    let labels = Tensor::<3, Int>::from_data(TensorData::new(vec![1i64, 0, 255], [1, 1, 3]), &device);
    let loss = common::values(masked_cross_entropy(logits, labels))[0];
    let expected = (-(0.75f32).ln() - (0.25f32).ln()) / 2.0;
    assert!((loss - expected).abs() < 1e-6, "{loss} vs {expected}");
}

#[test]
fn no_labelled_pixel_gives_zero_loss_and_zero_gradient_not_nan() {
    let device = cpu_autodiff_device();
    let logits = Tensor::<4>::random([1, 2, 4, 4], Distribution::Normal(0.0, 1.0), &device).require_grad();
    let labels = Tensor::<3, Int>::full([1, 4, 4], 255, &device);
    let loss = masked_cross_entropy(logits.clone(), labels);
    let grads = loss.backward();
    assert_eq!(common::values(loss), vec![0.0]);
    assert!(common::values(logits.grad(&grads).unwrap()).iter().all(|&g| g == 0.0));
}

/// Every parameter's gradient, in module order.
struct CollectGrads<'a> {
    grads: &'a Gradients,
    out: Vec<Vec<f32>>,
}

impl ModuleVisitor for CollectGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let grad = param.val().grad(self.grads).expect("every parameter is trained");
        self.out.push(common::values(grad));
    }
}

#[test]
fn the_network_gets_identical_gradients_when_its_predictions_at_ignored_pixels_differ() {
    let device = cpu_autodiff_device();
    let model: FastScnn = FastScnnConfig::new().with_seed(5).init(&device).train();
    let mut frames = common::synthetic_frames(2, 64, 64);
    // Leave a large block unlabelled as well as the top rows.
    for frame in &mut frames {
        for y in 20..40 {
            frame.labels[y * 64..y * 64 + 30].fill(IGNORE_LABEL);
        }
    }
    let batch = make_batch(&frames, None, &device).unwrap();
    let ignored: Vec<f32> =
        frames.iter().flat_map(|f| f.labels.iter().map(|&l| if l >= 2 { 1.0 } else { 0.0 })).collect();
    let ignored = Tensor::<3>::from_data(TensorData::new(ignored, [2, 64, 64]), &device);
    let shift = Tensor::<4>::random([2, 2, 64, 64], Distribution::Normal(0.0, 5.0), &device);
    let run = |perturb: bool| {
        let mut logits = model.forward(batch.images.clone());
        if perturb {
            // Changes the predictions at ignored pixels only.
            logits = logits + shift.clone() * ignored.clone().unsqueeze_dim::<4>(1);
        }
        let loss = masked_cross_entropy(logits, batch.labels.clone());
        let grads = loss.backward();
        let mut collect = CollectGrads { grads: &grads, out: Vec::new() };
        model.visit(&mut collect);
        (common::values(loss), collect.out)
    };
    let (loss_a, grads_a) = run(false);
    let (loss_b, grads_b) = run(true);
    assert_eq!(loss_a, loss_b);
    assert_eq!(grads_a.len(), grads_b.len());
    assert!(grads_a.iter().flatten().any(|&g| g != 0.0), "the labelled pixels do train the network");
    assert!(grads_a == grads_b, "parameter gradients differ when only ignored predictions changed");
}
