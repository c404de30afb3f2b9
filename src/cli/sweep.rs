//! `vbpr sweep`: a grid of datasets × methods × seeds (each run evaluated on its eval modes),
//! run as separate `vbpr` processes, `--jobs` at once. Pretraining is shared by every method on
//! the same dataset and seed that uses the same objective. A run whose `summary.json` exists is
//! finished and skipped, so an interrupted sweep resumes where it stopped (unfinished runs resume
//! from their own checkpoints). `--emit slurm` writes the same commands as sbatch arrays.
//!
//! Runs are built as typed commands (`PretrainCmd`, `TrainCmd`) and rendered to arguments by
//! those commands themselves, which parse back into the same values (tested), so a renamed flag
//! cannot silently break a sweep; config overrides are validated against the shipped configs
//! when the grid is expanded.

use super::args::{DataArgs, EvalOpts, RunArgs, SizeArgs};
use super::pretrain::PretrainCmd;
use super::train::{Cotrain, TrainCmd};
use crate::agent::{AgentConfig, Algo};
use crate::config::{write_json, BudgetName};
use crate::device::DeviceChoice;
use crate::env::Distraction;
use crate::model::Layout;
use crate::objective::Objective;
use crate::report::sweep::{dataset_level, is_done, Encoding, RunKind, SweepRun};
use crate::train::{EncoderChoice, PretrainConfig};
use anyhow::{bail, Context, Result};
use clap::Args;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// What `--emit` writes instead of running.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Emit {
    /// sbatch arrays with the same commands.
    Slurm,
}

/// Run a grid of datasets × methods × seeds (e.g. configs/sweep-distractions.json), resumable.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct SweepCmd {
    #[arg(long)]
    pub config: PathBuf,
    /// Runs at once.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Output directory (default runs/sweeps/<name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, value_enum)]
    pub emit: Option<Emit>,
    /// Go on although the sweep's run settings changed since its runs were made (finished runs
    /// keep their results; unfinished ones resume under the new settings); recorded in
    /// forced.jsonl.
    #[arg(long)]
    pub force: bool,
    #[arg(long)]
    pub quiet: bool,
}

/// Keys of a sweep config that only add or leave out runs; every other key changes the runs
/// themselves.
const GRID_KEYS: [&str; 4] = ["name", "datasets", "methods", "seeds"];

/// The differences between the sweep config its runs were made under and `cfg` in the keys
/// that change runs.
fn changed_settings(old: &Value, cfg: &SweepConfig) -> Result<Vec<String>> {
    let strip = |v: &Value| {
        let mut v = v.clone();
        if let Some(o) = v.as_object_mut() {
            for k in GRID_KEYS {
                o.remove(k);
            }
        }
        v
    };
    let new = serde_json::to_value(cfg)?;
    Ok(crate::checkpoint::config_differences(
        &strip(old),
        &strip(&new),
    ))
}

/// A method of the grid: an encoder (see [`Encoding`]) and an agent, named `prefix+agent`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Method {
    pub encoding: Encoding,
    pub algo: Algo,
}

impl std::str::FromStr for Method {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        let prefixes = "bpr, bpr-release, bpr-cotrain, driml, homer, curl, inverse or sgi";
        let (encoding, algo) = match s.split_once('+') {
            Some((p, a)) => match Encoding::parse(p) {
                Some(e) => (e, a),
                None => {
                    bail!("sweep method '{s}': unknown encoder prefix '{p}' (expected {prefixes})")
                }
            },
            None => (Encoding::Scratch, s),
        };
        let algo = match algo {
            "drqbc" => Algo::Drqbc,
            "drqcql" => Algo::Drqcql,
            "bc" => Algo::Bc,
            _ => bail!(
                "sweep method '{s}': expected drqbc, drqcql or bc, optionally after an encoder \
                 prefix ({prefixes}) and a +"
            ),
        };
        if encoding == Encoding::Cotrain && algo == Algo::Bc {
            bail!("sweep method '{s}': co-training needs an agent with a critic (drqbc or drqcql)");
        }
        Ok(Method { encoding, algo })
    }
}

impl TryFrom<String> for Method {
    type Error = anyhow::Error;
    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl From<Method> for String {
    fn from(m: Method) -> String {
        m.name()
    }
}

impl Method {
    pub fn name(&self) -> String {
        match self.encoding.prefix() {
            Some(p) => format!("{p}+{}", self.algo.name()),
            None => self.algo.name().to_string(),
        }
    }

    /// The pretraining run this method's agent needs, as (objective, layout).
    pub fn pretraining(&self) -> Option<(Objective, Layout)> {
        match self.encoding {
            Encoding::Pretrained(o, l) => Some((o, l)),
            Encoding::Scratch | Encoding::Cotrain | Encoding::Random => None,
        }
    }
}

/// A sweep file (`configs/sweep-*.json`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    pub name: String,
    pub datasets: Vec<String>,
    #[serde(default)]
    pub data_dir: Option<PathBuf>,
    pub methods: Vec<Method>,
    pub seeds: Vec<u64>,
    /// Eval modes; `{level}` is replaced by the dataset's distraction level.
    pub eval_modes: Vec<String>,
    /// A budget preset for every run (pretraining and agent steps).
    #[serde(default)]
    pub budget: Option<BudgetName>,
    #[serde(default)]
    pub device: Option<DeviceChoice>,
    /// Keys of `configs/pretrain.json` to override in every pretraining run.
    #[serde(default)]
    pub pretrain: Map<String, Value>,
    /// Keys of `configs/<algo>.json` to override in every agent run.
    #[serde(default)]
    pub train: Map<String, Value>,
    #[serde(default)]
    pub eval_workers: Option<usize>,
    #[serde(default)]
    pub backgrounds: Option<PathBuf>,
}

/// Write an override file for `name`'s config and check it loads.
fn override_file(
    dir: &Path,
    name: &str,
    keys: &Map<String, Value>,
    check: impl Fn(&Path) -> Result<()>,
) -> Result<Option<PathBuf>> {
    if keys.is_empty() {
        return Ok(None);
    }
    std::fs::create_dir_all(dir)?;
    let path = dir.join(format!("{name}.json"));
    write_json(&path, keys)?;
    check(&path)?;
    Ok(Some(path))
}

/// Expand the grid into runs: pretraining runs first, then agent runs.
pub fn expand(cfg: &SweepConfig, out: &Path) -> Result<Vec<SweepRun>> {
    if cfg.datasets.is_empty() || cfg.methods.is_empty() || cfg.seeds.is_empty() {
        bail!(
            "sweep '{}': datasets, methods and seeds must not be empty",
            cfg.name
        );
    }
    let configs = out.join("configs");
    let pretrain_config = override_file(&configs, "pretrain", &cfg.pretrain, |p| {
        PretrainConfig::load(Some(p)).map(|_| ())
    })?;
    let mut train_configs = std::collections::HashMap::new();
    for m in &cfg.methods {
        let algo = m.algo;
        let file = override_file(&configs, algo.name(), &cfg.train, |p| {
            AgentConfig::load(algo, Some(p)).map(|_| ())
        })?;
        train_configs.insert(algo, file);
    }
    let run_args = |seed: u64, dir: &Path| RunArgs {
        seed: Some(seed),
        device: cfg.device.unwrap_or(DeviceChoice::Auto),
        out: Some(dir.to_path_buf()),
        resume: true,
        force: false,
        quiet: true,
    };
    let data = |dataset: &str| DataArgs {
        dataset: dataset.to_string(),
        data_dir: cfg.data_dir.clone(),
        // Runs inherit the sweep's $VBPR_MAX_MEMORY.
        max_memory: None,
    };
    let mut runs = Vec::new();
    let mut pretrain_index = std::collections::HashMap::new();
    // One pretraining run per (objective, layout) the methods need, in the order methods name
    // them, each shared by every agent on the same dataset and seed.
    let mut pretrainings: Vec<(Objective, Layout)> = Vec::new();
    for p in cfg.methods.iter().filter_map(Method::pretraining) {
        if !pretrainings.contains(&p) {
            pretrainings.push(p);
        }
    }
    for &(objective, layout) in &pretrainings {
        let tag = Encoding::Pretrained(objective, layout)
            .prefix()
            .expect("a pretrained encoding has a prefix");
        for dataset in &cfg.datasets {
            for &seed in &cfg.seeds {
                let dir = out
                    .join(dataset)
                    .join(crate::checkpoint::run_name(&[&tag], seed));
                let cmd = PretrainCmd {
                    data: data(dataset),
                    obs: Default::default(),
                    size: SizeArgs {
                        config: pretrain_config.clone(),
                        budget: cfg.budget,
                        ..SizeArgs::default()
                    },
                    lr: None,
                    layout: (layout != Layout::Paper).then_some(layout),
                    objective: (objective != Objective::Bpr).then_some(objective),
                    run: run_args(seed, &dir),
                };
                pretrain_index.insert((dataset.clone(), seed, objective, layout), runs.len());
                runs.push(SweepRun {
                    kind: RunKind::Pretrain,
                    dataset: dataset.clone(),
                    method: tag.clone(),
                    seed,
                    out: dir,
                    args: cmd.argv(),
                    needs: None,
                });
            }
        }
    }
    for dataset in &cfg.datasets {
        let level = dataset_level(dataset);
        let modes: Vec<Distraction> = cfg
            .eval_modes
            .iter()
            .filter_map(|m| match (m.contains("{level}"), level) {
                (true, Some(l)) => Some(m.replace("{level}", l.name())),
                (true, None) => None,
                (false, _) => Some(m.clone()),
            })
            .map(|m| {
                m.parse()
                    .with_context(|| format!("sweep '{}': eval mode '{m}'", cfg.name))
            })
            .collect::<Result<_>>()?;
        for method in &cfg.methods {
            for &seed in &cfg.seeds {
                let dir = out.join(dataset).join(crate::checkpoint::run_name(
                    &[&method.name().replace('+', "-")],
                    seed,
                ));
                let needs = method
                    .pretraining()
                    .map(|(o, l)| pretrain_index[&(dataset.clone(), seed, o, l)]);
                let encoder = match (needs, method.encoding) {
                    (Some(k), _) => EncoderChoice::Pretrained(runs[k].out.clone()),
                    (None, Encoding::Random) => EncoderChoice::Random,
                    (None, _) => EncoderChoice::Scratch,
                };
                let cmd = TrainCmd {
                    algo: method.algo.into(),
                    obs: Default::default(),
                    data: data(dataset),
                    encoder,
                    freeze: None,
                    cotrain: (method.encoding == Encoding::Cotrain).then_some(Cotrain::Bpr),
                    size: SizeArgs {
                        config: train_configs[&method.algo].clone(),
                        budget: cfg.budget,
                        ..SizeArgs::default()
                    },
                    no_augment: false,
                    task: None,
                    eval: EvalOpts {
                        eval_every: None,
                        eval_episodes: None,
                        eval_distraction: (!modes.is_empty()).then(|| modes.clone()),
                        eval_max_steps: None,
                        eval_workers: cfg.eval_workers.unwrap_or(1),
                        backgrounds: cfg.backgrounds.clone(),
                    },
                    run: run_args(seed, &dir),
                };
                runs.push(SweepRun {
                    kind: RunKind::Train,
                    dataset: dataset.clone(),
                    method: method.name(),
                    seed,
                    out: dir,
                    args: cmd.argv(),
                    needs,
                });
            }
        }
    }
    Ok(runs)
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
    for (kind, name) in [(RunKind::Pretrain, "pretrain"), (RunKind::Train, "train")] {
        let lines: Vec<String> = runs
            .iter()
            .filter(|r| r.kind == kind)
            .map(|r| command_line(program, r))
            .collect();
        if lines.is_empty() {
            continue;
        }
        let list = out.join(format!("{name}.txt"));
        std::fs::write(&list, lines.join("\n") + "\n")?;
        let script = format!(
            "#!/bin/bash\n#SBATCH --job-name=vbpr-{name}\n#SBATCH --array=0-{}\n#SBATCH --output={}/slurm-{name}-%a.out\n# One vbpr run per array task; the same command `vbpr sweep` runs locally.\nset -euo pipefail\ncmd=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" {})\necho \"$cmd\"\neval \"$cmd\"\n",
            lines.len() - 1,
            out.display(),
            list.display()
        );
        let path = out.join(format!("{name}.sbatch"));
        std::fs::write(&path, script)?;
        written.push(list);
        written.push(path);
    }
    let has_pretrain = runs.iter().any(|r| r.kind == RunKind::Pretrain);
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
    for kind in [RunKind::Pretrain, RunKind::Train] {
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

impl SweepCmd {
    pub fn run(&self) -> Result<()> {
        let cfg: SweepConfig = crate::config::load_json(&self.config)?;
        let out = self
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("runs/sweeps").join(&cfg.name));
        // One sweep process per output folder (each run also locks its own folder).
        let _lock = crate::checkpoint::lock_dir(&out)?;
        let saved = out.join("sweep-config.json");
        if saved.is_file() {
            let old: Value = crate::config::load_json(&saved)?;
            let diff = changed_settings(&old, &cfg)?;
            if !diff.is_empty() {
                if !self.force {
                    bail!(
                        "{}: the sweep's run settings changed since its runs were made ({}); finished \
                         runs would mix both: restore them, use another --out, or pass --force",
                        out.display(),
                        diff.join(", ")
                    );
                }
                eprintln!(
                    "warning: {}: sweep settings changed (--force): {}",
                    out.display(),
                    diff.join(", ")
                );
                crate::metrics::JsonlWriter::open(&out.join("forced.jsonl"), None)?
                    .write(&serde_json::json!({ "changed": diff }))?;
            }
        }
        let mut runs = expand(&cfg, &out)?;
        if self.force {
            // Unfinished runs resume under the new settings too.
            for run in &mut runs {
                run.args.push("--force".into());
            }
        }
        write_json(&out.join("sweep.json"), &runs)?;
        write_json(&out.join("sweep-config.json"), &cfg)?;
        match self.emit {
            Some(Emit::Slurm) => {
                let files = emit_slurm(&runs, &out.join("slurm"), "vbpr")?;
                println!(
                    "{} runs; submit with: bash {}",
                    runs.len(),
                    files.last().expect("submit.sh").display()
                );
            }
            None => {
                let exe = std::env::current_exe()?;
                let (done, skipped) = run_local(&runs, self.jobs, &exe, self.quiet)?;
                println!(
                    "sweep {}: {done} runs done now, {skipped} already finished; report with: vbpr report {}",
                    cfg.name,
                    out.display()
                );
            }
        }
        Ok(())
    }
}
