//! Proximal Policy Optimization with a fixed KL penalty, as seed 001 uses it (§II-C, §III-E):
//! L^KLPEN = L^CLIP − β KL[π_old, π_new] (eqs. 1–3), ε = 0.2, fixed β = 0.01, entropy
//! coefficient 0.001, a value loss, and advantages by GAE(γ, λ) (Schulman et al. 2016).
//! The policy is a Gaussian N(μ(s), σ²) whose log σ are free parameters, apart from the
//! network (§III-F); its actions are clipped to [−1, 1] by the environment.
//!
//! One function per equation, paper symbols as names, each with its derivative beside it;
//! [`loss_head`] chains them by hand into the gradient in the networks' outputs, holding
//! fixed what the paper holds fixed (π_old, Â, the value targets). At PPO's sizes (64-wide
//! MLPs, minibatches of 64) the tensor library's autodiff of these few elementwise terms
//! cost more than the MLPs themselves: a graph node and an allocation per operation. The
//! learner loop and the on-policy queue table that feed these are built on top of them.

pub use armrl_policy::gaussian::{GaussianPolicy, log_prob, log_probs};

use crate::dense::{self, HostLinear, Tape};
use crate::network::Mlp;
use crate::optim::Adam;
use burn::module::ParamId;
use burn::tensor::Device;

/// PPO's hyper-parameters, with the paper's values as defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PpoParams {
    /// Discount γ.
    pub gamma: f32,
    /// GAE's λ.
    pub lambda: f32,
    /// Clip range ε of eq. 1 (paper: 0.2).
    pub clip_epsilon: f32,
    /// Fixed KL coefficient β of eq. 3 (paper: 0.01).
    pub kl_beta: f32,
    /// Entropy bonus coefficient (paper: 0.001).
    pub entropy_coef: f32,
    /// Value loss coefficient.
    pub value_coef: f32,
    /// Coefficient c_B of the bounds loss Ê[Σ_j max(|μ_j| − m, 0)²], which keeps the
    /// policy's mean within the bound m the environment clips actions to (0: none; rl_games'
    /// `bounds_loss_coef`).
    pub bounds_coef: f32,
    /// The bound m of the bounds loss (the action space's: 1).
    pub mean_bound: f32,
    /// Each network's gradient (the policy's with log σ, and the value's) is scaled down to
    /// this global L2 norm before its Adam step when it is longer (0: no clipping).
    pub max_grad_norm: f32,
    /// log σ is held at or above this after every step (−∞: no floor).
    pub min_log_std: f32,
}

/// A ceiling on log σ that falls linearly along the run's plan, from `start` at its first
/// step to `end` at its last (`learner.ppo.final_log_std`): the policy's noise brought down
/// by the end of training, so that its mean is trained for the little noise left.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogStdCeiling {
    /// The ceiling at the start.
    pub start: f32,
    /// The ceiling at the end of the plan (and past it).
    pub end: f32,
}

impl LogStdCeiling {
    /// The ceiling after `at` of `planned` steps.
    pub fn at(&self, at: u64, planned: u64) -> f32 {
        let t = (at as f64 / planned.max(1) as f64).min(1.0) as f32;
        self.start + t * (self.end - self.start)
    }
}

impl Default for PpoParams {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            lambda: 0.95,
            clip_epsilon: 0.2,
            kl_beta: 0.01,
            entropy_coef: 0.001,
            value_coef: 0.5,
            bounds_coef: 0.0,
            mean_bound: 1.0,
            max_grad_norm: 0.0,
            min_log_std: f32::NEG_INFINITY,
        }
    }
}

/// GAE(γ, λ) over one actor's fragment of T consecutive steps, oldest first:
/// δ_t = r_t + γ d_t V(s_{t+1}) − V(s_t) and Â_t = δ_t + γ λ (1 − end_t) Â_{t+1}, with
/// Â_T = 0 past the fragment. `discount` is 0 at a terminal step and 1 otherwise (so a
/// truncated episode still bootstraps from its last state), `end` marks each episode's last
/// step (the recursion never crosses into the next episode), and `next_value` is V of the
/// state after each step (for the step before a boundary, the state the episode ended in).
/// Returns (Â, the value targets Â + V).
pub fn gae(
    reward: &[f32],
    discount: &[f32],
    end: &[bool],
    value: &[f32],
    next_value: &[f32],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = reward.len();
    assert!(
        discount.len() == n && end.len() == n && value.len() == n && next_value.len() == n,
        "gae: every input has one entry per step"
    );
    let mut advantage = vec![0.0f32; n];
    let mut next_advantage = 0.0f32;
    for t in (0..n).rev() {
        let delta = reward[t] + gamma * discount[t] * next_value[t] - value[t];
        let carry = if end[t] { 0.0 } else { next_advantage };
        advantage[t] = delta + gamma * lambda * carry;
        next_advantage = advantage[t];
    }
    let returns = advantage.iter().zip(value).map(|(a, v)| a + v).collect();
    (advantage, returns)
}

/// Entropy of N(μ, σ²) summed over the components: Σ (log σ + ½ log 2πe). (∂H/∂log σ_j = 1.)
pub fn gaussian_entropy(log_sigma: &[f32]) -> f32 {
    let half_log_2pi_e = 0.5 * (2.0 * std::f32::consts::PI * std::f32::consts::E).ln();
    log_sigma.iter().map(|l| l + half_log_2pi_e).sum()
}

/// KL[π_old, π_new] of two diagonal Gaussians, closed form:
/// Σ_j log(σ_new / σ_old) + (σ_old² + (μ_old − μ_new)²) / (2 σ_new²) − ½.
/// (∂/∂μ_new = (μ_new − μ_old) / σ_new², ∂/∂log σ_new = 1 − (σ_old² + (μ_old − μ_new)²) / σ_new².)
pub fn kl_diag_gaussian(
    mu_old: &[f32],
    log_sigma_old: &[f32],
    mu_new: &[f32],
    log_sigma_new: &[f32],
) -> f32 {
    mu_old
        .iter()
        .zip(log_sigma_old)
        .zip(mu_new.iter().zip(log_sigma_new))
        .map(|((m0, l0), (m1, l1))| {
            let (var_old, var_new) = ((2.0 * l0).exp(), (2.0 * l1).exp());
            l1 - l0 + (var_old + (m0 - m1) * (m0 - m1)) / (2.0 * var_new) - 0.5
        })
        .sum()
}

/// Eq. 2: r_t(θ) = π_new(a_t|s_t) / π_old(a_t|s_t), from log-probabilities. The log-ratio
/// is clamped to ±[`MAX_LOG_RATIO`] so that an action π_old found all but impossible
/// cannot overflow the loss (its gradient is then 0, as the clipped branch's is).
/// (∂r/∂log π_new = r inside the clamp, 0 outside: [`d_ratio`].)
pub fn ratio(log_pi_new: f32, log_pi_old: f32) -> f32 {
    (log_pi_new - log_pi_old)
        .clamp(-MAX_LOG_RATIO, MAX_LOG_RATIO)
        .exp()
}

/// ∂r/∂log π_new of [`ratio`]`(log_pi_new, log_pi_old) = r`.
fn d_ratio(log_pi_new: f32, log_pi_old: f32, r: f32) -> f32 {
    if (log_pi_new - log_pi_old).abs() <= MAX_LOG_RATIO {
        r
    } else {
        0.0
    }
}

/// The largest |log r| [`ratio`] lets through (r within e^±20).
pub const MAX_LOG_RATIO: f32 = 20.0;

/// Eq. 1's term of one step: min(r Â, clip(r, 1 − ε, 1 + ε) Â); L^CLIP is its mean.
pub fn clipped_surrogate(r: f32, advantage: f32, epsilon: f32) -> f32 {
    (r * advantage).min(r.clamp(1.0 - epsilon, 1.0 + epsilon) * advantage)
}

/// ∂/∂r of [`clipped_surrogate`]: Â where the unclipped term is the smaller (or they are
/// equal, r inside the clip range), 0 where the clipped one is (r outside it: constant).
fn d_clipped_surrogate(r: f32, advantage: f32, epsilon: f32) -> f32 {
    if r * advantage <= r.clamp(1.0 - epsilon, 1.0 + epsilon) * advantage {
        advantage
    } else {
        0.0
    }
}

/// Eq. 3: L^KLPEN = L^CLIP − β Ê[KL[π_old, π_new]] (to be maximised).
pub fn kl_penalised_objective(l_clip: f32, kl: f32, beta: f32) -> f32 {
    l_clip - beta * kl
}

/// What one minibatch step minimises: −L^KLPEN + c_V L_V − c_H Ê[H[π_new]] + c_B L_B, with
/// the critic's loss L_V = Ê[(V(s) − V^target)²] (the targets held fixed) and the bounds
/// loss L_B = Ê[Σ_j max(|μ_j| − m, 0)²] ([`bounds_loss`]).
pub fn ppo_loss(
    l_klpen: f32,
    l_value: f32,
    entropy: f32,
    l_bounds: f32,
    params: &PpoParams,
) -> f32 {
    -l_klpen + params.value_coef * l_value - params.entropy_coef * entropy
        + params.bounds_coef * l_bounds
}

/// One step's term of the bounds loss: Σ_j max(|μ_j| − m, 0)², zero while the mean stays
/// within the bound m. Past the bound the clipped action no longer moves with μ, so the
/// surrogate cannot pull the mean back, and the mean can drift until no sample leaves the
/// bound (the action, and a joint driven by it, parked there).
/// (∂/∂μ_j = 2 sign(μ_j) max(|μ_j| − m, 0).)
pub fn bounds_loss(mu: &[f32], m: f32) -> f32 {
    mu.iter()
        .map(|u| {
            let e = (u.abs() - m).max(0.0);
            e * e
        })
        .sum()
}

/// PPO's networks on the host, as [`crate::dense`] runs them: the policy's mean MLP μ(s),
/// its free log σ (one per action component, apart from the network), and the value MLP
/// V(s) — separate networks, as in the paper's file.
#[derive(Debug, Clone)]
pub struct PpoNets {
    /// μ(s): obs → hidden → A, ReLU between layers.
    pub policy: Vec<HostLinear>,
    /// log σ, [A].
    pub log_std: Vec<f32>,
    /// V(s): obs → hidden → 1.
    pub value: Vec<HostLinear>,
}

impl PpoNets {
    /// Fresh networks (the tensor library's initialisation, from its seeded RNG) with
    /// log σ = `init_log_std`.
    pub fn new(
        obs_dim: usize,
        hidden: &[usize],
        action_dim: usize,
        init_log_std: f32,
        device: &Device,
    ) -> Self {
        Self {
            policy: Mlp::new(obs_dim, hidden, action_dim, device).linears(),
            log_std: vec![init_log_std; action_dim],
            value: Mlp::new(obs_dim, hidden, 1, device).linears(),
        }
    }

    /// [`Self::new`] from the tensor library's RNG seeded with `seed`.
    pub fn seeded(
        obs_dim: usize,
        hidden: &[usize],
        action_dim: usize,
        init_log_std: f32,
        seed: u64,
    ) -> Self {
        let device = Device::flex();
        device.seed(seed);
        Self::new(obs_dim, hidden, action_dim, init_log_std, &device)
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.policy[0].inp()
    }

    /// Action width.
    pub fn action_dim(&self) -> usize {
        self.log_std.len()
    }
}

/// One minibatch of B steps, host slices: what a PPO step minimises over.
#[derive(Debug, Clone, Copy)]
pub struct Minibatch<'a> {
    /// s, [B, O] (normalised, if the learner normalises).
    pub obs: &'a [f32],
    /// a, [B, A]: the Gaussian's sample, before the environment clips it.
    pub action: &'a [f32],
    /// log π_old(a|s), [B].
    pub log_pi_old: &'a [f32],
    /// μ_old(s), [B, A].
    pub mu_old: &'a [f32],
    /// log σ_old, [A].
    pub log_sigma_old: &'a [f32],
    /// Â, [B].
    pub advantage: &'a [f32],
    /// V^target = Â + V_old, [B].
    pub v_target: &'a [f32],
}

/// What one PPO step computed (before its parameter update).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PpoInfo {
    /// The minimised loss −L^KLPEN + c_V L_V − c_H H.
    pub loss: f32,
    /// L^CLIP.
    pub l_clip: f32,
    /// Ê[KL[π_old, π_new]].
    pub kl: f32,
    /// Ê[H[π_new]].
    pub entropy: f32,
    /// L_V.
    pub value_loss: f32,
    /// Fraction of steps with |r − 1| > ε.
    pub clip_fraction: f32,
    /// The bounds loss L_B (0 unless its coefficient is set).
    pub bounds_loss: f32,
}

/// PPO's learner state: the networks, Adam over all of them, and the tapes.
pub struct Ppo {
    params: PpoParams,
    nets: PpoNets,
    /// One id per parameter array for Adam's moments: policy layers (w, b), log σ, value
    /// layers (w, b).
    ids: Vec<ParamId>,
    adam: Adam,
    lr: f64,
    /// log σ is held at or below this after every step.
    log_std_ceiling: f32,
    tapes: [Tape; 2],
}

impl Ppo {
    /// PPO over `nets` with Adam of learning rate `lr` (PyTorch's β and ε).
    pub fn new(params: PpoParams, nets: PpoNets, lr: f64) -> Self {
        let arrays = 2 * nets.policy.len() + 1 + 2 * nets.value.len();
        Self {
            params,
            nets,
            ids: (0..arrays).map(|_| ParamId::new()).collect(),
            adam: Adam::new(),
            lr,
            log_std_ceiling: f32::INFINITY,
            tapes: Default::default(),
        }
    }

    /// Holds log σ at or below `ceiling` from the next step on (a [`LogStdCeiling`]'s value).
    pub fn set_log_std_ceiling(&mut self, ceiling: f32) {
        self.log_std_ceiling = ceiling;
    }

    /// The networks.
    pub fn nets(&self) -> &PpoNets {
        &self.nets
    }

    /// The parameter arrays as Adam steps them, in its ids' order: each policy layer's
    /// weights and biases, log σ, each value layer's weights and biases; by their checkpoint
    /// names, with their lengths.
    fn arrays(&self) -> Vec<(String, usize)> {
        let layers = |group: &str, layers: &[HostLinear]| {
            layers
                .iter()
                .enumerate()
                .flat_map(|(n, l)| {
                    [
                        (format!("{group}.{n}.weight"), l.w.len()),
                        (format!("{group}.{n}.bias"), l.b.len()),
                    ]
                })
                .collect::<Vec<_>>()
        };
        let mut arrays = layers("ppo.policy", &self.nets.policy);
        arrays.push(("ppo.log_std".into(), self.nets.log_std.len()));
        arrays.extend(layers("ppo.value", &self.nets.value));
        arrays
    }

    /// Adam's state as checkpoint tensors, `adam.<array>.{m,v,t}` for every array it has
    /// stepped (SAC's names, [`crate::sac`]). `t` is an f32: exact up to 2²⁴ steps of an
    /// array (the main job takes under a million).
    pub fn optimiser_tensors(&self, out: &mut crate::params::Tensors) {
        for ((name, _), id) in self.arrays().iter().zip(&self.ids) {
            if let Some((m, v, t)) = self.adam.moments(*id) {
                out.insert(format!("adam.{name}.m"), (vec![m.len()], m.to_vec()));
                out.insert(format!("adam.{name}.v"), (vec![v.len()], v.to_vec()));
                out.insert(format!("adam.{name}.t"), (vec![1], vec![t as f32]));
            }
        }
    }

    /// Adam's state from a checkpoint's tensors ([`Self::optimiser_tensors`]): `false` when
    /// the checkpoint has none (one written before any step, or by an older armrl: Adam then
    /// starts afresh); a partial or misshapen state is refused, naming the tensor.
    pub fn load_optimiser(
        &mut self,
        tensors: &crate::params::Tensors,
        path: &std::path::Path,
    ) -> Result<bool, crate::params::ParamsError> {
        let bad = |reason: String| crate::params::ParamsError::Checkpoint {
            path: path.display().to_string(),
            reason,
        };
        let arrays = self.arrays();
        if !arrays
            .iter()
            .any(|(name, _)| tensors.contains_key(&format!("adam.{name}.t")))
        {
            return Ok(false);
        }
        let mut loaded = Vec::with_capacity(arrays.len());
        for (name, len) in &arrays {
            let get = |part: &str| {
                let key = format!("adam.{name}.{part}");
                match tensors.get(&key) {
                    Some((_, v)) => Ok(v),
                    None => Err(bad(format!(
                        "{key} is missing: the optimiser's state is partial"
                    ))),
                }
            };
            let (m, v, t) = (get("m")?, get("v")?, get("t")?);
            if m.len() != *len || v.len() != *len {
                return Err(bad(format!(
                    "adam.{name}.m / .v hold {} / {} values for an array of {len}",
                    m.len(),
                    v.len()
                )));
            }
            let steps = match t[..] {
                [t] if t >= 1.0 && t.fract() == 0.0 && t <= 16_777_216.0 => t as i32,
                _ => {
                    return Err(bad(format!(
                        "adam.{name}.t is {t:?}: not a whole number of steps"
                    )));
                }
            };
            loaded.push((m.clone(), v.clone(), steps));
        }
        for (id, (m, v, t)) in self.ids.iter().zip(loaded) {
            self.adam.set_moments(*id, m, v, t);
        }
        Ok(true)
    }

    /// The hyper-parameters.
    pub fn params(&self) -> &PpoParams {
        &self.params
    }

    /// Sets the learning rate from the next step on (a schedule's value).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// μ(s) of `n` observations, [n, A].
    pub fn means(&mut self, obs: &[f32], n: usize) -> Vec<f32> {
        let threads = rayon::current_num_threads();
        dense::forward(&self.nets.policy, obs, n, threads, &mut self.tapes[0]).to_vec()
    }

    /// V(s) of `n` observations, [n].
    pub fn values(&mut self, obs: &[f32], n: usize) -> Vec<f32> {
        let threads = rayon::current_num_threads();
        dense::forward(&self.nets.value, obs, n, threads, &mut self.tapes[1]).to_vec()
    }

    /// One Adam step on one minibatch's loss (eqs. 1–3 with the value loss and the entropy
    /// bonus); returns the loss's terms before the step.
    pub fn step(&mut self, mb: &Minibatch<'_>) -> PpoInfo {
        let (info, g) = self.gradients(mb);
        self.apply(g);
        info
    }

    /// One Adam step along `g` (from [`Self::gradients`]): what [`Self::step`] does after
    /// computing the gradients, for a caller that looks at the loss's terms in between (the
    /// KL of an early stop).
    pub fn apply(&mut self, g: PpoGrads) {
        self.apply_to(g, true);
    }

    /// One Adam step of the value network alone along `g`'s value part: the critic's
    /// epochs going on after the policy's stopped early on the KL.
    pub fn apply_value(&mut self, g: PpoGrads) {
        self.apply_to(g, false);
    }

    fn apply_to(&mut self, mut g: PpoGrads, policy: bool) {
        if self.params.max_grad_norm > 0.0 {
            g.clip_norms(self.params.max_grad_norm);
        }
        let lr = self.lr as f32;
        let mut ids = self.ids.iter().copied();
        let mut next = || ids.next().expect("one id per parameter array");
        if policy {
            for ((l, dw), db) in self
                .nets
                .policy
                .iter_mut()
                .zip(&g.policy.dw)
                .zip(&g.policy.db)
            {
                self.adam.update(next(), &mut l.w, dw, lr);
                self.adam.update(next(), &mut l.b, db, lr);
            }
            self.adam
                .update(next(), &mut self.nets.log_std, &g.log_std, lr);
            for l in &mut self.nets.log_std {
                *l = l.min(self.log_std_ceiling).max(self.params.min_log_std);
            }
        } else {
            // Past the policy's arrays: its layers' (w, b) and log σ.
            for _ in 0..2 * self.nets.policy.len() + 1 {
                next();
            }
        }
        for ((l, dw), db) in self.nets.value.iter_mut().zip(&g.value.dw).zip(&g.value.db) {
            self.adam.update(next(), &mut l.w, dw, lr);
            self.adam.update(next(), &mut l.b, db, lr);
        }
    }

    /// The loss's terms on one minibatch and its gradient in every parameter: the MLPs'
    /// forward passes, [`loss_head`] (the loss from their outputs and its gradient in
    /// them), and the MLPs' backward passes, all on the host.
    pub fn gradients(&mut self, mb: &Minibatch<'_>) -> (PpoInfo, PpoGrads) {
        let (o, a) = (self.nets.obs_dim(), self.nets.action_dim());
        let b = mb.obs.len() / o;
        assert!(
            b > 0
                && mb.obs.len() == b * o
                && mb.action.len() == b * a
                && mb.mu_old.len() == b * a
                && [mb.log_pi_old, mb.advantage, mb.v_target]
                    .iter()
                    .all(|v| v.len() == b)
                && mb.log_sigma_old.len() == a,
            "ppo: a minibatch of {b} steps has inconsistent widths"
        );
        let threads = rayon::current_num_threads();
        let [policy_tape, value_tape] = &mut self.tapes;
        let mu = dense::forward(&self.nets.policy, mb.obs, b, threads, policy_tape);
        let v = dense::forward(&self.nets.value, mb.obs, b, threads, value_tape);
        let (info, head) = loss_head(&self.params, mb, mu, v, &self.nets.log_std);
        let policy = dense::backward(
            &self.nets.policy,
            policy_tape,
            &head.mu,
            true,
            false,
            threads,
        );
        let value = dense::backward(&self.nets.value, value_tape, &head.v, true, false, threads);
        let g = PpoGrads {
            policy,
            log_std: head.log_sigma,
            value,
        };
        (info, g)
    }
}

/// d loss / d of the networks' outputs: μ [B, A], log σ [A], V [B].
struct HeadGrads {
    mu: Vec<f32>,
    log_sigma: Vec<f32>,
    v: Vec<f32>,
}

/// The loss of one minibatch ([`ppo_loss`] of the equations above) from the networks'
/// outputs μ [B, A] and V [B] and the free log σ [A], and its gradient in each: the chain
/// rule through each equation's derivative (named in its documentation), written out.
/// `ppo_gradients_are_the_losss_finite_differences` and the PyTorch golden test check it.
fn loss_head(
    p: &PpoParams,
    mb: &Minibatch<'_>,
    mu: &[f32],
    v: &[f32],
    log_sigma: &[f32],
) -> (PpoInfo, HeadGrads) {
    let (b, a) = (v.len(), log_sigma.len());
    let inv_b = 1.0 / b as f32;
    let sigma: Vec<f32> = log_sigma.iter().map(|l| l.exp()).collect();
    let var_old: Vec<f32> = mb.log_sigma_old.iter().map(|l| (2.0 * l).exp()).collect();
    let entropy = gaussian_entropy(log_sigma);
    let mut g = HeadGrads {
        mu: vec![0.0; b * a],
        // −c_H Ê[H]: ∂H/∂log σ_j = 1 for every step.
        log_sigma: vec![-p.entropy_coef; a],
        v: vec![0.0; b],
    };
    let (mut l_clip, mut kl, mut l_value, mut clipped) = (0.0f32, 0.0f32, 0.0f32, 0usize);
    let mut l_bounds = 0.0f32;
    // c_B Ê[Σ_j max(|μ_j| − m, 0)²]: each step's term weighs c_B / B.
    let g_bounds = p.bounds_coef * inv_b;
    // β Ê[KL] in the loss: each step's KL weighs β / B.
    let g_kl = p.kl_beta * inv_b;
    for (i, v_i) in v.iter().enumerate() {
        let row = i * a..(i + 1) * a;
        let (act, mu_i, mu_old) = (&mb.action[row.clone()], &mu[row.clone()], &mb.mu_old[row]);
        let log_pi = log_prob(act, mu_i, log_sigma);
        let r = ratio(log_pi, mb.log_pi_old[i]);
        let adv = mb.advantage[i];
        l_clip += clipped_surrogate(r, adv, p.clip_epsilon);
        kl += kl_diag_gaussian(mu_old, mb.log_sigma_old, mu_i, log_sigma);
        clipped += usize::from((r - 1.0).abs() > p.clip_epsilon);
        if p.bounds_coef > 0.0 {
            l_bounds += bounds_loss(mu_i, p.mean_bound);
        }
        let dv = v_i - mb.v_target[i];
        l_value += dv * dv;
        // −L^CLIP in the loss: ∂/∂log π_i = −(1/B) ∂surrogate/∂r · ∂r/∂log π.
        let g_log_pi = -inv_b
            * d_clipped_surrogate(r, adv, p.clip_epsilon)
            * d_ratio(log_pi, mb.log_pi_old[i], r);
        for j in 0..a {
            let z = (act[j] - mu_i[j]) / sigma[j];
            let diff = mu_i[j] - mu_old[j];
            let inv_var = 1.0 / (sigma[j] * sigma[j]);
            // ∂log π/∂μ = z / σ; ∂KL/∂μ = (μ − μ_old) / σ².
            g.mu[i * a + j] = g_log_pi * z / sigma[j] + g_kl * diff * inv_var;
            let excess = (mu_i[j].abs() - p.mean_bound).max(0.0);
            if excess > 0.0 && g_bounds > 0.0 {
                g.mu[i * a + j] += g_bounds * 2.0 * excess * mu_i[j].signum();
            }
            // ∂log π/∂log σ = z² − 1; ∂KL/∂log σ = 1 − (σ_old² + (μ_old − μ)²) / σ².
            g.log_sigma[j] +=
                g_log_pi * (z * z - 1.0) + g_kl * (1.0 - (var_old[j] + diff * diff) * inv_var);
        }
        // c_V Ê[(V − V^target)²]: ∂/∂V_i = 2 c_V (V_i − V^target_i) / B.
        g.v[i] = 2.0 * p.value_coef * inv_b * dv;
    }
    let (l_clip, kl, l_value, l_bounds) = (
        l_clip * inv_b,
        kl * inv_b,
        l_value * inv_b,
        l_bounds * inv_b,
    );
    let info = PpoInfo {
        loss: ppo_loss(
            kl_penalised_objective(l_clip, kl, p.kl_beta),
            l_value,
            entropy,
            l_bounds,
            p,
        ),
        l_clip,
        kl,
        entropy,
        value_loss: l_value,
        clip_fraction: clipped as f32 * inv_b,
        bounds_loss: l_bounds,
    };
    (info, g)
}

/// d loss / d θ of every parameter of [`PpoNets`].
#[derive(Debug, Clone)]
pub struct PpoGrads {
    /// The policy MLP's.
    pub policy: dense::Grads,
    /// log σ's, [A].
    pub log_std: Vec<f32>,
    /// The value MLP's.
    pub value: dense::Grads,
}

impl PpoGrads {
    /// The global L2 norms of the policy's gradient (its MLP and log σ) and of the value's.
    pub fn norms(&self) -> (f32, f32) {
        let sq = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>();
        let mlp = |g: &dense::Grads| g.dw.iter().chain(&g.db).map(|v| sq(v)).sum::<f32>();
        (
            (mlp(&self.policy) + sq(&self.log_std)).sqrt(),
            mlp(&self.value).sqrt(),
        )
    }

    /// Scales each network's gradient down to L2 norm `max` where it is longer (PyTorch's
    /// `clip_grad_norm_`, per network: the value's loss spikes do not shrink the policy's
    /// step, as they would under one norm over both).
    pub fn clip_norms(&mut self, max: f32) {
        let (p, v) = self.norms();
        let scale = |norm: f32| if norm > max { max / (norm + 1e-6) } else { 1.0 };
        let (sp, sv) = (scale(p), scale(v));
        let mul = |v: &mut [f32], s: f32| v.iter_mut().for_each(|x| *x *= s);
        let mul_mlp = |g: &mut dense::Grads, s: f32| {
            g.dw.iter_mut().chain(&mut g.db).for_each(|v| mul(v, s));
        };
        if sp < 1.0 {
            mul_mlp(&mut self.policy, sp);
            mul(&mut self.log_std, sp);
        }
        if sv < 1.0 {
            mul_mlp(&mut self.value, sv);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normalise::ObsNorm;

    #[test]
    fn gae_matches_a_hand_computed_fragment_with_a_truncation_and_a_termination() {
        // Five steps: an episode truncated by the time limit after step 1 (bootstraps from
        // its last state, V = 10), then one that terminates at step 3, then a step of a
        // third episode cut by the fragment's end (bootstraps from V(s_5) = 4).
        let reward = [1.0, 2.0, 0.5, 3.0, 1.0];
        let discount = [1.0, 1.0, 1.0, 0.0, 1.0];
        let end = [false, true, false, true, false];
        let value = [5.0, 6.0, 2.0, 1.0, 3.0];
        let next_value = [6.0, 10.0, 1.0, 7.0, 4.0];
        let (g, l) = (0.9f32, 0.5f32);
        let (adv, ret) = gae(&reward, &discount, &end, &value, &next_value, g, l);
        // By hand, from the end:
        let a4 = 1.0 + 0.9 * 4.0 - 3.0; // 1.6, the fragment's end: no carry
        let a3 = 3.0 + 0.0 - 1.0; // 2.0, terminal: no bootstrap, no carry
        let a2 = (0.5 + 0.9 * 1.0 - 2.0) + 0.45 * a3; // -0.6 + 0.9 = 0.3
        let a1 = 2.0 + 0.9 * 10.0 - 6.0; // 5.0, truncated: bootstrap, no carry
        let a0 = (1.0 + 0.9 * 6.0 - 5.0) + 0.45 * a1; // 1.4 + 2.25 = 3.65
        let want = [a0, a1, a2, a3, a4];
        for (got, want) in adv.iter().zip(want) {
            assert!((got - want).abs() < 1e-5, "{adv:?} vs {want:?}");
        }
        for ((r, a), v) in ret.iter().zip(&adv).zip(value) {
            assert!((r - (a + v)).abs() < 1e-6);
        }
    }

    #[test]
    fn the_kl_term_is_the_closed_form_for_two_diagonal_gaussians() {
        let (mu0, ls0) = ([0.3f32, -1.0, 0.0], [-0.5f32, 0.2, 0.0]);
        let (mu1, ls1) = ([0.1f32, -0.4, 0.0], [-0.2f32, 0.0, 0.0]);
        let kl = kl_diag_gaussian(&mu0, &ls0, &mu1, &ls1);
        // Per component: log(σ1/σ0) + (σ0² + (μ0 − μ1)²) / (2 σ1²) − ½, in f64.
        let want: f64 = (0..3)
            .map(|i| {
                let (s0, s1) = (f64::from(ls0[i]).exp(), f64::from(ls1[i]).exp());
                let d = f64::from(mu0[i] - mu1[i]);
                (s1 / s0).ln() + (s0 * s0 + d * d) / (2.0 * s1 * s1) - 0.5
            })
            .sum();
        assert!((f64::from(kl) - want).abs() < 1e-5, "{kl} vs {want}");
        // KL of a distribution to itself is 0, and KL is not symmetric.
        let same = kl_diag_gaussian(&mu0, &ls0, &mu0, &ls0);
        assert!(same.abs() < 1e-6, "{same}");
        let back = kl_diag_gaussian(&mu1, &ls1, &mu0, &ls0);
        assert!((back - kl).abs() > 1e-3);
    }

    #[test]
    fn log_probabilities_and_entropy_are_the_gaussians() {
        let lp = log_prob(&[0.5, -1.0], &[0.0, 0.0], &[0.0, 1.0f32.ln()]);
        let want = -0.5 * 0.25 - 0.5 * 1.0 - (2.0 * std::f32::consts::PI).ln();
        assert!((lp - want).abs() < 1e-5, "{lp} vs {want}");
        let h = gaussian_entropy(&[0.0, 0.5]);
        let want = 0.5 + (2.0 * std::f32::consts::PI * std::f32::consts::E).ln();
        assert!((h - want).abs() < 1e-5, "{h} vs {want}");
    }

    #[test]
    fn the_clipped_objective_takes_the_pessimistic_term() {
        // r = 1.5 with Â > 0 is clipped to 1.2; r = 0.5 with Â < 0 is clipped to 0.8 (the
        // smaller, i.e. more negative, of −0.5 and −0.8 is taken); r = 0.5 with Â > 0 and
        // r = 1.5 with Â < 0 are kept.
        let terms = [(1.5, 1.0), (0.5, -1.0), (0.5, 1.0), (1.5, -1.0)];
        let got = terms.map(|(r, adv)| clipped_surrogate(r, adv, 0.2));
        assert_eq!(got, [1.2, -0.8, 0.5, -1.5]);
        // Only the kept terms move with r.
        let slope = terms.map(|(r, adv)| d_clipped_surrogate(r, adv, 0.2));
        assert_eq!(slope, [0.0, 0.0, 1.0, -1.0]);
        // Inside the clip range both terms are one: the slope is Â.
        assert_eq!(d_clipped_surrogate(1.1, -2.0, 0.2), -2.0);
        let pen = kl_penalised_objective(1.0, 3.0, 0.01);
        assert!((pen - (1.0 - 0.03)).abs() < 1e-6, "{pen}");
    }

    /// A minibatch of `b` steps for `nets`: π_old near the current policy, with log π_old
    /// offsets that put half the ratios inside the clip range and half outside.
    fn minibatch(nets: &PpoNets, b: usize) -> [Vec<f32>; 7] {
        let (o, a) = (nets.obs_dim(), nets.action_dim());
        let wave = |n: usize, k: f32| (0..n).map(|i| ((i as f32 + 1.0) * k).sin()).collect();
        let obs: Vec<f32> = wave(b * o, 0.7);
        let mut ppo = Ppo::new(PpoParams::default(), nets.clone(), 1e-3);
        let mu = ppo.means(&obs, b);
        let action: Vec<f32> = mu
            .iter()
            .zip(wave(b * a, 1.3))
            .map(|(m, n): (&f32, f32)| m + 0.8 * n)
            .collect();
        let mu_old: Vec<f32> = mu
            .iter()
            .zip(wave(b * a, 2.1))
            .map(|(m, n)| m + 0.1 * n)
            .collect();
        let log_sigma_old: Vec<f32> = nets.log_std.iter().map(|l| l + 0.05).collect();
        let log_pi_old = (0..b)
            .map(|i| {
                let lp: f32 = (0..a)
                    .map(|j| {
                        let z = (action[i * a + j] - mu[i * a + j]) / nets.log_std[j].exp();
                        -0.5 * z * z - nets.log_std[j] - 0.5 * (2.0 * std::f32::consts::PI).ln()
                    })
                    .sum();
                lp + if i % 2 == 0 { 0.03 } else { -0.6 }
            })
            .collect();
        let advantage: Vec<f32> = wave(b, 0.9);
        let v_target: Vec<f32> = wave(b, 0.4).iter().map(|v| 2.0 * v).collect();
        [
            obs,
            action,
            log_pi_old,
            mu_old,
            log_sigma_old,
            advantage,
            v_target,
        ]
    }

    fn view(d: &[Vec<f32>; 7]) -> Minibatch<'_> {
        Minibatch {
            obs: &d[0],
            action: &d[1],
            log_pi_old: &d[2],
            mu_old: &d[3],
            log_sigma_old: &d[4],
            advantage: &d[5],
            v_target: &d[6],
        }
    }

    #[test]
    fn ppo_gradients_are_the_losss_finite_differences() {
        let device = Device::flex();
        device.seed(3);
        let nets = PpoNets::new(3, &[8, 8], 2, -0.3, &device);
        let data = minibatch(&nets, 6);
        let loss = |nets: &PpoNets| {
            let mut ppo = Ppo::new(PpoParams::default(), nets.clone(), 1e-3);
            f64::from(ppo.gradients(&view(&data)).0.loss)
        };
        let (info, g) = Ppo::new(PpoParams::default(), nets.clone(), 1e-3).gradients(&view(&data));
        assert!(
            info.clip_fraction > 0.0 && info.clip_fraction < 1.0,
            "{info:?}"
        );
        assert!(info.kl > 0.0, "{info:?}");
        // Central differences on a sample of every kind of parameter.
        let h = 1e-3f32;
        type Bump = Box<dyn FnMut(&mut PpoNets, f32)>;
        let check = |analytic: f32, mut bump: Bump, what: &str| {
            let (mut up, mut down) = (nets.clone(), nets.clone());
            bump(&mut up, h);
            bump(&mut down, -h);
            let numeric = (loss(&up) - loss(&down)) / (2.0 * f64::from(h));
            let tol = 2e-3 + 0.02 * numeric.abs();
            assert!(
                (f64::from(analytic) - numeric).abs() < tol,
                "{what}: analytic {analytic}, finite differences {numeric}"
            );
        };
        for k in [0, 5, 13] {
            check(
                g.policy.dw[0][k],
                Box::new(move |n, d| n.policy[0].w[k] += d),
                "policy w0",
            );
            check(
                g.value.dw[1][k],
                Box::new(move |n, d| n.value[1].w[k] += d),
                "value w1",
            );
        }
        for k in 0..2 {
            check(
                g.policy.db[2][k],
                Box::new(move |n, d| n.policy[2].b[k] += d),
                "policy b2",
            );
            check(
                g.log_std[k],
                Box::new(move |n, d| n.log_std[k] += d),
                "log σ",
            );
        }
        check(
            g.value.db[2][0],
            Box::new(|n, d| n.value[2].b[0] += d),
            "value b2",
        );
    }

    #[test]
    fn clipping_scales_each_networks_gradient_to_the_norm_and_leaves_short_ones() {
        let nets = PpoNets::seeded(3, &[8, 8], 2, -0.3, 5);
        let data = minibatch(&nets, 6);
        let (_, g) = Ppo::new(PpoParams::default(), nets.clone(), 1e-3).gradients(&view(&data));
        let (p, v) = g.norms();
        assert!(p > 0.0 && v > 0.0);
        let max = 0.5 * p.min(v);
        let mut c = g.clone();
        c.clip_norms(max);
        let (cp, cv) = c.norms();
        assert!(
            (cp - max).abs() < 1e-4 * max && (cv - max).abs() < 1e-4 * max,
            "{cp} {cv}"
        );
        // The direction is kept.
        let ratio = c.log_std[0] / g.log_std[0];
        assert!((ratio - max / p).abs() < 1e-4, "{ratio}");
        let mut long = g.clone();
        long.clip_norms(2.0 * p.max(v));
        assert_eq!(long.log_std, g.log_std);
        assert_eq!(long.value.dw, g.value.dw);
    }

    #[test]
    fn the_log_sigma_ceiling_falls_linearly_and_holds_log_sigma_under_it() {
        let c = LogStdCeiling {
            start: 0.0,
            end: -4.0,
        };
        assert_eq!(c.at(0, 100), 0.0);
        assert_eq!(c.at(25, 100), -1.0);
        assert_eq!(c.at(100, 100), -4.0);
        assert_eq!(c.at(500, 100), -4.0);
        let nets = PpoNets::seeded(3, &[8], 2, 0.0, 5);
        let data = minibatch(&nets, 6);
        let mut ppo = Ppo::new(PpoParams::default(), nets, 1e-3);
        ppo.set_log_std_ceiling(-1.5);
        ppo.step(&view(&data));
        assert!(
            ppo.nets().log_std.iter().all(|l| *l <= -1.5),
            "{:?}",
            ppo.nets().log_std
        );
    }

    #[test]
    fn log_sigma_is_held_at_its_floor() {
        let params = PpoParams {
            min_log_std: -0.2,
            ..PpoParams::default()
        };
        let nets = PpoNets::seeded(3, &[8], 2, -0.2, 5);
        let data = minibatch(&nets, 6);
        let mut ppo = Ppo::new(params, nets, 0.5);
        for _ in 0..20 {
            ppo.step(&view(&data));
        }
        assert!(
            ppo.nets().log_std.iter().all(|l| *l >= -0.2),
            "{:?}",
            ppo.nets().log_std
        );
    }

    #[test]
    fn the_bounds_loss_gradient_is_its_finite_differences() {
        // A bound of 0.05, so that the small means of a fresh policy pass it.
        let params = PpoParams {
            bounds_coef: 3.0,
            mean_bound: 0.05,
            ..PpoParams::default()
        };
        let device = Device::flex();
        device.seed(6);
        let nets = PpoNets::new(3, &[8, 8], 2, -0.3, &device);
        let data = minibatch(&nets, 6);
        let loss = |nets: &PpoNets| {
            let mut ppo = Ppo::new(params, nets.clone(), 1e-3);
            f64::from(ppo.gradients(&view(&data)).0.loss)
        };
        let (info, g) = Ppo::new(params, nets.clone(), 1e-3).gradients(&view(&data));
        assert!(info.bounds_loss > 0.0, "{info:?}");
        let h = 1e-3f32;
        for k in 0..2 {
            let (mut up, mut down) = (nets.clone(), nets.clone());
            up.policy[2].b[k] += h;
            down.policy[2].b[k] -= h;
            let numeric = (loss(&up) - loss(&down)) / (2.0 * f64::from(h));
            let analytic = f64::from(g.policy.db[2][k]);
            assert!(
                (analytic - numeric).abs() < 2e-3 + 0.02 * numeric.abs(),
                "policy b2[{k}]: analytic {analytic}, finite differences {numeric}"
            );
        }
        // Within the bound it adds nothing.
        assert_eq!(bounds_loss(&[0.9, -1.0, 0.0], 1.0), 0.0);
        assert!((bounds_loss(&[1.5, -3.0], 1.0) - (0.25 + 4.0)).abs() < 1e-6);
    }

    #[test]
    fn a_ppo_step_lowers_the_minibatchs_loss() {
        let device = Device::flex();
        device.seed(4);
        let nets = PpoNets::new(3, &[16, 16], 2, 0.0, &device);
        let data = minibatch(&nets, 32);
        let mut ppo = Ppo::new(PpoParams::default(), nets, 1e-3);
        let first = ppo.step(&view(&data)).loss;
        for _ in 0..20 {
            ppo.step(&view(&data));
        }
        let later = ppo.gradients(&view(&data)).0.loss;
        assert!(later < first, "{first} -> {later}");
    }

    #[test]
    fn the_acting_policy_is_the_trained_mean_on_raw_observations() {
        let device = Device::flex();
        device.seed(5);
        let nets = PpoNets::new(3, &[8], 2, -0.7, &device);
        let norm = ObsNorm {
            mean: vec![1.0, -2.0, 0.5],
            std: vec![2.0, 0.5, 1.0],
        };
        let raw = [3.0f32, -1.0, 0.25];
        let mut normalised = raw.to_vec();
        norm.apply(&mut normalised);
        let mut ppo = Ppo::new(PpoParams::default(), nets.clone(), 1e-3);
        let want = ppo.means(&normalised, 1);
        let mut acting = GaussianPolicy::new(3, &[8], 2);
        assert!(acting.load_flat(&[0.0; 3]).is_err());
        acting
            .load_flat(&GaussianPolicy::acting_flat(
                &nets.policy,
                &nets.log_std,
                Some(&norm),
            ))
            .unwrap();
        let (mut mean, mut log_std) = ([0.0; 2], [0.0; 2]);
        acting.distribution(&raw, &mut mean, &mut log_std);
        for (m, w) in mean.iter().zip(&want) {
            assert!((m - w).abs() < 1e-5, "{mean:?} vs {want:?}");
        }
        assert_eq!(log_std, [-0.7, -0.7]);
    }

    #[test]
    fn the_ratio_of_an_action_pi_old_found_all_but_impossible_stays_finite() {
        assert_eq!(ratio(0.0, -200.0), MAX_LOG_RATIO.exp());
        assert_eq!(ratio(-5.0, 200.0), (-MAX_LOG_RATIO).exp());
        assert_eq!(ratio(3.0, 3.0), 1.0);
        // Past the clamp the ratio no longer moves with log π.
        assert_eq!(d_ratio(0.0, -200.0, ratio(0.0, -200.0)), 0.0);
        assert_eq!(d_ratio(0.5, 0.0, ratio(0.5, 0.0)), 0.5f32.exp());
    }
}
