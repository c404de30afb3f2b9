//! A sweep's listing, `<sweep>/sweep.json`: one record per `vbpr` run of the grid (written by
//! `vbpr sweep`, read by `vbpr report`).
//!
//! Layout: `<out>/sweep.json`; pretraining runs at `<out>/<dataset>/<pretraining tag>-<seed>/`
//! (`bpr-0`, `bpr-release-0`, `curl-0`, …); agent runs at `<out>/<dataset>/<method>-<seed>/` with
//! `+` written as `-` (`bpr-drqbc-0`, `random-drqbc-0`); `log.txt` beside each run's own files.

use super::method::{Method, Pretraining};
use crate::data::names::DistractionLevel;
use crate::data::ObsKind;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// What a run of the sweep does. Written into the record as `"kind"` and `"method"` (a
/// pretraining's tag or an agent's method name), as the listings before these types were.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Job {
    /// A pretraining run, shared by every method on its dataset and seed that needs it.
    Pretrain {
        #[serde(rename = "method")]
        pretraining: Pretraining,
    },
    /// An agent run; `needs` is the index of its pretraining run in the listing.
    Train {
        method: Method,
        #[serde(default)]
        needs: Option<usize>,
    },
}

/// Pretraining runs come first; agent runs may need one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunKind {
    Pretrain,
    Train,
}

/// One `vbpr` invocation of the sweep.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SweepRun {
    #[serde(flatten)]
    pub job: Job,
    pub dataset: String,
    pub seed: u64,
    pub out: PathBuf,
    /// Arguments after `vbpr`.
    pub args: Vec<String>,
}

impl RunKind {
    /// The name of its array and command files (`pretrain.txt`, `train.sbatch`).
    pub fn name(self) -> &'static str {
        match self {
            RunKind::Pretrain => "pretrain",
            RunKind::Train => "train",
        }
    }
}

impl SweepRun {
    pub fn kind(&self) -> RunKind {
        match self.job {
            Job::Pretrain { .. } => RunKind::Pretrain,
            Job::Train { .. } => RunKind::Train,
        }
    }

    /// The agent's method (None for a pretraining run).
    pub fn method(&self) -> Option<Method> {
        match self.job {
            Job::Train { method, .. } => Some(method),
            Job::Pretrain { .. } => None,
        }
    }

    /// The index of the pretraining run this one needs, if any.
    pub fn needs(&self) -> Option<usize> {
        match self.job {
            Job::Train { needs, .. } => needs,
            Job::Pretrain { .. } => None,
        }
    }

    /// The method's name, or the pretraining's tag: what progress lines and errors call it.
    pub fn name(&self) -> String {
        match self.job {
            Job::Pretrain { pretraining } => pretraining.tag(),
            Job::Train { method, .. } => method.name(),
        }
    }

    /// A run whose `summary.json` exists is finished.
    pub fn is_done(&self) -> bool {
        self.out.join("summary.json").is_file()
    }
}

/// The runs of the sweep in `dir`, from its `sweep.json`. A run folder the listing names that
/// is not there but is in `dir` (a cluster's sweep folder copied elsewhere: its listing holds
/// the cluster's absolute paths) is read from `dir`: runs live at `<sweep>/<dataset>/<run>`.
pub fn read_listing(dir: &std::path::Path) -> anyhow::Result<Vec<SweepRun>> {
    use anyhow::Context;
    let listing = dir.join("sweep.json");
    let text = std::fs::read_to_string(&listing).with_context(|| {
        format!(
            "{}: not a sweep directory (no sweep.json; run `vbpr sweep` first)",
            dir.display()
        )
    })?;
    let mut runs: Vec<SweepRun> = serde_json::from_str(&text)
        .with_context(|| format!("{}: corrupt sweep.json", dir.display()))?;
    for run in &mut runs {
        let parts: Vec<_> = run.out.components().rev().take(2).collect();
        if run.out.exists() || parts.len() < 2 {
            continue;
        }
        let moved = dir.join(parts[1]).join(parts[0]);
        if moved.exists() {
            run.out = moved;
        }
    }
    Ok(runs)
}

/// What the runs of the sweep in `dir` train on, read from its `sweep.json` (pixels when there
/// is none: a folder of pixel runs has no listing either way).
pub fn listed_obs(dir: &std::path::Path) -> anyhow::Result<ObsKind> {
    if !dir.join("sweep.json").is_file() {
        return Ok(ObsKind::Pixels);
    }
    let runs = read_listing(dir)?;
    Ok(runs
        .iter()
        .find_map(SweepRun::method)
        .map_or(ObsKind::Pixels, |m| m.algo.obs()))
}

/// The distraction level a dataset name carries (`…_easy`, `…_medium`, `…_hard`).
pub fn dataset_level(dataset: &str) -> Option<DistractionLevel> {
    // Either resolution suffix (`…_hard_64px`, `…_hard_84px`; none means 84 px).
    let stem = dataset
        .strip_suffix("_64px")
        .or_else(|| dataset.strip_suffix("_84px"))
        .unwrap_or(dataset);
    DistractionLevel::ALL
        .into_iter()
        .find(|l| stem.ends_with(&format!("_{}", l.name())) && stem.starts_with("distracting_"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_distracted_datasets_level_is_read_with_either_resolution_suffix() {
        for name in [
            "distracting_cheetah_run_medium_expert_hard",
            "distracting_cheetah_run_medium_expert_hard_84px",
            "distracting_cheetah_run_medium_expert_hard_64px",
        ] {
            assert_eq!(dataset_level(name), Some(DistractionLevel::Hard), "{name}");
        }
        assert_eq!(dataset_level("cheetah_run_medium_expert_84px"), None);
        assert_eq!(dataset_level("walker_walk_medium"), None);
    }

    #[test]
    fn a_listing_keeps_the_format_of_the_string_typed_one() {
        // A record as `vbpr sweep` wrote it before the types (curves/ hold such listings).
        let old = r#"[
          {"kind":"pretrain","dataset":"d","method":"bpr-release","seed":1,"out":"o/bpr-release-1","args":[],"needs":null},
          {"kind":"train","dataset":"d","method":"bpr-release+drqcql","seed":1,"out":"o/x","args":["train"],"needs":0}
        ]"#;
        let runs: Vec<SweepRun> = serde_json::from_str(old).unwrap();
        assert_eq!(runs[0].kind(), RunKind::Pretrain);
        assert_eq!(runs[0].name(), "bpr-release");
        assert_eq!(runs[1].needs(), Some(0));
        assert_eq!(runs[1].method().unwrap().name(), "bpr-release+drqcql");
        let again: Vec<SweepRun> =
            serde_json::from_str(&serde_json::to_string(&runs).unwrap()).unwrap();
        assert_eq!(again, runs);
        let text = serde_json::to_value(&runs[1]).unwrap();
        assert_eq!(text["kind"], "train");
        assert_eq!(text["method"], "bpr-release+drqcql");
        // A misspelt method is refused when the listing is read, not later.
        let bad = old.replace("bpr-release+drqcql", "bpr-relase+drqcql");
        assert!(serde_json::from_str::<Vec<SweepRun>>(&bad).is_err());
    }
}
