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
pub mod ppo_service;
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

/// The learning-rate schedule of the learner section (`learner.lr_schedule`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The configured rates throughout.
    #[default]
    Constant,
    /// The configured rates times 1 − u / U after u of the run's U planned updates.
    Linear,
}

impl LrSchedule {
    /// The factor on every learning rate after `updates` of `planned` updates (a resumed
    /// run goes on from its checkpoint's count; past the plan the factor stays 0).
    pub fn factor(self, updates: u64, planned: u64) -> f64 {
        match self {
            LrSchedule::Constant => 1.0,
            LrSchedule::Linear => (1.0 - updates as f64 / planned.max(1) as f64).max(0.0),
        }
    }
}

/// PPO's settings (`learner.ppo`), with seed 001's values where the paper gives them
/// (ε, β, the entropy coefficient, 64-64 networks) and baselines' `pposgd_simple` MuJoCo
/// settings otherwise (2048 steps per batch, 10 epochs of minibatches of 64, λ = 0.95,
/// Adam 3e-4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Hidden layer widths of the policy MLP and of the separate value MLP (default:
    /// `[64, 64]`).
    pub hidden: Vec<usize>,
    /// Transitions T of one actor per fragment of the queue table; GAE runs over each
    /// (default: `128`).
    pub fragment_steps: usize,
    /// Fragments per batch: one batch is `fragments_per_batch × fragment_steps`
    /// transitions (default: `16`).
    pub fragments_per_batch: usize,
    /// Passes over each batch (default: `10`).
    pub epochs: usize,
    /// Transitions per Adam step (default: `64`).
    pub minibatch_size: usize,
    /// Adam's learning rate over both networks (default: `3e-4`).
    pub lr: f64,
    /// GAE's λ (default: `0.95`).
    pub gae_lambda: f32,
    /// Clip range ε of L^CLIP (default: `0.2`).
    pub clip_epsilon: f32,
    /// Fixed KL coefficient β (default: `0.01`).
    pub kl_beta: f32,
    /// Entropy bonus coefficient (default: `0.001`).
    pub entropy_coef: f32,
    /// Value loss coefficient (default: `0.5`).
    pub value_coef: f32,
    /// The policy's initial log σ (default: `0.0`).
    pub init_log_std: f32,
    /// Fragments acted by weights more than this many versions older than the learner's
    /// newest are dropped by replay, and counted (default: `2`).
    pub max_policy_lag: u64,
    /// Normalise advantages over each batch (default: `true`).
    pub normalise_advantages: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        let p = ppo::PpoParams::default();
        Self {
            hidden: vec![64, 64],
            fragment_steps: 128,
            fragments_per_batch: 16,
            epochs: 10,
            minibatch_size: 64,
            lr: 3e-4,
            gae_lambda: p.lambda,
            clip_epsilon: p.clip_epsilon,
            kl_beta: p.kl_beta,
            entropy_coef: p.entropy_coef,
            value_coef: p.value_coef,
            init_log_std: 0.0,
            max_policy_lag: 2,
            normalise_advantages: true,
        }
    }
}

/// The learner section of an experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The learning algorithm: `sac` (off-policy, replay's uniform table) or `ppo`
    /// (on-policy, replay's queue table; its settings under `ppo`) (default: `sac`).
    pub algorithm: armrl_proto::Algorithm,
    /// PPO's settings (`algorithm: ppo` only).
    pub ppo: Option<PpoConfig>,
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
    /// How the learning rates change over the run: `constant`, or `linear`, from the
    /// rates above down to 0 at the run's last planned update (CleanRL's `anneal_lr`), so
    /// the final policy is where the iterates settled rather than wherever they swung to
    /// (default: `constant`).
    pub lr_schedule: LrSchedule,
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
            algorithm: armrl_proto::Algorithm::Sac,
            ppo: None,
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
            lr_schedule: LrSchedule::Constant,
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
    /// PPO's settings: the section's, or the defaults.
    pub fn ppo(&self) -> PpoConfig {
        self.ppo.clone().unwrap_or_default()
    }

    /// The PPO hyper-parameters (γ is the learner's).
    pub fn ppo_params(&self) -> ppo::PpoParams {
        let p = self.ppo();
        ppo::PpoParams {
            gamma: self.gamma,
            lambda: p.gae_lambda,
            clip_epsilon: p.clip_epsilon,
            kl_beta: p.kl_beta,
            entropy_coef: p.entropy_coef,
            value_coef: p.value_coef,
        }
    }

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

#[cfg(test)]
mod tests {
    use super::LrSchedule;

    #[test]
    fn linear_schedule_falls_from_one_to_zero_over_the_plan_and_stays_there() {
        assert_eq!(LrSchedule::Constant.factor(500, 100), 1.0);
        assert_eq!(LrSchedule::Linear.factor(0, 100), 1.0);
        assert!((LrSchedule::Linear.factor(25, 100) - 0.75).abs() < 1e-12);
        assert_eq!(LrSchedule::Linear.factor(100, 100), 0.0);
        assert_eq!(LrSchedule::Linear.factor(150, 100), 0.0);
        // A plan of 0 updates (a run that cannot sample) does not divide by zero.
        assert_eq!(LrSchedule::Linear.factor(0, 0), 1.0);
    }
}
