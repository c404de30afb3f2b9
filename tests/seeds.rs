//! Every seed comes from `vbpr::rng`: stream ids are distinct, and the environment seeds of
//! different purposes, run seeds and indices never coincide over the ranges vbpr uses.

use std::collections::HashSet;
use vbpr::rng::{env_seed, episode_seed, rng_for, stream, EnvPurpose};

#[test]
fn stream_ids_are_distinct_and_give_distinct_generators() {
    let ids: HashSet<u64> = stream::ALL.iter().copied().collect();
    assert_eq!(ids.len(), stream::ALL.len(), "a stream id is used twice");
    use rand::RngCore;
    let mut firsts = HashSet::new();
    for seed in 0..64u64 {
        for &s in &stream::ALL {
            assert!(
                firsts.insert(rng_for(seed, s, 0).next_u64()),
                "seed {seed} stream {s} repeats another generator"
            );
        }
    }
}

#[test]
fn episode_seeds_keep_vbprs_original_formula() {
    // Every shipped evaluation and dataset used seed · 10 000 + episode.
    assert_eq!(episode_seed(0, 7), 7);
    assert_eq!(episode_seed(3, 12), 30_012);
    assert!(env_seed(EnvPurpose::Episode, 0, 0, 10_000).is_err());
    assert!(vbpr::rng::check_episodes(1, 10_000).is_ok());
    assert!(vbpr::rng::check_episodes(1, 10_001).is_err());
}

#[test]
fn environment_seeds_never_collide_across_purposes_seeds_and_indices() {
    let mut seen: HashSet<u64> = HashSet::new();
    let mut add = |p: EnvPurpose, seed: u64, outer: u64, inner: u64| {
        let v = env_seed(p, seed, outer, inner).unwrap();
        assert!(
            seen.insert(v),
            "{p:?} seed {seed} ({outer}, {inner}) collides: {v}"
        );
    };
    for seed in 0..3 {
        for e in 0..200 {
            add(EnvPurpose::Episode, seed, 0, e);
            add(EnvPurpose::SacEpisode, seed, 0, e);
        }
        for it in (0..3000).step_by(37) {
            for k in 0..32 {
                add(EnvPurpose::ArsRollout, seed, it, k);
            }
            for e in 0..4 {
                add(EnvPurpose::ArsEval, seed, it, e);
            }
        }
        for step in (0..200_000).step_by(2500) {
            for e in 0..5 {
                add(EnvPurpose::SacEval, seed, step, e);
            }
        }
        for policy in 1..=2 {
            for e in 0..100 {
                add(EnvPurpose::StateDataset, seed, policy, e);
            }
        }
    }
    // The collision the old formulas had: ARS eval seeds of seed 1 at iteration 0 were those of
    // seed 0 at iteration 1000.
    assert_ne!(
        env_seed(EnvPurpose::ArsEval, 1, 0, 0).unwrap(),
        env_seed(EnvPurpose::ArsEval, 0, 1000, 0).unwrap()
    );
    // Indices beyond a field's width are refused instead of wrapping into another's range.
    assert!(env_seed(EnvPurpose::ArsRollout, 0, 0, 1 << 12).is_err());
    assert!(env_seed(EnvPurpose::SacEval, 0, 1 << 24, 0).is_err());
    assert!(env_seed(EnvPurpose::SacEval, 1 << 20, 0, 0).is_err());
}
