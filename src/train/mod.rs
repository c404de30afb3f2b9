//! Training loops, each a workspace (set up, loop, finish): `pretrain` (the representation
//! objective) and `agent_loop` (an offline agent on the encoder), with the heads' feature batches
//! in `features` the shared bookkeeping is `crate::schedule`.

pub mod agent_loop;
pub mod features;
pub mod pretrain;

pub use agent_loop::{train, EncoderChoice, TrainArgs, TrainSummary};
pub use pretrain::{pretrain, PretrainArgs, PretrainConfig, PretrainSummary};
