//! The BPR paper's Figure 4 (right): wall-clock hours of 100k pretraining updates per objective,
//! from measured ms per update (`vbpr bench --objectives`), one bar group per batch size and
//! device. The bench hands over plain timings; this file only draws them.

use super::plot::{bar_chart, BarChart};
use crate::objective::Objective;
use anyhow::{bail, Result};
use std::path::Path;

/// One objective's measured update time at one batch size on one device.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectiveTiming {
    pub objective: Objective,
    pub batch_size: usize,
    pub device: String,
    pub ms_per_update: f64,
}

impl ObjectiveTiming {
    fn group(&self) -> String {
        format!("batch {} · {}", self.batch_size, self.device)
    }
}

/// Draw the timings as hours per 100k updates, the objectives in the order they come.
pub fn objectives_figure(timings: &[ObjectiveTiming], path: &Path) -> Result<()> {
    if timings.is_empty() {
        bail!("{}: no pretraining benches to draw", path.display());
    }
    let (mut groups, mut objectives): (Vec<String>, Vec<Objective>) = (Vec::new(), Vec::new());
    for t in timings {
        if !groups.contains(&t.group()) {
            groups.push(t.group());
        }
        if !objectives.contains(&t.objective) {
            objectives.push(t.objective);
        }
    }
    let series = objectives
        .iter()
        .map(|&o| {
            let vals: Vec<Option<(f64, f64)>> = groups
                .iter()
                .map(|g| {
                    timings
                        .iter()
                        .find(|t| t.objective == o && t.group() == *g)
                        .map(|t| (t.ms_per_update * 1e5 / 3.6e6, 0.0))
                })
                .collect();
            (o.name().to_string(), vals)
        })
        .collect();
    bar_chart(
        path,
        &BarChart {
            title: "Wall-clock of 100k pretraining updates per objective (measured ms × 100k)"
                .into(),
            y_label: "hours".into(),
            groups,
            series,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stored bench JSONL (objective lines among load/env ones) reads back as the objectives'
    /// timings in order and draws; no objective line is an error naming the figure.
    #[test]
    fn stored_bench_lines_redraw_the_figure() {
        let dir = std::env::temp_dir().join(format!("vbpr-speed-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let jsonl = dir.join("bench.jsonl");
        let line = |bench: &str, b: usize, ms: f64| {
            format!(
                r#"{{"bench":"{bench}","impl":"vbpr","device":"cpu","batch_size":{b},"ms_per_update":{ms},"updates_per_s":1.0}}"#
            )
        };
        let text = [
            line("bpr", 32, 100.0),
            r#"{"load_rows_per_s": 5.0}"#.to_string(),
            line("pretrain_sgi", 32, 250.0),
            line("drqbc_cached", 32, 10.0),
        ]
        .join("\n");
        std::fs::write(&jsonl, text).unwrap();
        let t = crate::bench::read_objective_timings(&jsonl).unwrap();
        let got: Vec<(Objective, f64)> = t.iter().map(|t| (t.objective, t.ms_per_update)).collect();
        assert_eq!(got, [(Objective::Bpr, 100.0), (Objective::Sgi, 250.0)]);
        let png = dir.join("fig.png");
        objectives_figure(&t, &png).unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        let err = objectives_figure(&[], &png).unwrap_err().to_string();
        assert!(
            err.contains("fig.png") && err.contains("no pretraining benches"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
