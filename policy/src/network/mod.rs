//! The acting networks of SAC, defined once: the tanh-squashed Gaussian policy and the image
//! encoder of visual tasks (convolutions, then a spatial softmax), as the tensor library's
//! modules — the learner trains these same modules (`armrl_learner::network` adds the
//! critics and the gradients), the actors run them one observation at a time
//! ([`PolicyInference`]).
//!
//! The tensor library (burn 0.22, CPU `flex` backend, here without autodiff) holds the
//! parameters (initialisation, checkpoints, the actors' copies) and runs the MLPs; the
//! encoder's arithmetic is [`crate::conv`]'s, plain slices and the GEMM of [`crate::gemm`].
mod encoder;
mod inference;
mod mlp;
mod policy;

pub use armrl_proto::ConvSpec;
pub use encoder::{EncoderShape, ImageEncoder, Images, images_from_frames};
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
