//! The state encoder of the BPR paper's D4RL half, as the authors' `TD3_BC_pretrain.py` builds
//! it: Linear(d, 256)–ReLU–Linear(256, 256)–ReLU–Linear(256, 256)–ReLU (a final ReLU, not the
//! pixel encoder's LayerNorm–tanh), PyTorch's default layer initialisation. It reads
//! normalised states (the dataset's mean and std, with D4RL/TD3+BC's ε = 1e-3 on the std), which
//! its card keeps so that an agent and an evaluation normalise exactly as pretraining did.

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

#[derive(Module, Debug)]
pub struct StateEncoder {
    pub net: Mlp,
}

impl StateEncoder {
    /// `obs_dim → hidden → hidden → feature_dim`.
    pub fn new(
        obs_dim: usize,
        hidden: usize,
        feature_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        StateEncoder {
            net: Mlp::from_dims(&[obs_dim, hidden, hidden, feature_dim], |i, o| {
                fan_in_uniform_linear(i, o, rng, device)
            }),
        }
    }

    pub fn forward(&self, state: Tensor<2>) -> Tensor<2> {
        relu(self.net.forward(state))
    }

    /// A stand-in with no layers (see `Mlp::empty`).
    pub fn empty() -> Self {
        StateEncoder { net: Mlp::empty() }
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
