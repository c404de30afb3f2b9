//! Behaviour policies: the linear policy and its normaliser, ARS's determinism and resume, the
//! choice of medium/expert checkpoints, and collecting a medium_expert dataset from a run.

mod common;

use common::*;
use vbpr::behaviour::ars::{self, ArsArgs, ArsConfig};
use vbpr::behaviour::linear::{LinearPolicy, StateNormalizer};

#[test]
fn normalizer_merge_equals_sequential_pushes() {
    let states: Vec<Vec<f32>> = (0..50)
        .map(|i| vec![i as f32 * 0.3, (i as f32).sin(), 2.0])
        .collect();
    let mut all = StateNormalizer::new(3);
    states.iter().for_each(|s| all.push(s));
    let (mut a, mut b) = (StateNormalizer::new(3), StateNormalizer::new(3));
    states[..17].iter().for_each(|s| a.push(s));
    states[17..].iter().for_each(|s| b.push(s));
    a.merge(&b);
    for i in 0..3 {
        assert!((a.mean[i] - all.mean[i]).abs() < 1e-9);
        assert!((a.m2[i] - all.m2[i]).abs() < 1e-6);
    }
    // A constant coordinate has std 1 (no scaling), as in ARS.
    assert_eq!(all.std()[2], 1.0);
    let mean: f64 = (0..50).map(|i| (i as f32 * 0.3) as f64).sum::<f64>() / 50.0;
    assert!((all.mean[0] - mean).abs() < 1e-9);
}

#[test]
fn linear_policy_is_clipped_matrix_times_normalised_state() {
    // a = clip(W (s − μ)/σ, ±1): W = [[1, 2], [−3, 0.5]], μ = [1, 0], σ = [2, 1], s = [3, 0.2].
    let a = LinearPolicy::act_with(
        &[1.0, 2.0, -3.0, 0.5],
        &[1.0, 0.0],
        &[2.0, 1.0],
        &[3.0, 0.2],
        2,
    );
    assert!(
        (a[0] - 1.0).abs() < 1e-6,
        "1·1 + 2·0.2 = 1.4 → clipped to 1: {a:?}"
    );
    assert!((a[1] - (-1.0)).abs() < 1e-6, "−3 + 0.1 → −1: {a:?}");
    let b = LinearPolicy::act_with(
        &[0.1, 0.2, -0.3, 0.5],
        &[1.0, 0.0],
        &[2.0, 1.0],
        &[3.0, 0.2],
        2,
    );
    assert!(
        (b[0] - 0.14).abs() < 1e-6 && (b[1] - (-0.2)).abs() < 1e-6,
        "{b:?}"
    );
}

fn tiny(iterations: u64) -> ArsConfig {
    ArsConfig {
        iterations,
        directions: 2,
        top: 1,
        episode_steps: 15,
        eval_every: 2,
        eval_episodes: 1,
        workers: 2,
        seed: 3,
        ..ArsConfig::default()
    }
}

#[test]
fn ars_is_deterministic_resumes_and_feeds_collect() {
    let a = temp_dir("ars-a");
    ars::train(&ArsArgs {
        task: "cheetah_run".into(),
        config: tiny(4),
        out: a.clone(),
        resume: false,
        quiet: true,
    })
    .unwrap();
    let b = temp_dir("ars-b");
    ars::train(&ArsArgs {
        task: "cheetah_run".into(),
        config: tiny(2),
        out: b.clone(),
        resume: false,
        quiet: true,
    })
    .unwrap();
    ars::train(&ArsArgs {
        task: "cheetah_run".into(),
        config: tiny(4),
        out: b.clone(),
        resume: true,
        quiet: true,
    })
    .unwrap();
    let pa: serde_json::Value =
        serde_json::from_str(&read_text(&a.join(ars::POLICY_FILE))).unwrap();
    let pb: serde_json::Value =
        serde_json::from_str(&read_text(&b.join(ars::POLICY_FILE))).unwrap();
    assert_eq!(
        pa["weights"], pb["weights"],
        "resumed ARS equals uninterrupted ARS"
    );
    assert_eq!(pa["iteration"], 4);
    assert!(
        pa["weights"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| w.as_f64().unwrap() != 0.0),
        "ARS moved the weights"
    );
    let cps = ars::checkpoints(&a).unwrap();
    assert_eq!(
        cps.iter().map(|c| c.0.as_str()).collect::<Vec<_>>(),
        vec!["iter-0002", "iter-0004"]
    );

    // A medium_expert dataset from the run: shards from both checkpoints in one directory.
    let data = temp_dir("ars-collect");
    let r = vbpr()
        .args([
            "collect",
            "--task",
            "cheetah_run",
            "--episodes",
            "2",
            "--max-steps",
            "4",
            "--level",
            "medium_expert",
            "--noise",
            "0.1",
            "--quiet",
            "--policy",
        ])
        .arg(&a)
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let dir = data.join("main/cheetah_run/medium_expert/84px");
    let card: serde_json::Value =
        serde_json::from_str(&read_text(&dir.join("dataset_card.json"))).unwrap();
    assert_eq!(card["episodes"], 2);
    assert_eq!(card["transitions"], 8);
    assert_eq!(card["noise"], 0.1);
    assert_eq!(card["shards"].as_array().unwrap().len(), 2);
    let spec = vbpr::data::resolve_dataset("cheetah_run_medium_expert", Some(&data)).unwrap();
    assert_eq!(spec.files.len(), 2);
}

#[test]
fn medium_is_the_checkpoint_closest_to_half_of_expert() {
    let run = temp_dir("ars-levels");
    let lines = [(5, 40.0), (10, 210.0), (15, 330.0), (20, 600.0)];
    let text: String = lines
        .iter()
        .map(|(i, r)| format!("{{\"iteration\":{i},\"eval_return\":{r},\"train_return_mean\":0,\"train_return_max\":0,\"agent_steps\":0,\"wall_s\":0,\"checkpoint\":\"iter-{i:04}\"}}\n"))
        .collect();
    std::fs::write(run.join("returns.jsonl"), text).unwrap();
    assert!(ars::level_checkpoint(&run, "expert")
        .unwrap()
        .ends_with("checkpoints/iter-0020.json"));
    assert!(
        ars::level_checkpoint(&run, "medium")
            .unwrap()
            .ends_with("checkpoints/iter-0015.json"),
        "330 is closest to 300"
    );
}
