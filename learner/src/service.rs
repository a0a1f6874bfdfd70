//! The learner process: SAC's loop ([`crate::sac_service`]) or PPO's
//! ([`crate::ppo_service`]), as the experiment's `learner.algorithm` says. Both open the
//! same ports ([`crate::ports`]), write checkpoints the same way ([`crate::checkpoint`]) and
//! report the same summary ([`crate::role`]).

use crate::Config;
use crate::role::{LearnerError, LearnerSummary, Resume};
use armrl_proto::{Algorithm, RunContext};
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// Runs the learner until `shutdown` is set; writes a final checkpoint. With a checkpoint
/// in `resume`, it first loads it and goes on from its counts. `planned_updates` is the
/// run's number of updates, which the learning-rate schedule spans.
pub fn run(
    config: &Config,
    ctx: &RunContext,
    seed: u64,
    run_dir: &Path,
    resume: &Resume,
    planned_updates: u64,
    shutdown: &AtomicBool,
) -> Result<LearnerSummary, LearnerError> {
    let run = match config.algorithm {
        Algorithm::Sac => crate::sac_service::run,
        Algorithm::Ppo => crate::ppo_service::run,
    };
    run(
        config,
        ctx,
        seed,
        run_dir,
        resume,
        planned_updates,
        shutdown,
    )
}
