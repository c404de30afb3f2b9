//! Policies that act in the env server: baselines (uniform random, zero), behaviour policies on
//! state (`vbpr behaviour train`) and, from `vbpr train`, trained agents loaded from a run
//! directory.

use anyhow::{bail, Result};
use rand::Rng;
use std::collections::VecDeque;
use std::path::PathBuf;

/// The last `stack` frames (3 × H × W each), oldest first, as the agents see them. At an
/// episode start the first frame fills the whole stack, as in V-D4RL's FrameStackWrapper.
#[derive(Clone, Debug)]
pub struct FrameStack {
    frames: VecDeque<Vec<u8>>,
    stack: usize,
}

impl FrameStack {
    pub fn new(stack: usize) -> Self {
        FrameStack {
            frames: VecDeque::with_capacity(stack),
            stack,
        }
    }
    pub fn reset(&mut self, first: &[u8]) {
        self.frames.clear();
        for _ in 0..self.stack {
            self.frames.push_back(first.to_vec());
        }
    }
    pub fn push(&mut self, frame: &[u8]) {
        if self.frames.len() == self.stack {
            self.frames.pop_front();
        }
        self.frames.push_back(frame.to_vec());
    }
    /// (3·stack, H, W) bytes.
    pub fn stacked(&self) -> Vec<u8> {
        self.frames.iter().flatten().copied().collect()
    }
}

/// What a policy sees at each step.
pub struct PolicyInput<'a> {
    pub frames: &'a FrameStack,
    pub state: &'a [f32],
}

pub trait Policy: Send {
    /// Called before each episode with its index, so that stochastic policies are reproducible
    /// whatever worker runs the episode.
    fn begin_episode(&mut self, seed: u64, episode: u64);
    fn act(&mut self, input: &PolicyInput) -> Result<Vec<f32>>;
}

/// Which policy to run, as given on the command line.
#[derive(Clone, Debug, PartialEq)]
pub enum PolicySpec {
    Random,
    Zero,
    /// A `vbpr train` run directory.
    Run(PathBuf),
    /// A state policy file from `vbpr behaviour train` (ARS's linear or SAC's MLP), with
    /// Gaussian action noise.
    StateFile {
        path: PathBuf,
        noise: f64,
    },
}

impl PolicySpec {
    pub fn parse(s: &str) -> Self {
        Self::parse_with_noise(s, 0.0)
    }

    /// `random`, `zero`, a `vbpr train` run, or a behaviour run `DIR[:checkpoint]` (its
    /// `ars_policy.json`, or `checkpoints/<checkpoint>.json`), or a policy `.json` file.
    pub fn parse_with_noise(s: &str, noise: f64) -> Self {
        match s {
            "random" => return Self::Random,
            "zero" => return Self::Zero,
            _ => {}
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
    pub fn build(&self, action_dim: usize) -> Result<Box<dyn Policy>> {
        Ok(match self {
            Self::Random => Box::new(RandomPolicy {
                action_dim,
                rng: crate::rng::rng_for(0, 0, 0),
            }),
            Self::Zero => Box::new(ZeroPolicy { action_dim }),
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
                // Evaluation runs on the CPU, one observation at a time, beside the env server.
                let device = burn::tensor::Device::flex();
                let (card, encoder, actor) = crate::train::agent_loop::load_policy(dir, &device)?;
                if card.heads.action_dim != action_dim {
                    bail!(
                        "{}: policy acts in {} dimensions, the task takes {action_dim}",
                        dir.display(),
                        card.heads.action_dim
                    );
                }
                Box::new(TrainedPolicy {
                    kind: card.kind,
                    image_size: card.encoder.image_size,
                    encoder,
                    actor,
                    device,
                })
            }
        })
    }
}

/// Uniform actions in [−1, 1] (V-D4RL's "random" behaviour).
pub struct RandomPolicy {
    action_dim: usize,
    rng: rand_chacha::ChaCha8Rng,
}

impl Policy for RandomPolicy {
    fn begin_episode(&mut self, seed: u64, episode: u64) {
        self.rng = crate::rng::rng_for(seed, crate::rng::stream::POLICY, episode);
    }
    fn act(&mut self, _: &PolicyInput) -> Result<Vec<f32>> {
        Ok((0..self.action_dim)
            .map(|_| self.rng.random_range(-1.0f32..=1.0))
            .collect())
    }
}

/// A `vbpr train` policy: encoder → actor, deterministic action tanh(μ) (V-D4RL's evaluation).
pub struct TrainedPolicy {
    kind: crate::train::agent_loop::ReprKind,
    image_size: usize,
    encoder: crate::model::Encoder,
    actor: crate::agent::Actor,
    device: burn::tensor::Device,
}

impl Policy for TrainedPolicy {
    fn begin_episode(&mut self, _: u64, _: u64) {}
    fn act(&mut self, input: &PolicyInput) -> Result<Vec<f32>> {
        let bytes = input.frames.stacked();
        let size = self.image_size;
        let channels = bytes.len() / (size * size);
        let pixels = crate::train::tensors::pixels(&bytes, [1, channels, size, size], &self.device);
        let features = crate::train::agent_loop::features(&self.encoder, self.kind, pixels);
        Ok(crate::train::tensors::to_vec(self.actor.mean(features)))
    }
}

/// All-zero actions: a do-nothing baseline.
pub struct ZeroPolicy {
    action_dim: usize,
}

impl Policy for ZeroPolicy {
    fn begin_episode(&mut self, _: u64, _: u64) {}
    fn act(&mut self, _: &PolicyInput) -> Result<Vec<f32>> {
        Ok(vec![0.0; self.action_dim])
    }
}
