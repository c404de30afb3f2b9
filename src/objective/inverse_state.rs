//! The inverse-model objective on state (the BPR paper's "Inverse" baseline, on D4RL): an MLP
//! on [φ(s), φ(s')] of a transition predicts its action; the loss is the pixel objective's,
//! the mean over the batch of ‖a − â‖₂. The encoder is BPR-on-state's (`model::state_encoder`),
//! so a run on either plugs into `vbpr train --obs state --encoder RUN` the same way.
//!
//! Choices where the paper is silent (as on pixels): the head is BPR-on-state's predictor
//! shape on the pair, 2·256 → 256 → 256 → |A| with ReLU and a tanh output, PyTorch's default
//! init; one Adam over encoder and head.

use super::inverse::inverse_loss;
use super::state_source::StateSource;
use crate::model::heads::Mlp;
use crate::model::init::fan_in_uniform_linear;
use crate::model::state_encoder::StateEncoder;
use crate::optim::Moving;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Encoder and head: one module, so one optimizer steps both.
#[derive(Module, Debug)]
pub struct InverseStateNets {
    pub encoder: StateEncoder,
    pub head: Mlp,
}

impl InverseStateNets {
    /// The encoder first, then the head, from one generator.
    pub fn new(shape: super::StateShape, rng: &mut impl Rng, device: &Device) -> Self {
        let encoder = shape.encoder(rng, device);
        let super::StateShape {
            action_dim,
            hidden,
            feature_dim,
            ..
        } = shape;
        let head = Mlp::from_dims(&[2 * feature_dim, hidden, hidden, action_dim], |i, o| {
            fan_in_uniform_linear(i, o, rng, device)
        });
        InverseStateNets { encoder, head }
    }

    /// mean ‖a − tanh(head([φ(s), φ(s')]))‖₂ on normalised states.
    pub fn loss(&self, state: Tensor<2>, next_state: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        let z = Tensor::cat(
            vec![
                self.encoder.forward(state),
                self.encoder.forward(next_state),
            ],
            1,
        );
        inverse_loss(action, tanh(self.head.forward(z)))
    }
}

pub struct InverseState {
    pub nets: Moving<InverseStateNets>,
    pub lr: f64,
}

impl<'s> super::PretrainObjective<StateSource<'s>> for InverseState {
    type Encoder = StateEncoder;
    fn update(
        &mut self,
        source: &StateSource<'s>,
        rng: &mut ChaCha8Rng,
        optim: &mut ModuleOptimizer,
    ) -> Tensor<1> {
        let (s, s2, a) = source.transitions(rng);
        let loss = self.nets.loss(s, s2, a);
        let mut grads = loss.backward();
        let g = GradientsParams::from_module(&mut grads, self.nets.get());
        self.nets.step(optim, self.lr, g);
        loss.detach()
    }
    fn encoder(&self) -> &StateEncoder {
        &self.nets.encoder
    }
    fn save(&self, dir: &Path) -> anyhow::Result<()> {
        crate::checkpoint::save_module(self.nets.get(), dir, "inverse_state")
    }
    fn load(&mut self, dir: &Path) -> anyhow::Result<()> {
        crate::checkpoint::load_moving(&mut self.nets, dir, "inverse_state")
    }
}
