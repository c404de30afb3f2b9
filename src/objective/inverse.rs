//! Inverse-model objective (the BPR paper's "Inverse" baseline, appendix pseudocode): an MLP on
//! [φ(s_t), φ(s_{t+1})] predicts the action a_t that led from one to the other; the loss is
//! the mean over the batch of ‖a_t − â_t‖₂ (the Euclidean norm, not its square).
//!
//! Choices where the pseudocode is silent: the MLP is BPR's predictor shape on the pair,
//! 512 → 256 → 256 → |A| with ReLU and a tanh output (actions live in [−1, 1]), DrQ-v2's
//! orthogonal init.

use crate::model::{Encoder, Predictor};
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use rand::Rng;

/// mean over the batch of ‖a − â‖₂.
pub fn inverse_loss(action: Tensor<2>, predicted: Tensor<2>) -> Tensor<1> {
    mean_distance(action, predicted)
}

/// mean over rows of ‖x − y‖₂ (SGI's forward and backward errors have this form too).
pub fn mean_distance(x: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    // A tiny floor inside the sqrt keeps the gradient finite at a perfect prediction.
    (x - y).square().sum_dim(1).add_scalar(1e-12).sqrt().mean()
}

#[derive(Module, Debug)]
pub struct InverseModel {
    pub encoder: Encoder,
    pub head: Predictor,
}

impl InverseModel {
    pub fn new(
        encoder: Encoder,
        feature_dim: usize,
        hidden: usize,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        InverseModel {
            encoder,
            head: Predictor::new(2 * feature_dim, hidden, action_dim, rng, device),
        }
    }

    /// The action predicted from the two observations.
    pub fn predict(&self, obs: Tensor<4>, next_obs: Tensor<4>) -> Tensor<2> {
        let z = Tensor::cat(
            vec![self.encoder.forward(obs), self.encoder.forward(next_obs)],
            1,
        );
        self.head.forward(z)
    }

    pub fn loss(&self, obs: Tensor<4>, next_obs: Tensor<4>, action: Tensor<2>) -> Tensor<1> {
        inverse_loss(action, self.predict(obs, next_obs))
    }
}

/// The inverse model as a pretraining objective: (s_t, s_{t+1}) pairs, one Adam over encoder
/// and head.
pub struct InverseObjective {
    model: super::Moving<InverseModel>,
    lr: f64,
}

impl InverseObjective {
    pub fn new(
        s: &super::ObjectiveSettings,
        enc: &crate::model::EncoderConfig,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let encoder = Encoder::new(enc, rng, device);
        let model = InverseModel::new(
            encoder,
            enc.feature_dim,
            s.predictor_hidden,
            action_dim,
            rng,
            device,
        );
        InverseObjective {
            model: super::Moving::new(model),
            lr: s.lr,
        }
    }
}

impl<'s> super::PretrainObjective<super::BatchSource<'s>> for InverseObjective {
    fn update(
        &mut self,
        source: &super::BatchSource,
        rng: &mut rand_chacha::ChaCha8Rng,
        optim: &mut burn::optim::ModuleOptimizer,
    ) -> Tensor<1> {
        let ahead = super::Objective::Inverse.ahead().expect("a time pair");
        let (obs, next, action, _) = source.time_pair(rng, ahead);
        let lr = self.lr;
        self.model.update(|m| {
            let loss = m.loss(obs, next, action);
            super::adam_step(m, loss, optim, lr)
        })
    }
    super::moving_model_objective!();
}
