//! Shared by the bench targets: their flags (`cargo bench --bench NAME -- --devices cpu,gpu
//! --batch-sizes 32,256 --steps 10 --warmup 3 [--cpu-batches]`), parsed by hand so the targets need no harness.

use vbpr::device::DeviceChoice;

pub struct Flags {
    pub devices: Vec<DeviceChoice>,
    pub batch_sizes: Vec<usize>,
    pub steps: u64,
    pub warmup: u64,
    /// `--cpu-batches`: on gpu, batches assembled on the CPU instead of the device store.
    pub cpu_batches: bool,
}

pub fn flags() -> Flags {
    let mut f = Flags {
        devices: vec![DeviceChoice::Cpu],
        batch_sizes: vec![32, 256],
        steps: 10,
        warmup: 3,
        cpu_batches: false,
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || it.next().cloned().unwrap_or_default();
        match a.as_str() {
            "--devices" => {
                f.devices = value()
                    .split(',')
                    .map(|d| match d {
                        "gpu" => DeviceChoice::Gpu,
                        "auto" => DeviceChoice::Auto,
                        _ => DeviceChoice::Cpu,
                    })
                    .collect()
            }
            "--batch-sizes" => {
                f.batch_sizes = value().split(',').filter_map(|b| b.parse().ok()).collect()
            }
            "--steps" => f.steps = value().parse().unwrap_or(f.steps),
            "--warmup" => f.warmup = value().parse().unwrap_or(f.warmup),
            "--cpu-batches" => f.cpu_batches = true,
            // `cargo bench` passes `--bench`; anything else is ignored.
            _ => {}
        }
    }
    f
}
