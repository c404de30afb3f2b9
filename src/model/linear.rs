//! Linear layers on the CPU: y = x·W + b as one differentiable burn operation on flex, on the
//! `cpu_gemm` kernel split across threads. burn's flex matmul reaches ~60 GFLOP/s on 2 cores at
//! the agents' shapes (batch 32 × 1024 × 1024); this ~140. Other backends use `Linear::forward`.
//!
//! Backward: dW = xᵀ·dy (x read transposed in place), db = Σ dy, and dx = dy·Wᵀ — computed as
//! (W·dyᵀ)ᵀ so that W is read row by row, or, when the rows outnumber W's size, with Wᵀ
//! materialised (the smaller copy); dx only when x needs a gradient.

use super::cpu_gemm::{gemm_into, Strided, PANEL};
use crate::device::flex_tensor;
use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::CheckpointStrategy};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::Autodiff;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Dispatch, ExtensionType, Flex};
use burn::nn::Linear;
use burn::tensor::Tensor;
use rayon::prelude::*;

#[derive(ExtensionType)]
pub struct LinearInputs<B: burn::backend::Backend> {
    pub x: FloatTensor<B>,
    pub weight: FloatTensor<B>,
    pub bias: FloatTensor<B>,
}

#[backend_extension(Flex, Autodiff)]
pub trait LinearOps: burn::backend::Backend {
    /// x (M, K) · W (K, N) + b (N).
    fn fast_linear(#[extension_type] inputs: LinearInputs<Self>) -> FloatTensor<Self>;
}

fn contiguous(t: &FlexTensor) -> FlexTensor {
    let t = t.to_contiguous();
    assert!(t.as_slice::<f32>().is_some(), "linear layers take float32");
    t
}

fn values(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("contiguous float32")
}

fn dims2(t: &FlexTensor) -> [usize; 2] {
    let d = t.layout().shape().to_vec();
    [d[0], d[1]]
}

/// C (rows × n, row-major) = A·B, split over threads by whole column panels when there are
/// several and not many rows (`ROW_SPLIT_ROWS`), else by row blocks — each element is computed
/// by one thread in one order, so the result does not depend on the split. C is written straight into an uninitialised buffer
/// (`gemm_into`): no zeroing pass.
pub fn par_matmul(a: Strided, b: &[f32], ldb: usize, rows: usize, n: usize, k: usize) -> Vec<f32> {
    use std::mem::MaybeUninit;
    if rows == 0 || n == 0 {
        return Vec::new();
    }
    let mut c: Box<[MaybeUninit<f32>]> = Box::new_uninit_slice(rows * n);
    let work = rows * n * k;
    let threads = rayon::current_num_threads();
    let panels = n.div_ceil(PANEL);
    if work < 1 << 18 || threads == 1 {
        gemm_into(&mut c, n, a, b, ldb, rows, n, k);
    } else if panels >= threads && (rows < ROW_SPLIT_ROWS * threads || a.cs != 1) {
        // Column blocks of whole panels, written straight into C: threads write disjoint
        // columns of the same rows.
        let per = panels.div_ceil(threads) * PANEL;
        let cols: Vec<(usize, usize)> = (0..n).step_by(per).map(|j| (j, per.min(n - j))).collect();
        let base = SharedPtr(c.as_mut_ptr());
        let len = c.len();
        cols.par_iter().for_each(|&(j0, nc)| {
            let base = &base;
            // SAFETY: each task writes only columns j0..j0+nc of every row (gemm_into writes
            // `rows × nc` at stride n from offset j0), disjoint from the other tasks' columns,
            // and the slice stays inside `c` (offset j0 < n, length len − j0).
            let view = unsafe { std::slice::from_raw_parts_mut(base.0.add(j0), len - j0) };
            gemm_into(view, n, a, &b[j0..], ldb, rows, nc, k);
        });
    } else {
        let per = rows.div_ceil(threads).max(8).next_multiple_of(8);
        c.par_chunks_mut(per * n)
            .enumerate()
            .for_each(|(t, block)| {
                let i0 = t * per;
                let r = block.len() / n;
                let view = Strided {
                    data: &a.data[i0 * a.rs..],
                    ..a
                };
                gemm_into(block, n, view, b, ldb, r, n, k);
            });
    }
    // SAFETY: every split above covers all rows × n elements, and gemm_into writes each
    // element of its block.
    unsafe { c.assume_init() }.into_vec()
}

/// Rows per thread from which `par_matmul` splits C by rows even when it has a column panel
/// per thread: whole panels rarely divide evenly (256 columns are 5⅓ panels of 48: a 144/112
/// split leaves one thread idle for a fifth of the product), while thousands of rows do. Below
/// it, the column split keeps each thread's B panels to itself (the wide heads' 1024×1024 B).
/// Only for A read by rows (`cs == 1`: CQL's 3·B·N-row forward and dx, +13% per CQL update on
/// state at b256): the pixel encoder's dW = xᵀ·dy (39200 rows of a transposed A) keeps the
/// column split, where the row split measured no better (BPR b32 0.84–0.88×, noisy runs).
const ROW_SPLIT_ROWS: usize = 1024;

/// A raw pointer that threads writing disjoint parts of one buffer may share.
struct SharedPtr(*mut std::mem::MaybeUninit<f32>);
// SAFETY: only used by `par_matmul`, whose tasks write disjoint columns.
unsafe impl Sync for SharedPtr {}

/// The transpose of a row-major (rows × cols) matrix. On the x86 kernel paths in 8×8 register
/// blocks (AVX shuffles: eight loads and eight stores per 64 values), elsewhere and at the
/// edges element by element in 16×16 blocks (both sides stay in cache). Every element is
/// written once, so the buffer is not zeroed first.
fn transpose(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    use std::mem::MaybeUninit;
    assert_eq!(
        x.len(),
        rows * cols,
        "transpose: {rows} × {cols} from {} values",
        x.len()
    );
    let mut t: Box<[MaybeUninit<f32>]> = Box::new_uninit_slice(rows * cols);
    // The 8×8 blocks cover rows and columns up to these; the scalar loops do the rest.
    let (rows8, cols8) = transpose_blocks(x, &mut t, rows, cols);
    const B: usize = 16;
    let mut scalar = |i_range: std::ops::Range<usize>, j_range: std::ops::Range<usize>| {
        for i0 in i_range.clone().step_by(B) {
            for j0 in j_range.clone().step_by(B) {
                for i in i0..(i0 + B).min(i_range.end) {
                    for j in j0..(j0 + B).min(j_range.end) {
                        t[j * rows + i].write(x[i * cols + j]);
                    }
                }
            }
        }
    };
    // The columns right of the blocks (all rows), then the rows below them.
    scalar(0..rows, cols8..cols);
    scalar(rows8..rows, 0..cols8);
    // SAFETY: the blocks wrote rows8 × cols8, the scalar loops the rest.
    unsafe { t.assume_init() }.into_vec()
}

/// `transpose`'s 8×8 register blocks where the kernel path has AVX (both x86 paths): writes
/// t[j·rows + i] for i < rows8, j < cols8 and returns (rows8, cols8) — (0, 0) elsewhere.
fn transpose_blocks(
    x: &[f32],
    t: &mut [std::mem::MaybeUninit<f32>],
    rows: usize,
    cols: usize,
) -> (usize, usize) {
    #[cfg(target_arch = "x86_64")]
    if matches!(
        crate::device::cpu_kernels(),
        crate::device::CpuKernels::Avx512 | crate::device::CpuKernels::Avx2
    ) {
        let (rows8, cols8) = (rows / 8 * 8, cols / 8 * 8);
        assert!(x.len() >= rows * cols && t.len() >= rows * cols);
        // SAFETY: both paths imply AVX (detected when the path was chosen); the blocks read
        // rows·cols values of `x` and write inside `t` (lengths asserted).
        unsafe { transpose_blocks_avx(x, t.as_mut_ptr().cast::<f32>(), rows, cols, rows8, cols8) };
        return (rows8, cols8);
    }
    let _ = (x, t, rows, cols);
    (0, 0)
}

/// The 8×8 blocks of `transpose` over rows 0..rows8 and columns 0..cols8 (multiples of 8):
/// t[j·rows + i] = x[i·cols + j].
///
/// # Safety
/// The CPU has AVX; `x` holds rows × cols values and `t` room for as many.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn transpose_blocks_avx(
    x: &[f32],
    t: *mut f32,
    rows: usize,
    cols: usize,
    rows8: usize,
    cols8: usize,
) {
    use std::arch::x86_64::*;
    let src = x.as_ptr();
    for i0 in (0..rows8).step_by(8) {
        for j0 in (0..cols8).step_by(8) {
            let row = |r: usize| src.add((i0 + r) * cols + j0);
            let r = [
                _mm256_loadu_ps(row(0)),
                _mm256_loadu_ps(row(1)),
                _mm256_loadu_ps(row(2)),
                _mm256_loadu_ps(row(3)),
                _mm256_loadu_ps(row(4)),
                _mm256_loadu_ps(row(5)),
                _mm256_loadu_ps(row(6)),
                _mm256_loadu_ps(row(7)),
            ];
            // Pairs of rows interleaved, then pairs of those: s[c] (c < 4) holds, per 128-bit
            // lane, columns c and c + 4 of rows 0..4, and s[c + 4] the same of rows 4..8.
            let u = [
                _mm256_unpacklo_ps(r[0], r[1]),
                _mm256_unpackhi_ps(r[0], r[1]),
                _mm256_unpacklo_ps(r[2], r[3]),
                _mm256_unpackhi_ps(r[2], r[3]),
                _mm256_unpacklo_ps(r[4], r[5]),
                _mm256_unpackhi_ps(r[4], r[5]),
                _mm256_unpacklo_ps(r[6], r[7]),
                _mm256_unpackhi_ps(r[6], r[7]),
            ];
            let s = [
                _mm256_shuffle_ps::<0x44>(u[0], u[2]),
                _mm256_shuffle_ps::<0xEE>(u[0], u[2]),
                _mm256_shuffle_ps::<0x44>(u[1], u[3]),
                _mm256_shuffle_ps::<0xEE>(u[1], u[3]),
                _mm256_shuffle_ps::<0x44>(u[4], u[6]),
                _mm256_shuffle_ps::<0xEE>(u[4], u[6]),
                _mm256_shuffle_ps::<0x44>(u[5], u[7]),
                _mm256_shuffle_ps::<0xEE>(u[5], u[7]),
            ];
            let column = |j: usize| t.add((j0 + j) * rows + i0);
            for c in 0..4 {
                _mm256_storeu_ps(column(c), _mm256_permute2f128_ps::<0x20>(s[c], s[c + 4]));
                _mm256_storeu_ps(
                    column(c + 4),
                    _mm256_permute2f128_ps::<0x31>(s[c], s[c + 4]),
                );
            }
        }
    }
}

/// y = x·W + b.
fn forward(x: &FlexTensor, w: &FlexTensor, b: &FlexTensor) -> FlexTensor {
    let ([m, k], [k2, n]) = (dims2(x), dims2(w));
    assert_eq!(k, k2, "linear: x has {k} features, the weight expects {k2}");
    let a = Strided {
        data: values(x),
        rs: k,
        cs: 1,
    };
    let mut y = par_matmul(a, values(w), n, m, n, k);
    let bias = values(b);
    for row in y.chunks_exact_mut(n) {
        for (v, bv) in row.iter_mut().zip(bias) {
            *v += bv;
        }
    }
    flex_tensor(y, &[m, n])
}

impl LinearOps for Flex {
    fn fast_linear(i: LinearInputs<Self>) -> FloatTensor<Self> {
        forward(
            &contiguous(&i.x),
            &contiguous(&i.weight),
            &contiguous(&i.bias),
        )
    }
}

#[derive(Debug)]
struct LinearBackward;

impl Backward<Flex, 3> for LinearBackward {
    /// x and W, contiguous.
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy = contiguous(&grads.consume::<Flex>(&ops.node));
        let (x, w) = ops.state;
        let ([m, k], [_, n]) = (dims2(&x), dims2(&w));
        let g = values(&dy);
        let [node_x, node_w, node_b] = ops.parents;
        if let Some(node) = node_w {
            // dW (K × N) = xᵀ·dy: A(i, q) = x[q, i].
            let a = Strided {
                data: values(&x),
                rs: 1,
                cs: k,
            };
            grads.register::<Flex>(node.id, flex_tensor(par_matmul(a, g, n, k, n, m), &[k, n]));
        }
        if let Some(node) = node_b {
            let mut db = vec![0f32; n];
            for row in g.chunks_exact(n) {
                for (d, v) in db.iter_mut().zip(row) {
                    *d += v;
                }
            }
            grads.register::<Flex>(node.id, flex_tensor(db, &[n]));
        }
        if let Some(node) = node_x {
            grads.register::<Flex>(
                node.id,
                flex_tensor(input_grad(g, values(&w), m, k, n), &[m, k]),
            );
        }
    }
}

/// dx (M × K) = dy·Wᵀ for dy (M × N) and W (K × N): on the library paths with Wᵀ read in place
/// (B(q, j) = W[j, q]); elsewhere with the transposed copies that move fewer values — one of W
/// when dy and dx together are larger (CQL's 3·B·N sampled actions: W is 65k floats, dy and dx
/// 2M each; a 256×256 layer at batch 256: 65k against 131k), else two, of dy and of dx as
/// dxᵀ = W·dyᵀ (batch 32), so that vbpr's kernel reads W row by row. Either way each element
/// is the same sum in the same order (a product's operands swap inside each FMA), so the
/// choice changes no bits.
fn input_grad(g: &[f32], w: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    let dy = Strided::matrix(g, m, n, false);
    if let Some(dx) = super::cpu_gemm::matmul_strided_b(dy, Strided::matrix(w, n, k, true), m, k, n)
    {
        return dx;
    }
    if m * (n + k) > k * n {
        dx_with_weight_transposed(g, w, m, k, n)
    } else {
        dx_with_dy_transposed(g, w, m, k, n)
    }
}

/// dx = dy·Wᵀ with one copy, Wᵀ.
fn dx_with_weight_transposed(g: &[f32], w: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    par_matmul(
        Strided::matrix(g, m, n, false),
        &transpose(w, k, n),
        k,
        m,
        k,
        n,
    )
}

/// dx = (W·dyᵀ)ᵀ with two copies, dyᵀ and the result's transpose.
fn dx_with_dy_transposed(g: &[f32], w: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    let dxt = par_matmul(
        Strided::matrix(w, k, n, false),
        &transpose(g, m, n),
        m,
        k,
        m,
        n,
    );
    transpose(&dxt, k, m)
}

impl<C: CheckpointStrategy> LinearOps for Autodiff<Flex, C> {
    fn fast_linear(i: LinearInputs<Self>) -> FloatTensor<Self> {
        let nodes = [i.x.node(), i.weight.node(), i.bias.node()];
        let (x, w, b) = (
            contiguous(i.x.primitive()),
            contiguous(i.weight.primitive()),
            contiguous(i.bias.primitive()),
        );
        let y = forward(&x, &w, &b);
        match LinearBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish((x, w), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `layer.forward(x)` for a batch of rows: the flex kernels on the CPU backend, burn elsewhere.
pub fn forward_rows(layer: &Linear, x: Tensor<2>) -> Tensor<2> {
    let Some(bias) = &layer.bias else {
        return layer.forward(x);
    };
    if !super::conv_stack::is_flex(&x.device()) || super::conv_stack::burn_ops_only() {
        return layer.forward(x);
    }
    let out = <Dispatch as LinearOps>::fast_linear(LinearInputs {
        x: x.into_dispatch(),
        weight: layer.weight.val().into_dispatch(),
        bias: bias.val().into_dispatch(),
    });
    Tensor::from_dispatch(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The register-block transpose (on this machine's kernel path) and its scalar edges give
    /// every element where it belongs, for shapes with and without whole 8×8 blocks.
    #[test]
    fn transpose_puts_every_element_in_its_place() {
        for (rows, cols) in [
            (1, 1),
            (8, 8),
            (16, 24),
            (256, 256),
            (37, 29),
            (9, 64),
            (64, 7),
            (3, 300),
        ] {
            let x: Vec<f32> = (0..rows * cols).map(|i| i as f32).collect();
            let t = transpose(&x, rows, cols);
            for i in 0..rows {
                for j in 0..cols {
                    assert_eq!(
                        t[j * rows + i],
                        x[i * cols + j],
                        "({rows} × {cols}) at ({i}, {j})"
                    );
                }
            }
        }
    }

    /// `input_grad`'s two layouts — Wᵀ copied, or dy and dx transposed around W·dyᵀ — give dx
    /// bit for bit the same (so where the threshold sits changes speed only), at a 256×256
    /// layer's shapes and at ragged ones, on vbpr's kernel paths.
    #[test]
    fn both_input_grad_layouts_give_the_same_bits() {
        for (m, k, n) in [
            (256, 256, 256),
            (32, 256, 256),
            (37, 29, 51),
            (300, 17, 400),
        ] {
            let g: Vec<f32> = (0..m * n)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
                .collect();
            let w: Vec<f32> = (0..k * n)
                .map(|i| ((i * 13 % 89) as f32 - 44.0) / 44.0)
                .collect();
            let via_wt = dx_with_weight_transposed(&g, &w, m, k, n);
            let via_dyt = dx_with_dy_transposed(&g, &w, m, k, n);
            assert_eq!(via_wt, via_dyt, "dx at m {m}, k {k}, n {n}");
            // (The library paths read Wᵀ in place through the `gemm` crate: other sums.)
            if !crate::device::cpu_kernels().library() {
                assert_eq!(
                    input_grad(&g, &w, m, k, n),
                    via_wt,
                    "input_grad at m {m}, k {k}, n {n}"
                );
            }
        }
    }

    /// Every split `par_matmul` picks — one thread, column panels, row blocks (many rows read
    /// by rows, or A transposed) — computes each element in the same order: bit for bit the
    /// same C on one thread and on three.
    #[test]
    fn products_do_not_depend_on_the_thread_count_or_the_split() {
        let (rows, n, k) = (3100, 200, 37);
        let a: Vec<f32> = (0..rows * k)
            .map(|i| ((i * 31 % 97) as f32 - 48.0) / 48.0)
            .collect();
        let b: Vec<f32> = (0..k * n)
            .map(|i| ((i * 17 % 89) as f32 - 44.0) / 44.0)
            .collect();
        // The same A either way: `a` holds A row-major, `at` its transpose, read in place.
        let at = transpose(&a, rows, k);
        let product = |threads: usize, rows: usize, transposed: bool| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let view = if transposed {
                Strided::matrix(&at, rows, k, true)
            } else {
                Strided::matrix(&a[..rows * k], rows, k, false)
            };
            pool.install(|| par_matmul(view, &b, n, rows, n, k))
        };
        let one = product(1, rows, false);
        assert_eq!(one, product(3, rows, false), "row split");
        assert_eq!(one, product(3, rows, true), "column split, A transposed");
        assert_eq!(
            product(1, 300, false),
            product(3, 300, false),
            "column split, few rows"
        );
        // And the product itself, against a float64 reference.
        for (i, row) in one.chunks_exact(n).enumerate().step_by(97) {
            for (j, &v) in row.iter().enumerate() {
                let want: f64 = (0..k)
                    .map(|q| a[i * k + q] as f64 * b[q * n + j] as f64)
                    .sum();
                assert!(
                    (v as f64 - want).abs() < 1e-4,
                    "C[{i}, {j}] = {v}, want {want}"
                );
            }
        }
    }
}
