//! Training loops, each a workspace (set up, loop, finish): `pretrain` (a representation
//! objective on pixels), `agent_loop` (an offline agent on the pixel encoder, with the heads'
//! feature batches in `features`) and `state` (the D4RL half: BPR and TD3+BC on state). The
//! shared bookkeeping is `crate::schedule` and `crate::checkpoint`.

pub mod agent_loop;
pub mod features;
pub mod pretrain;
pub mod state;

pub use agent_loop::{train, EncoderChoice, TrainArgs, TrainSummary};
pub use pretrain::{pretrain, PretrainArgs, PretrainConfig, PretrainSummary};
