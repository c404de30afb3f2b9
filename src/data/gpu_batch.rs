//! The GPU-resident frame store: on wgpu the dataset's uint8 frames are uploaded once (four to
//! a u32 word), with a per-sample table of the frame rows of its obs and next-obs stacks and the
//! per-sample actions, n-step rewards and discounts; a WGSL compute shader
//! (`shaders/batch.wgsl`) then assembles each batch on the device — the stacked frames of obs
//! and next obs, the random shift with edge replication, the float conversion. Per update only
//! the sample indices and the shifts cross the bus.
//!
//! The result is bit-identical to the CPU path (`FrameStore::batch` + `tensors::pixels`),
//! tested on Mesa lavapipe. Only without operation fusion (the default build): with
//! `--features gpu-tuned` burn's wgpu tensors are fusion handles, and batches take the CPU path.

use super::augment::Shift;
use super::frame_store::FrameStore;
pub use super::tensors::DeviceBatch;
use anyhow::{bail, Result};
use burn::backend::wgpu::CubeTensor;
use burn::backend::Cube;
use burn::tensor::{DType, Device, Int, Shape, Tensor, TensorData};
use cubecl_ir::metadata::Info;
use cubecl_ir::settings::{Dim3, ExecutionMode, KernelSettings};
use cubecl_ir::{AddressType, ElemType, Scope, UIntKind};
use cubecl_runtime::id::KernelId;
use cubecl_runtime::kernel::{CubeKernel, KernelDefinition, KernelMetadata, PrecompiledSource};
use cubecl_runtime::server::{CubeCount, KernelArguments};

const SOURCE: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/batch.wgsl"));
/// The shader's `@workgroup_size`.
const WORKGROUP: u32 = 256;
/// Workgroups per row of the launch grid (each grid dimension must stay ≤ 65535).
const GROUPS_X: u32 = 32768;

/// The hand-written WGSL kernel: no IR, only text for naga.
struct BatchKernel;

impl KernelMetadata for BatchKernel {
    fn id(&self) -> KernelId {
        KernelId::new::<Self>()
    }
    fn address_type(&self) -> ElemType {
        ElemType::UInt(UIntKind::U32)
    }
}

impl CubeKernel for BatchKernel {
    fn define(&self) -> KernelDefinition {
        let settings = KernelSettings::new(
            Dim3::new_1d(WORKGROUP),
            ExecutionMode::Checked,
            AddressType::U32,
        );
        KernelDefinition {
            body: Scope::root(settings.clone()),
            settings,
            info: Info::default(),
        }
    }
    fn source(&self) -> Option<PrecompiledSource> {
        Some(PrecompiledSource {
            source: SOURCE.to_string(),
            entrypoint_name: "main".to_string(),
            lang: "wgsl",
        })
    }
}

/// The frame store on a wgpu device.
pub struct GpuFrameStore {
    frames: CubeTensor,
    stacks: CubeTensor,
    action: Tensor<2>,
    reward: Tensor<2>,
    discount: Tensor<2>,
    /// The device the batches are for (autodiff or not).
    device: Device,
    size: usize,
    frame_stack: usize,
}

fn u32_words(bytes: &[u8]) -> Vec<u32> {
    bytes
        .chunks(4)
        .map(|c| {
            let mut w = [0u8; 4];
            w[..c.len()].copy_from_slice(c);
            u32::from_le_bytes(w)
        })
        .collect()
}

fn bytes_of(words: &[u32]) -> Vec<u8> {
    words.iter().flat_map(|w| w.to_le_bytes()).collect()
}

/// Whether `device` is a wgpu device this build can run the batch shader on.
pub fn supported(device: &Device) -> bool {
    crate::device::is_cube(device)
}

/// The store on `device` when `wanted` and the device is wgpu (the default there); `None`
/// otherwise (batches then take the CPU path).
pub fn gpu_frame_store(
    store: &FrameStore,
    device: &Device,
    wanted: bool,
) -> Result<Option<GpuFrameStore>> {
    if !(wanted && supported(device)) {
        return Ok(None);
    }
    let g = GpuFrameStore::upload(store, device)?;
    eprintln!(
        "frame store on the device: {} of frames; batches assembled by shaders/batch.wgsl",
        super::frame_store::human_bytes(store.frames().len())
    );
    Ok(Some(g))
}

impl GpuFrameStore {
    /// Upload `store` to `device` (a wgpu device, autodiff or not).
    pub fn upload(store: &FrameStore, device: &Device) -> Result<Self> {
        if !supported(device) {
            bail!("the GPU-resident frame store needs a wgpu device");
        }
        let frames = store.frames();
        if frames.len() >= u32::MAX as usize {
            bail!(
                "the frame store is {} bytes; the batch shader addresses at most 4 GiB",
                frames.len()
            );
        }
        let inner = device.clone().without_autodiff();
        let words = |v: Vec<u32>| {
            let n = v.len();
            Tensor::<1, Int>::from_data(TensorData::new(v, [n]), (&inner, DType::U32))
                .try_into_primitive::<Cube>()
                .expect("a wgpu tensor is a cube tensor in a build without fusion")
        };
        let fs = store.options().frame_stack;
        let n = store.len();
        let mut stacks = Vec::with_capacity(n * 2 * fs);
        let (mut action, mut reward, mut discount) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..n {
            let (obs, next) = store.sample_frame_rows(k);
            stacks.extend(obs.iter().chain(&next).map(|&r| r as u32));
            action.extend_from_slice(store.action(store.sample_row(k)));
            let (r, d) = store.sample_return(k);
            reward.push(r);
            discount.push(d);
        }
        let matrix = |v: Vec<f32>, cols: usize| {
            Tensor::<2>::from_data(TensorData::new(v, [n, cols]), device)
        };
        Ok(GpuFrameStore {
            frames: words(u32_words(frames)),
            stacks: words(stacks),
            action: matrix(action, store.action_dim()),
            reward: matrix(reward, 1),
            discount: matrix(discount, 1),
            device: device.clone(),
            size: store.image_size(),
            frame_stack: fs,
        })
    }

    /// Samples `ids` with obs (and, with `next`, next obs) shifted by their own shifts (or not
    /// at all with `None`), as the CPU path's `FrameStore::batch` gives them.
    pub fn batch(
        &self,
        ids: &[usize],
        shifts: Option<(&[Shift], &[Shift])>,
        pad: usize,
        next: bool,
    ) -> DeviceBatch {
        let b = ids.len();
        let none = Shift::identity(pad);
        let mut picks = Vec::with_capacity(b * 5);
        for (j, &k) in ids.iter().enumerate() {
            let (o, n) = shifts.map_or((none, none), |(o, n)| (o[j], n[j]));
            picks.extend([k as u32, o.dx as u32, o.dy as u32, n.dx as u32, n.dy as u32]);
        }
        let halves = if next { 2 } else { 1 };
        let channels = 3 * self.frame_stack;
        let per_sample = channels * self.size * self.size;
        let total = halves * b * per_sample;
        let groups = (total as u32).div_ceil(WORKGROUP);
        let (gx, gy) = (groups.min(GROUPS_X), groups.div_ceil(GROUPS_X));
        let params = [
            self.size as u32,
            pad as u32,
            self.frame_stack as u32,
            b as u32,
            halves as u32,
            gx,
        ];
        let client = self.frames.client.clone();
        let out = client.empty(total * 4);
        client.launch(
            Box::new(BatchKernel),
            CubeCount::Static(gx, gy, 1),
            KernelArguments::new().with_buffers(vec![
                self.frames.handle.clone().binding(),
                self.stacks.handle.clone().binding(),
                client.create_from_slice(&bytes_of(&picks)).binding(),
                out.clone().binding(),
                client.create_from_slice(&bytes_of(&params)).binding(),
            ]),
        );
        let out = CubeTensor::new_contiguous(
            client,
            self.frames.device.clone(),
            Shape::new([halves * b, channels, self.size, self.size]),
            out,
            DType::F32,
        );
        let mut pixels = Tensor::<4>::from_primitive::<Cube>(out);
        if self.device.is_autodiff() {
            pixels = pixels.autodiff();
        }
        let index = Tensor::<1, Int>::from_data(
            TensorData::new(ids.iter().map(|&k| k as i32).collect::<Vec<_>>(), [b]),
            &self.device,
        );
        let rows = |t: &Tensor<2>| t.clone().select(0, index.clone());
        DeviceBatch {
            obs: pixels.clone().slice(0..b),
            next_obs: next.then(|| pixels.slice(b..2 * b)),
            action: rows(&self.action),
            reward: rows(&self.reward),
            discount: rows(&self.discount),
        }
    }
}
