//! vbpr: offline reinforcement learning from pixels on V-D4RL, and the BPR paper's state-based
//! half on D4RL-format data.
//!
//! The modules follow the pipeline, each using only those below it: `device`, `rng`,
//! `metrics` (JSONL, mirrored into TensorBoard event files by `tensorboard`), `progress`, `schedule`, `stats`, `interrupt` (signals → a clean stop) at the bottom; `config` and `optim`; `checkpoint`
//! (and the run-folder names); `data` (dataset names → frame store → batches → tensors; state
//! datasets and their writer); `model` (encoders — pixel and state — heads, CPU kernels), `env`
//! (the env server, distractions, episodes) and `synthetic`; `objective` (BPR and the baselines
//! as one `PretrainObjective` trait, on pixels and on state, ζ); `agent` (DrQ+BC, DrQ+CQL, BC and
//! the trained policy; TD3+BC, CQL and EDAC on state); `behaviour` (ARS, SAC on state, D4RL's
//! dataset recipe); `eval` (policy kinds, evaluation, dataset collection); `train` (pretraining
//! and agent loops, pixel and state); `sweep` (methods, the grid, its listing, the runners);
//! `report` (the typed results, tables, figures); `demo`, `bench`, `export` (encoders and policies as safetensors for PyTorch); and `cli` on top. `device`
//! is the one place a backend and a CPU kernel path are chosen.

pub mod agent;
pub mod behaviour;
pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod config;
pub mod data;
pub mod demo;
pub mod device;
pub mod env;
pub mod eval;
pub mod export;
pub mod interrupt;
pub mod metrics;
pub mod model;
pub mod objective;
pub mod optim;
pub mod progress;
pub mod report;
pub mod rng;
pub mod run_folder;
pub mod schedule;
pub mod stats;
pub mod sweep;
pub mod synthetic;
pub mod tensorboard;
pub mod train;

/// vbpr's version, recorded in configs and dataset cards.
pub fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

/// mimalloc instead of glibc's malloc: the training loops allocate and free tensors of tens of
/// megabytes on every update, which glibc serves with fresh `mmap`s (page faults and zeroing on
/// every op; measured ~20% of a BPR update).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay` (its v3 `mi_option_e`, which libmimalloc-sys 0.1.49
/// builds), and its default in milliseconds (v3's `options.c`: 1000; the header's comment
/// still says 10).
const MI_OPTION_PURGE_DELAY: std::ffi::c_int = 15;
const MI_PURGE_DELAY_DEFAULT: std::ffi::c_long = 1000;

extern "C" {
    fn mi_option_get(option: std::ffi::c_int) -> std::ffi::c_long;
    fn mi_option_set(option: std::ffi::c_int, value: std::ffi::c_long);
}

/// Keep freed memory mapped for reuse instead of handing it back to the OS after mimalloc's
/// purge delay: an update frees and re-allocates the same tens of MB every ~0.1 s, and each
/// purge costs a later update a fault and a zeroed page per 4 KiB (CQL at batch 256: 7,673 page
/// faults in 33 updates → 986, 6.5% less CPU time, curves/bench/cpu-avx512-epyc-zen5-cql). Peak RSS is unchanged: it is the peak the run
/// reaches anyway. Left alone when `MIMALLOC_PURGE_DELAY` is set, or when the option does not
/// read its default (another mimalloc's numbering: the index would name another option).
/// Returns whether the delay was set.
pub fn keep_freed_memory() -> bool {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
        return false;
    }
    // SAFETY: plain reads and writes of mimalloc's option table (the allocator is linked).
    unsafe {
        if mi_option_get(MI_OPTION_PURGE_DELAY) != MI_PURGE_DELAY_DEFAULT {
            return false;
        }
        mi_option_set(MI_OPTION_PURGE_DELAY, -1);
        mi_option_get(MI_OPTION_PURGE_DELAY) == -1
    }
}

#[cfg(test)]
mod allocator_tests {
    use super::*;

    /// mimalloc reads `MIMALLOC_<OPTION>` the first time an option is asked for: a child test
    /// process started with MIMALLOC_PURGE_DELAY=37 must read 37 at our index — so the index
    /// names the purge delay — and leave it; one started without must read the default there
    /// and set it (a wrong default left every run purging, unnoticed, before this test).
    #[test]
    fn the_option_index_is_mimallocs_purge_delay_and_it_is_set() {
        match std::env::var("VBPR_PURGE_DELAY_CHILD").as_deref() {
            Ok("env") => {
                // SAFETY: a read of mimalloc's option table.
                assert_eq!(unsafe { mi_option_get(MI_OPTION_PURGE_DELAY) }, 37);
                assert!(!keep_freed_memory(), "MIMALLOC_PURGE_DELAY set: left alone");
                return;
            }
            Ok(_) => {
                // SAFETY: as above.
                let before = unsafe { mi_option_get(MI_OPTION_PURGE_DELAY) };
                assert_eq!(before, MI_PURGE_DELAY_DEFAULT);
                assert!(keep_freed_memory());
                // SAFETY: as above.
                assert_eq!(unsafe { mi_option_get(MI_OPTION_PURGE_DELAY) }, -1);
                return;
            }
            Err(_) => {}
        }
        for mode in ["env", "default"] {
            let mut child = std::process::Command::new(std::env::current_exe().unwrap());
            child
                .args([
                    "--exact",
                    "allocator_tests::the_option_index_is_mimallocs_purge_delay_and_it_is_set",
                    "--nocapture",
                ])
                .env("VBPR_PURGE_DELAY_CHILD", mode)
                .env_remove("MIMALLOC_PURGE_DELAY");
            if mode == "env" {
                child.env("MIMALLOC_PURGE_DELAY", "37");
            }
            let out = child.output().unwrap();
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success() && text.contains("1 passed"),
                "{mode} child: {text}{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
}
