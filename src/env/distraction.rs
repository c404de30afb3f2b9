//! Visual distractions with V-D4RL's semantics (implemented in the env server): colour, camera
//! and background, at easy/medium/hard = scale 0.1/0.2/0.3, static within an episode.
//! `train:<level>` is one distraction drawn once from V-D4RL's fixed seed and kept for every
//! episode (how its distracting datasets were recorded); `test:<level>` is a new one each episode.
//! The distraction itself (a parsed `--distraction` item) is `data::names::Distraction`, so that
//! configs below the env can hold it typed; this file says how the env server is asked for it.

use anyhow::{bail, Result};
use std::path::PathBuf;

/// One type for a distraction level and one for a distraction everywhere (dataset names, the
/// env, the configs, the reports).
pub use crate::data::names::{Distraction, DistractionKind, DistractionLevel, DistractionMode};

impl Distraction {
    /// The JSON the env server takes for this distraction.
    pub fn server_json(&self, backgrounds: Option<&PathBuf>) -> Result<serde_json::Value> {
        let Some(level) = self.level() else {
            return Ok(serde_json::json!({"mode": "none"}));
        };
        if self.needs_backgrounds() && backgrounds.is_none() {
            bail!(
                "distraction '{}' includes background images: pass --backgrounds DIR or set \
                 $VBPR_BACKGROUNDS (a DAVIS-style folder of image folders), or ask for colour and \
                 camera only with {}:{}:color+camera",
                self.label(),
                self.mode_name(),
                level.name()
            );
        }
        let seed = match self.mode {
            DistractionMode::Train(l) => Some(l.fixed_seed()),
            _ => None,
        };
        Ok(serde_json::json!({
            "mode": self.mode_name(),
            "level": level.name(),
            "kinds": self.kinds.iter().map(|k| k.name()).collect::<Vec<_>>(),
            "backgrounds_dir": if self.needs_backgrounds() { backgrounds.map(|p| p.display().to_string()) } else { None },
            "seed": seed,
        }))
    }
}

/// `--backgrounds`, else `$VBPR_BACKGROUNDS`.
pub fn backgrounds_dir(flag: Option<PathBuf>) -> Option<PathBuf> {
    flag.or_else(|| {
        std::env::var_os("VBPR_BACKGROUNDS")
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    })
}
