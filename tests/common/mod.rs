//! Shared test helpers: fixtures written by h5py/numpy (tests/golden/make_fixtures.py), generated
//! once per test binary into a temporary directory.
#![allow(dead_code)]

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, OnceLock};
use vbpr::model::heads::Mlp;

pub struct Fixtures {
    pub root: PathBuf,
    pub manifest: Value,
}

/// The Python of vbpr's venv (scripts/setup.sh), or `$VBPR_PYTHON`.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("VBPR_PYTHON") {
        return PathBuf::from(p);
    }
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_default();
    home.join(".cache/vbpr/venv/bin/python")
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn fixtures() -> &'static Fixtures {
    static FIXTURES: OnceLock<Fixtures> = OnceLock::new();
    FIXTURES.get_or_init(|| {
        temp_dir("init");
        let exe = std::env::current_exe().unwrap();
        let tag = exe.file_stem().unwrap().to_string_lossy().to_string();
        let root = std::env::temp_dir().join(format!("vbpr-fixtures-{tag}-{}", std::process::id()));
        let py = python();
        assert!(
            py.exists(),
            "{} not found: run `bash scripts/setup.sh` first",
            py.display()
        );
        let status = Command::new(&py)
            .arg(repo().join("tests/golden/make_fixtures.py"))
            .arg(&root)
            .status()
            .expect("run make_fixtures.py");
        assert!(status.success(), "make_fixtures.py failed");
        let manifest =
            serde_json::from_str(&std::fs::read_to_string(root.join("manifest.json")).unwrap())
                .unwrap();
        remove_at_exit(root.clone());
        Fixtures { root, manifest }
    })
}

impl Fixtures {
    pub fn data_dir(&self) -> PathBuf {
        self.root.join("data")
    }
    pub fn dataset(&self, key: &str) -> &Value {
        &self.manifest["datasets"][key]
    }
    pub fn golden(&self) -> &Value {
        &self.manifest["golden"]
    }
}

pub fn f32s(v: &Value) -> Vec<f32> {
    match v.as_array() {
        Some(items) => items.iter().flat_map(f32s).collect(),
        None => vec![v.as_f64().unwrap() as f32],
    }
}

/// The `vbpr` binary built for these tests.
pub fn vbpr() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_vbpr"));
    // The mock hosts are on 127.0.0.1: a proxy of the machine's environment must not carry
    // the tests' requests (a test that wants one sets it).
    for k in ["HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "NO_PROXY"] {
        c.env_remove(k).env_remove(k.to_ascii_lowercase());
    }
    c
}

/// Remove what earlier test processes left in the temp dir (`vbpr-test-*`, `vbpr-fixtures-*`
/// whose owning process is gone): runs, checkpoints and fixtures add up to gigabytes per full
/// test run, and a full disk fails the next one.
fn remove_stale_temp_dirs() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if !(name.starts_with("vbpr-test-") || name.starts_with("vbpr-fixtures-")) {
            continue;
        }
        let Some(pid) = name.rsplit('-').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// A test's own scratch directory (`vbpr-test-<name>-<pid>` in the temp dir), removed when the
/// test passes (dropped without a panic); a failing test keeps it to look at. Derefs to its
/// path.
pub struct TestDir(PathBuf);

impl std::ops::Deref for TestDir {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl AsRef<Path> for TestDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TestDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl TestDir {
    /// Keep the directory past this value (a directory shared by several tests), removed when
    /// the test process exits instead.
    pub fn keep(self) -> PathBuf {
        let path = self.0.clone();
        std::mem::forget(self);
        remove_at_exit(path.clone());
        path
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Remove `path` when the test process exits (shared fixtures and directories).
pub fn remove_at_exit(path: PathBuf) {
    static PATHS: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());
    static HOOK: OnceLock<()> = OnceLock::new();
    extern "C" fn clean() {
        if let Ok(paths) = PATHS.lock() {
            for p in paths.iter() {
                let _ = std::fs::remove_dir_all(p);
            }
        }
    }
    HOOK.get_or_init(|| {
        // SAFETY: registers a plain `extern "C" fn` with no arguments, as atexit(3) requires.
        unsafe {
            libc::atexit(clean);
        }
    });
    if let Ok(mut paths) = PATHS.lock() {
        paths.push(path);
    }
}

pub fn temp_dir(name: &str) -> TestDir {
    static CLEANED: OnceLock<()> = OnceLock::new();
    CLEANED.get_or_init(remove_stale_temp_dirs);
    let d = std::env::temp_dir().join(format!("vbpr-test-{name}-{}", std::process::id()));
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    TestDir(d)
}

pub fn read_text(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The cases a golden-value script in tests/golden/ writes, run once per test process: tests
/// running side by side that read the same script share one run (each run would write the same
/// temporary file).
pub fn golden_cases(script: &str) -> Vec<Value> {
    static RUNS: Mutex<BTreeMap<String, Vec<Value>>> = Mutex::new(BTreeMap::new());
    let mut runs = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    runs.entry(script.to_string())
        .or_insert_with(|| run_golden_script(script))
        .clone()
}

fn run_golden_script(script: &str) -> Vec<Value> {
    let dir = temp_dir(script.trim_end_matches(".py"));
    let out = dir.join("golden.json");
    let st = Command::new(python())
        .arg(repo().join("tests/golden").join(script))
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success(), "{script} failed");
    serde_json::from_str(&read_text(&out)).unwrap()
}

/// A JSON list of rows as a (rows, cols) tensor.
pub fn matrix(v: &Value, d: &Device) -> Tensor<2> {
    let rows = v.as_array().unwrap();
    let cols = rows[0].as_array().unwrap().len();
    Tensor::from_data(TensorData::new(f32s(v), [rows.len(), cols]), d)
}

/// A Linear layer from `{"w": (d_in, d_out), "b": (d_out,)}`.
pub fn linear(v: &Value, d: &Device) -> Linear {
    let w = matrix(&v["w"], d);
    let b = f32s(&v["b"]);
    let n = b.len();
    Linear {
        weight: Param::from_tensor(w),
        bias: Some(Param::from_data(TensorData::new(b, [n]), d)),
    }
}

pub fn mlp(v: &Value, d: &Device) -> Mlp {
    Mlp {
        layers: v.as_array().unwrap().iter().map(|l| linear(l, d)).collect(),
    }
}

/// A pixel run's cadence for a small test: log, ζ and checkpoint intervals and the held batch's
/// rows; ζ's ε and srank's δ as shipped.
pub fn cadence(
    log_every: u64,
    zeta_every: u64,
    checkpoint_every: u64,
    zeta_batch: usize,
) -> vbpr::config::Cadence {
    vbpr::config::Cadence {
        log_every,
        zeta_every,
        checkpoint_every,
        rank: held_rows(zeta_batch),
    }
}

/// The shipped ζ settings with a held batch of `zeta_batch` rows.
pub fn held_rows(zeta_batch: usize) -> vbpr::config::RankSettings {
    vbpr::config::RankSettings {
        zeta_batch,
        ..vbpr::train::PretrainConfig::default().cadence.rank
    }
}

/// HalfCheetah-shaped (17-d state, 6-d action) episodes: two of `len` steps cut by the time
/// limit, one ended by a terminal at step 7. The behaviour policy is a function of the state
/// (tanh of a difference of two coordinates, a little noise), so that a behaviour prior has
/// something to learn: BPR's loss falls well below its chance level.
pub fn write_state_dataset(path: &Path, len: usize) -> vbpr::data::state_writer::D4rlRows {
    use rand::Rng;
    let mut rng = vbpr::rng::rng_for(9, vbpr::rng::stream::SYNTHETIC, 0);
    let mut rows = vbpr::data::state_writer::D4rlRows::new(17, 6);
    for (e, steps) in [len, 8, len].into_iter().enumerate() {
        let mut s: Vec<f32> = (0..17).map(|_| rng.random_range(-1.0..1.0)).collect();
        for t in 0..steps {
            let a: Vec<f32> = (0..6)
                .map(|j| {
                    let noise: f32 = rng.random_range(-0.05..0.05);
                    ((3.0 * (s[j] - s[j + 6])).tanh() + noise).clamp(-1.0, 1.0)
                })
                .collect();
            // Half the next state is fresh noise: the states (and so the actions) stay spread
            // instead of settling where the policy's actions are all noise.
            let next: Vec<f32> = s
                .iter()
                .zip(a.iter().cycle())
                .map(|(x, u)| 0.4 * x + 0.1 * u + 0.5 * rng.random_range(-1.0f32..1.0))
                .collect();
            let r = a.iter().map(|&u| u as f64).sum::<f64>();
            let last = t + 1 == steps;
            rows.push(&s, &a, r, &next, last && e == 1, last);
            s = next;
        }
    }
    vbpr::data::state_writer::write_d4rl_hdf5(path, &rows).unwrap();
    rows
}

/// A small synthetic 84px dataset (2 episodes of 30 rows) made by the binary (`vbpr synth`).
pub fn synth_pixel_dataset(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    let out = vbpr()
        .args(["synth", "--out"])
        .arg(&data)
        .args([
            "--shards",
            "1",
            "--episodes-per-shard",
            "2",
            "--rows-per-episode",
            "30",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    data
}

/// `vbpr ARGS --dataset halfcheetah-medium-v5 --data-dir DATA --device cpu --quiet --out OUT`:
/// a run on the state fixture of [`write_state_dataset`] (flags after ARGS take their values
/// from ARGS' last word, so give value flags in ARGS complete).
pub fn state_run(args: &[&str], data: &Path, out: &Path) -> Command {
    let mut c = vbpr();
    c.args(args)
        .args(["--dataset", "halfcheetah-medium-v5", "--data-dir"])
        .arg(data)
        .args(["--device", "cpu", "--quiet", "--out"])
        .arg(out);
    c
}

/// Run `cmd`, which must succeed; returns its stderr.
pub fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{err}");
    err
}

/// How close a gradient must be to its reference.
#[derive(Clone, Copy, Debug)]
pub enum GradTolerance {
    /// Against float64 finite differences entry by entry: |g − w| ≤ 2e-4 + 1e-3·|w|.
    PerEntry,
    /// Against a reference gradient: |g − w| ≤ k · max|w| (max|w| at least 1e-3).
    OfLargest(f32),
}

/// Every entry of a gradient (`None`: the parameter got none) against its reference `want`.
pub fn assert_grad(got: Option<Vec<f32>>, want: &Value, tol: GradTolerance, what: &str) {
    let got = got.unwrap_or_else(|| panic!("{what}: no gradient"));
    let want = f32s(want);
    assert_eq!(got.len(), want.len(), "{what}");
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        let bound = match tol {
            GradTolerance::PerEntry => 2e-4 + 1e-3 * w.abs(),
            GradTolerance::OfLargest(k) => k * scale,
        };
        assert!((g - w).abs() <= bound, "{what}[{i}]: {g} vs {w}");
    }
}
