//! `vbpr sweep --emit slurm`: the same runs as sbatch arrays that run where they are submitted.
//!
//! - Every command names the binary and every path absolutely (the binary that emitted them, or
//!   `--program` for a cluster's own install), and each task runs in the folder `vbpr sweep`
//!   ran in (`--chdir`), so whatever else is relative resolves as it did there.
//! - Resources come from a profile ([`SlurmProfile`], `--slurm-profile FILE.json`): partition,
//!   account, qos, time, CPUs, memory, GRES and extra `#SBATCH` lines, with separate values for
//!   pretraining and agent runs. A task's compute threads are its `--cpus-per-task`.
//! - Dependencies are per run: `submit.sh` submits the pretrainings as one array, the agent runs
//!   that need none as another (they start at once), and for each pretraining the agent runs
//!   that need it as an array waiting on that one task (`afterok:<job>_<task>`,
//!   `--kill-on-invalid-dep=yes`: a failed pretraining cancels its own dependants, nothing else).
//! - Requeue with exact resume: SLURM warns a task before its time limit (`--signal=B:USR1@s`),
//!   the task script passes it on to vbpr as SIGTERM (as it does SIGTERM from a preemption or
//!   `scancel`), vbpr checkpoints at the next update boundary and exits 75, and the script
//!   requeues the task, whose command already carries `--resume`.
//! - A run's output is appended to its own `log.txt` (as a local sweep's is) between
//!   `== unix time …` lines, the last giving the exit status, so `vbpr sweep --status` reads a
//!   cluster sweep as it reads a local one.

use super::listing::{RunKind, SweepRun};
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
    /// Also the run's compute threads.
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
        Ok(())
    }

    pub fn resources(&self, kind: RunKind) -> SlurmResources {
        match kind {
            RunKind::Pretrain => self.pretrain.over(&self.all),
            RunKind::Train => self.train.over(&self.all),
        }
    }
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
/// on the same line of `<kind>.dirs`, pass the warning and stop signals on, requeue on exit 75.
fn task_script(
    kind: &str,
    tasks: usize,
    out: &Path,
    target: &SlurmTarget,
    res: &SlurmResources,
) -> String {
    let dir = shell_word(&out.to_string_lossy());
    let mut header = vec![
        "#!/bin/bash".to_string(),
        format!("#SBATCH --job-name=vbpr-{}-{kind}", target.name),
        format!("#SBATCH --array=0-{}", tasks - 1),
        format!("#SBATCH --output={}/logs/{kind}-%A_%a.out", out.display()),
        "#SBATCH --open-mode=append".to_string(),
        format!("#SBATCH --chdir={}", target.workdir.display()),
        "#SBATCH --requeue".to_string(),
        format!("#SBATCH --signal=B:USR1@{}", target.profile.warn_seconds),
    ];
    header.extend(res.lines());
    let max = target.profile.max_requeues;
    let body = format!(
        r#"# One vbpr run per array task (the command `vbpr sweep` runs locally), its output appended
# to the run's log.txt. SLURM's time-limit warning (USR1), a preemption or scancel (TERM) is
# passed to vbpr as SIGTERM: it checkpoints at the next update boundary and exits
# {EXIT_INTERRUPTED}, and the task requeues itself; the command carries --resume.
set -uo pipefail
line=$((SLURM_ARRAY_TASK_ID + 1))
cmd=$(sed -n "${{line}}p" {dir}/{kind}.txt)
run=$(sed -n "${{line}}p" {dir}/{kind}.dirs)
mkdir -p "$run"
log="$run/log.txt"
if [ -f "$run/summary.json" ]; then
  echo "$run: finished already"
  exit 0
fi
if [ -n "${{SLURM_CPUS_PER_TASK:-}}" ]; then
  export RAYON_NUM_THREADS="$SLURM_CPUS_PER_TASK"
fi
task="${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
echo "== unix time $(date +%s): slurm task $task (job $SLURM_JOB_ID, restart ${{SLURM_RESTART_COUNT:-0}}) on $(hostname): $cmd" >> "$log"
echo "$task: $cmd"
eval "exec $cmd" >> "$log" 2>&1 &
child=$!
trap 'kill -TERM "$child" 2>/dev/null' USR1 TERM INT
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
if [ "$rc" -eq {EXIT_INTERRUPTED} ]; then
  if [ "${{SLURM_RESTART_COUNT:-0}}" -lt {max} ]; then
    echo "$task: interrupted after a checkpoint; requeueing job $SLURM_JOB_ID"
    scontrol requeue "$SLURM_JOB_ID"
    exit 0
  fi
  echo "$task: interrupted {max} times; not requeued again (resubmit to continue)"
fi
exit "$rc"
"#
    );
    header.join("\n") + "\n" + &body
}

/// A list of array indices, `0,3,5`.
fn indices(list: &[usize]) -> String {
    list.iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(",")
}

/// Write the sbatch arrays into `out` (absolute): `pretrain.txt`/`train.txt` (one command per
/// line) and `.dirs` (the run folders, same order), `pretrain.sbatch`, `train.sbatch` and
/// `submit.sh`, which submits them with per-run dependencies.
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
    for (kind, name) in [(RunKind::Pretrain, "pretrain"), (RunKind::Train, "train")] {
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
            std::fs::write(&path, text + "\n")
                .with_context(|| format!("{}: cannot write", path.display()))?;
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
        std::fs::write(&path, script)
            .with_context(|| format!("{}: cannot write", path.display()))?;
        written.push(path);
    }
    let path = out.join("submit.sh");
    std::fs::write(&path, submit_script(runs, out, &task_of))
        .with_context(|| format!("{}: cannot write", path.display()))?;
    written.push(path);
    Ok(written)
}

/// `submit.sh`: the pretraining array, then the agent runs grouped by the pretraining they
/// wait for (none: at once); job ids go to `submitted.txt`.
fn submit_script(runs: &[SweepRun], out: &Path, task_of: &[usize]) -> String {
    let dir = shell_word(&out.to_string_lossy());
    let mut s = format!(
        "#!/bin/bash\n# Submits the sweep: pretrainings as one array; agent runs that need none as one array,\n\
         # starting at once; the agent runs that need a pretraining as an array waiting for that\n\
         # task alone (a failed pretraining cancels only its own dependants). Finished runs end at\n\
         # once, so running this again submits what is left. Job ids: {dir}/submitted.txt\n\
         set -euo pipefail\n\
         submit() {{\n  local id\n  id=$(sbatch --parsable \"$@\")\n  echo \"${{id%%;*}}\"\n}}\n\
         echo \"== $(date +%s) submit\" >> {dir}/submitted.txt\n"
    );
    let pretrain_tasks = runs
        .iter()
        .filter(|r| r.kind() == RunKind::Pretrain)
        .count();
    if pretrain_tasks > 0 {
        s.push_str(&format!(
            "pre=$(submit {dir}/pretrain.sbatch)\necho \"pretrain $pre ({pretrain_tasks} tasks)\" | tee -a {dir}/submitted.txt\n"
        ));
    }
    // Agent runs by the pretraining they need, in the listing's order.
    let mut groups: Vec<(Option<usize>, Vec<usize>)> = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        if r.kind() != RunKind::Train {
            continue;
        }
        let need = r.needs();
        match groups.iter_mut().find(|(n, _)| *n == need) {
            Some((_, tasks)) => tasks.push(task_of[i]),
            None => groups.push((need, vec![task_of[i]])),
        }
    }
    groups.sort_by_key(|(n, _)| n.map_or(0, |k| k + 1));
    for (need, tasks) in groups {
        let array = indices(&tasks);
        match need {
            None => s.push_str(&format!(
                "id=$(submit --array={array} {dir}/train.sbatch)\necho \"train $id [{array}] (no pretraining)\" | tee -a {dir}/submitted.txt\n"
            )),
            Some(k) => {
                let t = task_of[k];
                s.push_str(&format!(
                    "id=$(submit --array={array} --dependency=afterok:${{pre}}_{t} --kill-on-invalid-dep=yes {dir}/train.sbatch)\n\
                     echo \"train $id [{array}] after pretrain ${{pre}}_{t}\" | tee -a {dir}/submitted.txt\n"
                ));
            }
        }
    }
    s
}
