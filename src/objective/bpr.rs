//! Behavior Prior Representation loss: the encoder learns to predict the *direction* of the
//! dataset's action. Both the prediction and the action are L2-normalised, so the loss per
//! sample is ‖ŷ − â‖² = 2 − 2·cos(ŷ, â), and the batch loss is its mean.

use burn::tensor::Tensor;

/// Norms below this are treated as zero: the normalised vector is then the zero vector (as
/// `torch.nn.functional.normalize` does with its eps), so a zero action contributes ‖ŷ‖² = 1
/// instead of NaN.
pub const NORM_EPS: f32 = 1e-12;

/// Row-wise L2 normalisation with a guard for zero norms: x / max(‖x‖, ε), computed as
/// x / sqrt(max(‖x‖², ε²)) — the same values, but the clamp sits before the sqrt, so a zero
/// row gets a zero gradient instead of sqrt′(0) · 0 = NaN.
pub fn l2_normalize(x: Tensor<2>) -> Tensor<2> {
    let norm = x
        .clone()
        .square()
        .sum_dim(1)
        .clamp_min(NORM_EPS * NORM_EPS)
        .sqrt();
    x.div(norm)
}

/// mean over the batch of ‖y/‖y‖ − a/‖a‖‖².
pub fn bpr_loss(prediction: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
    let diff = l2_normalize(prediction) - l2_normalize(action);
    diff.square().sum_dim(1).mean()
}

/// BPR as a pretraining objective: encoder + action predictor ([`crate::model::BprModel`], in the
/// paper's or the release code's layout), one Adam over both.
pub struct BprObjective {
    model: super::Moving<crate::model::BprModel>,
    lr: f64,
}

impl BprObjective {
    pub fn new(
        s: &super::ObjectiveSettings,
        enc: &crate::model::EncoderConfig,
        action_dim: usize,
        rng: &mut impl rand::Rng,
        device: &burn::tensor::Device,
    ) -> Self {
        let model =
            crate::model::BprModel::new(enc, s.layout, s.predictor_hidden, action_dim, rng, device);
        BprObjective {
            model: super::Moving::new(model),
            lr: s.lr,
        }
    }
}

/// A BPR batch: uniform samples with one shift each (obs only), as pixels and actions —
/// assembled on the device when the frame store lives there.
pub fn bpr_batch(
    source: &super::BatchSource,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> (Tensor<4>, Tensor<2>) {
    let (store, b, pad) = (source.store, source.batch_size, source.pad);
    let ids = store.sample_ids(rng, b);
    let shifts = source
        .augment
        .then(|| crate::data::sample_shifts(rng, b, pad));
    if let Some(gpu) = source.gpu {
        let batch = gpu.batch(&ids, shifts.as_deref().map(|s| (s, s)), pad, false);
        return (batch.obs, batch.action);
    }
    let batch = store.batch(
        &ids,
        shifts.as_deref().map(|s| (s, s)),
        pad,
        crate::data::Frames::Obs,
    );
    (source.pixels(&batch.obs), source.actions(&batch.action))
}

impl<'s> super::PretrainObjective<super::BatchSource<'s>> for BprObjective {
    fn update(
        &mut self,
        source: &super::BatchSource,
        rng: &mut rand_chacha::ChaCha8Rng,
        optim: &mut burn::optim::ModuleOptimizer,
    ) -> Tensor<1> {
        let (obs, action) = bpr_batch(source, rng);
        let lr = self.lr;
        self.model.update(|m| {
            let loss = bpr_loss(m.forward(obs), action);
            super::adam_step(m, loss, optim, lr)
        })
    }
    super::moving_model_objective!();
}
