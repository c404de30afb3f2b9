//! Run settings, one mechanism for all of them: the shipped `configs/<name>.json` is the default
//! (compiled into the binary), a `--config` file overrides some of its keys (nested objects key
//! by key), a key the default does not have is an error naming the key and the file, and the
//! resolved config is written next to the run's results so every number traces to its settings.
//! Command-line flags are applied on top by the CLI. A shipped config may name another as its
//! `"_base"` and hold only what differs from it (the agents' `drqbc`/`drqcql`/`bc` over `agent`).

use anyhow::{bail, Context, Result};
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use serde_json::Value;
use std::path::Path;

/// How a run measures its features' effective dimension on a held batch (the BPR paper's ζ and
/// Kumar et al.'s srank): the same keys in every config that measures it, pixel or state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RankSettings {
    /// Rows of the held batch (fixed for the run, from their own generator).
    pub zeta_batch: usize,
    /// The paper's ζ counts eigenvalues of (Ψ/√n)ᵀ(Ψ/√n) above `zeta_epsilon`.
    pub zeta_epsilon: f64,
    /// Kumar et al.'s srank leaves out a `srank_delta` share of the singular-value mass.
    pub srank_delta: f64,
}

/// When a pixel run, pretraining or agent, logs, measures ζ and checkpoints. Flattened into
/// its config: the keys stay top-level in the JSON files (and in sweep overrides).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cadence {
    /// Metrics line every `log_every` updates (mean loss over the window).
    pub log_every: u64,
    /// ζ and srank of the features on the held batch every `zeta_every` updates (at a log line).
    pub zeta_every: u64,
    /// Atomic checkpoint every `checkpoint_every` updates.
    pub checkpoint_every: u64,
    #[serde(flatten)]
    pub rank: RankSettings,
}

impl Cadence {
    pub fn validate(&self) -> Result<()> {
        if self.log_every == 0 || self.checkpoint_every == 0 || self.zeta_every == 0 {
            bail!("log_every, checkpoint_every and zeta_every must be at least 1");
        }
        Ok(())
    }
}

/// The shipped defaults, by name.
pub fn shipped(name: &str) -> Result<&'static str> {
    Ok(match name {
        "pretrain" => include_str!("../configs/pretrain.json"),
        "agent" => include_str!("../configs/agent.json"),
        "drqbc" => include_str!("../configs/drqbc.json"),
        "drqcql" => include_str!("../configs/drqcql.json"),
        "bc" => include_str!("../configs/bc.json"),
        "ars" => include_str!("../configs/ars.json"),
        "sac" => include_str!("../configs/sac.json"),
        "pretrain-state" => include_str!("../configs/pretrain-state.json"),
        "pretrain-state-cql" => include_str!("../configs/pretrain-state-cql.json"),
        "pretrain-state-edac" => include_str!("../configs/pretrain-state-edac.json"),
        "agent-state" => include_str!("../configs/agent-state.json"),
        "budgets" => include_str!("../configs/budgets.json"),
        other => bail!("no shipped config named '{other}'"),
    })
}

/// The shipped default `name` as JSON, its `"_base"` (if any) resolved: the base's keys with
/// this file's on top (a key the base lacks is an error, as in a `--config` file).
pub fn shipped_value(name: &str) -> Result<Value> {
    let path = Path::new("configs").join(format!("{name}.json"));
    let mut own: Value = serde_json::from_str(shipped(name)?)
        .map_err(|e| anyhow::anyhow!("{}: invalid JSON ({e})", path.display()))?;
    let Some(base) = own.as_object_mut().and_then(|o| o.remove("_base")) else {
        return Ok(own);
    };
    let base = base
        .as_str()
        .with_context(|| format!("{}: \"_base\" is not a config name", path.display()))?;
    let mut value = shipped_value(base)?;
    merge(&mut value, &own, "", &path)?;
    Ok(value)
}

/// The shipped default `name` as a typed value.
pub fn defaults<T: DeserializeOwned>(name: &str) -> T {
    let value = shipped_value(name).expect("a shipped config name");
    serde_json::from_value(value)
        .unwrap_or_else(|e| panic!("configs/{name}.json does not parse as its type: {e}"))
}

/// The shipped default `name`, overridden by the keys of `file` when given.
pub fn load<T: DeserializeOwned>(name: &str, file: Option<&Path>) -> Result<T> {
    load_over(name, shipped_value(name)?, file)
}

/// `value` (the shipped default `name`, possibly adjusted), overridden by the keys of `file`.
pub fn load_over<T: DeserializeOwned>(
    name: &str,
    mut value: Value,
    file: Option<&Path>,
) -> Result<T> {
    if let Some(path) = file {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read config", path.display()))?;
        let over: Value = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: invalid JSON ({e})", path.display()))?;
        if !over.is_object() {
            bail!("{}: a config is a JSON object", path.display());
        }
        merge(&mut value, &over, "", path)?;
    }
    let source = file.map_or(format!("configs/{name}.json"), |p| p.display().to_string());
    serde_json::from_value(value).map_err(|e| anyhow::anyhow!("{source}: invalid config ({e})"))
}

/// Overlay `over` onto `base`, key by key into nested objects; a key `base` lacks is an error.
fn merge(base: &mut Value, over: &Value, prefix: &str, file: &Path) -> Result<()> {
    let (Some(base), Some(over)) = (base.as_object_mut(), over.as_object()) else {
        unreachable!("merge is called on objects");
    };
    for (key, v) in over {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        let Some(slot) = base.get_mut(key) else {
            let known: Vec<&str> = base.keys().map(String::as_str).collect();
            bail!(
                "{}: unknown key '{path}' (known here: {})",
                file.display(),
                known.join(", ")
            );
        };
        if slot.is_object() && v.is_object() {
            merge(slot, v, &path, file)?;
        } else {
            *slot = v.clone();
        }
    }
    Ok(())
}

/// Read a JSON file written by vbpr (run state, cards, policy files) as a typed value.
pub fn load_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: invalid or corrupt ({e})", path.display()))
}

/// Write JSON atomically (temporary file + rename).
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    crate::metrics::write_atomic(path, format!("{text}\n").as_bytes())
}

/// A named pretraining + agent budget from `configs/budgets.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Budget {
    pub about: String,
    pub bpr_steps: u64,
    pub agent_steps: u64,
}

/// The budgets `configs/budgets.json` ships (the BPR paper does not say which it used).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum BudgetName {
    /// The BPR release code: 50k pretraining updates, 55k agent updates.
    BprRelease,
    /// V-D4RL's 550k agent updates.
    Vd4rl,
}

impl BudgetName {
    pub fn key(self) -> &'static str {
        match self {
            Self::BprRelease => "bpr-release",
            Self::Vd4rl => "vd4rl",
        }
    }
    pub fn budget(self) -> Budget {
        let all: std::collections::BTreeMap<String, Budget> = defaults("budgets");
        all.get(self.key())
            .cloned()
            .unwrap_or_else(|| panic!("configs/budgets.json has no '{}'", self.key()))
    }
}

#[cfg(test)]
mod base_tests {
    use super::shipped_value;

    /// The agents' shipped configs are `agent.json` with only their own keys changed.
    #[test]
    fn agent_configs_are_the_base_with_their_deltas() {
        let base = shipped_value("agent").unwrap();
        for (name, changed) in [
            ("drqbc", vec![("algo", serde_json::json!("drqbc"))]),
            (
                "drqcql",
                vec![
                    ("algo", serde_json::json!("drqcql")),
                    ("nstep", serde_json::json!(1)),
                ],
            ),
            ("bc", vec![("algo", serde_json::json!("bc"))]),
        ] {
            let mut want = base.clone();
            for (k, v) in changed {
                want[k] = v;
            }
            let got = shipped_value(name).unwrap();
            assert_eq!(got, want, "{name}");
            assert!(got.get("_base").is_none());
        }
        assert_eq!(base["nstep"], 3);
    }
}
