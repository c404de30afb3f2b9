//! `vbpr sweep --status DIR`: what became of every run of a sweep, read from the run folders
//! alone — the same for a local sweep and a cluster's (where the runs ran on other hosts and
//! the only shared thing is the folder).
//!
//! A run is finished (its `summary.json`), running or interrupted or failed (its
//! `run-status.json`, written by the run's own process; a record of a process on this host that
//! no longer exists means it was killed without a word), failed before vbpr started (the
//! `log.txt` a runner appends to ends with a non-zero exit status: the binary missing, a bad
//! flag), or not started.

use super::listing::SweepRun;
use crate::checkpoint::{read_record, RunRecord};
use serde::Serialize;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    Finished,
    Running,
    /// Stopped with a checkpoint (a signal) or killed: resumable.
    Interrupted,
    Failed,
    NotStarted,
}

impl RunState {
    pub const ALL: [RunState; 5] = [
        RunState::Finished,
        RunState::Running,
        RunState::Interrupted,
        RunState::Failed,
        RunState::NotStarted,
    ];

    pub fn name(self) -> &'static str {
        match self {
            RunState::Finished => "finished",
            RunState::Running => "running",
            RunState::Interrupted => "interrupted",
            RunState::Failed => "failed",
            RunState::NotStarted => "not started",
        }
    }
}

/// One run's state, with what says more about it: the error line, the host and pid, the
/// resume command, and how far its checkpoint got.
#[derive(Clone, Debug, Serialize)]
pub struct RunStatus {
    pub dataset: String,
    pub run: String,
    pub out: std::path::PathBuf,
    pub state: RunState,
    pub detail: String,
    /// The newest checkpoint's position (`update 1200`, `step 5000`, `iteration 40`).
    pub checkpoint: Option<String>,
}

/// Whether process `pid` exists on this host.
fn alive(pid: u32) -> bool {
    // SAFETY: kill(2) with signal 0 only checks that the process exists (EPERM: it does).
    let rc = unsafe { libc::kill(pid as libc::pid_t, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// The newest checkpoint's position, from its `state.json`.
fn checkpoint_position(dir: &Path) -> Option<String> {
    let state = crate::checkpoint::latest(dir)?.join(crate::checkpoint::STATE_FILE);
    let value: serde_json::Value = crate::config::load_json(&state).ok()?;
    ["update", "step", "iteration"]
        .into_iter()
        .find_map(|k| value.get(k)?.as_u64().map(|n| format!("{k} {n}")))
}

/// A runner's end line in `log.txt` (`== unix time T: exit status N`), the last one's status,
/// and the line that says why: the last `error:` line of that attempt, else its last line.
fn logged_failure(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("log.txt")).ok()?;
    let lines: Vec<&str> = text.lines().collect();
    let end = lines.iter().rposition(|l| l.starts_with("== "))?;
    let status: i32 = lines[end]
        .rsplit_once("exit status ")?
        .1
        .trim()
        .parse()
        .ok()?;
    if status == 0 || status == crate::interrupt::EXIT_INTERRUPTED {
        return None;
    }
    let start = lines[..end]
        .iter()
        .rposition(|l| l.starts_with("== "))
        .map_or(0, |i| i + 1);
    let attempt = &lines[start..end];
    let why = attempt
        .iter()
        .rev()
        .find(|l| l.starts_with("error:"))
        .or_else(|| attempt.iter().rev().find(|l| !l.trim().is_empty()))
        .map_or("no output", |l| l.trim());
    Some(format!("exit status {status}: {why}"))
}

/// The state of the run in `dir`.
pub fn run_state(dir: &Path) -> (RunState, String) {
    if dir.join("summary.json").is_file() {
        return (RunState::Finished, String::new());
    }
    match read_record(dir) {
        Some(RunRecord::Finished { .. }) => (RunState::Finished, String::new()),
        Some(RunRecord::Running { host, pid, .. }) => {
            if host == crate::metrics::host_name() && !alive(pid) {
                (
                    RunState::Interrupted,
                    format!("killed: process {pid} ended without a word (resume to continue)"),
                )
            } else {
                (RunState::Running, format!("on {host}, pid {pid}"))
            }
        }
        Some(RunRecord::Interrupted {
            message, resume, ..
        }) => (
            RunState::Interrupted,
            format!("{message}; resume: {resume}"),
        ),
        Some(RunRecord::Failed { error, .. }) => (RunState::Failed, error),
        None => match logged_failure(dir) {
            Some(why) => (RunState::Failed, why),
            None => (RunState::NotStarted, String::new()),
        },
    }
}

/// Every run's status, in the listing's order.
pub fn statuses(runs: &[SweepRun]) -> Vec<RunStatus> {
    runs.iter()
        .map(|r| {
            let (state, detail) = run_state(&r.out);
            RunStatus {
                dataset: r.dataset.clone(),
                run: format!("{}-{}", r.name(), r.seed),
                out: r.out.clone(),
                state,
                detail,
                checkpoint: checkpoint_position(&r.out),
            }
        })
        .collect()
}

/// The table `vbpr sweep --status` prints: a count per state, then one line per run.
pub fn table(statuses: &[RunStatus]) -> String {
    let counts: Vec<String> = RunState::ALL
        .iter()
        .map(|s| {
            let n = statuses.iter().filter(|r| r.state == *s).count();
            format!("{n} {}", s.name())
        })
        .collect();
    let mut out = format!("{} runs: {}\n", statuses.len(), counts.join(", "));
    let width = statuses
        .iter()
        .map(|r| r.dataset.len() + r.run.len() + 1)
        .max()
        .unwrap_or(0);
    for r in statuses {
        let name = format!("{} {}", r.dataset, r.run);
        let mut line = format!("{:<11}  {name:<width$}", r.state.name());
        if let Some(c) = r
            .checkpoint
            .as_ref()
            .filter(|_| r.state != RunState::Finished)
        {
            line.push_str(&format!("  checkpoint at {c}"));
        }
        if !r.detail.is_empty() {
            line.push_str(&format!("  {}", r.detail));
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}
