//! One register-blocked matrix kernel for the CPU paths: C += A·B (or C = A·B into an
//! uninitialised buffer, `gemm_into`, which saves zeroing it first) where C and B are row-major
//! with contiguous columns and A is any strided view — so convolutions read their input in
//! place (no im2col) and transposes are free on the A side.
//!
//! The kernel path is chosen once per process (`device::cpu_kernels`, `$VBPR_CPU_KERNELS`):
//! - **avx512**: vbpr's own kernel, an R×48 tile of C in registers (R ≤ 8 rows, three zmm per
//!   row); per k, three loads of B and R broadcasts of A feed 3R FMAs; tails masked. Kept
//!   because whole updates are faster with it than with the crate's AVX-512 kernels (the
//!   second table below).
//! - **avx2**: the `gemm` crate's AVX2+FMA microkernels and driver, called by name (through
//!   `gemm-common`) so that a forced `avx2` runs the same kernel on an AVX-512 CPU, where the
//!   crate's own dispatch would pick its AVX-512 kernels.
//! - **neon**: the `gemm` crate with its runtime dispatch (NEON on aarch64; that library tests
//!   its NEON kernels — nothing here runs ARM).
//! - **portable**: the tile loops in plain Rust (vectorised at the target's baseline, SSE2).
//!
//! Both libraries take arbitrary strides, so A (a conv layer's input rows) is read in place on
//! every path. K is blocked (`KC`) on the hand-written paths so that the B block a tile row
//! streams stays in L2 while every row tile of C reuses it.
//!
//! Why these choices: at vbpr's shapes the crate's AVX2 microkernels beat a hand-written AVX2
//! kernel 1.3–2.1× (register pressure spilled an accumulator), and on AVX-512 this kernel wins
//! whole updates though the crate wins some Linear products alone; the measurements are in
//! `curves/bench/gemm/README.md`.

use crate::device::{cpu_kernels, CpuKernels};

/// A strided read-only matrix view: element (i, k) is `data[i·rs + k·cs]`.
#[derive(Clone, Copy)]
pub struct Strided<'a> {
    pub data: &'a [f32],
    pub rs: usize,
    pub cs: usize,
}

impl<'a> Strided<'a> {
    /// A (rows × cols) matrix stored row-major in `data`, or — `transposed` — the transpose of
    /// a row-major (cols × rows) one, read in place.
    pub fn matrix(data: &'a [f32], rows: usize, cols: usize, transposed: bool) -> Self {
        if transposed {
            Strided {
                data,
                rs: 1,
                cs: rows,
            }
        } else {
            Strided {
                data,
                rs: cols,
                cs: 1,
            }
        }
    }

    #[inline(always)]
    fn at(&self, i: usize, k: usize) -> f32 {
        self.data[i * self.rs + k * self.cs]
    }
    pub fn check(&self, rows: usize, cols: usize) {
        if rows > 0 && cols > 0 {
            assert!(
                (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len(),
                "strided view out of bounds"
            );
        }
    }
}

const TILE_ROWS: usize = 8;
/// Columns per panel: three AVX-512 vectors, six AVX2 ones.
pub const PANEL: usize = 48;
const KC: usize = 384;
/// See `pack_a` in `gemm_raw`: 512 floats, 2 KB.
const UNPACKED_A_STRIDE: usize = 512;

/// FLOPs (2 per multiply-add) of every product this process ran through these kernels: one
/// uncontended counter per thread, summed on demand (a shared atomic would bounce between cores
/// on each of the ~10⁵ small products of a conv-stack pass).
pub fn flops_counted() -> u64 {
    FLOP_COUNTERS
        .lock()
        .map(|v| v.iter().map(|c| c.load(Ordering::Relaxed)).sum())
        .unwrap_or(0)
}

use std::sync::atomic::{AtomicU64, Ordering};
static FLOP_COUNTERS: std::sync::Mutex<Vec<std::sync::Arc<AtomicU64>>> =
    std::sync::Mutex::new(Vec::new());

pub(crate) fn count_flops(rows: usize, n: usize, k: usize) {
    thread_local! {
        static MINE: std::sync::Arc<AtomicU64> = {
            let c = std::sync::Arc::new(AtomicU64::new(0));
            if let Ok(mut all) = FLOP_COUNTERS.lock() {
                all.push(c.clone());
            }
            c
        };
    }
    let add = 2 * (rows * n * k) as u64;
    // Only this thread writes its counter: a plain load + store, no locked instruction.
    MINE.with(|c| c.store(c.load(Ordering::Relaxed) + add, Ordering::Relaxed));
}

/// C[0..rows, 0..n] (row stride `ldc`) += A · B, with A (rows × k) strided and B (k × n)
/// row-major with row stride `ldb`. Single-threaded: callers split rows or columns.
#[allow(clippy::too_many_arguments)]
pub fn gemm_acc(
    c: &mut [f32],
    ldc: usize,
    a: Strided,
    b: &[f32],
    ldb: usize,
    rows: usize,
    n: usize,
    k: usize,
) {
    gemm_acc_on(cpu_kernels(), c, ldc, a, b, ldb, rows, n, k)
}

/// C[0..rows, 0..n] (row stride `ldc`) = A · B, every element of that block written (zeros when
/// k = 0) and none read, so C may be uninitialised; elements outside the block are left as
/// they are. The products are summed in the same order as `gemm_acc` on a zeroed C.
#[allow(clippy::too_many_arguments)]
pub fn gemm_into(
    c: &mut [std::mem::MaybeUninit<f32>],
    ldc: usize,
    a: Strided,
    b: &[f32],
    ldb: usize,
    rows: usize,
    n: usize,
    k: usize,
) {
    gemm_into_on(cpu_kernels(), c, ldc, a, b, ldb, rows, n, k)
}

/// `gemm_into` on a given kernel path.
#[allow(clippy::too_many_arguments)]
pub fn gemm_into_on(
    path: CpuKernels,
    c: &mut [std::mem::MaybeUninit<f32>],
    ldc: usize,
    a: Strided,
    b: &[f32],
    ldb: usize,
    rows: usize,
    n: usize,
    k: usize,
) {
    if rows == 0 || n == 0 {
        return;
    }
    assert!((rows - 1) * ldc + n <= c.len(), "C out of bounds");
    if k == 0 {
        for r in 0..rows {
            for x in &mut c[r * ldc..][..n] {
                x.write(0.0);
            }
        }
        return;
    }
    // SAFETY: the pointer covers `c.len()` elements (checked above against the block), and in
    // overwrite mode the kernel writes every element of the block before reading any.
    unsafe {
        gemm_raw(
            path,
            c.as_mut_ptr().cast::<f32>(),
            c.len(),
            ldc,
            a,
            b,
            ldb,
            rows,
            n,
            k,
            true,
        )
    }
}

/// `gemm_acc` on a given kernel path (one the CPU has: see `CpuKernels::supported`).
///
/// Goto-style blocking over k (`KC`), with packing where it pays: A's rows are packed tile by
/// tile (8 rows interleaved, one cache line per step) when more than one 48-column panel will
/// reuse them and its rows or columns are far apart (more than `UNPACKED_A_STRIDE`), and a
/// block of B is packed contiguously when several row tiles will reuse it and its rows are far
/// apart (a Linear weight's rows are 4 KB apart: unpacked, every step would cost a TLB miss and
/// 4K aliasing). Otherwise the microkernel reads the operands in place.
#[allow(clippy::too_many_arguments)]
pub fn gemm_acc_on(
    path: CpuKernels,
    c: &mut [f32],
    ldc: usize,
    a: Strided,
    b: &[f32],
    ldb: usize,
    rows: usize,
    n: usize,
    k: usize,
) {
    // SAFETY: the pointer covers `c.len()` initialised elements.
    unsafe {
        gemm_raw(
            path,
            c.as_mut_ptr(),
            c.len(),
            ldc,
            a,
            b,
            ldb,
            rows,
            n,
            k,
            false,
        )
    }
}

/// The same product through the `gemm` crate (arbitrary strides, so A is still read in place):
/// on `Avx2` its AVX2+FMA microkernels, named explicitly so that the path is the same on a CPU
/// that also has AVX-512 (the crate's own dispatch would pick its AVX-512 ones there); on any
/// other path the crate's runtime dispatch (NEON on aarch64).
///
/// # Safety
/// `c` must be valid for reads (unless `overwrite`) and writes of the `rows × n` block at
/// stride `ldc`; A and B are checked by the caller.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_library(
    path: CpuKernels,
    c: *mut f32,
    ldc: usize,
    a: Strided,
    b: Strided,
    rows: usize,
    n: usize,
    k: usize,
    overwrite: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if path == CpuKernels::Avx2 {
        // The crate's AVX2 entry point, as its `gemm` would call it for a row-major C: the
        // problem transposed (Cᵀ = Bᵀ·Aᵀ, C column-major for its column-major microkernel).
        use gemm_f32::microkernel::fma::f32 as ukr;
        let simd = gemm_common::simd::V3::try_new().expect("AVX2+FMA detected by the caller");
        gemm_common::gemm::gemm_basic_generic::<
            _,
            f32,
            8,
            { ukr::MR_DIV_N * 8 },
            { ukr::NR },
            { ukr::MR_DIV_N },
            { ukr::H_M },
            { ukr::H_N },
        >(
            simd,
            n,
            rows,
            k,
            c,
            ldc as isize,
            1,
            !overwrite,
            b.data.as_ptr(),
            b.rs as isize,
            b.cs as isize,
            a.data.as_ptr(),
            a.rs as isize,
            a.cs as isize,
            1.0f32,
            1.0f32,
            false,
            false,
            false,
            |x, y, z| x * y + z,
            &ukr::UKR,
            &ukr::H_UKR,
            false,
            gemm::Parallelism::None,
        );
        return;
    }
    let _ = path;
    // dst = alpha·dst + beta·lhs·rhs; alpha is ignored when dst is not read.
    gemm::gemm(
        rows,
        n,
        k,
        c,
        1,
        ldc as isize,
        !overwrite,
        a.data.as_ptr(),
        a.cs as isize,
        a.rs as isize,
        b.data.as_ptr(),
        b.cs as isize,
        b.rs as isize,
        1.0f32,
        1.0f32,
        false,
        false,
        false,
        gemm::Parallelism::None,
    )
}

/// C (rows × n, row-major, fresh) = A·B with B read at any strides, on the library paths
/// (AVX2, NEON: the `gemm` crate takes both operands strided); None on the others, whose
/// kernels read B row by row. A Linear layer's dx = dy·Wᵀ then reads W in place instead of two
/// transposes. Threads split C by row blocks (each element computed by one thread, one order).
pub fn matmul_strided_b(
    a: Strided,
    b: Strided,
    rows: usize,
    n: usize,
    k: usize,
) -> Option<Vec<f32>> {
    use rayon::prelude::*;
    let path = cpu_kernels();
    if !path.library() {
        return None;
    }
    if rows == 0 || n == 0 {
        return Some(Vec::new());
    }
    a.check(rows, k);
    b.check(k, n);
    let mut c = vec![0f32; rows * n];
    if k == 0 {
        return Some(c);
    }
    let threads = rayon::current_num_threads();
    let per = if rows * n * k < 1 << 18 || threads == 1 {
        rows
    } else {
        rows.div_ceil(threads).max(8).next_multiple_of(8)
    };
    c.par_chunks_mut(per * n)
        .enumerate()
        .for_each(|(t, block)| {
            let r = block.len() / n;
            let view = Strided {
                data: &a.data[t * per * a.rs..],
                ..a
            };
            count_flops(r, n, k);
            // SAFETY: `block` is r × n, written at stride n; A's and B's views were checked.
            unsafe { gemm_library(path, block.as_mut_ptr(), n, view, b, r, n, k, true) };
        });
    Some(c)
}

/// `gemm_acc` through the `gemm` crate (for the kernel bench and its test).
#[allow(clippy::too_many_arguments)]
pub fn gemm_acc_library(
    c: &mut [f32],
    ldc: usize,
    a: Strided,
    b: &[f32],
    ldb: usize,
    rows: usize,
    n: usize,
    k: usize,
) {
    if rows == 0 || n == 0 || k == 0 {
        return;
    }
    check_operands(a, b, ldb, c.len(), ldc, rows, n, k);
    // SAFETY: bounds checked above; the crate's own dispatch (a path every CPU has).
    unsafe {
        gemm_library(
            CpuKernels::Portable,
            c.as_mut_ptr(),
            ldc,
            a,
            Strided {
                data: b,
                rs: ldb,
                cs: 1,
            },
            rows,
            n,
            k,
            false,
        )
    }
}

/// Panic unless A (rows × k), B (k × n at row stride `ldb`) and C (rows × n at row stride
/// `ldc`, `c_len` elements) hold the product's operands (rows, n, k ≥ 1).
#[allow(clippy::too_many_arguments)]
fn check_operands(
    a: Strided,
    b: &[f32],
    ldb: usize,
    c_len: usize,
    ldc: usize,
    rows: usize,
    n: usize,
    k: usize,
) {
    a.check(rows, k);
    assert!((k - 1) * ldb + n <= b.len(), "B out of bounds");
    assert!((rows - 1) * ldc + n <= c_len, "C out of bounds");
}

/// The blocked kernel on C at `c` (`c_len` elements). With `overwrite`, the first k-block
/// stores its sums instead of adding them to C (so C's block need not be initialised).
///
/// # Safety
/// `c` must be valid for reads and writes of `c_len` f32s; without `overwrite` they must be
/// initialised.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_raw(
    path: CpuKernels,
    c: *mut f32,
    c_len: usize,
    ldc: usize,
    a: Strided,
    b: &[f32],
    ldb: usize,
    rows: usize,
    n: usize,
    k: usize,
    overwrite: bool,
) {
    if rows == 0 || n == 0 || k == 0 {
        return;
    }
    check_operands(a, b, ldb, c_len, ldc, rows, n, k);
    assert!(
        path.available(),
        "kernel path {} on a CPU without it",
        path.name()
    );
    count_flops(rows, n, k);
    if path.library() {
        let b = Strided {
            data: b,
            rs: ldb,
            cs: 1,
        };
        gemm_library(path, c, ldc, a, b, rows, n, k, overwrite);
        return;
    }
    let tiles = rows.div_ceil(TILE_ROWS);
    // A's tiles are packed when several panels reuse them, unless A is small-strided (rows or
    // columns at most `UNPACKED_A_STRIDE` apart: the state nets' 17–256 features), where the
    // kernel's strided reads stay in cache and packing would only add a copy.
    let small_strided = a.rs.min(a.cs) == 1 && a.rs.max(a.cs) <= UNPACKED_A_STRIDE;
    let pack_a = n > PANEL && !small_strided;
    let pack_b = tiles > 1 && ldb > 2 * PANEL;
    PACK.with(|cell| {
        let mut pack = cell.borrow_mut();
        let (apack, bpack) = &mut *pack;
        let kc_max = KC.min(k);
        if pack_a {
            apack.resize(tiles * TILE_ROWS * kc_max, 0.0);
        }
        if pack_b {
            bpack.resize(kc_max * PANEL, 0.0);
        }
        for k0 in (0..k).step_by(KC) {
            let kc = KC.min(k - k0);
            if pack_a {
                // Tile t, step q, row r at apack[(t·kc + q)·8 + r]; rows past the end are 0.
                for t in 0..tiles {
                    let block = &mut apack[t * kc * TILE_ROWS..][..kc * TILE_ROWS];
                    let i0 = t * TILE_ROWS;
                    let full = i0 + TILE_ROWS <= rows;
                    if full && a.rs == 1 {
                        // A transposed in memory: a tile's 8 values of one step are contiguous.
                        for q in 0..kc {
                            let src = &a.data[i0 + (k0 + q) * a.cs..][..TILE_ROWS];
                            block[q * TILE_ROWS..][..TILE_ROWS].copy_from_slice(src);
                        }
                    } else if full && a.cs == 1 {
                        // Row-major A: the 8 rows in lockstep, writing the block in order.
                        let src: [&[f32]; TILE_ROWS] =
                            std::array::from_fn(|r| &a.data[(i0 + r) * a.rs + k0..][..kc]);
                        for (q, dst) in block.chunks_exact_mut(TILE_ROWS).enumerate() {
                            for (d, row) in dst.iter_mut().zip(&src) {
                                *d = row[q];
                            }
                        }
                    } else {
                        for r in 0..TILE_ROWS {
                            let i = i0 + r;
                            for q in 0..kc {
                                block[q * TILE_ROWS + r] =
                                    if i < rows { a.at(i, k0 + q) } else { 0.0 };
                            }
                        }
                    }
                }
            }
            for j0 in (0..n).step_by(PANEL) {
                let nc = PANEL.min(n - j0);
                if pack_b {
                    if path == CpuKernels::Avx512 && nc == PANEL {
                        #[cfg(target_arch = "x86_64")]
                        // SAFETY: AVX-512F was detected (asserted above); rows k0..k0+kc of B
                        // hold 48 floats from column j0 (nc == 48, bounds asserted above), and
                        // bpack holds kc × 48 floats.
                        unsafe {
                            avx512::pack_panel(
                                &mut bpack[..kc * PANEL],
                                &b[k0 * ldb + j0..],
                                ldb,
                                kc,
                            )
                        }
                    } else {
                        for q in 0..kc {
                            let src = &b[(k0 + q) * ldb + j0..][..nc];
                            let dst = &mut bpack[q * PANEL..][..PANEL];
                            dst[..nc].copy_from_slice(src);
                            dst[nc..].fill(0.0);
                        }
                    }
                }
                let (bdata, bstride): (&[f32], usize) = if pack_b {
                    (&bpack[..kc * PANEL], PANEL)
                } else {
                    (&b[k0 * ldb + j0..], ldb)
                };
                for t in 0..tiles {
                    let i0 = t * TILE_ROWS;
                    let a_view = if pack_a {
                        Strided {
                            data: &apack[t * kc * TILE_ROWS..][..kc * TILE_ROWS],
                            rs: 1,
                            cs: TILE_ROWS,
                        }
                    } else {
                        Strided {
                            data: &a.data[i0 * a.rs + k0 * a.cs..],
                            ..a
                        }
                    };
                    let args = Tile {
                        c: c.add(i0 * ldc + j0),
                        ldc,
                        overwrite: overwrite && k0 == 0,
                        a: a_view,
                        b: bdata,
                        ldb: bstride,
                        rows: TILE_ROWS.min(rows - i0),
                        n: nc,
                        k: kc,
                    };
                    // SAFETY: the path's features were detected at run time (asserted
                    // above); a tile reads A at (r·rs + q·cs) and B at (q·ldb + j) for
                    // r < rows, q < k, j < n, all inside the views (asserted above or packed
                    // to these sizes), and writes `rows × n` of `c` at stride `ldc` (inside
                    // `c_len`, asserted).
                    unsafe {
                        match path {
                            #[cfg(target_arch = "x86_64")]
                            CpuKernels::Avx512 => avx512::tile(args),
                            _ => tile_portable(args),
                        }
                    }
                }
            }
        }
    });
}

thread_local! {
    /// Per-thread packing buffers (A tiles, one B panel), reused across calls.
    static PACK: std::cell::RefCell<(Vec<f32>, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// One tile: C[0..rows, 0..n] += A[0..rows, 0..k] · B[0..k, 0..n] (or `=` with `overwrite`),
/// rows ≤ 8, n ≤ 48; C at `c` with row stride `ldc` (checked by the caller).
#[derive(Clone, Copy)]
struct Tile<'b> {
    c: *mut f32,
    ldc: usize,
    overwrite: bool,
    a: Strided<'b>,
    b: &'b [f32],
    ldb: usize,
    rows: usize,
    n: usize,
    k: usize,
}

/// # Safety
/// `t.c` must be valid for `t.rows` rows of `t.n` elements at stride `t.ldc` (initialised
/// unless `t.overwrite`).
unsafe fn tile_portable(t: Tile) {
    let mut acc = [[0f32; PANEL]; TILE_ROWS];
    for q in 0..t.k {
        let brow = &t.b[q * t.ldb..][..t.n];
        for (r, acc_r) in acc.iter_mut().enumerate().take(t.rows) {
            let av = t.a.at(r, q);
            for (x, &bv) in acc_r.iter_mut().zip(brow) {
                *x += av * bv;
            }
        }
    }
    for (r, acc_r) in acc.iter().enumerate().take(t.rows) {
        for (j, x) in acc_r.iter().enumerate().take(t.n) {
            let c = t.c.add(r * t.ldc + j);
            if t.overwrite {
                c.write(*x);
            } else {
                *c += x;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
// The accumulator arrays are indexed in step with pointer offsets (row r of A, of C).
#[allow(clippy::needless_range_loop)]
mod avx512 {
    use super::{Tile, PANEL, TILE_ROWS};
    use std::arch::x86_64::*;

    #[inline(always)]
    fn mask(n: usize) -> __mmask16 {
        if n >= 16 {
            0xFFFF
        } else {
            ((1u32 << n) - 1) as __mmask16
        }
    }

    /// Copy `kc` rows of a full panel (48 floats), `ldb` apart in `src`, contiguously into
    /// `dst` — three vector loads and stores per row instead of a `memcpy` call per row.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn pack_panel(dst: &mut [f32], src: &[f32], ldb: usize, kc: usize) {
        debug_assert!(dst.len() >= kc * PANEL && (kc == 0 || src.len() >= (kc - 1) * ldb + PANEL));
        let (d, s) = (dst.as_mut_ptr(), src.as_ptr());
        for q in 0..kc {
            let row = s.add(q * ldb);
            for v in 0..PANEL / 16 {
                _mm512_storeu_ps(d.add(q * PANEL + 16 * v), _mm512_loadu_ps(row.add(16 * v)));
            }
        }
    }

    /// See `Tile`: R rows × V vectors of accumulators (up to 24 zmm), per step V loads of B
    /// and R broadcasts of A.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn tile(t: Tile) {
        match t.n.div_ceil(16) {
            3 => tile_v::<3>(t),
            2 => tile_v::<2>(t),
            _ => tile_v::<1>(t),
        }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tile_v<const V: usize>(t: Tile) {
        match t.rows {
            8 => tile_rv::<8, V>(t),
            7 => tile_rv::<7, V>(t),
            6 => tile_rv::<6, V>(t),
            5 => tile_rv::<5, V>(t),
            4 => tile_rv::<4, V>(t),
            3 => tile_rv::<3, V>(t),
            2 => tile_rv::<2, V>(t),
            _ => tile_rv::<1, V>(t),
        }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tile_rv<const R: usize, const V: usize>(t: Tile) {
        debug_assert!(R <= TILE_ROWS && t.rows == R && V * 16 >= t.n && V <= 3);
        let masks: [__mmask16; V] = std::array::from_fn(|v| mask(t.n.saturating_sub(16 * v)));
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        let a = t.a.data.as_ptr();
        let (ars, acs) = (t.a.rs, t.a.cs);
        let mut bp = t.b.as_ptr();
        for q in 0..t.k {
            let mut bv = [_mm512_setzero_ps(); V];
            for v in 0..V {
                bv[v] = _mm512_maskz_loadu_ps(masks[v], bp.add(16 * v));
            }
            let aq = a.add(q * acs);
            for r in 0..R {
                let av = _mm512_set1_ps(*aq.add(r * ars));
                for v in 0..V {
                    acc[r][v] = _mm512_fmadd_ps(av, bv[v], acc[r][v]);
                }
            }
            bp = bp.add(t.ldb);
        }
        let c = t.c;
        for r in 0..R {
            let cp = c.add(r * t.ldc);
            for v in 0..V {
                let p = cp.add(16 * v);
                if t.overwrite {
                    _mm512_mask_storeu_ps(p, masks[v], acc[r][v]);
                } else {
                    let old = _mm512_maskz_loadu_ps(masks[v], p);
                    _mm512_mask_storeu_ps(p, masks[v], _mm512_add_ps(old, acc[r][v]));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn check(rows: usize, n: usize, k: usize, transposed_a: bool) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64((rows * 1000 + n * 10 + k) as u64);
        let a: Vec<f32> = (0..rows * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let ldb = n + 3;
        let b: Vec<f32> = (0..k * ldb).map(|_| rng.random_range(-1.0..1.0)).collect();
        let ldc = n + 5;
        let c0: Vec<f32> = (0..rows * ldc)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let view = Strided::matrix(&a, rows, k, transposed_a);
        for path in CpuKernels::supported() {
            let mut c = c0.clone();
            gemm_acc_on(path, &mut c, ldc, view, &b, ldb, rows, n, k);
            for i in 0..rows {
                for j in 0..ldc {
                    let want = if j < n {
                        c0[i * ldc + j] as f64
                            + (0..k)
                                .map(|q| view.at(i, q) as f64 * b[q * ldb + j] as f64)
                                .sum::<f64>()
                    } else {
                        c0[i * ldc + j] as f64
                    };
                    let got = c[i * ldc + j] as f64;
                    assert!(
                        (got - want).abs() < 1e-3 * (1.0 + want.abs()),
                        "{} ({i},{j}) {got} vs {want}",
                        path.name()
                    );
                }
            }
        }
        let mut c = c0.clone();
        gemm_acc_library(&mut c, ldc, view, &b, ldb, rows, n, k);
        for i in 0..rows {
            for j in 0..n {
                let want = c0[i * ldc + j] as f64
                    + (0..k)
                        .map(|q| view.at(i, q) as f64 * b[q * ldb + j] as f64)
                        .sum::<f64>();
                let got = c[i * ldc + j] as f64;
                assert!((got - want).abs() < 1e-3 * (1.0 + want.abs()), "gemm crate");
            }
        }
    }

    /// C = A·B into a buffer of garbage (NaN) equals C += A·B on zeros, bit for bit (zeros up to
    /// sign), on both kernels, k spanning several blocks; columns past n and the stride gap
    /// keep their garbage.
    #[test]
    fn gemm_into_overwrites_uninitialised_c_like_accumulating_on_zeros() {
        for &(rows, n, k) in &[(1, 1, 1), (9, 33, 400), (13, 50, 777), (16, 96, 0)] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64((rows * 7 + n + k) as u64);
            let a: Vec<f32> = (0..rows * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let ldc = n + 3;
            let view = Strided {
                data: &a,
                rs: k,
                cs: 1,
            };
            for path in CpuKernels::supported() {
                let mut zeroed = vec![0f32; rows * ldc];
                gemm_acc_on(path, &mut zeroed, ldc, view, &b, n, rows, n, k);
                let mut garbage = vec![std::mem::MaybeUninit::new(f32::NAN); rows * ldc];
                if k == 0 {
                    gemm_into_on(path, &mut garbage, ldc, view, &b, n, rows, n, k);
                } else {
                    // SAFETY: `garbage` holds rows · ldc elements.
                    unsafe {
                        gemm_raw(
                            path,
                            garbage.as_mut_ptr().cast(),
                            garbage.len(),
                            ldc,
                            view,
                            &b,
                            n,
                            rows,
                            n,
                            k,
                            true,
                        )
                    }
                }
                for i in 0..rows {
                    for j in 0..ldc {
                        // SAFETY: initialised as NaN above.
                        let got = unsafe { garbage[i * ldc + j].assume_init() };
                        if j < n {
                            let want = zeroed[i * ldc + j];
                            assert!(
                                got.to_bits() == want.to_bits() || (got == 0.0 && want == 0.0),
                                "{} ({i},{j}) {got} vs {want}",
                                path.name()
                            );
                        } else {
                            assert!(got.is_nan(), "column {j} past n was written");
                        }
                    }
                }
            }
        }
    }

    /// A·Bᵀ with B read transposed in place (a Linear layer's dx = dy·Wᵀ) against float64, at
    /// shapes that split across threads and that do not; None exactly on vbpr's own kernels.
    #[test]
    fn strided_b_product_matches_a_float64_reference() {
        for &(rows, n, k) in &[(1, 1, 1), (7, 5, 3), (256, 256, 256), (300, 17, 64)] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64((rows + n * 3 + k * 7) as u64);
            let a: Vec<f32> = (0..rows * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            // W is n × k row-major; B = Wᵀ (k × n).
            let w: Vec<f32> = (0..n * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            let got = matmul_strided_b(
                Strided::matrix(&a, rows, k, false),
                Strided::matrix(&w, k, n, true),
                rows,
                n,
                k,
            );
            let Some(got) = got else {
                assert!(
                    !cpu_kernels().library(),
                    "the library paths take a strided B"
                );
                return;
            };
            for i in 0..rows {
                for j in 0..n {
                    let want: f64 = (0..k)
                        .map(|q| a[i * k + q] as f64 * w[j * k + q] as f64)
                        .sum();
                    let g = got[i * n + j] as f64;
                    assert!(
                        (g - want).abs() < 1e-3 * (1.0 + want.abs()),
                        "({i},{j}) {g} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn gemm_matches_a_float64_reference_at_odd_shapes() {
        for &(rows, n, k) in &[
            (1, 1, 1),
            (8, 32, 16),
            (9, 33, 400),
            (13, 17, 5),
            (3, 50, 777),
            (32, 64, 100),
            // A packed (rows 600 apart) and, transposed (20 apart), read in place.
            (20, 100, 600),
        ] {
            check(rows, n, k, false);
            check(rows, n, k, true);
        }
    }
}
