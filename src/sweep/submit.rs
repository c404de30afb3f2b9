//! `submit.sh` (`vbpr sweep --submit DIR`): hand SLURM what is left of an emitted sweep.
//!
//! - What is left: every run that is neither finished (`summary.json`) nor queued — pending,
//!   running or requeued under a job an earlier submission made (`jobs.jsonl`), as `squeue`
//!   lists the sweep's job names. Running it again while runs are queued adds nothing for them.
//! - Each submission freezes the command lists it submits (`submissions/<n>/`, the sbatch
//!   scripts' argument): a later `--emit` (another seed shifts every index) cannot change what a
//!   pending or requeued task runs.
//! - Dependencies are per run: an agent run waits (`afterok`) for its own pretraining's task —
//!   in this submission or, still queued, in an earlier one; a finished pretraining holds
//!   nothing back.
//! - Any failure is an error with a non-zero exit: an `sbatch` that fails (a partition that does
//!   not exist) or prints no job id, or a `squeue` that cannot be asked (then nothing is
//!   submitted: what is queued is unknown). What was submitted before a failure is said.

use super::listing::RunKind;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The job name of a sweep's arrays of one kind (`vbpr-<sweep>-train`).
pub fn job_name(sweep: &str, kind: &str) -> String {
    format!("vbpr-{sweep}-{kind}")
}

/// The file `--emit slurm` writes for `--submit` to read.
pub const PLAN_FILE: &str = "plan.json";
/// Every job a submission made, one JSON line each.
pub const JOBS_FILE: &str = "jobs.jsonl";

/// What `--emit slurm` planned: the sweep's name (its job names) and every run's task.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SlurmPlan {
    pub name: String,
    /// sbatch's `--array=…%N`.
    pub max_running: Option<u32>,
    pub tasks: Vec<PlannedTask>,
}

/// One run as an array task: line `task + 1` of `<kind>.txt` / `.dirs`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct PlannedTask {
    pub kind: RunKind,
    pub task: usize,
    pub dir: PathBuf,
    /// The pretraining task (index in `pretrain.txt`) it waits for.
    pub needs: Option<usize>,
}

/// One sbatch job of a submission.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SubmittedJob {
    pub job: String,
    pub kind: RunKind,
    /// The frozen command lists its tasks read.
    pub submission: PathBuf,
    pub tasks: Vec<usize>,
    pub dependency: Option<String>,
    pub unix_time: u64,
}

/// `sbatch` / `squeue` as found on `PATH`.
fn slurm_command(name: &str) -> Command {
    Command::new(name)
}

/// The array tasks SLURM lists for the sweep's jobs now, `(job, task) → state`: `squeue -r`
/// prints one line per array element, `<job>_<task> <STATE>`.
fn queued_tasks(plan: &SlurmPlan) -> Result<BTreeMap<(String, usize), String>> {
    let names = [RunKind::Pretrain, RunKind::Train]
        .map(|k| job_name(&plan.name, k.name()))
        .join(",");
    let out = slurm_command("squeue")
        .args(["-h", "-r", "-o", "%i %T", "--name", &names])
        .output()
        .context(
            "cannot run squeue to see which of the sweep's runs are queued; nothing submitted",
        )?;
    if !out.status.success() {
        bail!(
            "squeue failed ({}): {}; nothing submitted (what is queued is unknown)",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let mut queued = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let mut words = line.split_whitespace();
        let (Some(id), Some(state)) = (words.next(), words.next()) else {
            continue;
        };
        // `123_4` is task 4 of array job 123; a pending remainder `123_[5-7]` is expanded
        // by `-r`, so each element stands alone.
        if let Some((job, task)) = id.split_once('_') {
            if let Ok(task) = task.parse::<usize>() {
                queued.insert((job.to_string(), task), state.to_string());
            }
        }
    }
    Ok(queued)
}

/// The earlier submissions' jobs.
fn earlier_jobs(dir: &Path) -> Result<Vec<SubmittedJob>> {
    let path = dir.join(JOBS_FILE);
    if !path.is_file() {
        return Ok(Vec::new());
    }
    crate::metrics::read_jsonl(&path)?
        .into_iter()
        .map(|v| {
            serde_json::from_value(v).with_context(|| format!("{}: unreadable", path.display()))
        })
        .collect()
}

/// The run folder of `(kind, task)` in a submission's frozen copy.
fn frozen_dir(submission: &Path, kind: RunKind, task: usize) -> Option<PathBuf> {
    let text = std::fs::read_to_string(submission.join(format!("{}.dirs", kind.name()))).ok()?;
    text.lines().nth(task).map(PathBuf::from)
}

/// A new numbered folder under `<dir>/submissions/` holding copies of the command lists.
fn freeze(dir: &Path) -> Result<PathBuf> {
    let root = dir.join("submissions");
    std::fs::create_dir_all(&root).with_context(|| format!("{}: cannot create", root.display()))?;
    for n in 1.. {
        let sub = root.join(format!("{n:03}"));
        // create_dir fails on an existing folder: two submits at once take different numbers.
        match std::fs::create_dir(&sub) {
            Ok(()) => {
                for kind in [RunKind::Pretrain, RunKind::Train] {
                    for ext in ["txt", "dirs"] {
                        let file = format!("{}.{ext}", kind.name());
                        let from = dir.join(&file);
                        if from.is_file() {
                            let bytes = std::fs::read(&from)
                                .with_context(|| format!("{}: cannot read", from.display()))?;
                            crate::metrics::write_atomic(&sub.join(&file), &bytes)?;
                        }
                    }
                }
                return Ok(sub);
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("{}: cannot create", sub.display())),
        }
    }
    unreachable!("a free submission number")
}

/// `sbatch --parsable ARGS`, its job id (`<id>` or `<id>;<cluster>`), or one line saying why not.
fn sbatch(args: &[String]) -> Result<String> {
    let out = slurm_command("sbatch")
        .arg("--parsable")
        .args(args)
        .output()
        .context("cannot run sbatch")?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let id = stdout.trim().split(';').next().unwrap_or("").to_string();
    if !out.status.success() || id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!(
            "sbatch {} failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(id)
}

/// A list of array indices, `0,3,5`, with `%N` when the profile caps how many run at once.
fn array(tasks: &[usize], max_running: Option<u32>) -> String {
    let list = tasks
        .iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(",");
    match max_running {
        Some(n) => format!("{list}%{n}"),
        None => list,
    }
}

/// Submit what is left of the sweep emitted into `dir` (its `slurm/` folder); returns the
/// jobs submitted (none when everything is finished or queued).
pub fn submit(dir: &Path) -> Result<Vec<SubmittedJob>> {
    let plan: SlurmPlan = crate::config::load_json(&dir.join(PLAN_FILE))?;
    let earlier = earlier_jobs(dir)?;
    // Which run folders are queued, under which job and task (for their dependants).
    let mut queued: BTreeMap<PathBuf, (String, usize)> = BTreeMap::new();
    if !earlier.is_empty() {
        let alive = queued_tasks(&plan)?;
        for j in &earlier {
            for &t in &j.tasks {
                if alive.contains_key(&(j.job.clone(), t)) {
                    if let Some(d) = frozen_dir(&j.submission, j.kind, t) {
                        queued.insert(d, (j.job.clone(), t));
                    }
                }
            }
        }
    }
    let finished = |t: &PlannedTask| t.dir.join("summary.json").is_file();
    let left: Vec<&PlannedTask> = plan
        .tasks
        .iter()
        .filter(|t| !finished(t) && !queued.contains_key(&t.dir))
        .collect();
    let (done, waiting) = (
        plan.tasks.iter().filter(|t| finished(t)).count(),
        plan.tasks
            .iter()
            .filter(|t| queued.contains_key(&t.dir))
            .count(),
    );
    if left.is_empty() {
        println!(
            "nothing to submit: {done} of {} runs finished, {waiting} queued",
            plan.tasks.len()
        );
        return Ok(Vec::new());
    }
    let sub = freeze(dir)?;
    let mut record = crate::metrics::JsonlWriter::open(&dir.join(JOBS_FILE), None)?;
    let mut submitted: Vec<SubmittedJob> = Vec::new();
    let mut submit =
        |kind: RunKind, tasks: Vec<usize>, dependency: Option<String>| -> Result<String> {
            let mut args = vec![format!("--array={}", array(&tasks, plan.max_running))];
            if let Some(d) = &dependency {
                args.extend([
                    format!("--dependency={d}"),
                    "--kill-on-invalid-dep=yes".into(),
                ]);
            }
            args.extend([
                dir.join(format!("{}.sbatch", kind.name()))
                    .display()
                    .to_string(),
                sub.display().to_string(),
            ]);
            let job = sbatch(&args).map_err(|e| {
                let before: Vec<String> = submitted
                    .iter()
                    .map(|j| format!("{} {}", j.kind.name(), j.job))
                    .collect();
                e.context(if before.is_empty() {
                    "nothing was submitted".to_string()
                } else {
                    format!("submitted before it: {}", before.join(", "))
                })
            })?;
            let j = SubmittedJob {
                job: job.clone(),
                kind,
                submission: sub.clone(),
                tasks,
                dependency,
                unix_time: crate::checkpoint::unix_time(),
            };
            record.write(&j)?;
            let waits = match (&j.dependency, kind) {
                (Some(d), _) => format!(" after {d}"),
                (None, RunKind::Train) => " (no pretraining to wait for)".to_string(),
                (None, RunKind::Pretrain) => String::new(),
            };
            println!("{} {job} [{}]{waits}", kind.name(), array(&j.tasks, None));
            submitted.push(j);
            Ok(job)
        };
    let pre_tasks: Vec<usize> = left
        .iter()
        .filter(|t| t.kind == RunKind::Pretrain)
        .map(|t| t.task)
        .collect();
    let pre_job = if pre_tasks.is_empty() {
        None
    } else {
        Some(submit(RunKind::Pretrain, pre_tasks.clone(), None)?)
    };
    // What each pretraining task's dependants wait for: its job in this submission, or the
    // earlier one that still holds it; nothing once it finished.
    let pretrain_dir = |task: usize| {
        plan.tasks
            .iter()
            .find(|t| t.kind == RunKind::Pretrain && t.task == task)
    };
    let mut groups: BTreeMap<Option<String>, Vec<usize>> = BTreeMap::new();
    for t in left.iter().filter(|t| t.kind == RunKind::Train) {
        let dependency = match t.needs.and_then(pretrain_dir) {
            None => None,
            Some(p) if finished(p) => None,
            Some(p) if pre_tasks.contains(&p.task) => Some(format!(
                "afterok:{}_{}",
                pre_job.as_deref().unwrap_or(""),
                p.task
            )),
            Some(p) => match queued.get(&p.dir) {
                Some((job, task)) => Some(format!("afterok:{job}_{task}")),
                None => bail!(
                    "{}: its pretraining {} is neither finished, queued nor submitted",
                    t.dir.display(),
                    p.dir.display()
                ),
            },
        };
        groups.entry(dependency).or_default().push(t.task);
    }
    for (dependency, tasks) in groups {
        submit(RunKind::Train, tasks, dependency)?;
    }
    let log = dir.join("submitted.txt");
    let mut text = std::fs::read_to_string(&log).unwrap_or_default();
    text += &format!(
        "== {} submit {}: {} runs ({done} finished, {waiting} queued before)\n",
        crate::checkpoint::unix_time(),
        sub.display(),
        left.len()
    );
    for j in &submitted {
        text += &format!(
            "{} {} [{}]{}\n",
            j.kind.name(),
            j.job,
            array(&j.tasks, None),
            j.dependency
                .as_ref()
                .map_or(String::new(), |d| format!(" after {d}"))
        );
    }
    crate::metrics::write_atomic(&log, text.as_bytes())?;
    Ok(submitted)
}
