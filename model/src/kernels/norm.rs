//! Group normalisation (Wu and He 2018) over NCHW tensors, optionally followed by a ReLU, forward
//! and backward. Each (image, group) block is contiguous in memory and one task; burn composes
//! the same layer from about ten tensor operations, each a pass over the data.

use rayon::prelude::*;

use super::{dot, par_filled, squared_deviations, sum};

/// Shapes and settings of one group normalisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupNormShape {
    pub batch: usize,
    pub channels: usize,
    /// Pixels per channel plane (height x width).
    pub plane: usize,
    /// Groups of `channels / groups` consecutive channels share a mean and variance.
    pub groups: usize,
    pub epsilon: f64,
    /// Apply `max(0, y)` to the normalised output.
    pub relu: bool,
}

impl GroupNormShape {
    fn block_len(&self) -> usize {
        self.channels / self.groups * self.plane
    }

    fn check(&self, x: &[f32], gamma: &[f32], beta: &[f32]) {
        assert!(self.groups > 0 && self.channels.is_multiple_of(self.groups), "groups must divide channels: {self:?}");
        assert_eq!(x.len(), self.batch * self.channels * self.plane, "input length for {self:?}");
        assert_eq!(gamma.len(), self.channels, "gamma length");
        assert_eq!(beta.len(), self.channels, "beta length");
    }
}

/// Mean and `1 / sqrt(variance + epsilon)` of one block (sums in f64: blocks reach 400k values).
fn block_statistics(block: &[f32], epsilon: f64) -> (f32, f32) {
    if block.is_empty() {
        return (0.0, (1.0 / epsilon.sqrt()) as f32);
    }
    let count = block.len() as f64;
    let mean = (sum(block) / count) as f32;
    let variance = squared_deviations(block, mean) / count;
    (mean, (1.0 / (variance + epsilon).sqrt()) as f32)
}

/// `y = gamma * (x - mean) / sqrt(var + epsilon) + beta` per group, then ReLU if `shape.relu`.
pub fn group_norm_forward(x: &[f32], gamma: &[f32], beta: &[f32], shape: &GroupNormShape) -> Vec<f32> {
    shape.check(x, gamma, beta);
    let block_len = shape.block_len();
    if block_len == 0 {
        return vec![0.0; x.len()];
    }
    let per_group = shape.channels / shape.groups;
    par_filled(x.len(), block_len, |block, out| {
        let x = &x[block * block_len..(block + 1) * block_len];
        let (mean, inv_std) = block_statistics(x, shape.epsilon);
        let first_channel = (block % shape.groups) * per_group;
        for (i, (out, x)) in out.chunks_mut(shape.plane).zip(x.chunks(shape.plane)).enumerate() {
            let scale = gamma[first_channel + i] * inv_std;
            let shift = beta[first_channel + i] - mean * scale;
            let floor = if shape.relu { 0.0 } else { f32::NEG_INFINITY };
            for (o, &v) in out.iter_mut().zip(x) {
                o.write((v * scale + shift).max(floor));
            }
        }
    })
}

/// Gradients of [`group_norm_forward`].
#[derive(Clone, Debug, PartialEq)]
pub struct GroupNormGrads {
    pub x: Vec<f32>,
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
}

/// Gradients of [`group_norm_forward`] given the output gradient (the statistics are
/// recomputed from `x`, which is cheaper than keeping them).
pub fn group_norm_backward(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    grad_out: &[f32],
    shape: &GroupNormShape,
) -> GroupNormGrads {
    shape.check(x, gamma, beta);
    assert_eq!(grad_out.len(), x.len(), "output gradient length");
    let mut x_grad = vec![0.0f32; x.len()];
    let block_len = shape.block_len();
    let per_group = shape.channels / shape.groups;
    if block_len == 0 {
        return GroupNormGrads { x: x_grad, gamma: vec![0.0; shape.channels], beta: vec![0.0; shape.channels] };
    }
    // Per block: (sum of dy * x_hat, sum of dy) per channel, dy the gradient after the ReLU mask.
    let per_block: Vec<Vec<(f32, f32)>> = x_grad
        .par_chunks_mut(block_len)
        .zip(x.par_chunks(block_len).zip(grad_out.par_chunks(block_len)))
        .enumerate()
        .map(|(block, (x_grad, (x, grad_out)))| {
            let (mean, inv_std) = block_statistics(x, shape.epsilon);
            let first_channel = (block % shape.groups) * per_group;
            // dy with the ReLU mask applied, kept in x_grad until the last pass.
            let mut sums = Vec::with_capacity(per_group);
            for (i, ((dy, x), g)) in
                x_grad.chunks_mut(shape.plane).zip(x.chunks(shape.plane)).zip(grad_out.chunks(shape.plane)).enumerate()
            {
                let c = first_channel + i;
                let scale = gamma[c] * inv_std;
                let shift = beta[c] - mean * scale;
                if shape.relu {
                    for ((d, &v), &g) in dy.iter_mut().zip(x).zip(g) {
                        *d = if v * scale + shift > 0.0 { g } else { 0.0 };
                    }
                } else {
                    dy.copy_from_slice(g);
                }
                // sum dy (x - mean) = sum dy x - mean sum dy.
                let sum_dy = sum(dy);
                let sum_dy_xhat = (dot(dy, x) - mean as f64 * sum_dy) * inv_std as f64;
                sums.push((sum_dy_xhat as f32, sum_dy as f32));
            }
            // dx = inv_std * (gamma dy - mean(gamma dy) - x_hat mean(gamma dy x_hat)).
            let count = block_len as f64;
            let mean_gdy =
                sums.iter().enumerate().map(|(i, s)| (gamma[first_channel + i] * s.1) as f64).sum::<f64>() / count;
            let mean_gdy_xhat =
                sums.iter().enumerate().map(|(i, s)| (gamma[first_channel + i] * s.0) as f64).sum::<f64>() / count;
            let (mean_gdy, mean_gdy_xhat) = (mean_gdy as f32, mean_gdy_xhat as f32);
            for (i, (dx, x)) in x_grad.chunks_mut(shape.plane).zip(x.chunks(shape.plane)).enumerate() {
                let g = gamma[first_channel + i];
                for (d, &v) in dx.iter_mut().zip(x) {
                    let x_hat = (v - mean) * inv_std;
                    *d = inv_std * (g * *d - mean_gdy - x_hat * mean_gdy_xhat);
                }
            }
            sums
        })
        .collect();
    let mut gamma_grad = vec![0.0f32; shape.channels];
    let mut beta_grad = vec![0.0f32; shape.channels];
    for (block, sums) in per_block.iter().enumerate() {
        let first_channel = (block % shape.groups) * per_group;
        for (i, (dg, db)) in sums.iter().enumerate() {
            gamma_grad[first_channel + i] += dg;
            beta_grad[first_channel + i] += db;
        }
    }
    GroupNormGrads { x: x_grad, gamma: gamma_grad, beta: beta_grad }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(len: usize, seed: f32) -> Vec<f32> {
        (0..len).map(|i| ((i as f32 + seed) * 0.618).sin() * 2.0 + 0.3).collect()
    }

    fn shape(relu: bool) -> GroupNormShape {
        GroupNormShape { batch: 2, channels: 6, plane: 5, groups: 3, epsilon: 1e-3, relu }
    }

    /// Sum of `weights * forward(x)`, in f64, for finite differences.
    fn objective(x: &[f32], gamma: &[f32], beta: &[f32], weights: &[f32], s: &GroupNormShape) -> f64 {
        group_norm_forward(x, gamma, beta, s).iter().zip(weights).map(|(y, w)| (*y as f64) * (*w as f64)).sum()
    }

    #[test]
    fn groups_come_out_with_zero_mean_and_unit_variance_before_the_affine_map() {
        let s = shape(false);
        let x = values(60, 0.0);
        let y = group_norm_forward(&x, &[1.0; 6], &[0.0; 6], &s);
        for block in y.chunks(10) {
            let mean = block.iter().sum::<f32>() / 10.0;
            let var = block.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 10.0;
            assert!(mean.abs() < 1e-5 && (var - 1.0).abs() < 2e-3, "mean {mean} var {var}");
        }
        let gamma = values(6, 4.0);
        let beta = values(6, 5.0);
        let affine = group_norm_forward(&x, &gamma, &beta, &s);
        for (i, (a, n)) in affine.iter().zip(&y).enumerate() {
            let c = (i / 5) % 6;
            assert!((a - (n * gamma[c] + beta[c])).abs() < 1e-5);
        }
        let relu = group_norm_forward(&x, &gamma, &beta, &shape(true));
        for (r, a) in relu.iter().zip(&affine) {
            assert_eq!(*r, a.max(0.0));
        }
    }

    /// `values` with entry `i` moved by `+h` and by `-h`.
    fn nudged(values: &[f32], i: usize, h: f32) -> (Vec<f32>, Vec<f32>) {
        let (mut plus, mut minus) = (values.to_vec(), values.to_vec());
        plus[i] += h;
        minus[i] -= h;
        (plus, minus)
    }

    #[test]
    fn gradients_match_finite_differences() {
        for relu in [false, true] {
            let s = shape(relu);
            let x = values(60, 1.0);
            let gamma = values(6, 2.0);
            let beta = values(6, 3.0);
            let weights = values(60, 4.0);
            let grads = group_norm_backward(&x, &gamma, &beta, &weights, &s);
            let h = 1e-2f32;
            let check = |analytic: f32, plus: f64, minus: f64, what: &str| {
                let numeric = (plus - minus) / (2.0 * h as f64);
                assert!(
                    (analytic as f64 - numeric).abs() < 2e-2 * (1.0 + numeric.abs()),
                    "{what}: {analytic} vs {numeric}"
                );
            };
            for i in 0..60 {
                let (p, m) = nudged(&x, i, h);
                check(
                    grads.x[i],
                    objective(&p, &gamma, &beta, &weights, &s),
                    objective(&m, &gamma, &beta, &weights, &s),
                    &format!("x[{i}] relu {relu}"),
                );
            }
            for c in 0..6 {
                let (p, m) = nudged(&gamma, c, h);
                check(
                    grads.gamma[c],
                    objective(&x, &p, &beta, &weights, &s),
                    objective(&x, &m, &beta, &weights, &s),
                    "gamma",
                );
                let (p, m) = nudged(&beta, c, h);
                check(
                    grads.beta[c],
                    objective(&x, &gamma, &p, &weights, &s),
                    objective(&x, &gamma, &m, &weights, &s),
                    "beta",
                );
            }
        }
    }
}
