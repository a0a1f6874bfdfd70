//! armrl learner: SAC on the CPU. It keeps a few sample requests in flight to replay, runs
//! one SAC update per batch, publishes the acting network's parameters (the policy and, for
//! visual tasks, its image encoder) to the actors every few updates with a version number,
//! and writes safetensors checkpoints.

pub mod conv;
pub mod dense;
pub mod gemm;
pub mod network;
pub mod normalise;
pub mod optim;
pub mod params;
pub mod ppo;
pub mod sac;
mod service;

pub use service::{
    LearnerError, LearnerSummary, PolicyAverage, Resume, checkpoint_path, checkpoints,
    load_policy_checkpoint, load_policy_checkpoint_as, run,
};

/// The image encoder of visual tasks (ignored by state-only tasks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderConfig {
    /// Filters per convolution (default: `32`, the published code's).
    pub channels: usize,
    /// Kernel side of every convolution (default: `3`).
    pub kernel: usize,
    /// One convolution per stride, "valid" padding, ReLU between, then a spatial softmax to
    /// 2 features per filter (default: `[2, 2, 2, 1]`).
    pub strides: Vec<usize>,
    /// One encoder trained by the critic loss and read by the policy without gradient, as
    /// the published code (after SAC-AE) does; `false` gives the policy a second encoder
    /// trained by the policy loss (default: `true`).
    pub shared: bool,
    /// Polyak coefficient of the target critics' encoder; `null` means the learner's `tau`
    /// (default: `null`).
    pub tau: Option<f32>,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self {
            channels: 32,
            kernel: 3,
            strides: vec![2, 2, 2, 1],
            shared: true,
            tau: None,
        }
    }
}

impl EncoderConfig {
    /// The layers, as every role is told them.
    pub fn conv(&self) -> network::ConvSpec {
        network::ConvSpec {
            channels: self.channels,
            kernel: self.kernel,
            strides: self.strides.clone(),
        }
    }
}

use serde::{Deserialize, Serialize};

/// The learner section of an experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Hidden layer widths of the policy and of each critic (default: `[256, 256]`).
    pub hidden: Vec<usize>,
    /// The image encoder of visual tasks, in front of both MLPs.
    pub encoder: EncoderConfig,
    /// The policy's log σ is squashed into this range (default: `[-5.0, 2.0]`, CleanRL's;
    /// the published visual-reacher code uses `[-10.0, 2.0]`).
    pub log_std_bounds: [f32; 2],
    /// Transitions per update (default: `256`).
    pub batch_size: usize,
    /// Discount γ (default: `0.99`).
    pub gamma: f32,
    /// Polyak coefficient τ of the target critics (default: `0.005`).
    pub tau: f32,
    /// Adam learning rate of the policy (default: `3e-4`).
    pub actor_lr: f64,
    /// Adam learning rate of the critics (default: `3e-4`).
    pub critic_lr: f64,
    /// Adam learning rate of log α (default: `3e-4`).
    pub alpha_lr: f64,
    /// Initial entropy temperature α (default: `1.0`).
    pub init_alpha: f32,
    /// Target entropy H̄; `null` means SAC's −|A| (default: `null`).
    pub target_entropy: Option<f32>,
    /// Normalise observations, x̂ = (x − μ) / σ per feature, with μ and σ fixed from the
    /// first 4,096 sampled observations (those batches train nothing); the actors receive
    /// the policy with the normaliser folded into its first layer (default: `false`).
    pub normalise_observations: bool,
    /// Checkpoints also carry an exponential moving average of the acting network over
    /// about this many updates, which `armrl eval` evaluates (actors act with the newest
    /// weights); 0: none, evaluation reads the newest (default: `0`).
    pub policy_average_updates: u64,
    /// Threads of the tensor library's pool in the learner process (default: `1`; on small
    /// shared machines more threads are often slower).
    pub threads: usize,
    /// Publish the policy's weights every this many updates (default: `10`).
    pub publish_weights_every: u64,
    /// Publish learner statistics every this many updates (default: `50`).
    pub stats_every: u64,
    /// Write a checkpoint every this many updates; one is always written at the end
    /// (default: `10000`).
    pub checkpoint_every: u64,
    /// Checkpoints kept on disk, newest first (default: `3`).
    pub keep_checkpoints: usize,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            encoder: EncoderConfig::default(),
            log_std_bounds: [network::LOG_STD_MIN, network::LOG_STD_MAX],
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            init_alpha: 1.0,
            target_entropy: None,
            normalise_observations: false,
            policy_average_updates: 0,
            threads: 1,
            publish_weights_every: 10,
            stats_every: 50,
            checkpoint_every: 10_000,
            keep_checkpoints: 3,
        }
    }
}

impl Config {
    /// The SAC hyper-parameters for an action space of `action_dim`.
    pub fn sac_params(&self, action_dim: usize) -> sac::SacParams {
        sac::SacParams {
            gamma: self.gamma,
            tau: self.tau,
            actor_lr: self.actor_lr,
            critic_lr: self.critic_lr,
            alpha_lr: self.alpha_lr,
            init_alpha: self.init_alpha,
            target_entropy: self.target_entropy.unwrap_or(-(action_dim as f32)),
            encoder_tau: self.encoder.tau.unwrap_or(self.tau),
            shared_encoder: self.encoder.shared,
        }
    }
}
