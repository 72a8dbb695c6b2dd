//! The network's convolutions, group norms and bilinear resizes on the CPU run the kernels of
//! [`crate::kernels`] instead of burn-flex's, through burn's backend-extension mechanism: a
//! trait implemented for `Flex` (forward) and for `Autodiff<Flex>` (forward plus a
//! hand-written backward step). On any other device (wgpu, CUDA), and for shapes the kernels do
//! not cover, the functions here call burn's own operations, so the model definition stays plain
//! burn.
//!
//! Why: a training step at 480x640 spent most of its time in burn's generic backward passes
//! (a grouped convolution's weight gradient runs one convolution per group, a 1x1
//! convolution's weight gradient convolves with the whole output as a kernel, group norm is ten
//! tensor passes); numbers in `BENCHMARKS.md`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::{Autodiff, NodeId};
use burn::backend::flex::{Flex, FlexTensor};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, DispatchDevice, backend_extension};
use burn::nn::conv::Conv2d;
use burn::nn::{GroupNorm, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::DType;

use crate::kernels::conv::{ConvShape, conv_backward, conv_forward};
use crate::kernels::norm::{GroupNormShape, group_norm_backward, group_norm_forward};
use crate::kernels::resize::{bilinear_backward, bilinear_forward, interpolation_matrix};

/// The operations with planloc's CPU kernels. Called through [`conv2d`], [`group_norm`] and
/// [`resize_bilinear`], which check the device and shapes first.
#[backend_extension(Flex, Autodiff)]
pub trait CpuKernels: Backend {
    /// Convolution of an NCHW input (`shape` describes it; `shape.method()` is `Some`), plus
    /// `bias` if `has_bias` (burn 0.22.1's extension macro does not route `Option` tensors, so
    /// a bias-free convolution passes a placeholder).
    fn planloc_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        has_bias: bool,
        shape: ConvShape,
    ) -> FloatTensor<Self>;

    /// Group normalisation with affine parameters, optionally followed by a ReLU.
    fn planloc_group_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        shape: GroupNormShape,
    ) -> FloatTensor<Self>;

    /// Bilinear resize (half-pixel centres) of an NCHW input to `output` (height, width).
    fn planloc_resize_bilinear(x: FloatTensor<Self>, output: [usize; 2]) -> FloatTensor<Self>;
}

/// The contiguous `f32` values of a flex tensor (the network is f32 throughout: checked by the
/// callers before they choose these kernels).
fn values(tensor: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    match tensor.as_slice::<f32>() {
        Some(slice) => std::borrow::Cow::Borrowed(slice),
        None => {
            std::borrow::Cow::Owned(tensor.to_contiguous().as_slice::<f32>().expect("a contiguous f32 tensor").to_vec())
        }
    }
}

fn flex_tensor(values: Vec<f32>, shape: impl Into<burn::tensor::Shape>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

fn conv_output_shape(shape: &ConvShape) -> [usize; 4] {
    let [ho, wo] = shape.output_size();
    [shape.batch, shape.channels_out, ho, wo]
}

/// NCHW dims of a flex tensor (the kernels' callers pass 4-D tensors only).
fn dims4(x: &FlexTensor) -> [usize; 4] {
    let dims = x.layout().shape();
    [dims[0], dims[1], dims[2], dims[3]]
}

impl CpuKernels for Flex {
    fn planloc_conv2d(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        has_bias: bool,
        shape: ConvShape,
    ) -> FlexTensor {
        let bias = values(&bias);
        let out = conv_forward(&values(&x), &values(&weight), has_bias.then_some(&*bias), &shape);
        flex_tensor(out, conv_output_shape(&shape))
    }

    fn planloc_group_norm(x: FlexTensor, gamma: FlexTensor, beta: FlexTensor, shape: GroupNormShape) -> FlexTensor {
        let dims = x.layout().shape().clone();
        flex_tensor(group_norm_forward(&values(&x), &values(&gamma), &values(&beta), &shape), dims)
    }

    fn planloc_resize_bilinear(x: FlexTensor, output: [usize; 2]) -> FlexTensor {
        let [n, c, h, w] = dims4(&x);
        flex_tensor(bilinear_forward(&values(&x), n * c, [h, w], output), [n, c, output[0], output[1]])
    }
}

type AutodiffTensor = FloatTensor<Autodiff<Flex>>;

#[derive(Debug)]
struct ConvBackward;

impl Backward<Flex, 3> for ConvBackward {
    /// Input and weight (checkpointed), the shape.
    type State = (NodeId, NodeId, ConvShape);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let grad_out = grads.consume::<Flex>(&ops.node);
        let (x_state, weight_state, shape) = ops.state;
        let x = checkpointer.retrieve_node_output::<FlexTensor>(x_state);
        let weight = checkpointer.retrieve_node_output::<FlexTensor>(weight_state);
        let result = conv_backward(&values(&x), &values(&weight), &values(&grad_out), &shape, node_x.is_some());
        if let (Some(node), Some(x_grad)) = (node_x, result.x) {
            grads.register::<Flex>(node.id, flex_tensor(x_grad, x.layout().shape().clone()));
        }
        if let Some(node) = node_weight {
            grads.register::<Flex>(node.id, flex_tensor(result.weight, weight.layout().shape().clone()));
        }
        if let Some(node) = node_bias {
            grads.register::<Flex>(node.id, flex_tensor(result.bias, [shape.channels_out]));
        }
    }
}

#[derive(Debug)]
struct GroupNormBackward;

impl Backward<Flex, 3> for GroupNormBackward {
    /// Input, gamma and beta (checkpointed), the shape.
    type State = (NodeId, NodeId, NodeId, GroupNormShape);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let grad_out = grads.consume::<Flex>(&ops.node);
        let (x_state, gamma_state, beta_state, shape) = ops.state;
        let x = checkpointer.retrieve_node_output::<FlexTensor>(x_state);
        let gamma = checkpointer.retrieve_node_output::<FlexTensor>(gamma_state);
        let beta = checkpointer.retrieve_node_output::<FlexTensor>(beta_state);
        let result = group_norm_backward(&values(&x), &values(&gamma), &values(&beta), &values(&grad_out), &shape);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, flex_tensor(result.x, x.layout().shape().clone()));
        }
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, flex_tensor(result.gamma, [shape.channels]));
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, flex_tensor(result.beta, [shape.channels]));
        }
    }
}

#[derive(Debug)]
struct ResizeBackward;

impl Backward<Flex, 1> for ResizeBackward {
    /// Input dims (NCHW) and the output size.
    type State = ([usize; 4], [usize; 2]);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad_out = grads.consume::<Flex>(&ops.node);
        let ([n, c, h, w], output) = ops.state;
        if let Some(node) = node_x {
            let grad = bilinear_backward(&values(&grad_out), n * c, [h, w], output);
            grads.register::<Flex>(node.id, flex_tensor(grad, [n, c, h, w]));
        }
    }
}

impl<C: CheckpointStrategy> CpuKernels for Autodiff<Flex, C> {
    fn planloc_conv2d(
        x: AutodiffTensor,
        weight: AutodiffTensor,
        bias: AutodiffTensor,
        has_bias: bool,
        shape: ConvShape,
    ) -> AutodiffTensor {
        let forward = |x: &AutodiffTensor, weight: &AutodiffTensor, bias: &AutodiffTensor| {
            Flex::planloc_conv2d(
                x.primitive().clone(),
                weight.primitive().clone(),
                bias.primitive().clone(),
                has_bias,
                shape,
            )
        };
        match ConvBackward.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let weight_state = prep.checkpoint(&weight);
                let output = forward(&x, &weight, &bias);
                prep.finish((x_state, weight_state, shape), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(&x, &weight, &bias)),
        }
    }

    fn planloc_group_norm(
        x: AutodiffTensor,
        gamma: AutodiffTensor,
        beta: AutodiffTensor,
        shape: GroupNormShape,
    ) -> AutodiffTensor {
        let forward = |x: &AutodiffTensor, gamma: &AutodiffTensor, beta: &AutodiffTensor| {
            Flex::planloc_group_norm(x.primitive().clone(), gamma.primitive().clone(), beta.primitive().clone(), shape)
        };
        match GroupNormBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let gamma_state = prep.checkpoint(&gamma);
                let beta_state = prep.checkpoint(&beta);
                let output = forward(&x, &gamma, &beta);
                prep.finish((x_state, gamma_state, beta_state, shape), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(&x, &gamma, &beta)),
        }
    }

    fn planloc_resize_bilinear(x: AutodiffTensor, output: [usize; 2]) -> AutodiffTensor {
        let input = dims4(x.primitive());
        match ResizeBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let result = Flex::planloc_resize_bilinear(x.primitive().clone(), output);
                prep.finish((input, output), result)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::planloc_resize_bilinear(x.primitive().clone(), output)),
        }
    }
}

/// Whether tensors on `device` run planloc's CPU kernels: the flex device, with or without
/// autodiff.
pub fn uses_cpu_kernels(device: &Device) -> bool {
    matches!(device.clone().inner().as_dispatch(), DispatchDevice::Flex(_))
}

fn kernels_apply(x: &Tensor<4>) -> bool {
    x.dtype() == DType::F32 && uses_cpu_kernels(&x.device())
}

/// `conv.forward(x)`, with planloc's kernels where they apply.
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [batch, channels_in, height_in, width_in] = x.dims();
    let [channels_out, _, _, _] = conv.weight.dims();
    // The network pads explicitly and symmetrically; anything else goes to burn.
    let (top, left, bottom, right) = match conv.padding {
        PaddingConfig2d::Explicit(top, left, bottom, right) => (top, left, bottom, right),
        PaddingConfig2d::Valid => (0, 0, 0, 0),
        PaddingConfig2d::Same => return conv.forward(x),
    };
    let shape = ConvShape {
        batch,
        channels_in,
        height_in,
        width_in,
        channels_out,
        kernel: conv.kernel_size,
        stride: conv.stride,
        padding: [top, left],
        dilation: conv.dilation,
        groups: conv.groups,
    };
    if !kernels_apply(&x) || top != bottom || left != right || shape.method().is_none() {
        return conv.forward(x);
    }
    let bias = match &conv.bias {
        Some(bias) => bias.val(),
        None => Tensor::zeros([channels_out], &x.device().without_autodiff()),
    };
    Tensor::from_dispatch(burn::backend::Dispatch::planloc_conv2d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        bias.into_dispatch(),
        conv.bias.is_some(),
        shape,
    ))
}

/// `norm.forward(x)` followed by a ReLU if `relu`, fused, with planloc's kernels where they apply.
pub fn group_norm(norm: &GroupNorm, x: Tensor<4>, relu: bool) -> Tensor<4> {
    let (Some(gamma), Some(beta), true) = (&norm.gamma, &norm.beta, kernels_apply(&x)) else {
        let y = norm.forward(x);
        return if relu { burn::tensor::activation::relu(y) } else { y };
    };
    let [batch, channels, height, width] = x.dims();
    let shape =
        GroupNormShape { batch, channels, plane: height * width, groups: norm.num_groups, epsilon: norm.epsilon, relu };
    Tensor::from_dispatch(burn::backend::Dispatch::planloc_group_norm(
        x.into_dispatch(),
        gamma.val().into_dispatch(),
        beta.val().into_dispatch(),
        shape,
    ))
}

/// Bilinear resize with half-pixel centres (`align_corners = false`) to `size` (height, width).
/// planloc's kernel on the CPU; elsewhere two matrix products (columns, then rows), because
/// burn's cubecl backends (wgpu, CUDA) have no backward pass for bilinear interpolation.
pub fn resize_bilinear(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    if kernels_apply(&x) {
        return Tensor::from_dispatch(burn::backend::Dispatch::planloc_resize_bilinear(x.into_dispatch(), size));
    }
    resize_bilinear_by_products(x, size)
}

/// [`resize_bilinear`] as two matrix products, on any device: what devices without planloc's
/// kernels run.
pub fn resize_bilinear_by_products(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    let [n, c, h, w] = x.dims();
    let [out_h, out_w] = size;
    let device = x.device();
    let matrix = |input: usize, output: usize| {
        // input x output: the transpose of interpolation_matrix, to multiply from the right.
        Tensor::<2>::from_data(TensorData::new(interpolation_matrix(input, output), [output, input]), &device)
            .transpose()
    };
    // [n c h, w] x [w, out_w], then the rows the same way with the planes transposed.
    let columns = x.reshape([n * c * h, w]).matmul(matrix(w, out_w)).reshape([n * c, h, out_w]);
    let transposed = columns.swap_dims(1, 2).reshape([n * c * out_w, h]);
    let rows = transposed.matmul(matrix(h, out_h)).reshape([n, c, out_w, out_h]);
    rows.swap_dims(2, 3)
}
