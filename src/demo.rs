//! `vbpr demo`: the whole pipeline on a built-in default with no download — collect
//! random-policy episodes of cheetah_run in dm_control, pretrain BPR on them, train DrQ+BC on
//! the frozen encoder, evaluate clean and under `train:easy`, and print a table. Sized for a
//! 2-core CPU (a few minutes); every stage writes the same files as its own command.

use crate::agent::AgentConfig;
use crate::data::names::Level;
use crate::device::DeviceChoice;
use crate::eval::collect::{run_collect, CollectArgs};
use crate::eval::PolicySpec;
use crate::train::{pretrain, train, EncoderChoice, PretrainArgs, PretrainConfig, TrainArgs};
use anyhow::Result;
use std::path::PathBuf;

#[derive(Clone, Debug)]
pub struct DemoArgs {
    pub out: PathBuf,
    pub device: DeviceChoice,
    pub episodes: usize,
    pub episode_steps: usize,
    pub bpr_steps: u64,
    pub agent_steps: u64,
    pub eval_episodes: usize,
    pub workers: usize,
    pub backgrounds: Option<PathBuf>,
}

impl Default for DemoArgs {
    fn default() -> Self {
        DemoArgs {
            out: PathBuf::from("runs/demo"),
            device: DeviceChoice::Auto,
            episodes: 6,
            episode_steps: 100,
            bpr_steps: 100,
            agent_steps: 200,
            eval_episodes: 3,
            workers: 2,
            backgrounds: None,
        }
    }
}

fn fresh(dir: &PathBuf) -> Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir)?;
    }
    Ok(())
}

pub fn run(args: &DemoArgs) -> Result<String> {
    let task = "cheetah_run";
    let (data, bpr_dir, agent_dir) = (
        args.out.join("data"),
        args.out.join("bpr-0"),
        args.out.join("drqbc-bpr-0"),
    );
    for d in [&data, &bpr_dir, &agent_dir] {
        fresh(d)?;
    }
    // Without background videos, `train:easy` is shown with its colour and camera parts.
    let distracted = if args.backgrounds.is_some() {
        "train:easy"
    } else {
        "train:easy:color+camera"
    };

    eprintln!(
        "demo 1/3: collecting {} random-policy episodes of {task} ({} steps each) in dm_control",
        args.episodes, args.episode_steps
    );
    let collect = CollectArgs {
        level: Some(Level::Random),
        shard_episodes: 3,
        workers: args.workers,
        max_steps: args.episode_steps,
        ..CollectArgs::new(task, PolicySpec::Random, args.episodes, data.clone())
    };
    let card = run_collect(&collect)?;

    eprintln!("demo 2/3: BPR pretraining, {} updates", args.bpr_steps);
    let bpr = pretrain(PretrainArgs {
        dataset: format!("{task}_random"),
        data_dir: Some(data.clone()),
        config: PretrainConfig {
            steps: args.bpr_steps,
            batch_size: 32,
            log_every: 10,
            zeta_every: 50,
            zeta_batch: 64,
            checkpoint_every: 50,
            ..PretrainConfig::default()
        },
        device: args.device,
        out: Some(bpr_dir.clone()),
        resume: false,
        quiet: false,
    })?;

    eprintln!(
        "demo 3/3: DrQ+BC on the frozen BPR encoder, {} updates, then evaluation",
        args.agent_steps
    );
    let cfg = AgentConfig {
        steps: args.agent_steps,
        batch_size: 32,
        eval_every: args.agent_steps,
        eval_episodes: args.eval_episodes,
        eval_distractions: vec!["none".into(), distracted.into()],
        eval_max_steps: args.episode_steps,
        log_every: 10,
        zeta_every: 100,
        zeta_batch: 64,
        checkpoint_every: 100,
        ..AgentConfig::defaults(crate::agent::Algo::Drqbc)
    };
    let agent = train(TrainArgs {
        dataset: format!("{task}_random"),
        data_dir: Some(data),
        encoder: EncoderChoice::Pretrained(bpr_dir),
        freeze_all: Some(true),
        config: cfg,
        device: args.device,
        out: Some(agent_dir),
        resume: false,
        quiet: false,
        task: None,
        backgrounds: args.backgrounds.clone(),
        eval_workers: args.workers,
    })?;

    let mut table = String::new();
    table.push_str(&format!(
        "vbpr demo — {task}, {} episodes × {} steps, device {}\n",
        args.episodes, args.episode_steps, agent.device
    ));
    table.push_str(&format!("{:<44} {:>22}\n", "stage", "result"));
    table.push_str(&format!(
        "{:<44} {:>15.1} ± {:<5.1}\n",
        "behaviour data (random policy)", card.return_mean, card.return_std
    ));
    table.push_str(&format!(
        "{:<44} {:>22}\n",
        format!("BPR loss ({} updates)", bpr.steps),
        format!(
            "{:.3} → {:.3}",
            bpr.first_loss.unwrap_or(f64::NAN),
            bpr.final_loss.unwrap_or(f64::NAN)
        )
    ));
    table.push_str(&format!(
        "{:<44} {:>22}\n",
        "BPR effective dimension ζ",
        bpr.final_zeta.map_or("-".into(), |z| z.to_string())
    ));
    for (label, m, s) in &agent.last_eval {
        table.push_str(&format!(
            "{:<44} {:>15.1} ± {:<5.1}\n",
            format!("DrQ+BC on BPR, eval {label}"),
            m,
            s
        ));
    }
    table.push_str(&format!("results in {}\n", args.out.display()));
    Ok(table)
}
