//! A sweep file (`configs/sweep-*.json`) expanded into runs: pretraining runs first, one per
//! (pretraining, dataset, seed) the methods need, then the agent runs, each pointing at its
//! pretraining. The engine decides what runs; how a run is spelled as `vbpr` arguments is the
//! CLI's ([`Spelling`]), so no flag is written here. The methods say what the datasets hold:
//! pixel agents (`drqbc`, `bpr+drqcql`) run on V-D4RL, the state backbones (`td3bc`,
//! `bpr+edac`) on D4RL/Minari files, one kind per sweep.

use super::listing::{dataset_level, Job, SweepRun};
use super::method::{Backbone, Encoding, Method, Pretraining};
use crate::agent::AgentConfig;
use crate::config::{write_json, BudgetName};
use crate::data::ObsKind;
use crate::device::DeviceChoice;
use crate::env::Distraction;
use crate::train::state::{StateAgentConfig, StatePretrainConfig};
use crate::train::{EncoderChoice, PretrainConfig};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// A sweep file (`configs/sweep-*.json`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    pub name: String,
    pub datasets: Vec<String>,
    #[serde(default)]
    pub data_dir: Option<PathBuf>,
    pub methods: Vec<Method>,
    pub seeds: Vec<u64>,
    /// Eval modes of the pixel agents; `{level}` is replaced by the dataset's distraction
    /// level (none given: the agent config's). State backbones evaluate in Gymnasium, without
    /// distractions.
    #[serde(default)]
    pub eval_modes: Vec<String>,
    /// A budget preset for every run (pretraining and agent steps).
    #[serde(default)]
    pub budget: Option<BudgetName>,
    #[serde(default)]
    pub device: Option<DeviceChoice>,
    /// Keys of `configs/pretrain.json` (on state: `configs/pretrain-state.json`) to override in
    /// every pretraining run.
    #[serde(default)]
    pub pretrain: Map<String, Value>,
    /// Keys of `configs/<algo>.json` (on state: `configs/agent-state.json`, whose backbones
    /// keep their settings in sections: `{"steps": 100000, "td3bc": {"alpha": 2.5}}`) to
    /// override in every agent run.
    #[serde(default)]
    pub train: Map<String, Value>,
    /// Per dataset, keys to override on top of `train` in that dataset's agent runs (EDAC's
    /// N and η are chosen per dataset: `{"hopper-medium-expert-v2": {"edac": {"num_critics":
    /// 50, "eta": 1.0}}}`). Every key names a dataset of the sweep.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub train_by_dataset: BTreeMap<String, Map<String, Value>>,
    /// Where the sweep's settings come from (free text per setting; no run reads it).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sources: BTreeMap<String, String>,
    #[serde(default)]
    pub eval_workers: Option<usize>,
    #[serde(default)]
    pub backgrounds: Option<PathBuf>,
}

/// What every run of the grid shares the shape of: its dataset, seed, folder and settings.
#[derive(Clone, Debug, PartialEq)]
pub struct RunPlace {
    pub obs: ObsKind,
    pub dataset: String,
    pub data_dir: Option<PathBuf>,
    pub seed: u64,
    pub device: DeviceChoice,
    pub out: PathBuf,
    /// The override file of the run's config (under `<sweep>/configs/`), if the sweep has one.
    pub config: Option<PathBuf>,
    pub budget: Option<BudgetName>,
    /// Resume under changed settings (`vbpr sweep --force`).
    pub force: bool,
}

/// A pretraining run of the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct PretrainRun {
    pub place: RunPlace,
    pub pretraining: Pretraining,
}

/// An agent run of the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainRun {
    pub place: RunPlace,
    pub method: Method,
    pub encoder: EncoderChoice,
    pub eval_modes: Vec<Distraction>,
    pub eval_workers: usize,
    pub backgrounds: Option<PathBuf>,
}

/// How a run is written as `vbpr` arguments (the CLI's typed commands render them, and parse
/// back into the same values).
pub trait Spelling {
    fn pretrain(&self, run: &PretrainRun) -> Vec<String>;
    fn train(&self, run: &TrainRun) -> Vec<String>;
}

/// Keys of a sweep config that only add or leave out runs (or, `sources`, document them);
/// every other key changes the runs themselves.
const GRID_KEYS: [&str; 5] = ["name", "datasets", "methods", "seeds", "sources"];

/// The differences between the sweep config its runs were made under and `cfg` in the keys
/// that change runs.
pub fn changed_settings(old: &Value, cfg: &SweepConfig) -> Result<Vec<String>> {
    let strip = |v: &Value| {
        let mut v = v.clone();
        if let Some(o) = v.as_object_mut() {
            for k in GRID_KEYS {
                o.remove(k);
            }
        }
        v
    };
    let new = serde_json::to_value(cfg)?;
    Ok(crate::checkpoint::config_differences(
        &strip(old),
        &strip(&new),
    ))
}

/// `over` laid onto `base`, key by key into nested objects.
fn merged(base: &Map<String, Value>, over: &Map<String, Value>) -> Map<String, Value> {
    let mut out = base.clone();
    for (key, v) in over {
        match (out.get(key), v) {
            (Some(Value::Object(b)), Value::Object(o)) => {
                let inner = merged(b, o);
                out.insert(key.clone(), Value::Object(inner));
            }
            _ => {
                out.insert(key.clone(), v.clone());
            }
        }
    }
    out
}

/// Write an override file for `name`'s config and check it loads.
fn override_file(
    dir: &Path,
    name: &str,
    keys: &Map<String, Value>,
    check: impl Fn(&Path) -> Result<()>,
) -> Result<Option<PathBuf>> {
    if keys.is_empty() {
        return Ok(None);
    }
    std::fs::create_dir_all(dir)?;
    let path = dir.join(format!("{name}.json"));
    write_json(&path, keys)?;
    check(&path)?;
    Ok(Some(path))
}

/// The eval modes of `cfg` on `dataset`: `{level}` becomes the dataset's distraction level
/// (a mode naming `{level}` is left out on an undistracted dataset).
fn eval_modes(cfg: &SweepConfig, dataset: &str) -> Result<Vec<Distraction>> {
    let level = dataset_level(dataset);
    cfg.eval_modes
        .iter()
        .filter_map(|m| match (m.contains("{level}"), level) {
            (true, Some(l)) => Some(m.replace("{level}", l.name())),
            (true, None) => None,
            (false, _) => Some(m.clone()),
        })
        .map(|m| {
            m.parse()
                .with_context(|| format!("sweep '{}': eval mode '{m}'", cfg.name))
        })
        .collect()
}

/// What the sweep's datasets hold, as its methods say: one kind per sweep (a V-D4RL name is no
/// D4RL file), and on state no distraction modes (Gymnasium evaluates clean).
pub fn sweep_obs(cfg: &SweepConfig) -> Result<ObsKind> {
    let first = cfg
        .methods
        .first()
        .map_or(ObsKind::Pixels, |m| m.algo.obs());
    if let Some(other) = cfg.methods.iter().find(|m| m.algo.obs() != first) {
        bail!(
            "sweep '{}': methods '{}' and '{}' train on different data (pixels and state); \
             one sweep holds one kind",
            cfg.name,
            cfg.methods[0],
            other
        );
    }
    if first == ObsKind::State && !cfg.eval_modes.is_empty() {
        bail!(
            "sweep '{}': eval_modes are distractions for the pixel agents; the state backbones \
             evaluate in Gymnasium MuJoCo without them (leave eval_modes out)",
            cfg.name
        );
    }
    Ok(first)
}

/// Expand the grid into runs (pretraining runs first, then agent runs), spelled by `spell`;
/// `force` lets unfinished runs resume under changed settings.
pub fn expand(
    cfg: &SweepConfig,
    out: &Path,
    force: bool,
    spell: &dyn Spelling,
) -> Result<Vec<SweepRun>> {
    if cfg.datasets.is_empty() || cfg.methods.is_empty() || cfg.seeds.is_empty() {
        bail!(
            "sweep '{}': datasets, methods and seeds must not be empty",
            cfg.name
        );
    }
    let obs = sweep_obs(cfg)?;
    let configs = out.join("configs");
    let pretrain_config = match obs {
        ObsKind::Pixels => override_file(&configs, "pretrain", &cfg.pretrain, |p| {
            PretrainConfig::load(Some(p)).map(|_| ())
        })?,
        ObsKind::State => override_file(&configs, "pretrain-state", &cfg.pretrain, |p| {
            StatePretrainConfig::load(Some(p)).map(|_| ())
        })?,
    };
    if let Some(d) = cfg
        .train_by_dataset
        .keys()
        .find(|d| !cfg.datasets.contains(d))
    {
        bail!(
            "sweep '{}': train_by_dataset names '{d}', which is not one of its datasets ({})",
            cfg.name,
            cfg.datasets.join(", ")
        );
    }
    // One override file per agent config and dataset with settings of its own.
    let mut train_configs = HashMap::new();
    for m in &cfg.methods {
        for dataset in &cfg.datasets {
            let (keys, suffix) = match cfg.train_by_dataset.get(dataset) {
                Some(own) => (
                    merged(&cfg.train, own),
                    format!("@{}", crate::checkpoint::dataset_folder(dataset)),
                ),
                None => (cfg.train.clone(), String::new()),
            };
            let file = match m.algo {
                Backbone::Pixels(algo) => {
                    override_file(&configs, &format!("{}{suffix}", algo.name()), &keys, |p| {
                        AgentConfig::load(algo, Some(p)).map(|_| ())
                    })?
                }
                // One file for every backbone on state (each reads its own section).
                Backbone::State(_) => {
                    override_file(&configs, &format!("agent-state{suffix}"), &keys, |p| {
                        StateAgentConfig::load(Some(p)).map(|_| ())
                    })?
                }
            };
            train_configs.insert((m.algo, dataset.clone()), file);
        }
    }
    // Runs live under the dataset's folder name (a Minari id `mujoco/hopper/expert-v0` is one
    // folder, `expert-v0`, as `vbpr train --obs state` names it); V-D4RL names are their own.
    let folder = |dataset: &str| match obs {
        ObsKind::Pixels => out.join(dataset),
        ObsKind::State => out.join(crate::checkpoint::dataset_folder(dataset)),
    };
    let place = |dataset: &str, seed: u64, dir: PathBuf, config: &Option<PathBuf>| RunPlace {
        obs,
        dataset: dataset.to_string(),
        data_dir: cfg.data_dir.clone(),
        seed,
        device: cfg.device.unwrap_or(DeviceChoice::Auto),
        out: dir,
        config: config.clone(),
        budget: cfg.budget,
        force,
    };
    let mut runs = Vec::new();
    let mut pretrain_index = HashMap::new();
    // One pretraining run per pretraining the methods need, in the order methods name them,
    // each shared by every agent on the same dataset and seed.
    let mut pretrainings: Vec<Pretraining> = Vec::new();
    for p in cfg.methods.iter().filter_map(Method::pretraining) {
        if !pretrainings.contains(&p) {
            pretrainings.push(p);
        }
    }
    for &pretraining in &pretrainings {
        for dataset in &cfg.datasets {
            for &seed in &cfg.seeds {
                let dir =
                    folder(dataset).join(crate::checkpoint::run_name(&[&pretraining.tag()], seed));
                let run = PretrainRun {
                    place: place(dataset, seed, dir.clone(), &pretrain_config),
                    pretraining,
                };
                pretrain_index.insert((dataset.clone(), seed, pretraining), runs.len());
                runs.push(SweepRun {
                    job: Job::Pretrain { pretraining },
                    dataset: dataset.clone(),
                    seed,
                    out: dir,
                    args: spell.pretrain(&run),
                });
            }
        }
    }
    for dataset in &cfg.datasets {
        let modes = eval_modes(cfg, dataset)?;
        for &method in &cfg.methods {
            for &seed in &cfg.seeds {
                let dir = folder(dataset).join(crate::checkpoint::run_name(
                    &[&method.name().replace('+', "-")],
                    seed,
                ));
                let needs = method
                    .pretraining()
                    .map(|p| pretrain_index[&(dataset.clone(), seed, p)]);
                let encoder = match (needs, method.encoding, obs) {
                    (Some(k), _, _) => EncoderChoice::Pretrained(runs[k].out.clone()),
                    (None, Encoding::Random, _) => EncoderChoice::Random,
                    // On state the baseline reads the raw (normalised) state, and co-training
                    // starts from it too.
                    (None, _, ObsKind::State) => EncoderChoice::Pretrained("raw".into()),
                    (None, _, ObsKind::Pixels) => EncoderChoice::Scratch,
                };
                let run = TrainRun {
                    place: place(
                        dataset,
                        seed,
                        dir.clone(),
                        &train_configs[&(method.algo, dataset.clone())],
                    ),
                    method,
                    encoder,
                    eval_modes: modes.clone(),
                    eval_workers: cfg.eval_workers.unwrap_or(1),
                    backgrounds: cfg.backgrounds.clone(),
                };
                runs.push(SweepRun {
                    job: Job::Train { method, needs },
                    dataset: dataset.clone(),
                    seed,
                    out: dir,
                    args: spell.train(&run),
                });
            }
        }
    }
    Ok(runs)
}
