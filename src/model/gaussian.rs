//! The tanh-Gaussian policy and the learnt log-scalars (temperatures) of the SAC family on
//! state — the behaviour SAC, CQL and EDAC share them.

pub use super::heads::LogDet;
use super::heads::{rlkit_log_det, standard_log_density, tanh_log_det, Mlp};
use burn::module::{Module, Param};
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor, TensorData};

/// How a tanh-Gaussian policy is read: where it clamps its log σ (upstream rlkit −20..2, the BPR
/// authors' rlkit and lifelong_rl copies −5..2) and how log π's tanh correction is computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TanhGaussianForm {
    pub min: f64,
    pub max: f64,
    pub log_det: LogDet,
}

/// A tanh-Gaussian policy: one MLP giving (μ, log σ), log σ clamped.
#[derive(Module, Debug)]
pub struct GaussianPolicy {
    pub net: Mlp,
}

impl GaussianPolicy {
    /// (μ, log σ), each (B, A).
    pub fn distribution(
        &self,
        state: Tensor<2>,
        form: impl Into<TanhGaussianForm>,
    ) -> (Tensor<2>, Tensor<2>) {
        let form = form.into();
        let out = self.net.forward(state);
        let a = out.dims()[1] / 2;
        let mean = out.clone().narrow(1, 0, a);
        let log_std = out.narrow(1, a, a).clamp(form.min, form.max);
        (mean, log_std)
    }

    /// a = tanh(μ + σ·ε) and log π(a|s) (B, 1), its tanh correction in the form's `log_det`.
    pub fn sample(
        &self,
        state: Tensor<2>,
        eps: Tensor<2>,
        form: impl Into<TanhGaussianForm>,
    ) -> (Tensor<2>, Tensor<2>) {
        let form = form.into();
        let (mean, log_std) = self.distribution(state, form);
        Self::sample_from(mean, log_std, eps, form)
    }

    /// `sample` from a distribution already computed: a = tanh(μ + σ·ε) and log π(a|s) (rows,
    /// 1). Rows of μ and log σ repeated k times draw k samples per state from one pass of the
    /// network (CQL's regulariser: a state's N samples share its μ and σ).
    pub fn sample_from(
        mean: Tensor<2>,
        log_std: Tensor<2>,
        eps: Tensor<2>,
        form: impl Into<TanhGaussianForm>,
    ) -> (Tensor<2>, Tensor<2>) {
        let form = form.into();
        let u = mean + log_std.clone().exp() * eps.clone();
        let action = tanh(u.clone());
        // rlkit's correction reads the action itself: its tanh is not taken twice.
        let log_det = match form.log_det {
            LogDet::Rlkit => rlkit_log_det(action.clone()),
            LogDet::Exact => tanh_log_det(u, LogDet::Exact),
        };
        let log_pi = (standard_log_density(eps, log_std) - log_det).sum_dim(1);
        (action, log_pi)
    }

    /// log π(a|s) of given actions, as rlkit's `TanhGaussianPolicy.log_prob` computes it: μ
    /// clamped to [−9, 9] (its MEAN_MIN/MAX), u = atanh(a) (both sides of the ratio clamped at
    /// 1e-6), Gaussian log-density of u minus log(1 − a² + 1e-6).
    pub fn log_prob(
        &self,
        state: Tensor<2>,
        action: Tensor<2>,
        form: impl Into<TanhGaussianForm>,
    ) -> Tensor<2> {
        let (mean, log_std) = self.distribution(state, form);
        let mean = mean.clamp(-9.0, 9.0);
        let u = (action.clone().add_scalar(1.0).clamp_min(1e-6)
            / action.clone().neg().add_scalar(1.0).clamp_min(1e-6))
        .log()
        .mul_scalar(0.5);
        let z = (u - mean) / log_std.clone().exp();
        let gaussian = standard_log_density(z, log_std);
        (gaussian - rlkit_log_det(action)).sum_dim(1)
    }
}

/// A learnt scalar kept as its log (α, α').
#[derive(Module, Debug)]
pub struct LogScalar {
    pub log: Param<Tensor<1>>,
}

impl LogScalar {
    pub fn new(value: f64, device: &Device) -> Self {
        LogScalar {
            log: Param::from_data(TensorData::new(vec![value.ln() as f32], [1]), device),
        }
    }
    /// exp(log), (1, 1) for broadcasting.
    pub fn value(&self) -> Tensor<2> {
        self.log.val().exp().unsqueeze::<2>()
    }
}

/// V-D4RL's SAC temperature: α = exp(log α), learnt on −α·mean(log π + H̄) (rlkit's family learns
/// [`LogScalar`] on −log α·mean(…) instead). A type of its own because SAC checkpoints name the
/// field `log_alpha`.
#[derive(Module, Debug)]
pub struct Temperature {
    pub log_alpha: Param<Tensor<1>>,
}

impl Temperature {
    pub fn alpha(&self) -> Tensor<1> {
        self.log_alpha.val().exp()
    }
}
