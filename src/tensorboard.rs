//! TensorBoard event files beside every JSONL results file, so that `tensorboard --logdir runs`
//! shows vbpr's runs as it shows V-D4RL's and the BPR authors' (`SummaryWriter`).
//!
//! An event file is TFRecord framing (length, masked CRC-32C of the length, the record, masked
//! CRC-32C of the record) around `tensorflow.Event` protobufs: a first event naming the file
//! version, then one event per JSONL line holding a `Summary` with one `simple_value` per numeric
//! key. The messages are prost's, the CRC crc32c's; the format is TensorFlow's
//! `core/util/event.proto` and `record_writer`.
//!
//! The event file mirrors its JSONL file exactly: it is written anew from the JSONL's lines
//! whenever the JSONL is opened (a resumed run's JSONL drops the lines past its checkpoint, and
//! so then does its event file), then a line at a time. Tags are the JSONL keys (`critic_loss`);
//! in files other than `metrics.jsonl` they carry the file's name (`eval/normalized_score`), and
//! a line's `distraction` label goes in too (`eval/train:easy/return`). The step is the line's
//! `update`, `step` or `iteration`; lines without one, and values that are not numbers, are left
//! out. `--no-tensorboard` (`$VBPR_NO_TENSORBOARD=1`, which a sweep's runs inherit) writes none.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The protobuf messages of `tensorflow/core/util/event.proto` and `summary.proto` that a
/// scalar needs (field numbers as there).
mod proto {
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Event {
        #[prost(double, tag = "1")]
        pub wall_time: f64,
        #[prost(int64, tag = "2")]
        pub step: i64,
        #[prost(oneof = "What", tags = "3, 5")]
        pub what: Option<What>,
    }

    #[derive(Clone, PartialEq, prost::Oneof)]
    pub enum What {
        #[prost(string, tag = "3")]
        FileVersion(String),
        #[prost(message, tag = "5")]
        Summary(Summary),
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Summary {
        #[prost(message, repeated, tag = "1")]
        pub value: Vec<Value>,
    }

    /// `simple_value` sits in `Summary.Value`'s `value` oneof: as a oneof member it is written
    /// even when 0.0 (a plain proto3 float would be left out, and TensorBoard would then see a
    /// tag with no value).
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Value {
        #[prost(string, tag = "1")]
        pub tag: String,
        #[prost(oneof = "Kind", tags = "2")]
        pub value: Option<Kind>,
    }

    #[derive(Clone, PartialEq, prost::Oneof)]
    pub enum Kind {
        #[prost(float, tag = "2")]
        SimpleValue(f32),
    }
}

/// Whether runs write event files (`--no-tensorboard` sets `$VBPR_NO_TENSORBOARD=1`).
pub fn enabled() -> bool {
    std::env::var("VBPR_NO_TENSORBOARD").map_or(true, |v| v.is_empty() || v == "0")
}

/// The JSONL keys that hold a line's step, in the order they are looked for.
pub const STEP_KEYS: [&str; 3] = ["update", "step", "iteration"];

/// The tag of `key` in a line of the JSONL file `stem` (`metrics`, `eval`, …).
pub fn tag(stem: &str, line: &serde_json::Value, key: &str) -> String {
    let mut parts: Vec<&str> = Vec::new();
    if stem != "metrics" {
        parts.push(stem);
    }
    if let Some(d) = line.get("distraction").and_then(|d| d.as_str()) {
        parts.push(d);
    }
    parts.push(key);
    parts.join("/")
}

/// A line's step and its (tag, value) scalars.
pub fn scalars(stem: &str, line: &serde_json::Value) -> Option<(i64, Vec<(String, f32)>)> {
    let obj = line.as_object()?;
    let (step_key, step) = STEP_KEYS
        .iter()
        .find_map(|k| obj.get(*k).and_then(|v| v.as_i64()).map(|s| (*k, s)))?;
    let values = obj
        .iter()
        .filter(|(k, _)| *k != step_key)
        .filter_map(|(k, v)| v.as_f64().map(|x| (tag(stem, line, k), x as f32)))
        .collect();
    Some((step, values))
}

/// Whether a line gives the event file anything (a step and at least one number).
pub fn has_scalars(stem: &str, line: &serde_json::Value) -> bool {
    scalars(stem, line).is_some_and(|(_, v)| !v.is_empty())
}

fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord: length, its masked CRC, the data, its masked CRC.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

fn wall_time() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The event file that mirrors one JSONL file.
pub struct EventFile {
    path: PathBuf,
    file: std::fs::File,
    stem: String,
}

impl EventFile {
    /// The event files of `jsonl` are named `events.out.tfevents.<time>.<host>.vbpr-<stem>`.
    fn suffix(jsonl: &Path) -> (String, String) {
        let stem = jsonl
            .file_stem()
            .map_or("results".into(), |s| s.to_string_lossy().into_owned());
        (format!(".vbpr-{stem}"), stem)
    }

    /// Start the event file of `jsonl` afresh (removing the one written before) from the lines
    /// it holds now; `host` goes in the file's name, as TensorBoard's writers put it.
    pub fn mirror(jsonl: &Path, lines: &[serde_json::Value], host: &str) -> Result<EventFile> {
        let dir = jsonl.parent().unwrap_or(Path::new("."));
        let (suffix, stem) = Self::suffix(jsonl);
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with("events.out.tfevents.") && name.ends_with(&suffix) {
                    std::fs::remove_file(e.path()).ok();
                }
            }
        }
        let name = format!(
            "events.out.tfevents.{}.{}{suffix}",
            wall_time() as u64,
            host
        );
        let path = dir.join(name);
        let file = std::fs::File::create(&path)
            .with_context(|| format!("{}: cannot create", path.display()))?;
        let mut out = EventFile { path, file, stem };
        out.event(&proto::Event {
            wall_time: wall_time(),
            step: 0,
            what: Some(proto::What::FileVersion("brain.Event:2".into())),
        })?;
        for line in lines {
            out.line(line)?;
        }
        Ok(out)
    }

    fn event(&mut self, event: &proto::Event) -> Result<()> {
        let bytes = prost::Message::encode_to_vec(event);
        self.file
            .write_all(&record(&bytes))
            .and_then(|_| self.file.flush())
            .with_context(|| format!("{}: cannot write", self.path.display()))
    }

    /// One JSONL line's scalars as one event (nothing for a line without a step or numbers).
    pub fn line(&mut self, line: &serde_json::Value) -> Result<()> {
        let Some((step, values)) = scalars(&self.stem, line) else {
            return Ok(());
        };
        if values.is_empty() {
            return Ok(());
        }
        let summary = proto::Summary {
            value: values
                .into_iter()
                .map(|(tag, v)| proto::Value {
                    tag,
                    value: Some(proto::Kind::SimpleValue(v)),
                })
                .collect(),
        };
        self.event(&proto::Event {
            wall_time: wall_time(),
            step,
            what: Some(proto::What::Summary(summary)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// TFRecord's masked CRC-32C of known bytes (CRC-32C of "123456789" is 0xE3069283, the
    /// Castagnoli check value), and a record's framing.
    #[test]
    fn records_are_framed_with_masked_crc32c() {
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        let masked = 0xE306_9283u32.rotate_right(15).wrapping_add(0xa282_ead8);
        assert_eq!(masked_crc(b"123456789"), masked);
        let r = record(b"abc");
        assert_eq!(&r[..8], &3u64.to_le_bytes());
        assert_eq!(&r[12..15], b"abc");
        assert_eq!(r.len(), 8 + 4 + 3 + 4);
    }

    #[test]
    fn tags_are_the_jsonl_keys_with_file_and_distraction() {
        let line = serde_json::json!({"update": 10, "distraction": "train:easy", "return": 5.5,
            "episode": 2, "policy": "run"});
        let (step, values) = scalars("eval", &line).unwrap();
        assert_eq!(step, 10);
        let tags: Vec<&str> = values.iter().map(|(t, _)| t.as_str()).collect();
        assert_eq!(tags, ["eval/train:easy/episode", "eval/train:easy/return"]);
        let (_, values) = scalars("metrics", &serde_json::json!({"step": 3, "loss": 0.5})).unwrap();
        assert_eq!(values, [("loss".to_string(), 0.5f32)]);
        assert!(scalars("metrics", &serde_json::json!({"loss": 1.0})).is_none());
    }
}
