//! The MLPs' arithmetic on plain f32 slices: linear layers with ReLU between them, the
//! forward pass with a tape and the backward pass to every weight's gradient and, when asked,
//! the input's. As with the image encoder ([`crate::conv`]), the tensor library keeps the
//! parameters, the optimiser and the losses around them; it hands in the output's gradient
//! and takes back the weights', faster than its own matmuls and their autodiff on a CPU
//! (`armrl bench sac` measures both).
//!
//! Layouts: activations row-major [B, features]; a layer's weights [in, out] row-major (the
//! tensor library's `Linear` layout, y = x W + b).

use crate::gemm::{Mat, matmul};

/// One linear layer's parameters on the host (beside the tensor library's `Linear`, which holds
/// them for training and checkpoints): weights [in, out] row-major and biases [out].
#[derive(Debug, Clone)]
pub struct HostLinear {
    /// Weights, [in, out].
    pub w: Vec<f32>,
    /// Biases, [out].
    pub b: Vec<f32>,
}

impl HostLinear {
    /// Output width.
    pub fn out(&self) -> usize {
        self.b.len()
    }

    /// Input width.
    pub fn inp(&self) -> usize {
        self.w.len() / self.b.len()
    }
}

/// A forward pass's activations, kept for [`backward`]; its buffers are reused by the next
/// pass through the same tape.
// (What only the backward pass reads is there without the `train` feature too.)
#[cfg_attr(not(feature = "train"), allow(dead_code))]
#[derive(Debug, Default)]
pub struct Tape {
    /// The input of every layer (the previous layer's ReLU output after the first).
    inputs: Vec<Vec<f32>>,
    output: Vec<f32>,
    /// Gradient buffers of the backward pass.
    scratch: [Vec<f32>; 2],
    batch: usize,
}

/// The gradients of one backward pass.
#[cfg(feature = "train")]
#[derive(Debug, Default, Clone)]
pub struct Grads {
    /// d loss / d W per layer, [in, out] (empty unless parameters were asked for).
    pub dw: Vec<Vec<f32>>,
    /// d loss / d b per layer.
    pub db: Vec<Vec<f32>>,
    /// d loss / d input, [B, in] (if asked for).
    pub dx: Option<Vec<f32>>,
}

/// `buf` with `len` elements, its contents unspecified (reused, not cleared).
fn sized(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() != len {
        buf.resize(len, 0.0);
    }
    buf
}

/// The MLP's output [B, out] of `x` [B, in]: ReLU after every layer but the last; the
/// activations stay in `tape` for [`backward`].
pub fn forward<'t>(
    layers: &[HostLinear],
    x: &[f32],
    batch: usize,
    threads: usize,
    tape: &'t mut Tape,
) -> &'t [f32] {
    tape.batch = batch;
    tape.inputs.resize_with(layers.len(), Vec::new);
    sized(&mut tape.inputs[0], x.len()).copy_from_slice(x);
    for (n, l) in layers.iter().enumerate() {
        let (inp, out) = (l.inp(), l.out());
        let (done, rest) = tape.inputs.split_at_mut(n + 1);
        let input = &done[n];
        assert_eq!(input.len(), batch * inp, "layer {n} has {inp} inputs");
        let last = n + 1 == layers.len();
        let y = sized(
            if last { &mut tape.output } else { &mut rest[0] },
            batch * out,
        );
        matmul(
            batch,
            out,
            inp,
            (y, out, 1),
            false,
            Mat::rows(input, inp),
            Mat::rows(&l.w, out),
            threads,
        );
        for row in y.chunks_exact_mut(out) {
            for (v, b) in row.iter_mut().zip(&l.b) {
                *v = if last { *v + b } else { (*v + b).max(0.0) };
            }
        }
    }
    &tape.output
}

/// Gradients given `dy` = d loss / d output [B, out] of the forward pass recorded in
/// `tape`: every layer's weights and biases if `params`, the input's if `input`.
#[cfg(feature = "train")]
pub fn backward(
    layers: &[HostLinear],
    tape: &mut Tape,
    dy: &[f32],
    params: bool,
    input: bool,
    threads: usize,
) -> Grads {
    let batch = tape.batch;
    assert_eq!(
        tape.inputs.len(),
        layers.len(),
        "the tape is of another MLP"
    );
    let mut grads = Grads::default();
    let [g, dx] = &mut tape.scratch;
    sized(g, dy.len()).copy_from_slice(dy);
    for (n, (l, x)) in layers.iter().zip(&tape.inputs).enumerate().rev() {
        let (inp, out) = (l.inp(), l.out());
        if params {
            let mut dw = vec![0.0f32; inp * out];
            matmul(
                inp,
                out,
                batch,
                (&mut dw, out, 1),
                false,
                Mat::transposed(x, inp),
                Mat::rows(g, out),
                threads,
            );
            let mut db = vec![0.0f32; out];
            for row in g.chunks_exact(out) {
                for (d, v) in db.iter_mut().zip(row) {
                    *d += v;
                }
            }
            grads.dw.push(dw);
            grads.db.push(db);
        }
        if n == 0 && !input {
            break;
        }
        let d = sized(dx, batch * inp);
        matmul(
            batch,
            inp,
            out,
            (d, inp, 1),
            false,
            Mat::rows(g, out),
            Mat::transposed(&l.w, out),
            threads,
        );
        if n > 0 {
            // x is the previous layer's ReLU output: its derivative is 1 where x > 0.
            // (A select, not a branch, so that it vectorises.)
            for (d, &v) in d.iter_mut().zip(x) {
                *d = if v > 0.0 { *d } else { 0.0 };
            }
        }
        std::mem::swap(g, dx);
    }
    if params {
        grads.dw.reverse();
        grads.db.reverse();
    }
    if input {
        grads.dx = Some(g.clone());
    }
    grads
}

/// Row-wise concatenation of `a` [B, p] and `b` [B, q] into [B, p + q].
pub fn concat(a: &[f32], p: usize, b: &[f32], q: usize) -> Vec<f32> {
    let batch = a.len().checked_div(p).unwrap_or_else(|| b.len() / q);
    let mut out = Vec::with_capacity(batch * (p + q));
    for i in 0..batch {
        out.extend_from_slice(&a[i * p..(i + 1) * p]);
        out.extend_from_slice(&b[i * q..(i + 1) * q]);
    }
    out
}

// The tests check the backward pass against differences of the forward one.
#[cfg(all(test, feature = "train"))]
mod tests {
    use super::*;

    fn layers(dims: &[usize]) -> Vec<HostLinear> {
        dims.windows(2)
            .enumerate()
            .map(|(n, d)| HostLinear {
                w: (0..d[0] * d[1])
                    .map(|i| (((i * 31 + n * 7) % 17) as f32 - 8.0) / 10.0)
                    .collect(),
                b: (0..d[1]).map(|i| ((i % 5) as f32 - 2.0) / 10.0).collect(),
            })
            .collect()
    }

    /// Σ_ij c_ij y_ij of the MLP's output, in f64.
    fn loss(layers: &[HostLinear], x: &[f32], batch: usize, c: &[f32]) -> f64 {
        let mut tape = Tape::default();
        let y = forward(layers, x, batch, 1, &mut tape);
        y.iter().zip(c).map(|(a, b)| *a as f64 * *b as f64).sum()
    }

    #[test]
    fn gradients_match_central_differences() {
        // 5 → 19 → 17 → 3, batch 6: every weight, bias and input entry against a central
        // difference of a linear functional of the output.
        let dims = [5, 19, 17, 3];
        let batch = 6;
        let net = layers(&dims);
        let x: Vec<f32> = (0..batch * dims[0])
            .map(|i| ((i * 13 % 11) as f32 - 5.0) / 4.0)
            .collect();
        let c: Vec<f32> = (0..batch * 3)
            .map(|i| ((i % 7) as f32 - 3.0) / 3.0)
            .collect();
        let mut tape = Tape::default();
        forward(&net, &x, batch, 1, &mut tape);
        let g = backward(&net, &mut tape, &c, true, true, 1);
        let h = 1e-2f32;
        let check = |analytic: f32, plus: f64, minus: f64, what: &str| {
            let numeric = (plus - minus) / (2.0 * h as f64);
            assert!(
                (analytic as f64 - numeric).abs() < 2e-3 * (1.0 + numeric.abs()),
                "{what}: {analytic} vs {numeric}"
            );
        };
        for n in 0..net.len() {
            for i in 0..net[n].w.len() {
                let mut p = net.clone();
                p[n].w[i] += h;
                let mut m = net.clone();
                m[n].w[i] -= h;
                check(
                    g.dw[n][i],
                    loss(&p, &x, batch, &c),
                    loss(&m, &x, batch, &c),
                    &format!("w{n}[{i}]"),
                );
            }
            for i in 0..net[n].b.len() {
                let mut p = net.clone();
                p[n].b[i] += h;
                let mut m = net.clone();
                m[n].b[i] -= h;
                check(
                    g.db[n][i],
                    loss(&p, &x, batch, &c),
                    loss(&m, &x, batch, &c),
                    &format!("b{n}[{i}]"),
                );
            }
        }
        let dx = g.dx.expect("input gradient asked for");
        for i in 0..x.len() {
            let (mut p, mut m) = (x.clone(), x.clone());
            p[i] += h;
            m[i] -= h;
            check(
                dx[i],
                loss(&net, &p, batch, &c),
                loss(&net, &m, batch, &c),
                &format!("x[{i}]"),
            );
        }
    }

    #[test]
    fn input_only_backward_skips_parameters() {
        let net = layers(&[4, 8, 2]);
        let x = vec![0.5f32; 3 * 4];
        let mut tape = Tape::default();
        forward(&net, &x, 3, 1, &mut tape);
        let all = backward(&net, &mut tape, &[1.0; 6], true, true, 1);
        let input = backward(&net, &mut tape, &[1.0; 6], false, true, 1);
        assert!(input.dw.is_empty() && input.db.is_empty());
        assert_eq!(all.dx, input.dx);
        let params = backward(&net, &mut tape, &[1.0; 6], true, false, 1);
        assert!(params.dx.is_none());
        assert_eq!(params.dw, all.dw);
    }

    #[test]
    fn rows_concatenate() {
        assert_eq!(
            concat(&[1.0, 2.0, 3.0, 4.0], 2, &[5.0, 6.0], 1),
            vec![1.0, 2.0, 5.0, 3.0, 4.0, 6.0]
        );
    }
}
