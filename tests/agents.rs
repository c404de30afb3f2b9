//! The agents: every loss against numpy golden values (tests/golden/agent_golden.py), the σ schedule,
//! Polyak averaging, the frozen encoder, the cached-feature path, resume, and evaluation of a
//! trained run through `vbpr eval`.

mod common;

use burn::module::{Module, Param};
use burn::nn::LayerNormConfig;
use burn::tensor::{Device, Tensor, TensorData};
use common::*;
use serde_json::Value;
use std::path::Path;
use std::sync::OnceLock;
use vbpr::agent::drqcql::{CqlNoise, CqlSettings};
use vbpr::agent::policy::load_policy;
use vbpr::agent::{bc, drqcql, Actor, Algo, Critic, HeadsConfig};
use vbpr::agent::{features, Agent, AgentConfig, ReprKind};
use vbpr::model::heads::{polyak, SigmaSchedule, Trunk};
use vbpr::objective::td3bc::{self, FeatureBatch};
use vbpr::train::features::{feature_batch, FeatureCache, FeatureSource};
use vbpr::train::{self as agent_loop, EncoderChoice, TrainArgs};

fn golden() -> &'static Vec<Value> {
    static G: OnceLock<Vec<Value>> = OnceLock::new();
    G.get_or_init(|| golden_cases("agent_golden.py"))
}

fn trunk(v: &Value, d: &Device) -> Option<Trunk> {
    (!v.is_null()).then(|| {
        let l = linear(v, d);
        let n = l.weight.dims()[1];
        Trunk {
            linear: l,
            norm: LayerNormConfig::new(n).init(d),
        }
    })
}

fn actor(v: &Value, d: &Device) -> Actor {
    Actor {
        trunk: trunk(&v["trunk"], d),
        policy: mlp(&v["policy"], d),
    }
}

fn critic(v: &Value, d: &Device) -> Critic {
    Critic {
        trunk: trunk(&v["trunk"], d),
        q1: mlp(&v["q1"], d),
        q2: mlp(&v["q2"], d),
    }
}

fn batch(v: &Value, d: &Device) -> FeatureBatch {
    FeatureBatch {
        features: matrix(&v["features"], d),
        next_features: matrix(&v["next_features"], d),
        action: matrix(&v["action"], d),
        reward: matrix(&v["reward"], d),
        discount: matrix(&v["discount"], d),
        pixels: None,
    }
}

/// A golden case's actor, critic and target critic.
fn golden_heads(case: &Value, d: &Device) -> (Actor, Critic, Critic) {
    (
        actor(&case["actor"], d),
        critic(&case["critic"], d),
        critic(&case["target"], d),
    )
}

/// A golden case's (σ, clip, α).
fn golden_settings(case: &Value) -> (f64, f64, f64) {
    let s = &case["settings"];
    let f = |k: &str| s[k].as_f64().unwrap();
    (f("sigma"), f("clip"), f("alpha"))
}

/// A golden case's CQL settings and noise.
fn golden_cql(case: &Value, d: &Device) -> (CqlSettings, CqlNoise) {
    let (s, n) = (&case["settings"], &case["noise"]);
    (
        CqlSettings {
            min_q_weight: s["min_q_weight"].as_f64().unwrap(),
            temperature: s["temperature"].as_f64().unwrap(),
            num_samples: case["dims"]["samples"].as_u64().unwrap() as usize,
        },
        CqlNoise {
            random_actions: matrix(&n["random_actions"], d),
            current: matrix(&n["current"], d),
            next: matrix(&n["next_cql"], d),
        },
    )
}

fn close(got: Tensor<1>, expected: &Value, what: &str) {
    let got = got.into_scalar::<f32>() as f64;
    let e = expected.as_f64().unwrap();
    assert!(
        (got - e).abs() <= 1e-4 * e.abs().max(1.0),
        "{what}: {got} vs numpy {e}"
    );
}

#[test]
fn losses_match_numpy_golden_values() {
    let d = Device::flex();
    for case in golden() {
        let (a, c, t) = golden_heads(case, &d);
        let b = batch(&case["batch"], &d);
        let (sigma, clip, alpha) = golden_settings(case);
        let n = &case["noise"];
        let e = &case["expected"];
        let td = td3bc::critic_loss(&c, &t, &a, &b, sigma, clip, matrix(&n["next"], &d));
        close(td.loss, &e["drqbc_critic"], "DrQ+BC critic");
        close(td.q1.mean(), &e["q1_mean"], "Q1 mean");
        let (loss, lambda) = td3bc::actor_loss(
            &a,
            &c,
            b.features.clone(),
            b.action.clone(),
            sigma,
            clip,
            alpha,
            matrix(&n["actor"], &d),
        );
        close(loss, &e["drqbc_actor"], "DrQ+BC actor");
        close(lambda, &e["drqbc_lambda"], "λ");
        let (settings, noise) = golden_cql(case, &d);
        let cql = drqcql::critic_loss(
            &c,
            &t,
            &a,
            &b,
            sigma,
            clip,
            &settings,
            matrix(&n["next"], &d),
            noise,
        );
        close(cql.loss, &e["drqcql_critic"], "DrQ+CQL critic");
        close(
            drqcql::actor_loss(
                &a,
                &c,
                b.features.clone(),
                sigma,
                clip,
                matrix(&n["actor"], &d),
            ),
            &e["drqcql_actor"],
            "DrQ+CQL actor",
        );
        close(
            bc::actor_loss(
                &a,
                b.features.clone(),
                b.action.clone(),
                sigma,
                clip,
                matrix(&n["actor"], &d),
            ),
            &e["bc_actor"],
            "BC actor",
        );
    }
}

#[test]
fn logsumexp_is_stable_and_exact() {
    let d = Device::flex();
    let x = Tensor::<2>::from_data(
        TensorData::new(vec![1000.0f32, 1000.0, 0.0, 1.0, 2.0, 3.0], [2, 3]),
        &d,
    );
    let v = vbpr::model::heads::logsumexp(x)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    // log(e^1000 + e^1000 + e^0) = 1000 + log 2 (+ e^-1000), with no overflow.
    assert!((v[0] - (1000.0 + 2f32.ln())).abs() < 1e-3, "{v:?}");
    assert!(
        (v[1] - (1f32.exp() + 2f32.exp() + 3f32.exp()).ln()).abs() < 1e-5,
        "{v:?}"
    );
}

#[test]
fn sigma_schedule_is_linear_then_flat() {
    let s = AgentConfig::defaults(Algo::Drqbc).sigma;
    assert_eq!(
        s,
        SigmaSchedule {
            from: 1.0,
            to: 0.1,
            updates: 125_000
        }
    );
    assert!((s.at(0) - 1.0).abs() < 1e-12);
    assert!((s.at(62_500) - 0.55).abs() < 1e-12);
    assert!((s.at(125_000) - 0.1).abs() < 1e-12);
    assert!((s.at(1_000_000) - 0.1).abs() < 1e-12);
}

fn params(m: &impl Module) -> Vec<Vec<f32>> {
    struct V(Vec<Vec<f32>>);
    impl burn::module::ModuleVisitor for V {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.push(
                p.val()
                    .into_data()
                    .convert::<f32>()
                    .try_to_vec::<f32>()
                    .unwrap(),
            );
        }
    }
    let mut v = V(Vec::new());
    m.visit(&mut v);
    v.0
}

#[test]
fn polyak_mixes_every_parameter() {
    let d = Device::flex();
    let cfg = HeadsConfig {
        input_dim: 5,
        trunk_dim: Some(4),
        hidden_dim: 8,
        action_dim: 2,
    };
    let online = Critic::new(&cfg, &mut vbpr::rng::rng_for(1, 1, 0), &d);
    let target = Critic::new(&cfg, &mut vbpr::rng::rng_for(2, 1, 0), &d);
    let (po, pt) = (params(&online), params(&target));
    let mixed = params(&polyak(target, &online, 0.01));
    assert_eq!(mixed.len(), po.len());
    for ((m, o), t) in mixed.iter().zip(&po).zip(&pt) {
        for ((m, o), t) in m.iter().zip(o).zip(t) {
            assert!((m - (0.01 * o + 0.99 * t)).abs() < 1e-6);
        }
    }
}

/// A BPR encoder pretrained for two updates on the learnable fixture, shared by the tests.
fn pretrained() -> &'static Path {
    static DIR: OnceLock<std::path::PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let out = temp_dir("agents-bpr").keep();
        let fx = fixtures();
        let cfg = vbpr::train::PretrainConfig {
            steps: 2,
            batch_size: 4,
            cadence: vbpr::config::Cadence {
                rank: held_rows(8),
                ..vbpr::train::PretrainConfig::default().cadence
            },
            ..Default::default()
        };
        vbpr::train::pretrain(vbpr::train::PretrainArgs {
            dataset: fx.dataset("learnable")["name"]
                .as_str()
                .unwrap()
                .to_string(),
            data_dir: Some(fx.data_dir()),
            config: cfg,
            device: vbpr::device::DeviceChoice::Cpu,
            out: Some(out.clone()),
            resume: false,
            force: false,
            quiet: true,
        })
        .unwrap();
        out
    })
}

fn small(algo: Algo, steps: u64) -> AgentConfig {
    AgentConfig {
        steps,
        batch_size: 8,
        hidden_dim: 32,
        cadence: cadence(1, 2, 2, 16),
        eval_every: 0,
        seed: 4,
        ..AgentConfig::defaults(algo)
    }
}

fn train_args(out: &Path, encoder: EncoderChoice, cfg: AgentConfig, resume: bool) -> TrainArgs {
    let fx = fixtures();
    TrainArgs {
        dataset: fx.dataset("learnable")["name"]
            .as_str()
            .unwrap()
            .to_string(),
        data_dir: Some(fx.data_dir()),
        encoder,
        freeze_all: Some(true),
        cotrain: false,
        config: cfg,
        device: vbpr::device::DeviceChoice::Cpu,
        out: Some(out.to_path_buf()),
        resume,
        force: false,
        quiet: true,
        task: None,
        backgrounds: None,
        eval_workers: 1,
    }
}

fn metric(out: &Path, key: &str) -> Vec<f64> {
    vbpr::metrics::read_jsonl(&out.join("metrics.jsonl"))
        .unwrap()
        .iter()
        .map(|v| v[key].as_f64().unwrap())
        .collect()
}

#[test]
fn frozen_encoder_is_bit_identical_and_gets_no_gradient() {
    let d = Device::flex();
    let (before, _) = vbpr::train::pretrain::load_encoder(pretrained(), &d).unwrap();
    for freeze_all in [true, false] {
        let out = temp_dir(&format!("frozen-{freeze_all}"));
        agent_loop::train(TrainArgs {
            freeze_all: Some(freeze_all),
            ..train_args(
                &out,
                EncoderChoice::Pretrained(pretrained().to_path_buf()),
                small(Algo::Drqbc, 2),
                false,
            )
        })
        .unwrap();
        let (_, after, _) = load_policy(&out, &d).unwrap();
        assert_eq!(
            params(&before),
            params(&after),
            "encoder changed (freeze_all {freeze_all})"
        );
    }
    // No gradient reaches a frozen encoder.
    let ad = d.clone().autodiff();
    let (enc, ecfg) = vbpr::train::pretrain::load_encoder(pretrained(), &ad).unwrap();
    let enc = enc.no_grad();
    let heads = ReprKind::Frozen.heads(&ecfg.config, &small(Algo::Drqbc, 1), 6);
    let c = Critic::new(&heads, &mut vbpr::rng::rng_for(0, 1, 0), &ad);
    let pixels = Tensor::<4>::ones([2, 9, 84, 84], &ad).mul_scalar(100.0);
    let f = features(&enc, ReprKind::Frozen, pixels);
    let (q1, _) = c.forward(f, Tensor::zeros([2, 6], &ad));
    let grads = q1.mean().backward();
    assert!(enc.convs[0].weight.val().grad(&grads).is_none());
    assert!(enc.trunk.weight.val().grad(&grads).is_none());
    assert!(c.q1.layers[0].weight.val().grad(&grads).is_some());
}

#[test]
fn cached_and_on_the_fly_features_give_the_same_loss() {
    let fx = fixtures();
    let spec = vbpr::data::resolve_dataset(
        fx.dataset("learnable")["name"].as_str().unwrap(),
        Some(&fx.data_dir()),
    )
    .unwrap();
    let (store, _) =
        vbpr::data::FrameStore::load(&spec.files, spec.format, Default::default()).unwrap();
    let d = Device::flex().autodiff();
    let (enc, ecfg) = vbpr::train::pretrain::load_encoder(pretrained(), &d).unwrap();
    let enc = enc.no_grad();
    let cache = FeatureCache::build(&store, &enc, &d, true);
    let ids: Vec<usize> = (0..store.len()).step_by(7).take(12).collect();
    let source = |cache| FeatureSource {
        encoder: &enc,
        kind: ReprKind::Frozen,
        cache,
        next: true,
        gpu: None,
    };
    let cached = feature_batch(&store, &ids, None, 4, &source(Some(&cache)), &d);
    let fly = feature_batch(&store, &ids, None, 4, &source(None), &d);
    let cfg = small(Algo::Drqbc, 1);
    let heads = ReprKind::Frozen.heads(&ecfg.config, &cfg, 6);
    let agent = Agent::new(ReprKind::Frozen, enc.clone(), &heads, &cfg, &d);
    let noise = || agent.draw_noise(&mut vbpr::rng::rng_for(0, 9, 0), ids.len());
    let a = agent.losses(&cached, 60_000, noise());
    let b = agent.losses(&fly, 60_000, noise());
    let (ca, cb) = (
        a.critic_loss.unwrap().into_scalar::<f32>(),
        b.critic_loss.unwrap().into_scalar::<f32>(),
    );
    let (aa, ab) = (
        a.actor_loss.into_scalar::<f32>(),
        b.actor_loss.into_scalar::<f32>(),
    );
    assert!(
        (ca - cb).abs() < 1e-4 * ca.abs().max(1.0),
        "critic {ca} vs {cb}"
    );
    assert!(
        (aa - ab).abs() < 1e-4 * aa.abs().max(1.0),
        "actor {aa} vs {ab}"
    );
}

#[test]
fn resume_continues_the_same_loss_sequence() {
    for (algo, encoder) in [
        (
            Algo::Drqbc,
            EncoderChoice::Pretrained(pretrained().to_path_buf()),
        ),
        (
            Algo::Drqcql,
            EncoderChoice::Pretrained(pretrained().to_path_buf()),
        ),
        (Algo::Bc, EncoderChoice::Scratch),
    ] {
        let a = temp_dir(&format!("resume-a-{}", algo.name()));
        agent_loop::train(train_args(&a, encoder.clone(), small(algo, 4), false)).unwrap();
        let b = temp_dir(&format!("resume-b-{}", algo.name()));
        agent_loop::train(train_args(&b, encoder.clone(), small(algo, 2), false)).unwrap();
        agent_loop::train(train_args(&b, encoder.clone(), small(algo, 4), true)).unwrap();
        assert_eq!(
            metric(&a, "actor_loss"),
            metric(&b, "actor_loss"),
            "{}",
            algo.name()
        );
        assert_eq!(metric(&a, "actor_loss").len(), 4);
        if algo != Algo::Bc {
            assert_eq!(
                metric(&a, "critic_loss"),
                metric(&b, "critic_loss"),
                "{}",
                algo.name()
            );
        }
    }
}

#[test]
fn scratch_drqbc_trains_its_encoder_and_evaluates_through_vbpr_eval() {
    let out = temp_dir("scratch-eval");
    let cfg = AgentConfig {
        eval_every: 2,
        eval_episodes: 1,
        eval_max_steps: 3,
        ..small(Algo::Drqbc, 2)
    };
    let seed = cfg.seed;
    let summary = agent_loop::train(train_args(&out, EncoderChoice::Scratch, cfg, false)).unwrap();
    assert_eq!(summary.updates, 2);
    // The critic trained the convolutions: the saved policy's encoder is not the fresh one the
    // run started from (same seed and stream as the run's own initialisation).
    let d = Device::flex();
    let (card, trained, _) = vbpr::agent::policy::load_policy(&out, &d).unwrap();
    let fresh = vbpr::model::Encoder::new(
        &card.encoder,
        &mut vbpr::rng::rng_for(seed, vbpr::rng::stream::INIT, 0),
        &d,
    );
    let conv = |e: &vbpr::model::Encoder, i: usize| {
        e.convs[i]
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    for i in 0..4 {
        assert_ne!(conv(&trained, i), conv(&fresh, i), "conv {i} did not train");
    }
    let evals = vbpr::metrics::read_jsonl(&out.join("eval.jsonl")).unwrap();
    let updates: Vec<u64> = evals
        .iter()
        .map(|v| v["update"].as_u64().unwrap())
        .collect();
    assert_eq!(updates, vec![0, 2]);
    for key in [
        "critic_loss",
        "actor_loss",
        "q_mean",
        "lambda",
        "sigma",
        "updates_per_s",
    ] {
        assert!(!metric(&out, key).is_empty(), "{key}");
    }
    assert!(
        vbpr::metrics::read_jsonl(&out.join("metrics.jsonl")).unwrap()[1]["zeta"]
            .as_u64()
            .unwrap()
            >= 1
    );
    // The trained policy plugs into `vbpr eval`.
    let jsonl = out.join("eval-cli.jsonl");
    let r = vbpr()
        .args([
            "eval",
            "--task",
            "cheetah_run",
            "--episodes",
            "1",
            "--max-steps",
            "3",
            "--quiet",
            "--policy",
        ])
        .arg(&out)
        .arg("--out")
        .arg(&jsonl)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let lines = vbpr::metrics::read_jsonl(&jsonl).unwrap();
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0]["length"], 3);
    assert_eq!(lines[0]["policy"], out.display().to_string());
}

#[test]
fn shipped_configs_parse_and_match_v_d4rl() {
    let bc = AgentConfig::defaults(Algo::Drqbc);
    assert_eq!(
        (bc.nstep, bc.batch_size, bc.tau, bc.alpha, bc.steps),
        (3, 256, 0.01, 2.5, 550_000)
    );
    let cql = AgentConfig::defaults(Algo::Drqcql);
    assert_eq!(
        (cql.nstep, cql.cql.min_q_weight, cql.cql.num_samples),
        (1, 10.0, 10)
    );
    use vbpr::config::BudgetName;
    let release = BudgetName::BprRelease.budget();
    assert_eq!((release.bpr_steps, release.agent_steps), (50_000, 55_000));
    assert_eq!(BudgetName::Vd4rl.budget().agent_steps, 550_000);
    let pretrain: vbpr::train::PretrainConfig =
        vbpr::config::load_json(&repo().join("configs/pretrain.json")).unwrap();
    assert_eq!(
        pretrain,
        vbpr::train::PretrainConfig::default(),
        "configs/pretrain.json is the default"
    );
}

#[test]
fn min_pair_sends_the_gradient_to_the_smaller_q() {
    // Clipped double Q relies on it: the actor must climb min(Q1, Q2), not the larger one.
    use burn::module::Param;
    use burn::tensor::{Device, Tensor, TensorData};
    let device = Device::flex().autodiff();
    let q = |v: Vec<f32>| {
        Param::from_tensor(Tensor::<2>::from_data(TensorData::new(v, [3, 1]), &device))
    };
    let (q1, q2) = (q(vec![1.0, 5.0, -2.0]), q(vec![3.0, 4.0, -1.0]));
    let grads = q1.val().min_pair(q2.val()).sum().backward();
    let g = |p: &Param<Tensor<2>>| -> Vec<f32> {
        p.val()
            .grad(&grads)
            .unwrap()
            .into_data()
            .convert::<f32>()
            .try_to_vec()
            .unwrap()
    };
    assert_eq!(g(&q1), vec![1.0, 0.0, 1.0]);
    assert_eq!(g(&q2), vec![0.0, 1.0, 0.0]);
}

/// Every parameter of the heads gets a gradient from its loss — including the trunks'
/// LayerNorms, whose lazily initialised parameters share their require-grad flag with every
/// clone (a `clone().no_grad()` for the target critic once switched them off for the critic).
#[test]
fn every_head_parameter_is_trained_by_its_loss() {
    use burn::module::ModuleVisitor;
    use vbpr::model::heads::detached_copy;
    let d = Device::flex().autodiff();
    let heads = HeadsConfig {
        input_dim: 12,
        trunk_dim: Some(5),
        hidden_dim: 8,
        action_dim: 3,
    };
    let mut rng = vbpr::rng::rng_for(0, 1, 0);
    let critic = Critic::new(&heads, &mut rng, &d);
    let actor = Actor::new(&heads, &mut rng, &d);
    let _target = detached_copy(&critic);
    let _frozen_view = detached_copy(&actor);
    struct Missing<'a>(&'a burn::tensor::Gradients, Vec<String>);
    impl ModuleVisitor for Missing<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if p.val().grad(self.0).is_none() {
                self.1.push(format!("{:?}", p.val().dims()));
            }
        }
    }
    let x = Tensor::<2>::ones([4, 12], &d);
    let a = Tensor::<2>::ones([4, 3], &d).mul_scalar(0.5);
    let (q1, q2) = critic.forward(x.clone(), a);
    let grads = (q1 + q2).sum().backward();
    let mut m = Missing(&grads, Vec::new());
    critic.visit(&mut m);
    assert!(
        m.1.is_empty(),
        "critic parameters without gradient: {:?}",
        m.1
    );
    let grads = actor.mean(x).sum().backward();
    let mut m = Missing(&grads, Vec::new());
    actor.visit(&mut m);
    assert!(
        m.1.is_empty(),
        "actor parameters without gradient: {:?}",
        m.1
    );
}

/// `--layout release` (the BPR release code): the predictor reads the raw conv features, so
/// pretraining trains the convs but not the 256-d head; encoder.json records the layout, and an
/// agent on that encoder keeps its own trunks on the frozen convs (`--freeze all` is refused).
#[test]
fn release_layout_pretrains_the_convs_and_agents_follow_it() {
    let fx = fixtures();
    let out = temp_dir("bpr-release");
    let cfg = vbpr::train::PretrainConfig {
        steps: 3,
        batch_size: 4,
        cadence: vbpr::config::Cadence {
            rank: held_rows(8),
            ..vbpr::train::PretrainConfig::default().cadence
        },
        layout: vbpr::model::Layout::Release,
        ..Default::default()
    };
    let summary = vbpr::train::pretrain(vbpr::train::PretrainArgs {
        dataset: fx.dataset("learnable")["name"]
            .as_str()
            .unwrap()
            .to_string(),
        data_dir: Some(fx.data_dir()),
        config: cfg.clone(),
        device: vbpr::device::DeviceChoice::Cpu,
        out: Some(out.clone()),
        resume: false,
        force: false,
        quiet: true,
    })
    .unwrap();
    assert_eq!(summary.layout, vbpr::model::Layout::Release);
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("encoder.json")).unwrap()).unwrap();
    assert_eq!(card["layout"], "release");
    // The same seed's initial encoder, for comparison: convs moved, the 256-d head did not.
    let d = Device::flex();
    let (trained, card) = vbpr::train::pretrain::load_encoder(&out, &d).unwrap();
    let mut rng = vbpr::rng::rng_for(cfg.seed, vbpr::rng::stream::INIT, 0);
    let init = vbpr::model::Encoder::new(&card.config, &mut rng, &d);
    let flat = |e: &vbpr::model::Encoder| -> (Vec<f32>, Vec<f32>) {
        let conv = e.convs[0]
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let head = e
            .trunk
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        (conv, head)
    };
    let ((c0, h0), (c1, h1)) = (flat(&init), flat(&trained));
    assert_ne!(c0, c1, "the predictor's loss trains the convs");
    assert_eq!(h0, h1, "the 256-d head is not on the release layout's path");

    let agent_out = temp_dir("bpr-release-agent");
    let mut args = train_args(
        &agent_out,
        EncoderChoice::Pretrained(out.clone()),
        small(Algo::Drqbc, 2),
        false,
    );
    args.freeze_all = None;
    vbpr::train::train(args.clone()).unwrap();
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(agent_out.join("config.json")).unwrap())
            .unwrap();
    assert_eq!(config["layout"], "release");
    assert_eq!(config["representation"], "frozen_conv");
    args.freeze_all = Some(true);
    let all = temp_dir("bpr-release-all");
    args.out = Some(all.to_path_buf());
    let err = vbpr::train::train(args).unwrap_err().to_string();
    assert!(
        err.contains("release layout") && err.contains("--freeze conv"),
        "{err}"
    );
}

/// Gradients of every agent loss against float64 central differences of the numpy maths
/// (tests/golden/agent_golden.py), with its stop-gradients: what reaches the critic's weights and —
/// from scratch, through the features — the encoder; that the TD target is detached (no
/// gradient to the next features, the target or the actor), that λ is detached (the golden
/// with λ differentiated is told apart), that the actor's loss never reaches the features (the
/// encoder) or the critic, what the CQL loss sends to the features (a scratch CQL encoder
/// trains on it) and that neither critic loss reaches the actor, and what BC sends to the
/// features (BC trains its encoder).
#[test]
fn gradients_match_float64_finite_differences() {
    let d = Device::flex().autodiff();
    let grad_of = |p: &Param<Tensor<2>>, grads: &burn::tensor::Gradients| {
        p.grad(grads)
            .map(|g| g.into_data().try_to_vec::<f32>().unwrap())
    };
    let assert_grad = |got: Option<Vec<f32>>, want: &Value, what: &str| {
        common::assert_grad(got, want, GradTolerance::OfLargest(2e-3), what)
    };
    let none_or_zero = |g: Option<Vec<f32>>, what: &str| {
        if let Some(g) = g {
            assert!(g.iter().all(|v| *v == 0.0), "{what} gets a gradient: {g:?}");
        }
    };
    for case in golden() {
        let (a, c, t) = golden_heads(case, &d);
        let mut b = batch(&case["batch"], &d);
        let features = Param::from_tensor(b.features.clone());
        let next = Param::from_tensor(b.next_features.clone());
        b.features = features.val();
        b.next_features = next.val();
        let (sigma, clip, alpha) = golden_settings(case);
        let n = &case["noise"];
        let g = &case["gradients"];
        // DrQ+BC critic.
        let td = td3bc::critic_loss(&c, &t, &a, &b, sigma, clip, matrix(&n["next"], &d));
        let grads = td.loss.backward();
        assert_grad(
            grad_of(&c.q1.layers[0].weight, &grads),
            &g["critic_q1_w0"],
            "critic q1 W0",
        );
        assert_grad(
            grad_of(&features, &grads),
            &g["critic_features"],
            "critic → features",
        );
        none_or_zero(grad_of(&next, &grads), "next features (TD target)");
        none_or_zero(grad_of(&t.q1.layers[0].weight, &grads), "target critic");
        none_or_zero(
            grad_of(&a.policy.layers[0].weight, &grads),
            "actor in the critic loss",
        );
        // DrQ+BC actor: λ detached, the features and the critic untouched.
        let (loss, _) = td3bc::actor_loss(
            &a,
            &c,
            b.features.clone(),
            b.action.clone(),
            sigma,
            clip,
            alpha,
            matrix(&n["actor"], &d),
        );
        let grads = loss.backward();
        let last = a.policy.layers.len() - 1;
        let got = grad_of(&a.policy.layers[last].weight, &grads);
        assert_grad(
            got.clone(),
            &g["actor_policy_wlast"],
            "actor last W (λ detached)",
        );
        let tracked = f32s(&g["actor_policy_wlast_lambda_tracked"]);
        assert!(
            got.unwrap()
                .iter()
                .zip(&tracked)
                .any(|(x, y)| (x - y).abs() > 1e-3),
            "the golden cannot tell a tracked λ apart"
        );
        none_or_zero(
            grad_of(&features, &grads),
            "features in the actor loss (encoder)",
        );
        // DrQ+CQL critic.
        let (settings, noise) = golden_cql(case, &d);
        let cql = drqcql::critic_loss(
            &c,
            &t,
            &a,
            &b,
            sigma,
            clip,
            &settings,
            matrix(&n["next"], &d),
            noise,
        );
        let grads = cql.loss.backward();
        assert_grad(
            grad_of(&c.q1.layers[0].weight, &grads),
            &g["cql_q1_w0"],
            "CQL critic q1 W0",
        );
        assert_grad(
            grad_of(&features, &grads),
            &g["cql_features"],
            "CQL critic → features",
        );
        none_or_zero(grad_of(&next, &grads), "next features (CQL TD target)");
        none_or_zero(
            grad_of(&t.q1.layers[0].weight, &grads),
            "target critic (CQL)",
        );
        none_or_zero(
            grad_of(&a.policy.layers[0].weight, &grads),
            "actor in the CQL critic loss",
        );
        // DrQ+CQL actor: never the features.
        let grads = drqcql::actor_loss(
            &a,
            &c,
            b.features.clone(),
            sigma,
            clip,
            matrix(&n["actor"], &d),
        )
        .backward();
        none_or_zero(grad_of(&features, &grads), "features in the CQL actor loss");
        // BC: the actor's loss is what trains the encoder.
        let grads = vbpr::agent::bc::actor_loss(
            &a,
            b.features.clone(),
            b.action.clone(),
            sigma,
            clip,
            matrix(&n["actor"], &d),
        )
        .backward();
        assert_grad(
            grad_of(&features, &grads),
            &g["bc_features"],
            "BC → features",
        );
        assert_grad(
            grad_of(&a.policy.layers[0].weight, &grads),
            &g["bc_policy_w0"],
            "BC W0",
        );
    }
}

/// Co-training (`vbpr train --cotrain bpr`): one agent update moves the encoder exactly as one
/// BPR step alone would (same batch, same predictor init, same Adam) — the BPR gradient
/// reaches it, the actor's and critic's do not — and the heads still learn.
#[test]
fn cotraining_trains_the_encoder_with_the_bpr_loss_only() {
    use burn::optim::GradientsParams;
    use vbpr::model::{Encoder, EncoderConfig, Predictor};
    let d = Device::flex().autodiff();
    let enc_cfg = EncoderConfig {
        image_size: 20,
        in_channels: 9,
        conv_channels: 8,
        feature_dim: 16,
    };
    let cfg = small(Algo::Drqbc, 1);
    let mut rng = vbpr::rng::rng_for(3, vbpr::rng::stream::INIT, 0);
    let encoder = Encoder::new(&enc_cfg, &mut rng, &d);
    let heads = ReprKind::Cotrain.heads(&enc_cfg, &cfg, 3);
    let mut agent = Agent::new(ReprKind::Cotrain, encoder.clone(), &heads, &cfg, &d);
    let b = 4;
    let px = |seed: u64| {
        let vals: Vec<f32> = (0..b * 9 * 20 * 20)
            .map(|i| ((i as u64 * 2654435761 + seed * 97) % 256) as f32)
            .collect();
        Tensor::<4>::from_data(TensorData::new(vals, [b, 9, 20, 20]), &d)
    };
    let (obs, next) = (px(1), px(2));
    let action = Tensor::<2>::from_data(
        TensorData::new(
            vec![
                0.5f32, -0.3, 0.2, 0.1, 0.9, -0.4, -0.7, 0.2, 0.6, 0.3, -0.1, 0.8,
            ],
            [b, 3],
        ),
        &d,
    );
    let batch = FeatureBatch {
        features: agent.encoder.forward(obs.clone()),
        next_features: agent.encoder.forward(next),
        action: action.clone(),
        reward: Tensor::<2>::ones([b, 1], &d),
        discount: Tensor::<2>::ones([b, 1], &d).mul_scalar(0.97),
        pixels: None,
    };
    let critic_before = agent.critic.q1.layers[0].weight.val().into_data();
    let stats = agent.update(
        &batch,
        0,
        &mut vbpr::rng::rng_for(3, vbpr::rng::stream::TRAIN_STEP, 0),
    );
    assert!(stats.bpr_loss.is_some() && stats.critic_loss.is_some());
    // The reference: one BPR step on the same encoder with the agent's predictor init.
    let predictor = Predictor::new(
        16,
        256,
        3,
        &mut vbpr::rng::rng_for(cfg.seed, vbpr::rng::stream::INIT, 2),
        &d,
    );
    let loss = vbpr::objective::bpr_loss(predictor.forward(encoder.forward(obs)), action);
    let mut grads = loss.backward();
    let g = GradientsParams::from_module(&mut grads, &encoder);
    let reference = vbpr::optim::adam(cfg.adam_eps).step(cfg.lr, encoder, g);
    let w = |e: &Encoder| -> Vec<f32> {
        e.convs
            .iter()
            .flat_map(|c| c.weight.val().into_data().try_to_vec::<f32>().unwrap())
            .chain(
                e.trunk
                    .weight
                    .val()
                    .into_data()
                    .try_to_vec::<f32>()
                    .unwrap(),
            )
            .collect()
    };
    let (got, want) = (w(&agent.encoder), w(&reference));
    let worst = got
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(
        worst < 1e-6,
        "encoder differs from a BPR-only step by {worst}"
    );
    assert_ne!(
        agent.critic.q1.layers[0].weight.val().into_data(),
        critic_before,
        "the critic still trains"
    );
}

/// `--cotrain bpr` end to end: the run records the representation, logs the BPR loss beside
/// the agent's, checkpoints and resumes the predictor, and refuses a pretrained encoder.
#[test]
fn cotrain_run_logs_the_bpr_loss_and_resumes_exactly() {
    let whole = temp_dir("cotrain-whole");
    let cfg = small(Algo::Drqbc, 4);
    let mut args = train_args(&whole, EncoderChoice::Scratch, cfg.clone(), false);
    args.cotrain = true;
    vbpr::train::train(args.clone()).unwrap();
    let config: Value =
        serde_json::from_str(&std::fs::read_to_string(whole.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["representation"], "cotrain");
    let bpr = metric(&whole, "bpr_loss");
    assert_eq!(bpr.len(), 4);
    // Stopped at the checkpoint (update 2) and resumed: the same losses.
    let cut = temp_dir("cotrain-cut");
    let mut first = train_args(
        &cut,
        EncoderChoice::Scratch,
        AgentConfig {
            steps: 2,
            ..cfg.clone()
        },
        false,
    );
    first.cotrain = true;
    vbpr::train::train(first).unwrap();
    let mut rest = train_args(&cut, EncoderChoice::Scratch, cfg, true);
    rest.cotrain = true;
    vbpr::train::train(rest).unwrap();
    assert_eq!(metric(&cut, "bpr_loss"), bpr);
    assert_eq!(metric(&cut, "critic_loss"), metric(&whole, "critic_loss"));
    args.encoder = EncoderChoice::Pretrained(pretrained().to_path_buf());
    let other = temp_dir("cotrain-pretrained");
    args.out = Some(other.to_path_buf());
    let err = vbpr::train::train(args).unwrap_err().to_string();
    assert!(err.contains("--encoder scratch"), "{err}");
}

/// Two more bad inputs, each one message naming the file: a corrupt checkpoint on resume, and a
/// pretrained encoder whose input shape differs from the dataset's.
#[test]
fn corrupt_checkpoint_and_mismatched_encoder_are_clear_errors() {
    let out = temp_dir("corrupt-ckpt");
    let base = small(Algo::Bc, 2);
    let cfg = AgentConfig {
        cadence: vbpr::config::Cadence {
            checkpoint_every: 1,
            ..base.cadence
        },
        ..base
    };
    vbpr::train::train(train_args(&out, EncoderChoice::Scratch, cfg.clone(), false)).unwrap();
    let state = vbpr::checkpoint::latest(&out).unwrap().join("state.json");
    std::fs::write(&state, "{ not json").unwrap();
    let err = format!(
        "{:#}",
        vbpr::train::train(train_args(
            &out,
            EncoderChoice::Scratch,
            AgentConfig { steps: 3, ..cfg },
            true
        ))
        .unwrap_err()
    );
    assert!(err.contains("state.json") && !err.contains('\n'), "{err}");
    // An 84 px encoder on the 64 px npz dataset.
    let fx = fixtures();
    let mut args = train_args(
        &temp_dir("mismatch"),
        EncoderChoice::Pretrained(pretrained().to_path_buf()),
        small(Algo::Drqbc, 1),
        false,
    );
    args.dataset = fx.dataset("npz")["name"].as_str().unwrap().to_string();
    args.task = Some("walker_walk".into());
    let err = format!("{:#}", vbpr::train::train(args).unwrap_err());
    assert!(
        err.contains("encoder expects 84px") && err.contains(&pretrained().display().to_string()),
        "{err}"
    );
}

/// The feature cache at each episode's last valid sample (row = end − n): its next features
/// are the stack ending at the episode's last row, exactly as computed on the fly.
#[test]
fn feature_cache_at_each_episodes_last_valid_sample() {
    let fx = fixtures();
    let spec = vbpr::data::resolve_dataset(
        fx.dataset("learnable")["name"].as_str().unwrap(),
        Some(&fx.data_dir()),
    )
    .unwrap();
    let (store, _) =
        vbpr::data::FrameStore::load(&spec.files, spec.format, Default::default()).unwrap();
    let d = Device::flex().autodiff();
    let (enc, _) = vbpr::train::pretrain::load_encoder(pretrained(), &d).unwrap();
    let enc = enc.no_grad();
    let cache = FeatureCache::build(&store, &enc, &d, true);
    let n = store.options().nstep;
    let last: Vec<usize> = store
        .episodes()
        .iter()
        .map(|e| {
            let row = e.start + e.len - n;
            (0..store.len())
                .find(|&k| store.sample_row(k) == row)
                .unwrap()
        })
        .collect();
    assert_eq!(last.len(), 6);
    for &k in &last {
        assert!(
            !store.has_ahead(k, n + 1),
            "sample {k} is its episode's last"
        );
    }
    let source = |cache| FeatureSource {
        encoder: &enc,
        kind: ReprKind::Frozen,
        cache,
        next: true,
        gpu: None,
    };
    let cached = feature_batch(&store, &last, None, 4, &source(Some(&cache)), &d);
    let fly = feature_batch(&store, &last, None, 4, &source(None), &d);
    let v = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    let (a, b) = (v(cached.next_features), v(fly.next_features));
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    assert!(
        worst < 1e-5,
        "next features at the last sample differ by {worst}"
    );
    assert_eq!(v(cached.reward), v(fly.reward));
}
