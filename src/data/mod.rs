//! Data layer: dataset names → shard files → a validated, contiguous `FrameStore` → batches.

pub mod augment;
pub mod catalogue;
pub mod download;
pub mod frame_store;
#[cfg(not(feature = "gpu-tuned"))]
pub mod gpu_batch;
#[cfg(feature = "gpu-tuned")]
#[path = "gpu_batch_fused.rs"]
pub mod gpu_batch;
pub mod hdf5_shard;
pub mod memory;
pub mod minari_writer;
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

impl ObsKind {
    pub fn name(self) -> &'static str {
        match self {
            ObsKind::Pixels => "pixels",
            ObsKind::State => "state",
        }
    }

    /// What a dataset name says it holds, where it says: a D4RL name (`hopper-medium-v2`: V-D4RL
    /// names have no `-`), a Minari id (`mujoco/hopper/expert-v0`), a D4RL `.hdf5` file or a
    /// Minari dataset folder are state; a folder of shards is pixels; a V-D4RL name says
    /// nothing here (None: pixels by default).
    pub fn of_dataset(name: &str) -> Option<ObsKind> {
        let path = std::path::Path::new(name);
        if path.is_file() {
            return (path.extension().is_some_and(|e| e == "hdf5")).then_some(ObsKind::State);
        }
        if path.is_dir() {
            let minari = ["data/main_data.hdf5", "main_data.hdf5"]
                .iter()
                .any(|f| path.join(f).is_file());
            return Some(if minari {
                ObsKind::State
            } else {
                ObsKind::Pixels
            });
        }
        let versioned = |s: &str| {
            s.rsplit_once("-v").is_some_and(|(head, v)| {
                !head.is_empty() && !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit())
            })
        };
        let parts: Vec<&str> = name.split('/').collect();
        match parts[..] {
            [one] if one.contains('-') && versioned(one) => Some(ObsKind::State),
            [ns, _, last] if !ns.is_empty() && !ns.starts_with('.') && versioned(last) => {
                Some(ObsKind::State)
            }
            _ => None,
        }
    }

    /// The kind a command works on: `--obs` when given (refused when the name says the other
    /// kind), else what the name says, else pixels.
    pub fn resolve(flag: Option<ObsKind>, dataset: &str) -> anyhow::Result<ObsKind> {
        match (flag, ObsKind::of_dataset(dataset)) {
            (Some(f), Some(named)) if f != named => anyhow::bail!(
                "dataset '{dataset}' holds {} (its name says so), but --obs {} was given; drop --obs or name a {} dataset",
                named.name(),
                f.name(),
                f.name()
            ),
            (Some(f), _) => Ok(f),
            (None, Some(named)) => Ok(named),
            (None, None) => Ok(ObsKind::Pixels),
        }
    }
}

pub use augment::{random_shift_cpu, random_shift_tensor, sample_shifts, Shift};
pub use frame_store::{Batch, FrameStore, Frames, StoreOptions};
pub use memory::parse_bytes;
pub use names::{resolve_dataset, DatasetSpec, ShardFormat};

#[cfg(test)]
mod obs_tests {
    use super::ObsKind;

    #[test]
    fn a_dataset_name_says_which_half_it_is() {
        for name in [
            "halfcheetah-medium-expert-v2",
            "hopper-medium-v5",
            "mujoco/halfcheetah/expert-v0",
            "D4RL/door/human-v2",
        ] {
            assert_eq!(ObsKind::of_dataset(name), Some(ObsKind::State), "{name}");
        }
        for name in [
            "cheetah_run_medium_expert",
            "walker_walk_random_64px",
            "distracting_cheetah_run_medium_expert_easy",
        ] {
            assert_eq!(ObsKind::of_dataset(name), None, "{name}");
        }
        assert_eq!(
            ObsKind::resolve(None, "cheetah_run_medium").unwrap(),
            ObsKind::Pixels
        );
        assert_eq!(
            ObsKind::resolve(None, "hopper-medium-v2").unwrap(),
            ObsKind::State
        );
        assert_eq!(
            ObsKind::resolve(Some(ObsKind::State), "hopper-medium-v2").unwrap(),
            ObsKind::State
        );
        let err = ObsKind::resolve(Some(ObsKind::Pixels), "hopper-medium-v2").unwrap_err();
        assert!(err.to_string().contains("holds state"), "{err}");
    }
}
