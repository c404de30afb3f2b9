//! Batched products of an ensemble's members, (E, M, K)·(E, K, N), as one differentiable burn
//! operation on flex whose FLOPs are counted like every `cpu_gemm` product's — so that `vbpr
//! bench` reports EDAC's whole update (its N critics are such products: 6.5 GFLOP at batch
//! 256, of which the policy's Linear layers are 0.28). The products themselves are flex's batched
//! matmul, forward and backward exactly as burn's autodiff computes them (dx = dy·Wᵀ, dW =
//! xᵀ·dy): measured faster at EDAC's shapes than vbpr's kernel run member by member
//! (`vbpr bench edac_state`, AVX-512 EPYC: 0.92× at b32, 0.89× at b256 on 2 threads, 0.84–0.88×
//! on one). Other backends use `Tensor::matmul`.

use super::cpu_gemm::count_flops;
use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::CheckpointStrategy};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::Autodiff;
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Dispatch, ExtensionType, Flex};
use burn::tensor::Tensor;

#[derive(ExtensionType)]
pub struct MembersInputs<B: burn::backend::Backend> {
    pub x: FloatTensor<B>,
    pub weight: FloatTensor<B>,
}

#[backend_extension(Flex, Autodiff)]
pub trait EnsembleOps: burn::backend::Backend {
    /// x (E, M, K) · W (E, K, N), member by member.
    fn members_matmul(#[extension_type] inputs: MembersInputs<Self>) -> FloatTensor<Self>;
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

/// lhs·rhs on flex, its 2·E·M·K·N FLOPs counted.
fn counted_matmul(lhs: FlexTensor, rhs: FlexTensor) -> FlexTensor {
    let ([e, m, k], [_, _, n]) = (dims3(&lhs), dims3(&rhs));
    count_flops(e * m, n, k);
    Flex::float_matmul(lhs, rhs)
}

impl EnsembleOps for Flex {
    fn members_matmul(i: MembersInputs<Self>) -> FloatTensor<Self> {
        counted_matmul(i.x, i.weight)
    }
}

#[derive(Debug)]
struct MembersBackward;

impl Backward<Flex, 2> for MembersBackward {
    /// x and W as the forward pass read them.
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy = grads.consume::<Flex>(&ops.node);
        let (x, w) = ops.state;
        let [node_x, node_w] = ops.parents;
        if let Some(node) = node_w {
            let dw = counted_matmul(Flex::float_swap_dims(x, 1, 2), dy.clone());
            grads.register::<Flex>(node.id, dw);
        }
        if let Some(node) = node_x {
            let dx = counted_matmul(dy, Flex::float_swap_dims(w, 1, 2));
            grads.register::<Flex>(node.id, dx);
        }
    }
}

impl<C: CheckpointStrategy> EnsembleOps for Autodiff<Flex, C> {
    fn members_matmul(i: MembersInputs<Self>) -> FloatTensor<Self> {
        let nodes = [i.x.node(), i.weight.node()];
        let (x, w) = (i.x.primitive().clone(), i.weight.primitive().clone());
        let y = counted_matmul(x.clone(), w.clone());
        match MembersBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish((x, w), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `x.matmul(weight)` for an ensemble's members, x (E, M, K), weight (E, K, N): counted on the
/// CPU backend, burn's matmul elsewhere.
pub fn members_matmul(x: Tensor<3>, weight: Tensor<3>) -> Tensor<3> {
    if !crate::device::is_flex(&x.device()) || super::conv_stack::burn_ops_only() {
        return x.matmul(weight);
    }
    let out = <Dispatch as EnsembleOps>::members_matmul(MembersInputs {
        x: x.into_dispatch(),
        weight: weight.into_dispatch(),
    });
    Tensor::from_dispatch(out)
}
