//! Which policy to run, as given on the command line — the one place that knows every kind of
//! policy: the baselines (random, zero), behaviour policies on state (`vbpr behaviour train`)
//! and trained agents (`vbpr train` run directories).

use crate::env::policy::{ConstantPolicy, Policy, RandomPolicy};
use anyhow::{bail, Result};
use std::path::PathBuf;

#[derive(Clone, Debug, PartialEq)]
pub enum PolicySpec {
    Random,
    Zero,
    /// The same value in every action dimension (`constant:V`, V in [−1, 1]).
    Constant(f32),
    /// A `vbpr train` run directory.
    Run(PathBuf),
    /// A state policy file from `vbpr behaviour train` (ARS's linear or SAC's MLP), with
    /// Gaussian action noise.
    StateFile {
        path: PathBuf,
        noise: f64,
    },
}

impl std::str::FromStr for PolicySpec {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Self::parse(s))
    }
}

impl PolicySpec {
    pub fn parse(s: &str) -> Self {
        Self::parse_with_noise(s, 0.0)
    }

    /// `random`, `zero`, `constant:V`, a `vbpr train` run, or a behaviour run `DIR[:checkpoint]` (its
    /// `ars_policy.json`, or `checkpoints/<checkpoint>.json`), or a policy `.json` file.
    pub fn parse_with_noise(s: &str, noise: f64) -> Self {
        match s {
            "random" => return Self::Random,
            "zero" => return Self::Zero,
            _ => {}
        }
        if let Some(v) = s
            .strip_prefix("constant:")
            .and_then(|v| v.parse::<f32>().ok())
            .filter(|v| v.is_finite())
        {
            return Self::Constant(v.clamp(-1.0, 1.0));
        }
        let (dir, checkpoint) = match s.rsplit_once(':') {
            Some((d, c)) if PathBuf::from(d).is_dir() => (PathBuf::from(d), Some(c)),
            _ => (PathBuf::from(s), None),
        };
        if dir.extension().is_some_and(|e| e == "json") {
            return Self::StateFile { path: dir, noise };
        }
        let path = match checkpoint {
            Some(c) => crate::behaviour::checkpoint_file(&dir, c),
            None => match crate::behaviour::final_policy_file(&dir) {
                Some(p) => p,
                None => return Self::Run(dir),
            },
        };
        Self::StateFile { path, noise }
    }

    pub fn name(&self) -> String {
        match self {
            Self::Random => "random".into(),
            Self::Zero => "zero".into(),
            Self::Constant(v) => format!("constant:{v}"),
            Self::Run(dir) => dir.display().to_string(),
            Self::StateFile { path, noise } if *noise > 0.0 => {
                format!("{} (noise {noise})", path.display())
            }
            Self::StateFile { path, .. } => path.display().to_string(),
        }
    }

    /// The exploration noise, for dataset cards.
    pub fn noise(&self) -> Option<f64> {
        match self {
            Self::StateFile { noise, .. } => Some(*noise),
            _ => None,
        }
    }

    /// Short name for file names.
    pub fn slug(&self) -> String {
        match self {
            Self::Run(dir) | Self::StateFile { path: dir, .. } => dir
                .file_stem()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_else(|| "policy".into()),
            other => other.name(),
        }
    }

    /// The policy, acting in `action_dim` dimensions. Trained agents run on the CPU, one
    /// observation at a time, beside the env server.
    pub fn build(&self, action_dim: usize) -> Result<Box<dyn Policy>> {
        Ok(match self {
            Self::Random => Box::new(RandomPolicy::new(action_dim)),
            Self::Zero => Box::new(ConstantPolicy {
                action_dim,
                value: 0.0,
            }),
            Self::Constant(value) => Box::new(ConstantPolicy {
                action_dim,
                value: *value,
            }),
            Self::StateFile { path, noise } => {
                let (policy, dim) = crate::behaviour::load_state_policy(path, *noise)?;
                if dim != action_dim {
                    bail!(
                        "{}: policy acts in {dim} dimensions, the task takes {action_dim}",
                        path.display()
                    );
                }
                policy
            }
            Self::Run(dir) => {
                if !dir.is_dir() {
                    bail!(
                        "{}: policy is not random, zero or a run directory",
                        dir.display()
                    );
                }
                let device = crate::device::inference_device();
                Box::new(crate::agent::policy::TrainedPolicy::load(
                    dir, action_dim, &device,
                )?)
            }
        })
    }
}
