//! 64px V-D4RL episodes: one `.npz` (a zip of `.npy` arrays) per episode, as Offline DV2 writes
//! them: `image` (T, H, W, 3) uint8, `action` (T, A), `reward`, `discount`, `is_first`,
//! `is_last`, `is_terminal`. Extra keys (e.g. proprioceptive state) are ignored.

use super::shard::{check_finite, guarded, split_episodes, Segments, ShardRows, FIRST, LAST, MID};
use anyhow::{anyhow, bail, Result};
use std::io::Read;
use std::path::Path;

pub const KEYS: [&str; 7] = [
    "image",
    "action",
    "reward",
    "discount",
    "is_first",
    "is_last",
    "is_terminal",
];

/// A decoded `.npy` array.
#[derive(Debug)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub descr: String,
    pub data: Vec<u8>,
}

impl NpyArray {
    fn elem_size(&self) -> usize {
        self.descr[2..].parse().unwrap_or(0)
    }

    /// Values as f32, for float, integer and bool arrays.
    pub fn to_f32(&self, path: &Path, key: &str) -> Result<Vec<f32>> {
        let d = &self.data;
        let out: Vec<f32> = match &self.descr[1..] {
            "f4" => d
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            "f8" => d
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32)
                .collect(),
            "i8" => d
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f32)
                .collect(),
            "i4" => d
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f32)
                .collect(),
            "u1" | "b1" | "i1" => d.iter().map(|&b| b as f32).collect(),
            other => bail!(
                "{}: '{key}' has unsupported dtype '{other}'",
                path.display()
            ),
        };
        Ok(out)
    }
}

/// Parse an `.npy` header: (dtype descr, shape, offset of the data).
fn parse_header(path: &Path, key: &str, bytes: &[u8]) -> Result<(String, Vec<usize>, usize)> {
    let bad = |why: &str| {
        anyhow!(
            "{}: '{key}.npy' is not a valid .npy array ({why})",
            path.display()
        )
    };
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("bad magic"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
            12,
        ),
        _ => return Err(bad("unknown version")),
    };
    let header = bytes
        .get(start..start + header_len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated header"))?;
    let field = |name: &str| -> Option<&str> {
        let at = header.find(&format!("'{name}'"))? + name.len() + 2;
        Some(header[at..].trim_start().strip_prefix(':')?.trim_start())
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\''))
        .and_then(|r| r.split('\'').next())
        .ok_or_else(|| bad("no descr"))?
        .to_string();
    if descr.len() < 3 || descr.starts_with('>') {
        return Err(bad(&format!("unsupported dtype '{descr}'")));
    }
    if field("fortran_order").is_some_and(|r| r.starts_with("True")) {
        return Err(bad("Fortran order is not supported"));
    }
    let shape = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or_else(|| bad("no shape"))?
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| bad("bad shape")))
        .collect::<Result<Vec<_>>>()?;
    Ok((descr, shape, start + header_len))
}

/// Parse an `.npy` file's bytes (format versions 1-3, little-endian, C order).
pub fn parse_npy(path: &Path, key: &str, mut bytes: Vec<u8>) -> Result<NpyArray> {
    let (descr, shape, data_start) = parse_header(path, key, &bytes)?;
    let array = NpyArray {
        shape,
        descr,
        data: Vec::new(),
    };
    let expected = array.shape.iter().product::<usize>() * array.elem_size();
    let got = bytes.len() - data_start;
    if got != expected {
        bail!(
            "{}: '{key}.npy' has {got} data bytes for shape {:?}, expected {expected} (truncated?)",
            path.display(),
            array.shape
        );
    }
    bytes.drain(..data_start);
    Ok(NpyArray {
        data: bytes,
        ..array
    })
}

fn read_member(
    path: &Path,
    archive: &mut zip::ZipArchive<std::fs::File>,
    key: &str,
) -> Result<NpyArray> {
    let mut entry = archive.by_name(&format!("{key}.npy")).map_err(|_| {
        anyhow!(
            "{}: missing array '{key}' (a V-D4RL 64px episode has {})",
            path.display(),
            KEYS.join(", ")
        )
    })?;
    let mut bytes = Vec::with_capacity(entry.size() as usize);
    entry.read_to_end(&mut bytes).map_err(|e| {
        anyhow!(
            "{}: cannot decompress '{key}.npy': corrupt or truncated ({e})",
            path.display()
        )
    })?;
    parse_npy(path, key, bytes)
}

fn open(path: &Path) -> Result<zip::ZipArchive<std::fs::File>> {
    let file =
        std::fs::File::open(path).map_err(|e| anyhow!("{}: cannot open ({e})", path.display()))?;
    zip::ZipArchive::new(file).map_err(|e| {
        anyhow!(
            "{}: not a readable .npz (zip) file, corrupt or truncated ({e})",
            path.display()
        )
    })
}

fn column(
    path: &Path,
    archive: &mut zip::ZipArchive<std::fs::File>,
    key: &str,
    rows: usize,
) -> Result<Vec<f32>> {
    let a = read_member(path, archive, key)?;
    if !(a.shape == [rows] || a.shape == [rows, 1]) {
        bail!(
            "{}: '{key}' has shape {:?}; expected ({rows},) to match 'image'",
            path.display(),
            a.shape
        );
    }
    a.to_f32(path, key)
}

/// Everything but the frames, validated.
pub fn inspect(path: &Path) -> Result<ShardRows> {
    guarded(path, "reading the npz episode", || {
        let mut archive = open(path)?;
        let image = {
            let mut entry = archive.by_name("image.npy").map_err(|_| {
                anyhow!(
                    "{}: missing array 'image' (a V-D4RL 64px episode has {})",
                    path.display(),
                    KEYS.join(", ")
                )
            })?;
            // Only the header is needed here; the frames are decoded in `read_frames`.
            let mut head = vec![0u8; 512];
            let n = read_up_to(&mut entry, &mut head)
                .map_err(|e| anyhow!("{}: cannot decompress 'image.npy' ({e})", path.display()))?;
            head.truncate(n);
            parse_header(path, "image", &head)?
        };
        let (descr, shape, _) = image;
        if descr != "|u1" && descr != "<u1" {
            bail!(
                "{}: 'image' has dtype '{descr}'; expected uint8",
                path.display()
            );
        }
        let [rows, h, w, c] = shape[..] else {
            bail!(
                "{}: 'image' has shape {shape:?}; expected (T, H, W, 3)",
                path.display()
            );
        };
        if c != 3 || h != w || h < 16 {
            bail!(
                "{}: 'image' has shape {shape:?}; expected (T, H, H, 3) RGB with H >= 16",
                path.display()
            );
        }
        let action = read_member(path, &mut archive, "action")?;
        let [act_rows, action_dim] = action.shape[..] else {
            bail!(
                "{}: 'action' has shape {:?}; expected (T, A)",
                path.display(),
                action.shape
            );
        };
        if act_rows != rows || action_dim == 0 {
            bail!(
                "{}: 'action' has shape {:?} but 'image' has {rows} rows",
                path.display(),
                action.shape
            );
        }
        if !action.descr.ends_with("f4") && !action.descr.ends_with("f8") {
            bail!(
                "{}: 'action' has dtype '{}'; expected float32",
                path.display(),
                action.descr
            );
        }
        let actions = action.to_f32(path, "action")?;
        check_finite(path, "action", &actions, action_dim)?;
        let rewards = column(path, &mut archive, "reward", rows)?;
        check_finite(path, "reward", &rewards, 1)?;
        let discounts = column(path, &mut archive, "discount", rows)?;
        check_finite(path, "discount", &discounts, 1)?;
        let is_first = column(path, &mut archive, "is_first", rows)?;
        let is_last = column(path, &mut archive, "is_last", rows)?;
        // is_terminal must be present (the format has it) even though DMC never terminates.
        column(path, &mut archive, "is_terminal", rows)?;
        let step_types: Vec<u8> = (0..rows)
            .map(|t| {
                if is_first[t] != 0.0 {
                    FIRST
                } else if is_last[t] != 0.0 {
                    LAST
                } else {
                    MID
                }
            })
            .collect();
        let segments = Segments {
            episodes: split_episodes(path, &step_types)?,
            ..Segments::default()
        };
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
    })
}

fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

/// Decode the frames of an inspected episode into `out`, converting HWC to channel-first.
pub fn read_frames(rows: &ShardRows, out: &mut [u8]) -> Result<()> {
    let path = rows.path.as_path();
    guarded(path, "decoding 'image'", || {
        let mut archive = open(path)?;
        let image = read_member(path, &mut archive, "image")?;
        let [t, h, w, c] = image.shape[..] else {
            bail!("{}: 'image' changed shape while reading", path.display());
        };
        if t * h * w * c != out.len() {
            bail!(
                "{}: 'image' decoded to {} bytes, expected {}",
                path.display(),
                t * h * w * c,
                out.len()
            );
        }
        for (frame, dst) in image
            .data
            .chunks_exact(h * w * c)
            .zip(out.chunks_exact_mut(h * w * c))
        {
            for (p, px) in frame.chunks_exact(c).enumerate() {
                for ch in 0..c {
                    dst[ch * h * w + p] = px[ch];
                }
            }
        }
        Ok(())
    })
}
