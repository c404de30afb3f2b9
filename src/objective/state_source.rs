//! Where the state objectives draw their batches: the dataset's transitions as tables of
//! normalised states, next states and actions (row i: s_i, s'_i, a_i, built as
//! `d4rl.qlearning_dataset` builds them, so no row crosses an episode end), rows drawn
//! uniformly — the pixel objectives' `BatchSource`, on state.

use crate::data::tensors::matrix;
use burn::tensor::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// `size` row indices drawn uniformly from `0..n` (every state batch, pretraining or agent).
pub fn batch_rows(n: usize, size: usize, rng: &mut impl Rng) -> Vec<usize> {
    (0..size).map(|_| rng.random_range(0..n)).collect()
}

/// Rows `rows` of a row-major table of width `d`.
pub fn gather(table: &[f32], d: usize, rows: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows.len() * d);
    for &r in rows {
        out.extend_from_slice(&table[r * d..][..d]);
    }
    out
}

pub struct StateSource<'a> {
    pub states: &'a [f32],
    pub next_states: &'a [f32],
    pub actions: &'a [f32],
    pub obs_dim: usize,
    pub action_dim: usize,
    pub batch_size: usize,
    pub device: &'a Device,
}

impl StateSource<'_> {
    pub fn len(&self) -> usize {
        self.actions.len() / self.action_dim.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A batch's row indices, uniform over the transitions.
    pub fn rows(&self, rng: &mut ChaCha8Rng) -> Vec<usize> {
        batch_rows(self.len(), self.batch_size, rng)
    }

    /// Rows `rows` of a row-major table of width `d`, as a (B, d) tensor.
    fn gather(&self, table: &[f32], d: usize, rows: &[usize]) -> Tensor<2> {
        matrix(&gather(table, d, rows), rows.len(), d, self.device)
    }

    /// (s, a) of a batch (BPR's).
    pub fn states_actions(&self, rng: &mut ChaCha8Rng) -> (Tensor<2>, Tensor<2>) {
        let rows = self.rows(rng);
        (
            self.gather(self.states, self.obs_dim, &rows),
            self.gather(self.actions, self.action_dim, &rows),
        )
    }

    /// (s, s', a) of a batch (the inverse model's).
    pub fn transitions(&self, rng: &mut ChaCha8Rng) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
        let rows = self.rows(rng);
        (
            self.gather(self.states, self.obs_dim, &rows),
            self.gather(self.next_states, self.obs_dim, &rows),
            self.gather(self.actions, self.action_dim, &rows),
        )
    }
}
