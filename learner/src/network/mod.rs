//! The networks of SAC: the acting ones of [`armrl_policy::network`] (the tanh-squashed
//! Gaussian policy and the image encoder, re-exported here) with what training adds to them
//! ([`EncoderTrain`], [`MlpAdam`]), and the twin Q critics.
//!
//! The tensor library (burn 0.22, CPU `flex` backend) is named here, in [`crate::params`],
//! [`crate::optim`], [`crate::sac`] and for its CPU device in the learner loop. It holds
//! the parameters (initialisation, checkpoints, the actors' copies) and differentiates the
//! SAC losses; the arithmetic of the networks themselves — the encoder's in [`crate::conv`],
//! the MLPs' in [`crate::dense`] — is plain slices and the GEMM of [`crate::gemm`], with
//! hand-written backward passes that hand their gradients to burn's `GradientsParams`.
mod critic;
mod train;

pub use armrl_policy::network::*;
pub use critic::{Critic, QNetwork, TwinQ};
pub use train::{EncoderTape, EncoderTrain, MlpAdam};

#[cfg(test)]
mod tests;
