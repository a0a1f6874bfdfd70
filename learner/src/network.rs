//! The networks of SAC, defined once: the tanh-squashed Gaussian policy (used by the learner
//! for training and by the actors for inference) and the twin Q critics.
//!
//! This file and [`crate::params`] are the only ones that name the tensor library (burn 0.22,
//! CPU `flex` backend); swapping it means changing these two.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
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
