//! The D4RL half's report (`vbpr report --obs state DIR`): the BPR paper's Figure-1 layout — per
//! dataset and backbone, D4RL normalised score against gradient updates, the baseline on raw
//! state light, the backbone on the frozen BPR encoder dark and shifted by its pretraining
//! updates, a dotted line where pretraining ends, mean ± std over seeds — and a Table-2-style
//! summary. Its headline is what TD3+BC's paper and most D4RL papers since report: per run the
//! mean normalised score of its **last 10 evaluations**, then mean ± std and the IQM with its
//! 95% bootstrap CI over seeds; the last evaluation alone stays as a column of its own (one
//! evaluation swings far on hopper: 38–91 between consecutive ones for raw TD3+BC).

use super::plot::{line_chart, line_charts, Curve, LineChart};
use super::state_runs::{collect_runs, StateRun, LAST_EVALS};
use crate::stats::{bootstrap, mean_std, Estimate, Statistic};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One row of the summary table.
#[derive(Clone, Debug, Serialize)]
pub struct StateRow {
    pub dataset: String,
    pub algo: String,
    pub encoder: String,
    pub seeds: usize,
    pub agent_updates: u64,
    pub pretrain_updates: u64,
    pub final_mean: f64,
    pub final_std: f64,
    pub final_iqm: Estimate,
    /// Per run, the mean score of its last [`LAST_EVALS`] evaluations (at or before
    /// `agent_updates`); over seeds, their mean ± std and IQM.
    pub last10_mean: f64,
    pub last10_std: f64,
    pub last10_iqm: Estimate,
    /// The evaluations each run's mean covers: 10, or fewer where a run has fewer.
    pub last10_evals: usize,
    /// Episodes per evaluation (the fewest of the row's runs).
    pub eval_episodes: usize,
}

/// What the runs of one row share: dataset, algo, encoder and the encoder's pretraining
/// updates (encoders pretrained for different budgets are different methods).
type GroupKey = (String, String, String, u64);

/// Runs grouped by [`GroupKey`].
fn groups(runs: &[StateRun]) -> BTreeMap<GroupKey, Vec<&StateRun>> {
    let mut g: BTreeMap<_, Vec<&StateRun>> = BTreeMap::new();
    for r in runs.iter().filter(|r| !r.evals.is_empty()) {
        g.entry((
            r.dataset.clone(),
            r.algo.clone(),
            r.encoder.clone(),
            r.pretrain_steps,
        ))
        .or_default()
        .push(r);
    }
    g
}

/// The last evaluation step every run of a group reached: a seed that trained longer is
/// compared at the same step.
fn common_step(rs: &[&StateRun]) -> u64 {
    rs.iter()
        .map(|r| r.evals.last().map_or(0, |e| e.step))
        .min()
        .unwrap_or(0)
}

/// The group's common step and each run's score there (its last evaluation at or before it).
fn finals_at_common_step(rs: &[&StateRun]) -> (u64, Vec<f64>) {
    let common = common_step(rs);
    let scores = rs
        .iter()
        .filter_map(|r| score_at(r, common))
        .map(|(_, score)| score)
        .collect();
    (common, scores)
}

/// The score of the last evaluation at or before `step`, with its step.
fn score_at(r: &StateRun, step: u64) -> Option<(u64, f64)> {
    r.evals
        .iter()
        .rev()
        .find(|e| e.step <= step)
        .map(|e| (e.step, e.normalized_score))
}

/// A run's last `LAST_EVALS` scores at or before `step` (fewer where it has fewer).
fn last_evals(r: &StateRun, step: u64) -> Vec<f64> {
    let upto: Vec<f64> = r
        .evals
        .iter()
        .filter(|e| e.step <= step)
        .map(|e| e.normalized_score)
        .collect();
    upto[upto.len().saturating_sub(LAST_EVALS)..].to_vec()
}

/// Mean of a run's last evaluations; unlike `stats::mean`, 0 (not NaN) for a run with no
/// evaluation at or before the row's step, as the report has always written it.
fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Each run's mean score over its last `LAST_EVALS` evaluations at or before `step`, and the
/// fewest evaluations any run's mean covers.
fn last_evals_means(rs: &[&StateRun], step: u64) -> (Vec<f64>, usize) {
    let lasts: Vec<Vec<f64>> = rs.iter().map(|r| last_evals(r, step)).collect();
    let covered = lasts.iter().map(Vec::len).fold(LAST_EVALS, usize::min);
    (lasts.iter().map(|l| mean(l)).collect(), covered)
}

pub fn rows(runs: &[StateRun]) -> Vec<StateRow> {
    groups(runs)
        .into_iter()
        .map(|((dataset, algo, encoder, pretrain_updates), rs)| {
            let (agent_updates, finals) = finals_at_common_step(&rs);
            let (m, s) = mean_std(&finals);
            let (last10, last10_evals) = last_evals_means(&rs, agent_updates);
            let (m10, s10) = mean_std(&last10);
            let eval_episodes = rs
                .iter()
                .flat_map(|r| r.evals.iter().map(|e| e.returns.len()))
                .min()
                .unwrap_or(0);
            StateRow {
                dataset,
                algo,
                encoder,
                seeds: finals.len(),
                agent_updates,
                pretrain_updates,
                final_mean: m,
                final_std: s,
                final_iqm: bootstrap(&finals, Statistic::Iqm, 5000, 0),
                last10_mean: m10,
                last10_std: s10,
                last10_iqm: bootstrap(&last10, Statistic::Iqm, 5000, 0),
                last10_evals,
                eval_episodes,
            }
        })
        .collect()
}

/// One run of a row, for the per-seed table: how early it got there, where it ended, and how
/// far its last evaluations spread (a dip inside them shows as a low minimum).
#[derive(Clone, Debug, Serialize)]
pub struct SeedRow {
    pub dataset: String,
    pub algo: String,
    pub encoder: String,
    pub seed: u64,
    pub dir: String,
    /// The row's common step (every seed compared there, as in [`StateRow`]).
    pub agent_updates: u64,
    /// The run's first evaluation (how fast it starts), then its score at its last evaluation
    /// at or before ¼ and ½ of `agent_updates`.
    pub first_eval: Option<(u64, f64)>,
    pub at_quarter: Option<(u64, f64)>,
    pub at_half: Option<(u64, f64)>,
    pub last10_mean: f64,
    pub last10_min: f64,
    pub last10_max: f64,
    pub last_eval: f64,
}

/// Every run of every row, seed by seed, at the row's common step (`dir` relative to `root`).
pub fn seed_rows(runs: &[StateRun], root: &Path) -> Vec<SeedRow> {
    let mut out = Vec::new();
    for ((dataset, algo, encoder, _), mut rs) in groups(runs) {
        let common = common_step(&rs);
        rs.sort_by_key(|r| r.seed);
        for r in rs {
            let last = last_evals(r, common);
            out.push(SeedRow {
                dataset: dataset.clone(),
                algo: algo.clone(),
                encoder: encoder.clone(),
                seed: r.seed,
                dir: r
                    .dir
                    .strip_prefix(root)
                    .unwrap_or(&r.dir)
                    .display()
                    .to_string(),
                agent_updates: common,
                first_eval: r.evals.first().map(|e| (e.step, e.normalized_score)),
                at_quarter: score_at(r, common / 4),
                at_half: score_at(r, common / 2),
                last10_mean: mean(&last),
                last10_min: last.iter().cloned().fold(f64::INFINITY, f64::min),
                last10_max: last.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
                last_eval: last.last().copied().unwrap_or(f64::NAN),
            });
        }
    }
    out
}

/// The per-seed table as Markdown.
pub fn seeds_markdown(seeds: &[SeedRow]) -> String {
    let cell =
        |v: Option<(u64, f64)>| v.map_or("–".to_string(), |(s, x)| format!("{x:.1} ({s})"));
    let mut s = format!(
        "\n## Per seed\n\n\
         Each run at its row's `agent updates`: its first evaluation, its score at ¼ and ½ of them (the \
         evaluation step in brackets), the mean of its last {LAST_EVALS} evaluations with their minimum and \
         maximum, and its last evaluation (`per-seed.csv` holds the same).\n\n\
         | dataset | algo | state | seed | first eval | at ¼ | at ½ | last-10 mean | last-10 min–max | last eval |\n\
         |---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in seeds {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.1}–{:.1} | {:.1} |\n",
            r.dataset,
            r.algo,
            r.encoder,
            r.seed,
            cell(r.first_eval),
            cell(r.at_quarter),
            cell(r.at_half),
            r.last10_mean,
            r.last10_min,
            r.last10_max,
            r.last_eval
        );
    }
    s
}

/// The per-seed table as CSV, for scripts.
fn seeds_csv(seeds: &[SeedRow]) -> String {
    let cell = |v: Option<(u64, f64)>| v.map_or(",".to_string(), |(s, x)| format!("{s},{x}"));
    let mut s =
        "dataset,algo,state,seed,run,agent_updates,first_step,first_eval,quarter_step,at_quarter,\
         half_step,at_half,last10_mean,last10_min,last10_max,last_eval\n"
            .to_string();
    for r in seeds {
        s += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.dataset,
            r.algo,
            r.encoder,
            r.seed,
            r.dir,
            r.agent_updates,
            cell(r.first_eval),
            cell(r.at_quarter),
            cell(r.at_half),
            r.last10_mean,
            r.last10_min,
            r.last10_max,
            r.last_eval
        );
    }
    s
}

/// Mean ± std over seeds at every evaluation step all of them reached, x shifted by `offset`.
fn curve_points(rs: &[&StateRun], offset: u64) -> Vec<(f64, f64, f64)> {
    let mut by_step: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for r in rs {
        for e in &r.evals {
            by_step.entry(e.step).or_default().push(e.normalized_score);
        }
    }
    by_step
        .into_iter()
        .filter(|(_, v)| v.len() == rs.len())
        .map(|(step, v)| {
            let (m, s) = mean_std(&v);
            ((step + offset) as f64, m, s)
        })
        .collect()
}

/// Light and dark shades of one hue per backbone: the baseline light, BPR dark (Figure 1).
type Rgb = (u8, u8, u8);
const SHADES: [(Rgb, Rgb); 3] = [
    ((158, 202, 225), (8, 81, 156)),
    ((253, 174, 107), (166, 54, 3)),
    ((161, 217, 155), (0, 109, 44)),
];

/// The backbone's hue, the same in every panel: TD3+BC blue, CQL orange, EDAC green (others
/// cycle through them).
fn shades(algo: &str) -> (Rgb, Rgb) {
    let k = match algo {
        "td3bc" => 0,
        "cql" => 1,
        "edac" => 2,
        other => other.bytes().map(usize::from).sum::<usize>(),
    };
    SHADES[k % SHADES.len()]
}

/// Figure 1: one PNG per (dataset, algo) in `dir` and, for a backbone run on several datasets,
/// the paper's layout — one panel per dataset side by side, `figure1-<algo>.png`, listed first;
/// returns (title, path).
pub fn figures(runs: &[StateRun], dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let g = groups(runs);
    type Series<'a> = Vec<(String, Vec<&'a StateRun>)>;
    let mut panels: BTreeMap<(String, String), Series> = BTreeMap::new();
    for ((dataset, algo, encoder, _), rs) in g {
        panels
            .entry((dataset, algo))
            .or_default()
            .push((encoder, rs));
    }
    let mut by_algo: BTreeMap<String, Vec<LineChart>> = BTreeMap::new();
    let mut out = Vec::new();
    for ((dataset, algo), mut series) in panels {
        // The baseline first (light), then the encoders (dark).
        series.sort_by_key(|(e, _)| (e != "raw", e.clone()));
        let (light, dark) = shades(&algo);
        let mut curves = Vec::new();
        let mut vlines = Vec::new();
        for (encoder, rs) in &series {
            let offset = rs[0].pretrain_steps;
            let label = if encoder == "raw" {
                format!("{algo} (raw state)")
            } else if series.iter().filter(|(e, _)| e == encoder).count() > 1 {
                format!("{encoder}+{algo} ({offset} pretraining updates)")
            } else {
                format!("{encoder}+{algo}")
            };
            let mut c = Curve::mean_std(
                format!("{label}, {} seed(s)", rs.len()),
                &curve_points(rs, offset),
            );
            // Co-training between the two: the same hue, half way.
            let mid = |(r1, g1, b1): Rgb, (r2, g2, b2): Rgb| {
                (
                    ((r1 as u16 + r2 as u16) / 2) as u8,
                    ((g1 as u16 + g2 as u16) / 2) as u8,
                    ((b1 as u16 + b2 as u16) / 2) as u8,
                )
            };
            // The BPR paper's baselines on state in hues of their own, whatever the backbone.
            c.color = Some(match encoder.as_str() {
                "raw" => light,
                "bpr-cotrain" => mid(light, dark),
                "inverse" => (117, 107, 177),
                "homer" => (82, 82, 82),
                // The untrained control: grey, apart from every trained encoder.
                "random" => (150, 150, 150),
                _ => dark,
            });
            if offset > 0 && !vlines.contains(&(offset as f64)) {
                vlines.push(offset as f64);
            }
            curves.push(c);
        }
        let title = format!("{dataset} · {algo}");
        let path = dir.join(format!("{dataset}-{algo}.png"));
        let chart = LineChart {
            title: title.clone(),
            x_label: "gradient updates (pretraining, then agent)".into(),
            y_label: "D4RL normalised score".into(),
            curves,
            vlines,
        };
        line_chart(&path, &chart)?;
        out.push((title, path));
        by_algo.entry(algo).or_default().push(LineChart {
            title: dataset,
            ..chart
        });
    }
    let mut combined = Vec::new();
    for (algo, charts) in by_algo.into_iter().filter(|(_, c)| c.len() > 1) {
        let path = dir.join(format!("figure1-{algo}.png"));
        line_charts(&path, &charts)?;
        combined.push((
            format!("Figure 1 · {algo} on {} datasets", charts.len()),
            path,
        ));
    }
    combined.extend(out);
    Ok(combined)
}

/// The summary as Markdown, with the figures embedded (paths relative to `root`).
pub fn markdown(rows: &[StateRow], figures: &[(String, PathBuf)], root: &Path) -> String {
    let episodes = rows.iter().map(|r| r.eval_episodes).min().unwrap_or(0);
    let mut s = format!(
        "# D4RL half: normalised scores\n\n\
         D4RL normalised scores of the deterministic policy ({episodes} episodes per evaluation), \
         compared at the last step every seed of the row reached (`agent updates`). **last-10 \
         mean**: per run, the mean over its last {LAST_EVALS} evaluations (fewer where `evals` \
         says so), then mean ± std over seeds (ddof 0) and the IQM over seeds with its 95% \
         percentile-bootstrap CI (5000 resamples); **last eval**: the last evaluation alone, mean \
         ± std over seeds.\n\n\
         | dataset | algo | state | seeds | agent updates | pretraining | last-10 mean | IQM [95% CI] | evals | last eval |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {:.1} ± {:.1} | {:.1} [{:.1}, {:.1}] | {} | {:.1} ± {:.1} |\n",
            r.dataset,
            r.algo,
            if r.encoder == "raw" {
                "raw".to_string()
            } else {
                format!("{} encoder", r.encoder)
            },
            r.seeds,
            r.agent_updates,
            r.pretrain_updates,
            r.last10_mean,
            r.last10_std,
            r.last10_iqm.value,
            r.last10_iqm.lo,
            r.last10_iqm.hi,
            r.last10_evals,
            r.final_mean,
            r.final_std,
        );
    }
    for (title, path) in figures {
        let rel = path.strip_prefix(root).unwrap_or(path);
        s += &format!("\n![{title}]({})\n", rel.display());
    }
    s
}

/// `vbpr report --obs state DIR`: report.md (the summary, the figures, the convergence
/// statistics and comparisons, the per-seed table), report.json (the summary rows),
/// convergence.csv / convergence.json, per-seed.csv and figures/ in DIR.
pub fn report(root: &Path) -> Result<String> {
    let runs = collect_runs(root)?;
    if runs.is_empty() {
        bail!(
            "{}: no `vbpr train --obs state` runs under it",
            root.display()
        );
    }
    let rows = rows(&runs);
    let figs = figures(&runs, &root.join("figures"))?;
    let seeds = seed_rows(&runs, root);
    let convergence = super::convergence::run_statistics(&runs);
    let comparisons = super::convergence::comparisons(&convergence);
    let md = markdown(&rows, &figs, root)
        + &super::convergence::markdown(&convergence, &comparisons)
        + &seeds_markdown(&seeds);
    crate::metrics::write_atomic(&root.join("report.md"), md.as_bytes())?;
    crate::metrics::write_atomic(
        &root.join("convergence.csv"),
        super::convergence::csv(&convergence).as_bytes(),
    )?;
    let numbers = serde_json::json!({ "runs": convergence, "comparisons": comparisons });
    crate::metrics::write_atomic(
        &root.join("convergence.json"),
        (serde_json::to_string_pretty(&numbers)? + "\n").as_bytes(),
    )?;
    crate::metrics::write_atomic(&root.join("per-seed.csv"), seeds_csv(&seeds).as_bytes())?;
    crate::metrics::write_atomic(
        &root.join("report.json"),
        (serde_json::to_string_pretty(&rows)? + "\n").as_bytes(),
    )?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::state_runs::read_run;
    use crate::train::state::StateEvalLine;

    fn run(dataset: &str, algo: &str, encoder: &str, seed: u64) -> StateRun {
        StateRun {
            dir: PathBuf::from(format!("{dataset}/{algo}-{encoder}-{seed}")),
            dataset: dataset.into(),
            algo: algo.into(),
            encoder: encoder.into(),
            pretrain_steps: if encoder == "raw" { 0 } else { 100 },
            seed,
            evals: (1..=3)
                .map(|k| StateEvalLine {
                    step: 50 * k,
                    env: "Hopper-v5".into(),
                    returns: vec![k as f64],
                    lengths: vec![1000],
                    return_mean: k as f64,
                    normalized_scores: vec![10.0 * k as f64 + seed as f64],
                    normalized_score: 10.0 * k as f64 + seed as f64,
                    wall_s: 1.0,
                })
                .collect(),
        }
    }

    /// Seeds that trained for different lengths are compared at the step all reached, and
    /// encoders pretrained for different budgets (or on another dataset) are rows of their own.
    #[test]
    fn a_row_compares_its_seeds_at_one_step_and_keeps_encoders_apart() {
        let mut short = run("d", "td3bc", "raw", 1);
        short.evals.truncate(2);
        let mut longer_pretraining = run("d", "td3bc", "bpr", 0);
        longer_pretraining.pretrain_steps = 200;
        let runs = vec![
            run("d", "td3bc", "raw", 0),
            short,
            run("d", "td3bc", "bpr", 0),
            longer_pretraining,
        ];
        let rows = rows(&runs);
        assert_eq!(rows.len(), 3);
        let raw = rows.iter().find(|r| r.encoder == "raw").unwrap();
        // Seed 0 at step 100 scores 20, seed 1 (its last evaluation) 21.
        assert_eq!(
            (raw.seeds, raw.agent_updates, raw.final_mean),
            (2, 100, 20.5)
        );
        let budgets: Vec<u64> = rows
            .iter()
            .filter(|r| r.encoder == "bpr")
            .map(|r| r.pretrain_updates)
            .collect();
        assert_eq!(budgets, [100, 200]);

        let dir = std::env::temp_dir().join(format!("vbpr-state-run-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = serde_json::json!({"obs": "state", "algo": "td3bc", "dataset": "hopper-medium-v5",
            "encoder_card": {"objective": "bpr", "dataset": "hopper-expert-v5", "steps": 5},
            "agent": {"seed": 0}});
        std::fs::write(dir.join("config.json"), cfg.to_string()).unwrap();
        let line = serde_json::to_string(&runs[0].evals[0]).unwrap();
        std::fs::write(dir.join("eval.jsonl"), line + "\n").unwrap();
        let r = read_run(&dir).unwrap().unwrap();
        assert_eq!(r.encoder, "bpr@hopper-expert-v5");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// The headline by hand: two seeds with 12 evaluations each, scores 1..12 and 2·(1..12);
    /// the last 10 are 3..12 (mean 7.5) and 6..24 (mean 15), so over seeds 11.25 ± 3.75; the
    /// last evaluation alone 12 and 24. A run with 3 evaluations averages those 3.
    #[test]
    fn the_headline_is_the_mean_of_the_last_ten_evaluations_then_over_seeds() {
        let mut runs = vec![run("d", "td3bc", "raw", 0), run("d", "td3bc", "raw", 1)];
        for (k, r) in runs.iter_mut().enumerate() {
            r.evals = (1..=12)
                .map(|i| StateEvalLine {
                    step: 10 * i,
                    normalized_score: (k as f64 + 1.0) * i as f64,
                    returns: vec![0.0; 4],
                    ..r.evals[0].clone()
                })
                .collect();
        }
        let row = &rows(&runs)[0];
        assert_eq!((row.last10_mean, row.last10_std), (11.25, 3.75));
        assert_eq!(row.last10_evals, 10);
        assert_eq!((row.final_mean, row.final_std), (18.0, 6.0));
        assert_eq!(row.eval_episodes, 4);
        let md = markdown(&rows(&runs), &[], Path::new("."));
        assert!(md.contains("| last-10 mean |"), "{md}");
        assert!(
            md.contains("| 11.2 ± 3.8 |") && md.contains("| 18.0 ± 6.0 |"),
            "{md}"
        );
        assert!(md.contains("(4 episodes per evaluation)"), "{md}");
        // The IQM is of the per-seed last-10 means: four seeds scaled 1, 2, 3 and 10 give
        // 7.5, 15, 22.5 and 75 — mean 30, IQM (the middle two) 18.75, inside its CI.
        let mut four: Vec<StateRun> = (0..4).map(|k| run("d", "td3bc", "raw", k)).collect();
        for (r, scale) in four.iter_mut().zip([1.0, 2.0, 3.0, 10.0]) {
            r.evals = (1..=12)
                .map(|i| StateEvalLine {
                    step: 10 * i,
                    normalized_score: scale * i as f64,
                    ..r.evals[0].clone()
                })
                .collect();
        }
        let row = &rows(&four)[0];
        assert_eq!((row.seeds, row.last10_mean), (4, 30.0));
        assert_eq!(row.last10_iqm.value, 18.75);
        assert!(
            row.last10_iqm.lo <= 18.75 && 18.75 <= row.last10_iqm.hi,
            "{:?}",
            row.last10_iqm
        );
        // Three evaluations (10, 20, 30 after the seeds are cut to step 30): their mean.
        let short = vec![run("d", "td3bc", "raw", 0)];
        let row = &rows(&short)[0];
        assert_eq!((row.last10_mean, row.last10_evals), (20.0, 3));
    }

    /// The per-seed table by hand: seed 0 scores 1..12 at steps 10..120, seed 1 the same but 0
    /// at step 100 (a dip) and stops at 110, so the row is compared at 110: ¼ of it is step 27
    /// → the evaluation at 20, ½ is 55 → 50; seed 0's last 10 up to 110 are 2..11 (mean 6.5,
    /// 2–11), seed 1's 2..9, 0, 11 (mean 5.5, 0–11).
    #[test]
    fn the_per_seed_table_shows_each_run_at_the_rows_step() {
        let mut runs = vec![run("d", "td3bc", "raw", 1), run("d", "td3bc", "raw", 0)];
        for r in runs.iter_mut() {
            let seed = r.seed;
            r.evals = (1..=12)
                .filter(|i| seed == 0 || *i <= 11)
                .map(|i| StateEvalLine {
                    step: 10 * i,
                    normalized_score: if seed == 1 && i == 10 { 0.0 } else { i as f64 },
                    ..r.evals[0].clone()
                })
                .collect();
        }
        let seeds = seed_rows(&runs, Path::new("d"));
        assert_eq!(seeds.iter().map(|r| r.seed).collect::<Vec<_>>(), [0, 1]);
        let (s0, s1) = (&seeds[0], &seeds[1]);
        assert_eq!(s0.agent_updates, 110);
        assert_eq!(
            (s0.at_quarter, s0.at_half),
            (Some((20, 2.0)), Some((50, 5.0)))
        );
        assert_eq!(
            (s0.last10_mean, s0.last10_min, s0.last10_max),
            (6.5, 2.0, 11.0)
        );
        assert_eq!(
            (s1.last10_mean, s1.last10_min, s1.last10_max),
            (5.5, 0.0, 11.0)
        );
        assert_eq!((s0.last_eval, s1.last_eval), (11.0, 11.0));
        assert_eq!(s0.dir, "td3bc-raw-0");
        assert_eq!(s1.first_eval, Some((10, 1.0)));
        let md = seeds_markdown(&seeds);
        assert!(
            md.contains(
                "| d | td3bc | raw | 1 | 1.0 (10) | 2.0 (20) | 5.0 (50) | 5.5 | 0.0–11.0 | 11.0 |"
            ),
            "{md}"
        );
        let csv = seeds_csv(&seeds);
        assert_eq!(csv.lines().count(), 3, "{csv}");
        let columns: Vec<usize> = csv.lines().map(|l| l.split(',').count()).collect();
        assert_eq!(columns, [16, 16, 16], "{csv}");
        assert!(
            csv.contains("\nd,td3bc,raw,0,td3bc-raw-0,110,10,1,20,2,50,5,6.5,2,11,11\n"),
            "{csv}"
        );
    }

    /// A backbone on two datasets gets the combined Figure 1 (listed first) besides one PNG
    /// per panel; a backbone on one dataset only its panel.
    #[test]
    fn a_backbone_on_several_datasets_gets_the_combined_figure() {
        let runs = vec![
            run("hopper-medium-expert-v5", "td3bc", "raw", 0),
            run("hopper-medium-expert-v5", "td3bc", "bpr", 0),
            run("walker2d-medium-expert-v5", "td3bc", "raw", 0),
            run("walker2d-medium-expert-v5", "td3bc", "bpr", 1),
            run("walker2d-medium-expert-v5", "cql", "raw", 0),
        ];
        let dir = std::env::temp_dir().join(format!("vbpr-fig1-{}", std::process::id()));
        let figs = figures(&runs, &dir).unwrap();
        let names: Vec<String> = figs
            .iter()
            .map(|(_, p)| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "figure1-td3bc.png",
                "hopper-medium-expert-v5-td3bc.png",
                "walker2d-medium-expert-v5-cql.png",
                "walker2d-medium-expert-v5-td3bc.png",
            ]
        );
        assert!(figs.iter().all(|(_, p)| p.is_file()));
        // One hue per backbone, whichever panel it is drawn in.
        assert_eq!(shades("td3bc"), SHADES[0]);
        assert_ne!(shades("td3bc"), shades("cql"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
