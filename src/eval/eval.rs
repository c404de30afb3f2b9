//! `vbpr eval`: run a policy for N episodes in dm_control under each requested distraction,
//! one JSONL line per episode as it finishes, then a summary table (mean ± std per mode).

use super::policy_spec::PolicySpec;
use super::pool::{run_pool, Play};
use crate::env::distraction::Distraction;
use crate::env::rollout::FULL_EPISODE_STEPS;
use crate::env::server::EnvSpec;
use crate::metrics::JsonlWriter;
use crate::rng::{check_episodes, episode_seed};
use crate::stats::mean_std;
use anyhow::Result;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Clone, Debug)]
pub struct EvalArgs {
    pub task: String,
    pub policy: PolicySpec,
    pub episodes: usize,
    pub distractions: Vec<Distraction>,
    pub seed: u64,
    pub workers: usize,
    pub out: PathBuf,
    pub backgrounds: Option<PathBuf>,
    pub max_steps: usize,
    pub quiet: bool,
    /// The training update a policy snapshot was taken at (for `vbpr train`'s eval.jsonl).
    pub update: Option<u64>,
}

impl EvalArgs {
    pub fn new(task: &str, policy: PolicySpec, out: PathBuf) -> Self {
        EvalArgs {
            task: task.to_string(),
            policy,
            episodes: 10,
            distractions: vec![Distraction::none()],
            seed: 0,
            workers: 1,
            out,
            backgrounds: None,
            max_steps: FULL_EPISODE_STEPS,
            quiet: false,
            update: None,
        }
    }
}

/// One evaluated episode (one line of the output JSONL).
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct EpisodeResult {
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub update: Option<u64>,
    pub task: String,
    /// `none`, `train` or `test`.
    pub mode: String,
    pub level: Option<String>,
    /// Full label, e.g. `train:easy`.
    pub distraction: String,
    pub seed: u64,
    pub env_seed: u64,
    pub episode: u64,
    #[serde(rename = "return")]
    pub episode_return: f64,
    pub length: usize,
    pub policy: String,
    /// D4RL's normalised score of the return, for the Gymnasium MuJoCo tasks (the D4RL half).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub normalized_score: Option<f64>,
}

pub fn run_eval(args: &EvalArgs) -> Result<Vec<EpisodeResult>> {
    check_episodes(args.seed, args.episodes)?;
    for d in &args.distractions {
        d.server_json(args.backgrounds.as_ref())?;
    }
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let mut out = JsonlWriter::open(&args.out, None)?;
    let jobs: Vec<(usize, u64)> = (0..args.distractions.len())
        .flat_map(|d| (0..args.episodes as u64).map(move |e| (d, e)))
        .collect();
    let bar = (!args.quiet).then(|| crate::progress::bar(jobs.len() as u64, "episodes"));
    let mut results = Vec::new();
    let play = Play {
        workers: args.workers,
        policy: &args.policy,
        policy_seed: args.seed,
        max_steps: args.max_steps,
        record: false,
    };
    let outcome = run_pool(
        &jobs,
        &play,
        |&(d, e)| {
            EnvSpec::vd4rl(
                &args.task,
                episode_seed(args.seed, e),
                args.distractions[d].clone(),
                args.backgrounds.clone(),
            )
        },
        |&(_, e)| e,
        |i, rollout| {
            let (d, e) = jobs[i];
            let dist = &args.distractions[d];
            let r = EpisodeResult {
                update: args.update,
                task: args.task.clone(),
                mode: dist.mode_name().to_string(),
                level: dist.level().map(|l| l.name().to_string()),
                distraction: dist.label(),
                seed: args.seed,
                env_seed: episode_seed(args.seed, e),
                episode: e,
                episode_return: rollout.episode_return,
                length: rollout.length,
                policy: args.policy.name(),
                normalized_score: crate::env::is_gymnasium(&args.task)
                    .then(|| crate::data::state::d4rl_reference(&args.task))
                    .flatten()
                    .map(|r| crate::data::state::normalized_score(rollout.episode_return, r)),
            };
            out.write(&r)?;
            if let Some(b) = &bar {
                b.inc(1);
                b.set_message(format!("{} return {:.1}", r.distraction, r.episode_return));
            }
            results.push(r);
            Ok(())
        },
    );
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    outcome?;
    results.sort_by_key(|r| (r.distraction.clone(), r.episode));
    Ok(results)
}

/// The summary table: one row per distraction, mean ± std of the return over episodes.
pub fn summary_table(results: &[EpisodeResult]) -> String {
    let mut labels: Vec<&str> = results.iter().map(|r| r.distraction.as_str()).collect();
    labels.dedup();
    let mut out = format!(
        "{:<28} {:>9} {:>20} {:>8}\n",
        "distraction", "episodes", "return mean ± std", "length"
    );
    for label in labels {
        let rs: Vec<&EpisodeResult> = results.iter().filter(|r| r.distraction == label).collect();
        let returns: Vec<f64> = rs.iter().map(|r| r.episode_return).collect();
        let (m, s) = mean_std(&returns);
        let len = rs.iter().map(|r| r.length).sum::<usize>() as f64 / rs.len() as f64;
        out.push_str(&format!(
            "{label:<28} {:>9} {:>11.1} ± {:<7.1} {len:>8.0}\n",
            rs.len(),
            m,
            s
        ));
    }
    out
}
