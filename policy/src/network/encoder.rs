//! The image encoder of visual tasks: convolutions, then a spatial softmax; and the images
//! it reads, built from the actors' stacked camera frames.

use super::mlp::{biases, host_values};
use armrl_proto::{ConvSpec, FrameShape};
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::{Device, Tensor, TensorData};
use std::sync::Arc;

/// The image encoder's shape: `channels` filters of `kernel × kernel` per layer, one layer
/// per stride. Seed 000's published code: 32 channels, 3×3, strides 2, 2, 2, 1.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncoderShape {
    /// Input channels (3 × stacked frames).
    pub in_channels: usize,
    /// Input height, pixels.
    pub height: usize,
    /// Input width, pixels.
    pub width: usize,
    /// Filters per layer.
    pub channels: usize,
    /// Kernel side.
    pub kernel: usize,
    /// Stride of each layer.
    pub strides: Vec<usize>,
}

impl EncoderShape {
    /// The encoder `conv` over stacks of `frame_stack` frames of shape `frame`.
    pub fn new(conv: &ConvSpec, frame: FrameShape, frame_stack: usize) -> Self {
        Self {
            in_channels: frame.channels * frame_stack,
            height: frame.height,
            width: frame.width,
            channels: conv.channels,
            kernel: conv.kernel,
            strides: conv.strides.clone(),
        }
    }

    /// Height and width of the last feature map ("valid" convolutions).
    pub fn output_size(&self) -> Option<(usize, usize)> {
        let (mut h, mut w) = (self.height, self.width);
        for &s in &self.strides {
            if h < self.kernel || w < self.kernel || s == 0 {
                return None;
            }
            h = (h - self.kernel) / s + 1;
            w = (w - self.kernel) / s + 1;
        }
        Some((h, w))
    }

    /// Length of the feature vector: an (x, y) expectation per channel.
    pub fn features(&self) -> usize {
        2 * self.channels
    }
}

/// Channels-last images on the host, [N, H, W, C] with values in [0, 1]; shared, so a batch
/// and its plain-device copy hold one buffer.
#[derive(Debug, Clone)]
pub struct Images {
    /// The pixels.
    pub data: Arc<[f32]>,
    /// Images.
    pub n: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// Channels (3 per stacked frame).
    pub channels: usize,
}

/// Convolutions with ReLU between them, then a spatial softmax: for each channel, the softmax
/// over its feature map read as a distribution over pixel positions, and that distribution's
/// expected (x, y) in [-1, 1]² — 2 features per channel, "where" each filter fires.
///
/// The parameters live here as the tensor library's modules (so they flatten, average and
/// checkpoint like every other network's, in PyTorch's [C_out, C_in, k, k] layout); the
/// arithmetic is [`crate::conv`]'s, which takes channels-last images (the camera's byte
/// order) and hands back features (and, for the learner, weight gradients).
#[derive(Module, Debug)]
pub struct ImageEncoder {
    convs: Vec<Conv2d>,
    channels: usize,
    kernel: usize,
    strides: Vec<usize>,
}

impl ImageEncoder {
    /// An encoder of the given shape; `None` if the image is too small for it.
    pub fn new(shape: &EncoderShape, device: &Device) -> Option<Self> {
        shape.output_size()?;
        let mut c_in = shape.in_channels;
        let convs = shape
            .strides
            .iter()
            .map(|&s| {
                let conv = Conv2dConfig::new([c_in, shape.channels], [shape.kernel, shape.kernel])
                    .with_stride([s, s])
                    .init(device);
                c_in = shape.channels;
                conv
            })
            .collect();
        Some(Self {
            convs,
            channels: shape.channels,
            kernel: shape.kernel,
            strides: shape.strides.clone(),
        })
    }

    /// The convolutions (the learner's optimiser steps them by their parameter ids).
    pub fn convs(&self) -> &[Conv2d] {
        &self.convs
    }

    /// Filters per convolution (the features are 2 per filter).
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// The convolutions' shapes for `images`.
    pub fn layers(&self, images: &Images) -> Vec<crate::conv::Layer> {
        crate::conv::layers(
            images.height,
            images.width,
            images.channels,
            self.channels,
            self.kernel,
            &self.strides,
        )
    }

    /// Each layer's weights in the GEMM's layout, and its biases.
    pub fn gemm_weights(&self) -> Vec<(Vec<f32>, Vec<f32>)> {
        self.convs
            .iter()
            .map(|conv| {
                let [c_out, c_in, k, _] = conv.weight.dims();
                let w = host_values(conv.weight.val());
                let b = biases(conv.bias.as_ref(), c_out);
                (crate::conv::to_gemm_layout(&w, c_out, c_in, k), b)
            })
            .collect()
    }

    /// Features [N, 2C] of `images`, as constants on `device`.
    pub fn encode(&self, images: &Images, device: &Device) -> Tensor<2> {
        let f = crate::conv::forward(
            &self.layers(images),
            &self.gemm_weights(),
            &images.data,
            images.n,
            rayon::current_num_threads(),
            None,
        );
        Tensor::from_data(TensorData::new(f, [images.n, 2 * self.channels]), device)
    }
}

/// Channels-last images [N, H, W, 3K] in [0, 1] from N stacks of K frames of `frame` bytes
/// each (row-major RGB, oldest frame first): channel 3k + c is colour c of frame k.
pub fn images_from_frames(
    frames: &[u8],
    n: usize,
    frame_stack: usize,
    frame: FrameShape,
) -> Images {
    let (h, w, c, k) = (frame.height, frame.width, frame.channels, frame_stack);
    let plane = h * w;
    assert_eq!(frames.len(), n * k * plane * c, "n whole stacks of frames");
    let mut data = Arc::<[f32]>::new_uninit_slice(frames.len());
    let out = Arc::get_mut(&mut data).expect("a new Arc is unique");
    const SCALE: f32 = 1.0 / 255.0;
    if k == 1 {
        // One frame per image: the same order, value for value.
        for (d, &v) in out.iter_mut().zip(frames) {
            d.write(f32::from(v) * SCALE);
        }
    } else {
        // One pass over the source in its order: frame f of a stack fills channels
        // f·c..(f + 1)·c of every pixel.
        for (stack, dst) in frames
            .chunks_exact(k * plane * c)
            .zip(out.chunks_exact_mut(k * plane * c))
        {
            for (f, src) in stack.chunks_exact(plane * c).enumerate() {
                for (px, d) in src.chunks_exact(c).zip(dst.chunks_exact_mut(k * c)) {
                    for (d, &v) in d[f * c..(f + 1) * c].iter_mut().zip(px) {
                        d.write(f32::from(v) * SCALE);
                    }
                }
            }
        }
    }
    // SAFETY: every element was written above: the stacks cover `out` exactly (n whole
    // stacks, asserted), and within a stack pixel p of frame f fills channels f·c.. of
    // pixel p, for every p < plane and f < k.
    let data = unsafe { data.assume_init() };
    Images {
        data,
        n,
        height: h,
        width: w,
        channels: k * c,
    }
}
