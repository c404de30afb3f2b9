//! What a pretrained pixel encoder is (`encoder.json` beside `encoder.bpk` in a `vbpr
//! pretrain` run): its shapes, the layout and the objective it was trained in.

use super::Objective;
use crate::model::{Encoder, EncoderConfig, Layout};
use crate::rng::{rng_for, stream};
use anyhow::Result;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const ENCODER_NAME: &str = "encoder";
pub const ENCODER_FILE: &str = "encoder.bpk";
pub const ENCODER_CONFIG_FILE: &str = "encoder.json";

/// `encoder.json`: the encoder's shapes and the layout it was pretrained in.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct EncoderCard {
    #[serde(flatten)]
    pub config: EncoderConfig,
    /// Absent in runs made before layouts existed: those are the paper's.
    #[serde(default)]
    pub layout: Layout,
    /// The objective that trained it (absent before objectives existed: BPR).
    #[serde(default)]
    pub objective: Objective,
}

/// Load a pretrained encoder from a `vbpr pretrain` output directory.
pub fn load_encoder(run_dir: &Path, device: &Device) -> Result<(Encoder, EncoderCard)> {
    let card: EncoderCard = crate::config::load_json(&run_dir.join(ENCODER_CONFIG_FILE))?;
    let mut rng = rng_for(0, stream::INIT, 0);
    let encoder = crate::checkpoint::load_module(
        Encoder::new(&card.config, &mut rng, device),
        run_dir,
        ENCODER_NAME,
    )?;
    Ok((encoder, card))
}
