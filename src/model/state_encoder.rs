//! The state encoders of the BPR paper's D4RL half, one per family of the authors' code
//! ([`StateEncoderArch`]):
//! - `td3bc` (`TD3_BC_pretrain.py`): Linear(d, 256)–ReLU–Linear(256, 256)–ReLU–Linear(256, 256)–
//!   ReLU (a final ReLU, not the pixel encoder's LayerNorm–tanh), PyTorch's default layer
//!   initialisation, on normalised states (the dataset's mean and std, with D4RL/TD3+BC's
//!   ε = 1e-3 on the std);
//! - `rlkit` (the CQL and EDAC code's `embedder = Mlp([256], 256, obs_dim)`): Linear(d, 256)–
//!   ReLU–Linear(256, 256), a linear output, rlkit's `Mlp` initialisation, on raw states.
//!
//! The card keeps the architecture and the normaliser (mean 0 and std 1 for raw states), so that
//! an agent and an evaluation read states exactly as pretraining did.

use super::heads::rlkit_mlp;
use super::heads::Mlp;
use super::init::fan_in_uniform_linear;
use crate::checkpoint::{load_module, save_module};
use anyhow::{bail, Result};
use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const STATE_ENCODER_NAME: &str = "state_encoder";
pub const STATE_ENCODER_CARD: &str = "state_encoder.json";

/// Which of the authors' state encoders (and BPR predictors) a run builds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StateEncoderArch {
    /// TD3+BC's: two hidden layers and a ReLU after the output; predictor 2×256, PyTorch init.
    #[default]
    Td3bc,
    /// CQL's and EDAC's (rlkit `Mlp`): one hidden layer, a linear output; predictor 3×256.
    Rlkit,
}

impl StateEncoderArch {
    pub fn name(self) -> &'static str {
        match self {
            Self::Td3bc => "td3bc",
            Self::Rlkit => "rlkit",
        }
    }

    /// The BPR predictor that goes with the encoder: `feature_dim → … → action_dim` (the loss
    /// applies its tanh), drawn after the encoder from the same generator.
    pub fn predictor(
        self,
        feature_dim: usize,
        hidden: usize,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Mlp {
        match self {
            Self::Td3bc => Mlp::from_dims(&[feature_dim, hidden, hidden, action_dim], |i, o| {
                fan_in_uniform_linear(i, o, rng, device)
            }),
            Self::Rlkit => rlkit_mlp(
                &[feature_dim, hidden, hidden, hidden, action_dim],
                3e-3,
                rng,
                device,
            ),
        }
    }
}

#[derive(Module, Debug)]
pub struct StateEncoder {
    pub net: Mlp,
    #[module(skip)]
    pub arch: StateEncoderArch,
}

impl StateEncoder {
    /// `obs_dim → hidden (→ hidden) → feature_dim`, as `arch` builds it.
    pub fn new(
        obs_dim: usize,
        hidden: usize,
        feature_dim: usize,
        arch: StateEncoderArch,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let net = match arch {
            StateEncoderArch::Td3bc => {
                Mlp::from_dims(&[obs_dim, hidden, hidden, feature_dim], |i, o| {
                    fan_in_uniform_linear(i, o, rng, device)
                })
            }
            StateEncoderArch::Rlkit => {
                rlkit_mlp(&[obs_dim, hidden, feature_dim], 3e-3, rng, device)
            }
        };
        StateEncoder { net, arch }
    }

    pub fn forward(&self, state: Tensor<2>) -> Tensor<2> {
        match self.arch {
            StateEncoderArch::Td3bc => relu(self.net.forward(state)),
            StateEncoderArch::Rlkit => self.net.forward(state),
        }
    }

    /// Features of `rows` normalised states (row-major), in chunks, without a graph.
    pub fn features(&self, states: &[f32], rows: usize, device: &Device) -> Vec<f32> {
        let d = states.len().checked_div(rows).unwrap_or(0);
        let encoder = self.clone().no_grad();
        let mut out = Vec::new();
        for start in (0..rows).step_by(4096) {
            let n = (rows - start).min(4096);
            let x = crate::data::tensors::matrix(&states[start * d..][..n * d], n, d, device);
            out.extend(crate::data::tensors::to_vec(encoder.forward(x)));
        }
        out
    }
}

/// What a pretrained state encoder is: shapes, how it was trained, and the state normaliser.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StateEncoderCard {
    pub obs_dim: usize,
    /// Cards written before the rlkit encoder existed are TD3+BC's.
    #[serde(default)]
    pub architecture: StateEncoderArch,
    /// The backbone whose authors pair this encoder with it (`vbpr pretrain --for`).
    #[serde(default = "td3bc_name")]
    pub paired_with: String,
    pub hidden_dim: usize,
    pub feature_dim: usize,
    pub objective: String,
    pub dataset: String,
    pub steps: u64,
    pub seed: u64,
    pub state_mean: Vec<f32>,
    pub state_std: Vec<f32>,
    pub vbpr_version: String,
}

fn td3bc_name() -> String {
    "td3bc".into()
}

/// Save the encoder and its card in `dir`.
pub fn save_state_encoder(
    encoder: &StateEncoder,
    card: &StateEncoderCard,
    dir: &Path,
) -> Result<()> {
    save_module(encoder, dir, STATE_ENCODER_NAME)?;
    crate::config::write_json(&dir.join(STATE_ENCODER_CARD), card)
}

/// Load a `vbpr pretrain --obs state` run's encoder and card.
pub fn load_state_encoder(run: &Path, device: &Device) -> Result<(StateEncoder, StateEncoderCard)> {
    let card_path = run.join(STATE_ENCODER_CARD);
    if !card_path.is_file() {
        bail!(
            "{}: no {STATE_ENCODER_CARD}: not a finished `vbpr pretrain --obs state` run",
            run.display()
        );
    }
    let card: StateEncoderCard = crate::config::load_json(&card_path)?;
    if card.state_mean.len() != card.obs_dim || card.state_std.len() != card.obs_dim {
        bail!(
            "{}: the normaliser does not match obs_dim {}",
            card_path.display(),
            card.obs_dim
        );
    }
    let mut rng = crate::rng::rng_for(0, crate::rng::stream::INIT, 0);
    let shape = StateEncoder::new(
        card.obs_dim,
        card.hidden_dim,
        card.feature_dim,
        card.architecture,
        &mut rng,
        device,
    );
    Ok((load_module(shape, run, STATE_ENCODER_NAME)?, card))
}

/// Normalise rows of states in place: (s − mean) / std.
pub fn normalize_states(states: &mut [f32], mean: &[f32], std: &[f32]) {
    let d = mean.len();
    for row in states.chunks_exact_mut(d) {
        for ((x, m), s) in row.iter_mut().zip(mean).zip(std) {
            *x = (*x - m) / s;
        }
    }
}
