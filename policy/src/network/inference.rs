//! The policy as the actors run it.

use super::encoder::images_from_frames;
use super::matrix;
use super::policy::{Actor, PolicyShape, ShapeError};
use burn::tensor::Device;

/// The policy as the actors run it: on the plain CPU device, one observation at a time,
/// with the Gaussian sampled on the host from the actor's own RNG (so an actor's actions
/// depend only on its seed and its weights).
pub struct PolicyInference {
    actor: Actor,
    shape: PolicyShape,
    device: Device,
    layout_hash: u64,
    param_count: usize,
}

impl PolicyInference {
    /// An untrained policy of the given shape (weights arrive with [`Self::load_flat`]).
    pub fn new(shape: &PolicyShape) -> Result<Self, ShapeError> {
        shape.check()?;
        let device = Device::flex();
        let actor = Actor::new(shape, &device);
        let layout = crate::params::layout(&actor);
        Ok(Self {
            layout_hash: crate::params::layout_hash(&layout),
            param_count: layout.iter().map(|p| p.numel()).sum(),
            actor,
            shape: shape.clone(),
            device,
        })
    }

    /// Hash of the parameter layout, as carried by weights messages.
    pub fn layout_hash(&self) -> u64 {
        self.layout_hash
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.param_count
    }

    /// The network's shape.
    pub fn shape(&self) -> &PolicyShape {
        &self.shape
    }

    /// Replaces the weights by a flat vector in [`crate::params::flatten`] order.
    pub fn load_flat(&mut self, flat: &[f32]) -> Result<(), crate::params::ParamsError> {
        let actor = self.actor.clone();
        self.actor = crate::params::load_flat(actor, flat)?;
        Ok(())
    }

    /// (mean, log σ) of u for one observation — the state vector and, for visual tasks,
    /// its stack of frames (oldest first, [`PolicyShape::stack_bytes`] bytes) — written to
    /// the two slices.
    pub fn distribution(&self, obs: &[f32], frames: &[u8], mean: &mut [f32], log_std: &mut [f32]) {
        debug_assert_eq!(obs.len(), self.shape.obs_dim);
        let x = matrix(obs, 1, self.shape.obs_dim, &self.device);
        let images = self.shape.conv.as_ref().map(|_| {
            debug_assert_eq!(frames.len(), self.shape.stack_bytes());
            let (k, frame) = (self.shape.frame_stack, self.shape.frame);
            images_from_frames(frames, 1, k, frame)
        });
        let (m, s) = self.actor.forward(x, images.as_ref());
        let m = m.into_data().try_into_vec::<f32>().expect("f32 tensor");
        let s = s.into_data().try_into_vec::<f32>().expect("f32 tensor");
        mean.copy_from_slice(&m);
        log_std.copy_from_slice(&s);
    }
}
