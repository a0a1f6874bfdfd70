//! What the learner role is given and gives back, whichever its algorithm: where it starts
//! from ([`Resume`]), what it did ([`LearnerSummary`]) and why it stopped ([`LearnerError`]).

use crate::network::ShapeError;
use crate::params::ParamsError;
use crate::sac::UpdateInfo;
use armrl_proto::BatchLayout;
use armrl_proto::ipc::IpcError;
use serde::Serialize;
use std::path::PathBuf;

/// Why the learner stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// Shared-memory setup failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A port operation failed while running.
    #[error("learner: {what} failed: {reason}")]
    Port {
        /// The operation.
        what: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
    /// Replay sent a batch of another shape.
    #[error("learner: replay sent a batch of {got:?}, expected {expected:?}")]
    BatchShape {
        /// What arrived.
        got: BatchLayout,
        /// What the run's shapes say.
        expected: BatchLayout,
    },
    /// A loss became NaN or infinite.
    #[error(
        "learner: update {update} produced a non-finite loss ({info:?}); lower the learning rates or check the rewards"
    )]
    Diverged {
        /// Update index.
        update: u64,
        /// The update's scalars.
        info: UpdateInfo,
    },
    /// A PPO loss became NaN or infinite.
    #[error(
        "learner: PPO step {update} produced a non-finite loss ({info:?}); lower learner.ppo.lr or check the rewards"
    )]
    PpoDiverged {
        /// Minibatch step index.
        update: u64,
        /// The step's loss terms.
        info: crate::ppo::PpoInfo,
    },
    /// The acting network to publish holds a NaN or an infinity: the learner diverged.
    #[error(
        "learner: weights v{version} hold a non-finite value (parameter {index} is {value}); not published — lower the learning rate"
    )]
    NonFiniteWeights {
        /// The version that would have been published.
        version: u64,
        /// The first non-finite parameter, in the weights message's order.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// The run's networks cannot be built.
    #[error("learner: {0}")]
    Shape(#[from] ShapeError),
    /// A checkpoint could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] ParamsError),
    /// The checkpoint directory could not be created.
    #[error("cannot create checkpoint directory {path}: {reason}")]
    Io {
        /// Directory.
        path: String,
        /// OS error.
        reason: String,
    },
}

pub(crate) fn port_err(what: &'static str, e: impl std::fmt::Debug) -> LearnerError {
    LearnerError::Port {
        what,
        reason: format!("{e:?}"),
    }
}

/// What the learner did, written to the run directory at the end.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LearnerSummary {
    /// Updates (SAC's updates, PPO's minibatch steps).
    pub updates: u64,
    /// Transitions sampled.
    pub samples_total: u64,
    /// Newest published weights version.
    pub weights_version: u64,
    /// Mean updates per second from the first update to the last.
    pub updates_per_s: f64,
    /// The newest checkpoint written (the one resumed from if none could be written).
    pub checkpoint: Option<PathBuf>,
    /// Checkpoints that could not be written (a full disk): each left the previous ones
    /// intact and training went on.
    pub checkpoint_failures: u64,
    /// Why the last of them failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint_error: Option<String>,
    /// Scalars of the last update.
    pub critic_loss: f32,
    /// See `critic_loss`.
    pub actor_loss: f32,
    /// α at the end.
    pub alpha: f32,
    /// Seconds spent waiting for a batch from replay.
    pub waiting_s: f64,
    /// PPO with a `target_kl`: the batches whose epochs stopped early on the KL.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub early_stops: Option<u64>,
}

/// Where a learner starts from: afresh, or (restarted) from a checkpoint.
#[derive(Debug, Clone, Default)]
pub struct Resume {
    /// The checkpoint: networks, log α, Adam's state and the counts (`None`: fresh
    /// networks).
    pub checkpoint: Option<PathBuf>,
    /// Weights versions up to this one were published already (by the learner that
    /// died): the next one is newer, so no actor ever sees the version go backwards.
    pub weights_version_floor: u64,
}
