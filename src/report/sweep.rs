//! A sweep's listing, `<sweep>/sweep.json`: one record per `vbpr` run of the grid (written by
//! `vbpr sweep`, read by `vbpr report`).
//!
//! Layout: `<out>/sweep.json`, `<out>/<dataset>/bpr-<seed>/`, `<out>/<dataset>/<method>-<seed>/`
//! with `log.txt` beside each run's own files.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Pretraining runs come first; agent runs may need one.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, Hash)]
#[serde(rename_all = "lowercase")]
pub enum RunKind {
    Pretrain,
    Train,
}

/// One `vbpr` invocation of the sweep.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SweepRun {
    pub kind: RunKind,
    pub dataset: String,
    pub method: String,
    pub seed: u64,
    pub out: PathBuf,
    /// Arguments after `vbpr`.
    pub args: Vec<String>,
    /// Index of the pretraining run this one needs, if any.
    pub needs: Option<usize>,
}

/// The distraction level a dataset name carries (`…_easy`, `…_medium`, `…_hard`).
pub fn dataset_level(dataset: &str) -> Option<&'static str> {
    let stem = dataset.trim_end_matches("_64px");
    ["easy", "medium", "hard"]
        .into_iter()
        .find(|l| stem.ends_with(&format!("_{l}")) && stem.starts_with("distracting_"))
}

/// A run whose `summary.json` exists is finished.
pub fn is_done(run: &SweepRun) -> bool {
    run.out.join("summary.json").is_file()
}
