//! Soft Actor-Critic (Haarnoja et al. 2018, "SAC: Algorithms and Applications"): twin
//! critics with Polyak-averaged targets, a tanh-squashed Gaussian policy and an automatically
//! tuned entropy temperature α.
//!
//! One function per equation, paper symbols as names; `detach` (or a plain-device copy, which
//! records no graph) exactly where the paper holds a quantity fixed.

use crate::network::{Policy, TwinQ, matrix};
use crate::params::polyak_update;
use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Distribution, Tensor};

/// SAC hyper-parameters (the learner's config carries them; see `crate::Config`).
#[derive(Debug, Clone, Copy)]
pub struct SacParams {
    /// Discount γ.
    pub gamma: f32,
    /// Polyak coefficient τ.
    pub tau: f32,
    /// Adam learning rate of the policy.
    pub actor_lr: f64,
    /// Adam learning rate of the critics.
    pub critic_lr: f64,
    /// Adam learning rate of log α.
    pub alpha_lr: f64,
    /// Initial α.
    pub init_alpha: f32,
    /// Target entropy H̄ (SAC's default is −|A|).
    pub target_entropy: f32,
}

/// A batch of transitions on the training device.
pub struct Batch {
    /// s, [B, O].
    pub obs: Tensor<2>,
    /// a, [B, A].
    pub action: Tensor<2>,
    /// r, [B, 1].
    pub reward: Tensor<2>,
    /// discount d (0 at termination), [B, 1].
    pub discount: Tensor<2>,
    /// s', [B, O].
    pub next_obs: Tensor<2>,
}

impl Batch {
    /// A batch from the flat blocks of a replay response.
    pub fn from_slices(
        blocks: [&[f32]; 5],
        batch_size: usize,
        obs_dim: usize,
        action_dim: usize,
        device: &Device,
    ) -> Self {
        let [obs, action, reward, discount, next_obs] = blocks;
        Self {
            obs: matrix(obs, batch_size, obs_dim, device),
            action: matrix(action, batch_size, action_dim, device),
            reward: matrix(reward, batch_size, 1, device),
            discount: matrix(discount, batch_size, 1, device),
            next_obs: matrix(next_obs, batch_size, obs_dim, device),
        }
    }
}

/// Scalars of one update, for logging.
#[derive(Debug, Clone, Copy, Default)]
pub struct UpdateInfo {
    /// L_Q (both critics).
    pub critic_loss: f32,
    /// L_π.
    pub actor_loss: f32,
    /// L_α.
    pub alpha_loss: f32,
    /// α after the update.
    pub alpha: f32,
    /// Mean Q1(s, a) over the batch.
    pub q_mean: f32,
    /// Mean log π(ã|s) over the batch.
    pub log_pi_mean: f32,
}

/// ã = tanh(μ + σ ⊙ ε), ε ~ N(0, I), and log π(ã|s) with the tanh change of variables:
/// log π(ã|s) = Σ_i [log N(u_i; μ_i, σ_i) − log(1 − tanh²(u_i))],
/// using log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u)) for stability.
pub fn sample_action(policy: &Policy, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let (mu, log_sigma) = policy.forward(obs);
    let eps = mu.random_like(Distribution::Normal(0.0, 1.0));
    let u = mu + log_sigma.clone().exp() * eps.clone();
    let a = u.clone().tanh();
    let log_gauss =
        (eps.square() * -0.5 - log_sigma - 0.5 * (2.0 * std::f32::consts::PI).ln()).sum_dim(1);
    let log_det =
        ((u.clone() * -1.0 - softplus(u * -2.0, 1.0) + std::f32::consts::LN_2) * 2.0).sum_dim(1);
    (a, log_gauss - log_det)
}

/// Eq. (SAC 3): y = r + γ d (min_i Q̄_i(s', a') − α log π(a'|s')), a' ~ π(·|s').
/// Everything here is computed on plain-device copies, so y is a constant for L_Q.
pub fn td_target(
    policy: &Policy,
    target: &TwinQ,
    batch: &Batch,
    alpha: f32,
    gamma: f32,
) -> Tensor<2> {
    let (a_next, log_pi_next) = sample_action(policy, batch.next_obs.clone());
    let (q1_bar, q2_bar) = target.forward(batch.next_obs.clone(), a_next);
    let v_next = q1_bar.min_pair(q2_bar) - log_pi_next * alpha;
    (batch.reward.clone() + batch.discount.clone() * v_next * gamma).detach()
}

/// Eq. (SAC 5): L_Q = E[(Q1(s, a) − y)²] + E[(Q2(s, a) − y)²].
pub fn critic_loss(q1: Tensor<2>, q2: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    (q1 - y.clone()).square().mean() + (q2 - y).square().mean()
}

/// Eq. (SAC 7): L_π = E[α log π(ã|s) − min_i Q_i(s, ã)], α held fixed.
pub fn actor_loss(log_pi: Tensor<2>, q_min: Tensor<2>, alpha: f32) -> Tensor<1> {
    (log_pi * alpha - q_min).mean()
}

/// Eq. (SAC 18): L_α = E[−α (log π(ã|s) + H̄)], log π held fixed; α = exp(log α) keeps α > 0.
pub fn alpha_loss(log_alpha: Tensor<1>, log_pi: Tensor<2>, target_entropy: f32) -> Tensor<1> {
    let alpha = log_alpha.exp().unsqueeze::<2>();
    (alpha * (log_pi.detach() + target_entropy)).mean().neg()
}

/// The learner's SAC state: networks, targets, temperature and optimisers.
pub struct Sac {
    params: SacParams,
    device: Device,
    actor: Policy,
    critics: TwinQ,
    /// Q̄: plain device, updated only by Polyak averaging.
    target: TwinQ,
    log_alpha: Param<Tensor<1>>,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    alpha_opt: ModuleOptimizer,
}

impl Sac {
    /// Fresh networks of the given shapes. The whole process shares burn's RNG, seeded here.
    pub fn new(
        params: SacParams,
        obs_dim: usize,
        action_dim: usize,
        hidden: &[usize],
        seed: u64,
    ) -> Self {
        let device = Device::flex().autodiff();
        device.seed(seed);
        let actor = Policy::new(obs_dim, hidden, action_dim, &device);
        let critics = TwinQ::new(obs_dim, hidden, action_dim, &device);
        // Touch the lazily initialised parameters in a fixed order (for reproducibility),
        // then start the targets equal to the critics.
        let _ = crate::params::flatten(&actor);
        let target = critics.valid();
        let log_alpha = Param::from_tensor(Tensor::from_floats([params.init_alpha.ln()], &device));
        // Adam with PyTorch's ε (burn's default is 1e-5); learning rates are given per step.
        let adam = || AdamConfig::new().with_epsilon(1e-8).init();
        Self {
            actor_opt: adam(),
            critic_opt: adam(),
            alpha_opt: adam(),
            params,
            device,
            actor,
            critics,
            target,
            log_alpha,
        }
    }

    /// The training device (CPU with autodiff).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The current policy.
    pub fn actor(&self) -> &Policy {
        &self.actor
    }

    /// The critics.
    pub fn critics(&self) -> &TwinQ {
        &self.critics
    }

    /// The target critics.
    pub fn target(&self) -> &TwinQ {
        &self.target
    }

    /// log α.
    pub fn log_alpha(&self) -> f32 {
        self.log_alpha.val().into_scalar::<f32>()
    }

    /// Replaces every network and log α (when resuming from a checkpoint).
    pub fn restore(&mut self, actor: Policy, critics: TwinQ, target: TwinQ, log_alpha: f32) {
        self.actor = actor;
        self.critics = critics;
        self.target = target;
        self.log_alpha = Param::from_tensor(Tensor::from_floats([log_alpha], &self.device));
    }

    /// One SAC update on `batch`: critics, then policy and temperature, then targets.
    pub fn update(&mut self, batch: &Batch) -> UpdateInfo {
        let p = self.params;
        let alpha = self.log_alpha().exp();

        // Critics.
        let y = td_target(
            &self.actor.valid(),
            &self.target,
            &plain(batch),
            alpha,
            p.gamma,
        );
        let (q1, q2) = self
            .critics
            .forward(batch.obs.clone(), batch.action.clone());
        let q_mean = q1.clone().mean().into_scalar::<f32>();
        let l_q = critic_loss(q1, q2, y);
        let critic_loss_value = l_q.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(l_q.backward(), &self.critics);
        let critics = self.critics.clone();
        self.critics = self.critic_opt.step(p.critic_lr, critics, grads);

        // Policy and temperature, against the updated critics held fixed.
        let critics_fixed = self.critics.valid();
        let (a_tilde, log_pi) = sample_action(&self.actor, batch.obs.clone());
        let (q1_pi, q2_pi) = critics_fixed.forward(batch.obs.clone(), a_tilde);
        let l_pi = actor_loss(log_pi.clone(), q1_pi.min_pair(q2_pi), alpha);
        let l_alpha = alpha_loss(self.log_alpha.val(), log_pi.clone(), p.target_entropy);
        let info_actor = l_pi.clone().into_scalar::<f32>();
        let info_alpha = l_alpha.clone().into_scalar::<f32>();
        let log_pi_mean = log_pi.mean().into_scalar::<f32>();
        let mut grads = (l_pi + l_alpha).backward();
        let g_actor = GradientsParams::from_module(&mut grads, &self.actor);
        let g_alpha = GradientsParams::from_module(&mut grads, &self.log_alpha);
        let actor = self.actor.clone();
        self.actor = self.actor_opt.step(p.actor_lr, actor, g_actor);
        let log_alpha = self.log_alpha.clone();
        self.log_alpha = self.alpha_opt.step(p.alpha_lr, log_alpha, g_alpha);

        // Targets: θ̄ ← τ θ + (1 − τ) θ̄.
        let target = self.target.clone();
        self.target = polyak_update(&self.critics.valid(), target, p.tau);

        UpdateInfo {
            critic_loss: critic_loss_value,
            actor_loss: info_actor,
            alpha_loss: info_alpha,
            alpha: self.log_alpha().exp(),
            q_mean,
            log_pi_mean,
        }
    }
}

/// The batch on the plain device (for quantities the paper holds fixed).
fn plain(batch: &Batch) -> Batch {
    Batch {
        obs: batch.obs.clone().without_autodiff(),
        action: batch.action.clone().without_autodiff(),
        reward: batch.reward.clone().without_autodiff(),
        discount: batch.discount.clone().without_autodiff(),
        next_obs: batch.next_obs.clone().without_autodiff(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> SacParams {
        SacParams {
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-3,
            critic_lr: 3e-3,
            alpha_lr: 3e-3,
            init_alpha: 0.2,
            target_entropy: -1.0,
        }
    }

    #[test]
    fn log_pi_matches_the_density_of_a_squashed_gaussian() {
        // With σ → e^-5 the sample is ≈ tanh(μ); check log π against the closed form at
        // the sampled point for a one-dimensional policy.
        let device = Device::flex();
        device.seed(3);
        let policy = Policy::new(2, &[8], 1, &device);
        let obs = matrix(&[0.3, -0.2], 1, 2, &device);
        let (mu, log_sigma) = policy.forward(obs.clone());
        let (a, log_pi) = sample_action(&policy, obs);
        let (mu, ls) = (mu.into_scalar::<f32>(), log_sigma.into_scalar::<f32>());
        let (a, lp) = (a.into_scalar::<f32>(), log_pi.into_scalar::<f32>());
        let u = a.atanh();
        let sigma = ls.exp();
        let expected = -0.5 * ((u - mu) / sigma).powi(2)
            - ls
            - 0.5 * (2.0 * std::f32::consts::PI).ln()
            - (1.0 - a * a).ln();
        assert!((lp - expected).abs() < 1e-3, "{lp} vs {expected}");
    }

    #[test]
    fn critics_fit_a_constant_reward_of_a_terminal_transition() {
        // With discount 0, y = r: the critic loss must fall toward zero.
        let mut sac = Sac::new(params(), 3, 1, &[32, 32], 1);
        let device = sac.device().clone();
        let b = 64;
        let obs: Vec<f32> = (0..b * 3)
            .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
            .collect();
        let act: Vec<f32> = (0..b).map(|i| ((i * 13 % 17) as f32 / 8.5) - 1.0).collect();
        let rew = vec![1.0; b];
        let disc = vec![0.0; b];
        let batch = Batch::from_slices([&obs, &act, &rew, &disc, &obs], b, 3, 1, &device);
        let first = sac.update(&batch).critic_loss;
        let mut last = first;
        for _ in 0..300 {
            last = sac.update(&batch).critic_loss;
        }
        assert!(
            last < 0.05 * first && last < 0.05,
            "critic loss {first} -> {last}"
        );
    }

    #[test]
    fn the_policy_moves_toward_higher_q_and_alpha_adapts() {
        // Reward = a (one-dimensional, terminal): the optimal action is +1.
        let mut sac = Sac::new(params(), 2, 1, &[32, 32], 2);
        let device = sac.device().clone();
        let b = 128;
        let obs: Vec<f32> = (0..b * 2)
            .map(|i| ((i * 7 % 29) as f32 / 14.5) - 1.0)
            .collect();
        let act: Vec<f32> = (0..b).map(|i| (i as f32 / b as f32) * 2.0 - 1.0).collect();
        let rew = act.clone();
        let disc = vec![0.0; b];
        let batch = Batch::from_slices([&obs, &act, &rew, &disc, &obs], b, 2, 1, &device);
        let alpha0 = sac.log_alpha().exp();
        for _ in 0..400 {
            sac.update(&batch);
        }
        let policy = sac.actor().valid();
        let (mu, _) = policy.forward(matrix(&obs[..2], 1, 2, &Device::flex()));
        let mean_action = mu.into_scalar::<f32>().tanh();
        assert!(mean_action > 0.5, "policy mean action {mean_action}");
        assert_ne!(sac.log_alpha().exp(), alpha0);
    }
}
