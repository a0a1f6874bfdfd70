//! The image encoder's arithmetic on plain f32 slices: "valid" convolutions of channels-last
//! images, ReLU between them, a spatial softmax at the end — the forward pass with a tape,
//! and the backward pass from the features' gradient to every weight's. Each convolution is
//! an implicit GEMM ([`crate::implicit`]: the windows read where they lie) on the AVX2 and
//! AVX-512 paths, and im2col + one GEMM each on the portable one. The tensor library's own
//! convolution (and its autodiff of one) costs several times this on a CPU; the networks
//! around it stay in the tensor library, which hands in the features' gradient and takes
//! back the weights'.
//!
//! Layouts: images [B, H, W, C]; a layer's weights as the GEMM reads them, `wm` [k·k·C_in,
//! C_out] with row (i·k + j)·C_in + c for kernel tap (i, j) and input channel c (see
//! [`to_gemm_layout`] for PyTorch's [C_out, C_in, k, k]).

use crate::gemm::Mat;
use std::cell::RefCell;

/// One convolution's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layer {
    /// Input height, width and channels.
    pub h: usize,
    /// See `h`.
    pub w: usize,
    /// See `h`.
    pub c_in: usize,
    /// Filters.
    pub c_out: usize,
    /// Kernel side.
    pub k: usize,
    /// Stride.
    pub stride: usize,
}

impl Layer {
    /// Output height and width.
    pub fn out(&self) -> (usize, usize) {
        (
            (self.h - self.k) / self.stride + 1,
            (self.w - self.k) / self.stride + 1,
        )
    }

    /// Taps of a window (k·k·C_in), the GEMM's depth.
    pub fn taps(&self) -> usize {
        self.k * self.k * self.c_in
    }
}

/// The layers of an encoder over images of `h × w × c` ("valid" convolutions; the caller
/// has checked they fit).
pub fn layers(
    h: usize,
    w: usize,
    c: usize,
    filters: usize,
    k: usize,
    strides: &[usize],
) -> Vec<Layer> {
    let (mut h, mut w, mut c_in) = (h, w, c);
    strides
        .iter()
        .map(|&stride| {
            let l = Layer {
                h,
                w,
                c_in,
                c_out: filters,
                k,
                stride,
            };
            (h, w) = l.out();
            c_in = filters;
            l
        })
        .collect()
}

/// PyTorch's [C_out, C_in, k, k] weights as `wm` [k·k·C_in, C_out].
pub fn to_gemm_layout(w: &[f32], c_out: usize, c_in: usize, k: usize) -> Vec<f32> {
    let mut out = vec![0.0; w.len()];
    for o in 0..c_out {
        for c in 0..c_in {
            for i in 0..k {
                for j in 0..k {
                    out[((i * k + j) * c_in + c) * c_out + o] = w[((o * c_in + c) * k + i) * k + j];
                }
            }
        }
    }
    out
}

/// `wm` [k·k·C_in, C_out] back to PyTorch's [C_out, C_in, k, k].
#[cfg(feature = "train")]
pub fn from_gemm_layout(wm: &[f32], c_out: usize, c_in: usize, k: usize) -> Vec<f32> {
    let mut out = vec![0.0; wm.len()];
    for o in 0..c_out {
        for c in 0..c_in {
            for i in 0..k {
                for j in 0..k {
                    out[((o * c_in + c) * k + i) * k + j] =
                        wm[((i * k + j) * c_in + c) * c_out + o];
                }
            }
        }
    }
    out
}

thread_local! {
    /// Buffers of earlier passes. A visual batch's activations (and, on the portable path,
    /// its im2col matrices) are tens to hundreds of megabytes; allocating them afresh each
    /// update costs a page fault per 4 KiB, which was a third of an update's time at batch
    /// 256.
    static POOL: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// Buffers the pool keeps at most (a visual update has about a dozen live).
const POOL_SIZE: usize = 24;

/// A buffer of `len` elements from the pool (the smallest that fits), contents
/// unspecified: the caller writes every element.
fn take(len: usize) -> Vec<f32> {
    let mut v = POOL.with_borrow_mut(|pool| {
        let best = (0..pool.len())
            .filter(|&i| pool[i].capacity() >= len)
            .min_by_key(|&i| pool[i].capacity());
        match best {
            Some(i) => pool.swap_remove(i),
            None => Vec::with_capacity(len),
        }
    });
    if v.len() > len {
        v.truncate(len);
    } else {
        v.resize(len, 0.0);
    }
    v
}

/// Returns a buffer to the pool.
fn give(v: Vec<f32>) {
    if v.capacity() == 0 {
        return;
    }
    POOL.with_borrow_mut(|pool| {
        if pool.len() < POOL_SIZE {
            pool.push(v);
        }
    });
}

/// What the backward pass needs of a forward pass.
// (What only the backward pass reads is there without the `train` feature too.)
#[cfg_attr(not(feature = "train"), allow(dead_code))]
#[derive(Debug, Default)]
pub struct Tape {
    /// Per layer, its input: the images for the first (empty when they are `shared`), the
    /// previous layer's output after ReLU (also the ReLU's mask) for the others.
    inputs: Vec<Vec<f32>>,
    /// The images of the next [`forward`], if the caller holds them shared: kept instead of
    /// a copy.
    shared: Option<std::sync::Arc<[f32]>>,
    /// The spatial softmax's probabilities [B, H·W, C] and expectations [B, 2C].
    probs: Vec<f32>,
    features: Vec<f32>,
    batch: usize,
}

impl Tape {
    /// A tape for a [`forward`] of `images`, which it keeps (a reference, not a copy) for
    /// the backward pass.
    pub fn sharing(images: std::sync::Arc<[f32]>) -> Self {
        let mut tape = Tape::default();
        tape.shared = Some(images);
        tape
    }

    /// Layer `n`'s input.
    #[cfg_attr(not(feature = "train"), allow(dead_code))]
    fn input(&self, n: usize) -> &[f32] {
        match &self.shared {
            Some(images) if n == 0 => images,
            _ => &self.inputs[n],
        }
    }
}

impl Drop for Tape {
    fn drop(&mut self) {
        for v in self.inputs.drain(..) {
            give(v);
        }
        give(std::mem::take(&mut self.probs));
    }
}

/// Gradients of one layer: `dwm` in the GEMM layout, `db` per filter.
#[cfg(feature = "train")]
#[derive(Debug, Clone, PartialEq)]
pub struct LayerGrad {
    /// d loss / d wm, [k·k·C_in, C_out].
    pub dwm: Vec<f32>,
    /// d loss / d bias, [C_out].
    pub db: Vec<f32>,
}

/// dst [m, n] = (dst if `accumulate`) + lhs [m, k] × rhs [k, n], each operand given by its
/// row and column strides (see [`crate::gemm::matmul`]).
#[allow(clippy::too_many_arguments)]
fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: (&mut [f32], usize, usize),
    accumulate: bool,
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
    threads: usize,
) {
    let (a, a_rs, a_cs) = lhs;
    let (b, b_rs, b_cs) = rhs;
    crate::gemm::matmul(
        m,
        n,
        k,
        dst,
        accumulate,
        Mat::new(a, a_rs, a_cs),
        Mat::new(b, b_rs, b_cs),
        threads,
    );
}

/// The im2col matrix of `x` [B, H, W, C] for `l`: row (b, oy, ox), column (i·k + j)·C + c.
fn im2col(l: &Layer, x: &[f32], batch: usize) -> Vec<f32> {
    let (ho, wo) = l.out();
    let (k, c, s) = (l.k, l.c_in, l.stride);
    let taps = l.taps();
    // Every element is written below.
    let mut cols = take(batch * ho * wo * taps);
    let mut row = 0;
    for b in 0..batch {
        for oy in 0..ho {
            for ox in 0..wo {
                let out = &mut cols[row * taps..(row + 1) * taps];
                for i in 0..k {
                    // Kernel row i of the window: k neighbouring pixels, contiguous in x.
                    let start = ((b * l.h + oy * s + i) * l.w + ox * s) * c;
                    out[i * k * c..(i + 1) * k * c].copy_from_slice(&x[start..start + k * c]);
                }
                row += 1;
            }
        }
    }
    cols
}

/// The adjoint of [`im2col`]: `dx` ← each column entry summed back into the pixel it came
/// from.
#[cfg(feature = "train")]
fn col2im(l: &Layer, dcols: &[f32], batch: usize, dx: &mut [f32]) {
    let (ho, wo) = l.out();
    let (k, c, s) = (l.k, l.c_in, l.stride);
    let taps = l.taps();
    dx.fill(0.0);
    let mut row = 0;
    for b in 0..batch {
        for oy in 0..ho {
            for ox in 0..wo {
                let src = &dcols[row * taps..(row + 1) * taps];
                for i in 0..k {
                    let start = ((b * l.h + oy * s + i) * l.w + ox * s) * c;
                    for (d, v) in dx[start..start + k * c]
                        .iter_mut()
                        .zip(&src[i * k * c..(i + 1) * k * c])
                    {
                        *d += v;
                    }
                }
                row += 1;
            }
        }
    }
}

/// [`crate::implicit::forward`] through an im2col matrix and one GEMM: the portable path,
/// and the baseline `armrl bench conv` times the implicit one against.
#[allow(clippy::too_many_arguments)]
pub fn im2col_forward(
    l: &Layer,
    x: &[f32],
    batch: usize,
    wm: &[f32],
    bias: &[f32],
    relu: bool,
    y: &mut [f32],
    threads: usize,
) {
    let (ho, wo) = l.out();
    let rows = batch * ho * wo;
    assert_eq!(y.len(), rows * l.c_out, "output size");
    let cols = im2col(l, x, batch);
    for row in y.chunks_exact_mut(l.c_out) {
        row.copy_from_slice(bias);
    }
    matmul(
        rows,
        l.c_out,
        l.taps(),
        (y, l.c_out, 1),
        true,
        (&cols, l.taps(), 1),
        (wm, l.c_out, 1),
        threads,
    );
    give(cols);
    if relu {
        for v in y.iter_mut() {
            *v = v.max(0.0);
        }
    }
}

/// [`crate::implicit::weight_grad`] through an im2col matrix (see [`im2col_forward`]).
#[cfg(feature = "train")]
pub fn im2col_weight_grad(
    l: &Layer,
    x: &[f32],
    batch: usize,
    dy: &[f32],
    dwm: &mut [f32],
    threads: usize,
) {
    let (ho, wo) = l.out();
    let (rows, taps) = (batch * ho * wo, l.taps());
    assert_eq!(dwm.len(), taps * l.c_out, "weights gradient size");
    // colsᵀ · dy, computed column-major, then turned row-major.
    let cols = im2col(l, x, batch);
    let mut dwm_cm = vec![0.0f32; taps * l.c_out];
    matmul(
        taps,
        l.c_out,
        rows,
        (&mut dwm_cm, 1, taps),
        false,
        (&cols, 1, taps),
        (dy, l.c_out, 1),
        threads,
    );
    give(cols);
    for (o, col) in dwm_cm.chunks_exact(taps).enumerate() {
        for (a, &v) in col.iter().enumerate() {
            dwm[a * l.c_out + o] = v;
        }
    }
}

/// [`crate::implicit::input_grad`] through an im2col-sized matrix (see [`im2col_forward`]).
#[cfg(feature = "train")]
pub fn im2col_input_grad(
    l: &Layer,
    dy: &[f32],
    batch: usize,
    wm: &[f32],
    dx: &mut [f32],
    threads: usize,
) {
    let (ho, wo) = l.out();
    let (rows, taps) = (batch * ho * wo, l.taps());
    let mut dcols = take(rows * taps);
    matmul(
        rows,
        taps,
        l.c_out,
        (&mut dcols, taps, 1),
        false,
        (dy, l.c_out, 1),
        (wm, 1, l.c_out),
        threads,
    );
    col2im(l, &dcols, batch, dx);
    give(dcols);
}

/// Coordinate of cell `i` of `n` in [-1, 1].
fn coord(n: usize, i: usize) -> f32 {
    if n == 1 {
        0.0
    } else {
        -1.0 + 2.0 * i as f32 / (n - 1) as f32
    }
}

/// The encoder's features [B, 2C] of `x` [B, H, W, C_in]: all expected x first, then all y.
/// With `tape`, also what [`backward`] needs.
pub fn forward(
    layers: &[Layer],
    weights: &[(Vec<f32>, Vec<f32>)],
    x: &[f32],
    batch: usize,
    threads: usize,
    tape: Option<&mut Tape>,
) -> Vec<f32> {
    let mut tape = tape;
    if let Some(t) = tape.as_deref_mut() {
        for v in t.inputs.drain(..) {
            give(v);
        }
        t.batch = batch;
    }
    let kernel = crate::gemm::kernel();
    let implicit = crate::implicit::supported(kernel);
    let mut input: Vec<f32> = Vec::new();
    let mut y = Vec::new();
    for (n, (l, (wm, bias))) in layers.iter().zip(weights).enumerate() {
        let x_l: &[f32] = if n == 0 { x } else { &input };
        let (ho, wo) = l.out();
        let rows = batch * ho * wo;
        // Every layer but the last goes through a ReLU.
        let relu = n + 1 < layers.len();
        // Every element is written below.
        let mut out = take(rows * l.c_out);
        if implicit {
            crate::implicit::forward(kernel, l, x_l, batch, wm, bias, relu, &mut out, threads);
        } else {
            im2col_forward(l, x_l, batch, wm, bias, relu, &mut out, threads);
        }
        match tape.as_deref_mut() {
            Some(t) => t.inputs.push(if n == 0 {
                // The images themselves if the tape holds them, else a copy.
                let held = t
                    .shared
                    .as_ref()
                    .is_some_and(|i| std::ptr::eq(i.as_ptr(), x.as_ptr()) && i.len() == x.len());
                if held {
                    Vec::new()
                } else {
                    t.shared = None;
                    let mut copy = take(x.len());
                    copy.copy_from_slice(x);
                    copy
                }
            } else {
                std::mem::take(&mut input)
            }),
            None => give(std::mem::take(&mut input)),
        }
        if relu {
            input = out;
        } else {
            y = out;
        }
    }

    // Spatial softmax over the last map.
    let last = layers.last().expect("an encoder has a layer");
    let (h, w) = last.out();
    let (hw, c) = (h * w, last.c_out);
    let mut features = vec![0.0f32; batch * 2 * c];
    let mut probs = y;
    for b in 0..batch {
        let map = &mut probs[b * hw * c..(b + 1) * hw * c];
        let mut max = vec![f32::NEG_INFINITY; c];
        for px in map.chunks_exact(c) {
            for (m, &v) in max.iter_mut().zip(px) {
                *m = m.max(v);
            }
        }
        let mut sum = vec![0.0f32; c];
        for px in map.chunks_exact_mut(c) {
            for ((v, m), s) in px.iter_mut().zip(&max).zip(sum.iter_mut()) {
                *v = (*v - m).exp();
                *s += *v;
            }
        }
        let (ex, ey) = features[b * 2 * c..(b + 1) * 2 * c].split_at_mut(c);
        for (i, px) in map.chunks_exact_mut(c).enumerate() {
            let (xi, yi) = (coord(w, i % w), coord(h, i / w));
            for ch in 0..c {
                px[ch] /= sum[ch];
                ex[ch] += px[ch] * xi;
                ey[ch] += px[ch] * yi;
            }
        }
    }
    match tape {
        Some(t) => {
            give(std::mem::replace(&mut t.probs, probs));
            t.features = features.clone();
        }
        None => give(probs),
    }
    features
}

/// The weights' gradients from the features' gradient `d_features` [B, 2C], for the
/// forward pass recorded in `tape`. The images' own gradient is never needed, so the first
/// layer's is not computed.
#[cfg(feature = "train")]
pub fn backward(
    layers: &[Layer],
    weights: &[(Vec<f32>, Vec<f32>)],
    tape: &Tape,
    d_features: &[f32],
    threads: usize,
) -> Vec<LayerGrad> {
    let batch = tape.batch;
    let last = layers.last().expect("an encoder has a layer");
    let (h, w) = last.out();
    let (hw, c) = (h * w, last.c_out);
    assert_eq!(d_features.len(), batch * 2 * c);

    // d e / d z_i = p_i (pos_i − e) for an expectation e = Σ p_i pos_i of a softmax p(z).
    let mut dy = take(batch * hw * c);
    for b in 0..batch {
        let f = &tape.features[b * 2 * c..(b + 1) * 2 * c];
        let df = &d_features[b * 2 * c..(b + 1) * 2 * c];
        let p = &tape.probs[b * hw * c..(b + 1) * hw * c];
        let out = &mut dy[b * hw * c..(b + 1) * hw * c];
        for i in 0..hw {
            let (xi, yi) = (coord(w, i % w), coord(h, i / w));
            for ch in 0..c {
                let g = df[ch] * (xi - f[ch]) + df[c + ch] * (yi - f[c + ch]);
                out[i * c + ch] = p[i * c + ch] * g;
            }
        }
    }

    let mut grads = vec![
        LayerGrad {
            dwm: Vec::new(),
            db: Vec::new()
        };
        layers.len()
    ];
    let kernel = crate::gemm::kernel();
    let implicit = crate::implicit::supported(kernel);
    for n in (0..layers.len()).rev() {
        let l = &layers[n];
        let taps = l.taps();
        let input = tape.input(n);
        // dwm = colsᵀ · dy; db = Σ_rows dy.
        let mut dwm = vec![0.0f32; taps * l.c_out];
        let mut db = vec![0.0f32; l.c_out];
        if implicit {
            crate::implicit::weight_grad(kernel, l, input, batch, &dy, &mut dwm, &mut db, threads);
        } else {
            im2col_weight_grad(l, input, batch, &dy, &mut dwm, threads);
            for r in dy.chunks_exact(l.c_out) {
                for (d, v) in db.iter_mut().zip(r) {
                    *d += v;
                }
            }
        }
        grads[n] = LayerGrad { dwm, db };
        if n == 0 {
            break;
        }
        // dx = dy · wmᵀ summed back into the input's pixels, through the ReLU (the input is
        // its output: zero where it did not pass).
        let mut dx = take(input.len());
        if implicit {
            let w = &weights[n].0;
            crate::implicit::input_grad(kernel, l, &dy, batch, w, Some(input), &mut dx, threads);
        } else {
            im2col_input_grad(l, &dy, batch, &weights[n].0, &mut dx, threads);
            for (d, &x) in dx.iter_mut().zip(input) {
                *d = if x > 0.0 { *d } else { 0.0 };
            }
        }
        give(std::mem::replace(&mut dy, dx));
    }
    give(dy);
    grads
}

// The tests check the backward pass, and the forward one against a direct convolution.
#[cfg(all(test, feature = "train"))]
mod tests {
    use super::*;

    fn pseudo(n: usize, seed: usize) -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.5) - 1.0)
            .collect()
    }

    /// A direct (seven-loop) convolution, for reference.
    fn direct(l: &Layer, x: &[f32], w: &[f32], bias: &[f32], batch: usize) -> Vec<f32> {
        let (ho, wo) = l.out();
        let mut y = vec![0.0; batch * ho * wo * l.c_out];
        for b in 0..batch {
            for oy in 0..ho {
                for ox in 0..wo {
                    for o in 0..l.c_out {
                        let mut acc = bias[o];
                        for c in 0..l.c_in {
                            for i in 0..l.k {
                                for j in 0..l.k {
                                    let px =
                                        ((b * l.h + oy * l.stride + i) * l.w + ox * l.stride + j)
                                            * l.c_in
                                            + c;
                                    acc += x[px] * w[((o * l.c_in + c) * l.k + i) * l.k + j];
                                }
                            }
                        }
                        y[((b * ho + oy) * wo + ox) * l.c_out + o] = acc;
                    }
                }
            }
        }
        y
    }

    #[test]
    fn the_weight_layouts_round_trip() {
        let w = pseudo(4 * 3 * 3 * 3, 1);
        assert_eq!(from_gemm_layout(&to_gemm_layout(&w, 4, 3, 3), 4, 3, 3), w);
    }

    #[test]
    fn one_layer_im2col_gemm_is_the_direct_convolution() {
        for stride in [1, 2, 3] {
            let l = Layer {
                h: 9,
                w: 11,
                c_in: 3,
                c_out: 5,
                k: 3,
                stride,
            };
            let (x, w, bias) = (
                pseudo(2 * 9 * 11 * 3, 2),
                pseudo(5 * 3 * 9, 3),
                pseudo(5, 4),
            );
            let want = direct(&l, &x, &w, &bias, 2);
            let cols = im2col(&l, &x, 2);
            let (ho, wo) = l.out();
            let rows = 2 * ho * wo;
            let mut y: Vec<f32> = (0..rows).flat_map(|_| bias.clone()).collect();
            let wm = to_gemm_layout(&w, 5, 3, 3);
            matmul(
                rows,
                5,
                27,
                (&mut y, 5, 1),
                true,
                (&cols, 27, 1),
                (&wm, 5, 1),
                1,
            );
            for (a, b) in y.iter().zip(&want) {
                assert!((a - b).abs() < 1e-4, "stride {stride}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        // <im2col(x), g> = <x, col2im(g)> for any x, g.
        let l = Layer {
            h: 8,
            w: 7,
            c_in: 2,
            c_out: 1,
            k: 3,
            stride: 2,
        };
        let x = pseudo(8 * 7 * 2, 5);
        let cols = im2col(&l, &x, 1);
        let g = pseudo(cols.len(), 6);
        let lhs: f64 = cols.iter().zip(&g).map(|(a, b)| f64::from(a * b)).sum();
        let mut back = vec![f32::NAN; x.len()];
        col2im(&l, &g, 1, &mut back);
        let rhs: f64 = x.iter().zip(&back).map(|(a, b)| f64::from(a * b)).sum();
        assert!((lhs - rhs).abs() < 1e-3, "{lhs} vs {rhs}");
    }

    #[test]
    fn gradients_match_finite_differences() {
        // Loss = Σ features ⊙ r for a fixed r; central differences on a few weights of
        // every layer, and on biases (to 5%: a ReLU kink within ε of a weight's
        // perturbation bends the difference quotient).
        let ls = layers(10, 12, 3, 4, 3, &[2, 1]);
        let weights: Vec<(Vec<f32>, Vec<f32>)> = ls
            .iter()
            .enumerate()
            .map(|(n, l)| {
                let w: Vec<f32> = pseudo(l.c_out * l.taps(), 10 + n)
                    .iter()
                    .map(|v| 0.5 * v)
                    .collect();
                (w, pseudo(l.c_out, 20 + n))
            })
            .collect();
        let batch = 2;
        let x: Vec<f32> = pseudo(batch * 10 * 12 * 3, 7)
            .iter()
            .map(|v| 0.5 + 0.5 * v)
            .collect();
        let r = pseudo(batch * 8, 8);
        let loss = |ws: &[(Vec<f32>, Vec<f32>)]| -> f64 {
            forward(&ls, ws, &x, batch, 1, None)
                .iter()
                .zip(&r)
                .map(|(f, r)| f64::from(f * r))
                .sum()
        };
        let mut tape = Tape::default();
        forward(&ls, &weights, &x, batch, 1, Some(&mut tape));
        let grads = backward(&ls, &weights, &tape, &r, 1);
        let eps = 1e-3f32;
        for n in 0..ls.len() {
            for idx in [0, 7, 33, weights[n].0.len() - 1] {
                let mut plus = weights.clone();
                plus[n].0[idx] += eps;
                let mut minus = weights.clone();
                minus[n].0[idx] -= eps;
                let fd = (loss(&plus) - loss(&minus)) / (2.0 * f64::from(eps));
                let an = f64::from(grads[n].dwm[idx]);
                assert!(
                    (fd - an).abs() < 2e-3 + 5e-2 * an.abs(),
                    "layer {n} w[{idx}]: {fd} vs {an}"
                );
            }
            let mut plus = weights.clone();
            plus[n].1[1] += eps;
            let mut minus = weights.clone();
            minus[n].1[1] -= eps;
            let fd = (loss(&plus) - loss(&minus)) / (2.0 * f64::from(eps));
            let an = f64::from(grads[n].db[1]);
            assert!(
                (fd - an).abs() < 2e-3 + 5e-2 * an.abs(),
                "layer {n} b[1]: {fd} vs {an}"
            );
        }
    }
}
