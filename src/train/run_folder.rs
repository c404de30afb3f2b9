//! A state run's folder, shared by state pretraining and state training: the lock and the
//! config check ([`checkpoint::prepare_run_dir`]), the counters a checkpoint carries with the
//! sums of the metrics line in progress (bit for bit, so a resumed run writes the lines an
//! uninterrupted one does), atomic checkpoints, the progress bar, and the stop at a signal.

use crate::checkpoint;
use crate::data::state::{load_state_dataset, StateDataset};
use crate::device::DeviceChoice;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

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

/// One run folder: lock, config, logs, checkpoint, progress.
pub struct RunFolder {
    pub out: PathBuf,
    pub resume_from: Option<PathBuf>,
    pub state: RunState,
    pub bar: Option<indicatif::ProgressBar>,
    pub started: Instant,
    /// When the last checkpoint was written, and how long a run may go without one
    /// (`$VBPR_CHECKPOINT_SECONDS`, default 600): a hard kill (SIGKILL after a cluster's
    /// KillWait, the OOM killer, a node lost) loses at most that much work.
    last_checkpoint: std::cell::Cell<Instant>,
    checkpoint_every: std::time::Duration,
    pub _dir: checkpoint::RunDir,
}

/// The wall-clock checkpoint interval: `$VBPR_CHECKPOINT_SECONDS`, else 10 minutes.
pub fn checkpoint_interval() -> Result<std::time::Duration> {
    let secs = match std::env::var("VBPR_CHECKPOINT_SECONDS") {
        Ok(v) => v.trim().parse::<u64>().map_err(|_| {
            anyhow::anyhow!("$VBPR_CHECKPOINT_SECONDS={v}: not a whole number of seconds")
        })?,
        Err(_) => 600,
    };
    Ok(std::time::Duration::from_secs(secs))
}

impl RunFolder {
    pub fn open(args: &StateRunArgs, log: &str, total: u64) -> Result<Self> {
        let dir = checkpoint::prepare_run_dir(&args.out, args.resume, log)?;
        let resume_from = dir.resume_from.clone();
        let state: RunState = match &resume_from {
            Some(c) => crate::config::load_json(&c.join(checkpoint::STATE_FILE))?,
            None => RunState::default(),
        };
        if resume_from.is_some() {
            eprintln!(
                "{}: resuming at update {}",
                args.out.display(),
                state.update
            );
        }
        let bar = (!args.quiet).then(|| crate::progress::bar(total, "updates"));
        if let Some(b) = &bar {
            b.set_position(state.update);
        }
        Ok(RunFolder {
            out: args.out.clone(),
            resume_from,
            state,
            bar,
            started: Instant::now(),
            last_checkpoint: std::cell::Cell::new(Instant::now()),
            checkpoint_every: checkpoint_interval()?,
            _dir: dir,
        })
    }

    pub fn config(&self, config: &serde_json::Value, force: bool) -> Result<()> {
        checkpoint::write_run_config(
            &self.out,
            self.resume_from.as_deref(),
            self.state.update,
            config,
            force,
        )
    }

    pub fn wall_s(&self, wall0: f64) -> f64 {
        wall0 + self.started.elapsed().as_secs_f64()
    }

    pub fn checkpoint(&self, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        checkpoint::save(&self.out, |tmp| {
            fill(tmp)?;
            crate::config::write_json(&tmp.join(checkpoint::STATE_FILE), &self.state)
        })?;
        self.last_checkpoint.set(Instant::now());
        Ok(())
    }

    /// At an update boundary: the checkpoint (with the interval's sums so far, as at a stop)
    /// when the wall-clock interval has passed since the last one.
    pub fn checkpoint_if_due(
        &mut self,
        wall0: f64,
        fill: impl FnOnce(&Path) -> Result<()>,
    ) -> Result<()> {
        if self.last_checkpoint.get().elapsed() < self.checkpoint_every {
            return Ok(());
        }
        self.state.wall_s = self.wall_s(wall0);
        self.checkpoint(fill)
    }

    /// At an update boundary: if a signal asked to stop, the checkpoint (with the interval's
    /// sums so far and the wall time), then [`crate::interrupt::Interrupted`].
    pub fn stop_if_asked(
        &mut self,
        wall0: f64,
        fill: impl FnOnce(&Path) -> Result<()>,
    ) -> Result<()> {
        if crate::interrupt::requested().is_none() {
            return Ok(());
        }
        self.state.wall_s = self.wall_s(wall0);
        let at = self.state.update;
        crate::interrupt::stop_here(
            &self.out,
            || format!("update {at}"),
            || self.checkpoint(fill),
        )
    }
}
