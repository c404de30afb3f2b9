//! Seeded random streams. Every random draw in vbpr comes from a `ChaCha8Rng` derived from the
//! run seed and a purpose-specific stream id, so a resumed run redraws exactly what an
//! uninterrupted one would have drawn.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Stream ids: one per purpose, so that adding a consumer never shifts another's draws.
pub mod stream {
    pub const INIT: u64 = 1;
    pub const HELD_BATCH: u64 = 2;
    pub const TRAIN_STEP: u64 = 3;
    pub const SYNTHETIC: u64 = 4;
    pub const POLICY: u64 = 5;
}

/// The generator for `(seed, stream, index)`, e.g. the batch of update `index`.
pub fn rng_for(seed: u64, stream: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    rng.set_stream(index);
    rng
}
