//! `vbpr export --format safetensors`: a pixel encoder, a state encoder and a trained state
//! policy, read back without torch by `python/vbpr_torch.py`'s numpy forward (its own
//! safetensors reader, PyTorch's layouts), equal to vbpr's forward on the same inputs.

mod common;

use burn::tensor::{Tensor, TensorData};
use common::*;
use std::path::Path;

/// `numpy_forward(file, x)` of python/vbpr_torch.py on `x` (rows of `shape`), flattened.
fn numpy_forward(file: &Path, x: &[f32], shape: &[usize]) -> Vec<f64> {
    let input = file.with_extension("input.json");
    std::fs::write(
        &input,
        serde_json::json!({"x": x, "shape": shape}).to_string(),
    )
    .unwrap();
    let script = r#"
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import vbpr_torch
d = json.load(open(sys.argv[3]))
x = np.array(d["x"], dtype=np.float64).reshape(d["shape"])
print(json.dumps(vbpr_torch.numpy_forward(sys.argv[2], x).reshape(-1).tolist()))
"#;
    let out = std::process::Command::new(python())
        .args(["-c", script])
        .arg(repo().join("python"))
        .arg(file)
        .arg(&input)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn export(run: &Path, file: &Path) {
    run_ok(
        vbpr()
            .arg("export")
            .arg(run)
            .args(["--format", "safetensors", "--out"])
            .arg(file),
    );
}

fn close(got: &[f64], want: &[f32], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let worst = got
        .iter()
        .zip(want)
        .map(|(g, w)| (g - *w as f64).abs())
        .fold(0.0, f64::max);
    assert!(worst < tol, "{what}: max |numpy - vbpr| = {worst}");
}

fn random(n: usize, scale: f32, seed: u64) -> Vec<f32> {
    use rand::Rng;
    let mut rng = vbpr::rng::rng_for(seed, vbpr::rng::stream::SYNTHETIC, 1);
    (0..n).map(|_| rng.random_range(0.0..1.0) * scale).collect()
}

#[test]
fn exported_state_encoder_and_policy_compute_what_vbpr_computes() {
    let dir = temp_dir("export-state");
    let data = dir.join("data");
    write_state_dataset(&data.join("halfcheetah_medium-v5.hdf5"), 300);
    check_state_exports(&dir, &data, "td3bc");
    // A folder with nothing to export is one line naming it.
    let out = vbpr()
        .arg("export")
        .arg(&data)
        .args(["--out"])
        .arg(dir.join("x.safetensors"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("nothing to export") && err.contains(data.to_str().unwrap()),
        "{err}"
    );
}

/// The rlkit encoder the authors pair with CQL and EDAC (one hidden layer, a linear output) and
/// the tanh-Gaussian policies trained on it (the exported layers give μ and log σ; the action
/// is tanh μ): numpy's forward equals vbpr's.
#[test]
fn exported_rlkit_encoders_and_gaussian_policies_compute_what_vbpr_computes() {
    let dir = temp_dir("export-rlkit");
    let data = dir.join("data");
    write_state_dataset(&data.join("halfcheetah_medium-v5.hdf5"), 300);
    for algo in ["cql", "edac"] {
        check_state_exports(&dir.join(algo), &data, algo);
    }
}

/// Pretrain the encoder `algo` is paired with, train `algo` on it, export both and compare
/// numpy's forward of each file with vbpr's own on random raw states.
fn check_state_exports(dir: &Path, data: &Path, algo: &str) {
    let state = |args: &[&str], out: &Path| state_run(args, data, out);
    let bpr = dir.join("bpr");
    run_ok(&mut state(
        &[
            "pretrain",
            "--steps",
            "100",
            "--batch-size",
            "32",
            "--for",
            algo,
        ],
        &bpr,
    ));
    let td3bc = dir.join(algo);
    run_ok(
        state(
            &[
                "train",
                "--algo",
                algo,
                "--steps",
                "60",
                "--eval-every",
                "60",
                "--eval-episodes",
                "1",
            ],
            &td3bc,
        )
        .arg("--encoder")
        .arg(&bpr)
        .args(["--batch-size", "32"]),
    );
    let device = vbpr::device::select_device(vbpr::device::DeviceChoice::Cpu)
        .unwrap()
        .device;
    let rows = 5;
    let states: Vec<f32> = random(rows * 17, 4.0, 3).iter().map(|v| v - 2.0).collect();

    // The encoder: normalised as its card says, then its layers.
    std::fs::create_dir_all(dir).unwrap();
    let enc_file = dir.join("bpr.safetensors");
    export(&bpr, &enc_file);
    let (enc, card) = vbpr::model::state_encoder::load_state_encoder(&bpr, &device).unwrap();
    let mut normalised = states.clone();
    vbpr::model::state_encoder::normalize_states(
        &mut normalised,
        &card.state_mean,
        &card.state_std,
    );
    let want = enc.features(&normalised, rows, &device);
    close(
        &numpy_forward(&enc_file, &states, &[rows, 17]),
        &want,
        1e-4,
        &format!("{algo}'s state encoder"),
    );

    // The policy: vbpr's own evaluation forward (`StatePolicyFile::act`) on raw states.
    let pol_file = dir.join("td3bc.safetensors");
    export(&td3bc, &pol_file);
    let policy: vbpr::train::state::StatePolicyFile =
        serde_json::from_str(&read_text(&td3bc.join("state_policy.json"))).unwrap();
    let want: Vec<f32> = states.chunks(17).flat_map(|s| policy.act(s)).collect();
    close(
        &numpy_forward(&pol_file, &states, &[rows, 17]),
        &want,
        1e-4,
        &format!("{algo} policy"),
    );
    // What the export says it is: the encoder's architecture (TD3+BC's, or rlkit's).
    let header = read_safetensors_metadata(&enc_file);
    let want = if algo == "td3bc" { "td3bc" } else { "rlkit" };
    assert_eq!(header["architecture"], want, "{header}");
}

/// The `__metadata__` of a safetensors file.
fn read_safetensors_metadata(file: &Path) -> serde_json::Value {
    let bytes = std::fs::read(file).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    header["__metadata__"].clone()
}

#[test]
fn exported_pixel_encoder_computes_what_vbpr_computes() {
    let dir = temp_dir("export-pixels");
    let data = synth_pixel_dataset(&dir);
    let cfg = dir.join("pretrain.json");
    std::fs::write(
        &cfg,
        r#"{"batch_size": 4, "zeta_batch": 8, "zeta_every": 2}"#,
    )
    .unwrap();
    let run = dir.join("bpr");
    run_ok(
        vbpr()
            .arg("pretrain")
            .arg("--dataset")
            .arg(&data)
            .arg("--config")
            .arg(&cfg)
            .args(["--device", "cpu", "--quiet", "--steps", "3", "--out"])
            .arg(&run),
    );
    let file = dir.join("bpr.safetensors");
    export(&run, &file);
    let device = vbpr::device::select_device(vbpr::device::DeviceChoice::Cpu)
        .unwrap()
        .device;
    let (enc, card) = vbpr::objective::card::load_encoder(&run, &device).unwrap();
    let (c, s) = (card.config.in_channels, card.config.image_size);
    let rows = 2;
    let pixels: Vec<f32> = random(rows * c * s * s, 255.0, 5)
        .iter()
        .map(|v| v.floor())
        .collect();
    let x = Tensor::<4>::from_data(TensorData::new(pixels.clone(), [rows, c, s, s]), &device);
    let want = vbpr::data::tensors::to_vec(enc.forward(x));
    close(
        &numpy_forward(&file, &pixels, &[rows, c, s, s]),
        &want,
        1e-3,
        "pixel encoder",
    );
}
