//! Training loops, each a workspace (set up, loop, finish): `pretrain` (a representation
//! objective on pixels), `agent_loop` (an offline agent on the pixel encoder, with the heads'
//! feature batches in `features`), `state` (the D4RL half's backbones, TD3+BC / CQL / EDAC,
//! through `agent::state::StateLearner`) and `state_pretrain` (BPR, inverse, HOMER on state),
//! with their settings in `state_settings` and their run folder in `run_folder`. The shared
//! bookkeeping is `crate::schedule` and `crate::checkpoint`.

pub mod agent_loop;
pub mod features;
pub mod pretrain;
pub mod run_folder;
pub mod state;
pub mod state_inputs;
pub mod state_lines;
pub mod state_pretrain;
pub mod state_settings;

pub use agent_loop::{train, EncoderChoice, TrainArgs, TrainSummary};
pub use pretrain::{pretrain, PretrainArgs, PretrainConfig, PretrainSummary};

#[cfg(test)]
mod tests {
    use serde_json::Value;

    fn keys(v: &Value) -> Vec<String> {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    }

    /// The configs that flatten their shared settings (`config::Cadence`, `RankSettings`) can
    /// not deny unknown fields: a key in a shipped file that the struct lacks would be dropped
    /// unseen. Every shipped key must be one the struct writes back, and the other way round.
    #[test]
    fn shipped_config_keys_are_the_structs_keys() {
        use crate::agent::{AgentConfig, Algo};
        let written = [
            (
                "pretrain",
                serde_json::to_value(super::PretrainConfig::default()),
            ),
            (
                "pretrain-state",
                serde_json::to_value(super::state::StatePretrainConfig::load(None).unwrap()),
            ),
            (
                "drqbc",
                serde_json::to_value(AgentConfig::defaults(Algo::Drqbc)),
            ),
            (
                "drqcql",
                serde_json::to_value(AgentConfig::defaults(Algo::Drqcql)),
            ),
            ("bc", serde_json::to_value(AgentConfig::defaults(Algo::Bc))),
        ];
        for (name, value) in written {
            let shipped = crate::config::shipped_value(name).unwrap();
            assert_eq!(keys(&shipped), keys(&value.unwrap()), "configs/{name}.json");
        }
        // And a stray key in a shipped-style file is refused, naming it.
        let dir = std::env::temp_dir().join(format!("vbpr-cadence-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("c.json");
        std::fs::write(&file, r#"{"zeta_evrey": 5}"#).unwrap();
        let err = format!(
            "{:#}",
            super::PretrainConfig::load(Some(&file)).unwrap_err()
        );
        assert!(err.contains("zeta_evrey"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
