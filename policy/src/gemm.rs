//! Single-precision matrix products for armrl's hand-written layers, the learner's and the
//! actors' (the image encoder in [`crate::conv`], the MLPs in [`crate::dense`]).
//!
//! On x86-64 this is a packed GEMM in the BLIS style (Goto & van de Geijn, "Anatomy of
//! high-performance matrix multiplication", 2008): B is packed in panels of `NR` columns
//! that stay in L1, A in blocks of `MC` rows in micro-panels of `MR`, and an `MR`×`NR`
//! micro-kernel keeps its tile of C in vector registers. Two micro-kernels share the
//! blocking ([`blocked`]): AVX-512 (12 × 32, 24 of 32 registers) and AVX2 + FMA (6 × 16, 12
//! of 16 registers). Elsewhere, and for the skinny products where packing costs more than
//! it saves, it calls the `gemm` crate (the GEMM burn's CPU backend uses), whose AVX-512
//! kernels are not enabled in this build because they slowed burn's own small matmuls.
//!
//! The path is chosen once per process ([`kernel`]): the fastest this CPU runs, or the one
//! named by the environment variable `ARMRL_GEMM` (`avx512`, `avx2` or `portable`, the
//! `gemm` crate), to measure one CPU's paths against each other.

use gemm::Parallelism;
use std::cell::RefCell;
use std::sync::OnceLock;

/// Depth of one packed block (an AVX-512 B panel of KC × 32 f32 is 32 KiB, in L1).
pub const KC: usize = 256;
/// Columns of one packed block of B.
pub const NC: usize = 2048;

/// Fewer result columns than this are left to the `gemm` crate (see [`matmul`]).
const SKINNY: usize = 16;

/// The environment variable that names the GEMM path (see [`kernel`]).
pub const KERNEL_ENV: &str = "ARMRL_GEMM";

/// A GEMM path of [`matmul`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// armrl's packed GEMM on its AVX-512 micro-kernel.
    Avx512,
    /// armrl's packed GEMM on its AVX2 + FMA micro-kernel.
    Avx2,
    /// The `gemm` crate throughout.
    Portable,
}

impl Kernel {
    /// Every path, fastest first.
    pub const ALL: [Kernel; 3] = [Kernel::Avx512, Kernel::Avx2, Kernel::Portable];

    /// Its name as `ARMRL_GEMM` takes it.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Avx512 => "avx512",
            Kernel::Avx2 => "avx2",
            Kernel::Portable => "portable",
        }
    }

    /// What it is, for reports.
    pub fn describe(self) -> &'static str {
        match self {
            Kernel::Avx512 => "armrl's AVX-512 GEMM",
            Kernel::Avx2 => "armrl's AVX2+FMA GEMM",
            Kernel::Portable => "the gemm crate (portable)",
        }
    }

    /// Whether this CPU runs it.
    pub fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                Kernel::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
                Kernel::Avx2 => {
                    std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                }
                Kernel::Portable => true,
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            self == Kernel::Portable
        }
    }

    /// The fastest path this CPU runs.
    pub fn best() -> Kernel {
        Kernel::ALL
            .into_iter()
            .find(|k| k.available())
            .unwrap_or(Kernel::Portable)
    }
}

/// The path `ARMRL_GEMM` asks for: `None` when unset or empty; an error naming the value
/// when it is not a path's name or this CPU lacks the instructions ([`parse_kernel`]).
pub fn requested() -> Result<Option<Kernel>, String> {
    match std::env::var_os(KERNEL_ENV) {
        None => Ok(None),
        Some(v) if v.is_empty() => Ok(None),
        Some(v) => parse_kernel(&v.to_string_lossy()).map(Some),
    }
}

/// The path named `value`, if this CPU runs it; else an error naming the value and the
/// choices.
pub fn parse_kernel(value: &str) -> Result<Kernel, String> {
    let names = |available_only: bool| {
        Kernel::ALL
            .into_iter()
            .filter(|k| !available_only || k.available())
            .map(Kernel::name)
            .collect::<Vec<_>>()
            .join(", ")
    };
    let kernel = Kernel::ALL
        .into_iter()
        .find(|k| k.name() == value)
        .ok_or_else(|| format!("{KERNEL_ENV}={value:?}: expected one of {}", names(false)))?;
    if !kernel.available() {
        return Err(format!(
            "{KERNEL_ENV}={value}: this CPU lacks its instructions (it runs {})",
            names(true)
        ));
    }
    Ok(kernel)
}

/// The path every [`matmul`] of this process takes: `ARMRL_GEMM`'s, else [`Kernel::best`]
/// (a value [`requested`] refuses falls back to the best; the binary refuses it at start).
pub fn kernel() -> Kernel {
    static KERNEL: OnceLock<Kernel> = OnceLock::new();
    *KERNEL.get_or_init(|| requested().ok().flatten().unwrap_or_else(Kernel::best))
}

/// A matrix operand: its elements and the strides between rows and between columns
/// ([`matmul`] checks that they stay inside the elements).
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    data: &'a [f32],
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// `data` with row stride `rs` and column stride `cs`.
    pub fn new(data: &'a [f32], rs: usize, cs: usize) -> Self {
        Self { data, rs, cs }
    }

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
    product(m, n, k, dst, accumulate, lhs, rhs, threads, kernel());
}

/// [`matmul`] on the path `kernel` (the `gemm` crate's if this CPU lacks it).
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
    kernel: Kernel,
) {
    let (c, c_rs, c_cs) = dst;
    if m == 0 || n == 0 {
        return;
    }
    // Bounds first, in checked arithmetic: this crate is built without overflow checks, and
    // a stride whose products wrapped would pass an unchecked comparison.
    assert!(fits(c.len(), m, c_rs, n, c_cs), "dst out of bounds");
    assert!(
        k == 0 || fits(lhs.data.len(), m, lhs.rs, k, lhs.cs),
        "lhs out of bounds"
    );
    assert!(
        k == 0 || fits(rhs.data.len(), k, rhs.rs, n, rhs.cs),
        "rhs out of bounds"
    );
    assert!(
        disjoint(m, c_rs, n, c_cs),
        "dst strides overlap: {m}x{n} with row stride {c_rs} and column stride {c_cs} \
         puts two elements at one place"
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
    if kernel != Kernel::Portable && kernel.available() {
        // The kernels write rows of C; a column-major C is the row-major C^T = B^T A^T.
        // Products with fewer than SKINNY rows or columns are memory-bound dot products,
        // where packing costs more than it saves: they go to the `gemm` crate.
        let skinny = m < SKINNY || n < SKINNY;
        let transposed = c_cs != 1;
        if !skinny && (c_cs == 1 || c_rs == 1) {
            let (m, n, ld, a, b) = if transposed {
                (n, m, c_cs, rhs.t(), lhs.t())
            } else {
                (m, n, c_rs, lhs, rhs)
            };
            // SAFETY: the CPU has the kernel's instructions (`available`); the bounds and
            // the destination's disjoint rows were checked above, and the transposed
            // problem has the same elements.
            unsafe {
                if kernel == Kernel::Avx512 {
                    blocked::gemm::<avx512::Tile>(m, n, k, c, ld, accumulate, a, b, threads);
                } else {
                    blocked::gemm::<avx2::Tile>(m, n, k, c, ld, accumulate, a, b, threads);
                }
            }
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

/// Whether a `rows` × `cols` matrix (both at least 1) with row stride `rs` and column stride
/// `cs` lies within `len` elements; false if its last index does not fit a `usize`.
fn fits(len: usize, rows: usize, rs: usize, cols: usize, cs: usize) -> bool {
    (rows - 1)
        .checked_mul(rs)
        .zip((cols - 1).checked_mul(cs))
        .and_then(|(r, c)| r.checked_add(c))
        .is_some_and(|last| last < len)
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
    let outer_ok = outer.1 <= 1
        || inner
            .0
            .max(1)
            .checked_mul(inner.1)
            .is_some_and(|run| outer.0 >= run);
    inner_ok && outer_ok
}

thread_local! {
    /// Packing buffers, reused across calls on one thread.
    static PACK_A: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    static PACK_B: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// The blocking shared by the micro-kernels: loops over NC-wide blocks of B, KC-deep
/// slices of both operands and MC-high blocks of A (these in parallel), packing each as its
/// micro-kernel reads it.
#[cfg(target_arch = "x86_64")]
mod blocked {
    use super::{KC, Mat, NC, PACK_A, PACK_B};

    /// A micro-kernel and its packing.
    pub trait Micro {
        /// Rows of the kernel's tile.
        const MR: usize;
        /// Columns of the kernel's tile.
        const NR: usize;
        /// Rows of one packed block of A (a multiple of MR; MC × KC f32 in L2).
        const MC: usize;

        /// B[pc.., jc..] as panels of NR columns, each `kc` deep, row by row; zeros past
        /// `nc`. `out` holds `nc.div_ceil(NR) · kc · NR` elements.
        ///
        /// # Safety
        /// The CPU has the kernel's instructions.
        unsafe fn pack_b(out: &mut [f32], b: Mat, pc: usize, kc: usize, jc: usize, nc: usize);

        /// A[ic.., pc..] as micro-panels of MR rows, each column by column; zeros past
        /// `mc`. `out` holds `mc.div_ceil(MR) · MR · kc` elements.
        ///
        /// # Safety
        /// The CPU has the kernel's instructions.
        unsafe fn pack_a(out: &mut [f32], a: Mat, ic: usize, mc: usize, pc: usize, kc: usize);

        /// C tile [rows ≤ MR, cols ≤ NR] at `c` (row stride `ldc`) ← (C if `accumulate`)
        /// + Σ_p a[p] ⊗ b[p], with `a` packed [kc][MR] and `b` packed [kc][NR].
        ///
        /// # Safety
        /// The CPU has the kernel's instructions; `c` is valid for the tile.
        #[allow(clippy::too_many_arguments)]
        unsafe fn kernel(
            kc: usize,
            a: &[f32],
            b: &[f32],
            c: *mut f32,
            ldc: usize,
            rows: usize,
            cols: usize,
            accumulate: bool,
        );

        /// [`Self::kernel`] reading A[i0 .. i0 + rows, pc .. pc + kc] where it lies, unpacked
        /// (for a product of one B panel, where a packed A would be read only once).
        ///
        /// # Safety
        /// The CPU has the kernel's instructions; those elements of A are in its slice;
        /// `c` is valid for the tile.
        #[allow(clippy::too_many_arguments)]
        unsafe fn kernel_direct(
            kc: usize,
            a: Mat,
            i0: usize,
            pc: usize,
            b: &[f32],
            c: *mut f32,
            ldc: usize,
            rows: usize,
            cols: usize,
            accumulate: bool,
        );
    }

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
    /// The CPU has `K`'s instructions; the operands must be in bounds of their slices.
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn gemm<K: Micro>(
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
        let (mr, nr) = (K::MR, K::NR);
        let dst = Dst(c.as_mut_ptr());
        for jc in (0..n).step_by(NC) {
            let nc = NC.min(n - jc);
            let panels = nc.div_ceil(nr);
            for pc in (0..k).step_by(KC) {
                let kc = KC.min(k - pc);
                let acc = accumulate || pc > 0;
                PACK_B.with_borrow_mut(|bpack| {
                    // Every element is written by the packing (zeros included).
                    if bpack.len() < panels * kc * nr {
                        bpack.resize(panels * kc * nr, 0.0);
                    }
                    let bpack = &mut bpack[..panels * kc * nr];
                    // SAFETY: the CPU has K's instructions (the caller's).
                    unsafe { K::pack_b(bpack, b, pc, kc, jc, nc) };
                    let bpack: &[f32] = bpack;
                    let blocks = m.div_ceil(K::MC);
                    let block = |ib: usize| {
                        let ic = ib * K::MC;
                        let mc = K::MC.min(m - ic);
                        if panels == 1 {
                            // One B panel: each element of A is read once, so it is read
                            // where it lies (packing it would copy it to read it once).
                            for ir in (0..mc).step_by(mr) {
                                let rows = mr.min(mc - ir);
                                // SAFETY: as below; A's elements are in bounds (the
                                // caller's).
                                unsafe {
                                    let ct = dst.at((ic + ir) * ldc + jc);
                                    K::kernel_direct(
                                        kc,
                                        a,
                                        ic + ir,
                                        pc,
                                        bpack,
                                        ct,
                                        ldc,
                                        rows,
                                        nc,
                                        acc,
                                    );
                                }
                            }
                            return;
                        }
                        PACK_A.with_borrow_mut(|apack| {
                            let len = mc.div_ceil(mr) * mr * kc;
                            if apack.len() < len {
                                apack.resize(len, 0.0);
                            }
                            let apack = &mut apack[..len];
                            // SAFETY: as above.
                            unsafe { K::pack_a(apack, a, ic, mc, pc, kc) };
                            for jr in 0..panels {
                                let cols = nr.min(nc - jr * nr);
                                let bp = &bpack[jr * kc * nr..(jr + 1) * kc * nr];
                                for ir in (0..mc).step_by(mr) {
                                    let rows = mr.min(mc - ir);
                                    let ap = &apack[ir * kc..(ir + mr) * kc];
                                    // SAFETY: tile (ic + ir.., jc + jr·NR..) of C is in
                                    // bounds (checked by the caller) and written by this
                                    // block only.
                                    unsafe {
                                        let ct = dst.at((ic + ir) * ldc + jc + jr * nr);
                                        K::kernel(kc, ap, bp, ct, ldc, rows, cols, acc);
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
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Mat;
    use super::blocked::Micro;
    use std::arch::x86_64::*;

    /// Rows of the micro-kernel's tile.
    const MR: usize = 12;
    /// Columns of the micro-kernel's tile (two AVX-512 vectors).
    const NR: usize = 32;

    /// The 12 × 32 AVX-512 micro-kernel and its packing.
    pub struct Tile;

    impl Micro for Tile {
        const MR: usize = MR;
        const NR: usize = NR;
        const MC: usize = 144;

        unsafe fn pack_b(out: &mut [f32], b: Mat, pc: usize, kc: usize, jc: usize, nc: usize) {
            // SAFETY: AVX-512F (the caller's).
            unsafe { pack_b(out, b, pc, kc, jc, nc) }
        }

        unsafe fn pack_a(out: &mut [f32], a: Mat, ic: usize, mc: usize, pc: usize, kc: usize) {
            // SAFETY: AVX-512F (the caller's).
            unsafe { pack_a(out, a, ic, mc, pc, kc) }
        }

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
            // SAFETY: AVX-512F and the tile (the caller's).
            unsafe { kernel(kc, a, b, c, ldc, rows, cols, accumulate) }
        }

        unsafe fn kernel_direct(
            kc: usize,
            a: Mat,
            i0: usize,
            pc: usize,
            b: &[f32],
            c: *mut f32,
            ldc: usize,
            rows: usize,
            cols: usize,
            accumulate: bool,
        ) {
            // SAFETY: AVX-512F, A's elements and the tile (the caller's).
            unsafe { kernel_direct(kc, a, i0, pc, b, c, ldc, rows, cols, accumulate) }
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
        // SAFETY: the tile (the caller's).
        unsafe { store(&acc, c, ldc, rows, cols, accumulate) }
    }

    /// A[i0 .. i0 + rows, pc .. pc + kc] read where it lies, times b packed [kc][NR], into
    /// the tile at `c` as [`kernel`] does. Rows past `rows` repeat the last one (and are not
    /// stored), so that nothing outside A is read.
    ///
    /// # Safety
    /// AVX-512F; those elements of A in its slice; `c` valid for the tile.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    unsafe fn kernel_direct(
        kc: usize,
        a: Mat,
        i0: usize,
        pc: usize,
        b: &[f32],
        c: *mut f32,
        ldc: usize,
        rows: usize,
        cols: usize,
        accumulate: bool,
    ) {
        assert!(rows >= 1 && b.len() >= kc * NR);
        assert!((i0 + rows - 1) * a.rs + (pc + kc - 1) * a.cs < a.data.len());
        let row = |i: usize| {
            a.data
                .as_ptr()
                .wrapping_add((i0 + i.min(rows - 1)) * a.rs + pc * a.cs)
        };
        let at: [*const f32; MR] = std::array::from_fn(row);
        let mut acc = [[_mm512_setzero_ps(); 2]; MR];
        let (bp, cs) = (b.as_ptr(), a.cs);
        for p in 0..kc {
            // SAFETY: p < kc; row i's element p is A[i0 + min(i, rows − 1), pc + p], in
            // bounds (asserted above); b within its panel (asserted above).
            unsafe {
                let b0 = _mm512_loadu_ps(bp.add(p * NR));
                let b1 = _mm512_loadu_ps(bp.add(p * NR + 16));
                for (acc, at) in acc.iter_mut().zip(&at) {
                    let ai = _mm512_set1_ps(*at.add(p * cs));
                    acc[0] = _mm512_fmadd_ps(ai, b0, acc[0]);
                    acc[1] = _mm512_fmadd_ps(ai, b1, acc[1]);
                }
            }
        }
        // SAFETY: the tile (the caller's).
        unsafe { store(&acc, c, ldc, rows, cols, accumulate) }
    }

    /// The tile [rows ≤ MR, cols ≤ NR] at `c` (row stride `ldc`) ← (C if `accumulate`) +
    /// `acc`.
    ///
    /// # Safety
    /// AVX-512F; `c` valid for the tile.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn store(
        acc: &[[__m512; 2]; MR],
        c: *mut f32,
        ldc: usize,
        rows: usize,
        cols: usize,
        accumulate: bool,
    ) {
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

/// The AVX2 + FMA path: a 6 × 16 micro-kernel (12 accumulators, two B vectors and a
/// broadcast of A in the 16 YMM registers), for x86-64 CPUs without AVX-512.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Mat;
    use super::blocked::Micro;
    use std::arch::x86_64::*;

    /// Rows of the micro-kernel's tile.
    const MR: usize = 6;
    /// Columns of the micro-kernel's tile (two AVX vectors).
    const NR: usize = 16;

    /// The 6 × 16 AVX2 micro-kernel and its packing.
    pub struct Tile;

    impl Micro for Tile {
        const MR: usize = MR;
        const NR: usize = NR;
        // 120 × KC f32 is 120 KiB, in L2 beside the B panels.
        const MC: usize = 120;

        unsafe fn pack_b(out: &mut [f32], b: Mat, pc: usize, kc: usize, jc: usize, nc: usize) {
            // SAFETY: AVX2 (the caller's).
            unsafe { pack_b(out, b, pc, kc, jc, nc) }
        }

        unsafe fn pack_a(out: &mut [f32], a: Mat, ic: usize, mc: usize, pc: usize, kc: usize) {
            // SAFETY: AVX2 (the caller's).
            unsafe { pack_a(out, a, ic, mc, pc, kc) }
        }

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
            // SAFETY: AVX2 + FMA and the tile (the caller's).
            unsafe { kernel(kc, a, b, c, ldc, rows, cols, accumulate) }
        }

        unsafe fn kernel_direct(
            kc: usize,
            a: Mat,
            i0: usize,
            pc: usize,
            b: &[f32],
            c: *mut f32,
            ldc: usize,
            rows: usize,
            cols: usize,
            accumulate: bool,
        ) {
            // SAFETY: AVX2 + FMA, A's elements and the tile (the caller's).
            unsafe { kernel_direct(kc, a, i0, pc, b, c, ldc, rows, cols, accumulate) }
        }
    }

    /// B[pc.., jc..] as panels of NR columns, each KC-deep row by row; zeros past `nc`.
    ///
    /// # Safety
    /// AVX2 (the loops are compiled for it).
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pack_b(out: &mut [f32], b: Mat, pc: usize, kc: usize, jc: usize, nc: usize) {
        let last = (pc + kc - 1) * b.rs + (jc + nc - 1) * b.cs;
        assert!(last < b.data.len() && out.len() >= nc.div_ceil(NR) * kc * NR);
        let src = b.data.as_ptr();
        for (jr, panel) in out.chunks_exact_mut(kc * NR).enumerate() {
            let j0 = jc + jr * NR;
            let cols = NR.min(jc + nc - j0);
            if b.cs == 1 {
                // Rows of B are contiguous: a row of the panel at a time.
                for (p, row) in panel.chunks_exact_mut(NR).enumerate() {
                    let s = (pc + p) * b.rs + j0;
                    row[..cols].copy_from_slice(&b.data[s..s + cols]);
                    row[cols..].fill(0.0);
                }
            } else {
                // Strided rows (contiguous columns when b.rs == 1): a column at a time.
                if cols < NR {
                    panel.fill(0.0);
                }
                let dst = panel.as_mut_ptr();
                for j in 0..cols {
                    let base = pc * b.rs + (j0 + j) * b.cs;
                    for p in 0..kc {
                        // SAFETY: row pc + p < pc + kc and column j0 + j < jc + nc of B
                        // (≤ `last`, asserted); element (p, j) of the panel.
                        unsafe { *dst.add(p * NR + j) = *src.add(base + p * b.rs) };
                    }
                }
            }
        }
    }

    /// A[ic.., pc..] as micro-panels of MR rows, each column by column; zeros past `mc`.
    ///
    /// # Safety
    /// AVX2 (the loops are compiled for it).
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pack_a(out: &mut [f32], a: Mat, ic: usize, mc: usize, pc: usize, kc: usize) {
        let last = (ic + mc - 1) * a.rs + (pc + kc - 1) * a.cs;
        assert!(last < a.data.len() && out.len() >= mc.div_ceil(MR) * MR * kc);
        let src = a.data.as_ptr();
        for (ir, panel) in out.chunks_exact_mut(kc * MR).enumerate() {
            let i0 = ic + ir * MR;
            let rows = MR.min(ic + mc - i0);
            if a.rs == 1 {
                // Columns of A are contiguous: a column of the micro-panel at a time.
                for (p, col) in panel.chunks_exact_mut(MR).enumerate() {
                    let s = i0 + (pc + p) * a.cs;
                    col[..rows].copy_from_slice(&a.data[s..s + rows]);
                    col[rows..].fill(0.0);
                }
            } else {
                // Strided columns (contiguous rows when a.cs == 1): a row at a time.
                if rows < MR {
                    panel.fill(0.0);
                }
                let dst = panel.as_mut_ptr();
                for i in 0..rows {
                    let base = (i0 + i) * a.rs + pc * a.cs;
                    for p in 0..kc {
                        // SAFETY: row i0 + i < ic + mc and column pc + p < pc + kc of A
                        // (≤ `last`, asserted); element (i, p) of the micro-panel.
                        unsafe { *dst.add(p * MR + i) = *src.add(base + p * a.cs) };
                    }
                }
            }
        }
    }

    /// C tile [rows ≤ MR, cols ≤ NR] at `c` (row stride `ldc`) ← (C if `accumulate`) +
    /// Σ_p a[p] ⊗ b[p], with a packed [kc][MR] and b packed [kc][NR].
    ///
    /// # Safety
    /// AVX2 + FMA; `c` valid for the tile.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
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
        assert!(a.len() >= kc * MR && b.len() >= kc * NR);
        let mut acc = [[_mm256_setzero_ps(); 2]; MR];
        let (ap, bp) = (a.as_ptr(), b.as_ptr());
        for p in 0..kc {
            // SAFETY: p < kc, within the packed panels (asserted above).
            unsafe {
                let b0 = _mm256_loadu_ps(bp.add(p * NR));
                let b1 = _mm256_loadu_ps(bp.add(p * NR + 8));
                for (i, acc) in acc.iter_mut().enumerate() {
                    let ai = _mm256_broadcast_ss(&*ap.add(p * MR + i));
                    acc[0] = _mm256_fmadd_ps(ai, b0, acc[0]);
                    acc[1] = _mm256_fmadd_ps(ai, b1, acc[1]);
                }
            }
        }
        // SAFETY: the tile (the caller's).
        unsafe { store(&acc, c, ldc, rows, cols, accumulate) }
    }

    /// A[i0 .. i0 + rows, pc .. pc + kc] read where it lies, times b packed [kc][NR], into
    /// the tile at `c` as [`kernel`] does. Rows past `rows` repeat the last one (and are not
    /// stored), so that nothing outside A is read.
    ///
    /// # Safety
    /// AVX2 + FMA; those elements of A in its slice; `c` valid for the tile.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn kernel_direct(
        kc: usize,
        a: Mat,
        i0: usize,
        pc: usize,
        b: &[f32],
        c: *mut f32,
        ldc: usize,
        rows: usize,
        cols: usize,
        accumulate: bool,
    ) {
        assert!(rows >= 1 && b.len() >= kc * NR);
        assert!((i0 + rows - 1) * a.rs + (pc + kc - 1) * a.cs < a.data.len());
        let row = |i: usize| {
            a.data
                .as_ptr()
                .wrapping_add((i0 + i.min(rows - 1)) * a.rs + pc * a.cs)
        };
        let at: [*const f32; MR] = std::array::from_fn(row);
        let mut acc = [[_mm256_setzero_ps(); 2]; MR];
        let (bp, cs) = (b.as_ptr(), a.cs);
        for p in 0..kc {
            // SAFETY: p < kc; row i's element p is A[i0 + min(i, rows − 1), pc + p], in
            // bounds (asserted above); b within its panel (asserted above).
            unsafe {
                let b0 = _mm256_loadu_ps(bp.add(p * NR));
                let b1 = _mm256_loadu_ps(bp.add(p * NR + 8));
                for (acc, at) in acc.iter_mut().zip(&at) {
                    let ai = _mm256_broadcast_ss(&*at.add(p * cs));
                    acc[0] = _mm256_fmadd_ps(ai, b0, acc[0]);
                    acc[1] = _mm256_fmadd_ps(ai, b1, acc[1]);
                }
            }
        }
        // SAFETY: the tile (the caller's).
        unsafe { store(&acc, c, ldc, rows, cols, accumulate) }
    }

    /// The tile [rows ≤ MR, cols ≤ NR] at `c` (row stride `ldc`) ← (C if `accumulate`) +
    /// `acc`.
    ///
    /// # Safety
    /// AVX2; `c` valid for the tile.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn store(
        acc: &[[__m256; 2]; MR],
        c: *mut f32,
        ldc: usize,
        rows: usize,
        cols: usize,
        accumulate: bool,
    ) {
        if rows == MR && cols == NR {
            for (i, acc) in acc.iter().enumerate() {
                // SAFETY: row i of the whole tile, 16 columns.
                unsafe {
                    let row = c.add(i * ldc);
                    let (mut v0, mut v1) = (acc[0], acc[1]);
                    if accumulate {
                        v0 = _mm256_add_ps(v0, _mm256_loadu_ps(row));
                        v1 = _mm256_add_ps(v1, _mm256_loadu_ps(row.add(8)));
                    }
                    _mm256_storeu_ps(row, v0);
                    _mm256_storeu_ps(row.add(8), v1);
                }
            }
            return;
        }
        // An edge tile: through a buffer, only its rows and columns written.
        let mut tile = [[0.0f32; NR]; MR];
        for (t, acc) in tile.iter_mut().zip(acc) {
            // SAFETY: a row of the buffer holds 16 floats.
            unsafe {
                _mm256_storeu_ps(t.as_mut_ptr(), acc[0]);
                _mm256_storeu_ps(t.as_mut_ptr().add(8), acc[1]);
            }
        }
        for (i, t) in tile.iter().enumerate().take(rows) {
            for (j, &v) in t.iter().enumerate().take(cols) {
                // SAFETY: element (i, j) of the tile, i < rows, j < cols.
                unsafe {
                    let d = c.add(i * ldc + j);
                    *d = if accumulate { v + *d } else { v };
                }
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
    fn kernel_names_are_parsed_and_unknown_or_missing_ones_named() {
        assert_eq!(parse_kernel("portable"), Ok(Kernel::Portable));
        let err = parse_kernel("avx3").unwrap_err();
        assert!(
            err.contains("ARMRL_GEMM=\"avx3\"") && err.contains("avx512, avx2, portable"),
            "{err}"
        );
        for k in Kernel::ALL {
            match parse_kernel(k.name()) {
                Ok(parsed) => assert!(parsed == k && k.available()),
                Err(e) => assert!(
                    !k.available() && e.contains("lacks its instructions"),
                    "{e}"
                ),
            }
        }
        assert!(Kernel::best().available());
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
        // Rows 2^63 apart over columns 2^62 apart: the 5 columns span 5 * 2^62, which
        // wraps to 2^62 in unchecked arithmetic and would pass.
        assert!(!disjoint(2, 1 << 63, 5, 1 << 62));
    }

    #[test]
    fn operands_must_fit_their_slices_even_where_the_products_wrap() {
        assert!(fits(12, 3, 4, 4, 1)); // 3x4 row-major
        assert!(!fits(11, 3, 4, 4, 1));
        assert!(fits(1, 1, usize::MAX, 1, usize::MAX)); // one element: strides never step
        // (2 - 1) * 2^63 + (3 - 1) * 2^63 wraps to 2^63 in unchecked arithmetic, and a
        // stride of 2^64 - 1 wraps (2 - 1) * s + 1 to 0: both refused.
        assert!(!fits(usize::MAX, 2, 1 << 63, 3, 1 << 63));
        assert!(!fits(16, 2, usize::MAX, 2, 1));
    }

    #[test]
    fn products_equal_the_naive_sum_for_every_layout_and_edge() {
        // Sizes around the tile and block edges; every combination of transposed operands
        // and destinations; with and without accumulation; one and two threads; every
        // path this CPU runs (AVX-512, AVX2, the `gemm` crate's), products of one B panel
        // (A unpacked) and of several.
        for &(m, n, k) in &[
            (1, 1, 1),
            (16, 16, 3),
            (13, 33, 7),
            (121, 47, 257),
            (12, 32, 256),
            (145, 65, 300),
            (256, 12, 256),
            (27, 256, 256),
            (300, 1, 513),
            // One B panel (A read unpacked): row edges, depth past KC.
            (145, 32, 300),
            (29, 16, 513),
        ] {
            for (ta, tb, tc) in [
                (false, false, false),
                (true, false, false),
                (false, true, false),
                (true, true, true),
                (false, false, true),
            ] {
                for (accumulate, threads, kernel) in Kernel::ALL
                    .into_iter()
                    .filter(|k| k.available())
                    .flat_map(|k| [(false, 1, k), (true, 2, k)])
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
                    product(m, n, k, (&mut c, rs, cs), accumulate, a, b, threads, kernel);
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
                                "{kernel:?} {m}x{n}x{k} ta {ta} tb {tb} tc {tc} acc \
                                 {accumulate}: ({i}, {j}) {got} vs {w}"
                            );
                        }
                    }
                }
            }
        }
    }
}
