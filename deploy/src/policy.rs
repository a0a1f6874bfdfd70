//! A run's trained policy, loaded from a checkpoint for acting outside training: what
//! `armrl eval` runs and what the Python package's `armrl.load_policy` returns.
//! Deterministic (SAC's squashed mean, PPO's mean clipped to [−1, 1], as the environment
//! clips its samples), or sampled as the actors sample with the caller's noise.

use crate::rundir::{RunDir, context};
use anyhow::{Context, Result};
use armrl_learner::network::{PolicyInference, PolicyShape};
use armrl_learner::ppo::GaussianPolicy;
use armrl_proto::Algorithm;
use std::path::{Path, PathBuf};

/// The acting network of either algorithm.
pub enum Network {
    /// SAC's tanh-squashed Gaussian (with its image encoder, for visual tasks).
    Sac(PolicyInference),
    /// PPO's Gaussian.
    Ppo(GaussianPolicy),
}

/// A loaded policy.
pub struct Policy {
    /// The network.
    pub network: Network,
    /// What it reads: observation length, frames, stack.
    pub shape: PolicyShape,
    /// Length of its actions.
    pub action_dim: usize,
    /// The checkpoint it came from.
    pub checkpoint: PathBuf,
    /// Whether these are the checkpoint's averaged weights (`learner.policy_average_updates`).
    pub averaged: bool,
    mean: Vec<f32>,
    log_std: Vec<f32>,
}

/// The seed of evaluation episode `episode`: a stream of its own, apart from the actors'
/// training seeds (`armrl eval`, and the Python package's `armrl.eval`).
pub fn eval_seed(episode: u64) -> u64 {
    armrl_actor::env::mix_seed(0xe7a1_0000_0000 + episode)
}

/// The newest checkpoint of a run, or an error naming the run directory.
pub fn newest_checkpoint(run_dir: &Path) -> Result<PathBuf> {
    armrl_learner::newest_checkpoint(run_dir).with_context(|| {
        format!(
            "no checkpoint in {} (the learner writes them every learner.checkpoint_every updates and at its end)",
            run_dir.join("checkpoints").display()
        )
    })
}

impl Policy {
    /// The policy of the run in `run_dir` from `checkpoint` (the run's newest if `None`);
    /// its averaged weights where the checkpoint carries them, unless `newest`.
    pub fn load(run_dir: &RunDir, checkpoint: Option<&Path>, newest: bool) -> Result<Self> {
        // Acting reads the config and a checkpoint only: the run's message protocol does not
        // matter.
        let (exp, info) = run_dir.read_any_protocol()?;
        let checkpoint = match checkpoint {
            Some(p) => p.to_path_buf(),
            None => newest_checkpoint(&run_dir.0)?,
        };
        let shape = PolicyShape::of_run(&context(&exp, &info))?;
        let (network, averaged) = match exp.learner.algorithm {
            Algorithm::Sac => {
                let (flat, averaged) =
                    armrl_learner::load_policy_checkpoint_as(&checkpoint, &shape, !newest)?;
                let mut policy = PolicyInference::new(&shape)?;
                policy.load_flat(&flat)?;
                (Network::Sac(policy), averaged)
            }
            Algorithm::Ppo => {
                let hidden = exp.learner.ppo().hidden;
                let flat = armrl_learner::ppo_service::load_acting(
                    &checkpoint,
                    info.obs_dim,
                    &hidden,
                    info.action_dim,
                )?;
                let mut policy = GaussianPolicy::new(info.obs_dim, &hidden, info.action_dim);
                policy.load_flat(&flat)?;
                (Network::Ppo(policy), false)
            }
        };
        Ok(Self {
            network,
            shape,
            action_dim: info.action_dim,
            checkpoint,
            averaged,
            mean: vec![0.0; info.action_dim],
            log_std: vec![0.0; info.action_dim],
        })
    }

    /// The deterministic action for observation `obs` and frame stack `frames` (empty for a
    /// policy without an image encoder), into `action`.
    pub fn act(&mut self, obs: &[f32], frames: &[u8], action: &mut [f32]) {
        self.sample(obs, frames, None, action);
    }

    /// The distribution's mean and log σ for the last observation acted on, before SAC's
    /// squash or PPO's clip.
    pub fn last_distribution(&self) -> (&[f32], &[f32]) {
        (&self.mean, &self.log_std)
    }

    /// The action as the actors sample it, with `noise` (standard normal, one per action
    /// element; `None`: the deterministic action): SAC's tanh(μ + σ·noise), PPO's
    /// μ + σ·noise clipped to [−1, 1] as the environment clips it.
    ///
    /// # Panics
    /// If `noise` is shorter than the action.
    pub fn sample(
        &mut self,
        obs: &[f32],
        frames: &[u8],
        noise: Option<&[f32]>,
        action: &mut [f32],
    ) {
        let (mean, log_std) = (&mut self.mean, &mut self.log_std);
        match &mut self.network {
            Network::Sac(p) => p.distribution(obs, frames, mean, log_std),
            Network::Ppo(p) => p.distribution(obs, mean, log_std),
        }
        for (i, (a, m)) in action.iter_mut().zip(mean.iter()).enumerate() {
            let x = noise.map_or(*m, |n| m + log_std[i].exp() * n[i]);
            *a = match self.network {
                Network::Sac(_) => x.tanh(),
                Network::Ppo(_) => x.clamp(-1.0, 1.0),
            };
        }
    }
}
