//! SAC's policy head and losses on the host, with their derivatives written out: the
//! squashed Gaussian of [`crate::sac::squashed_sample`] and the losses of Eqs. (SAC 5, 7,
//! 18), for a batch of B rows of A actions. Each is a few passes over [B, A] numbers, far
//! less than the dozens of tensor operations (each an allocation and a graph node) that
//! autodiff makes of them; `crate::sac`'s tests check both against each other.

/// ã = tanh(u), u = μ + σ ⊙ ε with log σ squashed into its bounds, and log π(ã|s), from the
/// policy MLP's output; what the derivative needs is kept.
#[derive(Debug, Clone, Default)]
pub struct Squashed {
    /// ã, [B, A].
    pub action: Vec<f32>,
    /// log π(ã|s), [B].
    pub log_pi: Vec<f32>,
    /// σ ⊙ ε, [B, A].
    sigma_eps: Vec<f32>,
    /// tanh of the raw log σ, [B, A].
    t: Vec<f32>,
    actions: usize,
    half_range: f32,
}

/// softplus(x) = log(1 + eˣ), without overflow.
#[inline]
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

impl Squashed {
    /// From the MLP's output `out` [B, 2A] (μ, then the raw log σ), the draws `eps` [B, A]
    /// and the bounds [lo, hi] of log σ:
    /// log σ = lo + (tanh(raw) + 1)(hi − lo)/2,
    /// log π(ã|s) = Σ_i [log N(u_i; μ_i, σ_i) − log(1 − tanh² u_i)], with
    /// log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u)).
    pub fn new(out: &[f32], eps: &[f32], actions: usize, [lo, hi]: [f32; 2]) -> Self {
        let a = actions;
        let rows = eps.len() / a;
        assert_eq!(out.len(), rows * 2 * a, "the policy's output is [B, 2A]");
        let half_range = 0.5 * (hi - lo);
        let log_norm = 0.5 * (2.0 * std::f32::consts::PI).ln();
        let mut s = Self {
            action: Vec::with_capacity(rows * a),
            log_pi: Vec::with_capacity(rows),
            sigma_eps: Vec::with_capacity(rows * a),
            t: Vec::with_capacity(rows * a),
            actions: a,
            half_range,
        };
        for (row, e) in out.chunks_exact(2 * a).zip(eps.chunks_exact(a)) {
            let (mu, raw) = row.split_at(a);
            let mut log_pi = 0.0;
            for ((&mu, &raw), &e) in mu.iter().zip(raw).zip(e) {
                let t = raw.tanh();
                let log_sigma = (t + 1.0) * half_range + lo;
                let sigma_eps = log_sigma.exp() * e;
                let u = mu + sigma_eps;
                let log_gauss = -0.5 * e * e - log_sigma - log_norm;
                let log_det = 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u));
                log_pi += log_gauss - log_det;
                s.action.push(u.tanh());
                s.sigma_eps.push(sigma_eps);
                s.t.push(t);
            }
            s.log_pi.push(log_pi);
        }
        s
    }

    /// d L / d out [B, 2A] for a loss L whose derivatives are `d_action` [B, A] in ã and
    /// `d_log_pi` in every row's log π (ε held fixed):
    /// d log π / d u = 2 tanh u, d log π / d log σ = −1 besides u's, du/dμ = 1,
    /// du/d log σ = σ ε, d log σ / d raw = (hi − lo)/2 · (1 − tanh² raw).
    pub fn backward(&self, d_action: &[f32], d_log_pi: f32) -> Vec<f32> {
        let a = self.actions;
        let mut d_out = vec![0.0; 2 * self.action.len()];
        for (k, d) in d_out.chunks_exact_mut(2 * a).enumerate() {
            let (d_mu, d_raw) = d.split_at_mut(a);
            for i in 0..a {
                let j = k * a + i;
                let act = self.action[j];
                let d_u = d_action[j] * (1.0 - act * act) + d_log_pi * 2.0 * act;
                d_mu[i] = d_u;
                let d_log_sigma = d_u * self.sigma_eps[j] - d_log_pi;
                d_raw[i] = d_log_sigma * self.half_range * (1.0 - self.t[j] * self.t[j]);
            }
        }
        d_out
    }
}

/// Eq. (SAC 5), L_Q = E[(Q1(s, a) − y)²] + E[(Q2(s, a) − y)²], and its derivatives in Q1
/// and Q2 (2 (Q_i − y) / B).
pub fn critic_loss(q1: &[f32], q2: &[f32], y: &[f32]) -> (f32, Vec<f32>, Vec<f32>) {
    let n = y.len() as f32;
    let (mut loss, mut d1, mut d2) = (
        0.0f64,
        Vec::with_capacity(y.len()),
        Vec::with_capacity(y.len()),
    );
    for ((&q1, &q2), &y) in q1.iter().zip(q2).zip(y) {
        let (e1, e2) = (q1 - y, q2 - y);
        loss += f64::from(e1 * e1 + e2 * e2);
        d1.push(2.0 * e1 / n);
        d2.push(2.0 * e2 / n);
    }
    ((loss / f64::from(n)) as f32, d1, d2)
}

/// The mean of `x`.
pub fn mean(x: &[f32]) -> f32 {
    (x.iter().map(|&v| f64::from(v)).sum::<f64>() / x.len().max(1) as f64) as f32
}

/// Eq. (SAC 18), L_α = E[−α (log π(ã|s) + H̄)] with α = exp(log α), and its derivative in
/// log α (log π held fixed).
pub fn alpha_loss(log_alpha: f32, log_pi: &[f32], target_entropy: f32) -> (f32, f32) {
    let loss = -log_alpha.exp() * (mean(log_pi) + target_entropy);
    // d/d log α of −e^{log α} c is −e^{log α} c: the loss itself.
    (loss, loss)
}
