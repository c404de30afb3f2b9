//! `vbpr download`: a dataset fetched by the name the other commands take, into the folder they
//! look in. Three sources, each from its own host:
//!
//! - a **V-D4RL** name (`cheetah_run_medium_expert`, `walker_walk_random_64px`,
//!   `distracting_cheetah_medium_expert_easy`): the files of that folder of the Hugging Face
//!   dataset repo `conglu/vd4rl` (the mirror torchrl's loader reads), into the data root's
//!   V-D4RL layout ([`vd4rl`]);
//! - a **D4RL** name (`halfcheetah-medium-expert-v2`): the file D4RL's own `infos.py` names,
//!   into `$D4RL_DATASET_DIR` (else `~/.d4rl/datasets`) ([`d4rl`]);
//! - a **Minari** id (`mujoco/halfcheetah/expert-v0`): the dataset's folder from Minari's remote
//!   (`$MINARI_REMOTE`, default `hf://farama-minari`: one hub dataset repo per namespace), into
//!   `$MINARI_DATASETS_PATH` (else `~/.minari/datasets`) the way `minari download` lays it out
//!   ([`minari`]).
//!
//! The hub's address is `$HF_ENDPOINT` (its own convention; default `https://huggingface.co`),
//! with `$HF_TOKEN` sent when set; D4RL's host is `$VBPR_D4RL_URL`.
//!
//! A download a person can trust on a bad connection: at most `--jobs` files in flight, one bar
//! for the whole dataset (bytes, rate, ETA, files done) and one per file; bytes go to
//! `<file>.part` and the file takes its final name only once complete, as long as the host
//! said, and equal to the hub's checksum (LFS sha256, or git's blob sha1 for small files) — a
//! half-written or corrupt file never carries it; a `.part` left by a Ctrl-C or a dropped
//! connection is resumed with an HTTP Range request; a stalled read times out
//! (`$VBPR_DOWNLOAD_TIMEOUT` seconds, default 60) and is retried with backoff
//! (`$VBPR_DOWNLOAD_RETRIES`, default 3); a file already complete is not fetched again.

pub mod d4rl;
pub mod hub;
pub mod minari;
pub mod proxy;
pub mod record;
pub mod space;
pub mod vd4rl;

pub use d4rl::{d4rl_base_url, d4rl_dataset_dir, d4rl_names, D4RL_BASE_URL};

use anyhow::{bail, Context, Result};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// Where a dataset comes from, as `vbpr download --list` takes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "kebab-case")]
pub enum Source {
    /// V-D4RL's pixel datasets on the Hugging Face hub (`conglu/vd4rl`).
    #[value(name = "v-d4rl")]
    VD4rl,
    /// D4RL's gym MuJoCo v2 files from D4RL's own host.
    D4rl,
    /// Minari datasets from Minari's remote (`$MINARI_REMOTE`).
    Minari,
}

impl Source {
    pub const ALL: [Source; 3] = [Source::VD4rl, Source::D4rl, Source::Minari];

    pub fn name(self) -> &'static str {
        match self {
            Source::VD4rl => "v-d4rl",
            Source::D4rl => "d4rl",
            Source::Minari => "minari",
        }
    }

    /// The source a dataset name belongs to, by its shape: D4RL's names, Minari's
    /// `namespace/env/name-vN` ids, V-D4RL's `<task>_<level>[_64px]` names.
    pub fn of(name: &str) -> Result<Source> {
        if d4rl_names().iter().any(|n| n == name) {
            return Ok(Source::D4rl);
        }
        if name.contains('/') {
            return Ok(Source::Minari);
        }
        if crate::data::names::name_to_relative(name).is_ok() {
            return Ok(Source::VD4rl);
        }
        let known: Vec<String> = d4rl_names()
            .into_iter()
            .chain(vd4rl::known_names())
            .collect();
        bail!(
            "no dataset named '{name}'; closest: {} (`vbpr download --list`)",
            closest(name, &known, 3).join(", ")
        )
    }
}

/// One file to fetch: where from, where to, and what the host says it is.
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteFile {
    pub url: String,
    pub dest: PathBuf,
    /// The size the host lists (the hub does; D4RL's host says it only when asked).
    pub size: Option<u64>,
    pub checksum: Option<Checksum>,
    /// Sent as `Authorization: Bearer` (the hub's `$HF_TOKEN`).
    pub token: Option<String>,
    /// Who serves it: what its refusals mean.
    pub host: Host,
}

/// The hosts vbpr downloads from, for what their answers mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Host {
    /// A Hugging Face hub (V-D4RL's mirror, Minari's remote): a 401/403 is about a token.
    Hub,
    /// D4RL's own host: it answers 403 while it is down (D4RL issue #244), so a 403 is retried.
    D4rl,
}

impl Host {
    pub fn name(self) -> &'static str {
        match self {
            Host::Hub => "the hub",
            Host::D4rl => "D4RL's host",
        }
    }
}

/// How long a host asked to be left alone (`Retry-After` on a 429 or 503), carried in a
/// retryable error so the next attempt waits at least that long.
#[derive(Debug)]
pub struct WaitFirst {
    pub seconds: u64,
    pub message: String,
}

impl std::fmt::Display for WaitFirst {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} (it asks to wait {} s)", self.message, self.seconds)
    }
}

impl std::error::Error for WaitFirst {}

/// The longest `Retry-After` a download waits for.
const MAX_RETRY_AFTER: u64 = 600;

/// A checksum the host gives for a file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Checksum {
    /// An LFS file's sha256 (the hub's `lfs.oid`).
    Sha256(String),
    /// Git's blob id: sha1 of `blob <len>\0` then the bytes (the hub's `oid` for a file kept
    /// in git itself, e.g. Minari's `metadata.json`).
    GitBlobSha1(String),
}

impl Checksum {
    fn kind(&self) -> &'static str {
        match self {
            Checksum::Sha256(_) => "sha256",
            Checksum::GitBlobSha1(_) => "git blob sha1",
        }
    }

    fn expected(&self) -> &str {
        match self {
            Checksum::Sha256(h) | Checksum::GitBlobSha1(h) => h,
        }
    }

    /// The same digest of the file at `path`, in lower-case hex.
    fn digest_of(&self, path: &Path) -> Result<String> {
        use sha1::Digest as _;
        let mut file = std::fs::File::open(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let mut buf = vec![0u8; 1 << 20];
        let mut feed = |update: &mut dyn FnMut(&[u8])| -> Result<()> {
            loop {
                let n = file
                    .read(&mut buf)
                    .with_context(|| format!("{}: cannot read", path.display()))?;
                if n == 0 {
                    return Ok(());
                }
                update(&buf[..n]);
            }
        };
        Ok(match self {
            Checksum::Sha256(_) => {
                let mut h = sha2::Sha256::new();
                feed(&mut |b| h.update(b))?;
                hex(&h.finalize())
            }
            Checksum::GitBlobSha1(_) => {
                let len = std::fs::metadata(path)?.len();
                let mut h = sha1::Sha1::new();
                h.update(format!("blob {len}\0").as_bytes());
                feed(&mut |b| h.update(b))?;
                hex(&h.finalize())
            }
        })
    }

    /// `None` when the file at `path` has this checksum, else the digest it has.
    pub fn mismatch(&self, path: &Path) -> Result<Option<String>> {
        let got = self.digest_of(path)?;
        Ok((!got.eq_ignore_ascii_case(self.expected())).then_some(got))
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// What `vbpr download --dataset NAME` fetches: the files, and the commands that read them.
#[derive(Clone, Debug)]
pub struct Plan {
    pub files: Vec<RemoteFile>,
    /// Where the dataset lands (the folder the other commands resolve the name to).
    pub dataset_dir: PathBuf,
    /// The command that reads it once downloaded.
    pub next: String,
    /// What a user should know about this copy of the dataset.
    pub warning: Option<String>,
}

/// The plan for dataset `name` (`data_dir`: the folder its source's files go under).
pub fn plan(name: &str, data_dir: Option<&Path>) -> Result<Plan> {
    match Source::of(name)? {
        Source::D4rl => d4rl::plan(name, data_dir, &d4rl_base_url()),
        Source::VD4rl => vd4rl::plan(name, data_dir, &hub::Hub::from_env()?),
        Source::Minari => minari::plan(name, data_dir, &hub::Hub::from_env()?),
    }
}

/// The names `source` can download (V-D4RL's and Minari's as their hosts list them now).
pub fn list(source: Source) -> Result<Vec<String>> {
    match source {
        Source::D4rl => Ok(d4rl_names()),
        Source::VD4rl => vd4rl::list(&hub::Hub::from_env()?),
        Source::Minari => minari::list(&hub::Hub::from_env()?),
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

/// The progress bars of a download: one for the whole (bytes, rate, ETA, files done), one per
/// file in flight.
struct Bars {
    multi: indicatif::MultiProgress,
    total: indicatif::ProgressBar,
    files: usize,
    done: AtomicUsize,
}

impl Bars {
    fn new(files: &[RemoteFile], quiet: bool) -> Option<Bars> {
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

    fn file_done(&self, counts: bool) {
        let done = self.done.fetch_add(usize::from(counts), Ordering::SeqCst) + usize::from(counts);
        self.total
            .set_message(format!("{done}/{} files", self.files));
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

/// A stop asked for by a signal, as the error that makes `vbpr` exit 75 with the command that
/// resumes (the same one).
fn stopped(file: &RemoteFile, at: String) -> Failure {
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

/// What a stopped download leaves for the next run.
fn kept(part: &Path) -> String {
    match std::fs::metadata(part) {
        Ok(m) => format!(
            "with {} bytes kept in {} for the next run to resume",
            m.len(),
            part.display()
        ),
        Err(_) => "before any byte arrived".to_string(),
    }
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

/// The size D4RL's host gives for `file` when asked with HEAD (None when it does not say).
fn head_size(agent: &proxy::Http, file: &RemoteFile) -> Option<u64> {
    with_token(agent.head(&file.url), file.token.as_deref())
        .call()
        .ok()?
        .header("Content-Length")?
        .trim()
        .parse()
        .ok()
}

/// What one successful transfer left in the `.part`.
#[derive(Clone, Copy, Debug)]
struct Transferred {
    /// The part's length: the whole file as far as the host said.
    total: u64,
    /// The byte this transfer started from (what it kept of the part before).
    from: u64,
    /// The file's size as the host served it (Content-Length / Content-Range), when it said.
    host_size: Option<u64>,
}

/// The finished `.part` against what the listing said: its size, then its checksum. A corrupt
/// file is removed (its bytes cannot be resumed from) and fetched again; a host serving a file
/// of another size than its listing says is an error (fetching again would not help).
fn check(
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
fn discard(part: &Path, bytes: u64, bars: Option<&Bars>) {
    std::fs::remove_file(part).ok();
    if let Some(b) = bars {
        uncount(b, bytes);
    }
}

fn uncount(bars: &Bars, bytes: u64) {
    bars.total
        .set_position(bars.total.position().saturating_sub(bytes));
}

/// `<dest>.part`.
fn part_path(dest: &Path) -> PathBuf {
    with_suffix(dest, ".part")
}

/// `dest` with `suffix` after its file name.
fn with_suffix(dest: &Path, suffix: &str) -> PathBuf {
    let mut name = dest.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    dest.with_file_name(name)
}

pub(crate) enum Failure {
    /// The host said no (a missing file), or the disk did, or a signal: retrying would not help.
    Final(anyhow::Error),
    /// A dropped connection, a timeout, a server error, a corrupt transfer: try again.
    Retry(anyhow::Error),
}

/// A response to `GET` from some byte on.
enum Got {
    Body(Box<ureq::Response>),
    /// HTTP 416: nothing after the byte asked from; the host's `Content-Range: bytes */N`.
    NothingAfter(Option<u64>),
}

/// A host's "no such thing": a 404, or the hub's 401 to a caller without a token (which it
/// gives a repo that does not exist as well as a private one).
#[derive(Debug)]
pub struct NotFound(pub String);

impl std::fmt::Display for NotFound {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for NotFound {}

/// `GET url`, with the bearer token when given.
pub(crate) fn request(agent: &proxy::Http, url: &str, token: Option<&str>) -> ureq::Request {
    with_token(agent.get(url), token)
}

/// `request` with `Authorization: Bearer <token>` when there is one.
fn with_token(request: ureq::Request, token: Option<&str>) -> ureq::Request {
    match token {
        Some(t) => request.set("Authorization", &format!("Bearer {t}")),
        None => request,
    }
}

/// What a failed request to `host` means, in one line naming `url`: [`NotFound`] and the other
/// refusals are final — but D4RL's 403, which its host answers while it is down; server errors,
/// rate limits and network failures (`unreachable_hint` added to theirs) are worth a retry, after
/// the `Retry-After` the host gave ([`WaitFirst`]).
pub(crate) fn failure(
    url: &str,
    e: ureq::Error,
    token_sent: bool,
    host: Host,
    unreachable_hint: &str,
) -> Failure {
    let name = host.name();
    match e {
        ureq::Error::Status(404, _) => Failure::Final(anyhow::Error::new(NotFound(format!(
            "{url}: {name} has no such file (HTTP 404)"
        )))),
        ureq::Error::Status(401, r)
            if host == Host::Hub
                && (!token_sent || r.header("X-Error-Code") == Some("RepoNotFound")) =>
        {
            Failure::Final(anyhow::Error::new(NotFound(format!(
                "{url}: HTTP 401 (no such repo, or a private or gated one: set $HF_TOKEN)"
            ))))
        }
        ureq::Error::Status(401, _) if host == Host::Hub => Failure::Final(anyhow::anyhow!(
            "{url}: the hub rejected $HF_TOKEN (HTTP 401: expired or revoked?); make a new \
             token, or unset $HF_TOKEN for public data"
        )),
        ureq::Error::Status(403, _) if host == Host::D4rl => Failure::Retry(anyhow::anyhow!(
            "{url}: {name} answered HTTP 403, as it does while it is down"
        )),
        ureq::Error::Status(code, _) if code < 500 && code != 429 => {
            let hint = if host == Host::Hub && code == 403 {
                " (a gated repo whose terms are not accepted, or a token without access)"
            } else {
                ""
            };
            Failure::Final(anyhow::anyhow!(
                "{url}: {name} refused the request (HTTP {code}){hint}"
            ))
        }
        ureq::Error::Status(code, r) => {
            let message = format!("{url}: {name} answered HTTP {code}");
            match r
                .header("Retry-After")
                .and_then(|v| v.trim().parse::<u64>().ok())
            {
                Some(secs) if code == 429 || code == 503 => {
                    Failure::Retry(anyhow::Error::new(WaitFirst {
                        seconds: secs.min(MAX_RETRY_AFTER),
                        message,
                    }))
                }
                _ => Failure::Retry(anyhow::anyhow!(message)),
            }
        }
        e => Failure::Retry(anyhow::anyhow!(
            "{url}: {name} cannot be reached ({}{unreachable_hint})",
            network_error(url, &e)
        )),
    }
}

/// `GET url` from byte `range_from` on (with the bearer token when given); a failure as
/// [`failure`] reads it.
fn get(
    agent: &proxy::Http,
    url: &str,
    token: Option<&str>,
    host: Host,
    range_from: u64,
) -> std::result::Result<Got, Failure> {
    let mut request = request(agent, url, token);
    if range_from > 0 {
        request = request.set("Range", &format!("bytes={range_from}-"));
    }
    match request.call() {
        Ok(r) => Ok(Got::Body(Box::new(r))),
        Err(ureq::Error::Status(416, r)) if range_from > 0 => Ok(Got::NothingAfter(
            r.header("Content-Range").and_then(content_range_size),
        )),
        Err(e) => Err(failure(url, e, token.is_some(), host, "")),
    }
}

/// The `N` of a `Content-Range` header (`bytes 100-199/N`, `bytes */N`).
fn content_range_size(header: &str) -> Option<u64> {
    header.rsplit_once('/')?.1.trim().parse().ok()
}

/// The first byte of a `Content-Range: bytes START-END/N` header.
fn content_range_start(header: &str) -> Option<u64> {
    let range = header.trim().strip_prefix("bytes")?.trim();
    range.split_once('-')?.0.trim().parse().ok()
}

/// The body's bytes read on a thread of their own, in pieces of up to 1 MiB (an empty piece:
/// the end), so that the transfer loop can wait for them with a timeout and answer a stop at
/// once even while a read blocks (up to the read timeout) on a stalled link. The thread ends
/// with the body, at its first error, or when the loop stops listening.
fn read_ahead(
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
fn transfer(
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
fn bytes_bar(len: u64) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(
        "{msg:>24} [{bar:30}] {bytes}/{total_bytes} ({bytes_per_sec}, ETA {eta})",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    pb.set_style(style);
    pb
}

/// A network error in one line, without the URL ureq puts in front (the caller names it).
fn network_error(url: &str, e: &ureq::Error) -> String {
    let text = e.to_string();
    let text = text
        .strip_prefix(url)
        .map(|t| t.trim_start_matches(':').trim_start())
        .unwrap_or(&text);
    one_line(text)
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The `n` names of `known` closest to `name` (edit distance; ties in `known`'s order).
pub fn closest(name: &str, known: &[String], n: usize) -> Vec<String> {
    let mut by: Vec<(usize, usize, &String)> = known
        .iter()
        .enumerate()
        .map(|(i, k)| (edit_distance(k, name), i, k))
        .collect();
    by.sort();
    by.into_iter().take(n).map(|(_, _, k)| k.clone()).collect()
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
    fn names_go_to_their_source_and_unknown_ones_name_the_closest() {
        assert_eq!(
            Source::of("halfcheetah-medium-expert-v2").unwrap(),
            Source::D4rl
        );
        assert_eq!(
            Source::of("mujoco/halfcheetah/expert-v0").unwrap(),
            Source::Minari
        );
        assert_eq!(
            Source::of("cheetah_run_medium_expert").unwrap(),
            Source::VD4rl
        );
        assert_eq!(
            Source::of("distracting_walker_walk_random_hard_64px").unwrap(),
            Source::VD4rl
        );
        let err = Source::of("cheetah_rn_medium_expert")
            .unwrap_err()
            .to_string();
        assert!(err.contains("closest: cheetah_run_medium_expert"), "{err}");
    }

    #[test]
    fn checksums_are_sha256_and_gits_blob_id() {
        let dir = std::env::temp_dir().join(format!("vbpr-sum-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("hello");
        std::fs::write(&f, b"hello\n").unwrap();
        // `printf 'hello\n' | sha256sum` and `git hash-object`.
        let sha = Checksum::Sha256(
            "5891b5b522d5df086d0ff0b110fbd9d21bb4fc7163af34d08286a2e846f6be03".into(),
        );
        let blob = Checksum::GitBlobSha1("ce013625030ba8dba906f756967f9e9ca394464a".into());
        assert_eq!(sha.mismatch(&f).unwrap(), None);
        assert_eq!(blob.mismatch(&f).unwrap(), None);
        std::fs::write(&f, b"hellO\n").unwrap();
        assert!(sha.mismatch(&f).unwrap().is_some());
        assert!(blob.mismatch(&f).unwrap().is_some());
        std::fs::remove_dir_all(&dir).ok();
    }
}
