//! Behaviour policies trained on proprioceptive state (no rendering), to generate V-D4RL-style
//! datasets: Augmented Random Search (the default; practical on 2 CPU cores).

pub mod ars;
pub mod linear;

pub use linear::LinearPolicy;
