//! Paper-style reporting: aggregate statistics with bootstrap confidence intervals, the
//! distraction table, learning-curve plots, the sweep that produces the runs, the D4RL half's
//! Figure 1 (`state`) and the objectives' wall-clock figure (`speed`).

pub mod plot;
pub mod speed;
pub mod run_plot;
pub mod state;
pub mod stats;
pub mod sweep;
pub mod table;

/// What the reports read of one line of a pixel run's `eval.jsonl` (written by
/// `eval::EpisodeResult`; other keys are ignored).
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
pub struct EvalEpisode {
    /// The agent update it was evaluated at (absent for `vbpr eval` of a fixed policy).
    #[serde(default)]
    pub update: Option<u64>,
    /// The eval mode's label: `none`, `train:easy`, …
    pub distraction: String,
    #[serde(rename = "return")]
    pub episode_return: f64,
}

/// Every episode of an `eval.jsonl`, or a one-line error naming the file and the line.
pub fn read_eval_episodes(path: &std::path::Path) -> anyhow::Result<Vec<EvalEpisode>> {
    use anyhow::Context;
    crate::metrics::read_jsonl(path)?
        .into_iter()
        .enumerate()
        .map(|(i, v)| {
            serde_json::from_value(v).with_context(|| {
                format!(
                    "{}: line {} is not an evaluation episode (distraction, return)",
                    path.display(),
                    i + 1
                )
            })
        })
        .collect()
}
