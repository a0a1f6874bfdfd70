//! The networks of SAC, defined once: the tanh-squashed Gaussian policy (used by the learner
//! for training and by the actors for inference), the twin Q critics, and the image encoder
//! of visual tasks (convolutions, then a spatial softmax).
//!
//! The tensor library (burn 0.22, CPU `flex` backend) is named here, in [`crate::params`],
//! [`crate::optim`], [`crate::sac`] and for its CPU device in the learner loop. It holds
//! the parameters (initialisation, checkpoints, the actors' copies) and differentiates the
//! SAC losses; the arithmetic of the networks themselves — the encoder's in [`crate::conv`],
//! the MLPs' in [`crate::dense`] — is plain slices and the GEMM of [`crate::gemm`], with
//! hand-written backward passes that hand their gradients to burn's `GradientsParams`.
mod critic;
mod encoder;
mod inference;
mod mlp;
mod policy;

pub use armrl_proto::ConvSpec;
pub use critic::{Critic, QNetwork, TwinQ};
pub use encoder::{EncoderShape, EncoderTape, ImageEncoder, Images, images_from_frames};
pub use inference::PolicyInference;
pub use mlp::Mlp;
pub use policy::{Actor, Policy, PolicyShape, ShapeError, features};

use burn::tensor::{Device, Tensor, TensorData};

/// log σ is squashed into [LOG_STD_MIN, LOG_STD_MAX] by default (CleanRL's bounds; the
/// published visual-reacher code and the PyTorch reference use [-10, 2]).
pub const LOG_STD_MIN: f32 = -5.0;
/// See [`LOG_STD_MIN`].
pub const LOG_STD_MAX: f32 = 2.0;

/// A row-major [rows, cols] tensor from a slice.
pub fn matrix(data: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data.to_vec(), [rows, cols]), device)
}

#[cfg(test)]
mod tests;
