//! A state run's folder, shared by state pretraining and state training: its arguments, default
//! place and dataset, and the counters a checkpoint carries with the sums of the metrics line in
//! progress (bit for bit, so a resumed run writes the lines an uninterrupted one does), over
//! the run folder every loop shares ([`crate::run_folder`]).

use crate::checkpoint;
use crate::data::state::{load_state_dataset, StateDataset};
use crate::device::DeviceChoice;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Clone, Debug)]
pub struct StateRunArgs {
    pub dataset: String,
    pub data_dir: Option<PathBuf>,
    pub device: DeviceChoice,
    pub out: PathBuf,
    pub resume: bool,
    pub force: bool,
    pub quiet: bool,
    /// Parallel evaluation episodes (agents only).
    pub workers: usize,
}

/// A state run's default folder: `runs/state/<dataset>/<what>-<seed>`.
pub fn default_out(dataset: &str, what: &[&str], seed: u64) -> PathBuf {
    PathBuf::from("runs")
        .join("state")
        .join(checkpoint::dataset_folder(dataset))
        .join(checkpoint::run_name(what, seed))
}

pub fn load_dataset(args: &StateRunArgs) -> Result<StateDataset> {
    let ds = load_state_dataset(&args.dataset, args.data_dir.as_deref())?;
    if ds.is_empty() {
        bail!("{}: the dataset has no transitions", ds.path.display());
    }
    Ok(ds)
}

/// Counters a run checkpoints.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct RunState {
    pub update: u64,
    pub wall_s: f64,
    /// The sums since the last metrics line: nonzero only in a checkpoint written at a stop
    /// between two lines (periodic checkpoints follow a line).
    #[serde(default)]
    pub interval: IntervalSums,
}

/// Sums over the updates since the last metrics line (the line writes their means), kept bit
/// for bit by a checkpoint so that a run stopped between two lines writes the same line after
/// its resume.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IntervalSums {
    pub updates: u64,
    /// Updates that stepped the actor (TD3+BC's is delayed).
    pub actor_updates: u64,
    /// The critic loss (on state pretraining: the objective's loss).
    #[serde(with = "crate::schedule::exact_f64")]
    pub critic: f64,
    #[serde(with = "crate::schedule::exact_f64")]
    pub actor: f64,
    #[serde(with = "crate::schedule::exact_f64")]
    pub cql: f64,
    #[serde(with = "crate::schedule::exact_f64")]
    pub diversity: f64,
    #[serde(with = "crate::schedule::exact_f64")]
    pub bpr: f64,
    /// TD3+BC's actor terms, over its actor updates: the sums of mean Q and of the BC error,
    /// and the largest Q (meaningful once `actor_updates` > 0).
    #[serde(default, with = "crate::schedule::exact_f64")]
    pub q_mean: f64,
    #[serde(default, with = "crate::schedule::exact_f64")]
    pub q_max: f64,
    #[serde(default, with = "crate::schedule::exact_f64")]
    pub bc: f64,
}

crate::counters_with_wall_time!(RunState, update);

/// A state run's folder: the shared [`crate::run_folder::RunFolder`] over [`RunState`].
pub type RunFolder = crate::run_folder::RunFolder<RunState>;

/// Lock and open a state run's folder (`log`: the file that tells a used folder), its bar over
/// `total` updates.
pub fn open_folder(args: &StateRunArgs, log: &str, total: u64) -> Result<RunFolder> {
    let mut folder = RunFolder::open(&args.out, args.resume, log, "update", RunState::default)?;
    folder.show_progress(args.quiet, total, "updates");
    Ok(folder)
}
