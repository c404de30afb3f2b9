//! Run settings as JSON (`configs/*.json`), overridable by command-line flags. The resolved
//! config is written next to a run's results, so every number can be traced to its settings.

use anyhow::{Context, Result};
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::path::Path;

/// BPR pretraining settings (defaults = `configs/bpr.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BprConfig {
    /// Gradient updates.
    pub steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    pub seed: u64,
    /// Encoder output (the representation the agents use).
    pub feature_dim: usize,
    pub conv_channels: usize,
    pub predictor_hidden: usize,
    pub frame_stack: usize,
    pub nstep: usize,
    pub gamma: f32,
    /// Random-shift augmentation (DrQ); `pad` pixels of replicate padding.
    pub augment: bool,
    pub pad: usize,
    /// Metrics line every `log_every` updates (mean loss over the window).
    pub log_every: u64,
    /// Effective dimension of the features on the held batch every `zeta_every` updates.
    pub zeta_every: u64,
    pub zeta_batch: usize,
    pub zeta_epsilon: f64,
    /// Atomic checkpoint every `checkpoint_every` updates.
    pub checkpoint_every: u64,
}

impl Default for BprConfig {
    fn default() -> Self {
        BprConfig {
            steps: 100_000,
            batch_size: 256,
            lr: 3e-4,
            seed: 0,
            feature_dim: 256,
            conv_channels: 32,
            predictor_hidden: 256,
            frame_stack: 3,
            nstep: 3,
            gamma: 0.99,
            augment: true,
            pad: 4,
            log_every: 100,
            zeta_every: 1000,
            zeta_batch: 256,
            zeta_epsilon: 0.01,
            checkpoint_every: 5000,
        }
    }
}

/// Read a JSON config; missing keys take their defaults, unknown keys are an error.
pub fn load_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read config", path.display()))?;
    serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: invalid config ({e})", path.display()))
}

/// Write JSON atomically (temporary file + rename).
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    crate::metrics::write_atomic(path, format!("{text}\n").as_bytes())
}
