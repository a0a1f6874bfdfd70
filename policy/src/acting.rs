//! The policy an actor, `armrl eval` and the Python package act with, for either algorithm:
//! SAC's tanh-squashed Gaussian (an MLP to μ and log σ, behind the image encoder of visual
//! tasks) or PPO's Gaussian with a free log σ — one type, one sampling rule, one rule for
//! what the environment is given.

use crate::checkpoint;
use crate::gaussian::{GaussianPolicy, log_prob};
use crate::network::{PolicyInference, PolicyShape, ShapeError};
use crate::params::ParamsError;
use armrl_proto::Algorithm;
use std::path::Path;

/// A policy's network, with the buffers one observation's distribution is written to.
pub struct Acting {
    network: Network,
    mean: Vec<f32>,
    log_std: Vec<f32>,
}

enum Network {
    Sac(PolicyInference),
    Ppo(GaussianPolicy),
}

/// A pre-tanh mean beyond which SAC's squashed action is within 0.036 of its bound.
pub const SAC_SATURATED_MEAN: f32 = 2.0;

impl Acting {
    /// An untrained policy of `algorithm` for the network `shape` (weights arrive with
    /// [`Self::load_flat`]; PPO's are all zero until then).
    pub fn new(algorithm: Algorithm, shape: &PolicyShape) -> Result<Self, ShapeError> {
        let network = match algorithm {
            Algorithm::Sac => Network::Sac(PolicyInference::new(shape)?),
            Algorithm::Ppo => Network::Ppo(GaussianPolicy::new(
                shape.obs_dim,
                &shape.hidden,
                shape.action_dim,
            )),
        };
        Ok(Self {
            network,
            mean: vec![0.0; shape.action_dim],
            log_std: vec![0.0; shape.action_dim],
        })
    }

    /// The policy of the checkpoint at `path` for the network `shape`: for SAC its averaged
    /// weights where the checkpoint has them and `averaged` asks for them (the second value
    /// says whether they were).
    pub fn from_checkpoint(
        algorithm: Algorithm,
        shape: &PolicyShape,
        path: &Path,
        averaged: bool,
    ) -> Result<(Self, bool), CheckpointError> {
        let mut policy = Self::new(algorithm, shape)?;
        let (flat, averaged) = match algorithm {
            Algorithm::Sac => checkpoint::load_sac(path, shape, averaged)?,
            Algorithm::Ppo => {
                let flat =
                    checkpoint::load_ppo(path, shape.obs_dim, &shape.hidden, shape.action_dim)?;
                (flat, false)
            }
        };
        policy.load_flat(&flat)?;
        Ok((policy, averaged))
    }

    /// The algorithm it acts for.
    pub fn algorithm(&self) -> Algorithm {
        match self.network {
            Network::Sac(_) => Algorithm::Sac,
            Network::Ppo(_) => Algorithm::Ppo,
        }
    }

    /// Hash of the parameter layout, as weights messages carry it.
    pub fn layout_hash(&self) -> u64 {
        match &self.network {
            Network::Sac(p) => p.layout_hash(),
            Network::Ppo(p) => p.layout_hash(),
        }
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        match &self.network {
            Network::Sac(p) => p.param_count(),
            Network::Ppo(p) => p.param_count(),
        }
    }

    /// Replaces the weights by a flat vector in weights-message order.
    pub fn load_flat(&mut self, flat: &[f32]) -> Result<(), ParamsError> {
        match &mut self.network {
            Network::Sac(p) => p.load_flat(flat),
            Network::Ppo(p) => p.load_flat(flat),
        }
    }

    /// Draws the action for observation `obs` and frame stack `frames` (empty for a policy
    /// without an image encoder) into `action`, with `noise` giving one standard normal per
    /// action component in order (`None`: the distribution's mean): SAC's tanh(μ + σ·ε), in
    /// [−1, 1]; PPO's μ + σ·ε, unbounded (what it trains on; [`Self::env_action`] clips it).
    /// Returns log π(action) for PPO (the behaviour policy's, sent with every step), 0 for
    /// SAC.
    pub fn draw(
        &mut self,
        obs: &[f32],
        frames: &[u8],
        mut noise: Option<&mut dyn FnMut() -> f32>,
        action: &mut [f32],
    ) -> f32 {
        let (mean, log_std) = (&mut self.mean, &mut self.log_std);
        match &mut self.network {
            Network::Sac(p) => p.distribution(obs, frames, mean, log_std),
            Network::Ppo(p) => p.distribution(obs, mean, log_std),
        }
        let squash = matches!(self.network, Network::Sac(_));
        for ((a, m), s) in action.iter_mut().zip(mean.iter()).zip(log_std.iter()) {
            let x = match noise.as_mut() {
                Some(n) => m + s.exp() * n(),
                None => *m,
            };
            *a = if squash { x.tanh() } else { x };
        }
        if squash {
            0.0
        } else {
            log_prob(action, mean, log_std)
        }
    }

    /// What the environment is given for a drawn `action`: PPO's sample clipped to the action
    /// box [−1, 1] (into `clipped`), SAC's squashed one as it is.
    pub fn env_action<'a>(&self, action: &'a [f32], clipped: &'a mut [f32]) -> &'a [f32] {
        match self.network {
            Network::Sac(_) => action,
            Network::Ppo(_) => {
                for (c, a) in clipped.iter_mut().zip(action) {
                    *c = a.clamp(-1.0, 1.0);
                }
                clipped
            }
        }
    }

    /// The distribution's mean and log σ of the last observation drawn for, before SAC's
    /// squash or PPO's clip.
    pub fn last_distribution(&self) -> (&[f32], &[f32]) {
        (&self.mean, &self.log_std)
    }

    /// The mean beyond which an action component counts as saturated: SAC's
    /// [`SAC_SATURATED_MEAN`] (tanh is flat there), PPO's action bound 1 (the environment
    /// clips beyond it).
    pub fn saturation_bound(&self) -> f32 {
        match self.network {
            Network::Sac(_) => SAC_SATURATED_MEAN,
            Network::Ppo(_) => 1.0,
        }
    }
}

/// Why a policy could not be loaded from a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The run's shapes make no network.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// The checkpoint cannot be read or does not fit the network.
    #[error(transparent)]
    Params(#[from] ParamsError),
}
