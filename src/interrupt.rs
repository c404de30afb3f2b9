//! Stopping a long run without losing it. SIGINT (Ctrl-C), SIGTERM (`kill`, a cluster's time
//! limit or preemption) and SIGUSR1 (SLURM's `--signal` warning before the time limit) only set
//! a flag; every training loop reads it at its next update boundary, writes its checkpoint there
//! and returns [`Interrupted`], which `main` turns into one line naming the resume command and
//! exit status [`EXIT_INTERRUPTED`]. A second Ctrl-C stops at once (the last checkpoint stays).
//!
//! Why a flag and not work in the handler: a checkpoint is files, fsyncs and tensors, none of
//! which is async-signal-safe; the loops reach a boundary within one update (milliseconds to a
//! second), or after the evaluation in progress.

use std::path::PathBuf;
use std::sync::atomic::{AtomicI32, Ordering};

/// "Interrupted, resumable" (sysexits' EX_TEMPFAIL): what the sbatch scripts requeue on.
pub const EXIT_INTERRUPTED: i32 = 75;

static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    let before = SIGNAL.swap(sig, Ordering::SeqCst);
    if before == libc::SIGINT && sig == libc::SIGINT {
        // SAFETY: signal(2) and raise(3) are async-signal-safe; the default action of SIGINT
        // ends the process.
        unsafe {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            libc::raise(libc::SIGINT);
        }
    }
}

/// Install the handlers (once, at start-up). `SA_RESTART`: a read from an env server's pipe
/// interrupted by the signal resumes instead of failing with EINTR.
pub fn install() {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGUSR1] {
        // SAFETY: a zeroed sigaction with a handler that only touches an atomic (and, on a
        // second SIGINT, the async-signal-safe signal/raise).
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut());
        }
    }
}

/// The signal that asked this process to stop, if one did.
pub fn requested() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// Ask this process to stop, as a signal would (the local sweep runner uses it when one of its
/// runs was interrupted; tests use it).
pub fn request(sig: i32) {
    SIGNAL.store(sig, Ordering::SeqCst);
}

pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGUSR1 => "SIGUSR1",
        _ => "a signal",
    }
}

/// A run (or a sweep) stopped by a signal, resumable: a run after writing its checkpoint (with
/// `--resume`), a sweep after its runs did (run it again).
#[derive(Debug)]
pub struct Interrupted {
    pub signal: i32,
    pub out: PathBuf,
    /// Where it stopped and what it kept: `at update 1234; checkpoint written`.
    pub at: String,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: stopped by {} {}",
            self.out.display(),
            signal_name(self.signal),
            self.at
        )
    }
}

impl std::error::Error for Interrupted {}

/// At an update boundary: if a stop was asked for, write the checkpoint (`snapshot`) and return
/// [`Interrupted`]; otherwise nothing.
pub fn stop_here(
    out: &std::path::Path,
    at: impl FnOnce() -> String,
    snapshot: impl FnOnce() -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let Some(signal) = requested() else {
        return Ok(());
    };
    snapshot()?;
    Err(Interrupted {
        signal,
        out: out.to_path_buf(),
        at: format!("at {}; checkpoint written", at()),
    }
    .into())
}

/// The command line that continues this process's run: its own arguments, with `--resume`
/// added where the command takes it (a sweep resumes when run again as it was).
pub fn resume_command() -> String {
    let args: Vec<String> = std::env::args().collect();
    let mut words: Vec<String> = args.iter().map(|a| shell_word(a)).collect();
    let command: Vec<&str> = args.iter().skip(1).take(2).map(String::as_str).collect();
    let takes_resume = matches!(
        command.as_slice(),
        ["pretrain", ..] | ["train", ..] | ["behaviour", "train"]
    );
    if takes_resume && !args.iter().any(|a| a == "--resume") {
        words.push("--resume".into());
    }
    words.join(" ")
}

/// `s` as one word of a POSIX shell command line (quoted only where it needs it): the resume
/// line printed here and the commands `vbpr sweep --emit slurm` writes.
pub fn shell_word(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./:,+=@".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}
