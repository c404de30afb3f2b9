//! `vbpr report`: read a sweep directory and write the BPR paper's Table-2-style table
//! (baseline → BPR per distraction level and eval mode, mean ± std over seeds), aggregate
//! statistics per method (IQM, median, mean of the normalised score with 95% bootstrap CIs),
//! learning curves as PNG, and wall-clock per phase. Partial sweeps report what exists and list
//! what is missing.

use crate::model::Layout;
use crate::objective::Objective;
use crate::stats::{bootstrap, mean_std, Estimate, Statistic};
use crate::sweep::{dataset_level, Encoding, Job, Method, Pretraining, SweepRun};
use anyhow::{Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// V-D4RL's normalised score: return / 10 (returns are in [0, 1000]).
pub fn normalised(ret: f64) -> f64 {
    ret / 10.0
}

/// What one finished (or partly finished) agent run produced.
#[derive(Clone, Debug, Serialize)]
pub struct RunResult {
    pub dataset: String,
    pub method: Method,
    pub seed: u64,
    /// Mean return per eval mode at the last evaluated update.
    pub final_returns: BTreeMap<String, f64>,
    /// Per eval mode: (update, mean return) in update order.
    pub curves: BTreeMap<String, Vec<(u64, f64)>>,
    pub train_s: Option<f64>,
    pub eval_s: Option<f64>,
    pub pretrain_s: Option<f64>,
}

fn read_run(
    run: &SweepRun,
    method: Method,
    pretrain: Option<&SweepRun>,
) -> Result<Option<RunResult>> {
    let path = run.out.join("eval.jsonl");
    if !path.is_file() {
        return Ok(None);
    }
    let mut by: BTreeMap<String, BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    for e in super::read_eval_episodes(&path)? {
        let update = e
            .update
            .with_context(|| format!("{}: an episode has no update", path.display()))?;
        by.entry(e.distraction)
            .or_default()
            .entry(update)
            .or_default()
            .push(e.episode_return);
    }
    if by.is_empty() {
        return Ok(None);
    }
    let curves: BTreeMap<String, Vec<(u64, f64)>> = by
        .iter()
        .map(|(m, ups)| {
            (
                m.clone(),
                ups.iter()
                    .map(|(u, r)| (*u, r.iter().sum::<f64>() / r.len() as f64))
                    .collect(),
            )
        })
        .collect();
    let final_returns = curves
        .iter()
        .map(|(m, c)| (m.clone(), c.last().unwrap().1))
        .collect();
    let times: super::TrainTimes = super::read_summary(&run.out)?.unwrap_or_default();
    let pretrain_s = match pretrain {
        Some(p) => super::read_summary::<super::PretrainTimes>(&p.out)?.map(|t| t.seconds),
        None => None,
    };
    Ok(Some(RunResult {
        dataset: run.dataset.clone(),
        method,
        seed: run.seed,
        final_returns,
        curves,
        train_s: times.train_s,
        eval_s: times.eval_s,
        pretrain_s,
    }))
}

#[derive(Clone, Debug, Serialize)]
pub struct Aggregate {
    pub method: Method,
    pub runs: usize,
    pub iqm: Estimate,
    pub median: Estimate,
    pub mean: Estimate,
}

/// What a finished pretraining run of the sweep recorded (its `summary.json`).
#[derive(Clone, Debug, Serialize)]
pub struct PretrainResult {
    pub dataset: String,
    /// The run's objective and layout, written as its tag (`bpr`, `sgi`, …, `bpr-release`).
    #[serde(rename = "objective")]
    pub pretraining: Pretraining,
    pub seed: u64,
    pub steps: u64,
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub sweep: PathBuf,
    pub results: Vec<RunResult>,
    pub pretraining: Vec<PretrainResult>,
    pub missing: Vec<String>,
    pub aggregates: Vec<Aggregate>,
}

fn read_pretrain(run: &SweepRun, pretraining: Pretraining) -> Result<Option<PretrainResult>> {
    let Some(super::PretrainTimes { steps, seconds }) = super::read_summary(&run.out)? else {
        return Ok(None);
    };
    Ok(Some(PretrainResult {
        dataset: run.dataset.clone(),
        pretraining,
        seed: run.seed,
        steps,
        seconds,
    }))
}

/// Read every run of the sweep at `dir` (its `sweep.json`).
pub fn collect(dir: &Path) -> Result<Report> {
    let runs = crate::sweep::listing::read_listing(dir)?;
    let mut results = Vec::new();
    let mut missing = Vec::new();
    let mut pretraining = Vec::new();
    for run in &runs {
        if let Job::Pretrain { pretraining: p } = run.job {
            pretraining.extend(read_pretrain(run, p)?);
        }
    }
    for run in &runs {
        let Job::Train { method, needs } = run.job else {
            continue;
        };
        match read_run(run, method, needs.map(|k| &runs[k]))? {
            Some(r) => results.push(r),
            None => missing.push(format!("{} {method} seed {}", run.dataset, run.seed)),
        }
    }
    let mut methods: Vec<Method> = Vec::new();
    for r in &results {
        if !methods.contains(&r.method) {
            methods.push(r.method);
        }
    }
    let aggregates = methods
        .iter()
        .map(|m| {
            let scores: Vec<f64> = results
                .iter()
                .filter(|r| &r.method == m)
                .flat_map(|r| r.final_returns.values().map(|&v| normalised(v)))
                .collect();
            Aggregate {
                method: *m,
                runs: scores.len(),
                iqm: bootstrap(&scores, Statistic::Iqm, 5000, 0),
                median: bootstrap(&scores, Statistic::Median, 5000, 0),
                mean: bootstrap(&scores, Statistic::Mean, 5000, 0),
            }
        })
        .collect();
    Ok(Report {
        sweep: dir.to_path_buf(),
        results,
        pretraining,
        missing,
        aggregates,
    })
}

/// Column of an eval mode in Table 2.
fn column(mode: &str) -> Option<usize> {
    match mode.split(':').next()? {
        "none" => Some(0),
        "train" => Some(1),
        "test" => Some(2),
        _ => None,
    }
}

const COLUMNS: [&str; 3] = ["Original", "Dis. Train", "Dis. Test"];

/// (mean, std, n) of final returns per (row label, method, column).
fn cells(report: &Report) -> BTreeMap<(String, String, usize), (f64, f64, usize)> {
    let mut acc: BTreeMap<(String, String, usize), Vec<f64>> = BTreeMap::new();
    for r in &report.results {
        let row = dataset_level(&r.dataset)
            .map(|l| l.name().to_string())
            .unwrap_or_else(|| r.dataset.clone());
        for (mode, &ret) in &r.final_returns {
            if let Some(c) = column(mode) {
                acc.entry((row.clone(), r.method.name(), c))
                    .or_default()
                    .push(ret);
            }
        }
    }
    acc.into_iter()
        .map(|(k, v)| {
            let (m, s) = mean_std(&v);
            (k, (m, s, v.len()))
        })
        .collect()
}

/// (baseline, BPR) method pairs present: `X` with `bpr+X` (paper layout) and with
/// `bpr-release+X` (release layout).
fn pairs(report: &Report) -> Vec<(String, String)> {
    let methods: Vec<Method> = report.aggregates.iter().map(|a| a.method).collect();
    let mut out = Vec::new();
    for layout in [Layout::Paper, Layout::Release] {
        let bpr = Encoding::Pretrained(Pretraining {
            objective: Objective::Bpr,
            layout,
            paired: None,
        });
        for m in methods.iter().filter(|m| m.encoding == Encoding::Scratch) {
            let with = Method {
                encoding: bpr,
                algo: m.algo,
            };
            if methods.contains(&with) {
                out.push((m.name(), with.name()));
            }
        }
    }
    out
}

/// Whether a method belongs in the BPR paper's Figure-4 comparison: from scratch, on an
/// encoder pretrained in the paper's layout by any objective, or co-trained.
fn in_objective_comparison(method: &Method) -> bool {
    match method.encoding {
        Encoding::Pretrained(p) => p.layout == Layout::Paper,
        Encoding::Scratch | Encoding::Cotrain | Encoding::Random => true,
    }
}

/// The sweep compares objectives (the BPR paper's Figure 4) when a method uses one other than
/// BPR's pretraining.
fn compares_objectives(report: &Report) -> bool {
    report.aggregates.iter().any(|a| match a.method.encoding {
        Encoding::Cotrain => true,
        Encoding::Pretrained(p) => p.objective != Objective::Bpr,
        Encoding::Scratch | Encoding::Random => false,
    })
}

/// Pretraining wall-clock of one objective over a sweep's runs.
struct PretrainSeconds {
    pretraining: Pretraining,
    mean: f64,
    std: f64,
    runs: usize,
    updates: u64,
}

/// Pretraining seconds per objective tag, in sweep order.
fn pretrain_seconds(report: &Report) -> Vec<PretrainSeconds> {
    let mut tags: Vec<Pretraining> = Vec::new();
    for p in &report.pretraining {
        if !tags.contains(&p.pretraining) {
            tags.push(p.pretraining);
        }
    }
    tags.into_iter()
        .map(|t| {
            let runs: Vec<&PretrainResult> = report
                .pretraining
                .iter()
                .filter(|p| p.pretraining == t)
                .collect();
            let secs: Vec<f64> = runs.iter().map(|p| p.seconds).collect();
            let (mean, std) = mean_std(&secs);
            PretrainSeconds {
                pretraining: t,
                mean,
                std,
                runs: runs.len(),
                updates: runs[0].steps,
            }
        })
        .collect()
}

/// The Figure-4 layout: final return per objective (every method on a pretrained or
/// co-trained encoder, beside the from-scratch baseline) and pretraining seconds per objective.
fn objectives_markdown(
    report: &Report,
    cells: &BTreeMap<(String, String, usize), (f64, f64, usize)>,
    rows: &[String],
) -> String {
    if !compares_objectives(report) {
        return String::new();
    }
    let methods: Vec<String> = report
        .aggregates
        .iter()
        .filter(|a| in_objective_comparison(&a.method))
        .map(|a| a.method.name())
        .collect();
    let mut out = String::from("## Representation objectives (the BPR paper's Figure 4): final return, mean ± std over seeds; best in bold\n\n");
    for row in rows {
        let cols: Vec<usize> = (0..3)
            .filter(|&c| {
                methods
                    .iter()
                    .any(|m| cells.contains_key(&(row.clone(), m.to_string(), c)))
            })
            .collect();
        out.push_str(&format!(
            "### {row}\n\n| method | {} | seeds |\n|---{}|---|\n",
            cols.iter()
                .map(|&c| COLUMNS[c])
                .collect::<Vec<_>>()
                .join(" | "),
            "|---".repeat(cols.len())
        ));
        for m in &methods {
            let mut line = format!("| {m} |");
            let mut n = 0;
            for &c in &cols {
                let best = methods
                    .iter()
                    .filter_map(|o| cells.get(&(row.clone(), o.to_string(), c)))
                    .map(|x| x.0)
                    .fold(f64::MIN, f64::max);
                line.push_str(&match cells.get(&(row.clone(), m.to_string(), c)) {
                    Some(&(v, sd, k)) => {
                        n = n.max(k);
                        if v == best {
                            format!(" **{v:.1} (± {sd:.1})** |")
                        } else {
                            format!(" {v:.1} (± {sd:.1}) |")
                        }
                    }
                    None => " – |".into(),
                });
            }
            out.push_str(&format!("{line} {n} |\n"));
        }
        out.push('\n');
    }
    let secs = pretrain_seconds(report);
    if !secs.is_empty() {
        out.push_str("### Pretraining wall-clock per objective (this sweep, same machine)\n\n| objective | updates | seconds (mean ± std) | runs | relative to bpr |\n|---|---|---|---|---|\n");
        let bpr = secs
            .iter()
            .find(|s| {
                s.pretraining
                    == Pretraining {
                        objective: Objective::Bpr,
                        layout: Layout::Paper,
                        paired: None,
                    }
            })
            .map(|s| s.mean);
        for s in &secs {
            let rel = bpr.map_or("–".to_string(), |b| format!("{:.2}×", s.mean / b));
            out.push_str(&format!(
                "| {} | {} | {:.1} (± {:.1}) | {} | {rel} |\n",
                s.pretraining.tag(),
                s.updates,
                s.mean,
                s.std,
                s.runs
            ));
        }
        out.push('\n');
    }
    out
}

pub fn markdown(report: &Report) -> String {
    let mut out = format!("# Sweep report: {}\n\n", report.sweep.display());
    let cells = cells(report);
    let mut rows: Vec<String> = cells.keys().map(|(r, _, _)| r.clone()).collect();
    rows.dedup();
    for (base, bpr) in pairs(report) {
        out.push_str(&format!("## {base} → {bpr} (return, mean ± std over seeds; better in bold)\n\n| level | {} |\n|---|---|---|---|\n", COLUMNS.join(" | ")));
        for row in &rows {
            let mut line = format!("| {row} |");
            for c in 0..3 {
                let (b, p) = (
                    cells.get(&(row.clone(), base.clone(), c)),
                    cells.get(&(row.clone(), bpr.clone(), c)),
                );
                let fmt = |x: Option<&(f64, f64, usize)>, bold: bool| match x {
                    Some((m, s, _)) if bold => format!("**{m:.1} (± {s:.1})**"),
                    Some((m, s, _)) => format!("{m:.1} (± {s:.1})"),
                    None => "–".into(),
                };
                let (bb, pb) = match (b, p) {
                    (Some(b), Some(p)) => (b.0 > p.0, p.0 > b.0),
                    _ => (false, false),
                };
                line.push_str(&format!(" {} → {} |", fmt(b, bb), fmt(p, pb)));
            }
            out.push_str(&line);
            out.push('\n');
        }
        out.push('\n');
    }
    out.push_str(&objectives_markdown(report, &cells, &rows));
    out.push_str("## Normalised score (return / 10) per method, 95% percentile-bootstrap CIs (5000 resamples)\n\n| method | scores | IQM | median | mean |\n|---|---|---|---|---|\n");
    for a in &report.aggregates {
        let e = |e: &Estimate| format!("{:.2} [{:.2}, {:.2}]", e.value, e.lo, e.hi);
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            a.method,
            a.runs,
            e(&a.iqm),
            e(&a.median),
            e(&a.mean)
        ));
    }
    out.push_str("\n## Wall-clock per phase (mean over runs, seconds)\n\n| method | pretraining | agent training | evaluation |\n|---|---|---|---|\n");
    for a in &report.aggregates {
        let fmt = |x: Option<f64>| x.map_or("–".to_string(), |v| format!("{v:.0}"));
        let [p, t, e] = wall_clock(report, a.method);
        out.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            a.method,
            fmt(p),
            fmt(t),
            fmt(e)
        ));
    }
    if !report.missing.is_empty() {
        out.push_str(&format!(
            "\n## Missing ({} runs without results yet)\n\n",
            report.missing.len()
        ));
        for m in &report.missing {
            out.push_str(&format!("- {m}\n"));
        }
    }
    out
}

pub fn csv(report: &Report) -> String {
    let mut out = String::from("dataset,method,seed,mode,final_return,normalised_score\n");
    for r in &report.results {
        for (mode, ret) in &r.final_returns {
            out.push_str(&format!(
                "{},{},{},{},{:.4},{:.4}\n",
                r.dataset,
                r.method,
                r.seed,
                mode,
                ret,
                normalised(*ret)
            ));
        }
    }
    out
}

/// A figure written by [`plots`]: what it shows and where it is.
#[derive(Clone, Debug, Serialize)]
pub struct Figure {
    pub title: String,
    pub path: PathBuf,
}

fn seeds_phrase(n: usize) -> String {
    if n == 1 {
        "1 seed".into()
    } else {
        format!("{n} seeds")
    }
}

/// The sweep's figures in `dir`: a learning curve per dataset × method (every eval mode, mean
/// ± std over seeds), the Table-2 comparison as grouped bars per baseline/BPR pair, the
/// aggregate statistics as an interval plot, and wall-clock per phase as stacked bars.
pub fn plots(report: &Report, dir: &Path) -> Result<Vec<Figure>> {
    use super::plot::*;
    std::fs::create_dir_all(dir)?;
    let mut figures = Vec::new();
    let mut groups: BTreeMap<(String, String), Vec<&RunResult>> = BTreeMap::new();
    for r in &report.results {
        groups
            .entry((r.dataset.clone(), r.method.name()))
            .or_default()
            .push(r);
    }
    for ((dataset, method), runs) in &groups {
        let mut modes: Vec<&String> = runs.iter().flat_map(|r| r.curves.keys()).collect();
        modes.sort();
        modes.dedup();
        let curves = modes
            .iter()
            .map(|mode| {
                let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
                for r in runs {
                    for &(u, ret) in r.curves.get(*mode).into_iter().flatten() {
                        at.entry(u).or_default().push(normalised(ret));
                    }
                }
                let points: Vec<(f64, f64, f64)> = at
                    .into_iter()
                    .map(|(u, v)| {
                        let (m, s) = mean_std(&v);
                        (u as f64, m, s)
                    })
                    .collect();
                Curve::mean_std(mode.as_str(), &points)
            })
            .collect();
        let title = format!(
            "{dataset} · {method} · mean ± std over {}",
            seeds_phrase(runs.len())
        );
        let path = dir.join(format!("{dataset}__{}.png", method.replace('+', "-")));
        line_chart(
            &path,
            &LineChart {
                title: title.clone(),
                x_label: "agent updates".into(),
                y_label: "normalised score (return / 10)".into(),
                curves,
                vlines: Vec::new(),
            },
        )?;
        figures.push(Figure { title, path });
    }
    let cells = cells(report);
    let mut rows: Vec<String> = cells.keys().map(|(r, _, _)| r.clone()).collect();
    rows.dedup();
    for (base, bpr) in pairs(report) {
        for row in &rows {
            let series = [&base, &bpr]
                .iter()
                .map(|m| {
                    let vals = (0..3)
                        .map(|c| {
                            cells
                                .get(&(row.clone(), m.to_string(), c))
                                .map(|x| (x.0, x.1))
                        })
                        .collect();
                    (m.to_string(), vals)
                })
                .collect();
            let n = cells
                .iter()
                .filter(|((r, _, _), _)| r == row)
                .map(|(_, v)| v.2)
                .max()
                .unwrap_or(0);
            let title = format!(
                "{row}: {base} vs {bpr} · final return, mean ± std over {}",
                seeds_phrase(n)
            );
            let path = dir.join(format!(
                "table2__{row}__{}__{}.png",
                base.replace('+', "-"),
                bpr.replace('+', "-")
            ));
            bar_chart(
                &path,
                &BarChart {
                    title: title.clone(),
                    y_label: "return".into(),
                    groups: COLUMNS.iter().map(|c| c.to_string()).collect(),
                    series,
                },
            )?;
            figures.push(Figure { title, path });
        }
    }
    let secs = pretrain_seconds(report);
    if compares_objectives(report) && !secs.is_empty() {
        let steps: Vec<u64> = secs.iter().map(|s| s.updates).collect();
        let updates = if steps.iter().all(|&u| u == steps[0]) {
            format!("{} updates each", steps[0])
        } else {
            "unequal updates: see the table".to_string()
        };
        let n = secs.iter().map(|s| s.runs).max().unwrap_or(0);
        let title = format!(
            "Pretraining wall-clock per objective · {updates} · mean ± std over {}",
            seeds_phrase(n)
        );
        let path = dir.join("objectives_wall_clock.png");
        bar_chart(
            &path,
            &BarChart {
                title: title.clone(),
                y_label: "seconds".into(),
                // One bar per objective, named on the axis.
                groups: secs.iter().map(|s| s.pretraining.tag()).collect(),
                series: vec![(
                    "pretraining seconds".into(),
                    secs.iter().map(|s| Some((s.mean, s.std))).collect(),
                )],
            },
        )?;
        figures.push(Figure { title, path });
    }
    if !report.aggregates.is_empty() {
        let title = "Normalised score: IQM, median, mean with 95% bootstrap CIs".to_string();
        let path = dir.join("aggregates.png");
        interval_chart(
            &path,
            &IntervalChart {
                title: title.clone(),
                x_label: "normalised score".into(),
                panels: vec!["IQM".into(), "Median".into(), "Mean".into()],
                rows: report
                    .aggregates
                    .iter()
                    .map(|a| {
                        let e = |e: &Estimate| (e.value, e.lo, e.hi);
                        (
                            format!("{} (n={})", a.method, a.runs),
                            vec![e(&a.iqm), e(&a.median), e(&a.mean)],
                        )
                    })
                    .collect(),
            },
        )?;
        figures.push(Figure { title, path });
        let title = "Wall-clock per phase (mean over runs)".to_string();
        let path = dir.join("wall_clock.png");
        stacked_chart(
            &path,
            &StackedChart {
                title: title.clone(),
                y_label: "seconds".into(),
                segments: vec![
                    "pretraining".into(),
                    "agent training".into(),
                    "evaluation".into(),
                ],
                bars: report
                    .aggregates
                    .iter()
                    .map(|a| {
                        let w = wall_clock(report, a.method);
                        (
                            a.method.name(),
                            w.iter().map(|x| x.unwrap_or(0.0)).collect(),
                        )
                    })
                    .collect(),
            },
        )?;
        figures.push(Figure { title, path });
    }
    Ok(figures)
}

/// Mean seconds over a method's runs of (pretraining, agent training, evaluation).
fn wall_clock(report: &Report, method: Method) -> [Option<f64>; 3] {
    let rs: Vec<&RunResult> = report
        .results
        .iter()
        .filter(|r| r.method == method)
        .collect();
    let avg = |f: &dyn Fn(&RunResult) -> Option<f64>| {
        let v: Vec<f64> = rs.iter().filter_map(|r| f(r)).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    [
        avg(&|r| r.pretrain_s),
        avg(&|r| r.train_s),
        avg(&|r| r.eval_s),
    ]
}

/// The Markdown report with its figures embedded (paths relative to `base`, where report.md
/// is written).
pub fn markdown_with_figures(report: &Report, figures: &[Figure], base: &Path) -> String {
    let mut out = markdown(report);
    if !figures.is_empty() {
        out.push_str("\n## Figures\n\n");
        for f in figures {
            let rel = f.path.strip_prefix(base).unwrap_or(&f.path);
            out.push_str(&format!(
                "### {}\n\n![{}]({})\n\n",
                f.title,
                f.title,
                rel.display()
            ));
        }
    }
    out
}
