//! A trained agent as a policy: what `vbpr train` saves (`policy/policy.json` + `encoder.bpk` +
//! `actor.bpk`), how it is loaded, and how it acts in the env server — the deterministic action
//! tanh(μ) of the encoded frame stack, as V-D4RL evaluates.

use super::agent::{features_of_bytes, ReprKind};
use super::{Actor, Algo, HeadsConfig};
use crate::checkpoint::{load_module, save_module};
use crate::config::write_json;
use crate::data::tensors;
use crate::env::policy::{Policy, PolicyInput};
use crate::model::{Encoder, EncoderConfig};
use crate::rng::{rng_for, stream};
use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PolicyCard {
    pub algo: Algo,
    pub kind: ReprKind,
    pub encoder: EncoderConfig,
    pub heads: HeadsConfig,
    pub task: String,
    pub update: u64,
}

pub const POLICY_DIR: &str = "policy";

/// Write the policy whole into `policy.tmp/`, then swap it in for `policy/`.
pub fn save_policy(out: &Path, card: &PolicyCard, encoder: &Encoder, actor: &Actor) -> Result<()> {
    let tmp = out.join("policy.tmp");
    let dir = out.join(POLICY_DIR);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    save_module(encoder, &tmp, "encoder")?;
    save_module(actor, &tmp, "actor")?;
    write_json(&tmp.join("policy.json"), card)?;
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    std::fs::rename(&tmp, &dir)
        .with_context(|| format!("{}: cannot move policy into place", dir.display()))
}

/// Load a saved policy (a run directory or its `policy/` directory) on `device`.
pub fn load_policy(dir: &Path, device: &Device) -> Result<(PolicyCard, Encoder, Actor)> {
    let dir = if dir.join(POLICY_DIR).join("policy.json").is_file() {
        dir.join(POLICY_DIR)
    } else {
        dir.to_path_buf()
    };
    let card_path = dir.join("policy.json");
    if !card_path.is_file() {
        bail!("{}: no trained policy here (no policy/policy.json; policies are written by `vbpr train`)", dir.display());
    }
    let card: PolicyCard = crate::config::load_json(&card_path)?;
    let mut rng = rng_for(0, stream::INIT, 0);
    let encoder = load_module(
        Encoder::new(&card.encoder, &mut rng, device),
        &dir,
        "encoder",
    )?;
    let actor = load_module(Actor::new(&card.heads, &mut rng, device), &dir, "actor")?;
    Ok((card, encoder, actor))
}

/// A `vbpr train` policy acting on frame stacks.
pub struct TrainedPolicy {
    kind: ReprKind,
    image_size: usize,
    encoder: Encoder,
    actor: Actor,
    device: Device,
}

impl TrainedPolicy {
    /// Load the run's policy on `device`, checking it acts in `action_dim` dimensions.
    pub fn load(dir: &Path, action_dim: usize, device: &Device) -> Result<Self> {
        let (card, encoder, actor) = load_policy(dir, device)?;
        if card.heads.action_dim != action_dim {
            bail!(
                "{}: policy acts in {} dimensions, the task takes {action_dim}",
                dir.display(),
                card.heads.action_dim
            );
        }
        Ok(TrainedPolicy {
            kind: card.kind,
            image_size: card.encoder.image_size,
            encoder,
            actor,
            device: device.clone(),
        })
    }
}

impl Policy for TrainedPolicy {
    fn begin_episode(&mut self, _: u64, _: u64) {}
    fn act(&mut self, input: &PolicyInput) -> Result<Vec<f32>> {
        let bytes = input.frames.stacked();
        let size = self.image_size;
        let shape = [1, bytes.len() / (size * size), size, size];
        let f = features_of_bytes(&self.encoder, self.kind, &bytes, shape, &self.device);
        Ok(tensors::to_vec(self.actor.mean(f)))
    }
}
