//! `vbpr sweep --status DIR`: what became of every run of a sweep, read from the run folders
//! alone — the same for a local sweep and a cluster's (where the runs ran on other hosts and
//! the only shared thing is the folder).
//!
//! A run is finished (its `summary.json`), running or interrupted or failed (its
//! `run-status.json`, written by the run's own process), failed before vbpr started (the
//! `log.txt` a runner appends to ends with a non-zero exit status: the binary missing, a bad
//! flag), or not started (queued, or held back by its pretraining's failure). A record that
//! still says running is checked from any host: a runner's end line in `log.txt` newer than
//! the record (a SIGKILL: exit status 137), SLURM no longer running the task the record names
//! (`squeue`), or a process on this host that no longer exists all mean it was killed.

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

/// The last attempt a runner logged in `log.txt`: the time and status of its end line
/// (`== unix time T: exit status N`) and the line that says why (its last `error:` line, else
/// its last line).
fn last_exit(dir: &Path) -> Option<(u64, i32, String)> {
    let text = std::fs::read_to_string(dir.join("log.txt")).ok()?;
    let lines: Vec<&str> = text.lines().collect();
    let end = lines.iter().rposition(|l| l.starts_with("== "))?;
    let (head, status) = lines[end].rsplit_once(": exit status ")?;
    let status: i32 = status.trim().parse().ok()?;
    let time: u64 = head.strip_prefix("== unix time ")?.trim().parse().ok()?;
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
    Some((time, status, why.to_string()))
}

/// A non-zero, non-interrupted exit status the runner logged, with why.
fn logged_failure(dir: &Path) -> Option<String> {
    let (_, status, why) = last_exit(dir)?;
    (status != 0 && status != crate::interrupt::EXIT_INTERRUPTED)
        .then(|| format!("exit status {status}: {why}"))
}

/// A run whose process ended while its record still says running, from the runner's end line
/// (written after the record): killed by a signal, stopped, or failed.
fn ended_after(dir: &Path, since: u64) -> Option<(RunState, String)> {
    let (time, status, why) = last_exit(dir).filter(|(t, ..)| *t >= since)?;
    Some(match status {
        137 | 9 => (
            RunState::Interrupted,
            format!(
                "killed: exit status {status} (SIGKILL: the OOM killer, or KillWait after a \
                 cancel or time limit) at unix time {time}; resume to continue"
            ),
        ),
        s if s > 128 => (
            RunState::Interrupted,
            format!(
                "killed: exit status {s} (signal {}) at unix time {time}; resume to continue",
                s - 128
            ),
        ),
        s if s == crate::interrupt::EXIT_INTERRUPTED => (
            RunState::Interrupted,
            format!("stopped at unix time {time} (exit status {s}); resume to continue"),
        ),
        s => (RunState::Failed, format!("exit status {s}: {why}")),
    })
}

/// What SLURM says of the jobs visible to this user now, `task → state` (`squeue -r --me`:
/// `<job>_<task>` per array element), or None where squeue cannot be asked.
pub fn slurm_queue() -> Option<std::collections::BTreeMap<String, String>> {
    let out = std::process::Command::new("squeue")
        .args(["-h", "-r", "--me", "-o", "%i %T"])
        .output()
        .ok()
        .filter(|o| o.status.success())?;
    Some(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| {
                let (id, state) = l.trim().split_once(' ')?;
                Some((id.to_string(), state.trim().to_string()))
            })
            .collect(),
    )
}

/// The state of the run in `dir` (`queue`: what squeue says now, when it could be asked).
pub fn run_state(
    dir: &Path,
    queue: Option<&std::collections::BTreeMap<String, String>>,
) -> (RunState, String) {
    if dir.join("summary.json").is_file() {
        return (RunState::Finished, String::new());
    }
    match read_record(dir) {
        Some(RunRecord::Finished { .. }) => (RunState::Finished, String::new()),
        Some(RunRecord::Running {
            host,
            pid,
            unix_time,
            slurm_task,
        }) => {
            if let Some(ended) = ended_after(dir, unix_time) {
                return ended;
            }
            let slurm_state = slurm_task
                .as_ref()
                .and_then(|t| queue.map(|q| (t, q.get(t))));
            match slurm_state {
                Some((task, Some(state))) if state == "RUNNING" || state == "COMPLETING" => (
                    RunState::Running,
                    format!("on {host}, pid {pid}, slurm task {task}"),
                ),
                Some((task, state)) => (
                    RunState::Interrupted,
                    format!(
                        "killed: SLURM {} task {task}, whose process {pid} on {host} never said \
                         it ended (resume to continue)",
                        state.map_or("no longer lists".to_string(), |s| format!("lists as {s}"))
                    ),
                ),
                None if host == crate::metrics::host_name() && !alive(pid) => (
                    RunState::Interrupted,
                    format!("killed: process {pid} ended without a word (resume to continue)"),
                ),
                None => (RunState::Running, format!("on {host}, pid {pid}")),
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

/// Where each run of a SLURM submission is queued: run folder → `<job>_<task> STATE`, from the
/// sweep's `slurm/jobs.jsonl` and squeue.
fn queued_runs(
    sweep: &Path,
    queue: &std::collections::BTreeMap<String, String>,
) -> std::collections::BTreeMap<std::path::PathBuf, String> {
    let mut out = std::collections::BTreeMap::new();
    let path = sweep.join("slurm").join(super::submit::JOBS_FILE);
    let Ok(lines) = crate::metrics::read_jsonl(&path) else {
        return out;
    };
    for j in lines
        .into_iter()
        .filter_map(|v| serde_json::from_value::<super::submit::SubmittedJob>(v).ok())
    {
        let Ok(dirs) =
            std::fs::read_to_string(j.submission.join(format!("{}.dirs", j.kind.name())))
        else {
            continue;
        };
        let dirs: Vec<&str> = dirs.lines().collect();
        for t in j.tasks {
            let id = format!("{}_{t}", j.job);
            if let (Some(state), Some(d)) = (queue.get(&id), dirs.get(t)) {
                out.insert(std::path::PathBuf::from(d), format!("{id} {state}"));
            }
        }
    }
    out
}

/// Every run's status, in the listing's order, for the sweep in `sweep`. A run not started is
/// said to be queued (with its SLURM task) or held back by its pretraining's failure.
pub fn statuses(sweep: &Path, runs: &[SweepRun]) -> Vec<RunStatus> {
    // squeue only for a sweep that went to SLURM (a submission's jobs, or a record naming a
    // task): with no controller to answer, it waits out its timeout (~10 s) per call.
    let on_slurm = sweep.join("slurm").join(super::submit::JOBS_FILE).is_file()
        || runs.iter().any(|r| {
            matches!(
                read_record(&r.out),
                Some(RunRecord::Running {
                    slurm_task: Some(_),
                    ..
                })
            )
        });
    let queue = on_slurm.then(slurm_queue).flatten();
    let queued = queue
        .as_ref()
        .map(|q| queued_runs(sweep, q))
        .unwrap_or_default();
    let states: Vec<(RunState, String)> = runs
        .iter()
        .map(|r| run_state(&r.out, queue.as_ref()))
        .collect();
    runs.iter()
        .enumerate()
        .map(|(i, r)| {
            let (state, mut detail) = states[i].clone();
            if state == RunState::NotStarted {
                if let Some(q) = queued.get(&r.out) {
                    detail = format!("queued: slurm task {q}");
                } else if let Some(k) = r.needs().filter(|&k| states[k].0 == RunState::Failed) {
                    detail = format!(
                        "not run: its pretraining {}-{} failed",
                        runs[k].name(),
                        runs[k].seed
                    );
                }
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn folder(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("vbpr-status-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn running_on(dir: &Path, host: &str, since: u64, slurm_task: Option<&str>) {
        crate::checkpoint::write_record(
            dir,
            &RunRecord::Running {
                host: host.into(),
                pid: 4242,
                unix_time: since,
                slurm_task: slurm_task.map(str::to_string),
            },
        )
        .unwrap();
    }

    /// A record that says running on another host is read as killed when the runner's end line
    /// after it says 137 (a SIGKILL), or when SLURM no longer runs (or has requeued) the task it
    /// names; it is running while SLURM says so, and without either word as before.
    #[test]
    fn a_dead_run_never_reads_running_from_any_host() {
        let d = folder("killed");
        running_on(&d, "node-elsewhere", 1000, None);
        assert_eq!(run_state(&d, None).0, RunState::Running);
        // An end line from an attempt before this record says nothing of it.
        std::fs::write(
            d.join("log.txt"),
            "== unix time 900: slurm task 7_0 on node\n== unix time 950: exit status 137\n",
        )
        .unwrap();
        assert_eq!(run_state(&d, None).0, RunState::Running);
        std::fs::write(
            d.join("log.txt"),
            "== unix time 990: slurm task 7_0 on node\nupdate 10\n== unix time 1500: exit status 137\n",
        )
        .unwrap();
        let (state, detail) = run_state(&d, None);
        assert_eq!(state, RunState::Interrupted);
        assert!(detail.starts_with("killed: exit status 137"), "{detail}");

        let d = folder("slurm");
        running_on(&d, "node-elsewhere", 1000, Some("7_3"));
        let mut queue = BTreeMap::new();
        queue.insert("7_3".to_string(), "RUNNING".to_string());
        let (state, detail) = run_state(&d, Some(&queue));
        assert_eq!(state, RunState::Running);
        assert!(detail.contains("slurm task 7_3"), "{detail}");
        queue.insert("7_3".to_string(), "PENDING".to_string());
        let (state, detail) = run_state(&d, Some(&queue));
        assert_eq!(state, RunState::Interrupted);
        assert!(detail.contains("lists as PENDING"), "{detail}");
        let (state, detail) = run_state(&d, Some(&BTreeMap::new()));
        assert_eq!(state, RunState::Interrupted);
        assert!(detail.contains("no longer lists task 7_3"), "{detail}");
        // A failure after the record is a failure, with its line.
        std::fs::write(
            d.join("log.txt"),
            "== unix time 1000: slurm task 7_3\nerror: boom\n== unix time 1001: exit status 3\n",
        )
        .unwrap();
        assert_eq!(
            run_state(&d, None),
            (RunState::Failed, "exit status 3: error: boom".into())
        );
    }

    /// Each kind of record a run leaves, and each runner's end line after a running record, as
    /// `--status` reads it: its state and the words that say why.
    #[test]
    fn every_record_kind_reads_as_its_state_with_its_reason() {
        let record = |name: &str, r: RunRecord| {
            let d = folder(name);
            crate::checkpoint::write_record(&d, &r).unwrap();
            d
        };
        let d = folder("none");
        assert_eq!(run_state(&d, None), (RunState::NotStarted, String::new()));
        // No record, but a runner's end line: vbpr never got as far as writing one.
        std::fs::write(
            d.join("log.txt"),
            "== unix time 5: start\nerror: unexpected argument '--stesp'\n== unix time 6: exit status 2\n",
        )
        .unwrap();
        assert_eq!(
            run_state(&d, None),
            (
                RunState::Failed,
                "exit status 2: error: unexpected argument '--stesp'".into()
            )
        );
        let d = folder("summary");
        std::fs::write(d.join("summary.json"), "{}").unwrap();
        assert_eq!(run_state(&d, None).0, RunState::Finished);
        let d = record("finished", RunRecord::Finished { unix_time: 1 });
        assert_eq!(run_state(&d, None).0, RunState::Finished);
        let d = record(
            "interrupted",
            RunRecord::Interrupted {
                message: "stopped by SIGTERM at update 40".into(),
                resume: "vbpr train --resume".into(),
                unix_time: 1,
            },
        );
        assert_eq!(
            run_state(&d, None),
            (
                RunState::Interrupted,
                "stopped by SIGTERM at update 40; resume: vbpr train --resume".into()
            )
        );
        let d = record(
            "failed",
            RunRecord::Failed {
                error: "data/x.hdf5: truncated".into(),
                unix_time: 1,
            },
        );
        assert_eq!(
            run_state(&d, None),
            (RunState::Failed, "data/x.hdf5: truncated".into())
        );
        // Running on this host: alive (this test's own pid), or gone without a word.
        let here = crate::metrics::host_name();
        let d = record(
            "alive",
            RunRecord::Running {
                host: here.clone(),
                pid: std::process::id(),
                unix_time: 100,
                slurm_task: None,
            },
        );
        assert_eq!(run_state(&d, None).0, RunState::Running);
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let gone = child.id();
        child.wait().unwrap();
        let d = record(
            "gone",
            RunRecord::Running {
                host: here,
                pid: gone,
                unix_time: 100,
                slurm_task: None,
            },
        );
        let (state, detail) = run_state(&d, None);
        assert_eq!(state, RunState::Interrupted);
        assert!(
            detail.contains(&format!("process {gone} ended without a word")),
            "{detail}"
        );
        // A running record, then the runner's end line: stopped (75), killed by another signal
        // (128 + n), or failed.
        for (status, state, words) in [
            (
                75,
                RunState::Interrupted,
                "stopped at unix time 200 (exit status 75)",
            ),
            (
                143,
                RunState::Interrupted,
                "killed: exit status 143 (signal 15)",
            ),
            (1, RunState::Failed, "exit status 1: error: out of memory"),
        ] {
            let d = folder(&format!("ended-{status}"));
            running_on(&d, "node-elsewhere", 100, None);
            std::fs::write(
                d.join("log.txt"),
                format!("== unix time 99: start\nerror: out of memory\n== unix time 200: exit status {status}\n"),
            )
            .unwrap();
            let (got, detail) = run_state(&d, None);
            assert_eq!(got, state, "{status}: {detail}");
            assert!(detail.contains(words), "{status}: {detail}");
        }
    }
}
