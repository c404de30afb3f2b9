//! What a state run writes: its `eval.jsonl` and `metrics.jsonl` lines, its summary, and the
//! policy file it is evaluated with (encoder and actor layers as plain numbers).

use crate::behaviour::mlp::{DenseLayer, MlpPolicyFile};
use crate::model::state_encoder::{normalize_states, StateEncoderArch};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// One line of a state agent's `eval.jsonl` (read back by `report::state`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StateEvalLine {
    pub step: u64,
    pub env: String,
    pub returns: Vec<f64>,
    /// Each episode's steps (a return of −4 over 12 steps: the agent fell at once). Lines
    /// written before it have none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lengths: Vec<u64>,
    pub return_mean: f64,
    /// D4RL's normalised score of each episode's return, and their mean.
    pub normalized_scores: Vec<f64>,
    pub normalized_score: f64,
    pub wall_s: f64,
}

/// One line of a state agent's `metrics.jsonl`: means over the updates since the last line.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StateAgentLine {
    pub step: u64,
    pub critic_loss: f64,
    pub actor_loss: Option<f64>,
    /// CQL's regulariser (mean of the two Qs'), before α'.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cql: Option<f64>,
    /// EDAC's ensemble-gradient diversity term, before η.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_diversity: Option<f64>,
    /// Co-training: the encoder's BPR loss.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bpr_loss: Option<f64>,
    /// TD3+BC, over the line's actor updates: the mean of Q1(s, π(s)) (the scale λ = α/mean|Q|
    /// divides by), its largest value, and the behaviour-cloning error mse(π(s), a).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_mean: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bc: Option<f64>,
    pub wall_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StateTrainSummary {
    pub updates: u64,
    pub updates_per_s: f64,
    pub last_eval: Option<StateEvalLine>,
    pub device: String,
    pub out_dir: PathBuf,
}

/// The policy a state agent evaluates with: normaliser, then the encoder's and the actor's
/// layers (ReLU between every two, tanh on the output).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StatePolicyFile {
    pub state_mean: Vec<f32>,
    pub state_std: Vec<f32>,
    pub mlp: MlpPolicyFile,
}

impl StatePolicyFile {
    pub fn act(&self, state: &[f32]) -> Vec<f32> {
        let mut x = state.to_vec();
        normalize_states(&mut x, &self.state_mean, &self.state_std);
        self.mlp.act(&x)
    }
}

/// The evaluated policy's layers: the encoder's, then the actor's. The rlkit encoder ends in a
/// linear layer, which is folded into the actor's first (the file puts a ReLU between every two
/// layers; TD3+BC's encoder ends in that ReLU).
pub(super) fn chain_layers(
    mut encoder: Vec<DenseLayer>,
    arch: StateEncoderArch,
    actor: Vec<DenseLayer>,
) -> Vec<DenseLayer> {
    let mut actor = actor.into_iter();
    if arch == StateEncoderArch::Rlkit {
        if let (Some(last), Some(first)) = (encoder.pop(), actor.next()) {
            encoder.push(last.then(&first));
        }
    }
    encoder.extend(actor);
    encoder
}
