//! A run's trained policy, loaded from a checkpoint for acting outside training: what
//! `armrl eval` runs and what the Python package's `armrl.load_policy` returns.
//! Deterministic (SAC's squashed mean, PPO's mean clipped to [−1, 1], as the environment
//! clips its samples), or sampled as the actors sample with the caller's noise.

use crate::rundir::{RunDir, context};
use anyhow::{Context, Result};
use armrl_policy::Acting;
use armrl_policy::network::PolicyShape;
use std::path::{Path, PathBuf};

/// A loaded policy.
pub struct Policy {
    /// The network.
    pub acting: Acting,
    /// What it reads: observation length, frames, stack.
    pub shape: PolicyShape,
    /// Length of its actions.
    pub action_dim: usize,
    /// The checkpoint it came from.
    pub checkpoint: PathBuf,
    /// Whether these are the checkpoint's averaged weights (`learner.policy_average_updates`).
    pub averaged: bool,
    drawn: Vec<f32>,
    clipped: Vec<f32>,
}

/// The seed of evaluation episode `episode`: a stream of its own, apart from the actors'
/// training seeds (`armrl eval`, and the Python package's `armrl.eval`).
pub fn eval_seed(episode: u64) -> u64 {
    armrl_actor::env::mix_seed(0xe7a1_0000_0000 + episode)
}

/// The newest checkpoint of a run, or an error naming the run directory.
pub fn newest_checkpoint(run_dir: &Path) -> Result<PathBuf> {
    armrl_policy::checkpoint::newest_checkpoint(run_dir).with_context(|| {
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
            None => newest_checkpoint(run_dir.path())?,
        };
        let shape = PolicyShape::of_run(&context(&exp, &info))?;
        let (acting, averaged) =
            Acting::from_checkpoint(exp.learner.algorithm, &shape, &checkpoint, !newest)?;
        Ok(Self {
            acting,
            shape,
            action_dim: info.action_dim,
            checkpoint,
            averaged,
            drawn: vec![0.0; info.action_dim],
            clipped: vec![0.0; info.action_dim],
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
        self.acting.last_distribution()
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
        match noise {
            Some(n) => {
                let mut n = n.iter().copied();
                let mut next = || n.next().expect("noise as long as the action");
                self.acting
                    .draw(obs, frames, Some(&mut next), &mut self.drawn)
            }
            None => self.acting.draw(obs, frames, None, &mut self.drawn),
        };
        let env = self.acting.env_action(&self.drawn, &mut self.clipped);
        for (a, e) in action.iter_mut().zip(env) {
            *a = *e;
        }
    }
}
