//! The GPU path must not rot on CPU-only CI: wgpu (Mesa lavapipe there) runs a tiny BPR
//! pretraining and matches the flex backend's forward pass on the same weights, and the
//! GPU-resident frame store's WGSL batch shader matches the CPU batch path bit for bit.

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
        cadence: vbpr::config::Cadence {
            log_every: 1,
            rank: held_rows(4),
            ..BprConfig::default().cadence
        },
        ..BprConfig::default()
    };
    let summary = pretrain(PretrainArgs {
        dataset: dir.join("data").display().to_string(),
        data_dir: None,
        config: cfg,
        device: DeviceChoice::Gpu,
        out: Some(dir.join("run")),
        resume: false,
        force: false,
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

/// A store of random frames (20 px, so frames straddle u32 words), three episodes of unequal
/// length (stacks repeat an episode's first frame, n-step next obs stop at its end), actions,
/// rewards and discounts that differ per row.
fn random_store() -> vbpr::data::FrameStore {
    use rand::Rng;
    use vbpr::data::shard::{Segments, ShardRows};
    let (size, lens) = (20usize, [7usize, 12, 5]);
    let rows: usize = lens.iter().sum();
    let mut rng = vbpr::rng::rng_for(3, 0, 0);
    let frames: Vec<u8> = (0..rows * 3 * size * size).map(|_| rng.random()).collect();
    let mut start = 0;
    let episodes = lens
        .iter()
        .map(|&l| {
            start += l;
            (start - l, l)
        })
        .collect();
    let shard = ShardRows {
        path: std::path::PathBuf::from("random.hdf5"),
        rows,
        frame_shape: [3, size, size],
        action_dim: 2,
        actions: (0..2 * rows).map(|_| rng.random_range(-1.0..1.0)).collect(),
        rewards: (0..rows).map(|_| rng.random()).collect(),
        discounts: (0..rows)
            .map(|r| if r % 5 == 3 { 0.5 } else { 1.0 })
            .collect(),
        segments: Segments {
            episodes,
            ..Default::default()
        },
    };
    vbpr::data::FrameStore::from_shards(
        vec![shard],
        frames,
        vbpr::data::StoreOptions {
            frame_stack: 3,
            nstep: 3,
            gamma: 0.99,
        },
    )
    .unwrap()
}

/// On wgpu (lavapipe here) the device-assembled batch — stacked obs and n-step next obs, each
/// shifted with edge replication, as floats, and the sample's action, reward and discount —
/// equals the CPU path's (`FrameStore::batch` + `tensors`) exactly, with and without shifts,
/// with and without next obs, on a plain and on an autodiff device.
#[test]
fn gpu_frame_store_batches_are_bit_identical_to_the_cpu_path() {
    use vbpr::data::gpu_batch::GpuFrameStore;
    use vbpr::data::{sample_shifts, tensors, Frames};
    let store = random_store();
    let cpu = Device::flex();
    fn bits<const D: usize>(t: Tensor<D>) -> Vec<u32> {
        let v: Vec<f32> = t.into_data().try_to_vec().unwrap();
        v.iter().map(|x| x.to_bits()).collect()
    }
    let (c, s, pad) = (store.obs_channels(), store.image_size(), 4);
    for device in [
        Device::wgpu(DeviceKind::DefaultDevice),
        Device::wgpu(DeviceKind::DefaultDevice).autodiff(),
    ] {
        let gpu = GpuFrameStore::upload(&store, &device).unwrap();
        for (case, shifted) in [(0u64, true), (1, false), (2, true)] {
            let mut rng = vbpr::rng::rng_for(7, 0, case);
            let ids = store.sample_ids(&mut rng, 37);
            let shifts = (
                sample_shifts(&mut rng, 37, pad),
                sample_shifts(&mut rng, 37, pad),
            );
            let shifts = shifted.then_some((shifts.0.as_slice(), shifts.1.as_slice()));
            let want = store.batch(&ids, shifts, pad, Frames::ObsAndNext);
            let got = gpu.batch(&ids, shifts, pad, case != 2);
            let pixels = |b: &[u8]| bits(tensors::pixels(b, [37, c, s, s], &cpu));
            assert_eq!(bits(got.obs), pixels(&want.obs), "obs, case {case}");
            match got.next_obs {
                Some(next) => assert_eq!(bits(next), pixels(&want.next_obs), "next obs"),
                None => assert_eq!(case, 2),
            }
            let m = |v: &[f32], cols| bits(tensors::matrix(v, 37, cols, &cpu));
            assert_eq!(bits(got.action), m(&want.action, 2));
            assert_eq!(bits(got.reward), m(&want.reward, 1));
            assert_eq!(bits(got.discount), m(&want.discount, 1));
        }
    }
}

/// The agents' pixel path on wgpu: `feature_batch` with the device store gives the heads the
/// same features, actions, rewards and discounts as the CPU batch path on the same device
/// (the same pixels reach the same encoder).
#[test]
fn agent_feature_batches_from_the_device_store_match_the_cpu_path() {
    use vbpr::agent::ReprKind;
    use vbpr::data::gpu_batch::GpuFrameStore;
    use vbpr::data::sample_shifts;
    use vbpr::train::features::{feature_batch, FeatureSource};
    let store = random_store();
    let device = Device::wgpu(DeviceKind::DefaultDevice).autodiff();
    let ecfg = EncoderConfig {
        image_size: store.image_size(),
        in_channels: store.obs_channels(),
        conv_channels: 4,
        feature_dim: 8,
    };
    let encoder = Encoder::new(&ecfg, &mut vbpr::rng::rng_for(2, 1, 0), &device);
    let gpu = GpuFrameStore::upload(&store, &device).unwrap();
    let mut rng = vbpr::rng::rng_for(9, 0, 0);
    let ids = store.sample_ids(&mut rng, 6);
    let (a, b) = (sample_shifts(&mut rng, 6, 4), sample_shifts(&mut rng, 6, 4));
    let source = |g| FeatureSource {
        encoder: &encoder,
        kind: ReprKind::Frozen,
        cache: None,
        next: true,
        gpu: g,
    };
    let on_device = feature_batch(
        &store,
        &ids,
        Some((&a, &b)),
        4,
        &source(Some(&gpu)),
        &device,
    );
    let on_cpu = feature_batch(&store, &ids, Some((&a, &b)), 4, &source(None), &device);
    let v = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(v(on_device.features), v(on_cpu.features));
    assert_eq!(v(on_device.next_features), v(on_cpu.next_features));
    assert_eq!(v(on_device.action), v(on_cpu.action));
    assert_eq!(v(on_device.reward), v(on_cpu.reward));
    assert_eq!(v(on_device.discount), v(on_cpu.discount));
}

/// `--device gpu` on a machine whose only wgpu adapter is a software rasteriser (lavapipe on
/// CI) runs, with one `warning:` line naming the adapter; on a machine with a hardware GPU
/// there is no warning to check.
#[test]
fn a_software_gpu_adapter_is_named_in_a_warning() {
    if vbpr::device::hardware_gpu_adapter().is_some() {
        return;
    }
    let out = vbpr()
        .args([
            "bench",
            "--devices",
            "gpu",
            "--benches",
            "batch",
            "--batch-sizes",
            "2",
        ])
        .args(["--steps", "1", "--warmup", "0", "--load-shards", "0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning:")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    assert!(
        warnings[0].contains("software one") && warnings[0].contains("--device cpu"),
        "{err}"
    );
}
