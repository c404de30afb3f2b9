//! A built-in, learnable dataset in the exact V-D4RL 84px layout, so that vbpr runs end to end
//! with no download (README's first command, benchmarks, smoke tests).
//!
//! Each frame shows `A` vertical stripes whose brightnesses are random; the action recorded at
//! row `i` is the brightness pattern of frame `i−1` mapped to [−1, 1]. The newest frame of an
//! observation stack therefore determines the action exactly, so a behaviour-prior encoder can
//! learn it, and the BPR loss has a known floor of zero.

use crate::data::writer::{write_hdf5_shard, EpisodeRows};
use crate::rng::{rng_for, stream};
use anyhow::Result;
use rand::Rng;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug)]
pub struct SyntheticSpec {
    pub shards: usize,
    pub episodes_per_shard: usize,
    /// Rows per episode, reset row included (V-D4RL: 501).
    pub rows_per_episode: usize,
    pub image_size: usize,
    pub action_dim: usize,
    pub seed: u64,
}

impl Default for SyntheticSpec {
    fn default() -> Self {
        SyntheticSpec {
            shards: 2,
            episodes_per_shard: 4,
            rows_per_episode: 101,
            image_size: 84,
            action_dim: 6,
            seed: 0,
        }
    }
}

fn stripes_frame(rng: &mut impl Rng, size: usize, levels: &[u8]) -> Vec<u8> {
    let stripes = levels.len();
    let mut frame = vec![0u8; 3 * size * size];
    for c in 0..3 {
        for y in 0..size {
            for x in 0..size {
                let k = (x * stripes / size).min(stripes - 1);
                let noise: i16 = rng.random_range(-6..=6);
                let v = (levels[k] as i16 + noise + (c as i16 - 1) * 10).clamp(0, 255);
                frame[(c * size + y) * size + x] = v as u8;
            }
        }
    }
    frame
}

/// The action encoded by a brightness pattern.
pub fn action_of_levels(levels: &[u8]) -> Vec<f32> {
    levels.iter().map(|&b| b as f32 / 127.5 - 1.0).collect()
}

/// Generate one episode of the synthetic task.
pub fn synthetic_episode(spec: &SyntheticSpec, episode: u64) -> EpisodeRows {
    let mut rng = rng_for(spec.seed, stream::SYNTHETIC, episode);
    let (size, a) = (spec.image_size, spec.action_dim);
    let mut ep = EpisodeRows::default();
    let mut previous: Option<Vec<u8>> = None;
    for _ in 0..spec.rows_per_episode {
        // Keep the levels away from 127 so that no action has a near-zero norm.
        let levels: Vec<u8> = (0..a)
            .map(|_| {
                if rng.random_bool(0.5) {
                    rng.random_range(0..100)
                } else {
                    rng.random_range(156..=255)
                }
            })
            .collect();
        ep.frames.extend(stripes_frame(&mut rng, size, &levels));
        match &previous {
            None => {
                ep.actions.extend(std::iter::repeat_n(0.0, a));
                ep.rewards.push(0.0);
            }
            Some(prev) => {
                let action = action_of_levels(prev);
                ep.rewards.push(action.iter().sum::<f32>() / a as f32 + 1.0);
                ep.actions.extend(action);
            }
        }
        ep.discounts.push(1.0);
        previous = Some(levels);
    }
    ep
}

/// Write the synthetic dataset as V-D4RL 84px shards under `dir` (created); returns the files.
pub fn write_synthetic_dataset(dir: &Path, spec: &SyntheticSpec) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for s in 0..spec.shards {
        let episodes: Vec<EpisodeRows> = (0..spec.episodes_per_shard)
            .map(|e| synthetic_episode(spec, (s * spec.episodes_per_shard + e) as u64))
            .collect();
        let path = dir.join(format!("{s}_synthetic.hdf5"));
        write_hdf5_shard(
            &path,
            [3, spec.image_size, spec.image_size],
            spec.action_dim,
            &episodes,
        )?;
        files.push(path);
    }
    Ok(files)
}

/// The synthetic dataset as a frame store in memory (no files): what benchmarks time on.
pub fn synthetic_store(
    spec: &SyntheticSpec,
    options: crate::data::StoreOptions,
) -> Result<crate::data::FrameStore> {
    let episodes = spec.shards * spec.episodes_per_shard;
    let mut frames = Vec::new();
    let mut shard = crate::data::shard::ShardRows {
        path: PathBuf::from("synthetic (in memory)"),
        rows: 0,
        frame_shape: [3, spec.image_size, spec.image_size],
        action_dim: spec.action_dim,
        actions: Vec::new(),
        rewards: Vec::new(),
        discounts: Vec::new(),
        segments: Default::default(),
    };
    for e in 0..episodes as u64 {
        let ep = synthetic_episode(spec, e);
        shard.segments.episodes.push((shard.rows, ep.rows()));
        shard.rows += ep.rows();
        frames.extend_from_slice(&ep.frames);
        shard.actions.extend_from_slice(&ep.actions);
        shard.rewards.extend_from_slice(&ep.rewards);
        shard.discounts.extend_from_slice(&ep.discounts);
    }
    crate::data::FrameStore::from_shards(vec![shard], frames, options)
}
