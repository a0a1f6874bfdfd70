//! The processor's FP32 peak as this process sees it: independent fused multiply-adds on
//! registers, no memory traffic, one thread per requested core.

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

/// FLOPs one kernel call performs per iteration (2 per FMA lane).
const FLOPS_PER_ITER: f64 = (CHAINS * 8 * 2) as f64;

fn kernel(iters: u64) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        // SAFETY: the features were detected at run time.
        return unsafe { fma_kernel_avx2(iters) };
    }
    fma_kernel_portable(iters)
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
                    std::hint::black_box(kernel(std::hint::black_box(iters)))
                })
            })
            .collect();
        for h in handles {
            let _ = h.join();
        }
        let dt = t0.elapsed().as_secs_f64();
        best = best.max(FLOPS_PER_ITER * iters as f64 * threads.max(1) as f64 / dt / 1e9);
    }
    best
}
