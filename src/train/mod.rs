//! Training loops. `pretrain` is BPR's first stage; the agents (DrQ+BC, DrQ+CQL) build on the
//! same checkpoint and batch helpers.

pub mod agent_loop;
pub mod checkpoint;
pub mod pretrain;
pub mod tensors;

pub use pretrain::{pretrain, PretrainArgs, PretrainSummary};
