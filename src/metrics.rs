//! Results files: JSONL metrics a script can parse, written line by line and flushed, and
//! atomic whole-file writes for everything a resumed run must trust.

use anyhow::{Context, Result};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Write `bytes` to `path` through a temporary file in the same directory and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    // A temporary name of this process and call's own: two processes (or threads) writing the
    // same file each rename a whole file into place, never one interleaved with the other's.
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = path.with_extension(format!(
        "{}.{}-{call}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or(""),
        std::process::id()
    ));
    {
        let mut f = std::fs::File::create(&tmp)
            .with_context(|| format!("{}: cannot create", tmp.display()))?;
        f.write_all(bytes)
            .with_context(|| format!("{}: cannot write", tmp.display()))?;
        f.sync_all().ok();
    }
    std::fs::rename(&tmp, path)
        .inspect_err(|_| {
            std::fs::remove_file(&tmp).ok();
        })
        .with_context(|| format!("{}: cannot move into place", path.display()))
}

/// This machine's host name (what a run record, a sweep's status and event file names say).
pub fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most `buf.len()` bytes into a buffer this function owns.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return "unknown".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

/// An append-only JSONL file, mirrored line for line into a TensorBoard event file beside it
/// (`crate::tensorboard`) unless `--no-tensorboard`.
pub struct JsonlWriter {
    path: PathBuf,
    /// The file's name without `.jsonl` (what the event file's tags are prefixed with).
    stem: String,
    file: std::fs::File,
    /// None until a line with a step and a number is written (or without TensorBoard).
    events: Option<crate::tensorboard::EventFile>,
}

impl JsonlWriter {
    /// Open for appending; with `keep_until = Some(step)`, first drop lines whose `"step"` is
    /// beyond `step` (what a resumed run will write again).
    pub fn open(path: &Path, keep_until: Option<(&str, u64)>) -> Result<Self> {
        // The file's lines, read once: for the cut to `keep_until` and for the event file.
        let needed = keep_until.is_some() || crate::tensorboard::enabled();
        let text = match std::fs::read_to_string(path) {
            _ if !needed => String::new(),
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
        };
        // A line that does not parse (one cut by a crash) is dropped by a cut and left out of
        // the event file.
        let mut lines: Vec<(&str, Option<serde_json::Value>)> = text
            .lines()
            .map(|l| (l, serde_json::from_str(l).ok()))
            .collect();
        if let Some((key, last)) = keep_until {
            if path.exists() {
                lines.retain(|(_, v)| {
                    v.as_ref()
                        .and_then(|v| v.get(key).and_then(|s| s.as_u64()))
                        .is_some_and(|s| s <= last)
                });
                let mut kept = lines.iter().map(|(l, _)| *l).collect::<Vec<_>>().join("\n");
                if !kept.is_empty() {
                    kept.push('\n');
                }
                write_atomic(path, kept.as_bytes())?;
            }
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("{}: cannot open for appending", path.display()))?;
        let stem = path
            .file_stem()
            .map_or(String::new(), |s| s.to_string_lossy().into_owned());
        // The event file starts again from the lines kept.
        let mut events = None;
        if crate::tensorboard::enabled() {
            let values: Vec<serde_json::Value> = lines.into_iter().filter_map(|(_, v)| v).collect();
            if values
                .iter()
                .any(|l| crate::tensorboard::has_scalars(&stem, l))
            {
                events = Some(crate::tensorboard::EventFile::mirror(
                    path,
                    &values,
                    &host_name(),
                )?);
            }
        }
        Ok(JsonlWriter {
            path: path.to_path_buf(),
            stem,
            file,
            events,
        })
    }

    pub fn write<T: Serialize>(&mut self, record: &T) -> Result<()> {
        let value = serde_json::to_value(record)?;
        let mut line = serde_json::to_string(&value)?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.flush())
            .with_context(|| format!("{}: cannot write", self.path.display()))?;
        if !crate::tensorboard::enabled() {
            return Ok(());
        }
        if self.events.is_none() {
            if !crate::tensorboard::has_scalars(&self.stem, &value) {
                return Ok(());
            }
            self.events = Some(crate::tensorboard::EventFile::mirror(
                &self.path,
                &[],
                &host_name(),
            )?);
        }
        self.events.as_mut().expect("just made").line(&value)
    }
}

/// Read a JSONL file into values (blank lines skipped).
pub fn read_jsonl(path: &Path) -> Result<Vec<serde_json::Value>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{}: line {} is not JSON", path.display(), i + 1))
        })
        .collect()
}
