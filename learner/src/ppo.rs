//! Proximal Policy Optimization with a fixed KL penalty, as seed 001 uses it (§II-C, §III-E):
//! L^KLPEN = L^CLIP − β KL[π_old, π_new] (eqs. 1–3), ε = 0.2, fixed β = 0.01, entropy
//! coefficient 0.001, a value loss, and advantages by GAE(γ, λ) (Schulman et al. 2016).
//! The policy is a Gaussian N(μ(s), σ²) whose log σ are free parameters, apart from the
//! network (§III-F); its actions are clipped to [−1, 1] by the environment.
//!
//! One function per equation, paper symbols as names; `detach` where the paper holds a
//! quantity fixed (π_old, Â, the value targets). The learner loop and the on-policy queue
//! table that feed these are built on top of them.

use burn::tensor::Tensor;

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

/// log N(a; μ, σ²) summed over the action's components, [B, 1].
pub fn gaussian_log_prob(a: Tensor<2>, mu: Tensor<2>, log_sigma: Tensor<2>) -> Tensor<2> {
    let z = (a - mu) / log_sigma.clone().exp();
    (z.square() * -0.5 - log_sigma - 0.5 * (2.0 * std::f32::consts::PI).ln()).sum_dim(1)
}

/// Entropy of N(μ, σ²) summed over the components, [B, 1]: Σ (log σ + ½ log 2πe).
pub fn gaussian_entropy(log_sigma: Tensor<2>) -> Tensor<2> {
    (log_sigma + 0.5 * (2.0 * std::f32::consts::PI * std::f32::consts::E).ln()).sum_dim(1)
}

/// KL[π_old, π_new] of two diagonal Gaussians, closed form, [B, 1]:
/// Σ_i log(σ_new / σ_old) + (σ_old² + (μ_old − μ_new)²) / (2 σ_new²) − ½.
pub fn kl_diag_gaussian(
    mu_old: Tensor<2>,
    log_sigma_old: Tensor<2>,
    mu_new: Tensor<2>,
    log_sigma_new: Tensor<2>,
) -> Tensor<2> {
    let var_old = (log_sigma_old.clone() * 2.0).exp();
    let var_new = (log_sigma_new.clone() * 2.0).exp();
    (log_sigma_new - log_sigma_old + (var_old + (mu_old - mu_new).square()) / (var_new * 2.0) - 0.5)
        .sum_dim(1)
}

/// Eq. 2: r_t(θ) = π_new(a_t|s_t) / π_old(a_t|s_t), from log-probabilities.
pub fn ratio(log_pi_new: Tensor<2>, log_pi_old: Tensor<2>) -> Tensor<2> {
    (log_pi_new - log_pi_old.detach()).exp()
}

/// Eq. 1: L^CLIP = Ê[min(r Â, clip(r, 1 − ε, 1 + ε) Â)] (to be maximised).
pub fn clip_objective(r: Tensor<2>, advantage: Tensor<2>, epsilon: f32) -> Tensor<1> {
    let advantage = advantage.detach();
    let unclipped = r.clone() * advantage.clone();
    let clipped = r.clamp(1.0 - epsilon, 1.0 + epsilon) * advantage;
    unclipped.min_pair(clipped).mean()
}

/// Eq. 3: L^KLPEN = L^CLIP − β Ê[KL[π_old, π_new]] (to be maximised).
pub fn kl_penalised_objective(l_clip: Tensor<1>, kl: Tensor<2>, beta: f32) -> Tensor<1> {
    l_clip - kl.mean() * beta
}

/// The critic's loss: Ê[(V(s) − V^target)²], the targets held fixed.
pub fn value_loss(v: Tensor<2>, v_target: Tensor<2>) -> Tensor<1> {
    (v - v_target.detach()).square().mean()
}

/// What one minibatch step minimises: −L^KLPEN + c_V L_V − c_H Ê[H[π_new]].
pub fn ppo_loss(
    l_klpen: Tensor<1>,
    l_value: Tensor<1>,
    entropy: Tensor<2>,
    params: &PpoParams,
) -> Tensor<1> {
    l_klpen.neg() + l_value * params.value_coef - entropy.mean() * params.entropy_coef
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::matrix;
    use burn::tensor::Device;

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_into_vec::<f32>().unwrap()
    }

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_scalar::<f32>()
    }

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
        let device = Device::flex();
        let (mu0, ls0) = ([0.3f32, -1.0, 0.0], [-0.5f32, 0.2, 0.0]);
        let (mu1, ls1) = ([0.1f32, -0.4, 0.0], [-0.2f32, 0.0, 0.0]);
        let t = |v: &[f32]| matrix(v, 1, 3, &device);
        let kl = values(kl_diag_gaussian(t(&mu0), t(&ls0), t(&mu1), t(&ls1)))[0];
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
        let same = values(kl_diag_gaussian(t(&mu0), t(&ls0), t(&mu0), t(&ls0)))[0];
        assert!(same.abs() < 1e-6, "{same}");
        let back = values(kl_diag_gaussian(t(&mu1), t(&ls1), t(&mu0), t(&ls0)))[0];
        assert!((back - kl).abs() > 1e-3);
    }

    #[test]
    fn log_probabilities_and_entropy_are_the_gaussians() {
        let device = Device::flex();
        let t = |v: &[f32]| matrix(v, 1, 2, &device);
        let lp = values(gaussian_log_prob(
            t(&[0.5, -1.0]),
            t(&[0.0, 0.0]),
            t(&[0.0, 1.0f32.ln()]),
        ))[0];
        let want = -0.5 * 0.25 - 0.5 * 1.0 - (2.0 * std::f32::consts::PI).ln();
        assert!((lp - want).abs() < 1e-5, "{lp} vs {want}");
        let h = values(gaussian_entropy(t(&[0.0, 0.5])))[0];
        let want = 0.5 + (2.0 * std::f32::consts::PI * std::f32::consts::E).ln();
        assert!((h - want).abs() < 1e-5, "{h} vs {want}");
    }

    #[test]
    fn the_clipped_objective_takes_the_pessimistic_term() {
        let device = Device::flex();
        let col = |v: &[f32]| matrix(v, v.len(), 1, &device);
        // r = 1.5 with Â > 0 is clipped to 1.2; r = 0.5 with Â < 0 is clipped to 0.8 (the
        // smaller, i.e. more negative, of −0.5 and −0.8 is taken); r = 0.5 with Â > 0 and
        // r = 1.5 with Â < 0 are kept.
        let r = col(&[1.5, 0.5, 0.5, 1.5]);
        let adv = col(&[1.0, -1.0, 1.0, -1.0]);
        let l = scalar(clip_objective(r, adv, 0.2));
        let want = (1.2 - 0.8 + 0.5 - 1.5) / 4.0;
        assert!((l - want).abs() < 1e-6, "{l} vs {want}");
        let pen = scalar(kl_penalised_objective(
            Tensor::from_floats([1.0f32], &device),
            col(&[2.0, 4.0]),
            0.01,
        ));
        assert!((pen - (1.0 - 0.03)).abs() < 1e-6, "{pen}");
    }
}
