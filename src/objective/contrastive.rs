//! Time-contrastive objectives, HOMER (k = 1) and DRIML (k = 5), as the BPR paper's appendix
//! pseudocode has them: the encoder on s_t and s_{t+k} (same episode), a small network with a
//! FiLM block conditioned on a_t and a residual block giving u_t and u_{t+k}, and InfoNCE over
//! the batch: −mean_i log_softmax(S)_{ii} with scores S from u_t u_{t+k}ᵀ.
//!
//! Scoring ([`ContrastScoring`]): by default DRIML's own (its code scales the dot products by
//! 1/√d and soft-clips them, 10·tanh(S/10)); the pseudocode's S/τ with τ = 0.1 is the
//! `temperature` option. On 256-d tanh features S/τ reaches 10²–10³, where the softmax is
//! saturated and the loss's gradient vanishes for all but the hardest negative.
//!
//! Choices where the pseudocode is silent (written here and in the closing note): u_t =
//! R(FiLM(φ(s_t); a_t)) with FiLM(x; a) = γ(a) ⊙ x + β(a), γ and β linear in a, γ initialised
//! around 1; u_{t+k} = R(φ(s_{t+k})) with the same residual block R(x) = x + W₂ relu(W₁ x).

use super::curl::diagonal_nll;
use crate::model::encoder::linear;
use crate::model::linear::forward_rows;
use crate::model::Encoder;
use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use rand::Rng;

/// How HOMER/DRIML turn the dot products u_t·u_{t+k} into InfoNCE logits.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum ContrastScoring {
    /// DRIML's code: S/√d, then the soft clip 10·tanh(·/10).
    #[default]
    Driml,
    /// The BPR paper's pseudocode: S/τ (`contrast_temperature`).
    Temperature,
}

/// DRIML's soft clip of the scores: c·tanh(x/c), c = 10.
pub const DRIML_CLIP: f64 = 10.0;

/// InfoNCE over the batch with the matching pair on the diagonal.
pub fn infonce_loss(
    u_t: Tensor<2>,
    u_tk: Tensor<2>,
    scoring: ContrastScoring,
    temperature: f64,
) -> Tensor<1> {
    let dim = u_t.dims()[1].max(1);
    let scores = u_t.matmul(u_tk.transpose());
    let logits = match scoring {
        ContrastScoring::Temperature => scores.div_scalar(temperature),
        ContrastScoring::Driml => {
            burn::tensor::activation::tanh(scores.div_scalar((dim as f64).sqrt() * DRIML_CLIP))
                .mul_scalar(DRIML_CLIP)
        }
    };
    diagonal_nll(logits)
}

/// FiLM: γ(c) ⊙ x + β(c), with γ(c) = 1 + W_γ c and β(c) = W_β c (so it starts near the
/// identity in x). HOMER/DRIML condition on the action, SGI's goal conditioner on the goal.
#[derive(Module, Debug)]
pub struct Film {
    pub scale: Linear,
    pub shift: Linear,
}

impl Film {
    pub fn new(cond_dim: usize, dim: usize, rng: &mut impl Rng, device: &Device) -> Self {
        Film {
            scale: linear(cond_dim, dim, rng, device),
            shift: linear(cond_dim, dim, rng, device),
        }
    }

    pub fn forward(&self, x: Tensor<2>, cond: Tensor<2>) -> Tensor<2> {
        let gamma = forward_rows(&self.scale, cond.clone()).add_scalar(1.0);
        gamma * x + forward_rows(&self.shift, cond)
    }
}

/// The residual block x + W₂ relu(W₁ x).
#[derive(Module, Debug)]
pub struct Residual {
    pub inner: Linear,
    pub outer: Linear,
}

impl Residual {
    pub fn new(dim: usize, rng: &mut impl Rng, device: &Device) -> Self {
        Residual {
            inner: linear(dim, dim, rng, device),
            outer: linear(dim, dim, rng, device),
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let h = relu(forward_rows(&self.inner, x.clone()));
        x + forward_rows(&self.outer, h)
    }
}

#[derive(Module, Debug)]
pub struct ContrastModel {
    pub encoder: Encoder,
    pub film: Film,
    pub residual: Residual,
}

impl ContrastModel {
    pub fn new(
        encoder: Encoder,
        feature_dim: usize,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        ContrastModel {
            encoder,
            film: Film::new(action_dim, feature_dim, rng, device),
            residual: Residual::new(feature_dim, rng, device),
        }
    }

    /// (u_t, u_{t+k}).
    pub fn embed(
        &self,
        obs: Tensor<4>,
        obs_ahead: Tensor<4>,
        action: Tensor<2>,
    ) -> (Tensor<2>, Tensor<2>) {
        let z_t = self.encoder.forward(obs);
        let z_k = self.encoder.forward(obs_ahead);
        (
            self.residual.forward(self.film.forward(z_t, action)),
            self.residual.forward(z_k),
        )
    }

    pub fn loss(
        &self,
        obs: Tensor<4>,
        obs_ahead: Tensor<4>,
        action: Tensor<2>,
        scoring: ContrastScoring,
        temperature: f64,
    ) -> Tensor<1> {
        let (u_t, u_k) = self.embed(obs, obs_ahead, action);
        infonce_loss(u_t, u_k, scoring, temperature)
    }
}

/// HOMER (k = 1) or DRIML (k = 5) as a pretraining objective: (s_t, a_t, s_{t+k}) triples, one
/// Adam over encoder, FiLM and residual head.
pub struct ContrastObjective {
    model: super::Moving<ContrastModel>,
    ahead: usize,
    lr: f64,
    scoring: ContrastScoring,
    temperature: f64,
}

impl ContrastObjective {
    pub fn new(
        objective: super::Objective,
        s: &super::ObjectiveSettings,
        enc: &crate::model::EncoderConfig,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let encoder = Encoder::new(enc, rng, device);
        ContrastObjective {
            model: super::Moving::new(ContrastModel::new(
                encoder,
                enc.feature_dim,
                action_dim,
                rng,
                device,
            )),
            ahead: objective.ahead().expect("HOMER or DRIML"),
            lr: s.lr,
            scoring: s.contrast_scoring,
            temperature: s.contrast_temperature,
        }
    }
}

impl<'s> super::PretrainObjective<super::BatchSource<'s>> for ContrastObjective {
    fn update(
        &mut self,
        source: &super::BatchSource,
        rng: &mut rand_chacha::ChaCha8Rng,
        optim: &mut burn::optim::ModuleOptimizer,
    ) -> Tensor<1> {
        let (obs, ahead_obs, action, _) = source.time_pair(rng, self.ahead);
        let (lr, scoring, temperature) = (self.lr, self.scoring, self.temperature);
        self.model.update(|m| {
            let loss = m.loss(obs, ahead_obs, action, scoring, temperature);
            super::adam_step(m, loss, optim, lr)
        })
    }
    super::moving_model_objective!();
}
