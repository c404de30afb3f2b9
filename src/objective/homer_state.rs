//! HOMER on state (the BPR paper's time-contrastive baseline with k = 1, on D4RL): the state
//! encoder on s and on s' of a transition, u = R(FiLM(φ(s); a)) and u' = R(φ(s')) with the pixel
//! objective's FiLM block and residual block (`contrastive.rs`), and InfoNCE over the batch with
//! the matching s' on the diagonal. A D4RL transition carries its own next state, so k = 1
//! needs no episode of frames; DRIML's k = 5 would (and stays pixel-only).
//!
//! Choices where the paper is silent: the encoder is BPR-on-state's (3 × Linear-256, ReLU); FiLM
//! and the residual block in the 256-d feature space, PyTorch's default init as the other state
//! networks (the pixel blocks use DrQ-v2's orthogonal one); DRIML's scoring (S/√d soft-clipped
//! to 10·tanh(·/10)), the pixel default, since a temperature on 256-d ReLU features saturates
//! the softmax; one Adam over encoder and blocks.

use super::contrastive::{infonce_loss, ContrastScoring, Film, Residual};
use super::state_source::StateSource;
use super::Moving;
use crate::model::init::fan_in_uniform_linear;
use crate::model::state_encoder::StateEncoder;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Encoder, FiLM and residual block: one module, so one optimizer steps them all.
#[derive(Module, Debug)]
pub struct HomerStateNets {
    pub encoder: StateEncoder,
    pub film: Film,
    pub residual: Residual,
}

impl HomerStateNets {
    /// The encoder first, then FiLM (scale, shift) and the residual block (inner, outer), from
    /// one generator.
    pub fn new(shape: super::StateShape, rng: &mut impl Rng, device: &Device) -> Self {
        let encoder = shape.encoder(rng, device);
        let super::StateShape {
            action_dim,
            feature_dim,
            ..
        } = shape;
        let mut layer = |i, o| fan_in_uniform_linear(i, o, rng, device);
        let film = Film {
            scale: layer(action_dim, feature_dim),
            shift: layer(action_dim, feature_dim),
        };
        let residual = Residual {
            inner: layer(feature_dim, feature_dim),
            outer: layer(feature_dim, feature_dim),
        };
        HomerStateNets {
            encoder,
            film,
            residual,
        }
    }

    /// InfoNCE of (u, u') on normalised states, DRIML's scoring.
    pub fn loss(&self, state: Tensor<2>, next_state: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        let u = self
            .residual
            .forward(self.film.forward(self.encoder.forward(state), action));
        let u_next = self.residual.forward(self.encoder.forward(next_state));
        // The temperature is unused under DRIML's scoring.
        infonce_loss(u, u_next, ContrastScoring::Driml, 1.0)
    }
}

pub struct HomerState {
    pub nets: Moving<HomerStateNets>,
    pub lr: f64,
}

impl<'s> super::PretrainObjective<StateSource<'s>> for HomerState {
    type Encoder = StateEncoder;
    fn update(
        &mut self,
        source: &StateSource<'s>,
        rng: &mut ChaCha8Rng,
        optim: &mut ModuleOptimizer,
    ) -> Tensor<1> {
        let (s, s2, a) = source.transitions(rng);
        let lr = self.lr;
        self.nets.update(|nets| {
            let loss = nets.loss(s, s2, a);
            super::adam_step(nets, loss, optim, lr)
        })
    }
    fn encoder(&self) -> &StateEncoder {
        &self.nets.get().encoder
    }
    fn save(&self, dir: &Path) -> anyhow::Result<()> {
        crate::checkpoint::save_moving(&self.nets, dir, "model")
    }
    fn load(&mut self, dir: &Path) -> anyhow::Result<()> {
        crate::checkpoint::load_moving(&mut self.nets, dir, "model")
    }
}
