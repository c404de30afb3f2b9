//! Batch assembly (DrQ+BC's obs and next obs, shifted, as device tensors) and dataset load;
//! one JSON line each. `cargo bench --bench data -- --devices cpu --batch-sizes 32,256`

mod common;

fn main() -> anyhow::Result<()> {
    let f = common::flags();
    // On the compute pool's threads, as the binary runs (`device::on_compute_threads`).
    vbpr::device::on_compute_threads(|| {
        vbpr::bench::run(&vbpr::bench::BenchArgs {
            benches: vec![vbpr::bench::Bench::Batch],
            devices: f.devices,
            batch_sizes: f.batch_sizes,
            warmup: f.warmup,
            steps: f.steps,
            load_shards: 8,
            env_tasks: Vec::new(),
            env_steps: 0,
            cpu_batches: f.cpu_batches,
        })
    })?;
    Ok(())
}
