//! One transfer of one file: the bytes after what its `.part` holds (or the whole file from a
//! host without Range), read on a thread of their own so a stop is seen within 0.2 s, shown on
//! the download's bars, and checked against the listing's size and checksum.

use super::http::{content_range_size, content_range_start, get, one_line, Failure, Got};
use super::{proxy, RemoteFile};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

/// What one successful transfer left in the `.part`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Transferred {
    /// The part's length: the whole file as far as the host said.
    pub(super) total: u64,
    /// The byte this transfer started from (what it kept of the part before).
    pub(super) from: u64,
    /// The file's size as the host served it (Content-Length / Content-Range), when it said.
    pub(super) host_size: Option<u64>,
}

/// The finished `.part` against what the listing said: its size, then its checksum. A corrupt
/// file is removed (its bytes cannot be resumed from) and fetched again; a host serving a file
/// of another size than its listing says is an error (fetching again would not help).
pub(super) fn check(
    file: &RemoteFile,
    part: &Path,
    t: Transferred,
    bars: Option<&Bars>,
) -> std::result::Result<Transferred, Failure> {
    let discard = || discard(part, t.total, bars);
    if let Some(size) = file.size.filter(|&s| s != t.total) {
        discard();
        if let Some(served) = t.host_size.filter(|&h| h != size) {
            return Err(Failure::Final(anyhow::anyhow!(
                "{}: the host serves {served} bytes where its listing says {size} (nothing kept)",
                file.url
            )));
        }
        return Err(Failure::Retry(anyhow::anyhow!(
            "{}: {} bytes arrived where the listing says {size}",
            file.url,
            t.total
        )));
    }
    if let Some(sum) = &file.checksum {
        match sum.mismatch(part) {
            Ok(None) => {}
            Ok(Some(got)) => {
                discard();
                return Err(Failure::Retry(anyhow::anyhow!(
                    "{}: checksum mismatch: {} {got} where the host lists {} (the corrupt \
                     download was removed)",
                    file.url,
                    sum.kind(),
                    sum.expected()
                )));
            }
            Err(e) => return Err(Failure::Final(e)),
        }
    }
    Ok(t)
}

/// Remove a `.part` that cannot be resumed from, and take its `bytes` off the dataset's bar.
pub(super) fn discard(part: &Path, bytes: u64, bars: Option<&Bars>) {
    std::fs::remove_file(part).ok();
    if let Some(b) = bars {
        uncount(b, bytes);
    }
}

pub(super) fn uncount(bars: &Bars, bytes: u64) {
    bars.total
        .set_position(bars.total.position().saturating_sub(bytes));
}

/// The body's bytes read on a thread of their own, in pieces of up to 1 MiB (an empty piece:
/// the end), so that the transfer loop can wait for them with a timeout and answer a stop at
/// once even while a read blocks (up to the read timeout) on a stalled link. The thread ends
/// with the body, at its first error, or when the loop stops listening.
pub(super) fn read_ahead(
    mut reader: impl Read + Send + 'static,
) -> std::sync::mpsc::Receiver<std::io::Result<Vec<u8>>> {
    let (tx, rx) = std::sync::mpsc::sync_channel(4);
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 1 << 20];
        loop {
            match reader.read(&mut buf) {
                Ok(n) => {
                    if tx.send(Ok(buf[..n].to_vec())).is_err() || n == 0 {
                        return;
                    }
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            }
        }
    });
    rx
}

/// One attempt: ask for the bytes after what `part` holds, append them (or, when the host
/// sends the whole file, start over), and check that the transfer is as long as the host said.
pub(super) fn transfer(
    agent: &proxy::Http,
    file: &RemoteFile,
    part: &Path,
    bars: Option<&Bars>,
) -> std::result::Result<Transferred, Failure> {
    let have = std::fs::metadata(part).map(|m| m.len()).unwrap_or(0);
    if have > 0 && file.size == Some(have) {
        // The whole file arrived before; only its check is left.
        return Ok(Transferred {
            total: have,
            from: have,
            host_size: None,
        });
    }
    let response = match get(agent, &file.url, file.token.as_deref(), file.host, have)? {
        Got::Body(r) => *r,
        // Nothing after what we have, and the host's file is exactly that long: complete.
        Got::NothingAfter(Some(n)) if n == have => {
            return Ok(Transferred {
                total: have,
                from: have,
                host_size: Some(n),
            })
        }
        // Longer than the host's file (or it will not say how long): not a prefix of it.
        Got::NothingAfter(_) => {
            discard(part, have, bars);
            return Err(Failure::Retry(anyhow::anyhow!(
                "{}: the {have} bytes kept in {} are not a prefix of the host's file; fetching \
                 it again from the start",
                file.url,
                part.display()
            )));
        }
    };
    let content_range = response.header("Content-Range").map(str::to_string);
    // 206 from `have`: the rest; 200: the whole file (a host without Range support).
    if response.status() == 206 {
        let start = content_range.as_deref().and_then(content_range_start);
        if start != Some(have) {
            discard(part, have, bars);
            return Err(Failure::Retry(anyhow::anyhow!(
                "{}: asked for the bytes from {have}, the host sent a range from {} \
                 (Content-Range {}); fetching it again from the start",
                file.url,
                start.map_or("an unknown byte".to_string(), |s| s.to_string()),
                content_range.as_deref().unwrap_or("missing")
            )));
        }
    }
    let (offset, append) = if response.status() == 206 {
        (have, true)
    } else {
        (0, false)
    };
    let rest: Option<u64> = response
        .header("Content-Length")
        .and_then(|v| v.parse().ok());
    let host_size = match content_range.as_deref().and_then(content_range_size) {
        Some(n) if append => Some(n),
        _ => rest.map(|r| r + offset),
    };
    let total = host_size.or(file.size);
    let mut out = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(part)
        .map_err(|e| Failure::Final(anyhow::anyhow!("{}: cannot write ({e})", part.display())))?;
    let bar = bars.map(|b| {
        if !append {
            // Starting over: what the part held is counted again as it arrives.
            uncount(b, have);
        }
        if file.size.is_none() {
            // A host that lists no sizes: the dataset's length grows as each file says its own.
            b.total
                .inc_length(total.unwrap_or(0).saturating_sub(offset));
        }
        let bar = b.multi.add(bytes_bar(total.unwrap_or(0)));
        bar.set_message(
            file.dest
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default(),
        );
        bar.set_position(offset);
        bar.reset_eta();
        bar
    });
    let chunks = read_ahead(response.into_reader());
    let mut written = offset;
    let outcome = loop {
        if crate::interrupt::requested().is_some() {
            out.flush().ok();
            out.sync_all().ok();
            break Err(stopped(file, kept(part)));
        }
        // A stalled link blocks only the reading thread: a stop is seen within 0.2 s.
        let chunk = match chunks.recv_timeout(Duration::from_millis(200)) {
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
            Ok(Ok(c)) if c.is_empty() => break Ok(()),
            Ok(Ok(c)) => c,
            Ok(Err(e)) => {
                out.flush().ok();
                break Err(Failure::Retry(anyhow::anyhow!(
                    "{}: the transfer stopped at byte {written} ({})",
                    file.url,
                    one_line(&e.to_string())
                )));
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                break Err(Failure::Retry(anyhow::anyhow!(
                    "{}: the transfer stopped at byte {written} (its reader ended)",
                    file.url
                )));
            }
        };
        let n = chunk.len();
        if let Err(e) = out.write_all(&chunk) {
            break Err(Failure::Final(anyhow::anyhow!(
                "{}: cannot write ({e})",
                part.display()
            )));
        }
        written += n as u64;
        if let Some(b) = &bar {
            b.set_position(written);
        }
        if let Some(b) = bars {
            b.total.inc(n as u64);
        }
    };
    if let (Some(b), Some(bars)) = (&bar, bars) {
        b.finish_and_clear();
        bars.multi.remove(b);
    }
    outcome?;
    out.sync_all()
        .map_err(|e| Failure::Final(anyhow::anyhow!("{}: cannot write ({e})", part.display())))?;
    match total {
        Some(t) if written < t => Err(Failure::Retry(anyhow::anyhow!(
            "{}: the connection closed at byte {written} of {t}",
            file.url
        ))),
        Some(t) if written > t => {
            discard(part, written, bars);
            Err(Failure::Final(anyhow::anyhow!(
                "{}: the host sent {written} bytes for a {t}-byte file (nothing kept)",
                file.url
            )))
        }
        _ => Ok(Transferred {
            total: written,
            from: offset,
            host_size,
        }),
    }
}

/// A bar in bytes with the rate and the ETA.
pub(super) fn bytes_bar(len: u64) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(
        "{msg:>24} [{bar:30}] {bytes}/{total_bytes} ({bytes_per_sec}, ETA {eta})",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    pb.set_style(style);
    pb
}

/// The progress bars of a download: one for the whole (bytes, rate, ETA, files done), one per
/// file in flight.
pub(super) struct Bars {
    pub(super) multi: indicatif::MultiProgress,
    pub(super) total: indicatif::ProgressBar,
    pub(super) files: usize,
    pub(super) done: AtomicUsize,
}

impl Bars {
    pub(super) fn new(files: &[RemoteFile], quiet: bool) -> Option<Bars> {
        if quiet {
            return None;
        }
        let multi = indicatif::MultiProgress::new();
        let bytes: u64 = files.iter().filter_map(|f| f.size).sum();
        let already: u64 = files
            .iter()
            .map(|f| {
                if f.dest.is_file() {
                    f.size.unwrap_or(0)
                } else {
                    std::fs::metadata(part_path(&f.dest))
                        .map(|m| m.len())
                        .unwrap_or(0)
                }
            })
            .sum();
        let total = multi.add(bytes_bar(bytes));
        total.set_position(already);
        total.reset_eta();
        let bars = Bars {
            multi,
            total,
            files: files.len(),
            done: AtomicUsize::new(0),
        };
        bars.file_done(false);
        Some(bars)
    }

    pub(super) fn file_done(&self, counts: bool) {
        let done = self.done.fetch_add(usize::from(counts), Ordering::SeqCst) + usize::from(counts);
        self.total
            .set_message(format!("{done}/{} files", self.files));
    }
}

/// A stop asked for by a signal, as the error that makes `vbpr` exit 75 with the command that
/// resumes (the same one).
pub(super) fn stopped(file: &RemoteFile, at: String) -> Failure {
    let signal = crate::interrupt::requested().unwrap_or(libc::SIGINT);
    Failure::Final(
        crate::interrupt::Interrupted {
            signal,
            out: file.dest.clone(),
            at,
        }
        .into(),
    )
}

/// What a stopped download leaves for the next run.
pub(super) fn kept(part: &Path) -> String {
    match std::fs::metadata(part) {
        Ok(m) => format!(
            "with {} bytes kept in {} for the next run to resume",
            m.len(),
            part.display()
        ),
        Err(_) => "before any byte arrived".to_string(),
    }
}

/// `<dest>.part`.
pub(crate) fn part_path(dest: &Path) -> PathBuf {
    with_suffix(dest, ".part")
}

/// `dest` with `suffix` after its file name.
pub(super) fn with_suffix(dest: &Path, suffix: &str) -> PathBuf {
    let mut name = dest.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    dest.with_file_name(name)
}
