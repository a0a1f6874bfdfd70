//! The multi-layer perceptron of every network, as the tensor library's modules, and its
//! host copies for [`crate::dense`].

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

/// A multi-layer perceptron with ReLU between layers and a linear output.
#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    /// `input → hidden[0] → … → output`.
    pub fn new(input: usize, hidden: &[usize], output: usize, device: &Device) -> Self {
        let mut dims = vec![input];
        dims.extend_from_slice(hidden);
        dims.push(output);
        let layers = dims
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Self { layers }
    }

    /// The layers (the learner's optimiser steps them by their parameter ids).
    pub fn layers(&self) -> &[Linear] {
        &self.layers
    }

    /// The layers' weights and biases on the host, for [`crate::dense`].
    pub fn linears(&self) -> Vec<crate::dense::HostLinear> {
        self.layers
            .iter()
            .map(|l| {
                let [_, out] = l.weight.dims();
                crate::dense::HostLinear {
                    w: host_values(l.weight.val()),
                    b: biases(l.bias.as_ref(), out),
                }
            })
            .collect()
    }

    /// The same layers (same parameter ids) with the weights and biases of `host`.
    pub fn with_host(self, host: &[crate::dense::HostLinear]) -> Self {
        let layers = self
            .layers
            .into_iter()
            .zip(host)
            .map(|(mut l, h)| {
                l.weight = l.weight.map(|old| replaced(old, &h.w));
                l.bias = l.bias.map(|b| b.map(|old| replaced(old, &h.b)));
                l
            })
            .collect();
        Self { layers }
    }

    /// Applies the layers.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }
}

/// A tensor's elements on the host.
pub(crate) fn host_values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 parameters")
}

/// A layer's biases on the host (zeros for a layer without them).
pub(crate) fn biases(bias: Option<&burn::module::Param<Tensor<1>>>, n: usize) -> Vec<f32> {
    bias.map_or_else(|| vec![0.0; n], |b| host_values(b.val()))
}

/// A tensor of `old`'s shape, device and gradient tracking holding `values`.
pub(crate) fn replaced<const D: usize>(old: Tensor<D>, values: &[f32]) -> Tensor<D> {
    let (shape, device) = (old.shape(), old.device());
    let require_grad = old.is_require_grad();
    let new = Tensor::<D>::from_data(TensorData::new(values.to_vec(), shape), &device);
    if require_grad {
        new.require_grad()
    } else {
        new
    }
}
