//! What a state run is configured by: `vbpr pretrain --obs state`'s settings (per backbone, the
//! encoder its authors pair with it), `vbpr train --obs state`'s (the loop's and each backbone's,
//! EDAC's per-dataset N and η), the backbone names, and the D4RL task a dataset name is of.

use crate::agent::state::cql::CqlSettings;
use crate::agent::state::edac::EdacSettings;
use crate::agent::state::td3bc::Td3bcSettings;
use crate::model::state_encoder::StateEncoderArch;
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// `vbpr pretrain --obs state` settings (defaults: `configs/pretrain-state.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
// No `deny_unknown_fields` (serde refuses it beside `flatten`): `config::load` refuses a key
// the shipped config lacks, and a test holds the shipped keys to the struct's.
pub struct StatePretrainConfig {
    pub steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    pub hidden_dim: usize,
    pub feature_dim: usize,
    /// Which of the authors' encoders (and predictors) to train.
    pub architecture: StateEncoderArch,
    /// Normalise states by the dataset's mean and std (TD3+BC's code); CQL's and EDAC's read raw
    /// states (the card then holds mean 0 and std 1).
    pub normalize_states: bool,
    /// The backbone the authors pair this encoder with (`vbpr pretrain --for`).
    pub paired_with: StateAlgo,
    /// Mean loss logged, and a checkpoint written, every this many updates.
    pub log_every: u64,
    /// ζ and srank of the encoder's features on a held batch of dataset states, at every log
    /// line (the paper's effective dimension, measured as on pixels; top-level keys in the JSON).
    #[serde(flatten)]
    pub rank: crate::config::RankSettings,
    pub seed: u64,
    /// Where each default comes from.
    pub sources: BTreeMap<String, String>,
}

/// `vbpr train --obs state` settings (defaults: `configs/agent-state.json`): the loop's and
/// each backbone's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateAgentConfig {
    pub steps: u64,
    pub batch_size: usize,
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Per backbone, whether raw-state runs normalise states by the dataset's mean and std (the
    /// authors': TD3+BC yes, CQL and EDAC no; a BPR encoder's run reads states as it was
    /// pretrained).
    pub normalize_states: PerBackbone<bool>,
    /// Mean losses logged every this many updates.
    pub log_every: u64,
    pub seed: u64,
    pub cql: CqlSettings,
    pub edac: EdacSettings,
    /// EDAC's N and η per D4RL task (`halfcheetah-medium-expert`), laid onto `edac` for a run
    /// on that task before a `--config` file (which wins).
    pub edac_by_dataset: BTreeMap<String, EdacEnsemble>,
    pub td3bc: Td3bcSettings,
    pub sources: BTreeMap<String, String>,
}

/// EDAC's two per-dataset settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdacEnsemble {
    pub num_critics: usize,
    pub eta: f64,
}

/// One value per state backbone (a setting whose authors' choice differs between them).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerBackbone<T> {
    pub td3bc: T,
    pub cql: T,
    pub edac: T,
}

impl<T: Copy> PerBackbone<T> {
    pub fn get(&self, algo: StateAlgo) -> T {
        match algo {
            StateAlgo::Td3bc => self.td3bc,
            StateAlgo::Cql => self.cql,
            StateAlgo::Edac => self.edac,
        }
    }
}

/// The offline backbones on state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum StateAlgo {
    Td3bc,
    Cql,
    Edac,
}

impl StateAlgo {
    pub fn name(self) -> &'static str {
        match self {
            Self::Td3bc => "td3bc",
            Self::Cql => "cql",
            Self::Edac => "edac",
        }
    }

    pub const ALL: [StateAlgo; 3] = [Self::Td3bc, Self::Cql, Self::Edac];
}

impl StatePretrainConfig {
    /// TD3+BC's pairing (`configs/pretrain-state.json`), overridden by `file`.
    pub fn load(file: Option<&Path>) -> Result<Self> {
        Self::load_for(StateAlgo::Td3bc, file)
    }

    /// The encoder the authors pair with `backbone` (`configs/pretrain-state[-cql|-edac].json`),
    /// overridden by `file`.
    pub fn load_for(backbone: StateAlgo, file: Option<&Path>) -> Result<Self> {
        let name = match backbone {
            StateAlgo::Td3bc => "pretrain-state",
            StateAlgo::Cql => "pretrain-state-cql",
            StateAlgo::Edac => "pretrain-state-edac",
        };
        crate::config::load(name, file)
    }
}

impl StateAgentConfig {
    /// The shipped defaults overridden by `file`, for no dataset in particular.
    pub fn load(file: Option<&Path>) -> Result<Self> {
        crate::config::load("agent-state", file)
    }

    /// The settings of a run on `dataset`: the shipped defaults, that task's `edac_by_dataset`
    /// row laid onto `edac`, then `file`.
    pub fn load_for(dataset: &str, file: Option<&Path>) -> Result<Self> {
        let mut value = crate::config::shipped_value("agent-state")?;
        if let Some(task) = d4rl_task(dataset) {
            if let Some(row) = value["edac_by_dataset"].get(&task).cloned() {
                for key in ["num_critics", "eta"] {
                    value["edac"][key] = row[key].clone();
                }
            }
        }
        crate::config::load_over("agent-state", value, file)
    }
}

/// The D4RL task a dataset's name is of, `<env>-<level>` (`hopper-medium-expert`), whatever its
/// spelling: D4RL's `hopper-medium-expert-v2` or file name `hopper_medium_expert-v2.hdf5`, a
/// Minari id `mujoco/hopper/medium-v0`, a path to one.
pub fn d4rl_task(dataset: &str) -> Option<String> {
    let name = dataset.to_ascii_lowercase().replace(['_', '/', '.'], "-");
    let env = ["halfcheetah", "hopper", "walker2d"]
        .into_iter()
        .find(|e| name.contains(e))?;
    let rest = &name[name.find(env)? + env.len()..];
    // Longest first: `medium-expert` before `medium`.
    let level = [
        "medium-expert",
        "medium-replay",
        "full-replay",
        "medium",
        "expert",
        "random",
    ]
    .into_iter()
    .find(|l| rest.contains(l))?;
    Some(format!("{env}-{level}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dataset_names_its_d4rl_task_in_every_spelling() {
        for (name, task) in [
            ("hopper-medium-expert-v2", Some("hopper-medium-expert")),
            (
                "halfcheetah_medium_replay-v2.hdf5",
                Some("halfcheetah-medium-replay"),
            ),
            ("mujoco/walker2d/expert-v0", Some("walker2d-expert")),
            ("/data/d4rl/hopper-medium-v5", Some("hopper-medium")),
            ("cheetah_run_medium", None),
        ] {
            assert_eq!(d4rl_task(name).as_deref(), task, "{name}");
        }
    }

    /// `vbpr train --obs state --algo cql` runs the authors' MuJoCo launch by default (fixed
    /// min-Q weight 5, no Lagrange, log σ in [−5, 2], rlkit's log π, init and separate targets),
    /// the shipped file and the Rust defaults agree, and each of those defaults names the file
    /// of the authors' code it comes from.
    #[test]
    fn cql_and_edac_defaults_are_the_authors_launch_with_their_sources() {
        use crate::agent::state::cql::CqlSettings;
        use crate::agent::state::edac::EdacSettings;
        use crate::agent::state::{LogDet, NetInit, TargetStart};
        let shipped = StateAgentConfig::load(None).unwrap();
        assert_eq!(shipped.cql, CqlSettings::default());
        assert_eq!(shipped.edac, EdacSettings::default());
        let c = shipped.cql;
        assert_eq!((c.min_q_weight, c.lagrange), (5.0, false));
        assert_eq!((c.log_std_min, c.log_std_max), (-5.0, 2.0));
        assert_eq!(
            (c.log_det, c.init, c.targets),
            (LogDet::Rlkit, NetInit::Rlkit, TargetStart::Separate)
        );
        let e = shipped.edac;
        assert_eq!(
            (e.log_det, e.targets),
            (LogDet::Rlkit, TargetStart::Separate)
        );
        for key in [
            "cql.min_q_weight",
            "cql.lagrange",
            "cql.log_std_min",
            "cql.log_det",
            "cql.init",
            "cql.targets",
            "edac.log_std_min",
            "edac.log_det",
            "edac.targets",
        ] {
            let source = &shipped.sources[key];
            assert!(
                source.contains(".py:") || source.contains(".sh:"),
                "{key}: '{source}' names no file:line"
            );
        }
    }

    /// EDAC's N and η come from the task's row of `edac_by_dataset` in a plain `vbpr train`,
    /// and a `--config` file's own values win over the row.
    #[test]
    fn edac_takes_its_per_dataset_settings_unless_a_config_sets_them() {
        let hopper = StateAgentConfig::load_for("hopper-medium-expert-v2", None).unwrap();
        assert_eq!((hopper.edac.num_critics, hopper.edac.eta), (50, 1.0));
        let cheetah = StateAgentConfig::load_for("halfcheetah-medium-v2", None).unwrap();
        assert_eq!((cheetah.edac.num_critics, cheetah.edac.eta), (10, 1.0));
        let other = StateAgentConfig::load_for("my-own-data", None).unwrap();
        let shipped = StateAgentConfig::load(None).unwrap();
        assert_eq!(other.edac, shipped.edac);
        let file = std::env::temp_dir().join(format!("vbpr-edac-{}.json", std::process::id()));
        std::fs::write(&file, r#"{"edac": {"eta": 2.0}}"#).unwrap();
        let own = StateAgentConfig::load_for("hopper-medium-expert-v2", Some(&file)).unwrap();
        std::fs::remove_file(&file).ok();
        assert_eq!((own.edac.num_critics, own.edac.eta), (50, 2.0));
        // The authors' normalisation per backbone.
        let n = shipped.normalize_states;
        assert_eq!((n.td3bc, n.cql, n.edac), (true, false, false));
    }
}
