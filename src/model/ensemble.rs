//! An ensemble's layers as differentiable burn operations on flex, their FLOPs counted like
//! every `cpu_gemm` product's — so that `vbpr bench` reports EDAC's whole update (its N critics
//! are such products: 6.5 GFLOP at batch 256, of which the policy's Linear layers are 0.28).
//!
//! - `members_matmul`: (E, M, K)·(E, K, N), member by member, forward and backward as burn's
//!   autodiff computes a matmul (dx = dy·Wᵀ, dW = xᵀ·dy).
//! - `members_matmul_transposed`: x·Wᵀ (the action gradient's backward pass through a layer),
//!   W's gradient dyᵀ·x computed in W's layout.
//! - `members_linear_relu`: a hidden layer, relu(x·W + b), as one op: the bias and the ReLU are
//!   applied to each member's product while it is in cache, and the backward pass masks dy,
//!   sums db and runs both products member by member in the same parallel tasks. burn's ops
//!   took a serial pass each for the bias add, the ReLU, its backward and db (EDAC on state at
//!   b32: two threads ran only 1.3× one, about half of the update serial).
//!
//! Each member's product is the `gemm` crate's `gemm` on one thread — the call, strides and
//! kernels burn-flex's batched matmul uses (measured faster at EDAC's shapes than vbpr's kernel
//! run member by member: `vbpr bench edac_state`, AVX-512 EPYC, 0.92× at b32, 0.89× at b256 on
//! 2 threads) — so the products' bits are flex's, whichever thread runs a member. The output
//! is written into an uninitialised buffer: flex's `FlexTensor::empty` zeroes a byte vector
//! and then copies it to realign it, two serial passes over every output before the product
//! writes it. Other backends use burn's ops.

use super::cpu_gemm::count_flops;
use crate::device::flex_tensor;
use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::CheckpointStrategy};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::Autodiff;
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Dispatch, ExtensionType, Flex};
use burn::tensor::activation::relu;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;
use std::mem::MaybeUninit;

#[derive(ExtensionType)]
pub struct MembersInputs<B: burn::backend::Backend> {
    pub x: FloatTensor<B>,
    pub weight: FloatTensor<B>,
}

#[derive(ExtensionType)]
pub struct MembersLayerInputs<B: burn::backend::Backend> {
    pub x: FloatTensor<B>,
    pub weight: FloatTensor<B>,
    pub bias: FloatTensor<B>,
}

#[backend_extension(Flex, Autodiff)]
pub trait EnsembleOps: burn::backend::Backend {
    /// x (E, M, K) · W (E, K, N), member by member.
    fn members_matmul(#[extension_type] inputs: MembersInputs<Self>) -> FloatTensor<Self>;
    /// x (E, M, N) · W (E, K, N)ᵀ, member by member: W's gradient comes back in W's own
    /// layout.
    fn members_matmul_transposed(
        #[extension_type] inputs: MembersInputs<Self>,
    ) -> FloatTensor<Self>;
    /// relu(x (E, M, K) · W (E, K, N) + b (E, 1, N)), member by member.
    fn members_linear_relu(#[extension_type] inputs: MembersLayerInputs<Self>)
        -> FloatTensor<Self>;
}

fn dims3(t: &FlexTensor) -> [usize; 3] {
    let d = t.layout().shape().to_vec();
    assert_eq!(
        d.len(),
        3,
        "an ensemble product takes (E, M, K) tensors, got {d:?}"
    );
    [d[0], d[1], d[2]]
}

/// One operand of a member-by-member product: its storage and, in elements, where member 0
/// starts and the member, row and column strides (any layout flex's views produce).
struct Operand<'a> {
    data: &'a [f32],
    start: isize,
    member: isize,
    row: isize,
    col: isize,
}

impl<'a> Operand<'a> {
    fn of(t: &'a FlexTensor) -> Self {
        assert_eq!(t.dtype(), DType::F32, "ensemble products take float32");
        let s = t.layout().strides();
        Operand {
            data: t.storage::<f32>(),
            start: t.layout().start_offset() as isize,
            member: s[0],
            row: s[1],
            col: s[2],
        }
    }

    fn ptr(&self, e: usize) -> *const f32 {
        // SAFETY (of the offset): flex's layout keeps every element of every member inside
        // `data`, and the gemm call reads only those.
        unsafe {
            self.data
                .as_ptr()
                .offset(self.start + e as isize * self.member)
        }
    }
}

/// Products of fewer multiply-adds than this run on the calling thread (as `par_matmul`'s).
const PARALLEL_WORK: usize = 1 << 18;

/// C_e = A_e·B_e for every member e into a fresh (E, M, N) tensor, each member's C handed to
/// `finish(e, C_e)` right after its product (the fused epilogue; a no-op for a plain product).
/// Members are split over threads; each product runs on one thread, so the split changes no
/// bits. 2·E·M·K·N FLOPs counted.
fn members_product(
    lhs: &FlexTensor,
    rhs: &FlexTensor,
    finish: impl Fn(usize, &mut [f32]) + Sync,
) -> FlexTensor {
    let ([e, m, k], [e2, k2, n]) = (dims3(lhs), dims3(rhs));
    assert!(
        e == e2 && k == k2,
        "ensemble product: ({e}, {m}, {k}) by ({e2}, {k2}, {n})"
    );
    count_flops(e * m, n, k);
    let (a, b) = (Operand::of(lhs), Operand::of(rhs));
    let mut out: Box<[MaybeUninit<f32>]> = Box::new_uninit_slice(e * m * n);
    let one = |(member, c): (usize, &mut [MaybeUninit<f32>])| {
        if k == 0 {
            for v in c.iter_mut() {
                v.write(0.0);
            }
        } else {
            // SAFETY: C_e is the member's m × n block (row stride n, column stride 1), written
            // whole and never read (`read_dst` false); A_e and B_e lie inside their storage.
            unsafe {
                gemm::gemm(
                    m,
                    n,
                    k,
                    c.as_mut_ptr().cast::<f32>(),
                    1,
                    n as isize,
                    false,
                    a.ptr(member),
                    a.col,
                    a.row,
                    b.ptr(member),
                    b.col,
                    b.row,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                );
            }
        }
        // SAFETY: every element of the block was just written.
        finish(member, unsafe { written(c) });
    };
    let chunk = (m * n).max(1);
    if e > 1 && e * m * n * k >= PARALLEL_WORK {
        out.par_chunks_mut(chunk).enumerate().for_each(one);
    } else {
        out.chunks_mut(chunk).enumerate().for_each(one);
    }
    // SAFETY: `one` wrote every member's block, and the blocks cover the buffer.
    let values = unsafe { out.assume_init() }.into_vec();
    flex_tensor(values, &[e, m, n])
}

/// A block every element of which has been written, as values.
///
/// # Safety
/// Every element of `c` must be initialised.
unsafe fn written(c: &mut [MaybeUninit<f32>]) -> &mut [f32] {
    unsafe { std::slice::from_raw_parts_mut(c.as_mut_ptr().cast(), c.len()) }
}

fn plain(_: usize, _: &mut [f32]) {}

/// (E, K, M) seen as (E, M, K): a view, no copy.
fn transposed(t: FlexTensor) -> FlexTensor {
    Flex::float_swap_dims(t, 1, 2)
}

/// relu(x·W + b): the bias row added and the ReLU applied as each member's product finishes.
/// ReLU as flex's (NaN kept, everything not above zero 0), so the values are burn's ops' bits.
fn linear_relu(x: &FlexTensor, w: &FlexTensor, b: &FlexTensor) -> FlexTensor {
    let b = b.to_contiguous();
    let n = dims3(w)[2];
    assert_eq!(dims3(&b)[1..], [1, n], "ensemble bias: (E, 1, {n})");
    let bias = b.as_slice::<f32>().expect("contiguous float32");
    members_product(x, w, |member, c| {
        let bias = &bias[member * n..][..n];
        for row in c.chunks_exact_mut(n) {
            for (v, &bv) in row.iter_mut().zip(bias) {
                let z = *v + bv;
                *v = if z.is_nan() || z > 0.0 { z } else { 0.0 };
            }
        }
    })
}

impl EnsembleOps for Flex {
    fn members_matmul(i: MembersInputs<Self>) -> FloatTensor<Self> {
        members_product(&i.x, &i.weight, plain)
    }

    fn members_matmul_transposed(i: MembersInputs<Self>) -> FloatTensor<Self> {
        members_product(&i.x, &transposed(i.weight), plain)
    }

    fn members_linear_relu(i: MembersLayerInputs<Self>) -> FloatTensor<Self> {
        linear_relu(&i.x, &i.weight, &i.bias)
    }
}

/// x·W or, with `weight_transposed`, x·Wᵀ (W as stored: its gradient comes back in W's own
/// layout).
#[derive(Debug)]
struct ProductBackward {
    weight_transposed: bool,
}

impl Backward<Flex, 2> for ProductBackward {
    /// x and W (as stored) as the forward pass read them.
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy = grads.consume::<Flex>(&ops.node);
        let (x, w) = ops.state;
        let [node_x, node_w] = ops.parents;
        if let Some(node) = node_w {
            // x·Wᵀ: dW = dyᵀ·x, (E, K, N) contiguous — burn's swap_dims backward would hand
            // back (xᵀ·dy) transposed, a strided view that the autodiff graph then adds to W's
            // other gradient element by element on one thread.
            let dw = if self.weight_transposed {
                members_product(&transposed(dy.clone()), &x, plain)
            } else {
                members_product(&transposed(x), &dy, plain)
            };
            grads.register::<Flex>(node.id, dw);
        }
        if let Some(node) = node_x {
            let w = if self.weight_transposed {
                w
            } else {
                transposed(w)
            };
            grads.register::<Flex>(node.id, members_product(&dy, &w, plain));
        }
    }
}

#[derive(Debug)]
struct LayerBackward;

impl Backward<Flex, 3> for LayerBackward {
    /// x and W as the forward pass read them, and the layer's output (its ReLU mask).
    type State = (FlexTensor, FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy = grads.consume::<Flex>(&ops.node).to_contiguous();
        let (x, w, y) = ops.state;
        let [e, m, n] = dims3(&y);
        let [node_x, node_w, node_b] = ops.parents;
        // dz = dy where the output is above zero (or NaN, as flex's relu_backward), and each
        // member's db = Σ_rows dz, in one pass per member.
        let (dy, y) = (
            dy.as_slice::<f32>().expect("contiguous float32"),
            y.as_slice::<f32>()
                .expect("the layer's own contiguous output"),
        );
        let mut dz: Box<[MaybeUninit<f32>]> = Box::new_uninit_slice(e * m * n);
        let mut db = vec![0f32; e * n];
        let block = (m * n).max(1);
        type Member<'a> = (
            (&'a mut [MaybeUninit<f32>], &'a mut [f32]),
            (&'a [f32], &'a [f32]),
        );
        let mask = |((dz, db), (dy, y)): Member| {
            for ((dz, dy), y) in dz
                .chunks_exact_mut(n)
                .zip(dy.chunks_exact(n))
                .zip(y.chunks_exact(n))
            {
                for (((d, &g), &out), s) in dz.iter_mut().zip(dy).zip(y).zip(db.iter_mut()) {
                    let kept = if out.is_nan() || out > 0.0 { g } else { 0.0 };
                    d.write(kept);
                    *s += kept;
                }
            }
        };
        if n > 0 && e > 1 && e * m * n >= PARALLEL_WORK / 64 {
            dz.par_chunks_mut(block)
                .zip(db.par_chunks_mut(n))
                .zip(dy.par_chunks(block).zip(y.par_chunks(block)))
                .for_each(mask);
        } else if n > 0 {
            dz.chunks_mut(block)
                .zip(db.chunks_mut(n))
                .zip(dy.chunks(block).zip(y.chunks(block)))
                .for_each(mask);
        }
        // SAFETY: `mask` wrote every element (n > 0), and there are none when n = 0.
        let dz = flex_tensor(unsafe { dz.assume_init() }.into_vec(), &[e, m, n]);
        if let Some(node) = node_b {
            grads.register::<Flex>(node.id, flex_tensor(db, &[e, 1, n]));
        }
        if let Some(node) = node_w {
            grads.register::<Flex>(node.id, members_product(&transposed(x), &dz, plain));
        }
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, members_product(&dz, &transposed(w), plain));
        }
    }
}

/// x·W or x·Wᵀ, tracked when x or W is.
fn tracked_product<C: CheckpointStrategy>(
    i: MembersInputs<Autodiff<Flex, C>>,
    weight_transposed: bool,
) -> FloatTensor<Autodiff<Flex, C>> {
    let nodes = [i.x.node(), i.weight.node()];
    let (x, w) = (i.x.primitive().clone(), i.weight.primitive().clone());
    let y = if weight_transposed {
        members_product(&x, &transposed(w.clone()), plain)
    } else {
        members_product(&x, &w, plain)
    };
    match (ProductBackward { weight_transposed })
        .prepare::<C>(nodes)
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish((x, w), y),
        OpsKind::UnTracked(prep) => prep.finish(y),
    }
}

impl<C: CheckpointStrategy> EnsembleOps for Autodiff<Flex, C> {
    fn members_matmul(i: MembersInputs<Self>) -> FloatTensor<Self> {
        tracked_product(i, false)
    }

    fn members_matmul_transposed(i: MembersInputs<Self>) -> FloatTensor<Self> {
        tracked_product(i, true)
    }

    fn members_linear_relu(i: MembersLayerInputs<Self>) -> FloatTensor<Self> {
        let nodes = [i.x.node(), i.weight.node(), i.bias.node()];
        let (x, w) = (i.x.primitive().clone(), i.weight.primitive().clone());
        let y = linear_relu(&x, &w, i.bias.primitive());
        match LayerBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((x, w, y.clone()), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// Whether the flex ops apply: the CPU backend, and burn's ops not asked for.
fn on_flex(x: &Tensor<3>) -> bool {
    crate::device::is_flex(&x.device()) && !super::conv_stack::burn_ops_only()
}

/// `x.matmul(weight)` for an ensemble's members, x (E, M, K), weight (E, K, N): counted on the
/// CPU backend, burn's matmul elsewhere.
pub fn members_matmul(x: Tensor<3>, weight: Tensor<3>) -> Tensor<3> {
    if !on_flex(&x) {
        return x.matmul(weight);
    }
    let out = <Dispatch as EnsembleOps>::members_matmul(MembersInputs {
        x: x.into_dispatch(),
        weight: weight.into_dispatch(),
    });
    Tensor::from_dispatch(out)
}

/// `x.matmul(weight.swap_dims(1, 2))` for an ensemble's members, x (E, M, N), weight (E, K, N):
/// counted on the CPU backend, burn's ops elsewhere.
pub fn members_matmul_transposed(x: Tensor<3>, weight: Tensor<3>) -> Tensor<3> {
    if !on_flex(&x) {
        return x.matmul(weight.swap_dims(1, 2));
    }
    let out = <Dispatch as EnsembleOps>::members_matmul_transposed(MembersInputs {
        x: x.into_dispatch(),
        weight: weight.into_dispatch(),
    });
    Tensor::from_dispatch(out)
}

/// `relu(x.matmul(weight) + bias)` for an ensemble's members, bias (E, 1, N): one op on the
/// CPU backend, burn's elsewhere.
pub fn members_linear_relu(x: Tensor<3>, weight: Tensor<3>, bias: Tensor<3>) -> Tensor<3> {
    if !on_flex(&x) {
        return relu(x.matmul(weight) + bias);
    }
    let out = <Dispatch as EnsembleOps>::members_linear_relu(MembersLayerInputs {
        x: x.into_dispatch(),
        weight: weight.into_dispatch(),
        bias: bias.into_dispatch(),
    });
    Tensor::from_dispatch(out)
}
