//! Training objectives and representation diagnostics. BPR (`bpr.rs`) and, to compare as the
//! BPR paper does (its Figure 4), the baselines it pretrains the same encoder with: the
//! time-contrastive HOMER (k = 1) and DRIML (k = 5) (`contrastive.rs`), CURL (`curl.rs`), an
//! inverse model (`inverse.rs`) and SGI (`sgi.rs`, whose goal-conditioned RL trains with
//! TD3+BC's losses, `td3bc.rs`, which DrQ+BC's agent uses too).

pub mod bpr;
pub mod bpr_state;
pub mod contrastive;
pub mod curl;
pub mod effective_dim;
pub mod inverse;
pub mod sgi;
pub mod td3bc;

pub use bpr::bpr_loss;
pub use effective_dim::{effective_dimension, paper_zeta, rank, singular_values, Rank};

use serde::{Deserialize, Serialize};

/// The representation objective `vbpr pretrain --objective` trains the encoder with.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Behavior Prior Representation: predict the direction of the dataset's action.
    #[default]
    Bpr,
    /// DRIML: InfoNCE between (s_t, a_t) and s_{t+5}.
    Driml,
    /// HOMER: InfoNCE between (s_t, a_t) and s_{t+1}.
    Homer,
    /// CURL: contrast two shifts of one observation against an EMA key encoder.
    Curl,
    /// Inverse model: predict a_t from (s_t, s_{t+1}).
    Inverse,
    /// SGI: self-prediction + inverse model + goal-conditioned RL (TD3 twin critic, TD3+BC actor).
    Sgi,
}

impl Objective {
    pub fn name(self) -> &'static str {
        match self {
            Objective::Bpr => "bpr",
            Objective::Driml => "driml",
            Objective::Homer => "homer",
            Objective::Curl => "curl",
            Objective::Inverse => "inverse",
            Objective::Sgi => "sgi",
        }
    }

    /// How many steps ahead the second observation of a sample lies, for the objectives that
    /// pair two time steps of an episode.
    pub fn ahead(self) -> Option<usize> {
        match self {
            Objective::Homer | Objective::Inverse | Objective::Sgi => Some(1),
            Objective::Driml => Some(5),
            Objective::Bpr | Objective::Curl => None,
        }
    }
}
