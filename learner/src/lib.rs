//! armrl learner: SAC and PPO on the CPU. It keeps sample requests in flight to replay, runs
//! SAC's update per batch or PPO's epochs over a batch of trajectory fragments, publishes the
//! acting network's parameters (the policy and, for visual tasks, its image encoder) to the
//! actors with a version number, and writes safetensors checkpoints. The acting networks
//! themselves are `armrl-policy`'s.

mod algorithm;
mod checkpoint;
pub mod head;
pub mod network;
pub mod normalise;
pub mod optim;
pub mod params;
mod ports;
pub mod ppo;
pub mod ppo_service;
mod role;
pub mod sac;
mod sac_service;
mod service;

/// The kernels, shared with acting: the GEMM, the MLPs' and the encoder's arithmetic (their
/// backward passes through `armrl-policy`'s `train` feature).
pub use armrl_policy::{conv, dense, gemm};

pub use armrl_policy::checkpoint::{checkpoint_path_of, checkpoints, newest_checkpoint};
pub use checkpoint::checkpoint_path;
pub use role::{LearnerError, LearnerSummary, Resume};
pub use sac_service::PolicyAverage;
pub use service::run;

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
    /// Checks every value is in range (keys under `encoder.`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.channels == 0 || self.channels > 1024 {
            return refuse(
                "encoder.channels",
                format!("{} is out of range 1..=1024", self.channels),
            );
        }
        if self.kernel == 0 || self.kernel > 15 {
            return refuse(
                "encoder.kernel",
                format!("{} is out of range 1..=15", self.kernel),
            );
        }
        if self.strides.is_empty()
            || self.strides.len() > 16
            || self.strides.iter().any(|&s| s == 0 || s > 8)
        {
            return refuse(
                "encoder.strides",
                format!("{:?} must list 1 to 16 strides in 1..=8", self.strides),
            );
        }
        if self.tau.is_some_and(|t| !(t > 0.0 && t <= 1.0)) {
            return refuse(
                "encoder.tau",
                format!(
                    "{:?} is out of range (0, 1] (or null for learner.tau)",
                    self.tau
                ),
            );
        }
        Ok(())
    }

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

/// Which observations the normaliser's running statistics count
/// (`learner.observation_statistics`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationStatistics {
    /// Every row of every batch the learner samples: a step is counted as often as it is
    /// drawn, so under uniform replay the early steps weigh most (a step inserted at i
    /// about ln(T / i) times by step T).
    #[default]
    Sampled,
    /// Every observation inserted into replay, once each, as replay counts them and sends
    /// them with each batch (Stable-Baselines3's `VecNormalize` counts every observation
    /// the env returns once). A SAC setting: PPO's queue hands each step out once, so its
    /// sampled statistics already count every step once.
    Inserted,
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
    /// Coefficient of the bounds loss, Ê[Σ_j max(|μ_j| − 1, 0)²]: keeps the policy's mean
    /// within the [−1, 1] the environment clips actions to, where a mean past the bound
    /// gets no gradient back from the clipped surrogate (default: `0.0`, none).
    pub bounds_loss_coef: f32,
    /// Early stopping of a batch's epochs: when a minibatch's Ê[KL[π_old, π_new]] (π_old the
    /// policy the epochs started from) exceeds 1.5 × this, the batch's remaining minibatch
    /// steps are skipped and the next batch is fetched (Stable-Baselines3's and Spinning Up's
    /// `target_kl`). The fixed penalty β KL of eq. 3 alone does not bound the step once σ is
    /// small: KL grows as (Δμ/σ)², and without a stop single batches moved the policy by a
    /// KL of 1 to 100 (default: none).
    pub target_kl: Option<f32>,
    /// Each network's gradient (the policy's with log σ, the value's) is scaled down to
    /// this L2 norm before its step when longer (PyTorch's `clip_grad_norm_`, per network;
    /// Stable-Baselines3 and CleanRL clip at 0.5) (default: none).
    pub max_grad_norm: Option<f32>,
    /// A floor under the policy's free log σ, applied after every step (default: none).
    pub min_log_std: Option<f32>,
    /// A ceiling on the policy's free log σ that falls linearly along the run's plan from
    /// `init_log_std` to this at its end, so that the noise the mean is trained under is
    /// brought down by then (default: none).
    pub final_log_std: Option<f32>,
    /// Value normalisation: the critic learns its targets standardised by a debiased moving
    /// average of their mean and variance with this decay per batch (MAPPO's `ValueNorm`;
    /// e.g. 0.999) (default: none, raw returns).
    pub value_norm_decay: Option<f64>,
}

impl PpoConfig {
    /// Checks every value is in range (keys under `ppo.`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let key = |k: &str| format!("ppo.{k}");
        if self.hidden.is_empty() || self.hidden.iter().any(|&h| h == 0 || h > 65_536) {
            return refuse(
                &key("hidden"),
                format!(
                    "{:?} must list 1 or more layer widths in 1..=65536",
                    self.hidden
                ),
            );
        }
        let unit = |v: f32| v.is_finite() && (0.0..=1.0).contains(&v);
        if !(self.clip_epsilon.is_finite() && self.clip_epsilon > 0.0 && self.clip_epsilon < 1.0) {
            return refuse(
                &key("clip_epsilon"),
                format!("{} is out of range (0, 1)", self.clip_epsilon),
            );
        }
        if !(self.kl_beta.is_finite() && (0.0..=100.0).contains(&self.kl_beta)) {
            return refuse(
                &key("kl_beta"),
                format!("{} is out of range [0, 100]", self.kl_beta),
            );
        }
        for (k, v) in [
            ("gae_lambda", self.gae_lambda),
            ("entropy_coef", self.entropy_coef),
        ] {
            if !unit(v) {
                return refuse(&key(k), format!("{v} is out of range [0, 1]"));
            }
        }
        if !(self.bounds_loss_coef.is_finite() && (0.0..=100.0).contains(&self.bounds_loss_coef)) {
            return refuse(
                &key("bounds_loss_coef"),
                format!("{} is out of range [0, 100]", self.bounds_loss_coef),
            );
        }
        if let Some(t) = self.target_kl
            && !(t.is_finite() && t > 0.0 && t <= 100.0)
        {
            return refuse(&key("target_kl"), format!("{t} is out of range (0, 100]"));
        }
        if let Some(g) = self.max_grad_norm
            && !(g.is_finite() && g > 0.0 && g <= 1e6)
        {
            return refuse(
                &key("max_grad_norm"),
                format!("{g} is out of range (0, 1e6]"),
            );
        }
        if let Some(l) = self.final_log_std
            && !(l.is_finite() && (-10.0..=2.0).contains(&l) && l <= self.init_log_std)
        {
            return refuse(
                &key("final_log_std"),
                format!(
                    "{l} must be in [-10, 2] and at most init_log_std ({})",
                    self.init_log_std
                ),
            );
        }
        if let Some(d) = self.value_norm_decay
            && !(d.is_finite() && (0.0..1.0).contains(&d))
        {
            return refuse(
                &key("value_norm_decay"),
                format!("{d} is out of range [0, 1)"),
            );
        }
        if let Some(l) = self.min_log_std
            && !(l.is_finite() && (-10.0..=2.0).contains(&l))
        {
            return refuse(&key("min_log_std"), format!("{l} is out of range [-10, 2]"));
        }
        if let (Some(l), true) = (self.min_log_std, self.init_log_std.is_finite())
            && self.init_log_std < l
        {
            return refuse(
                &key("min_log_std"),
                format!("{l} is above init_log_std {}", self.init_log_std),
            );
        }
        if !(self.value_coef.is_finite() && self.value_coef > 0.0 && self.value_coef <= 100.0) {
            return refuse(
                &key("value_coef"),
                format!("{} is out of range (0, 100]", self.value_coef),
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0 && self.lr <= 1.0) {
            return refuse(&key("lr"), format!("{} is out of range (0, 1]", self.lr));
        }
        if !(self.init_log_std.is_finite() && (-5.0..=2.0).contains(&self.init_log_std)) {
            return refuse(
                &key("init_log_std"),
                format!("{} is out of range [-5, 2]", self.init_log_std),
            );
        }
        for (k, v) in [
            ("epochs", self.epochs),
            ("fragments_per_batch", self.fragments_per_batch),
            ("fragment_steps", self.fragment_steps),
            ("minibatch_size", self.minibatch_size),
        ] {
            if v == 0 {
                return refuse(&key(k), "must be at least 1");
            }
        }
        if self.max_policy_lag == 0 {
            return refuse(
                &key("max_policy_lag"),
                "must be at least 1 (actors act with the weights the learner published last)",
            );
        }
        let batch = self.batch();
        if batch > 1_000_000 {
            return refuse(
                &key("fragments_per_batch"),
                format!(
                    "{} fragments of {} steps make a batch of {batch} transitions, more than 1000000",
                    self.fragments_per_batch, self.fragment_steps
                ),
            );
        }
        if self.minibatch_size > batch {
            return refuse(
                &key("minibatch_size"),
                format!(
                    "{} is larger than a batch ({batch} transitions: fragments_per_batch × fragment_steps)",
                    self.minibatch_size
                ),
            );
        }
        Ok(())
    }

    /// Transitions per batch: `fragments_per_batch × fragment_steps`.
    pub fn batch(&self) -> usize {
        self.fragment_steps.saturating_mul(self.fragments_per_batch)
    }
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
            bounds_loss_coef: 0.0,
            target_kl: None,
            max_grad_norm: None,
            min_log_std: None,
            final_log_std: None,
            value_norm_decay: None,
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
    /// Normalise observations, x̂ = (x − μ) / σ per feature, with μ and σ the running
    /// statistics of the observations that `observation_statistics` names (training starts
    /// once they cover 4,096 rows); the actors receive the policy with the normaliser of its
    /// publication folded into its first layer (default: `false`).
    pub normalise_observations: bool,
    /// What the normaliser's statistics count (SAC, with `normalise_observations`):
    /// `sampled`, the rows of the batches the learner samples, or `inserted`, every
    /// observation inserted into replay once (default: `sampled`).
    pub observation_statistics: ObservationStatistics,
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
    /// Write a checkpoint every this many updates (PPO: at the end of the batch that passes
    /// each multiple); one is always written at the end (default: `10000`).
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
            observation_statistics: ObservationStatistics::Sampled,
            policy_average_updates: 0,
            threads: 1,
            publish_weights_every: 10,
            stats_every: 50,
            checkpoint_every: 10_000,
            keep_checkpoints: 3,
        }
    }
}

/// A setting of the learner's section that is out of range or belongs to the other
/// algorithm: its key within the section and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct ConfigError {
    /// The key, relative to the learner section (`batch_size`, `ppo.clip_epsilon`).
    pub key: String,
    /// What is wrong with its value.
    pub message: String,
}

fn refuse<T>(key: &str, message: impl Into<String>) -> Result<T, ConfigError> {
    Err(ConfigError {
        key: key.to_string(),
        message: message.into(),
    })
}

impl Config {
    /// Checks the section on its own: every value in range, and no setting of the other
    /// algorithm. What depends on other sections (the replay table's size, the episode
    /// length) the experiment checks.
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self.algorithm {
            armrl_proto::Algorithm::Sac => {
                if self.ppo.is_some() {
                    return refuse(
                        "ppo",
                        "is PPO's section, and learner.algorithm is sac: set `algorithm: ppo` or remove the section",
                    );
                }
            }
            armrl_proto::Algorithm::Ppo => {
                self.refuse_sac_settings()?;
                self.ppo().validate()?;
            }
        }
        if self.batch_size == 0 || self.batch_size > 65_536 {
            return refuse(
                "batch_size",
                format!("{} is out of range 1..=65536", self.batch_size),
            );
        }
        if self.hidden.is_empty() || self.hidden.iter().any(|&h| h == 0 || h > 65_536) {
            return refuse(
                "hidden",
                format!(
                    "{:?} must list 1 or more layer widths in 1..=65536",
                    self.hidden
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return refuse("gamma", format!("{} is out of range [0, 1]", self.gamma));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return refuse("tau", format!("{} is out of range (0, 1]", self.tau));
        }
        for (key, lr) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("alpha_lr", self.alpha_lr),
        ] {
            if !(lr.is_finite() && lr > 0.0 && lr < 1.0) {
                return refuse(key, format!("{lr} is out of range (0, 1)"));
            }
        }
        if !(self.init_alpha.is_finite() && self.init_alpha > 0.0) {
            return refuse("init_alpha", format!("{} must be > 0", self.init_alpha));
        }
        if self.target_entropy.is_some_and(|h| !h.is_finite()) {
            return refuse("target_entropy", "must be a finite number or null");
        }
        let [lo, hi] = self.log_std_bounds;
        if !(lo.is_finite() && hi.is_finite() && lo < hi && hi <= 10.0 && lo >= -30.0) {
            return refuse(
                "log_std_bounds",
                format!("[{lo}, {hi}] must be finite with -30 <= min < max <= 10"),
            );
        }
        if self.observation_statistics != ObservationStatistics::Sampled
            && !self.normalise_observations
        {
            return refuse(
                "observation_statistics",
                "chooses the normaliser's statistics, and learner.normalise_observations is false: set it to true or remove this key",
            );
        }
        self.encoder.validate()?;
        if self.threads == 0 || self.threads > 256 {
            return refuse(
                "threads",
                format!("{} is out of range 1..=256", self.threads),
            );
        }
        for (key, n) in [
            ("publish_weights_every", self.publish_weights_every),
            ("stats_every", self.stats_every),
            ("checkpoint_every", self.checkpoint_every),
        ] {
            if n == 0 {
                return refuse(key, "must be at least 1");
            }
        }
        Ok(())
    }

    /// SAC's settings mean nothing to PPO: refused rather than ignored.
    fn refuse_sac_settings(&self) -> Result<(), ConfigError> {
        let sac = Config::default();
        let sac_keys: [(&str, bool); 11] = [
            ("hidden", self.hidden != sac.hidden),
            ("batch_size", self.batch_size != sac.batch_size),
            ("tau", self.tau != sac.tau),
            ("actor_lr", self.actor_lr != sac.actor_lr),
            ("critic_lr", self.critic_lr != sac.critic_lr),
            ("alpha_lr", self.alpha_lr != sac.alpha_lr),
            ("init_alpha", self.init_alpha != sac.init_alpha),
            ("target_entropy", self.target_entropy.is_some()),
            ("log_std_bounds", self.log_std_bounds != sac.log_std_bounds),
            (
                "policy_average_updates",
                self.policy_average_updates != sac.policy_average_updates,
            ),
            (
                "observation_statistics",
                self.observation_statistics != sac.observation_statistics,
            ),
        ];
        match sac_keys.iter().find(|(_, set)| *set) {
            Some((key, _)) => refuse(
                key,
                "is a SAC setting, and learner.algorithm is ppo: PPO's settings are under learner.ppo",
            ),
            None => Ok(()),
        }
    }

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
            bounds_coef: p.bounds_loss_coef,
            mean_bound: 1.0,
            max_grad_norm: p.max_grad_norm.unwrap_or(0.0),
            min_log_std: p.min_log_std.unwrap_or(f32::NEG_INFINITY),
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
