//! Every reader of outside bytes, fed mutated copies of real files: V-D4RL's 84px HDF5 shards
//! and 64px npz episodes, D4RL HDF5 files, Minari datasets (their HDF5 file and metadata.json)
//! — all written by h5py and numpy (tests/golden/make_fixtures.py) — the JSON configs and
//! checkpoint files vbpr reads back, and the env server's replies (recorded from the real
//! server: a rendered dm_control task and a Gymnasium one, INIT, RESET and two STEPs each). Each input (truncated, bytes flipped, a length or offset
//! field overwritten with a huge value, ranges zeroed, chunks repeated, bytes spliced; some in a
//! folder whose name is not UTF-8) must give Ok or a one-line error naming the file: never a
//! panic, an abort, an allocation of a size the file only declares, or a hang.
//!
//! The corpus runs in a child process of this test binary under a 6 GiB address-space limit, so
//! an allocation of a declared-but-absent size fails there instead of taking the machine's
//! memory; an abort or a hang (300 s) ends the child, and the input that did it is left on disk
//! and named. `VBPR_FUZZ_INPUTS` sets the inputs per reader (CI: 10,000), `VBPR_FUZZ_SEED` the
//! generator's seed; the counts per reader are printed and written to `$VBPR_FUZZ_REPORT` when
//! set.

mod common;

use common::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// One reader: its seed files and how an input is placed and read.
struct Reader {
    name: &'static str,
    seeds: Vec<PathBuf>,
    /// Place `bytes` as the input under `dir`; returns the path the reader is given and the file
    /// the bytes went to (the one an error must name).
    place: fn(dir: &Path, seed: &Path, bytes: &[u8]) -> (PathBuf, PathBuf),
    /// How a seed's bytes are damaged: `mutate` on the bytes, or inside a container.
    damage: fn(&mut ChaCha8Rng, &[u8]) -> Vec<u8>,
    read: fn(&Path) -> anyhow::Result<()>,
}

/// Counts of one reader's run.
#[derive(Default, serde::Serialize)]
struct Counts {
    inputs: usize,
    ok: usize,
    errors: usize,
    panics: usize,
    bad_messages: usize,
    slowest_ms: f64,
    seconds: f64,
}

fn as_file(dir: &Path, seed: &Path, bytes: &[u8]) -> (PathBuf, PathBuf) {
    let path = dir.join(seed.file_name().unwrap());
    std::fs::write(&path, bytes).unwrap();
    (path.clone(), path)
}

/// A Minari dataset folder (`data/main_data.hdf5`, `data/metadata.json`) with one file replaced
/// by `bytes` (`seed` names which); the reader is given the dataset folder.
fn in_minari_folder(dir: &Path, seed: &Path, bytes: &[u8]) -> (PathBuf, PathBuf) {
    let data = dir.join("expert-v0/data");
    std::fs::create_dir_all(&data).unwrap();
    let source = seed.parent().unwrap();
    for f in ["main_data.hdf5", "metadata.json"] {
        if !data.join(f).exists() {
            std::fs::copy(source.join(f), data.join(f)).unwrap();
        }
    }
    let target = data.join(seed.file_name().unwrap());
    std::fs::write(&target, bytes).unwrap();
    (dir.join("expert-v0"), target)
}

/// A checkpoint folder holding one module file `net.bpk`.
fn checkpoint_file(dir: &Path, _seed: &Path, bytes: &[u8]) -> (PathBuf, PathBuf) {
    let path = dir.join("net.bpk");
    std::fs::write(&path, bytes).unwrap();
    (dir.to_path_buf(), path)
}

/// An npz archive with one member's bytes (a `.npy` header and data) mutated and the archive
/// rewritten with valid CRCs: damage zip's checks would otherwise catch before the npy parser
/// sees it.
fn mutate_npz_member(rng: &mut ChaCha8Rng, seed: &[u8]) -> Vec<u8> {
    use std::io::{Read, Write};
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(seed)).unwrap();
    let target = rng.random_range(0..archive.len());
    let mut out = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    for i in 0..archive.len() {
        let mut member = archive.by_index(i).unwrap();
        let name = member.name().to_string();
        let mut bytes = Vec::new();
        member.read_to_end(&mut bytes).unwrap();
        if i == target {
            bytes = mutate(rng, &bytes);
        }
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        out.start_file(name, options).unwrap();
        out.write_all(&bytes).unwrap();
    }
    out.finish().unwrap().into_inner()
}

fn frames(path: &Path, format: vbpr::data::names::ShardFormat) -> anyhow::Result<()> {
    use vbpr::data::{FrameStore, StoreOptions};
    FrameStore::load(&[path.to_path_buf()], format, StoreOptions::default()).map(|_| ())
}

/// The module the checkpoint seed was written from (its shape: a load reads into it).
fn checkpoint_module() -> vbpr::model::heads::Mlp {
    let d = burn::tensor::Device::flex();
    let mut rng = vbpr::rng::rng_for(3, 0, 0);
    vbpr::model::heads::torch_mlp(&[17, 64, 64, 6], &mut rng, &d)
}

fn readers(fx: &Fixtures, work: &Path) -> Vec<Reader> {
    let files_in = |dir: &Path, ext: &str| -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == ext))
            .collect();
        v.sort();
        v
    };
    let state = &fx.manifest["state"];
    let d4rl_root = PathBuf::from(state["d4rl_root"].as_str().unwrap());
    let mut d4rl_seeds = files_in(&d4rl_root, "hdf5");
    // The shaped-wrong files h5py wrote (missing key, short column, NaN): mutations of them
    // reach the checks past a well-formed header.
    for bad in state["bad"].as_array().unwrap() {
        d4rl_seeds.push(PathBuf::from(bad["path"].as_str().unwrap()));
    }
    let minari = PathBuf::from(state["minari"]["root"].as_str().unwrap())
        .join(state["minari"]["id"].as_str().unwrap())
        .join("data");
    let hdf5_dir = PathBuf::from(fx.dataset("hdf5")["dir"].as_str().unwrap());
    let npz_dir = PathBuf::from(fx.dataset("npz")["dir"].as_str().unwrap());
    // A checkpoint module file written by vbpr's own save.
    let ckpt = work.join("checkpoint-seed");
    std::fs::create_dir_all(&ckpt).unwrap();
    vbpr::checkpoint::save_module(&checkpoint_module(), &ckpt, "net").unwrap();
    let configs = repo().join("configs");
    // Recorded by the parent (the server's MuJoCo and EGL want more address space than the
    // corpus's limit leaves).
    let replies = PathBuf::from(std::env::var_os("VBPR_FUZZ_REPLIES").unwrap());
    let reply_seeds = files_in(&replies, "bin");
    vec![
        Reader {
            name: "env-server-replies",
            seeds: reply_seeds,
            place: as_file,
            damage: mutate,
            read: read_replies,
        },
        Reader {
            name: "vd4rl-hdf5",
            // The smaller shard: each input decodes its frames.
            seeds: files_in(&hdf5_dir, "hdf5").into_iter().skip(1).collect(),
            place: as_file,
            damage: mutate,
            read: |p| frames(p, vbpr::data::names::ShardFormat::Hdf5),
        },
        Reader {
            name: "vd4rl-npz",
            seeds: files_in(&npz_dir, "npz"),
            place: as_file,
            damage: mutate,
            read: |p| frames(p, vbpr::data::names::ShardFormat::Npz),
        },
        Reader {
            name: "vd4rl-npz-members",
            seeds: files_in(&npz_dir, "npz"),
            place: as_file,
            damage: mutate_npz_member,
            read: |p| frames(p, vbpr::data::names::ShardFormat::Npz),
        },
        Reader {
            name: "d4rl-hdf5",
            seeds: d4rl_seeds,
            place: as_file,
            damage: mutate,
            read: |p| vbpr::data::state::StateDataset::load_d4rl(p).map(|_| ()),
        },
        Reader {
            name: "minari-hdf5",
            seeds: vec![minari.join("main_data.hdf5")],
            place: in_minari_folder,
            damage: mutate,
            read: |p| vbpr::data::state::StateDataset::load(p).map(|_| ()),
        },
        Reader {
            name: "minari-metadata",
            seeds: vec![minari.join("metadata.json")],
            place: in_minari_folder,
            damage: mutate,
            read: |p| vbpr::data::state::StateDataset::load(p).map(|_| ()),
        },
        Reader {
            name: "config",
            seeds: vec![
                configs.join("agent-state.json"),
                configs.join("pretrain.json"),
            ],
            place: as_file,
            damage: mutate,
            // Each file as the loader of its kind reads it (over the shipped defaults).
            read: |p| {
                if p.file_name().is_some_and(|n| n == "pretrain.json") {
                    vbpr::train::pretrain::PretrainConfig::load(Some(p)).map(|_| ())
                } else {
                    vbpr::train::state_settings::StateAgentConfig::load(Some(p)).map(|_| ())
                }
            },
        },
        Reader {
            name: "checkpoint-module",
            seeds: vec![ckpt.join("net.bpk")],
            place: checkpoint_file,
            damage: mutate,
            read: |dir| vbpr::checkpoint::load_module(checkpoint_module(), dir, "net").map(|_| ()),
        },
    ]
}

/// What the real env server answers to INIT (`init`, the env's JSON), RESET and two STEPs of
/// `action_dim` zeros, as it writes it to its stdout, saved to `out`.
fn record_replies(out: &Path, init: &str, action_dim: usize) {
    let mut requests = vec![0x01u8];
    requests.extend((init.len() as u32).to_le_bytes());
    requests.extend(init.as_bytes());
    requests.push(0x02);
    for _ in 0..2 {
        requests.push(0x03);
        requests.extend((action_dim as u32).to_le_bytes());
        requests.extend(std::iter::repeat_n(0u8, 4 * action_dim));
    }
    requests.push(0x04);
    let mut child = std::process::Command::new(python())
        .arg(repo().join("python/vbpr_env_server.py"))
        .env(
            "MUJOCO_GL",
            std::env::var("MUJOCO_GL").unwrap_or("egl".into()),
        )
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::io::Write::write_all(child.stdin.as_mut().unwrap(), &requests).unwrap();
    let got = child.wait_with_output().unwrap();
    std::fs::write(out, &got.stdout).unwrap();
    // The recording is a whole conversation: it reads back.
    read_replies(out).unwrap_or_else(|e| {
        panic!(
            "the server's own replies ({} bytes): {e:#}; its stderr: {}",
            got.stdout.len(),
            String::from_utf8_lossy(&got.stderr)
        )
    });
}

/// A recorded conversation read as `EnvServer` reads one: INIT's status and sizes, RESET's
/// status and observation, both STEPs', CLOSE's status.
fn read_replies(path: &Path) -> anyhow::Result<()> {
    use vbpr::env::reply::{info, observation, status, step, ReplyError};
    let bytes = std::fs::read(path)?;
    let mut r = &bytes[..];
    let say = |e: ReplyError| match e {
        ReplyError::Io(e) => anyhow::anyhow!("{}: the replies end early ({e})", path.display()),
        ReplyError::Bad(why) => anyhow::anyhow!("{}: {why}", path.display()),
    };
    let ok = |r: &mut &[u8]| -> anyhow::Result<()> {
        match status(r).map_err(say)? {
            None => Ok(()),
            Some(text) => anyhow::bail!("{}: the server said: {text}", path.display()),
        }
    };
    ok(&mut r)?;
    let env = info(&mut r).map_err(say)?;
    ok(&mut r)?;
    observation(&mut r, &env).map_err(say)?;
    for _ in 0..2 {
        ok(&mut r)?;
        step(&mut r, &env).map_err(say)?;
    }
    // CLOSE's status, and nothing after it.
    ok(&mut r)?;
    if !r.is_empty() {
        anyhow::bail!(
            "{}: {} bytes after the conversation",
            path.display(),
            r.len()
        );
    }
    Ok(())
}

/// One mutation of `seed`: 1 to 3 edits of the kinds a damaged or hostile file has.
fn mutate(rng: &mut ChaCha8Rng, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..rng.random_range(1..=3) {
        if b.is_empty() {
            break;
        }
        let at = rng.random_range(0..b.len());
        match rng.random_range(0..7) {
            // Cut short.
            0 => b.truncate(at),
            // Bytes flipped.
            1 => {
                for _ in 0..rng.random_range(1..=8) {
                    let i = rng.random_range(0..b.len());
                    b[i] ^= rng.random_range(1..=255u8);
                }
            }
            // A length, count or offset field made huge: 4 or 8 bytes.
            2 => {
                let huge: [u64; 5] = [u64::MAX, 1 << 40, 0x7fff_ffff, 0xffff_ffff, 1 << 31];
                let v = huge[rng.random_range(0..huge.len())].to_le_bytes();
                let w = if rng.random_bool(0.5) { 8 } else { 4 };
                for (k, x) in v.iter().take(w).enumerate() {
                    if at + k < b.len() {
                        b[at + k] = *x;
                    }
                }
            }
            // A range zeroed.
            3 => {
                let end = (at + rng.random_range(1..=256)).min(b.len());
                b[at..end].fill(0);
            }
            // A chunk repeated in place.
            4 => {
                let end = (at + rng.random_range(1..=64)).min(b.len());
                let chunk = b[at..end].to_vec();
                b.splice(at..at, chunk);
            }
            // Random bytes spliced over a range.
            5 => {
                let end = (at + rng.random_range(1..=32)).min(b.len());
                for x in &mut b[at..end] {
                    *x = rng.random();
                }
            }
            // A small field nudged by ±1 (sizes and counts just off).
            _ => {
                b[at] = b[at].wrapping_add(if rng.random_bool(0.5) { 1 } else { 255 });
            }
        }
    }
    b
}

/// The corpus, in this process: every reader `inputs` times. Returns the counts per reader and
/// the first failures (panics, messages not one line or not naming the file).
fn run_corpus(inputs: usize, seed: u64) -> (Vec<(String, Counts)>, Vec<String>) {
    use rayon::prelude::*;
    let fx = fixtures();
    let work = temp_dir("fuzz").keep();
    // The readers side by side on the pool's threads, each on its own generator and folder.
    let runs: Vec<(String, Counts, Vec<String>)> = readers(fx, &work)
        .into_par_iter()
        .enumerate()
        .map(|(r_index, reader)| fuzz_reader(&work, r_index, &reader, inputs, seed))
        .collect();
    let mut results = Vec::new();
    let mut failures = Vec::new();
    for (name, counts, f) in runs {
        results.push((name, counts));
        failures.extend(f);
    }
    (results, failures)
}

/// One reader's share of the corpus.
fn fuzz_reader(
    work: &Path,
    r_index: usize,
    reader: &Reader,
    inputs: usize,
    seed: u64,
) -> (String, Counts, Vec<String>) {
    let mut failures = Vec::new();
    {
        let seeds: Vec<Vec<u8>> = reader
            .seeds
            .iter()
            .map(|p| std::fs::read(p).unwrap())
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (r_index as u64) << 32);
        // The harness itself: the first seed, unchanged, reads.
        let seed_dir = work.join(reader.name).join("seed");
        std::fs::create_dir_all(&seed_dir).unwrap();
        let (path, _) = (reader.place)(&seed_dir, &reader.seeds[0], &seeds[0]);
        if let Err(e) = (reader.read)(&path) {
            failures.push(format!(
                "{}: its unchanged seed does not read: {e:#}",
                reader.name
            ));
        }
        let mut c = Counts::default();
        let start = Instant::now();
        for i in 0..inputs {
            let s = rng.random_range(0..seeds.len());
            let bytes = (reader.damage)(&mut rng, &seeds[s]);
            // One in eight under a folder whose name is not UTF-8.
            let dir = if i % 8 == 7 {
                work.join(reader.name)
                    .join(std::ffi::OsStr::from_bytes(b"odd-\xff\xfe"))
            } else {
                work.join(reader.name).join("plain")
            };
            if i < 8 {
                std::fs::create_dir_all(&dir).unwrap();
            }
            let (path, file) = (reader.place)(&dir, &reader.seeds[s], &bytes);
            // Where a crash leaves its input: the child's parent reads this to name it.
            std::fs::write(
                work.join(format!("current-{}.txt", reader.name)),
                format!("{} input {i}: {}", reader.name, file.display()),
            )
            .unwrap();
            let t = Instant::now();
            let got =
                vbpr::progress::quiet_panics(|| std::panic::catch_unwind(|| (reader.read)(&path)));
            c.slowest_ms = c.slowest_ms.max(t.elapsed().as_secs_f64() * 1e3);
            c.inputs += 1;
            match got {
                Ok(Ok(())) => c.ok += 1,
                Ok(Err(e)) => {
                    c.errors += 1;
                    let msg = format!("{e:#}");
                    let named = msg.contains(&file.display().to_string())
                        || msg.contains(&path.display().to_string());
                    if msg.contains('\n') || !named {
                        c.bad_messages += 1;
                        if failures.len() < 20 {
                            failures.push(format!("{} input {i}: message {msg:?}", reader.name));
                        }
                    }
                }
                Err(_) => {
                    c.panics += 1;
                    if failures.len() < 20 {
                        let keep = work.join(format!("panic-{}-{i}", reader.name));
                        let _ = std::fs::write(&keep, &bytes);
                        failures.push(format!(
                            "{} input {i}: panicked (input kept in {})",
                            reader.name,
                            keep.display()
                        ));
                    }
                }
            }
        }
        c.seconds = start.elapsed().as_secs_f64();
        (reader.name.to_string(), c, failures)
    }
}

fn env_number(key: &str, default: u64) -> u64 {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
fn every_reader_meets_mutated_real_files_with_one_line_errors_and_no_panic() {
    if std::env::var_os("VBPR_FUZZ_CHILD").is_some() {
        let (results, failures) = run_corpus(
            env_number("VBPR_FUZZ_INPUTS", 10_000) as usize,
            env_number("VBPR_FUZZ_SEED", 0),
        );
        let report = serde_json::json!({
            "readers": results.iter().map(|(n, c)| (n.clone(), serde_json::to_value(c).unwrap()))
                .collect::<serde_json::Map<_, _>>(),
            "failures": failures,
        });
        println!("FUZZ-REPORT {report}");
        return;
    }
    // The env server's replies, recorded here for the child's corpus.
    let replies = temp_dir("fuzz-replies").keep();
    record_replies(
        &replies.join("cheetah_run.bin"),
        r#"{"domain": "cheetah", "task": "run", "seed": 3, "height": 16, "width": 16, "camera": 0, "action_repeat": 2, "render": true, "distraction": null}"#,
        6,
    );
    record_replies(
        &replies.join("halfcheetah.bin"),
        r#"{"gymnasium": "HalfCheetah-v5", "seed": 3}"#,
        6,
    );
    // The child: this test again, under an address-space limit.
    let exe = std::env::current_exe().unwrap();
    let mut cmd = std::process::Command::new(&exe);
    cmd.args([
        "--exact",
        "every_reader_meets_mutated_real_files_with_one_line_errors_and_no_panic",
        "--nocapture",
    ])
    .env("VBPR_FUZZ_CHILD", "1")
    .env("VBPR_FUZZ_REPLIES", &replies)
    // The frame store's memory check reads this before it allocates: the budget a user
    // would set, below the address-space limit.
    .env("VBPR_MAX_MEMORY", "2G");
    // SAFETY: setrlimit(2) in the forked child before exec; async-signal-safe.
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: 6 << 30,
                rlim_max: 6 << 30,
            };
            libc::setrlimit(libc::RLIMIT_AS, &limit);
            Ok(())
        });
    }
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if start.elapsed() > Duration::from_secs(300) {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let current = || {
        std::fs::read_dir(std::env::temp_dir())
            .unwrap()
            .flatten()
            .filter(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with("vbpr-test-fuzz")
            })
            .flat_map(|e| std::fs::read_dir(e.path()).into_iter().flatten().flatten())
            .filter(|e| e.file_name().to_string_lossy().starts_with("current-"))
            .filter_map(|e| std::fs::read_to_string(e.path()).ok())
            .collect::<Vec<_>>()
            .join("; ")
    };
    let Some(status) = status else {
        panic!("the corpus hung past 300 s at {}", current());
    };
    let report = stdout
        .lines()
        .find_map(|l| l.strip_prefix("FUZZ-REPORT "))
        .unwrap_or_else(|| {
            panic!(
                "the corpus died ({status}) at {}: {}",
                current(),
                stderr.lines().rev().take(5).collect::<Vec<_>>().join(" | ")
            )
        });
    let report: serde_json::Value = serde_json::from_str(report).unwrap();
    if let Ok(path) = std::env::var("VBPR_FUZZ_REPORT") {
        std::fs::write(path, serde_json::to_string_pretty(&report).unwrap()).unwrap();
    }
    eprintln!("fuzz: {report}");
    let failures = report["failures"].as_array().unwrap();
    assert!(failures.is_empty(), "{failures:#?}");
    let want = env_number("VBPR_FUZZ_INPUTS", 10_000);
    for (name, c) in report["readers"].as_object().unwrap() {
        assert_eq!(c["inputs"].as_u64(), Some(want), "{name}");
        assert_eq!(c["panics"].as_u64(), Some(0), "{name}");
        assert_eq!(c["bad_messages"].as_u64(), Some(0), "{name}");
        // Most mutations must reach the reader's checks: a corpus all Ok tests nothing.
        assert!(c["errors"].as_u64().unwrap() > 0, "{name}: {c}");
    }
}
