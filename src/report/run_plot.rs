//! `vbpr plot RUN_DIR`: the figures of one run from its own files — a `vbpr pretrain` run
//! (loss, ζ/srank), a `vbpr train` run (losses, Q, λ, ζ/srank, and evaluation returns per
//! distraction) or a `vbpr behaviour train` run (train and eval returns) — written to
//! RUN_DIR/plots/.

use super::plot::{line_chart, line_charts, Curve, LineChart};
use super::table::Figure;
use crate::metrics::read_jsonl;
use crate::stats::mean_std;
use anyhow::{bail, Result};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// (x, y) of every line that has both keys as numbers.
fn xy(lines: &[Value], x: &str, y: &str) -> Vec<(f64, f64)> {
    lines
        .iter()
        .filter_map(|l| Some((l[x].as_f64()?, l[y].as_f64()?)))
        .collect()
}

fn name_of(dir: &Path) -> String {
    let config: Option<Value> = std::fs::read_to_string(dir.join("config.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let dataset = config
        .as_ref()
        .and_then(|c| c["dataset"]["name"].as_str().map(str::to_string));
    let run = dir
        .file_name()
        .map_or("run".into(), |n| n.to_string_lossy().to_string());
    match dataset {
        Some(d) => format!("{d} · {run}"),
        None => run,
    }
}

fn chart(title: String, x: &str, y: &str, curves: Vec<Curve>) -> LineChart {
    LineChart {
        title,
        x_label: x.into(),
        y_label: y.into(),
        curves,
        vlines: Vec::new(),
    }
}

/// Curves of the keys present (each a line of `x` against the key).
fn curves(lines: &[Value], x: &str, keys: &[&str]) -> Vec<Curve> {
    keys.iter()
        .map(|k| Curve::line(*k, &xy(lines, x, k)))
        .filter(|c| !c.points.is_empty())
        .collect()
}

/// Evaluation returns per distraction: mean ± std over the episodes at each update.
fn eval_curves(lines: &[Value], x: &str) -> Vec<Curve> {
    let mut by: BTreeMap<String, BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    for l in lines {
        if let (Some(d), Some(u), Some(r)) = (
            l["distraction"].as_str(),
            l[x].as_u64(),
            l["return"].as_f64(),
        ) {
            by.entry(d.into())
                .or_default()
                .entry(u)
                .or_default()
                .push(r);
        }
    }
    by.into_iter()
        .map(|(d, at)| {
            let pts: Vec<(f64, f64, f64)> = at
                .into_iter()
                .map(|(u, r)| {
                    let (m, s) = mean_std(&r);
                    (u as f64, m, s)
                })
                .collect();
            Curve::mean_std(d, &pts)
        })
        .collect()
}

pub fn plot_run(dir: &Path) -> Result<Vec<Figure>> {
    let out = dir.join("plots");
    let name = name_of(dir);
    let mut figures = Vec::new();
    let metrics_path = dir.join("metrics.jsonl");
    let returns_path = dir.join("returns.jsonl");
    if metrics_path.is_file() {
        let lines = read_jsonl(&metrics_path)?;
        let first = lines.first().cloned().unwrap_or(Value::Null);
        let (x, x_label) = if first.get("update").is_some() {
            ("update", "agent updates")
        } else if first.get("step").is_some() && returns_path.is_file() {
            // A behaviour run (SAC) logs its losses by environment step.
            ("step", "agent steps")
        } else if first.get("step").is_some() {
            ("step", "pretraining updates")
        } else {
            bail!(
                "{}: neither a pretrain nor a train run's metrics (no step or update key)",
                metrics_path.display()
            );
        };
        let mut charts = Vec::new();
        let losses = curves(&lines, x, &["loss", "actor_loss", "critic_loss"]);
        if !losses.is_empty() {
            charts.push(chart(format!("{name}: losses"), x_label, "loss", losses));
        }
        let q = curves(&lines, x, &["q_mean", "lambda"]);
        if !q.is_empty() {
            charts.push(chart(format!("{name}: Q and λ"), x_label, "value", q));
        }
        let rank = curves(&lines, x, &["zeta", "srank"]);
        if !rank.is_empty() {
            charts.push(chart(
                format!("{name}: effective dimension"),
                x_label,
                "dimensions (ζ: paper's, srank: Kumar et al.)",
                rank,
            ));
        }
        let path = out.join("training.png");
        line_charts(&path, &charts)?;
        figures.push(Figure {
            title: format!("{name}: training curves"),
            path,
        });
        let eval_path = dir.join("eval.jsonl");
        if eval_path.is_file() {
            let evals = eval_curves(&read_jsonl(&eval_path)?, "update");
            if !evals.is_empty() {
                let title = format!("{name}: evaluation return, mean ± std over episodes");
                let path = out.join("eval.png");
                line_chart(&path, &chart(title.clone(), x_label, "return", evals))?;
                figures.push(Figure { title, path });
            }
        }
    }
    if returns_path.is_file() {
        let lines = read_jsonl(&returns_path)?;
        let x = if lines.first().is_some_and(|l| l.get("iteration").is_some()) {
            "iteration"
        } else {
            "agent_steps"
        };
        let title = format!("{name}: behaviour returns");
        let path = out.join("returns.png");
        line_chart(
            &path,
            &chart(
                title.clone(),
                x,
                "episode return",
                curves(
                    &lines,
                    x,
                    &["eval_return", "train_return_mean", "train_return"],
                ),
            ),
        )?;
        figures.push(Figure { title, path });
    }
    if figures.is_empty() {
        bail!(
            "{}: not a run directory (no metrics.jsonl or returns.jsonl)",
            dir.display()
        );
    }
    Ok(figures)
}
