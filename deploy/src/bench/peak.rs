//! The processor's FP32 peak as this process sees it: independent fused multiply-adds on
//! registers at the vector width the learner's GEMM path uses (AVX-512 where present, unless
//! `ARMRL_GEMM` holds it to AVX2), no memory traffic, one thread per requested core.

use std::time::Instant;

/// Independent accumulator chains: enough to cover the FMA latency × throughput of current
/// x86 and ARM cores.
const CHAINS: usize = 12;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_kernel_avx2(iters: u64) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm256_set1_ps(0.999_99);
    let b = _mm256_set1_ps(1.0e-6);
    let mut acc = [_mm256_set1_ps(1.0); CHAINS];
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut s = _mm256_setzero_ps();
    for x in acc {
        s = _mm256_add_ps(s, x);
    }
    let mut out = [0.0f32; 8];
    // SAFETY: `out` holds 8 floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
    out.iter().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_kernel_avx512(iters: u64) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm512_set1_ps(0.999_99);
    let b = _mm512_set1_ps(1.0e-6);
    let mut acc = [_mm512_set1_ps(1.0); CHAINS];
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    let mut s = _mm512_setzero_ps();
    for x in acc {
        s = _mm512_add_ps(s, x);
    }
    _mm512_reduce_add_ps(s)
}

fn fma_kernel_portable(iters: u64) -> f32 {
    let mut acc = [[1.0f32; 8]; CHAINS];
    for _ in 0..iters {
        for lane in acc.iter_mut() {
            for x in lane.iter_mut() {
                *x = x.mul_add(0.999_99, 1.0e-6);
            }
        }
    }
    acc.iter().flatten().sum()
}

/// The vector width of the learner's GEMM path (`armrl_policy::gemm::kernel`, which
/// `ARMRL_GEMM` may hold below the CPU's widest): AVX-512 for its AVX-512 kernel, AVX2 for
/// its AVX2 kernel and for the `gemm` crate (whose AVX-512 kernels this build leaves off),
/// else scalar.
#[derive(Clone, Copy, PartialEq)]
enum Simd {
    Avx512,
    Avx2,
    Scalar,
}

fn simd() -> Simd {
    use armrl_policy::gemm::{Kernel, kernel};
    match kernel() {
        Kernel::Avx512 => Simd::Avx512,
        _ if Kernel::Avx2.available() => Simd::Avx2,
        _ => Simd::Scalar,
    }
}

/// The FMA loop at the GEMM path's width, and its FP32 lanes.
fn kernel(iters: u64) -> (f32, usize) {
    #[cfg(target_arch = "x86_64")]
    match simd() {
        // SAFETY: `simd` names a width only where the CPU has it.
        Simd::Avx512 => return (unsafe { fma_kernel_avx512(iters) }, 16),
        // SAFETY: as above.
        Simd::Avx2 => return (unsafe { fma_kernel_avx2(iters) }, 8),
        Simd::Scalar => {}
    }
    (fma_kernel_portable(iters), 8)
}

/// The vector width the peak is measured with (the one the GEMM path uses).
pub fn simd_name() -> &'static str {
    match simd() {
        Simd::Avx512 => "AVX-512",
        Simd::Avx2 => "AVX2",
        Simd::Scalar => "scalar",
    }
}

/// Measured FP32 peak of `threads` cores, GFLOP/s (best of a few short runs).
pub fn fp32_peak_gflops(threads: usize) -> f64 {
    let iters = 20_000_000u64;
    let mut best = 0.0f64;
    for _ in 0..3 {
        let t0 = Instant::now();
        let handles: Vec<_> = (0..threads.max(1))
            .map(|_| {
                std::thread::spawn(move || {
                    std::hint::black_box(kernel(std::hint::black_box(iters))).1
                })
            })
            .collect();
        let lanes = handles
            .into_iter()
            .map(|h| h.join().unwrap_or(8))
            .max()
            .unwrap_or(8);
        let dt = t0.elapsed().as_secs_f64();
        // 2 FLOPs per FMA lane, CHAINS FMAs per iteration.
        let flops = (CHAINS * lanes * 2) as f64 * iters as f64 * threads.max(1) as f64;
        best = best.max(flops / dt / 1e9);
    }
    best
}
