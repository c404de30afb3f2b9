//! Running a sweep on this machine: separate `vbpr` processes, `jobs` at once, pretraining
//! before the runs that need it; a finished run (its `summary.json` written) is skipped. The
//! cores are shared out: each of `jobs` runs gets cores / jobs compute threads (unless
//! `$RAYON_NUM_THREADS` says otherwise), not every core each. A run's output is appended to its
//! `log.txt` between `== unix time …` lines (the last one gives the exit status), so a failed
//! attempt's error is still there after the retry and `vbpr sweep --status` can read it.
//!
//! Ctrl-C or SIGTERM to the sweep: no run is started after it, each running run is passed
//! SIGTERM (it checkpoints and exits 75), and the sweep exits 75 too; running it again resumes.

use super::listing::SweepRun;
use anyhow::{bail, Context, Result};
use std::path::Path;
use std::sync::{Condvar, Mutex};

/// Run the sweep locally. Returns (runs done now, runs skipped as finished).
///
/// One queue in the listing's order: each of `jobs` workers takes the first run that is ready
/// (no pretraining needed, or it has finished), so agent runs on raw inputs start while
/// pretrainings still run, and a worker waits only when every run left waits on one.
pub fn run_local(
    runs: &[SweepRun],
    jobs: usize,
    program: &Path,
    quiet: bool,
) -> Result<(usize, usize)> {
    let skipped = runs.iter().filter(|r| r.is_done()).count();
    let bar = (!quiet).then(|| crate::progress::bar(runs.len() as u64, "runs"));
    if let Some(b) = &bar {
        b.set_position(skipped as u64);
        b.set_message(format!("sweep ({skipped} already finished)"));
    }
    let threads = threads_per_run(jobs, std::env::var_os("RAYON_NUM_THREADS").is_some());
    let queue = Mutex::new(Queue {
        pending: (0..runs.len()).filter(|&i| !runs[i].is_done()).collect(),
        ended: Vec::new(),
        failures: Vec::new(),
        interrupted: Vec::new(),
        done_now: 0,
    });
    let changed = Condvar::new();
    let workers = jobs.max(1).min(runs.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| loop {
                let mut q = queue.lock().unwrap();
                let i = loop {
                    match q.take_ready(runs) {
                        Take::Run(i) => break Some(i),
                        Take::Wait => q = changed.wait(q).unwrap(),
                        Take::Empty => break None,
                    }
                };
                let Some(i) = i else { break };
                drop(q);
                let run = &runs[i];
                let result = run_one(run, program, threads);
                let mut q = queue.lock().unwrap();
                q.ended.push(i);
                match result {
                    Ok(Ended::Finished) => q.done_now += 1,
                    Ok(Ended::Interrupted) => q.interrupted.push(run.out.display().to_string()),
                    Err(e) => q.failures.push(format!("{e:#}")),
                }
                drop(q);
                changed.notify_all();
                if let Some(b) = &bar {
                    b.inc(1);
                    b.set_message(format!("{} {}-{}", run.dataset, run.name(), run.seed));
                }
            });
        }
    });
    if let Some(b) = bar {
        b.finish();
    }
    let q = queue.into_inner().unwrap();
    if let Some(signal) = crate::interrupt::requested()
        .or_else(|| (!q.interrupted.is_empty()).then_some(libc::SIGTERM))
    {
        let left = runs.iter().filter(|r| !r.is_done()).count();
        let dir = runs
            .first()
            .and_then(|r| r.out.parent())
            .and_then(Path::parent)
            .unwrap_or(Path::new("."));
        return Err(crate::interrupt::Interrupted {
            signal,
            out: dir.to_path_buf(),
            at: format!(
                "with {} runs done now, {left} left ({} interrupted with a checkpoint{})",
                q.done_now,
                q.interrupted.len(),
                if q.failures.is_empty() {
                    String::new()
                } else {
                    format!(", {} failed: {}", q.failures.len(), q.failures.join("; "))
                }
            ),
        }
        .into());
    }
    if !q.failures.is_empty() {
        bail!(
            "{} sweep run(s) failed (finished runs are kept; rerun to resume): {}",
            q.failures.len(),
            q.failures.join("; ")
        );
    }
    Ok((q.done_now, skipped))
}

/// The runs of a local sweep not yet taken, and what became of the taken ones.
struct Queue {
    /// Listing indices, in order (every run not finished when the sweep started).
    pending: Vec<usize>,
    /// Taken runs whose process has exited (successfully or not); a taken run in neither list
    /// is running.
    ended: Vec<usize>,
    failures: Vec<String>,
    /// Runs that stopped with a checkpoint (exit 75).
    interrupted: Vec<String>,
    done_now: usize,
}

enum Take {
    Run(usize),
    /// Every run left needs a pretraining still running.
    Wait,
    Empty,
}

impl Queue {
    /// The first pending run whose pretraining (if any) has finished. A run whose
    /// pretraining failed, or ended without its summary, is dropped as a failure.
    fn take_ready(&mut self, runs: &[SweepRun]) -> Take {
        // Asked to stop: start nothing more (the pending runs stay for the next sweep).
        if crate::interrupt::requested().is_some() {
            return Take::Empty;
        }
        let mut k = 0;
        while k < self.pending.len() {
            let i = self.pending[k];
            let need = runs[i].needs();
            let waiting = need.is_some_and(|n| !runs[n].is_done());
            if !waiting {
                self.pending.remove(k);
                return Take::Run(i);
            }
            // Unfinished, so pending when the sweep started: still to come unless it ended.
            if self
                .ended
                .contains(&need.expect("waiting on a pretraining"))
            {
                self.pending.remove(k);
                self.failures.push(format!(
                    "{}: skipped, its pretraining did not finish",
                    runs[i].out.display()
                ));
                continue;
            }
            k += 1;
        }
        if self.pending.is_empty() {
            Take::Empty
        } else {
            Take::Wait
        }
    }
}

/// Compute threads for each of `jobs` runs at once: the cores shared out (at least one each),
/// or None — the runs' own default — for one job at a time or when the user set
/// `$RAYON_NUM_THREADS` (which the runs then inherit).
pub fn threads_per_run(jobs: usize, user_set: bool) -> Option<usize> {
    if jobs <= 1 || user_set {
        return None;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    Some((cores / jobs).max(1))
}

/// How a run's process ended, when not with an error.
enum Ended {
    Finished,
    /// Exit 75: stopped by a signal after its checkpoint.
    Interrupted,
}

fn run_one(run: &SweepRun, program: &Path, threads: Option<usize>) -> Result<Ended> {
    use std::io::Write;
    std::fs::create_dir_all(&run.out)?;
    let log_path = run.out.join("log.txt");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("{}: cannot open", log_path.display()))?;
    let unix_s = crate::checkpoint::unix_time();
    writeln!(log, "== unix time {unix_s}: vbpr {}", run.args.join(" "))
        .with_context(|| format!("{}: cannot write", log_path.display()))?;
    let mut command = std::process::Command::new(program);
    if let Some(n) = threads {
        command.env("RAYON_NUM_THREADS", n.to_string());
    }
    let mut child = command
        .args(&run.args)
        .stdout(log.try_clone()?)
        .stderr(log.try_clone()?)
        .spawn()
        .with_context(|| format!("cannot start {}", program.display()))?;
    // Wait, passing a stop asked of the sweep on to the run (once): a SIGTERM sent to the sweep
    // alone reaches no child otherwise.
    let mut passed_on = false;
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if !passed_on && crate::interrupt::requested().is_some() {
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
            passed_on = true;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let code = status.code().unwrap_or_else(|| {
        use std::os::unix::process::ExitStatusExt;
        128 + status.signal().unwrap_or(0)
    });
    writeln!(
        log,
        "== unix time {}: exit status {code}",
        crate::checkpoint::unix_time()
    )
    .with_context(|| format!("{}: cannot write", log_path.display()))?;
    if code == crate::interrupt::EXIT_INTERRUPTED {
        return Ok(Ended::Interrupted);
    }
    if !status.success() {
        let text = std::fs::read_to_string(&log_path).unwrap_or_default();
        let last = text
            .lines()
            .rev()
            .find(|l| l.starts_with("error:"))
            .unwrap_or("see log.txt");
        bail!("{}: {status}: {last}", run.out.display());
    }
    Ok(Ended::Finished)
}
