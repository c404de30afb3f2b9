//! The download engine: every file of a plan fetched at most `--jobs` at a time under one bar
//! for the whole, each unless complete already (its fetch record, `record`), into `<file>.part`
//! under a one-writer lock, retried with backoff — the retries reset whenever bytes arrived —
//! and moved into place only once its size and checksum are right (`transfer`). A signal stops
//! every file at its next read, keeping each `.part` for the next run.

use super::http::{head_size, Failure, WaitFirst};
use super::transfer::{check, kept, part_path, stopped, transfer, with_suffix, Bars};
use super::{proxy, record, space, Host, RemoteFile};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// What a download did with each file.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Already complete on disk: not fetched again.
    Present,
    /// Fetched; `resumed_from` bytes were already in the `.part` file.
    Fetched { bytes: u64, resumed_from: u64 },
}

/// How long a read may stall, how often a failed transfer is retried, and how many files are
/// in flight at once.
#[derive(Clone, Copy, Debug)]
pub struct FetchOptions {
    pub timeout: Duration,
    pub retries: u32,
    pub jobs: usize,
    pub quiet: bool,
    /// Check the checksum of files already on disk too (else their size only).
    pub verify_present: bool,
}

impl FetchOptions {
    /// From `$VBPR_DOWNLOAD_TIMEOUT` (seconds, default 60) and `$VBPR_DOWNLOAD_RETRIES` (3).
    pub fn from_env(quiet: bool, jobs: usize) -> Result<Self> {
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
            jobs: jobs.max(1),
            quiet,
            verify_present: false,
        })
    }

    /// An HTTP client with these timeouts and the environment's proxies.
    pub fn agent(&self) -> proxy::Http {
        proxy::Http::from_env(self.timeout)
    }
}

/// Fetch every file (at most `opts.jobs` at once) unless complete already. On the first
/// failure (or a Ctrl-C / SIGTERM) no new file starts; the ones in flight stop at their next
/// read; the error is returned (an [`Interrupted`] for a signal: the `.part` files stay for the
/// next run to resume).
pub fn fetch_all(files: &[RemoteFile], opts: &FetchOptions) -> Result<Vec<Outcome>> {
    space::check_room(files)?;
    let bars = Bars::new(files, opts.quiet);
    let agent = opts.agent();
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<Option<Result<Outcome>>>> =
        Mutex::new((0..files.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..opts.jobs.min(files.len()).max(1) {
            s.spawn(|| loop {
                if failed.load(Ordering::SeqCst) {
                    return;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(file) = files.get(i) else { return };
                let r = fetch(&agent, file, opts, bars.as_ref());
                if r.is_err() {
                    failed.store(true, Ordering::SeqCst);
                } else if let Some(b) = &bars {
                    b.file_done(true);
                }
                results.lock().unwrap()[i] = Some(r);
            });
        }
    });
    if let Some(b) = &bars {
        b.total.finish();
    }
    let mut out = Vec::with_capacity(files.len());
    for r in results.into_inner().unwrap().into_iter().flatten() {
        out.push(r?);
    }
    Ok(out)
}

/// Wait `secs` before a retry, in short sleeps so that a Ctrl-C is not kept waiting.
fn backoff(file: &RemoteFile, part: &Path, secs: u64) -> std::result::Result<(), Failure> {
    let until = std::time::Instant::now() + Duration::from_secs(secs);
    while std::time::Instant::now() < until {
        if crate::interrupt::requested().is_some() {
            return Err(stopped(file, kept(part)));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

/// Fetch `file` unless it is complete already, retrying a failed transfer with backoff (1 s,
/// 2 s, 4 s, …); every attempt resumes what the last one wrote.
fn fetch(
    agent: &proxy::Http,
    file: &RemoteFile,
    opts: &FetchOptions,
    bars: Option<&Bars>,
) -> Result<Outcome> {
    use record::OnDisk;
    let say = |text: &str| match bars {
        Some(b) => b.multi.suspend(|| eprintln!("{text}")),
        None => eprintln!("{text}"),
    };
    let warn = |text: String| {
        if bars.is_some() || !opts.quiet {
            say(&text)
        }
    };
    // D4RL's host lists no sizes: ask it (HEAD), so that a cut file is told from a whole one.
    let sized;
    let file = match (file.size, file.host) {
        (None, Host::D4rl) => {
            sized = RemoteFile {
                size: head_size(agent, file),
                ..file.clone()
            };
            &sized
        }
        _ => file,
    };
    let was_there = file.dest.is_file();
    if was_there {
        match record::judge(file, opts)? {
            OnDisk::Complete => return Ok(Outcome::Present),
            // Said even with --quiet: a file on disk is about to be replaced.
            OnDisk::Changed(why) => say(&format!("warning: {why}")),
            OnDisk::Truncated => {}
        }
    }
    if let Some(dir) = file.dest.parent() {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the folder", dir.display()))?;
    }
    let part = part_path(&file.dest);
    // One writer per `.part`: a second download of the same file would interleave its bytes.
    let lock_path = with_suffix(&file.dest, ".part.lock");
    let _lock = PartLock::take(&lock_path)?.map_err(|pid| {
        anyhow::anyhow!(
            "{}: another vbpr download (pid {pid}) is writing it; wait for it to finish",
            part.display()
        )
    })?;
    match record::judge(file, opts) {
        // Finished by the process that held the lock before us.
        Ok(OnDisk::Complete) if file.dest.is_file() => return Ok(Outcome::Present),
        // A cut D4RL file under its final name: resumed as the `.part` it is.
        Ok(OnDisk::Truncated) => {
            let part_len = std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0);
            let have = std::fs::metadata(&file.dest).map(|m| m.len()).unwrap_or(0);
            if have > part_len {
                std::fs::rename(&file.dest, &part).with_context(|| {
                    format!(
                        "{}: cannot resume it as {}",
                        file.dest.display(),
                        part.display()
                    )
                })?;
            }
        }
        Err(e) if !was_there && file.dest.is_file() => return Err(e),
        _ => {}
    }
    if crate::interrupt::requested().is_some() {
        let (Failure::Final(e) | Failure::Retry(e)) = stopped(file, kept(&part));
        return Err(e);
    }
    let mut started_with = std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0);
    if file.size.is_some_and(|s| started_with > s) {
        // Longer than the file: not a prefix of it.
        std::fs::remove_file(&part).ok();
        started_with = 0;
    }
    let mut attempt = 0;
    loop {
        let before = std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0);
        let result = transfer(agent, file, &part, bars).and_then(|t| check(file, &part, t, bars));
        match result {
            Ok(t) => {
                std::fs::rename(&part, &file.dest).with_context(|| {
                    format!(
                        "{}: cannot move the finished download into place",
                        part.display()
                    )
                })?;
                record::write(file)?;
                return Ok(Outcome::Fetched {
                    bytes: t.total,
                    // What an earlier run left and this one kept.
                    resumed_from: started_with.min(t.from),
                });
            }
            Err(Failure::Final(e)) => return Err(e),
            Err(Failure::Retry(e)) if attempt >= opts.retries => {
                let kept = if part.exists() {
                    format!(
                        "what arrived stays in {}; run the same command again to resume",
                        part.display()
                    )
                } else {
                    "run the same command again".to_string()
                };
                return Err(e.context(format!(
                    "{}: gave up after {} attempts ({kept})",
                    file.url,
                    attempt + 1
                )));
            }
            Err(Failure::Retry(e)) => {
                warn(format!("warning: {e:#}; retrying"));
                let asked = e.downcast_ref::<WaitFirst>().map_or(0, |w| w.seconds);
                match backoff(file, &part, (1u64 << attempt.min(5)).max(asked)) {
                    // A transfer that moved the file on before it failed is a flaky link, not
                    // a dead one: its retries start again (as huggingface_hub's do).
                    Ok(()) if std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0) > before => {
                        attempt = 0
                    }
                    Ok(()) => attempt += 1,
                    Err(Failure::Final(e) | Failure::Retry(e)) => return Err(e),
                }
            }
        }
    }
}

/// The one-writer lock of a `.part` (`<file>.part.lock`), removed when its holder is done —
/// fetched, failed or stopped — while still held, so no lock files pile up; `try_lock_file`
/// never takes a removed one.
struct PartLock {
    path: PathBuf,
    _lock: crate::checkpoint::RunLock,
}

impl PartLock {
    fn take(path: &Path) -> Result<std::result::Result<PartLock, String>> {
        Ok(
            crate::checkpoint::try_lock_file(path)?.map(|lock| PartLock {
                path: path.to_path_buf(),
                _lock: lock,
            }),
        )
    }
}

impl Drop for PartLock {
    fn drop(&mut self) {
        // Before the lock itself is released (fields drop after this).
        std::fs::remove_file(&self.path).ok();
    }
}
