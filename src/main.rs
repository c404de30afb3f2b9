//! The `vbpr` command line: a thin layer that parses flags into the library's argument structs.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use vbpr::config::{load_json, BprConfig};
use vbpr::device::DeviceChoice;

#[derive(Parser)]
#[command(
    name = "vbpr",
    version,
    about = "Offline RL from pixels on V-D4RL: BPR pretraining and evaluation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum BehaviourCommand {
    /// Train a behaviour policy (ARS or SAC) on state through the env server; no rendering.
    Train {
        #[arg(long)]
        task: String,
        /// ars (linear policy, fits a 2-core CPU) or sac (V-D4RL's agent; GPU or long runs).
        #[arg(long, default_value = "ars")]
        algo: String,
        /// ARS iterations, or SAC agent steps.
        #[arg(long)]
        budget: Option<u64>,
        /// JSON config of ARS or SAC settings (fields of ArsConfig / SacConfig).
        #[arg(long)]
        config: Option<PathBuf>,
        /// SAC's compute device (its MLPs are small: cpu is often fastest).
        #[arg(long, default_value = "cpu")]
        device: vbpr::device::DeviceChoice,
        #[arg(long)]
        workers: Option<usize>,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        resume: bool,
        #[arg(long)]
        quiet: bool,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Pretrain a BPR encoder on a dataset.
    Pretrain {
        /// Dataset name (e.g. cheetah_run_medium_expert; see datasets.md) or a shard directory.
        #[arg(long)]
        dataset: String,
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// JSON config (defaults: configs/bpr.json's values).
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        steps: Option<u64>,
        #[arg(long)]
        batch_size: Option<usize>,
        #[arg(long)]
        lr: Option<f64>,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long, default_value = "auto")]
        device: DeviceChoice,
        /// Output directory (default runs/<dataset>/bpr-<seed>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Continue from the last checkpoint in --out.
        #[arg(long)]
        resume: bool,
        /// A budget preset from configs/budgets.json (bpr-release, vd4rl): sets --steps.
        #[arg(long)]
        budget: Option<String>,
        #[arg(long)]
        quiet: bool,
    },
    /// Train an offline agent (DrQ+BC, DrQ+CQL, BC) on a frozen BPR encoder or from scratch.
    Train {
        #[arg(long)]
        algo: vbpr::agent::Algo,
        #[arg(long)]
        dataset: String,
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// A `vbpr pretrain` run directory, or `scratch`.
        #[arg(long, default_value = "scratch")]
        encoder: String,
        /// With a pretrained encoder: freeze all of it, or only its convolutions.
        #[arg(long, default_value = "all")]
        freeze: String,
        /// JSON config overriding configs/<algo>.json's values.
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        steps: Option<u64>,
        #[arg(long)]
        batch_size: Option<usize>,
        #[arg(long)]
        eval_every: Option<u64>,
        #[arg(long)]
        eval_episodes: Option<usize>,
        /// Comma-separated distraction modes to evaluate (none, train:<level>, test:<level>).
        #[arg(long)]
        eval_distraction: Option<String>,
        /// Agent steps per evaluation episode (500 = a full episode).
        #[arg(long)]
        eval_max_steps: Option<usize>,
        #[arg(long, default_value_t = 1)]
        eval_workers: usize,
        /// A budget preset from configs/budgets.json (bpr-release, vd4rl): sets --steps.
        #[arg(long)]
        budget: Option<String>,
        /// Turn augmentation off (the frozen encoder's features are then cached).
        #[arg(long)]
        no_augment: bool,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long, default_value = "auto")]
        device: DeviceChoice,
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        resume: bool,
        /// dm_control task for evaluation, when the dataset name does not say it.
        #[arg(long)]
        task: Option<String>,
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long)]
        quiet: bool,
    },
    /// Run a grid of datasets × methods × seeds (configs/sweep-distractions.json), resumable.
    Sweep {
        #[arg(long)]
        config: PathBuf,
        /// Runs at once.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        #[arg(long)]
        out: Option<PathBuf>,
        /// `slurm`: write sbatch array scripts with the same commands instead of running.
        #[arg(long)]
        emit: Option<String>,
        #[arg(long)]
        quiet: bool,
    },
    /// Tables, aggregate statistics and learning curves of a sweep directory.
    Report {
        sweep_dir: PathBuf,
        /// md, csv or json (printed, and written as report.<ext> in the sweep directory).
        #[arg(long, default_value = "md")]
        format: String,
        /// Write learning-curve PNGs here.
        #[arg(long)]
        plots: Option<PathBuf>,
    },
    /// Load a dataset and print what it holds.
    Inspect {
        #[arg(long)]
        dataset: String,
        #[arg(long)]
        data_dir: Option<PathBuf>,
    },
    /// Write the built-in synthetic dataset (V-D4RL 84px layout) to a directory.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 2)]
        shards: usize,
        #[arg(long, default_value_t = 4)]
        episodes_per_shard: usize,
        #[arg(long, default_value_t = 101)]
        rows_per_episode: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// End-to-end run on the built-in dataset: generate it, pretrain BPR briefly, report.
    Demo {
        #[arg(long, default_value = "runs/demo")]
        out: PathBuf,
        #[arg(long, default_value = "auto")]
        device: DeviceChoice,
        /// Random-policy episodes to collect, and agent steps per episode.
        #[arg(long, default_value_t = 6)]
        episodes: usize,
        #[arg(long, default_value_t = 100)]
        episode_steps: usize,
        #[arg(long, default_value_t = 100)]
        bpr_steps: u64,
        #[arg(long, default_value_t = 200)]
        agent_steps: u64,
        #[arg(long, default_value_t = 3)]
        eval_episodes: usize,
        #[arg(long, default_value_t = 2)]
        workers: usize,
        #[arg(long)]
        backgrounds: Option<PathBuf>,
    },
    /// Roll out a policy in dm_control and write V-D4RL 84px HDF5 shards.
    Collect {
        /// dm_control task, e.g. cheetah_run.
        #[arg(long)]
        task: String,
        /// random, zero, or a `vbpr train` run directory.
        #[arg(long)]
        policy: String,
        #[arg(long)]
        episodes: usize,
        /// none, train:<level>[:kinds] (kinds joined by +: color+camera+background).
        #[arg(long, default_value = "none")]
        distraction: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// Write into V-D4RL's layout under --out (main/<task>/<level>/84px).
        #[arg(long)]
        level: Option<String>,
        #[arg(long, default_value_t = 250)]
        shard_episodes: usize,
        #[arg(long, default_value_t = 1)]
        workers: usize,
        /// Agent steps per episode (a full DMC episode is 500).
        #[arg(long, default_value_t = 500)]
        max_steps: usize,
        /// Folder of background videos (DAVIS layout); else $VBPR_BACKGROUNDS.
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        /// Gaussian action noise for a behaviour policy.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        #[arg(long)]
        quiet: bool,
    },
    /// Behaviour policies on proprioceptive state, for generating datasets.
    Behaviour {
        #[command(subcommand)]
        command: BehaviourCommand,
    },
    /// Evaluate a policy in dm_control, clean and under distractions.
    Eval {
        #[arg(long)]
        task: String,
        /// random, zero, or a `vbpr train` run directory.
        #[arg(long)]
        policy: String,
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Comma-separated: none, train:<level>, test:<level> (optionally :color+camera+background).
        #[arg(long, default_value = "none")]
        distraction: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 1)]
        workers: usize,
        /// JSONL output, one line per episode.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 500)]
        max_steps: usize,
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long)]
        quiet: bool,
    },
    /// Speed figures: BPR updates/s per device and batch size, dataset load speed.
    Bench {
        /// Comma-separated: cpu, gpu.
        #[arg(long, default_value = "cpu", value_delimiter = ',')]
        devices: Vec<DeviceChoice>,
        #[arg(long, default_value = "32,256", value_delimiter = ',')]
        batch_sizes: Vec<usize>,
        #[arg(long, default_value_t = 2)]
        warmup: u64,
        #[arg(long, default_value_t = 5)]
        steps: u64,
        #[arg(long, default_value_t = 4)]
        load_shards: usize,
        /// Comma-separated dm_control tasks to time the env server on (e.g. cheetah_run,walker_walk).
        #[arg(long, value_delimiter = ',')]
        env_tasks: Vec<String>,
        #[arg(long, default_value_t = 100)]
        env_steps: usize,
        /// Only the load and env benchmarks.
        #[arg(long)]
        skip_bpr: bool,
    },
}

/// A flag, when given, overrides the config's value.
fn set<T>(field: &mut T, flag: Option<T>) {
    if let Some(v) = flag {
        *field = v;
    }
}

/// A `--config` JSON file's settings, or the defaults without one.
fn config_or_default<T: serde::de::DeserializeOwned + Default>(
    config: &Option<PathBuf>,
) -> anyhow::Result<T> {
    config
        .as_deref()
        .map_or_else(|| Ok(T::default()), load_json)
}

fn main() {
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Pretrain {
            dataset,
            data_dir,
            config,
            steps,
            batch_size,
            lr,
            seed,
            device,
            out,
            resume,
            budget,
            quiet,
        } => {
            let mut cfg: BprConfig = match &config {
                Some(path) => load_json(path)?,
                None => BprConfig::default(),
            };
            if let Some(name) = budget {
                cfg.steps = vbpr::train::agent_loop::budget(&name)?.0;
            }
            set(&mut cfg.steps, steps);
            set(&mut cfg.batch_size, batch_size);
            set(&mut cfg.lr, lr);
            set(&mut cfg.seed, seed);
            let summary = vbpr::train::pretrain(vbpr::train::PretrainArgs {
                dataset,
                data_dir,
                config: cfg,
                device,
                out,
                resume,
                quiet,
            })?;
            print_summary(&summary);
        }
        Command::Train {
            algo,
            dataset,
            data_dir,
            encoder,
            freeze,
            config,
            steps,
            batch_size,
            eval_every,
            eval_episodes,
            eval_distraction,
            eval_max_steps,
            eval_workers,
            budget,
            no_augment,
            seed,
            device,
            out,
            resume,
            task,
            backgrounds,
            quiet,
        } => {
            use vbpr::train::agent_loop::{
                budget as budget_of, train, AgentConfig, EncoderChoice, TrainArgs,
            };
            let mut cfg = match &config {
                Some(path) => AgentConfig::from_file(algo, path)?,
                None => AgentConfig::defaults(algo),
            };
            if let Some(name) = budget {
                cfg.steps = budget_of(&name)?.1;
            }
            set(&mut cfg.steps, steps);
            set(&mut cfg.batch_size, batch_size);
            set(&mut cfg.eval_every, eval_every);
            set(&mut cfg.eval_episodes, eval_episodes);
            if let Some(v) = eval_distraction {
                cfg.eval_distractions = v.split(',').map(str::to_string).collect();
            }
            set(&mut cfg.eval_max_steps, eval_max_steps);
            set(&mut cfg.seed, seed);
            if no_augment {
                cfg.augment = false;
            }
            let freeze_all = match freeze.as_str() {
                "all" => true,
                "conv" => false,
                other => anyhow::bail!("--freeze {other}: expected all or conv"),
            };
            let encoder = match encoder.as_str() {
                "scratch" => EncoderChoice::Scratch,
                dir => EncoderChoice::Pretrained(PathBuf::from(dir)),
            };
            let summary = train(TrainArgs {
                dataset,
                data_dir,
                encoder,
                freeze_all,
                config: cfg,
                device,
                out,
                resume,
                quiet,
                task,
                backgrounds: vbpr::env::distraction::backgrounds_dir(backgrounds),
                eval_workers,
            })?;
            print_train_summary(&summary);
        }
        Command::Inspect { dataset, data_dir } => {
            let spec = vbpr::data::resolve_dataset(&dataset, data_dir.as_deref())?;
            let (store, report) =
                vbpr::data::FrameStore::load(&spec.files, spec.format, Default::default())?;
            println!(
                "{}: {} shard(s), format {:?}, task {}",
                spec.dir.display(),
                spec.files.len(),
                spec.format,
                spec.task.as_deref().unwrap_or("?")
            );
            println!("{report}");
            println!(
                "frame {:?}, action dim {}",
                store.frame_shape(),
                store.action_dim()
            );
        }
        Command::Synth {
            out,
            shards,
            episodes_per_shard,
            rows_per_episode,
            seed,
        } => {
            let spec = vbpr::synthetic::SyntheticSpec {
                shards,
                episodes_per_shard,
                rows_per_episode,
                seed,
                ..Default::default()
            };
            let files = vbpr::synthetic::write_synthetic_dataset(&out, &spec)?;
            println!("wrote {} shard(s) to {}", files.len(), out.display());
        }
        Command::Demo {
            out,
            device,
            episodes,
            episode_steps,
            bpr_steps,
            agent_steps,
            eval_episodes,
            workers,
            backgrounds,
        } => {
            let args = vbpr::demo::DemoArgs {
                out,
                device,
                episodes,
                episode_steps,
                bpr_steps,
                agent_steps,
                eval_episodes,
                workers,
                backgrounds: vbpr::env::distraction::backgrounds_dir(backgrounds),
            };
            print!("{}", vbpr::demo::run(&args)?);
        }
        Command::Collect {
            task,
            policy,
            episodes,
            distraction,
            seed,
            out,
            level,
            shard_episodes,
            workers,
            max_steps,
            backgrounds,
            noise,
            quiet,
        } => {
            use vbpr::env::{
                collect, distraction::backgrounds_dir, policy::PolicySpec, Distraction,
            };
            let behaviour_run =
                vbpr::behaviour::final_policy_file(std::path::Path::new(&policy)).is_some();
            let args = collect::CollectArgs {
                distraction: Distraction::parse(&distraction)?,
                seed,
                level,
                shard_episodes,
                workers,
                max_steps,
                backgrounds: backgrounds_dir(backgrounds),
                quiet,
                ..collect::CollectArgs::new(
                    &task,
                    PolicySpec::parse_with_noise(&policy, noise),
                    episodes,
                    out,
                )
            };
            // A behaviour run with a level picks its checkpoints (see run_collect_from_behaviour).
            let by_level = behaviour_run
                && matches!(
                    args.level.as_deref(),
                    Some("medium" | "expert" | "medium_expert" | "medium_replay")
                );
            let card = if by_level {
                collect::run_collect_from_behaviour(&args, std::path::Path::new(&policy), noise)?
            } else {
                collect::run_collect(&args)?
            };
            println!(
                "collected {} episodes ({} transitions) of {} with {}: return {:.1} ± {:.1}",
                card.episodes,
                card.transitions,
                card.task,
                card.policy,
                card.return_mean,
                card.return_std
            );
            println!(
                "shards in {}",
                collect::dataset_dir(&args.out, &task, args.level.as_deref(), &args.distraction)?
                    .display()
            );
        }
        Command::Behaviour {
            command:
                BehaviourCommand::Train {
                    task,
                    algo,
                    budget,
                    config,
                    device,
                    workers,
                    seed,
                    out,
                    resume,
                    quiet,
                },
        } => {
            use vbpr::behaviour::{ars, sac};
            let lines = match algo.as_str() {
                "ars" => {
                    let mut cfg: ars::ArsConfig = config_or_default(&config)?;
                    set(&mut cfg.iterations, budget);
                    set(&mut cfg.workers, workers);
                    set(&mut cfg.seed, seed);
                    ars::train(&ars::ArsArgs {
                        task: task.clone(),
                        config: cfg,
                        out: out.clone(),
                        resume,
                        quiet,
                    })?
                }
                "sac" => {
                    let mut cfg: sac::SacConfig = config_or_default(&config)?;
                    set(&mut cfg.steps, budget);
                    set(&mut cfg.workers, workers);
                    set(&mut cfg.seed, seed);
                    sac::train(&sac::SacArgs {
                        task: task.clone(),
                        config: cfg,
                        device,
                        out: out.clone(),
                        resume,
                        quiet,
                    })?
                }
                other => anyhow::bail!("--algo {other}: expected ars or sac"),
            };
            if let Some(last) = lines.iter().rev().find(|l| l.eval_return.is_some()) {
                println!(
                    "{algo} on {task}: iteration {} eval return {:.1} after {} agent steps, {:.0} s",
                    last.iteration,
                    last.eval_return.unwrap(),
                    last.agent_steps,
                    last.wall_s
                );
            }
            if let Some(p) = vbpr::behaviour::final_policy_file(&out) {
                println!("policy in {}", p.display());
            }
        }
        Command::Sweep {
            config,
            jobs,
            out,
            emit,
            quiet,
        } => {
            use vbpr::report::sweep;
            let cfg: sweep::SweepConfig = load_json(&config)?;
            let out = out.unwrap_or_else(|| PathBuf::from("runs/sweeps").join(&cfg.name));
            let runs = sweep::expand(&cfg, &out)?;
            std::fs::create_dir_all(&out)?;
            vbpr::config::write_json(&out.join("sweep.json"), &runs)?;
            vbpr::config::write_json(&out.join("sweep-config.json"), &cfg)?;
            match emit.as_deref() {
                Some("slurm") => {
                    let files = sweep::emit_slurm(&runs, &out.join("slurm"), "vbpr")?;
                    println!(
                        "{} runs; submit with: bash {}",
                        runs.len(),
                        files.last().unwrap().display()
                    );
                }
                Some(other) => anyhow::bail!("--emit {other}: only slurm is supported"),
                None => {
                    let exe = std::env::current_exe()?;
                    let (done, skipped) = sweep::run_local(&runs, jobs, &exe, quiet)?;
                    println!("sweep {}: {done} runs done now, {skipped} already finished; report with: vbpr report {}", cfg.name, out.display());
                }
            }
        }
        Command::Report {
            sweep_dir,
            format,
            plots,
        } => {
            use vbpr::report::table;
            let report = table::collect(&sweep_dir)?;
            let (text, ext) = match format.as_str() {
                "md" => (table::markdown(&report), "md"),
                "csv" => (table::csv(&report), "csv"),
                "json" => (serde_json::to_string_pretty(&report)? + "\n", "json"),
                other => anyhow::bail!("--format {other}: expected md, csv or json"),
            };
            print!("{text}");
            vbpr::metrics::write_atomic(&sweep_dir.join(format!("report.{ext}")), text.as_bytes())?;
            if let Some(dir) = plots {
                let files = table::plots(&report, &dir)?;
                eprintln!("{} plot(s) in {}", files.len(), dir.display());
            }
        }
        Command::Eval {
            task,
            policy,
            episodes,
            distraction,
            seed,
            workers,
            out,
            max_steps,
            backgrounds,
            quiet,
        } => {
            use vbpr::env::{distraction::backgrounds_dir, eval, policy::PolicySpec, Distraction};
            let args = eval::EvalArgs {
                episodes,
                distractions: Distraction::parse_list(&distraction)?,
                seed,
                workers,
                max_steps,
                backgrounds: backgrounds_dir(backgrounds),
                quiet,
                ..eval::EvalArgs::new(&task, PolicySpec::parse(&policy), out.clone())
            };
            let results = eval::run_eval(&args)?;
            print!("{}", eval::summary_table(&results));
            println!("episodes in {}", out.display());
        }
        Command::Bench {
            devices,
            batch_sizes,
            warmup,
            steps,
            load_shards,
            env_tasks,
            env_steps,
            skip_bpr,
        } => {
            vbpr::bench::run(&vbpr::bench::BenchArgs {
                devices,
                batch_sizes,
                warmup,
                steps,
                load_shards,
                env_tasks,
                env_steps,
                skip_bpr,
            })?;
        }
    }
    Ok(())
}

fn print_summary(s: &vbpr::train::PretrainSummary) {
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    println!("BPR pretraining: {} updates on {}", s.steps, s.device);
    println!(
        "  loss {} -> {}   effective dim {}   {:.2} updates/s",
        fmt(s.first_loss),
        fmt(s.final_loss),
        s.final_zeta.map_or("-".into(), |z| z.to_string()),
        s.updates_per_s
    );
    println!("  results in {}", s.out_dir.display());
}

fn print_train_summary(s: &vbpr::train::agent_loop::TrainSummary) {
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    println!(
        "agent training: {} updates on {} ({:.2} updates/s)",
        s.updates, s.device, s.updates_per_s
    );
    println!(
        "  final actor loss {}   critic loss {}",
        fmt(s.final_actor_loss),
        fmt(s.final_critic_loss)
    );
    for (label, m, sd) in &s.last_eval {
        println!("  eval {label:<24} return {m:.1} ± {sd:.1}");
    }
    println!("  results in {}", s.out_dir.display());
}
