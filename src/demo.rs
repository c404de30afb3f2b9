//! `vbpr demo`: the whole pipeline on a built-in default with no download, sized to show
//! learning in under 10 minutes on a 2-core CPU:
//!
//! 1. a behaviour policy on state: ARS on cheetah_run for 20 iterations (≈ 100 return, a
//!    uniform random policy gets ≈ 5);
//! 2. a small medium_expert-style dataset: full 500-step episodes rendered at 84 px from the
//!    medium and final checkpoints of that run (`vbpr collect --policy RUN --level
//!    medium_expert`), with Gaussian action noise 0.1;
//! 3. BPR pretraining on it (the loss falls);
//! 4. DrQ+BC on the frozen BPR encoder with cached features, evaluated on `none` at the start,
//!    half way and the end (the learning curve);
//! 5. the final policy under `train:easy`, and a random policy, for the comparison.
//!
//! It prints a table (random / data / vbpr), writes it as `summary.md` and `summary.json`, and
//! draws `demo.png` (learning curve and bars). `--quick` keeps the old smoke: random-policy data,
//! short episodes, a few updates — it checks that every stage runs, not that anything learns.
//! Every stage writes the same files as its own command.

use crate::agent::{AgentConfig, Algo};
use crate::behaviour::ars::{self, ArsArgs, ArsConfig};
use crate::data::names::Level;
use crate::device::DeviceChoice;
use crate::env::Distraction;
use crate::eval::collect::{run_collect, run_collect_from_behaviour, CollectArgs, DatasetCard};
use crate::eval::eval::{run_eval, EvalArgs};
use crate::eval::PolicySpec;
use crate::report::plot::{line_and_bars, BarChart, Curve, LineChart};
use crate::stats::mean_std;
use crate::train::{pretrain, train, EncoderChoice, PretrainArgs, PretrainConfig, TrainArgs};
use anyhow::Result;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How big each stage is.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DemoSize {
    /// ARS iterations for the behaviour policy; 0 = collect with a uniform random policy.
    pub ars_iterations: u64,
    pub episodes: usize,
    pub episode_steps: usize,
    pub bpr_steps: u64,
    pub agent_steps: u64,
    pub batch_size: usize,
    pub eval_episodes: usize,
}

impl DemoSize {
    /// The default: learns in ≈ 7 minutes on 2 cores (curves/demo has a reference run).
    pub fn full() -> Self {
        DemoSize {
            ars_iterations: 20,
            episodes: 8,
            episode_steps: 500,
            bpr_steps: 300,
            agent_steps: 1500,
            batch_size: 32,
            eval_episodes: 4,
        }
    }
    /// The smoke test (`--quick`, what CI runs): every stage, tiny sizes.
    pub fn quick() -> Self {
        DemoSize {
            ars_iterations: 0,
            episodes: 6,
            episode_steps: 100,
            bpr_steps: 100,
            agent_steps: 200,
            batch_size: 32,
            eval_episodes: 2,
        }
    }
}

#[derive(Clone, Debug)]
pub struct DemoArgs {
    pub out: PathBuf,
    pub device: DeviceChoice,
    pub size: DemoSize,
    pub workers: usize,
    pub backgrounds: Option<PathBuf>,
}

impl Default for DemoArgs {
    fn default() -> Self {
        DemoArgs {
            out: PathBuf::from("runs/demo"),
            device: DeviceChoice::Auto,
            size: DemoSize::full(),
            workers: 2,
            backgrounds: None,
        }
    }
}

/// A return with its spread over episodes.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Score {
    pub mean: f64,
    pub std: f64,
    pub episodes: usize,
}

impl Score {
    fn of(returns: &[f64]) -> Self {
        let (mean, std) = mean_std(returns);
        Score {
            mean,
            std,
            episodes: returns.len(),
        }
    }
}

/// What the demo measured (`summary.json`).
#[derive(Clone, Debug, Serialize)]
pub struct DemoSummary {
    pub task: String,
    pub size: DemoSize,
    pub device: String,
    pub behaviour_eval_return: Option<f64>,
    pub data: Score,
    pub data_level: String,
    pub random: Score,
    pub bpr_loss: (Option<f64>, Option<f64>),
    pub bpr_zeta: Option<usize>,
    /// DrQ+BC on the BPR encoder: mean return per eval mode at the end.
    pub vbpr: BTreeMap<String, Score>,
    /// (update, mean return on `none`): the learning curve.
    pub curve: Vec<(u64, f64)>,
    /// Seconds per stage.
    pub seconds: BTreeMap<String, f64>,
}

fn fresh(dir: &Path) -> Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir)?;
    }
    Ok(())
}

/// Returns per eval mode at the last evaluated update.
type FinalReturns = BTreeMap<String, Vec<f64>>;

/// Returns per eval mode at the end and the `none` curve from a train run's eval.jsonl.
fn read_evals(path: &Path) -> Result<(FinalReturns, Vec<(u64, f64)>)> {
    let episodes = crate::report::read_eval_episodes(path)?;
    let last = episodes.iter().filter_map(|e| e.update).max();
    let mut finals: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut curve: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for e in episodes {
        let Some(u) = e.update else { continue };
        if e.distraction == "none" {
            curve.entry(u).or_default().push(e.episode_return);
        }
        if Some(u) == last {
            finals
                .entry(e.distraction)
                .or_default()
                .push(e.episode_return);
        }
    }
    let curve = curve
        .into_iter()
        .map(|(u, r)| (u, r.iter().sum::<f64>() / r.len() as f64))
        .collect();
    Ok((finals, curve))
}

pub fn run(args: &DemoArgs) -> Result<DemoSummary> {
    let task = "cheetah_run";
    let size = &args.size;
    let learn = size.ars_iterations > 0;
    let stages = if learn { 5 } else { 4 };
    let dirs = |name: &str| args.out.join(name);
    let (behaviour_dir, data, bpr_dir, agent_dir) = (
        dirs("behaviour"),
        dirs("data"),
        dirs(&crate::checkpoint::run_name(&["bpr"], 0)),
        dirs(&crate::checkpoint::run_name(&["drqbc", "bpr"], 0)),
    );
    for d in [&behaviour_dir, &data, &bpr_dir, &agent_dir] {
        fresh(d)?;
    }
    // Without background videos, `train:easy` is shown with its colour and camera parts.
    let distracted = if args.backgrounds.is_some() {
        "train:easy"
    } else {
        "train:easy:color+camera"
    };
    let mut seconds = BTreeMap::new();
    let mut stage = 0;
    let mut announce = |what: String| {
        stage += 1;
        eprintln!("demo {stage}/{stages}: {what}");
    };

    // 1. Behaviour policy (state), then 2. the pixel dataset from it.
    let t = Instant::now();
    let (card, level, behaviour_eval) = if learn {
        announce(format!(
            "ARS behaviour policy on {task} state, {} iterations",
            size.ars_iterations
        ));
        let lines = ars::train(&ArsArgs {
            task: task.into(),
            config: ArsConfig {
                iterations: size.ars_iterations,
                episode_steps: size.episode_steps,
                workers: args.workers,
                ..ArsConfig::default()
            },
            out: behaviour_dir.clone(),
            resume: false,
            force: false,
            quiet: false,
        })?;
        seconds.insert("behaviour".into(), t.elapsed().as_secs_f64());
        let behaviour_eval = lines.iter().rev().find_map(|l| l.eval_return);
        announce(format!(
            "rendering a medium_expert dataset: {} episodes × {} steps at 84 px",
            size.episodes, size.episode_steps
        ));
        let t = Instant::now();
        let collect = CollectArgs {
            level: Some(Level::MediumExpert),
            shard_episodes: size.episodes,
            workers: args.workers,
            max_steps: size.episode_steps,
            ..CollectArgs::new(task, PolicySpec::Random, size.episodes, data.clone())
        };
        let card = run_collect_from_behaviour(&collect, &behaviour_dir, 0.1)?;
        seconds.insert("dataset".into(), t.elapsed().as_secs_f64());
        (card, Level::MediumExpert, behaviour_eval)
    } else {
        announce(format!(
            "collecting {} random-policy episodes of {task} ({} steps each)",
            size.episodes, size.episode_steps
        ));
        let collect = CollectArgs {
            level: Some(Level::Random),
            shard_episodes: 3,
            workers: args.workers,
            max_steps: size.episode_steps,
            ..CollectArgs::new(task, PolicySpec::Random, size.episodes, data.clone())
        };
        let card = run_collect(&collect)?;
        seconds.insert("dataset".into(), t.elapsed().as_secs_f64());
        (card, Level::Random, None)
    };
    let dataset = format!("{task}_{}", level.name());

    // 3. BPR pretraining.
    announce(format!("BPR pretraining, {} updates", size.bpr_steps));
    let t = Instant::now();
    let bpr = pretrain(PretrainArgs {
        dataset: dataset.clone(),
        data_dir: Some(data.clone()),
        config: PretrainConfig {
            steps: size.bpr_steps,
            batch_size: size.batch_size,
            cadence: demo_cadence(10, (size.bpr_steps / 2).max(1), size.bpr_steps),
            ..PretrainConfig::default()
        },
        device: args.device,
        out: Some(bpr_dir.clone()),
        resume: false,
        force: false,
        quiet: false,
    })?;
    seconds.insert("bpr".into(), t.elapsed().as_secs_f64());

    // 4. DrQ+BC on the frozen encoder (cached features), evaluated on `none` three times.
    announce(format!(
        "DrQ+BC on the frozen BPR encoder, {} updates (cached features), evaluated on none at 0, {} and {}",
        size.agent_steps,
        size.agent_steps / 2,
        size.agent_steps
    ));
    let t = Instant::now();
    let cfg = AgentConfig {
        steps: size.agent_steps,
        batch_size: size.batch_size,
        augment: false,
        eval_every: (size.agent_steps / 2).max(1),
        eval_episodes: size.eval_episodes,
        eval_distractions: vec![Distraction::none()],
        eval_max_steps: size.episode_steps,
        cadence: demo_cadence(20, size.agent_steps.max(1), size.agent_steps.max(1)),
        ..AgentConfig::defaults(Algo::Drqbc)
    };
    let agent = train(TrainArgs {
        dataset: dataset.clone(),
        data_dir: Some(data),
        encoder: EncoderChoice::Pretrained(bpr_dir),
        freeze_all: Some(true),
        cotrain: false,
        config: cfg,
        device: args.device,
        out: Some(agent_dir.clone()),
        resume: false,
        force: false,
        quiet: false,
        task: None,
        backgrounds: args.backgrounds.clone(),
        eval_workers: args.workers,
    })?;
    seconds.insert("drqbc".into(), t.elapsed().as_secs_f64());

    // 5. The final policy under the distraction, and a random policy, on the same env seeds.
    announce(format!(
        "evaluating the final policy on {distracted} and a random policy on none, {} episodes each",
        size.eval_episodes
    ));
    let t = Instant::now();
    let eval = |policy: PolicySpec, mode: &str, out: PathBuf| -> Result<Vec<f64>> {
        let d: Distraction = mode.parse()?;
        let results = run_eval(&EvalArgs {
            episodes: size.eval_episodes,
            distractions: vec![d],
            workers: args.workers,
            max_steps: size.episode_steps,
            backgrounds: args.backgrounds.clone(),
            update: Some(size.agent_steps),
            ..EvalArgs::new(task, policy, out)
        })?;
        Ok(results.iter().map(|r| r.episode_return).collect())
    };
    // Appended to the run's own eval.jsonl, at the final update, so its files hold every number.
    eval(
        PolicySpec::Run(agent_dir.clone()),
        distracted,
        agent_dir.join("eval.jsonl"),
    )?;
    let random = Score::of(&eval(
        PolicySpec::Random,
        "none",
        args.out.join("random-eval.jsonl"),
    )?);
    seconds.insert("evaluation".into(), t.elapsed().as_secs_f64());
    let (finals, curve) = read_evals(&agent_dir.join("eval.jsonl"))?;
    let summary = DemoSummary {
        task: task.into(),
        size: size.clone(),
        device: agent.device.clone(),
        behaviour_eval_return: behaviour_eval,
        data: data_score(&card),
        data_level: level.name().into(),
        random,
        bpr_loss: (bpr.first_loss, bpr.final_loss),
        bpr_zeta: bpr.final_zeta,
        vbpr: finals
            .iter()
            .map(|(k, v)| (k.clone(), Score::of(v)))
            .collect(),
        curve,
        seconds,
    };
    crate::config::write_json(&args.out.join("summary.json"), &summary)?;
    crate::metrics::write_atomic(&args.out.join("summary.md"), markdown(&summary).as_bytes())?;
    figure(&summary, &args.out.join("demo.png"))?;
    Ok(summary)
}

fn data_score(card: &DatasetCard) -> Score {
    Score {
        mean: card.return_mean,
        std: card.return_std,
        episodes: card.episodes,
    }
}

/// The table the demo prints and writes as summary.md.
pub fn markdown(s: &DemoSummary) -> String {
    let row = |name: &str, sc: &Score| {
        format!(
            "| {name} | {:.1} ± {:.1} | {} |\n",
            sc.mean, sc.std, sc.episodes
        )
    };
    let mut out = format!(
        "# vbpr demo — {}, device {}\n\n| policy | return (mean ± std) | episodes |\n|---|---|---|\n",
        s.task, s.device
    );
    out.push_str(&row("random policy, none", &s.random));
    let data = match s.behaviour_eval_return {
        Some(_) => format!("behaviour data ({}, ARS + noise 0.1)", s.data_level),
        None => format!("behaviour data ({}, uniform random)", s.data_level),
    };
    out.push_str(&row(&data, &s.data));
    for (mode, sc) in &s.vbpr {
        out.push_str(&row(&format!("**vbpr: DrQ+BC on BPR, {mode}**"), sc));
    }
    let total: f64 = s.seconds.values().sum();
    out.push_str(&format!(
        "\nBPR loss {:.3} → {:.3} over {} updates (ζ {}); DrQ+BC {} updates, batch {}.\n",
        s.bpr_loss.0.unwrap_or(f64::NAN),
        s.bpr_loss.1.unwrap_or(f64::NAN),
        s.size.bpr_steps,
        s.bpr_zeta.map_or("-".into(), |z| z.to_string()),
        s.size.agent_steps,
        s.size.batch_size
    ));
    if let Some(b) = s.behaviour_eval_return {
        out.push_str(&format!(
            "ARS behaviour policy: {} iterations, last evaluated return {b:.1}.\n",
            s.size.ars_iterations
        ));
    }
    let curve: Vec<String> = s
        .curve
        .iter()
        .map(|(u, r)| format!("{u}: {r:.1}"))
        .collect();
    out.push_str(&format!(
        "Learning curve (update: return on none): {}.\n",
        curve.join(", ")
    ));
    let stages: Vec<String> = s
        .seconds
        .iter()
        .map(|(k, v)| format!("{k} {v:.0} s"))
        .collect();
    out.push_str(&format!(
        "Time: {total:.0} s in all ({}).\n",
        stages.join(", ")
    ));
    out
}

/// demo.png: the learning curve on `none` beside bars for random / data / vbpr.
fn figure(s: &DemoSummary, path: &Path) -> Result<()> {
    let pts: Vec<(f64, f64)> = s.curve.iter().map(|&(u, r)| (u as f64, r)).collect();
    let end = s.size.agent_steps as f64;
    let flat = |y: f64| [(0.0, y), (end, y)];
    let lines = LineChart {
        title: format!("DrQ+BC on frozen BPR features · {} · none", s.task),
        x_label: "agent updates".into(),
        y_label: format!("return (mean of {} episodes)", s.size.eval_episodes),
        curves: vec![
            Curve::line("vbpr (DrQ+BC on BPR)", &pts),
            Curve::line("random policy", &flat(s.random.mean)),
            Curve::line(format!("data ({})", s.data_level), &flat(s.data.mean)),
        ],
        vlines: Vec::new(),
    };
    let modes: Vec<String> = s.vbpr.keys().cloned().collect();
    let clean = |sc: &Score| {
        modes
            .iter()
            .map(|m| (m == "none").then_some((sc.mean, sc.std)))
            .collect::<Vec<_>>()
    };
    let bars = BarChart {
        title: "Final return, mean ± std over episodes".into(),
        y_label: "return".into(),
        groups: modes.clone(),
        // The same series order as the curves: each series keeps one colour in both panels.
        series: vec![
            (
                "vbpr (DrQ+BC on BPR)".into(),
                modes
                    .iter()
                    .map(|m| s.vbpr.get(m).map(|sc| (sc.mean, sc.std)))
                    .collect(),
            ),
            ("random policy".into(), clean(&s.random)),
            (format!("data ({})", s.data_level), clean(&s.data)),
        ],
    };
    line_and_bars(path, &lines, &bars)
}

/// The demo's log, ζ and checkpoint intervals; ζ on 64 held rows (its dataset is small).
fn demo_cadence(log_every: u64, zeta_every: u64, checkpoint_every: u64) -> crate::config::Cadence {
    let shipped = PretrainConfig::default().cadence;
    crate::config::Cadence {
        log_every,
        zeta_every,
        checkpoint_every,
        rank: crate::config::RankSettings {
            zeta_batch: 64,
            ..shipped.rank
        },
    }
}
