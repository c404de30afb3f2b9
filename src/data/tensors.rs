//! Batches of bytes and floats → tensors on a device.

use crate::data::Batch;
use burn::tensor::{Device, Tensor, TensorData};

/// A batch as device tensors: obs (and next obs) as (B, 3·stack, S, S) floats 0–255, actions
/// (B, A), n-step rewards and discounts (B, 1) — what the GPU-resident frame store
/// (`gpu_batch`) assembles on the device.
pub struct DeviceBatch {
    pub obs: Tensor<4>,
    pub next_obs: Option<Tensor<4>>,
    pub action: Tensor<2>,
    pub reward: Tensor<2>,
    pub discount: Tensor<2>,
}

/// Raw pixel values (0..255) as a float tensor (B, C, H, W); the encoder scales them.
pub fn pixels(bytes: &[u8], shape: [usize; 4], device: &Device) -> Tensor<4> {
    let values: Vec<f32> = bytes.iter().map(|&b| b as f32).collect();
    Tensor::from_data(TensorData::new(values, shape), device)
}

pub fn matrix(values: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values.to_vec(), [rows, cols]), device)
}

/// The obs of a batch as a tensor.
pub fn obs(batch: &Batch, channels: usize, size: usize, device: &Device) -> Tensor<4> {
    pixels(&batch.obs, [batch.size, channels, size, size], device)
}

/// Read a tensor back as f32 values. `convert` makes the data f32, so the typed read cannot
/// fail; if it ever did, that is a bug to stop on, not an empty batch to train on.
pub fn to_vec(t: Tensor<2>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_else(|e| panic!("reading a tensor back as f32 failed: {e:?}"))
}
