//! `vbpr sweep --emit slurm`: the same runs as sbatch arrays that run where they are submitted.
//!
//! - Every command names the binary and every path absolutely (the binary that emitted them, or
//!   `--program` for a cluster's own install), and each task runs in the folder `vbpr sweep`
//!   ran in (`--chdir`), so whatever else is relative resolves as it did there.
//! - Resources come from a profile ([`SlurmProfile`], `--slurm-profile FILE.json`): partition,
//!   account, qos, time, CPUs, memory, GRES and extra `#SBATCH` lines, with separate values for
//!   pretraining and agent runs. A task's compute threads are its `--cpus-per-task`.
//! - Dependencies are per run: `submit.sh` (`vbpr sweep --submit`, [`super::submit`]) submits
//!   the pretrainings as one array, the agent runs that need none as another (they start at
//!   once), and for each pretraining the agent runs that need it as an array waiting on that one
//!   task (`afterok:<job>_<task>`, `--kill-on-invalid-dep=yes`: a failed pretraining cancels its
//!   own dependants, nothing else) — only the runs that are neither finished nor queued, each
//!   submission reading a frozen copy of the command lists.
//! - Requeue with exact resume: SLURM warns a task before its time limit (`--signal=B:USR1@s`),
//!   the task script passes it on to vbpr as SIGTERM, vbpr checkpoints at the next update
//!   boundary and exits 75, and the script requeues the task, whose command already carries
//!   `--resume`. A SIGTERM of its own (`scancel`, a preemption) is passed on the same way but
//!   never requeued by the script: a cancelled run stays cancelled. A failed requeue exits 75,
//!   not 0, so no dependant starts on an unfinished run.
//! - A run's output is appended to its own `log.txt` (as a local sweep's is) between
//!   `== unix time …` lines, the last giving the exit status, so `vbpr sweep --status` reads a
//!   cluster sweep as it reads a local one.

use super::listing::{RunKind, SweepRun};
use super::submit::job_name;
use crate::interrupt::{shell_word, EXIT_INTERRUPTED};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The shell command of a run, with `vbpr` the given program.
pub fn command_line(program: &str, run: &SweepRun) -> String {
    std::iter::once(shell_word(program))
        .chain(run.args.iter().map(|a| shell_word(a)))
        .collect::<Vec<_>>()
        .join(" ")
}

/// What one kind of job asks SLURM for; each key left out asks nothing (the cluster's default).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmResources {
    pub partition: Option<String>,
    pub account: Option<String>,
    pub qos: Option<String>,
    /// SLURM's time format: `MM`, `HH:MM:SS`, `D-HH:MM:SS`.
    pub time: Option<String>,
    /// Also the run's compute threads (`cpus-per-task`, sbatch's spelling, is read too).
    #[serde(alias = "cpus-per-task")]
    pub cpus_per_task: Option<u32>,
    /// e.g. `16G`.
    pub mem: Option<String>,
    /// e.g. `gpu:1`.
    pub gres: Option<String>,
    /// More `#SBATCH` options, each as written after `#SBATCH` (`--constraint=a100`).
    #[serde(default)]
    pub extra: Vec<String>,
}

impl SlurmResources {
    /// `self`'s keys over `base`'s (extra lines: both, base first).
    fn over(&self, base: &SlurmResources) -> SlurmResources {
        SlurmResources {
            partition: self.partition.clone().or_else(|| base.partition.clone()),
            account: self.account.clone().or_else(|| base.account.clone()),
            qos: self.qos.clone().or_else(|| base.qos.clone()),
            time: self.time.clone().or_else(|| base.time.clone()),
            cpus_per_task: self.cpus_per_task.or(base.cpus_per_task),
            mem: self.mem.clone().or_else(|| base.mem.clone()),
            gres: self.gres.clone().or_else(|| base.gres.clone()),
            extra: base.extra.iter().chain(&self.extra).cloned().collect(),
        }
    }

    /// The `#SBATCH` lines.
    fn lines(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut put = |key: &str, v: &Option<String>| {
            if let Some(v) = v {
                out.push(format!("#SBATCH --{key}={v}"));
            }
        };
        put("partition", &self.partition);
        put("account", &self.account);
        put("qos", &self.qos);
        put("time", &self.time);
        put("cpus-per-task", &self.cpus_per_task.map(|n| n.to_string()));
        put("mem", &self.mem);
        put("gres", &self.gres);
        out.extend(self.extra.iter().map(|e| format!("#SBATCH {e}")));
        out
    }
}

fn default_warn_seconds() -> u32 {
    300
}

fn default_max_requeues() -> u32 {
    20
}

/// `--slurm-profile FILE.json`: what the sbatch scripts ask for (`configs/slurm-gpu.json`,
/// `configs/slurm-cpu.json` are examples).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmProfile {
    /// For every job.
    #[serde(default)]
    pub all: SlurmResources,
    /// For pretraining runs, over `all`.
    #[serde(default)]
    pub pretrain: SlurmResources,
    /// For agent runs, over `all`.
    #[serde(default)]
    pub train: SlurmResources,
    /// Seconds before the time limit at which SLURM warns a task (USR1), which then checkpoints
    /// and requeues: enough for an evaluation in progress and a checkpoint write.
    #[serde(default = "default_warn_seconds")]
    pub warn_seconds: u32,
    /// A task interrupted more often than this is not requeued again (a run that cannot get
    /// past its time limit would otherwise cycle for ever).
    #[serde(default = "default_max_requeues")]
    pub max_requeues: u32,
    /// Shell lines every task runs before vbpr (`module load cuda/12`, `source venv/bin/activate`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub setup: Vec<String>,
    /// At most this many tasks of one array at once (sbatch's `--array=…%N`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_running: Option<u32>,
    /// Free text per key (where a value comes from); no job reads it.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sources: BTreeMap<String, String>,
}

impl Default for SlurmProfile {
    fn default() -> Self {
        SlurmProfile {
            all: SlurmResources::default(),
            pretrain: SlurmResources::default(),
            train: SlurmResources::default(),
            warn_seconds: default_warn_seconds(),
            max_requeues: default_max_requeues(),
            setup: Vec::new(),
            max_running: None,
            sources: BTreeMap::new(),
        }
    }
}

impl SlurmProfile {
    pub fn load(path: &Path) -> Result<Self> {
        let profile: SlurmProfile = crate::config::load_json(path)?;
        profile
            .check()
            .with_context(|| format!("{}: not a usable SLURM profile", path.display()))?;
        Ok(profile)
    }

    /// Values that would break the script they are written into are refused here.
    fn check(&self) -> Result<()> {
        for (kind, r) in [
            ("all", &self.all),
            ("pretrain", &self.pretrain),
            ("train", &self.train),
        ] {
            let values = [&r.partition, &r.account, &r.qos, &r.time, &r.mem, &r.gres];
            for v in values.into_iter().flatten().chain(&r.extra) {
                if v.is_empty() || v.contains(['\n', '\r']) || v.trim() != v {
                    bail!("{kind}: {v:?} is empty, spans lines or has spaces around it");
                }
            }
            if let Some(e) = r.extra.iter().find(|e| !e.starts_with("--")) {
                bail!("{kind}.extra: {e:?} is not an sbatch option (--name=value)");
            }
            if r.cpus_per_task == Some(0) {
                bail!("{kind}.cpus_per_task must be at least 1");
            }
        }
        for kind in [RunKind::Pretrain, RunKind::Train] {
            let r = self.resources(kind);
            if let Some(t) = &r.time {
                let secs = slurm_seconds(t).with_context(|| {
                    format!("time {t:?}: not SLURM's MM, MM:SS, HH:MM:SS or D-HH[:MM[:SS]]")
                })?;
                if secs <= u64::from(self.warn_seconds) {
                    bail!(
                        "time {t} is not longer than warn_seconds {}: every task would be warned \
                         as it starts and requeue without progress",
                        self.warn_seconds
                    );
                }
            }
        }
        if let Some(l) = self.setup.iter().find(|l| l.contains(['\n', '\r'])) {
            bail!("setup: {l:?} spans lines (one shell line per entry)");
        }
        if self.max_running == Some(0) {
            bail!("max_running must be at least 1");
        }
        Ok(())
    }

    pub fn resources(&self, kind: RunKind) -> SlurmResources {
        match kind {
            RunKind::Pretrain => self.pretrain.over(&self.all),
            RunKind::Train => self.train.over(&self.all),
        }
    }
}

/// A SLURM time limit in seconds: `MM`, `MM:SS`, `HH:MM:SS`, `D-HH`, `D-HH:MM`, `D-HH:MM:SS`.
pub fn slurm_seconds(time: &str) -> Option<u64> {
    let (days, rest) = match time.split_once('-') {
        Some((d, r)) => (d.parse::<u64>().ok()?, Some(r)),
        None => (0, None),
    };
    let num = |s: &str| s.parse::<u64>().ok();
    let parts: Vec<&str> = rest.unwrap_or(time).split(':').collect();
    let hms = match (rest.is_some(), parts.as_slice()) {
        (false, [m]) => num(m)? * 60,
        (false, [m, s]) => num(m)? * 60 + num(s)?,
        (_, [h, m, s]) => num(h)? * 3600 + num(m)? * 60 + num(s)?,
        (true, [h]) => num(h)? * 3600,
        (true, [h, m]) => num(h)? * 3600 + num(m)? * 60,
        _ => return None,
    };
    Some(days * 86400 + hms)
}

/// Where and how the scripts run.
pub struct SlurmTarget<'a> {
    /// The binary every task runs (absolute).
    pub program: &'a Path,
    /// The folder tasks run in (`--chdir`): where `vbpr sweep` ran.
    pub workdir: &'a Path,
    pub profile: &'a SlurmProfile,
    /// Names the jobs (`vbpr-<name>-pretrain`).
    pub name: &'a str,
}

/// One array task's script: run line `SLURM_ARRAY_TASK_ID + 1` of `<kind>.txt` in the folder
/// on the same line of `<kind>.dirs`, both read from the submission's frozen copy (its folder
/// is the script's argument), pass the warning and stop signals on, and requeue on exit 75 only
/// after SLURM's time-limit warning.
fn task_script(
    kind: &str,
    tasks: usize,
    out: &Path,
    target: &SlurmTarget,
    res: &SlurmResources,
) -> String {
    let mut header = vec![
        "#!/bin/bash".to_string(),
        format!("#SBATCH --job-name={}", job_name(target.name, kind)),
        format!("#SBATCH --array=0-{}", tasks - 1),
        format!("#SBATCH --output={}/logs/{kind}-%A_%a.out", out.display()),
        "#SBATCH --open-mode=append".to_string(),
        format!("#SBATCH --chdir={}", target.workdir.display()),
        "#SBATCH --requeue".to_string(),
        format!("#SBATCH --signal=B:USR1@{}", target.profile.warn_seconds),
    ];
    header.extend(res.lines());
    let max = target.profile.max_requeues;
    let setup = if target.profile.setup.is_empty() {
        String::new()
    } else {
        format!(
            "# The profile's setup lines.\n{}\n",
            target.profile.setup.join("\n")
        )
    };
    let body = format!(
        r#"# One vbpr run per array task (the command `vbpr sweep` runs locally), its output appended
# to the run's log.txt. SLURM's time-limit warning (USR1) is passed to vbpr as SIGTERM: it
# checkpoints at the next update boundary and exits {EXIT_INTERRUPTED}, and the task requeues
# itself (the command carries --resume). A SIGTERM or SIGINT of the task's own (scancel, a
# preemption) is passed on the same way, but the task is not requeued: a cancel stays a cancel.
set -uo pipefail
sub="${{1:?usage: sbatch {kind}.sbatch SUBMISSION_FOLDER (submit.sh passes it)}}"
line=$((SLURM_ARRAY_TASK_ID + 1))
cmd=$(sed -n "${{line}}p" "$sub/{kind}.txt")
run=$(sed -n "${{line}}p" "$sub/{kind}.dirs")
task="${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
if [ -z "$cmd" ] || [ -z "$run" ]; then
  echo "$task: no line $line in $sub/{kind}.txt and {kind}.dirs: nothing to run" >&2
  exit 2
fi
mkdir -p "$run"
log="$run/log.txt"
if [ -f "$run/summary.json" ]; then
  echo "$run: finished already"
  exit 0
fi
if [ -n "${{SLURM_CPUS_PER_TASK:-}}" ]; then
  export RAYON_NUM_THREADS="$SLURM_CPUS_PER_TASK"
fi
{setup}echo "== unix time $(date +%s): slurm task $task (job $SLURM_JOB_ID, restart ${{SLURM_RESTART_COUNT:-0}}) on $(hostname): $cmd" >> "$log"
echo "$task: $cmd"
eval "exec $cmd" >> "$log" 2>&1 &
child=$!
warned=0
stopped=""
trap 'warned=1; kill -TERM "$child" 2>/dev/null' USR1
trap 'stopped=TERM; kill -TERM "$child" 2>/dev/null' TERM
trap 'stopped=INT; kill -TERM "$child" 2>/dev/null' INT
# A trapped signal wakes `wait` early (status > 128) while vbpr is still checkpointing.
while :; do
  wait "$child"
  rc=$?
  if [ "$rc" -gt 128 ] && kill -0 "$child" 2>/dev/null; then
    continue
  fi
  break
done
echo "== unix time $(date +%s): exit status $rc" >> "$log"
echo "$task: exit status $rc"
if [ "$rc" -eq {EXIT_INTERRUPTED} ] && [ -n "$stopped" ]; then
  echo "vbpr task $task: stopped by SIG$stopped (scancel or a preemption): not requeued" | tee -a "$log"
elif [ "$rc" -eq {EXIT_INTERRUPTED} ] && [ "$warned" -eq 1 ]; then
  if [ "${{SLURM_RESTART_COUNT:-0}}" -lt {max} ]; then
    echo "$task: warned at the time limit, checkpointed; requeueing job $SLURM_JOB_ID"
    if scontrol requeue "$SLURM_JOB_ID"; then
      exit 0
    fi
    echo "vbpr task $task: scontrol requeue failed: exiting {EXIT_INTERRUPTED} so no dependant starts (resubmit to continue)" | tee -a "$log"
  else
    echo "vbpr task $task: interrupted {max} times; not requeued again (resubmit to continue)" | tee -a "$log"
  fi
fi
exit "$rc"
"#
    );
    header.join("\n") + "\n" + &body
}

/// Write the sbatch arrays into `out` (absolute): `pretrain.txt`/`train.txt` (one command per
/// line) and `.dirs` (the run folders, same order), `pretrain.sbatch`, `train.sbatch`, the plan
/// `vbpr sweep --submit` reads (`plan.json`: each task's kind, index, folder and the pretraining
/// task it needs) and `submit.sh`, which runs it. Every file is written whole (a submission in
/// progress reads its own frozen copy).
pub fn emit_slurm(runs: &[SweepRun], out: &Path, target: &SlurmTarget) -> Result<Vec<PathBuf>> {
    if !out.is_absolute() || !target.program.is_absolute() || !target.workdir.is_absolute() {
        bail!(
            "{}: the SLURM scripts need absolute paths (program {}, folder {})",
            out.display(),
            target.program.display(),
            target.workdir.display()
        );
    }
    // `#SBATCH` lines cannot quote a path.
    for p in [out, target.workdir] {
        if p.to_string_lossy().contains(char::is_whitespace) {
            bail!("{}: SLURM's #SBATCH lines cannot hold a path with spaces; pick another --out or folder", p.display());
        }
    }
    if !target
        .name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
    {
        bail!(
            "sweep name '{}': a SLURM job name here takes letters, digits, '-', '_' and '.'",
            target.name
        );
    }
    std::fs::create_dir_all(out.join("logs"))
        .with_context(|| format!("{}: cannot create", out.display()))?;
    let program = target.program.to_string_lossy();
    let mut written = Vec::new();
    // Each kind's array task number of every listed run.
    let mut task_of = vec![0usize; runs.len()];
    for kind in [RunKind::Pretrain, RunKind::Train] {
        let name = kind.name();
        let listed: Vec<usize> = (0..runs.len())
            .filter(|&i| runs[i].kind() == kind)
            .collect();
        if listed.is_empty() {
            continue;
        }
        for (task, &i) in listed.iter().enumerate() {
            task_of[i] = task;
        }
        let lines: Vec<String> = listed
            .iter()
            .map(|&i| command_line(&program, &runs[i]))
            .collect();
        let dirs: Vec<String> = listed
            .iter()
            .map(|&i| runs[i].out.to_string_lossy().into_owned())
            .collect();
        if let Some(d) = dirs
            .iter()
            .find(|d| !Path::new(d).is_absolute() || d.contains('\n'))
        {
            bail!("{d}: a run folder in SLURM scripts must be an absolute path on one line");
        }
        for (file, text) in [("txt", lines.join("\n")), ("dirs", dirs.join("\n"))] {
            let path = out.join(format!("{name}.{file}"));
            crate::metrics::write_atomic(&path, (text + "\n").as_bytes())?;
            written.push(path);
        }
        let script = task_script(
            name,
            listed.len(),
            out,
            target,
            &target.profile.resources(kind),
        );
        let path = out.join(format!("{name}.sbatch"));
        crate::metrics::write_atomic(&path, script.as_bytes())?;
        written.push(path);
    }
    let plan = super::submit::SlurmPlan {
        name: target.name.to_string(),
        max_running: target.profile.max_running,
        tasks: runs
            .iter()
            .enumerate()
            .map(|(i, r)| super::submit::PlannedTask {
                kind: r.kind(),
                task: task_of[i],
                dir: r.out.clone(),
                needs: r.needs().map(|k| task_of[k]),
            })
            .collect(),
    };
    let path = out.join(super::submit::PLAN_FILE);
    crate::metrics::write_atomic(
        &path,
        (serde_json::to_string_pretty(&plan)? + "\n").as_bytes(),
    )?;
    written.push(path);
    let path = out.join("submit.sh");
    let submit = format!(
        "#!/bin/bash\n# Submits what is left of the sweep: the runs neither finished nor queued, each \
         pretraining's\n# dependants waiting for it alone; exits non-zero when any sbatch fails \
         (vbpr sweep --submit).\nexec {} sweep --submit {} \"$@\"\n",
        shell_word(&program),
        shell_word(&out.to_string_lossy())
    );
    crate::metrics::write_atomic(&path, submit.as_bytes())?;
    written.push(path);
    Ok(written)
}
