//! CURL (Laskin et al. 2020) as the BPR paper's appendix pseudocode uses it: two independent
//! random shifts of the same observation; the query z_a from the encoder, the key z_pos from an
//! exponential-moving-average copy of it (no gradient); logits z_a W z_posᵀ with a learned
//! bilinear W, each row shifted by its maximum; cross-entropy with the matching key (the
//! diagonal) as the label.
//!
//! EMA rate: 0.05 per update (`curl_tau`), CURL's own default for the encoder
//! (`encoder_tau`), since the paper gives none; the key encoder starts as a copy of the query
//! encoder. W is initialised as CURL does it (`torch.rand`: uniform in [0, 1)), seeded.
//!
//! What is contrasted (`curl_features`): by default the encoder's LayerNorm output before its
//! tanh, as in CURL's code (`curl_sac.py` builds every encoder with `output_logits=True`, so
//! `CURL.encode` returns `ln(fc(conv))`). A LayerNorm output sums to ~0 over its features, so
//! the mean part of W (≈ 0.5·11ᵀ) adds almost nothing to the logits; after a tanh it does not
//! cancel, and at 256-d that shared term swamps the rest (vbpr's CURL collapsed to ζ 4–5 on
//! tanh features; see curves/objectives-cpu-fidelity). The frozen encoder the agents read
//! still ends in the tanh. `tanh` keeps the earlier behaviour.

use crate::model::params::{detached_copy, polyak};
use crate::model::Encoder;
use burn::module::{Module, Param};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;

/// Cross-entropy of the bilinear logits z_a W z_posᵀ (row-max subtracted) against the diagonal.
pub fn curl_loss(z_a: Tensor<2>, z_pos: Tensor<2>, w: Tensor<2>) -> Tensor<1> {
    let logits = z_a.matmul(w.matmul(z_pos.transpose()));
    let logits = logits.clone() - logits.detach().max_dim(1);
    diagonal_nll(logits)
}

/// −mean_i log_softmax(logits)_{ii}.
pub fn diagonal_nll(logits: Tensor<2>) -> Tensor<1> {
    let [b, _] = logits.dims();
    let eye = Tensor::<2>::eye(b, &logits.device());
    (log_softmax(logits, 1) * eye).sum_dim(1).mean().neg()
}

/// The representation CURL's logits are computed on.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum CurlFeatures {
    /// The LayerNorm output before the tanh (CURL's code).
    #[default]
    LayerNorm,
    /// The tanh features the agents read (vbpr before `curl_features` existed).
    Tanh,
}

impl CurlFeatures {
    /// What a config written before the key trained with.
    pub fn before_the_key() -> Self {
        CurlFeatures::Tanh
    }
}

#[derive(Module, Debug)]
pub struct CurlModel {
    pub encoder: Encoder,
    /// The key encoder: an EMA of `encoder`, never trained by the loss.
    pub key_encoder: Encoder,
    pub w: Param<Tensor<2>>,
    /// Whether the logits read the LayerNorm output (else the tanh features).
    pub on_layer_norm: bool,
}

impl CurlModel {
    pub fn new(
        encoder: Encoder,
        feature_dim: usize,
        features: CurlFeatures,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let values: Vec<f32> = (0..feature_dim * feature_dim)
            .map(|_| rng.random::<f32>())
            .collect();
        CurlModel {
            key_encoder: detached_copy(&encoder),
            encoder,
            w: Param::from_tensor(Tensor::from_data(
                TensorData::new(values, [feature_dim, feature_dim]),
                device,
            )),
            on_layer_norm: features == CurlFeatures::LayerNorm,
        }
    }

    /// The representation `encoder` gives `obs` for the logits.
    fn encode(&self, encoder: &Encoder, obs: Tensor<4>) -> Tensor<2> {
        if self.on_layer_norm {
            encoder.normalized(obs)
        } else {
            encoder.forward(obs)
        }
    }

    pub fn loss(&self, obs_a: Tensor<4>, obs_b: Tensor<4>) -> Tensor<1> {
        let z_a = self.encode(&self.encoder, obs_a);
        let z_pos = self.encode(&self.key_encoder, obs_b).detach();
        curl_loss(z_a, z_pos, self.w.val())
    }

    /// After the optimiser step: key ← τ·query + (1 − τ)·key.
    pub fn update_key(mut self, tau: f64) -> Self {
        self.key_encoder = polyak(self.key_encoder, &self.encoder, tau);
        self
    }
}

/// CURL as a pretraining objective: two shifts of each observation (query and key), one Adam
/// over encoder and W, then the key encoder's EMA step.
pub struct CurlObjective {
    model: super::Moving<CurlModel>,
    lr: f64,
    tau: f64,
}

impl CurlObjective {
    pub fn new(
        s: &super::ObjectiveSettings,
        enc: &crate::model::EncoderConfig,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let encoder = Encoder::new(enc, rng, device);
        CurlObjective {
            model: super::Moving::new(CurlModel::new(
                encoder,
                enc.feature_dim,
                s.curl_features,
                rng,
                device,
            )),
            lr: s.lr,
            tau: s.curl_tau,
        }
    }
}

impl<'s> super::PretrainObjective<super::BatchSource<'s>> for CurlObjective {
    fn update(
        &mut self,
        source: &super::BatchSource,
        rng: &mut rand_chacha::ChaCha8Rng,
        optim: &mut burn::optim::ModuleOptimizer,
    ) -> Tensor<1> {
        let (store, b, pad) = (source.store, source.batch_size, source.pad);
        let ids = store.sample_ids(rng, b);
        // Two shifts are CURL's pair, so it shifts whatever `augment` says.
        let a = crate::data::sample_shifts(rng, b, pad);
        let k = crate::data::sample_shifts(rng, b, pad);
        let query = store.batch(&ids, Some((&a, &a)), pad, crate::data::Frames::Obs);
        let key = store.batch(&ids, Some((&k, &k)), pad, crate::data::Frames::Obs);
        let (obs, key_obs) = (source.pixels(&query.obs), source.pixels(&key.obs));
        let (lr, tau) = (self.lr, self.tau);
        self.model.update(|m| {
            let loss = m.loss(obs, key_obs);
            let (m, l) = super::adam_step(m, loss, optim, lr);
            (m.update_key(tau), l)
        })
    }
    super::moving_model_objective!();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::EncoderConfig;

    /// CURL's logits read the LayerNorm output by default (each row sums to ~0 over its
    /// features, so W's mean part cancels) and the tanh features with `curl_features: tanh`.
    #[test]
    fn curl_contrasts_the_layer_norm_output_unless_told_tanh() {
        let device = Device::flex();
        let cfg = EncoderConfig {
            image_size: 16,
            in_channels: 9,
            conv_channels: 4,
            feature_dim: 8,
        };
        let mut rng = crate::rng::rng_for(0, crate::rng::stream::INIT, 0);
        let pixels: Vec<f32> = (0..2 * 9 * 16 * 16)
            .map(|_| rng.random_range(0.0..255.0))
            .collect();
        let obs = Tensor::<4>::from_data(TensorData::new(pixels, [2, 9, 16, 16]), &device);
        let encoder = Encoder::new(&cfg, &mut rng, &device);
        let scalar = |t: Tensor<1>| t.into_scalar::<f32>();
        for (features, on_ln) in [(CurlFeatures::LayerNorm, true), (CurlFeatures::Tanh, false)] {
            let mut r = crate::rng::rng_for(1, crate::rng::stream::INIT, 0);
            let m = CurlModel::new(encoder.clone(), 8, features, &mut r, &device);
            let z = |e: &Encoder| {
                if on_ln {
                    e.normalized(obs.clone())
                } else {
                    e.forward(obs.clone())
                }
            };
            let want = curl_loss(z(&m.encoder), z(&m.key_encoder), m.w.val());
            let got = m.loss(obs.clone(), obs.clone());
            assert!((scalar(got) - scalar(want)).abs() < 1e-6, "{features:?}");
        }
        // The LayerNorm output's rows sum to ~0; the tanh features' do not.
        let sums = encoder.normalized(obs.clone()).sum_dim(1).abs().max();
        assert!(scalar(sums.reshape([1])) < 1e-4);
        let tanh_sums = encoder.forward(obs).sum_dim(1).abs().max();
        assert!(scalar(tanh_sums.reshape([1])) > 1e-3);
        assert_eq!(
            serde_json::to_string(&CurlFeatures::LayerNorm).unwrap(),
            "\"layernorm\""
        );
    }
}
