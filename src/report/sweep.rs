//! `vbpr sweep`: a grid of datasets × methods × seeds (each run evaluated on its eval modes),
//! run as separate `vbpr` processes, `--jobs` at once. BPR pretraining is shared by every BPR
//! method on the same dataset and seed. A run whose `summary.json` exists is finished and
//! skipped, so an interrupted sweep resumes where it stopped (unfinished runs resume from their
//! own checkpoints). `--emit slurm` writes the same commands as sbatch arrays instead.
//!
//! Layout: `<out>/sweep.json` (the expanded grid), `<out>/<dataset>/bpr-<seed>/`,
//! `<out>/<dataset>/<method>-<seed>/` with `log.txt` beside each run's own files.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    pub name: String,
    pub datasets: Vec<String>,
    #[serde(default)]
    pub data_dir: Option<PathBuf>,
    /// `drqbc`, `drqcql`, `bc` (encoder from scratch) or `bpr+drqbc`, `bpr+drqcql`, `bpr+bc`.
    pub methods: Vec<String>,
    pub seeds: Vec<u64>,
    /// Eval modes; `{level}` is replaced by the dataset's distraction level.
    pub eval_modes: Vec<String>,
    /// Extra flags for `vbpr pretrain` and `vbpr train` (e.g. `["--budget", "bpr-release"]`).
    #[serde(default)]
    pub pretrain_args: Vec<String>,
    #[serde(default)]
    pub train_args: Vec<String>,
}

/// One `vbpr` invocation of the sweep.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SweepRun {
    pub kind: String,
    pub dataset: String,
    pub method: String,
    pub seed: u64,
    pub out: PathBuf,
    /// Arguments after `vbpr`.
    pub args: Vec<String>,
    /// Index of the pretraining run this one needs, if any.
    pub needs: Option<usize>,
}

/// The distraction level a dataset name carries (`…_easy`, `…_medium`, `…_hard`).
pub fn dataset_level(dataset: &str) -> Option<&'static str> {
    let stem = dataset.trim_end_matches("_64px");
    ["easy", "medium", "hard"]
        .into_iter()
        .find(|l| stem.ends_with(&format!("_{l}")) && stem.starts_with("distracting_"))
}

fn split_method(method: &str) -> Result<(bool, &str)> {
    let (bpr, algo) = match method.strip_prefix("bpr+") {
        Some(a) => (true, a),
        None => (false, method),
    };
    if !["drqbc", "drqcql", "bc"].contains(&algo) {
        bail!("sweep method '{method}': expected drqbc, drqcql, bc, optionally with a bpr+ prefix");
    }
    Ok((bpr, algo))
}

/// Expand the grid into runs: pretraining runs first, then agent runs.
pub fn expand(cfg: &SweepConfig, out: &Path) -> Result<Vec<SweepRun>> {
    if cfg.datasets.is_empty() || cfg.methods.is_empty() || cfg.seeds.is_empty() {
        bail!(
            "sweep '{}': datasets, methods and seeds must not be empty",
            cfg.name
        );
    }
    let data_dir: Vec<String> = cfg
        .data_dir
        .iter()
        .flat_map(|d| ["--data-dir".to_string(), d.display().to_string()])
        .collect();
    let mut runs = Vec::new();
    let mut pretrain_index = std::collections::HashMap::new();
    let any_bpr = cfg
        .methods
        .iter()
        .map(|m| split_method(m))
        .collect::<Result<Vec<_>>>()?
        .iter()
        .any(|(b, _)| *b);
    for dataset in &cfg.datasets {
        for &seed in &cfg.seeds {
            if any_bpr {
                let dir = out.join(dataset).join(format!("bpr-{seed}"));
                let mut args = vec![
                    "pretrain".into(),
                    "--dataset".into(),
                    dataset.clone(),
                    "--seed".into(),
                    seed.to_string(),
                    "--out".into(),
                    dir.display().to_string(),
                    "--resume".into(),
                    "--quiet".into(),
                ];
                args.extend(data_dir.iter().cloned());
                args.extend(cfg.pretrain_args.iter().cloned());
                pretrain_index.insert((dataset.clone(), seed), runs.len());
                runs.push(SweepRun {
                    kind: "pretrain".into(),
                    dataset: dataset.clone(),
                    method: "bpr".into(),
                    seed,
                    out: dir,
                    args,
                    needs: None,
                });
            }
        }
    }
    for dataset in &cfg.datasets {
        let level = dataset_level(dataset);
        let modes: Vec<String> = cfg
            .eval_modes
            .iter()
            .filter_map(|m| match (m.contains("{level}"), level) {
                (true, Some(l)) => Some(m.replace("{level}", l)),
                (true, None) => None,
                (false, _) => Some(m.clone()),
            })
            .collect();
        for method in &cfg.methods {
            let (bpr, algo) = split_method(method)?;
            for &seed in &cfg.seeds {
                let dir = out
                    .join(dataset)
                    .join(format!("{}-{seed}", method.replace('+', "-")));
                let mut args = vec![
                    "train".into(),
                    "--algo".into(),
                    algo.to_string(),
                    "--dataset".into(),
                    dataset.clone(),
                    "--seed".into(),
                    seed.to_string(),
                    "--out".into(),
                    dir.display().to_string(),
                    "--resume".into(),
                    "--quiet".into(),
                ];
                let needs = if bpr {
                    let k = pretrain_index[&(dataset.clone(), seed)];
                    args.extend(["--encoder".into(), runs[k].out.display().to_string()]);
                    Some(k)
                } else {
                    args.extend(["--encoder".into(), "scratch".into()]);
                    None
                };
                if !modes.is_empty() {
                    args.extend(["--eval-distraction".into(), modes.join(",")]);
                }
                args.extend(data_dir.iter().cloned());
                args.extend(cfg.train_args.iter().cloned());
                runs.push(SweepRun {
                    kind: "train".into(),
                    dataset: dataset.clone(),
                    method: method.clone(),
                    seed,
                    out: dir,
                    args,
                    needs,
                });
            }
        }
    }
    Ok(runs)
}

pub fn is_done(run: &SweepRun) -> bool {
    run.out.join("summary.json").is_file()
}

fn shell_quote(s: &str) -> String {
    if s.chars()
        .all(|c| c.is_ascii_alphanumeric() || "-_./:,+=".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The shell command of a run, with `vbpr` the given program.
pub fn command_line(program: &str, run: &SweepRun) -> String {
    std::iter::once(program.to_string())
        .chain(run.args.iter().map(|a| shell_quote(a)))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Write sbatch arrays: `pretrain.txt`/`train.txt` (one command per line), `pretrain.sbatch`,
/// `train.sbatch` (one array task per line) and `submit.sh`, which submits the training array
/// to start after the pretraining array succeeded.
pub fn emit_slurm(runs: &[SweepRun], out: &Path, program: &str) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out)?;
    let mut written = Vec::new();
    for kind in ["pretrain", "train"] {
        let lines: Vec<String> = runs
            .iter()
            .filter(|r| r.kind == kind)
            .map(|r| command_line(program, r))
            .collect();
        if lines.is_empty() {
            continue;
        }
        let list = out.join(format!("{kind}.txt"));
        std::fs::write(&list, lines.join("\n") + "\n")?;
        let script = format!(
            "#!/bin/bash\n#SBATCH --job-name=vbpr-{kind}\n#SBATCH --array=0-{}\n#SBATCH --output={}/slurm-{kind}-%a.out\n# One vbpr run per array task; the same command `vbpr sweep` runs locally.\nset -euo pipefail\ncmd=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" {})\necho \"$cmd\"\neval \"$cmd\"\n",
            lines.len() - 1,
            out.display(),
            list.display()
        );
        let path = out.join(format!("{kind}.sbatch"));
        std::fs::write(&path, script)?;
        written.push(list);
        written.push(path);
    }
    let has_pretrain = runs.iter().any(|r| r.kind == "pretrain");
    let submit = if has_pretrain {
        format!("#!/bin/bash\nset -euo pipefail\npre=$(sbatch --parsable {0}/pretrain.sbatch)\nsbatch --dependency=afterok:$pre {0}/train.sbatch\n", out.display())
    } else {
        format!(
            "#!/bin/bash\nset -euo pipefail\nsbatch {}/train.sbatch\n",
            out.display()
        )
    };
    let path = out.join("submit.sh");
    std::fs::write(&path, submit)?;
    written.push(path);
    Ok(written)
}

/// Run the sweep locally: `jobs` runs at once, pretraining before the runs that need it.
/// Returns (runs done now, runs skipped as finished).
pub fn run_local(
    runs: &[SweepRun],
    jobs: usize,
    program: &Path,
    quiet: bool,
) -> Result<(usize, usize)> {
    let skipped = runs.iter().filter(|r| is_done(r)).count();
    let bar = (!quiet).then(|| crate::progress::bar(runs.len() as u64, "runs"));
    if let Some(b) = &bar {
        b.set_position(skipped as u64);
        b.set_message(format!("sweep ({skipped} already finished)"));
    }
    let failures = Mutex::new(Vec::new());
    let mut done_now = 0;
    for kind in ["pretrain", "train"] {
        let todo: Vec<&SweepRun> = runs
            .iter()
            .filter(|r| r.kind == kind && !is_done(r))
            .collect();
        let next = AtomicUsize::new(0);
        let finished = AtomicUsize::new(0);
        std::thread::scope(|scope| {
            for _ in 0..jobs.max(1).min(todo.len().max(1)) {
                scope.spawn(|| loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(run) = todo.get(i) else { break };
                    if run.needs.is_some_and(|k| !is_done(&runs[k])) {
                        failures.lock().unwrap().push(format!(
                            "{}: skipped, its pretraining did not finish",
                            run.out.display()
                        ));
                        continue;
                    }
                    let result = run_one(run, program);
                    if let Err(e) = result {
                        failures.lock().unwrap().push(format!("{e:#}"));
                    } else {
                        finished.fetch_add(1, Ordering::Relaxed);
                    }
                    if let Some(b) = &bar {
                        b.inc(1);
                        b.set_message(format!("{} {}-{}", run.dataset, run.method, run.seed));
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

fn run_one(run: &SweepRun, program: &Path) -> Result<()> {
    std::fs::create_dir_all(&run.out)?;
    let log_path = run.out.join("log.txt");
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("{}: cannot create", log_path.display()))?;
    let status = std::process::Command::new(program)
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
