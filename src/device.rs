//! The single place where vbpr chooses a compute backend. burn 0.22 picks the backend at run
//! time through `Device`, so the rest of the code is backend-agnostic.

use anyhow::{bail, Result};
use burn::tensor::{Device, DeviceKind};

/// What the user asked for with `--device`.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    /// A hardware GPU adapter through wgpu when there is one, else the flex CPU backend.
    Auto,
    /// The flex CPU backend.
    Cpu,
    /// wgpu, whatever adapter it finds (on a CPU-only machine: Mesa lavapipe).
    Gpu,
}

/// A chosen device and a human-readable description of it.
#[derive(Clone, Debug)]
pub struct ComputeDevice {
    pub device: Device,
    pub description: String,
}

/// A contiguous float32 tensor on flex holding `values` (row-major, `shape`): how the CPU
/// kernels hand their results back to burn.
pub fn flex_tensor(values: Vec<f32>, shape: &[usize]) -> burn::backend::flex::FlexTensor {
    burn::backend::flex::FlexTensor::new(
        burn::tensor::Bytes::from_elems(values),
        burn::backend::flex::Layout::contiguous(burn::tensor::Shape::from(shape.to_vec())),
        burn::tensor::DType::F32,
    )
}

/// The device policies run on while they act in the env server: the CPU backend, one
/// observation at a time (a GPU round trip per step would cost more than the small forward).
pub fn inference_device() -> Device {
    Device::flex()
}

/// Resolve `--device` to a burn device. Also sets `BURN_DEVICE`, which burn consults inside some
/// loaders (e.g. optimizer records), so that nothing silently lands on another backend.
pub fn select_device(choice: DeviceChoice) -> Result<ComputeDevice> {
    if choice != DeviceChoice::Cpu && std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        // Mesa's window-system probing (adapter enumeration below, then wgpu itself) prints
        // "XDG_RUNTIME_DIR is invalid" on headless machines; any existing directory silences it
        // and changes nothing for offscreen compute.
        set_env(
            "XDG_RUNTIME_DIR",
            &std::env::temp_dir().display().to_string(),
        );
    }
    let use_gpu = match choice {
        DeviceChoice::Cpu => false,
        DeviceChoice::Gpu => true,
        DeviceChoice::Auto => hardware_gpu_adapter().is_some(),
    };
    let chosen = if use_gpu {
        let hardware = hardware_gpu_adapter();
        let Some(name) = hardware.clone().or_else(any_wgpu_adapter) else {
            bail!("--device gpu: wgpu found no adapter (install mesa-vulkan-drivers for a CPU fallback)");
        };
        if hardware.is_none() {
            // A software rasteriser (Mesa lavapipe/llvmpipe) runs every kernel on the CPU, far
            // slower than `--device cpu`: say so instead of letting a run crawl.
            eprintln!(
                "warning: --device gpu: the only wgpu adapter is a software one ({name}); it runs on \
                 the CPU and is much slower than --device cpu"
            );
        }
        set_env("BURN_DEVICE", "wgpu");
        let discrete = adapters()
            .iter()
            .filter(|a| a.device_type == burn::tensor::wgpu::wgpu::DeviceType::DiscreteGpu)
            .count();
        let env = |k: &str| std::env::var(k).ok();
        let binding = job_gpu(
            env("VBPR_GPU").as_deref(),
            env("CUDA_VISIBLE_DEVICES").as_deref(),
            env("SLURM_JOB_GPUS").as_deref(),
            discrete,
        );
        let (kind, bound) = match binding {
            GpuBinding::Discrete { index, from } => (
                DeviceKind::DiscreteGpu(index),
                format!(", discrete GPU {index} from {from}"),
            ),
            GpuBinding::Default { note } => {
                if let Some(n) = note {
                    eprintln!("warning: --device gpu: {n}; using wgpu's default adapter");
                }
                (DeviceKind::DefaultDevice, String::new())
            }
        };
        ComputeDevice {
            device: Device::wgpu(kind),
            description: format!("wgpu ({name}{bound})"),
        }
    } else {
        set_env("BURN_DEVICE", "flex");
        ComputeDevice {
            device: Device::flex(),
            description: "cpu (burn flex)".to_string(),
        }
    };
    Ok(chosen)
}

/// Which GPU a process is to use.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum GpuBinding {
    /// wgpu's `DiscreteGpu(index)` (the index-th discrete adapter), and the variable that said.
    Discrete { index: usize, from: String },
    /// wgpu's default adapter, with a note when a variable could not be followed.
    Default { note: Option<String> },
}

/// The GPU a job was given. wgpu (Vulkan) ignores `CUDA_VISIBLE_DEVICES` and sees every GPU of
/// the node, so without a device cgroup (SLURM's `ConstrainDevices=yes`) each job would take
/// GPU 0: follow `$VBPR_GPU` (an index), else the first entry of `$CUDA_VISIBLE_DEVICES`, else
/// of `$SLURM_JOB_GPUS`, as the index among the `discrete` GPUs wgpu lists. An index past them
/// means the node already hides the others (a cgroup shows only the job's GPUs, which
/// `CUDA_VISIBLE_DEVICES` may still number by the node): the first visible one is the job's.
/// A UUID or other non-number cannot be mapped to wgpu's list: the default, with a note.
pub fn job_gpu(
    vbpr_gpu: Option<&str>,
    cuda_visible: Option<&str>,
    slurm_job_gpus: Option<&str>,
    discrete: usize,
) -> GpuBinding {
    let named = [
        ("$VBPR_GPU", vbpr_gpu),
        ("$CUDA_VISIBLE_DEVICES", cuda_visible),
        ("$SLURM_JOB_GPUS", slurm_job_gpus),
    ]
    .into_iter()
    .find_map(|(var, v)| v.map(str::trim).filter(|v| !v.is_empty()).map(|v| (var, v)));
    let Some((var, value)) = named else {
        return GpuBinding::Default { note: None };
    };
    if discrete == 0 {
        return GpuBinding::Default { note: None };
    }
    let first = value.split(',').next().unwrap_or("").trim();
    match first.parse::<usize>() {
        Ok(i) if i < discrete => GpuBinding::Discrete {
            index: i,
            from: format!("{var}={value}"),
        },
        Ok(_) => GpuBinding::Discrete {
            index: 0,
            from: format!("{var}={value}, the only ones visible here"),
        },
        Err(_) => GpuBinding::Default {
            note: Some(format!(
                "{var}={value} names no GPU index (a UUID or MIG id cannot be matched to wgpu's adapters; set $VBPR_GPU)"
            )),
        },
    }
}

fn set_env(key: &str, value: &str) {
    // Single-threaded at this point of start-up; the value only steers burn's own defaults.
    std::env::set_var(key, value);
}

fn adapters() -> Vec<burn::tensor::wgpu::wgpu::AdapterInfo> {
    use burn::tensor::wgpu::wgpu;
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    block_on(instance.enumerate_adapters(wgpu::Backends::PRIMARY))
        .into_iter()
        .map(|a| a.get_info())
        .collect()
}

/// The name of a hardware (non-CPU) GPU adapter, if wgpu sees one.
pub fn hardware_gpu_adapter() -> Option<String> {
    use burn::tensor::wgpu::wgpu::DeviceType;
    adapters()
        .into_iter()
        .find(|info| {
            matches!(
                info.device_type,
                DeviceType::DiscreteGpu | DeviceType::IntegratedGpu | DeviceType::VirtualGpu
            )
        })
        .map(|info| format!("{} [{:?}]", info.name, info.backend))
}

fn any_wgpu_adapter() -> Option<String> {
    adapters()
        .into_iter()
        .next()
        .map(|info| format!("{} [{:?}, {:?}]", info.name, info.backend, info.device_type))
}

/// wgpu's native adapter enumeration is a future that is ready at once; poll it to completion.
fn block_on<F: std::future::Future>(future: F) -> F::Output {
    let mut future = std::pin::pin!(future);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    loop {
        if let std::task::Poll::Ready(v) = future.as_mut().poll(&mut cx) {
            return v;
        }
        std::thread::yield_now();
    }
}

/// Runs `f` on a worker thread of rayon's pool and returns what it returns (a panic in `f`
/// propagates). vbpr's CPU kernels split every product, convolution and optimizer step over
/// that pool; called from a thread outside it, each split is a hand-off — the job injected, a
/// worker woken, the caller put to sleep until the job is done, hundreds of times per update
/// — and the caller is a third thread competing for two cores with the two workers. Called
/// from a worker, the caller does its share itself and idle workers are woken only to steal
/// the rest. The binary and the benches run everything inside this (measured on CQL, TD3+BC
/// and BPR on state: curves/bench/README.md, "updates on the pool's threads").
/// A thread that runs on the pool must not block waiting for threads that use rayon
/// themselves: [`recv_helping_pool`] waits while running the pool's work.
pub fn on_compute_threads<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        return f();
    }
    // The workers get the main thread's 8 MiB stack (rayon's default is 2 MiB); the thread
    // count stays rayon's (`$RAYON_NUM_THREADS`, else one per core). An error only means that
    // the pool already exists.
    let _ = rayon::ThreadPoolBuilder::new()
        .stack_size(8 << 20)
        .thread_name(|i| format!("vbpr-compute-{i}"))
        .build_global();
    // `join` called from outside the pool runs both closures on its workers and blocks this
    // thread until they finish.
    let (result, ()) = rayon::join(f, || ());
    result
}

/// The next message on `rx` (None once every sender is gone), run from a pool worker without
/// blocking it: while nothing has arrived, the pool's pending jobs run on this thread — such as
/// the rayon work of the threads this one waits for (with one pool thread, blocking here would
/// leave nobody to run it).
pub fn recv_helping_pool<T>(rx: &std::sync::mpsc::Receiver<T>) -> Option<T> {
    use std::sync::mpsc::{RecvTimeoutError, TryRecvError};
    if rayon::current_thread_index().is_none() {
        return rx.recv().ok();
    }
    loop {
        match rx.try_recv() {
            Ok(message) => return Some(message),
            Err(TryRecvError::Disconnected) => return None,
            Err(TryRecvError::Empty) => {}
        }
        if rayon::yield_now() == Some(rayon::Yield::Executed) {
            continue;
        }
        match rx.recv_timeout(std::time::Duration::from_micros(200)) {
            Ok(message) => return Some(message),
            Err(RecvTimeoutError::Disconnected) => return None,
            Err(RecvTimeoutError::Timeout) => {}
        }
    }
}

/// True when `device` (autodiff or not) is the flex CPU backend: the kernels written for it
/// (conv stack, linear layers, fused Adam) check this before taking over from burn's ops.
pub fn is_flex(device: &Device) -> bool {
    matches!(
        device.clone().without_autodiff().as_dispatch(),
        burn::backend::DispatchDevice::Flex(_)
    )
}

/// True when `device` (autodiff or not) is burn's cubecl backend (wgpu here): what the
/// GPU-resident frame store's shader runs on.
pub fn is_cube(device: &Device) -> bool {
    matches!(
        device.clone().without_autodiff().as_dispatch(),
        burn::backend::DispatchDevice::Cube(_)
    )
}

/// The instruction-set paths of vbpr's own CPU kernels (the GEMM under convolutions and Linear
/// layers, the fused Adam and Polyak loops), chosen once per process at run time: the best the
/// CPU has, or the one `$VBPR_CPU_KERNELS` names (`avx512|avx2|neon|portable`; an error if the
/// CPU lacks it), so that every path can be tested and benched on a machine that has it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CpuKernels {
    /// x86-64 with AVX-512F: vbpr's hand-written 8×48 GEMM microkernel, 16-wide loops.
    Avx512,
    /// x86-64 with AVX2 and FMA: GEMM by the `gemm` crate's AVX2+FMA microkernels (no slower in
    /// whole updates than a hand-written 4×24 one: `cpu_gemm`'s header), 8-wide loops.
    Avx2,
    /// aarch64 (Advanced SIMD is part of its baseline): GEMM by the `gemm` crate, which tests its
    /// own NEON kernels; the loops compile to NEON as they are.
    Neon,
    /// Plain Rust at the target's baseline (SSE2 on x86-64): what any other CPU runs.
    Portable,
}

impl CpuKernels {
    /// Whether this path's GEMM is the `gemm` crate's (which reads both operands at any
    /// strides), not vbpr's own blocked kernel.
    pub fn library(self) -> bool {
        matches!(self, CpuKernels::Avx2 | CpuKernels::Neon)
    }

    pub const ALL: [CpuKernels; 4] = [
        CpuKernels::Avx512,
        CpuKernels::Avx2,
        CpuKernels::Neon,
        CpuKernels::Portable,
    ];

    pub fn name(self) -> &'static str {
        match self {
            CpuKernels::Avx512 => "avx512",
            CpuKernels::Avx2 => "avx2",
            CpuKernels::Neon => "neon",
            CpuKernels::Portable => "portable",
        }
    }

    /// Whether this CPU can run the path.
    pub fn available(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            CpuKernels::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            CpuKernels::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "aarch64")]
            CpuKernels::Neon => std::arch::is_aarch64_feature_detected!("neon"),
            CpuKernels::Portable => true,
            #[allow(unreachable_patterns)]
            _ => false,
        }
    }

    /// Every path this CPU can run, fastest first (what the kernel tests loop over).
    pub fn supported() -> Vec<CpuKernels> {
        Self::ALL.into_iter().filter(|k| k.available()).collect()
    }

    /// The fastest path this CPU has.
    pub fn best() -> CpuKernels {
        Self::supported()[0]
    }

    fn parse(s: &str) -> Option<CpuKernels> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }
}

/// The kernel path `$VBPR_CPU_KERNELS` asks for (unset or empty: the best this CPU has), or a
/// one-line error naming what is wrong. The binary checks this at start-up.
pub fn requested_cpu_kernels() -> Result<CpuKernels> {
    let raw = std::env::var("VBPR_CPU_KERNELS").unwrap_or_default();
    if raw.is_empty() {
        return Ok(CpuKernels::best());
    }
    let Some(k) = CpuKernels::parse(&raw) else {
        let names: Vec<&str> = CpuKernels::ALL.iter().map(|k| k.name()).collect();
        bail!(
            "VBPR_CPU_KERNELS={raw}: unknown kernel path (one of {})",
            names.join(", ")
        );
    };
    if !k.available() {
        let have: Vec<&str> = CpuKernels::supported().iter().map(|k| k.name()).collect();
        bail!(
            "VBPR_CPU_KERNELS={raw}: this CPU ({}) cannot run it (it has {})",
            cpu_model(),
            have.join(", ")
        );
    }
    Ok(k)
}

/// The kernel path of this process, fixed at first use.
pub fn cpu_kernels() -> CpuKernels {
    static PATH: std::sync::OnceLock<CpuKernels> = std::sync::OnceLock::new();
    *PATH.get_or_init(|| requested_cpu_kernels().unwrap_or_else(|e| panic!("{e:#}")))
}

/// `/proc/cpuinfo` (its first CPU's fields are the ones read), or None where there is none.
pub fn cpuinfo() -> Option<String> {
    std::fs::read_to_string("/proc/cpuinfo").ok()
}

/// The value of the first `name : value` line of a `/proc/cpuinfo` text.
pub fn cpuinfo_field<'a>(cpuinfo: &'a str, name: &str) -> Option<&'a str> {
    let line = cpuinfo.lines().find(|l| l.starts_with(name))?;
    Some(line.split_once(':')?.1.trim())
}

/// The CPU's model name (`/proc/cpuinfo`: `model name` on x86, `Model` on ARM), for bench lines
/// and error messages.
pub fn cpu_model() -> String {
    cpuinfo()
        .and_then(|s| {
            cpuinfo_field(&s, "model name")
                .or_else(|| cpuinfo_field(&s, "Model"))
                .map(str::to_string)
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

#[cfg(test)]
mod gpu_tests {
    use super::*;

    /// The job's GPU from the variables a scheduler sets, in order, as an index among the
    /// discrete GPUs wgpu lists.
    #[test]
    fn the_gpu_follows_the_jobs_variables() {
        let d = |index: usize, from: &str| GpuBinding::Discrete {
            index,
            from: from.to_string(),
        };
        assert_eq!(
            job_gpu(None, None, None, 4),
            GpuBinding::Default { note: None }
        );
        assert_eq!(
            job_gpu(None, Some("2,3"), Some("0"), 4),
            d(2, "$CUDA_VISIBLE_DEVICES=2,3")
        );
        assert_eq!(job_gpu(None, None, Some("3"), 4), d(3, "$SLURM_JOB_GPUS=3"));
        assert_eq!(job_gpu(Some("1"), Some("2"), None, 4), d(1, "$VBPR_GPU=1"));
        assert_eq!(
            job_gpu(None, Some(""), Some("1"), 4),
            d(1, "$SLURM_JOB_GPUS=1")
        );
        // A cgroup shows the job one GPU that the variable numbers by the node.
        assert_eq!(
            job_gpu(None, Some("5"), None, 1),
            d(0, "$CUDA_VISIBLE_DEVICES=5, the only ones visible here")
        );
        assert!(matches!(
            job_gpu(None, Some("GPU-1a2b"), None, 2),
            GpuBinding::Default { note: Some(n) } if n.contains("UUID")
        ));
        assert_eq!(
            job_gpu(None, Some("1"), None, 0),
            GpuBinding::Default { note: None }
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rollout pool's shape with one pool thread: the pool's only worker waits for a
    /// thread whose rayon work must run on that same worker. A blocking `recv` never returns
    /// here; the test gives it 60 s.
    #[test]
    fn a_pool_worker_waiting_for_threads_that_use_rayon_runs_their_work() {
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap();
            let total = pool.install(|| {
                let (tx, rx) = std::sync::mpsc::channel();
                std::thread::scope(|scope| {
                    for k in 0..3u64 {
                        let tx = tx.clone();
                        let pool = &pool;
                        scope.spawn(move || {
                            // From outside the pool: injected, run by its one worker.
                            let (a, b) = pool.install(|| rayon::join(|| k * 10, || k + 1));
                            tx.send(a + b).unwrap();
                        });
                    }
                    drop(tx);
                    let mut total = 0;
                    while let Some(v) = recv_helping_pool(&rx) {
                        total += v;
                    }
                    total
                })
            });
            done_tx.send(total).unwrap();
        });
        let total = done_rx
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("the pool's worker blocked: the threads' rayon work never ran");
        assert_eq!(total, (0..3u64).map(|k| k * 10 + k + 1).sum::<u64>());
    }

    #[test]
    fn work_on_compute_threads_runs_on_a_pool_worker_and_returns_its_value() {
        let (index, value) = on_compute_threads(|| (rayon::current_thread_index(), 7));
        assert!(index.is_some(), "not on a pool worker");
        assert_eq!(value, 7);
        // Nested: already on a worker, it runs in place.
        assert_eq!(on_compute_threads(|| on_compute_threads(|| 3)), 3);
    }
}
