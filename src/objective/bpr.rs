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
