//! What a policy is to the env server: the `Policy` trait, the frame stack it sees, and the two
//! baselines that need nothing else (uniform random, zero). Behaviour policies
//! (`crate::behaviour`) and trained agents (`crate::agent::policy`) implement the same trait;
//! `crate::eval::policy_spec` is the one place that knows every kind.

use anyhow::Result;
use rand::Rng;
use std::collections::VecDeque;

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

/// Uniform actions in [−1, 1] (V-D4RL's "random" behaviour).
pub struct RandomPolicy {
    action_dim: usize,
    rng: rand_chacha::ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(action_dim: usize) -> Self {
        RandomPolicy {
            action_dim,
            rng: crate::rng::rng_for(0, crate::rng::stream::POLICY, 0),
        }
    }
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

/// All-zero actions: a do-nothing baseline.
/// The same action in every dimension at every step (`zero`, `constant:V`): a policy whose
/// actions a test can replay in dm_control by hand.
pub struct ConstantPolicy {
    pub action_dim: usize,
    pub value: f32,
}

impl Policy for ConstantPolicy {
    fn begin_episode(&mut self, _: u64, _: u64) {}
    fn act(&mut self, _: &PolicyInput) -> Result<Vec<f32>> {
        Ok(vec![self.value; self.action_dim])
    }
}
