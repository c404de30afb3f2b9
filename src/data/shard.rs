//! What every shard reader produces: the rows of one file, validated, split into episodes.
//!
//! Reading happens in two phases so that a dataset is decoded straight into one contiguous
//! frame block: `inspect` reads everything but the frames (small) and validates it; `read_frames`
//! then decodes the frames into the caller's slice of the block.

use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

/// Step types as V-D4RL writes them.
pub const FIRST: u8 = 0;
pub const MID: u8 = 1;
pub const LAST: u8 = 2;

/// A shard's rows without the frames.
#[derive(Clone, Debug)]
pub struct ShardRows {
    pub path: PathBuf,
    pub rows: usize,
    /// (channels = 3, height, width) of one frame.
    pub frame_shape: [usize; 3],
    pub action_dim: usize,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub discounts: Vec<f32>,
    /// (first row, number of rows) of each episode, in file order.
    pub episodes: Vec<(usize, usize)>,
}

impl ShardRows {
    pub fn frame_bytes(&self) -> usize {
        self.frame_shape.iter().product()
    }
}

/// Reject NaN and infinities, naming the file, the array and the first bad row.
pub fn check_finite(path: &Path, key: &str, values: &[f32], row_len: usize) -> Result<()> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        bail!(
            "{}: '{key}' has a non-finite value ({}) at row {}",
            path.display(),
            values[i],
            i / row_len.max(1)
        );
    }
    Ok(())
}

/// Split rows into episodes from their step types: an episode runs from a FIRST row to the next
/// LAST row. Anything else (a file not starting with FIRST, a FIRST before the LAST, a file
/// ending mid-episode, an unknown step type) is an error naming the row.
pub fn split_episodes(path: &Path, step_types: &[u8]) -> Result<Vec<(usize, usize)>> {
    let mut episodes = Vec::new();
    let mut start: Option<usize> = None;
    for (row, &st) in step_types.iter().enumerate() {
        match (st, start) {
            (FIRST, None) => start = Some(row),
            (FIRST, Some(s)) => bail!(
                "{}: episode starting at row {s} has no last row (row {row} starts a new episode)",
                path.display()
            ),
            (MID, Some(_)) => {}
            (LAST, Some(s)) => {
                episodes.push((s, row + 1 - s));
                start = None;
            }
            (MID | LAST, None) => bail!(
                "{}: row {row} is outside an episode (expected step_type 0 = first)",
                path.display()
            ),
            (other, _) => bail!(
                "{}: row {row} has step_type {other}; expected 0 (first), 1 (mid) or 2 (last)",
                path.display()
            ),
        }
    }
    if let Some(s) = start {
        bail!(
            "{}: episode starting at row {s} has no last row (the file ends at row {})",
            path.display(),
            step_types.len()
        );
    }
    if episodes.is_empty() {
        bail!("{}: no episodes (the file has no rows)", path.display());
    }
    Ok(episodes)
}

/// Map float or integer step types to 0/1/2, rejecting anything that is not one of them.
pub fn step_types_from_f64(path: &Path, values: &[f64]) -> Result<Vec<u8>> {
    values
        .iter()
        .enumerate()
        .map(|(row, &v)| {
            if v == 0.0 || v == 1.0 || v == 2.0 {
                Ok(v as u8)
            } else {
                bail!(
                    "{}: row {row} has step_type {v}; expected 0 (first), 1 (mid) or 2 (last)",
                    path.display()
                )
            }
        })
        .collect()
}

/// Run a decoder so that a panic inside a third-party reader becomes an error naming the file
/// instead of aborting the whole load.
pub fn guarded<T>(path: &Path, what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    crate::progress::quiet_panics(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)))
        .unwrap_or_else(|_| {
            bail!(
                "{}: {what} failed: the file is corrupt or truncated",
                path.display()
            )
        })
}
