//! The CPU's FP32 peak, measured rather than modelled: what "% of peak" in `vbpr bench` and
//! scripts/speed_table.py divides by. A model (threads × 2 FMA pipes × lanes × 2 × the clock
//! /proc/cpuinfo lists) read 101–112% on a Zen 5 VM — the listed clock is not the one the
//! cores run at, and pipe widths differ between generations — so a ratio against it said
//! nothing. Here every thread of the pool runs a loop of independent FMAs on the process's
//! kernel path at once (enough accumulators to hide the FMA latency on two pipes), and the
//! GEMM kernel's own best rate on a large square product is measured beside it: the first is
//! the ceiling no product can pass, the second what the kernel reaches when shapes are ideal.

use super::cpu_gemm::Strided;
use super::linear::par_matmul;
use crate::device::{cpu_kernels, CpuKernels};
use std::sync::OnceLock;
use std::time::Instant;

/// The measured rates of this process's kernel path on its thread pool.
#[derive(Clone, Copy, Debug)]
pub struct MeasuredPeak {
    /// Every pool thread running independent FMAs at once: GFLOP/s (2 per multiply-add).
    pub fma_gflops: f64,
    /// The GEMM kernel (`par_matmul`) on a `GEMM_SIDE`² product, best of a few: GFLOP/s.
    pub gemm_gflops: f64,
    pub threads: usize,
    pub kernels: CpuKernels,
}

/// The square product's side: large enough that packing and the threads' split cost little.
pub const GEMM_SIDE: usize = 1024;

/// Measured once per process (~0.5 s), on the first call.
pub fn measured_peak() -> MeasuredPeak {
    static PEAK: OnceLock<MeasuredPeak> = OnceLock::new();
    *PEAK.get_or_init(measure)
}

fn measure() -> MeasuredPeak {
    let kernels = cpu_kernels();
    let threads = rayon::current_num_threads();
    // Calibrate the iteration count so one timed run takes ~0.1 s per thread, then keep the best
    // of three runs (the first may meet a core still clocking up).
    let probe = 1u64 << 16;
    let t = Instant::now();
    std::hint::black_box(fma_loop(kernels, probe));
    let per_iter = t.elapsed().as_secs_f64().max(1e-9) / probe as f64;
    let iters = ((0.1 / per_iter) as u64).clamp(probe, 1 << 32);
    let mut fma_gflops: f64 = 0.0;
    for _ in 0..3 {
        let t = Instant::now();
        let sums: Vec<f32> = rayon::broadcast(|_| fma_loop(kernels, iters));
        let secs = t.elapsed().as_secs_f64();
        std::hint::black_box(sums);
        let flops = threads as f64 * iters as f64 * flops_per_iter(kernels);
        fma_gflops = fma_gflops.max(flops / secs / 1e9);
    }
    MeasuredPeak {
        fma_gflops,
        gemm_gflops: gemm_rate(GEMM_SIDE, 4),
        threads,
        kernels,
    }
}

/// The best GFLOP/s of `repeats` products of two `side`² matrices through `par_matmul`.
pub fn gemm_rate(side: usize, repeats: usize) -> f64 {
    let a: Vec<f32> = (0..side * side).map(|i| ((i % 97) as f32) * 1e-3).collect();
    let b: Vec<f32> = (0..side * side).map(|i| ((i % 89) as f32) * 1e-3).collect();
    let flops = 2.0 * (side * side * side) as f64;
    let mut best: f64 = 0.0;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let c = par_matmul(
            Strided::matrix(&a, side, side, false),
            &b,
            side,
            side,
            side,
            side,
        );
        let secs = t.elapsed().as_secs_f64();
        std::hint::black_box(c);
        best = best.max(flops / secs / 1e9);
    }
    best
}

/// FLOPs one iteration of `fma_loop` does on `path`.
fn flops_per_iter(path: CpuKernels) -> f64 {
    match path {
        #[cfg(target_arch = "x86_64")]
        CpuKernels::Avx512 => (AVX512_ACCUMULATORS * 16 * 2) as f64,
        #[cfg(target_arch = "x86_64")]
        CpuKernels::Avx2 => (AVX2_ACCUMULATORS * 8 * 2) as f64,
        _ => (PORTABLE_LANES * 2) as f64,
    }
}

#[cfg(target_arch = "x86_64")]
const AVX512_ACCUMULATORS: usize = 16;
#[cfg(target_arch = "x86_64")]
const AVX2_ACCUMULATORS: usize = 12;
const PORTABLE_LANES: usize = 32;

/// `iters` rounds of independent multiply-adds on `path`'s widest registers; returns a sum of
/// the accumulators so the work cannot be dropped.
fn fma_loop(path: CpuKernels, iters: u64) -> f32 {
    match path {
        // SAFETY: the path is only chosen when the CPU has its features (`CpuKernels::available`).
        #[cfg(target_arch = "x86_64")]
        CpuKernels::Avx512 => unsafe { x86::fma_avx512(iters) },
        #[cfg(target_arch = "x86_64")]
        CpuKernels::Avx2 => unsafe { x86::fma_avx2(iters) },
        _ => portable_loop(iters),
    }
}

/// The portable path's kernels multiply and add separately at the baseline (SSE2 has no FMA):
/// the same here, 32 lanes of a·m + c the compiler vectorises.
fn portable_loop(iters: u64) -> f32 {
    let mut acc = [1.0f32; PORTABLE_LANES];
    let (m, c) = (
        std::hint::black_box(0.999_999f32),
        std::hint::black_box(1e-7f32),
    );
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = *a * m + c;
        }
    }
    acc.iter().sum()
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{AVX2_ACCUMULATORS, AVX512_ACCUMULATORS};
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn fma_avx512(iters: u64) -> f32 {
        let m = _mm512_set1_ps(std::hint::black_box(0.999_999));
        let c = _mm512_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm512_set1_ps(1.0); AVX512_ACCUMULATORS];
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm512_fmadd_ps(*a, m, c);
            }
        }
        acc.iter().map(|&a| _mm512_reduce_add_ps(a)).sum()
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn fma_avx2(iters: u64) -> f32 {
        let m = _mm256_set1_ps(std::hint::black_box(0.999_999));
        let c = _mm256_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm256_set1_ps(1.0); AVX2_ACCUMULATORS];
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm256_fmadd_ps(*a, m, c);
            }
        }
        let mut lanes = [0.0f32; 8];
        let mut total = 0.0;
        for a in acc {
            _mm256_storeu_ps(lanes.as_mut_ptr(), a);
            total += lanes.iter().sum::<f32>();
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_path_runs_its_loop_to_the_values_it_should() {
        // 3 rounds of a·0.999999 + 1e-7 from 1: the sums the loops return are their
        // accumulators' values (so the loops did the work), the same on every path.
        let one = {
            let mut a = 1.0f32;
            for _ in 0..3 {
                a = a * 0.999_999 + 1e-7;
            }
            a
        };
        for path in CpuKernels::supported() {
            let lanes = flops_per_iter(path) / 2.0;
            let sum = fma_loop(path, 3);
            assert!(
                (sum - one * lanes as f32).abs() < 1e-3,
                "{}: {sum} vs {}",
                path.name(),
                one * lanes as f32
            );
        }
    }
}
