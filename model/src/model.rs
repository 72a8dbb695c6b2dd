//! Fast-SCNN (Poudel et al. 2019) with group normalisation, as the paper's Keras port builds it
//! (`bfseg/models/fast_scnn.py`, `normalization_type="group"`): 1,775,110 trainable parameters
//! for 2 classes.
//!
//! ```text
//! image [N,3,H,W] ─ learning to downsample ─ [N,64,H/8,W/8] ──────────────┐
//!                   (conv 32 s2, DSConv 64 s2, DSConv 64 s2)              │ 1x1 conv 128 + GN
//!                          │                                              │
//!                   global feature extractor                              │
//!                   (bottlenecks 64 s2, 96 s2, 128 s1; x3, expansion 6)   │
//!                   pyramid pooling (bins 2, 4, 6, 8) ─ [N,640,H/32,W/32]  │
//!                          │ upsample x4, DSConv 128 (dilation 4), 1x1    │
//!                          └──────────────── add, GN, ReLU ───────────────┘
//!                                              │ features [N,128,H/8,W/8]
//!                   classifier (DSConv 128 x2, 1x1 conv to classes + GN), upsample x8
//!                                              │ logits [N,classes,H,W]
//! ```
//!
//! Every convolution is followed by group normalisation with `min(32, channels)` groups, except
//! where the Keras model has none: the pyramid-pooling convolutions and the 1x1 convolution of
//! the low-resolution fusion branch (whose sum is normalised). Two deliberate differences from
//! the Keras code, neither changing the parameter count: pyramid pooling uses adaptive average
//! pooling to `bin x bin` cells and a stride-1 convolution (the Keras code hard-codes pool sizes
//! for a 15x20 map and convolves with stride 2, which breaks for other input sizes), and
//! upsampling is bilinear rather than nearest-neighbour.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::module::adaptive_avg_pool2d;

use crate::fast_ops::{conv2d, group_norm, resize_bilinear};

use crate::rng::SplitMix64;

/// Name and version of the network in weight files and the fleet's model manifest. A robot
/// refuses weights of any other architecture.
pub const ARCHITECTURE: &str = "fast-scnn-gn/2";

/// The trainable parameter count the paper reports for its network (appendix, "Details on the
/// Segmentation Training"); [`FastScnnConfig::default`] builds exactly this many.
pub const PAPER_PARAMETER_COUNT: usize = 1_775_110;

/// Output channels of learning to downsample (conv, DSConv, DSConv).
const DOWNSAMPLE_CHANNELS: [usize; 3] = [32, 64, 64];
/// (output channels, stride of the first block) of the three bottleneck stages.
const BOTTLENECK_STAGES: [(usize, usize); 3] = [(64, 2), (96, 2), (128, 1)];
/// Bottleneck blocks per stage.
const BOTTLENECK_REPEATS: usize = 3;
/// Pyramid pooling cells per side.
const PYRAMID_BINS: [usize; 4] = [2, 4, 6, 8];
/// Channels of feature fusion and the classifier.
const FUSION_CHANNELS: usize = 128;
/// The whole network downsamples by this much; inputs must be multiples of it.
pub const INPUT_MULTIPLE: usize = 32;

/// The largest input side a network may have (a 4K image's height is 2160).
pub const MAX_INPUT_SIDE: usize = 4096;

/// Shape and initialisation of a [`FastScnn`].
#[derive(Config, Debug)]
pub struct FastScnnConfig {
    /// Output classes: 0 background (what the floorplan has), 1 foreground (clutter).
    #[config(default = 2)]
    pub num_classes: usize,
    /// Input channels (RGB).
    #[config(default = 3)]
    pub input_channels: usize,
    /// Group normalisation uses `min(max_groups, channels)` groups.
    #[config(default = 32)]
    pub max_groups: usize,
    /// Group normalisation epsilon (TensorFlow Addons' default).
    #[config(default = 1e-3)]
    pub group_norm_epsilon: f64,
    /// Expansion factor of the bottleneck blocks.
    #[config(default = 6)]
    pub expansion: usize,
    /// The image size the network is meant for (pixels, multiples of 32; the paper's 480x640).
    /// Recorded in weight files; `forward` accepts any multiple of 32.
    #[config(default = 480)]
    pub input_height: usize,
    /// See `input_height`.
    #[config(default = 640)]
    pub input_width: usize,
    /// Seed of the weight initialisation: the same seed gives the same initial weights.
    #[config(default = 0)]
    pub seed: u64,
}

impl Default for FastScnnConfig {
    fn default() -> Self {
        FastScnnConfig::new()
    }
}

impl FastScnnConfig {
    /// A freshly initialised network on `device` (weights drawn from `seed`: Glorot-uniform
    /// convolution kernels, zero biases, group-norm scale 1 and shift 0).
    ///
    /// # Panics
    ///
    /// Panics if `num_classes`, `input_channels`, `max_groups` or `expansion` is 0, or if
    /// `input_height`/`input_width` is not a positive multiple of 32.
    pub fn init(&self, device: &Device) -> FastScnn {
        let mut rng = SplitMix64::new(self.seed, 0x1417);
        self.build(device, Some(&mut rng))
    }

    /// The same network with burn's lazy default initialisation, to be overwritten by a record.
    pub(crate) fn init_for_loading(&self, device: &Device) -> FastScnn {
        self.build(device, None)
    }

    /// Checks the fields `init` needs; the message names the field. Sizes are bounded too: a
    /// weight file's header must not be able to ask for more memory than any real network.
    pub fn check(&self) -> Result<(), String> {
        for (name, value) in [
            ("num_classes", self.num_classes),
            ("input_channels", self.input_channels),
            ("max_groups", self.max_groups),
            ("expansion", self.expansion),
        ] {
            if value == 0 {
                return Err(format!("{name} is 0, must be at least 1"));
            }
        }
        if self.num_classes > 255 {
            return Err(format!("num_classes is {}, label masks hold at most 255", self.num_classes));
        }
        for (name, value) in [("input_height", self.input_height), ("input_width", self.input_width)] {
            if value == 0 || !value.is_multiple_of(INPUT_MULTIPLE) || value > MAX_INPUT_SIDE {
                return Err(format!(
                    "{name} is {value}, must be a positive multiple of {INPUT_MULTIPLE} up to {MAX_INPUT_SIDE}"
                ));
            }
        }
        // Also bounded: every one is a width or a count of tensors allocated at load.
        for (name, value, max) in [
            ("input_channels", self.input_channels, 16),
            ("max_groups", self.max_groups, 1024),
            ("expansion", self.expansion, 64),
        ] {
            if value > max {
                return Err(format!("{name} is {value}, at most {max}"));
            }
        }
        if !(self.group_norm_epsilon > 0.0 && self.group_norm_epsilon.is_finite()) {
            return Err(format!("group_norm_epsilon is {}, must be positive", self.group_norm_epsilon));
        }
        Ok(())
    }

    fn build(&self, device: &Device, rng: Option<&mut SplitMix64>) -> FastScnn {
        if let Err(problem) = self.check() {
            panic!("invalid FastScnnConfig: {problem}");
        }
        let mut b = Builder { device, rng, config: self };
        let [c1, c2, c3] = DOWNSAMPLE_CHANNELS;
        let downsample = LearningToDownsample {
            conv: b.conv_gn(self.input_channels, c1, 3, 2, true),
            dsconv1: b.dsconv_gn(c1, c2, 2, 1, true),
            dsconv2: b.dsconv_gn(c2, c3, 2, 1, true),
        };
        let mut bottlenecks = Vec::new();
        let mut channels = c3;
        for (out, stride) in BOTTLENECK_STAGES {
            for repeat in 0..BOTTLENECK_REPEATS {
                let stride = if repeat == 0 { stride } else { 1 };
                bottlenecks.push(b.bottleneck(channels, out, stride, repeat > 0));
                channels = out;
            }
        }
        let pyramid = PyramidPooling {
            convs: PYRAMID_BINS.iter().map(|_| b.conv(channels, channels, 3, 1, 1, 1, true)).collect(),
            bins: PYRAMID_BINS.to_vec(),
        };
        let pooled = channels * (1 + PYRAMID_BINS.len());
        let global = GlobalFeatureExtractor { bottlenecks, pyramid };
        let fusion = FeatureFusion {
            high_res: b.conv_gn(c3, FUSION_CHANNELS, 1, 1, false),
            low_res_depthwise: b.conv(pooled, pooled, 3, 1, 4, pooled, false),
            low_res_pointwise: b.conv(pooled, FUSION_CHANNELS, 1, 1, 1, 1, true),
            low_res_norm: b.norm(FUSION_CHANNELS),
            low_res_out: b.conv(FUSION_CHANNELS, FUSION_CHANNELS, 1, 1, 1, 1, true),
            norm: b.norm(FUSION_CHANNELS),
        };
        let classifier = Classifier {
            dsconv1: b.dsconv_gn(FUSION_CHANNELS, FUSION_CHANNELS, 1, 1, true),
            dsconv2: b.dsconv_gn(FUSION_CHANNELS, FUSION_CHANNELS, 1, 1, true),
            out: b.conv_gn(FUSION_CHANNELS, self.num_classes, 1, 1, false),
        };
        FastScnn {
            downsample,
            global,
            fusion,
            classifier,
            num_classes: self.num_classes,
            input_channels: self.input_channels,
            config: self.clone(),
        }
    }
}

/// Creates the layers, drawing the weights from one generator in construction order.
struct Builder<'a> {
    device: &'a Device,
    rng: Option<&'a mut SplitMix64>,
    config: &'a FastScnnConfig,
}

impl Builder<'_> {
    fn groups(&self, channels: usize) -> usize {
        // min(32, channels) as in the Keras model; fall back to a divisor for odd widths.
        let mut groups = self.config.max_groups.min(channels);
        while !channels.is_multiple_of(groups) {
            groups -= 1;
        }
        groups
    }

    fn norm(&mut self, channels: usize) -> GroupNorm {
        GroupNormConfig::new(self.groups(channels), channels)
            .with_epsilon(self.config.group_norm_epsilon)
            .init(self.device)
    }

    /// A square convolution with "same" padding (`dilation * (kernel - 1) / 2` on each side).
    #[allow(clippy::too_many_arguments)]
    fn conv(
        &mut self,
        input: usize,
        output: usize,
        kernel: usize,
        stride: usize,
        dilation: usize,
        groups: usize,
        bias: bool,
    ) -> Conv2d {
        let pad = dilation * (kernel - 1) / 2;
        let mut conv = Conv2dConfig::new([input, output], [kernel, kernel])
            .with_stride([stride, stride])
            .with_dilation([dilation, dilation])
            .with_groups(groups)
            .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
            .with_bias(bias)
            .init(self.device);
        if let Some(rng) = self.rng.as_deref_mut() {
            let fan_in = input / groups * kernel * kernel;
            let fan_out = output / groups * kernel * kernel;
            let limit = (6.0 / (fan_in + fan_out) as f64).sqrt();
            let shape = [output, input / groups, kernel, kernel];
            let values: Vec<f32> = (0..shape.iter().product()).map(|_| rng.symmetric(limit) as f32).collect();
            conv.weight = Param::from_tensor(Tensor::from_data(TensorData::new(values, shape), self.device));
            if bias {
                conv.bias = Some(Param::from_tensor(Tensor::zeros([output], self.device)));
            }
        }
        conv
    }

    fn conv_gn(&mut self, input: usize, output: usize, kernel: usize, stride: usize, relu: bool) -> ConvGn {
        ConvGn { conv: self.conv(input, output, kernel, stride, 1, 1, true), norm: self.norm(output), relu }
    }

    /// Depthwise-separable convolution as Keras' `SeparableConv2D`: a 3x3 depthwise kernel
    /// without bias, then a 1x1 pointwise convolution with bias; then group norm.
    fn dsconv_gn(&mut self, input: usize, output: usize, stride: usize, dilation: usize, relu: bool) -> DsConvGn {
        DsConvGn {
            depthwise: self.conv(input, input, 3, stride, dilation, input, false),
            pointwise: self.conv(input, output, 1, 1, 1, 1, true),
            norm: self.norm(output),
            relu,
        }
    }

    fn bottleneck(&mut self, input: usize, output: usize, stride: usize, residual: bool) -> Bottleneck {
        let hidden = input * self.config.expansion;
        Bottleneck {
            expand: self.conv_gn(input, hidden, 1, 1, true),
            depthwise: self.conv(hidden, hidden, 3, stride, 1, hidden, true),
            depthwise_norm: self.norm(hidden),
            project: self.conv_gn(hidden, output, 1, 1, false),
            residual: residual && input == output && stride == 1,
        }
    }
}

/// Convolution, group norm, optional ReLU.
#[derive(Module, Debug)]
pub struct ConvGn {
    conv: Conv2d,
    norm: GroupNorm,
    relu: bool,
}

impl ConvGn {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        group_norm(&self.norm, conv2d(&self.conv, x), self.relu)
    }
}

/// Depthwise-separable convolution, group norm, optional ReLU.
#[derive(Module, Debug)]
pub struct DsConvGn {
    depthwise: Conv2d,
    pointwise: Conv2d,
    norm: GroupNorm,
    relu: bool,
}

impl DsConvGn {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        group_norm(&self.norm, conv2d(&self.pointwise, conv2d(&self.depthwise, x)), self.relu)
    }
}

/// Inverted residual (MobileNetV2) block: 1x1 expand, 3x3 depthwise, 1x1 project.
#[derive(Module, Debug)]
pub struct Bottleneck {
    expand: ConvGn,
    depthwise: Conv2d,
    depthwise_norm: GroupNorm,
    project: ConvGn,
    residual: bool,
}

impl Bottleneck {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = self.expand.forward(x.clone());
        let y = group_norm(&self.depthwise_norm, conv2d(&self.depthwise, y), true);
        let y = self.project.forward(y);
        if self.residual { y + x } else { y }
    }
}

/// Pyramid pooling: the input and, per bin size, average-pooled, convolved and upsampled copies.
#[derive(Module, Debug)]
pub struct PyramidPooling {
    convs: Vec<Conv2d>,
    bins: Vec<usize>,
}

impl PyramidPooling {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, height, width] = x.dims();
        let mut parts = vec![x.clone()];
        for (conv, &bin) in self.convs.iter().zip(&self.bins) {
            let pooled = conv2d(conv, adaptive_avg_pool2d(x.clone(), [bin, bin]));
            parts.push(upsample(pooled, [height, width]));
        }
        Tensor::cat(parts, 1)
    }
}

/// Three strided convolutions to 1/8 of the input size.
#[derive(Module, Debug)]
pub struct LearningToDownsample {
    conv: ConvGn,
    dsconv1: DsConvGn,
    dsconv2: DsConvGn,
}

/// Bottlenecks to 1/32 of the input size, then pyramid pooling.
#[derive(Module, Debug)]
pub struct GlobalFeatureExtractor {
    bottlenecks: Vec<Bottleneck>,
    pyramid: PyramidPooling,
}

/// Adds the 1/8 features and the upsampled global features.
#[derive(Module, Debug)]
pub struct FeatureFusion {
    high_res: ConvGn,
    low_res_depthwise: Conv2d,
    low_res_pointwise: Conv2d,
    low_res_norm: GroupNorm,
    low_res_out: Conv2d,
    norm: GroupNorm,
}

/// Two DSConvs and a 1x1 convolution to class scores.
#[derive(Module, Debug)]
pub struct Classifier {
    dsconv1: DsConvGn,
    dsconv2: DsConvGn,
    out: ConvGn,
}

/// The segmentation network. Build it with [`FastScnnConfig::init`] or load it with
/// [`crate::load`]; train it with [`crate::train`].
#[derive(Module, Debug)]
pub struct FastScnn {
    downsample: LearningToDownsample,
    global: GlobalFeatureExtractor,
    fusion: FeatureFusion,
    classifier: Classifier,
    num_classes: usize,
    input_channels: usize,
    #[module(skip)]
    config: FastScnnConfig,
}

impl FastScnn {
    /// Class scores (logits, before softmax) for a batch of images.
    ///
    /// `images`: `[N, 3, H, W]`, RGB, float in `0..=1` (the byte value / 255, no mean or
    /// standard-deviation normalisation, as the paper's Keras model takes them); `H` and `W`
    /// positive multiples of 32. Returns `[N, num_classes, H, W]`.
    ///
    /// # Panics
    ///
    /// Panics if the channel count is wrong or `H`/`W` is not a positive multiple of 32.
    pub fn forward(&self, images: Tensor<4>) -> Tensor<4> {
        self.forward_with_features(images).0
    }

    /// Like [`forward`](Self::forward), also returning the features before the classifier
    /// (the fused features after group norm and ReLU, `[N, 128, H/8, W/8]`), the layer the
    /// paper's feature distillation compares.
    pub fn forward_with_features(&self, images: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let [_, _, height, width] = images.dims();
        let (scores, features) = self.coarse_scores_and_features(images);
        (upsample(scores, [height, width]), features)
    }

    /// Class scores at 1/8 of the input size (`[N, num_classes, H/8, W/8]`): what
    /// [`forward`](Self::forward) resizes bilinearly to the input size. Inference that wants
    /// labels at another size (a camera's) resizes these itself and saves the full-size scores
    /// ([`crate::segment_to_sizes`]).
    pub fn forward_coarse(&self, images: Tensor<4>) -> Tensor<4> {
        self.coarse_scores_and_features(images).0
    }

    fn coarse_scores_and_features(&self, images: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let [_, channels, height, width] = images.dims();
        assert_eq!(channels, self.input_channels, "FastScnn takes {} input channels", self.input_channels);
        assert!(
            height > 0 && width > 0 && height.is_multiple_of(INPUT_MULTIPLE) && width.is_multiple_of(INPUT_MULTIPLE),
            "FastScnn input is {height}x{width}, each side must be a positive multiple of {INPUT_MULTIPLE}"
        );
        let d = &self.downsample;
        let high = d.dsconv2.forward(d.dsconv1.forward(d.conv.forward(images)));
        let mut global = high.clone();
        for block in &self.global.bottlenecks {
            global = block.forward(global);
        }
        let global = self.global.pyramid.forward(global);

        let f = &self.fusion;
        let [_, _, high_h, high_w] = high.dims();
        let low = upsample(global, [high_h, high_w]);
        let low = conv2d(&f.low_res_pointwise, conv2d(&f.low_res_depthwise, low));
        let low = conv2d(&f.low_res_out, group_norm(&f.low_res_norm, low, true));
        let features = group_norm(&f.norm, f.high_res.forward(high) + low, true);

        let c = &self.classifier;
        let scores = c.out.forward(c.dsconv2.forward(c.dsconv1.forward(features.clone())));
        (scores, features)
    }

    /// Number of output classes.
    pub fn num_classes(&self) -> usize {
        self.num_classes
    }

    /// The configuration the network was built from.
    pub fn config(&self) -> &FastScnnConfig {
        &self.config
    }

    /// The same network with another intended input size (what the weight file's manifest
    /// records and a robot runs it at); the weights do not depend on it.
    pub fn with_input_size(mut self, height: usize, width: usize) -> FastScnn {
        self.config.input_height = height;
        self.config.input_width = width;
        self
    }

    /// The device the weights live on (with autodiff if the model is in training mode).
    pub fn device(&self) -> Device {
        self.downsample.conv.conv.weight.val().device()
    }
}

/// Every parameter of the network is trained; this counts them (scalars, not tensors).
pub fn trainable_parameter_count(model: &FastScnn) -> usize {
    model.num_params()
}

/// Bilinear resize with half-pixel centres (`align_corners = false`).
fn upsample(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    if [h, w] == size {
        return x;
    }
    resize_bilinear(x, size)
}
