//! What training adds to the acting networks of [`armrl_policy::network`]: the image
//! encoder's forward pass with a tape and the gradients of its weights, and Adam steps of the
//! MLPs' host copies.

use super::{ImageEncoder, Images, Mlp};
use burn::tensor::{Device, Tensor, TensorData};

/// What training needs of an encoder's forward pass (see [`EncoderTrain::encode_train`]).
pub struct EncoderTape {
    layers: Vec<crate::conv::Layer>,
    weights: Vec<(Vec<f32>, Vec<f32>)>,
    tape: crate::conv::Tape,
    /// The features, a leaf of the autodiff graph whose gradient
    /// [`EncoderTrain::gradients`] reads.
    pub features: Tensor<2>,
}

/// The image encoder in training.
pub trait EncoderTrain {
    /// Features of `images` as a leaf on the autodiff `device` that records its gradient,
    /// with the tape [`Self::gradients`] turns that gradient into the weights' with.
    fn encode_train(&self, images: &Images, device: &Device) -> EncoderTape;

    /// Adds the gradients of every weight and bias to `grads`, given the backward pass
    /// `autodiff` of a loss that read `tape.features`. Nothing is added if the loss did not
    /// depend on them.
    fn gradients(
        &self,
        tape: &EncoderTape,
        autodiff: &burn::tensor::Gradients,
        grads: &mut burn::optim::GradientsParams,
    );

    /// [`Self::gradients`] given the features' gradient `d` [N, 2C] itself.
    fn gradients_of(
        &self,
        tape: &EncoderTape,
        d: &[f32],
        device: &Device,
        grads: &mut burn::optim::GradientsParams,
    );
}

impl EncoderTrain for ImageEncoder {
    fn encode_train(&self, images: &Images, device: &Device) -> EncoderTape {
        let layers = self.layers(images);
        let weights = self.gemm_weights();
        // The tape keeps the images (shared) rather than a copy for the backward pass.
        let mut tape = crate::conv::Tape::sharing(images.data.clone());
        let f = crate::conv::forward(
            &layers,
            &weights,
            &images.data,
            images.n,
            rayon::current_num_threads(),
            Some(&mut tape),
        );
        let features =
            Tensor::from_data(TensorData::new(f, [images.n, 2 * self.channels()]), device)
                .require_grad();
        EncoderTape {
            layers,
            weights,
            tape,
            features,
        }
    }

    fn gradients(
        &self,
        tape: &EncoderTape,
        autodiff: &burn::tensor::Gradients,
        grads: &mut burn::optim::GradientsParams,
    ) {
        let Some(d) = tape.features.grad(autodiff) else {
            return;
        };
        let device = d.device();
        let d = d.into_data().try_into_vec::<f32>().expect("f32 gradient");
        self.gradients_of(tape, &d, &device, grads);
    }

    fn gradients_of(
        &self,
        tape: &EncoderTape,
        d: &[f32],
        device: &Device,
        grads: &mut burn::optim::GradientsParams,
    ) {
        let device = device.clone();
        let layer_grads = crate::conv::backward(
            &tape.layers,
            &tape.weights,
            &tape.tape,
            d,
            rayon::current_num_threads(),
        );
        for ((conv, l), g) in self.convs().iter().zip(&tape.layers).zip(layer_grads) {
            let dw = crate::conv::from_gemm_layout(&g.dwm, l.c_out, l.c_in, l.k);
            let dw =
                Tensor::<4>::from_data(TensorData::new(dw, [l.c_out, l.c_in, l.k, l.k]), &device);
            grads.register(conv.weight.id, dw);
            if let Some(b) = &conv.bias {
                let db = Tensor::<1>::from_data(TensorData::new(g.db, [l.c_out]), &device);
                grads.register(b.id, db);
            }
        }
    }
}

/// The MLPs' host copies in training.
pub trait MlpAdam {
    /// One Adam step of the layers' host copies `host` by the gradients `g` (moments kept
    /// in `adam` under the parameters' ids); [`Mlp::with_host`] then hands the values to
    /// the layers.
    fn adam_host(
        &self,
        host: &mut [crate::dense::HostLinear],
        g: &crate::dense::Grads,
        adam: &mut crate::optim::Adam,
        lr: f32,
    );
}

impl MlpAdam for Mlp {
    fn adam_host(
        &self,
        host: &mut [crate::dense::HostLinear],
        g: &crate::dense::Grads,
        adam: &mut crate::optim::Adam,
        lr: f32,
    ) {
        for (((l, h), dw), db) in self.layers().iter().zip(host).zip(&g.dw).zip(&g.db) {
            adam.update(l.weight.id, &mut h.w, dw, lr);
            if let Some(b) = &l.bias {
                adam.update(b.id, &mut h.b, db, lr);
            }
        }
    }
}
