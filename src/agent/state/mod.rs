//! The state backbones (TD3+BC, CQL, EDAC: one file each, the algorithm top to bottom) and
//! what they share with each other and with the behaviour SAC: the batch, the tanh-Gaussian
//! policy and its log-σ bounds, the learnt temperature, and [`StateLearner`], the one interface
//! the state training loop, the benches and the tests drive every backbone through.

pub mod cql;
pub mod edac;
pub mod td3bc;

use crate::behaviour::mlp::DenseLayer;
use crate::model::heads::Mlp;
use anyhow::Result;
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One batch of transitions, (B, ·) each; `not_done` = 1 − terminal.
pub struct StateBatch {
    pub state: Tensor<2>,
    pub action: Tensor<2>,
    pub reward: Tensor<2>,
    pub next_state: Tensor<2>,
    pub not_done: Tensor<2>,
}

pub use crate::model::gaussian::{GaussianPolicy, LogDet, LogScalar, TanhGaussianForm};

/// How CQL's networks are initialised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NetInit {
    /// rlkit's `Mlp` (`rlkit/torch/networks.py`, `pytorch_util.fanin_init`): hidden weights
    /// U(±1/√fan) with fan the layer's *output* width (`weight.size(0)` of a torch Linear), biases
    /// 0.1, the last layer U(±3e-3) for a Q and U(±1e-3) for the policy's μ and log σ heads
    /// (`TanhGaussianPolicy(init_w=1e-3)`).
    Rlkit,
    /// PyTorch's default `nn.Linear` init (what vbpr's CQL used before it followed the authors).
    Torch,
}

/// How a backbone's target Q networks start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetStart {
    /// Drawn as networks of their own, as the authors' code builds `target_qf1/2` (rlkit) and
    /// `group_init(2, …)`'s second ensemble (lifelong_rl); Polyak averaging pulls them onto
    /// the online Qs within a few thousand updates.
    Separate,
    /// Copies of the online Qs (most later code, e.g. CORL).
    Copy,
}

/// The temperature loss of rlkit (CQL, EDAC): −mean(log α · (log π + H̄)) with log π detached.
pub fn alpha_loss(log_alpha: &LogScalar, log_pi: Tensor<2>, target_entropy: f64) -> Tensor<1> {
    -(log_alpha.log.val().unsqueeze::<2>() * log_pi.detach().add_scalar(target_entropy)).mean()
}

/// The scalars of one update, read back for the metrics line.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepValues {
    pub critic_loss: f64,
    /// The actor's (policy's) loss, on the updates that step it.
    pub actor_loss: Option<f64>,
    /// TD3+BC's actor updates: mean Q1(s, π(s)), its max, and the BC error.
    pub actor_terms: Option<[f64; 3]>,
    /// CQL's regulariser, before α'.
    pub cql: Option<f64>,
    /// EDAC's ensemble-gradient diversity term, before η.
    pub diversity: Option<f64>,
}

/// A state backbone as the training loop sees it: an update on a batch, the deterministic
/// policy's layers, and its checkpoint.
pub trait StateLearner {
    /// One update on `batch`, its noise drawn from `rng` after the batch.
    fn step(&mut self, batch: &StateBatch, rng: &mut ChaCha8Rng, device: &Device) -> StepValues;
    /// The deterministic policy's layers (TD3+BC's actor; CQL's and EDAC's tanh of the
    /// Gaussian's mean, the first |A| outputs).
    fn policy_layers(&self) -> Vec<DenseLayer>;
    /// Networks, targets, temperatures and optimizers into `dir` (`&mut`: one list of parts
    /// is walked for saving and for loading).
    fn save(&mut self, dir: &Path) -> Result<()>;
    /// Everything `save` wrote, and the update count to go on from.
    fn load(&mut self, dir: &Path, updates: u64) -> Result<()>;
}

/// `StateLearner::save` and `load` for a backbone whose checkpoint is its `parts` list and whose
/// update count is its `updates` field.
macro_rules! checkpoint_by_parts {
    () => {
        fn save(&mut self, dir: &std::path::Path) -> anyhow::Result<()> {
            self.parts(&mut crate::model::params::SaveParts(dir))
        }
        fn load(&mut self, dir: &std::path::Path, updates: u64) -> anyhow::Result<()> {
            self.parts(&mut crate::model::params::LoadParts(dir))?;
            self.updates = updates;
            Ok(())
        }
    };
}
pub(crate) use checkpoint_by_parts;

/// A logged scalar read back.
pub fn scalar(t: Tensor<1>) -> f64 {
    t.into_scalar::<f32>() as f64
}

/// Dense layers of an MLP, for a policy file.
pub fn dense_layers(mlp: &Mlp) -> Vec<DenseLayer> {
    mlp.layers
        .iter()
        .map(crate::behaviour::mlp::dense_layer)
        .collect()
}
