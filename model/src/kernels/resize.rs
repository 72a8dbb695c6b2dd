//! Bilinear resizing of NCHW tensors with half-pixel centres (`align_corners = false`, as
//! PyTorch and burn), forward and backward, one channel plane per task.

use rayon::prelude::*;

use super::par_filled;

/// For each output position along one axis: the two input positions and the weight of the
/// second (source coordinate `(o + 0.5) * input / output - 0.5`, clamped at 0).
fn taps(input: usize, output: usize) -> Vec<(usize, usize, f32)> {
    let ratio = input as f64 / output as f64;
    (0..output)
        .map(|o| {
            let source = ((o as f64 + 0.5) * ratio - 0.5).max(0.0);
            let low = (source.floor() as usize).min(input - 1);
            let high = (low + 1).min(input - 1);
            (low, high, (source - low as f64) as f32)
        })
        .collect()
}

/// The resize along one axis as an `output x input` matrix (row-major): row `o` holds the two
/// taps' weights. For devices that resize by matrix products.
pub fn interpolation_matrix(input: usize, output: usize) -> Vec<f32> {
    let mut matrix = vec![0.0f32; output * input];
    if input == 0 {
        return matrix;
    }
    for (row, (low, high, weight)) in matrix.chunks_mut(input).zip(taps(input, output)) {
        row[low] += 1.0 - weight;
        row[high] += weight;
    }
    matrix
}

/// `x` (`planes` planes of `input[0] x input[1]`) resized to `output`.
pub fn bilinear_forward(x: &[f32], planes: usize, input: [usize; 2], output: [usize; 2]) -> Vec<f32> {
    let [h, w] = input;
    let [ho, wo] = output;
    assert_eq!(x.len(), planes * h * w, "input length");
    if h * w == 0 || ho * wo == 0 {
        return vec![0.0; planes * ho * wo];
    }
    let rows = taps(h, ho);
    let cols = taps(w, wo);
    par_filled(planes * ho * wo, ho * wo, |plane, out| {
        let x = &x[plane * h * w..(plane + 1) * h * w];
        let mut blended = vec![0.0f32; w];
        for (out_row, &(y0, y1, ly)) in out.chunks_mut(wo).zip(&rows) {
            let (r0, r1) = (&x[y0 * w..(y0 + 1) * w], &x[y1 * w..(y1 + 1) * w]);
            for ((b, a), c) in blended.iter_mut().zip(r0).zip(r1) {
                *b = a + ly * (c - a);
            }
            for (o, &(x0, x1, lx)) in out_row.iter_mut().zip(&cols) {
                o.write(blended[x0] + lx * (blended[x1] - blended[x0]));
            }
        }
    })
}

/// The gradient of [`bilinear_forward`] with respect to its input, given the output gradient.
pub fn bilinear_backward(grad_out: &[f32], planes: usize, input: [usize; 2], output: [usize; 2]) -> Vec<f32> {
    let [h, w] = input;
    let [ho, wo] = output;
    assert_eq!(grad_out.len(), planes * ho * wo, "output gradient length");
    let mut grad = vec![0.0f32; planes * h * w];
    if h * w == 0 || ho * wo == 0 {
        return grad;
    }
    let rows = taps(h, ho);
    let cols = taps(w, wo);
    grad.par_chunks_mut(h * w).zip(grad_out.par_chunks(ho * wo)).for_each(|(grad, grad_out)| {
        let mut spread = vec![0.0f32; w];
        for (g_row, &(y0, y1, ly)) in grad_out.chunks(wo).zip(&rows) {
            spread.iter_mut().for_each(|v| *v = 0.0);
            for (&g, &(x0, x1, lx)) in g_row.iter().zip(&cols) {
                spread[x0] += g * (1.0 - lx);
                spread[x1] += g * lx;
            }
            for (d, s) in grad[y0 * w..(y0 + 1) * w].iter_mut().zip(&spread) {
                *d += s * (1.0 - ly);
            }
            for (d, s) in grad[y1 * w..(y1 + 1) * w].iter_mut().zip(&spread) {
                *d += s * ly;
            }
        }
    });
    grad
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsampling_interpolates_between_pixel_centres_and_clamps_at_the_border() {
        // One row 0, 10 resized to width 4: centres at -0.25, 0.25, 0.75, 1.25 in input pixels.
        let out = bilinear_forward(&[0.0, 10.0], 1, [1, 2], [1, 4]);
        assert_eq!(out, vec![0.0, 2.5, 7.5, 10.0]);
        // A constant plane stays constant, in any direction of resizing.
        let out = bilinear_forward(&[3.0; 12], 1, [3, 4], [7, 5]);
        assert!(out.iter().all(|v| (v - 3.0).abs() < 1e-6));
    }

    #[test]
    fn the_backward_pass_is_the_transpose_of_the_forward_map() {
        let (planes, input, output) = (3, [3, 5], [12, 20]);
        let x: Vec<f32> = (0..planes * 15).map(|i| (i as f32 * 0.7).sin()).collect();
        let g: Vec<f32> = (0..planes * 240).map(|i| (i as f32 * 0.3).cos()).collect();
        let y = bilinear_forward(&x, planes, input, output);
        let gx = bilinear_backward(&g, planes, input, output);
        let lhs: f64 = y.iter().zip(&g).map(|(a, b)| (a * b) as f64).sum();
        let rhs: f64 = x.iter().zip(&gx).map(|(a, b)| (a * b) as f64).sum();
        assert!((lhs - rhs).abs() < 1e-3, "{lhs} vs {rhs}");
    }
}
