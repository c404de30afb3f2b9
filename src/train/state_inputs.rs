//! What a state backbone reads, chosen by `--encoder`: the dataset's states (normalised for
//! TD3+BC, raw for CQL and EDAC), a frozen pretrained encoder's features of them (computed once,
//! its card checked against the dataset and the backbone), a frozen untrained one's of the same
//! shape (the control), or a co-trained encoder's; and the environment the dataset is
//! evaluated in.

use super::run_folder::StateRunArgs;
use super::state_settings::{StateAgentConfig, StateAlgo, StatePretrainConfig};
use crate::behaviour::mlp::{dense_layer, DenseLayer};
use crate::data::state::StateDataset;
use crate::model::state_encoder::{
    load_state_encoder, normalize_states, StateEncoder, StateEncoderArch, StateEncoderCard,
};
use crate::rng::{rng_for, stream};
use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use std::path::{Path, PathBuf};

/// What a state agent's networks read.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StateEncoderChoice {
    /// The (normalised) state itself.
    Raw,
    /// A `vbpr pretrain --obs state` run, frozen.
    Run(PathBuf),
    /// A fresh state encoder trained by BPR in the same update as the agent, which reads its
    /// features detached (the paper's appendix "TD3+BC Co-training with BPR"; `--cotrain bpr`).
    Cotrain,
    /// The encoder the backbone's authors pair with it (`configs/pretrain-state[-cql|-edac].json`:
    /// architecture, widths, normalisation), drawn from the run's seed and frozen untrained
    /// (`--encoder random`): the control for what any frozen encoder of that shape gives
    /// without BPR.
    Random,
}

impl StateEncoderChoice {
    /// `--encoder` as `vbpr train` parses it: `raw` (or `scratch`) or a pretraining run.
    pub fn from_choice(c: &super::EncoderChoice) -> Result<Self> {
        Ok(match c {
            super::EncoderChoice::Scratch => Self::Raw,
            super::EncoderChoice::Pretrained(p) if p.as_os_str() == "raw" => Self::Raw,
            super::EncoderChoice::Pretrained(p) => Self::Run(p.clone()),
            super::EncoderChoice::Random => Self::Random,
        })
    }
}

impl std::fmt::Display for StateEncoderChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Raw => f.write_str("raw"),
            Self::Run(p) => write!(f, "{}", p.display()),
            Self::Cotrain => f.write_str("cotrain:bpr"),
            Self::Random => f.write_str("random"),
        }
    }
}

/// What the backbone reads: the dataset's states and next states (normalised, or the frozen
/// encoder's features of them), the normaliser, and the encoder's layers for the policy file.
pub(super) struct Inputs {
    pub(super) states: Vec<f32>,
    pub(super) next_states: Vec<f32>,
    pub(super) mean: Vec<f32>,
    pub(super) std: Vec<f32>,
    pub(super) encoder_layers: Vec<DenseLayer>,
    pub(super) encoder_arch: StateEncoderArch,
    /// Width of a batch's states (the raw state's for co-training, whose encoder runs per batch).
    pub(super) batch_dim: usize,
    /// Width of what the backbone reads.
    pub(super) input_dim: usize,
    pub(super) encoder_card: Option<StateEncoderCard>,
}

impl Inputs {
    pub(super) fn new(
        ds: &StateDataset,
        args: &StateRunArgs,
        algo: StateAlgo,
        cfg: &StateAgentConfig,
        encoder: &StateEncoderChoice,
        cotrain_cfg: &StatePretrainConfig,
        device: &Device,
    ) -> Result<Self> {
        let d = ds.obs_dim;
        let (mut states, mut next_states) = (ds.observations.clone(), ds.next_observations.clone());
        let raw = |mean: Vec<f32>, std: Vec<f32>, input_dim: usize, arch| Inputs {
            states: Vec::new(),
            next_states: Vec::new(),
            mean,
            std,
            encoder_layers: Vec::new(),
            encoder_arch: arch,
            batch_dim: d,
            input_dim,
            encoder_card: None,
        };
        let mut inputs = match encoder {
            StateEncoderChoice::Cotrain => {
                let (mean, std) = ds.normalizer();
                raw(mean, std, cotrain_cfg.feature_dim, cotrain_cfg.architecture)
            }
            StateEncoderChoice::Raw if cfg.normalize_states.get(algo) => {
                let (mean, std) = ds.normalizer();
                raw(mean, std, d, StateEncoderArch::default())
            }
            StateEncoderChoice::Raw => {
                raw(vec![0.0; d], vec![1.0; d], d, StateEncoderArch::default())
            }
            StateEncoderChoice::Run(run) => {
                let (enc, card) = load_state_encoder(run, device)?;
                check_encoder(run, &card, ds, args, algo)?;
                return Ok(Self::frozen(ds, &enc, card, device));
            }
            StateEncoderChoice::Random => {
                let (enc, card) = random_encoder(ds, args, algo, cfg.seed, device)?;
                return Ok(Self::frozen(ds, &enc, card, device));
            }
        };
        normalize_states(&mut states, &inputs.mean, &inputs.std);
        normalize_states(&mut next_states, &inputs.mean, &inputs.std);
        inputs.states = states;
        inputs.next_states = next_states;
        Ok(inputs)
    }
}

impl Inputs {
    /// What a frozen encoder gives the backbone: its features of every (normalised) dataset
    /// state and next state, computed once.
    fn frozen(
        ds: &StateDataset,
        enc: &StateEncoder,
        card: StateEncoderCard,
        device: &Device,
    ) -> Self {
        let (mut states, mut next_states) = (ds.observations.clone(), ds.next_observations.clone());
        normalize_states(&mut states, &card.state_mean, &card.state_std);
        normalize_states(&mut next_states, &card.state_mean, &card.state_std);
        Inputs {
            states: enc.features(&states, ds.len(), device),
            next_states: enc.features(&next_states, ds.len(), device),
            mean: card.state_mean.clone(),
            std: card.state_std.clone(),
            encoder_layers: enc.net.layers.iter().map(dense_layer).collect(),
            encoder_arch: card.architecture,
            batch_dim: card.feature_dim,
            input_dim: card.feature_dim,
            encoder_card: Some(card),
        }
    }
}

/// The random-encoder control: the encoder `vbpr pretrain --obs state --for <algo>` would
/// train (its shipped settings: architecture, widths, whether states are normalised), drawn
/// from the run's seed on a generator of its own (not the agent's, whose draws it would
/// otherwise repeat), with a card like a pretrained one's (`objective: random`, 0 updates).
pub fn random_encoder(
    ds: &StateDataset,
    args: &StateRunArgs,
    algo: StateAlgo,
    seed: u64,
    device: &Device,
) -> Result<(StateEncoder, StateEncoderCard)> {
    let pcfg = StatePretrainConfig::load_for(algo, None)?;
    let d = ds.obs_dim;
    let (state_mean, state_std) = if pcfg.normalize_states {
        ds.normalizer()
    } else {
        (vec![0.0; d], vec![1.0; d])
    };
    let mut rng = rng_for(seed, stream::INIT, RANDOM_ENCODER_DRAW);
    let enc = StateEncoder::new(
        d,
        pcfg.hidden_dim,
        pcfg.feature_dim,
        pcfg.architecture,
        &mut rng,
        device,
    );
    let card = StateEncoderCard {
        obs_dim: d,
        architecture: pcfg.architecture,
        paired_with: algo.name().into(),
        hidden_dim: pcfg.hidden_dim,
        feature_dim: pcfg.feature_dim,
        objective: "random".into(),
        dataset: args.dataset.clone(),
        steps: 0,
        seed,
        state_mean,
        state_std,
        vbpr_version: crate::version().into(),
    };
    Ok((enc, card))
}

/// The index of the random encoder's draws in the run's `stream::INIT` (0: the agent's
/// networks, 1: a co-trained BPR encoder's).
const RANDOM_ENCODER_DRAW: u64 = 2;

/// A frozen encoder must take the dataset's states; another dataset's, or another backbone's
/// pairing, is allowed but said.
fn check_encoder(
    run: &Path,
    card: &StateEncoderCard,
    ds: &StateDataset,
    args: &StateRunArgs,
    algo: StateAlgo,
) -> Result<()> {
    if card.obs_dim != ds.obs_dim {
        bail!(
            "{}: encoder takes {}-d states, {} has {}",
            run.display(),
            card.obs_dim,
            ds.path.display(),
            ds.obs_dim
        );
    }
    if card.dataset != args.dataset {
        // Transfer is a question of its own: the report keeps such runs apart (`bpr@<dataset>`)
        // rather than pooling them with the paper's.
        eprintln!(
            "warning: {}: the encoder was pretrained on '{}', this run trains on '{}'",
            run.display(),
            card.dataset,
            args.dataset
        );
    }
    if card.paired_with != algo.name() {
        // An ablation of its own: the authors pair each backbone with its own encoder.
        eprintln!(
            "warning: {}: a {} encoder (pretrained for {}); {}'s authors pair it with \
             `vbpr pretrain --obs state --for {}`",
            run.display(),
            card.architecture.name(),
            card.paired_with,
            algo.name(),
            algo.name()
        );
    }
    Ok(())
}

/// The environment a dataset is evaluated in, its widths checked before training (not at the
/// first evaluation an hour later), and D4RL's reference returns for it.
pub(super) fn evaluation_env(
    ds: &StateDataset,
    args: &StateRunArgs,
) -> Result<(&'static str, (f64, f64))> {
    let env = crate::env::gymnasium_env_for(&ds.env)
        .or_else(|| crate::env::gymnasium_env_for(&args.dataset))
        .with_context(|| {
            format!(
                "{}: no Gymnasium environment for '{}' (one of {})",
                ds.path.display(),
                ds.env,
                crate::env::GYMNASIUM_ENVS.join(", ")
            )
        })?;
    if let Some((obs, act)) = crate::env::gymnasium_dims(env) {
        if (ds.obs_dim, ds.action_dim) != (obs, act) {
            bail!(
                "{}: {}-d states and {}-d actions, but {env} (where the agent is evaluated) has \
                 {obs}-d observations and {act}-d actions",
                ds.path.display(),
                ds.obs_dim,
                ds.action_dim
            );
        }
    }
    let reference = ds
        .reference
        .or_else(|| crate::data::state::d4rl_reference(env))
        .expect("every Gymnasium env vbpr hosts has D4RL reference returns");
    Ok((env, reference))
}
