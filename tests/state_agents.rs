//! TD3+BC on state (the D4RL half's backbone) against numpy (tests/golden/td3bc_state_golden.py):
//! the critic's TD loss with target policy smoothing and done masking, the actor's loss with λ
//! detached, their gradients against float64 central differences, and that the critic's loss
//! reaches neither the actor nor the targets; one `Td3bc::update` steps the actor only every
//! second time and moves the targets by τ. CQL (tests/golden/cql_state_golden.py) and EDAC
//! (tests/golden/edac_state_golden.py) likewise, EDAC's diversity term against differences of differences.

mod common;

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor};
use common::*;
use serde_json::Value;
use vbpr::agent::state::td3bc::{
    actor_loss, actor_loss_and_terms, critic_loss, critic_loss_and_grads, StateBatch, Td3bc,
    Td3bcSettings,
};
use vbpr::agent::{Actor, Critic};

fn actor(v: &Value, d: &Device) -> Actor {
    Actor {
        trunk: None,
        policy: mlp(v, d),
    }
}

fn critic(v: &Value, d: &Device) -> Critic {
    Critic {
        trunk: None,
        q1: mlp(&v["q1"], d),
        q2: mlp(&v["q2"], d),
    }
}

fn batch(v: &Value, d: &Device) -> StateBatch {
    StateBatch {
        state: matrix(&v["state"], d),
        action: matrix(&v["action"], d),
        reward: matrix(&v["reward"], d),
        next_state: matrix(&v["next_state"], d),
        not_done: matrix(&v["not_done"], d),
    }
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_scalar::<f32>() as f64
}

fn grad(p: &Param<Tensor<2>>, grads: &burn::tensor::Gradients) -> Option<Vec<f32>> {
    p.grad(grads)
        .map(|g| g.into_data().try_to_vec::<f32>().unwrap())
}

/// A numpy golden's gradient, to 2e-3 of its largest entry.
fn assert_grad(got: Option<Vec<f32>>, want: &Value, what: &str) {
    common::assert_grad(got, want, GradTolerance::OfLargest(2e-3), what);
}

#[test]
fn td3bc_state_losses_and_gradients_match_numpy() {
    let d = Device::flex().autodiff();
    let s = Td3bcSettings::default();
    for case in golden_cases("td3bc_state_golden.py") {
        let (pi, pi_t) = (actor(&case["actor"], &d), actor(&case["actor_target"], &d));
        let (q, q_t) = (
            critic(&case["critic"], &d),
            critic(&case["critic_target"], &d),
        );
        let b = batch(&case["batch"], &d);
        let loss = critic_loss(&q, &q_t, &pi_t, &b, &s, matrix(&case["noise"], &d));
        let want = case["expected"]["critic_loss"].as_f64().unwrap();
        let got = scalar(loss.clone());
        assert!(
            (got - want).abs() < 1e-4 * want.abs().max(1.0),
            "critic {got} vs {want}"
        );
        let grads = loss.backward();
        let g = &case["gradients"];
        assert_grad(
            grad(&q.q1.layers[0].weight, &grads),
            &g["critic_q1_w0"],
            "Q1 W0",
        );
        assert_grad(
            grad(&q.q2.layers[2].weight, &grads),
            &g["critic_q2_w2"],
            "Q2 W2",
        );
        for (p, what) in [
            (&q_t.q1.layers[0].weight, "target critic"),
            (&pi_t.policy.layers[0].weight, "target actor"),
        ] {
            if let Some(g) = grad(p, &grads) {
                assert!(g.iter().all(|v| *v == 0.0), "{what} gets a gradient");
            }
        }
        let loss = actor_loss(&pi, &q, &b, &s);
        let want = case["expected"]["actor_loss"].as_f64().unwrap();
        let got = scalar(loss.clone());
        assert!(
            (got - want).abs() < 1e-4 * want.abs().max(1.0),
            "actor {got} vs {want}"
        );
        // The logged terms: the same loss bit for bit, and its parts recombine into it, with
        // the BC error as computed here from the policy's actions and the batch's.
        let (same, terms) = actor_loss_and_terms(&pi, &q, &b, &s);
        assert_eq!(scalar(same).to_bits(), got.to_bits());
        let (q_mean, q_max, bc) = (scalar(terms.q_mean), scalar(terms.q_max), scalar(terms.bc));
        let pi_a = pi
            .mean(b.state.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let a = b.action.clone().into_data().try_to_vec::<f32>().unwrap();
        let mse: f64 = pi_a
            .iter()
            .zip(&a)
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum::<f64>()
            / a.len() as f64;
        assert!((bc - mse).abs() < 1e-6, "bc {bc} vs {mse}");
        assert!(q_max >= q_mean, "{q_max} < {q_mean}");
        let q_pi =
            q.q1.forward(q.input(b.state.clone(), pi.mean(b.state.clone())))
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
        let abs_mean = q_pi.iter().map(|v| v.abs() as f64).sum::<f64>() / q_pi.len() as f64;
        let recombined = -(s.alpha / abs_mean) * q_mean + bc;
        assert!(
            (recombined - got).abs() < 1e-4 * got.abs().max(1.0),
            "{recombined} vs {got}"
        );
        let grads = loss.backward();
        assert_grad(
            grad(&pi.policy.layers[0].weight, &grads),
            &g["actor_w0"],
            "π W0 (λ fixed)",
        );
        assert_grad(
            grad(&pi.policy.layers[2].weight, &grads),
            &g["actor_w2"],
            "π W2 (λ fixed)",
        );
    }
}

/// The update's critic step runs the two heads' passes on two threads: its loss and every
/// gradient equal the single-graph `critic_loss(..).backward()` bit for bit.
#[test]
fn td3bc_state_threaded_critic_step_equals_the_single_graph_one() {
    let d = Device::flex().autodiff();
    let s = Td3bcSettings::default();
    for case in golden_cases("td3bc_state_golden.py") {
        let pi_t = actor(&case["actor_target"], &d);
        let (q, q_t) = (
            critic(&case["critic"], &d),
            critic(&case["critic_target"], &d),
        );
        let b = batch(&case["batch"], &d);
        let noise = || matrix(&case["noise"], &d);
        let loss = critic_loss(&q, &q_t, &pi_t, &b, &s, noise());
        let want_loss = scalar(loss.clone());
        let mut grads = loss.backward();
        let want = burn::optim::GradientsParams::from_module(&mut grads, &q);
        let (got_loss, got) = critic_loss_and_grads(&q, &q_t, &pi_t, &b, &s, noise());
        assert_eq!(scalar(got_loss).to_bits(), want_loss.to_bits());
        assert_eq!(got.len(), want.len(), "one gradient per critic parameter");
        let values = |g: Option<Tensor<2>>| g.unwrap().into_data().try_to_vec::<f32>().unwrap();
        for (i, layer) in q.q1.layers.iter().chain(&q.q2.layers).enumerate() {
            let id = layer.weight.id;
            assert_eq!(
                values(got.get(id)),
                values(want.get(id)),
                "layer {i} weight"
            );
            let id = layer.bias.as_ref().unwrap().id;
            let (g, w) = (got.get::<1>(id).unwrap(), want.get::<1>(id).unwrap());
            assert_eq!(
                g.into_data().try_to_vec::<f32>().unwrap(),
                w.into_data().try_to_vec::<f32>().unwrap(),
                "layer {i} bias"
            );
        }
    }
}

fn values<M: Module>(m: &M) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.extend(
                p.val()
                    .into_data()
                    .convert::<f32>()
                    .try_to_vec::<f32>()
                    .unwrap(),
            );
        }
    }
    let mut c = Collect(Vec::new());
    m.visit(&mut c);
    c.0
}

#[test]
fn td3bc_state_update_delays_the_actor_and_moves_the_targets_by_tau() {
    let d = Device::flex().autodiff();
    let mut rng = vbpr::rng::rng_for(0, vbpr::rng::stream::INIT, 0);
    let mut agent = Td3bc::new(5, 2, Td3bcSettings::default(), &mut rng, &d);
    let b = StateBatch {
        state: Tensor::<2>::ones([8, 5], &d).mul_scalar(0.3),
        action: Tensor::<2>::ones([8, 2], &d).mul_scalar(0.5),
        reward: Tensor::<2>::ones([8, 1], &d),
        next_state: Tensor::<2>::ones([8, 5], &d).mul_scalar(-0.2),
        not_done: Tensor::<2>::ones([8, 1], &d),
    };
    let noise = || Tensor::<2>::zeros([8, 2], &d);
    let (actor0, critic0) = (values(&*agent.actor), values(&*agent.critic));
    let critic_target0 = agent.critic_target_values();
    assert_eq!(
        critic_target0, critic0,
        "the target critic starts as a copy"
    );
    let stats = agent.update(&b, noise());
    assert!(
        stats.actor_loss.is_none(),
        "the actor waits for the 2nd update"
    );
    assert_eq!(values(&*agent.actor), actor0);
    assert_ne!(values(&*agent.critic), critic0);
    // The target critic stays put on an update that does not step the actor.
    assert_eq!(agent.critic_target_values(), critic_target0);
    let actor1 = values(&*agent.actor);
    let stats = agent.update(&b, noise());
    assert!(stats.actor_loss.is_some());
    assert_ne!(values(&*agent.actor), actor1);
    // On the actor's update it moves by τ toward the critic as just stepped.
    let critic2 = values(&*agent.critic);
    for ((t, o), t0) in agent
        .critic_target_values()
        .iter()
        .zip(&critic2)
        .zip(&critic_target0)
    {
        let want = 0.005 * o + 0.995 * t0;
        assert!(
            (t - want).abs() <= 1e-6 * want.abs().max(1.0),
            "critic target {t} vs {want}"
        );
    }
    // τ·online + (1 − τ)·target on the actor (its target started as a copy of actor0 = actor1).
    let online = values(&*agent.actor);
    let target = agent.actor_target_values();
    for ((t, o), a0) in target.iter().zip(&online).zip(&actor1) {
        let want = 0.005 * o + 0.995 * a0;
        assert!(
            (t - want).abs() <= 1e-6 * want.abs().max(1.0),
            "{t} vs {want}"
        );
    }
}

#[test]
fn bpr_state_loss_and_gradients_match_numpy() {
    use vbpr::model::state_encoder::{StateEncoder, StateEncoderArch};
    use vbpr::objective::bpr_state::BprStateNets;
    let d = Device::flex().autodiff();
    let cases = golden_cases("bpr_state_golden.py");
    assert!(
        cases.iter().any(|c| c["arch"] == "rlkit") && cases.iter().any(|c| c["arch"] == "td3bc")
    );
    for case in cases {
        let arch = match case["arch"].as_str().unwrap() {
            "rlkit" => StateEncoderArch::Rlkit,
            _ => StateEncoderArch::Td3bc,
        };
        let nets = BprStateNets {
            encoder: StateEncoder {
                net: mlp(&case["encoder"], &d),
                arch,
            },
            predictor: mlp(&case["predictor"], &d),
        };
        let loss = nets.loss(matrix(&case["state"], &d), matrix(&case["action"], &d));
        let want = case["expected"]["loss"].as_f64().unwrap();
        let got = scalar(loss.clone());
        assert!(
            (got - want).abs() < 1e-5 * want.abs().max(1.0),
            "loss {got} vs {want}"
        );
        let grads = loss.backward();
        let g = &case["gradients"];
        assert_grad(
            grad(&nets.encoder.net.layers[0].weight, &grads),
            &g["encoder_w0"],
            "encoder W0",
        );
        let last = nets.encoder.net.layers.len() - 1;
        assert_grad(
            grad(&nets.encoder.net.layers[last].weight, &grads),
            &g["encoder_wlast"],
            "the encoder's last W (a ReLU after it for td3bc, none for rlkit)",
        );
        assert_grad(
            grad(&nets.predictor.layers[2].weight, &grads),
            &g["predictor_w2"],
            "predictor W2",
        );
    }
}

#[test]
fn inverse_state_loss_and_gradients_match_numpy() {
    use vbpr::model::state_encoder::StateEncoder;
    use vbpr::objective::inverse_state::InverseStateNets;
    let d = Device::flex().autodiff();
    for case in golden_cases("inverse_state_golden.py") {
        let nets = InverseStateNets {
            encoder: StateEncoder {
                net: mlp(&case["encoder"], &d),
                arch: Default::default(),
            },
            head: mlp(&case["head"], &d),
        };
        let loss = nets.loss(
            matrix(&case["state"], &d),
            matrix(&case["next_state"], &d),
            matrix(&case["action"], &d),
        );
        let want = case["expected"]["loss"].as_f64().unwrap();
        let got = scalar(loss.clone());
        assert!(
            (got - want).abs() < 1e-5 * want.abs().max(1.0),
            "loss {got} vs {want}"
        );
        let grads = loss.backward();
        let g = &case["gradients"];
        assert_grad(
            grad(&nets.encoder.net.layers[0].weight, &grads),
            &g["encoder_w0"],
            "encoder W0 (both halves of the pair)",
        );
        assert_grad(
            grad(&nets.encoder.net.layers[2].weight, &grads),
            &g["encoder_w2"],
            "encoder W2",
        );
        assert_grad(
            grad(&nets.head.layers[0].weight, &grads),
            &g["head_w0"],
            "head W0",
        );
    }
}

#[test]
fn homer_state_loss_and_gradients_match_numpy() {
    use vbpr::model::state_encoder::StateEncoder;
    use vbpr::objective::contrastive::{Film, Residual};
    use vbpr::objective::homer_state::HomerStateNets;
    let d = Device::flex().autodiff();
    for case in golden_cases("homer_state_golden.py") {
        let nets = HomerStateNets {
            encoder: StateEncoder {
                net: mlp(&case["encoder"], &d),
                arch: Default::default(),
            },
            film: Film {
                scale: linear(&case["film_scale"], &d),
                shift: linear(&case["film_shift"], &d),
            },
            residual: Residual {
                inner: linear(&case["residual_inner"], &d),
                outer: linear(&case["residual_outer"], &d),
            },
        };
        let loss = nets.loss(
            matrix(&case["state"], &d),
            matrix(&case["next_state"], &d),
            matrix(&case["action"], &d),
        );
        let want = case["expected"]["loss"].as_f64().unwrap();
        let got = scalar(loss.clone());
        assert!(
            (got - want).abs() < 1e-5 * want.abs().max(1.0),
            "loss {got} vs {want}"
        );
        let grads = loss.backward();
        let g = &case["gradients"];
        assert_grad(
            grad(&nets.encoder.net.layers[0].weight, &grads),
            &g["encoder_w0"],
            "encoder W0 (both halves of the pair)",
        );
        assert_grad(
            grad(&nets.film.scale.weight, &grads),
            &g["film_scale_w"],
            "FiLM scale W",
        );
        assert_grad(
            grad(&nets.residual.inner.weight, &grads),
            &g["residual_inner_w"],
            "residual inner W",
        );
    }
}

/// The policy evaluation runs (plain numbers: normaliser, encoder layers, actor layers) acts as
/// the trained networks do on tensors.
#[test]
fn state_policy_file_acts_as_encoder_then_actor() {
    use vbpr::behaviour::mlp::{dense_layer, MlpPolicyFile};
    use vbpr::model::state_encoder::{normalize_states, StateEncoder};
    use vbpr::train::state::StatePolicyFile;
    let d = Device::flex();
    let mut rng = vbpr::rng::rng_for(3, vbpr::rng::stream::INIT, 0);
    let enc = StateEncoder::new(5, 16, 8, Default::default(), &mut rng, &d);
    let agent = Td3bc::new(8, 2, Td3bcSettings::default(), &mut rng, &d);
    let mean = vec![0.5f32, -1.0, 0.0, 2.0, 0.1];
    let std = vec![1.5f32, 0.5, 1.0, 3.0, 0.2];
    let mut layers: Vec<_> = enc.net.layers.iter().map(dense_layer).collect();
    layers.extend(agent.actor.policy.layers.iter().map(dense_layer));
    let policy = StatePolicyFile {
        state_mean: mean.clone(),
        state_std: std.clone(),
        mlp: MlpPolicyFile {
            task: "HalfCheetah-v5".into(),
            step: 0,
            eval_return: 0.0,
            action_dim: 2,
            state_dim: 5,
            layers,
        },
    };
    let state = vec![1.0f32, -2.0, 0.3, 4.0, -0.1];
    let mut x = state.clone();
    normalize_states(&mut x, &mean, &std);
    let features = enc.forward(vbpr::data::tensors::matrix(&x, 1, 5, &d));
    let want = vbpr::data::tensors::to_vec(agent.actor.mean(features));
    let got = policy.act(&state);
    assert_eq!(got.len(), 2);
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() < 1e-5, "{got:?} vs {want:?}");
    }
    // A zero-information check would pass with any action: the actions differ across states.
    assert_ne!(policy.act(&[0.0; 5]), got);
}

#[test]
fn cql_state_losses_and_gradients_match_numpy() {
    use vbpr::agent::state::cql::{cql_losses, cql_policy_loss, CqlNoise, CqlSettings};
    use vbpr::agent::state::{alpha_loss, GaussianPolicy, LogScalar};
    let d = Device::flex().autodiff();
    let mut departures = 0;
    let cases = golden_cases("cql_state_golden.py");
    assert_eq!(cases.len(), 3);
    for case in cases {
        let set = &case["settings"];
        let s = CqlSettings {
            num_random: set["num_random"].as_u64().unwrap() as usize,
            hidden_layers: 2,
            lagrange: set["lagrange"].as_bool().unwrap(),
            min_q_weight: set["min_q_weight"].as_f64().unwrap(),
            lagrange_thresh: set["lagrange_thresh"].as_f64().unwrap(),
            // Everything else is the shipped default: the authors' clamp and log π.
            ..CqlSettings::default()
        };
        let policy = GaussianPolicy {
            net: mlp(&case["policy"], &d),
        };
        let (q, q_t) = (
            critic(&case["critic"], &d),
            critic(&case["critic_target"], &d),
        );
        let b = batch(&case["batch"], &d);
        let nz = &case["noise"];
        let noise = CqlNoise {
            pi: matrix(&nz["pi"], &d),
            next: matrix(&nz["next"], &d),
            random_actions: matrix(&nz["random_actions"], &d),
            curr: matrix(&nz["curr"], &d),
            next_curr: matrix(&nz["next_curr"], &d),
        };
        let scalar_of = |key: &str| LogScalar::new(case[key].as_f64().unwrap().exp(), &d);
        let (log_alpha, log_ap) = (scalar_of("log_alpha"), scalar_of("log_alpha_prime"));
        let alpha = Tensor::<2>::ones([1, 1], &d).mul_scalar(case["alpha"].as_f64().unwrap());
        let e = &case["expected"];
        let close = |got: f64, key: &str| {
            let want = e[key].as_f64().unwrap();
            assert!(
                (got - want).abs() < 2e-4 * want.abs().max(1.0),
                "{key}: {got} vs {want}"
            );
        };
        let (_, log_pi) = policy.sample(b.state.clone(), noise.pi.clone(), &s);
        close(scalar(alpha_loss(&log_alpha, log_pi, -2.0)), "alpha_loss");
        // The goldens are the authors' rlkit copy: upstream rlkit's log σ ≥ −20 departs from
        // them wherever the policy's log σ sits below −5 (the second case).
        let upstream = CqlSettings {
            log_std_min: -20.0,
            ..s
        };
        let (new_a, log_pi) = policy.sample(b.state.clone(), noise.pi.clone(), &upstream);
        let loss = cql_policy_loss(
            &policy,
            &q,
            &b,
            alpha.clone(),
            log_pi,
            new_a,
            false,
            &upstream,
        );
        let want = e["policy"].as_f64().unwrap();
        if (scalar(loss) - want).abs() > 0.1 * want.abs().max(1.0) {
            departures += 1;
        }
        for bc in [false, true] {
            // A fresh forward per backward (burn keeps no graph after one).
            let (new_a, log_pi) = policy.sample(b.state.clone(), noise.pi.clone(), &s);
            let policy_loss =
                cql_policy_loss(&policy, &q, &b, alpha.clone(), log_pi, new_a, bc, &s);
            close(
                scalar(policy_loss.clone()),
                if bc { "policy_bc" } else { "policy" },
            );
            if bc {
                let grads = policy_loss.backward();
                assert_grad(
                    grad(&policy.net.layers[0].weight, &grads),
                    &case["gradients"]["policy_bc_w0"],
                    "π W0 (BC)",
                );
                continue;
            }
            let l = cql_losses(
                &policy,
                &q,
                &q_t,
                s.lagrange.then_some(&log_ap),
                &b,
                &noise,
                &s,
            );
            close(scalar(l.qf1.clone()), "qf1");
            close(scalar(l.qf2.clone()), "qf2");
            close(scalar(l.cql1.clone()), "cql1");
            close(scalar(l.cql2.clone()), "cql2");
            // One backward of the sum, as the update does: each parameter gets its own loss's
            // gradient — Q1 only the Q1 loss's (α' held), π only the policy loss's (critic
            // held), log α' only the α' loss's.
            let mut total = policy_loss + l.qf1 + l.qf2;
            assert_eq!(l.alpha_prime.is_some(), s.lagrange);
            if let Some(ap) = l.alpha_prime.clone() {
                close(scalar(ap.clone()), "alpha_prime");
                total = total + ap;
            }
            let grads = total.backward();
            let g = &case["gradients"];
            assert_grad(grad(&q.q1.layers[0].weight, &grads), &g["qf1_w0"], "Q1 W0");
            assert_grad(
                grad(&policy.net.layers[0].weight, &grads),
                &g["policy_w0"],
                "π W0",
            );
            if s.lagrange {
                let ga = log_ap
                    .log
                    .grad(&grads)
                    .unwrap()
                    .into_data()
                    .try_to_vec::<f32>()
                    .unwrap();
                let want = f32s(&g["log_alpha_prime"])[0];
                assert!(
                    (ga[0] - want).abs() < 2e-3 * want.abs().max(1e-3),
                    "log α': {} vs {want}",
                    ga[0]
                );
            }
            if let Some(gt) = grad(&q_t.q1.layers[0].weight, &grads) {
                assert!(
                    gt.iter().all(|v| *v == 0.0),
                    "the target critic gets a gradient"
                );
            }
        }
    }
    assert_eq!(
        departures, 1,
        "log σ clamped at −20 should depart from the golden in one case"
    );
}

#[test]
fn cql_state_update_moves_every_part_and_clones_before_policy_eval_start() {
    use vbpr::agent::state::cql::{Cql, CqlNoise, CqlSettings};
    let d = Device::flex().autodiff();
    let mut rng = vbpr::rng::rng_for(0, vbpr::rng::stream::INIT, 0);
    let s = CqlSettings {
        policy_eval_start: 1,
        ..CqlSettings::default()
    };
    let mut agent = Cql::new(5, 2, s, &mut rng, &d);
    let b = StateBatch {
        state: Tensor::<2>::ones([8, 5], &d).mul_scalar(0.3),
        action: Tensor::<2>::ones([8, 2], &d).mul_scalar(0.5),
        reward: Tensor::<2>::ones([8, 1], &d),
        next_state: Tensor::<2>::ones([8, 5], &d).mul_scalar(-0.2),
        not_done: Tensor::<2>::ones([8, 1], &d),
    };
    let (p0, c0) = (values(&*agent.policy), values(&*agent.critic));
    let st = agent.update(&b, CqlNoise::draw(&mut rng, 8, 2, s.num_random, &d));
    // α steps by lr against the sign of (log π + H̄): it moved off 1.
    assert!((st.alpha.into_scalar::<f32>() - 1.0).abs() > 1e-5);
    assert_ne!(values(&*agent.policy), p0);
    assert_ne!(values(&*agent.critic), c0);
    let st = agent.update(&b, CqlNoise::draw(&mut rng, 8, 2, s.num_random, &d));
    assert!(scalar(st.critic_loss).is_finite() && scalar(st.cql).is_finite());
    assert_eq!(agent.updates, 2);
}

/// rlkit's order, as the authors' CQL trainer runs it: α steps at the policy's rate, the Qs
/// step, and the policy's loss is mean(α·log π − min Q) on the Qs *after* their step, from the
/// first update (no behaviour cloning). Recomputed here from the policy before the update, the
/// stepped critic and the stepped α; the critic before the step, or the cloning loss, would
/// give other numbers.
#[test]
fn cql_state_policy_steps_last_on_the_stepped_qs_without_cloning() {
    use vbpr::agent::state::cql::{cql_policy_loss, Cql, CqlNoise, CqlSettings};
    let d = Device::flex().autodiff();
    d.seed(7);
    let s = CqlSettings {
        hidden_dim: 32,
        ..CqlSettings::default()
    };
    assert_eq!(s.policy_eval_start, 0, "the authors' runs never clone");
    let mut agent = Cql::new(5, 2, s, &mut vbpr::rng::rng_for(1, 0, 0), &d);
    let b = StateBatch {
        state: Tensor::<2>::random([16, 5], burn::tensor::Distribution::Normal(0.0, 1.0), &d),
        action: Tensor::<2>::random([16, 2], burn::tensor::Distribution::Uniform(-0.9, 0.9), &d),
        reward: Tensor::<2>::ones([16, 1], &d),
        next_state: Tensor::<2>::random([16, 5], burn::tensor::Distribution::Normal(0.0, 1.0), &d),
        not_done: Tensor::<2>::ones([16, 1], &d),
    };
    let draw = || CqlNoise::draw(&mut vbpr::rng::rng_for(2, 0, 0), 16, 2, s.num_random, &d);
    let (policy0, critic0) = ((*agent.policy).clone(), (*agent.critic).clone());
    let stats = agent.update(&b, draw());
    let alpha = stats.alpha.clone();
    // log α starts at 0; Adam's first step moves it by its learning rate: the policy's 1e-4,
    // not the Q's 3e-4.
    let step = (alpha.clone().into_scalar::<f32>() as f64).ln().abs();
    assert!((step - s.policy_lr).abs() < 1e-6, "log α moved by {step}");
    let noise = draw();
    let policy_loss = |critic: &vbpr::agent::Critic, bc: bool| {
        let (new_a, log_pi) = policy0.sample(b.state.clone(), noise.pi.clone(), &s);
        scalar(cql_policy_loss(
            &policy0,
            critic,
            &b,
            alpha.clone(),
            log_pi,
            new_a,
            bc,
            &s,
        ))
    };
    let got = scalar(stats.policy_loss);
    let on_stepped = policy_loss(&agent.critic, false);
    assert!(
        (got - on_stepped).abs() < 1e-5 * on_stepped.abs().max(1.0),
        "{got} vs {on_stepped}"
    );
    for (other, what) in [
        (policy_loss(&critic0, false), "the critic before its step"),
        (policy_loss(&agent.critic, true), "the cloning loss"),
    ] {
        assert!(
            (got - other).abs() > 1e-4,
            "the policy loss is {what}'s: {got} vs {other}"
        );
    }
}

/// The authors' rlkit builds CQL's networks with its `Mlp` init — hidden weights U(±1/√fan)
/// with fan the layer's output width, hidden biases 0.1, a Q's last layer U(±3e-3), the policy's
/// μ and log σ heads U(±1e-3) — and its target Qs as networks of their own; `init: torch` and
/// `targets: copy` give PyTorch's default layers and copied targets.
#[test]
fn cql_state_nets_start_as_the_authors_rlkit_builds_them() {
    use vbpr::agent::state::cql::{Cql, CqlSettings};
    use vbpr::agent::state::{NetInit, TargetStart};
    let d = Device::flex().autodiff();
    let s = CqlSettings {
        hidden_dim: 64,
        ..CqlSettings::default()
    };
    let mut rng = vbpr::rng::rng_for(3, 0, 0);
    let agent = Cql::new(7, 3, s, &mut rng, &d);
    let w = |l: &burn::nn::Linear| l.weight.val().into_data().try_to_vec::<f32>().unwrap();
    let b = |l: &burn::nn::Linear| {
        let b = l.bias.as_ref().unwrap().val().into_data();
        b.try_to_vec::<f32>().unwrap()
    };
    let bound = 1.0 / 64f32.sqrt();
    let nets = [
        (&agent.policy.net, 1e-3),
        (&agent.critic.q1, 3e-3),
        (&agent.critic.q2, 3e-3),
    ];
    for (net, out_bound) in nets {
        let (last, hidden) = net.layers.split_last().unwrap();
        for l in hidden {
            assert!(b(l).iter().all(|x| *x == 0.1), "hidden biases 0.1");
            let hw = w(l);
            assert!(hw.iter().all(|x| x.abs() <= bound));
            assert!(
                hw.iter().any(|x| x.abs() > 0.9 * bound),
                "fan = output width"
            );
        }
        let lw: Vec<f32> = w(last).into_iter().chain(b(last)).collect();
        assert!(lw.iter().all(|x| x.abs() <= out_bound as f32));
        assert!(lw.iter().any(|x| x.abs() > 0.8 * out_bound as f32));
    }
    let target = agent.critic_target();
    assert_ne!(
        values(target),
        values(&*agent.critic),
        "a target of its own"
    );
    assert!(b(&target.q1.layers[0]).iter().all(|x| *x == 0.1));

    let old = CqlSettings {
        init: NetInit::Torch,
        targets: TargetStart::Copy,
        ..s
    };
    let agent = Cql::new(7, 3, old, &mut rng, &d);
    assert_eq!(values(agent.critic_target()), values(&*agent.critic));
    // PyTorch's default: U(±1/√fan_in), biases too, the last layer as wide as the others.
    let first = &agent.critic.q1.layers[0];
    assert!(b(first).iter().any(|x| *x != 0.1));
    let last = agent.critic.q1.layers.last().unwrap();
    assert!(w(last).iter().any(|x| x.abs() > 3e-3));

    // EDAC's target ensemble likewise (lifelong_rl's `group_init(2, …)`), or a copy.
    use vbpr::agent::state::edac::{Edac, EdacSettings};
    let e = EdacSettings {
        hidden_dim: 16,
        num_critics: 3,
        ..EdacSettings::default()
    };
    let edac = Edac::new(7, 3, e, &mut rng, &d);
    assert_ne!(values(edac.critic_target()), values(&*edac.critic));
    let copy = EdacSettings {
        targets: TargetStart::Copy,
        ..e
    };
    let edac = Edac::new(7, 3, copy, &mut rng, &d);
    assert_eq!(values(edac.critic_target()), values(&*edac.critic));
}

/// log π's tanh correction in its two forms: rlkit's log(1 − tanh²u + 1e-6), bounded below by
/// log 1e-6, and the exact 2·(log 2 − u − softplus(−2u)); equal for small |u|, apart by more
/// than 2 at |u| = 9, where a sampled action is saturated.
#[test]
fn tanh_log_det_in_rlkit_and_exact_form() {
    use burn::tensor::TensorData;
    use vbpr::model::gaussian::LogDet;
    use vbpr::model::heads::tanh_log_det;
    let d = Device::flex();
    let u = [-9.0f64, -3.0, -0.5, 0.0, 1.2, 4.0, 9.0];
    let t = Tensor::<2>::from_data(
        TensorData::new(
            u.iter().map(|x| *x as f32).collect::<Vec<_>>(),
            [1, u.len()],
        ),
        &d,
    );
    let got = |form| vbpr::data::tensors::to_vec(tanh_log_det(t.clone(), form));
    let (rlkit, exact) = (got(LogDet::Rlkit), got(LogDet::Exact));
    for (i, &x) in u.iter().enumerate() {
        let sech2 = 1.0 - x.tanh().powi(2);
        let want_exact = sech2.ln();
        assert!(
            (exact[i] as f64 - want_exact).abs() < 1e-4 * want_exact.abs().max(1.0),
            "exact at {x}: {} vs {want_exact}",
            exact[i]
        );
        // f32's tanh is within an ulp of 1 at |u| = 9, so 1 − tanh² there is 0 to 1.2e-7
        // plus the 1e-6 that keeps the log finite.
        let want_rlkit = (sech2 + 1e-6).ln();
        let tol = if x.abs() > 5.0 {
            0.15
        } else {
            1e-4 * want_rlkit.abs().max(1.0)
        };
        assert!(
            (rlkit[i] as f64 - want_rlkit).abs() < tol,
            "rlkit at {x}: {} vs {want_rlkit}",
            rlkit[i]
        );
        if x.abs() < 1.0 {
            assert!((rlkit[i] - exact[i]).abs() < 1e-4);
        }
        if x.abs() == 9.0 {
            assert!(rlkit[i] - exact[i] > 2.0, "{} vs {}", rlkit[i], exact[i]);
        }
    }
}

/// CQL's and EDAC's BPR encoder is rlkit's `Mlp([256], 256, obs_dim)`: one hidden layer
/// (fanin_init from the output width, biases 0.1), a linear output layer U(±3e-3), no ReLU after
/// it; TD3+BC's keeps its two hidden layers and final ReLU. Its predictor has three hidden layers.
#[test]
fn rlkit_state_encoder_is_built_as_rlkit_and_ends_linear() {
    use vbpr::model::state_encoder::{StateEncoder, StateEncoderArch};
    let d = Device::flex();
    d.seed(8);
    let mut rng = vbpr::rng::rng_for(4, 0, 0);
    let enc = StateEncoder::new(11, 64, 32, StateEncoderArch::Rlkit, &mut rng, &d);
    assert_eq!(enc.net.layers.len(), 2);
    let w = |l: &burn::nn::Linear| l.weight.val().into_data().try_to_vec::<f32>().unwrap();
    let bias = |l: &burn::nn::Linear| {
        l.bias
            .as_ref()
            .unwrap()
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    let (hidden, out) = (&enc.net.layers[0], &enc.net.layers[1]);
    assert!(bias(hidden).iter().all(|b| *b == 0.1));
    let bound = 1.0 / (64f32).sqrt();
    let hw = w(hidden);
    assert!(hw.iter().all(|x| x.abs() <= bound) && hw.iter().any(|x| x.abs() > 0.8 * bound));
    assert!(w(out).iter().chain(&bias(out)).all(|x| x.abs() <= 3e-3));
    let x = Tensor::<2>::random([64, 11], burn::tensor::Distribution::Normal(0.0, 3.0), &d);
    let y = enc.forward(x).into_data().try_to_vec::<f32>().unwrap();
    assert!(y.iter().any(|v| *v < 0.0), "a ReLU after the output layer");
    let td3bc = StateEncoder::new(11, 64, 32, StateEncoderArch::Td3bc, &mut rng, &d);
    assert_eq!(td3bc.net.layers.len(), 3);
    let x = Tensor::<2>::random([64, 11], burn::tensor::Distribution::Normal(0.0, 3.0), &d);
    assert!(td3bc
        .forward(x)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap()
        .iter()
        .all(|v| *v >= 0.0));
    let p = StateEncoderArch::Rlkit.predictor(32, 64, 3, &mut rng, &d);
    assert_eq!(p.layers.len(), 4);
    assert!(bias(&p.layers[2]).iter().all(|b| *b == 0.1));
}

/// An ensemble layer from `{"w": (N, d_in, d_out), "b": (N, 1, d_out)}`.
fn ensemble_critic(v: &Value, d: &Device) -> vbpr::agent::state::edac::EnsembleCritic {
    use burn::tensor::TensorData;
    use vbpr::agent::state::edac::{EnsembleCritic, EnsembleLinear};
    let tensor3 = |v: &Value| {
        let outer = v.as_array().unwrap();
        let rows = outer[0].as_array().unwrap();
        let shape = [outer.len(), rows.len(), rows[0].as_array().unwrap().len()];
        let flat: Vec<f32> = outer.iter().flat_map(f32s).collect();
        Param::from_tensor(Tensor::<3>::from_data(TensorData::new(flat, shape), d))
    };
    EnsembleCritic {
        layers: v
            .as_array()
            .unwrap()
            .iter()
            .map(|l| EnsembleLinear {
                weight: tensor3(&l["w"]),
                bias: tensor3(&l["b"]),
            })
            .collect(),
    }
}

#[test]
fn edac_state_losses_and_gradients_match_numpy() {
    use vbpr::agent::state::edac::{edac_losses, EdacNoise, EdacSettings};
    use vbpr::agent::state::{GaussianPolicy, LogScalar};
    let d = Device::flex().autodiff();
    for case in golden_cases("edac_state_golden.py") {
        let st = &case["settings"];
        let s = EdacSettings {
            eta: st["eta"].as_f64().unwrap(),
            num_critics: st["num_critics"].as_u64().unwrap() as usize,
            hidden_layers: 2,
            ..EdacSettings::default()
        };
        let policy = GaussianPolicy {
            net: mlp(&case["policy"], &d),
        };
        let q = ensemble_critic(&case["critic"], &d);
        let q_t = ensemble_critic(&case["critic_target"], &d);
        let b = batch(&case["batch"], &d);
        let noise = EdacNoise {
            pi: matrix(&case["noise"]["pi"], &d),
            next: matrix(&case["noise"]["next"], &d),
        };
        let log_alpha = LogScalar::new(case["log_alpha"].as_f64().unwrap().exp(), &d);
        let l = edac_losses(&policy, &q, &q_t, &log_alpha, &b, &noise, &s);
        let e = &case["expected"];
        let close = |got: f64, key: &str| {
            let want = e[key].as_f64().unwrap();
            assert!(
                (got - want).abs() < 2e-4 * want.abs().max(1.0),
                "{key}: {got} vs {want}"
            );
        };
        close(scalar(l.policy.clone()), "policy");
        close(scalar(l.alpha.clone()), "alpha_loss");
        close(scalar(l.td.clone()), "td");
        close(scalar(l.diversity.clone().expect("η > 0")), "diversity");
        close(scalar(l.critic.clone()), "critic");
        // One backward of the sum, as the update does: the ensemble gets the TD + η·diversity
        // gradient (through the closed-form ∇_a Q; numpy differentiates differences of
        // differences), the policy only its loss's (critic held), log α only the α loss's.
        let grads = (l.policy + l.critic + l.alpha).backward();
        let g = &case["gradients"];
        for (i, layer) in q.layers.iter().enumerate() {
            let got = layer
                .weight
                .grad(&grads)
                .map(|t| t.into_data().try_to_vec::<f32>().unwrap());
            assert_grad(got, &g[format!("critic_w{i}")], &format!("ensemble W{i}"));
        }
        let got = q.layers[0]
            .bias
            .grad(&grads)
            .map(|t| t.into_data().try_to_vec::<f32>().unwrap());
        assert_grad(got, &g["critic_b0"], "ensemble b0");
        assert_grad(
            grad(&policy.net.layers[0].weight, &grads),
            &g["policy_w0"],
            "π W0",
        );
        let ga = log_alpha.log.grad(&grads).unwrap().into_data();
        let ga = ga.try_to_vec::<f32>().unwrap()[0];
        let want = f32s(&g["log_alpha"])[0];
        assert!(
            (ga - want).abs() < 2e-3 * want.abs().max(1e-3),
            "log α: {ga} vs {want}"
        );
        for layer in &q_t.layers {
            if let Some(gt) = layer.weight.grad(&grads) {
                let gt = gt.into_data().try_to_vec::<f32>().unwrap();
                assert!(gt.iter().all(|v| *v == 0.0), "the target gets a gradient");
            }
        }
    }
}

#[test]
fn edac_state_update_moves_policy_critic_and_alpha() {
    use vbpr::agent::state::edac::{Edac, EdacNoise, EdacSettings};
    let d = Device::flex().autodiff();
    let mut rng = vbpr::rng::rng_for(0, vbpr::rng::stream::INIT, 0);
    let s = EdacSettings {
        num_critics: 4,
        hidden_dim: 16,
        ..EdacSettings::default()
    };
    let mut agent = Edac::new(5, 2, s, &mut rng, &d);
    let b = StateBatch {
        state: Tensor::<2>::ones([8, 5], &d).mul_scalar(0.3),
        action: Tensor::<2>::ones([8, 2], &d).mul_scalar(0.5),
        reward: Tensor::<2>::ones([8, 1], &d),
        next_state: Tensor::<2>::ones([8, 5], &d).mul_scalar(-0.2),
        not_done: Tensor::<2>::ones([8, 1], &d),
    };
    let (p0, c0) = (values(&*agent.policy), values(&*agent.critic));
    let st = agent.update(&b, EdacNoise::draw(&mut rng, 8, 2, &d));
    // The α reported is the one the losses used (log α starts at 0).
    assert!((st.alpha.into_scalar::<f32>() - 1.0).abs() < 1e-6);
    assert!(scalar(st.diversity.expect("η > 0")).is_finite());
    assert_ne!(values(&*agent.policy), p0);
    assert_ne!(values(&*agent.critic), c0);
    let st = agent.update(&b, EdacNoise::draw(&mut rng, 8, 2, &d));
    assert!(
        (st.alpha.into_scalar::<f32>() - 1.0).abs() > 1e-5,
        "α stepped"
    );
    assert_eq!(agent.updates, 2);
}

/// One list of parts drives saving and loading: a trained module, its optimizer and a target
/// come back as saved, and a target written under an older checkpoint's name (`target.bpk`,
/// before the one name `critic_target`) is read from it. The optimizer is stepped before the
/// save, so its state (Adam's moments and step count) is not the fresh one: the next step after
/// loading lands where the saved agent's next step lands only if that state came back.
#[test]
fn checkpoint_parts_round_trip_and_read_a_legacy_target_name() {
    use vbpr::model::params::Target;
    use vbpr::model::params::{CheckpointParts, LoadParts, SaveParts};
    use vbpr::optim::{adam, Trained};
    struct Parts {
        critic: Trained<vbpr::model::heads::Mlp>,
        target: Target<vbpr::model::heads::Mlp>,
    }
    impl Parts {
        fn new(seed: u64, d: &Device) -> Self {
            let mut rng = vbpr::rng::rng_for(seed, 0, 0);
            let critic = vbpr::model::heads::torch_mlp(&[3, 8, 1], &mut rng, d);
            let target = vbpr::model::heads::torch_mlp(&[3, 8, 1], &mut rng, d);
            Parts {
                critic: Trained::new(critic, adam(1e-8), 1e-3),
                target: Target::copy_of(&target),
            }
        }
        fn parts(&mut self, p: &mut impl CheckpointParts) -> anyhow::Result<()> {
            p.trained("critic", &mut self.critic)?;
            p.target("critic_target", &["target"], &mut self.target)
        }
    }
    let d = Device::flex().autodiff();
    let dir = temp_dir("checkpoint-parts");
    let x = Tensor::<2>::from_floats([[0.5, -1.0, 2.0], [1.5, 0.25, -0.75]], &d);
    let step = |p: &mut Parts| {
        let loss = p.critic.forward(x.clone()).powf_scalar(2.0).mean();
        let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &*p.critic);
        p.critic.step(grads);
    };
    let mut saved = Parts::new(1, &d);
    step(&mut saved);
    step(&mut saved);
    saved.parts(&mut SaveParts(&dir)).unwrap();
    for file in ["critic.bpk", "critic_optim.bpk", "critic_target.bpk"] {
        assert!(dir.join(file).is_file(), "{file}");
    }
    let mut loaded = Parts::new(2, &d);
    assert_ne!(values(&*loaded.critic), values(&*saved.critic));
    loaded.parts(&mut LoadParts(&dir)).unwrap();
    assert_eq!(values(&*loaded.critic), values(&*saved.critic));
    assert_eq!(values(&*loaded.target), values(&*saved.target));
    // The next step: from the restored moments, the same parameters as the saved agent's —
    // and not those a fresh optimizer's first step gives (the state mattered).
    let mut fresh = Parts::new(1, &d);
    fresh.parts(&mut LoadParts(&dir)).unwrap();
    fresh.critic = Trained::new(fresh.critic.module().clone(), adam(1e-8), 1e-3);
    step(&mut saved);
    step(&mut loaded);
    step(&mut fresh);
    assert_eq!(values(&*loaded.critic), values(&*saved.critic));
    assert_ne!(values(&*fresh.critic), values(&*saved.critic));
    std::fs::rename(dir.join("critic_target.bpk"), dir.join("target.bpk")).unwrap();
    let mut legacy = Parts::new(3, &d);
    legacy.parts(&mut LoadParts(&dir)).unwrap();
    assert_eq!(values(&*legacy.target), values(&*saved.target));
}
