//! Numerics against independent references: golden values computed by numpy
//! (tests/golden/make_fixtures.py), and the CPU/tensor augmentation paths against each other.

mod common;

use burn::tensor::{Device, Tensor, TensorData};
use common::*;
use vbpr::data::{random_shift_cpu, random_shift_tensor, sample_shifts, Shift};
use vbpr::model::init::orthogonal;
use vbpr::objective::{bpr_loss, effective_dimension, paper_zeta, rank, singular_values};

fn cpu() -> Device {
    Device::flex()
}

#[test]
fn bpr_loss_matches_numpy() {
    let g = &fixtures().golden()["bpr"];
    let pred = f32s(&g["pred"]);
    let action = f32s(&g["action"]);
    let d = cpu();
    let loss = bpr_loss(
        Tensor::from_data(TensorData::new(pred, [8, 6]), &d),
        Tensor::from_data(TensorData::new(action, [8, 6]), &d),
    )
    .into_scalar::<f32>() as f64;
    let expected = g["loss"].as_f64().unwrap();
    assert!(
        (loss - expected).abs() < 1e-5,
        "loss {loss} vs numpy {expected}"
    );
}

#[test]
fn bpr_loss_is_zero_for_parallel_and_four_for_opposite() {
    let d = cpu();
    let a = Tensor::<2>::from_data(
        TensorData::new(vec![1.0f32, 2.0, -3.0, 0.5, 0.5, 0.5], [2, 3]),
        &d,
    );
    let same = bpr_loss(a.clone().mul_scalar(0.1), a.clone()).into_scalar::<f32>();
    let opposite = bpr_loss(a.clone().mul_scalar(-2.0), a).into_scalar::<f32>();
    assert!(same.abs() < 1e-6, "{same}");
    assert!((opposite - 4.0).abs() < 1e-5, "{opposite}");
}

#[test]
fn bpr_loss_gradient_is_finite_at_zero_action() {
    let d = cpu().autodiff();
    let pred =
        Tensor::<2>::from_data(TensorData::new(vec![0.3f32, -0.2, 0.1], [1, 3]), &d).require_grad();
    let action = Tensor::<2>::zeros([1, 3], &d);
    let loss = bpr_loss(pred.clone(), action);
    let grads = loss.backward();
    let g = pred
        .grad(&grads)
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
}

/// The sqrt(0) hazard sits on the prediction side: a predictor that outputs exactly zero (a
/// fresh tanh head on zero features, or a dead ReLU layer) must get a finite gradient, not NaN.
#[test]
fn bpr_loss_gradient_is_finite_at_zero_prediction() {
    let d = cpu().autodiff();
    let pred = Tensor::<2>::zeros([2, 3], &d).require_grad();
    let action = Tensor::<2>::from_data(
        TensorData::new(vec![0.3f32, -0.2, 0.1, 1.0, 0.0, 0.0], [2, 3]),
        &d,
    );
    let loss = bpr_loss(pred.clone(), action);
    // ‖0 − â‖² = 1 per sample.
    assert!((loss.clone().into_scalar::<f32>() - 1.0).abs() < 1e-6);
    let g = pred
        .grad(&loss.backward())
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
}

#[test]
fn effective_dimension_matches_numpy_svd() {
    let g = &fixtures().golden()["zeta"];
    let z = f32s(&g["z"]);
    let s = singular_values(&z, 64, 16);
    let expected: Vec<f64> = g["singular_values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (a, b) in s.iter().zip(&expected) {
        assert!((a - b).abs() < 1e-4 * b.max(1.0), "{s:?} vs {expected:?}");
    }
    assert_eq!(
        effective_dimension(&z, 64, 16, 0.01) as u64,
        g["srank_001"].as_u64().unwrap()
    );
    assert_eq!(
        effective_dimension(&z, 64, 16, 0.1) as u64,
        g["srank_01"].as_u64().unwrap()
    );
    // A rank-5 signal plus small noise: ζ at ε = 0.1 sees the 5 directions.
    assert!(effective_dimension(&z, 64, 16, 0.1) <= 6);
    assert_eq!(effective_dimension(&[0.0; 32], 4, 8, 0.01), 0);
}

#[test]
fn paper_zeta_counts_eigenvalues_of_the_scaled_gram_matrix_like_numpy() {
    // numpy: eigvalsh((Ψ/√n)ᵀ(Ψ/√n)) on a 256 × 1024 matrix shaped like critic features.
    let g = &fixtures().golden()["zeta"]["paper_zeta"];
    let psi = f32s(&g["psi"]);
    let (n, d) = (256, 1024);
    assert_eq!(g["rows"].as_u64(), Some(n as u64));
    assert_eq!(psi.len(), n * d);
    let r = rank(
        &psi,
        n,
        d,
        &vbpr::config::RankSettings {
            zeta_batch: n,
            zeta_epsilon: 0.01,
            srank_delta: 0.01,
        },
    );
    assert_eq!(r.zeta as u64, g["zeta_001"].as_u64().unwrap());
    assert_eq!(r.srank as u64, g["srank_001"].as_u64().unwrap());
    assert_eq!(
        paper_zeta(&psi, n, d, 0.003) as u64,
        g["zeta_0003"].as_u64().unwrap()
    );
    // Scaling: ζ depends on 1/n, so repeating every row (2n rows) leaves it unchanged, while
    // srank is scale-free too; doubling the values quadruples the eigenvalues.
    let twice: Vec<f32> = psi.iter().chain(psi.iter()).copied().collect();
    assert_eq!(paper_zeta(&twice, 2 * n, d, 0.01), r.zeta);
    let doubled: Vec<f32> = psi.iter().map(|v| 2.0 * v).collect();
    assert_eq!(
        paper_zeta(&doubled, n, d, 0.04),
        r.zeta,
        "eigenvalues scale by 4"
    );
    assert_eq!(paper_zeta(&[0.0; 32], 4, 8, 0.01), 0);
}

/// The agents' and BPR's Adam is PyTorch's (ε = 1e-8, the shipped `adam_eps`): three steps with
/// gradients down to 1e-7, where ε sets the step size, against torch.optim.Adam's rule in numpy.
#[test]
fn adam_matches_pytorch_update_rule_with_shipped_epsilon() {
    use burn::module::Param;
    use burn::nn::LinearConfig;
    use burn::optim::GradientsParams;
    let g = &fixtures().golden()["adam"];
    let eps = vbpr::agent::AgentConfig::defaults(vbpr::agent::Algo::Drqbc).adam_eps;
    assert_eq!(eps, 1e-8);
    assert_eq!(vbpr::train::PretrainConfig::default().adam_eps, 1e-8);
    let d = cpu().autodiff();
    let t2 = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [4, 3]), &d);
    let t1 = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [3]), &d);
    let mut layer = LinearConfig::new(4, 3).init(&d);
    layer.weight = Param::from_tensor(t2(f32s(&g["w0"])));
    layer.bias = Some(Param::from_tensor(t1(f32s(&g["b0"]))));
    let mut optim = vbpr::optim::adam(eps);
    let steps = g["gw"].as_array().unwrap().len();
    for k in 0..steps {
        let gw = t2(f32s(&g["gw"][k]));
        let gb = t1(f32s(&g["gb"][k]));
        // d/dW Σ W ⊙ G = G: the loss hands Adam exactly the golden gradients.
        let loss =
            (layer.weight.val() * gw).sum() + (layer.bias.as_ref().unwrap().val() * gb).sum();
        let grads = GradientsParams::from_grads(loss.backward(), &layer);
        layer = optim.step(3e-4, layer, grads);
    }
    let w = to_vec(layer.weight.val());
    let b = to_vec(layer.bias.as_ref().unwrap().val());
    assert_close(&w, &f32s(&g["w"]), 1e-6, "weight");
    assert_close(&b, &f32s(&g["b"]), 1e-6, "bias");
    // The test can tell the two ε apart: with 1e-5 the tiny-gradient bias moves ~100× less.
    let b0 = f32s(&g["b0"]);
    let moved = |x: &[f32]| x.iter().zip(&b0).map(|(a, z)| (a - z).abs()).sum::<f32>();
    assert!(moved(&b) > 50.0 * moved(&f32s(&g["b_eps_1e5"])));
}

/// The baselines' losses against numpy (tests/golden/make_fixtures.py).
#[test]
fn baseline_objective_losses_match_numpy() {
    use vbpr::objective::{contrastive::infonce_loss, curl::curl_loss, inverse::inverse_loss};
    let g = &fixtures().golden()["objectives"];
    let d = cpu();
    let m = |key: &str, rows: usize, cols: usize| {
        Tensor::<2>::from_data(TensorData::new(f32s(&g[key]), [rows, cols]), &d)
    };
    let scalar = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
    let close = |got: f64, key: &str| {
        let want = g[key].as_f64().unwrap();
        assert!(
            (got - want).abs() < 1e-5 * want.abs().max(1.0),
            "{key}: {got} vs {want}"
        );
    };
    close(
        scalar(inverse_loss(m("action", 6, 4), m("predicted", 6, 4))),
        "inverse",
    );
    close(
        scalar(curl_loss(m("z_a", 6, 5), m("z_pos", 6, 5), m("w", 5, 5))),
        "curl",
    );
    use vbpr::objective::contrastive::ContrastScoring::{Driml, Temperature};
    close(
        scalar(infonce_loss(m("u", 6, 5), m("u_k", 6, 5), Temperature, 0.1)),
        "infonce",
    );
    close(
        scalar(infonce_loss(m("u", 6, 5), m("u_k", 6, 5), Driml, 0.1)),
        "infonce_driml",
    );
    // Identical rows give log(batch) under either scoring.
    let same = Tensor::<2>::ones([6, 5], &d);
    for scoring in [Temperature, Driml] {
        let uniform = scalar(infonce_loss(same.clone(), same.clone(), scoring, 0.1));
        assert!((uniform - 6f64.ln()).abs() < 1e-5, "{uniform}");
    }
}

/// SGI's encoder loss against numpy (tests/golden/sgi_golden.py): the forward and inverse errors,
/// the potential-based goal reward and the goal-conditioned twin critic's TD loss.
#[test]
fn sgi_loss_matches_numpy() {
    use vbpr::model::heads::{Actor, Critic};
    use vbpr::model::{Encoder, EncoderConfig, Predictor};
    use vbpr::objective::contrastive::{Film, Residual};
    use vbpr::objective::sgi::{goal_reward, GoalConditioner, SgiModel};
    let d = cpu();
    let enc = EncoderConfig {
        image_size: 16,
        in_channels: 9,
        conv_channels: 4,
        feature_dim: 6,
    };
    let mut rng = vbpr::rng::rng_for(0, vbpr::rng::stream::INIT, 0);
    let scalar = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
    let heads = |v: &serde_json::Value| Critic {
        trunk: None,
        q1: mlp(&v["q1"], &d),
        q2: mlp(&v["q2"], &d),
    };
    for case in golden_cases("sgi_golden.py") {
        let gc = &case["goal_conditioner"];
        let encoder = Encoder::new(&enc, &mut rng, &d);
        let model = SgiModel {
            target_encoder: encoder.clone(),
            encoder,
            forward_net: mlp(&case["forward_net"], &d),
            prediction: mlp(&case["prediction"], &d),
            inverse: Predictor {
                layers: mlp(&case["inverse"], &d).layers,
            },
            goal: GoalConditioner {
                film: Film {
                    scale: linear(&gc["film"]["scale"], &d),
                    shift: linear(&gc["film"]["shift"], &d),
                },
                residual: Residual {
                    inner: linear(&gc["residual"]["inner"], &d),
                    outer: linear(&gc["residual"]["outer"], &d),
                },
            },
            critic: heads(&case["critic"]),
            critic_target: heads(&case["target"]),
            actor: Actor {
                trunk: None,
                policy: mlp(&case["actor"], &d),
            },
        };
        let m = |k: &str| matrix(&case[k], &d);
        let e = &case["expected"];
        let reward = goal_reward(m("z"), m("z_next"), m("goal"));
        let reward: Vec<f32> = reward.into_data().try_to_vec().unwrap();
        let want = f32s(&e["reward"]);
        for (g, w) in reward.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "reward {g} vs numpy {w}");
        }
        let loss = model.loss_on_features(m("z"), m("z_next"), m("goal"), m("action"), m("noise"));
        for (got, key) in [
            (loss.forward, "forward"),
            (loss.backward, "backward"),
            (loss.td, "td"),
            (loss.total, "total"),
        ] {
            let (got, want) = (scalar(got), e[key].as_f64().unwrap());
            assert!(
                (got - want).abs() < 1e-4 * want.abs().max(1.0),
                "SGI {key}: {got} vs numpy {want}"
            );
        }
    }
}

#[test]
fn random_shift_matches_numpy_pad_and_crop() {
    let g = &fixtures().golden()["shift"];
    let image: Vec<u8> = g["image"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as u8)
        .collect();
    let (size, pad) = (12, 4);
    for (k, s) in g["shifts_dx_dy"].as_array().unwrap().iter().enumerate() {
        let shift = Shift {
            dx: s[0].as_u64().unwrap() as usize,
            dy: s[1].as_u64().unwrap() as usize,
        };
        let mut out = vec![0u8; image.len()];
        random_shift_cpu(&image, &mut out, size, shift, pad);
        let expected: Vec<u8> = g["expected"][k]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u8)
            .collect();
        assert_eq!(out, expected, "shift {shift:?}");
    }
}

#[test]
fn random_shift_cpu_and_tensor_agree_exactly() {
    let (b, c, size, pad) = (6, 9, 20, 4);
    let mut rng = vbpr::rng::rng_for(3, 7, 0);
    use rand::Rng;
    let bytes: Vec<u8> = (0..b * c * size * size).map(|_| rng.random()).collect();
    let shifts = sample_shifts(&mut rng, b, pad);
    assert!(shifts.iter().all(|s| s.dx <= 2 * pad && s.dy <= 2 * pad));
    let mut cpu_out = vec![0u8; bytes.len()];
    let plane = c * size * size;
    for j in 0..b {
        random_shift_cpu(
            &bytes[j * plane..][..plane],
            &mut cpu_out[j * plane..][..plane],
            size,
            shifts[j],
            pad,
        );
    }
    let d = cpu();
    let x = Tensor::<4>::from_data(
        TensorData::new(
            bytes.iter().map(|&v| v as f32).collect::<Vec<_>>(),
            [b, c, size, size],
        ),
        &d,
    );
    let t = random_shift_tensor(x, &shifts, pad)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let t: Vec<u8> = t.into_iter().map(|v| v as u8).collect();
    assert_eq!(t, cpu_out);
    // Identity shift leaves the image unchanged; shifts draw every offset 0..=8.
    let mut same = vec![0u8; plane];
    random_shift_cpu(&bytes[..plane], &mut same, size, Shift::identity(pad), pad);
    assert_eq!(same, bytes[..plane]);
    let many = sample_shifts(&mut rng, 2000, pad);
    for v in 0..=8 {
        assert!(
            many.iter().any(|s| s.dx == v) && many.iter().any(|s| s.dy == v),
            "offset {v} never drawn"
        );
    }
}

#[test]
fn orthogonal_init_is_orthogonal_with_gain() {
    let mut rng = vbpr::rng::rng_for(0, 1, 0);
    for (rows, cols, gain) in [(32usize, 81usize, std::f64::consts::SQRT_2), (300, 40, 1.0)] {
        let w = orthogonal(&mut rng, rows, cols, gain);
        let k = rows.min(cols);
        // Gram of the short side must be gain² · I.
        for i in 0..k {
            for j in 0..k {
                let dot: f64 = if rows <= cols {
                    (0..cols)
                        .map(|c| w[i * cols + c] as f64 * w[j * cols + c] as f64)
                        .sum()
                } else {
                    (0..rows)
                        .map(|r| w[r * cols + i] as f64 * w[r * cols + j] as f64)
                        .sum()
                };
                let expected = if i == j { gain * gain } else { 0.0 };
                assert!(
                    (dot - expected).abs() < 1e-4,
                    "({rows}x{cols}) [{i},{j}] = {dot}"
                );
            }
        }
    }
}

/// The encoder's conv stack on flex runs hand-written kernels (`model::cpu_conv`) behind a burn
/// extension with its own backward; burn's `conv2d` + `relu` differentiated by burn is the
/// reference. Same weights, same pixels, 84 px: features and every weight/bias gradient agree.
#[test]
fn flex_conv_stack_matches_burn_conv2d_forward_and_gradients() {
    use burn::module::Module;
    use vbpr::model::conv_stack::{conv_features, conv_features_reference, pixels_tensor};
    use vbpr::model::{Encoder, EncoderConfig};
    let device = cpu().autodiff();
    let cfg = EncoderConfig {
        image_size: 84,
        in_channels: 9,
        conv_channels: 32,
        feature_dim: 8,
    };
    let mut rng = vbpr::rng::rng_for(5, vbpr::rng::stream::INIT, 0);
    let enc = Encoder::new(&cfg, &mut rng, &device);
    // Non-zero biases, so their gradients and the ReLU masks are exercised.
    let enc = enc.map(&mut BiasShift);
    let batch = 5;
    let bytes: Vec<u8> = (0..batch * 9 * 84 * 84)
        .map(|i| ((i * 7919 + i / 97) % 256) as u8)
        .collect();
    let px = pixels_tensor(&bytes, [batch, 9, 84, 84], &device);
    let weights: Vec<f32> = (0..batch * cfg.repr_dim())
        .map(|i| ((i % 13) as f32 - 6.0) / 7.0)
        .collect();
    let r = Tensor::<2>::from_data(TensorData::new(weights, [batch, cfg.repr_dim()]), &device);
    // One graph at a time: burn consumes a graph's tape (shared parameters too) on backward.
    let fast = conv_features(&enc.convs, px.clone());
    let fv = to_vec(fast.clone());
    let gf = (fast * r.clone()).sum().backward();
    let slow = conv_features_reference(&enc.convs, px);
    let sv = to_vec(slow.clone());
    let gs = (slow * r).sum().backward();
    assert_close(&fv, &sv, 1e-4, "features");
    assert!(
        fv.iter().filter(|v| **v == 0.0).count() > fv.len() / 20,
        "some ReLUs are off"
    );
    for (l, conv) in enc.convs.iter().enumerate() {
        let w = |g: &burn::tensor::Gradients| to_vec_n(conv.weight.grad(g).unwrap());
        let b =
            |g: &burn::tensor::Gradients| to_vec_n(conv.bias.as_ref().unwrap().grad(g).unwrap());
        assert_close(&w(&gf), &w(&gs), 1e-3, &format!("conv {l} weight gradient"));
        assert_close(&b(&gf), &b(&gs), 1e-3, &format!("conv {l} bias gradient"));
    }
}

struct BiasShift;
impl burn::module::ModuleMapper for BiasShift {
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<Tensor<D>>,
    ) -> burn::module::Param<Tensor<D>> {
        if D == 1 {
            param.map(|t| t.add_scalar(0.01).detach().require_grad())
        } else {
            param
        }
    }
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn to_vec_n<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    to_vec(t)
}

/// Elementwise |a − b| ≤ tol · (1 + max|b|), with the worst element in the message.
fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = 1.0 + b.iter().fold(0f32, |m, v| m.max(v.abs()));
    let (i, d) = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .enumerate()
        .fold((0, 0f32), |m, (i, d)| if d > m.1 { (i, d) } else { m });
    assert!(
        d <= tol * scale,
        "{what}: element {i}: {} vs {} (scale {scale})",
        a[i],
        b[i]
    );
}

/// Linear layers on flex run `model::linear`'s kernels behind a burn extension with their own
/// backward; burn's `Linear::forward` differentiated by burn is the reference: output, dW, db
/// and dx agree, at the agents' and the encoder's shapes.
#[test]
fn flex_linear_matches_burn_linear_forward_and_gradients() {
    use burn::module::Module;
    use burn::nn::LinearConfig;
    let d = cpu().autodiff();
    // The last two: CQL's sampled-action rows (thousands: split by rows; dx with Wᵀ copied).
    for (m, k, n) in [
        (5, 7, 3),
        (32, 262, 1024),
        (9, 1203, 50),
        (40, 64, 1),
        (3000, 23, 256),
        (2500, 256, 256),
    ] {
        let layer = LinearConfig::new(k, n).init(&d);
        let layer = layer.map(&mut BiasShift);
        let xs: Vec<f32> = (0..m * k)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
            .collect();
        let x = || Tensor::<2>::from_data(TensorData::new(xs.clone(), [m, k]), &d).require_grad();
        let rs: Vec<f32> = (0..m * n)
            .map(|i| ((i * 13 % 29) as f32 - 14.0) / 14.0)
            .collect();
        let r = Tensor::<2>::from_data(TensorData::new(rs, [m, n]), &d);
        let (xa, xb) = (x(), x());
        let fast = vbpr::model::linear::forward_rows(&layer, xa.clone());
        let fv = to_vec(fast.clone());
        let gf = (fast * r.clone()).sum().backward();
        let slow = layer.forward(xb.clone());
        let sv = to_vec(slow.clone());
        let gs = (slow * r).sum().backward();
        let what = format!("{m}x{k}x{n}");
        assert_close(&fv, &sv, 1e-5, &format!("{what} output"));
        let w = |g: &burn::tensor::Gradients| to_vec_n(layer.weight.grad(g).unwrap());
        let b =
            |g: &burn::tensor::Gradients| to_vec_n(layer.bias.as_ref().unwrap().grad(g).unwrap());
        assert_close(&w(&gf), &w(&gs), 1e-5, &format!("{what} dW"));
        assert_close(&b(&gf), &b(&gs), 1e-5, &format!("{what} db"));
        assert_close(
            &to_vec_n(xa.grad(&gf).unwrap()),
            &to_vec_n(xb.grad(&gs).unwrap()),
            1e-5,
            &format!("{what} dx"),
        );
    }
}

/// `len` values in [−1, 1) from a fixed pattern (the ensemble tests' operands).
fn patterned(len: usize, mul: usize, modulo: usize) -> Vec<f32> {
    let half = (modulo / 2) as f32;
    (0..len)
        .map(|i| ((i * mul % modulo) as f32 - half) / half)
        .collect()
}

/// What an ensemble op gives under the loss Σ y ⊙ r: its output, each leaf's gradient, and the
/// FLOPs counted while `op` and the backward ran.
struct Traced {
    out: Vec<f32>,
    grads: Vec<Vec<f32>>,
    flops: u64,
}

fn traced(op: impl FnOnce() -> Tensor<3>, r: &Tensor<3>, leaves: &[&Tensor<3>]) -> Traced {
    use vbpr::model::cpu_gemm::flops_counted;
    let before = flops_counted();
    let y = op();
    let out = to_vec(y.clone());
    let g = (y * r.clone()).sum().backward();
    let flops = flops_counted() - before;
    let grads = leaves
        .iter()
        .map(|l| to_vec_n(l.grad(&g).unwrap()))
        .collect();
    Traced { out, grads, flops }
}

/// A (E, M, K) leaf that requires grad.
fn ensemble_leaf(v: Vec<f32>, shape: [usize; 3], d: &Device) -> Tensor<3> {
    Tensor::<3>::from_data(TensorData::new(v, shape), d).require_grad()
}

/// An ensemble's hidden layer as one op (`members_linear_relu`: the bias and ReLU fused into
/// each member's product, the backward's mask, db and both products in the same tasks): the
/// same bits as burn's matmul + bias + relu differentiated by burn for the output, dx and dW
/// (the same `gemm` calls on the same masked dy), db within float rounding (summed in another
/// order), at EDAC's shapes and at a ragged one below the threading threshold, with about half
/// the pre-activations negative so that the mask matters; three products' FLOPs counted.
#[test]
fn ensemble_hidden_layer_matches_burn_matmul_bias_relu() {
    use burn::tensor::activation::relu;
    use vbpr::model::ensemble::members_linear_relu;
    let d = cpu().autodiff();
    for (e, m, k, n) in [(10, 32, 23, 256), (10, 256, 256, 256), (3, 7, 5, 4)] {
        let leaf = |v: Vec<f32>, shape: [usize; 3]| ensemble_leaf(v, shape, &d);
        let (xs, ws, bs) = (
            patterned(e * m * k, 37, 101),
            patterned(e * k * n, 17, 89),
            patterned(e * n, 7, 23),
        );
        let r =
            Tensor::<3>::from_data(TensorData::new(patterned(e * m * n, 13, 29), [e, m, n]), &d);
        let run = |fused: bool| {
            let (x, w, b) = (
                leaf(xs.clone(), [e, m, k]),
                leaf(ws.clone(), [e, k, n]),
                leaf(bs.clone(), [e, 1, n]),
            );
            let op = || {
                if fused {
                    members_linear_relu(x.clone(), w.clone(), b.clone())
                } else {
                    relu(x.clone().matmul(w.clone()) + b.clone())
                }
            };
            traced(op, &r, &[&x, &w, &b])
        };
        let (fused, burn_ops) = (run(true), run(false));
        let what = format!("{e}x{m}x{k}x{n}");
        let zeros = fused.out.iter().filter(|&&v| v == 0.0).count();
        assert!(
            zeros > fused.out.len() / 5 && zeros < fused.out.len() * 4 / 5,
            "{what}: {zeros} of {} outputs clipped: the mask is not exercised",
            fused.out.len()
        );
        assert_eq!(fused.out, burn_ops.out, "{what} output");
        assert_eq!(fused.grads[0], burn_ops.grads[0], "{what} dx");
        assert_eq!(fused.grads[1], burn_ops.grads[1], "{what} dW");
        assert_close(
            &fused.grads[2],
            &burn_ops.grads[2],
            1e-5,
            &format!("{what} db"),
        );
        assert!(
            fused.flops >= 6 * (e * m * k * n) as u64,
            "{what}: {} FLOPs counted",
            fused.flops
        );
    }
}

/// An ensemble's members as one op (EDAC's N critics, `model::ensemble`): the same output, dx
/// and dW as burn's batched matmul differentiated by burn, and every product's FLOPs counted —
/// also for a weight view that is not contiguous, and for `members_matmul_transposed` on the
/// untransposed weight (the action gradient's two ways to read Wᵀ).
#[test]
fn ensemble_products_match_burn_batched_matmul_and_count_their_flops() {
    let d = cpu().autodiff();
    for (e, m, k, n, transposed) in [
        (10, 32, 23, 256, false),
        (10, 256, 256, 256, false),
        (3, 7, 5, 1, false),
        (10, 32, 256, 256, true),
        (4, 9, 12, 6, true),
    ] {
        let leaf = |v: Vec<f32>, shape: [usize; 3]| ensemble_leaf(v, shape, &d);
        let (xs, ws) = (patterned(e * m * k, 37, 101), patterned(e * k * n, 17, 89));
        let r =
            Tensor::<3>::from_data(TensorData::new(patterned(e * m * n, 13, 29), [e, m, n]), &d);
        // 0: burn's matmul; 1: members_matmul; 2: members_matmul_transposed on the (E, N, K)
        // leaf itself (its gradient computed in the leaf's layout).
        let run = |how: usize| {
            let x = leaf(xs.clone(), [e, m, k]);
            // A transposed weight: the (E, N, K) leaf seen as (E, K, N).
            let (w, wv) = if transposed {
                let w = leaf(ws.clone(), [e, n, k]);
                (w.clone(), w.swap_dims(1, 2))
            } else {
                let w = leaf(ws.clone(), [e, k, n]);
                (w.clone(), w)
            };
            let op = || match how {
                0 => x.clone().matmul(wv.clone()),
                1 => vbpr::model::ensemble::members_matmul(x.clone(), wv.clone()),
                _ => vbpr::model::ensemble::members_matmul_transposed(x.clone(), w.clone()),
            };
            traced(op, &r, &[&x, &w])
        };
        let slow = run(0);
        let what = format!("{e}x{m}x{k}x{n} transposed {transposed}");
        let matches_burn = |t: &Traced, op: &str| {
            assert_close(&t.out, &slow.out, 1e-5, &format!("{what} {op} output"));
            assert_close(
                &t.grads[0],
                &slow.grads[0],
                1e-5,
                &format!("{what} {op} dx"),
            );
            assert_close(
                &t.grads[1],
                &slow.grads[1],
                1e-5,
                &format!("{what} {op} dW"),
            );
        };
        let fast = run(1);
        matches_burn(&fast, "x·W");
        if transposed {
            let t = run(2);
            matches_burn(&t, "x·Wᵀ");
            assert!(
                t.flops >= 6 * (e * m * k * n) as u64,
                "{what} x·Wᵀ: {} FLOPs",
                t.flops
            );
        }
        // Forward, dx and dW: three products of 2·E·M·K·N each (other tests may count
        // alongside on other threads, never less).
        assert!(
            fast.flops >= 6 * (e * m * k * n) as u64,
            "{what}: {} FLOPs counted",
            fast.flops
        );
    }
}
