//! Visual distractions with V-D4RL's semantics (implemented in the env server): colour, camera
//! and background, at easy/medium/hard = scale 0.1/0.2/0.3, static within an episode.
//! `train:<level>` is one distraction drawn once from V-D4RL's fixed seed and kept for every
//! episode (how its distracting datasets were recorded); `test:<level>` is a new one each episode.

use anyhow::{bail, Result};
use std::path::PathBuf;

/// One type for a distraction level everywhere (dataset names, the env, the reports).
pub use crate::data::names::DistractionLevel;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DistractionKind {
    Color,
    Camera,
    Background,
}

impl DistractionKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Color => "color",
            Self::Camera => "camera",
            Self::Background => "background",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum DistractionMode {
    None,
    Train(DistractionLevel),
    Test(DistractionLevel),
}

/// A parsed `--distraction` item: `none`, `train:<level>`, `test:<level>`, optionally
/// `:<kinds>` with kinds joined by `+` (e.g. `train:easy:color+camera`). Without kinds, all three.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Distraction {
    pub mode: DistractionMode,
    pub kinds: Vec<DistractionKind>,
}

impl Distraction {
    pub fn none() -> Self {
        Distraction {
            mode: DistractionMode::None,
            kinds: Vec::new(),
        }
    }

    pub fn parse(s: &str) -> Result<Self> {
        let parts: Vec<&str> = s.split(':').collect();
        let (mode, kinds) = match parts[..] {
            ["none"] => return Ok(Self::none()),
            [m, level] => (m, (m, level, None)),
            [m, level, kinds] => (m, (m, level, Some(kinds))),
            _ => bail!("distraction '{s}': expected none, train:<level> or test:<level>[:color+camera+background]"),
        };
        let (_, level, kinds) = kinds;
        let level = DistractionLevel::parse(level)?;
        let mode = match mode {
            "train" => DistractionMode::Train(level),
            "test" => DistractionMode::Test(level),
            other => bail!("distraction '{s}': mode '{other}' is not none, train or test"),
        };
        let kinds = match kinds {
            None => vec![
                DistractionKind::Color,
                DistractionKind::Camera,
                DistractionKind::Background,
            ],
            Some(list) => {
                let mut out = Vec::new();
                for k in list.split('+') {
                    out.push(match k {
                        "color" | "colour" => DistractionKind::Color,
                        "camera" => DistractionKind::Camera,
                        "background" => DistractionKind::Background,
                        other => bail!(
                            "distraction '{s}': unknown kind '{other}' (color, camera, background)"
                        ),
                    });
                }
                out.sort();
                out.dedup();
                out
            }
        };
        Ok(Distraction { mode, kinds })
    }

    /// A comma-separated list of distractions.
    pub fn parse_list(s: &str) -> Result<Vec<Self>> {
        s.split(',')
            .filter(|p| !p.is_empty())
            .map(Self::parse)
            .collect()
    }

    pub fn level(&self) -> Option<DistractionLevel> {
        match self.mode {
            DistractionMode::None => None,
            DistractionMode::Train(l) | DistractionMode::Test(l) => Some(l),
        }
    }

    pub fn needs_backgrounds(&self) -> bool {
        self.mode != DistractionMode::None && self.kinds.contains(&DistractionKind::Background)
    }

    /// `none`, `train`, `test` — the mode's name without the level.
    pub fn mode_name(&self) -> &'static str {
        match self.mode {
            DistractionMode::None => "none",
            DistractionMode::Train(_) => "train",
            DistractionMode::Test(_) => "test",
        }
    }

    /// The canonical label, e.g. `train:easy` or `test:hard:color+camera`.
    pub fn label(&self) -> String {
        match self.level() {
            None => "none".into(),
            Some(l) => {
                let all = self.kinds.len() == 3;
                let kinds: Vec<&str> = self.kinds.iter().map(|k| k.name()).collect();
                if all {
                    format!("{}:{}", self.mode_name(), l.name())
                } else {
                    format!("{}:{}:{}", self.mode_name(), l.name(), kinds.join("+"))
                }
            }
        }
    }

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

impl std::str::FromStr for Distraction {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

impl std::fmt::Display for Distraction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.label())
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
