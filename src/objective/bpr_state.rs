//! BPR on state, the BPR paper's D4RL half, as the authors' code trains it: a state encoder
//! (`model::state_encoder`) and its predictor — TD3+BC's (`TD3_BC_pretrain.py`) Linear(256, 256)–
//! ReLU–Linear(256, 256)–ReLU–Linear(256, |A|)–tanh, or CQL's and EDAC's rlkit
//! `Mlp([256]*3, |A|, output_activation=tanh)` — both stepped by one Adam (PyTorch's defaults;
//! TD3+BC's launch script passes `--opt_predictor True`, which optimises both; the CQL and EDAC
//! trainers' `predictor_optimizer` holds both), on loss = MSE(normalize(predictor(encoder(s))),
//! normalize(a)) — PyTorch's `F.mse_loss`, the mean over the batch *and* the action's
//! components, so 1/|A| of the pixel `bpr_loss` (the same line in all three codes).

use super::bpr::bpr_loss;
use crate::model::heads::Mlp;
use crate::model::state_encoder::StateEncoder;
use crate::optim::{adam, Moving};
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor};
use rand::Rng;

/// Encoder and predictor: one module, so one optimizer steps both.
#[derive(Module, Debug)]
pub struct BprStateNets {
    pub encoder: StateEncoder,
    pub predictor: Mlp,
}

impl BprStateNets {
    /// The encoder first, then the predictor, from one generator (PyTorch's order of
    /// construction in the authors' code).
    pub fn new(shape: super::StateShape, rng: &mut impl Rng, device: &Device) -> Self {
        let encoder = shape.encoder(rng, device);
        let super::StateShape {
            action_dim,
            hidden,
            feature_dim,
            arch,
            ..
        } = shape;
        let predictor = arch.predictor(feature_dim, hidden, action_dim, rng, device);
        BprStateNets { encoder, predictor }
    }

    /// The authors' loss on a batch of normalised states and their actions.
    pub fn loss(&self, state: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        let action_dim = action.dims()[1] as f64;
        let prediction = tanh(self.predictor.forward(self.encoder.forward(state)));
        bpr_loss(prediction, action).div_scalar(action_dim)
    }
}

/// BPR-on-state pretraining: the networks and their learning rate (the optimizer is the
/// loop's).
pub struct BprState {
    pub nets: Moving<BprStateNets>,
    pub lr: f64,
}

impl BprState {
    pub fn new(nets: BprStateNets, lr: f64) -> Self {
        BprState {
            nets: Moving::new(nets),
            lr,
        }
    }

    /// One update on a batch of normalised states and actions; returns the loss (detached).
    /// Co-training calls it directly on the agent's batch.
    pub fn step(
        &mut self,
        state: Tensor<2>,
        action: Tensor<2>,
        optim: &mut ModuleOptimizer,
    ) -> Tensor<1> {
        let loss = self.nets.loss(state, action);
        let mut grads = loss.backward();
        let g = GradientsParams::from_module(&mut grads, self.nets.get());
        self.nets.step(optim, self.lr, g);
        loss.detach()
    }
}

/// An optimizer for a state objective: Adam with PyTorch's ε, as the authors' code.
pub fn state_adam() -> ModuleOptimizer {
    adam(1e-8)
}

impl<'s> super::PretrainObjective<super::state_source::StateSource<'s>> for BprState {
    type Encoder = StateEncoder;
    fn update(
        &mut self,
        source: &super::state_source::StateSource<'s>,
        rng: &mut rand_chacha::ChaCha8Rng,
        optim: &mut ModuleOptimizer,
    ) -> Tensor<1> {
        let (s, a) = source.states_actions(rng);
        self.step(s, a, optim)
    }
    fn encoder(&self) -> &StateEncoder {
        &self.nets.encoder
    }
    fn save(&self, dir: &std::path::Path) -> anyhow::Result<()> {
        crate::checkpoint::save_module(self.nets.get(), dir, "bpr_state")
    }
    fn load(&mut self, dir: &std::path::Path) -> anyhow::Result<()> {
        crate::checkpoint::load_moving(&mut self.nets, dir, "bpr_state")
    }
}
