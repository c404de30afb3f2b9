//! The state runs a report reads: each `vbpr train --obs state` folder under a root, read back
//! as its dataset, backbone, encoder, seed and evaluations (what both the Figure-1 report and
//! its convergence statistics group and compare).

use crate::train::state::StateEvalLine;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// How many final evaluations the headline averages (TD3+BC's paper's convention).
pub const LAST_EVALS: usize = 10;

/// One `vbpr train --obs state` run, read back.
#[derive(Clone, Debug)]
pub struct StateRun {
    pub dir: PathBuf,
    pub dataset: String,
    pub algo: String,
    /// `raw`, or the encoder's objective (`bpr`).
    pub encoder: String,
    /// Pretraining updates of the encoder (0 on raw state).
    pub pretrain_steps: u64,
    pub seed: u64,
    pub evals: Vec<StateEvalLine>,
}

/// Read a state run folder (None when `dir` is not one).
pub fn read_run(dir: &Path) -> Result<Option<StateRun>> {
    let (cfg_path, eval_path) = (dir.join("config.json"), dir.join("eval.jsonl"));
    if !cfg_path.is_file() || !eval_path.is_file() {
        return Ok(None);
    }
    let cfg: serde_json::Value = crate::config::load_json(&cfg_path)?;
    if cfg["obs"] != "state" || cfg.get("algo").is_none() {
        return Ok(None);
    }
    let evals = crate::metrics::read_jsonl(&eval_path)?
        .into_iter()
        .map(serde_json::from_value)
        .collect::<std::result::Result<Vec<StateEvalLine>, _>>()
        .with_context(|| format!("{}: unreadable evaluation lines", eval_path.display()))?;
    let card = &cfg["encoder_card"];
    let text = |v: &serde_json::Value| v.as_str().unwrap_or("?").to_string();
    let dataset = text(&cfg["dataset"]);
    Ok(Some(StateRun {
        dir: dir.to_path_buf(),
        algo: text(&cfg["algo"]),
        encoder: if !cfg["cotrain"].is_null() {
            "bpr-cotrain".into()
        } else if card.is_null() {
            "raw".into()
        } else if text(&card["dataset"]) != dataset {
            // An encoder pretrained on another dataset is another method, not one more seed.
            format!(
                "{}@{}",
                text(&card["objective"]),
                crate::checkpoint::dataset_folder(&text(&card["dataset"]))
            )
        } else {
            text(&card["objective"])
        },
        dataset,
        pretrain_steps: card["steps"].as_u64().unwrap_or(0),
        seed: cfg["agent"]["seed"].as_u64().unwrap_or(0),
        evals,
    }))
}

/// Every state run under `root` (any depth), sorted by folder.
pub fn collect_runs(root: &Path) -> Result<Vec<StateRun>> {
    let mut runs = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        if let Some(run) = read_run(&dir)? {
            runs.push(run);
            continue;
        }
        let entries =
            std::fs::read_dir(&dir).with_context(|| format!("{}: cannot list", dir.display()))?;
        for e in entries.flatten() {
            if e.path().is_dir() && !e.file_name().to_string_lossy().starts_with("checkpoint") {
                stack.push(e.path());
            }
        }
    }
    runs.sort_by(|a, b| a.dir.cmp(&b.dir));
    Ok(runs)
}
