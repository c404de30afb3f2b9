//! Runs that cannot silently mix or lose results, each failure path triggered through the
//! binary: resuming under a changed configuration, two writers on one run directory, a dataset
//! larger than the memory limit, a checkpoint write that fails (a full disk) or a checkpoint
//! file truncated afterwards, and a dataset directory holding two formats. Pure Rust: the data
//! comes from `vbpr synth`, no Python.

mod common;

use common::*;
use std::path::Path;
use std::process::Output;

/// `vbpr pretrain` on `data` into `out` with a tiny config (checkpoints every 2 updates).
fn pretrain(data: &Path, out: &Path, extra: &[&str]) -> Output {
    let cfg = out.with_extension("json");
    std::fs::write(
        &cfg,
        r#"{"batch_size": 4, "zeta_batch": 8, "zeta_every": 2, "log_every": 1, "checkpoint_every": 2}"#,
    )
    .unwrap();
    vbpr()
        .arg("pretrain")
        .arg("--dataset")
        .arg(data)
        .arg("--config")
        .arg(&cfg)
        .args(["--device", "cpu", "--quiet", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// The one `error:` line of a failed run (and that there is exactly one).
fn one_error(o: &Output) -> String {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{err}");
    errors[0].to_string()
}

fn loss_lines(out: &Path) -> Vec<String> {
    vbpr::metrics::read_jsonl(&out.join("metrics.jsonl"))
        .unwrap()
        .iter()
        .map(|l| format!("{} {}", l["step"], l["loss_last"]))
        .collect()
}

#[test]
fn resume_under_a_changed_configuration_is_refused_naming_the_keys_unless_forced() {
    let dir = temp_dir("safety-config");
    let data = synth_pixel_dataset(&dir);
    let out = dir.join("run");
    let first = pretrain(&data, &out, &["--steps", "2"]);
    assert!(first.status.success(), "{}", stderr(&first));
    // A changed learning rate and batch size: refused, both keys named, nothing written.
    let before = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    let changed = pretrain(
        &data,
        &out,
        &[
            "--steps",
            "4",
            "--lr",
            "0.001",
            "--batch-size",
            "2",
            "--resume",
        ],
    );
    let err = one_error(&changed);
    assert!(
        err.contains("pretrain.lr: 0.0003 → 0.001")
            && err.contains("pretrain.batch_size: 4 → 2")
            && err.contains("--force"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("metrics.jsonl")).unwrap(),
        before
    );
    // More steps alone extend the run.
    let longer = pretrain(&data, &out, &["--steps", "4", "--resume"]);
    assert!(longer.status.success(), "{}", stderr(&longer));
    // --force continues and records what changed, at which update.
    let forced = pretrain(
        &data,
        &out,
        &["--steps", "6", "--lr", "0.001", "--resume", "--force"],
    );
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert!(stderr(&forced).contains("warning:"), "{}", stderr(&forced));
    let config: serde_json::Value =
        serde_json::from_str(&read_text(&out.join("config.json"))).unwrap();
    let record = &config["forced_resumes"][0];
    assert_eq!(record["update"], 4, "{config}");
    assert!(
        record["changed"][0]
            .as_str()
            .unwrap()
            .contains("pretrain.lr"),
        "{config}"
    );
    // The checkpoint carries the configuration it was made under.
    let saved: serde_json::Value =
        serde_json::from_str(&read_text(&out.join("checkpoint/config.json"))).unwrap();
    assert_eq!(saved["pretrain"]["lr"], 0.001);
    // --force without --resume is a usage error.
    let bad = pretrain(&data, &dir.join("other"), &["--force"]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
}

#[test]
fn a_second_writer_on_a_run_directory_is_refused_with_the_holders_pid() {
    let dir = temp_dir("safety-lock");
    let data = synth_pixel_dataset(&dir);
    let out = dir.join("run");
    {
        let _held = vbpr::checkpoint::lock_dir(&out).unwrap();
        let second = pretrain(&data, &out, &["--steps", "2"]);
        let err = one_error(&second);
        assert!(
            err.contains("in use by another vbpr process")
                && err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        assert!(!out.join("metrics.jsonl").exists());
    }
    // A lock left by a process that died (its pid still in the file, no flock held) is stale:
    // the next run takes it.
    std::fs::write(out.join(".vbpr.lock"), "999999\n").unwrap();
    let run = pretrain(&data, &out, &["--steps", "2"]);
    assert!(run.status.success(), "{}", stderr(&run));
}

#[test]
fn a_dataset_larger_than_the_memory_limit_stops_before_loading() {
    let dir = temp_dir("safety-memory");
    let data = synth_pixel_dataset(&dir);
    let out = dir.join("run");
    // 60 rows of 3×84×84 frames: 21 kB each, ~1.3 MB in all.
    let small = pretrain(&data, &out, &["--steps", "2", "--max-memory", "256k"]);
    let err = one_error(&small);
    assert!(
        err.contains("loading needs about")
            && err.contains("60 rows")
            && err.contains("--max-memory")
            && err.contains(&data.display().to_string()),
        "{err}"
    );
    // Through the environment too (what a sweep's runs inherit), and a limit it fits in runs.
    let env = vbpr()
        .env("VBPR_MAX_MEMORY", "300k")
        .args(["inspect", "--dataset"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(one_error(&env).contains("loading needs about"));
    let fits = pretrain(&data, &out, &["--steps", "2", "--max-memory", "64M"]);
    assert!(fits.status.success(), "{}", stderr(&fits));
}

#[test]
fn a_failed_checkpoint_write_keeps_the_previous_one_and_a_truncated_file_is_named() {
    let dir = temp_dir("safety-durable");
    let data = synth_pixel_dataset(&dir);
    // The uninterrupted run.
    let whole = dir.join("whole");
    assert!(pretrain(&data, &whole, &["--steps", "6"]).status.success());
    // A full disk at the second checkpoint (update 4): one error line, checkpoint/ still holds
    // update 2's, complete and verified, and no partial checkpoint is left.
    let cut = dir.join("cut");
    let o = vbpr()
        .env("VBPR_FAIL_CHECKPOINT_AFTER", "1")
        .arg("pretrain")
        .arg("--dataset")
        .arg(&data)
        .arg("--config")
        .arg(whole.with_extension("json"))
        .args(["--device", "cpu", "--quiet", "--steps", "6", "--out"])
        .arg(&cut)
        .output()
        .unwrap();
    let err = one_error(&o);
    assert!(
        err.contains("No space left on device") && err.contains("previous one is kept"),
        "{err}"
    );
    let state: serde_json::Value =
        serde_json::from_str(&read_text(&cut.join("checkpoint/state.json"))).unwrap();
    assert_eq!(state["step"], 2);
    vbpr::checkpoint::verify(&cut.join("checkpoint")).unwrap();
    assert!(!cut.join("checkpoint.tmp").exists());
    // Resumed, it ends where the uninterrupted run ends, loss for loss.
    let resumed = pretrain(&data, &cut, &["--steps", "6", "--resume"]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert_eq!(loss_lines(&cut), loss_lines(&whole));
    // A model or optimizer file cut short after the checkpoint was written: --resume names it.
    for file in ["model.bpk", "model_optim.bpk"] {
        let run = dir.join(format!("trunc-{file}"));
        assert!(pretrain(&data, &run, &["--steps", "2"]).status.success());
        let path = run.join("checkpoint").join(file);
        let len = std::fs::metadata(&path).unwrap().len();
        let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(len / 2).unwrap();
        let err = one_error(&pretrain(&data, &run, &["--steps", "4", "--resume"]));
        assert!(
            err.contains(&path.display().to_string()) && err.contains("truncated"),
            "{err}"
        );
    }
}

#[test]
fn a_dataset_directory_with_both_hdf5_and_npz_files_is_an_error() {
    let dir = temp_dir("safety-mixed");
    let data = synth_pixel_dataset(&dir);
    std::fs::write(data.join("episode_0.npz"), b"PK").unwrap();
    let o = vbpr()
        .args(["inspect", "--dataset"])
        .arg(&data)
        .output()
        .unwrap();
    let err = one_error(&o);
    assert!(
        err.contains(&data.display().to_string())
            && err.contains("both HDF5 (1 files) and npz (1 files)"),
        "{err}"
    );
}

#[test]
fn a_behaviour_run_with_a_nan_return_is_an_error_naming_the_file() {
    let dir = temp_dir("safety-nan");
    let run = dir.join("ars");
    std::fs::create_dir_all(run.join("checkpoints")).unwrap();
    // The final policy's file marks the folder as a behaviour run; it is not read before the
    // levels are chosen.
    std::fs::write(run.join("ars_policy.json"), "{}").unwrap();
    // serde_json writes a NaN return as null.
    std::fs::write(
        run.join("returns.jsonl"),
        concat!(
            r#"{"iteration":1,"eval_return":10.0,"train_return_mean":1.0,"train_return_max":1.0,"agent_steps":1,"wall_s":0.0,"checkpoint":"it1"}"#,
            "\n",
            r#"{"iteration":2,"eval_return":null,"train_return_mean":1.0,"train_return_max":1.0,"agent_steps":2,"wall_s":0.0,"checkpoint":"it2"}"#,
            "\n"
        ),
    )
    .unwrap();
    let o = vbpr()
        .args(["collect", "--task", "cheetah_run", "--policy"])
        .arg(&run)
        .args(["--level", "medium", "--episodes", "1", "--out"])
        .arg(dir.join("out"))
        .output()
        .unwrap();
    let err = one_error(&o);
    assert!(
        err.contains("returns.jsonl") && err.contains("it2") && err.contains("non-finite"),
        "{err}"
    );
}

/// A sweep whose run settings changed under its finished runs is refused, naming the keys;
/// adding seeds is fine; `--force` goes on, records the change and passes `--force` to the runs.
/// (`--emit slurm` expands and writes the grid without running it.)
#[test]
fn a_sweep_whose_settings_changed_is_refused_unless_forced() {
    let dir = temp_dir("safety-sweep");
    let out = dir.join("sweep");
    let write = |seeds: &str, lr: &str| {
        let cfg = dir.join("sweep.json");
        std::fs::write(
            &cfg,
            format!(
                r#"{{"name": "s", "datasets": ["cheetah_run_medium"], "methods": ["drqbc"],
                    "seeds": {seeds}, "eval_modes": ["none"], "train": {{"lr": {lr}}}}}"#
            ),
        )
        .unwrap();
        cfg
    };
    let sweep = |cfg: &Path, extra: &[&str]| {
        vbpr()
            .args(["sweep", "--emit", "slurm", "--config"])
            .arg(cfg)
            .arg("--out")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap()
    };
    let first = sweep(&write("[0]", "0.0003"), &[]);
    assert!(first.status.success(), "{}", stderr(&first));
    let more_seeds = sweep(&write("[0, 1]", "0.0003"), &[]);
    assert!(more_seeds.status.success(), "{}", stderr(&more_seeds));
    let err = one_error(&sweep(&write("[0, 1]", "0.001"), &[]));
    assert!(
        err.contains("run settings changed") && err.contains("train.lr: 0.0003 → 0.001"),
        "{err}"
    );
    let forced = sweep(&write("[0, 1]", "0.001"), &["--force"]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert!(read_text(&out.join("forced.jsonl")).contains("train.lr"));
    let listing = read_text(&out.join("sweep.json"));
    assert!(listing.contains("--force"), "{listing}");
}
