//! `vbpr download`: a dataset fetched by the name the other commands take, into the folder they
//! look in. This version knows D4RL's gym MuJoCo v2 files: the URL D4RL's own `infos.py` gives
//! for each (`http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2/<file>`, the base
//! overridable by `$VBPR_D4RL_URL` for mirrors and tests), written under the file name D4RL uses
//! into `--data-dir`, else `$D4RL_DATASET_DIR`, else `~/.d4rl/datasets`.
//!
//! A download a person can trust on a bad connection: bytes go to `<file>.part` and the file
//! takes its final name only once complete and as long as the host said (a half-written file
//! never carries it); a `.part` left by a Ctrl-C or a dropped connection is resumed with an HTTP
//! Range request; a stalled read times out (`$VBPR_DOWNLOAD_TIMEOUT` seconds, default 60) and is
//! retried with backoff (`$VBPR_DOWNLOAD_RETRIES`, default 3); a file already complete is not
//! fetched again. A name that is no D4RL file is a one-line error with the closest names.

use anyhow::{bail, Context, Result};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// D4RL's own host for the gym MuJoCo v2 files (`d4rl/infos.py`, `DATASET_URLS`).
pub const D4RL_BASE_URL: &str = "http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2";

const D4RL_ENVS: [&str; 4] = ["halfcheetah", "hopper", "walker2d", "ant"];
const D4RL_LEVELS: [&str; 6] = [
    "random",
    "medium",
    "expert",
    "medium-replay",
    "medium-expert",
    "full-replay",
];

/// Every D4RL gym MuJoCo v2 name (`halfcheetah-medium-expert-v2`, …).
pub fn d4rl_names() -> Vec<String> {
    D4RL_ENVS
        .iter()
        .flat_map(|e| D4RL_LEVELS.iter().map(move |l| format!("{e}-{l}-v2")))
        .collect()
}

/// One file to fetch: where from, and where to.
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteFile {
    pub url: String,
    pub dest: PathBuf,
}

/// The D4RL host: `$VBPR_D4RL_URL` (a mirror, a test's server) or D4RL's own.
pub fn d4rl_base_url() -> String {
    std::env::var("VBPR_D4RL_URL").unwrap_or_else(|_| D4RL_BASE_URL.to_string())
}

/// The files of dataset `name` on the host at `base`, or a one-line error naming the closest
/// known names.
pub fn plan(name: &str, data_dir: Option<&Path>, base: &str) -> Result<Vec<RemoteFile>> {
    let names = d4rl_names();
    if !names.iter().any(|n| n == name) {
        let mut close: Vec<(usize, &String)> =
            names.iter().map(|n| (edit_distance(n, name), n)).collect();
        close.sort();
        let near: Vec<&str> = close.iter().take(3).map(|(_, n)| n.as_str()).collect();
        let kind = if name.contains('/') {
            " (a Minari id: not downloadable by this version; see datasets.md)"
        } else if !name.contains('-') {
            " (a V-D4RL name: not downloadable by this version; see datasets.md)"
        } else {
            ""
        };
        bail!(
            "no D4RL dataset named '{name}'{kind}; closest: {} (`vbpr download --list`)",
            near.join(", ")
        );
    }
    let file = super::state::d4rl_file_name(name);
    let dir = match data_dir {
        Some(d) => d.to_path_buf(),
        None => d4rl_dataset_dir(),
    };
    Ok(vec![RemoteFile {
        url: format!("{}/{file}", base.trim_end_matches('/')),
        dest: dir.join(file),
    }])
}

/// Where D4RL's own tools keep their files: `$D4RL_DATASET_DIR`, else `~/.d4rl/datasets`.
pub fn d4rl_dataset_dir() -> PathBuf {
    match std::env::var_os("D4RL_DATASET_DIR").filter(|v| !v.is_empty()) {
        Some(d) => PathBuf::from(d),
        None => std::env::var_os("HOME")
            .map(PathBuf::from)
            .unwrap_or_default()
            .join(".d4rl/datasets"),
    }
}

/// What a download did with each file.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Already complete on disk: not fetched again.
    Present,
    /// Fetched; `resumed_from` bytes were already in the `.part` file.
    Fetched { bytes: u64, resumed_from: u64 },
}

/// How long a read may stall and how often a failed transfer is retried.
#[derive(Clone, Copy, Debug)]
pub struct FetchOptions {
    pub timeout: Duration,
    pub retries: u32,
    pub quiet: bool,
}

impl FetchOptions {
    /// From `$VBPR_DOWNLOAD_TIMEOUT` (seconds, default 60) and `$VBPR_DOWNLOAD_RETRIES` (3).
    pub fn from_env(quiet: bool) -> Result<Self> {
        let read = |key: &str, default: u64| -> Result<u64> {
            match std::env::var(key) {
                Ok(v) => v
                    .parse()
                    .with_context(|| format!("${key}={v}: not a whole number")),
                Err(_) => Ok(default),
            }
        };
        Ok(FetchOptions {
            timeout: Duration::from_secs(read("VBPR_DOWNLOAD_TIMEOUT", 60)?.max(1)),
            retries: read("VBPR_DOWNLOAD_RETRIES", 3)? as u32,
            quiet,
        })
    }
}

/// Fetch `file` unless it is complete already, retrying a failed transfer with backoff (1 s,
/// 2 s, 4 s, …); every attempt resumes what the last one wrote.
pub fn fetch(file: &RemoteFile, opts: &FetchOptions) -> Result<Outcome> {
    if file.dest.is_file() {
        return Ok(Outcome::Present);
    }
    if let Some(dir) = file.dest.parent() {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the folder", dir.display()))?;
    }
    let agent = ureq::AgentBuilder::new()
        .timeout_connect(opts.timeout)
        .timeout_read(opts.timeout)
        .build();
    let part = part_path(&file.dest);
    let started_with = std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0);
    let mut attempt = 0;
    loop {
        match transfer(&agent, file, &part, opts) {
            Ok(bytes) => {
                std::fs::rename(&part, &file.dest).with_context(|| {
                    format!(
                        "{}: cannot move the finished download into place",
                        part.display()
                    )
                })?;
                return Ok(Outcome::Fetched {
                    bytes,
                    resumed_from: started_with,
                });
            }
            Err(Failure::Final(e)) => return Err(e),
            Err(Failure::Retry(e)) if attempt >= opts.retries => {
                return Err(e.context(format!(
                    "{}: gave up after {} attempts (what arrived stays in {}; run the same \
                     command again to resume)",
                    file.url,
                    attempt + 1,
                    part.display()
                )))
            }
            Err(Failure::Retry(e)) => {
                if !opts.quiet {
                    eprintln!("warning: {}: {e:#}; retrying", file.url);
                }
                std::thread::sleep(Duration::from_secs(1 << attempt.min(5)));
                attempt += 1;
            }
        }
    }
}

/// `<dest>.part`.
fn part_path(dest: &Path) -> PathBuf {
    let mut name = dest.file_name().unwrap_or_default().to_os_string();
    name.push(".part");
    dest.with_file_name(name)
}

enum Failure {
    /// The host said no (a missing file): retrying would not help.
    Final(anyhow::Error),
    /// A dropped connection, a timeout, a server error: try again from where it stopped.
    Retry(anyhow::Error),
}

/// One attempt: ask for the bytes after what `part` holds, append them, and check that the
/// file is as long as the host said. Returns the file's full size.
fn transfer(
    agent: &ureq::Agent,
    file: &RemoteFile,
    part: &Path,
    opts: &FetchOptions,
) -> std::result::Result<u64, Failure> {
    let have = std::fs::metadata(part).map(|m| m.len()).unwrap_or(0);
    let mut request = agent.get(&file.url);
    if have > 0 {
        request = request.set("Range", &format!("bytes={have}-"));
    }
    let response = match request.call() {
        Ok(r) => r,
        Err(ureq::Error::Status(404, _)) => {
            return Err(Failure::Final(anyhow::anyhow!(
                "{}: the host has no such file (HTTP 404)",
                file.url
            )))
        }
        Err(ureq::Error::Status(416, _)) if have > 0 => {
            // Nothing after what we have: the part file is the whole file.
            return Ok(have);
        }
        Err(ureq::Error::Status(code, _)) if code < 500 => {
            return Err(Failure::Final(anyhow::anyhow!(
                "{}: the host refused the download (HTTP {code})",
                file.url
            )))
        }
        Err(e) => {
            return Err(Failure::Retry(anyhow::anyhow!(
                "{}: {}",
                file.url,
                one_line(&e.to_string())
            )))
        }
    };
    // 206: the rest after `have`; 200: the whole file (a host without Range support).
    let (offset, append) = if response.status() == 206 && have > 0 {
        (have, true)
    } else {
        (0, false)
    };
    let rest: Option<u64> = response
        .header("Content-Length")
        .and_then(|v| v.parse().ok());
    let total = rest.map(|r| r + offset);
    let mut out = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(part)
        .map_err(|e| Failure::Final(anyhow::anyhow!("{}: cannot write ({e})", part.display())))?;
    let bar = (!opts.quiet).then(|| {
        let b = bytes_bar(total.unwrap_or(0));
        b.set_message(
            file.dest
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default(),
        );
        b.set_position(offset);
        b
    });
    let mut reader = response.into_reader();
    let mut buf = vec![0u8; 1 << 20];
    let mut written = offset;
    loop {
        let n = match reader.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) => {
                out.flush().ok();
                return Err(Failure::Retry(anyhow::anyhow!(
                    "{}: the transfer stopped at byte {written} ({})",
                    file.url,
                    one_line(&e.to_string())
                )));
            }
        };
        out.write_all(&buf[..n]).map_err(|e| {
            Failure::Final(anyhow::anyhow!("{}: cannot write ({e})", part.display()))
        })?;
        written += n as u64;
        if let Some(b) = &bar {
            b.set_position(written);
        }
    }
    out.sync_all()
        .map_err(|e| Failure::Final(anyhow::anyhow!("{}: cannot write ({e})", part.display())))?;
    if let Some(b) = &bar {
        b.finish();
    }
    match total {
        Some(t) if written < t => Err(Failure::Retry(anyhow::anyhow!(
            "{}: the connection closed at byte {written} of {t}",
            file.url
        ))),
        Some(t) if written > t => {
            std::fs::remove_file(part).ok();
            Err(Failure::Final(anyhow::anyhow!(
                "{}: the host sent {written} bytes for a {t}-byte file ({} removed)",
                file.url,
                part.display()
            )))
        }
        _ => Ok(written),
    }
}

/// A bar in bytes with the rate and the ETA.
fn bytes_bar(len: u64) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:30}] {bytes}/{total_bytes} ({bytes_per_sec}, ETA {eta})",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    pb.set_style(style);
    pb
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Levenshtein distance, for the closest names.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != *cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn d4rl_names_map_to_d4rl_urls_and_near_misses_name_the_closest() {
        let files = plan(
            "halfcheetah-medium-expert-v2",
            Some(Path::new("/data")),
            D4RL_BASE_URL,
        )
        .unwrap();
        assert_eq!(
            files[0].url,
            "http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2/halfcheetah_medium_expert-v2.hdf5"
        );
        assert_eq!(
            files[0].dest,
            Path::new("/data/halfcheetah_medium_expert-v2.hdf5")
        );
        let err = plan("halfcheetah-medium-expret-v2", None, D4RL_BASE_URL)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("closest: halfcheetah-medium-expert-v2"),
            "{err}"
        );
        let err = plan("cheetah_run_medium_expert", None, D4RL_BASE_URL)
            .unwrap_err()
            .to_string();
        assert!(err.contains("V-D4RL name"), "{err}");
        assert_eq!(d4rl_names().len(), 24);
    }
}
