//! Atomic checkpoint directories. A checkpoint is written whole into `checkpoint.tmp/`, then
//! swapped in by renames, so at any instant `checkpoint/` (or, in the instant of the swap,
//! `checkpoint.old/`) holds a complete one.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

pub const STATE_FILE: &str = "state.json";

pub fn dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// Write a checkpoint with `fill(tmp_dir)`, then swap it in.
pub fn save(out: &Path, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = out.join("checkpoint.tmp");
    let old = out.join("checkpoint.old");
    let cur = dir(out);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)
            .with_context(|| format!("{}: cannot remove", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("{}: cannot create", tmp.display()))?;
    fill(&tmp)?;
    if !tmp.join(STATE_FILE).exists() {
        bail!("{}: checkpoint has no {STATE_FILE}", tmp.display());
    }
    if cur.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old).ok();
        }
        std::fs::rename(&cur, &old).with_context(|| format!("{}: cannot rotate", cur.display()))?;
    }
    std::fs::rename(&tmp, &cur)
        .with_context(|| format!("{}: cannot move into place", cur.display()))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).ok();
    }
    Ok(())
}

/// The directory of the newest complete checkpoint, if any.
pub fn latest(out: &Path) -> Option<PathBuf> {
    [dir(out), out.join("checkpoint.old")]
        .into_iter()
        .find(|d| d.join(STATE_FILE).is_file())
}

/// Prepare a run's output directory: with `resume`, the newest checkpoint to continue from (a
/// run with none starts afresh); without, refuse a directory that already holds a run (a
/// checkpoint or its `log` file), so results are never overwritten by accident.
pub fn prepare_run_dir(out: &Path, resume: bool, log: &str) -> Result<Option<PathBuf>> {
    let resume_from = if resume { latest(out) } else { None };
    if resume && resume_from.is_none() {
        eprintln!(
            "{}: no checkpoint to resume from; starting a new run",
            out.display()
        );
    }
    // With --resume and no checkpoint (a run stopped before its first one), the files it left
    // are replaced by the new run: the loops open their logs truncated to the resumed step (0).
    if !resume && (latest(out).is_some() || out.join(log).exists()) {
        bail!(
            "{}: already holds a run; pass --resume to continue it or --out for a new one",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    Ok(resume_from)
}

/// Save a module's parameters as `<dir>/<name>.bpk`.
pub fn save_module<M: burn::module::Module>(module: &M, dir: &Path, name: &str) -> Result<()> {
    let path = dir.join(format!("{name}.bpk"));
    module
        .clone()
        .save_file(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot save {name} ({e:?})", path.display()))
}

/// Load `<dir>/<name>.bpk` into a module of the same shape.
pub fn load_module<M: burn::module::Module>(module: M, dir: &Path, name: &str) -> Result<M> {
    let path = dir.join(format!("{name}.bpk"));
    module
        .try_load_file(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot load {name} ({e:?})", path.display()))
}

/// Save an optimizer's state as `<dir>/<name>_optim.bpk`.
pub fn save_optim(optim: &burn::optim::ModuleOptimizer, dir: &Path, name: &str) -> Result<()> {
    let path = dir.join(format!("{name}_optim.bpk"));
    optim
        .save(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot save {name}'s optimizer ({e:?})", path.display()))
}

/// Load `<dir>/<name>_optim.bpk` into an optimizer.
pub fn load_optim(
    optim: burn::optim::ModuleOptimizer,
    dir: &Path,
    name: &str,
) -> Result<burn::optim::ModuleOptimizer> {
    let path = dir.join(format!("{name}_optim.bpk"));
    optim
        .load(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot load {name}'s optimizer ({e:?})", path.display()))
}
