//! V-D4RL's behaviour levels from a behaviour run: `expert` = the final policy, `medium` = the
//! checkpoint whose evaluation return is closest to half of expert's, `medium_replay` = the
//! checkpoints up to medium's.

use crate::data::names::Level;
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

/// The evaluated checkpoints of a behaviour run: (name, eval return), in iteration order.
pub fn checkpoints(run: &Path) -> Result<Vec<(String, f64)>> {
    let lines = crate::metrics::read_jsonl(&run.join("returns.jsonl"))?;
    Ok(lines
        .iter()
        .filter_map(|l| {
            Some((
                l.get("checkpoint")?.as_str()?.to_string(),
                l.get("eval_return")?.as_f64()?,
            ))
        })
        .collect())
}

/// V-D4RL's levels from a behaviour run: `expert` = the final policy; `medium` = the checkpoint
/// whose return is closest to half of expert's.
pub fn level_checkpoint(run: &Path, level: Level) -> Result<PathBuf> {
    let cps = checkpoints(run)?;
    let Some((last, expert)) = cps.last().cloned() else {
        bail!("{}: no evaluated checkpoints", run.display())
    };
    let name = match level {
        Level::Expert => last,
        Level::Medium => cps
            .iter()
            .min_by(|x, y| {
                (x.1 - expert / 2.0)
                    .abs()
                    .partial_cmp(&(y.1 - expert / 2.0).abs())
                    .unwrap()
            })
            .unwrap()
            .0
            .clone(),
        other => bail!("level {other} has no single checkpoint (use expert or medium)"),
    };
    Ok(super::checkpoint_file(run, &name))
}

/// The checkpoints a run passed through up to and including its `medium` one, in order
/// (for `medium_replay`).
pub fn replay_checkpoints(run: &Path) -> Result<Vec<PathBuf>> {
    let medium = level_checkpoint(run, Level::Medium)?;
    let mut out = Vec::new();
    for (name, _) in checkpoints(run)? {
        let path = super::checkpoint_file(run, &name);
        let done = path == medium;
        out.push(path);
        if done {
            break;
        }
    }
    Ok(out)
}
