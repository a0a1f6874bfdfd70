//! The image encoder's convolutions as implicit GEMMs: the three products of a layer — the
//! forward pass (windows × weights), the weights' gradient (windowsᵀ × the output's
//! gradient) and the input's (the output's gradient × weightsᵀ, summed back into the
//! windows) — with every window read where it lies in the channels-last input, never copied
//! out into an im2col matrix. That matrix is k²/s² times the input (a quarter of a gigabyte
//! for one layer of a batch-256 visual update); writing it, reading it back and, in the
//! backward pass, summing a matrix of its size back into pixels cost more than the
//! arithmetic did.
//!
//! The micro-kernels are [`crate::gemm`]'s tiles (AVX2 + FMA 6 × 16, AVX-512 12 × 32) with
//! their A operand addressed through the windows:
//! - forward: a tile of MR output pixels × NR filters, each pixel's taps read from its
//!   window (k runs of k·C contiguous values, one per kernel row) and broadcast against the
//!   packed weights; the bias is the accumulators' start and the ReLU is applied as the tile
//!   is stored.
//! - weights' gradient: a tile of MR taps × NR filters, accumulated over blocks of
//!   [`CHUNK`] output pixels (each pixel's MR taps broadcast from its window, against its
//!   row of the output's gradient). Where a window's runs are not a whole number of tiles
//!   (the 3-channel first layer), a block's windows are gathered into a small buffer first.
//! - input's gradient: a tile of MR output pixels × NR taps (depth C_out), added into the
//!   NR input values those taps read — one contiguous run when NR divides k·C, else through
//!   a buffer, value by value.
//!
//! Layouts as in [`crate::conv`]: images [B, H, W, C]; weights `wm` [k·k·C_in, C_out], row
//! (i·k + j)·C_in + c for kernel tap (i, j) and input channel c.

// Off x86-64 only `supported` (false) is reached.
#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code, unused_imports))]

use crate::conv::Layer;
use crate::gemm::Kernel;

/// Output pixels per block of the weights' gradient: the block's rows of the output's
/// gradient (CHUNK × C_out) stay in L1/L2 while every tile of taps passes over them.
const CHUNK: usize = 256;

/// Whether `kernel` has implicit convolutions here (AVX2 or AVX-512 on x86-64, if this CPU
/// runs it); else [`crate::conv`] takes the im2col path.
pub fn supported(kernel: Kernel) -> bool {
    cfg!(target_arch = "x86_64") && kernel != Kernel::Portable && kernel.available()
}

/// y [B·H_o·W_o, C_out] ← windows(x) × `wm` + `bias`, through a ReLU if `relu`.
///
/// # Panics
/// If `kernel` is not [`supported`] or a slice's length does not fit `l` and `batch`.
#[allow(clippy::too_many_arguments)]
pub fn forward(
    kernel: Kernel,
    l: &Layer,
    x: &[f32],
    batch: usize,
    wm: &[f32],
    bias: &[f32],
    relu: bool,
    y: &mut [f32],
    threads: usize,
) {
    match isa(kernel) {
        #[cfg(target_arch = "x86_64")]
        Path::Avx512 => driver::forward::<avx512::Isa>(l, x, batch, wm, bias, relu, y, threads),
        #[cfg(target_arch = "x86_64")]
        Path::Avx2 => driver::forward::<avx2::Isa>(l, x, batch, wm, bias, relu, y, threads),
    }
}

/// dwm [k·k·C_in, C_out] ← windows(x)ᵀ × dy and db [C_out] ← the sum of dy's rows, for the
/// output's gradient dy [B·H_o·W_o, C_out] (the bias's gradient summed from the blocks of
/// dy the weights' gradient has in cache).
///
/// # Panics
/// As [`forward`].
#[allow(clippy::too_many_arguments)]
pub fn weight_grad(
    kernel: Kernel,
    l: &Layer,
    x: &[f32],
    batch: usize,
    dy: &[f32],
    dwm: &mut [f32],
    db: &mut [f32],
    threads: usize,
) {
    match isa(kernel) {
        #[cfg(target_arch = "x86_64")]
        Path::Avx512 => driver::weight_grad::<avx512::Isa>(l, x, batch, dy, dwm, db, threads),
        #[cfg(target_arch = "x86_64")]
        Path::Avx2 => driver::weight_grad::<avx2::Isa>(l, x, batch, dy, dwm, db, threads),
    }
}

/// dx [B, H, W, C_in] ← the input's gradient of the layer for the output's gradient dy
/// (every window's share, dy × wmᵀ, summed into the pixels it read); with `relu_of`, the
/// layer's input (a ReLU's output), through that ReLU: zero where the input is not
/// positive (applied to each image while its gradient is in cache).
///
/// # Panics
/// As [`forward`], or if `relu_of` is not the size of dx.
#[allow(clippy::too_many_arguments)]
pub fn input_grad(
    kernel: Kernel,
    l: &Layer,
    dy: &[f32],
    batch: usize,
    wm: &[f32],
    relu_of: Option<&[f32]>,
    dx: &mut [f32],
    threads: usize,
) {
    match isa(kernel) {
        #[cfg(target_arch = "x86_64")]
        Path::Avx512 => driver::input_grad::<avx512::Isa>(l, dy, batch, wm, relu_of, dx, threads),
        #[cfg(target_arch = "x86_64")]
        Path::Avx2 => driver::input_grad::<avx2::Isa>(l, dy, batch, wm, relu_of, dx, threads),
    }
}

/// The micro-kernels a supported kernel selects.
enum Path {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

fn isa(kernel: Kernel) -> Path {
    assert!(
        supported(kernel),
        "no implicit convolution for {} on this CPU",
        kernel.name()
    );
    match kernel {
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512 => Path::Avx512,
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => Path::Avx2,
        _ => unreachable!("supported() holds only for the x86-64 paths"),
    }
}

/// How a window's taps lie in the input: `count` runs of `len` contiguous values, `stride`
/// apart (one run per kernel row: k·C values, an image row apart).
#[derive(Debug, Clone, Copy)]
pub struct Segments {
    count: usize,
    len: usize,
    stride: usize,
}

/// The micro-kernels of one instruction set.
trait Isa {
    /// Output pixels (forward, input's gradient) or taps (weights' gradient) of a tile.
    const MR: usize;
    /// Filters (forward, weights' gradient) or taps (input's gradient) of a tile.
    const NR: usize;

    /// Tile c [rows ≤ MR, cols ≤ NR] (row stride `ldc`) ← bias + Σ over the taps of each
    /// window `at[i]` (laid out as `seg`) times `b`, packed [taps][NR]; ReLU if `relu`.
    /// Windows past `rows` repeat the last and are not stored.
    ///
    /// # Safety
    /// The CPU has the instructions; `at` holds MR windows valid for `seg`; `b` holds
    /// seg.count · seg.len rows of NR, `bias` NR values; `c` is valid for the tile.
    #[allow(clippy::too_many_arguments)]
    unsafe fn forward_tile(
        at: &[*const f32],
        seg: &Segments,
        b: *const f32,
        bias: *const f32,
        c: *mut f32,
        ldc: usize,
        rows: usize,
        cols: usize,
        relu: bool,
    );

    /// Tile c [taps ≤ MR, cols ≤ NR] (row stride `ldc`) += Σ_r (MR values at
    /// `windows[r] + off`) ⊗ (`cols` values at `dy + r·ldy`).
    ///
    /// # Safety
    /// The CPU has the instructions; MR values readable at every `windows[r] + off`, `cols`
    /// at every `dy + r·ldy`; `c` valid for the tile.
    #[allow(clippy::too_many_arguments)]
    unsafe fn weight_tile(
        windows: &[*const f32],
        off: usize,
        dy: *const f32,
        ldy: usize,
        c: *mut f32,
        ldc: usize,
        taps: usize,
        cols: usize,
    );

    /// For each panel jp of `offsets` (packed [depth][NR] at `b + jp·depth·NR`) and each row
    /// i < `rows`: the NR values at `dx + starts[i] + offsets[jp]` += Σ_o dy[i·ldy + o] ·
    /// b[o]. Rows past `rows` repeat the last and are not stored.
    ///
    /// # Safety
    /// The CPU has the instructions; `depth` values readable at `dy + i·ldy` for i < rows;
    /// `b` holds depth rows of NR per panel; NR values readable and writable at every
    /// target.
    #[allow(clippy::too_many_arguments)]
    unsafe fn input_panels(
        dy: *const f32,
        ldy: usize,
        depth: usize,
        b: *const f32,
        dx: *mut f32,
        starts: &[usize],
        offsets: &[usize],
        rows: usize,
    );
}

/// The output pixels of a layer in order (image, row, column), each with the offset of its
/// window in the input.
#[derive(Debug, Clone)]
struct Windows {
    ho: usize,
    wo: usize,
    /// Input row length in values (W · C) and the stride's step in values (s · C).
    row: usize,
    step: usize,
    /// Input image size in values and rows per window step (H · W · C, s).
    image: usize,
    stride: usize,
    b: usize,
    oy: usize,
    ox: usize,
    offset: usize,
}

impl Windows {
    /// Starting at output pixel `r`.
    fn at(l: &Layer, r: usize) -> Self {
        let (ho, wo) = l.out();
        let mut w = Windows {
            ho,
            wo,
            row: l.w * l.c_in,
            step: l.stride * l.c_in,
            image: l.h * l.w * l.c_in,
            stride: l.stride,
            b: r / (ho * wo),
            oy: r % (ho * wo) / wo,
            ox: r % wo,
            offset: 0,
        };
        w.offset = w.b * w.image + w.oy * w.stride * w.row + w.ox * w.step;
        w
    }

    /// The current pixel's window offset; then moves to the next pixel.
    fn next_offset(&mut self) -> usize {
        let offset = self.offset;
        self.ox += 1;
        if self.ox == self.wo {
            self.ox = 0;
            self.oy += 1;
            if self.oy == self.ho {
                self.oy = 0;
                self.b += 1;
            }
            self.offset = self.b * self.image + self.oy * self.stride * self.row;
        } else {
            self.offset += self.step;
        }
        offset
    }
}

/// `m` [rows, cols] (element (r, j) at r·rs + j·cs) as panels of `nr` columns, each row by
/// row, zeros past `cols`: [cols.div_ceil(nr)][rows][nr].
fn pack(m: &[f32], rows: usize, cols: usize, rs: usize, cs: usize, nr: usize) -> Vec<f32> {
    let panels = cols.div_ceil(nr);
    let mut out = vec![0.0; panels * rows * nr];
    for jp in 0..panels {
        for r in 0..rows {
            for j in 0..nr.min(cols - jp * nr) {
                out[(jp * rows + r) * nr + j] = m[r * rs + (jp * nr + j) * cs];
            }
        }
    }
    out
}

/// Runs `f(first, part)` over `out` split into parts of whole `unit`-row groups (`width`
/// values a row), on `threads` threads.
fn split_rows<F>(out: &mut [f32], width: usize, unit: usize, threads: usize, f: F)
where
    F: Fn(usize, &mut [f32]) + Sync,
{
    let rows = out.len() / width;
    if threads <= 1 || rows <= unit {
        f(0, out);
        return;
    }
    use rayon::prelude::*;
    let per = rows.div_ceil(4 * threads).next_multiple_of(unit);
    out.par_chunks_mut(per * width)
        .enumerate()
        .for_each(|(i, part)| f(i * per, part));
}

#[cfg(target_arch = "x86_64")]
mod driver {
    use super::{CHUNK, Isa, Layer, Segments, Windows, pack, split_rows};

    #[allow(clippy::too_many_arguments)]
    pub fn forward<I: Isa>(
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
        let (taps, o) = (l.taps(), l.c_out);
        assert_eq!(x.len(), batch * l.h * l.w * l.c_in, "input size");
        assert_eq!(wm.len(), taps * o, "weights size");
        assert_eq!(bias.len(), o, "bias size");
        assert_eq!(y.len(), batch * ho * wo * o, "output size");
        if y.is_empty() {
            return;
        }
        let (mr, nr) = (I::MR, I::NR);
        let panels = o.div_ceil(nr);
        let packed = pack(wm, taps, o, o, 1, nr);
        let mut padded = vec![0.0; panels * nr];
        padded[..o].copy_from_slice(bias);
        let seg = Segments {
            count: l.k,
            len: l.k * l.c_in,
            stride: l.w * l.c_in,
        };
        split_rows(y, o, mr, threads, |r0, y| {
            let n = y.len() / o;
            let mut windows = Windows::at(l, r0);
            let mut at = vec![x.as_ptr(); mr];
            for t0 in (0..n).step_by(mr) {
                let rows = mr.min(n - t0);
                for i in 0..mr {
                    at[i] = if i < rows {
                        // In bounds: the window of an output pixel of this batch.
                        x[windows.next_offset()..].as_ptr()
                    } else {
                        at[rows - 1]
                    };
                }
                for jp in 0..panels {
                    let cols = nr.min(o - jp * nr);
                    // SAFETY: the CPU has I's instructions (the caller's `supported`); every
                    // window lies in x (a valid layer's geometry: (k − 1)·(W·C) + k·C values
                    // from its start, within its image); the panel holds taps rows of NR and
                    // the padded bias NR values from jp·NR; the tile's rows t0.. of y
                    // (rows ≤ n − t0) and columns jp·NR.. (cols) are in `y`.
                    unsafe {
                        I::forward_tile(
                            &at,
                            &seg,
                            packed[jp * taps * nr..].as_ptr(),
                            padded[jp * nr..].as_ptr(),
                            y[t0 * o + jp * nr..].as_mut_ptr(),
                            o,
                            rows,
                            cols,
                            relu,
                        );
                    }
                }
            }
        });
    }

    #[allow(clippy::too_many_arguments)]
    pub fn weight_grad<I: Isa>(
        l: &Layer,
        x: &[f32],
        batch: usize,
        dy: &[f32],
        dwm: &mut [f32],
        db: &mut [f32],
        threads: usize,
    ) {
        let (ho, wo) = l.out();
        let (taps, o) = (l.taps(), l.c_out);
        let rows = batch * ho * wo;
        assert_eq!(x.len(), batch * l.h * l.w * l.c_in, "input size");
        assert_eq!(dy.len(), rows * o, "output gradient size");
        assert_eq!(dwm.len(), taps * o, "weights gradient size");
        assert_eq!(db.len(), o, "bias gradient size");
        if rows == 0 {
            dwm.fill(0.0);
            db.fill(0.0);
            return;
        }
        let (mr, nr) = (I::MR, I::NR);
        let run = l.k * l.c_in;
        // Tiles of MR taps from each run of a window, read where they lie: (offset in the
        // window, first tap, taps). Where MR does not divide a run (the 3-channel first
        // layer) a run's last tile is partial and reads past the run (into the next pixels
        // of the image row, values it does not store), which at the very end of `x` can lie
        // past it: a block whose windows would read past `x` gathers them into a buffer
        // first, each padded with zeros to whole tiles.
        let direct_tiles: Vec<(usize, usize, usize)> = (0..l.k)
            .flat_map(|i| {
                (0..run)
                    .step_by(mr)
                    .map(move |e| (i * l.w * l.c_in + e, i * run + e, mr.min(run - e)))
            })
            .collect();
        let reach = direct_tiles
            .iter()
            .map(|&(off, _, _)| off + mr)
            .max()
            .unwrap_or(0);
        let width = taps.next_multiple_of(mr);
        let gathered_tiles: Vec<(usize, usize, usize)> = (0..width)
            .step_by(mr)
            .map(|p| (p, p, mr.min(taps - p)))
            .collect();
        let panels = o.div_ceil(nr);
        let block = |r0: usize, r1: usize, dwm: &mut [f32], db: &mut [f32]| {
            dwm.fill(0.0);
            db.fill(0.0);
            let mut windows = Windows::at(l, r0);
            let mut gathered: Vec<f32> = Vec::new();
            let mut starts: Vec<usize> = Vec::with_capacity(CHUNK);
            let mut at: Vec<*const f32> = Vec::with_capacity(CHUNK);
            for c0 in (r0..r1).step_by(CHUNK) {
                let n = CHUNK.min(r1 - c0);
                starts.clear();
                starts.extend((0..n).map(|_| windows.next_offset()));
                at.clear();
                // The windows' offsets increase: the last reads furthest.
                let direct = starts.last().is_some_and(|&s| s + reach <= x.len());
                let tiles = if direct {
                    at.extend(starts.iter().map(|&s| x[s..].as_ptr()));
                    &direct_tiles
                } else {
                    if gathered.is_empty() {
                        gathered = vec![0.0f32; CHUNK * width];
                    }
                    for (j, &start) in starts.iter().enumerate() {
                        let dst = &mut gathered[j * width..(j + 1) * width];
                        for i in 0..l.k {
                            let s = start + i * l.w * l.c_in;
                            dst[i * run..(i + 1) * run].copy_from_slice(&x[s..s + run]);
                        }
                    }
                    at.extend((0..n).map(|j| gathered[j * width..].as_ptr()));
                    &gathered_tiles
                };
                for &(off, p0, t) in tiles {
                    for jp in 0..panels {
                        let cols = nr.min(o - jp * nr);
                        // SAFETY: the CPU has I's instructions; each window (or gathered
                        // row) has MR values from `off` (within x: `reach` checked above;
                        // or a row padded to whole tiles); rows c0..c0 + n of dy
                        // have `cols` values from jp·NR; the tile's rows p0..p0 + t and
                        // columns jp·NR.. are in `dwm`.
                        unsafe {
                            I::weight_tile(
                                &at,
                                off,
                                dy[c0 * o + jp * nr..].as_ptr(),
                                o,
                                dwm[p0 * o + jp * nr..].as_mut_ptr(),
                                o,
                                t,
                                cols,
                            );
                        }
                    }
                }
                for r in dy[c0 * o..(c0 + n) * o].chunks_exact(o) {
                    for (d, v) in db.iter_mut().zip(r) {
                        *d += v;
                    }
                }
            }
        };
        if threads <= 1 || rows < 2 * CHUNK {
            block(0, rows, dwm, db);
            return;
        }
        use rayon::prelude::*;
        let per = rows.div_ceil(threads).next_multiple_of(CHUNK);
        let parts: Vec<(Vec<f32>, Vec<f32>)> = (0..rows.div_ceil(per))
            .into_par_iter()
            .map(|p| {
                let (mut dwm, mut db) = (vec![0.0; taps * o], vec![0.0; o]);
                block(p * per, rows.min((p + 1) * per), &mut dwm, &mut db);
                (dwm, db)
            })
            .collect();
        dwm.fill(0.0);
        db.fill(0.0);
        for (part_dwm, part_db) in parts {
            for (d, v) in dwm.iter_mut().zip(part_dwm) {
                *d += v;
            }
            for (d, v) in db.iter_mut().zip(part_db) {
                *d += v;
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub fn input_grad<I: Isa>(
        l: &Layer,
        dy: &[f32],
        batch: usize,
        wm: &[f32],
        relu_of: Option<&[f32]>,
        dx: &mut [f32],
        threads: usize,
    ) {
        let (ho, wo) = l.out();
        let (taps, o) = (l.taps(), l.c_out);
        let (pixels, image) = (ho * wo, l.h * l.w * l.c_in);
        assert_eq!(dy.len(), batch * pixels * o, "output gradient size");
        assert_eq!(wm.len(), taps * o, "weights size");
        assert_eq!(dx.len(), batch * image, "input gradient size");
        if let Some(m) = relu_of {
            assert_eq!(m.len(), dx.len(), "ReLU output size");
        }
        if pixels == 0 || dx.is_empty() {
            dx.fill(0.0);
            return;
        }
        let (mr, nr) = (I::MR, I::NR);
        let run = l.k * l.c_in;
        // wmᵀ [C_out, taps] in panels of NR taps.
        let packed = pack(wm, o, taps, 1, o, nr);
        let panels = taps.div_ceil(nr);
        // Every panel within one run of a window: its NR taps are NR contiguous inputs.
        let aligned = run.is_multiple_of(nr);
        // Each panel's first input from its window's start, and the furthest a panel
        // reaches (aligned panels only).
        let offsets: Vec<usize> = (0..panels)
            .map(|jp| (jp * nr / run) * l.w * l.c_in + jp * nr % run)
            .collect();
        let reach = offsets.iter().max().map_or(0, |m| m + nr);
        let one = |b: usize, dx: &mut [f32]| {
            dx.fill(0.0);
            let dy = &dy[b * pixels * o..(b + 1) * pixels * o];
            // Every write below goes through this one pointer (the targets of a tile are
            // offsets from it), bounded by the asserts.
            let base = dx.as_mut_ptr();
            let mut windows = Windows::at(l, 0);
            let mut starts = vec![0usize; mr];
            // Panels that straddle a window's runs go through a tile of MR rows of NR.
            let mut tile = vec![0.0f32; mr * nr];
            let tile_base = tile.as_mut_ptr();
            let tile_rows: Vec<usize> = (0..mr).map(|i| i * nr).collect();
            for t0 in (0..pixels).step_by(mr) {
                let rows = mr.min(pixels - t0);
                for s in starts.iter_mut().take(rows) {
                    *s = windows.next_offset();
                }
                if aligned {
                    // The last window reads furthest.
                    assert!(starts[rows - 1] + reach <= image);
                    // SAFETY: the CPU has I's instructions; rows t0.. (rows of them) of
                    // this image's dy have C_out values; the panels hold C_out rows of NR
                    // each; every panel's targets are NR contiguous inputs of a window,
                    // within this image's dx (asserted through the furthest).
                    unsafe {
                        I::input_panels(
                            dy[t0 * o..].as_ptr(),
                            o,
                            o,
                            packed.as_ptr(),
                            base,
                            &starts,
                            &offsets,
                            rows,
                        );
                    }
                    continue;
                }
                for jp in 0..panels {
                    let p0 = jp * nr;
                    let cols = nr.min(taps - p0);
                    let b = packed[jp * o * nr..].as_ptr();
                    // SAFETY: `tile` holds MR · NR values; then as above, the targets
                    // being its rows.
                    unsafe {
                        std::ptr::write_bytes(tile_base, 0, mr * nr);
                        I::input_panels(
                            dy[t0 * o..].as_ptr(),
                            o,
                            o,
                            b,
                            tile_base,
                            &tile_rows,
                            &[0],
                            rows,
                        );
                    }
                    for (i, &s) in starts.iter().enumerate().take(rows) {
                        for j in 0..cols {
                            let p = p0 + j;
                            let at = s + p / run * l.w * l.c_in + p % run;
                            assert!(at < image);
                            // SAFETY: `at` is in this image's dx (asserted); element
                            // (i, j) of `tile`.
                            unsafe { *base.add(at) += *tile_base.add(i * nr + j) };
                        }
                    }
                }
            }
            if let Some(m) = relu_of {
                // A select, not a conditional store, so that it vectorises.
                for (d, &x) in dx.iter_mut().zip(&m[b * image..(b + 1) * image]) {
                    *d = if x > 0.0 { *d } else { 0.0 };
                }
            }
        };
        if threads <= 1 || batch == 1 {
            for (b, dx) in dx.chunks_exact_mut(image).enumerate() {
                one(b, dx);
            }
            return;
        }
        use rayon::prelude::*;
        dx.par_chunks_mut(image)
            .enumerate()
            .for_each(|(b, dx)| one(b, dx));
    }
}

/// The kernels' bodies, the same for each instruction set, over its vector type `V` of `L`
/// lanes, tiles of `MR` rows and the helpers `zero`, `fma`, `add`, `relu`, `load_full`,
/// `load`, `store` and `splat` of the module they are expanded in.
#[cfg(target_arch = "x86_64")]
macro_rules! kernels {
    ($features:literal) => {
        /// Vectors across a tile.
        const NV: usize = 2;
        /// Columns of a tile.
        const NR: usize = NV * L;

        /// This instruction set's micro-kernels.
        pub struct Isa;

        impl super::Isa for Isa {
            const MR: usize = MR;
            const NR: usize = NR;

            unsafe fn forward_tile(
                at: &[*const f32],
                seg: &super::Segments,
                b: *const f32,
                bias: *const f32,
                c: *mut f32,
                ldc: usize,
                rows: usize,
                cols: usize,
                relu: bool,
            ) {
                // SAFETY: the caller's.
                unsafe { forward_tile(at, seg, b, bias, c, ldc, rows, cols, relu) }
            }

            unsafe fn weight_tile(
                windows: &[*const f32],
                off: usize,
                dy: *const f32,
                ldy: usize,
                c: *mut f32,
                ldc: usize,
                taps: usize,
                cols: usize,
            ) {
                // SAFETY: the caller's.
                unsafe { weight_tile(windows, off, dy, ldy, c, ldc, taps, cols) }
            }

            unsafe fn input_panels(
                dy: *const f32,
                ldy: usize,
                depth: usize,
                b: *const f32,
                dx: *mut f32,
                starts: &[usize],
                offsets: &[usize],
                rows: usize,
            ) {
                // SAFETY: the caller's.
                unsafe { input_panels(dy, ldy, depth, b, dx, starts, offsets, rows) }
            }
        }

        /// See [`super::Isa::forward_tile`].
        ///
        /// # Safety
        /// As there.
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
        unsafe fn forward_tile(
            at: &[*const f32],
            seg: &super::Segments,
            b: *const f32,
            bias: *const f32,
            c: *mut f32,
            ldc: usize,
            rows: usize,
            cols: usize,
            relu_out: bool,
        ) {
            let at: &[*const f32; MR] = at.try_into().expect("MR windows");
            assert!((1..=MR).contains(&rows) && cols <= NR);
            // SAFETY: every window holds seg.count runs of seg.len values seg.stride apart;
            // the panel seg.count · seg.len rows of NR, the bias NR values; rows < `rows`
            // and columns < `cols` of the tile are written, the columns of the second vector
            // through a mask (its address formed with `wrapping_add`, not dereferenced when
            // the mask is empty).
            unsafe {
                let mut acc = [[zero(); NV]; MR];
                for v in 0..NV {
                    let bv = load_full(bias.add(v * L));
                    for i in 0..MR {
                        acc[i][v] = bv;
                    }
                }
                let mut bp = b;
                for s in 0..seg.count {
                    let mut a = [std::ptr::null::<f32>(); MR];
                    for i in 0..MR {
                        a[i] = at[i].add(s * seg.stride);
                    }
                    for e in 0..seg.len {
                        let mut bv = [zero(); NV];
                        for v in 0..NV {
                            bv[v] = load_full(bp.add(v * L));
                        }
                        for i in 0..MR {
                            let ai = splat(a[i].add(e));
                            for v in 0..NV {
                                acc[i][v] = fma(ai, bv[v], acc[i][v]);
                            }
                        }
                        bp = bp.add(NR);
                    }
                }
                for i in 0..rows {
                    let row = c.add(i * ldc);
                    for v in 0..NV {
                        let value = if relu_out { relu(acc[i][v]) } else { acc[i][v] };
                        store(row.wrapping_add(v * L), value, cols.saturating_sub(v * L));
                    }
                }
            }
        }

        /// See [`super::Isa::weight_tile`].
        ///
        /// # Safety
        /// As there.
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
        unsafe fn weight_tile(
            windows: &[*const f32],
            off: usize,
            dy: *const f32,
            ldy: usize,
            c: *mut f32,
            ldc: usize,
            taps: usize,
            cols: usize,
        ) {
            assert!((1..=MR).contains(&taps) && cols <= NR);
            // SAFETY: MR values at each window + off, `cols` at each row of dy (full
            // vectors when cols = NR, else masked); the tile's `taps` rows and `cols`
            // columns read and written (masked as in `forward_tile`).
            unsafe {
                let mut acc = [[zero(); NV]; MR];
                if cols == NR {
                    for (r, &w) in windows.iter().enumerate() {
                        let a = w.add(off);
                        let d = dy.add(r * ldy);
                        let mut bv = [zero(); NV];
                        for v in 0..NV {
                            bv[v] = load_full(d.add(v * L));
                        }
                        for i in 0..MR {
                            let ai = splat(a.add(i));
                            for v in 0..NV {
                                acc[i][v] = fma(ai, bv[v], acc[i][v]);
                            }
                        }
                    }
                } else {
                    for (r, &w) in windows.iter().enumerate() {
                        let a = w.add(off);
                        let d = dy.add(r * ldy);
                        let mut bv = [zero(); NV];
                        for v in 0..NV {
                            bv[v] = load(d.wrapping_add(v * L), cols.saturating_sub(v * L));
                        }
                        for i in 0..MR {
                            let ai = splat(a.add(i));
                            for v in 0..NV {
                                acc[i][v] = fma(ai, bv[v], acc[i][v]);
                            }
                        }
                    }
                }
                for i in 0..taps {
                    let row = c.add(i * ldc);
                    for v in 0..NV {
                        let (p, n) = (row.wrapping_add(v * L), cols.saturating_sub(v * L));
                        store(p, add(acc[i][v], load(p, n)), n);
                    }
                }
            }
        }

        /// See [`super::Isa::input_panels`].
        ///
        /// # Safety
        /// As there.
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
        unsafe fn input_panels(
            dy: *const f32,
            ldy: usize,
            depth: usize,
            b: *const f32,
            dx: *mut f32,
            starts: &[usize],
            offsets: &[usize],
            rows: usize,
        ) {
            assert!((1..=MR).contains(&rows) && starts.len() >= rows);
            // SAFETY: rows of dy below `rows` (later rows repeat the last) have `depth`
            // values; each panel depth rows of NR from b + jp·depth·NR; its targets NR
            // values at dx + starts[i] + offsets[jp] (the caller's).
            unsafe {
                let mut a = [dy; MR];
                for i in 0..MR {
                    a[i] = dy.add(i.min(rows - 1) * ldy);
                }
                let mut bp = b;
                for &offset in offsets {
                    let mut acc = [[zero(); NV]; MR];
                    for o in 0..depth {
                        let mut bv = [zero(); NV];
                        for v in 0..NV {
                            bv[v] = load_full(bp.add(v * L));
                        }
                        for i in 0..MR {
                            let ai = splat(a[i].add(o));
                            for v in 0..NV {
                                acc[i][v] = fma(ai, bv[v], acc[i][v]);
                            }
                        }
                        bp = bp.add(NR);
                    }
                    for i in 0..rows {
                        let row = dx.add(starts[i] + offset);
                        for v in 0..NV {
                            let p = row.add(v * L);
                            store(p, add(load_full(p), acc[i][v]), L);
                        }
                    }
                }
            }
        }
    };
}

/// AVX2 + FMA: 8 lanes, tiles of 6 × 16 (12 accumulators, two vectors of the packed operand
/// and a broadcast in the 16 YMM registers).
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    type V = __m256;
    const L: usize = 8;
    const MR: usize = 6;

    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn zero() -> V {
        _mm256_setzero_ps()
    }

    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn fma(a: V, b: V, c: V) -> V {
        _mm256_fmadd_ps(a, b, c)
    }

    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn add(a: V, b: V) -> V {
        _mm256_add_ps(a, b)
    }

    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn relu(a: V) -> V {
        _mm256_max_ps(a, _mm256_setzero_ps())
    }

    /// The lanes below `n`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn mask(n: usize) -> __m256i {
        _mm256_cmpgt_epi32(
            _mm256_set1_epi32(n.min(L) as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        )
    }

    /// # Safety
    /// AVX2; L values readable at `p`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn load_full(p: *const f32) -> V {
        // SAFETY: the caller's.
        unsafe { _mm256_loadu_ps(p) }
    }

    /// The first `n` (≤ L) values at `p`, zeros after.
    ///
    /// # Safety
    /// AVX2; `n` values readable at `p`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn load(p: *const f32, n: usize) -> V {
        if n == 0 {
            return _mm256_setzero_ps();
        }
        // SAFETY: the caller's; lanes past `n` are masked off.
        unsafe {
            if n >= L {
                _mm256_loadu_ps(p)
            } else {
                _mm256_maskload_ps(p, mask(n))
            }
        }
    }

    /// Stores the first `n` (≤ L) lanes of `v` at `p`.
    ///
    /// # Safety
    /// AVX2; `n` values writable at `p`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn store(p: *mut f32, v: V, n: usize) {
        if n == 0 {
            return;
        }
        // SAFETY: the caller's; lanes past `n` are masked off.
        unsafe {
            if n >= L {
                _mm256_storeu_ps(p, v)
            } else {
                _mm256_maskstore_ps(p, mask(n), v)
            }
        }
    }

    /// # Safety
    /// AVX2; `p` readable.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn splat(p: *const f32) -> V {
        // SAFETY: the caller's.
        unsafe { _mm256_broadcast_ss(&*p) }
    }

    kernels!("avx2,fma");
}

/// AVX-512F: 16 lanes, tiles of 12 × 32 (24 accumulators of the 32 ZMM registers).
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    type V = __m512;
    const L: usize = 16;
    const MR: usize = 12;

    #[target_feature(enable = "avx512f")]
    #[inline]
    fn zero() -> V {
        _mm512_setzero_ps()
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    fn fma(a: V, b: V, c: V) -> V {
        _mm512_fmadd_ps(a, b, c)
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    fn add(a: V, b: V) -> V {
        _mm512_add_ps(a, b)
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    fn relu(a: V) -> V {
        _mm512_max_ps(a, _mm512_setzero_ps())
    }

    /// The lanes below `n`.
    fn mask(n: usize) -> __mmask16 {
        if n >= L {
            0xffff
        } else {
            ((1u32 << n) - 1) as u16
        }
    }

    /// # Safety
    /// AVX-512F; L values readable at `p`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn load_full(p: *const f32) -> V {
        // SAFETY: the caller's.
        unsafe { _mm512_loadu_ps(p) }
    }

    /// The first `n` (≤ L) values at `p`, zeros after.
    ///
    /// # Safety
    /// AVX-512F; `n` values readable at `p`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn load(p: *const f32, n: usize) -> V {
        if n == 0 {
            return _mm512_setzero_ps();
        }
        // SAFETY: the caller's; lanes past `n` are masked off.
        unsafe { _mm512_maskz_loadu_ps(mask(n), p) }
    }

    /// Stores the first `n` (≤ L) lanes of `v` at `p`.
    ///
    /// # Safety
    /// AVX-512F; `n` values writable at `p`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn store(p: *mut f32, v: V, n: usize) {
        if n == 0 {
            return;
        }
        // SAFETY: the caller's; lanes past `n` are masked off.
        unsafe { _mm512_mask_storeu_ps(p, mask(n), v) }
    }

    /// # Safety
    /// AVX-512F; `p` readable.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn splat(p: *const f32) -> V {
        // SAFETY: the caller's.
        unsafe { _mm512_set1_ps(*p) }
    }

    kernels!("avx512f");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo(n: usize, seed: usize) -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.5) - 1.0)
            .collect()
    }

    /// The products written out from their definitions, in f64.
    fn reference(l: &Layer, x: &[f32], wm: &[f32], dy: &[f32], batch: usize) -> [Vec<f64>; 3] {
        let (ho, wo) = l.out();
        let (taps, o) = (l.taps(), l.c_out);
        let mut y = vec![0.0; batch * ho * wo * o];
        let mut dwm = vec![0.0; taps * o];
        let mut dx = vec![0.0; x.len()];
        for b in 0..batch {
            for oy in 0..ho {
                for ox in 0..wo {
                    let r = (b * ho + oy) * wo + ox;
                    for i in 0..l.k {
                        for j in 0..l.k {
                            for c in 0..l.c_in {
                                let px = ((b * l.h + oy * l.stride + i) * l.w + ox * l.stride + j)
                                    * l.c_in
                                    + c;
                                let p = (i * l.k + j) * l.c_in + c;
                                for f in 0..o {
                                    let w = f64::from(wm[p * o + f]);
                                    let g = f64::from(dy[r * o + f]);
                                    y[r * o + f] += f64::from(x[px]) * w;
                                    dwm[p * o + f] += f64::from(x[px]) * g;
                                    dx[px] += g * w;
                                }
                            }
                        }
                    }
                }
            }
        }
        [y, dwm, dx]
    }

    fn close(what: &str, got: &[f32], want: &[f64]) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!(
                (f64::from(g) - w).abs() <= 1e-4 * (1.0 + w.abs()),
                "{what}[{i}]: {g} against {w}"
            );
        }
    }

    #[test]
    fn every_path_computes_the_three_products_of_their_definitions() {
        let paths: Vec<Kernel> = Kernel::ALL.into_iter().filter(|&k| supported(k)).collect();
        eprintln!("implicit convolution paths on this CPU: {paths:?}");
        // Shapes that reach every branch: 3 channels (gathered windows of the weights'
        // gradient, the input's gradient through a buffer), 32 (both read where they lie),
        // 5 and 20 filters (part panels), strides 1–3, pixel counts that are no multiple
        // of a tile, a batch spanning several blocks of the weights' gradient.
        let shapes = [
            (
                Layer {
                    h: 9,
                    w: 11,
                    c_in: 3,
                    c_out: 5,
                    k: 3,
                    stride: 1,
                },
                2,
            ),
            (
                Layer {
                    h: 12,
                    w: 13,
                    c_in: 3,
                    c_out: 32,
                    k: 3,
                    stride: 2,
                },
                3,
            ),
            (
                Layer {
                    h: 10,
                    w: 9,
                    c_in: 32,
                    c_out: 32,
                    k: 3,
                    stride: 2,
                },
                2,
            ),
            (
                Layer {
                    h: 8,
                    w: 10,
                    c_in: 32,
                    c_out: 20,
                    k: 3,
                    stride: 1,
                },
                2,
            ),
            (
                Layer {
                    h: 11,
                    w: 7,
                    c_in: 16,
                    c_out: 33,
                    k: 2,
                    stride: 3,
                },
                2,
            ),
            (
                Layer {
                    h: 20,
                    w: 24,
                    c_in: 8,
                    c_out: 32,
                    k: 3,
                    stride: 1,
                },
                3,
            ),
        ];
        for kernel in paths {
            for (n, &(l, batch)) in shapes.iter().enumerate() {
                let (ho, wo) = l.out();
                let rows = batch * ho * wo;
                let x = pseudo(batch * l.h * l.w * l.c_in, 3 * n + 1);
                let wm = pseudo(l.taps() * l.c_out, 3 * n + 2);
                let dy = pseudo(rows * l.c_out, 3 * n + 3);
                let bias = pseudo(l.c_out, 3 * n + 4);
                let [y0, dwm0, dx0] = reference(&l, &x, &wm, &dy, batch);
                for threads in [1, 2] {
                    let what = format!("{} {l:?} batch {batch} threads {threads}", kernel.name());
                    let mut y = vec![f32::NAN; rows * l.c_out];
                    forward(kernel, &l, &x, batch, &wm, &bias, false, &mut y, threads);
                    let with_bias: Vec<f64> = y0
                        .iter()
                        .enumerate()
                        .map(|(i, v)| v + f64::from(bias[i % l.c_out]))
                        .collect();
                    close(&format!("y, {what}"), &y, &with_bias);
                    forward(kernel, &l, &x, batch, &wm, &bias, true, &mut y, threads);
                    let relu: Vec<f64> = with_bias.iter().map(|v| v.max(0.0)).collect();
                    close(&format!("relu(y), {what}"), &y, &relu);
                    let (mut dwm, mut db) = (vec![f32::NAN; wm.len()], vec![f32::NAN; l.c_out]);
                    weight_grad(kernel, &l, &x, batch, &dy, &mut dwm, &mut db, threads);
                    close(&format!("dwm, {what}"), &dwm, &dwm0);
                    let db0: Vec<f64> = (0..l.c_out)
                        .map(|f| {
                            dy.iter()
                                .skip(f)
                                .step_by(l.c_out)
                                .map(|&v| f64::from(v))
                                .sum()
                        })
                        .collect();
                    close(&format!("db, {what}"), &db, &db0);
                    let mut dx = vec![f32::NAN; x.len()];
                    input_grad(kernel, &l, &dy, batch, &wm, None, &mut dx, threads);
                    close(&format!("dx, {what}"), &dx, &dx0);
                    // Through a ReLU whose output is x (zero where x ≤ 0).
                    input_grad(kernel, &l, &dy, batch, &wm, Some(&x), &mut dx, threads);
                    let masked: Vec<f64> = dx0
                        .iter()
                        .zip(&x)
                        .map(|(&d, &v)| if v > 0.0 { d } else { 0.0 })
                        .collect();
                    close(&format!("relu'(x) dx, {what}"), &dx, &masked);
                }
            }
        }
    }

    #[test]
    fn the_windows_walk_every_output_pixel_in_order() {
        let l = Layer {
            h: 7,
            w: 9,
            c_in: 2,
            c_out: 1,
            k: 3,
            stride: 2,
        };
        let (ho, wo) = l.out();
        let mut all = Windows::at(&l, 0);
        for r in 0..3 * ho * wo {
            let (b, oy, ox) = (r / (ho * wo), r % (ho * wo) / wo, r % wo);
            let want = ((b * l.h + oy * l.stride) * l.w + ox * l.stride) * l.c_in;
            assert_eq!(Windows::at(&l, r).next_offset(), want, "from {r}");
            assert_eq!(all.next_offset(), want, "walking, at {r}");
        }
    }
}
