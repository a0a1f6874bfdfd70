//! armrl's acting policies: what the actors, `armrl eval` and the Python package act with,
//! and what the learner trains and publishes.
//!
//! [`Acting`] is the policy of either algorithm — SAC's tanh-squashed Gaussian (behind the
//! image encoder of visual tasks, [`network`]) or PPO's Gaussian ([`gaussian`]) — with one
//! sampling rule and one rule for what the environment is given; [`FrameStack`] keeps the
//! camera frames a visual policy reads; [`checkpoint`] finds a run's checkpoints and loads
//! the acting network of one. Under them: the parameters as flat vectors and named layouts
//! ([`params`]), the observation normaliser folded into a first layer ([`norm`]), and the
//! hand-written kernels on plain slices ([`gemm`], [`dense`], [`conv`] and its
//! [`implicit`] GEMMs) whose backward
//! passes the learner turns on with the `train` feature. No autodiff and no optimiser here:
//! an actor's build has none.

pub mod acting;
pub mod checkpoint;
pub mod conv;
pub mod dense;
pub mod frames;
pub mod gaussian;
pub mod gemm;
pub mod implicit;
pub mod network;
pub mod norm;
pub mod params;

pub use acting::{Acting, CheckpointError};
pub use frames::FrameStack;
