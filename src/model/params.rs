//! Whole-module parameter operations shared by the agents and the pretraining objectives:
//! untracked copies (targets, frozen encoders), Polyak / EMA averaging and the target network
//! type, and an agent's checkpoint contents listed once ([`CheckpointParts`]).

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

/// A target network: an untracked copy of an online module that follows it by Polyak
/// averaging. [`Target::polyak_from`] moves the target through the mix and back (moved, its
/// parameters are held once and mixed in place; a clone would leave every buffer shared and the
/// mix would write each one afresh); [`Target::take`] / [`Target::put`] do the same around a mix
/// run on another thread.
pub struct Target<M>(Option<M>);

impl<M: Module> Target<M> {
    /// A target starting as an untracked copy of `online`.
    pub fn copy_of(online: &M) -> Self {
        Target(Some(detached_copy(online)))
    }

    /// target ← τ·online + (1 − τ)·target.
    pub fn polyak_from(&mut self, online: &M, tau: f64) {
        let target = self.take();
        self.put(polyak(target, online, tau));
    }

    /// The target moved out (for a mix on another thread); [`Target::put`] puts it back.
    pub fn take(&mut self) -> M {
        self.0.take().expect("a target between mixes")
    }

    pub fn put(&mut self, target: M) {
        self.0 = Some(target);
    }

    /// The module itself, for a checkpoint to write or read in place.
    pub fn module_mut(&mut self) -> &mut M {
        self.0.as_mut().expect("a target between mixes")
    }
}

impl<M: Module> std::ops::Deref for Target<M> {
    type Target = M;
    fn deref(&self) -> &M {
        self.0.as_ref().expect("a target between mixes")
    }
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

/// What an agent's checkpoint holds, walked once: each agent lists its parts in one
/// `parts` method, and saving and loading are two walks of that list ([`SaveParts`],
/// [`LoadParts`]), so the two can never disagree.
pub trait CheckpointParts {
    /// A trained module and its optimizer, as `<name>.bpk` and `<name>_optim.bpk`.
    fn trained<M: burn::module::Module>(
        &mut self,
        name: &str,
        part: &mut crate::optim::Trained<M>,
    ) -> anyhow::Result<()>;
    /// A target network as `<name>.bpk` (loaded untracked); `legacy` are names older
    /// checkpoints wrote it under, read when `<name>.bpk` is missing.
    fn target<M: burn::module::Module>(
        &mut self,
        name: &str,
        legacy: &[&str],
        part: &mut Target<M>,
    ) -> anyhow::Result<()>;
}

/// Saving: each part into `self.0`.
pub struct SaveParts<'a>(pub &'a std::path::Path);

impl CheckpointParts for SaveParts<'_> {
    fn trained<M: burn::module::Module>(
        &mut self,
        name: &str,
        part: &mut crate::optim::Trained<M>,
    ) -> anyhow::Result<()> {
        let (module, optim) = part.parts_mut();
        crate::checkpoint::save_module(module, self.0, name)?;
        crate::checkpoint::save_optim(optim, self.0, name)
    }
    fn target<M: burn::module::Module>(
        &mut self,
        name: &str,
        _legacy: &[&str],
        part: &mut Target<M>,
    ) -> anyhow::Result<()> {
        crate::checkpoint::save_module(part.module_mut(), self.0, name)
    }
}

/// Loading: each part from `self.0`, in place.
pub struct LoadParts<'a>(pub &'a std::path::Path);

impl CheckpointParts for LoadParts<'_> {
    fn trained<M: burn::module::Module>(
        &mut self,
        name: &str,
        part: &mut crate::optim::Trained<M>,
    ) -> anyhow::Result<()> {
        let (module, optim) = part.parts_mut();
        *module = crate::checkpoint::load_module(module.clone(), self.0, name)?;
        let held = std::mem::replace(optim, crate::optim::adam(1e-8));
        *optim = crate::checkpoint::load_optim(held, self.0, name)?;
        Ok(())
    }
    fn target<M: burn::module::Module>(
        &mut self,
        name: &str,
        legacy: &[&str],
        part: &mut Target<M>,
    ) -> anyhow::Result<()> {
        let file = std::iter::once(&name)
            .chain(legacy)
            .find(|n| self.0.join(format!("{n}.bpk")).is_file())
            .unwrap_or(&name);
        let module = part.module_mut();
        *module = detached_copy(&crate::checkpoint::load_module(
            module.clone(),
            self.0,
            file,
        )?);
        Ok(())
    }
}
