//! What vbpr fetched: a small record beside each file it downloads
//! (`.<name>.vbpr-fetched.json`: the URL, the size and checksum the host listed, and the file's
//! size and modification time once in place). With it a file already on disk is one of:
//!
//! - the copy vbpr fetched, and the host still lists it so: complete;
//! - the copy vbpr fetched, but the host now lists another size or checksum: the upstream
//!   file changed, so it is fetched again (into `.part`, replacing the old copy only once the
//!   new one is complete and checked);
//! - changed on disk since the fetch, or never fetched by vbpr: never overwritten — except a
//!   D4RL file shorter than its host's (D4RL's host gives no checksum and older downloads could
//!   leave a cut file under its final name), which is resumed from where it stops.

use super::{Checksum, FetchOptions, Host, RemoteFile};
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FetchRecord {
    pub url: String,
    /// The size and checksum (`kind:value`) the host listed when it was fetched.
    pub listed_size: Option<u64>,
    pub listed_checksum: Option<String>,
    /// The file as it was left: its length and modification time (ns since the epoch).
    pub size: u64,
    pub modified_ns: u128,
}

/// `<dir>/.<name>.vbpr-fetched.json`: hidden, so no dataset reader takes it for data.
pub fn record_path(dest: &Path) -> PathBuf {
    let name = dest.file_name().unwrap_or_default().to_string_lossy();
    dest.with_file_name(format!(".{name}.vbpr-fetched.json"))
}

fn listed(sum: Option<&Checksum>) -> Option<String> {
    sum.map(|c| format!("{}:{}", c.kind(), c.expected()))
}

fn stamp(path: &Path) -> Result<(u64, u128)> {
    let m = std::fs::metadata(path)?;
    let modified = m
        .modified()?
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    Ok((m.len(), modified))
}

/// Record `file` as fetched, once it is in place under its final name.
pub fn write(file: &RemoteFile) -> Result<()> {
    let (size, modified_ns) = stamp(&file.dest)?;
    let record = FetchRecord {
        url: file.url.clone(),
        listed_size: file.size,
        listed_checksum: listed(file.checksum.as_ref()),
        size,
        modified_ns,
    };
    crate::metrics::write_atomic(
        &record_path(&file.dest),
        serde_json::to_string_pretty(&record)?.as_bytes(),
    )
}

pub fn read(dest: &Path) -> Option<FetchRecord> {
    let text = std::fs::read_to_string(record_path(dest)).ok()?;
    serde_json::from_str(&text).ok()
}

/// What to do with a file already under its final name.
#[derive(Debug, PartialEq)]
pub enum OnDisk {
    Complete,
    /// vbpr's copy of a file the host has changed since: fetch it again (why).
    Changed(String),
    /// A D4RL file cut short: resume it from its length.
    Truncated,
}

/// Judge `file.dest` against the host's listing and what vbpr recorded when it fetched it.
pub fn judge(file: &RemoteFile, opts: &FetchOptions) -> Result<OnDisk> {
    let (have, modified) = stamp(&file.dest)?;
    let record = read(&file.dest);
    let untouched = record
        .as_ref()
        .is_some_and(|r| r.size == have && r.modified_ns == modified);
    if let (Some(r), true) = (&record, untouched) {
        let size_changed = file.size.is_some_and(|s| r.listed_size != Some(s));
        let now = listed(file.checksum.as_ref());
        let sum_changed = now.is_some() && r.listed_checksum.is_some() && now != r.listed_checksum;
        if size_changed || sum_changed {
            let what = if sum_changed {
                format!(
                    "{} → {}",
                    r.listed_checksum.as_deref().unwrap_or("?"),
                    now.as_deref().unwrap_or("?")
                )
            } else {
                format!(
                    "{} → {} bytes",
                    r.listed_size.map_or("?".into(), |s| s.to_string()),
                    file.size.unwrap_or(0)
                )
            };
            return Ok(OnDisk::Changed(format!(
                "{}: the host's copy changed since vbpr fetched it ({what}); fetching it again",
                file.dest.display()
            )));
        }
    }
    if let Some(size) = file.size.filter(|&s| s != have) {
        if file.host == Host::D4rl && have < size && record.is_none() {
            return Ok(OnDisk::Truncated);
        }
        let edited = if record.is_some() && !untouched {
            " (changed on disk since vbpr fetched it)"
        } else {
            ""
        };
        bail!(
            "{}: already there with {have} bytes where the host has {size}{edited}; move it away \
             to fetch it again",
            file.dest.display()
        );
    }
    if let Some(sum) = file.checksum.as_ref().filter(|_| opts.verify_present) {
        if let Some(got) = sum.mismatch(&file.dest)? {
            bail!(
                "{}: its {} is {got} where the host lists {}; move it away to fetch it again",
                file.dest.display(),
                sum.kind(),
                sum.expected()
            );
        }
    }
    Ok(OnDisk::Complete)
}
