//! The env server client. vbpr ships `python/vbpr_env_server.py` inside the binary, writes it
//! to its cache directory, and runs it with the dm_control venv's Python, talking a small
//! binary protocol over stdin/stdout (see the script's docstring). One server = one process =
//! one environment; run several for parallel rollouts.
//!
//! Every request has a deadline: a server's first INIT (Python start-up, imports, MuJoCo's
//! compile, backgrounds) `$VBPR_ENV_INIT_TIMEOUT` seconds, default 300; a step, a reset or
//! loading another environment into a running server `$VBPR_ENV_TIMEOUT` seconds, default 30 (a rendered step takes ~30 ms, so a hung server is
//! found in seconds, not minutes). A watchdog thread per server kills the server's whole
//! process group when a request outlives its deadline, so a hung server becomes the same clear
//! error as a dead one ([`ServerLost`]); the rollout pool restarts a lost server once and
//! replays the episode. The deadline counts only time this process ran: a run suspended
//! (Ctrl-Z, `kill -STOP`, a laptop asleep) and continued later does not find its request late.
//!
//! A start is slow on a loaded machine but a wedged one is silent: the server writes a
//! heartbeat line ([`HEARTBEAT`]) to stderr every second while it starts and while it loads an
//! environment, and a first INIT that hears none for `$VBPR_ENV_HEARTBEAT_TIMEOUT` seconds
//! (default 20) is killed as hung — found in seconds, where the 300 s deadline (kept, for a
//! start that beats but never ends) took minutes.

use super::distraction::Distraction;
pub use super::reply::{EnvInfo, Observation, StepResult};
use anyhow::{anyhow, bail, Context, Result};
use std::collections::VecDeque;
use std::io::{BufReader, BufWriter, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const SERVER_SOURCE: &str = include_str!("../../python/vbpr_env_server.py");

const OP_INIT: u8 = 0x01;
const OP_RESET: u8 = 0x02;
const OP_STEP: u8 = 0x03;
const OP_CLOSE: u8 = 0x04;
const OP_PING: u8 = 0x05;

/// The line the server writes to stderr while it starts or loads an environment (the script's
/// `HEARTBEAT`).
pub const HEARTBEAT: &str = "vbpr-env-server: alive";

/// What environment to run.
#[derive(Clone, Debug)]
pub struct EnvSpec {
    /// dm_control task, e.g. `cheetah_run`.
    pub task: String,
    pub seed: u64,
    pub image_size: usize,
    pub action_repeat: usize,
    /// Render frames (off for state-only work).
    pub render: bool,
    pub distraction: Distraction,
    pub backgrounds: Option<PathBuf>,
}

impl EnvSpec {
    /// V-D4RL's evaluation settings: 84×84 from camera 0, action repeat 2.
    pub fn vd4rl(
        task: &str,
        seed: u64,
        distraction: Distraction,
        backgrounds: Option<PathBuf>,
    ) -> Self {
        EnvSpec {
            task: task.to_string(),
            seed,
            image_size: 84,
            action_repeat: 2,
            render: true,
            distraction,
            backgrounds,
        }
    }

    fn init_json(&self) -> Result<String> {
        if super::is_gymnasium(&self.task) {
            // State only: Gymnasium's MuJoCo envs (the BPR paper's D4RL half) are not rendered
            // and have no distractions or action repeat.
            if self.distraction.mode != super::DistractionMode::None {
                bail!("{}: distractions are for dm_control tasks", self.task);
            }
            let json = serde_json::json!({"gymnasium": self.task, "seed": self.seed % (1 << 32)});
            return Ok(json.to_string());
        }
        let (domain, task) = super::split_task(&self.task)?;
        let camera = super::default_camera(&domain);
        let json = serde_json::json!({
            "domain": domain,
            "task": task,
            // dm_control takes seeds in [0, 2^32); vbpr's run-derived seeds can be larger
            // (e.g. seed · 10^9 + episode), so they wrap — unchanged where they already fit.
            "seed": self.seed % (1 << 32),
            "height": self.image_size,
            "width": self.image_size,
            "camera": camera,
            "action_repeat": self.action_repeat,
            "render": self.render,
            "distraction": self.distraction.server_json(self.backgrounds.as_ref())?,
        });
        Ok(json.to_string())
    }
}

pub struct EnvServer {
    child: Child,
    stdin: BufWriter<ChildStdin>,
    stdout: BufReader<ChildStdout>,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    watchdog: Arc<Watchdog>,
    label: String,
    pub info: EnvInfo,
}

/// The server stopped answering: it died, or it outlived a request's deadline and was killed.
/// The rollout pool tells this apart from other errors to restart the server.
#[derive(Debug)]
pub struct ServerLost(pub String);

impl std::fmt::Display for ServerLost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ServerLost {}

fn seconds_from_env(key: &str, default: f64) -> Duration {
    let secs = std::env::var(key)
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|v| v.is_finite() && *v > 0.0)
        .unwrap_or(default);
    Duration::from_secs_f64(secs)
}

/// Seconds a step or reset may take before the server counts as hung: `$VBPR_ENV_TIMEOUT`,
/// else 30.
pub fn request_timeout() -> Duration {
    seconds_from_env("VBPR_ENV_TIMEOUT", 30.0)
}

/// Seconds loading an environment (INIT) may take: `$VBPR_ENV_INIT_TIMEOUT`, else 300 — the
/// first start on a loaded machine (imports, MuJoCo's compile, reading backgrounds) is slow.
pub fn init_timeout() -> Duration {
    seconds_from_env("VBPR_ENV_INIT_TIMEOUT", 300.0)
}

/// Seconds a starting server may go without a heartbeat: `$VBPR_ENV_HEARTBEAT_TIMEOUT`, else
/// 20 (it beats every second; Python itself starts in well under that on a loaded machine).
pub fn heartbeat_timeout() -> Duration {
    seconds_from_env("VBPR_ENV_HEARTBEAT_TIMEOUT", 20.0)
}

/// The part of one watchdog tick that counts toward a deadline: the time it took, up to twice
/// its length — a longer tick is a process that was suspended (its threads all stopped), not a
/// server that was slow, so a continued run does not kill a server that answered meanwhile.
fn counted_wait(elapsed: Duration, tick: Duration) -> Duration {
    elapsed.min(2 * tick)
}

/// Kills the server's process group when a request outlives its deadline.
struct Watchdog {
    /// The request in flight.
    busy: Mutex<Option<InFlight>>,
    fired: AtomicBool,
    closed: AtomicBool,
    /// Why the request was killed (for the message).
    fired_for: Mutex<Late>,
}

/// One request's clocks, in time this process ran.
struct InFlight {
    waited: Duration,
    limit: Duration,
    /// Time since the last heartbeat, and how long the request may go without one (the first
    /// INIT only).
    silent: Duration,
    silence_limit: Option<Duration>,
}

#[derive(Clone, Copy, Debug, Default)]
enum Late {
    #[default]
    Not,
    Deadline(Duration),
    Silent(Duration),
}

impl Watchdog {
    fn start(pgid: u32, shortest: Duration) -> Arc<Self> {
        let dog = Arc::new(Watchdog {
            busy: Mutex::new(None),
            fired: AtomicBool::new(false),
            closed: AtomicBool::new(false),
            fired_for: Mutex::new(Late::Not),
        });
        let d = dog.clone();
        std::thread::spawn(move || {
            let tick = (shortest / 10).clamp(Duration::from_millis(10), Duration::from_millis(500));
            let mut last = Instant::now();
            while !d.closed.load(Ordering::Relaxed) {
                std::thread::sleep(tick);
                let waited = counted_wait(last.elapsed(), tick);
                last = Instant::now();
                let late = d.busy.lock().unwrap().as_mut().and_then(|r| {
                    r.waited += waited;
                    r.silent += waited;
                    match r.silence_limit {
                        _ if r.waited > r.limit => Some(Late::Deadline(r.limit)),
                        Some(quiet) if r.silent > quiet => Some(Late::Silent(quiet)),
                        _ => None,
                    }
                });
                if let Some(late) = late {
                    *d.fired_for.lock().unwrap() = late;
                    d.fired.store(true, Ordering::Relaxed);
                    // The server, and anything it started (a wrapper script's children too).
                    // SAFETY: kill(2) with a negative pid signals that process group; it has
                    // no memory-safety preconditions.
                    unsafe {
                        libc::kill(-(pgid as i32), libc::SIGKILL);
                    }
                    break;
                }
            }
        });
        dog
    }

    /// The server said it is alive: the silence starts again.
    fn beat(&self) {
        if let Some(r) = self.busy.lock().unwrap().as_mut() {
            r.silent = Duration::ZERO;
        }
    }
}

/// The Python with dm_control: `$VBPR_PYTHON`, else the venv scripts/setup.sh creates.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("VBPR_PYTHON").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    cache_dir().join("venv/bin/python")
}

/// `$VBPR_CACHE`, else `$XDG_CACHE_HOME/vbpr`, else `~/.cache/vbpr`.
pub fn cache_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("VBPR_CACHE").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache")
        });
    base.join("vbpr")
}

/// Write the embedded server script (once per content) and return its path.
fn server_script() -> Result<PathBuf> {
    let hash = SERVER_SOURCE.bytes().fold(0xcbf29ce484222325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100000001b3)
    });
    let dir = cache_dir();
    let path = dir.join(format!("vbpr_env_server-{hash:016x}.py"));
    if !path.is_file() {
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("{}: cannot create cache dir", dir.display()))?;
        crate::metrics::write_atomic(&path, SERVER_SOURCE.as_bytes())?;
    }
    Ok(path)
}

impl EnvServer {
    /// Start a server and load the environment.
    pub fn spawn(spec: &EnvSpec) -> Result<Self> {
        let label = format!("{} seed {}", spec.task, spec.seed);
        let init = spec.init_json()?;
        let py = python();
        if !py.exists() {
            bail!(
                "{label}: the dm_control Python env is missing ({} not found): run `bash scripts/setup.sh` \
                 or point $VBPR_PYTHON at a Python with mujoco==4.0.1 and dm-control==1.0.52",
                py.display()
            );
        }
        let script = server_script()?;
        let mut cmd = Command::new(&py);
        // Its own process group, so that a hung server can be killed with all its children.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        // SIGTERM and SIGINT ignored from before the exec (the script ignores them too, once
        // it runs): a cluster signals every process of a job, and a server just started must
        // not die of it before its first line; vbpr stops its servers itself.
        // SAFETY: signal(2) is async-signal-safe, as pre_exec requires.
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut cmd, || {
                libc::signal(libc::SIGTERM, libc::SIG_IGN);
                libc::signal(libc::SIGINT, libc::SIG_IGN);
                Ok(())
            });
        }
        cmd.arg("-u")
            .arg(&script)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        if std::env::var_os("MUJOCO_GL").is_none() {
            cmd.env("MUJOCO_GL", "egl");
        }
        let mut child = cmd
            .spawn()
            .with_context(|| format!("{label}: cannot start {}", py.display()))?;
        let stdin = BufWriter::new(child.stdin.take().expect("piped stdin"));
        let stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let stderr = child.stderr.take().expect("piped stderr");
        let stderr_tail = Arc::new(Mutex::new(VecDeque::new()));
        let tail = stderr_tail.clone();
        let watchdog = Watchdog::start(child.id(), request_timeout().min(init_timeout()));
        let dog = watchdog.clone();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                // Heartbeats reset the silence and stay out of the tail an error quotes.
                if line.trim_end() == HEARTBEAT {
                    dog.beat();
                    continue;
                }
                let mut t = tail.lock().unwrap();
                if t.len() == 20 {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
        let mut server = EnvServer {
            child,
            stdin,
            stdout,
            stderr_tail,
            watchdog,
            label,
            info: EnvInfo {
                action_dim: 0,
                state_dim: 0,
                frame_shape: None,
            },
        };
        server.info = server.init(&init, init_timeout(), Some(heartbeat_timeout()))?;
        Ok(server)
    }

    pub fn label(&self) -> &str {
        &self.label
    }

    /// Replace the environment (e.g. a new seed for the next episode) in the same process.
    pub fn reinit(&mut self, spec: &EnvSpec) -> Result<()> {
        self.label = format!("{} seed {}", spec.task, spec.seed);
        let init = spec.init_json()?;
        // The process is up and its imports done: a new environment loads in well under a
        // second (seconds with backgrounds), so the step deadline applies.
        self.info = self.init(&init, request_timeout(), None)?;
        Ok(())
    }

    /// Run one request–reply exchange under a deadline.
    fn timed<T>(&mut self, limit: Duration, f: impl FnOnce(&mut Self) -> Result<T>) -> Result<T> {
        self.timed_beating(limit, None, f)
    }

    /// `timed`, and with `silence_limit` killed as well when no heartbeat comes for that long.
    fn timed_beating<T>(
        &mut self,
        limit: Duration,
        silence_limit: Option<Duration>,
        f: impl FnOnce(&mut Self) -> Result<T>,
    ) -> Result<T> {
        *self.watchdog.busy.lock().unwrap() = Some(InFlight {
            waited: Duration::ZERO,
            limit,
            silent: Duration::ZERO,
            silence_limit,
        });
        let out = f(self);
        *self.watchdog.busy.lock().unwrap() = None;
        out
    }

    fn init(&mut self, json: &str, limit: Duration, silence: Option<Duration>) -> Result<EnvInfo> {
        let mut msg = vec![OP_INIT];
        msg.extend((json.len() as u32).to_le_bytes());
        msg.extend(json.as_bytes());
        self.timed_beating(limit, silence, |s| {
            s.request(&msg)?;
            s.reply(super::reply::info)
        })
    }

    pub fn reset(&mut self) -> Result<Observation> {
        self.timed(request_timeout(), |s| {
            s.request(&[OP_RESET])?;
            let info = s.info;
            s.reply(|r| super::reply::observation(r, &info))
        })
    }

    pub fn step(&mut self, action: &[f32]) -> Result<StepResult> {
        if action.len() != self.info.action_dim {
            bail!(
                "{}: action has {} values, the task takes {}",
                self.label,
                action.len(),
                self.info.action_dim
            );
        }
        let mut msg = Vec::with_capacity(5 + 4 * action.len());
        msg.push(OP_STEP);
        msg.extend((action.len() as u32).to_le_bytes());
        for a in action {
            msg.extend(a.to_le_bytes());
        }
        self.timed(request_timeout(), |s| {
            s.request(&msg)?;
            let info = s.info;
            s.reply(|r| super::reply::step(r, &info))
        })
    }

    /// A protocol round trip with no work (measures the pipe overhead).
    pub fn ping(&mut self) -> Result<()> {
        self.timed(request_timeout(), |s| s.request(&[OP_PING]))
    }

    /// Ask the server to exit; one that does not within 2 s is killed (with its process group).
    pub fn close(mut self) -> Result<()> {
        let _ = self
            .stdin
            .write_all(&[OP_CLOSE])
            .and_then(|_| self.stdin.flush());
        for _ in 0..100 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.kill_group();
        Ok(())
    }

    fn kill_group(&mut self) {
        // SAFETY: kill(2) on the server's own process group; no memory-safety preconditions.
        unsafe {
            libc::kill(-(self.child.id() as i32), libc::SIGKILL);
        }
        let _ = self.child.wait();
    }

    /// Send a request and read the status byte; an error status becomes the server's message.
    fn request(&mut self, msg: &[u8]) -> Result<()> {
        if let Err(e) = self.stdin.write_all(msg).and_then(|_| self.stdin.flush()) {
            return Err(self.died(&e.to_string()));
        }
        match self.reply(super::reply::status)? {
            None => Ok(()),
            Some(text) => bail!("{}: {text}", self.label),
        }
    }

    /// Read a reply with `read` ([`super::reply`]): a pipe that fails is the server's death (or
    /// hang), bytes that make no reply are a one-line error naming the server.
    fn reply<T>(
        &mut self,
        read: impl FnOnce(&mut BufReader<ChildStdout>) -> Result<T, super::reply::ReplyError>,
    ) -> Result<T> {
        let got = read(&mut self.stdout);
        got.map_err(|e| match e {
            super::reply::ReplyError::Io(e) => self.died(&e.to_string()),
            super::reply::ReplyError::Bad(why) => {
                anyhow!(
                    "{}: the env server's reply makes no sense: {why}",
                    self.label
                )
            }
        })
    }

    /// The error for a server that stopped answering: its exit status and last stderr line, or
    /// the deadline it outlived.
    fn died(&mut self, io_error: &str) -> anyhow::Error {
        if self.watchdog.fired.load(Ordering::Relaxed) {
            let _ = self.child.wait();
            let why = match *self.watchdog.fired_for.lock().unwrap() {
                Late::Silent(quiet) => format!(
                    "no heartbeat for {:.0} s while it started ($VBPR_ENV_HEARTBEAT_TIMEOUT; a live server beats every second)",
                    quiet.as_secs_f64()
                ),
                Late::Deadline(limit) => {
                    let var = if limit == init_timeout() && limit != request_timeout() {
                        "$VBPR_ENV_INIT_TIMEOUT"
                    } else {
                        "$VBPR_ENV_TIMEOUT"
                    };
                    format!("a request took over {:.0} s ({var})", limit.as_secs_f64())
                }
                Late::Not => "killed by its watchdog".into(),
            };
            return anyhow::Error::new(ServerLost(format!(
                "env server for {} stopped answering: {why} and the server was killed",
                self.label
            )));
        }
        // Give the stderr reader a moment to collect the dying words.
        let status = (0..50)
            .find_map(|_| match self.child.try_wait() {
                Ok(Some(s)) => Some(s.to_string()),
                _ => {
                    std::thread::sleep(std::time::Duration::from_millis(20));
                    None
                }
            })
            .unwrap_or_else(|| "still running".into());
        std::thread::sleep(std::time::Duration::from_millis(50));
        let last = self
            .stderr_tail
            .lock()
            .unwrap()
            .iter()
            .rev()
            .find(|l| !l.trim().is_empty())
            .cloned()
            .unwrap_or_default();
        let last = if last.is_empty() {
            String::new()
        } else {
            format!(": {last}")
        };
        anyhow::Error::new(ServerLost(format!(
            "env server for {} died ({status}; {io_error}){last}",
            self.label
        )))
    }
}

impl Drop for EnvServer {
    fn drop(&mut self) {
        self.watchdog.closed.store(true, Ordering::Relaxed);
        if let Ok(None) = self.child.try_wait() {
            self.kill_group();
        }
    }
}
