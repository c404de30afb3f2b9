//! Agent settings: `configs/<algo>.json` are the defaults (V-D4RL's settings; see
//! `tests/agents.rs::shipped_configs_parse_and_match_v_d4rl`), a `--config` file overrides keys.

use super::drqcql::CqlSettings;
use super::Algo;
use crate::model::heads::SigmaSchedule;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
// No `deny_unknown_fields` (serde refuses it beside `flatten`): `config::load` refuses a key
// the shipped config lacks, and a test holds the shipped keys to the struct's.
pub struct AgentConfig {
    pub algo: Algo,
    /// Gradient updates (V-D4RL counts loop steps: 1.1M steps = 550k updates).
    pub steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    /// Adam's ε (PyTorch's default 1e-8, as both references use; burn's default is 1e-5).
    pub adam_eps: f64,
    pub seed: u64,
    pub nstep: usize,
    pub gamma: f32,
    /// Polyak rate of the target critic.
    pub tau: f64,
    /// TD3+BC's α: λ = α / mean|Q|.
    pub alpha: f64,
    pub sigma: SigmaSchedule,
    pub sigma_clip: f64,
    pub hidden_dim: usize,
    /// Trunk width when the heads sit on conv features.
    pub trunk_dim: usize,
    pub augment: bool,
    pub pad: usize,
    /// Frames stacked per observation (V-D4RL's 3).
    pub frame_stack: usize,
    /// A fresh encoder's conv width and feature width (DrQ-v2's 32 and 256; a pretrained
    /// encoder brings its own from its card).
    pub conv_channels: usize,
    pub feature_dim: usize,
    pub cql: CqlSettings,
    /// Evaluate every K updates (0 = never); also at the end, and at update 0 when
    /// `eval_at_start` (a Table-2 run that reports final returns only can skip it).
    pub eval_every: u64,
    pub eval_at_start: bool,
    pub eval_episodes: usize,
    pub eval_distractions: Vec<crate::data::names::Distraction>,
    pub eval_max_steps: usize,
    /// Logging, ζ and checkpoint intervals (top-level keys in the JSON).
    #[serde(flatten)]
    pub cadence: crate::config::Cadence,
    /// Cache frozen 256-d features when there is no augmentation.
    pub cache_features: bool,
    /// On wgpu: keep the frame store on the device and assemble batches there with the WGSL
    /// shader (`shaders/batch.wgsl`); false takes the CPU batch path.
    pub gpu_batches: bool,
}

impl AgentConfig {
    /// The shipped defaults of an algorithm.
    pub fn defaults(algo: Algo) -> Self {
        crate::config::defaults(algo.name())
    }

    /// The shipped defaults of `algo`, overridden by the keys of `file`.
    pub fn load(algo: Algo, file: Option<&Path>) -> Result<Self> {
        let cfg: Self = crate::config::load(algo.name(), file)?;
        if cfg.algo != algo {
            bail!(
                "{}: config is for algo {}, not {}",
                file.map_or("config".into(), |p| p.display().to_string()),
                cfg.algo.name(),
                algo.name()
            );
        }
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        if self.batch_size == 0 {
            bail!("batch_size must be at least 1");
        }
        self.cadence.validate()?;
        if self.frame_stack == 0 || self.conv_channels == 0 || self.feature_dim == 0 {
            bail!("frame_stack, conv_channels and feature_dim must be at least 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            bail!("lr must be a positive number, got {}", self.lr);
        }
        Ok(())
    }
}
