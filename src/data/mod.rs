//! Data layer: dataset names → shard files → a validated, contiguous `FrameStore` → batches.

pub mod augment;
pub mod frame_store;
#[cfg(not(feature = "gpu-tuned"))]
pub mod gpu_batch;
#[cfg(feature = "gpu-tuned")]
#[path = "gpu_batch_fused.rs"]
pub mod gpu_batch;
pub mod hdf5_shard;
pub mod memory;
pub mod names;
pub mod npz_episode;
pub mod shard;
pub mod state;
pub mod state_writer;
pub mod tensors;
pub mod writer;

/// What a dataset's observations are: V-D4RL frames or D4RL/Minari proprioceptive state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum ObsKind {
    /// V-D4RL frames (HDF5 shards or npz episodes).
    #[default]
    Pixels,
    /// Proprioceptive state: a D4RL HDF5 file or a Minari dataset.
    State,
}

pub use augment::{random_shift_cpu, random_shift_tensor, sample_shifts, Shift};
pub use frame_store::{Batch, FrameStore, Frames, StoreOptions};
pub use memory::parse_bytes;
pub use names::{resolve_dataset, DatasetSpec, ShardFormat};
