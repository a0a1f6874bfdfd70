//! The networks of SAC, defined once: the tanh-squashed Gaussian policy (used by the learner
//! for training and by the actors for inference), the twin Q critics, and the image encoder
//! of visual tasks (convolutions, then a spatial softmax).
//!
//! This file and [`crate::params`] are the only ones that name the tensor library (burn 0.22,
//! CPU `flex` backend); swapping it means changing these two.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor, TensorData};

/// log σ is squashed into [LOG_STD_MIN, LOG_STD_MAX] (CleanRL's bounds).
pub const LOG_STD_MIN: f32 = -5.0;
/// See [`LOG_STD_MIN`].
pub const LOG_STD_MAX: f32 = 2.0;

/// A multi-layer perceptron with ReLU between layers and a linear output.
#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    /// `input → hidden[0] → … → output`.
    pub fn new(input: usize, hidden: &[usize], output: usize, device: &Device) -> Self {
        let mut dims = vec![input];
        dims.extend_from_slice(hidden);
        dims.push(output);
        let layers = dims
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Self { layers }
    }

    /// Applies the layers.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }
}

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

/// Convolutions with ReLU, then a spatial softmax: for each channel, the softmax over its
/// feature map read as a distribution over pixel positions, and that distribution's
/// expected (x, y) in [-1, 1]² — 2 features per channel, "where" each filter fires.
#[derive(Module, Debug)]
pub struct ImageEncoder {
    convs: Vec<Conv2d>,
    out_height: usize,
    out_width: usize,
}

impl ImageEncoder {
    /// An encoder of the given shape; `None` if the image is too small for it.
    pub fn new(shape: &EncoderShape, device: &Device) -> Option<Self> {
        let (out_height, out_width) = shape.output_size()?;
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
            out_height,
            out_width,
        })
    }

    /// Features [B, 2C] of images [B, C_in, H, W] with values in [0, 1].
    pub fn forward(&self, mut x: Tensor<4>) -> Tensor<2> {
        for conv in &self.convs {
            x = relu(conv.forward(x));
        }
        spatial_softmax(x)
    }
}

/// The expected (x, y) ∈ [-1, 1]² of each channel's softmax over positions: [B, C, H, W] →
/// [B, 2C], all x first, then all y.
pub fn spatial_softmax(x: Tensor<4>) -> Tensor<2> {
    let [b, c, h, w] = x.dims();
    let device = x.device();
    let coord = |n: usize, i: usize| {
        if n == 1 {
            0.0
        } else {
            -1.0 + 2.0 * i as f32 / (n - 1) as f32
        }
    };
    let xs: Vec<f32> = (0..h * w).map(|k| coord(w, k % w)).collect();
    let ys: Vec<f32> = (0..h * w).map(|k| coord(h, k / w)).collect();
    let pos_x = Tensor::<2>::from_data(TensorData::new(xs, [1, h * w]), &device);
    let pos_y = Tensor::<2>::from_data(TensorData::new(ys, [1, h * w]), &device);
    let p = softmax(x.reshape([b * c, h * w]), 1);
    let ex = (p.clone() * pos_x).sum_dim(1).reshape([b, c]);
    let ey = (p * pos_y).sum_dim(1).reshape([b, c]);
    Tensor::cat(vec![ex, ey], 1)
}

/// π(a|s): an MLP to the mean and log σ of a Gaussian over pre-squash actions u, with
/// a = tanh(u).
#[derive(Module, Debug)]
pub struct Policy {
    mlp: Mlp,
    action_dim: usize,
}

impl Policy {
    /// A policy for `obs_dim` observations and `action_dim` actions.
    pub fn new(obs_dim: usize, hidden: &[usize], action_dim: usize, device: &Device) -> Self {
        Self {
            mlp: Mlp::new(obs_dim, hidden, 2 * action_dim, device),
            action_dim,
        }
    }

    /// Action dimension.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// (mean, log σ) of u, each [B, A]; log σ squashed into [LOG_STD_MIN, LOG_STD_MAX].
    pub fn forward(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let out = self.mlp.forward(obs);
        let a = self.action_dim;
        let mean = out.clone().narrow(1, 0, a);
        let log_std = out.narrow(1, a, a).tanh();
        let log_std = (log_std + 1.0) * (0.5 * (LOG_STD_MAX - LOG_STD_MIN)) + LOG_STD_MIN;
        (mean, log_std)
    }
}

/// Q(s, a): an MLP over the concatenation of observation and action.
#[derive(Module, Debug)]
pub struct QNetwork {
    mlp: Mlp,
}

impl QNetwork {
    /// A critic for the given shapes.
    pub fn new(obs_dim: usize, hidden: &[usize], action_dim: usize, device: &Device) -> Self {
        Self {
            mlp: Mlp::new(obs_dim + action_dim, hidden, 1, device),
        }
    }

    /// Q values, [B, 1].
    pub fn forward(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.mlp.forward(Tensor::cat(vec![obs, action], 1))
    }
}

/// The twin critics Q1, Q2, trained by one optimiser.
#[derive(Module, Debug)]
pub struct TwinQ {
    /// Q1.
    pub q1: QNetwork,
    /// Q2.
    pub q2: QNetwork,
}

impl TwinQ {
    /// Two independently initialised critics.
    pub fn new(obs_dim: usize, hidden: &[usize], action_dim: usize, device: &Device) -> Self {
        Self {
            q1: QNetwork::new(obs_dim, hidden, action_dim, device),
            q2: QNetwork::new(obs_dim, hidden, action_dim, device),
        }
    }

    /// (Q1, Q2), each [B, 1].
    pub fn forward(&self, obs: Tensor<2>, action: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (
            self.q1.forward(obs.clone(), action.clone()),
            self.q2.forward(obs, action),
        )
    }
}

/// A row-major [rows, cols] tensor from a slice.
pub fn matrix(data: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data.to_vec(), [rows, cols]), device)
}

/// The policy as the actors run it: on the plain CPU device, one observation at a time,
/// with the Gaussian sampled on the host from the actor's own RNG (so an actor's actions
/// depend only on its seed and its weights).
pub struct PolicyInference {
    policy: Policy,
    device: Device,
    obs_dim: usize,
    layout_hash: u64,
    param_count: usize,
}

impl PolicyInference {
    /// An untrained policy of the given shape (weights arrive with [`Self::load_flat`]).
    pub fn new(obs_dim: usize, hidden: &[usize], action_dim: usize) -> Self {
        let device = Device::flex();
        let policy = Policy::new(obs_dim, hidden, action_dim, &device);
        let layout = crate::params::layout(&policy);
        Self {
            layout_hash: crate::params::layout_hash(&layout),
            param_count: layout.iter().map(|p| p.numel()).sum(),
            policy,
            device,
            obs_dim,
        }
    }

    /// Hash of the parameter layout, as carried by weights messages.
    pub fn layout_hash(&self) -> u64 {
        self.layout_hash
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.param_count
    }

    /// Replaces the weights by a flat vector in [`crate::params::flatten`] order.
    pub fn load_flat(&mut self, flat: &[f32]) -> Result<(), crate::params::ParamsError> {
        let policy = self.policy.clone();
        self.policy = crate::params::load_flat(policy, flat)?;
        Ok(())
    }

    /// (mean, log σ) of u for one observation, written to the two slices.
    pub fn distribution(&self, obs: &[f32], mean: &mut [f32], log_std: &mut [f32]) {
        debug_assert_eq!(obs.len(), self.obs_dim);
        let x = matrix(obs, 1, self.obs_dim, &self.device);
        let (m, s) = self.policy.forward(x);
        let m = m.into_data().try_into_vec::<f32>().expect("f32 tensor");
        let s = s.into_data().try_into_vec::<f32>().expect("f32 tensor");
        mean.copy_from_slice(&m);
        log_std.copy_from_slice(&s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::optim::{AdamConfig, GradientsParams};

    fn images(data: Vec<f32>, shape: [usize; 4], device: &Device) -> Tensor<4> {
        Tensor::from_data(TensorData::new(data, shape), device)
    }

    #[test]
    fn the_spatial_softmax_finds_where_a_channel_fires() {
        let device = Device::flex();
        // One 5 × 9 map that is 0 but for a spike at row 1, column 6.
        let mut map = vec![0.0f32; 5 * 9];
        map[9 + 6] = 50.0;
        let f = spatial_softmax(images(map, [1, 1, 5, 9], &device));
        let v = f.into_data().try_into_vec::<f32>().unwrap();
        // x of column 6 of 9: -1 + 2·6/8 = 0.5; y of row 1 of 5: -1 + 2·1/4 = -0.5.
        assert!(
            (v[0] - 0.5).abs() < 1e-4 && (v[1] + 0.5).abs() < 1e-4,
            "{v:?}"
        );
        // A flat map has its expectation in the middle.
        let f = spatial_softmax(images(vec![1.0; 5 * 9], [1, 1, 5, 9], &device));
        let v = f.into_data().try_into_vec::<f32>().unwrap();
        assert!(v[0].abs() < 1e-5 && v[1].abs() < 1e-5, "{v:?}");
    }

    #[test]
    fn the_published_encoder_maps_a_160x90_image_to_64_features() {
        let shape = EncoderShape {
            in_channels: 3,
            height: 90,
            width: 160,
            channels: 32,
            kernel: 3,
            strides: vec![2, 2, 2, 1],
        };
        // 90×160 → 44×79 → 21×39 → 10×19 → 8×17.
        assert_eq!(shape.output_size(), Some((8, 17)));
        let device = Device::flex();
        let enc = ImageEncoder::new(&shape, &device).unwrap();
        let x = images(vec![0.5; 2 * 3 * 90 * 160], [2, 3, 90, 160], &device);
        assert_eq!(enc.forward(x).dims(), [2, 64]);
        let tiny = EncoderShape {
            height: 9,
            width: 9,
            ..shape
        };
        assert!(tiny.output_size().is_none(), "too small for four layers");
    }

    #[test]
    fn the_encoder_learns_where_a_bright_square_is() {
        // Regress the square's column from 16×16 images through encoder + linear head: the
        // gradient must reach the convolutions through the spatial softmax.
        let device = Device::flex().autodiff();
        device.seed(1);
        let shape = EncoderShape {
            in_channels: 1,
            height: 16,
            width: 16,
            channels: 8,
            kernel: 3,
            strides: vec![1, 1],
        };
        #[derive(Module, Debug)]
        struct Head {
            enc: ImageEncoder,
            out: Linear,
        }
        let mut model = Head {
            enc: ImageEncoder::new(&shape, &device).unwrap(),
            out: LinearConfig::new(16, 1).init(&device),
        };
        let b = 32;
        let mut data = vec![0.0f32; b * 256];
        let mut target = vec![0.0f32; b];
        for i in 0..b {
            let col = 2 + (i * 5) % 11;
            let row = 2 + (i * 3) % 11;
            for r in row..row + 3 {
                for c in col..col + 3 {
                    data[i * 256 + r * 16 + c] = 1.0;
                }
            }
            target[i] = (col as f32 + 1.0) / 8.0 - 1.0;
        }
        let x = images(data, [b, 1, 16, 16], &device);
        let y = matrix(&target, b, 1, &device);
        let mut opt = AdamConfig::new().init();
        let loss = |m: &Head| {
            (m.out.forward(m.enc.forward(x.clone())) - y.clone())
                .powi_scalar(2)
                .mean()
        };
        let first = loss(&model).into_scalar::<f32>();
        for _ in 0..200 {
            let l = loss(&model);
            let grads = GradientsParams::from_grads(l.backward(), &model);
            model = opt.step(3e-3, model, grads);
        }
        let last = loss(&model).into_scalar::<f32>();
        assert!(last < 0.2 * first, "loss {first} -> {last}");
    }
}
