//! TD3+BC on state (the D4RL half's backbone) against numpy (scripts/td3bc_state_golden.py):
//! the critic's TD loss with target policy smoothing and done masking, the actor's loss with λ
//! detached, their gradients against float64 central differences, and that the critic's loss
//! reaches neither the actor nor the targets; one `Td3bc::update` steps the actor only every
//! second time and moves the targets by τ.

mod common;

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor};
use common::*;
use serde_json::Value;
use vbpr::agent::td3bc_state::{actor_loss, critic_loss, StateBatch, Td3bc, Td3bcSettings};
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

fn assert_grad(got: Option<Vec<f32>>, want: &Value, what: &str) {
    let got = got.unwrap_or_else(|| panic!("{what}: no gradient"));
    let want = f32s(want);
    assert_eq!(got.len(), want.len(), "{what}");
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!((g - w).abs() <= 2e-3 * scale, "{what}[{i}]: {g} vs {w}");
    }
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
    let (actor0, critic0) = (values(&agent.actor), values(&agent.critic));
    let stats = agent.update(&b, noise());
    assert!(
        stats.actor_loss.is_none(),
        "the actor waits for the 2nd update"
    );
    assert_eq!(values(&agent.actor), actor0);
    assert_ne!(values(&agent.critic), critic0);
    let actor1 = values(&agent.actor);
    let stats = agent.update(&b, noise());
    assert!(stats.actor_loss.is_some());
    assert_ne!(values(&agent.actor), actor1);
    // τ·online + (1 − τ)·target on the actor (its target started as a copy of actor0 = actor1).
    let online = values(&agent.actor);
    let target = agent.actor_target_values();
    for ((t, o), a0) in target.iter().zip(&online).zip(&actor1) {
        let want = 0.005 * o + 0.995 * a0;
        assert!(
            (t - want).abs() <= 1e-6 * want.abs().max(1.0),
            "{t} vs {want}"
        );
    }
}
