//! Sweeps: a grid of datasets × methods × seeds (each run evaluated on its eval modes), run as
//! separate `vbpr` processes — the pixel agents on V-D4RL, or the D4RL half's backbones on
//! state (`td3bc`, `bpr+td3bc`, `cql`, …; `vbpr report --obs state` draws them). Pretraining is shared by every method on the same dataset and
//! seed that uses the same objective. A run whose `summary.json` exists is finished and
//! skipped, so an interrupted sweep resumes where it stopped (unfinished runs resume from their
//! own checkpoints); the same runs can be written as sbatch arrays instead.
//!
//! `method` names the methods, `grid` expands a sweep file into runs, `listing` is what
//! `sweep.json` records (read by `report`), `local` and `slurm` run them (`submit` hands a cluster what is left), `status` tells
//! what became of each from its folder. Runs are spelled as
//! arguments by the CLI's typed commands (`cli::sweep`), which parse back into the same values
//! (tested), so a renamed flag cannot silently break a sweep; config overrides are validated
//! against the shipped configs when the grid is expanded.

pub mod grid;
pub mod listing;
pub mod local;
pub mod method;
pub mod slurm;
pub mod status;
pub mod submit;

pub use grid::{expand, PretrainRun, RunPlace, Spelling, SweepConfig, TrainRun};
pub use listing::{dataset_level, Job, RunKind, SweepRun};
pub use local::run_local;
pub use method::{Backbone, Encoding, Method, Pretraining};
pub use slurm::{command_line, emit_slurm, SlurmProfile, SlurmTarget};

use anyhow::{bail, Result};
use std::path::Path;

/// The runs of `cfg` in `out`, checked against the settings its earlier runs were made under
/// (a change stops the sweep unless `force`, which records it in `forced.jsonl`), and the
/// listing (`sweep.json`) and settings (`sweep-config.json`) written.
pub fn plan(
    cfg: &SweepConfig,
    out: &Path,
    force: bool,
    spell: &dyn Spelling,
) -> Result<Vec<SweepRun>> {
    let saved = out.join("sweep-config.json");
    if saved.is_file() {
        let old: serde_json::Value = crate::config::load_json(&saved)?;
        let diff = grid::changed_settings(&old, cfg)?;
        if !diff.is_empty() {
            if !force {
                bail!(
                    "{}: the sweep's run settings changed since its runs were made ({}); finished \
                     runs would mix both: restore them, use another --out, or pass --force",
                    out.display(),
                    diff.join(", ")
                );
            }
            eprintln!(
                "warning: {}: sweep settings changed (--force): {}",
                out.display(),
                diff.join(", ")
            );
            crate::metrics::JsonlWriter::open(&out.join("forced.jsonl"), None)?
                .write(&serde_json::json!({ "changed": diff }))?;
        }
    }
    let runs = expand(cfg, out, force, spell)?;
    crate::config::write_json(&out.join("sweep.json"), &runs)?;
    crate::config::write_json(&saved, cfg)?;
    Ok(runs)
}
