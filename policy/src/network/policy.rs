//! SAC's tanh-squashed Gaussian policy, the shape that fixes its parameters, and the acting
//! network (an optional image encoder, then the policy) that the actors receive.

use super::encoder::{EncoderShape, ImageEncoder, Images};
use super::mlp::Mlp;
use super::{LOG_STD_MAX, LOG_STD_MIN};
use armrl_proto::{ConvSpec, FrameShape};
use burn::module::Module;
use burn::tensor::{Device, Tensor};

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
    pub fn with_host(mut self, host: &[crate::dense::HostLinear]) -> Self {
        self.mlp = self.mlp.with_host(host);
        self
    }

    /// The bounds of log σ, [min, max].
    pub fn log_std_bounds(&self) -> [f32; 2] {
        [self.log_std_min, self.log_std_max]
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

    /// A fresh image encoder of this shape, if it has one (the shape must have passed
    /// [`Self::check`]).
    pub fn image_encoder(&self, device: &Device) -> Option<ImageEncoder> {
        self.encoder().map(|e| {
            ImageEncoder::new(&e, device).expect("PolicyShape::check accepted the encoder")
        })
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
            encoder: shape.image_encoder(device),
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
