//! Every update vbpr trains with (BPR, DrQ+BC scratch / frozen with shift / frozen convs /
//! cached, DrQ+CQL, BC), timed as the training loops run them; one JSON line each.
//! `cargo bench --bench updates -- --devices cpu,gpu --batch-sizes 32,256`

mod common;

fn main() -> anyhow::Result<()> {
    let f = common::flags();
    // On the compute pool's threads, as the binary runs (`device::on_compute_threads`).
    vbpr::device::on_compute_threads(|| {
        vbpr::bench::run(&vbpr::bench::BenchArgs {
            benches: vbpr::bench::Bench::UPDATES.to_vec(),
            devices: f.devices,
            batch_sizes: f.batch_sizes,
            warmup: f.warmup,
            steps: f.steps,
            load_shards: 0,
            env_tasks: Vec::new(),
            env_steps: 0,
            cpu_batches: f.cpu_batches,
        })
    })?;
    Ok(())
}
