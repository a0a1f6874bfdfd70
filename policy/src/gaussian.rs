//! PPO's acting policy, as actors and evaluation run it: μ(s) through the host MLP of
//! [`crate::dense`] and a free log σ per action component; and the log-density of its
//! samples, which the actors send with every step (the behaviour policy's log π_b).

use crate::dense::{self, HostLinear, Tape};
use crate::norm::ObsNorm;
use crate::params::{ParamInfo, ParamsError};

/// The acting side of PPO's policy, as actors and evaluation run it: μ(s) on the host and
/// the free log σ. Weights messages carry, per layer, the weights [in, out] then the
/// biases, then log σ ([`Self::acting_flat`]).
pub struct GaussianPolicy {
    layout: Vec<ParamInfo>,
    layers: Vec<HostLinear>,
    log_std: Vec<f32>,
    tape: Tape,
}

impl GaussianPolicy {
    /// A policy of `obs_dim → hidden → action_dim`, all zero until weights arrive.
    pub fn new(obs_dim: usize, hidden: &[usize], action_dim: usize) -> Self {
        let mut dims = vec![obs_dim];
        dims.extend_from_slice(hidden);
        dims.push(action_dim);
        let mut layout = Vec::new();
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(n, w)| {
                layout.push(ParamInfo {
                    name: format!("ppo.policy.{n}.weight"),
                    shape: vec![w[0], w[1]],
                });
                layout.push(ParamInfo {
                    name: format!("ppo.policy.{n}.bias"),
                    shape: vec![w[1]],
                });
                HostLinear {
                    w: vec![0.0; w[0] * w[1]],
                    b: vec![0.0; w[1]],
                }
            })
            .collect();
        layout.push(ParamInfo {
            name: "ppo.log_std".into(),
            shape: vec![action_dim],
        });
        Self {
            layout,
            layers,
            log_std: vec![0.0; action_dim],
            tape: Tape::default(),
        }
    }

    /// Hash of the parameter layout, as weights messages carry it.
    pub fn layout_hash(&self) -> u64 {
        crate::params::layout_hash(&self.layout)
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.layout.iter().map(ParamInfo::numel).sum()
    }

    /// The acting parameters of a policy's mean MLP `policy` and its `log_std`, in
    /// weights-message order, with the observation normaliser (if any) folded into the first
    /// layer so that they act on raw observations.
    pub fn acting_flat(policy: &[HostLinear], log_std: &[f32], norm: Option<&ObsNorm>) -> Vec<f32> {
        let mut layers = policy.to_vec();
        if let (Some(n), Some(first)) = (norm, layers.first_mut()) {
            n.fold_into(first, 0);
        }
        let mut flat = Vec::new();
        for l in &layers {
            flat.extend_from_slice(&l.w);
            flat.extend_from_slice(&l.b);
        }
        flat.extend_from_slice(log_std);
        flat
    }

    /// Replaces the parameters by a flat vector in [`Self::acting_flat`] order.
    pub fn load_flat(&mut self, flat: &[f32]) -> Result<(), ParamsError> {
        let expected = self.param_count();
        if flat.len() != expected {
            return Err(ParamsError::Length {
                got: flat.len(),
                expected,
            });
        }
        let mut at = 0;
        let mut take = |dst: &mut [f32]| {
            dst.copy_from_slice(&flat[at..at + dst.len()]);
            at += dst.len();
        };
        for l in &mut self.layers {
            take(&mut l.w);
            take(&mut l.b);
        }
        take(&mut self.log_std);
        Ok(())
    }

    /// (μ, log σ) for one observation, written to the two slices.
    pub fn distribution(&mut self, obs: &[f32], mean: &mut [f32], log_std: &mut [f32]) {
        mean.copy_from_slice(dense::forward(&self.layers, obs, 1, 1, &mut self.tape));
        log_std.copy_from_slice(&self.log_std);
    }
}

/// [`log_prob`] of each of the rows of `actions` and `means` ([n, A], row-major) under the
/// shared `log_std` [A].
pub fn log_probs(actions: &[f32], means: &[f32], log_std: &[f32]) -> Vec<f32> {
    let a = log_std.len();
    actions
        .chunks_exact(a)
        .zip(means.chunks_exact(a))
        .map(|(u, m)| log_prob(u, m, log_std))
        .collect()
}

/// log N(u; μ, σ²) summed over the components, on the host (the actors' log π_b).
pub fn log_prob(u: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    u.iter()
        .zip(mean)
        .zip(log_std)
        .map(|((u, m), l)| {
            let z = (u - m) / l.exp();
            -0.5 * z * z - l - half_log_2pi
        })
        .sum()
}
