//! Playing policies in dm_control: which policy (`policy_spec`), episodes on a pool of env
//! servers (`pool`), evaluation (`eval`) and dataset collection (`collect`).

pub mod collect;
// `eval/eval.rs` is `vbpr eval` itself, beside collection and the pool both use.
#[allow(clippy::module_inception)]
pub mod eval;
pub mod policy_spec;
pub mod pool;

pub use policy_spec::PolicySpec;
