//! Sweeps and reports: statistics against numpy golden values (tests/golden/stats_golden.py), grid
//! expansion, resume by skipping finished runs, SLURM scripts, and a report on a synthetic sweep.

mod common;

use common::*;
use std::path::Path;
use vbpr::cli::sweep::expand;
use vbpr::report::table;
use vbpr::stats::{bootstrap, bootstrap_from, iqm, mean, median, Statistic};
use vbpr::sweep::{
    command_line, emit_slurm, run_local, Method, RunKind, SlurmProfile, SlurmTarget, SweepConfig,
};

#[test]
fn statistics_match_numpy() {
    let dir = temp_dir("stats-golden");
    let out = dir.join("g.json");
    let st = std::process::Command::new(python())
        .arg(repo().join("tests/golden/stats_golden.py"))
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let cases: Vec<serde_json::Value> = serde_json::from_str(&read_text(&out)).unwrap();
    for case in &cases {
        let x: Vec<f64> = case["x"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let idx: Vec<Vec<usize>> = case["indices"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                r.as_array()
                    .unwrap()
                    .iter()
                    .map(|i| i.as_u64().unwrap() as usize)
                    .collect()
            })
            .collect();
        for (name, stat) in [
            ("iqm", Statistic::Iqm),
            ("median", Statistic::Median),
            ("mean", Statistic::Mean),
        ] {
            let e = bootstrap_from(&x, stat, &idx);
            let g = &case[name];
            for (got, key) in [(e.value, "value"), (e.lo, "lo"), (e.hi, "hi")] {
                let want = g[key].as_f64().unwrap();
                assert!(
                    (got - want).abs() < 1e-9 * want.abs().max(1.0),
                    "{name} {key} n={}: {got} vs {want}",
                    x.len()
                );
            }
        }
    }
    assert_eq!(median(&[3.0, 1.0, 2.0, 10.0]), 2.5);
    assert_eq!(iqm(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0]), 3.5);
    assert_eq!(mean(&[1.0, 2.0]), 1.5);
}

#[test]
fn bootstrap_is_seeded_and_brackets_the_estimate() {
    let x: Vec<f64> = (0..20)
        .map(|i| (i as f64 * 1.7).sin() * 10.0 + 50.0)
        .collect();
    let a = bootstrap(&x, Statistic::Iqm, 5000, 0);
    assert_eq!(a, bootstrap(&x, Statistic::Iqm, 5000, 0));
    assert_ne!(a, bootstrap(&x, Statistic::Iqm, 5000, 1));
    assert!(a.lo <= a.value && a.value <= a.hi && a.lo < a.hi, "{a:?}");
}

fn config() -> SweepConfig {
    SweepConfig {
        name: "t".into(),
        datasets: vec![
            "distracting_cheetah_medium_expert_easy".into(),
            "distracting_cheetah_medium_expert_hard".into(),
        ],
        data_dir: None,
        methods: vec!["drqbc".parse().unwrap(), "bpr+drqbc".parse().unwrap()],
        seeds: vec![0, 1],
        eval_modes: vec!["none".into(), "train:{level}".into(), "test:{level}".into()],
        budget: None,
        device: None,
        pretrain: serde_json::json!({"steps": 3}).as_object().unwrap().clone(),
        train: serde_json::json!({"steps": 4}).as_object().unwrap().clone(),
        train_by_dataset: Default::default(),
        sources: Default::default(),
        eval_workers: None,
        backgrounds: None,
    }
}

#[test]
fn grid_expands_with_shared_pretraining() {
    let dir = temp_dir("sweep-grid");
    let out = dir.as_path();
    let runs = expand(&config(), out).unwrap();
    assert_eq!(
        runs.iter()
            .filter(|r| r.kind() == RunKind::Pretrain)
            .count(),
        4
    );
    assert_eq!(
        runs.iter().filter(|r| r.kind() == RunKind::Train).count(),
        8
    );
    let bpr = runs
        .iter()
        .find(|r| r.name() == "bpr+drqbc" && r.seed == 1 && r.dataset.ends_with("hard"))
        .unwrap();
    let pre = &runs[bpr.needs().unwrap()];
    assert_eq!(
        (pre.kind(), pre.seed, pre.dataset.as_str()),
        (RunKind::Pretrain, 1, bpr.dataset.as_str())
    );
    let line = command_line("vbpr", bpr);
    assert!(
        line.contains(&format!("--encoder {}", pre.out.display())),
        "{line}"
    );
    assert!(
        line.contains("--eval-distraction none,train:hard,test:hard"),
        "{line}"
    );
    // The overrides travel as a config file, checked against configs/drqbc.json.
    let drqbc = out.join("configs/drqbc.json");
    assert!(
        line.contains(&format!("--config {}", drqbc.display())) && line.contains("--resume"),
        "{line}"
    );
    assert_eq!(
        vbpr::agent::AgentConfig::load(vbpr::agent::Algo::Drqbc, Some(&drqbc))
            .unwrap()
            .steps,
        4
    );
    let scratch = runs.iter().find(|r| r.name() == "drqbc").unwrap();
    assert!(command_line("vbpr", scratch).contains("--encoder scratch"));
    assert!("ppo".parse::<Method>().is_err());
    let bad = SweepConfig {
        train: serde_json::json!({"stpes": 4}).as_object().unwrap().clone(),
        ..config()
    };
    let err = format!("{:#}", expand(&bad, out).unwrap_err());
    assert!(err.contains("unknown key 'stpes'"), "{err}");
}

/// Every command a sweep runs is a typed CLI command rendered by the command itself: it parses
/// back (so a renamed flag fails here, not in the middle of a study) and renders the same again.
/// The BPR paper's Figure-4 grid: every objective's encoder under DrQ+BC, BPR co-training and
/// the from-scratch baseline.
fn objectives_config() -> SweepConfig {
    SweepConfig {
        methods: [
            "drqbc",
            "bpr+drqbc",
            "driml+drqbc",
            "homer+drqbc",
            "curl+drqbc",
            "inverse+drqbc",
            "sgi+drqbc",
            "bpr-cotrain+drqbc",
        ]
        .iter()
        .map(|m| m.parse().unwrap())
        .collect(),
        ..config()
    }
}

#[test]
fn objective_methods_expand_to_their_own_pretraining_and_cotraining() {
    let dir = temp_dir("sweep-objectives");
    let mut cfg = objectives_config();
    cfg.datasets.truncate(1);
    let runs = expand(&cfg, &dir).unwrap();
    let pre: Vec<String> = runs
        .iter()
        .filter(|r| r.kind() == RunKind::Pretrain && r.seed == 0)
        .map(|r| r.name())
        .collect();
    assert_eq!(pre, ["bpr", "driml", "homer", "curl", "inverse", "sgi"]);
    for r in runs.iter().filter(|r| r.kind() == RunKind::Train) {
        let line = command_line("vbpr", r);
        match r.name().split_once('+') {
            Some(("bpr-cotrain", _)) => {
                assert!(r.needs().is_none(), "{line}");
                assert!(line.contains("--encoder scratch --cotrain bpr"), "{line}");
            }
            Some((objective, _)) => {
                let p = &runs[r.needs().unwrap()];
                assert_eq!((p.name().as_str(), p.seed), (objective, r.seed));
                let pline = command_line("vbpr", p);
                assert_eq!(
                    pline.contains(&format!("--objective {objective}")),
                    objective != "bpr",
                    "{pline}"
                );
                assert!(line.contains(&format!("--encoder {}", p.out.display())));
            }
            None => assert!(line.contains("--encoder scratch") && !line.contains("--cotrain")),
        }
    }
    for bad in ["foo+drqbc", "bpr-cotrain+bc", "sgi+ppo"] {
        assert!(bad.parse::<Method>().is_err(), "{bad}");
    }
    let m: Method = "bpr-release+drqcql".parse().unwrap();
    assert_eq!(m.name(), "bpr-release+drqcql");
}

#[test]
fn sweep_commands_parse_back_through_the_real_cli() {
    use clap::Parser;
    use vbpr::cli::{Cli, Command};
    let dir = temp_dir("sweep-argv");
    let runs = expand(&config(), &dir).unwrap();
    let objective_runs = expand(&objectives_config(), &dir.join("objectives")).unwrap();
    for run in runs.into_iter().chain(objective_runs) {
        let argv = std::iter::once("vbpr".to_string()).chain(run.args.iter().cloned());
        let cli = Cli::try_parse_from(argv).unwrap_or_else(|e| panic!("{:?}: {e}", run.args));
        let again = match &cli.command {
            Command::Pretrain(c) => {
                assert_eq!(run.kind(), RunKind::Pretrain);
                assert_eq!(c.run.out.as_ref(), Some(&run.out));
                c.argv()
            }
            Command::Train(c) => {
                assert_eq!(run.kind(), RunKind::Train);
                assert_eq!(c.run.seed, Some(run.seed));
                assert_eq!(c.algo, vbpr::cli::train::TrainAlgo::Drqbc);
                let modes = c.config().unwrap().eval_distractions;
                // Typed in the config, each the dataset's own level.
                let labels: Vec<String> = modes.iter().map(|d| d.label()).collect();
                let level = if run.dataset.ends_with("_easy") {
                    "easy"
                } else {
                    "hard"
                };
                let want = [
                    "none".to_string(),
                    format!("train:{level}"),
                    format!("test:{level}"),
                ];
                assert_eq!(labels, want, "{labels:?}");
                c.argv()
            }
            other => panic!("unexpected command {other:?}"),
        };
        assert_eq!(again, run.args);
    }
}

#[test]
fn interrupted_sweep_resumes_by_skipping_finished_runs() {
    let dir = temp_dir("sweep-resume");
    let log = dir.join("calls.log");
    let fake = dir.join("fake-vbpr");
    std::fs::write(
        &fake,
        format!("#!/bin/bash\necho \"$*\" >> {}\necho \"threads=${{RAYON_NUM_THREADS:-unset}}\"\nwhile [ $# -gt 0 ]; do if [ \"$1\" = --out ]; then mkdir -p \"$2\"; echo '{{}}' > \"$2/summary.json\"; fi; shift; done\n", log.display()),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let runs = expand(&config(), &dir.join("sweep")).unwrap();
    assert_eq!(run_local(&runs, 2, &fake, true).unwrap(), (12, 0));
    assert_eq!(read_text(&log).lines().count(), 12);
    // Interrupt: one run has no summary yet; the rerun does only that one.
    let victim = runs
        .iter()
        .find(|r| r.kind() == RunKind::Train && r.seed == 1)
        .unwrap();
    std::fs::remove_file(victim.out.join("summary.json")).unwrap();
    assert_eq!(run_local(&runs, 2, &fake, true).unwrap(), (1, 11));
    let calls = read_text(&log);
    assert_eq!(calls.lines().count(), 13);
    assert!(calls
        .lines()
        .last()
        .unwrap()
        .contains(&victim.out.display().to_string()));
    // Two jobs at once share the cores (unless the user set the count), and the rerun's
    // output is appended to the run's log after the first attempt's.
    let want = match std::env::var("RAYON_NUM_THREADS") {
        Ok(n) => n,
        Err(_) => {
            let cores = std::thread::available_parallelism().unwrap().get();
            (cores / 2).max(1).to_string()
        }
    };
    let victim_log = read_text(&victim.out.join("log.txt"));
    let attempts: Vec<&str> = victim_log
        .lines()
        .filter(|l| l.starts_with("== ") && !l.contains("exit status"))
        .collect();
    let ends = victim_log
        .lines()
        .filter(|l| l.starts_with("== ") && l.ends_with(": exit status 0"))
        .count();
    assert_eq!(ends, 2, "{victim_log}");
    assert_eq!(attempts.len(), 2, "{victim_log}");
    assert!(
        attempts.iter().all(|l| l.contains("vbpr train")),
        "{victim_log}"
    );
    assert_eq!(
        victim_log.matches(&format!("threads={want}\n")).count(),
        2,
        "{victim_log}"
    );
    assert_eq!(vbpr::sweep::local::threads_per_run(1, false), None);
    assert_eq!(vbpr::sweep::local::threads_per_run(4, true), None);
}

/// The sbatch scripts name the binary and every path absolutely, carry the profile's
/// resources per job kind, requeue on the interrupted exit status, and submit.sh makes each
/// agent run wait for its own pretraining task only (the runs that need none start at once).
#[test]
fn slurm_scripts_carry_resources_absolute_commands_and_per_run_dependencies() {
    let dir = temp_dir("slurm");
    let runs = expand(&config(), &dir.join("sweep")).unwrap();
    let profile: SlurmProfile = serde_json::from_value(serde_json::json!({
        "all": {"partition": "gpu", "account": "lab", "time": "12:00:00", "mem": "32G",
                "extra": ["--constraint=a100"]},
        "pretrain": {"cpus_per_task": 8, "gres": "gpu:1"},
        "train": {"cpus_per_task": 4, "time": "1-00:00:00"},
        "warn_seconds": 120
    }))
    .unwrap();
    let program = Path::new("/opt/vbpr/bin/vbpr");
    let out = dir.join("slurm");
    emit_slurm(
        &runs,
        &out,
        &SlurmTarget {
            program,
            workdir: &dir,
            profile: &profile,
            name: "t",
        },
    )
    .unwrap();
    let pre = read_text(&out.join("pretrain.sbatch"));
    let train = read_text(&out.join("train.sbatch"));
    for line in [
        "#SBATCH --array=0-3",
        "#SBATCH --partition=gpu",
        "#SBATCH --account=lab",
        "#SBATCH --time=12:00:00",
        "#SBATCH --cpus-per-task=8",
        "#SBATCH --mem=32G",
        "#SBATCH --gres=gpu:1",
        "#SBATCH --constraint=a100",
        "#SBATCH --requeue",
        "#SBATCH --signal=B:USR1@120",
        "#SBATCH --open-mode=append",
    ] {
        assert!(pre.lines().any(|l| l == line), "{line} not in:\n{pre}");
    }
    assert!(
        pre.contains(&format!("#SBATCH --chdir={}", dir.display())),
        "{pre}"
    );
    for line in [
        "#SBATCH --array=0-7",
        "#SBATCH --cpus-per-task=4",
        "#SBATCH --time=1-00:00:00",
        "#SBATCH --partition=gpu",
    ] {
        assert!(train.lines().any(|l| l == line), "{line} not in:\n{train}");
    }
    assert!(!train.contains("--gres"), "{train}");
    assert!(train.contains("RAYON_NUM_THREADS=\"$SLURM_CPUS_PER_TASK\""));
    assert!(
        train.contains("-eq 75 ]") && train.contains("scontrol requeue"),
        "{train}"
    );
    // One command per line, the binary named absolutely, every path argument absolute.
    let train_runs: Vec<&vbpr::sweep::SweepRun> =
        runs.iter().filter(|r| r.kind() == RunKind::Train).collect();
    let lines: Vec<String> = read_text(&out.join("train.txt"))
        .lines()
        .map(str::to_string)
        .collect();
    let expected: Vec<String> = train_runs
        .iter()
        .map(|r| command_line("/opt/vbpr/bin/vbpr", r))
        .collect();
    assert_eq!(lines, expected);
    for r in &runs {
        for w in r.args.windows(2) {
            let named = ["scratch", "random", "raw"].contains(&w[1].as_str());
            if ["--out", "--encoder", "--config", "--data-dir"].contains(&w[0].as_str()) && !named {
                assert!(Path::new(&w[1]).is_absolute(), "{} {}", w[0], w[1]);
            }
        }
    }
    let dirs: Vec<String> = read_text(&out.join("train.dirs"))
        .lines()
        .map(str::to_string)
        .collect();
    let want: Vec<String> = train_runs
        .iter()
        .map(|r| r.out.display().to_string())
        .collect();
    assert_eq!(dirs, want);
    // submit.sh runs `vbpr sweep --submit`; here against a fake sbatch and squeue on PATH that
    // log their arguments (sbatch answers job ids 100, 101, …; squeue lists $FAKE_QUEUE).
    let submit_sh = read_text(&out.join("submit.sh"));
    assert!(
        submit_sh.contains("sweep --submit") && submit_sh.contains(&out.display().to_string()),
        "{submit_sh}"
    );
    let bin = dir.join("fake-slurm");
    std::fs::create_dir_all(&bin).unwrap();
    let calls = dir.join("sbatch-calls.txt");
    let queue = dir.join("queue.txt");
    std::fs::write(&queue, "").unwrap();
    let script = |name: &str, body: String| {
        use std::os::unix::fs::PermissionsExt;
        let p = bin.join(name);
        std::fs::write(&p, body).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    };
    script(
        "sbatch",
        format!(
            "#!/bin/bash\n[ -n \"${{FAKE_SBATCH_FAIL:-}}\" ] && {{ echo 'sbatch: error: invalid partition specified: nope' >&2; exit 1; }}\n\
             n=$(cat {c}.n 2>/dev/null || echo 100); echo $((n + 1)) > {c}.n\n\
             echo \"$n $*\" >> {c}\necho \"$n;cluster\"\n",
            c = calls.display()
        ),
    );
    script("squeue", format!("#!/bin/bash\ncat {}\n", queue.display()));
    let submit = |fail: bool| {
        let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap());
        let mut c = vbpr();
        c.args(["sweep", "--submit"]).arg(&out).env("PATH", path);
        if fail {
            c.env("FAKE_SBATCH_FAIL", "1");
        }
        c.output().unwrap()
    };
    let o = submit(false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let logged = read_text(&calls);
    let pre_line = logged.lines().next().unwrap();
    assert!(
        pre_line.starts_with("100 --parsable --array=0,1,2,3 ")
            && pre_line.contains("/pretrain.sbatch"),
        "{logged}"
    );
    // Each submission reads its own frozen command lists (the scripts' argument).
    let sub = out.join("submissions/001");
    assert!(pre_line.ends_with(&sub.display().to_string()), "{pre_line}");
    assert_eq!(
        read_text(&sub.join("train.txt")),
        read_text(&out.join("train.txt"))
    );
    let pre_task = |k: usize| {
        runs[..k]
            .iter()
            .filter(|r| r.kind() == RunKind::Pretrain)
            .count()
    };
    // The array tasks an sbatch call submitted.
    let tasks_of = |l: &str| -> Vec<usize> {
        let list = l
            .split("--array=")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap();
        list.split(',').map(|t| t.parse().unwrap()).collect()
    };
    let mut waits = std::collections::BTreeMap::new();
    for line in logged.lines().filter(|l| l.contains("/train.sbatch")) {
        let dep = line
            .split("afterok:100_")
            .nth(1)
            .map(|d| d.split(' ').next().unwrap().parse::<usize>().unwrap());
        if dep.is_some() {
            assert!(line.contains("--kill-on-invalid-dep=yes"), "{line}");
        }
        for t in tasks_of(line) {
            assert!(waits.insert(t, dep).is_none(), "{logged}");
        }
    }
    assert_eq!(waits.len(), train_runs.len(), "{logged}");
    for (task, r) in train_runs.iter().enumerate() {
        assert_eq!(
            waits[&task],
            r.needs().map(pre_task),
            "{}: {logged}",
            r.out.display()
        );
    }
    // Both kinds of need occur: runs on raw pixels and on a pretraining.
    assert!(waits.values().any(Option::is_none) && waits.values().any(Option::is_some));
    let jobs = vbpr::metrics::read_jsonl(&out.join("jobs.jsonl")).unwrap();
    assert_eq!(jobs.len(), logged.lines().count());

    // A second submit while every task is queued adds nothing; with pretraining task 0 and
    // every train job of the first submission finished or gone, only what is left goes, and a
    // run needing the still-queued pretraining 1 waits for that task of job 100.
    let mut q = String::new();
    for j in &jobs {
        for t in j["tasks"].as_array().unwrap() {
            q += &format!("{}_{} PENDING\n", j["job"].as_str().unwrap(), t);
        }
    }
    std::fs::write(&queue, &q).unwrap();
    let o = submit(false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("nothing to submit"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert_eq!(read_text(&calls), logged, "a second submit called sbatch");
    std::fs::write(&queue, "100_1 RUNNING\n100_2 PENDING\n100_3 PENDING\n").unwrap();
    let first_pre = runs.iter().find(|r| r.kind() == RunKind::Pretrain).unwrap();
    std::fs::create_dir_all(&first_pre.out).unwrap();
    std::fs::write(first_pre.out.join("summary.json"), "{}").unwrap();
    let o = submit(false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let second: Vec<String> = read_text(&calls)
        .lines()
        .skip(logged.lines().count())
        .map(str::to_string)
        .collect();
    assert!(
        second.iter().all(|l| l.contains("/train.sbatch")),
        "no pretraining again: {second:?}"
    );
    assert!(
        second.iter().all(|l| l.ends_with("submissions/002")),
        "{second:?}"
    );
    let resubmitted: usize = second.iter().map(|l| tasks_of(l).len()).sum();
    assert_eq!(resubmitted, train_runs.len());
    for r in train_runs.iter().filter(|r| r.needs().is_some()) {
        let t = train_runs.iter().position(|x| x.out == r.out).unwrap();
        let line = second.iter().find(|l| tasks_of(l).contains(&t)).unwrap();
        match pre_task(r.needs().unwrap()) {
            0 => assert!(
                !line.contains("--dependency"),
                "finished pretraining 0 holds nothing: {line}"
            ),
            k => assert!(line.contains(&format!("afterok:100_{k} ")), "{line}"),
        }
    }
    // A refused sbatch (a partition that does not exist) is a non-zero exit with its words.
    std::fs::write(&queue, "").unwrap();
    let o = submit(true);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("invalid partition") && err.contains("nothing was submitted"),
        "{err}"
    );
    // Relative paths are refused, and so is a profile value that would break the script.
    let relative = SlurmTarget {
        program: Path::new("vbpr"),
        workdir: &dir,
        profile: &profile,
        name: "t",
    };
    let err = format!("{:#}", emit_slurm(&runs, &out, &relative).unwrap_err());
    assert!(err.contains("absolute paths"), "{err}");
    let bad = dir.join("bad-profile.json");
    std::fs::write(&bad, r#"{"train": {"partition": "gpu\n#SBATCH --x"}}"#).unwrap();
    let err = format!("{:#}", SlurmProfile::load(&bad).unwrap_err());
    assert!(
        err.contains("bad-profile.json") && err.contains("spans lines"),
        "{err}"
    );
    std::fs::write(&bad, r#"{"train": {"cpus": 4}}"#).unwrap();
    let err = format!("{:#}", SlurmProfile::load(&bad).unwrap_err());
    assert!(
        err.contains("bad-profile.json") && err.contains("cpus"),
        "{err}"
    );
    // A time limit no longer than the warning would requeue every task as it starts.
    std::fs::write(&bad, r#"{"all": {"time": "4:00"}, "warn_seconds": 300}"#).unwrap();
    let err = format!("{:#}", SlurmProfile::load(&bad).unwrap_err());
    assert!(err.contains("not longer than warn_seconds 300"), "{err}");
    // sbatch's own spelling of cpus_per_task, setup lines and a cap on running tasks.
    let good = dir.join("good-profile.json");
    std::fs::write(
        &good,
        r#"{"all": {"cpus-per-task": 2, "time": "1-00"}, "setup": ["module load cuda/12"], "max_running": 3}"#,
    )
    .unwrap();
    let p = SlurmProfile::load(&good).unwrap();
    assert_eq!(p.resources(RunKind::Train).cpus_per_task, Some(2));
    let capped = dir.join("capped");
    emit_slurm(
        &runs,
        &capped,
        &SlurmTarget {
            program,
            workdir: &dir,
            profile: &p,
            name: "t",
        },
    )
    .unwrap();
    let script = read_text(&capped.join("train.sbatch"));
    let (setup, run) = (
        script.find("module load cuda/12").unwrap(),
        script.find("eval \"exec $cmd\"").unwrap(),
    );
    assert!(setup < run, "{script}");
    let plan: serde_json::Value = vbpr::config::load_json(&capped.join("plan.json")).unwrap();
    assert_eq!(plan["max_running"], 3);
    for (t, secs) in [
        ("30", 1800),
        ("5:30", 330),
        ("01:00:00", 3600),
        ("2-00", 172800),
        ("1-02:03:04", 93784),
    ] {
        assert_eq!(vbpr::sweep::slurm::slurm_seconds(t), Some(secs), "{t}");
    }
    assert_eq!(vbpr::sweep::slurm::slurm_seconds("1:2:3:4"), None);
    // The shipped examples load, and ask for a GPU only in the GPU one.
    let cpu = SlurmProfile::load(&repo().join("configs/slurm-cpu.json")).unwrap();
    let gpu = SlurmProfile::load(&repo().join("configs/slurm-gpu.json")).unwrap();
    assert_eq!(cpu.resources(RunKind::Train).gres, None);
    assert_eq!(
        gpu.resources(RunKind::Pretrain).gres.as_deref(),
        Some("gpu:1")
    );
    assert_eq!(
        cpu.resources(RunKind::Pretrain).time.as_deref(),
        Some("12:00:00")
    );
    assert_eq!(
        cpu.resources(RunKind::Train).time.as_deref(),
        Some("2-00:00:00")
    );
}

#[test]
fn report_on_a_synthetic_sweep() {
    let dir = temp_dir("report");
    let mut cfg = config();
    cfg.datasets.truncate(1);
    let runs = expand(&cfg, &dir).unwrap();
    vbpr::config::write_json(&dir.join("sweep.json"), &runs).unwrap();
    // Baseline returns 100 + seed, BPR 200 + seed, at update 10 (and half of that at update 0);
    // seed 1 of BPR has not finished (no eval.jsonl).
    for r in runs.iter().filter(|r| r.kind() == RunKind::Train) {
        if r.name() == "bpr+drqbc" && r.seed == 1 {
            continue;
        }
        std::fs::create_dir_all(&r.out).unwrap();
        let base = if r.name() == "drqbc" { 100.0 } else { 200.0 } + r.seed as f64;
        let mut text = String::new();
        for (update, scale) in [(0, 0.5), (10, 1.0)] {
            for (mode, shift) in [("none", 0.0), ("train:easy", -10.0), ("test:easy", -20.0)] {
                for ep in 0..2 {
                    text.push_str(&format!("{{\"update\":{update},\"distraction\":\"{mode}\",\"episode\":{ep},\"return\":{}}}\n", (base + shift) * scale));
                }
            }
        }
        std::fs::write(r.out.join("eval.jsonl"), text).unwrap();
        std::fs::write(
            r.out.join("summary.json"),
            "{\"train_s\": 12.0, \"eval_s\": 3.0}",
        )
        .unwrap();
    }
    let report = table::collect(&dir).unwrap();
    let md = table::markdown(&report);
    assert!(md.contains("| easy | 100.5 (± 0.5) → **200.0 (± 0.0)** | 90.5 (± 0.5) → **190.0 (± 0.0)** | 80.5 (± 0.5) → **180.0 (± 0.0)** |"), "{md}");
    assert!(md.contains("Missing (1 runs"), "{md}");
    let bpr = report
        .aggregates
        .iter()
        .find(|a| a.method.name() == "bpr+drqbc")
        .unwrap();
    assert_eq!(bpr.runs, 3);
    assert!((bpr.mean.value - 19.0).abs() < 1e-9, "{:?}", bpr.mean);
    let csv = table::csv(&report);
    assert_eq!(csv.lines().count(), 1 + 3 * 3);
    let figures = table::plots(&report, &dir.join("figures")).unwrap();
    let names: Vec<String> = figures
        .iter()
        .map(|f| f.path.file_name().unwrap().to_string_lossy().to_string())
        .collect();
    // A learning curve per dataset × method, the Table-2 bars, aggregates, wall-clock.
    assert_eq!(figures.len(), 5, "{names:?}");
    let curve = figures
        .iter()
        .find(|f| f.path.to_string_lossy().ends_with("__drqbc.png"))
        .unwrap();
    assert!(
        curve.title.contains("drqbc") && curve.title.contains("2 seeds"),
        "{}",
        curve.title
    );
    // Three eval modes: three legend swatches in the upper-left legend box, curves drawn.
    check_figure(&curve.path, (800, 500), 3, Legend::UpperLeft);
    let bars = figures
        .iter()
        .find(|f| f.path.to_string_lossy().contains("table2__easy"))
        .unwrap();
    check_figure(&bars.path, (800, 500), 2, Legend::UpperRight);
    // The PNG also opens in Pillow (an independent decoder) with the right size.
    let out = std::process::Command::new(python())
        .args(["-c", "import sys; from PIL import Image; im = Image.open(sys.argv[1]); im.load(); print(im.size, im.mode)"])
        .arg(&curve.path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        "(800, 500) RGB"
    );
    // report.md embeds every figure by a path relative to the sweep directory.
    let md = table::markdown_with_figures(&report, &figures, &dir);
    for n in &names {
        assert!(md.contains(&format!("](figures/{n})")), "{n} not embedded");
    }
}

enum Legend {
    UpperLeft,
    UpperRight,
}

/// A figure is a PNG of `size` whose plot area is drawn on (non-white pixels in the middle),
/// whose title row has text, and whose legend box holds a solid swatch of each series' colour.
fn check_figure(path: &Path, size: (u32, u32), series: usize, legend: Legend) {
    let img = image::open(path).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), size, "{}", path.display());
    let (w, h) = size;
    let ink = |x0: u32, y0: u32, x1: u32, y1: u32| {
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 != [255, 255, 255])
            .count()
    };
    assert!(
        ink(0, 0, w, 30) > 200,
        "no title text in {}",
        path.display()
    );
    assert!(
        ink(w / 4, h / 4, 3 * w / 4, 3 * h / 4) > 500,
        "empty plot area in {}",
        path.display()
    );
    let (x0, x1) = match legend {
        Legend::UpperLeft => (60, w / 2),
        Legend::UpperRight => (w / 2, w),
    };
    for k in 0..series {
        assert!(
            swatch(&img, k, x0..x1).is_some(),
            "no legend swatch for series {k} in {}",
            path.display()
        );
    }
}

/// Where series `k`'s legend swatch is — the first 12 × 8 block of exactly its colour (lines
/// are 2 px wide) in the upper half, its left edge in `columns`.
fn swatch(img: &image::RgbImage, k: usize, columns: std::ops::Range<u32>) -> Option<(u32, u32)> {
    let (r, g, b) = vbpr::report::plot::PALETTE[k];
    let solid = |x: u32, y: u32| {
        (0..8).all(|dy| (0..12).all(|dx| img.get_pixel(x + dx, y + dy).0 == [r, g, b]))
    };
    (30..img.height() / 2)
        .flat_map(|y| (columns.start..columns.end - 12).map(move |x| (x, y)))
        .find(|&(x, y)| solid(x, y))
}

/// The legend sits in a strip kept above the curves: curves that fill the whole y range (as
/// Figure 1's hopper and walker2d panels do), with the pretraining's dotted line, leave no pixel
/// of their colours in the legend box's rows except its swatches.
#[test]
fn the_legend_covers_no_curve() {
    use vbpr::report::plot::{line_chart, Curve, LineChart};
    let dir = temp_dir("legend-strip");
    let wave = |phase: f64| -> Vec<(f64, f64)> {
        (0..=40)
            .map(|i| {
                (
                    i as f64 * 5000.0,
                    50.0 + 40.0 * (i as f64 * 0.7 + phase).sin(),
                )
            })
            .collect()
    };
    for vlines in [vec![], vec![100_000.0]] {
        let chart = LineChart {
            title: "hopper-medium-expert-v5 · td3bc".into(),
            x_label: "gradient updates".into(),
            y_label: "D4RL normalised score".into(),
            curves: vec![
                Curve::line("raw", &wave(0.0)),
                Curve::line("bpr", &wave(1.5)),
            ],
            vlines,
        };
        let path = dir.join("figure.png");
        line_chart(&path, &chart).unwrap();
        check_legend_strip(&path);
    }
}

/// No pixel of the first two series' colours in the legend box's rows except its swatches,
/// and the curves drawn below them.
fn check_legend_strip(path: &Path) {
    use vbpr::report::plot::PALETTE;
    let img = image::open(path).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    // Each series' swatch, in the upper left.
    let swatches: Vec<(u32, u32)> = (0..2)
        .map(|k| swatch(&img, k, 60..w / 2).expect("a legend swatch"))
        .collect();
    let left = swatches.iter().map(|s| s.0).min().unwrap();
    let bottom = swatches.iter().map(|s| s.1).max().unwrap() + 10 + 8;
    for &(r, g, b) in &PALETTE[..2] {
        for y in 30..bottom {
            for x in 0..w {
                let swatch = (left.saturating_sub(4)..left + 24).contains(&x);
                assert!(
                    swatch || img.get_pixel(x, y).0 != [r, g, b],
                    "a curve at ({x}, {y}) in the legend's rows (above {bottom})"
                );
            }
        }
    }
    // And the curves are drawn: their colour below the strip.
    let below = (bottom..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| img.get_pixel(x, y).0 == [PALETTE[0].0, PALETTE[0].1, PALETTE[0].2])
        .count();
    assert!(below > 300, "{below} curve pixels");
}

/// `vbpr plot RUN_DIR` draws a train run's curves from its metrics and eval lines.
#[test]
fn plot_command_draws_a_runs_curves() {
    let dir = temp_dir("plot-run");
    let mut metrics = String::new();
    for u in 1..=20u64 {
        let z = if u % 5 == 0 {
            format!(",\"zeta\":{},\"srank\":{}", 10 + u, 30 + u)
        } else {
            String::new()
        };
        metrics.push_str(&format!(
            "{{\"update\":{u},\"actor_loss\":{},\"critic_loss\":{},\"q_mean\":{},\"lambda\":0.5,\"sigma\":0.2,\"updates_per_s\":9.0,\"elapsed_s\":{u}{z}}}\n",
            -(u as f64) * 0.1,
            1.0 / u as f64,
            u as f64 * 0.3
        ));
    }
    std::fs::write(dir.join("metrics.jsonl"), metrics).unwrap();
    let mut evals = String::new();
    for u in [0u64, 10, 20] {
        for (d, base) in [("none", 100.0), ("train:easy:color", 60.0)] {
            for ep in 0..3 {
                evals.push_str(&format!(
                    "{{\"update\":{u},\"distraction\":\"{d}\",\"episode\":{ep},\"return\":{}}}\n",
                    base + u as f64 * 5.0 + ep as f64
                ));
            }
        }
    }
    std::fs::write(dir.join("eval.jsonl"), evals).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_vbpr"))
        .arg("plot")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let eval = dir.join("plots/eval.png");
    check_figure(&eval, (800, 500), 2, Legend::UpperLeft);
    let training = image::open(dir.join("plots/training.png")).unwrap();
    assert_eq!(training.width(), 3 * 520, "losses, Q/λ and ζ/srank panels");
    // A directory that is no run is one clear line.
    let empty = temp_dir("plot-empty");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_vbpr"))
        .arg("plot")
        .arg(&empty)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not a run directory"), "{err}");
}

#[test]
fn shipped_sweep_configs_expand() {
    for (file, runs) in [
        ("configs/sweep-distractions.json", 3 * 6 + 3 * 2 * 6),
        ("configs/sweep-small.json", 2 + 2 * 2),
        // Figure 1 at the CPU budget: BPR per dataset and seed, TD3+BC raw and on it.
        ("configs/sweep-d4rl-state-cpu.json", 5 * 3 + 5 * 2 * 3),
        // Figure 1 on D4RL-sized data: the expert and medium-expert sets of three
        // environments, 3 seeds, BPR and TD3+BC on raw state, on BPR and on a random encoder.
        ("configs/sweep-figure1-cpu.json", 6 * (3 + 3 * 3)),
        // CQL and EDAC with their own BPR encoders: two pretrainings, four agent runs.
        ("configs/sweep-cql-edac-cpu.json", 2 + 4),
        // CQL as its authors launched it: one pretraining, raw, BPR and random.
        ("configs/sweep-cql-authors-cpu.json", 1 + 3),
        // The paper's D4RL grid: 3 envs × 2 sets, 6 seeds, three backbones ± BPR, each
        // backbone's BPR encoder its authors' (three pretrainings per dataset and seed).
        ("configs/sweep-d4rl-state-paper.json", 3 * 6 * 6 + 6 * 6 * 6),
    ] {
        let cfg: SweepConfig = vbpr::config::load_json(&repo().join(file)).unwrap();
        let dir = temp_dir("shipped-sweep");
        assert_eq!(expand(&cfg, &dir).unwrap().len(), runs, "{file}");
    }
}

/// The Figure-4 layout: a return table per objective and the pretraining wall-clock per
/// objective (table and bar chart) from the sweep's pretraining summaries.
#[test]
fn report_compares_objectives_and_their_pretraining_wall_clock() {
    let dir = temp_dir("report-objectives");
    let mut cfg = objectives_config();
    cfg.datasets.truncate(1);
    cfg.methods.retain(|m| {
        ["drqbc", "bpr+drqbc", "sgi+drqbc", "bpr-cotrain+drqbc"].contains(&m.name().as_str())
    });
    let runs = expand(&cfg, &dir).unwrap();
    vbpr::config::write_json(&dir.join("sweep.json"), &runs).unwrap();
    for r in &runs {
        std::fs::create_dir_all(&r.out).unwrap();
        match r.kind() {
            RunKind::Pretrain => {
                // BPR 10 s + seed, SGI 25 s + seed, 3 updates each.
                let secs = if r.name() == "sgi" { 25.0 } else { 10.0 } + r.seed as f64;
                std::fs::write(
                    r.out.join("summary.json"),
                    format!("{{\"steps\": 3, \"seconds\": {secs}}}"),
                )
                .unwrap();
            }
            RunKind::Train => {
                let base = match r.name().as_str() {
                    "drqbc" => 100.0,
                    "bpr+drqbc" => 300.0,
                    "sgi+drqbc" => 200.0,
                    _ => 150.0,
                } + r.seed as f64;
                let text: String = ["none", "train:easy"]
                    .iter()
                    .map(|m| format!("{{\"update\":4,\"distraction\":\"{m}\",\"episode\":0,\"return\":{base}}}\n"))
                    .collect();
                std::fs::write(r.out.join("eval.jsonl"), text).unwrap();
            }
        }
    }
    let report = table::collect(&dir).unwrap();
    assert_eq!(report.pretraining.len(), 4);
    let md = table::markdown(&report);
    assert!(md.contains("Figure 4"), "{md}");
    assert!(
        md.contains("| method | Original | Dis. Train | seeds |"),
        "{md}"
    );
    assert!(
        md.contains("| bpr+drqbc | **300.5 (± 0.5)** | **300.5 (± 0.5)** | 2 |"),
        "{md}"
    );
    assert!(
        md.contains("| sgi+drqbc | 200.5 (± 0.5) | 200.5 (± 0.5) | 2 |"),
        "{md}"
    );
    assert!(md.contains("| bpr-cotrain+drqbc | 150.5 (± 0.5) |"), "{md}");
    assert!(
        md.contains("| sgi | 3 | 25.5 (± 0.5) | 2 | 2.43× |"),
        "{md}"
    );
    let figures = table::plots(&report, &dir.join("figures")).unwrap();
    let wall = figures
        .iter()
        .find(|f| f.path.ends_with("objectives_wall_clock.png"))
        .expect("the wall-clock figure");
    assert!(wall.title.contains("3 updates each"), "{}", wall.title);
    check_figure(&wall.path, (800, 500), 1, Legend::UpperRight);
    // A Table-2 sweep without other objectives has neither.
    let mut plain = config();
    plain.datasets.truncate(1);
    let plain_dir = temp_dir("report-no-objectives");
    let runs = expand(&plain, &plain_dir).unwrap();
    vbpr::config::write_json(&plain_dir.join("sweep.json"), &runs).unwrap();
    let report = table::collect(&plain_dir).unwrap();
    assert!(!table::markdown(&report).contains("Figure 4"));
}

/// A sweep of the D4RL half: the methods name state backbones, so every run is spelled with
/// `--obs state` (the baseline on `--encoder raw`, co-training from raw state too), a Minari
/// id lives in its folder name, the overrides are checked against the state configs, and
/// every command parses back through the real CLI into the settings the sweep asked for.
#[test]
fn a_state_sweep_spells_state_runs_that_parse_back() {
    use clap::Parser;
    use vbpr::cli::{Cli, Command};
    let dir = temp_dir("sweep-state");
    let methods = [
        "td3bc",
        "bpr+td3bc",
        "bpr+cql",
        "homer+edac",
        "bpr-cotrain+td3bc",
        "random+cql",
    ];
    let cfg = SweepConfig {
        name: "state".into(),
        datasets: vec![
            "halfcheetah-medium-expert-v5".into(),
            "mujoco/hopper/expert-v0".into(),
        ],
        data_dir: Some("data/d4rl".into()),
        methods: methods.iter().map(|m| m.parse().unwrap()).collect(),
        seeds: vec![0, 1],
        eval_modes: vec![],
        budget: None,
        device: None,
        pretrain: serde_json::from_str(r#"{"steps": 50}"#).unwrap(),
        train: serde_json::from_str(r#"{"steps": 100, "td3bc": {"alpha": 3.0}}"#).unwrap(),
        // Settings per dataset, laid over `train` (and over agent-state.json's EDAC table).
        train_by_dataset: serde_json::from_str(
            r#"{"mujoco/hopper/expert-v0": {"edac": {"num_critics": 20, "eta": 2.0}}}"#,
        )
        .unwrap(),
        sources: Default::default(),
        eval_workers: None,
        backgrounds: None,
    };
    let runs = expand(&cfg, &dir).unwrap();
    // Per dataset and seed: TD3+BC's bpr pretraining, the rlkit encoders CQL's and EDAC's
    // authors pair with them (bpr-for-cql, homer-for-edac), then the 6 methods (the random
    // encoder needs no pretraining run).
    assert_eq!(runs.len(), 3 * 2 * 2 + 6 * 2 * 2);
    let tags: std::collections::BTreeSet<String> = runs
        .iter()
        .filter(|r| r.needs().is_none() && r.method().is_none())
        .map(|r| r.name())
        .collect();
    assert_eq!(
        tags.into_iter().collect::<Vec<_>>(),
        ["bpr", "bpr-for-cql", "homer-for-edac"]
    );
    assert!(runs
        .iter()
        .filter(|r| r.dataset.starts_with("mujoco/"))
        .all(|r| r.out.starts_with(dir.join("expert-v0"))));
    for run in &runs {
        let argv = std::iter::once("vbpr".to_string()).chain(run.args.iter().cloned());
        let cli = Cli::try_parse_from(argv).unwrap_or_else(|e| panic!("{:?}: {e}", run.args));
        let again = match &cli.command {
            Command::Pretrain(c) => {
                assert_eq!(
                    c.obs,
                    Some(vbpr::cli::data::ObsKind::State),
                    "{:?}",
                    run.args
                );
                let s = c.state_config().unwrap();
                assert_eq!(s.steps, 50);
                let objective = c.objective.map(|o| o.name()).unwrap_or("bpr");
                let tag = match c.for_backbone {
                    Some(b) => format!("{objective}-for-{}", b.name()),
                    None => objective.to_string(),
                };
                assert_eq!(tag, run.name(), "{:?}", run.args);
                // The encoder each backbone's authors pretrain: TD3+BC's on normalised states,
                // CQL's and EDAC's rlkit one on raw states at their policy's rate.
                let (arch, lr, normalized) = match c.for_backbone.map(|b| b.name()) {
                    None => ("td3bc", 3e-4, true),
                    Some("cql") => ("rlkit", 1e-4, false),
                    Some(_) => ("rlkit", 3e-4, false),
                };
                assert_eq!(
                    (s.architecture.name(), s.lr, s.normalize_states),
                    (arch, lr, normalized),
                    "{:?}",
                    run.args
                );
                c.argv()
            }
            Command::Train(c) => {
                assert_eq!(
                    c.obs,
                    Some(vbpr::cli::data::ObsKind::State),
                    "{:?}",
                    run.args
                );
                let m = run.method().unwrap();
                assert_eq!(c.algo.name(), m.algo.name());
                let s = c.state_config().unwrap();
                assert_eq!((s.steps, s.td3bc.alpha, s.seed), (100, 3.0, run.seed));
                let hopper = run.dataset.starts_with("mujoco/hopper");
                assert_eq!(
                    (s.edac.num_critics, s.edac.eta),
                    // The sweep's own value for hopper; EDAC's table for halfcheetah-ME.
                    if hopper { (20, 2.0) } else { (10, 5.0) },
                    "{:?}",
                    run.args
                );
                match run.needs() {
                    Some(k) => {
                        assert_eq!(c.encoder.to_string(), runs[k].out.display().to_string());
                        assert_eq!(runs[k].dataset, run.dataset);
                    }
                    None if m.name() == "random+cql" => {
                        assert_eq!(c.encoder.to_string(), "random", "{:?}", run.args)
                    }
                    None => assert_eq!(c.encoder.to_string(), "raw", "{:?}", run.args),
                }
                assert_eq!(c.cotrain.is_some(), m.name() == "bpr-cotrain+td3bc");
                c.argv()
            }
            other => panic!("unexpected command {other:?}"),
        };
        assert_eq!(again, run.args);
    }

    // What cannot run on state is refused when the sweep is read, by name.
    for (bad, says) in [
        ("bpr-release+cql", "release layout"),
        ("curl+edac", "curl needs pixels"),
        ("sgi+td3bc", "sgi needs pixels"),
        ("bpr+ppo", "td3bc, cql or edac"),
    ] {
        let err = format!("{:#}", bad.parse::<Method>().unwrap_err());
        assert!(err.contains(says), "{bad}: {err}");
    }
    let mixed = SweepConfig {
        methods: vec!["td3bc".parse().unwrap(), "drqbc".parse().unwrap()],
        ..cfg.clone()
    };
    let err = format!("{:#}", expand(&mixed, &dir.join("mixed")).unwrap_err());
    assert!(err.contains("one sweep holds one kind"), "{err}");
    let distracted = SweepConfig {
        eval_modes: vec!["none".into()],
        ..cfg.clone()
    };
    let err = format!("{:#}", expand(&distracted, &dir.join("modes")).unwrap_err());
    assert!(err.contains("eval_modes"), "{err}");
    let misspelt = SweepConfig {
        train: serde_json::from_str(r#"{"td3bc": {"alpah": 3.0}}"#).unwrap(),
        ..cfg.clone()
    };
    let err = format!(
        "{:#}",
        expand(&misspelt, &dir.join("misspelt")).unwrap_err()
    );
    assert!(err.contains("alpah"), "{err}");
    let elsewhere = SweepConfig {
        train_by_dataset: serde_json::from_str(r#"{"hopper-expert-v5": {}}"#).unwrap(),
        ..cfg
    };
    let err = format!(
        "{:#}",
        expand(&elsewhere, &dir.join("elsewhere")).unwrap_err()
    );
    assert!(
        err.contains("'hopper-expert-v5', which is not one of its datasets"),
        "{err}"
    );
}

/// The sweeps shipped in curves/ still resume: their saved settings, read into today's sweep
/// config, show no change (a field added since must not count as one).
#[test]
fn shipped_sweeps_settings_read_back_unchanged() {
    for dir in [
        "objectives-cpu",
        "objectives-cpu-fidelity",
        "table2-cpu",
        "figure1-cpu",
        "cql-edac-cpu",
    ] {
        let path = repo().join("curves").join(dir).join("sweep-config.json");
        let saved: serde_json::Value = vbpr::config::load_json(&path).unwrap();
        let cfg: SweepConfig = serde_json::from_value(saved.clone()).unwrap();
        let diff = vbpr::sweep::grid::changed_settings(&saved, &cfg).unwrap();
        assert!(diff.is_empty(), "{dir}: {diff:?}");
    }
    // Documentation is not a setting: adding sources changes no run.
    let mut cfg = config();
    let saved = serde_json::to_value(&cfg).unwrap();
    cfg.sources.insert("seeds".into(), "why two".into());
    assert!(vbpr::sweep::grid::changed_settings(&saved, &cfg)
        .unwrap()
        .is_empty());
    cfg.train_by_dataset
        .insert(cfg.datasets[0].clone(), Default::default());
    assert!(!vbpr::sweep::grid::changed_settings(&saved, &cfg)
        .unwrap()
        .is_empty());
}

/// The local runner keeps its workers busy: agent runs that need no pretraining start while
/// pretrainings run, a run needing one starts only after it finished, and a run whose
/// pretraining failed is reported as skipped while the rest go on.
#[test]
fn a_local_sweep_starts_what_is_ready_and_waits_for_pretraining() {
    let dir = temp_dir("sweep-schedule");
    let log = dir.join("calls.log");
    let fake = dir.join("fake-vbpr");
    // Pretraining takes 0.6 s; the pretraining of dataset "…hard", seed 1 fails.
    std::fs::write(
        &fake,
        format!(
            "#!/bin/bash\nout=''; args=\"$*\"\nwhile [ $# -gt 0 ]; do [ \"$1\" = --out ] && out=\"$2\"; shift; done\n\
             echo \"start $out $(date +%s.%N)\" >> {log}\n\
             case \"$args\" in pretrain*) sleep 0.6;; esac\n\
             case \"$out\" in *hard/bpr-1) echo 'error: boom'; exit 3;; esac\n\
             mkdir -p \"$out\"; echo '{{}}' > \"$out/summary.json\"\n\
             echo \"end $out $(date +%s.%N)\" >> {log}\n",
            log = log.display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    // One dataset, three seeds: three pretrainings on two workers leave one free for a round.
    let mut cfg = config();
    cfg.datasets.remove(0);
    cfg.seeds = vec![0, 1, 2];
    let runs = expand(&cfg, &dir.join("sweep")).unwrap();
    let err = format!("{:#}", run_local(&runs, 2, &fake, true).unwrap_err());
    assert!(err.contains("2 sweep run(s) failed"), "{err}");
    assert!(
        err.contains("hard/bpr-drqbc-1: skipped, its pretraining did not finish"),
        "{err}"
    );
    let text = read_text(&log);
    let time = |what: &str, run: &std::path::Path| -> Option<f64> {
        text.lines()
            .find(|l| l.starts_with(what) && l.contains(&format!(" {} ", run.display())))
            .map(|l| l.rsplit(' ').next().unwrap().parse().unwrap())
    };
    let last_pretrain_end = runs
        .iter()
        .filter(|r| r.kind() == RunKind::Pretrain)
        .filter_map(|r| time("end", &r.out))
        .fold(0.0, f64::max);
    let scratch = runs
        .iter()
        .filter(|r| r.needs().is_none() && r.kind() == RunKind::Train);
    assert!(
        scratch
            .filter_map(|r| time("start", &r.out))
            .any(|t| t < last_pretrain_end),
        "no agent run on raw input started while pretraining ran:\n{text}"
    );
    for r in runs.iter().filter(|r| r.needs().is_some()) {
        let pre = &runs[r.needs().unwrap()];
        match (time("start", &r.out), time("end", &pre.out)) {
            (Some(start), Some(end)) => assert!(start >= end, "{}:\n{text}", r.out.display()),
            (None, None) => assert!(
                pre.out.to_string_lossy().ends_with("hard/bpr-1"),
                "{}",
                r.out.display()
            ),
            other => panic!("{}: {other:?}\n{text}", r.out.display()),
        }
    }
    // 8 of 9 started (the failed pretraining's agent did not), 7 finished.
    assert_eq!(text.lines().filter(|l| l.starts_with("start")).count(), 8);
    assert_eq!(runs.iter().filter(|r| r.is_done()).count(), 7);

    // `vbpr sweep --status` from the folders alone: the failed pretraining with its error
    // line (the fake wrote no run-status.json: the runner's log says it), its dependant not
    // started, everything else finished.
    vbpr::config::write_json(&dir.join("sweep/sweep.json"), &runs).unwrap();
    let out = vbpr()
        .args(["sweep", "--status"])
        .arg(dir.join("sweep"))
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{table}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        table.starts_with("9 runs: 7 finished, 0 running, 0 interrupted, 1 failed, 1 not started"),
        "{table}"
    );
    let row = |name: &str| {
        table
            .lines()
            .find(|l| l.contains(&format!("_hard {name}")))
            .unwrap_or_else(|| panic!("{name}:\n{table}"))
            .to_string()
    };
    assert!(row("bpr-1").starts_with("failed"), "{table}");
    assert!(
        row("bpr-1").contains("exit status 3: error: boom"),
        "{table}"
    );
    assert!(row("bpr+drqbc-1").starts_with("not started"), "{table}");
    assert!(row("bpr+drqbc-2").starts_with("finished"), "{table}");
    let json = vbpr()
        .args(["sweep", "--format", "json", "--status"])
        .arg(dir.join("sweep"))
        .output()
        .unwrap();
    let states: Vec<String> = String::from_utf8_lossy(&json.stdout)
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["state"]
                .as_str()
                .unwrap()
                .to_string()
        })
        .collect();
    assert_eq!(states.len(), 9);
    assert_eq!(states.iter().filter(|s| *s == "finished").count(), 7);
    assert_eq!(states.iter().filter(|s| *s == "not_started").count(), 1);
}

/// The task script itself, run by bash as SLURM runs it (its environment, a fake `scontrol` on
/// PATH logging its arguments, a stand-in run that checkpoints and exits 75 on SIGTERM): the
/// time-limit warning (USR1) requeues the job while it has been restarted fewer than
/// `max_requeues` times, not once it has; a failed `scontrol requeue` exits 75 so no dependant
/// starts; a SIGTERM of its own (scancel) is never requeued; a run that ends 0 is not either.
#[test]
fn the_task_script_requeues_a_warned_run_up_to_max_requeues_and_never_a_cancelled_one() {
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let dir = temp_dir("slurm-requeue");
    let runs = expand(&config(), &dir.join("sweep")).unwrap();
    let profile: SlurmProfile =
        serde_json::from_value(serde_json::json!({"warn_seconds": 60, "max_requeues": 2})).unwrap();
    let out = dir.join("slurm");
    emit_slurm(
        &runs,
        &out,
        &SlurmTarget {
            program: Path::new("/opt/vbpr/bin/vbpr"),
            workdir: &dir,
            profile: &profile,
            name: "t",
        },
    )
    .unwrap();
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let scontrol = bin.join("scontrol");
    std::fs::write(
        &scontrol,
        format!(
            "#!/bin/sh\necho \"$@\" >> {}\nexit \"${{FAKE_SCONTROL_RC:-0}}\"\n",
            dir.join("scontrol.log").display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(
        &scontrol,
        std::os::unix::fs::PermissionsExt::from_mode(0o755),
    )
    .unwrap();
    // case: (signal to the task script or none, restart count, scontrol's status)
    //   → (exit status, what log.txt says, whether scontrol was asked to requeue)
    type Case = (Option<i32>, u32, i32, i32, &'static str, bool);
    let cases: [Case; 5] = [
        (Some(libc::SIGUSR1), 0, 0, 0, "requeueing job 8", true),
        (
            Some(libc::SIGUSR1),
            2,
            0,
            75,
            "interrupted 2 times; not requeued again",
            false,
        ),
        (
            Some(libc::SIGUSR1),
            1,
            1,
            75,
            "scontrol requeue failed: exiting 75",
            true,
        ),
        (
            Some(libc::SIGTERM),
            0,
            0,
            75,
            "stopped by SIGTERM (scancel or a preemption): not requeued",
            false,
        ),
        (None, 0, 0, 0, "exit status 0", false),
    ];
    for (i, (signal, restarts, scontrol_rc, want_rc, words, requeued)) in
        cases.into_iter().enumerate()
    {
        let sub = dir.join(format!("sub-{i}"));
        let run = dir.join(format!("run-{i}"));
        std::fs::create_dir_all(&sub).unwrap();
        // The stand-in run: says it started, then on SIGTERM "checkpoints" and exits 75; with
        // no signal coming it ends 0 by itself.
        let body = if signal.is_some() {
            "trap 'echo checkpointed; exit 75' TERM; echo started; while :; do sleep 0.05; done"
        } else {
            "echo started; exit 0"
        };
        std::fs::write(sub.join("train.txt"), format!("sh -c \"{body}\"\n")).unwrap();
        std::fs::write(sub.join("train.dirs"), format!("{}\n", run.display())).unwrap();
        std::fs::remove_file(dir.join("scontrol.log")).ok();
        let mut child = Command::new("bash")
            .arg(out.join("train.sbatch"))
            .arg(&sub)
            .env(
                "PATH",
                format!("{}:{}", bin.display(), std::env::var("PATH").unwrap()),
            )
            .env("SLURM_ARRAY_TASK_ID", "0")
            .env("SLURM_ARRAY_JOB_ID", "7")
            .env("SLURM_JOB_ID", "8")
            .env("SLURM_RESTART_COUNT", restarts.to_string())
            .env("FAKE_SCONTROL_RC", scontrol_rc.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        if let Some(sig) = signal {
            let start = Instant::now();
            // Its own line (the log's header line quotes the command, "started" included).
            while !read_text_or_empty(&run.join("log.txt"))
                .lines()
                .any(|l| l == "started")
            {
                assert!(
                    start.elapsed() < Duration::from_secs(20),
                    "case {i}: never started"
                );
                std::thread::sleep(Duration::from_millis(20));
            }
            // SAFETY: kill(2) on our own child (the task script).
            unsafe { libc::kill(child.id() as libc::pid_t, sig) };
        }
        let status = child.wait().unwrap();
        let mut stdout = String::new();
        std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut stdout).unwrap();
        let log = read_text(&run.join("log.txt"));
        assert_eq!(status.code(), Some(want_rc), "case {i}: {log}\n{stdout}");
        assert!(
            log.contains(words) || stdout.contains(words),
            "case {i}: {log}\n{stdout}"
        );
        if signal.is_some() {
            assert!(
                log.lines().any(|l| l == "checkpointed"),
                "case {i}: the run never saw SIGTERM: {log}"
            );
        }
        let asked = read_text_or_empty(&dir.join("scontrol.log"));
        assert_eq!(
            asked.trim() == "requeue 8",
            requeued,
            "case {i}: scontrol got {asked:?}"
        );
    }
}

fn read_text_or_empty(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}
