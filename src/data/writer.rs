//! Writing shards in V-D4RL's 84px HDF5 layout (what its data generator writes): `observation`
//! (N, 3, H, W) uint8 gzip-chunked, `action` (N, A) float32, `reward` and `discount` float64,
//! `step_type` int64 (0 first, 1 mid, 2 last). Written to a temporary file and renamed, so a
//! shard on disk is always whole.

use super::shard::{FIRST, LAST, MID};
use anyhow::{bail, Context, Result};
use hdf5_pure::FileBuilder;
use std::path::Path;

/// One episode as rows: row 0 is the reset row (zero action, zero reward).
#[derive(Clone, Debug, Default)]
pub struct EpisodeRows {
    /// rows × 3 × H × W bytes.
    pub frames: Vec<u8>,
    /// rows × A.
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub discounts: Vec<f32>,
}

impl EpisodeRows {
    pub fn rows(&self) -> usize {
        self.rewards.len()
    }
    /// The undiscounted return of the episode.
    pub fn episode_return(&self) -> f64 {
        self.rewards.iter().map(|&r| r as f64).sum()
    }
}

/// Write `episodes` as one shard at `path` (atomically).
pub fn write_hdf5_shard(
    path: &Path,
    frame_shape: [usize; 3],
    action_dim: usize,
    episodes: &[EpisodeRows],
) -> Result<()> {
    let frame_bytes: usize = frame_shape.iter().product();
    let n: usize = episodes.iter().map(EpisodeRows::rows).sum();
    if n == 0 {
        bail!("{}: refusing to write a shard with no rows", path.display());
    }
    let mut observation = Vec::with_capacity(n * frame_bytes);
    let mut action = Vec::with_capacity(n * action_dim);
    let mut reward = Vec::with_capacity(n);
    let mut discount = Vec::with_capacity(n);
    let mut step_type = Vec::with_capacity(n);
    for ep in episodes {
        let rows = ep.rows();
        if rows < 2
            || ep.frames.len() != rows * frame_bytes
            || ep.actions.len() != rows * action_dim
            || ep.discounts.len() != rows
        {
            bail!("{}: an episode has inconsistent row counts", path.display());
        }
        observation.extend_from_slice(&ep.frames);
        action.extend_from_slice(&ep.actions);
        reward.extend(ep.rewards.iter().map(|&r| r as f64));
        discount.extend(ep.discounts.iter().map(|&d| d as f64));
        step_type.extend((0..rows).map(|t| {
            i64::from(if t == 0 {
                FIRST
            } else if t + 1 == rows {
                LAST
            } else {
                MID
            })
        }));
    }
    let [c, h, w] = frame_shape;
    let mut fb = FileBuilder::new();
    fb.create_dataset("observation")
        .with_u8_data(&observation)
        .with_shape(&[n as u64, c as u64, h as u64, w as u64])
        .with_chunks(&[n.min(64) as u64, c as u64, h as u64, w as u64])
        .with_deflate(4);
    fb.create_dataset("action")
        .with_f32_data(&action)
        .with_shape(&[n as u64, action_dim as u64]);
    fb.create_dataset("reward")
        .with_f64_data(&reward)
        .with_shape(&[n as u64]);
    fb.create_dataset("discount")
        .with_f64_data(&discount)
        .with_shape(&[n as u64]);
    fb.create_dataset("step_type")
        .with_i64_data(&step_type)
        .with_shape(&[n as u64]);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create directory", dir.display()))?;
    }
    let tmp = path.with_extension("hdf5.partial");
    fb.write(&tmp)
        .map_err(|e| anyhow::anyhow!("{}: cannot write shard ({e})", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("{}: cannot move shard into place", path.display()))?;
    Ok(())
}
