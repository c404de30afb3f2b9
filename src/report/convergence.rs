//! How fast each state run converges and whether one encoder beats another, by statistics
//! fixed before any result was read (so the report's words follow from numbers, not from a
//! look at the curves). Per run, on two axes — agent updates, and pretraining + agent updates
//! as the BPR paper's Figure 1 plots them:
//! - **final level**: the mean of the run's last 10 evaluations at or before the panel's
//!   common agent step S (the last step every run of the panel reached);
//! - **AUC**: the mean score under the curve. Agent axis: the trapezoid rule over the
//!   evaluations from the first to S, divided by that span. Paper's axis: over [0, X], where
//!   X is the smallest pretraining + S of the panel's rows (the total budget every row
//!   reached, so a pretrained row is compared with fewer agent updates), the score counted 0
//!   until the run's first evaluation (no policy has been evaluated before it) and linear
//!   between evaluations, divided by X;
//! - **T90**: the first evaluation at which the score reaches 90% of the run's own final level
//!   (agent updates; on the paper's axis plus its pretraining updates); none when the final
//!   level is not positive.
//!
//! Per panel (dataset × backbone) every encoder row is compared with the raw-state row, and
//! every pretrained one with the random-encoder control, seed by seed: the mean of the paired
//! differences (A − B) with a 95% percentile-bootstrap CI (5000 resamples of the seeds). A
//! difference is called when its CI excludes 0 and the exact paired sign-flip test gives
//! p ≤ 0.05. With 3 seeds the CI runs from about the smallest to the largest difference, so it
//! excludes 0 whenever every seed agrees in sign — one time in four by chance alone — and p
//! cannot go below 0.25: such a difference is reported as `not significant`.

use super::state_runs::{StateRun, LAST_EVALS};
use crate::stats::{bootstrap, Statistic};
use serde::Serialize;
use std::collections::BTreeMap;

/// One run's statistics.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RunConvergence {
    pub dataset: String,
    pub algo: String,
    pub encoder: String,
    pub pretrain_updates: u64,
    pub seed: u64,
    /// The panel's common agent step S and total budget X.
    pub agent_span: u64,
    pub total_span: u64,
    pub final_level: f64,
    pub auc_agent: f64,
    pub auc_total: f64,
    pub t90_agent: Option<u64>,
    pub t90_total: Option<u64>,
}

/// The statistics, in the order the tables show them: (name, higher is better).
pub const STATISTICS: [(&str, bool); 5] = [
    ("final level", true),
    ("AUC, agent axis", true),
    ("AUC, paper's axis", true),
    ("T90, agent axis", false),
    ("T90, paper's axis", false),
];

impl RunConvergence {
    /// The value of `STATISTICS[k]`.
    fn statistic(&self, k: usize) -> Option<f64> {
        match k {
            0 => Some(self.final_level),
            1 => Some(self.auc_agent),
            2 => Some(self.auc_total),
            3 => self.t90_agent.map(|t| t as f64),
            _ => self.t90_total.map(|t| t as f64),
        }
    }
}

/// The paired difference of one statistic between two rows of a panel.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Difference {
    pub statistic: &'static str,
    /// Seeds with the statistic in both rows.
    pub seeds: usize,
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    /// The exact paired sign-flip test's two-sided p: the share of the 2^n sign patterns of
    /// the differences whose mean is at least as far from 0 (3 seeds: never below 0.25).
    pub p: f64,
    /// `higher`/`lower` (or `faster`/`slower` for T90) when the CI excludes 0 and p ≤ 0.05;
    /// the same with `, not significant` when the CI excludes 0 but p > 0.05 (every seed
    /// agrees, too few of them); `not resolved` when the CI holds 0; `one seed` with no CI.
    pub verdict: String,
}

/// Row `a` against row `b` of one panel, statistic by statistic.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Comparison {
    pub dataset: String,
    pub algo: String,
    pub a: String,
    pub b: String,
    pub differences: Vec<Difference>,
}

/// A row of a panel: the encoder and its pretraining updates.
type RowKey = (String, u64);

/// (dataset, algo) → row → what its runs give (runs, or their statistics).
type Panels<T> = BTreeMap<(String, String), BTreeMap<RowKey, Vec<T>>>;

fn panels(runs: &[StateRun]) -> Panels<&StateRun> {
    let mut p: Panels<&StateRun> = BTreeMap::new();
    for r in runs.iter().filter(|r| !r.evals.is_empty()) {
        p.entry((r.dataset.clone(), r.algo.clone()))
            .or_default()
            .entry((r.encoder.clone(), r.pretrain_steps))
            .or_default()
            .push(r);
    }
    p
}

/// Every run's statistics, panel by panel.
pub fn run_statistics(runs: &[StateRun]) -> Vec<RunConvergence> {
    let mut out = Vec::new();
    for ((dataset, algo), rows) in panels(runs) {
        let all = rows.values().flatten();
        let agent_span = all
            .map(|r| r.evals.last().map_or(0, |e| e.step))
            .min()
            .unwrap_or(0);
        let total_span = rows
            .keys()
            .map(|(_, pretrain)| pretrain + agent_span)
            .min()
            .unwrap_or(0);
        for ((encoder, pretrain), rs) in &rows {
            for r in rs {
                let curve: Vec<(u64, f64)> = r
                    .evals
                    .iter()
                    .filter(|e| e.step <= agent_span)
                    .map(|e| (e.step, e.normalized_score))
                    .collect();
                let last = &curve[curve.len().saturating_sub(LAST_EVALS)..];
                let final_level = last.iter().map(|(_, s)| s).sum::<f64>() / last.len() as f64;
                let t90_agent = t90(&curve, final_level);
                out.push(RunConvergence {
                    dataset: dataset.clone(),
                    algo: algo.clone(),
                    encoder: encoder.clone(),
                    pretrain_updates: *pretrain,
                    seed: r.seed,
                    agent_span,
                    total_span,
                    final_level,
                    auc_agent: auc_agent(&curve),
                    auc_total: auc_total(&curve, *pretrain, total_span),
                    t90_agent,
                    t90_total: t90_agent.map(|t| t + pretrain),
                });
            }
        }
    }
    out
}

/// The first evaluation step with a score at or above 90% of `final_level` (none when that
/// level is not positive: 90% of it would then be above it).
fn t90(curve: &[(u64, f64)], final_level: f64) -> Option<u64> {
    if final_level <= 0.0 {
        return None;
    }
    curve
        .iter()
        .find(|(_, s)| *s >= 0.9 * final_level)
        .map(|(step, _)| *step)
}

/// The trapezoid rule over the evaluations, divided by their span (one evaluation: its score).
fn auc_agent(curve: &[(u64, f64)]) -> f64 {
    match (curve.first(), curve.last()) {
        (Some(first), Some(last)) if last.0 > first.0 => {
            trapezoid(curve) / (last.0 - first.0) as f64
        }
        (Some((_, s)), _) => *s,
        _ => f64::NAN,
    }
}

fn trapezoid(curve: &[(u64, f64)]) -> f64 {
    curve
        .windows(2)
        .map(|w| (w[1].0 - w[0].0) as f64 * (w[0].1 + w[1].1) / 2.0)
        .sum()
}

/// The mean score over total updates [0, `span`]: 0 before the first evaluation (at its
/// pretraining + agent step), linear between evaluations, cut at `span`.
fn auc_total(curve: &[(u64, f64)], pretrain: u64, span: u64) -> f64 {
    if span == 0 {
        return f64::NAN;
    }
    let span = span as f64;
    let mut area = 0.0;
    for w in curve.windows(2) {
        let (x0, y0) = ((w[0].0 + pretrain) as f64, w[0].1);
        let (x1, y1) = ((w[1].0 + pretrain) as f64, w[1].1);
        if x0 >= span {
            break;
        }
        if x1 > x0 {
            let end = x1.min(span);
            let y_end = y0 + (y1 - y0) * (end - x0) / (x1 - x0);
            area += (end - x0) * (y0 + y_end) / 2.0;
        }
    }
    area / span
}

/// The rows each panel compares: every encoder against the raw state, and every pretrained
/// encoder against the random-encoder control.
fn pairs(rows: &[RowKey]) -> Vec<(&RowKey, &RowKey)> {
    let find = |name: &str| rows.iter().find(|(e, _)| e == name);
    let mut out = Vec::new();
    for base in ["raw", "random"] {
        if let Some(b) = find(base) {
            for a in rows.iter().filter(|(e, _)| e != "raw" && e != base) {
                out.push((a, b));
            }
        }
    }
    out
}

/// The paired comparisons of every panel.
pub fn comparisons(stats: &[RunConvergence]) -> Vec<Comparison> {
    let mut by_panel: Panels<&RunConvergence> = BTreeMap::new();
    for s in stats {
        by_panel
            .entry((s.dataset.clone(), s.algo.clone()))
            .or_default()
            .entry((s.encoder.clone(), s.pretrain_updates))
            .or_default()
            .push(s);
    }
    let mut out = Vec::new();
    for ((dataset, algo), rows) in by_panel {
        let keys: Vec<RowKey> = rows.keys().cloned().collect();
        for (a, b) in pairs(&keys) {
            let differences = STATISTICS
                .iter()
                .enumerate()
                .map(|(k, (name, higher_better))| {
                    let diffs: Vec<f64> = rows[a]
                        .iter()
                        .filter_map(|ra| {
                            let rb = rows[b].iter().find(|rb| rb.seed == ra.seed)?;
                            Some(ra.statistic(k)? - rb.statistic(k)?)
                        })
                        .collect();
                    difference(name, *higher_better, &diffs)
                })
                .collect();
            out.push(Comparison {
                dataset: dataset.clone(),
                algo: algo.clone(),
                a: a.0.clone(),
                b: b.0.clone(),
                differences,
            });
        }
    }
    out
}

/// The mean of paired differences with its bootstrap CI and what it says.
fn difference(statistic: &'static str, higher_better: bool, diffs: &[f64]) -> Difference {
    let n = diffs.len();
    if n == 0 {
        return Difference {
            statistic,
            seeds: 0,
            mean: f64::NAN,
            lo: f64::NAN,
            hi: f64::NAN,
            p: f64::NAN,
            verdict: "no paired seeds".into(),
        };
    }
    let e = bootstrap(diffs, Statistic::Mean, 5000, 0);
    let p = sign_flip_p(diffs);
    let direction = match (e.lo > 0.0, e.hi < 0.0, higher_better) {
        (true, _, true) => Some("higher"),
        (_, true, true) => Some("lower"),
        (true, _, false) => Some("slower"),
        (_, true, false) => Some("faster"),
        _ => None,
    };
    let verdict = match (n, direction) {
        (1, _) => "one seed".to_string(),
        (_, None) => "not resolved".to_string(),
        (_, Some(d)) if p <= 0.05 => d.to_string(),
        (_, Some(d)) => format!("{d}, not significant (p = {p:.2})"),
    };
    Difference {
        statistic,
        seeds: n,
        mean: e.value,
        lo: e.lo,
        hi: e.hi,
        p,
        verdict,
    }
}

/// The exact two-sided sign-flip (paired randomisation) test of a mean difference of 0: the
/// share of the 2^n ways of flipping the differences' signs whose sum is at least as far from
/// 0 as the observed one (beyond 20 differences, 2^16 seeded random patterns).
pub fn sign_flip_p(diffs: &[f64]) -> f64 {
    let observed =
        diffs.iter().sum::<f64>().abs() - 1e-9 * diffs.iter().map(|d| d.abs()).sum::<f64>();
    let as_far = |signs: u64| {
        let sum: f64 = diffs
            .iter()
            .enumerate()
            .map(|(i, d)| if signs >> (i % 64) & 1 == 1 { -d } else { *d })
            .sum();
        sum.abs() >= observed
    };
    if diffs.len() <= 20 {
        let patterns = 1u64 << diffs.len();
        (0..patterns).filter(|&s| as_far(s)).count() as f64 / patterns as f64
    } else {
        use rand::Rng;
        let mut rng = crate::rng::rng_for(0, crate::rng::stream::BOOTSTRAP, 1);
        let draws = 1u64 << 16;
        (0..draws).filter(|_| as_far(rng.random::<u64>())).count() as f64 / draws as f64
    }
}

/// The report's section: the definitions, the rows' means, the comparisons as a table and as
/// one sentence per comparison made from the numbers.
pub fn markdown(stats: &[RunConvergence], comps: &[Comparison]) -> String {
    let mut s = String::from(
        "\n## Convergence (statistics fixed in advance)\n\n\
         Per run, at the panel's common agent step S (and total budget X = the smallest \
         pretraining + S of the panel's rows): **final** = mean of its last 10 evaluations; \
         **AUC** = mean score under the curve, on the agent axis (trapezoid from the first \
         evaluation to S) and on the paper's axis (pretraining + agent updates over [0, X], 0 \
         until the first evaluation); **T90** = updates until the first evaluation at 90% of the \
         run's own final level (on the paper's axis plus its pretraining). Rows: mean over \
         seeds. Comparisons: mean of the per-seed differences A − B with a 95% bootstrap CI \
         (5000 resamples) and the exact sign-flip test's p; a difference is called when the CI \
         excludes 0 and p ≤ 0.05, and marked `not significant` when the CI excludes 0 but p is \
         larger — with 3 seeds the CI excludes 0 whenever every seed agrees in sign, which \
         happens by chance one time in four, and p is never below 0.25. `convergence.csv` and \
         `convergence.json` hold the numbers.\n\n\
         | dataset | algo | state | seeds | S | X | final | AUC agent | AUC paper | T90 agent | T90 paper |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut rows: BTreeMap<(&str, &str, &str, u64), Vec<&RunConvergence>> = BTreeMap::new();
    for r in stats {
        rows.entry((&r.dataset, &r.algo, &r.encoder, r.pretrain_updates))
            .or_default()
            .push(r);
    }
    // A row's mean of statistic `k` over the seeds that have it, as `shown` writes numbers.
    let cell = |rs: &[&RunConvergence], k: usize, shown: fn(f64) -> String| {
        let v: Vec<f64> = rs.iter().filter_map(|r| r.statistic(k)).collect();
        match v.len() {
            0 => "–".to_string(),
            n if n < rs.len() => format!("{} ({n} of {})", shown(crate::stats::mean(&v)), rs.len()),
            _ => shown(crate::stats::mean(&v)),
        }
    };
    let avg = |rs: &[&RunConvergence], k: usize| cell(rs, k, |x| format!("{x:.1}"));
    let steps = |rs: &[&RunConvergence], k: usize| cell(rs, k, kilo);
    for ((dataset, algo, encoder, _), rs) in &rows {
        s += &format!(
            "| {dataset} | {algo} | {encoder} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            rs.len(),
            kilo(rs[0].agent_span as f64),
            kilo(rs[0].total_span as f64),
            avg(rs, 0),
            avg(rs, 1),
            avg(rs, 2),
            steps(rs, 3),
            steps(rs, 4),
        );
    }
    if comps.is_empty() {
        return s;
    }
    s += "\n| dataset | algo | A vs B | seeds | Δ final | Δ AUC agent | Δ AUC paper | Δ T90 agent | Δ T90 paper |\n\
          |---|---|---|---|---|---|---|---|---|\n";
    for c in comps {
        let cells: Vec<String> = c
            .differences
            .iter()
            .enumerate()
            .map(|(k, d)| {
                let f = |x: f64| if k >= 3 { signed_kilo(x) } else { score(x) };
                if d.seeds == 0 {
                    "–".into()
                } else if d.seeds == 1 {
                    format!("{} (one seed)", f(d.mean))
                } else {
                    format!("{} [{}, {}] {}", f(d.mean), f(d.lo), f(d.hi), d.verdict)
                }
            })
            .collect();
        s += &format!(
            "| {} | {} | {} vs {} | {} | {} |\n",
            c.dataset,
            c.algo,
            c.a,
            c.b,
            c.differences[0].seeds,
            cells.join(" | ")
        );
    }
    s += "\nWhat the numbers say:\n\n";
    for c in comps {
        s += &format!("- {}\n", sentence(c));
    }
    s
}

/// One comparison in words, every clause from its numbers.
pub fn sentence(c: &Comparison) -> String {
    let d = &c.differences;
    let called = |d: &Difference, what: &str| -> String {
        let (m, lo, hi) = if what.starts_with("reaches") {
            (signed_kilo(d.mean), signed_kilo(d.lo), signed_kilo(d.hi))
        } else {
            (score(d.mean), score(d.lo), score(d.hi))
        };
        match d.verdict.as_str() {
            "no paired seeds" => format!("{what}: no paired seeds"),
            "one seed" => format!("{what} {m} (one seed, no CI)"),
            v => format!("{what} {m} [{lo}, {hi}]: {v}"),
        }
    };
    format!(
        "**{} · {}**, {} vs {} ({} seed{}): {}; {}; {}; {}; {}.",
        c.dataset,
        c.algo,
        c.a,
        c.b,
        d[0].seeds,
        if d[0].seeds == 1 { "" } else { "s" },
        called(&d[0], "final level"),
        called(&d[1], "AUC on the agent axis"),
        called(&d[2], "AUC on the paper's axis"),
        called(&d[3], "reaches 90% of its final level, agent updates"),
        called(&d[4], "reaches 90% of its final level, pretraining counted"),
    )
}

/// A score difference: one decimal, two below 1 in size (a bound of +0.03 is not "+0.0").
fn score(x: f64) -> String {
    if x.abs() < 1.0 {
        format!("{x:+.2}")
    } else {
        format!("{x:+.1}")
    }
}

/// Updates in thousands (`35k`, `-12.5k`).
fn kilo(x: f64) -> String {
    if x.is_nan() {
        return "–".into();
    }
    let k = x / 1000.0;
    if (k - k.round()).abs() < 0.05 {
        format!("{:.0}k", k)
    } else {
        format!("{k:.1}k")
    }
}

/// A difference of updates in thousands, signed (`+76.7k`, `-20k`).
fn signed_kilo(x: f64) -> String {
    match kilo(x) {
        k if x > 0.0 => format!("+{k}"),
        k => k,
    }
}

/// The per-run statistics as CSV.
pub fn csv(stats: &[RunConvergence]) -> String {
    let opt = |v: Option<u64>| v.map_or(String::new(), |t| t.to_string());
    let mut s = "dataset,algo,state,pretrain_updates,seed,agent_span,total_span,final_level,\
                 auc_agent,auc_total,t90_agent,t90_total\n"
        .to_string();
    for r in stats {
        s += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.dataset,
            r.algo,
            r.encoder,
            r.pretrain_updates,
            r.seed,
            r.agent_span,
            r.total_span,
            r.final_level,
            r.auc_agent,
            r.auc_total,
            opt(r.t90_agent),
            opt(r.t90_total)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::state::StateEvalLine;
    use std::path::PathBuf;

    /// A run evaluated at steps 10, 20, 30, 40 with these scores.
    fn run(encoder: &str, pretrain: u64, seed: u64, scores: [f64; 4]) -> StateRun {
        StateRun {
            dir: PathBuf::from(format!("d/td3bc-{encoder}-{seed}")),
            dataset: "d".into(),
            algo: "td3bc".into(),
            encoder: encoder.into(),
            pretrain_steps: pretrain,
            seed,
            evals: scores
                .iter()
                .enumerate()
                .map(|(k, &score)| StateEvalLine {
                    step: 10 * (k as u64 + 1),
                    env: "Hopper-v5".into(),
                    returns: vec![score],
                    lengths: vec![1000],
                    return_mean: score,
                    normalized_scores: vec![score],
                    normalized_score: score,
                    wall_s: 1.0,
                })
                .collect(),
        }
    }

    /// Every statistic of two runs, worked by hand. raw [0, 40, 80, 100]: final 55, AUC on the
    /// agent axis (200 + 600 + 900) / 30, 90% of 55 = 49.5 first reached at step 30; on the
    /// paper's axis X = min(0, 20) + 40 = 40 and the area 1700 over 40. bpr (20 pretraining
    /// updates) [90, 95, 100, 100]: final 96.25, AUC (925 + 975 + 1000) / 30, T90 at step 10,
    /// 30 counting pretraining; on the paper's axis its curve starts at 30 and is cut at 40:
    /// 10 · (90 + 95) / 2 over 40. A run that trained longer is read up to the common step.
    #[test]
    fn run_statistics_worked_by_hand() {
        let mut longer = run("raw", 0, 0, [0.0, 40.0, 80.0, 100.0]);
        longer.evals.push(StateEvalLine {
            step: 50,
            normalized_score: -500.0,
            ..longer.evals[0].clone()
        });
        let stats = run_statistics(&[longer, run("bpr", 20, 0, [90.0, 95.0, 100.0, 100.0])]);
        let [bpr, raw] = [&stats[0], &stats[1]];
        assert_eq!((raw.encoder.as_str(), bpr.encoder.as_str()), ("raw", "bpr"));
        assert_eq!((raw.agent_span, raw.total_span), (40, 40));
        assert_eq!(raw.final_level, 55.0);
        assert!((raw.auc_agent - 1700.0 / 30.0).abs() < 1e-9);
        assert!((raw.auc_total - 1700.0 / 40.0).abs() < 1e-9);
        assert_eq!((raw.t90_agent, raw.t90_total), (Some(30), Some(30)));
        assert_eq!(bpr.final_level, 96.25);
        assert!((bpr.auc_agent - 2900.0 / 30.0).abs() < 1e-9);
        assert!((bpr.auc_total - 925.0 / 40.0).abs() < 1e-9);
        assert_eq!((bpr.t90_agent, bpr.t90_total), (Some(10), Some(30)));
        // A final level at or below 0 has no T90.
        let flat = run_statistics(&[run("raw", 0, 0, [0.0, -1.0, -2.0, -1.0])]);
        assert_eq!(flat[0].t90_agent, None);
    }

    /// Each encoder is compared with raw and each pretrained one with random, seed by seed;
    /// a difference is called only when its CI excludes 0 (here: when every seed agrees), and
    /// the sentence says what the numbers say.
    #[test]
    fn comparisons_pair_seeds_and_call_only_what_the_ci_excludes() {
        let mut runs = Vec::new();
        for seed in 0..3 {
            let s = seed as f64;
            runs.push(run("raw", 0, seed, [0.0, 40.0, 80.0, 100.0 + s]));
            runs.push(run("bpr", 0, seed, [90.0, 95.0, 100.0, 110.0 + 2.0 * s]));
            // The control: the same level as raw on average, a seed each side of it.
            runs.push(run(
                "random",
                0,
                seed,
                [0.0, 40.0, 80.0, 100.0 + 4.0 * (s - 1.0)],
            ));
        }
        let comps = comparisons(&run_statistics(&runs));
        let names: Vec<(&str, &str)> = comps.iter().map(|c| (c.a.as_str(), c.b.as_str())).collect();
        assert_eq!(
            names,
            [("bpr", "raw"), ("random", "raw"), ("bpr", "random")]
        );
        let bpr_raw = &comps[0].differences;
        assert_eq!(bpr_raw[0].seeds, 3);
        // Final levels: bpr (395 + 2s)/4, raw (220 + s)/4: (175 + s)/4 apart, 44 on average.
        assert!((bpr_raw[0].mean - 44.0).abs() < 1e-9);
        // Every seed agrees, but 3 seeds cannot make it significant.
        assert_eq!(bpr_raw[0].verdict, "higher, not significant (p = 0.25)");
        assert_eq!(bpr_raw[0].p, 0.25);
        assert_eq!(bpr_raw[3].verdict, "faster, not significant (p = 0.25)");
        let random_raw = &comps[1].differences;
        assert_eq!(random_raw[0].verdict, "not resolved");
        assert!(random_raw[0].lo < 0.0 && random_raw[0].hi > 0.0);
        let text = sentence(&comps[0]);
        assert!(
            text.starts_with("**d · td3bc**, bpr vs raw (3 seeds): final level +44.0 ["),
            "{text}"
        );
        assert!(
            text.contains("]: higher, not significant (p = 0.25);"),
            "{text}"
        );
        assert!(sentence(&comps[1]).contains("]: not resolved;"));
        let one = difference("T90, agent axis", false, &[-3.0]);
        assert_eq!(one.verdict, "one seed");
        // Six seeds that agree: p = 2/64, called.
        let six = difference("final level", true, &[1.0, 2.0, 3.0, 1.5, 2.5, 0.5]);
        assert_eq!((six.verdict.as_str(), six.p), ("higher", 2.0 / 64.0));
        let slower = difference("T90, agent axis", false, &[5e3, 1e4, 5e3, 2e4, 5e3, 1e4]);
        assert_eq!(slower.verdict, "slower");
        let md = markdown(&run_statistics(&runs), &comps);
        assert!(
            md.contains("| d | td3bc | bpr vs raw | 3 | +44.0 ["),
            "{md}"
        );
    }

    /// The sign-flip test by enumeration: [1, 2, 3] is as far from 0 as only itself and its
    /// mirror (2 of 8); [1, −1] sums to 0, which every pattern matches; one outlier of six
    /// pulls the sum from 0 less than a flip of it does.
    #[test]
    fn sign_flip_p_by_hand() {
        assert_eq!(sign_flip_p(&[1.0, 2.0, 3.0]), 0.25);
        assert_eq!(sign_flip_p(&[1.0, -1.0]), 1.0);
        // Patterns of [1, 1, 1, 1, 1, 10] with |sum| >= 15: the big one's side holds all five
        // small ones (2 of 64).
        assert_eq!(sign_flip_p(&[1.0, 1.0, 1.0, 1.0, 1.0, 10.0]), 2.0 / 64.0);
        // |sum| >= 13 for [1, 1, 1, 1, −1, 10]: the five small ones sum to ±3 with the big
        // one's sign (patterns: 4 or 5 of them with it, 1 + 5 = 6, doubled): 12 of 64.
        assert_eq!(sign_flip_p(&[1.0, 1.0, 1.0, 1.0, -1.0, 10.0]), 12.0 / 64.0);
    }
}
