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

/// The shader as written, with `{{NAME}}` placeholders for the layout facts defined below.
const TEMPLATE: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/batch.wgsl"));
/// The shader's `@workgroup_size`.
const WORKGROUP: u32 = 256;
/// u32 words per batch row in `picks`: sample, obs dx, obs dy, next dx, next dy.
const PICK_STRIDE: usize = 5;

/// The shader's parameters as one `#[repr(C)]` struct and the list of its fields, from one
/// list: the WGSL `Params` struct is written from `PARAM_FIELDS`, the bytes from `words()`, so
/// the two sides cannot disagree on order or count.
macro_rules! batch_params {
    ($($field:ident),* $(,)?) => {
        #[repr(C)]
        #[derive(Clone, Copy, Debug)]
        struct BatchParams {
            $($field: u32),*
        }
        const PARAM_FIELDS: &[&str] = &[$(stringify!($field)),*];
        impl BatchParams {
            fn words(&self) -> Vec<u32> {
                vec![$(self.$field),*]
            }
        }
    };
}

batch_params!(size, pad, frame_stack, batch, halves, groups_x);

/// The WGSL source with the layout facts substituted.
fn shader_source() -> String {
    let fields: Vec<String> = PARAM_FIELDS
        .iter()
        .map(|f| format!("    {f}: u32,"))
        .collect();
    let source = TEMPLATE
        .replace("{{WORKGROUP}}", &WORKGROUP.to_string())
        .replace("{{PICK_STRIDE}}", &PICK_STRIDE.to_string())
        .replace("{{PARAMS_FIELDS}}", &fields.join("\n"));
    assert!(
        !source.contains("{{"),
        "shaders/batch.wgsl has a placeholder gpu_batch.rs does not fill"
    );
    source
}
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
            source: shader_source(),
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
        let mut picks = Vec::with_capacity(b * PICK_STRIDE);
        for (j, &k) in ids.iter().enumerate() {
            let (o, n) = shifts.map_or((none, none), |(o, n)| (o[j], n[j]));
            let pick: [u32; PICK_STRIDE] =
                [k as u32, o.dx as u32, o.dy as u32, n.dx as u32, n.dy as u32];
            picks.extend(pick);
        }
        let halves = if next { 2 } else { 1 };
        let channels = 3 * self.frame_stack;
        let per_sample = channels * self.size * self.size;
        let total = halves * b * per_sample;
        let groups = (total as u32).div_ceil(WORKGROUP);
        let (gx, gy) = (groups.min(GROUPS_X), groups.div_ceil(GROUPS_X));
        let params = BatchParams {
            size: self.size as u32,
            pad: pad as u32,
            frame_stack: self.frame_stack as u32,
            batch: b as u32,
            halves: halves as u32,
            groups_x: gx,
        };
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
                client
                    .create_from_slice(&bytes_of(&params.words()))
                    .binding(),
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

#[cfg(test)]
mod layout_tests {
    use super::*;

    /// The shader vbpr loads parses and validates in naga (wgpu's own front end), with the
    /// workgroup size, the Params struct (names, u32 each, 4-byte offsets in order, the Rust
    /// struct's size) and the picks stride as defined here.
    #[test]
    fn the_loaded_shader_has_the_layout_gpu_batch_defines() {
        let source = shader_source();
        let module = naga::front::wgsl::parse_str(&source).expect("batch.wgsl parses");
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .expect("batch.wgsl validates");
        let entry = module
            .entry_points
            .iter()
            .find(|e| e.name == "main")
            .unwrap();
        assert_eq!(entry.workgroup_size, [WORKGROUP, 1, 1]);
        let params = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("Params"))
            .expect("a Params struct");
        let naga::TypeInner::Struct { members, span } = &params.1.inner else {
            panic!("Params is a struct");
        };
        let names: Vec<&str> = members.iter().map(|m| m.name.as_deref().unwrap()).collect();
        assert_eq!(names, PARAM_FIELDS);
        for (i, m) in members.iter().enumerate() {
            assert_eq!(m.offset as usize, 4 * i, "{:?}", m.name);
            assert!(matches!(
                module.types[m.ty].inner,
                naga::TypeInner::Scalar(naga::Scalar::U32)
            ));
        }
        assert_eq!(*span as usize, std::mem::size_of::<BatchParams>());
        assert_eq!(
            std::mem::size_of::<BatchParams>(),
            4 * PARAM_FIELDS.len(),
            "no padding in the params bytes"
        );
        let stride = format!("picks[j * {PICK_STRIDE}u]");
        assert!(source.contains(&stride), "the picks stride");
    }
}
