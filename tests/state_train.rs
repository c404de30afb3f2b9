//! The D4RL half end to end through the binary: a D4RL file written by vbpr's writer reads back
//! in h5py with D4RL's keys and dtypes and in vbpr's reader as `qlearning_dataset` would;
//! `vbpr pretrain --obs state` and `vbpr train --obs state --algo td3bc` on raw state and on the
//! pretrained encoder, `--algo cql` and `--algo edac`, evaluated in Gymnasium's HalfCheetah-v5 with D4RL
//! normalised scores; a run stopped and resumed gives the same losses and evaluations as one
//! that was not; `vbpr report --obs state` draws and tabulates them; `vbpr sweep` runs a grid
//! of them, skips what finished and hands it to the report.

mod common;

use common::*;
use serde_json::Value;
use std::path::Path;
use vbpr::data::state::StateDataset;
use vbpr::data::state_writer::{write_d4rl_hdf5, D4rlRows};

#[test]
fn d4rl_files_written_by_vbpr_read_back_in_h5py_and_as_qlearning_dataset() {
    let dir = temp_dir("state-writer");
    let path = dir.join("halfcheetah_medium-v5.hdf5");
    let rows = write_state_dataset(&path, 20);
    let ds = StateDataset::load(&path).unwrap();
    // Two timeout rows are dropped; the terminal row is kept with done = 1.
    assert_eq!(ds.len(), rows.len() - 2);
    assert_eq!(ds.dones.iter().filter(|&&d| d == 1.0).count(), 1);
    assert_eq!(ds.episode_returns.len(), 3);
    assert_eq!(ds.observations[..17], rows.observations[..17]);
    assert_eq!(ds.next_observations[..17], rows.observations[17..34]);
    let script = "import h5py, json, sys\n\
        f = h5py.File(sys.argv[1], 'r')\n\
        print(json.dumps({k: [list(f[k].shape), f[k].dtype.str] for k in f.keys()}))\n\
        print(json.dumps([int(f['terminals'][:].sum()), int(f['timeouts'][:].sum()), float(f['observations'][0, 0])]))";
    let out = std::process::Command::new(python())
        .args(["-c", script])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    let keys: Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    let n = rows.len() as u64;
    assert_eq!(keys["observations"], serde_json::json!([[n, 17], "<f4"]));
    assert_eq!(
        keys["next_observations"],
        serde_json::json!([[n, 17], "<f4"])
    );
    assert_eq!(keys["actions"], serde_json::json!([[n, 6], "<f4"]));
    assert_eq!(keys["rewards"], serde_json::json!([[n], "<f4"]));
    assert_eq!(keys["terminals"][0], serde_json::json!([n]));
    let counts: Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    assert_eq!(counts[0], 1);
    assert_eq!(counts[1], 2);
    assert!((counts[2].as_f64().unwrap() - rows.observations[0] as f64).abs() < 1e-7);
}

fn jsonl(path: &Path) -> Vec<Value> {
    read_text(path)
        .lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("wall_s");
            v
        })
        .collect()
}

/// Run the binary; returns its stderr.
fn run(args: &[&str]) -> String {
    let out = vbpr().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "vbpr {args:?}: {err}");
    err
}

/// `vbpr train --obs state FLAGS` for `total` updates straight into `<dir>/<name>-straight`, and
/// for `half` then resumed to `total` into `<dir>/<name>-resumed`; asserts both wrote the same
/// losses and evaluations (wall times aside) and returns the straight run's folder.
fn straight_and_resumed(
    dir: &Path,
    name: &str,
    total: &str,
    half: &str,
    flags: &[&str],
    ds: &[&str],
) -> std::path::PathBuf {
    let train = |out: &Path, steps: &str, resume: bool| {
        let out = out.to_str().unwrap().to_string();
        let mut a: Vec<&str> = vec!["train", "--obs", "state", "--steps", steps, "--out", &out];
        a.extend_from_slice(flags);
        a.extend_from_slice(ds);
        if resume {
            a.push("--resume");
        }
        run(&a)
    };
    let (straight, resumed) = (
        dir.join(format!("{name}-straight")),
        dir.join(format!("{name}-resumed")),
    );
    train(&straight, total, false);
    train(&resumed, half, false);
    let first_half: Vec<Vec<Value>> = ["metrics.jsonl", "eval.jsonl"]
        .iter()
        .map(|f| jsonl(&resumed.join(f)))
        .collect();
    // A resume, not a restart from update 0 (which fixed seeds would make look the same).
    let err = train(&resumed, total, true);
    assert!(
        err.contains(&format!("resuming at update {half}")),
        "{name}: no resume at {half}: {err}"
    );
    for (file, before) in ["metrics.jsonl", "eval.jsonl"].iter().zip(&first_half) {
        let after = jsonl(&resumed.join(file));
        assert_eq!(
            &after[..before.len()],
            &before[..],
            "{name}: {file}'s first half changed"
        );
        assert!(after.len() > before.len(), "{name}: {file} did not grow");
    }
    for file in ["metrics.jsonl", "eval.jsonl"] {
        assert_eq!(
            jsonl(&straight.join(file)),
            jsonl(&resumed.join(file)),
            "{name}: {file} after a resume"
        );
    }
    straight
}

/// The dataset every state test trains on (HalfCheetah's widths, actions a function of the
/// state), and a BPR encoder pretrained on it once per test process (1000 updates, a line every
/// 250): `(folder, data dir, the common dataset flags, the encoder's folder)`.
struct StateFixture {
    dir: std::path::PathBuf,
    data: String,
    bpr: std::path::PathBuf,
}

impl StateFixture {
    fn ds(&self) -> [&str; 7] {
        [
            "--dataset",
            "halfcheetah-medium-v5",
            "--data-dir",
            &self.data,
            "--quiet",
            "--device",
            "cpu",
        ]
    }

    /// A fresh folder of its own for one test.
    fn folder(&self, name: &str) -> std::path::PathBuf {
        let d = self.dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}

fn state_fixture() -> &'static StateFixture {
    static FIXTURE: std::sync::OnceLock<StateFixture> = std::sync::OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = temp_dir("state-train").keep();
        let data = dir.join("data");
        write_state_dataset(&data.join("halfcheetah_medium-v5.hdf5"), 300);
        let fixture = StateFixture {
            bpr: dir.join("bpr"),
            data: data.to_str().unwrap().to_string(),
            dir,
        };
        let every_250 = fixture.dir.join("pretrain-every-250.json");
        std::fs::write(&every_250, r#"{"log_every": 250}"#).unwrap();
        let flags = [
            "pretrain",
            "--obs",
            "state",
            "--steps",
            "1000",
            "--batch-size",
            "32",
            "--config",
            every_250.to_str().unwrap(),
            "--out",
            fixture.bpr.to_str().unwrap(),
        ];
        run(&[&flags[..], &fixture.ds()[..]].concat());
        fixture
    })
}

/// `--steps 400 … --eval-every 200 --eval-episodes 2`-style flags shared by the agent tests.
fn agent_flags(dir: &Path) -> Vec<String> {
    let cfg = dir.join("log.json");
    std::fs::write(&cfg, r#"{"log_every": 100}"#).unwrap();
    [
        "--batch-size",
        "32",
        "--eval-every",
        "200",
        "--eval-episodes",
        "2",
        "--config",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([cfg.to_str().unwrap().to_string()])
    .collect()
}

/// BPR on state: its card, ζ and srank on the held batch, and a loss that falls well below
/// chance on data whose actions depend on the state.
#[test]
fn bpr_on_state_learns_the_datas_actions() {
    let f = state_fixture();
    let card: Value = serde_json::from_str(&read_text(&f.bpr.join("state_encoder.json"))).unwrap();
    assert_eq!(card["obs_dim"], 17);
    assert_eq!(card["objective"], "bpr");
    assert_eq!(
        (card["architecture"].as_str(), card["paired_with"].as_str()),
        (Some("td3bc"), Some("td3bc"))
    );
    let lines = jsonl(&f.bpr.join("metrics.jsonl"));
    let zeta = lines[0]["zeta"].as_u64().unwrap();
    assert!(
        (1..=256).contains(&zeta) && lines[0]["srank"].as_u64().unwrap() <= 256,
        "{}",
        lines[0]
    );
    let losses: Vec<f64> = lines.iter().map(|l| l["loss"].as_f64().unwrap()).collect();
    // The fixture's actions are a function of the state: BPR's loss must fall well below
    // chance (2/|A| = 0.33 for a prediction unrelated to the action's direction).
    assert_eq!(losses.len(), 4);
    assert!(losses.iter().all(|l| l.is_finite()), "{losses:?}");
    assert!(
        losses[3] < 0.2 && losses[3] < 0.6 * losses[0],
        "BPR loss {losses:?} did not fall well below chance (0.33)"
    );
}

/// The inverse-model loss of the best constant prediction on the state fixture's data: the
/// mean over its rows of ‖a − ā‖₂ (the fixture's file is written from the same seed).
fn chance_inverse_loss(dir: &Path) -> f64 {
    let rows = write_state_dataset(&dir.join("same-rows.hdf5"), 300);
    let n = rows.len();
    let a = rows.action_dim;
    let mean: Vec<f64> = (0..a)
        .map(|j| (0..n).map(|i| rows.actions[i * a + j] as f64).sum::<f64>() / n as f64)
        .collect();
    (0..n)
        .map(|i| {
            (0..a)
                .map(|j| (rows.actions[i * a + j] as f64 - mean[j]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum::<f64>()
        / n as f64
}

/// The inverse model and HOMER on state: the same encoder, each its own card, each learning
/// what the fixture holds; an objective that needs pixels is refused by name.
#[test]
fn state_baseline_objectives_train_and_pixel_ones_are_refused() {
    let f = state_fixture();
    let dir = f.folder("objectives");
    let every_100 = dir.join("every-100.json");
    std::fs::write(&every_100, r#"{"log_every": 100}"#).unwrap();
    for objective in ["inverse", "homer"] {
        let out = dir.join(objective);
        let flags = [
            "pretrain",
            "--obs",
            "state",
            "--objective",
            objective,
            "--steps",
            "400",
            "--batch-size",
            "32",
            "--config",
            every_100.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        run(&[&flags[..], &f.ds()[..]].concat());
        let card: Value =
            serde_json::from_str(&read_text(&out.join("state_encoder.json"))).unwrap();
        assert_eq!(
            (card["objective"].as_str(), card["feature_dim"].as_u64()),
            (Some(objective), Some(256))
        );
        let losses: Vec<f64> = jsonl(&out.join("metrics.jsonl"))
            .iter()
            .map(|l| l["loss"].as_f64().unwrap())
            .collect();
        assert_eq!(losses.len(), 4, "{objective}");
        assert!(
            losses.iter().all(|l| l.is_finite()),
            "{objective}: {losses:?}"
        );
        // Each against its own chance level on this data: the inverse model against the
        // best constant guess (mean ‖a − ā‖₂ over the fixture's actions, which are a function
        // of the state), HOMER against InfoNCE's ln(batch) (s' follows from s and a).
        let chance = match objective {
            "inverse" => chance_inverse_loss(&dir),
            _ => (32f64).ln(),
        };
        assert!(
            losses[3] < 0.5 * chance && losses[3] < losses[0],
            "{objective}: {losses:?} did not fall well below chance {chance:.3}"
        );
    }
    let out = vbpr()
        .args([
            "pretrain",
            "--obs",
            "state",
            "--objective",
            "curl",
            "--steps",
            "5",
            "--out",
        ])
        .arg(dir.join("curl"))
        .args(f.ds())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("curl needs pixels"),
        "{err}"
    );
}

/// TD3+BC on raw state (400 updates straight, and 200 then resumed) with D4RL normalised scores,
/// and on the frozen BPR encoder (its layers in the policy file); then `vbpr report --obs state`
/// on the runs: Figure 1's rows, the BPR curve after its 1000 pretraining updates, and the
/// resumed run ending where the straight one does.
#[test]
fn td3bc_on_state_evaluates_resumes_exactly_and_reports() {
    let f = state_fixture();
    let dir = f.folder("td3bc");
    let common = agent_flags(&dir);
    let common: Vec<&str> = common.iter().map(String::as_str).collect();
    let flags = [&["--algo", "td3bc", "--encoder", "raw"][..], &common[..]].concat();
    let straight = straight_and_resumed(&dir, "raw", "400", "200", &flags, &f.ds());
    let e1 = jsonl(&straight.join("eval.jsonl"));
    assert_eq!(e1.len(), 2);
    let line = &e1[1];
    assert_eq!(line["env"], "HalfCheetah-v5");
    let ret = line["returns"][0].as_f64().unwrap();
    let score = line["normalized_scores"][0].as_f64().unwrap();
    assert!((score - 100.0 * (ret + 280.178953) / (12135.0 + 280.178953)).abs() < 1e-9);

    let on_bpr = dir.join("on-bpr");
    let flags = [
        &[
            "train",
            "--obs",
            "state",
            "--algo",
            "td3bc",
            "--encoder",
            f.bpr.to_str().unwrap(),
            "--steps",
            "200",
            "--out",
            on_bpr.to_str().unwrap(),
        ][..],
        &common[..],
        &f.ds()[..],
    ]
    .concat();
    run(&flags);
    assert_eq!(jsonl(&on_bpr.join("eval.jsonl")).len(), 1);
    let cfg: Value = serde_json::from_str(&read_text(&on_bpr.join("config.json"))).unwrap();
    assert_eq!(cfg["encoder_card"]["feature_dim"], 256);
    let policy: Value =
        serde_json::from_str(&read_text(&on_bpr.join("state_policy.json"))).unwrap();
    assert_eq!(
        policy["mlp"]["layers"].as_array().unwrap().len(),
        6,
        "encoder + actor layers"
    );

    run(&["report", "--obs", "state", dir.to_str().unwrap()]);
    let rows: Value = serde_json::from_str(&read_text(&dir.join("report.json"))).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2, "td3bc raw, td3bc on BPR: {rows:?}");
    let bpr_row = rows.iter().find(|r| r["encoder"] == "bpr").unwrap();
    assert_eq!(
        (
            bpr_row["seeds"].as_u64(),
            bpr_row["pretrain_updates"].as_u64()
        ),
        (Some(1), Some(1000))
    );
    let raw_row = rows.iter().find(|r| r["encoder"] == "raw").unwrap();
    assert_eq!(raw_row["seeds"], 2);
    assert_eq!(
        raw_row["final_std"], 0.0,
        "a resumed run ends where the straight one does"
    );
    assert!(dir
        .join("figures/halfcheetah-medium-v5-td3bc.png")
        .is_file());
    // per-seed.csv: one row per run, each run's last evaluation as its eval.jsonl has it.
    let csv = read_text(&dir.join("per-seed.csv"));
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 3, "raw twice, BPR once: {csv}");
    assert!(rows.iter().all(|r| r.len() == header.len()), "{csv}");
    let bpr = rows.iter().find(|r| r[col("state")] == "bpr").unwrap();
    let last = jsonl(&on_bpr.join("eval.jsonl")).pop().unwrap();
    let scores = last["normalized_scores"].as_array().unwrap();
    let want = scores.iter().map(|v| v.as_f64().unwrap()).sum::<f64>() / scores.len() as f64;
    let got: f64 = bpr[col("last_eval")].parse().unwrap();
    assert!(
        (got - want).abs() < 1e-6,
        "last_eval {got} vs {want}: {csv}"
    );
    assert_eq!(bpr[col("agent_updates")], "200", "{csv}");
}

/// CQL on raw state: resumed equals straight (its α, α', critic, policy and their optimizers
/// are in the checkpoint), and the regulariser is logged.
#[test]
fn cql_on_state_resumes_exactly() {
    let f = state_fixture();
    let dir = f.folder("cql");
    let flags = [
        "--algo",
        "cql",
        "--encoder",
        "raw",
        "--batch-size",
        "8",
        "--eval-every",
        "3",
        "--eval-episodes",
        "1",
    ];
    let c1 = straight_and_resumed(&dir, "cql", "6", "3", &flags, &f.ds());
    let m1 = jsonl(&c1.join("metrics.jsonl"));
    assert_eq!(m1.len(), 2);
    assert!(m1[1]["cql"].as_f64().unwrap().is_finite());
}

/// EDAC on the frozen BPR encoder: its ensemble, α and optimizers resume exactly, the
/// diversity term is logged, and the run's config holds only EDAC's section.
#[test]
fn edac_on_bpr_resumes_exactly() {
    let f = state_fixture();
    let dir = f.folder("edac");
    let flags = [
        "--algo",
        "edac",
        "--encoder",
        f.bpr.to_str().unwrap(),
        "--batch-size",
        "8",
        "--eval-every",
        "3",
        "--eval-episodes",
        "1",
    ];
    let x1 = straight_and_resumed(&dir, "edac-bpr", "6", "3", &flags, &f.ds());
    let m1 = jsonl(&x1.join("metrics.jsonl"));
    assert!(m1
        .iter()
        .all(|l| l["q_diversity"].as_f64().is_some_and(f64::is_finite)));
    let cfg: Value = serde_json::from_str(&read_text(&x1.join("config.json"))).unwrap();
    assert_eq!(cfg["agent"]["edac"]["num_critics"], 10);
    assert!(cfg["agent"].get("cql").is_none() && cfg["agent"].get("td3bc").is_none());
}

/// Co-training (a fresh encoder trained by BPR in each update, the agent on its features): its
/// BPR loss is logged, a resume continues it exactly, and the policy file holds its layers.
#[test]
fn cotraining_on_state_resumes_exactly() {
    let f = state_fixture();
    let dir = f.folder("cotrain");
    let flags = [
        "--algo",
        "td3bc",
        "--encoder",
        "raw",
        "--cotrain",
        "bpr",
        "--batch-size",
        "16",
        "--eval-every",
        "3",
        "--eval-episodes",
        "1",
    ];
    let t1 = straight_and_resumed(&dir, "cotrain", "6", "3", &flags, &f.ds());
    let m1 = jsonl(&t1.join("metrics.jsonl"));
    assert!(m1
        .iter()
        .all(|l| l["bpr_loss"].as_f64().is_some_and(f64::is_finite)));
    let policy: Value = serde_json::from_str(&read_text(&t1.join("state_policy.json"))).unwrap();
    assert_eq!(
        policy["mlp"]["layers"].as_array().unwrap().len(),
        6,
        "the co-trained encoder's layers + the actor's"
    );
}

/// What cannot run is a one-line error before training: a pixel agent on state, TD3+BC on
/// pixels, and a dataset whose widths are not its environment's (it used to train, then panic
/// at the first evaluation).
#[test]
fn state_runs_that_cannot_run_are_one_line_errors() {
    let f = state_fixture();
    let out = vbpr()
        .args([
            "train",
            "--obs",
            "state",
            "--algo",
            "drqbc",
            "--dataset",
            "x",
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("pixel agent"));
    let out = vbpr()
        .args(["train", "--algo", "td3bc", "--dataset", "x"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("add --obs state"));

    let dir = f.folder("errors");
    let narrow = dir.join("narrow");
    let mut rows = D4rlRows::new(3, 2);
    for t in 0..40 {
        let x = t as f32 / 40.0;
        rows.push(
            &[x, -x, 0.5],
            &[0.1, -0.1],
            1.0,
            &[x, x, 0.5],
            false,
            t == 39,
        );
    }
    let file = narrow.join("halfcheetah_medium-v5.hdf5");
    std::fs::create_dir_all(&narrow).unwrap();
    write_d4rl_hdf5(&file, &rows).unwrap();
    let out = vbpr()
        .args([
            "train",
            "--obs",
            "state",
            "--algo",
            "td3bc",
            "--encoder",
            "raw",
        ])
        .args([
            "--dataset",
            "halfcheetah-medium-v5",
            "--steps",
            "10",
            "--quiet",
        ])
        .arg("--data-dir")
        .arg(&narrow)
        .arg("--out")
        .arg(dir.join("narrow-run"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains(&*file.to_string_lossy())
            && err.contains("3-d states and 2-d actions")
            && err.contains("HalfCheetah-v5")
            && err.contains("17-d observations and 6-d actions")
            && !err.contains("panicked"),
        "{err}"
    );
}

/// CQL and EDAC as their authors run them: `vbpr pretrain --for cql` trains the rlkit encoder
/// on raw states at CQL's policy rate (the card says so), a CQL run on it folds the encoder's
/// linear output into the actor's first layer (one layer fewer in the policy file) and reads
/// raw states, TD3+BC on it is warned; raw CQL and EDAC runs do not normalise states while raw
/// TD3+BC does; EDAC takes N and η from its per-dataset table (halfcheetah-medium: η 1, not the
/// shipped 5), and a config file's η wins.
#[test]
fn cql_and_edac_runs_read_their_authors_encoder_and_raw_states() {
    let dir = temp_dir("state-authors");
    let data = dir.join("data");
    write_state_dataset(&data.join("halfcheetah_medium-v5.hdf5"), 300);
    let data = data.to_str().unwrap().to_string();
    let ds = [
        "--dataset",
        "halfcheetah-medium-v5",
        "--data-dir",
        &data,
        "--quiet",
        "--device",
        "cpu",
    ];
    let enc = dir.join("bpr-for-cql");
    let every_250 = dir.join("every-250.json");
    std::fs::write(&every_250, r#"{"log_every": 250}"#).unwrap();
    let pretrain = [
        "pretrain",
        "--obs",
        "state",
        "--for",
        "cql",
        "--steps",
        "1000",
        "--batch-size",
        "32",
        "--config",
        every_250.to_str().unwrap(),
        "--out",
        enc.to_str().unwrap(),
    ];
    run(&[&pretrain[..], &ds[..]].concat());
    let card: Value = serde_json::from_str(&read_text(&enc.join("state_encoder.json"))).unwrap();
    assert_eq!(
        (card["architecture"].as_str(), card["paired_with"].as_str()),
        (Some("rlkit"), Some("cql"))
    );
    assert!(card["state_mean"]
        .as_array()
        .unwrap()
        .iter()
        .all(|v| v == 0.0));
    assert!(card["state_std"]
        .as_array()
        .unwrap()
        .iter()
        .all(|v| v == 1.0));
    let cfg: Value = serde_json::from_str(&read_text(&enc.join("config.json"))).unwrap();
    assert_eq!(cfg["pretrain"]["lr"], 1e-4);
    let losses: Vec<f64> = jsonl(&enc.join("metrics.jsonl"))
        .iter()
        .map(|l| l["loss"].as_f64().unwrap())
        .collect();
    assert!(
        losses[3] < 0.8 * losses[0],
        "BPR on the rlkit encoder did not learn: {losses:?}"
    );

    let short = [
        "--steps",
        "2",
        "--batch-size",
        "8",
        "--eval-every",
        "2",
        "--eval-episodes",
        "1",
    ];
    let train = |name: &str, algo: &str, encoder: &str, extra: &[&str]| {
        let out = dir.join(name);
        let flags = [
            &[
                "train",
                "--obs",
                "state",
                "--algo",
                algo,
                "--encoder",
                encoder,
                "--out",
                out.to_str().unwrap(),
            ][..],
            &short[..],
            extra,
            &ds[..],
        ]
        .concat();
        let err = run(&flags);
        (out, err)
    };
    let policy = |out: &Path| -> Value {
        serde_json::from_str(&read_text(&out.join("state_policy.json"))).unwrap()
    };
    let (on_enc, err) = train("cql-on-bpr", "cql", enc.to_str().unwrap(), &[]);
    assert!(!err.contains("warning"), "{err}");
    let p = policy(&on_enc);
    // Encoder 2 layers + actor 4 (3 hidden, 1 out), the encoder's linear output folded in.
    assert_eq!(p["mlp"]["layers"].as_array().unwrap().len(), 5);
    assert!(p["state_mean"].as_array().unwrap().iter().all(|v| v == 0.0));
    let (_, err) = train("td3bc-on-cql-encoder", "td3bc", enc.to_str().unwrap(), &[]);
    assert!(
        err.contains("warning") && err.contains("--for td3bc"),
        "{err}"
    );

    let normalised = |out: &Path| {
        !policy(out)["state_mean"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v == 0.0)
    };
    let (cql, _) = train("cql-raw", "cql", "raw", &[]);
    let (edac, _) = train("edac-raw", "edac", "raw", &[]);
    let (td3bc, _) = train("td3bc-raw", "td3bc", "raw", &[]);
    assert_eq!(
        (normalised(&cql), normalised(&edac), normalised(&td3bc)),
        (false, false, true)
    );
    let cfg: Value = serde_json::from_str(&read_text(&edac.join("config.json"))).unwrap();
    assert_eq!(
        (
            cfg["agent"]["edac"]["num_critics"].as_u64(),
            cfg["agent"]["edac"]["eta"].as_f64()
        ),
        (Some(10), Some(1.0))
    );
    let own = dir.join("eta.json");
    std::fs::write(&own, r#"{"edac": {"eta": 2.0}}"#).unwrap();
    let (edac_own, _) = train(
        "edac-own",
        "edac",
        "raw",
        &["--config", own.to_str().unwrap()],
    );
    let cfg: Value = serde_json::from_str(&read_text(&edac_own.join("config.json"))).unwrap();
    assert_eq!(cfg["agent"]["edac"]["eta"], 2.0);
}

/// `--encoder random` on state: the encoder each backbone's authors pair with it (TD3+BC's
/// 3-layer ReLU one on normalised states, CQL's rlkit one on raw states), drawn from the run's
/// seed on its own generator, frozen through training (the policy file's first layer is the
/// draw's), with a card saying `random` and 0 pretraining updates; the same seed draws the same
/// encoder, another seed another; `vbpr report` gives it a row of its own.
#[test]
fn a_random_encoder_control_on_state_is_the_authors_encoder_untrained() {
    use vbpr::model::state_encoder::{StateEncoder, StateEncoderArch};
    let f = state_fixture();
    let dir = f.folder("random-encoder");
    let short = ["--steps", "4", "--batch-size", "8", "--eval-every", "2"];
    let train = |name: &str, algo: &str, seed: &str| {
        let out = dir.join(name);
        let flags = [
            &[
                "train",
                "--obs",
                "state",
                "--algo",
                algo,
                "--encoder",
                "random",
            ][..],
            &[
                "--seed",
                seed,
                "--eval-episodes",
                "1",
                "--out",
                out.to_str().unwrap(),
            ],
            &short[..],
            &f.ds()[..],
        ]
        .concat();
        run(&flags);
        out
    };
    let read = |out: &Path, file: &str| -> Value {
        serde_json::from_str(&read_text(&out.join(file))).unwrap()
    };
    let first_weights = |out: &Path| -> Vec<f64> {
        read(out, "state_policy.json")["mlp"]["layers"][0]["weight"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let td3bc = train("td3bc-random-0", "td3bc", "0");
    let cfg = read(&td3bc, "config.json");
    assert_eq!(cfg["encoder"], "random");
    let card = &cfg["encoder_card"];
    assert_eq!(
        (
            card["objective"].as_str(),
            card["steps"].as_u64(),
            card["architecture"].as_str()
        ),
        (Some("random"), Some(0), Some("td3bc"))
    );
    assert!(
        card["state_mean"]
            .as_array()
            .unwrap()
            .iter()
            .any(|v| v != 0.0),
        "TD3+BC's encoder reads normalised states"
    );
    // Encoder 3 layers + actor 3: nothing of the encoder folded away.
    assert_eq!(
        read(&td3bc, "state_policy.json")["mlp"]["layers"]
            .as_array()
            .unwrap()
            .len(),
        6
    );
    // Frozen, and the draw of the seed's own encoder generator (stream INIT, draw 2).
    let device = burn::tensor::Device::flex();
    let mut rng = vbpr::rng::rng_for(0, vbpr::rng::stream::INIT, 2);
    let drawn = StateEncoder::new(17, 256, 256, StateEncoderArch::Td3bc, &mut rng, &device);
    let want = vbpr::data::tensors::to_vec(drawn.net.layers[0].weight.val());
    let got = first_weights(&td3bc);
    assert_eq!(got.len(), want.len());
    assert!(got
        .iter()
        .zip(&want)
        .all(|(g, w)| (g - *w as f64).abs() < 1e-6));
    assert_eq!(
        first_weights(&train("td3bc-random-0-again", "td3bc", "0")),
        got
    );
    assert_ne!(first_weights(&train("td3bc-random-1", "td3bc", "1")), got);

    let cql = train("cql-random-0", "cql", "0");
    let card = &read(&cql, "config.json")["encoder_card"];
    assert_eq!(
        (card["architecture"].as_str(), card["paired_with"].as_str()),
        (Some("rlkit"), Some("cql"))
    );
    assert!(
        card["state_mean"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v == 0.0),
        "CQL's reads raw states"
    );
    // rlkit's encoder: 2 layers, its linear output folded into the actor's first (3 + 1).
    assert_eq!(
        read(&cql, "state_policy.json")["mlp"]["layers"]
            .as_array()
            .unwrap()
            .len(),
        5
    );

    run(&["report", "--obs", "state", dir.to_str().unwrap()]);
    let md = read_text(&dir.join("report.md"));
    assert!(md.contains("| td3bc | random encoder |"), "{md}");
    assert!(md.contains("| cql | random encoder |"), "{md}");
}

/// `vbpr sweep` on state: BPR pretraining, TD3+BC on raw state and on the encoder, each run
/// finished with its summary; a second sweep runs nothing; `vbpr report` on the folder (no
/// `--obs`: the listing says state) tabulates both methods.
#[test]
fn a_state_sweep_runs_skips_what_finished_and_reports() {
    let dir = temp_dir("state-sweep");
    let data = dir.join("data");
    write_state_dataset(&data.join("halfcheetah_medium-v5.hdf5"), 300);
    let cfg = dir.join("sweep.json");
    let text = serde_json::json!({
        "name": "state-smoke",
        "datasets": ["halfcheetah-medium-v5"],
        "data_dir": data,
        "methods": ["td3bc", "bpr+td3bc"],
        "seeds": [3],
        "device": "cpu",
        "pretrain": {"steps": 20, "batch_size": 32},
        "train": {"steps": 40, "batch_size": 32, "eval_every": 20, "eval_episodes": 1, "log_every": 20}
    });
    std::fs::write(&cfg, text.to_string()).unwrap();
    let sweep_dir = dir.join("sweep");
    let sweep = || {
        let out = vbpr()
            .args(["sweep", "--quiet", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&sweep_dir)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(
            out.status.success(),
            "{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        text
    };
    let first = sweep();
    assert!(
        first.contains("3 runs done now, 0 already finished"),
        "{first}"
    );
    assert!(first.contains("vbpr report --obs state"), "{first}");
    let runs = sweep_dir.join("halfcheetah-medium-v5");
    let pre: Value = serde_json::from_str(&read_text(&runs.join("bpr-3/summary.json"))).unwrap();
    assert_eq!(pre["steps"], 20);
    for (run, encoder) in [("td3bc-3", "raw"), ("bpr-td3bc-3", "bpr-3")] {
        let s: Value =
            serde_json::from_str(&read_text(&runs.join(run).join("summary.json"))).unwrap();
        assert_eq!(
            (s["updates"].as_u64(), s["last_eval"]["step"].as_u64()),
            (Some(40), Some(40)),
            "{run}"
        );
        let c: Value =
            serde_json::from_str(&read_text(&runs.join(run).join("config.json"))).unwrap();
        assert!(
            c["encoder"].as_str().unwrap().ends_with(encoder),
            "{run}: {}",
            c["encoder"]
        );
        assert_eq!(c["agent"]["seed"], 3);
        assert_eq!(jsonl(&runs.join(run).join("eval.jsonl")).len(), 2, "{run}");
    }
    let again = sweep();
    assert!(
        again.contains("0 runs done now, 3 already finished"),
        "{again}"
    );

    run(&["report", sweep_dir.to_str().unwrap()]);
    let rows: Value = serde_json::from_str(&read_text(&sweep_dir.join("report.json"))).unwrap();
    let mut got: Vec<(String, u64)> = rows
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["encoder"].as_str().unwrap().to_string(),
                r["pretrain_updates"].as_u64().unwrap(),
            )
        })
        .collect();
    got.sort();
    assert_eq!(got, [("bpr".to_string(), 20), ("raw".to_string(), 0)]);
}

/// `vbpr pretrain --obs state` without `--out` names its folder after the backbone it pairs
/// with, as the sweeps do: `bpr-0` for TD3+BC's encoder, `bpr-for-cql-0` and `bpr-for-edac-0`
/// for the authors' rlkit ones — so two pairings on one dataset never share a folder.
#[test]
fn state_pretraining_names_its_default_folder_after_its_backbone() {
    let dir = temp_dir("state-default-out");
    let data = dir.join("data");
    write_state_dataset(&data.join("halfcheetah_medium-v5.hdf5"), 100);
    for (backbone, folder, arch) in [
        ("td3bc", "bpr-0", "td3bc"),
        ("cql", "bpr-for-cql-0", "rlkit"),
        ("edac", "bpr-for-edac-0", "rlkit"),
    ] {
        let out = vbpr()
            .current_dir(&dir)
            .args(["pretrain", "--obs", "state", "--for", backbone])
            .args(["--steps", "10", "--batch-size", "16", "--quiet"])
            .args(["--dataset", "halfcheetah-medium-v5", "--data-dir"])
            .arg(&data)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{backbone}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let card = dir
            .join("runs/state/halfcheetah-medium-v5")
            .join(folder)
            .join("state_encoder.json");
        let card: Value = serde_json::from_str(&read_text(&card)).unwrap();
        assert_eq!(card["architecture"], arch, "{backbone}");
    }
}
