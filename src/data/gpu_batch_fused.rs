//! `--features gpu-tuned` (operation fusion): burn's wgpu tensors are fusion handles there, not
//! the raw buffers the batch shader (`gpu_batch.rs`) binds, so batches take the CPU path. This
//! is the same interface, never available.

use super::augment::Shift;
use super::frame_store::FrameStore;
pub use super::tensors::DeviceBatch;
use anyhow::{bail, Result};
use burn::tensor::Device;

pub enum GpuFrameStore {}

pub fn supported(_device: &Device) -> bool {
    false
}

pub fn gpu_frame_store(
    _store: &FrameStore,
    _device: &Device,
    _wanted: bool,
) -> Result<Option<GpuFrameStore>> {
    Ok(None)
}

impl GpuFrameStore {
    pub fn upload(_store: &FrameStore, _device: &Device) -> Result<Self> {
        bail!("the GPU-resident frame store is not available with --features gpu-tuned (fusion)")
    }

    pub fn batch(
        &self,
        _ids: &[usize],
        _shifts: Option<(&[Shift], &[Shift])>,
        _pad: usize,
        _next: bool,
    ) -> DeviceBatch {
        match *self {}
    }
}
