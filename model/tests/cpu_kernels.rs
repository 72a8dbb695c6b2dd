//! planloc's CPU kernels (`fast_ops`) against burn's own operations on the same layers: the
//! same outputs and the same gradients for input and parameters, at the strides, dilations and
//! group counts the network uses.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Distribution, Gradients, TensorData};
use planloc_model::burn;
use planloc_model::fast_ops::{conv2d, group_norm, resize_bilinear, resize_bilinear_by_products, uses_cpu_kernels};
use planloc_model::{Tensor, cpu_autodiff_device, cpu_device};

fn assert_close(actual: Tensor<1>, expected: Tensor<1>, what: &str) {
    let actual: Vec<f32> = actual.into_data().try_to_vec().unwrap();
    let expected: Vec<f32> = expected.into_data().try_to_vec().unwrap();
    assert_eq!(actual.len(), expected.len(), "{what}: length");
    let scale = expected.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
    for (i, (a, e)) in actual.iter().zip(&expected).enumerate() {
        assert!((a - e).abs() <= 2e-4 * scale, "{what}[{i}]: {a} vs burn's {e} (scale {scale})");
    }
}

fn flat<const D: usize>(t: Tensor<D>) -> Tensor<1> {
    t.flatten(0, D - 1)
}

/// Gradients of `sum(weights * y)` for our output and burn's, with one random weight per output
/// element, so every gradient entry matters.
fn backward_both(ours: Tensor<4>, burns: Tensor<4>) -> (Gradients, Gradients) {
    let weights = Tensor::<4>::random(ours.dims(), Distribution::Uniform(-1.0, 1.0), &ours.device()).detach();
    ((ours * weights.clone()).sum().backward(), (burns * weights).sum().backward())
}

/// Asserts that our output and burn's, and the gradients of input `x` through each, are close;
/// gives both gradients for the layer's parameters.
fn assert_output_and_input_gradient(
    ours: Tensor<4>,
    burns: Tensor<4>,
    x: &Tensor<4>,
    what: &str,
) -> (Gradients, Gradients) {
    assert_eq!(ours.dims(), burns.dims(), "{what}: output shape");
    assert_close(flat(ours.clone()), flat(burns.clone()), &format!("{what}: output"));
    let (ours_grads, burns_grads) = backward_both(ours, burns);
    let grad = |grads: &Gradients| x.grad(grads).expect("a gradient");
    assert_close(flat(grad(&ours_grads)), flat(grad(&burns_grads)), &format!("{what}: input gradient"));
    (ours_grads, burns_grads)
}

fn conv(channels: [usize; 2], kernel: usize, stride: usize, dilation: usize, groups: usize, bias: bool) -> Conv2d {
    let pad = dilation * (kernel - 1) / 2;
    Conv2dConfig::new(channels, [kernel, kernel])
        .with_stride([stride, stride])
        .with_dilation([dilation, dilation])
        .with_groups(groups)
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(bias)
        .init(&cpu_autodiff_device())
}

#[test]
fn the_kernels_run_on_the_cpu_device_with_and_without_autodiff() {
    assert!(uses_cpu_kernels(&cpu_device()));
    assert!(uses_cpu_kernels(&cpu_autodiff_device()));
}

#[test]
fn convolutions_give_burns_outputs_and_gradients() {
    let cases = [
        ("1x1", conv([6, 10], 1, 1, 1, 1, true), [2, 6, 8, 12]),
        ("3x3 dense stride 2", conv([3, 8], 3, 2, 1, 1, true), [2, 3, 16, 20]),
        ("3x3 dense", conv([5, 4], 3, 1, 1, 1, false), [2, 5, 6, 7]),
        ("depthwise", conv([7, 7], 3, 1, 1, 7, true), [3, 7, 9, 10]),
        ("depthwise stride 2", conv([6, 6], 3, 2, 1, 6, false), [2, 6, 12, 16]),
        ("depthwise dilation 4", conv([5, 5], 3, 1, 4, 5, false), [2, 5, 6, 8]),
    ];
    for (name, layer, dims) in cases {
        let device = cpu_autodiff_device();
        let x = Tensor::<4>::random(dims, Distribution::Uniform(-1.0, 1.0), &device).require_grad();
        let ours = conv2d(&layer, x.clone());
        let burns = layer.forward(x.clone());
        let (ours_grads, burns_grads) = assert_output_and_input_gradient(ours, burns, &x, name);
        let w = layer.weight.val();
        let (o, e) = (w.grad(&ours_grads).unwrap(), w.grad(&burns_grads).unwrap());
        assert_close(flat(o), flat(e), &format!("{name}: weight gradient"));
        if let Some(bias) = &layer.bias {
            let b = bias.val();
            let (o, e) = (b.grad(&ours_grads).unwrap(), b.grad(&burns_grads).unwrap());
            assert_close(o, e, &format!("{name}: bias gradient"));
        }
    }
}

#[test]
fn group_norm_with_and_without_relu_gives_burns_outputs_and_gradients() {
    let device = cpu_autodiff_device();
    for (groups, channels, relu_after) in [(32, 64, true), (4, 12, false), (2, 2, false)] {
        let norm: GroupNorm = GroupNormConfig::new(groups, channels).with_epsilon(1e-3).init(&device);
        // Non-trivial affine parameters, as after training.
        let norm = GroupNorm {
            gamma: Some(burn::module::Param::from_tensor(Tensor::random(
                [channels],
                Distribution::Uniform(0.5, 1.5),
                &device,
            ))),
            beta: Some(burn::module::Param::from_tensor(Tensor::random(
                [channels],
                Distribution::Uniform(-0.5, 0.5),
                &device,
            ))),
            ..norm
        };
        let x = (Tensor::<4>::random([3, channels, 5, 7], Distribution::Normal(0.3, 2.0), &device)).require_grad();
        let ours = group_norm(&norm, x.clone(), relu_after);
        let burns = if relu_after { relu(norm.forward(x.clone())) } else { norm.forward(x.clone()) };
        let what = format!("{groups} groups of {channels}, relu {relu_after}");
        let (ours_grads, burns_grads) = assert_output_and_input_gradient(ours, burns, &x, &what);
        for (name, param) in [("gamma", norm.gamma.as_ref().unwrap()), ("beta", norm.beta.as_ref().unwrap())] {
            let p = param.val();
            assert_close(
                p.grad(&ours_grads).unwrap(),
                p.grad(&burns_grads).unwrap(),
                &format!("{what}: {name} gradient"),
            );
        }
    }
}

#[test]
fn bilinear_resizing_gives_burns_outputs_and_gradients() {
    let device = cpu_autodiff_device();
    for (input, output) in [([3, 4], [24, 32]), ([6, 8], [24, 32]), ([5, 7], [5, 7]), ([8, 8], [3, 5])] {
        let x =
            Tensor::<4>::random([2, 3, input[0], input[1]], Distribution::Uniform(-1.0, 1.0), &device).require_grad();
        let what = format!("{input:?} to {output:?}");
        // planloc's CPU kernel, and the matrix-product form other devices run (their
        // interpolation has no backward).
        for (form, resize) in [("kernel", resize_bilinear as fn(_, _) -> _), ("products", resize_bilinear_by_products)]
        {
            let ours = resize(x.clone(), output);
            let options =
                InterpolateOptions::new(InterpolateMode::Bilinear).with_align_corners(false).with_output_size(output);
            let burns = interpolate(x.clone(), options);
            assert_output_and_input_gradient(ours, burns, &x, &format!("{what}, {form}"));
        }
    }
}

#[test]
fn without_autodiff_the_kernels_give_the_same_values_as_with_it() {
    let layer = conv([4, 4], 3, 1, 1, 4, true);
    let x = Tensor::<4>::from_data(
        TensorData::new((0..4 * 36).map(|i| (i as f32 * 0.3).sin()).collect(), [1, 4, 6, 6]),
        &cpu_device(),
    );
    let plain = conv2d(&layer.clone().valid(), x.clone());
    let tracked = conv2d(&layer, Tensor::from_data(x.into_data(), &cpu_autodiff_device()));
    assert_close(flat(plain), flat(tracked), "no-autodiff output");
}
