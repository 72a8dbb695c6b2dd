//! The loss terms the regularising strategies add to the cross-entropy (paper appendix, "Details
//! on the Continual-Learning Ablation Study"), each a function of one training step's
//! [`StepContext`]:
//!
//! - **output distillation**: `lambda * KL(y0 || y)`, the teacher's (the model before this
//!   stage) softmax against the student's, averaged over the batch's labelled pixels. The paper
//!   writes the cross-entropy `-sum y0 log y`; the KL divergence differs from it by the teacher's
//!   entropy, a constant, so the gradients are the same, and it is 0 when the student equals the
//!   teacher.
//! - **feature distillation**: `lambda * mean((l0 - l)^2)` over the features before the
//!   classifier (`[N, 128, H/8, W/8]`), the mean squared error the paper's code uses.
//! - **EWC**: `lambda / 2 * sum_i F_i (theta_i - theta*_i)^2` (Kirkpatrick et al. 2017; the paper's
//!   appendix writes it without the 1/2, i.e. its lambda is twice ours), with `theta*` the
//!   weights before this stage and `F` the diagonal of the empirical Fisher information: the
//!   squared gradient of each frame's log-likelihood (the mean over its labelled pixels, as the
//!   training loss, so lambda does not depend on the image size), averaged over frames of the
//!   previous tasks.
//!
//! The teacher runs on the model's inner (non-autodiff) device: its outputs are constants.

use planloc_model::burn::module::{Module, ModuleVisitor, Param};
use planloc_model::burn::optim::GradientsParams;
use planloc_model::burn::tensor::activation::log_softmax;
use planloc_model::{FastScnn, Int, ModelError, Sample, StepContext, Tensor, make_batch, masked_cross_entropy};

/// The extra loss term of a strategy, or none.
#[derive(Debug)]
pub enum Regulariser {
    None,
    OutputDistillation { teacher: FastScnn, lambda: f64 },
    FeatureDistillation { teacher: FastScnn, lambda: f64 },
    Ewc(Ewc),
}

impl Regulariser {
    /// The term for one step (`None`: nothing to add).
    pub fn term(&self, ctx: &StepContext<'_>) -> Option<Tensor<1>> {
        match self {
            Regulariser::None => None,
            Regulariser::OutputDistillation { teacher, lambda } => output_distillation(teacher, *lambda, ctx),
            Regulariser::FeatureDistillation { teacher, lambda } => Some(feature_distillation(teacher, *lambda, ctx)),
            Regulariser::Ewc(ewc) => ewc.penalty(ctx.model),
        }
    }
}

/// Pixels with a label (`0 <= label < classes`).
fn labelled(labels: Tensor<3, Int>, classes: usize) -> planloc_model::Tensor<3, planloc_model::burn::tensor::Bool> {
    labels.clone().lower_elem(classes as i64).bool_and(labels.greater_equal_elem(0))
}

/// `lambda * KL(teacher || student)` per labelled pixel, averaged; `None` without labelled pixels.
pub fn output_distillation(teacher: &FastScnn, lambda: f64, ctx: &StepContext<'_>) -> Option<Tensor<1>> {
    let teacher_logits = teacher.forward(ctx.batch.images.clone().inner());
    let [n, classes, h, w] = teacher_logits.dims();
    let teacher_log_p = log_softmax(teacher_logits, 1);
    let teacher_p = teacher_log_p.clone().exp();
    let student_log_p = log_softmax(ctx.logits.clone(), 1);
    let kl: Tensor<3> = (teacher_p * (teacher_log_p - student_log_p)).sum_dim(1).reshape([n, h, w]);
    let mask = labelled(ctx.batch.labels.clone(), classes);
    let count = mask.clone().float().sum().into_scalar::<f32>();
    if count == 0.0 {
        return None;
    }
    let kl = kl.mask_fill(mask.bool_not(), 0.0);
    Some(kl.sum().mul_scalar(lambda / count as f64))
}

/// `lambda * mean((teacher features - student features)^2)`.
pub fn feature_distillation(teacher: &FastScnn, lambda: f64, ctx: &StepContext<'_>) -> Tensor<1> {
    let (_, teacher_features) = teacher.forward_with_features(ctx.batch.images.clone().inner());
    let diff = ctx.features.clone() - teacher_features;
    (diff.clone() * diff).mean().mul_scalar(lambda)
}

/// One parameter's anchor: its value before the stage and its Fisher diagonal, flattened.
#[derive(Debug)]
struct Anchor {
    theta_star: Tensor<1>,
    fisher: Tensor<1>,
}

/// Elastic weight consolidation: the weights before this stage and how much each mattered.
#[derive(Debug)]
pub struct Ewc {
    lambda: f64,
    /// In the model's parameter visiting order.
    anchors: Vec<Anchor>,
    frames: usize,
}

/// Collects every float parameter, flattened, in visiting order.
struct Flatten(Vec<Tensor<1>>);

impl ModuleVisitor for Flatten {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.val().flatten(0, D - 1));
    }
}

/// Adds each parameter's squared gradient to its sum.
struct SquaredGrads<'a> {
    grads: &'a GradientsParams,
    sums: &'a mut [Tensor<1>],
    next: usize,
}

impl ModuleVisitor for SquaredGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(grad) = self.grads.get::<D>(param.id) {
            let grad: Tensor<1> = grad.flatten(0, D - 1);
            self.sums[self.next] = self.sums[self.next].clone() + grad.clone() * grad;
        }
        self.next += 1;
    }
}

/// Sums `F (theta - theta*)^2` over the parameters of the model being trained.
struct Penalty<'a> {
    anchors: &'a [Anchor],
    next: usize,
    sum: Option<Tensor<1>>,
}

impl ModuleVisitor for Penalty<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let Some(anchor) = self.anchors.get(self.next) else {
            return;
        };
        self.next += 1;
        let theta: Tensor<1> = param.val().flatten(0, D - 1);
        if theta.dims() != anchor.theta_star.dims() {
            return;
        }
        let diff = theta - anchor.theta_star.clone();
        let term = (diff.clone() * diff * anchor.fisher.clone()).sum();
        self.sum = Some(match self.sum.take() {
            Some(sum) => sum + term,
            None => term,
        });
    }
}

impl Ewc {
    /// Anchors at `model`'s weights with the Fisher diagonal estimated on `frames` (frames of
    /// the previous tasks, one gradient each). Frames without a labelled pixel are skipped.
    pub fn estimate(model: &FastScnn, frames: &[&Sample], lambda: f64) -> Result<Self, ModelError> {
        let mut flat = Flatten(Vec::new());
        model.valid().visit(&mut flat);
        let theta_star = flat.0;
        let mut sums: Vec<Tensor<1>> = theta_star.iter().map(|t| t.zeros_like()).collect();
        let training = model.clone().train();
        let device = training.device();
        let mut used = 0;
        for frame in frames {
            if !frame.labels.iter().any(|&l| (l as usize) < model.num_classes()) {
                continue;
            }
            let batch = make_batch(&[*frame], None, &device)?;
            let loss = masked_cross_entropy(training.forward(batch.images), batch.labels);
            let grads = GradientsParams::from_grads(loss.backward(), &training);
            training.visit(&mut SquaredGrads { grads: &grads, sums: &mut sums, next: 0 });
            used += 1;
        }
        let scale = 1.0 / used.max(1) as f64;
        let anchors = theta_star
            .into_iter()
            .zip(sums)
            .map(|(theta_star, sum)| Anchor { theta_star, fisher: sum.mul_scalar(scale) })
            .collect();
        Ok(Ewc { lambda, anchors, frames: used })
    }

    /// `lambda / 2 * sum F (theta - theta*)^2` for `model`, tracked for gradients when `model`
    /// is in training mode.
    pub fn penalty(&self, model: &FastScnn) -> Option<Tensor<1>> {
        let mut penalty = Penalty { anchors: &self.anchors, next: 0, sum: None };
        model.visit(&mut penalty);
        penalty.sum.map(|sum| sum.mul_scalar(self.lambda / 2.0))
    }

    /// Frames the Fisher information was estimated on.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Sum of the Fisher diagonal (a scale for reports).
    pub fn fisher_total(&self) -> f64 {
        self.anchors.iter().map(|a| a.fisher.clone().sum().into_scalar::<f32>() as f64).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{samples, tiny_model};
    use planloc_model::{Batch, adam, cpu_autodiff_device, no_extra_loss, train_step};

    fn batch() -> Batch {
        make_batch(&samples(2, 50, 32), None, &cpu_autodiff_device()).unwrap()
    }

    /// A model moved away from `tiny_model(1)` by a few large Adam steps.
    fn moved_model() -> FastScnn {
        let mut model = tiny_model(1);
        let mut optimizer = adam();
        let b = make_batch(&samples(2, 7, 32), None, &cpu_autodiff_device()).unwrap();
        for _ in 0..2 {
            model = train_step(model, &mut optimizer, &b, 1e-2, &no_extra_loss).0;
        }
        model.valid()
    }

    /// The term and whether it sends a non-zero gradient to the student's first convolution.
    fn term_and_gradient(student: &FastScnn, term: &dyn Fn(&StepContext<'_>) -> Option<Tensor<1>>) -> (f64, f64) {
        let student = student.clone().train();
        let batch = batch();
        let (logits, features) = student.forward_with_features(batch.images.clone());
        let ctx = StepContext { model: &student, batch: &batch, logits: &logits, features: &features };
        let value = term(&ctx).expect("a term");
        let scalar = value.clone().into_scalar::<f32>() as f64;
        let grads = GradientsParams::from_grads(value.backward(), &student);
        let mut flat = Flatten(Vec::new());
        student.visit(&mut flat);
        let mut norm = 0.0;
        struct GradNorm<'a>(&'a GradientsParams, &'a mut f64);
        impl ModuleVisitor for GradNorm<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                if let Some(g) = self.0.get::<D>(param.id) {
                    *self.1 += (g.clone() * g).sum().into_scalar::<f32>() as f64;
                }
            }
        }
        student.visit(&mut GradNorm(&grads, &mut norm));
        (scalar, norm)
    }

    #[test]
    fn output_distillation_is_zero_against_itself_and_positive_with_gradient_against_an_older_model() {
        let teacher = tiny_model(1);
        let term = |ctx: &StepContext<'_>| output_distillation(&teacher, 1.0, ctx);
        let (same, _) = term_and_gradient(&teacher, &term);
        assert!(same.abs() < 1e-6, "KL of a model to itself is {same}");
        let (moved, grad) = term_and_gradient(&moved_model(), &term);
        assert!(moved > 1e-4, "KL to the teacher is {moved}");
        assert!(grad > 0.0, "no gradient reaches the student");
        let doubled = |ctx: &StepContext<'_>| output_distillation(&teacher, 2.0, ctx);
        let (twice, _) = term_and_gradient(&moved_model(), &doubled);
        assert!((twice - 2.0 * moved).abs() < 1e-5 * moved.max(1.0), "lambda scales the term");
    }

    #[test]
    fn feature_distillation_is_zero_against_itself_and_positive_with_gradient_against_an_older_model() {
        let teacher = tiny_model(1);
        let term = |ctx: &StepContext<'_>| Some(feature_distillation(&teacher, 1.0, ctx));
        let (same, _) = term_and_gradient(&teacher, &term);
        assert!(same.abs() < 1e-9, "feature distance of a model to itself is {same}");
        let (moved, grad) = term_and_gradient(&moved_model(), &term);
        assert!(moved > 1e-6 && grad > 0.0, "term {moved}, gradient {grad}");
    }

    #[test]
    fn ewc_is_zero_at_the_anchor_and_positive_with_gradient_away_from_it() {
        let anchor_model = tiny_model(1);
        let frames = samples(3, 20, 32);
        let refs: Vec<&Sample> = frames.iter().collect();
        let ewc = Ewc::estimate(&anchor_model, &refs, 100.0).unwrap();
        assert_eq!(ewc.frames(), 3);
        assert!(ewc.fisher_total() > 0.0, "the Fisher information must not vanish");
        let at_anchor = ewc.penalty(&anchor_model).unwrap().into_scalar::<f32>();
        assert_eq!(at_anchor, 0.0);
        let term = |ctx: &StepContext<'_>| ewc.penalty(ctx.model);
        let (away, grad) = term_and_gradient(&moved_model(), &term);
        assert!(away > 0.0 && grad > 0.0, "penalty {away}, gradient {grad}");
    }

    #[test]
    fn the_ewc_penalty_is_half_lambda_times_the_fisher_weighted_squared_distance() {
        let anchor_model = tiny_model(1);
        let frames = samples(2, 20, 32);
        let refs: Vec<&Sample> = frames.iter().collect();
        let one = Ewc::estimate(&anchor_model, &refs, 1.0).unwrap();
        let hundred = Ewc::estimate(&anchor_model, &refs, 100.0).unwrap();
        let moved = moved_model();
        let p1 = one.penalty(&moved).unwrap().into_scalar::<f32>() as f64;
        let p100 = hundred.penalty(&moved).unwrap().into_scalar::<f32>() as f64;
        assert!(p1 > 0.0 && (p100 / p1 - 100.0).abs() < 1e-3, "{p1} {p100}");
        // By hand for the first parameter: sum F (theta - theta*)^2 / 2.
        let mut before = Flatten(Vec::new());
        anchor_model.visit(&mut before);
        let mut after = Flatten(Vec::new());
        moved.visit(&mut after);
        let manual: f64 = (0..before.0.len())
            .map(|i| {
                let d = after.0[i].clone() - before.0[i].clone();
                (d.clone() * d * one.anchors[i].fisher.clone()).sum().into_scalar::<f32>() as f64
            })
            .sum::<f64>()
            / 2.0;
        assert!((manual - p1).abs() <= 1e-4 * p1.max(1e-12), "manual {manual} vs {p1}");
    }
}
