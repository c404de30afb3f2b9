//! The heads' side of a batch: features of obs and next obs plus the n-step transition — from a
//! cache of frozen features when there is no augmentation (every observation encoded once), or by
//! encoding the (augmented) pixels of the batch — assembled on the device when the frame store
//! lives there (`data::gpu_batch`), else on the CPU.

use crate::agent::{features, features_of_bytes, ReprKind};
use crate::data::gpu_batch::GpuFrameStore;
use crate::data::{tensors, FrameStore, Frames, Shift};
use crate::model::Encoder;
use crate::objective::td3bc::FeatureBatch;
use burn::tensor::{Device, Tensor};

/// Frozen 256-d features of every observation in the store, computed once: entry `r` is the
/// feature of the stack ending just before row `r` (so sample `i` uses `r = i`, its next
/// observation `r = i + n`).
pub struct FeatureCache {
    dim: usize,
    values: Vec<f32>,
}

impl FeatureCache {
    pub fn build(store: &FrameStore, encoder: &Encoder, device: &Device, quiet: bool) -> Self {
        let dim = encoder.norm.gamma.dims()[0];
        let rows = store.rows();
        let mut values = vec![0f32; (rows + 1) * dim];
        let (c, s) = (store.obs_channels(), store.image_size());
        let obs_bytes = c * s * s;
        let wanted: Vec<(usize, usize)> = store
            .episodes()
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| (ep.start + 1..=ep.start + ep.len).map(move |r| (r, e)))
            .collect();
        let bar =
            (!quiet).then(|| crate::progress::bar(wanted.len() as u64, "observations encoded"));
        for chunk in wanted.chunks(128) {
            let mut bytes = vec![0u8; chunk.len() * obs_bytes];
            for (j, &(r, e)) in chunk.iter().enumerate() {
                store.write_stack_before(r, e, &mut bytes[j * obs_bytes..][..obs_bytes]);
            }
            let f = encoder.features_of_bytes(&bytes, [chunk.len(), c, s, s], device);
            let f = tensors::to_vec(f);
            for (j, &(r, _)) in chunk.iter().enumerate() {
                values[r * dim..][..dim].copy_from_slice(&f[j * dim..][..dim]);
            }
            if let Some(b) = &bar {
                b.inc(chunk.len() as u64);
            }
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        FeatureCache { dim, values }
    }

    pub fn gather(&self, rows: impl Iterator<Item = usize>, device: &Device) -> Tensor<2> {
        let mut out = Vec::new();
        let mut n = 0;
        for r in rows {
            out.extend_from_slice(&self.values[r * self.dim..][..self.dim]);
            n += 1;
        }
        tensors::matrix(&out, n, self.dim, device)
    }
}

/// Where a batch's features come from.
pub struct FeatureSource<'a> {
    pub encoder: &'a Encoder,
    pub kind: ReprKind,
    pub cache: Option<&'a FeatureCache>,
    /// Whether the loss needs next observations (not BC).
    pub next: bool,
    /// The GPU-resident frame store, when batches are assembled on the device.
    pub gpu: Option<&'a GpuFrameStore>,
}

/// (features, next features), the next ones detached; without next features (BC never reads
/// the next observation) the detached features stand in for them.
fn with_next(features: Tensor<2>, next: Option<Tensor<2>>) -> (Tensor<2>, Tensor<2>) {
    let next = next.unwrap_or_else(|| features.clone()).detach();
    (features, next)
}

/// Build the heads' batch for samples `ids`: from the cache, or by encoding (augmented) pixels.
pub fn feature_batch(
    store: &FrameStore,
    ids: &[usize],
    shifts: Option<(&[Shift], &[Shift])>,
    pad: usize,
    source: &FeatureSource,
    device: &Device,
) -> FeatureBatch {
    let b = ids.len();
    let a = store.action_dim();
    let nstep = store.options().nstep;
    // Co-training keeps the pixels: the heads read them re-encoded after the encoder's step.
    let cotrain = source.kind == ReprKind::Cotrain;
    if let (None, Some(gpu)) = (source.cache, source.gpu) {
        let batch = gpu.batch(ids, shifts, pad, source.next);
        let encode = |pixels| features(source.encoder, source.kind, pixels);
        let pixels = cotrain.then(|| (batch.obs.clone(), batch.next_obs.clone()));
        let (features, next_features) = with_next(encode(batch.obs), batch.next_obs.map(encode));
        return FeatureBatch {
            features,
            next_features,
            action: batch.action,
            reward: batch.reward,
            discount: batch.discount,
            pixels,
        };
    }
    let frames = match (source.cache, source.next) {
        (Some(_), _) => Frames::None,
        (None, true) => Frames::ObsAndNext,
        (None, false) => Frames::Obs,
    };
    let batch = store.batch(ids, shifts, pad, frames);
    let shape = [
        b,
        store.obs_channels(),
        store.image_size(),
        store.image_size(),
    ];
    let mut pixels = None;
    let (features, next_features) = match source.cache {
        Some(cache) => (
            cache.gather(batch.rows.iter().copied(), device),
            cache.gather(batch.rows.iter().map(|r| r + nstep), device),
        ),
        None if cotrain => {
            let obs = tensors::pixels(&batch.obs, shape, device);
            let next = source
                .next
                .then(|| tensors::pixels(&batch.next_obs, shape, device));
            let encode = |p: Tensor<4>| features(source.encoder, source.kind, p);
            let encoded = with_next(encode(obs.clone()), next.clone().map(encode));
            pixels = Some((obs, next));
            encoded
        }
        None => {
            let encode =
                |bytes: &[u8]| features_of_bytes(source.encoder, source.kind, bytes, shape, device);
            with_next(
                encode(&batch.obs),
                source.next.then(|| encode(&batch.next_obs)),
            )
        }
    };
    FeatureBatch {
        features,
        next_features,
        action: tensors::matrix(&batch.action, b, a, device),
        reward: tensors::matrix(&batch.reward, b, 1, device),
        discount: tensors::matrix(&batch.discount, b, 1, device),
        pixels,
    }
}
