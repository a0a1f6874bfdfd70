//! Single-precision matrix products for the learner's hand-written layers (the image
//! encoder in [`crate::conv`], the MLPs in [`crate::dense`]).
//!
//! On CPUs with AVX-512 this is a packed GEMM in the BLIS style (Goto & van de Geijn,
//! "Anatomy of high-performance matrix multiplication", 2008): B is packed in panels of
//! [`NR`] columns that stay in L1, A in blocks of [`MC`] rows in micro-panels of [`MR`],
//! and an [`MR`]×[`NR`] micro-kernel keeps its tile of C in 24 vector registers. Elsewhere
//! it calls the `gemm` crate (the GEMM burn's CPU backend uses), whose AVX-512 kernels are
//! not enabled in this build because they slowed burn's own small matmuls.

use gemm::Parallelism;
use std::cell::RefCell;

/// Rows of the micro-kernel's tile.
pub const MR: usize = 12;
/// Columns of the micro-kernel's tile (two AVX-512 vectors).
pub const NR: usize = 32;
/// Depth of one packed block (a B panel of KC × NR f32 is 32 KiB, in L1).
pub const KC: usize = 256;
/// Rows of one packed block of A (MC × KC f32 is 144 KiB, in L2).
pub const MC: usize = 144;
/// Columns of one packed block of B.
pub const NC: usize = 2048;

/// Fewer result columns than this are left to the `gemm` crate (see [`matmul`]).
const SKINNY: usize = 16;

/// A matrix operand: its elements and the strides between rows and between columns.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    /// The elements.
    pub data: &'a [f32],
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

impl<'a> Mat<'a> {
    /// Row-major with `cols` columns.
    pub fn rows(data: &'a [f32], cols: usize) -> Self {
        Self {
            data,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose of a row-major matrix of `cols` columns.
    pub fn transposed(data: &'a [f32], cols: usize) -> Self {
        Self {
            data,
            rs: 1,
            cs: cols,
        }
    }

    fn t(self) -> Self {
        Self {
            data: self.data,
            rs: self.cs,
            cs: self.rs,
        }
    }
}

/// Whether this CPU runs the AVX-512 path.
pub fn uses_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// dst [m, n] = (dst if `accumulate`) + lhs [m, k] × rhs [k, n]; `dst` given by its row and
/// column strides, which must not make two elements overlap.
///
/// # Panics
/// If a stride would reach outside its slice, or if the destination's strides make two of
/// its elements share memory (threads writing their own rows would then race).
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: (&mut [f32], usize, usize),
    accumulate: bool,
    lhs: Mat,
    rhs: Mat,
    threads: usize,
) {
    product(m, n, k, dst, accumulate, lhs, rhs, threads, uses_avx512());
}

/// [`matmul`], on the AVX-512 kernel only if `avx512` (and the CPU has it).
#[allow(clippy::too_many_arguments)]
fn product(
    m: usize,
    n: usize,
    k: usize,
    dst: (&mut [f32], usize, usize),
    accumulate: bool,
    lhs: Mat,
    rhs: Mat,
    threads: usize,
    avx512: bool,
) {
    let (c, c_rs, c_cs) = dst;
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        disjoint(m, c_rs, n, c_cs),
        "dst strides overlap: {m}x{n} with row stride {c_rs} and column stride {c_cs} \
         puts two elements at one place"
    );
    assert!(
        c.len() > (m - 1) * c_rs + (n - 1) * c_cs,
        "dst out of bounds"
    );
    assert!(
        k == 0 || lhs.data.len() > (m - 1) * lhs.rs + (k - 1) * lhs.cs,
        "lhs out of bounds"
    );
    assert!(
        k == 0 || rhs.data.len() > (k - 1) * rhs.rs + (n - 1) * rhs.cs,
        "rhs out of bounds"
    );
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                for j in 0..n {
                    c[i * c_rs + j * c_cs] = 0.0;
                }
            }
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if avx512 && uses_avx512() {
        // The kernel writes rows of C; a column-major C is the row-major C^T = B^T A^T.
        // Products with fewer than SKINNY rows or columns are memory-bound dot products,
        // where packing costs more than it saves: they go to the `gemm` crate.
        let skinny = m < SKINNY || n < SKINNY;
        if c_cs == 1 && !skinny {
            // SAFETY: AVX-512F is present; the bounds and the destination's disjoint rows
            // were checked above.
            unsafe { avx512::gemm(m, n, k, c, c_rs, accumulate, lhs, rhs, threads) };
            return;
        }
        if c_rs == 1 && !skinny {
            // SAFETY: as above, for the transposed problem.
            unsafe { avx512::gemm(n, m, k, c, c_cs, accumulate, rhs.t(), lhs.t(), threads) };
            return;
        }
    }
    // SAFETY: the asserts above bound every element the GEMM reads or writes; `c` is
    // exclusively borrowed and does not alias the shared operands.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            c_cs as isize,
            c_rs as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            if threads > 1 {
                Parallelism::Rayon(threads)
            } else {
                Parallelism::None
            },
        );
    }
}

/// Whether an `m` × `n` matrix with row stride `rs` and column stride `cs` gives every
/// element its own place: the smaller stride steps over distinct elements and the larger
/// one over whole runs of the smaller (true of row- and column-major layouts and their
/// padded forms; a layout that interleaves the two is refused though it might not overlap).
fn disjoint(m: usize, rs: usize, n: usize, cs: usize) -> bool {
    // (stride, extent) of each axis; an axis of extent 1 never steps.
    let (inner, outer) = if (cs, n) <= (rs, m) {
        ((cs, n), (rs, m))
    } else {
        ((rs, m), (cs, n))
    };
    let inner_ok = inner.1 <= 1 || inner.0 >= 1;
    let outer_ok = outer.1 <= 1 || outer.0 >= inner.0.max(1) * inner.1;
    inner_ok && outer_ok
}

thread_local! {
    /// Packing buffers, reused across calls on one thread.
    static PACK_A: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    static PACK_B: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{KC, MC, MR, Mat, NC, NR, PACK_A, PACK_B};
    use std::arch::x86_64::*;

    /// A raw destination shared by the threads of one call, each writing its own rows.
    #[derive(Clone, Copy)]
    struct Dst(*mut f32);
    // SAFETY: the threads of one `gemm` call write disjoint row blocks of C, and
    // `product` refuses destination strides that would make two rows share memory.
    unsafe impl Send for Dst {}
    // SAFETY: as for `Send`: no two threads write one element.
    unsafe impl Sync for Dst {}

    impl Dst {
        fn at(&self, offset: usize) -> *mut f32 {
            self.0.wrapping_add(offset)
        }
    }

    /// Row-major C (row stride `ldc`) ← (C if `accumulate`) + A B.
    ///
    /// # Safety
    /// AVX-512F must be present; the operands must be in bounds of their slices.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    pub unsafe fn gemm(
        m: usize,
        n: usize,
        k: usize,
        c: &mut [f32],
        ldc: usize,
        accumulate: bool,
        a: Mat,
        b: Mat,
        threads: usize,
    ) {
        let dst = Dst(c.as_mut_ptr());
        for jc in (0..n).step_by(NC) {
            let nc = NC.min(n - jc);
            let panels = nc.div_ceil(NR);
            for pc in (0..k).step_by(KC) {
                let kc = KC.min(k - pc);
                let acc = accumulate || pc > 0;
                PACK_B.with_borrow_mut(|bpack| {
                    // Every element is written by the packing (zeros included).
                    if bpack.len() < panels * kc * NR {
                        bpack.resize(panels * kc * NR, 0.0);
                    }
                    let bpack = &mut bpack[..panels * kc * NR];
                    // SAFETY: AVX-512F (this function's).
                    unsafe { pack_b(bpack, b, pc, kc, jc, nc) };
                    let bpack: &[f32] = bpack;
                    let blocks = m.div_ceil(MC);
                    let block = |ib: usize| {
                        let ic = ib * MC;
                        let mc = MC.min(m - ic);
                        PACK_A.with_borrow_mut(|apack| {
                            let len = mc.div_ceil(MR) * MR * kc;
                            if apack.len() < len {
                                apack.resize(len, 0.0);
                            }
                            let apack = &mut apack[..len];
                            // SAFETY: as above.
                            unsafe { pack_a(apack, a, ic, mc, pc, kc) };
                            for jr in 0..panels {
                                let cols = NR.min(nc - jr * NR);
                                let bp = &bpack[jr * kc * NR..(jr + 1) * kc * NR];
                                for ir in (0..mc).step_by(MR) {
                                    let rows = MR.min(mc - ir);
                                    let ap = &apack[ir * kc..(ir + MR) * kc];
                                    // SAFETY: tile (ic + ir.., jc + jr·NR..) of C is in
                                    // bounds (checked by the caller) and written by this
                                    // block only.
                                    unsafe {
                                        let ct = dst.at((ic + ir) * ldc + jc + jr * NR);
                                        kernel(kc, ap, bp, ct, ldc, rows, cols, acc);
                                    }
                                }
                            }
                        });
                    };
                    if threads > 1 && blocks > 1 {
                        use rayon::prelude::*;
                        (0..blocks).into_par_iter().for_each(block);
                    } else {
                        (0..blocks).for_each(block);
                    }
                });
            }
        }
    }

    /// The mask of the first `n` (≤ 16) lanes.
    fn lanes(n: usize) -> __mmask16 {
        if n >= 16 {
            0xffff
        } else {
            ((1u32 << n) - 1) as u16
        }
    }

    /// Transposes a block of up to 16 × 16: line i (i < `lines`) is the `len` contiguous
    /// elements at `src + i·stride`, lines past `lines` are zeros; element q of every line
    /// goes to `out + q·out_stride`, lanes `mask` (lane i from line i).
    ///
    /// # Safety
    /// AVX-512F; the lines' elements readable, the masked outputs writable.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn transpose16(
        src: *const f32,
        stride: usize,
        lines: usize,
        len: usize,
        out: *mut f32,
        out_stride: usize,
        mask: __mmask16,
    ) {
        let load = lanes(len);
        let mut r = [_mm512_setzero_ps(); 16];
        for (i, r) in r.iter_mut().enumerate().take(lines) {
            // SAFETY: the caller's bounds.
            *r = unsafe { _mm512_maskz_loadu_ps(load, src.add(i * stride)) };
        }
        // Elements 0, 1 then 2, 3 of each 128-bit lane of line pairs; then 4-element
        // columns of line quads; then 128-bit lanes across quads (the usual 16 × 16
        // butterfly).
        let mut t = [_mm512_setzero_ps(); 16];
        for i in 0..8 {
            t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
            t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
        }
        for q in 0..4 {
            let (lo, hi) = (4 * q, 4 * q + 2);
            r[4 * q] = _mm512_shuffle_ps::<0x44>(t[lo], t[hi]);
            r[4 * q + 1] = _mm512_shuffle_ps::<0xee>(t[lo], t[hi]);
            r[4 * q + 2] = _mm512_shuffle_ps::<0x44>(t[lo + 1], t[hi + 1]);
            r[4 * q + 3] = _mm512_shuffle_ps::<0xee>(t[lo + 1], t[hi + 1]);
        }
        for h in 0..2 {
            for j in 0..4 {
                let (a, b) = (r[8 * h + j], r[8 * h + 4 + j]);
                t[8 * h + j] = _mm512_shuffle_f32x4::<0x88>(a, b);
                t[8 * h + 4 + j] = _mm512_shuffle_f32x4::<0xdd>(a, b);
            }
        }
        for j in 0..8 {
            r[j] = _mm512_shuffle_f32x4::<0x88>(t[j], t[8 + j]);
            r[8 + j] = _mm512_shuffle_f32x4::<0xdd>(t[j], t[8 + j]);
        }
        for (q, v) in r.iter().enumerate().take(len) {
            // SAFETY: the caller's bounds.
            unsafe { _mm512_mask_storeu_ps(out.add(q * out_stride), mask, *v) };
        }
    }

    /// B[pc.., jc..] as panels of NR columns, each KC-deep row by row; zeros past `nc`.
    ///
    /// # Safety
    /// AVX-512F.
    #[target_feature(enable = "avx512f")]
    unsafe fn pack_b(out: &mut [f32], b: Mat, pc: usize, kc: usize, jc: usize, nc: usize) {
        let last = (pc + kc - 1) * b.rs + (jc + nc - 1) * b.cs;
        assert!(last < b.data.len() && out.len() >= nc.div_ceil(NR) * kc * NR);
        let src = b.data.as_ptr();
        for (jr, panel) in out.chunks_exact_mut(kc * NR).enumerate() {
            let j0 = jc + jr * NR;
            let cols = NR.min(jc + nc - j0);
            let dst = panel.as_mut_ptr();
            if b.cs == 1 {
                let (m0, m1) = (lanes(cols), lanes(cols.saturating_sub(16)));
                for p in 0..kc {
                    // SAFETY: row pc + p, columns j0..j0 + cols of B (≤ `last`), read
                    // through the masks; row p of the panel (NR elements) written whole.
                    // With cols ≤ 16 the second half's mask is empty and its address may
                    // lie past the end of B: it is formed with `wrapping_add` and never
                    // dereferenced.
                    unsafe {
                        let s = src.add((pc + p) * b.rs + j0);
                        let d = dst.add(p * NR);
                        _mm512_storeu_ps(d, _mm512_maskz_loadu_ps(m0, s));
                        let s1 = s.wrapping_add(16);
                        _mm512_storeu_ps(d.add(16), _mm512_maskz_loadu_ps(m1, s1));
                    }
                }
            } else if b.rs == 1 {
                // Columns of B are contiguous: transpose 16 × 16 blocks into the rows.
                for h in 0..2 {
                    let lines = cols.saturating_sub(16 * h).min(16);
                    for p0 in (0..kc).step_by(16) {
                        // SAFETY: `lines` columns j0 + 16h.. (< jc + nc), rows pc + p0..
                        // (< pc + kc) of B are read; rows p0.. of the panel, 16 lanes from
                        // 16h, are written (zeros for missing columns). With cols ≤ 16 the
                        // second half has no lines and its source address may lie past the
                        // end of B: it is formed with `wrapping_add` and never read.
                        unsafe {
                            transpose16(
                                src.wrapping_add(pc + p0 + (j0 + 16 * h) * b.cs),
                                b.cs,
                                lines,
                                16.min(kc - p0),
                                dst.add(p0 * NR + 16 * h),
                                NR,
                                0xffff,
                            );
                        }
                    }
                }
            } else {
                for (p, row) in panel.chunks_exact_mut(NR).enumerate() {
                    let base = (pc + p) * b.rs + j0 * b.cs;
                    for (j, v) in row[..cols].iter_mut().enumerate() {
                        *v = b.data[base + j * b.cs];
                    }
                    row[cols..].fill(0.0);
                }
            }
        }
    }

    /// A[ic.., pc..] as micro-panels of MR rows, each column by column; zeros past `mc`.
    ///
    /// # Safety
    /// AVX-512F.
    #[target_feature(enable = "avx512f")]
    unsafe fn pack_a(out: &mut [f32], a: Mat, ic: usize, mc: usize, pc: usize, kc: usize) {
        let last = (ic + mc - 1) * a.rs + (pc + kc - 1) * a.cs;
        assert!(last < a.data.len() && out.len() >= mc.div_ceil(MR) * MR * kc);
        let src = a.data.as_ptr();
        let panel_mask = lanes(MR);
        for (ir, panel) in out.chunks_exact_mut(kc * MR).enumerate() {
            let i0 = ic + ir * MR;
            let rows = MR.min(ic + mc - i0);
            let dst = panel.as_mut_ptr();
            if a.rs == 1 {
                // Columns of A are contiguous: MR at a time.
                let m = lanes(rows);
                for p in 0..kc {
                    // SAFETY: rows i0..i0 + rows of column pc + p (≤ `last`); column p
                    // of the panel.
                    unsafe {
                        let v = _mm512_maskz_loadu_ps(m, src.add(i0 + (pc + p) * a.cs));
                        _mm512_mask_storeu_ps(dst.add(p * MR), panel_mask, v);
                    }
                }
            } else if a.cs == 1 {
                // Rows of A are contiguous: transpose 16 columns of MR rows at a time.
                for p0 in (0..kc).step_by(16) {
                    // SAFETY: rows i0..i0 + rows, columns pc + p0.. (< pc + kc) of A;
                    // columns p0.. of the panel, MR lanes each.
                    unsafe {
                        transpose16(
                            src.add(i0 * a.rs + pc + p0),
                            a.rs,
                            rows,
                            16.min(kc - p0),
                            dst.add(p0 * MR),
                            MR,
                            panel_mask,
                        );
                    }
                }
            } else {
                for (p, col) in panel.chunks_exact_mut(MR).enumerate() {
                    for (i, v) in col[..rows].iter_mut().enumerate() {
                        *v = a.data[(i0 + i) * a.rs + (pc + p) * a.cs];
                    }
                    col[rows..].fill(0.0);
                }
            }
        }
    }

    /// C tile [rows ≤ MR, cols ≤ NR] at `c` (row stride `ldc`) ← (C if `accumulate`) +
    /// Σ_p a[p] ⊗ b[p], with a packed [kc][MR] and b packed [kc][NR].
    ///
    /// # Safety
    /// AVX-512F; `c` valid for the tile.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn kernel(
        kc: usize,
        a: &[f32],
        b: &[f32],
        c: *mut f32,
        ldc: usize,
        rows: usize,
        cols: usize,
        accumulate: bool,
    ) {
        debug_assert!(a.len() >= kc * MR && b.len() >= kc * NR);
        let mut acc = [[_mm512_setzero_ps(); 2]; MR];
        let (ap, bp) = (a.as_ptr(), b.as_ptr());
        for p in 0..kc {
            // SAFETY: p < kc, within the packed panels (debug-asserted above).
            unsafe {
                let b0 = _mm512_loadu_ps(bp.add(p * NR));
                let b1 = _mm512_loadu_ps(bp.add(p * NR + 16));
                for (i, acc) in acc.iter_mut().enumerate() {
                    let ai = _mm512_set1_ps(*ap.add(p * MR + i));
                    acc[0] = _mm512_fmadd_ps(ai, b0, acc[0]);
                    acc[1] = _mm512_fmadd_ps(ai, b1, acc[1]);
                }
            }
        }
        let m0: __mmask16 = if cols >= 16 {
            0xffff
        } else {
            (1u32 << cols) as u16 - 1
        };
        let m1: __mmask16 = if cols >= 32 {
            0xffff
        } else if cols > 16 {
            (1u32 << (cols - 16)) as u16 - 1
        } else {
            0
        };
        for (i, acc) in acc.iter().enumerate().take(rows) {
            // SAFETY: row i < rows of the tile; only the masked columns (< cols) are read
            // and written. With cols ≤ 16 the second half's mask is empty and its address
            // may lie past the end of C: it is formed with `wrapping_add` and never
            // dereferenced.
            unsafe {
                let row = c.add(i * ldc);
                let row1 = row.wrapping_add(16);
                let (mut v0, mut v1) = (acc[0], acc[1]);
                if accumulate {
                    v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, row));
                    v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, row1));
                }
                _mm512_mask_storeu_ps(row, m0, v0);
                _mm512_mask_storeu_ps(row1, m1, v1);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, n: usize, k: usize, a: Mat, b: Mat) -> Vec<f64> {
        let mut c = vec![0.0f64; m * n];
        for i in 0..m {
            for j in 0..n {
                for p in 0..k {
                    c[i * n + j] +=
                        a.data[i * a.rs + p * a.cs] as f64 * b.data[p * b.rs + j * b.cs] as f64;
                }
            }
        }
        c
    }

    fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len)
            .map(|i| (((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.0) - 1.0)
            .collect()
    }

    #[test]
    fn overlapping_destination_strides_are_refused_before_any_thread_writes() {
        // Row stride 1 and column stride 1: elements (0, 1) and (1, 0) are one place,
        // which two threads would write at once.
        let (a, b) = (values(64 * 8, 1), values(8 * 64, 2));
        let mut c = vec![0.0; 64 * 64];
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            matmul(
                64,
                64,
                8,
                (&mut c, 1, 1),
                false,
                Mat::rows(&a, 8),
                Mat::rows(&b, 64),
                2,
            );
        }));
        let message = result.expect_err("overlapping strides must panic");
        let message = message
            .downcast_ref::<String>()
            .cloned()
            .unwrap_or_default();
        assert!(message.contains("dst strides overlap"), "{message}");
        assert!(c.iter().all(|&v| v == 0.0), "nothing was written");
    }

    #[test]
    fn destination_layouts_with_their_own_places_are_accepted() {
        assert!(disjoint(3, 4, 4, 1)); // row-major
        assert!(disjoint(3, 1, 4, 3)); // column-major
        assert!(disjoint(3, 9, 4, 2)); // padded, strided columns
        assert!(disjoint(1, 0, 4, 1)); // one row: its stride never steps
        assert!(disjoint(5, 1, 1, 0)); // one column
        assert!(!disjoint(3, 1, 4, 1));
        assert!(!disjoint(3, 3, 4, 1)); // rows of 4 three apart
        assert!(!disjoint(5, 0, 1, 1));
    }

    #[test]
    fn products_equal_the_naive_sum_for_every_layout_and_edge() {
        // Sizes around the tile and block edges; every combination of transposed operands
        // and destinations; with and without accumulation; one and two threads; the
        // AVX-512 kernel (where the CPU has it) and the `gemm` crate's.
        for &(m, n, k) in &[
            (1, 1, 1),
            (13, 33, 7),
            (12, 32, 256),
            (145, 65, 300),
            (256, 12, 256),
            (27, 256, 256),
            (300, 1, 513),
        ] {
            for (ta, tb, tc) in [
                (false, false, false),
                (true, false, false),
                (false, true, false),
                (true, true, true),
                (false, false, true),
            ] {
                for (accumulate, threads, avx512) in
                    [(false, 1, true), (true, 2, true), (true, 1, false)]
                {
                    let av = values(m * k, 1);
                    let bv = values(k * n, 2);
                    let a = if ta {
                        Mat::transposed(&av, m)
                    } else {
                        Mat::rows(&av, k)
                    };
                    let b = if tb {
                        Mat::transposed(&bv, k)
                    } else {
                        Mat::rows(&bv, n)
                    };
                    let start = values(m * n, 3);
                    let mut c = start.clone();
                    let (rs, cs) = if tc { (1, m) } else { (n, 1) };
                    product(m, n, k, (&mut c, rs, cs), accumulate, a, b, threads, avx512);
                    let want = naive(m, n, k, a, b);
                    for i in 0..m {
                        for j in 0..n {
                            let base = if accumulate {
                                start[i * rs + j * cs] as f64
                            } else {
                                0.0
                            };
                            let w = base + want[i * n + j];
                            let got = c[i * rs + j * cs] as f64;
                            assert!(
                                (got - w).abs() < 1e-4 * (1.0 + w.abs()),
                                "{m}x{n}x{k} ta {ta} tb {tb} tc {tc} acc {accumulate}: \
                                 ({i}, {j}) {got} vs {w}"
                            );
                        }
                    }
                }
            }
        }
    }
}
