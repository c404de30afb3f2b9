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
    /// The rows' episodes (whole ones, and the parts cut at either end of the file).
    pub segments: Segments,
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

/// How one file's rows fall into episodes. V-D4RL's `split_hdf5_shards.py` cuts files by row
/// count, so a shard may begin inside an episode (its leading rows continue the previous
/// shard's last episode) and end inside one (an open tail the next shard continues).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Segments {
    /// Rows before the first FIRST (MID rows, possibly closed by one LAST).
    pub leading_rows: usize,
    /// The leading rows end with a LAST: the continued episode ends in this file.
    pub leading_closed: bool,
    /// (first row, number of rows) of each episode from a FIRST to its LAST, in file order.
    pub episodes: Vec<(usize, usize)>,
    /// First row of an episode the file ends inside (no LAST yet).
    pub open_tail: Option<usize>,
}

/// Split rows into episodes from their step types: an episode runs from a FIRST row to the next
/// LAST row; rows before the first FIRST and an episode left open at the end are reported for
/// the caller to join with the neighbouring files. A FIRST before the LAST, rows between a LAST
/// and the next FIRST, and unknown step types are errors naming the row.
pub fn split_rows(path: &Path, step_types: &[u8]) -> Result<Segments> {
    let mut seg = Segments::default();
    // Leading continuation rows: MIDs, then at most one LAST.
    let mut row = 0;
    while row < step_types.len() && step_types[row] == MID {
        row += 1;
    }
    if row < step_types.len() && step_types[row] == LAST {
        row += 1;
        seg.leading_closed = true;
    }
    seg.leading_rows = row;
    let mut start: Option<usize> = None;
    for (row, &st) in step_types.iter().enumerate().skip(seg.leading_rows) {
        match (st, start) {
            (FIRST, None) => start = Some(row),
            (FIRST, Some(s)) => bail!(
                "{}: episode starting at row {s} has no last row (row {row} starts a new episode)",
                path.display()
            ),
            (MID, Some(_)) => {}
            (LAST, Some(s)) => {
                seg.episodes.push((s, row + 1 - s));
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
    seg.open_tail = start;
    if step_types.is_empty() {
        bail!("{}: no episodes (the file has no rows)", path.display());
    }
    Ok(seg)
}

/// [`split_rows`] for a file that must hold whole episodes only (one `.npz` per episode).
pub fn split_episodes(path: &Path, step_types: &[u8]) -> Result<Vec<(usize, usize)>> {
    let seg = split_rows(path, step_types)?;
    if seg.leading_rows > 0 {
        bail!(
            "{}: row 0 is outside an episode (expected step_type 0 = first)",
            path.display()
        );
    }
    if let Some(s) = seg.open_tail {
        bail!(
            "{}: episode starting at row {s} has no last row (the file ends at row {})",
            path.display(),
            step_types.len()
        );
    }
    Ok(seg.episodes)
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

/// The most bytes one stored byte can decode to: deflate's limit (~1032:1), the strongest
/// filter HDF5 files and npz archives use.
const MAX_EXPANSION: u64 = 1032;

/// Refuse a dataset whose declared shape holds more values than its file could decode to even
/// at one byte per value and deflate's best ratio: a corrupt header would otherwise have the
/// reader allocate the declared size (a fuzzed Minari file asked for 14 GB) before finding
/// the data absent.
pub fn declared_fits(path: &Path, key: &str, shape: &[usize]) -> Result<()> {
    let file_len = std::fs::metadata(path).map(|m| m.len()).unwrap_or(u64::MAX);
    let values = shape
        .iter()
        .try_fold(1u64, |n, &d| n.checked_mul(d as u64))
        .unwrap_or(u64::MAX);
    if values > file_len.saturating_mul(MAX_EXPANSION) {
        bail!(
            "{}: '{key}' declares shape {shape:?} ({values} values), more than a {file_len}-byte file can hold: corrupt",
            path.display()
        );
    }
    Ok(())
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
