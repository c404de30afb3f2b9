//! The command line: every typed flag rejects a bad value at parse time with clap's own message
//! (through the real binary too), and config files with an unknown key are refused with the key
//! and the file named.

mod common;

use clap::Parser;
use common::*;
use vbpr::cli::Cli;

fn rejected(args: &[&str], bad: &str) {
    let argv = std::iter::once("vbpr").chain(args.iter().copied());
    let err = Cli::try_parse_from(argv).expect_err(&format!("{args:?} parsed"));
    use clap::error::ErrorKind;
    // A closed set of names (ValueEnum) or a parser of our own (FromStr: distractions).
    assert!(
        matches!(
            err.kind(),
            ErrorKind::InvalidValue | ErrorKind::ValueValidation
        ),
        "{args:?}: {:?} {err}",
        err.kind()
    );
    let text = err.to_string();
    assert!(
        text.contains(bad),
        "{args:?}: the message names '{bad}': {text}"
    );
}

#[test]
fn typed_flags_reject_bad_values_at_parse_time() {
    let train = ["train", "--algo", "drqbc", "--dataset", "d"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        train.iter().copied().chain(extra.iter().copied()).collect()
    };
    rejected(&["train", "--algo", "ppo", "--dataset", "d"], "ppo");
    rejected(&with(&["--freeze", "half"]), "half");
    rejected(&with(&["--budget", "tiny"]), "tiny");
    rejected(&with(&["--device", "tpu"]), "tpu");
    rejected(
        &with(&["--eval-distraction", "none,train:extreme"]),
        "train:extreme",
    );
    rejected(&["report", "dir", "--format", "xml"], "xml");
    rejected(&["sweep", "--config", "c.json", "--emit", "pbs"], "pbs");
    rejected(
        &[
            "behaviour",
            "d4rl",
            "--run",
            "r",
            "--out",
            "o",
            "--expert",
            "worst",
        ],
        "worst",
    );
    rejected(
        &[
            "collect",
            "--task",
            "cheetah_run",
            "--policy",
            "random",
            "--episodes",
            "1",
            "--out",
            "o",
            "--level",
            "mediocre",
        ],
        "mediocre",
    );
    rejected(
        &[
            "collect",
            "--task",
            "cheetah_run",
            "--policy",
            "random",
            "--episodes",
            "1",
            "--out",
            "o",
            "--distraction",
            "test:easy:smell",
        ],
        "smell",
    );
    rejected(
        &[
            "behaviour",
            "train",
            "--task",
            "cheetah_run",
            "--algo",
            "ppo",
            "--out",
            "o",
        ],
        "ppo",
    );
    rejected(
        &[
            "eval",
            "--task",
            "t",
            "--policy",
            "random",
            "--out",
            "o",
            "--distraction",
            "fixed",
        ],
        "fixed",
    );
    // The same through the binary: clap's usage error, exit status 2, nothing run.
    let out = vbpr().args(with(&["--freeze", "half"])).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("invalid value 'half'") && err.contains("[possible values: all, conv]"),
        "{err}"
    );
}

#[test]
fn an_unknown_config_key_is_an_error_naming_the_key_and_the_file() {
    let dir = temp_dir("cli-config");
    let file = dir.join("over.json");
    std::fs::write(&file, r#"{"steps": 3, "sigma": {"form": 1.0}}"#).unwrap();
    let err = format!(
        "{:#}",
        vbpr::agent::AgentConfig::load(vbpr::agent::Algo::Drqbc, Some(&file)).unwrap_err()
    );
    assert!(
        err.contains("unknown key 'sigma.form'") && err.contains(&file.display().to_string()),
        "{err}"
    );
    std::fs::write(&file, r#"{"stpes": 3}"#).unwrap();
    for err in [
        vbpr::train::PretrainConfig::load(Some(&file)).map(|_| ()),
        vbpr::behaviour::ars::ArsConfig::load(Some(&file)).map(|_| ()),
        vbpr::behaviour::sac::SacConfig::load(Some(&file)).map(|_| ()),
    ] {
        let err = format!("{:#}", err.unwrap_err());
        assert!(
            err.contains("unknown key 'stpes'") && err.contains("over.json"),
            "{err}"
        );
    }
    // Known keys override, nested ones key by key; the rest keeps the shipped default.
    std::fs::write(&file, r#"{"steps": 3, "sigma": {"to": 0.2}}"#).unwrap();
    let cfg = vbpr::agent::AgentConfig::load(vbpr::agent::Algo::Drqbc, Some(&file)).unwrap();
    let shipped = vbpr::agent::AgentConfig::defaults(vbpr::agent::Algo::Drqbc);
    assert_eq!(
        (cfg.steps, cfg.sigma.to, cfg.sigma.from),
        (3, 0.2, shipped.sigma.from)
    );
    assert_eq!(cfg.batch_size, shipped.batch_size);
    // The CLI reports it as one line through the binary.
    let out = vbpr()
        .args(["pretrain", "--dataset", "x", "--config"])
        .arg(dir.join("over.json"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    std::fs::write(&file, r#"{"stpes": 3}"#).unwrap();
    let out = vbpr()
        .args(["pretrain", "--dataset", "x", "--config"])
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("unknown key 'stpes'"), "{err}");
}

/// `$VBPR_CPU_KERNELS`: an unknown path or one this CPU lacks is a one-line error through the
/// binary, before any work; every path the CPU has runs an update and is named, with the CPU
/// and the update's GEMM FLOPs, in the bench's JSON line.
#[test]
fn a_forced_cpu_kernel_path_is_checked_at_start_up_and_named_by_the_bench() {
    use vbpr::device::CpuKernels;
    let run = |value: &str| {
        vbpr()
            .env("VBPR_CPU_KERNELS", value)
            .args([
                "bench",
                "--benches",
                "bc",
                "--batch-sizes",
                "4",
                "--steps",
                "1",
            ])
            .args(["--warmup", "0", "--load-shards", "0"])
            .output()
            .unwrap()
    };
    let out = run("sse9");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("VBPR_CPU_KERNELS=sse9") && err.contains("avx512, avx2, neon, portable"),
        "{err}"
    );
    // x86-64 has no NEON and aarch64 no AVX: one of the two is always missing.
    let missing = if cfg!(target_arch = "x86_64") {
        "neon"
    } else {
        "avx2"
    };
    let out = run(missing);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.lines().count() == 1 && err.contains("cannot run it"),
        "{err}"
    );
    for path in CpuKernels::supported() {
        let out = run(path.name());
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{}: {}",
            path.name(),
            String::from_utf8_lossy(&out.stderr)
        );
        let line: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
        assert_eq!(line["kernels"], path.name(), "{stdout}");
        assert_eq!(line["cpu"], vbpr::device::cpu_model().as_str(), "{stdout}");
        // BC at batch 4: at least the encoder's 39200×256 Linear forward, 2·4·39200·256 FLOPs.
        let gflop = line["gflop_per_update"].as_f64().unwrap();
        assert!(gflop > 2.0 * 4.0 * 39200.0 * 256.0 / 1e9, "{stdout}");
    }
}
