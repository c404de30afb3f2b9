//! `vbpr pretrain` end to end on h5py-written fixtures: learning, determinism, resume, outputs.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use vbpr::device::DeviceChoice;
use vbpr::metrics::read_jsonl;
use vbpr::train::PretrainConfig as BprConfig;
use vbpr::train::{pretrain, PretrainArgs};

fn args(out: &Path, cfg: BprConfig, resume: bool) -> PretrainArgs {
    let fx = fixtures();
    PretrainArgs {
        dataset: fx.dataset("learnable")["name"]
            .as_str()
            .unwrap()
            .to_string(),
        data_dir: Some(fx.data_dir()),
        config: cfg,
        device: DeviceChoice::Cpu,
        out: Some(out.to_path_buf()),
        resume,
        force: false,
        quiet: true,
    }
}

fn losses(out: &Path) -> Vec<f64> {
    read_jsonl(&out.join("metrics.jsonl"))
        .unwrap()
        .iter()
        .map(|v| v["loss_last"].as_f64().unwrap())
        .collect()
}

fn small(steps: u64) -> BprConfig {
    BprConfig {
        steps,
        batch_size: 8,
        cadence: cadence(1, 2, 3, 16),
        seed: 5,
        ..BprConfig::default()
    }
}

#[test]
fn pretraining_lowers_the_loss_on_a_learnable_dataset() {
    let out = temp_dir("learn");
    let cfg = BprConfig {
        steps: 60,
        batch_size: 16,
        lr: 1e-3,
        cadence: cadence(1, 20, 60, 32),
        ..BprConfig::default()
    };
    let summary = pretrain(args(&out, cfg, false)).unwrap();
    let l = losses(&out);
    assert_eq!(l.len(), 60);
    let first = vbpr::stats::mean(&l[..10]);
    let last = vbpr::stats::mean(&l[50..]);
    assert!(
        last < 0.6 * first,
        "loss did not fall enough: first {first:.4}, last {last:.4}"
    );
    assert!(summary.final_zeta.unwrap() >= 1);
}

/// The learning smoke of every baseline objective: on the learnable fixture its loss falls
/// (mean of the last quarter of its updates below the first quarter's).
#[test]
fn every_objective_lowers_its_loss_on_a_learnable_dataset() {
    use vbpr::objective::Objective;
    for objective in [
        Objective::Inverse,
        Objective::Curl,
        Objective::Homer,
        Objective::Driml,
        Objective::Sgi,
    ] {
        let out = temp_dir(&format!("learn-{}", objective.name()));
        // DRIML's scoring (/√d, soft clip) starts every logit near 0, at the uniform loss
        // log(batch), and leaves it slower than the pseudocode's /τ: 4× the updates, and a
        // 3% fall instead of 5% (measured: 2.78 → 2.67 over 96 updates at k = 5).
        let (steps, factor) = if objective == Objective::Driml {
            (96, 0.97)
        } else {
            (24, 0.95)
        };
        let cfg = BprConfig {
            objective,
            steps,
            batch_size: 16,
            lr: 1e-3,
            cadence: cadence(1, steps, steps, 16),
            ..BprConfig::default()
        };
        pretrain(args(&out, cfg, false)).unwrap();
        let l = losses(&out);
        let q = l.len() / 4;
        let first = vbpr::stats::mean(&l[..q]);
        let last = vbpr::stats::mean(&l[3 * q..]);
        assert!(
            last < factor * first,
            "{}: loss did not fall: first {first:.4}, last {last:.4} ({l:?})",
            objective.name()
        );
    }
}

#[test]
fn same_seed_gives_identical_losses_and_resume_continues_them() {
    let a = temp_dir("det-a");
    pretrain(args(&a, small(6), false)).unwrap();
    let full = losses(&a);
    assert_eq!(full.len(), 6);

    // An interrupted run: 3 updates, then resumed to 6.
    let b = temp_dir("det-b");
    pretrain(args(&b, small(3), false)).unwrap();
    assert_eq!(losses(&b), full[..3].to_vec(), "same seed, same losses");
    pretrain(args(&b, small(6), true)).unwrap();
    assert_eq!(
        losses(&b),
        full,
        "resumed run continues the same loss sequence"
    );

    // A different seed gives different losses.
    let c = temp_dir("det-c");
    pretrain(args(
        &c,
        BprConfig {
            seed: 6,
            ..small(3)
        },
        false,
    ))
    .unwrap();
    assert_ne!(losses(&c), full[..3].to_vec());
}

#[test]
fn run_directory_holds_config_metrics_checkpoint_and_encoder() {
    let out = temp_dir("outputs");
    pretrain(args(&out, small(4), false)).unwrap();
    for f in [
        "config.json",
        "metrics.jsonl",
        "encoder.bpk",
        "encoder.json",
        "summary.json",
        "checkpoint/state.json",
        "checkpoint/model.bpk",
        "checkpoint/model_optim.bpk",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let cfg: serde_json::Value =
        serde_json::from_str(&read_text(&out.join("config.json"))).unwrap();
    assert_eq!(cfg["pretrain"]["batch_size"], 8);
    assert_eq!(cfg["encoder"]["feature_dim"], 256);
    assert_eq!(cfg["action_dim"], 6);
    let lines = read_jsonl(&out.join("metrics.jsonl")).unwrap();
    for v in &lines {
        for key in ["step", "loss", "updates_per_s", "elapsed_s"] {
            assert!(v.get(key).is_some(), "{key} missing in {v}");
        }
    }
    assert!(
        lines[1]["zeta"].as_u64().unwrap() >= 1 && lines[1]["srank"].as_u64().unwrap() >= 1,
        "ζ logged at step 2"
    );
    // The saved encoder reproduces a 256-d tanh feature.
    let device = burn::tensor::Device::flex();
    let (encoder, ecfg) = vbpr::train::pretrain::load_encoder(&out, &device).unwrap();
    assert_eq!(ecfg.config.repr_dim(), 32 * 35 * 35);
    let x = burn::tensor::Tensor::<4>::zeros([2, 9, 84, 84], &device);
    let f = encoder.forward(x).into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(f.len(), 512);
    assert!(f.iter().all(|v| v.abs() <= 1.0));
    // A second run into the same directory must not overwrite it.
    let err = pretrain(args(&out, small(4), false)).unwrap_err();
    assert!(format!("{err:#}").contains("--resume"), "{err:#}");
}

#[test]
fn cli_pretrain_writes_to_the_default_directory() {
    let fx = fixtures();
    let cwd = temp_dir("cli");
    let out = vbpr()
        .current_dir(&cwd)
        .args([
            "pretrain",
            "--dataset",
            "cheetah_run_medium_expert",
            "--steps",
            "2",
            "--batch-size",
            "4",
            "--seed",
            "3",
            "--device",
            "cpu",
            "--quiet",
            "--data-dir",
        ])
        .arg(fx.data_dir())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run: PathBuf = cwd.join("runs/cheetah_run_medium_expert/bpr-3");
    // Default log_every (100) > steps: the final update is still logged.
    let lines = read_jsonl(&run.join("metrics.jsonl")).unwrap();
    assert_eq!(lines.last().unwrap()["step"], 2);
    assert!(run.join("encoder.bpk").is_file());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("transitions"),
        "load report printed: {stderr}"
    );
}

/// Every objective of the BPR paper's comparison pretrains the same encoder on the learnable
/// fixture: finite losses, ζ logged, the encoder changes, encoder.json records the objective,
/// and a resumed run continues the exact losses (CURL's EMA key encoder is in the checkpoint).
#[test]
fn every_objective_pretrains_the_shared_encoder_and_resumes_exactly() {
    use vbpr::objective::Objective;
    for objective in [
        Objective::Inverse,
        Objective::Curl,
        Objective::Homer,
        Objective::Driml,
        Objective::Sgi,
    ] {
        let name = objective.name();
        let cfg = BprConfig {
            objective,
            ..small(6)
        };
        let whole = temp_dir(&format!("obj-{name}"));
        let s = pretrain(args(&whole, cfg.clone(), false)).unwrap();
        assert_eq!(s.objective, objective);
        let l = losses(&whole);
        assert_eq!(l.len(), 6, "{name}");
        assert!(l.iter().all(|v| v.is_finite()), "{name}: {l:?}");
        let card: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(whole.join("encoder.json")).unwrap())
                .unwrap();
        assert_eq!(card["objective"], name);
        let d = burn::tensor::Device::flex();
        let (enc, card) = vbpr::train::pretrain::load_encoder(&whole, &d).unwrap();
        let mut rng = vbpr::rng::rng_for(cfg.seed, vbpr::rng::stream::INIT, 0);
        let init = vbpr::model::Encoder::new(&card.config, &mut rng, &d);
        let w = |e: &vbpr::model::Encoder| {
            e.convs[0]
                .weight
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        assert_ne!(w(&enc), w(&init), "{name}: the encoder trained");
        // Stop after 3 (the checkpoint), resume to 6: the same losses.
        let cut = temp_dir(&format!("obj-{name}-cut"));
        pretrain(args(
            &cut,
            BprConfig {
                steps: 3,
                ..cfg.clone()
            },
            false,
        ))
        .unwrap();
        pretrain(args(&cut, cfg.clone(), true)).unwrap();
        assert_eq!(losses(&cut), l, "{name}: resume");
    }
}
