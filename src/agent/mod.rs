//! Offline RL agents on encoder features: DrQ+BC (TD3+BC with DrQ augmentation), DrQ+CQL and
//! BC, as V-D4RL runs them. `networks` holds the actor and critic they share; each algorithm's
//! losses are in its own file; the training loop is `crate::train::agent_loop`.

pub mod bc;
pub mod drqbc;
pub mod drqcql;
pub mod networks;

pub use networks::{Actor, Critic, HeadsConfig};

/// Which agent to train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Drqbc,
    Drqcql,
    Bc,
}

impl std::str::FromStr for Algo {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Self> {
        Ok(match s {
            "drqbc" => Self::Drqbc,
            "drqcql" => Self::Drqcql,
            "bc" => Self::Bc,
            other => anyhow::bail!("unknown algo '{other}': expected drqbc, drqcql or bc"),
        })
    }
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
