//! V-D4RL's behaviour levels from a behaviour run: `expert` = the final policy, `medium` = the
//! checkpoint whose evaluation return is closest to half of expert's, `medium_replay` = the
//! checkpoints up to medium's.

use crate::data::names::Level;
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

/// The evaluated checkpoints of a behaviour run: (name, eval return), in iteration order. A
/// return that is not a finite number (NaN/inf written by a diverged run) is an error naming
/// the file and the checkpoint: the levels are chosen by comparing returns.
pub fn checkpoints(run: &Path) -> Result<Vec<(String, f64)>> {
    let file = run.join("returns.jsonl");
    let lines = crate::metrics::read_jsonl(&file)?;
    let mut out = Vec::new();
    for l in &lines {
        let Some(name) = l.get("checkpoint").and_then(|c| c.as_str()) else {
            continue;
        };
        let ret = match l.get("eval_return") {
            None => continue,
            Some(v) => v.as_f64().filter(|r| r.is_finite()),
        };
        let Some(ret) = ret else {
            bail!(
                "{}: checkpoint {name} has a non-finite eval_return ({}); the behaviour run diverged",
                file.display(),
                l["eval_return"]
            );
        };
        out.push((name.to_string(), ret));
    }
    Ok(out)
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
        // Returns are finite (checked by `checkpoints`), so `total_cmp` orders them as numbers.
        Level::Medium => cps
            .iter()
            .min_by(|x, y| {
                (x.1 - expert / 2.0)
                    .abs()
                    .total_cmp(&(y.1 - expert / 2.0).abs())
            })
            .map(|c| c.0.clone())
            .unwrap_or(last),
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
