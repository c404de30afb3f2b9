//! Run directories and their atomic, durable checkpoints.
//!
//! - A checkpoint is written whole into `checkpoint.tmp/`, each file fsynced, with a
//!   `manifest.json` of every file's size and hash, then swapped in by renames (the directory
//!   fsynced before and after), so at any instant `checkpoint/` (or, in the instant of the swap,
//!   `checkpoint.old/`) holds a complete one, and a crash, a full disk or a truncated file can
//!   cost at most the checkpoint being written. `verify` checks the manifest before a resume.
//! - A run directory has one writer: `prepare_run_dir` takes an exclusive advisory lock
//!   (`flock` on `.vbpr.lock`, holding the pid), released by the kernel when the process ends, so
//!   a crashed run leaves no stale lock; a second process is refused with the holder's pid.
//! - `run-status.json` says what the run's last process is doing or how it ended (running, with
//!   host and pid; interrupted, with the resume command; failed, with the error line; finished),
//!   so `vbpr sweep --status` can tell every run's state from its folder alone, on a cluster too.
//! - `write_run_config` writes the resolved configuration, and on a resume first compares it
//!   with the one the checkpoint was made under (a copy travels in every checkpoint): a changed
//!   learning rate or dataset is an error naming the keys, unless `--force`, which is recorded.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

pub const STATE_FILE: &str = "state.json";
/// Every checkpoint file's size and hash, written last.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The resolved configuration of the run, beside its logs and inside each checkpoint.
pub const CONFIG_FILE: &str = "config.json";
const LOCK_FILE: &str = ".vbpr.lock";

/// A run folder's name, the one convention every default output and sweep uses:
/// `<what>-<seed>`, e.g. `bpr-0`, `drqbc-bpr-1`, `td3bc-raw-2`.
pub fn run_name(what: &[&str], seed: u64) -> String {
    format!("{}-{seed}", what.join("-"))
}

/// A dataset name or path as one folder name (`runs/<dataset>/…`): its last path component,
/// characters other than letters, digits, `_` and `-` replaced by `_`.
pub fn dataset_folder(dataset: &str) -> String {
    dataset
        .trim_end_matches('/')
        .rsplit('/')
        .next()
        .unwrap_or(dataset)
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

pub fn dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// Write a checkpoint with `fill(tmp_dir)`, then swap it in. The run's `config.json` goes in
/// with it; every file is fsynced and listed in the manifest before the swap.
pub fn save(out: &Path, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = out.join("checkpoint.tmp");
    let old = out.join("checkpoint.old");
    let cur = dir(out);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)
            .with_context(|| format!("{}: cannot remove", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("{}: cannot create", tmp.display()))?;
    let written = (|| {
        fill(&tmp)?;
        if !tmp.join(STATE_FILE).exists() {
            bail!("{}: checkpoint has no {STATE_FILE}", tmp.display());
        }
        let config = out.join(CONFIG_FILE);
        if config.is_file() {
            std::fs::copy(&config, tmp.join(CONFIG_FILE))
                .with_context(|| format!("{}: cannot write", tmp.join(CONFIG_FILE).display()))?;
        }
        write_manifest(&tmp)
    })();
    if let Err(e) = written {
        // A failed write (a full disk, a crash of the writer) leaves the previous checkpoint
        // as it was; the partial one is removed so that it takes no space.
        std::fs::remove_dir_all(&tmp).ok();
        return Err(e.context(format!(
            "{}: checkpoint not written; the previous one is kept",
            out.display()
        )));
    }
    if cur.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old).ok();
        }
        std::fs::rename(&cur, &old).with_context(|| format!("{}: cannot rotate", cur.display()))?;
    }
    std::fs::rename(&tmp, &cur)
        .with_context(|| format!("{}: cannot move into place", cur.display()))?;
    sync_dir(out)?;
    if old.exists() {
        std::fs::remove_dir_all(&old).ok();
    }
    Ok(())
}

/// fsync a directory (its entries: the renames into and out of it).
fn sync_dir(dir: &Path) -> Result<()> {
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("{}: cannot sync", dir.display()))
}

/// FNV-1a over a file's bytes: cheap (a checkpoint is ~10² MB) and enough to tell a truncated or
/// overwritten file from the one that was written.
fn file_hash(path: &Path) -> Result<(u64, u64)> {
    use std::io::Read;
    let mut f =
        std::fs::File::open(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let (mut hash, mut len) = (0xcbf29ce484222325u64, 0u64);
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f
            .read(&mut buf)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        if n == 0 {
            break;
        }
        len += n as u64;
        for &b in &buf[..n] {
            hash = (hash ^ b as u64).wrapping_mul(0x100000001b3);
        }
    }
    Ok((len, hash))
}

/// The files of a checkpoint directory (not the manifest), sorted.
fn checkpoint_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot list", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.file_name().is_some_and(|n| n != MANIFEST_FILE))
        .collect();
    files.sort();
    Ok(files)
}

/// fsync every file of `tmp`, then write and fsync the manifest and the directory.
fn write_manifest(tmp: &Path) -> Result<()> {
    let mut entries = serde_json::Map::new();
    for path in checkpoint_files(tmp)? {
        std::fs::File::open(&path)
            .and_then(|f| f.sync_all())
            .with_context(|| format!("{}: cannot sync", path.display()))?;
        let (bytes, hash) = file_hash(&path)?;
        let name = path
            .file_name()
            .expect("a file")
            .to_string_lossy()
            .to_string();
        entries.insert(
            name,
            serde_json::json!({ "bytes": bytes, "fnv1a": format!("{hash:016x}") }),
        );
    }
    if let Some(fail) = injected_write_failure() {
        bail!("{}: {fail}", tmp.join(MANIFEST_FILE).display());
    }
    crate::config::write_json(&tmp.join(MANIFEST_FILE), &entries)?;
    sync_dir(tmp)
}

/// `$VBPR_FAIL_CHECKPOINT_AFTER=N`: the checkpoint writes after the N-th fail as a full disk
/// would (the test hook for "a failed write keeps the previous checkpoint").
fn injected_write_failure() -> Option<String> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static WRITES: AtomicU64 = AtomicU64::new(0);
    let after: u64 = std::env::var("VBPR_FAIL_CHECKPOINT_AFTER")
        .ok()?
        .parse()
        .ok()?;
    let n = WRITES.fetch_add(1, Ordering::Relaxed) + 1;
    (n > after).then(|| "No space left on device (injected by $VBPR_FAIL_CHECKPOINT_AFTER)".into())
}

/// Check a checkpoint against its manifest: a missing, truncated or changed file is a one-line
/// error naming it. Checkpoints written before manifests existed pass unchecked.
pub fn verify(dir: &Path) -> Result<()> {
    let manifest = dir.join(MANIFEST_FILE);
    if !manifest.is_file() {
        return Ok(());
    }
    let entries: serde_json::Map<String, serde_json::Value> = crate::config::load_json(&manifest)?;
    for (name, entry) in &entries {
        let path = dir.join(name);
        if !path.is_file() {
            bail!(
                "{}: missing from the checkpoint (listed in its manifest)",
                path.display()
            );
        }
        let (bytes, hash) = file_hash(&path)?;
        let want = entry["bytes"].as_u64().unwrap_or(u64::MAX);
        if bytes != want {
            bail!(
                "{}: truncated or overwritten ({bytes} bytes, the checkpoint wrote {want})",
                path.display()
            );
        }
        if entry["fnv1a"].as_str() != Some(format!("{hash:016x}").as_str()) {
            bail!(
                "{}: corrupt (its contents differ from what the checkpoint wrote)",
                path.display()
            );
        }
    }
    Ok(())
}

/// The directory of the newest complete checkpoint, if any.
pub fn latest(out: &Path) -> Option<PathBuf> {
    [dir(out), out.join("checkpoint.old")]
        .into_iter()
        .find(|d| d.join(STATE_FILE).is_file())
}

/// A prepared run directory: its lock (held while this value lives) and, with `--resume`, the
/// verified checkpoint to continue from.
pub struct RunDir {
    pub resume_from: Option<PathBuf>,
    _lock: RunLock,
}

/// An exclusive `flock` on a directory's lock file, released when dropped or when the process
/// ends (however it ends).
pub struct RunLock {
    _file: std::fs::File,
}

/// Lock `dir` for this process, or fail with a one-line error naming the holder's pid.
pub fn lock_dir(dir: &Path) -> Result<RunLock> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    try_lock_file(&dir.join(LOCK_FILE))?.map_err(|holder| {
        anyhow::anyhow!(
            "{}: in use by another vbpr process (pid {holder}); wait for it to finish or pass another --out",
            dir.display()
        )
    })
}

/// An exclusive `flock` on the file at `path` (created if need be, the holder's pid written
/// into it), or `Err(pid)` of the process holding it (`unknown` if it wrote none). A lock file
/// its holder removed (as a finished download does, while still holding it) between our open
/// and our lock is not taken: the lock is only ours when `path` still names the file we locked.
pub fn try_lock_file(path: &Path) -> Result<std::result::Result<RunLock, String>> {
    for _ in 0..8 {
        match lock_once(path)? {
            Some(got) => return Ok(got),
            None => continue,
        }
    }
    anyhow::bail!(
        "{}: its lock file keeps being replaced by other processes",
        path.display()
    )
}

/// One try of `try_lock_file`; None when the file locked is no longer the one at `path`.
fn lock_once(path: &Path) -> Result<Option<std::result::Result<RunLock, String>>> {
    use std::io::{Read, Seek, Write};
    use std::os::fd::AsRawFd;
    use std::os::unix::fs::MetadataExt;
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?;
    // SAFETY: flock on a file descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let err = std::io::Error::last_os_error();
        if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
            // Not held by anyone: this filesystem has no flock (Lustre without `-o flock`,
            // some NFS setups answer ENOSYS / ENOLCK / EINVAL). Go on unlocked, and say so.
            eprintln!(
                "warning: {}: cannot lock ({err}) on this {} filesystem; going on without the \
                 lock, so make sure no other vbpr writes here",
                path.display(),
                filesystem_name(path)
            );
            return Ok(Some(Ok(RunLock { _file: file })));
        }
        let mut holder = String::new();
        file.read_to_string(&mut holder).ok();
        return Ok(Some(Err(holder
            .trim()
            .parse::<u32>()
            .map_or("unknown".to_string(), |p| p.to_string()))));
    }
    let ours = file.metadata()?;
    let same =
        std::fs::metadata(path).is_ok_and(|m| m.ino() == ours.ino() && m.dev() == ours.dev());
    if !same {
        return Ok(None);
    }
    // A lock left by a process that died was released with it; the pid written here is ours.
    file.set_len(0)
        .and_then(|_| file.rewind())
        .and_then(|_| writeln!(file, "{}", std::process::id()))
        .and_then(|_| file.flush())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(Some(Ok(RunLock { _file: file })))
}

/// The kind of filesystem `path` lives on, for messages (`lustre`, `nfs`, … or its magic number).
pub fn filesystem_name(path: &Path) -> String {
    use std::os::unix::ffi::OsStrExt;
    let Ok(c) = std::ffi::CString::new(path.as_os_str().as_bytes()) else {
        return "unknown".into();
    };
    // SAFETY: statfs fills a struct this function owns from a NUL-terminated path.
    let mut st: libc::statfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statfs(c.as_ptr(), &mut st) } != 0 {
        return "unknown".into();
    }
    #[allow(clippy::unnecessary_cast)]
    let magic = st.f_type as i64;
    match magic {
        0x0BD0_0BD0 => "lustre".into(),
        0x6969 => "nfs".into(),
        0xFF53_4D42 | 0xFE53_4D42 => "cifs/smb".into(),
        0x4750_4653 => "gpfs".into(),
        0x6573_5546 => "fuse".into(),
        0xEF53 => "ext4".into(),
        0x5846_5342 => "xfs".into(),
        0x0102_1994 => "tmpfs".into(),
        0x794C_7630 => "overlayfs".into(),
        other => format!("0x{other:x}"),
    }
}

/// Prepare a run's output directory: lock it for this process, and with `resume` find and
/// verify the newest checkpoint to continue from (a run with none starts afresh); without,
/// refuse a directory that already holds a run (a checkpoint or its `log` file), so results
/// are never overwritten by accident.
pub fn prepare_run_dir(out: &Path, resume: bool, log: &str) -> Result<RunDir> {
    let lock = lock_dir(out)?;
    let resume_from = if resume { latest(out) } else { None };
    if resume && resume_from.is_none() {
        eprintln!(
            "{}: no checkpoint to resume from; starting a new run",
            out.display()
        );
    }
    // With --resume and no checkpoint (a run stopped before its first one), the files it left
    // are replaced by the new run: the loops open their logs truncated to the resumed step (0).
    if !resume && (latest(out).is_some() || out.join(log).exists()) {
        bail!(
            "{}: already holds a run; pass --resume to continue it or --out for a new one",
            out.display()
        );
    }
    if let Some(dir) = &resume_from {
        verify(dir)?;
    }
    begin_run(out)?;
    Ok(RunDir {
        resume_from,
        _lock: lock,
    })
}

/// A run folder's `run-status.json`.
pub const STATUS_FILE: &str = "run-status.json";

/// What a run's last process said of itself, in `run-status.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "state", rename_all = "lowercase")]
pub enum RunRecord {
    /// Written when the process took the run folder.
    Running {
        host: String,
        pid: u32,
        unix_time: u64,
        /// The SLURM task it runs in (`<array job>_<task>`, or the job id), for `--status` to
        /// ask `squeue` about from any host.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        slurm_task: Option<String>,
    },
    /// Stopped by a signal after writing its checkpoint.
    Interrupted {
        message: String,
        resume: String,
        unix_time: u64,
    },
    Failed {
        error: String,
        unix_time: u64,
    },
    Finished {
        unix_time: u64,
    },
}

/// The SLURM task this process runs in, from SLURM's environment: `<array job>_<task>` for an
/// array task (as `squeue -r` names it), else the job id.
pub fn slurm_task() -> Option<String> {
    let var = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
    match (var("SLURM_ARRAY_JOB_ID"), var("SLURM_ARRAY_TASK_ID")) {
        (Some(job), Some(task)) => Some(format!("{job}_{task}")),
        _ => var("SLURM_JOB_ID"),
    }
}

pub fn unix_time() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// The run folder this process works in now (the last one it prepared): where `main` records
/// how the process ended.
static CURRENT_RUN: std::sync::Mutex<Option<PathBuf>> = std::sync::Mutex::new(None);

pub fn write_record(dir: &Path, record: &RunRecord) -> Result<()> {
    let text = serde_json::to_string_pretty(record)?;
    crate::metrics::write_atomic(&dir.join(STATUS_FILE), text.as_bytes())
}

pub fn read_record(dir: &Path) -> Option<RunRecord> {
    let text = std::fs::read_to_string(dir.join(STATUS_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

/// Record that this process took `out`. A process that prepared another run folder before
/// (the demo runs its stages in turn) got past that run, which is then finished.
fn begin_run(out: &Path) -> Result<()> {
    let mut current = CURRENT_RUN.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(previous) = current.take().filter(|p| p != out) {
        write_record(
            &previous,
            &RunRecord::Finished {
                unix_time: unix_time(),
            },
        )
        .ok();
    }
    write_record(
        out,
        &RunRecord::Running {
            host: crate::metrics::host_name(),
            pid: std::process::id(),
            unix_time: unix_time(),
            slurm_task: slurm_task(),
        },
    )?;
    *current = Some(out.to_path_buf());
    Ok(())
}

/// Record how this process ended in the run folder it worked in (if it prepared one): `Ok`
/// finished, an [`crate::interrupt::Interrupted`] stop, or the error's line.
pub fn record_end(result: &Result<()>) {
    let current = CURRENT_RUN.lock().unwrap_or_else(|e| e.into_inner());
    let Some(dir) = current.as_ref() else {
        return;
    };
    let unix_time = unix_time();
    let record = match result {
        Ok(()) => RunRecord::Finished { unix_time },
        Err(e) => match e.downcast_ref::<crate::interrupt::Interrupted>() {
            Some(stop) => RunRecord::Interrupted {
                message: stop.to_string(),
                resume: crate::interrupt::resume_command(),
                unix_time,
            },
            None => RunRecord::Failed {
                error: format!("{e:#}"),
                unix_time,
            },
        },
    };
    // Best effort: the process is ending, and its own error line says more than this one.
    write_record(dir, &record).ok();
}

/// Keys whose change does not make a resumed run a different run: how long it goes on (to
/// extend a finished run), vbpr's version, the record of earlier forced resumes, and the
/// configs' `sources` (where each default comes from: documentation, which grows when a
/// backbone is added).
const RESUMABLE_KEYS: [&str; 5] = [
    "steps",
    "iterations",
    "vbpr_version",
    "forced_resumes",
    "sources",
];

/// Settings added to the configs after runs were made, with the value those runs used
/// implicitly: a checkpoint whose config lacks one resumes if the key has that value now.
fn introduced_default(path: &str) -> Option<serde_json::Value> {
    match path {
        // Before 2026-12-17 a pixel agent's frame stack and fresh encoder's widths were fixed.
        "agent.frame_stack" => Some(3.into()),
        "agent.conv_channels" => Some(32.into()),
        "agent.feature_dim" => Some(256.into()),
        // State pretraining measured no ζ before 2026-12-17 (the measure changes no update).
        "pretrain.zeta_batch" => Some(4096.into()),
        "pretrain.zeta_epsilon" | "pretrain.srank_delta" => Some(0.01.into()),
        // CQL and EDAC on state before 2026-12-25: the exact log π, copied targets, and for
        // CQL PyTorch's init (a run given those values explicitly resumes its old checkpoint).
        "agent.cql.log_det" | "agent.edac.log_det" => Some("exact".into()),
        "agent.cql.targets" | "agent.edac.targets" => Some("copy".into()),
        "agent.cql.init" => Some("torch".into()),
        _ => None,
    }
}

/// Leaf paths (`a.b.c`) whose values differ between two JSON values, as `key: old → new`.
pub fn config_differences(old: &serde_json::Value, new: &serde_json::Value) -> Vec<String> {
    fn walk(prefix: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        use serde_json::Value;
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    if RESUMABLE_KEYS.contains(&k.as_str()) {
                        continue;
                    }
                    let path = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    let null = Value::Null;
                    walk(
                        &path,
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                        out,
                    );
                }
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
                for (i, (p, q)) in x.iter().zip(y).enumerate() {
                    walk(&format!("{prefix}[{i}]"), p, q, out);
                }
            }
            (Value::Number(x), Value::Number(y)) if x.is_f64() || y.is_f64() => {
                // serde_json reads floats back to within an ulp, not exactly (its default
                // parser): an f32 written and re-read may differ in the last bit. Four ulps of
                // f64 are far below any setting's meaning.
                let (p, q) = (
                    x.as_f64().unwrap_or(f64::NAN),
                    y.as_f64().unwrap_or(f64::NAN),
                );
                if (p - q).abs() > 4.0 * f64::EPSILON * p.abs().max(q.abs()) {
                    out.push(format!("{prefix}: {a} → {b}"));
                }
            }
            (Value::Null, _) if introduced_default(prefix).is_some_and(|d| d == *b) => {}
            _ if a != b => out.push(format!("{prefix}: {a} → {b}")),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk("", old, new, &mut out);
    out
}

/// Write the run's resolved configuration to `config.json`. On a resume (`resume_from`: the
/// checkpoint), first compare it with the configuration that checkpoint was made under: any
/// difference is an error naming the keys, unless `force`, which continues and records the
/// differences (with the update resumed at) in `config.json`'s `forced_resumes`.
pub fn write_run_config(
    out: &Path,
    resume_from: Option<&Path>,
    resumed_at: u64,
    config: &impl serde::Serialize,
    force: bool,
) -> Result<()> {
    let mut new = serde_json::to_value(config)?;
    let mut forced: Vec<serde_json::Value> = Vec::new();
    if let Some(dir) = resume_from {
        // The checkpoint's own copy; older checkpoints have none, then the run's file.
        let saved = [dir.join(CONFIG_FILE), out.join(CONFIG_FILE)]
            .into_iter()
            .find(|p| p.is_file());
        if let Some(saved) = saved {
            let old: serde_json::Value = crate::config::load_json(&saved)?;
            if let Some(list) = old.get("forced_resumes").and_then(|v| v.as_array()) {
                forced = list.clone();
            }
            let diff = config_differences(&old, &new);
            if !diff.is_empty() {
                if !force {
                    bail!(
                        "{}: --resume with a different configuration than the checkpoint's ({});                          use the same settings, another --out, or --force to continue anyway (recorded in config.json)",
                        out.display(),
                        diff.join(", ")
                    );
                }
                eprintln!(
                    "warning: {}: resuming with a changed configuration (--force): {}",
                    out.display(),
                    diff.join(", ")
                );
                forced.push(serde_json::json!({ "update": resumed_at, "changed": diff }));
            }
        }
    }
    if !forced.is_empty() {
        if let Some(obj) = new.as_object_mut() {
            obj.insert("forced_resumes".into(), serde_json::Value::Array(forced));
        }
    }
    crate::config::write_json(&out.join(CONFIG_FILE), &new)
}

/// Save a module's parameters as `<dir>/<name>.bpk`.
pub fn save_module<M: burn::module::Module>(module: &M, dir: &Path, name: &str) -> Result<()> {
    let path = dir.join(format!("{name}.bpk"));
    module
        .clone()
        .save_file(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot save {name} ({e:?})", path.display()))
}

/// Load `<dir>/<name>.bpk` into a module of the same shape.
pub fn load_module<M: burn::module::Module>(module: M, dir: &Path, name: &str) -> Result<M> {
    let path = dir.join(format!("{name}.bpk"));
    module
        .try_load_file(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot load {name} ({e:?})", path.display()))
}

/// Save an optimizer's state as `<dir>/<name>_optim.bpk`.
pub fn save_optim(optim: &burn::optim::ModuleOptimizer, dir: &Path, name: &str) -> Result<()> {
    let path = dir.join(format!("{name}_optim.bpk"));
    optim
        .save(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot save {name}'s optimizer ({e:?})", path.display()))
}

/// Load `<dir>/<name>_optim.bpk` into an optimizer.
pub fn load_optim(
    optim: burn::optim::ModuleOptimizer,
    dir: &Path,
    name: &str,
) -> Result<burn::optim::ModuleOptimizer> {
    let path = dir.join(format!("{name}_optim.bpk"));
    optim
        .load(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot load {name}'s optimizer ({e:?})", path.display()))
}

/// Save a [`crate::optim::Moving`] module as `<dir>/<name>.bpk`.
pub fn save_moving<M: burn::module::Module>(
    m: &crate::optim::Moving<M>,
    dir: &Path,
    name: &str,
) -> Result<()> {
    save_module(m.get(), dir, name)
}

/// Load `<dir>/<name>.bpk` into a [`crate::optim::Moving`] module, in place.
pub fn load_moving<M: burn::module::Module>(
    m: &mut crate::optim::Moving<M>,
    dir: &Path,
    name: &str,
) -> Result<()> {
    m.update(|module| match load_module(module.clone(), dir, name) {
        Ok(loaded) => (loaded, Ok(())),
        Err(e) => (module, Err(e)),
    })
}

#[cfg(test)]
mod name_tests {
    #[test]
    fn run_and_dataset_folder_names() {
        assert_eq!(super::run_name(&["drqbc", "bpr"], 1), "drqbc-bpr-1");
        assert_eq!(super::run_name(&["bpr"], 0), "bpr-0");
        assert_eq!(
            super::dataset_folder("data/main/cheetah_run_medium_expert/"),
            "cheetah_run_medium_expert"
        );
        assert_eq!(super::dataset_folder("my set.v2"), "my_set_v2");
    }
}

#[cfg(test)]
mod config_difference_tests {
    use super::config_differences;

    /// A run's config holds f32 arrays (a state encoder card's normaliser); written to
    /// config.json and read back they must compare equal to the fresh config, or no run on a
    /// pretrained state encoder could resume. A real change is still reported, by index.
    #[test]
    fn f32_arrays_survive_the_json_round_trip_and_changes_show() {
        let mean: Vec<f32> = (0..64).map(|i| (i as f32 * 0.37).sin() * 0.0123).collect();
        let fresh = serde_json::json!({ "card": { "state_mean": mean }, "lr": 3e-4 });
        let text = serde_json::to_string_pretty(&fresh).unwrap();
        let read: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(config_differences(&read, &fresh), Vec::<String>::new());
        let mut moved = mean.clone();
        moved[5] += 1e-3;
        let changed = serde_json::json!({ "card": { "state_mean": moved }, "lr": 1e-3 });
        let diff = config_differences(&read, &changed);
        assert_eq!(diff.len(), 2, "{diff:?}");
        assert!(diff[0].starts_with("card.state_mean[5]: "), "{diff:?}");
        assert!(diff[1].starts_with("lr: 0.0003 → 0.001"), "{diff:?}");
    }

    /// The configs' `sources` are documentation: a new entry does not stop a resume.
    #[test]
    fn sources_do_not_make_another_run() {
        let old = serde_json::json!({ "agent": { "lr": 3e-4, "sources": { "lr": "paper" } } });
        let new = serde_json::json!({ "agent": { "lr": 3e-4,
            "sources": { "lr": "paper", "edac.eta": "EDAC's table" } } });
        assert_eq!(config_differences(&old, &new), Vec::<String>::new());
    }

    /// A run checkpointed before the agent config had `frame_stack` resumes when the key holds
    /// the value it used (3), and not when it changed.
    #[test]
    fn a_key_added_later_resumes_at_its_old_implicit_value() {
        let old = serde_json::json!({ "agent": { "lr": 3e-4 } });
        let same =
            serde_json::json!({ "agent": { "lr": 3e-4, "frame_stack": 3, "feature_dim": 256 } });
        assert_eq!(config_differences(&old, &same), Vec::<String>::new());
        let other = serde_json::json!({ "agent": { "lr": 3e-4, "frame_stack": 4 } });
        assert_eq!(
            config_differences(&old, &other),
            ["agent.frame_stack: null → 4"]
        );
        // A CQL run from before the authors' launch became the default resumes with the
        // settings it ran with spelled out, and not with today's defaults.
        let cql = serde_json::json!({ "agent": { "cql": { "min_q_weight": 1.0 } } });
        let spelled = serde_json::json!({ "agent": { "cql": { "min_q_weight": 1.0,
            "log_det": "exact", "init": "torch", "targets": "copy" } } });
        assert_eq!(config_differences(&cql, &spelled), Vec::<String>::new());
        let today = serde_json::json!({ "agent": { "cql": { "min_q_weight": 1.0,
            "log_det": "rlkit", "init": "rlkit", "targets": "separate" } } });
        assert_eq!(config_differences(&cql, &today).len(), 3);
    }
}
