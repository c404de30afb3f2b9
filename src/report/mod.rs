//! Paper-style reporting, reading what runs and sweeps wrote as types: the distraction table
//! with aggregate statistics (`table`, over a sweep's listing), learning-curve plots, the D4RL
//! half's Figure 1 (`state`) with its convergence statistics (`convergence`) and the objectives'
//! wall-clock figure (`speed`).

pub mod convergence;
pub mod plot;
pub mod run_plot;
pub mod speed;
pub mod state;
pub mod state_runs;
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

/// What the reports read of a finished agent run's `summary.json` (written by
/// `train::TrainSummary`; other keys are ignored).
#[derive(Clone, Debug, Default, PartialEq, serde::Deserialize)]
pub struct TrainTimes {
    /// Seconds in gradient updates and in evaluation (the last invocation's).
    #[serde(default)]
    pub train_s: Option<f64>,
    #[serde(default)]
    pub eval_s: Option<f64>,
}

/// What the reports read of a finished pretraining run's `summary.json` (written by
/// `train::PretrainSummary`).
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
pub struct PretrainTimes {
    pub steps: u64,
    pub seconds: f64,
}

/// `dir/summary.json` as `T`: None when the run has not finished (no file), a one-line error
/// naming the file when it is not a summary.
pub fn read_summary<T: serde::de::DeserializeOwned>(
    dir: &std::path::Path,
) -> anyhow::Result<Option<T>> {
    use anyhow::Context;
    let path = dir.join("summary.json");
    if !path.is_file() {
        return Ok(None);
    }
    let v = crate::config::load_json::<serde_json::Value>(&path)?;
    serde_json::from_value(v).map(Some).with_context(|| {
        format!(
            "{}: not a run summary ({})",
            path.display(),
            std::any::type_name::<T>()
                .rsplit("::")
                .next()
                .unwrap_or("summary")
        )
    })
}

#[cfg(test)]
mod summary_tests {
    use super::*;

    /// A summary reads typed (unknown keys ignored), a missing one is "not finished", and a
    /// summary lacking what a pretraining summary must hold is an error naming its file.
    #[test]
    fn summaries_read_typed_or_fail_naming_the_file() {
        let dir = std::env::temp_dir().join(format!("vbpr-summary-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(read_summary::<TrainTimes>(&dir).unwrap(), None);
        std::fs::write(
            dir.join("summary.json"),
            r#"{"train_s": 12.5, "updates": 40, "last_eval": []}"#,
        )
        .unwrap();
        let t: TrainTimes = read_summary(&dir).unwrap().unwrap();
        assert_eq!((t.train_s, t.eval_s), (Some(12.5), None));
        let err = read_summary::<PretrainTimes>(&dir).unwrap_err();
        assert!(format!("{err:#}").contains("summary.json"), "{err:#}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
