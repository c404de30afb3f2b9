//! Writing state datasets in D4RL's HDF5 layout (what `d4rl.qlearning_dataset` and TD3+BC read):
//! `observations` (N, d) and `next_observations` (N, d) float32, `actions` (N, a) float32,
//! `rewards` (N,) float32, `terminals` and `timeouts` (N,) as 0/1 bytes (h5py's bools read the
//! same way in numpy). An episode is its rows in order; its last row has `terminals` = 1 (it
//! ended unhealthy) or `timeouts` = 1 (the time limit), as D4RL marks them. Written to a temporary
//! file and renamed, so a dataset on disk is always whole.

use anyhow::{bail, Context, Result};
use hdf5_pure::FileBuilder;
use std::path::Path;

/// Rows of a D4RL dataset.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct D4rlRows {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub observations: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_observations: Vec<f32>,
    pub terminals: Vec<u8>,
    pub timeouts: Vec<u8>,
}

impl D4rlRows {
    pub fn new(obs_dim: usize, action_dim: usize) -> Self {
        D4rlRows {
            obs_dim,
            action_dim,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// One row; `terminal` and `timeout` mark the episode's last row.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f64,
        next: &[f32],
        terminal: bool,
        timeout: bool,
    ) {
        self.observations.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.rewards.push(reward as f32);
        self.next_observations.extend_from_slice(next);
        self.terminals.push(u8::from(terminal));
        self.timeouts.push(u8::from(timeout && !terminal));
    }

    /// Keep the first `n` rows. A last row that ended no episode is then marked a timeout: the
    /// cut ends its episode as a time limit would (no transition may cross it).
    pub fn truncate(&mut self, n: usize) {
        if n >= self.len() {
            return;
        }
        self.observations.truncate(n * self.obs_dim);
        self.actions.truncate(n * self.action_dim);
        self.rewards.truncate(n);
        self.next_observations.truncate(n * self.obs_dim);
        self.terminals.truncate(n);
        self.timeouts.truncate(n);
        if let (Some(&0), Some(t)) = (self.terminals.last(), self.timeouts.last_mut()) {
            *t = 1;
        }
    }

    /// The rows of `other` after these (datasets of the same dimensions).
    pub fn extend(&mut self, other: &D4rlRows) {
        self.observations.extend_from_slice(&other.observations);
        self.actions.extend_from_slice(&other.actions);
        self.rewards.extend_from_slice(&other.rewards);
        self.next_observations
            .extend_from_slice(&other.next_observations);
        self.terminals.extend_from_slice(&other.terminals);
        self.timeouts.extend_from_slice(&other.timeouts);
    }

    /// Undiscounted return of every episode (an episode ends at a terminal or a timeout row, or
    /// with the data).
    pub fn episode_returns(&self) -> Vec<f64> {
        let mut out = Vec::new();
        let mut ret = 0.0;
        for i in 0..self.len() {
            ret += self.rewards[i] as f64;
            if self.terminals[i] != 0 || self.timeouts[i] != 0 || i + 1 == self.len() {
                out.push(ret);
                ret = 0.0;
            }
        }
        out
    }

    fn check(&self, path: &Path) -> Result<()> {
        let n = self.len();
        let (d, a) = (self.obs_dim, self.action_dim);
        if n == 0 {
            bail!(
                "{}: refusing to write a dataset with no rows",
                path.display()
            );
        }
        if self.observations.len() != n * d
            || self.next_observations.len() != n * d
            || self.actions.len() != n * a
            || self.terminals.len() != n
            || self.timeouts.len() != n
        {
            bail!(
                "{}: the dataset's columns have inconsistent row counts",
                path.display()
            );
        }
        Ok(())
    }
}

/// Write `rows` as a D4RL HDF5 file at `path` (atomically).
pub fn write_d4rl_hdf5(path: &Path, rows: &D4rlRows) -> Result<()> {
    rows.check(path)?;
    let (n, d, a) = (
        rows.len() as u64,
        rows.obs_dim as u64,
        rows.action_dim as u64,
    );
    let mut fb = FileBuilder::new();
    fb.create_dataset("observations")
        .with_f32_data(&rows.observations)
        .with_shape(&[n, d]);
    fb.create_dataset("next_observations")
        .with_f32_data(&rows.next_observations)
        .with_shape(&[n, d]);
    fb.create_dataset("actions")
        .with_f32_data(&rows.actions)
        .with_shape(&[n, a]);
    fb.create_dataset("rewards")
        .with_f32_data(&rows.rewards)
        .with_shape(&[n]);
    fb.create_dataset("terminals")
        .with_u8_data(&rows.terminals)
        .with_shape(&[n]);
    fb.create_dataset("timeouts")
        .with_u8_data(&rows.timeouts)
        .with_shape(&[n]);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create directory", dir.display()))?;
    }
    let tmp = path.with_extension("hdf5.partial");
    fb.write(&tmp)
        .map_err(|e| anyhow::anyhow!("{}: cannot write dataset ({e})", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("{}: cannot move dataset into place", path.display()))?;
    Ok(())
}
