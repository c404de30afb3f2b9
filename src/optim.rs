//! Adam, fused on the CPU.
//!
//! burn's Adam updates each parameter with about ten tensor operations, each allocating and
//! writing a tensor the size of the parameter; for the encoder's 39200×256 Linear that is ~70 ms
//! per update on 2 cores — a third of a batch-32 BPR update. On flex this optimizer does the same
//! arithmetic, in the same order and in f32 (so the numbers are burn's, bit for bit), in one
//! parallel pass that updates the moments in place. On other backends it is burn's Adam. The
//! state is burn's `AdamState`, so checkpoints have the same records either way.

use crate::device::flex_tensor;
use burn::backend::flex::FlexTensor;
use burn::backend::Flex;
use burn::optim::{
    Adam, AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer,
};
use burn::tensor::{Device, Tensor};
use rayon::prelude::*;

/// A module that moves through each update: a clone would share every parameter buffer with
/// the one kept, and Adam could not update them in place. Always `Some` between updates, so no
/// caller builds a stand-in module to hold its place.
pub struct Moving<M>(Option<M>);

impl<M: burn::module::Module> Moving<M> {
    pub fn new(m: M) -> Self {
        Moving(Some(m))
    }
    pub fn get(&self) -> &M {
        self.0
            .as_ref()
            .expect("the model is back after every update")
    }
    pub fn get_mut(&mut self) -> &mut M {
        self.0
            .as_mut()
            .expect("the model is back after every update")
    }
    /// Run `f` on the module moved out, and keep what it returns.
    pub fn update<T>(&mut self, f: impl FnOnce(M) -> (M, T)) -> T {
        let (m, t) = f(self.0.take().expect("the model is back after every update"));
        self.0 = Some(m);
        t
    }
    /// One step of `optim` (owned elsewhere: a pretraining loop's) at `lr`, in place.
    pub fn step(
        &mut self,
        optim: &mut ModuleOptimizer,
        lr: f64,
        grads: burn::optim::GradientsParams,
    ) {
        self.update(|m| (optim.step(lr, m, grads), ()));
    }
}

impl<M: burn::module::Module> std::ops::Deref for Moving<M> {
    type Target = M;
    fn deref(&self) -> &M {
        self.get()
    }
}

/// A module with the optimizer that trains it and its learning rate. [`Trained::step`] moves
/// the module through the optimizer and back ([`Moving`]): its parameter buffers are held once
/// and updated in place (stepping a clone would leave every buffer shared with the module still
/// held, and the fused Adam would then write the new values to fresh ones).
pub struct Trained<M> {
    module: Moving<M>,
    optim: ModuleOptimizer,
    pub lr: f64,
}

impl<M: burn::module::Module> Trained<M> {
    pub fn new(module: M, optim: ModuleOptimizer, lr: f64) -> Self {
        Trained {
            module: Moving::new(module),
            optim,
            lr,
        }
    }

    /// One optimizer step at the module's learning rate.
    pub fn step(&mut self, grads: burn::optim::GradientsParams) {
        let lr = self.lr;
        self.step_at(lr, grads);
    }

    /// One optimizer step at `lr` (a schedule's rate for this update).
    pub fn step_at(&mut self, lr: f64, grads: burn::optim::GradientsParams) {
        self.module.step(&mut self.optim, lr, grads);
    }

    pub fn module(&self) -> &M {
        self.module.get()
    }

    /// The module and its optimizer, for a checkpoint to write or read in place.
    pub fn parts_mut(&mut self) -> (&mut M, &mut ModuleOptimizer) {
        (self.module.get_mut(), &mut self.optim)
    }
}

impl<M: burn::module::Module> std::ops::Deref for Trained<M> {
    type Target = M;
    fn deref(&self) -> &M {
        self.module()
    }
}

/// β₁, β₂ as PyTorch's and burn's defaults.
const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;

/// An Adam optimizer over a whole module with PyTorch's β and the given ε.
pub fn adam(epsilon: f64) -> ModuleOptimizer {
    ModuleOptimizer::from(FusedAdam {
        epsilon: epsilon as f32,
        fallback: AdamConfig::new()
            .with_beta_1(BETA_1)
            .with_beta_2(BETA_2)
            .with_epsilon(epsilon as f32)
            .build(),
    })
}

/// The per-element arithmetic of one Adam step (burn's, in its order).
#[derive(Clone, Copy)]
struct Step {
    first: bool,
    combined: f32,
    eps: f32,
    lr: f32,
}

impl Step {
    #[inline(always)]
    fn body(self, params: Params, m: &mut [f32], v: &mut [f32], g: &[f32]) {
        let (c, e, lr) = (self.combined, self.eps, self.lr);
        let moments = |m: &mut f32, v: &mut f32, g: f32| {
            if self.first {
                *m = g * (1.0 - BETA_1);
                *v = (g * g) * (1.0 - BETA_2);
            } else {
                *m = *m * BETA_1 + g * (1.0 - BETA_1);
                *v = *v * BETA_2 + (g * g) * (1.0 - BETA_2);
            }
        };
        match params {
            Params::InPlace(p) => {
                for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                    moments(m, v, g);
                    *p -= (*m * c) / (v.sqrt() + e) * lr;
                }
            }
            Params::Fresh { out, old } => {
                for ((((p, &old), m), v), &g) in out
                    .iter_mut()
                    .zip(old)
                    .zip(m.iter_mut())
                    .zip(v.iter_mut())
                    .zip(g)
                {
                    moments(m, v, g);
                    p.write(old - (*m * c) / (v.sqrt() + e) * lr);
                }
            }
        }
    }

    /// `body` compiled for the process's kernel path (`device::cpu_kernels`): the loops
    /// vectorise 16 wide on AVX-512, 8 wide on AVX2, 4 wide on NEON and SSE2. No FMA
    /// contraction happens (Rust does not fuse `a * b + c`), and IEEE sqrt and division are
    /// exact, so every path gives the same bits as the scalar code.
    fn run(self, params: Params, m: &mut [f32], v: &mut [f32], g: &[f32]) {
        on_kernel_path(AdamChunk {
            step: self,
            params,
            m,
            v,
            g,
        })
    }
}

/// One chunk of one Adam step, as a loop for `on_kernel_path`.
struct AdamChunk<'a> {
    step: Step,
    params: Params<'a>,
    m: &'a mut [f32],
    v: &'a mut [f32],
    g: &'a [f32],
}

impl KernelLoop for AdamChunk<'_> {
    #[inline(always)]
    fn run(self) {
        self.step.body(self.params, self.m, self.v, self.g)
    }
}

/// Where one chunk of a parameter's new values goes (Adam's step and Polyak's mix alike).
enum Params<'a> {
    /// Updated in place.
    InPlace(&'a mut [f32]),
    /// Written into a fresh (uninitialised) buffer, reading the shared old values.
    Fresh {
        out: &'a mut [std::mem::MaybeUninit<f32>],
        old: &'a [f32],
    },
}

/// A loop body for `on_kernel_path`. Its `run` must be `#[inline(always)]`: that is what puts
/// the loop inside the path's `#[target_feature]` function. A closure in its place is not
/// inlined there (it stays a function of its own compiled for the baseline target — 4-wide SSE,
/// measured: the fused Adam ran `sqrtps`/`divps` on xmm registers on an AVX2 machine).
trait KernelLoop {
    fn run(self);
}

/// Run `body` compiled for the process's kernel path: it is inlined into a function with that
/// path's target features, so plain loops in it vectorise at that width.
#[inline(always)]
fn on_kernel_path(body: impl KernelLoop) {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::device::CpuKernels;
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(body: impl KernelLoop) {
            body.run()
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(body: impl KernelLoop) {
            body.run()
        }
        match crate::device::cpu_kernels() {
            // SAFETY: the path's features were detected at run time (`cpu_kernels` only returns
            // a path the CPU has).
            CpuKernels::Avx512 => return unsafe { avx512(body) },
            // SAFETY: as above.
            CpuKernels::Avx2 => return unsafe { avx2(body) },
            _ => {}
        }
    }
    body.run()
}

/// Polyak's mix `t·keep + s·take` of one chunk, into a fresh buffer or in place.
struct MixChunk<'a> {
    out: Params<'a>,
    src: &'a [f32],
    keep: f32,
    take: f32,
}

impl KernelLoop for MixChunk<'_> {
    #[inline(always)]
    fn run(self) {
        let (keep, take) = (self.keep, self.take);
        match self.out {
            Params::InPlace(t) => {
                for (t, &s) in t.iter_mut().zip(self.src) {
                    *t = *t * keep + s * take;
                }
            }
            Params::Fresh { out, old } => {
                for (o, (&t, &s)) in out.iter_mut().zip(old.iter().zip(self.src)) {
                    o.write(t * keep + s * take);
                }
            }
        }
    }
}

#[derive(Clone)]
pub struct FusedAdam {
    epsilon: f32,
    /// burn's Adam with the same settings, for tensors that are not on flex.
    fallback: Adam,
}

/// The flex primitive of a tensor known to live on flex, as a buffer holding exactly its f32
/// values (taken, not cloned: a uniquely held buffer is then updated in place). A view into a
/// larger buffer — loaded modules keep all their parameters in one — is copied out first, since
/// in-place updates write the whole buffer.
fn flex_primitive<const D: usize>(t: Tensor<D>) -> FlexTensor {
    let p = t
        .try_into_primitive::<Flex>()
        .unwrap_or_else(|_| unreachable!("checked to be on flex"));
    let whole = p.dtype() == burn::tensor::DType::F32
        && p.as_slice::<f32>()
            .is_some_and(|s| s.len() == p.storage::<f32>().len());
    if whole {
        return p;
    }
    let p = p.to_contiguous();
    let values = p
        .as_slice::<f32>()
        .expect("contiguous f32 after to_contiguous")
        .to_vec();
    let shape = p.layout().shape().clone();
    flex_tensor(values, &shape.to_vec())
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let on_flex = |t: &Tensor<D>| crate::device::is_flex(&t.device());
        if !(on_flex(&tensor) && on_flex(&grad)) {
            return self.fallback.step(lr, tensor, grad, state);
        }
        let shape = tensor.shape();
        let n = shape.num_elements();
        let mut param = flex_primitive(tensor);
        let grad = flex_primitive(grad);
        let (time, mut m, mut v) = match state {
            Some(s) => (
                s.momentum.time + 1,
                Some(flex_primitive(s.momentum.moment_1)),
                Some(flex_primitive(s.momentum.moment_2)),
            ),
            None => (1, None, None),
        };
        let zeros = || FlexTensor::zeros(shape.clone(), burn::tensor::DType::F32);
        let first = m.is_none();
        let mut m = m.take().unwrap_or_else(zeros);
        let mut v = v.take().unwrap_or_else(zeros);
        // burn's arithmetic, in its order: m, v, then lr · (m · cf) / (√v + ε · √(1 − β₂ᵗ)).
        let bias_correction2_sqrt = (1.0 - BETA_2.powi(time as i32)).sqrt();
        let combined = bias_correction2_sqrt / (1.0 - BETA_1.powi(time as i32));
        let eps = self.epsilon * bias_correction2_sqrt;
        let lr = lr as f32;
        let g = grad.as_slice::<f32>().expect("contiguous f32");
        let step = Step {
            first,
            combined,
            eps,
            lr,
        };
        let (ms, vs) = (m.storage_mut::<f32>(), v.storage_mut::<f32>());
        assert!(ms.len() == n && vs.len() == n && g.len() == n);
        const CHUNK: usize = 1 << 14;
        // The module being stepped usually still shares its buffers with the caller's copy:
        // then the new values go to a fresh buffer in the same pass (no copy-then-update).
        let param = if param.is_unique() {
            let ps = param.storage_mut::<f32>();
            ps.par_chunks_mut(CHUNK)
                .zip(ms.par_chunks_mut(CHUNK))
                .zip(vs.par_chunks_mut(CHUNK))
                .zip(g.par_chunks(CHUNK))
                .for_each(|(((p, m), v), g)| step.run(Params::InPlace(p), m, v, g));
            param
        } else {
            let src = param.as_slice::<f32>().expect("contiguous f32");
            // Not zeroed first: `body` writes every element of its chunk.
            let mut out: Box<[std::mem::MaybeUninit<f32>]> = Box::new_uninit_slice(n);
            out.par_chunks_mut(CHUNK)
                .zip(src.par_chunks(CHUNK))
                .zip(ms.par_chunks_mut(CHUNK))
                .zip(vs.par_chunks_mut(CHUNK))
                .zip(g.par_chunks(CHUNK))
                .for_each(|((((out, old), m), v), g)| {
                    step.run(Params::Fresh { out, old }, m, v, g)
                });
            // SAFETY: the chunks cover `out` and `body` wrote each element.
            let out = unsafe { out.assume_init() }.into_vec();
            flex_tensor(out, &shape.to_vec())
        };
        let wrap = |t: FlexTensor| Tensor::<D>::from_primitive::<Flex>(t);
        let state = AdamState::new(AdaptiveMomentumState::new(time, wrap(m), wrap(v)));
        (wrap(param), Some(state))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

/// `target·(1 − τ) + online·τ` (Polyak averaging, burn's arithmetic in f32) computed in place on
/// flex; `None` on other backends. The result is untracked.
pub fn mix_in_place<const D: usize>(
    target: Tensor<D>,
    online: Tensor<D>,
    tau: f64,
) -> Option<Tensor<D>> {
    let flex = crate::device::is_flex;
    if !(flex(&target.device()) && flex(&online.device())) {
        return None;
    }
    let autodiff = target.is_autodiff();
    let mut t = flex_primitive(target.detach().inner());
    let o = flex_primitive(online.detach().inner());
    let (keep, take) = ((1.0 - tau) as f32, tau as f32);
    let src = o.as_slice::<f32>().expect("contiguous f32");
    if !t.is_unique() {
        // Shared with the caller's copy (as `polyak`'s targets are): write the mix into a
        // fresh buffer, in the same parallel pass and arithmetic as in place.
        let old = t.as_slice::<f32>().expect("contiguous f32");
        let mut mixed: Box<[std::mem::MaybeUninit<f32>]> = Box::new_uninit_slice(old.len());
        mixed
            .par_chunks_mut(1 << 14)
            .zip(old.par_chunks(1 << 14).zip(src.par_chunks(1 << 14)))
            .for_each(|(out, (old, src))| {
                on_kernel_path(MixChunk {
                    out: Params::Fresh { out, old },
                    src,
                    keep,
                    take,
                })
            });
        // SAFETY: the chunks cover the buffer and every element was written.
        let mixed = unsafe { mixed.assume_init() }.into_vec();
        t = flex_tensor(mixed, &t.layout().shape().to_vec());
    } else {
        t.storage_mut::<f32>()
            .par_chunks_mut(1 << 14)
            .zip(src.par_chunks(1 << 14))
            .for_each(|(t, src)| {
                on_kernel_path(MixChunk {
                    out: Params::InPlace(t),
                    src,
                    keep,
                    take,
                })
            });
    }
    let mixed = Tensor::<D>::from_primitive::<Flex>(t);
    Some(if autodiff {
        Tensor::from_inner(mixed)
    } else {
        mixed
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn values(n: usize, mul: usize, modulo: usize, scale: f32) -> Vec<f32> {
        let half = (modulo / 2) as f32;
        (0..n)
            .map(|i| ((i * mul % modulo) as f32 - half) / half * scale)
            .collect()
    }

    fn data(t: &Tensor<1>) -> Vec<f32> {
        t.to_data().try_to_vec::<f32>().unwrap()
    }

    /// Both ways a step writes its parameter — in place when the buffer is held once, into a
    /// fresh buffer when the caller still shares it — give the same bits, step after step (the
    /// moments too), and burn's own Adam's values; over several parallel chunks.
    #[test]
    fn fused_adam_in_place_and_into_a_fresh_buffer_agree_with_burn() {
        let d = Device::flex();
        let n = 3 * (1 << 14) + 123;
        let t = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [n]), &d);
        let fused = FusedAdam {
            epsilon: 1e-8,
            fallback: AdamConfig::new().with_epsilon(1e-8).build(),
        };
        let (mut own, mut shared, mut burn_p) = (
            t(values(n, 37, 101, 1.0)),
            t(values(n, 37, 101, 1.0)),
            t(values(n, 37, 101, 1.0)),
        );
        let (mut s_own, mut s_shared, mut s_burn) = (None, None, None);
        for step in 0..3 {
            let g = t(values(n, 13 + step, 97, 1e-3));
            // (The first path needs a buffer held once.)
            let p = flex_primitive(own);
            assert!(p.is_unique(), "step {step}: the parameter is held once");
            own = Tensor::from_primitive::<Flex>(p);
            (own, s_own) = fused.step(3e-4, own, g.clone(), s_own);
            let keep = shared.clone();
            (shared, s_shared) = fused.step(3e-4, shared, g.clone(), s_shared);
            assert_ne!(
                data(&keep),
                data(&shared),
                "step {step} moved the parameter"
            );
            (burn_p, s_burn) = fused.fallback.step(3e-4, burn_p, g, s_burn);
            assert_eq!(data(&own), data(&shared), "step {step}: in place vs fresh");
            for (a, b) in data(&own).iter().zip(data(&burn_p)) {
                assert!((a - b).abs() <= 1e-6, "step {step}: {a} vs burn's {b}");
            }
        }
        let moments = |s: &Option<AdamState<1>>| {
            let m = &s.as_ref().unwrap().momentum;
            (
                m.moment_1.to_data().try_to_vec::<f32>().unwrap(),
                m.moment_2.to_data().try_to_vec::<f32>().unwrap(),
            )
        };
        assert_eq!(moments(&s_own), moments(&s_shared));
    }

    /// Polyak's mix gives the same bits in place and into a fresh buffer (a target still
    /// shared), and both are t·(1 − τ) + s·τ in f32.
    #[test]
    fn mix_in_place_and_into_a_fresh_buffer_agree() {
        let d = Device::flex();
        let n = 2 * (1 << 14) + 7;
        let t = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [n]), &d);
        let (target, online) = (values(n, 37, 101, 1.0), values(n, 13, 97, 2.0));
        let tau = 5e-3;
        let own = mix_in_place(t(target.clone()), t(online.clone()), tau).unwrap();
        let shared_target = t(target.clone());
        let keep = shared_target.clone();
        let fresh = mix_in_place(shared_target, t(online.clone()), tau).unwrap();
        assert_eq!(data(&keep), target, "the shared copy is left as it was");
        let want: Vec<f32> = target
            .iter()
            .zip(&online)
            .map(|(&a, &b)| a * (1.0 - tau) as f32 + b * tau as f32)
            .collect();
        assert_eq!(data(&own), want);
        assert_eq!(data(&fresh), want);
    }
}
