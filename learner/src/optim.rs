//! Adam (Kingma & Ba 2015), fused into one pass over each parameter's elements.
//!
//! burn's own Adam computes the same update as a dozen tensor operations per parameter,
//! each a pass over memory with its own allocation (`armrl bench sac` shows what that
//! costs). This one walks a module's parameters with burn's `ModuleMapper`,
//! takes each gradient from burn's `GradientsParams` and keeps its moments on the host.

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};
use std::collections::HashMap;

/// Adam's state: the moments of every parameter it has stepped.
#[derive(Debug, Clone)]
pub struct Adam {
    beta1: f32,
    beta2: f32,
    eps: f32,
    moments: HashMap<ParamId, Moments>,
}

#[derive(Debug, Clone)]
struct Moments {
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

impl Adam {
    /// Adam with β = (0.9, 0.999) and ε = 1e-8 (PyTorch's defaults).
    pub fn new() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            moments: HashMap::new(),
        }
    }

    /// One step of learning rate `lr` for every parameter of `module` that has a gradient
    /// in `grads`; the others are left as they are.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, grads: GradientsParams) -> M {
        module.map(&mut Step {
            adam: self,
            grads,
            lr: lr as f32,
        })
    }

    /// θ ← θ − lr · m̂ / (√v̂ + ε) for one parameter, with the bias-corrected moments
    /// m̂ = m / (1 − β1^t), v̂ = v / (1 − β2^t) (folded into two scalars, as burn and
    /// PyTorch do).
    pub fn update(&mut self, id: ParamId, theta: &mut [f32], g: &[f32], lr: f32) {
        let (b1, b2) = (self.beta1, self.beta2);
        let s = self.moments.entry(id).or_insert_with(|| Moments {
            m: vec![0.0; g.len()],
            v: vec![0.0; g.len()],
            t: 0,
        });
        assert_eq!(s.m.len(), g.len(), "a parameter changed its shape");
        s.t += 1;
        let bc2 = (1.0 - b2.powi(s.t)).sqrt();
        let factor = lr * bc2 / (1.0 - b1.powi(s.t));
        let eps = self.eps * bc2;
        let c = [b1, b2, factor, eps];
        #[cfg(target_arch = "x86_64")]
        match crate::gemm::kernel() {
            crate::gemm::Kernel::Avx512 => {
                // SAFETY: the GEMM path is one the CPU runs (`gemm::kernel`).
                return unsafe { adam_avx512(theta, g, &mut s.m, &mut s.v, c) };
            }
            crate::gemm::Kernel::Avx2 => {
                // SAFETY: as above.
                return unsafe { adam_avx2(theta, g, &mut s.m, &mut s.v, c) };
            }
            crate::gemm::Kernel::Portable => {}
        }
        adam(theta, g, &mut s.m, &mut s.v, c);
    }
}

impl Adam {
    /// The moments (m, v) and step count of parameter `id`; `None` if never stepped.
    pub fn moments(&self, id: ParamId) -> Option<(&[f32], &[f32], i32)> {
        self.moments
            .get(&id)
            .map(|s| (s.m.as_slice(), s.v.as_slice(), s.t))
    }

    /// Sets the moments of parameter `id` (a checkpoint's, on resuming).
    pub fn set_moments(&mut self, id: ParamId, m: Vec<f32>, v: Vec<f32>, t: i32) {
        self.moments.insert(id, Moments { m, v, t });
    }
}

/// The update's loop, [β1, β2, step factor, ε'] (see [`Adam::update`]).
///
/// Gradients below [`TINY_GRAD`] count as 0 and moments below [`TINY_MOMENT`] become 0, so
/// that no operand of the loop is ever subnormal. A parameter whose gradient has become 0 (a
/// ReLU unit that no longer fires) otherwise sees its moments decay through the subnormal
/// range over thousands of steps, and on x86 every multiply, square root and division that
/// touches a subnormal takes a microcode assist of a hundred cycles or more: late in the
/// main job's run this loop took a fifth of the learner's time (`perf` of the learner).
/// What the flush changes is below any step that matters: with |g| < 2.8e-17 the update is
/// lr·m̂/(√v̂ + ε) < lr·3e-9.
#[inline(always)]
fn adam(theta: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: [f32; 4]) {
    let [b1, b2, factor, eps] = c;
    for (((p, &g), m), v) in theta.iter_mut().zip(g).zip(m).zip(v) {
        let g = flush(g, TINY_GRAD);
        *m = flush(b1 * *m + (1.0 - b1) * g, TINY_MOMENT);
        *v = flush(b2 * *v + (1.0 - b2) * g * g, TINY_MOMENT);
        *p -= factor * *m / (v.sqrt() + eps);
    }
}

/// |g| below 2⁻⁵⁵ counts as 0: then (1 − β2)·g² ≥ 2⁻¹²⁰ is a normal number.
const TINY_GRAD: f32 = f32::from_bits((127 - 55) << 23);

/// Moments below 2⁻¹⁰⁰ become 0: then β·m is a normal number.
const TINY_MOMENT: f32 = f32::from_bits((127 - 100) << 23);

/// `x`, or 0 if |x| < `tiny` — compared as bits (for non-negative floats their order), so
/// that the test itself is integer work that never meets a subnormal in a float unit.
#[inline(always)]
fn flush(x: f32, tiny: f32) -> f32 {
    if x.to_bits() & 0x7fff_ffff < tiny.to_bits() {
        0.0
    } else {
        x
    }
}

/// [`adam`] compiled for AVX-512 (16 lanes of square roots and divisions).
///
/// # Safety
/// AVX-512F must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn adam_avx512(theta: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: [f32; 4]) {
    adam(theta, g, m, v, c);
}

/// [`adam`] compiled for AVX2 (8 lanes).
///
/// # Safety
/// AVX2 and FMA must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn adam_avx2(theta: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: [f32; 4]) {
    adam(theta, g, m, v, c);
}

impl Default for Adam {
    fn default() -> Self {
        Self::new()
    }
}

struct Step<'a> {
    adam: &'a mut Adam,
    grads: GradientsParams,
    lr: f32,
}

impl ModuleMapper for Step<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id;
        let Some(grad) = self.grads.remove::<D>(id) else {
            return param;
        };
        let g = grad
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 gradient");
        let (adam, lr) = (&mut *self.adam, self.lr);
        param.map(|old| {
            let shape = old.shape();
            let device = old.device();
            let require_grad = old.is_require_grad();
            let mut theta = old
                .into_data()
                .try_into_vec::<f32>()
                .expect("f32 parameter");
            adam.update(id, &mut theta, &g, lr);
            let new = Tensor::<D>::from_data(TensorData::new(theta, shape), &device);
            if require_grad {
                new.require_grad()
            } else {
                new
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::AdamConfig;
    use burn::tensor::Device;

    #[test]
    fn subnormal_operands_are_flushed_and_normal_ones_kept() {
        assert_eq!(TINY_GRAD, 2f32.powi(-55));
        assert_eq!(TINY_MOMENT, 2f32.powi(-100));
        assert_eq!(flush(1e-40, TINY_MOMENT), 0.0);
        assert_eq!(flush(-1e-20, TINY_GRAD), 0.0);
        assert_eq!(flush(-3e-17, TINY_GRAD), -3e-17);
        assert_eq!(flush(1e-30, TINY_MOMENT), 1e-30);
        // A parameter whose gradient stopped: its moments reach 0 without ever being
        // subnormal, and the parameter stays where it is once they have.
        let (mut p, mut m, mut v) = ([1.0f32], [0.0f32], [0.0f32]);
        adam(&mut p, &[0.5], &mut m, &mut v, [0.9, 0.999, 1e-3, 1e-8]);
        for _ in 0..200_000 {
            adam(&mut p, &[0.0], &mut m, &mut v, [0.9, 0.999, 1e-3, 1e-8]);
            for x in [m[0], v[0]] {
                assert!(x == 0.0 || x.is_normal(), "subnormal moment {x:e}");
            }
        }
        assert_eq!((m[0], v[0]), (0.0, 0.0));
    }

    #[test]
    fn three_steps_equal_burns_adam() {
        // The same module, gradients of one loss at each step, stepped by burn's Adam and
        // by this one.
        let device = Device::flex().autodiff();
        device.seed(7);
        let start: Linear = LinearConfig::new(5, 3).init(&device);
        let x = Tensor::<2>::from_data(
            TensorData::new((0..20).map(|i| (i as f32 - 9.5) / 7.0).collect(), [4, 5]),
            &device,
        );
        let before = crate::params::flatten(&start);
        let mut theirs = start.clone();
        let mut burn_adam = AdamConfig::new().with_epsilon(1e-8).init();
        let mut ours = start;
        let mut adam = Adam::new();
        for _ in 0..3 {
            let loss = |m: &Linear| m.forward(x.clone()).square().mean();
            let g = loss(&theirs).backward();
            let g = GradientsParams::from_grads(g, &theirs);
            theirs = burn_adam.step(1e-2, theirs, g);
            let g = loss(&ours).backward();
            let g = GradientsParams::from_grads(g, &ours);
            ours = adam.step(1e-2, ours, g);
        }
        let flat = |m: &Linear| crate::params::flatten(m);
        let (a, b) = (flat(&theirs), flat(&ours));
        assert!(
            a.iter().zip(&before).all(|(x, y)| x != y),
            "every parameter moved"
        );
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-6, "{x} vs {y}");
        }
    }
}
