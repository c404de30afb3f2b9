//! A long run's folder, the same for every loop — pixel pretraining and agents, state
//! pretraining and training, SAC and ARS: the lock and the config check
//! ([`checkpoint::prepare_run_dir`]), the loop's counters read back from the last checkpoint,
//! the progress bar, atomic checkpoints holding those counters (`state.json`) beside what the
//! loop writes, a checkpoint at least every `$VBPR_CHECKPOINT_SECONDS` of wall time (default
//! 600: a hard kill — SIGKILL after a cluster's KillWait, the OOM killer, a node lost — loses at
//! most that much work), the stop at a signal, and the summary.
//!
//! A loop checkpoints at its own cadence with [`RunFolder::checkpoint`] and calls
//! [`RunFolder::boundary`] wherever it could stop (between two updates, two episodes, two
//! iterations): the counters it keeps in [`RunFolder::state`] must then be all it needs to
//! continue exactly (the sums of a metrics line in progress included).

use crate::checkpoint;
use anyhow::{Context, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What a loop's checkpoint carries in `state.json`: its position and whatever a resume needs
/// to continue exactly.
pub trait Counters: Serialize + DeserializeOwned {
    /// Updates, steps or iterations done.
    fn done(&self) -> u64;
    /// The run's wall time over all its invocations, for loops that keep it (0 elsewhere).
    fn wall_s(&self) -> f64 {
        0.0
    }
    /// Record the run's wall time before a checkpoint (loops that keep it).
    fn set_wall_s(&mut self, _wall_s: f64) {}
}

/// [`Counters`] for a loop's state struct whose position is the field `$done` and whose
/// `wall_s` field keeps the run's wall time.
#[macro_export]
macro_rules! counters_with_wall_time {
    ($state:ty, $done:ident) => {
        impl $crate::run_folder::Counters for $state {
            fn done(&self) -> u64 {
                self.$done
            }
            fn wall_s(&self) -> f64 {
                self.wall_s
            }
            fn set_wall_s(&mut self, wall_s: f64) {
                self.wall_s = wall_s;
            }
        }
    };
}

/// The wall-clock checkpoint interval: `$VBPR_CHECKPOINT_SECONDS`, else 10 minutes.
pub fn checkpoint_interval() -> Result<Duration> {
    let secs = match std::env::var("VBPR_CHECKPOINT_SECONDS") {
        Ok(v) => v.trim().parse::<u64>().map_err(|_| {
            anyhow::anyhow!("$VBPR_CHECKPOINT_SECONDS={v}: not a whole number of seconds")
        })?,
        Err(_) => 600,
    };
    Ok(Duration::from_secs(secs))
}

/// One run folder: lock, config, counters, checkpoints, progress, summary.
pub struct RunFolder<S> {
    pub out: PathBuf,
    /// The checkpoint this invocation resumed from.
    pub resume_from: Option<PathBuf>,
    /// The loop's counters: what the next checkpoint's `state.json` holds.
    pub state: S,
    pub bar: Option<indicatif::ProgressBar>,
    /// When this invocation started (its loop, where it called [`RunFolder::start_clock`]).
    pub started: Instant,
    /// The wall time of the earlier invocations (the resumed checkpoint's).
    wall0: f64,
    /// What the loop counts (`update`, `step`, `iteration`), for its messages.
    unit: &'static str,
    last_checkpoint: Cell<Instant>,
    checkpoint_every: Duration,
    _dir: checkpoint::RunDir,
}

impl<S: Counters> RunFolder<S> {
    /// Lock `out` — first, so a second writer is refused before any long load — and with
    /// `resume` read back the last checkpoint's counters (else `fresh()`'s). `log` is the file
    /// that tells a used folder from an empty one.
    pub fn open(
        out: &Path,
        resume: bool,
        log: &str,
        unit: &'static str,
        fresh: impl FnOnce() -> S,
    ) -> Result<Self> {
        let dir = checkpoint::prepare_run_dir(out, resume, log)?;
        let resume_from = dir.resume_from.clone();
        let state: S = match &resume_from {
            Some(c) => crate::config::load_json(&c.join(checkpoint::STATE_FILE))
                .with_context(|| format!("{}: corrupt checkpoint state", c.display()))?,
            None => fresh(),
        };
        if resume_from.is_some() {
            eprintln!("{}: resuming at {unit} {}", out.display(), state.done());
        }
        Ok(RunFolder {
            out: out.to_path_buf(),
            resume_from,
            wall0: state.wall_s(),
            state,
            bar: None,
            started: Instant::now(),
            unit,
            last_checkpoint: Cell::new(Instant::now()),
            checkpoint_every: checkpoint_interval()?,
            _dir: dir,
        })
    }

    /// Start this invocation's clock now (after a loop's set-up: a dataset's load, a feature
    /// cache, an env server's start), so that its rates and times count the loop alone.
    pub fn start_clock(&mut self) {
        self.started = Instant::now();
        self.last_checkpoint.set(self.started);
    }

    /// The progress bar over `total` (none with `quiet`), at the resumed position.
    pub fn show_progress(&mut self, quiet: bool, total: u64, what: &str) {
        self.bar = (!quiet).then(|| {
            let bar = crate::progress::bar(total, what);
            bar.set_position(self.state.done());
            bar
        });
    }

    /// `config.json`, checked against the resumed checkpoint's (`force`: a change allowed).
    pub fn config(&self, config: &impl Serialize, force: bool) -> Result<()> {
        checkpoint::write_run_config(
            &self.out,
            self.resume_from.as_deref(),
            self.state.done(),
            config,
            force,
        )
    }

    /// The run's wall time so far, over all its invocations.
    pub fn wall_s(&self) -> f64 {
        self.wall0 + self.started.elapsed().as_secs_f64()
    }

    /// An atomic checkpoint: what `fill` writes, and the counters.
    pub fn checkpoint(&self, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        checkpoint::save(&self.out, |tmp| {
            fill(tmp)?;
            crate::config::write_json(&tmp.join(checkpoint::STATE_FILE), &self.state)
        })
        .with_context(|| format!("{}: writing checkpoint", self.out.display()))?;
        self.last_checkpoint.set(Instant::now());
        Ok(())
    }

    /// Whether [`RunFolder::boundary`] would write a checkpoint now (a signal asked to stop, or
    /// the wall-clock interval has passed): a loop whose counters need filling in first asks.
    pub fn boundary_due(&self) -> bool {
        crate::interrupt::requested().is_some()
            || self.last_checkpoint.get().elapsed() >= self.checkpoint_every
    }

    /// Where the loop could stop: if a signal asked to, the checkpoint (with the wall time)
    /// then [`crate::interrupt::Interrupted`]; else the checkpoint if the wall-clock interval
    /// has passed since the last one.
    pub fn boundary(&mut self, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        if !self.boundary_due() {
            return Ok(());
        }
        let wall_s = self.wall_s();
        self.state.set_wall_s(wall_s);
        if crate::interrupt::requested().is_none() {
            return self.checkpoint(fill);
        }
        let at = format!("{} {}", self.unit, self.state.done());
        crate::interrupt::stop_here(&self.out, || at, || self.checkpoint(fill))
    }

    /// The bar finished and `summary.json` written.
    pub fn finish(&self, summary: &impl Serialize) -> Result<()> {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
        crate::config::write_json(&self.out.join("summary.json"), summary)
    }
}
