//! 84px V-D4RL shards: HDF5 files of concatenated 501-row episodes, read with `hdf5-pure`
//! (pure Rust: no libhdf5 to install, and it reads h5py's gzip-chunked files).

use super::shard::{check_finite, guarded, split_rows, step_types_from_f64, ShardRows};
use anyhow::{anyhow, bail, Result};
use hdf5_pure::{DType, Dataset, File};
use std::path::Path;

pub const KEYS: [&str; 5] = ["observation", "action", "reward", "discount", "step_type"];

fn open(path: &Path) -> Result<File> {
    File::open(path).map_err(|e| {
        anyhow!(
            "{}: not a readable HDF5 file, corrupt or truncated ({e})",
            path.display()
        )
    })
}

fn dataset(path: &Path, file: &File, names: &[String], key: &str) -> Result<Dataset> {
    if !names.iter().any(|n| n == key) {
        bail!(
            "{}: missing dataset '{key}' (found: {}; a V-D4RL 84px shard has {})",
            path.display(),
            names.join(", "),
            KEYS.join(", ")
        );
    }
    file.dataset(key)
        .map_err(|e| anyhow!("{}: cannot open dataset '{key}' ({e})", path.display()))
}

fn shape(path: &Path, ds: &Dataset, key: &str) -> Result<Vec<usize>> {
    let shape = ds
        .shape()
        .map_err(|e| anyhow!("{}: cannot read the shape of '{key}' ({e})", path.display()))?;
    Ok(shape.into_iter().map(|d| d as usize).collect())
}

fn is_float(dtype: &DType) -> bool {
    matches!(dtype, DType::F32 | DType::F64)
}

fn is_number(dtype: &DType) -> bool {
    matches!(
        dtype,
        DType::F32
            | DType::F64
            | DType::I8
            | DType::I16
            | DType::I32
            | DType::I64
            | DType::U8
            | DType::U16
            | DType::U32
            | DType::U64
    )
}

fn dtype(path: &Path, ds: &Dataset, key: &str) -> Result<DType> {
    ds.dtype()
        .map_err(|e| anyhow!("{}: cannot read the dtype of '{key}' ({e})", path.display()))
}

fn read_f64(path: &Path, ds: &Dataset, key: &str) -> Result<Vec<f64>> {
    ds.read::<f64>().map_err(|e| {
        anyhow!(
            "{}: cannot read '{key}': corrupt or truncated ({e})",
            path.display()
        )
    })
}

/// A per-row vector (`reward`, `discount`): float, shape (N,) or (N, 1).
fn read_column(
    path: &Path,
    file: &File,
    names: &[String],
    key: &str,
    rows: usize,
) -> Result<Vec<f32>> {
    let ds = dataset(path, file, names, key)?;
    let dt = dtype(path, &ds, key)?;
    if !is_float(&dt) {
        bail!(
            "{}: '{key}' has dtype {dt}; expected float32 or float64",
            path.display()
        );
    }
    let sh = shape(path, &ds, key)?;
    if !(sh == [rows] || sh == [rows, 1]) {
        bail!(
            "{}: '{key}' has shape {sh:?}; expected ({rows},) to match 'observation'",
            path.display()
        );
    }
    let values: Vec<f32> = read_f64(path, &ds, key)?
        .into_iter()
        .map(|v| v as f32)
        .collect();
    check_finite(path, key, &values, 1)?;
    Ok(values)
}

/// Everything but the frames, validated.
pub fn inspect(path: &Path) -> Result<ShardRows> {
    guarded(path, "reading the HDF5 shard", || inspect_unguarded(path))
}

fn inspect_unguarded(path: &Path) -> Result<ShardRows> {
    let file = open(path)?;
    let names = file.root().datasets().map_err(|e| {
        anyhow!(
            "{}: cannot list datasets, corrupt or truncated ({e})",
            path.display()
        )
    })?;

    let obs = dataset(path, &file, &names, "observation")?;
    let obs_dtype = dtype(path, &obs, "observation")?;
    if obs_dtype != DType::U8 {
        bail!(
            "{}: 'observation' has dtype {obs_dtype}; expected uint8",
            path.display()
        );
    }
    let obs_shape = shape(path, &obs, "observation")?;
    let [rows, c, h, w] = obs_shape[..] else {
        bail!(
            "{}: 'observation' has shape {obs_shape:?}; expected (N, 3, H, W)",
            path.display()
        );
    };
    if c != 3 || h != w || h < 16 {
        bail!(
            "{}: 'observation' has shape {obs_shape:?}; expected (N, 3, H, H) channel-first RGB with H >= 16",
            path.display()
        );
    }

    let act = dataset(path, &file, &names, "action")?;
    let act_dtype = dtype(path, &act, "action")?;
    if !is_float(&act_dtype) {
        bail!(
            "{}: 'action' has dtype {act_dtype}; expected float32",
            path.display()
        );
    }
    let act_shape = shape(path, &act, "action")?;
    let [act_rows, action_dim] = act_shape[..] else {
        bail!(
            "{}: 'action' has shape {act_shape:?}; expected (N, A)",
            path.display()
        );
    };
    if act_rows != rows || action_dim == 0 {
        bail!(
            "{}: 'action' has shape {act_shape:?} but 'observation' has {rows} rows",
            path.display()
        );
    }
    let actions: Vec<f32> = read_f64(path, &act, "action")?
        .into_iter()
        .map(|v| v as f32)
        .collect();
    check_finite(path, "action", &actions, action_dim)?;

    let rewards = read_column(path, &file, &names, "reward", rows)?;
    let discounts = read_column(path, &file, &names, "discount", rows)?;

    let st = dataset(path, &file, &names, "step_type")?;
    let st_dtype = dtype(path, &st, "step_type")?;
    if !is_number(&st_dtype) {
        bail!(
            "{}: 'step_type' has dtype {st_dtype}; expected an integer or float64",
            path.display()
        );
    }
    let st_shape = shape(path, &st, "step_type")?;
    if !(st_shape == [rows] || st_shape == [rows, 1]) {
        bail!(
            "{}: 'step_type' has shape {st_shape:?}; expected ({rows},) to match 'observation'",
            path.display()
        );
    }
    let step_types = step_types_from_f64(path, &read_f64(path, &st, "step_type")?)?;
    let segments = split_rows(path, &step_types)?;

    Ok(ShardRows {
        path: path.to_path_buf(),
        rows,
        frame_shape: [3, h, w],
        action_dim,
        actions,
        rewards,
        discounts,
        segments,
    })
}

/// Decode the frames of an inspected shard into `out` (rows × 3 × H × W bytes).
pub fn read_frames(rows: &ShardRows, out: &mut [u8]) -> Result<()> {
    let path = rows.path.as_path();
    guarded(path, "decoding 'observation'", || {
        let file = open(path)?;
        let ds = file
            .dataset("observation")
            .map_err(|e| anyhow!("{}: cannot open 'observation' ({e})", path.display()))?;
        let frames = ds.read::<u8>().map_err(|e| {
            anyhow!(
                "{}: cannot read 'observation': corrupt or truncated ({e})",
                path.display()
            )
        })?;
        if frames.len() != out.len() {
            bail!(
                "{}: 'observation' decoded to {} bytes, expected {}",
                path.display(),
                frames.len(),
                out.len()
            );
        }
        out.copy_from_slice(&frames);
        Ok(())
    })
}
