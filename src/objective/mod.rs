//! Training objectives and representation diagnostics. BPR (`bpr.rs`) and, to compare as the
//! BPR paper does (its Figure 4), the baselines it pretrains the same encoder with: the
//! time-contrastive HOMER (k = 1) and DRIML (k = 5) (`contrastive.rs`), CURL (`curl.rs`), an
//! inverse model (`inverse.rs`) and SGI (`sgi.rs`, whose goal-conditioned RL trains with
//! TD3+BC's losses, `td3bc.rs`, which DrQ+BC's agent uses too); on state, BPR
//! (`bpr_state.rs`), the inverse model (`inverse_state.rs`) and HOMER (`homer_state.rs`).
//!
//! Every objective is one [`PretrainObjective`]: its file holds its networks, how it draws its
//! batch (from the frame store, [`BatchSource`], or the state table,
//! [`state_source::StateSource`]) and its update, with its hyperparameters bound when it is
//! built ([`Objective::build`], [`Objective::build_state`]); `train::pretrain` and
//! `train::state` only drive it. A new objective is one file and one arm of [`Objective`] and
//! of a build.

pub mod bpr;
pub mod bpr_state;
pub mod card;
pub mod contrastive;
pub mod curl;
pub mod effective_dim;
pub mod homer_state;
pub mod inverse;
pub mod inverse_state;
pub mod sgi;
pub mod state_source;
pub mod td3bc;

pub use bpr::bpr_loss;
pub use effective_dim::{effective_dimension, paper_zeta, rank, singular_values, Rank};

use crate::data::gpu_batch::GpuFrameStore;
use crate::data::{tensors, FrameStore};
use crate::model::{Encoder, EncoderConfig, Layout};
use anyhow::Result;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The representation objective `vbpr pretrain --objective` trains the encoder with.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Behavior Prior Representation: predict the direction of the dataset's action.
    #[default]
    Bpr,
    /// DRIML: InfoNCE between (s_t, a_t) and s_{t+5}.
    Driml,
    /// HOMER: InfoNCE between (s_t, a_t) and s_{t+1}.
    Homer,
    /// CURL: contrast two shifts of one observation against an EMA key encoder.
    Curl,
    /// Inverse model: predict a_t from (s_t, s_{t+1}).
    Inverse,
    /// SGI: self-prediction + inverse model + goal-conditioned RL (TD3 twin critic, TD3+BC actor).
    Sgi,
}

impl Objective {
    pub fn name(self) -> &'static str {
        match self {
            Objective::Bpr => "bpr",
            Objective::Driml => "driml",
            Objective::Homer => "homer",
            Objective::Curl => "curl",
            Objective::Inverse => "inverse",
            Objective::Sgi => "sgi",
        }
    }

    /// How many steps ahead the second observation of a sample lies, for the objectives that
    /// pair two time steps of an episode.
    pub fn ahead(self) -> Option<usize> {
        match self {
            Objective::Homer | Objective::Inverse | Objective::Sgi => Some(1),
            Objective::Driml => Some(5),
            Objective::Bpr | Objective::Curl => None,
        }
    }
}

/// Where an objective draws its batches: the frame store (and its copy on the device, for the
/// batches the shader assembles), the batch size and the random-shift augmentation.
pub struct BatchSource<'a> {
    pub store: &'a FrameStore,
    pub gpu: Option<&'a GpuFrameStore>,
    pub batch_size: usize,
    pub augment: bool,
    pub pad: usize,
    pub device: &'a Device,
}

impl BatchSource<'_> {
    /// (B, C, H, W) pixels of a batch's observation bytes.
    pub fn pixels(&self, bytes: &[u8]) -> Tensor<4> {
        let (c, size) = (self.store.obs_channels(), self.store.image_size());
        tensors::pixels(bytes, [self.batch_size, c, size, size], self.device)
    }

    /// (B, A) actions.
    pub fn actions(&self, values: &[f32]) -> Tensor<2> {
        tensors::matrix(
            values,
            self.batch_size,
            self.store.action_dim(),
            self.device,
        )
    }

    /// A time pair for the objectives that pair s_t with s_{t+ahead} (HOMER, DRIML, the inverse
    /// model, SGI): (obs_t, obs_{t+ahead}, a_t, sample ids), one shift each when augmenting.
    pub fn time_pair(
        &self,
        rng: &mut ChaCha8Rng,
        ahead: usize,
    ) -> (Tensor<4>, Tensor<4>, Tensor<2>, Vec<usize>) {
        let (b, pad) = (self.batch_size, self.pad);
        let ids = self
            .store
            .sample_ids_ahead(rng, b, ahead)
            .expect("checked at setup: some episode is long enough");
        let shifts = self.augment.then(|| {
            (
                crate::data::sample_shifts(rng, b, pad),
                crate::data::sample_shifts(rng, b, pad),
            )
        });
        let batch = self.store.batch_ahead(
            &ids,
            ahead,
            shifts.as_ref().map(|(x, y)| (x.as_slice(), y.as_slice())),
            pad,
        );
        (
            self.pixels(&batch.obs),
            self.pixels(&batch.next_obs),
            self.actions(&batch.action),
            ids,
        )
    }
}

/// The hyperparameters objectives are built with (from `configs/pretrain.json`).
#[derive(Clone, Copy, Debug)]
pub struct ObjectiveSettings {
    pub lr: f64,
    /// BPR only: where its predictor reads the encoder.
    pub layout: Layout,
    pub predictor_hidden: usize,
    pub curl_tau: f64,
    pub curl_features: curl::CurlFeatures,
    pub sgi_tau: f64,
    pub contrast_scoring: contrastive::ContrastScoring,
    pub contrast_temperature: f64,
}

/// A pretraining objective: the encoder it trains and its own networks, drawing its batches
/// from `S` — the frame store for pixels ([`BatchSource`]), the dataset's state table on state
/// ([`state_source::StateSource`]). One file per objective implements it; the loops only drive it.
pub trait PretrainObjective<S> {
    /// The encoder it trains (what the agents later read).
    type Encoder;
    /// One update: draw this objective's batch from `source` with `rng` (the update's
    /// generator), its loss, backward and one step of `optim`. Returns the loss (detached).
    fn update(
        &mut self,
        source: &S,
        rng: &mut ChaCha8Rng,
        optim: &mut ModuleOptimizer,
    ) -> Tensor<1>;
    fn encoder(&self) -> &Self::Encoder;
    /// Save every network into a checkpoint folder, and load them back.
    fn save(&self, dir: &Path) -> Result<()>;
    fn load(&mut self, dir: &Path) -> Result<()>;
}

/// A pixel objective, whatever the borrow of its frame store.
pub type PixelObjective = dyn for<'a> PretrainObjective<BatchSource<'a>, Encoder = Encoder>;

pub use crate::optim::Moving;

/// Backward of `loss` and one step of `optim` over the whole `model`.
pub fn adam_step<M: burn::module::Module>(
    model: M,
    loss: Tensor<1>,
    optim: &mut ModuleOptimizer,
    lr: f64,
) -> (M, Tensor<1>) {
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    (optim.step(lr, model, grads), loss.detach())
}

/// The `encoder`/`save`/`load` of an objective whose networks are one `Moving` field `model`
/// with an `encoder` inside.
macro_rules! moving_model_objective {
    () => {
        type Encoder = crate::model::Encoder;
        fn encoder(&self) -> &crate::model::Encoder {
            &self.model.get().encoder
        }
        fn save(&self, dir: &std::path::Path) -> anyhow::Result<()> {
            crate::checkpoint::save_moving(&self.model, dir, "model")
        }
        fn load(&mut self, dir: &std::path::Path) -> anyhow::Result<()> {
            crate::checkpoint::load_moving(&mut self.model, dir, "model")
        }
    };
}
pub(crate) use moving_model_objective;

impl Objective {
    /// The objective's networks from `rng` (the encoder first), its hyperparameters bound.
    pub fn build(
        self,
        s: &ObjectiveSettings,
        enc: &EncoderConfig,
        action_dim: usize,
        rng: &mut impl rand::Rng,
        device: &Device,
    ) -> Box<PixelObjective> {
        match self {
            Objective::Bpr => Box::new(bpr::BprObjective::new(s, enc, action_dim, rng, device)),
            Objective::Inverse => Box::new(inverse::InverseObjective::new(
                s, enc, action_dim, rng, device,
            )),
            Objective::Curl => Box::new(curl::CurlObjective::new(s, enc, rng, device)),
            Objective::Homer | Objective::Driml => Box::new(contrastive::ContrastObjective::new(
                self, s, enc, action_dim, rng, device,
            )),
            Objective::Sgi => Box::new(sgi::SgiObjective::new(s, enc, action_dim, rng, device)),
        }
    }

    /// The objectives that apply on state (`vbpr pretrain --obs state --objective`).
    pub const ON_STATE: [Objective; 3] = [Objective::Bpr, Objective::Inverse, Objective::Homer];

    /// The objective on state: its networks from `rng` (the state encoder first, `hidden`
    /// wide with `feature_dim` features), or a one-line error for one that needs pixels.
    pub fn build_state(
        self,
        shape: StateShape,
        lr: f64,
        rng: &mut impl rand::Rng,
        device: &Device,
    ) -> Result<Box<StateObjective>> {
        Ok(match self {
            Objective::Bpr => Box::new(bpr_state::BprState::new(
                bpr_state::BprStateNets::new(shape, rng, device),
                lr,
            )),
            Objective::Inverse => Box::new(inverse_state::InverseState {
                nets: Moving::new(inverse_state::InverseStateNets::new(shape, rng, device)),
                lr,
            }),
            Objective::Homer => Box::new(homer_state::HomerState {
                nets: Moving::new(homer_state::HomerStateNets::new(shape, rng, device)),
                lr,
            }),
            other => anyhow::bail!(
                "--objective {} needs pixels (image augmentation or episodes of frames); on state: {}",
                other.name(),
                Self::ON_STATE.map(Objective::name).join(", ")
            ),
        })
    }
}

/// The widths a state objective is built with.
#[derive(Clone, Copy, Debug)]
pub struct StateShape {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub hidden: usize,
    pub feature_dim: usize,
    pub arch: crate::model::state_encoder::StateEncoderArch,
}

impl StateShape {
    /// The state encoder of these widths and architecture, drawn first from `rng` (every
    /// state objective builds its own networks after it).
    pub fn encoder(
        &self,
        rng: &mut impl rand::Rng,
        device: &Device,
    ) -> crate::model::state_encoder::StateEncoder {
        crate::model::state_encoder::StateEncoder::new(
            self.obs_dim,
            self.hidden,
            self.feature_dim,
            self.arch,
            rng,
            device,
        )
    }
}

/// A state objective, whatever the borrow of its state table.
pub type StateObjective = dyn for<'a> PretrainObjective<
    state_source::StateSource<'a>,
    Encoder = crate::model::state_encoder::StateEncoder,
>;
