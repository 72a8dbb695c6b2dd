//! 2-D convolution over NCHW tensors, forward and backward, in three ways chosen by shape:
//! 1x1 convolutions as one matrix product per image, depthwise convolutions (one filter per
//! channel) directly on each channel plane, and other dense convolutions through im2col.
//!
//! burn's default backward pass for a grouped convolution runs one convolution per group (640
//! for the fusion layer) and its weight gradient convolves with the whole output as a kernel;
//! here each is one pass over the data.

use rayon::prelude::*;

use super::matmul::{MatRef, SharedMut, matmul, matmul_raw};
use super::{dot, planes_filled, sum};

/// Shapes and hyper-parameters of one convolution (NCHW input, OIHW weight, symmetric padding).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    pub batch: usize,
    pub channels_in: usize,
    pub height_in: usize,
    pub width_in: usize,
    pub channels_out: usize,
    /// Kernel height and width.
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    /// Zero padding on each side (top and bottom, left and right).
    pub padding: [usize; 2],
    pub dilation: [usize; 2],
    pub groups: usize,
}

/// How [`conv_forward`] computes a convolution of a given [`ConvShape`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvMethod {
    /// 1x1, stride 1, no padding, one group: a matrix product per image.
    Pointwise,
    /// One filter per channel (`groups == channels_in == channels_out`).
    Depthwise,
    /// Any other convolution with one group: im2col and a matrix product.
    Im2col,
}

impl ConvShape {
    /// Output height and width (0 where the kernel does not fit).
    pub fn output_size(&self) -> [usize; 2] {
        let size = |input: usize, i: usize| {
            let span = self.dilation[i] * (self.kernel[i] - 1) + 1;
            let padded = input + 2 * self.padding[i];
            if padded < span { 0 } else { (padded - span) / self.stride[i] + 1 }
        };
        [size(self.height_in, 0), size(self.width_in, 1)]
    }

    /// The method for this shape, or `None` for grouped convolutions that are not depthwise
    /// (and degenerate shapes), which these kernels do not handle.
    pub fn method(&self) -> Option<ConvMethod> {
        let positive = [self.channels_in, self.channels_out, self.groups, self.kernel[0], self.kernel[1]]
            .iter()
            .chain(&self.stride)
            .chain(&self.dilation)
            .all(|&v| v > 0);
        if !positive {
            return None;
        }
        if self.groups == 1 {
            let pointwise = self.kernel == [1, 1] && self.stride == [1, 1] && self.padding == [0, 0];
            Some(if pointwise { ConvMethod::Pointwise } else { ConvMethod::Im2col })
        } else if self.groups == self.channels_in && self.groups == self.channels_out {
            Some(ConvMethod::Depthwise)
        } else {
            None
        }
    }

    fn input_len(&self) -> usize {
        self.batch * self.channels_in * self.height_in * self.width_in
    }

    fn output_len(&self) -> usize {
        let [ho, wo] = self.output_size();
        self.batch * self.channels_out * ho * wo
    }

    fn weight_len(&self) -> usize {
        self.channels_out * (self.channels_in / self.groups) * self.kernel[0] * self.kernel[1]
    }

    fn check(&self, x: &[f32], weight: &[f32]) -> ConvMethod {
        let method = self.method().unwrap_or_else(|| panic!("unsupported convolution {self:?}"));
        assert_eq!(x.len(), self.input_len(), "input length for {self:?}");
        assert_eq!(weight.len(), self.weight_len(), "weight length for {self:?}");
        method
    }
}

/// Gradients of a convolution with respect to its inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvGrads {
    /// Input gradient (NCHW), if asked for.
    pub x: Option<Vec<f32>>,
    /// Weight gradient (OIHW).
    pub weight: Vec<f32>,
    /// Bias gradient (one per output channel).
    pub bias: Vec<f32>,
}

/// Valid output positions `lo..hi` along one axis for kernel tap `tap`: those whose input
/// position `o * stride + tap * dilation - padding` lies in `0..input`.
fn valid_range(
    input: usize,
    output: usize,
    tap: usize,
    stride: usize,
    padding: usize,
    dilation: usize,
) -> (usize, usize) {
    let offset = tap * dilation;
    let lo = if padding > offset { (padding - offset).div_ceil(stride) } else { 0 };
    let hi = if input + padding > offset { ((input - 1 + padding - offset) / stride + 1).min(output) } else { 0 };
    (lo.min(hi), hi)
}

/// Number of row bands per image so that there are a few tasks per thread.
fn bands_per_image(batch: usize, rows: usize) -> usize {
    let tasks = 4 * rayon::current_num_threads();
    tasks.div_ceil(batch.max(1)).clamp(1, rows.max(1))
}

/// `(image, first row, row count)` for each band of every image.
fn row_bands(batch: usize, rows: usize) -> Vec<(usize, usize, usize)> {
    let bands = bands_per_image(batch, rows);
    let per_band = rows.div_ceil(bands).max(1);
    (0..batch).flat_map(|n| (0..rows).step_by(per_band).map(move |r| (n, r, per_band.min(rows - r)))).collect()
}

/// Adds partial sums (each of `len` values) in task order.
fn sum_partials(partials: Vec<Vec<f32>>, len: usize) -> Vec<f32> {
    let mut total = vec![0.0f32; len];
    for partial in partials {
        for (t, p) in total.iter_mut().zip(partial) {
            *t += p;
        }
    }
    total
}

/// The convolution of `x` (NCHW) with `weight` (OIHW) plus `bias`; NCHW output.
///
/// # Panics
///
/// If `shape.method()` is `None` or the slices do not have the lengths `shape` implies.
pub fn conv_forward(x: &[f32], weight: &[f32], bias: Option<&[f32]>, shape: &ConvShape) -> Vec<f32> {
    let method = shape.check(x, weight);
    if let Some(bias) = bias {
        assert_eq!(bias.len(), shape.channels_out, "bias length");
    }
    // The output starts as the bias; each method adds the convolution to it.
    let [ho, wo] = shape.output_size();
    let channels = shape.channels_out;
    let mut out = planes_filled(shape.output_len(), ho * wo, |plane| bias.map_or(0.0, |b| b[plane % channels]));
    match method {
        ConvMethod::Pointwise => pointwise_forward(x, weight, &mut out, shape),
        ConvMethod::Depthwise => depthwise_forward(x, weight, &mut out, shape),
        ConvMethod::Im2col => im2col_forward(x, weight, &mut out, shape),
    }
    out
}

/// Gradients of [`conv_forward`] given the output gradient `grad_out` (NCHW); the input
/// gradient only when `need_x`.
pub fn conv_backward(x: &[f32], weight: &[f32], grad_out: &[f32], shape: &ConvShape, need_x: bool) -> ConvGrads {
    let method = shape.check(x, weight);
    assert_eq!(grad_out.len(), shape.output_len(), "output gradient length for {shape:?}");
    let [ho, wo] = shape.output_size();
    let plane = ho * wo;
    let bias = if plane == 0 {
        vec![0.0; shape.channels_out]
    } else {
        let per_plane: Vec<f64> = grad_out.par_chunks(plane).map(sum).collect();
        let mut bias = vec![0.0f64; shape.channels_out];
        for (i, s) in per_plane.iter().enumerate() {
            bias[i % shape.channels_out] += s;
        }
        bias.into_iter().map(|b| b as f32).collect()
    };
    let (x_grad, weight_grad) = match method {
        ConvMethod::Pointwise => pointwise_backward(x, weight, grad_out, shape, need_x),
        ConvMethod::Depthwise => depthwise_backward(x, weight, grad_out, shape, need_x),
        ConvMethod::Im2col => im2col_backward(x, weight, grad_out, shape, need_x),
    };
    ConvGrads { x: x_grad, weight: weight_grad, bias }
}

// ---- 1x1 convolutions: Y_n = W · X_n with X_n a (channels_in x pixels) matrix ----

fn pointwise_forward(x: &[f32], weight: &[f32], out: &mut [f32], s: &ConvShape) {
    let pixels = s.height_in * s.width_in;
    let (ci, co) = (s.channels_in, s.channels_out);
    let w = MatRef::row_major(weight, co, ci);
    let out_ptr = SharedMut(out.as_mut_ptr());
    row_bands(s.batch, pixels).into_par_iter().for_each(|(n, start, count)| {
        let x_n = MatRef::row_major(&x[n * ci * pixels..(n + 1) * ci * pixels], ci, pixels).cols(start, count);
        // SAFETY: each task adds to columns start..start+count of image n's output only.
        unsafe { matmul_raw(out_ptr.at(n * co * pixels + start), pixels, w, x_n, true) };
    });
}

fn pointwise_backward(
    x: &[f32],
    weight: &[f32],
    grad_out: &[f32],
    s: &ConvShape,
    need_x: bool,
) -> (Option<Vec<f32>>, Vec<f32>) {
    let pixels = s.height_in * s.width_in;
    let (ci, co) = (s.channels_in, s.channels_out);
    let w = MatRef::row_major(weight, co, ci);
    let bands = row_bands(s.batch, pixels);
    let x_grad = need_x.then(|| {
        let mut x_grad: Vec<f32> = Vec::with_capacity(x.len());
        let ptr = SharedMut(x_grad.as_mut_ptr());
        bands.par_iter().for_each(|&(n, start, count)| {
            let g = MatRef::row_major(&grad_out[n * co * pixels..(n + 1) * co * pixels], co, pixels).cols(start, count);
            // SAFETY: each task writes columns start..start+count of image n's input gradient.
            unsafe { matmul_raw(ptr.at(n * ci * pixels + start), pixels, w.t(), g, false) };
        });
        // SAFETY: the bands cover every column of every image, and each product wrote all of
        // its rows (no accumulation), so every element is initialised.
        unsafe { x_grad.set_len(x.len()) };
        x_grad
    });
    let weight_grad = weight_grad_by_channel_blocks(
        co,
        ci,
        s.batch,
        |n| MatRef::row_major(&grad_out[n * co * pixels..(n + 1) * co * pixels], co, pixels),
        |n| MatRef::row_major(&x[n * ci * pixels..(n + 1) * ci * pixels], ci, pixels),
    );
    (x_grad, weight_grad)
}

/// The weight gradient `sum_n G_n C_n^T` (`G_n`: image n's output gradient, channels_out x
/// pixels; `C_n`: its columns, k x pixels), split by output channel: each task owns a block of
/// rows and adds every image's product into it, so no partial sums are needed.
fn weight_grad_by_channel_blocks<'g, 'c>(
    channels_out: usize,
    k: usize,
    batch: usize,
    grad_image: impl Fn(usize) -> MatRef<'g> + Sync,
    columns: impl Fn(usize) -> MatRef<'c> + Sync,
) -> Vec<f32> {
    let mut weight_grad = vec![0.0f32; channels_out * k];
    let rows_per_task = channels_out.div_ceil(2 * rayon::current_num_threads()).max(8);
    weight_grad.par_chunks_mut(rows_per_task * k.max(1)).enumerate().for_each(|(task, block)| {
        let (row0, rows) = (task * rows_per_task, block.len() / k.max(1));
        for n in 0..batch {
            matmul(block, grad_image(n).rows(row0, rows), columns(n).t(), n > 0);
        }
    });
    weight_grad
}

// ---- depthwise convolutions: one filter per channel plane ----
//
// Each plane is zero-padded and split by stride phase ("polyphase"): sub-plane (ry, rx) holds
// rows ry, ry + sy, ... and columns rx, rx + sx, ... of the padded plane. A kernel tap then reads
// one sub-plane at a fixed offset for every output, so with the outputs laid out at the
// sub-planes' row pitch, a tap is one contiguous multiply-add over the whole plane: no edge
// cases per row. The batch's planes of one channel (same filter) are stacked vertically, their
// paddings touching, so even 3x4 planes make loops long enough to vectorise. Outputs that fall
// between planes or beyond the real width are scratch (they read padding or a neighbour) and
// are dropped.

/// Padded planes up to this many values are stacked (the 1/16 and 1/32 scale layers).
const STACKED_PLANE_AREA: usize = 4096;

/// The polyphase layout of one channel's stacked, padded planes (geometry only).
struct Polyphase {
    /// Planes stacked, and rows each contributes to a sub-plane.
    images: usize,
    rows_per_image: usize,
    /// Columns of each sub-plane.
    cols: usize,
    stride: [usize; 2],
    padding: [usize; 2],
}

impl Polyphase {
    fn new(s: &ConvShape) -> Self {
        let padded_height = s.height_in + 2 * s.padding[0];
        // Stacking keeps each plane's rows in step with the row stride only if the padded height
        // is a multiple of it; and it pays for small planes only (large ones are long loops
        // already, and a stack of them would not stay in cache).
        let padded_area = padded_height * (s.width_in + 2 * s.padding[1]);
        let stack = padded_height.is_multiple_of(s.stride[0]) && padded_area <= STACKED_PLANE_AREA;
        let images = if stack { s.batch } else { 1 };
        Polyphase {
            images,
            rows_per_image: padded_height.div_ceil(s.stride[0]),
            cols: (s.width_in + 2 * s.padding[1]).div_ceil(s.stride[1]),
            stride: s.stride,
            padding: s.padding,
        }
    }

    /// Rows of each sub-plane.
    fn rows(&self) -> usize {
        self.images * self.rows_per_image
    }

    /// Buffer length: every sub-plane, plus a row of slack for the scratch columns' reads.
    fn len(&self) -> usize {
        self.stride[0] * self.stride[1] * self.rows() * self.cols + self.cols
    }

    /// Outputs computed per tap: up to the last plane's last real output row.
    fn span(&self, height_out: usize) -> usize {
        ((self.images - 1) * self.rows_per_image + height_out) * self.cols
    }

    /// Offset of the value tap (ky, kx) reads for output (0, 0); output `j` of the stacked
    /// layout (image `i`'s row `oy` starts at `(i * rows_per_image + oy) * cols`) reads
    /// `offset + j`.
    fn tap_offset(&self, s: &ConvShape, ky: usize, kx: usize) -> usize {
        let (dy, dx) = (ky * s.dilation[0], kx * s.dilation[1]);
        let (ry, qy) = (dy % self.stride[0], dy / self.stride[0]);
        let (rx, qx) = (dx % self.stride[1], dx / self.stride[1]);
        ((ry * self.stride[1] + rx) * self.rows() + qy) * self.cols + qx
    }

    /// Image `i`'s output row `oy` in the stacked output layout.
    fn output_row(&self, i: usize, oy: usize) -> usize {
        (i * self.rows_per_image + oy) * self.cols
    }

    /// For image `i`'s input row `y`, phase `rx`: the first input column of that phase, and the
    /// position of its value in the buffer.
    fn row_phase(&self, i: usize, y: usize, rx: usize) -> (usize, usize) {
        let [sy, sx] = self.stride;
        let (py, px) = (y + self.padding[0], self.padding[1]);
        let first = (rx + sx - px % sx) % sx;
        let sub = (py % sy) * sx + rx;
        (first, (sub * self.rows() + i * self.rows_per_image + py / sy) * self.cols + (first + px) / sx)
    }

    /// Writes image `i`'s plane (`height x width`) into `buf`, whose padding must be zero.
    fn scatter(&self, i: usize, plane: &[f32], width: usize, buf: &mut [f32]) {
        for (y, row) in plane.chunks(width).enumerate() {
            if self.stride[1] == 1 {
                let (_, at) = self.row_phase(i, y, 0);
                buf[at..at + width].copy_from_slice(row);
                continue;
            }
            for rx in 0..self.stride[1] {
                let (first, at) = self.row_phase(i, y, rx);
                if first < width {
                    for (d, v) in buf[at..].iter_mut().zip(row[first..].iter().step_by(self.stride[1])) {
                        *d = *v;
                    }
                }
            }
        }
    }

    /// Reads image `i`'s real (unpadded) positions of `buf` into `plane`.
    fn gather(&self, i: usize, buf: &[f32], width: usize, plane: &mut [f32]) {
        for (y, row) in plane.chunks_mut(width).enumerate() {
            if self.stride[1] == 1 {
                let (_, at) = self.row_phase(i, y, 0);
                row.copy_from_slice(&buf[at..at + width]);
                continue;
            }
            for rx in 0..self.stride[1] {
                let (first, at) = self.row_phase(i, y, rx);
                if first < width {
                    for (d, v) in row[first..].iter_mut().step_by(self.stride[1]).zip(&buf[at..]) {
                        *d = *v;
                    }
                }
            }
        }
    }
}

/// The stacks of a depthwise convolution: `(channel, first image)` for each, in order.
fn stacks(s: &ConvShape, layout: &Polyphase) -> Vec<(usize, usize)> {
    (0..s.channels_in).flat_map(|c| (0..s.batch).step_by(layout.images).map(move |n| (c, n))).collect()
}

fn depthwise_forward(x: &[f32], weight: &[f32], out: &mut [f32], s: &ConvShape) {
    let (h, w) = (s.height_in, s.width_in);
    let [ho, wo] = s.output_size();
    let [kh, kw] = s.kernel;
    if ho * wo == 0 || h * w == 0 {
        return;
    }
    let layout = Polyphase::new(s);
    let offsets: Vec<usize> = (0..kh * kw).map(|t| layout.tap_offset(s, t / kw, t % kw)).collect();
    let span = layout.span(ho);
    let out_ptr = SharedMut(out.as_mut_ptr());
    stacks(s, &layout).into_par_iter().for_each_init(
        || (vec![0.0f32; layout.len()], vec![0.0f32; span]),
        |(padded, acc), (c, first)| {
            for i in 0..layout.images {
                let plane = (first + i) * s.channels_in + c;
                layout.scatter(i, &x[plane * h * w..(plane + 1) * h * w], w, padded);
            }
            acc.iter_mut().for_each(|v| *v = 0.0);
            for (&offset, &tap) in offsets.iter().zip(&weight[c * kh * kw..(c + 1) * kh * kw]) {
                for (a, v) in acc.iter_mut().zip(&padded[offset..offset + span]) {
                    *a += tap * v;
                }
            }
            for i in 0..layout.images {
                let plane = (first + i) * s.channels_in + c;
                // SAFETY: each stack writes the output planes of its own (image, channel) pairs.
                let out_plane = unsafe { std::slice::from_raw_parts_mut(out_ptr.at(plane * ho * wo), ho * wo) };
                for (oy, out_row) in out_plane.chunks_mut(wo).enumerate() {
                    for (o, a) in out_row.iter_mut().zip(&acc[layout.output_row(i, oy)..]) {
                        *o += a;
                    }
                }
            }
        },
    );
}

fn depthwise_backward(
    x: &[f32],
    weight: &[f32],
    grad_out: &[f32],
    s: &ConvShape,
    need_x: bool,
) -> (Option<Vec<f32>>, Vec<f32>) {
    let (h, w) = (s.height_in, s.width_in);
    let [ho, wo] = s.output_size();
    let [kh, kw] = s.kernel;
    let taps = kh * kw;
    let mut x_grad = need_x.then(|| vec![0.0f32; x.len()]);
    if ho * wo == 0 || h * w == 0 {
        return (x_grad, vec![0.0; s.channels_in * taps]);
    }
    let layout = Polyphase::new(s);
    let offsets: Vec<usize> = (0..taps).map(|t| layout.tap_offset(s, t / kw, t % kw)).collect();
    let span = layout.span(ho);
    let x_grad_ptr = x_grad.as_mut().map(|g| SharedMut(g.as_mut_ptr()));
    // Per stack, its share of the filter gradient (`taps` values); the input gradient in place.
    let stacks = stacks(s, &layout);
    let per_stack: Vec<Vec<f32>> = stacks
        .par_iter()
        .map_init(
            || {
                let scratch = if need_x { layout.len() } else { 0 };
                (vec![0.0f32; layout.len()], vec![0.0f32; scratch], vec![0.0f32; span])
            },
            |(padded, padded_grad, g), &(c, first)| {
                for i in 0..layout.images {
                    let plane = (first + i) * s.channels_in + c;
                    layout.scatter(i, &x[plane * h * w..(plane + 1) * h * w], w, padded);
                    // The output gradient in the stacked layout, zero at the scratch outputs.
                    for (oy, src) in grad_out[plane * ho * wo..(plane + 1) * ho * wo].chunks(wo).enumerate() {
                        g[layout.output_row(i, oy)..][..wo].copy_from_slice(src);
                    }
                }
                let sums = offsets.iter().map(|&offset| dot(g, &padded[offset..offset + span]) as f32).collect();
                if let Some(ptr) = x_grad_ptr {
                    padded_grad.iter_mut().for_each(|v| *v = 0.0);
                    for (&offset, &tap) in offsets.iter().zip(&weight[c * taps..(c + 1) * taps]) {
                        for (d, gv) in padded_grad[offset..offset + span].iter_mut().zip(g.iter()) {
                            *d += tap * gv;
                        }
                    }
                    for i in 0..layout.images {
                        let plane = (first + i) * s.channels_in + c;
                        // SAFETY: each stack writes the input-gradient planes of its own pairs.
                        let xg = unsafe { std::slice::from_raw_parts_mut(ptr.at(plane * h * w), h * w) };
                        layout.gather(i, padded_grad, w, xg);
                    }
                }
                sums
            },
        )
        .collect();
    let mut weight_grad = vec![0.0f32; s.channels_in * taps];
    for (&(c, _), filter_grad) in stacks.iter().zip(&per_stack) {
        for (t, g) in weight_grad[c * taps..(c + 1) * taps].iter_mut().zip(filter_grad) {
            *t += g;
        }
    }
    (x_grad, weight_grad)
}

// ---- other dense convolutions: im2col, then W · columns ----

/// Adds column values back to the input pixels they were taken from (the transpose of
/// [`im2col`]) for one image: row `r` of the columns starts at `cols[r * pitch]`.
fn col2im_add(cols: &[f32], pitch: usize, xg: &mut [f32], s: &ConvShape) {
    let (h, w) = (s.height_in, s.width_in);
    let [ho, wo] = s.output_size();
    let [kh, kw] = s.kernel;
    for c in 0..s.channels_in {
        let xg_plane = &mut xg[c * h * w..(c + 1) * h * w];
        for ky in 0..kh {
            let (y0, y1) = valid_range(h, ho, ky, s.stride[0], s.padding[0], s.dilation[0]);
            for kx in 0..kw {
                let (x0, x1) = valid_range(w, wo, kx, s.stride[1], s.padding[1], s.dilation[1]);
                if x0 >= x1 {
                    continue;
                }
                let ix0 = x0 * s.stride[1] + kx * s.dilation[1] - s.padding[1];
                let row = &cols[((c * kh + ky) * kw + kx) * pitch..][..ho * wo];
                for oy in y0..y1 {
                    let iy = oy * s.stride[0] + ky * s.dilation[0] - s.padding[0];
                    let src = &row[oy * wo + x0..oy * wo + x1];
                    for (d, v) in xg_plane[iy * w + ix0..].iter_mut().step_by(s.stride[1]).zip(src) {
                        *d += v;
                    }
                }
            }
        }
    }
}

/// The im2col rows of output rows `row0..row0 + rows` of image `n`: for each input channel and
/// kernel tap a row of `rows * width_out` input values (0 in the padding).
fn im2col(x: &[f32], n: usize, row0: usize, rows: usize, s: &ConvShape) -> Vec<f32> {
    let (h, w) = (s.height_in, s.width_in);
    let [_, wo] = s.output_size();
    let [kh, kw] = s.kernel;
    let len = rows * wo;
    let mut cols = vec![0.0f32; s.channels_in * kh * kw * len];
    for c in 0..s.channels_in {
        let x_plane = &x[(n * s.channels_in + c) * h * w..(n * s.channels_in + c + 1) * h * w];
        for ky in 0..kh {
            let (y0, y1) = valid_range(h, row0 + rows, ky, s.stride[0], s.padding[0], s.dilation[0]);
            for kx in 0..kw {
                let (x0, x1) = valid_range(w, wo, kx, s.stride[1], s.padding[1], s.dilation[1]);
                if x0 >= x1 {
                    continue;
                }
                let ix0 = x0 * s.stride[1] + kx * s.dilation[1] - s.padding[1];
                let row = &mut cols[((c * kh + ky) * kw + kx) * len..][..len];
                for oy in y0.max(row0)..y1 {
                    let iy = oy * s.stride[0] + ky * s.dilation[0] - s.padding[0];
                    let dst = &mut row[(oy - row0) * wo + x0..(oy - row0) * wo + x1];
                    for (d, v) in dst.iter_mut().zip(x_plane[iy * w + ix0..].iter().step_by(s.stride[1])) {
                        *d = *v;
                    }
                }
            }
        }
    }
    cols
}

fn im2col_forward(x: &[f32], weight: &[f32], out: &mut [f32], s: &ConvShape) {
    let [ho, wo] = s.output_size();
    let k = s.channels_in * s.kernel[0] * s.kernel[1];
    let co = s.channels_out;
    let w = MatRef::row_major(weight, co, k);
    let out_ptr = SharedMut(out.as_mut_ptr());
    row_bands(s.batch, ho).into_par_iter().for_each(|(n, row0, rows)| {
        let cols = im2col(x, n, row0, rows, s);
        let cols = MatRef::row_major(&cols, k, rows * wo);
        // SAFETY: each task adds to output rows row0..row0+rows of every channel of image n.
        unsafe { matmul_raw(out_ptr.at(n * co * ho * wo + row0 * wo), ho * wo, w, cols, true) };
    });
}

/// Weight gradients of at least this many values are computed by blocks of output channels
/// rather than as per-band partial sums (which would each be this large).
const LARGE_WEIGHT: usize = 16 * 1024;

fn im2col_backward(
    x: &[f32],
    weight: &[f32],
    grad_out: &[f32],
    s: &ConvShape,
    need_x: bool,
) -> (Option<Vec<f32>>, Vec<f32>) {
    let [ho, wo] = s.output_size();
    let (h, w) = (s.height_in, s.width_in);
    let [kh, kw] = s.kernel;
    let k = s.channels_in * kh * kw;
    let co = s.channels_out;
    let grad_image = |n: usize| MatRef::row_major(&grad_out[n * co * ho * wo..(n + 1) * co * ho * wo], co, ho * wo);
    let weight_grad = if co * k < LARGE_WEIGHT {
        // Few weights (the first layer): a partial sum per band of output rows.
        let partials: Vec<Vec<f32>> = row_bands(s.batch, ho)
            .into_par_iter()
            .map(|(n, row0, rows)| {
                let cols = im2col(x, n, row0, rows, s);
                let cols = MatRef::row_major(&cols, k, rows * wo);
                let mut partial = vec![0.0f32; co * k];
                matmul(&mut partial, grad_image(n).cols(row0 * wo, rows * wo), cols.t(), false);
                partial
            })
            .collect();
        sum_partials(partials, co * k)
    } else {
        // Many weights (pyramid pooling, 128 x 1152): every image's columns first, then each task
        // owns a block of output channels and adds every image's product into it.
        let columns: Vec<Vec<f32>> = (0..s.batch).into_par_iter().map(|n| im2col(x, n, 0, ho, s)).collect();
        weight_grad_by_channel_blocks(co, k, s.batch, grad_image, |n| MatRef::row_major(&columns[n], k, ho * wo))
    };
    let x_grad = need_x.then(|| {
        let mut x_grad = vec![0.0f32; x.len()];
        let image_len = s.channels_in * h * w;
        if image_len > 0 {
            let wm = MatRef::row_major(weight, co, k);
            x_grad.par_chunks_mut(image_len).enumerate().for_each(|(n, xg)| {
                // Column gradients W^T · G_n, then col2im: each column value back to its pixel.
                let mut cols = vec![0.0f32; k * ho * wo];
                matmul(&mut cols, wm.t(), grad_image(n), false);
                col2im_add(&cols, ho * wo, xg, s);
            });
        }
        x_grad
    });
    (x_grad, weight_grad)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, one output element at a time, for any group count.
    fn naive_forward(x: &[f32], weight: &[f32], bias: Option<&[f32]>, s: &ConvShape) -> Vec<f32> {
        let [ho, wo] = s.output_size();
        let (cig, cog) = (s.channels_in / s.groups, s.channels_out / s.groups);
        let mut out = vec![0.0; s.batch * s.channels_out * ho * wo];
        for n in 0..s.batch {
            for o in 0..s.channels_out {
                let g = o / cog;
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut acc = bias.map_or(0.0, |b| b[o]) as f64;
                        for ic in 0..cig {
                            let c = g * cig + ic;
                            for ky in 0..s.kernel[0] {
                                for kx in 0..s.kernel[1] {
                                    let iy = (oy * s.stride[0] + ky * s.dilation[0]) as isize - s.padding[0] as isize;
                                    let ix = (ox * s.stride[1] + kx * s.dilation[1]) as isize - s.padding[1] as isize;
                                    if iy < 0 || ix < 0 || iy >= s.height_in as isize || ix >= s.width_in as isize {
                                        continue;
                                    }
                                    let xv = x[((n * s.channels_in + c) * s.height_in + iy as usize) * s.width_in
                                        + ix as usize];
                                    let wv = weight[((o * cig + ic) * s.kernel[0] + ky) * s.kernel[1] + kx];
                                    acc += (xv * wv) as f64;
                                }
                            }
                        }
                        out[((n * s.channels_out + o) * ho + oy) * wo + ox] = acc as f32;
                    }
                }
            }
        }
        out
    }

    fn values(len: usize, seed: f32) -> Vec<f32> {
        (0..len).map(|i| ((i as f32 + seed) * 0.618).sin()).collect()
    }

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: length");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= 1e-3 * (1.0 + y.abs()), "{what}[{i}]: {x} vs {y}");
        }
    }

    fn shapes() -> Vec<ConvShape> {
        let base = ConvShape {
            batch: 2,
            channels_in: 3,
            height_in: 9,
            width_in: 11,
            channels_out: 4,
            kernel: [3, 3],
            stride: [1, 1],
            padding: [1, 1],
            dilation: [1, 1],
            groups: 1,
        };
        vec![
            ConvShape { kernel: [1, 1], padding: [0, 0], ..base },
            base,
            ConvShape { stride: [2, 2], ..base },
            ConvShape { kernel: [3, 2], stride: [2, 1], padding: [2, 0], dilation: [2, 1], ..base },
            ConvShape { channels_out: 3, groups: 3, ..base },
            ConvShape { channels_out: 3, groups: 3, stride: [2, 2], ..base },
            ConvShape { channels_out: 3, groups: 3, padding: [4, 4], dilation: [4, 4], ..base },
            ConvShape {
                channels_out: 3,
                groups: 3,
                height_in: 2,
                width_in: 3,
                padding: [2, 2],
                dilation: [2, 2],
                ..base
            },
            // An even padded height: the batch's planes stacked, with a row stride of 2.
            ConvShape { channels_out: 3, groups: 3, stride: [2, 2], height_in: 10, batch: 3, ..base },
            // Enough weights (64 x 9 x 32) for the blocked weight gradient.
            ConvShape { channels_in: 64, channels_out: 32, height_in: 5, width_in: 6, ..base },
            // Maps wide enough for several row bands per image.
            ConvShape { kernel: [1, 1], padding: [0, 0], height_in: 40, width_in: 30, ..base },
            ConvShape { height_in: 40, width_in: 30, ..base },
            ConvShape { batch: 1, ..base },
        ]
    }

    #[test]
    fn every_method_computes_the_definition() {
        for s in shapes() {
            let x = values(s.input_len(), 0.0);
            let w = values(s.weight_len(), 3.0);
            let b = values(s.channels_out, 7.0);
            close(&conv_forward(&x, &w, Some(&b), &s), &naive_forward(&x, &w, Some(&b), &s), &format!("{s:?}"));
        }
    }

    #[test]
    fn gradients_are_the_transpose_of_the_forward_map() {
        // The forward map is linear in x and in w: <grad_out, conv(x', w)> = <grad_x, x'> for
        // every x', and likewise for w; checked with basis-free random directions.
        for s in shapes() {
            let x = values(s.input_len(), 0.5);
            let w = values(s.weight_len(), 1.5);
            let g = values(s.output_len(), 2.5);
            let grads = conv_backward(&x, &w, &g, &s, true);
            let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(p, q)| (p * q) as f64).sum::<f64>();
            let dx = values(s.input_len(), 9.0);
            let lhs = dot(&g, &naive_forward(&dx, &w, None, &s));
            let rhs = dot(grads.x.as_ref().unwrap(), &dx);
            assert!((lhs - rhs).abs() < 1e-3 * (1.0 + lhs.abs()), "x gradient {s:?}: {lhs} vs {rhs}");
            let dw = values(s.weight_len(), 11.0);
            let lhs = dot(&g, &naive_forward(&x, &dw, None, &s));
            let rhs = dot(&grads.weight, &dw);
            assert!((lhs - rhs).abs() < 1e-3 * (1.0 + lhs.abs()), "weight gradient {s:?}: {lhs} vs {rhs}");
            let [ho, wo] = s.output_size();
            for (o, gb) in grads.bias.iter().enumerate() {
                let expected: f32 =
                    (0..s.batch).flat_map(|n| g[(n * s.channels_out + o) * ho * wo..][..ho * wo].iter()).sum();
                assert!((gb - expected).abs() < 1e-3, "bias gradient {s:?}");
            }
            let without_x = conv_backward(&x, &w, &g, &s, false);
            assert!(without_x.x.is_none());
            assert_eq!(without_x.weight, grads.weight);
        }
    }

    #[test]
    fn depthwise_planes_are_stacked_when_the_padded_height_fits_the_row_stride() {
        let all = shapes();
        assert_eq!(Polyphase::new(&all[4]).images, 2);
        assert_eq!(Polyphase::new(&all[5]).images, 1);
        assert_eq!(Polyphase::new(&all[8]).images, 3);
    }

    #[test]
    fn grouped_convolutions_that_are_not_depthwise_are_left_to_burn() {
        let s = ConvShape { channels_in: 4, channels_out: 4, groups: 2, ..shapes()[1] };
        assert_eq!(s.method(), None);
        assert_eq!(shapes()[0].method(), Some(ConvMethod::Pointwise));
        assert_eq!(shapes()[4].method(), Some(ConvMethod::Depthwise));
    }
}
