//! `vbpr download`: a dataset fetched by the name the other commands take, into the folder they
//! look in. Three sources, each from its own host:
//!
//! - a **V-D4RL** name (`cheetah_run_medium_expert`, `walker_walk_random_64px`,
//!   `distracting_cheetah_medium_expert_easy`): the files of that folder of the Hugging Face
//!   dataset repo `conglu/vd4rl` (the mirror torchrl's loader reads), into the data root's
//!   V-D4RL layout ([`vd4rl`]);
//! - a **D4RL** name (`halfcheetah-medium-expert-v2`): the file D4RL's own `infos.py` names,
//!   into `$D4RL_DATASET_DIR` (else `~/.d4rl/datasets`) ([`d4rl`]);
//! - a **Minari** id (`mujoco/halfcheetah/expert-v0`): the dataset's folder from Minari's remote
//!   (`$MINARI_REMOTE`, default `hf://farama-minari`: one hub dataset repo per namespace), into
//!   `$MINARI_DATASETS_PATH` (else `~/.minari/datasets`) the way `minari download` lays it out
//!   ([`minari`]).
//!
//! The hub's address is `$HF_ENDPOINT` (its own convention; default `https://huggingface.co`),
//! with `$HF_TOKEN` sent when set; D4RL's host is `$VBPR_D4RL_URL`.
//!
//! A download a person can trust on a bad connection: at most `--jobs` files in flight, one bar
//! for the whole dataset (bytes, rate, ETA, files done) and one per file; bytes go to
//! `<file>.part` and the file takes its final name only once complete, as long as the host
//! said, and equal to the hub's checksum (LFS sha256, or git's blob sha1 for small files) — a
//! half-written or corrupt file never carries it; a `.part` left by a Ctrl-C or a dropped
//! connection is resumed with an HTTP Range request; a stalled read times out
//! (`$VBPR_DOWNLOAD_TIMEOUT` seconds, default 60) and is retried with backoff
//! (`$VBPR_DOWNLOAD_RETRIES`, default 3); a file already complete is not fetched again.

pub mod checksum;
pub mod d4rl;
mod engine;
mod http;
pub mod hub;
pub mod minari;
pub mod proxy;
pub mod record;
pub mod space;
mod transfer;
pub mod vd4rl;

pub use crate::data::catalogue::Source;
use crate::data::catalogue::{d4rl_base_url, d4rl_names};
pub use checksum::Checksum;
pub use engine::{fetch_all, FetchOptions, Outcome};
pub(crate) use http::{failure, request, Failure};
pub use http::{NotFound, WaitFirst};
pub(crate) use transfer::part_path;

use anyhow::Result;
use std::path::{Path, PathBuf};

/// One file to fetch: where from, where to, and what the host says it is.
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteFile {
    pub url: String,
    pub dest: PathBuf,
    /// The size the host lists (the hub does; D4RL's host says it only when asked).
    pub size: Option<u64>,
    pub checksum: Option<Checksum>,
    /// Sent as `Authorization: Bearer` (the hub's `$HF_TOKEN`).
    pub token: Option<String>,
    /// Who serves it: what its refusals mean.
    pub host: Host,
}

/// The hosts vbpr downloads from, for what their answers mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Host {
    /// A Hugging Face hub (V-D4RL's mirror, Minari's remote): a 401/403 is about a token.
    Hub,
    /// D4RL's own host: it answers 403 while it is down (D4RL issue #244), so a 403 is retried.
    D4rl,
}

impl Host {
    pub fn name(self) -> &'static str {
        match self {
            Host::Hub => "the hub",
            Host::D4rl => "D4RL's host",
        }
    }
}

/// What `vbpr download --dataset NAME` fetches: the files, and the commands that read them.
#[derive(Clone, Debug)]
pub struct Plan {
    pub files: Vec<RemoteFile>,
    /// Where the dataset lands (the folder the other commands resolve the name to).
    pub dataset_dir: PathBuf,
    /// The command that reads it once downloaded.
    pub next: String,
    /// What a user should know about this copy of the dataset.
    pub warning: Option<String>,
}

/// The plan for dataset `name` (`data_dir`: the folder its source's files go under).
pub fn plan(name: &str, data_dir: Option<&Path>) -> Result<Plan> {
    match Source::of(name)? {
        Source::D4rl => d4rl::plan(name, data_dir, &d4rl_base_url()),
        Source::VD4rl => vd4rl::plan(name, data_dir, &hub::Hub::from_env()?),
        Source::Minari => minari::plan(name, data_dir, &hub::Hub::from_env()?),
    }
}

/// The names `source` can download (V-D4RL's and Minari's as their hosts list them now).
pub fn list(source: Source) -> Result<Vec<String>> {
    match source {
        Source::D4rl => Ok(d4rl_names()),
        Source::VD4rl => vd4rl::list(&hub::Hub::from_env()?),
        Source::Minari => minari::list(&hub::Hub::from_env()?),
    }
}
