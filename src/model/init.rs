//! DrQ-v2's initialisation: orthogonal weights (gain √2 for convolutions, 1 for linear layers),
//! zero biases. Weights are drawn on the CPU from the run's seeded generator, so the same seed
//! gives the same initial network on every backend.

use burn::module::Param;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

/// A (rows × cols) matrix, row-major, with orthonormal rows (rows ≤ cols) or orthonormal
/// columns (rows > cols), scaled by `gain` — `torch.nn.init.orthogonal_`'s semantics.
pub fn orthogonal(rng: &mut impl Rng, rows: usize, cols: usize, gain: f64) -> Vec<f32> {
    // Orthonormalise the `k = min(rows, cols)` vectors of length `m = max(rows, cols)`.
    let (k, m) = (rows.min(cols), rows.max(cols));
    let mut q: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..m).map(|_| StandardNormal.sample(rng)).collect())
        .collect();
    const CHUNK: usize = 2048;
    for j in 0..k {
        let (done, rest) = q.split_at_mut(j);
        let v = &mut rest[0];
        // Classical Gram–Schmidt run twice ("CGS2") is as stable as Householder QR for this,
        // and both halves of each pass are parallel.
        for _ in 0..2 {
            let dots: Vec<f64> = done.par_iter().map(|u| dot(u, v)).collect();
            v.par_chunks_mut(CHUNK).enumerate().for_each(|(c, vc)| {
                for (u, d) in done.iter().zip(&dots) {
                    let uc = &u[c * CHUNK..][..vc.len()];
                    vc.iter_mut().zip(uc).for_each(|(x, y)| *x -= d * y);
                }
            });
        }
        let norm = dot(v, v).sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
    }
    let mut out = vec![0f32; rows * cols];
    for (j, v) in q.iter().enumerate() {
        for (i, &x) in v.iter().enumerate() {
            // rows ≤ cols: vector j is row j; otherwise it is column j.
            let idx = if rows <= cols {
                j * cols + i
            } else {
                i * cols + j
            };
            out[idx] = (gain * x) as f32;
        }
    }
    out
}

/// Dot product with eight independent accumulators, so the compiler can vectorise it (a plain
/// `sum()` is a serial chain of dependent additions).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// A linear weight for burn's `[d_in, d_out]` layout from PyTorch's `(d_out, d_in)` orthogonal draw.
pub fn orthogonal_linear(
    rng: &mut impl Rng,
    d_in: usize,
    d_out: usize,
    device: &Device,
) -> Param<Tensor<2>> {
    let torch = orthogonal(rng, d_out, d_in, 1.0);
    let mut burn = vec![0f32; d_in * d_out];
    for o in 0..d_out {
        for i in 0..d_in {
            burn[i * d_out + o] = torch[o * d_in + i];
        }
    }
    Param::from_data(TensorData::new(burn, [d_in, d_out]), device)
}

/// A conv weight `[out, in, k, k]` with orthogonal rows over `in·k·k`.
pub fn orthogonal_conv(
    rng: &mut impl Rng,
    c_out: usize,
    c_in: usize,
    k: usize,
    gain: f64,
    device: &Device,
) -> Param<Tensor<4>> {
    let w = orthogonal(rng, c_out, c_in * k * k, gain);
    Param::from_data(TensorData::new(w, [c_out, c_in, k, k]), device)
}

pub fn zeros(n: usize, device: &Device) -> Param<Tensor<1>> {
    Param::from_data(TensorData::new(vec![0f32; n], [n]), device)
}

/// A Linear layer with PyTorch's default `nn.Linear` initialisation: weight and bias uniform in
/// ±1/√fan_in, as V-D4RL's behaviour SAC has it (its hidden layers start ≈ 1.7× smaller than
/// orthogonal ones).
pub fn fan_in_uniform_linear(
    d_in: usize,
    d_out: usize,
    rng: &mut impl Rng,
    device: &Device,
) -> burn::nn::Linear {
    let bound = 1.0 / (d_in as f32).sqrt();
    let mut draw =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-bound..bound)).collect() };
    let weight = draw(d_in * d_out);
    let bias = draw(d_out);
    burn::nn::Linear {
        weight: Param::from_tensor(Tensor::from_data(
            TensorData::new(weight, [d_in, d_out]),
            device,
        )),
        bias: Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(bias, [d_out]),
            device,
        ))),
    }
}

/// `n` draws from U(±bound).
pub fn uniform(n: usize, bound: f64, rng: &mut impl Rng) -> Vec<f32> {
    let bound = bound as f32;
    (0..n).map(|_| rng.random_range(-bound..=bound)).collect()
}

/// rlkit's (and lifelong_rl's) layer initialisation, weights then biases: a hidden layer
/// U(±1/√fan) with biases 0.1 (`fanin_init`), an output layer (`output` = its bound) weights and
/// biases U(±bound). `fan` is `weight.size(0)` as that code reads it: the output width of an
/// `nn.Linear` (out, in), the input width of the ensemble's (in, out) weights.
pub fn rlkit_layer(
    d_in: usize,
    d_out: usize,
    fan: usize,
    output: Option<f64>,
    rng: &mut impl Rng,
) -> (Vec<f32>, Vec<f32>) {
    match output {
        None => (
            uniform(d_in * d_out, 1.0 / (fan as f64).sqrt(), rng),
            vec![0.1; d_out],
        ),
        Some(bound) => (
            uniform(d_in * d_out, bound, rng),
            uniform(d_out, bound, rng),
        ),
    }
}
