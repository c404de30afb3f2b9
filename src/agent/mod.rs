//! Offline RL agents. On pixels: DrQ+BC (TD3+BC with DrQ augmentation), DrQ+CQL and BC on
//! encoder features, as V-D4RL runs them — the actor and critic they share are `model::heads`;
//! DrQ+BC's TD3+BC losses are `objective::td3bc` (SGI's goal-conditioned RL trains with them
//! too), DrQ+CQL's and BC's are in their own files; `agent` binds networks, optimizers and
//! settings into one update; `policy` is a trained agent acting in the environment. On state:
//! `state/` holds the D4RL half's backbones (TD3+BC, CQL, EDAC) and what they share.

// `agent/agent.rs` is the agent itself (drqv2.py's role), beside its losses.
#[allow(clippy::module_inception)]
pub mod agent;
pub mod bc;
pub mod config;
pub mod drqcql;
pub mod policy;
pub mod state;

pub use crate::model::heads::{Actor, Critic, HeadsConfig};
pub use agent::{features, features_of_bytes, Agent, ReprKind, UpdateNoise, UpdateStats};
pub use config::AgentConfig;

/// Which agent to train.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Drqbc,
    Drqcql,
    Bc,
}

impl Algo {
    pub fn name(self) -> &'static str {
        match self {
            Self::Drqbc => "drqbc",
            Self::Drqcql => "drqcql",
            Self::Bc => "bc",
        }
    }
}
