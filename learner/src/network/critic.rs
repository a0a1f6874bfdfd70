//! SAC's twin Q critics, behind an optional image encoder of their own.

use super::{ImageEncoder, Images, Mlp, PolicyShape, features};
use burn::module::Module;
use burn::tensor::{Device, Tensor};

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
    pub fn with_host(self, host: &[Vec<crate::dense::HostLinear>; 2]) -> Self {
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
    pub fn linears(&self) -> [Vec<crate::dense::HostLinear>; 2] {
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
            encoder: shape.image_encoder(device),
            twin: TwinQ::new(shape.features(), &shape.hidden, shape.action_dim, device),
        }
    }

    /// The encoder's features of `images`, then `obs`.
    pub fn features(&self, obs: Tensor<2>, images: Option<&Images>) -> Tensor<2> {
        features(self.encoder.as_ref(), images, obs)
    }
}
