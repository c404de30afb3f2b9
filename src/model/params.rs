//! Whole-module parameter operations shared by the agents and the pretraining objectives:
//! untracked copies (targets, frozen encoders) and Polyak / EMA averaging.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// An untracked copy of a module: every parameter's current value, not requiring grad, in a
/// parameter of its own. Two look-alikes are wrong in burn 0.22: `module.clone().no_grad()` —
/// for parameters whose initialisation is still pending (fresh bias and LayerNorm parameters,
/// just-loaded modules) the flag lives in state shared with the original, which then stops
/// training too; and parameters made of `.detach()`ed values — every op on them is then kept
/// in an autodiff graph that nothing frees (~85 MB per update of a frozen encoder at batch 32).
pub fn detached_copy<M: Module>(module: &M) -> M {
    struct Untracked;
    impl ModuleMapper for Untracked {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            Param::initialized(param.id, param.val().set_require_grad(false))
        }
    }
    module.clone().map(&mut Untracked)
}

/// `polyak` on the target in `slot`, moved out of it for the mix (`stand_in`, a module sharing
/// none of its buffers, holds the place meanwhile), as `optim::step_in_place` does for a step:
/// moved, its parameters are held once and mixed in place; a clone would leave every buffer
/// shared, and the mix would then write each one afresh.
pub fn polyak_in_place<M: Module>(slot: &mut M, online: &M, tau: f64, stand_in: M) {
    let target = std::mem::replace(slot, stand_in);
    *slot = polyak(target, online, tau);
}

/// Polyak averaging: `target ← τ·online + (1 − τ)·target`, parameter by parameter.
pub fn polyak<M: Module>(target: M, online: &M, tau: f64) -> M {
    struct Collect(Vec<Tensor<1>>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val().detach();
            let n = t.shape().num_elements();
            self.0.push(t.reshape([n]));
        }
    }
    struct Mix {
        online: std::vec::IntoIter<Tensor<1>>,
        tau: f64,
    }
    impl ModuleMapper for Mix {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let src = self
                .online
                .next()
                .expect("target and online modules have the same parameters");
            let tau = self.tau;
            param.map(|t| {
                let src = src.reshape(t.dims());
                // `t` handed over whole: held once, the mix runs in place.
                if crate::device::is_flex(&t.device()) && crate::device::is_flex(&src.device()) {
                    crate::optim::mix_in_place(t, src, tau).expect("both on flex")
                } else {
                    (t.mul_scalar(1.0 - tau) + src.mul_scalar(tau)).detach()
                }
            })
        }
    }
    let mut collect = Collect(Vec::new());
    online.visit(&mut collect);
    detached_copy(&target.map(&mut Mix {
        online: collect.0.into_iter(),
        tau,
    }))
}
