//! vbpr: offline reinforcement learning from pixels on V-D4RL.
//!
//! The modules follow the pipeline: `data` (datasets → frame store → batches) → `model`
//! (encoder, predictor) → `objective` (BPR loss, effective dimension) → `train` (the
//! pretraining loop, checkpoints) → `report`-style output through `metrics`. `device` is the one
//! place where a backend is chosen; everything else takes a `burn::tensor::Device`.

pub mod agent;
pub mod behaviour;
pub mod bench;
pub mod config;
pub mod data;
pub mod demo;
pub mod device;
pub mod env;
pub mod metrics;
pub mod model;
pub mod objective;
pub mod progress;
pub mod report;
pub mod rng;
pub mod synthetic;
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
