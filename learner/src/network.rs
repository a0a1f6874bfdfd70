//! The networks of SAC, defined once: the tanh-squashed Gaussian policy (used by the learner
//! for training and by the actors for inference), the twin Q critics, and the image encoder
//! of visual tasks (convolutions, then a spatial softmax).
//!
//! The tensor library (burn 0.22, CPU `flex` backend) is named here, in [`crate::params`],
//! [`crate::optim`], [`crate::sac`] and for its CPU device in the learner loop. It holds
//! the parameters (initialisation, checkpoints, the actors' copies) and differentiates the
//! SAC losses; the arithmetic of the networks themselves — the encoder's in [`crate::conv`],
//! the MLPs' in [`crate::dense`] — is plain slices and the GEMM of [`crate::gemm`], with
//! hand-written backward passes that hand their gradients to burn's `GradientsParams`.

pub use armrl_proto::ConvSpec;
use armrl_proto::FrameShape;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use std::sync::Arc;

/// log σ is squashed into [LOG_STD_MIN, LOG_STD_MAX] by default (CleanRL's bounds; the
/// published visual-reacher code and the PyTorch reference use [-10, 2]).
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

    /// The layers' weights and biases on the host, for [`crate::dense`].
    pub fn linears(&self) -> Vec<crate::dense::Linear> {
        self.layers
            .iter()
            .map(|l| {
                let [_, out] = l.weight.dims();
                crate::dense::Linear {
                    w: host_values(l.weight.val()),
                    b: biases(l.bias.as_ref(), out),
                }
            })
            .collect()
    }

    /// One Adam step of the layers' host copies `host` by the gradients `g` (moments kept
    /// in `adam` under the parameters' ids); [`Self::with_host`] then hands the values to
    /// the layers.
    pub fn adam_host(
        &self,
        host: &mut [crate::dense::Linear],
        g: &crate::dense::Grads,
        adam: &mut crate::optim::Adam,
        lr: f32,
    ) {
        for (((l, h), dw), db) in self.layers.iter().zip(host).zip(&g.dw).zip(&g.db) {
            adam.update(l.weight.id, &mut h.w, dw, lr);
            if let Some(b) = &l.bias {
                adam.update(b.id, &mut h.b, db, lr);
            }
        }
    }

    /// The same layers (same parameter ids) with the weights and biases of `host`.
    pub fn with_host(self, host: &[crate::dense::Linear]) -> Self {
        let layers = self
            .layers
            .into_iter()
            .zip(host)
            .map(|(mut l, h)| {
                l.weight = l.weight.map(|old| replaced(old, &h.w));
                l.bias = l.bias.map(|b| b.map(|old| replaced(old, &h.b)));
                l
            })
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

/// A tensor's elements on the host.
fn host_values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 parameters")
}

/// A layer's biases on the host (zeros for a layer without them).
fn biases(bias: Option<&burn::module::Param<Tensor<1>>>, n: usize) -> Vec<f32> {
    bias.map_or_else(|| vec![0.0; n], |b| host_values(b.val()))
}

/// A tensor of `old`'s shape, device and gradient tracking holding `values`.
fn replaced<const D: usize>(old: Tensor<D>, values: &[f32]) -> Tensor<D> {
    let (shape, device) = (old.shape(), old.device());
    let require_grad = old.is_require_grad();
    let new = Tensor::<D>::from_data(TensorData::new(values.to_vec(), shape), &device);
    if require_grad {
        new.require_grad()
    } else {
        new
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
/// order) and hands back features and, for training, weight gradients.
#[derive(Module, Debug)]
pub struct ImageEncoder {
    convs: Vec<Conv2d>,
    channels: usize,
    kernel: usize,
    strides: Vec<usize>,
}

/// What training needs of an encoder's forward pass (see [`ImageEncoder::encode_train`]).
pub struct EncoderTape {
    layers: Vec<crate::conv::Layer>,
    weights: Vec<(Vec<f32>, Vec<f32>)>,
    tape: crate::conv::Tape,
    /// The features, a leaf of the autodiff graph whose gradient
    /// [`ImageEncoder::gradients`] reads.
    pub features: Tensor<2>,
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

    fn layers(&self, images: &Images) -> Vec<crate::conv::Layer> {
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
    fn gemm_weights(&self) -> Vec<(Vec<f32>, Vec<f32>)> {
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

    /// Features of `images` as a leaf on the autodiff `device` that records its gradient,
    /// with the tape [`Self::gradients`] turns that gradient into the weights' with.
    pub fn encode_train(&self, images: &Images, device: &Device) -> EncoderTape {
        let layers = self.layers(images);
        let weights = self.gemm_weights();
        let mut tape = crate::conv::Tape::default();
        let f = crate::conv::forward(
            &layers,
            &weights,
            &images.data,
            images.n,
            rayon::current_num_threads(),
            Some(&mut tape),
        );
        let features = Tensor::from_data(TensorData::new(f, [images.n, 2 * self.channels]), device)
            .require_grad();
        EncoderTape {
            layers,
            weights,
            tape,
            features,
        }
    }

    /// Adds the gradients of every weight and bias to `grads`, given the backward pass
    /// `autodiff` of a loss that read `tape.features`. Nothing is added if the loss did not
    /// depend on them.
    pub fn gradients(
        &self,
        tape: &EncoderTape,
        autodiff: &burn::tensor::Gradients,
        grads: &mut burn::optim::GradientsParams,
    ) {
        let Some(d) = tape.features.grad(autodiff) else {
            return;
        };
        let device = d.device();
        let d = d.into_data().try_into_vec::<f32>().expect("f32 gradient");
        self.gradients_of(tape, &d, &device, grads);
    }

    /// [`Self::gradients`] given the features' gradient `d` [N, 2C] itself.
    pub fn gradients_of(
        &self,
        tape: &EncoderTape,
        d: &[f32],
        device: &Device,
        grads: &mut burn::optim::GradientsParams,
    ) {
        let device = device.clone();
        let layer_grads = crate::conv::backward(
            &tape.layers,
            &tape.weights,
            &tape.tape,
            d,
            rayon::current_num_threads(),
        );
        for ((conv, l), g) in self.convs.iter().zip(&tape.layers).zip(layer_grads) {
            let dw = crate::conv::from_gemm_layout(&g.dwm, l.c_out, l.c_in, l.k);
            let dw =
                Tensor::<4>::from_data(TensorData::new(dw, [l.c_out, l.c_in, l.k, l.k]), &device);
            grads.register(conv.weight.id, dw);
            if let Some(b) = &conv.bias {
                let db = Tensor::<1>::from_data(TensorData::new(g.db, [l.c_out]), &device);
                grads.register(b.id, db);
            }
        }
    }
}

/// π(a|s): an MLP to the mean and log σ of a Gaussian over pre-squash actions u, with
/// a = tanh(u).
#[derive(Module, Debug)]
pub struct Policy {
    mlp: Mlp,
    action_dim: usize,
    log_std_min: f32,
    log_std_max: f32,
}

impl Policy {
    /// A policy for `obs_dim` observations and `action_dim` actions, log σ in
    /// [[`LOG_STD_MIN`], [`LOG_STD_MAX`]].
    pub fn new(obs_dim: usize, hidden: &[usize], action_dim: usize, device: &Device) -> Self {
        Self {
            mlp: Mlp::new(obs_dim, hidden, 2 * action_dim, device),
            action_dim,
            log_std_min: LOG_STD_MIN,
            log_std_max: LOG_STD_MAX,
        }
    }

    /// The same policy with log σ squashed into [min, max].
    pub fn with_log_std_bounds(mut self, [min, max]: [f32; 2]) -> Self {
        self.log_std_min = min;
        self.log_std_max = max;
        self
    }

    /// Action dimension.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// (mean, log σ) of u, each [B, A]; log σ squashed into the policy's bounds.
    pub fn forward(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        self.head(self.mlp.forward(obs))
    }

    /// The MLP (its output is [mean, raw log σ], [B, 2A]).
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// The same policy with its MLP's values from `host` (see [`Mlp::with_host`]).
    pub fn with_host(mut self, host: &[crate::dense::Linear]) -> Self {
        self.mlp = self.mlp.with_host(host);
        self
    }

    /// (mean, log σ) from the MLP's output [B, 2A].
    pub fn head(&self, out: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let a = self.action_dim;
        let mean = out.clone().narrow(1, 0, a);
        let log_std = out.narrow(1, a, a).tanh();
        let (lo, hi) = (self.log_std_min, self.log_std_max);
        let log_std = (log_std + 1.0) * (0.5 * (hi - lo)) + lo;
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

    /// The MLP over [obs, action].
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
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

    /// The same critics with their MLPs' values from `host` (see [`Mlp::with_host`]).
    pub fn with_host(self, host: &[Vec<crate::dense::Linear>; 2]) -> Self {
        Self {
            q1: QNetwork {
                mlp: self.q1.mlp.with_host(&host[0]),
            },
            q2: QNetwork {
                mlp: self.q2.mlp.with_host(&host[1]),
            },
        }
    }

    /// Both critics' MLPs on the host.
    pub fn linears(&self) -> [Vec<crate::dense::Linear>; 2] {
        [self.q1.mlp.linears(), self.q2.mlp.linears()]
    }

    /// (Q1, Q2), each [B, 1].
    pub fn forward(&self, obs: Tensor<2>, action: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (
            self.q1.forward(obs.clone(), action.clone()),
            self.q2.forward(obs, action),
        )
    }
}

/// Everything that fixes the policy network's parameters; the learner and the actors build
/// the same from the run's shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyShape {
    /// Length of the state vector.
    pub obs_dim: usize,
    /// Length of the action.
    pub action_dim: usize,
    /// Hidden widths of the policy's (and each critic's) MLP.
    pub hidden: Vec<usize>,
    /// The image encoder's layers (`None` for state-only tasks).
    pub conv: Option<ConvSpec>,
    /// The frames the encoder reads.
    pub frame: FrameShape,
    /// Frames per stacked observation.
    pub frame_stack: usize,
    /// The policy's log σ range.
    pub log_std_bounds: [f32; 2],
}

/// Why a network cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShapeError {
    /// The encoder's convolutions leave no pixels.
    #[error(
        "an image of {width}x{height} is too small for {layers} convolutions of {kernel}x{kernel} with strides {strides:?}; use a larger image, fewer layers or smaller strides"
    )]
    ImageTooSmall {
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
        /// Conv layers.
        layers: usize,
        /// Kernel side.
        kernel: usize,
        /// Strides.
        strides: Vec<usize>,
    },
}

impl PolicyShape {
    /// A state-only network.
    pub fn state(obs_dim: usize, hidden: &[usize], action_dim: usize) -> Self {
        Self {
            obs_dim,
            action_dim,
            hidden: hidden.to_vec(),
            conv: None,
            frame: FrameShape::NONE,
            frame_stack: 1,
            log_std_bounds: [LOG_STD_MIN, LOG_STD_MAX],
        }
    }

    /// The shapes of a run: an encoder when its steps carry frames.
    pub fn of_run(ctx: &armrl_proto::RunContext) -> Result<Self, ShapeError> {
        let has_frames = ctx.spec.frame.bytes() > 0;
        let shape = Self {
            obs_dim: ctx.spec.obs_dim,
            action_dim: ctx.spec.action_dim,
            hidden: ctx.policy_hidden.clone(),
            conv: ctx.policy_encoder.clone().filter(|_| has_frames),
            frame: ctx.spec.frame,
            frame_stack: ctx.frame_stack.max(1),
            log_std_bounds: ctx.policy_log_std_bounds,
        };
        shape.check()?;
        Ok(shape)
    }

    /// The encoder's shape, if the network has one.
    pub fn encoder(&self) -> Option<EncoderShape> {
        self.conv
            .as_ref()
            .map(|c| EncoderShape::new(c, self.frame, self.frame_stack))
    }

    /// Refuses an encoder whose convolutions do not fit the image.
    pub fn check(&self) -> Result<(), ShapeError> {
        match self.encoder() {
            Some(e) if e.output_size().is_none() => Err(ShapeError::ImageTooSmall {
                width: e.width,
                height: e.height,
                layers: e.strides.len(),
                kernel: e.kernel,
                strides: e.strides,
            }),
            _ => Ok(()),
        }
    }

    /// Length of the MLPs' input: the encoder's features, then the state vector.
    pub fn features(&self) -> usize {
        self.obs_dim + self.encoder().map_or(0, |e| e.features())
    }

    /// Bytes of one stack of frames the policy reads (0 without an encoder).
    pub fn stack_bytes(&self) -> usize {
        if self.conv.is_some() {
            self.frame_stack * self.frame.bytes()
        } else {
            0
        }
    }
}

fn encoder(shape: &PolicyShape, device: &Device) -> Option<ImageEncoder> {
    shape
        .encoder()
        .map(|e| ImageEncoder::new(&e, device).expect("PolicyShape::check accepted the encoder"))
}

/// The MLPs' input: the encoder's features of `images` (if any, as constants), then `obs` —
/// the order of the published code.
pub fn features(
    encoder: Option<&ImageEncoder>,
    images: Option<&Images>,
    obs: Tensor<2>,
) -> Tensor<2> {
    match (encoder, images) {
        (Some(e), Some(x)) => Tensor::cat(vec![e.encode(x, &obs.device()), obs], 1),
        _ => obs,
    }
}

/// The acting network: an optional image encoder, then the policy MLP. Its flattened
/// parameters (encoder first) are what the learner publishes to the actors.
#[derive(Module, Debug)]
pub struct Actor {
    /// Image encoder (visual tasks).
    pub encoder: Option<ImageEncoder>,
    /// π over the encoder's features and the state vector.
    pub policy: Policy,
}

impl Actor {
    /// A fresh network of the given shape (the shape must have passed [`PolicyShape::check`]).
    pub fn new(shape: &PolicyShape, device: &Device) -> Self {
        Self {
            encoder: encoder(shape, device),
            policy: Policy::new(shape.features(), &shape.hidden, shape.action_dim, device)
                .with_log_std_bounds(shape.log_std_bounds),
        }
    }

    /// (mean, log σ) of u for states `obs` [B, O] and channels-last images [B, H, W, C] in [0, 1].
    pub fn forward(&self, obs: Tensor<2>, images: Option<&Images>) -> (Tensor<2>, Tensor<2>) {
        self.policy
            .forward(features(self.encoder.as_ref(), images, obs))
    }
}

/// The twin critics behind an optional image encoder of their own.
#[derive(Module, Debug)]
pub struct Critic {
    /// Image encoder (visual tasks), trained by the critic loss.
    pub encoder: Option<ImageEncoder>,
    /// Q1, Q2 over the encoder's features, the state vector and the action.
    pub twin: TwinQ,
}

impl Critic {
    /// Fresh critics of the given shape (the shape must have passed [`PolicyShape::check`]).
    pub fn new(shape: &PolicyShape, device: &Device) -> Self {
        Self {
            encoder: encoder(shape, device),
            twin: TwinQ::new(shape.features(), &shape.hidden, shape.action_dim, device),
        }
    }

    /// The encoder's features of `images`, then `obs`.
    pub fn features(&self, obs: Tensor<2>, images: Option<&Images>) -> Tensor<2> {
        features(self.encoder.as_ref(), images, obs)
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
    debug_assert_eq!(frames.len(), n * k * plane * c);
    let mut out = vec![0.0f32; frames.len()];
    // One pass over the source in its order: frame f of a stack fills channels 3f..3f+3
    // of every pixel.
    for (stack, dst) in frames
        .chunks_exact(k * plane * c)
        .zip(out.chunks_exact_mut(k * plane * c))
    {
        for (f, src) in stack.chunks_exact(plane * c).enumerate() {
            for (p, px) in src.chunks_exact(c).enumerate() {
                let base = p * k * c + f * c;
                for (ch, &v) in px.iter().enumerate() {
                    dst[base + ch] = f32::from(v) * (1.0 / 255.0);
                }
            }
        }
    }
    Images {
        data: out.into(),
        n,
        height: h,
        width: w,
        channels: k * c,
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
    actor: Actor,
    shape: PolicyShape,
    device: Device,
    layout_hash: u64,
    param_count: usize,
}

impl PolicyInference {
    /// An untrained policy of the given shape (weights arrive with [`Self::load_flat`]).
    pub fn new(shape: &PolicyShape) -> Result<Self, ShapeError> {
        shape.check()?;
        let device = Device::flex();
        let actor = Actor::new(shape, &device);
        let layout = crate::params::layout(&actor);
        Ok(Self {
            layout_hash: crate::params::layout_hash(&layout),
            param_count: layout.iter().map(|p| p.numel()).sum(),
            actor,
            shape: shape.clone(),
            device,
        })
    }

    /// Hash of the parameter layout, as carried by weights messages.
    pub fn layout_hash(&self) -> u64 {
        self.layout_hash
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.param_count
    }

    /// The network's shape.
    pub fn shape(&self) -> &PolicyShape {
        &self.shape
    }

    /// Replaces the weights by a flat vector in [`crate::params::flatten`] order.
    pub fn load_flat(&mut self, flat: &[f32]) -> Result<(), crate::params::ParamsError> {
        let actor = self.actor.clone();
        self.actor = crate::params::load_flat(actor, flat)?;
        Ok(())
    }

    /// (mean, log σ) of u for one observation — the state vector and, for visual tasks,
    /// its stack of frames (oldest first, [`PolicyShape::stack_bytes`] bytes) — written to
    /// the two slices.
    pub fn distribution(&self, obs: &[f32], frames: &[u8], mean: &mut [f32], log_std: &mut [f32]) {
        debug_assert_eq!(obs.len(), self.shape.obs_dim);
        let x = matrix(obs, 1, self.shape.obs_dim, &self.device);
        let images = self.shape.conv.as_ref().map(|_| {
            debug_assert_eq!(frames.len(), self.shape.stack_bytes());
            let (k, frame) = (self.shape.frame_stack, self.shape.frame);
            images_from_frames(frames, 1, k, frame)
        });
        let (m, s) = self.actor.forward(x, images.as_ref());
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
    use burn::tensor::activation::softmax;

    fn host(data: Vec<f32>, n: usize, height: usize, width: usize, channels: usize) -> Images {
        Images {
            data: data.into(),
            n,
            height,
            width,
            channels,
        }
    }

    /// The tensor library's own spatial softmax of NCHW maps, for reference.
    fn spatial_softmax_nchw(x: Tensor<4>) -> Tensor<2> {
        let [b, c, h, w] = x.dims();
        let device = x.device();
        let coord = |n: usize, i: usize| -1.0 + 2.0 * i as f32 / (n - 1) as f32;
        let xs: Vec<f32> = (0..h * w).map(|k| coord(w, k % w)).collect();
        let ys: Vec<f32> = (0..h * w).map(|k| coord(h, k / w)).collect();
        let pos_x = Tensor::<2>::from_data(TensorData::new(xs, [1, h * w]), &device);
        let pos_y = Tensor::<2>::from_data(TensorData::new(ys, [1, h * w]), &device);
        let p = softmax(x.reshape([b * c, h * w]), 1);
        let ex = (p.clone() * pos_x).sum_dim(1).reshape([b, c]);
        let ey = (p * pos_y).sum_dim(1).reshape([b, c]);
        Tensor::cat(vec![ex, ey], 1)
    }

    #[test]
    fn a_run_gets_an_encoder_only_when_its_steps_carry_frames_that_fit_it() {
        let ctx = |frame: FrameShape| armrl_proto::RunContext {
            run_id: "t".into(),
            shape: armrl_proto::ipc::RunShape {
                n_actors: 1,
                step_buffer: 8,
            },
            spec: armrl_proto::EnvSpec {
                obs_dim: 21,
                action_dim: 7,
                frame,
            },
            batch_size: 4,
            frame_stack: 3,
            policy_hidden: vec![8],
            policy_encoder: Some(ConvSpec {
                channels: 32,
                kernel: 3,
                strides: vec![2, 2, 2, 1],
            }),
            policy_log_std_bounds: [-10.0, 2.0],
            algorithm: armrl_proto::Algorithm::Sac,
            fragment_steps: 0,
        };
        // A state task ignores the configured encoder.
        let state = PolicyShape::of_run(&ctx(FrameShape::NONE)).unwrap();
        assert!(state.conv.is_none() && state.stack_bytes() == 0);
        assert_eq!(state.features(), 21);
        // 160×90 frames, 3 stacked: 9 input channels, 64 features beside the state.
        let rgb = |width, height| FrameShape {
            width,
            height,
            channels: 3,
        };
        let visual = PolicyShape::of_run(&ctx(rgb(160, 90))).unwrap();
        assert_eq!(visual.encoder().unwrap().in_channels, 9);
        assert_eq!(visual.features(), 21 + 64);
        assert_eq!(visual.stack_bytes(), 3 * 160 * 90 * 3);
        // Too small for four layers: refused with the sizes named.
        let err = PolicyShape::of_run(&ctx(rgb(16, 9)))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("16x9") && err.contains("[2, 2, 2, 1]"),
            "{err}"
        );
    }

    #[test]
    fn the_spatial_softmax_finds_where_a_channel_fires() {
        // A 1×1 identity convolution, so the features are the spatial softmax of the image.
        let l = crate::conv::layers(5, 9, 1, 1, 1, &[1]);
        let identity = vec![(vec![1.0], vec![0.0])];
        // One 5 × 9 map that is 0 but for a spike at row 1, column 6.
        let mut map = vec![0.0f32; 5 * 9];
        map[9 + 6] = 50.0;
        let v = crate::conv::forward(&l, &identity, &map, 1, 1, None);
        // x of column 6 of 9: -1 + 2·6/8 = 0.5; y of row 1 of 5: -1 + 2·1/4 = -0.5.
        assert!(
            (v[0] - 0.5).abs() < 1e-4 && (v[1] + 0.5).abs() < 1e-4,
            "{v:?}"
        );
        // A flat map has its expectation in the middle.
        let v = crate::conv::forward(&l, &identity, &[1.0; 45], 1, 1, None);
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
        let x = host(vec![0.5; 2 * 3 * 90 * 160], 2, 90, 160, 3);
        assert_eq!(enc.encode(&x, &device).dims(), [2, 64]);
        let tiny = EncoderShape {
            height: 9,
            width: 9,
            ..shape
        };
        assert!(tiny.output_size().is_none(), "too small for four layers");
    }

    #[test]
    fn the_encoder_is_the_tensor_librarys_convolutions_forward_and_backward() {
        // Same weights, same images: the features and every weight's gradient of a loss
        // Σ f ⊙ r equal those of burn's conv2d (NCHW), ReLU and autodiff.
        let device = Device::flex().autodiff();
        device.seed(7);
        let shape = EncoderShape {
            in_channels: 3,
            height: 13,
            width: 17,
            channels: 4,
            kernel: 3,
            strides: vec![2, 1],
        };
        let enc = ImageEncoder::new(&shape, &device).unwrap();
        let (b, h, w, c) = (2, 13, 17, 3);
        let data: Vec<f32> = (0..b * h * w * c)
            .map(|i| ((i * 37) % 17) as f32 / 17.0)
            .collect();
        let r: Vec<f32> = (0..b * 8).map(|i| ((i * 5) % 7) as f32 - 3.0).collect();
        let r = matrix(&r, b, 8, &device);

        let theirs = {
            let mut x =
                Tensor::<4>::from_data(TensorData::new(data.clone(), [b, h, w, c]), &device)
                    .permute([0, 3, 1, 2]);
            for (i, conv) in enc.convs.iter().enumerate() {
                if i > 0 {
                    x = relu(x);
                }
                x = conv.forward(x);
            }
            spatial_softmax_nchw(x)
        };
        let tape = enc.encode_train(&host(data, b, h, w, c), &device);
        let diff = (tape.features.clone() - theirs.clone())
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 1e-5, "features differ by {diff}");

        let g_theirs = (theirs * r.clone()).sum().backward();
        let g_ours = (tape.features.clone() * r).sum().backward();
        let mut ours = GradientsParams::new();
        enc.gradients(&tape, &g_ours, &mut ours);
        for conv in &enc.convs {
            let want = conv.weight.val().grad(&g_theirs).unwrap();
            let got = ours.get::<4>(conv.weight.id).unwrap();
            let scale = want.clone().abs().max().into_scalar::<f32>();
            let diff = (got - want).abs().max().into_scalar::<f32>();
            assert!(
                diff < 1e-4 * scale.max(1.0),
                "weight gradient differs by {diff}"
            );
            let b = conv.bias.as_ref().unwrap();
            let want = b.val().grad(&g_theirs).unwrap();
            let got = ours.get::<1>(b.id).unwrap();
            let diff = (got - want).abs().max().into_scalar::<f32>();
            assert!(diff < 1e-4, "bias gradient differs by {diff}");
        }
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
        let x = host(data, b, 16, 16, 1);
        let y = matrix(&target, b, 1, &device);
        let mut opt = AdamConfig::new().init();
        let loss_of = |m: &Head| {
            (m.out.forward(m.enc.encode(&x, &device)) - y.clone())
                .powi_scalar(2)
                .mean()
        };
        let first = loss_of(&model).into_scalar::<f32>();
        for _ in 0..200 {
            let tape = model.enc.encode_train(&x, &device);
            let l = (model.out.forward(tape.features.clone()) - y.clone())
                .powi_scalar(2)
                .mean();
            let mut autodiff = l.backward();
            let mut grads = GradientsParams::from_module(&mut autodiff, &model);
            model.enc.gradients(&tape, &autodiff, &mut grads);
            model = opt.step(3e-3, model, grads);
        }
        let last = loss_of(&model).into_scalar::<f32>();
        assert!(last < 0.2 * first, "loss {first} -> {last}");
    }
}
