//! Training objectives and representation diagnostics.

pub mod bpr;
pub mod effective_dim;

pub use bpr::bpr_loss;
pub use effective_dim::{effective_dimension, paper_zeta, rank, singular_values, Rank};
