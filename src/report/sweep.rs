//! A sweep's listing, `<sweep>/sweep.json`: one record per `vbpr` run of the grid (written by
//! `vbpr sweep`, read by `vbpr report`).
//!
//! Layout: `<out>/sweep.json`; pretraining runs at `<out>/<dataset>/<objective tag>-<seed>/`
//! (`bpr-0`, `bpr-release-0`, `curl-0`, …); agent runs at `<out>/<dataset>/<method>-<seed>/` with
//! `+` written as `-` (`bpr-drqbc-0`, `random-drqbc-0`); `log.txt` beside each run's own files.

use crate::model::Layout;
use crate::objective::Objective;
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

use crate::data::names::DistractionLevel;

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

/// A run whose `summary.json` exists is finished.
pub fn is_done(run: &SweepRun) -> bool {
    run.out.join("summary.json").is_file()
}

/// Where a method's encoder comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// Trained from scratch by the agent (`drqbc`).
    Scratch,
    /// Pretrained by an objective, then frozen: `bpr+drqbc` (the paper's layout),
    /// `bpr-release+drqbc` (the release code's), `driml+`, `homer+`, `curl+`, `inverse+`,
    /// `sgi+drqbc` (the BPR paper's Figure 4 baselines, all in the paper's layout).
    Pretrained(Objective, Layout),
    /// A fresh encoder trained by the BPR loss alongside the agent (`bpr-cotrain+drqbc`).
    Cotrain,
    /// A fresh encoder, frozen and never trained (`random+drqbc`): the control for what any
    /// pretraining adds.
    Random,
}

impl Encoding {
    /// The encoding of a method name (`prefix+agent`, or an agent alone from scratch); `None`
    /// for an unknown prefix.
    pub fn of_method(method: &str) -> Option<Self> {
        match method.split_once('+') {
            Some((prefix, _)) => Self::parse(prefix),
            None => Some(Encoding::Scratch),
        }
    }

    /// The method-name prefix (before `+`), or `None` from scratch.
    pub fn prefix(self) -> Option<String> {
        match self {
            Encoding::Scratch => None,
            Encoding::Pretrained(Objective::Bpr, Layout::Release) => Some("bpr-release".into()),
            Encoding::Pretrained(o, _) => Some(o.name().into()),
            Encoding::Cotrain => Some("bpr-cotrain".into()),
            Encoding::Random => Some("random".into()),
        }
    }

    /// The encoding a method-name prefix names (`None`: unknown).
    pub fn parse(prefix: &str) -> Option<Self> {
        match prefix {
            "bpr-release" => Some(Encoding::Pretrained(Objective::Bpr, Layout::Release)),
            "bpr-cotrain" => Some(Encoding::Cotrain),
            "random" => Some(Encoding::Random),
            _ => <Objective as clap::ValueEnum>::from_str(prefix, false)
                .ok()
                .map(|o| Encoding::Pretrained(o, Layout::Paper)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::dataset_level;

    #[test]
    fn a_distracted_datasets_level_is_read_with_either_resolution_suffix() {
        for name in [
            "distracting_cheetah_run_medium_expert_hard",
            "distracting_cheetah_run_medium_expert_hard_84px",
            "distracting_cheetah_run_medium_expert_hard_64px",
        ] {
            assert_eq!(
                dataset_level(name),
                Some(crate::data::names::DistractionLevel::Hard),
                "{name}"
            );
        }
        assert_eq!(dataset_level("cheetah_run_medium_expert_84px"), None);
        assert_eq!(dataset_level("walker_walk_medium"), None);
    }
}
