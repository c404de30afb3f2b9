//! EDAC's critic: N Q-functions on [s, a] held as one ensemble, every layer one batched product
//! of (N, B, ·) by (N, ·, ·) weights (`ensemble`'s ops), with the closed-form action gradient
//! the diversity term differentiates (see `agent::state::edac`), initialised as lifelong_rl's
//! `ParallelizedEnsembleFlattenMLP`.

use super::ensemble::{members_linear_relu, members_matmul, members_matmul_transposed};
use super::init::rlkit_layer;
use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;

/// N linear layers as one: x (N, B, in) · W (N, in, out) + b (N, 1, out).
#[derive(Module, Debug)]
pub struct EnsembleLinear {
    pub weight: Param<Tensor<3>>,
    pub bias: Param<Tensor<3>>,
}

impl EnsembleLinear {
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        members_matmul(x, self.weight.val()) + self.bias.val()
    }

    /// relu(forward(x)), as one op on the CPU.
    pub fn forward_relu(&self, x: Tensor<3>) -> Tensor<3> {
        members_linear_relu(x, self.weight.val(), self.bias.val())
    }
}

/// N Q-functions on [s, a]: ReLU between the layers, none after the last.
#[derive(Module, Debug)]
pub struct EnsembleCritic {
    pub layers: Vec<EnsembleLinear>,
}

/// A forward pass with what the action gradient needs: Q (N, B, 1) and each hidden layer's ReLU
/// mask (N, B, H), 1 where the pre-activation is positive.
pub struct EnsembleForward {
    pub q: Tensor<3>,
    pub masks: Vec<Tensor<3>>,
}

impl EnsembleCritic {
    pub fn members(&self) -> usize {
        self.layers[0].weight.dims()[0]
    }

    /// The same [s, a] rows for every member: (N, B, S + A).
    fn input(&self, state: Tensor<2>, action: Tensor<2>) -> Tensor<3> {
        Tensor::cat(vec![state, action], 1)
            .unsqueeze::<3>()
            .repeat_dim(0, self.members())
    }

    /// Q (N, B, 1), each hidden layer's output handed to `hidden` on the way.
    fn run(
        &self,
        state: Tensor<2>,
        action: Tensor<2>,
        mut hidden: impl FnMut(&Tensor<3>),
    ) -> Tensor<3> {
        let last = self.layers.len() - 1;
        let mut h = self.input(state, action);
        for layer in &self.layers[..last] {
            h = layer.forward_relu(h);
            hidden(&h);
        }
        self.layers[last].forward(h)
    }

    pub fn forward_masks(&self, state: Tensor<2>, action: Tensor<2>) -> EnsembleForward {
        let mut masks = Vec::with_capacity(self.layers.len() - 1);
        // relu(z) > 0 exactly where z > 0.
        let q = self.run(state, action, |h| {
            masks.push(h.clone().greater_elem(0.0).float())
        });
        EnsembleForward { q, masks }
    }

    /// Q_i(s, a), (N, B, 1).
    pub fn forward(&self, state: Tensor<2>, action: Tensor<2>) -> Tensor<3> {
        self.run(state, action, |_| {})
    }

    /// min_i Q_i(s, a), (B, 1).
    pub fn min(&self, state: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let b = state.dims()[0];
        self.forward(state, action).min_dim(0).reshape([b, 1])
    }

    /// ∇_a Q_i(s, a) of every member at the forward pass whose masks are given, (N, B, A):
    /// the backward pass written out, differentiable in the weights (module docs).
    pub fn action_gradient(&self, masks: &[Tensor<3>], action_dim: usize) -> Tensor<3> {
        let last = self.layers.len() - 1;
        assert!(
            last >= 1 && masks.len() == last,
            "one mask per hidden layer"
        );
        let weight = |l: usize| self.layers[l].weight.val();
        // ∂Q/∂z_{L−1} = m_{L−1} ⊙ W_Lᵀ, (N, B, H) by broadcasting the (N, 1, H) row.
        let mut g = masks[last - 1].clone() * weight(last).swap_dims(1, 2);
        for l in (1..last).rev() {
            g = members_matmul_transposed(g, weight(l)) * masks[l - 1].clone();
        }
        let w0 = weight(0);
        let d_in = w0.dims()[1];
        members_matmul_transposed(g, w0.narrow(1, d_in - action_dim, action_dim))
    }
}

impl EnsembleCritic {
    /// N members `dims[0] → … → dims[last]`, initialised as lifelong_rl's
    /// `ParallelizedEnsembleFlattenMLP`.
    pub fn new(n: usize, dims: &[usize], rng: &mut impl Rng, device: &Device) -> Self {
        let last = dims.len() - 2;
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(l, w)| {
                let (mut weight, mut bias) = (Vec::new(), Vec::new());
                for _ in 0..n {
                    let out = (l == last).then_some(3e-3);
                    let (wm, bm) = rlkit_layer(w[0], w[1], w[0], out, rng);
                    weight.extend(wm);
                    bias.extend(bm);
                }
                EnsembleLinear {
                    weight: Param::from_data(TensorData::new(weight, [n, w[0], w[1]]), device),
                    bias: Param::from_data(TensorData::new(bias, [n, 1, w[1]]), device),
                }
            })
            .collect();
        EnsembleCritic { layers }
    }
}
