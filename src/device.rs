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
        let name = hardware_gpu_adapter()
            .or_else(any_wgpu_adapter)
            .unwrap_or_else(|| "no adapter found".to_string());
        if name == "no adapter found" {
            bail!("--device gpu: wgpu found no adapter (install mesa-vulkan-drivers for a CPU fallback)");
        }
        set_env("BURN_DEVICE", "wgpu");
        ComputeDevice {
            device: Device::wgpu(DeviceKind::DefaultDevice),
            description: format!("wgpu ({name})"),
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
