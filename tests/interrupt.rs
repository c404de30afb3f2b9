//! Runs stopped by a signal lose nothing: SIGTERM during `vbpr train --obs state` and during
//! `vbpr pretrain` checkpoints at the next update boundary, exits 75 with the resume command,
//! records `interrupted` in the run folder, and `--resume` continues loss for loss (the files
//! equal an uninterrupted run's); a local sweep asked to stop passes SIGTERM on to its running
//! runs and starts no other. Its own test binary: the sweep test sets this process's stop flag.

mod common;

use common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Start `cmd`, wait until `file` has `lines` lines, send SIGTERM, and return the output.
fn sigterm_after(cmd: Command, file: &Path, lines: usize) -> Output {
    signals_after(cmd, file, lines, &[libc::SIGTERM])
}

/// Start `cmd`, wait until `file` has `lines` lines, send `signals` 300 ms apart (a second
/// signal sent while the first is still pending would merge with it), and return the output.
fn signals_after(mut cmd: Command, file: &Path, lines: usize, signals: &[i32]) -> Output {
    let mut child: Child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    loop {
        let n = std::fs::read_to_string(file).map_or(0, |t| t.lines().count());
        if n >= lines {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            let out = child.wait_with_output().unwrap();
            panic!(
                "ended ({status}) before {lines} lines of {}: {}",
                file.display(),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        assert!(start.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    for (i, &sig) in signals.iter().enumerate() {
        if i > 0 {
            std::thread::sleep(Duration::from_millis(300));
        }
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(child.id() as libc::pid_t, sig) };
    }
    child.wait_with_output().unwrap()
}

/// Start `cmd`, send SIGTERM once its stderr has a line containing `marker` (or after 120 s
/// without one: the caller's checks then fail on what it said), return the output.
fn sigterm_on_stderr(mut cmd: Command, marker: &str) -> Output {
    use std::io::BufRead;
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id() as libc::pid_t;
    let stderr = child.stderr.take().unwrap();
    let marker = marker.to_string();
    let seen_marker = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let seen = seen_marker.clone();
    std::thread::spawn(move || {
        let start = Instant::now();
        while !seen.load(std::sync::atomic::Ordering::Relaxed) {
            if start.elapsed() > Duration::from_secs(120) {
                // SAFETY: kill(2) on our own child (or on nothing, once it is gone).
                unsafe { libc::kill(pid, libc::SIGTERM) };
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    let reader = std::thread::spawn(move || {
        let mut seen = Vec::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.contains(&marker) {
                seen_marker.store(true, std::sync::atomic::Ordering::Relaxed);
                // SAFETY: kill(2) on our own child.
                unsafe { libc::kill(pid, libc::SIGTERM) };
            }
            seen.push(line);
        }
        seen.join("\n")
    });
    let mut out = child.wait_with_output().unwrap();
    out.stderr = reader.join().unwrap().into_bytes();
    out
}

/// The command a stopped run printed after "resume with: ".
fn printed_resume_command(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err
        .lines()
        .find(|l| l.starts_with("interrupted: "))
        .unwrap();
    line.split("resume with: ").nth(1).unwrap().to_string()
}

/// The update a stopped run names in its `interrupted:` line, after checking the line, the
/// exit status and the run's own record.
fn stopped_at(out: &Output, run: &Path) -> u64 {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(75), "{err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("interrupted: "))
        .unwrap_or_else(|| panic!("no interrupted line: {err}"));
    assert!(
        line.contains("stopped by SIGTERM at update ") && line.ends_with(" --resume"),
        "{line}"
    );
    let at: u64 = line
        .split("at update ")
        .nth(1)
        .unwrap()
        .split(';')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let record: Value = serde_json::from_str(&read_text(&run.join("run-status.json"))).unwrap();
    assert_eq!(record["state"], "interrupted", "{record}");
    let state: Value =
        serde_json::from_str(&read_text(&run.join("checkpoint/state.json"))).unwrap();
    let saved = state["update"].as_u64().or(state["step"].as_u64());
    assert_eq!(saved, Some(at), "{state}");
    at
}

/// A JSONL file without its wall-clock fields.
fn lines_without_times(path: &Path) -> Vec<Value> {
    read_text(path)
        .lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            let o = v.as_object_mut().unwrap();
            for k in ["wall_s", "elapsed_s", "updates_per_s"] {
                o.remove(k);
            }
            v
        })
        .collect()
}

fn ok(out: Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{err}");
    err
}

/// `vbpr ARGS --steps N --out DIR` for a run folder, as the tests build it.
fn run_command(args: &[String], out: &Path, steps: u64) -> Command {
    let mut c = vbpr();
    c.args(args)
        .args([
            "--device",
            "cpu",
            "--quiet",
            "--steps",
            &steps.to_string(),
            "--out",
        ])
        .arg(out);
    c
}

/// Run `args` until `wait_lines` lines of metrics.jsonl, stop it with SIGTERM, run the resume
/// command it printed until it says it resumed and stop that too, resume it to
/// `total(at)` updates (a longer --steps is a resumable change), run the same to that length
/// without a stop, and check that the stopped run's files equal the straight run's and that
/// the lines written before the stop stayed as they were. Returns the resume's stderr, where
/// the first stop and the printed command's stop left off.
fn stop_resume_and_compare(
    dir: &Path,
    args: &[String],
    wait_lines: usize,
    total: &impl Fn(u64) -> u64,
    files: &[&str],
) -> (String, u64, u64) {
    let stopped = dir.join("stopped");
    let out = sigterm_after(
        run_command(args, &stopped, 10_000_000),
        &stopped.join("metrics.jsonl"),
        wait_lines,
    );
    let first = stopped_at(&out, &stopped);
    let before = lines_without_times(&stopped.join("metrics.jsonl"));
    // The command the stop printed, run as printed (its --steps is the first run's): it must
    // resume where the stop left off. It is stopped again as soon as it says so, a second
    // stop the final resume continues from.
    let printed = printed_resume_command(&out);
    let mut again = Command::new("sh");
    again.arg("-c").arg(format!("exec {printed}"));
    let again = sigterm_on_stderr(again, "resuming at update ");
    let said = String::from_utf8_lossy(&again.stderr).to_string();
    assert!(
        said.contains(&format!("resuming at update {first}")),
        "the printed command did not resume at update {first}: {said}"
    );
    let at = stopped_at(&again, &stopped);
    assert!(
        at >= first,
        "the printed command went back from {first} to {at}"
    );
    let mut resume = run_command(args, &stopped, total(at));
    resume.arg("--resume");
    let err = ok(resume.output().unwrap());
    let straight = dir.join("straight");
    ok(run_command(args, &straight, total(at)).output().unwrap());
    let after = lines_without_times(&stopped.join("metrics.jsonl"));
    assert_eq!(
        &after[..before.len()],
        &before[..],
        "the lines before the stop changed"
    );
    for file in files {
        assert_eq!(
            lines_without_times(&stopped.join(file)),
            lines_without_times(&straight.join(file)),
            "{file} after the stop and resume"
        );
    }
    let record: Value = serde_json::from_str(&read_text(&stopped.join("run-status.json"))).unwrap();
    assert_eq!(record["state"], "finished");
    (err, first, at)
}

/// `stop_resume_and_compare` until the first stop lands between two metric lines (`log_every`
/// apart), where the checkpoint must carry the interval's partial sums — a stop on a line
/// boundary has none to carry. Each try in its own folder under `dir`; returns that folder, the
/// resume's stderr and where it stopped, after checking the resume said so (a resume that
/// restarted from update 0 writes the same files under fixed seeds, and would pass the
/// comparison).
fn stop_mid_interval_resume_and_compare(
    dir: &Path,
    args: &[String],
    wait_lines: usize,
    log_every: u64,
    total: impl Fn(u64) -> u64,
    files: &[&str],
) -> (PathBuf, String, u64) {
    for attempt in 0..8 {
        let try_dir = dir.join(format!("try-{attempt}"));
        std::fs::create_dir_all(&try_dir).unwrap();
        let (err, first, at) = stop_resume_and_compare(&try_dir, args, wait_lines, &total, files);
        assert!(first > 0, "stopped before the first update");
        assert!(
            err.contains(&format!("resuming at update {at}")),
            "the resume did not continue from update {at}: {err}"
        );
        // The first stop mid-interval: the printed command resumed from its partial sums.
        if first % log_every != 0 {
            return (try_dir, err, at);
        }
    }
    panic!("8 stops in a row landed on a metrics line boundary");
}

fn words(parts: &[&str], paths: &[(&str, &Path)]) -> Vec<String> {
    let mut v: Vec<String> = parts.iter().map(|s| s.to_string()).collect();
    for (flag, p) in paths {
        v.push(flag.to_string());
        v.push(p.display().to_string());
    }
    v
}

/// `vbpr train --obs state --algo td3bc` on a small HalfCheetah-shaped set in `dir`, with the
/// agent settings `agent_json` and `extra` flags.
fn state_train_args(dir: &Path, agent_json: &str, extra: &[&str]) -> Vec<String> {
    let data = dir.join("data");
    write_state_dataset(&data.join("halfcheetah_medium-v5.hdf5"), 300);
    let cfg = dir.join("agent.json");
    std::fs::write(&cfg, agent_json).unwrap();
    let mut parts = vec![
        "train",
        "--obs",
        "state",
        "--algo",
        "td3bc",
        "--dataset",
        "halfcheetah-medium-v5",
    ];
    parts.extend_from_slice(extra);
    words(&parts, &[("--data-dir", &data), ("--config", &cfg)])
}

#[test]
fn sigterm_during_state_training_checkpoints_and_resume_continues_loss_for_loss() {
    let dir = temp_dir("interrupt-state");
    // Metric lines every 250 updates are means over their interval: a stop between two lines
    // must carry the sums so far in its checkpoint.
    let args = state_train_args(
        &dir,
        r#"{"batch_size": 32, "log_every": 250, "eval_every": 2000, "eval_episodes": 1}"#,
        &[],
    );
    // On past the next two evaluations.
    let (run, _, _) = stop_mid_interval_resume_and_compare(
        &dir,
        &args,
        2,
        250,
        |at| (at / 2000 + 2) * 2000,
        &["metrics.jsonl", "eval.jsonl"],
    );
    // TD3+BC's lines carry the actor loss's terms (checked through the stop with the rest),
    // and each evaluation its episodes' lengths (HalfCheetah never ends early: 1000 steps).
    let line = &lines_without_times(&run.join("stopped/metrics.jsonl"))[0];
    for key in ["q_mean", "q_max", "bc"] {
        assert!(
            line[key].as_f64().is_some_and(f64::is_finite),
            "{key}: {line}"
        );
    }
    assert!(line["q_max"].as_f64() >= line["q_mean"].as_f64(), "{line}");
    let eval = &lines_without_times(&run.join("stopped/eval.jsonl"))[0];
    assert_eq!(eval["lengths"], serde_json::json!([1000]), "{eval}");
}

#[test]
fn sigterm_during_pixel_pretraining_checkpoints_and_resume_continues_loss_for_loss() {
    let dir = temp_dir("interrupt-pretrain");
    let data = synth_pixel_dataset(&dir);
    let cfg = dir.join("pretrain.json");
    // Lines every 2 updates (means over both), periodic checkpoints never: only the stop's.
    std::fs::write(
        &cfg,
        r#"{"batch_size": 4, "zeta_batch": 8, "zeta_every": 4, "log_every": 2, "checkpoint_every": 100000}"#,
    )
    .unwrap();
    let args = words(&["pretrain"], &[("--dataset", &data), ("--config", &cfg)]);
    let (run, _, at) =
        stop_mid_interval_resume_and_compare(&dir, &args, 3, 2, |at| at + 7, &["metrics.jsonl"]);
    let lines = lines_without_times(&run.join("stopped/metrics.jsonl")).len() as u64;
    let total = at + 7;
    assert_eq!(lines, total / 2 + total % 2);
}

/// `run_local` asked to stop (as the sweep's SIGTERM handler would) passes SIGTERM to each
/// running run, starts none of the pending ones, and returns the interrupted error naming the
/// runs left; each run's log ends with its exit status 75.
#[test]
fn a_local_sweep_asked_to_stop_passes_sigterm_on_and_starts_nothing_more() {
    use vbpr::sweep::RunKind;
    let dir = temp_dir("interrupt-sweep");
    let fake = dir.join("fake-vbpr");
    let log = dir.join("calls.log");
    // Each fake run works until SIGTERM, then "checkpoints" and exits 75.
    std::fs::write(
        &fake,
        format!(
            "#!/bin/bash\nout=''; for a in \"$@\"; do [ \"$prev\" = --out ] && out=\"$a\"; prev=\"$a\"; done\n\
             echo \"start $out\" >> {log}\n\
             trap 'echo \"term $out\" >> {log}; exit 75' TERM\n\
             while :; do sleep 0.05; done\n",
            log = log.display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let cfg: vbpr::sweep::SweepConfig = serde_json::from_value(serde_json::json!({
        "name": "stop", "datasets": ["cheetah_run_medium"], "methods": ["drqbc"],
        "seeds": [0, 1, 2, 3], "eval_modes": ["none"]
    }))
    .unwrap();
    let runs = vbpr::cli::sweep::expand(&cfg, &dir.join("sweep")).unwrap();
    assert_eq!(
        runs.iter().filter(|r| r.kind() == RunKind::Train).count(),
        4
    );
    let stopper = std::thread::spawn({
        let log = log.clone();
        move || {
            let start = Instant::now();
            while std::fs::read_to_string(&log).map_or(0, |t| t.lines().count()) < 2 {
                assert!(start.elapsed() < Duration::from_secs(30));
                std::thread::sleep(Duration::from_millis(20));
            }
            vbpr::interrupt::request(libc::SIGTERM);
        }
    });
    let err = vbpr::sweep::run_local(&runs, 2, &fake, true).unwrap_err();
    stopper.join().unwrap();
    let stop = err
        .downcast_ref::<vbpr::interrupt::Interrupted>()
        .unwrap_or_else(|| panic!("not an interrupted stop: {err:#}"));
    assert!(
        stop.at
            .contains("with 0 runs done now, 4 left (2 interrupted"),
        "{stop}"
    );
    let calls = read_text(&log);
    assert_eq!(calls.matches("start ").count(), 2, "{calls}");
    assert_eq!(calls.matches("term ").count(), 2, "{calls}");
    for r in &runs {
        let path = r.out.join("log.txt");
        if path.exists() {
            assert!(
                read_text(&path).trim_end().ends_with("exit status 75"),
                "{}",
                path.display()
            );
        }
    }
}

/// The processes whose parent is `pid` (from /proc).
fn children(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // pid (comm) state ppid …: the comm may hold spaces, so read after its ')'.
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|s| s.parse::<u32>().ok());
        if ppid == Some(pid) {
            out.push(p);
        }
    }
    out
}

/// What a cluster does to a job: SIGTERM to vbpr and to its env servers at once, here in the
/// middle of an evaluation of 30 episodes. The servers keep answering (they ignore it), the
/// evaluation ends between two episodes, vbpr exits 75 within 30 s naming the evaluation, and
/// the run resumes from its wall-clock checkpoint (`$VBPR_CHECKPOINT_SECONDS=0`: one at every
/// update, so the last is at update 199, inside a log interval) to files equal to an
/// uninterrupted run's.
#[test]
fn sigterm_to_vbpr_and_its_env_servers_mid_evaluation_stops_between_episodes_and_resumes() {
    let dir = temp_dir("interrupt-eval");
    let args = state_train_args(
        &dir,
        r#"{"batch_size": 32, "log_every": 150, "eval_every": 200, "eval_episodes": 30}"#,
        &["--eval-workers", "1"],
    );
    let stopped = dir.join("stopped");
    let mut cmd = run_command(&args, &stopped, 400);
    cmd.env("VBPR_CHECKPOINT_SECONDS", "0");
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The metrics line at update 200 is written just before that evaluation starts.
    let metrics = stopped.join("metrics.jsonl");
    let start = Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 2 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "ended before update 200"
        );
        assert!(start.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(10));
    }
    // The servers start with the evaluation, a moment after that line: wait until one has
    // exec'd its Python (a child still running vbpr's image has not yet ignored SIGTERM).
    let vbpr_exe = std::fs::read_link(format!("/proc/{}/exe", child.id())).unwrap();
    let servers = loop {
        let started: Vec<u32> = children(child.id())
            .into_iter()
            .filter(|p| {
                std::fs::read_link(format!("/proc/{p}/exe")).is_ok_and(|exe| exe != vbpr_exe)
            })
            .collect();
        if !started.is_empty() {
            break started;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "ended before its evaluation's env server started"
        );
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no env server under vbpr"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    let signalled = Instant::now();
    for pid in servers.iter().copied().chain([child.id()]) {
        // SAFETY: kill(2) on our child and its children.
        unsafe { libc::kill(pid as libc::pid_t, libc::SIGTERM) };
    }
    let out = child.wait_with_output().unwrap();
    let took = signalled.elapsed();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(75), "{err}");
    assert!(took < Duration::from_secs(30), "took {took:?}");
    assert!(
        err.contains("stopped by SIGTERM during the evaluation at update 200"),
        "{err}"
    );
    assert!(
        !err.contains("env server"),
        "a server died of the SIGTERM: {err}"
    );
    assert!(
        read_text(&stopped.join("eval.jsonl")).is_empty(),
        "the evaluation was not cut"
    );
    let state: Value =
        serde_json::from_str(&read_text(&stopped.join("checkpoint/state.json"))).unwrap();
    assert_eq!(state["update"], 199, "{state}");
    let mut resume = run_command(&args, &stopped, 400);
    resume.arg("--resume");
    let resumed = ok(resume.output().unwrap());
    assert!(resumed.contains("resuming at update 199"), "{resumed}");
    let straight = dir.join("straight");
    ok(run_command(&args, &straight, 400).output().unwrap());
    for file in ["metrics.jsonl", "eval.jsonl"] {
        assert_eq!(
            lines_without_times(&stopped.join(file)),
            lines_without_times(&straight.join(file)),
            "{file} after the stop and resume"
        );
    }
}

/// A hard kill (SIGKILL: a cluster past KillWait, the OOM killer) loses at most the work since
/// the last wall-clock checkpoint, on the pixel loop too: with `$VBPR_CHECKPOINT_SECONDS=0`
/// (a checkpoint at every update) and no periodic checkpoint, a pixel pretraining killed
/// mid-run resumes from the update it reached — the metrics line in progress included — to
/// the lines of an uninterrupted run.
#[test]
fn a_sigkilled_pixel_pretraining_resumes_from_its_wall_clock_checkpoint_loss_for_loss() {
    let dir = temp_dir("interrupt-kill-pretrain");
    let data = synth_pixel_dataset(&dir);
    let cfg = dir.join("pretrain.json");
    std::fs::write(
        &cfg,
        r#"{"batch_size": 4, "zeta_batch": 8, "zeta_every": 4, "log_every": 3, "checkpoint_every": 100000}"#,
    )
    .unwrap();
    let args = words(&["pretrain"], &[("--dataset", &data), ("--config", &cfg)]);
    let steps = 40;
    let killed = dir.join("killed");
    let mut cmd = run_command(&args, &killed, steps);
    cmd.env("VBPR_CHECKPOINT_SECONDS", "0");
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let metrics = killed.join("metrics.jsonl");
    let start = Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 2 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "ended before its second line"
        );
        assert!(start.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let state: Value =
        serde_json::from_str(&read_text(&killed.join("checkpoint/state.json"))).unwrap();
    let at = state["step"].as_u64().unwrap();
    // The second line is at update 6; the kill may land before the checkpoint after it.
    assert!((5..steps).contains(&at), "checkpoint at update {at}");
    let mut resume = run_command(&args, &killed, steps);
    resume.arg("--resume");
    let said = ok(resume.output().unwrap());
    assert!(said.contains(&format!("resuming at update {at}")), "{said}");
    let straight = dir.join("straight");
    ok(run_command(&args, &straight, steps).output().unwrap());
    assert_eq!(
        lines_without_times(&killed.join("metrics.jsonl")),
        lines_without_times(&straight.join("metrics.jsonl")),
        "metrics.jsonl after the kill and resume"
    );
}

/// Ctrl-C is a stop like SIGTERM (exit 75, named in the line, checkpoint at the update it
/// reached); a second Ctrl-C while the first waits for the evaluation in progress to end ends
/// the process at once by SIGINT, keeping the last checkpoint as it was: the run resumes from
/// it to an uninterrupted run's files.
#[test]
fn ctrl_c_stops_like_sigterm_and_a_second_ctrl_c_ends_at_once_keeping_the_last_checkpoint() {
    use std::os::unix::process::ExitStatusExt;
    let dir = temp_dir("interrupt-sigint");
    let args = state_train_args(
        &dir,
        r#"{"batch_size": 32, "log_every": 50, "eval_every": 100, "eval_episodes": 10}"#,
        &["--eval-workers", "1"],
    );
    let once = dir.join("once");
    let out = signals_after(
        run_command(&args, &once, 100_000),
        &once.join("metrics.jsonl"),
        2,
        &[libc::SIGINT],
    );
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(75), "{err}");
    // Between two updates, or during the evaluation the line at update 100 starts.
    assert!(err.contains("stopped by SIGINT "), "{err}");
    // Twice, during the evaluation at update 200 (its line is written as it starts): no
    // checkpoint at the stop, the one after the evaluation at 100 stays.
    let twice = dir.join("twice");
    let out = signals_after(
        run_command(&args, &twice, 100_000),
        &twice.join("metrics.jsonl"),
        4,
        &[libc::SIGINT, libc::SIGINT],
    );
    assert_eq!(
        out.status.signal(),
        Some(libc::SIGINT),
        "{:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let state: Value =
        serde_json::from_str(&read_text(&twice.join("checkpoint/state.json"))).unwrap();
    let kept = state["update"].as_u64().unwrap();
    assert_eq!(kept, 100, "{state}");
    let total = kept + 200;
    let mut resume = run_command(&args, &twice, total);
    resume.arg("--resume");
    let said = ok(resume.output().unwrap());
    assert!(
        said.contains(&format!("resuming at update {kept}")),
        "{said}"
    );
    let straight = dir.join("straight");
    ok(run_command(&args, &straight, total).output().unwrap());
    for file in ["metrics.jsonl", "eval.jsonl"] {
        assert_eq!(
            lines_without_times(&twice.join(file)),
            lines_without_times(&straight.join(file)),
            "{file} after the second Ctrl-C and the resume"
        );
    }
}

/// SIGTERM during pixel agent training (DrQ+BC from scratch): exit 75 at an update, the
/// printed command resumes there, and the resumed run's metrics equal an uninterrupted run's.
#[test]
fn sigterm_during_pixel_agent_training_checkpoints_and_resume_continues_loss_for_loss() {
    let dir = temp_dir("interrupt-agent");
    let data = synth_pixel_dataset(&dir);
    let cfg = dir.join("agent.json");
    std::fs::write(
        &cfg,
        r#"{"batch_size": 4, "zeta_batch": 8, "zeta_every": 4, "log_every": 2, "checkpoint_every": 100000, "eval_every": 0}"#,
    )
    .unwrap();
    let mut args = words(
        &[
            "train",
            "--algo",
            "drqbc",
            "--task",
            "cheetah_run",
            "--encoder",
            "scratch",
        ],
        &[("--dataset", &data), ("--config", &cfg)],
    );
    args.push("--eval-workers".into());
    args.push("1".into());
    let (err, first, at) =
        stop_resume_and_compare(&dir, &args, 2, &|at| at + 5, &["metrics.jsonl"]);
    assert!(first > 0 && at >= first, "{first} {at}");
    assert!(err.contains(&format!("resuming at update {at}")), "{err}");
}

/// `vbpr behaviour train` (`algo`: SAC or ARS) stopped by SIGTERM once `returns.jsonl` has
/// `wait` lines: exit 75 at the `unit` its checkpoint holds, resumed with `--resume` to the
/// budget, with the files of an uninterrupted run.
fn behaviour_stop_and_resume(
    name: &str,
    algo: &str,
    config: &str,
    budget: u64,
    unit: &str,
    files: &[&str],
) {
    let dir = temp_dir(name);
    let cfg = dir.join("config.json");
    std::fs::write(&cfg, config).unwrap();
    let command = |out: &Path, resume: bool| {
        let mut c = vbpr();
        c.args([
            "behaviour",
            "train",
            "--task",
            "cheetah_run",
            "--algo",
            algo,
            "--quiet",
        ])
        .args(["--budget", &budget.to_string(), "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(out);
        if resume {
            c.arg("--resume");
        }
        c
    };
    let stopped = dir.join("stopped");
    let out = sigterm_after(command(&stopped, false), &stopped.join("returns.jsonl"), 1);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(75), "{err}");
    let marker = format!("stopped by SIGTERM at {unit} ");
    let at: u64 = err
        .split(&marker)
        .nth(1)
        .and_then(|t| t.split(';').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no '{marker}N;' in: {err}"));
    assert!(at < budget, "stopped at {at} of {budget}");
    let state: Value =
        serde_json::from_str(&read_text(&stopped.join("checkpoint/state.json"))).unwrap();
    assert_eq!(state[unit], at, "{state}");
    let said = ok(command(&stopped, true).output().unwrap());
    assert!(said.contains(&format!("resuming at {unit} {at}")), "{said}");
    let straight = dir.join("straight");
    ok(command(&straight, false).output().unwrap());
    for file in files {
        assert_eq!(
            lines_without_times(&stopped.join(file)),
            lines_without_times(&straight.join(file)),
            "{file} after the stop and resume"
        );
    }
}

/// SAC stops between two episodes, mid-way through an evaluation interval: its checkpoint
/// carries the interval's update sums and the episodes' returns, so the next metrics and
/// returns lines are the uninterrupted run's.
#[test]
fn sigterm_during_sac_stops_between_episodes_and_resume_continues_line_for_line() {
    behaviour_stop_and_resume(
        "interrupt-sac",
        "sac",
        r#"{"seed_steps": 20, "batch_size": 16, "hidden_dim": 32, "episode_steps": 20, "eval_every": 60, "eval_episodes": 1, "workers": 1}"#,
        600,
        "step",
        &["returns.jsonl", "metrics.jsonl"],
    );
}

#[test]
fn sigterm_during_ars_stops_between_iterations_and_resume_continues_line_for_line() {
    behaviour_stop_and_resume(
        "interrupt-ars",
        "ars",
        r#"{"directions": 2, "top": 1, "episode_steps": 20, "eval_every": 3, "eval_episodes": 1, "workers": 1}"#,
        40,
        "iteration",
        &["returns.jsonl"],
    );
}
