//! The GPU path must not rot on CPU-only CI: wgpu (Mesa lavapipe there) runs a tiny BPR
//! pretraining and matches the flex backend's forward pass on the same weights.

mod common;

use burn::module::Module;
use burn::tensor::{Device, DeviceKind, Tensor, TensorData};
use common::*;
use vbpr::device::DeviceChoice;
use vbpr::model::{Encoder, EncoderConfig};
use vbpr::synthetic::{write_synthetic_dataset, SyntheticSpec};
use vbpr::train::PretrainConfig as BprConfig;
use vbpr::train::{pretrain, PretrainArgs};

#[test]
fn wgpu_pretrains_and_matches_flex() {
    let dir = temp_dir("wgpu");
    let spec = SyntheticSpec {
        shards: 1,
        episodes_per_shard: 1,
        rows_per_episode: 12,
        image_size: 20,
        ..Default::default()
    };
    write_synthetic_dataset(&dir.join("data"), &spec).unwrap();
    let cfg = BprConfig {
        steps: 2,
        batch_size: 2,
        feature_dim: 16,
        predictor_hidden: 16,
        conv_channels: 8,
        zeta_batch: 4,
        log_every: 1,
        ..BprConfig::default()
    };
    let summary = pretrain(PretrainArgs {
        dataset: dir.join("data").display().to_string(),
        data_dir: None,
        config: cfg,
        device: DeviceChoice::Gpu,
        out: Some(dir.join("run")),
        resume: false,
        quiet: true,
    })
    .unwrap();
    assert!(summary.device.starts_with("wgpu"), "{}", summary.device);
    assert!(summary.final_loss.unwrap().is_finite());

    // Same weights on both backends → same features (to float tolerance).
    let ecfg = EncoderConfig {
        image_size: 20,
        in_channels: 9,
        conv_channels: 8,
        feature_dim: 16,
    };
    let flex = Device::flex();
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    let on_flex = Encoder::new(&ecfg, &mut vbpr::rng::rng_for(1, 1, 0), &flex);
    let on_gpu = Encoder::new(&ecfg, &mut vbpr::rng::rng_for(1, 1, 0), &gpu);
    let pixels: Vec<f32> = (0..2 * 9 * 20 * 20)
        .map(|i| (i * 37 % 256) as f32)
        .collect();
    let a = on_flex.forward(Tensor::from_data(
        TensorData::new(pixels.clone(), [2, 9, 20, 20]),
        &flex,
    ));
    let b = on_gpu.forward(Tensor::from_data(
        TensorData::new(pixels, [2, 9, 20, 20]),
        &gpu,
    ));
    let (a, b) = (
        a.into_data().try_to_vec::<f32>().unwrap(),
        b.into_data().try_to_vec::<f32>().unwrap(),
    );
    let max_diff = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(max_diff < 1e-3, "flex vs wgpu max diff {max_diff}");
    assert!(on_gpu.num_params() > 0);
}
