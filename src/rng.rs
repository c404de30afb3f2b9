//! Every seed in vbpr, in one place: the random streams of the run's own generators and the
//! environment seeds of every episode vbpr plays.
//!
//! Draws come from a `ChaCha8Rng` derived from `(run seed, stream id, index)` — e.g. the batch of
//! update `index` — so a resumed run redraws exactly what an uninterrupted one would have drawn,
//! and adding a consumer never shifts another's draws. Environment seeds are formulas of the run
//! seed and the episode's indices; each purpose owns a disjoint range, so no two episodes of
//! different runs, purposes or iterations share an environment (`tests/seeds.rs` checks it).

use anyhow::{bail, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Stream ids: one per purpose.
pub mod stream {
    /// Network initialisation (encoder, heads, predictor).
    pub const INIT: u64 = 1;
    /// The held-out batch the effective dimension is measured on.
    pub const HELD_BATCH: u64 = 2;
    /// Update `index`: batch indices, shifts, action noise.
    pub const TRAIN_STEP: u64 = 3;
    /// The built-in synthetic dataset.
    pub const SYNTHETIC: u64 = 4;
    /// A policy's own randomness in episode `index` (random actions, behaviour noise).
    pub const POLICY: u64 = 5;
    /// ARS iteration `index`: its random directions.
    pub const ARS: u64 = 11;
    /// The report's bootstrap resamples.
    pub const BOOTSTRAP: u64 = 12;
    /// SAC: the action of agent step `index`.
    pub const SAC_ACT: u64 = 21;
    /// SAC: the update after agent step `index` (batch, noise).
    pub const SAC_UPDATE: u64 = 22;
    /// SAC: network initialisation.
    pub const SAC_INIT: u64 = 23;
    /// Representation objectives' own draws at update `index` (negatives, goals, shifts).
    pub const OBJECTIVE: u64 = 31;

    /// Every id above, for the uniqueness test.
    pub const ALL: [u64; 11] = [
        INIT, HELD_BATCH, TRAIN_STEP, SYNTHETIC, POLICY, ARS, BOOTSTRAP, SAC_ACT, SAC_UPDATE,
        SAC_INIT, OBJECTIVE,
    ];
}

/// The generator for `(seed, stream, index)`.
pub fn rng_for(seed: u64, stream: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    rng.set_stream(index);
    rng
}

/// What an episode is played for; each purpose has its own range of environment seeds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EnvPurpose {
    /// `vbpr eval`, evaluation inside `vbpr train`, and `vbpr collect`: episode `e` of a run.
    Episode,
    /// ARS training: direction `k` (both signs) of iteration `i`.
    ArsRollout,
    /// ARS evaluation after iteration `i`, episode `e`.
    ArsEval,
    /// SAC training episode `e`.
    SacEpisode,
    /// SAC evaluation at agent step `s`, episode `e`.
    SacEval,
    /// `vbpr behaviour d4rl`: episode `e` of the dataset rollouts of policy `p` (1 expert,
    /// 2 medium).
    StateDataset,
}

/// Field widths of the seed layout: purpose tag in bits 56..60, run seed in bits 36..56,
/// the outer index (iteration, step) in bits 12..36, the inner index (episode, direction) below.
const RUN_BITS: u32 = 20;
const OUTER_BITS: u32 = 24;
const INNER_BITS: u32 = 12;

/// Largest episode count per run of `vbpr eval`/`collect` (the `Episode` formula's room).
pub const MAX_EPISODES: u64 = 10_000;

fn field(value: u64, bits: u32, what: &str) -> Result<u64> {
    if value >= 1 << bits {
        bail!(
            "{what} {value} is too large for vbpr's environment seeds (at most {})",
            (1u64 << bits) - 1
        );
    }
    Ok(value)
}

/// The environment seed of an episode.
///
/// `Episode` keeps vbpr's original formula `seed · 10 000 + e` (the seeds every shipped
/// evaluation and dataset used), valid for `e < 10 000` and `seed < 2^20`; it stays below 2^34.
/// The other purposes pack `(tag, seed, outer, inner)` into disjoint bit fields at 2^56 and
/// above, so they never meet `Episode` seeds or each other. The env server seeds dm_control with
/// the whole 64-bit value.
pub fn env_seed(purpose: EnvPurpose, seed: u64, outer: u64, inner: u64) -> Result<u64> {
    let seed = field(seed, RUN_BITS, "run seed")?;
    let tag = match purpose {
        EnvPurpose::Episode => {
            if outer != 0 {
                bail!("episode seeds have no outer index");
            }
            if inner >= MAX_EPISODES {
                bail!("episode {inner}: vbpr plays at most {MAX_EPISODES} episodes per run");
            }
            return Ok(seed * MAX_EPISODES + inner);
        }
        EnvPurpose::ArsRollout => 1,
        EnvPurpose::ArsEval => 2,
        EnvPurpose::SacEpisode => 3,
        EnvPurpose::SacEval => 4,
        EnvPurpose::StateDataset => 5,
    };
    let outer = field(outer, OUTER_BITS, "iteration/step")?;
    let inner = field(inner, INNER_BITS, "episode/direction")?;
    Ok((tag << 56) | (seed << (OUTER_BITS + INNER_BITS)) | (outer << INNER_BITS) | inner)
}

/// The environment seed of episode `e` of an eval/collect run with seed `seed`.
pub fn episode_seed(seed: u64, episode: u64) -> u64 {
    env_seed(EnvPurpose::Episode, seed, 0, episode)
        .expect("episode counts and seeds are checked when a run starts")
}

/// Check an eval/collect run's seed and episode count before it starts.
pub fn check_episodes(seed: u64, episodes: usize) -> Result<()> {
    if episodes > 0 {
        env_seed(EnvPurpose::Episode, seed, 0, episodes as u64 - 1)?;
    }
    Ok(())
}
