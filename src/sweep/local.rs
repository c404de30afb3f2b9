//! Running a sweep on this machine: separate `vbpr` processes, `jobs` at once, pretraining
//! before the runs that need it; a finished run (its `summary.json` written) is skipped. The
//! cores are shared out: each of `jobs` runs gets cores / jobs compute threads (unless
//! `$RAYON_NUM_THREADS` says otherwise), not every core each. A run's output is appended to its
//! `log.txt`, so a failed attempt's error is still there after the retry.

use super::listing::{RunKind, SweepRun};
use anyhow::{bail, Context, Result};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Run the sweep locally. Returns (runs done now, runs skipped as finished).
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
    let failures = Mutex::new(Vec::new());
    let threads = threads_per_run(jobs, std::env::var_os("RAYON_NUM_THREADS").is_some());
    let mut done_now = 0;
    for kind in [RunKind::Pretrain, RunKind::Train] {
        let todo: Vec<&SweepRun> = runs
            .iter()
            .filter(|r| r.kind() == kind && !r.is_done())
            .collect();
        let next = AtomicUsize::new(0);
        let finished = AtomicUsize::new(0);
        std::thread::scope(|scope| {
            for _ in 0..jobs.max(1).min(todo.len().max(1)) {
                scope.spawn(|| loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(run) = todo.get(i) else { break };
                    if run.needs().is_some_and(|k| !runs[k].is_done()) {
                        failures.lock().unwrap().push(format!(
                            "{}: skipped, its pretraining did not finish",
                            run.out.display()
                        ));
                        continue;
                    }
                    let result = run_one(run, program, threads);
                    if let Err(e) = result {
                        failures.lock().unwrap().push(format!("{e:#}"));
                    } else {
                        finished.fetch_add(1, Ordering::Relaxed);
                    }
                    if let Some(b) = &bar {
                        b.inc(1);
                        b.set_message(format!("{} {}-{}", run.dataset, run.name(), run.seed));
                    }
                });
            }
        });
        done_now += finished.load(Ordering::Relaxed);
    }
    if let Some(b) = bar {
        b.finish();
    }
    let failures = failures.into_inner().unwrap();
    if !failures.is_empty() {
        bail!(
            "{} sweep run(s) failed (finished runs are kept; rerun to resume): {}",
            failures.len(),
            failures.join("; ")
        );
    }
    Ok((done_now, skipped))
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

fn run_one(run: &SweepRun, program: &Path, threads: Option<usize>) -> Result<()> {
    use std::io::Write;
    std::fs::create_dir_all(&run.out)?;
    let log_path = run.out.join("log.txt");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("{}: cannot open", log_path.display()))?;
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    writeln!(log, "== unix time {unix_s}: vbpr {}", run.args.join(" "))
        .with_context(|| format!("{}: cannot write", log_path.display()))?;
    let mut command = std::process::Command::new(program);
    if let Some(n) = threads {
        command.env("RAYON_NUM_THREADS", n.to_string());
    }
    let status = command
        .args(&run.args)
        .stdout(log.try_clone()?)
        .stderr(log)
        .status()
        .with_context(|| format!("cannot start {}", program.display()))?;
    if !status.success() {
        let text = std::fs::read_to_string(&log_path).unwrap_or_default();
        let last = text
            .lines()
            .rev()
            .find(|l| l.starts_with("error:"))
            .unwrap_or("see log.txt");
        bail!("{}: {status}: {last}", run.out.display());
    }
    Ok(())
}
