//! `vbpr export RUN --format safetensors --out FILE`: a pretrained encoder or a trained state
//! policy as safetensors with PyTorch's parameter names and layouts, for
//! `python/vbpr_torch.py`'s modules (or anyone's `torch.nn` code).
//!
//! safetensors: an 8-byte little-endian header length, a JSON header (`{"name": {"dtype":
//! "F32", "shape": [...], "data_offsets": [begin, end]}, "__metadata__": {...}}`, padded with
//! spaces to 8 bytes), then the tensors' little-endian bytes. PyTorch's layouts: a Linear's
//! `weight` is (out, in) — burn stores (in, out), so it is transposed here; a Conv2d's is
//! (out, in, kh, kw), as burn's; LayerNorm's `weight`/`bias` are burn's gamma/beta.
//!
//! What a run exports (the `kind` in the metadata):
//! - `pixel_encoder` (a `vbpr pretrain` run, paper layout): `convs.{0..3}.{weight,bias}`,
//!   `trunk.{weight,bias}`, `norm.{weight,bias}`; input raw pixels 0..255 (B, C, S, S), computed
//!   as x/255 − 0.5, conv 3×3 stride 2 then three stride 1, ReLU after each, flatten, Linear,
//!   LayerNorm (ε in the metadata), tanh.
//! - `state_encoder` (a `vbpr pretrain --obs state` run): `state_mean`, `state_std`,
//!   `net.{i}.{weight,bias}`, `architecture`; (x − mean)/std, then Linear layers with ReLU
//!   between them and, for `td3bc`, after the last (the `rlkit` encoder ends linear).
//! - `state_policy` (a `vbpr train --obs state` run, its `state_policy.json`): `state_mean`,
//!   `state_std`, `layers.{i}.{weight,bias}` (a frozen encoder's layers first); ReLU between
//!   layers, tanh of the first `action_dim` outputs.

use crate::behaviour::mlp::{dense_layer, DenseLayer};
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// One tensor to write: name, PyTorch shape, values in row-major order.
pub struct Named {
    pub name: String,
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// Write `tensors` and `metadata` as a safetensors file.
pub fn write_safetensors(
    path: &Path,
    tensors: &[Named],
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    let mut header = serde_json::Map::new();
    header.insert("__metadata__".into(), serde_json::to_value(metadata)?);
    let mut offset = 0usize;
    for t in tensors {
        if t.shape.iter().product::<usize>() != t.values.len() {
            bail!(
                "{}: shape {:?} does not hold {} values",
                t.name,
                t.shape,
                t.values.len()
            );
        }
        let end = offset + 4 * t.values.len();
        header.insert(
            t.name.clone(),
            serde_json::json!({"dtype": "F32", "shape": t.shape, "data_offsets": [offset, end]}),
        );
        offset = end;
    }
    let mut text = serde_json::to_string(&header)?;
    while text.len() % 8 != 0 {
        text.push(' ');
    }
    let mut bytes = Vec::with_capacity(8 + text.len() + offset);
    bytes.extend_from_slice(&(text.len() as u64).to_le_bytes());
    bytes.extend_from_slice(text.as_bytes());
    for t in tensors {
        for v in &t.values {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    crate::metrics::write_atomic(path, &bytes)
}

/// A burn (in, out) row-major matrix as PyTorch's (out, in).
fn transposed(w: &[f32], d_in: usize, d_out: usize) -> Vec<f32> {
    let mut t = vec![0.0; w.len()];
    for i in 0..d_in {
        for o in 0..d_out {
            t[o * d_in + i] = w[i * d_out + o];
        }
    }
    t
}

fn linear_tensors(prefix: &str, l: &DenseLayer) -> [Named; 2] {
    [
        Named {
            name: format!("{prefix}.weight"),
            shape: vec![l.d_out, l.d_in],
            values: transposed(&l.weight, l.d_in, l.d_out),
        },
        Named {
            name: format!("{prefix}.bias"),
            shape: vec![l.d_out],
            values: l.bias.clone(),
        },
    ]
}

fn vector(name: &str, v: &[f32]) -> Named {
    Named {
        name: name.into(),
        shape: vec![v.len()],
        values: v.to_vec(),
    }
}

fn values<const D: usize>(t: burn::tensor::Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 data")
}

/// The tensors and metadata a run folder exports, by what the folder holds.
pub fn run_tensors(run: &Path) -> Result<(Vec<Named>, BTreeMap<String, String>)> {
    let device = crate::device::select_device(crate::device::DeviceChoice::Cpu)?.device;
    let mut meta = BTreeMap::new();
    meta.insert("vbpr_version".into(), crate::version().to_string());
    meta.insert("run".into(), run.display().to_string());
    let mut out = Vec::new();
    if run
        .join(crate::model::state_encoder::STATE_ENCODER_CARD)
        .is_file()
    {
        let (enc, card) = crate::model::state_encoder::load_state_encoder(run, &device)?;
        meta.insert("kind".into(), "state_encoder".into());
        meta.insert("architecture".into(), card.architecture.name().into());
        meta.insert("obs_dim".into(), card.obs_dim.to_string());
        meta.insert("feature_dim".into(), card.feature_dim.to_string());
        meta.insert("objective".into(), card.objective.clone());
        out.push(vector("state_mean", &card.state_mean));
        out.push(vector("state_std", &card.state_std));
        for (i, l) in enc.net.layers.iter().enumerate() {
            out.extend(linear_tensors(&format!("net.{i}"), &dense_layer(l)));
        }
    } else if run.join("state_policy.json").is_file() {
        let path = run.join("state_policy.json");
        let policy: crate::train::state::StatePolicyFile = crate::config::load_json(&path)?;
        meta.insert("kind".into(), "state_policy".into());
        meta.insert("action_dim".into(), policy.mlp.action_dim.to_string());
        meta.insert("state_dim".into(), policy.mlp.state_dim.to_string());
        meta.insert("env".into(), policy.mlp.task.clone());
        out.push(vector("state_mean", &policy.state_mean));
        out.push(vector("state_std", &policy.state_std));
        for (i, l) in policy.mlp.layers.iter().enumerate() {
            out.extend(linear_tensors(&format!("layers.{i}"), l));
        }
    } else if run
        .join(crate::objective::card::ENCODER_CONFIG_FILE)
        .is_file()
    {
        let (enc, card) = crate::objective::card::load_encoder(run, &device)?;
        if card.layout != crate::model::Layout::Paper {
            bail!(
                "{}: pretrained in the release layout (its 256-d head is untrained); export a \
                 paper-layout encoder",
                run.display()
            );
        }
        meta.insert("kind".into(), "pixel_encoder".into());
        let c = card.config;
        for (k, v) in [
            ("image_size", c.image_size),
            ("in_channels", c.in_channels),
            ("conv_channels", c.conv_channels),
            ("feature_dim", c.feature_dim),
        ] {
            meta.insert(k.into(), v.to_string());
        }
        meta.insert("layer_norm_eps".into(), "1e-5".into());
        meta.insert("objective".into(), card.objective.name().into());
        for (i, conv) in enc.convs.iter().enumerate() {
            let w = conv.weight.val();
            out.push(Named {
                name: format!("convs.{i}.weight"),
                shape: w.dims().to_vec(),
                values: values(w),
            });
            let b = conv.bias.as_ref().context("a conv without bias")?.val();
            out.push(Named {
                name: format!("convs.{i}.bias"),
                shape: b.dims().to_vec(),
                values: values(b),
            });
        }
        out.extend(linear_tensors("trunk", &dense_layer(&enc.trunk)));
        out.push(Named {
            name: "norm.weight".into(),
            shape: vec![c.feature_dim],
            values: values(enc.norm.gamma.val()),
        });
        let beta = enc.norm.beta.as_ref().context("a LayerNorm without bias")?;
        out.push(Named {
            name: "norm.bias".into(),
            shape: vec![c.feature_dim],
            values: values(beta.val()),
        });
    } else {
        bail!(
            "{}: nothing to export (a `vbpr pretrain` run, a `vbpr pretrain --obs state` run or a \
             `vbpr train --obs state` run)",
            run.display()
        );
    }
    Ok((out, meta))
}

/// Export `run` to `out`; returns the kind written.
pub fn export(run: &Path, out: &Path) -> Result<String> {
    let (tensors, meta) = run_tensors(run)?;
    write_safetensors(out, &tensors, &meta)
        .with_context(|| format!("{}: cannot write", out.display()))?;
    Ok(meta["kind"].clone())
}
