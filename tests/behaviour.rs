//! Behaviour policies: the linear policy and its normaliser, ARS's determinism and resume, the
//! choice of medium/expert/medium_replay checkpoints, collecting a medium_expert dataset from a
//! run; SAC's squashed-Gaussian log-probability, its MLP policy file, determinism, resume and
//! datasets.

mod common;

use common::*;
use serde_json::Value;
use vbpr::behaviour;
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

/// `vbpr collect` of 2 cheetah_run episodes of `level` from a behaviour run into `data`.
fn collect(run: &std::path::Path, level: &str, extra: &[&str], data: &std::path::Path) {
    let r = vbpr()
        .args([
            "collect",
            "--task",
            "cheetah_run",
            "--episodes",
            "2",
            "--quiet",
        ])
        .args(["--level", level])
        .args(extra)
        .arg("--policy")
        .arg(run)
        .arg("--out")
        .arg(data)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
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
        force: false,
        quiet: true,
    })
    .unwrap();
    let b = temp_dir("ars-b");
    ars::train(&ArsArgs {
        task: "cheetah_run".into(),
        config: tiny(2),
        out: b.clone(),
        resume: false,
        force: false,
        quiet: true,
    })
    .unwrap();
    ars::train(&ArsArgs {
        task: "cheetah_run".into(),
        config: tiny(4),
        out: b.clone(),
        resume: true,
        force: false,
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
    let cps = behaviour::levels::checkpoints(&a).unwrap();
    assert_eq!(
        cps.iter().map(|c| c.0.as_str()).collect::<Vec<_>>(),
        vec!["iter-0002", "iter-0004"]
    );

    // A medium_expert dataset from the run: shards from both checkpoints in one directory.
    let data = temp_dir("ars-collect");
    collect(
        &a,
        "medium_expert",
        &["--max-steps", "4", "--noise", "0.1"],
        &data,
    );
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
    assert!(
        behaviour::levels::level_checkpoint(&run, vbpr::data::names::Level::Expert)
            .unwrap()
            .ends_with("checkpoints/iter-0020.json")
    );
    assert!(
        behaviour::levels::level_checkpoint(&run, vbpr::data::names::Level::Medium)
            .unwrap()
            .ends_with("checkpoints/iter-0015.json"),
        "330 is closest to 300"
    );
    let replay: Vec<String> = behaviour::levels::replay_checkpoints(&run)
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().to_string())
        .collect();
    assert_eq!(
        replay,
        ["iter-0005.json", "iter-0010.json", "iter-0015.json"],
        "medium_replay = the checkpoints up to and including medium's"
    );
}

#[test]
fn squashed_log_prob_matches_the_direct_formula() {
    use burn::tensor::{Device, Tensor, TensorData};
    // Direct: log N(u; μ, σ) − log(1 − tanh²(u)), in f64, against the stable form in burn.
    let mean = [0.3f64, -1.2, 2.5, 0.0, -0.4, 1.7];
    let log_std = [-0.5f64, 0.2, -1.0, 0.0, 0.9, -2.0];
    let eps = [1.1f64, -0.3, 0.7, -2.0, 0.05, 1.5];
    let device = Device::flex();
    let t = |v: &[f64]| {
        Tensor::<2>::from_data(
            TensorData::new(v.iter().map(|&x| x as f32).collect::<Vec<_>>(), [2, 3]),
            &device,
        )
    };
    let u: Vec<f64> = (0..6)
        .map(|i| mean[i] + log_std[i].exp() * eps[i])
        .collect();
    let got = vbpr::data::tensors::to_vec(behaviour::sac::squashed_log_prob(
        t(&u),
        t(&eps),
        t(&log_std),
        vbpr::model::gaussian::LogDet::Exact,
    ));
    assert_eq!(got.len(), 2);
    for (row, &g) in got.iter().enumerate() {
        let want: f64 = (row * 3..row * 3 + 3)
            .map(|i| {
                let sd = log_std[i].exp();
                let z = (u[i] - mean[i]) / sd;
                -0.5 * z * z
                    - sd.ln()
                    - 0.5 * (2.0 * std::f64::consts::PI).ln()
                    - (1.0 - u[i].tanh().powi(2)).ln()
            })
            .sum();
        assert!((g as f64 - want).abs() < 1e-4, "row {row}: {g} vs {want}");
    }
}

#[test]
fn mlp_policy_is_tanh_of_the_first_outputs() {
    use behaviour::mlp::{DenseLayer, MlpPolicyFile};
    // x = [1, −2]; h = relu(x·W1 + b1), W1 = [[1, 0, 2], [0.5, 1, 0]] (2×3), b1 = [0, 1, 0]
    //   → [0, −1, 2] → relu → [0, 0, 2]; y = h·W2 + b2, W2 (3×3), b2 = [0.1, 0, 0].
    let file = MlpPolicyFile {
        task: "t".into(),
        step: 0,
        eval_return: 0.0,
        action_dim: 2,
        state_dim: 2,
        layers: vec![
            DenseLayer {
                d_in: 2,
                d_out: 3,
                weight: vec![1.0, 0.0, 2.0, 0.5, 1.0, 0.0],
                bias: vec![0.0, 1.0, 0.0],
            },
            DenseLayer {
                d_in: 3,
                d_out: 3,
                weight: vec![9.0, 9.0, 9.0, 9.0, 9.0, 9.0, 0.25, -0.5, 7.0],
                bias: vec![0.1, 0.0, 0.0],
            },
        ],
    };
    let a = file.act(&[1.0, -2.0]);
    assert_eq!(a.len(), 2, "only the mean half is an action");
    assert!((a[0] - 0.6f32.tanh()).abs() < 1e-6, "{a:?}");
    assert!((a[1] - (-1.0f32).tanh()).abs() < 1e-6, "{a:?}");
}

fn tiny_sac(steps: u64) -> behaviour::sac::SacConfig {
    behaviour::sac::SacConfig {
        steps,
        seed_steps: 40,
        batch_size: 16,
        hidden_dim: 16,
        hidden_layers: 2,
        episode_steps: 30,
        eval_every: 60,
        eval_episodes: 1,
        workers: 1,
        seed: 5,
        ..Default::default()
    }
}

fn train_sac(out: &std::path::Path, steps: u64, resume: bool) {
    behaviour::sac::train(&behaviour::sac::SacArgs {
        task: "cheetah_run".into(),
        config: tiny_sac(steps),
        device: vbpr::device::DeviceChoice::Cpu,
        out: out.to_path_buf(),
        resume,
        force: false,
        quiet: true,
    })
    .unwrap();
}

#[test]
fn sac_learns_deterministically_resumes_and_feeds_collect() {
    let a = temp_dir("sac-a");
    train_sac(&a, 120, false);
    let b = temp_dir("sac-b");
    train_sac(&b, 60, false);
    train_sac(&b, 120, true);
    let pa: serde_json::Value =
        serde_json::from_str(&read_text(&a.join(behaviour::sac::POLICY_FILE))).unwrap();
    let pb: serde_json::Value =
        serde_json::from_str(&read_text(&b.join(behaviour::sac::POLICY_FILE))).unwrap();
    assert_eq!(pa["step"], 120);
    assert_eq!(
        pa["layers"], pb["layers"],
        "resumed SAC equals uninterrupted SAC"
    );
    assert_eq!(read_text(&a.join("returns.jsonl")).lines().count(), 2);
    assert_eq!(
        read_text(&a.join("metrics.jsonl")),
        read_text(&b.join("metrics.jsonl")),
        "same losses, resumed or not"
    );
    let last: serde_json::Value =
        serde_json::from_str(read_text(&a.join("metrics.jsonl")).lines().last().unwrap()).unwrap();
    assert_eq!(
        last["updates"], 60,
        "one update per step after the seed steps"
    );
    for key in [
        "critic_loss",
        "actor_loss",
        "temperature",
        "entropy",
        "q_mean",
    ] {
        assert!(last[key].as_f64().unwrap().is_finite(), "{key}: {last}");
    }
    let t = last["temperature"].as_f64().unwrap();
    let t0 = behaviour::sac::SacConfig::default().init_temperature;
    assert!(t > 0.0 && t != t0, "the temperature is learned: {t}");
    assert_eq!(
        behaviour::levels::checkpoints(&a)
            .unwrap()
            .iter()
            .map(|c| c.0.as_str())
            .collect::<Vec<_>>(),
        vec!["step-0000060", "step-0000120"]
    );

    // The SAC run feeds `vbpr collect` like an ARS run.
    let data = temp_dir("sac-collect");
    collect(&a, "medium_replay", &["--max-steps", "3"], &data);
    let card: serde_json::Value = serde_json::from_str(&read_text(
        &data.join("main/cheetah_run/medium_replay/84px/dataset_card.json"),
    ))
    .unwrap();
    assert_eq!(card["episodes"], 2);
    assert_eq!(card["transitions"], 6);
}

#[test]
fn squashed_log_prob_gradient_matches_the_analytic_one() {
    use burn::module::Param;
    use burn::tensor::{Device, Tensor, TensorData};
    // d/du log π = −d/du log(1 − tanh²u) = 2·tanh(u) (ε and log σ held fixed): the actor's push
    // away from saturated actions.
    let device = Device::flex().autodiff();
    let u_vals = [-3.0f32, -0.7, 0.0, 0.4, 1.5, 6.0];
    let u = Param::from_tensor(Tensor::<2>::from_data(
        TensorData::new(u_vals.to_vec(), [1, 6]),
        &device,
    ));
    let zeros = Tensor::<2>::from_data(TensorData::new(vec![0.0f32; 6], [1, 6]), &device);
    let lp = behaviour::sac::squashed_log_prob(
        u.val(),
        zeros.clone(),
        zeros,
        vbpr::model::gaussian::LogDet::Exact,
    );
    let grads = lp.sum().backward();
    let g = u.val().grad(&grads).expect("gradient w.r.t. u");
    let g: Vec<f32> = g.into_data().convert::<f32>().try_to_vec().unwrap();
    for (i, &x) in u_vals.iter().enumerate() {
        let want = 2.0 * x.tanh();
        assert!((g[i] - want).abs() < 1e-4, "u = {x}: {} vs {want}", g[i]);
    }
}

/// A layer's weight and bias gradients against the float64 finite differences of
/// tests/golden/sac_golden.py.
fn assert_grad(
    layer: &burn::nn::Linear,
    grads: &burn::tensor::Gradients,
    want: &Value,
    what: &str,
) {
    let tol = GradTolerance::PerEntry;
    let w = Some(grad_of(layer.weight.val(), grads));
    common::assert_grad(w, &want["w"], tol, &format!("{what} w"));
    let b = Some(grad_of(layer.bias.as_ref().unwrap().val(), grads));
    common::assert_grad(b, &want["b"], tol, &format!("{what} b"));
}

fn grad_of<const D: usize>(
    t: burn::tensor::Tensor<D>,
    grads: &burn::tensor::Gradients,
) -> Vec<f32> {
    t.grad(grads)
        .expect("a gradient")
        .into_data()
        .convert::<f32>()
        .try_to_vec()
        .unwrap()
}

#[test]
fn sac_losses_and_gradients_match_numpy_finite_differences() {
    use behaviour::sac::{self, SacBatch, SacConfig, SacCritic};
    use burn::module::Param;
    use burn::tensor::{Device, Tensor, TensorData};
    use vbpr::model::gaussian::{GaussianPolicy, Temperature};
    let d = Device::flex().autodiff();
    for case in golden_cases("sac_golden.py") {
        let st = &case["settings"];
        let cfg = SacConfig {
            log_std_min: st["log_std_min"].as_f64().unwrap(),
            log_std_max: st["log_std_max"].as_f64().unwrap(),
            gamma: st["gamma"].as_f64().unwrap(),
            ..SacConfig::default()
        };
        let critic_of = |v: &Value| SacCritic {
            q1: mlp(&v["q1"], &d),
            q2: mlp(&v["q2"], &d),
        };
        let (actor, critic) = (
            GaussianPolicy {
                net: mlp(&case["actor"], &d),
            },
            critic_of(&case["critic"]),
        );
        let target = critic_of(&case["target"]);
        let b = &case["batch"];
        let batch = SacBatch {
            state: matrix(&b["state"], &d),
            action: matrix(&b["action"], &d),
            reward: matrix(&b["reward"], &d),
            discount: matrix(&b["discount"], &d),
            next_state: matrix(&b["next_state"], &d),
        };
        let log_alpha = st["log_alpha"].as_f64().unwrap() as f32;
        let temperature = Temperature {
            log_alpha: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![log_alpha], [1]),
                &d,
            )),
        };
        let alpha = temperature.alpha().detach().unsqueeze::<2>();
        let e = &case["expected"];
        let scalar = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
        let close = |got: f64, want: &Value, what: &str| {
            let w = want.as_f64().unwrap();
            assert!(
                (got - w).abs() <= 1e-4 * w.abs().max(1.0),
                "{what}: {got} vs numpy {w}"
            );
        };

        let (loss, q1) = sac::critic_loss(
            &critic,
            &target,
            &actor,
            &batch,
            alpha.clone(),
            matrix(&case["noise"]["next"], &d),
            &cfg,
        );
        for (g, w) in vbpr::data::tensors::to_vec(q1.detach())
            .iter()
            .zip(f32s(&e["q1"]))
        {
            assert!((g - w).abs() < 1e-4, "Q1 {g} vs {w}");
        }
        close(scalar(loss.clone()), &e["critic_loss"], "critic loss");
        let grads = loss.backward();
        for q in ["q1", "q2"] {
            let net = if q == "q1" { &critic.q1 } else { &critic.q2 };
            for (i, layer) in net.layers.iter().enumerate() {
                assert_grad(
                    layer,
                    &grads,
                    &e["critic_grad"][q][i],
                    &format!("critic {q} layer {i}"),
                );
            }
        }

        let (loss, log_prob) = sac::actor_loss(
            &actor,
            &critic,
            batch.state.clone(),
            alpha,
            matrix(&case["noise"]["actor"], &d),
            &cfg,
        );
        close(scalar(loss.clone()), &e["actor_loss"], "actor loss");
        let grads = loss.backward();
        for (i, layer) in actor.net.layers.iter().enumerate() {
            assert_grad(
                layer,
                &grads,
                &e["actor_grad"][i],
                &format!("actor layer {i}"),
            );
        }

        let target_entropy = st["target_entropy"].as_f64().unwrap();
        let loss = sac::temperature_loss(&temperature, log_prob, target_entropy);
        close(
            scalar(loss.clone()),
            &e["temperature_loss"],
            "temperature loss",
        );
        let grads = loss.backward();
        let g = grad_of(temperature.log_alpha.val(), &grads)[0] as f64;
        close(g, &e["temperature_grad"], "d temperature loss / d log α");
    }
}

#[test]
fn fan_in_uniform_init_matches_pytorch_default_linear() {
    use burn::tensor::Device;
    // nn.Linear's default: weight and bias ~ U(−1/√fan_in, 1/√fan_in), so std = bound/√3.
    let (d_in, d_out) = (64, 256);
    let mut rng = vbpr::rng::rng_for(3, 0, 0);
    let l = vbpr::model::init::fan_in_uniform_linear(d_in, d_out, &mut rng, &Device::flex());
    assert_eq!(l.weight.val().dims(), [d_in, d_out]);
    let w = vbpr::data::tensors::to_vec(l.weight.val());
    let b = vbpr::data::tensors::to_vec(l.bias.unwrap().val().unsqueeze::<2>());
    let bound = 1.0 / (d_in as f32).sqrt();
    assert!(w.iter().chain(&b).all(|x| x.abs() <= bound));
    let mean = w.iter().sum::<f32>() / w.len() as f32;
    let std = (w.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / w.len() as f32).sqrt();
    assert!(mean.abs() < 0.01 * bound, "mean {mean}");
    assert!(
        (std / (bound / 3f32.sqrt()) - 1.0).abs() < 0.02,
        "std {std}"
    );
    assert!(
        b.iter().any(|&x| x != 0.0),
        "biases are drawn too, not zero"
    );
}

#[test]
fn sac_defaults_are_v_d4rl_generators_and_shipped_configs_parse() {
    use behaviour::sac::SacConfig;
    // philipjball/SAC_PyTorch dmc_branch (train_agent.py, sac.py): the code V-D4RL's README
    // links for its data; 10,000 random env steps = 5,000 agent steps at action repeat 2.
    let d = SacConfig::default();
    assert_eq!(
        (
            d.lr,
            d.init_temperature,
            d.log_std_min,
            d.log_std_max,
            d.seed_steps
        ),
        (1e-4, 1.0, -20.0, 2.0, 5_000)
    );
    assert_eq!(
        (d.hidden_dim, d.hidden_layers, d.batch_size, d.tau, d.gamma),
        (256, 3, 256, 5e-3, 0.99)
    );
    for name in ["sac-cheetah_run.json", "sac-cartpole_swingup.json"] {
        let c = SacConfig::load(Some(&repo().join("configs").join(name))).unwrap();
        assert_eq!(
            (c.lr, c.batch_size),
            (d.lr, d.batch_size),
            "{name} keeps the defaults"
        );
    }
    // The faster CPU variant (curves/README.md) changes only the start: α₀ and lr.
    let fast = SacConfig::load(Some(&repo().join("configs/sac-fast.json"))).unwrap();
    assert_eq!((fast.init_temperature, fast.lr), (0.1, 3e-4));
    assert_eq!(
        (fast.log_std_min, fast.batch_size, fast.tau),
        (d.log_std_min, d.batch_size, d.tau)
    );
}

/// `vbpr behaviour d4rl` through the binary on a tiny SAC run in HalfCheetah-v5: `--samples N`
/// gives expert and medium N transitions each as D4RL counts them (episodes until N, the last
/// one cut and marked a timeout), medium-expert both, medium-replay the replay buffer up to the
/// medium checkpoint; the files read back in h5py with those sizes, and `--episodes 1` gives
/// the first episode of the same rollouts (the seeds do not depend on the budget); the medium
/// card names the rule that picked its checkpoint (`--medium d4rl` by default, or `third`).
#[test]
fn behaviour_d4rl_writes_d4rl_sized_sets_through_the_binary() {
    let run = temp_dir("d4rl-sac");
    behaviour::sac::train(&behaviour::sac::SacArgs {
        task: "HalfCheetah-v5".into(),
        config: behaviour::sac::SacConfig {
            steps: 180,
            ..tiny_sac(180)
        },
        device: vbpr::device::DeviceChoice::Cpu,
        out: run.to_path_buf(),
        resume: false,
        force: false,
        quiet: true,
    })
    .unwrap();
    let d4rl = |out: &std::path::Path, budget: &[&str]| {
        let o = vbpr()
            .args(["behaviour", "d4rl", "--workers", "1", "--quiet", "--run"])
            .arg(&*run)
            .arg("--out")
            .arg(out)
            .args(budget)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let samples = temp_dir("d4rl-samples");
    d4rl(&samples, &["--samples", "1500"]);
    let episode = temp_dir("d4rl-episode");
    d4rl(&episode, &["--episodes", "1", "--medium", "third"]);
    let card = |dir: &std::path::Path, level: &str| -> serde_json::Value {
        serde_json::from_str(&read_text(
            &dir.join(format!("halfcheetah_{level}-v5.card.json")),
        ))
        .unwrap()
    };
    let medium_step = card(&samples, "medium")["policies"][0]["step"]
        .as_u64()
        .unwrap();
    assert!(medium_step > 0 && medium_step < 180, "{medium_step}");
    // The card says which rule picked the medium checkpoint: D4RL's level by default.
    let recipe =
        |dir: &std::path::Path| card(dir, "medium")["recipe"].as_str().unwrap().to_string();
    assert!(
        recipe(&samples).contains("D4RL's medium level (40 normalised)"),
        "{}",
        recipe(&samples)
    );
    assert!(
        recipe(&episode).contains("a third of its return"),
        "{}",
        recipe(&episode)
    );
    assert_eq!(
        card(&samples, "expert")["budget"],
        serde_json::json!({"samples": 1500})
    );
    assert_eq!(
        card(&episode, "expert")["budget"],
        serde_json::json!({"episodes": 1})
    );
    let script = r#"
import h5py, hashlib, json, sys
out = {}
sha = lambda a: hashlib.sha1(a.tobytes()).hexdigest()
for p in sys.argv[1:]:
    f = h5py.File(p, "r")
    rows = [f[k][:] for k in ["observations", "actions", "rewards"]]
    out[p] = [int(f["rewards"].shape[0]), [int(i) for i in f["timeouts"][:].nonzero()[0]],
              int(f["terminals"][:].sum()), f["observations"][:1000].tobytes().hex(),
              [sha(r) for r in rows], [sha(r[:1500]) for r in rows], [sha(r[1500:]) for r in rows]]
print(json.dumps(out))
"#;
    let files: Vec<std::path::PathBuf> = ["expert", "medium", "medium_expert", "medium_replay"]
        .iter()
        .map(|l| samples.join(format!("halfcheetah_{l}-v5.hdf5")))
        .chain([episode.join("halfcheetah_expert-v5.hdf5")])
        .collect();
    let out = std::process::Command::new(python())
        .args(["-c", script])
        .args(&files)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let at = |i: usize| &got[files[i].to_str().unwrap()];
    // Gymnasium's HalfCheetah never terminates and cuts episodes at 1000 steps.
    for i in [0, 1] {
        assert_eq!(at(i)[0], 1500, "{}", files[i].display());
        assert_eq!(
            at(i)[1],
            serde_json::json!([999, 1499]),
            "{}",
            files[i].display()
        );
        assert_eq!(at(i)[2], 0);
    }
    assert_eq!(at(2)[0], 3000);
    assert_eq!(at(2)[1], serde_json::json!([999, 1499, 2499, 2999]));
    // Medium-expert is D4RL's concatenation in its order: the medium rows, then the expert's.
    assert_eq!(
        at(2)[5],
        at(1)[4],
        "medium-expert's first half is not the medium set"
    );
    assert_eq!(
        at(2)[6],
        at(0)[4],
        "medium-expert's second half is not the expert set"
    );
    assert_eq!(at(3)[0].as_u64(), Some(medium_step));
    assert_eq!(at(4)[0], 1000);
    assert_eq!(
        at(4)[3],
        at(0)[3],
        "--episodes 1 is the first episode of --samples' rollouts"
    );

    // --format minari: the same sets as Minari datasets vbpr/halfcheetah/<level>-v5 under the
    // root, read back with every step, each card in its dataset's folder.
    let root = temp_dir("d4rl-minari");
    d4rl(&root, &["--episodes", "1", "--format", "minari"]);
    for (level, steps) in [("expert", 1000), ("medium-expert", 2000)] {
        let dir = root.join(format!("vbpr/halfcheetah/{level}-v5"));
        let ds = vbpr::data::state::StateDataset::load(&dir).unwrap();
        assert_eq!(ds.len(), steps, "{level}");
        let card: serde_json::Value =
            serde_json::from_str(&read_text(&dir.join("card.json"))).unwrap();
        assert_eq!(card["transitions"], steps, "{level}");
    }
}
