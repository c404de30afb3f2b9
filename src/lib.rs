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
