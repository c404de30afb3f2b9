//! vbpr's GEMM shapes on one thread, through every kernel path this CPU has and through the
//! `gemm` crate: GFLOP/s as JSON lines and a table. `cargo bench --bench gemm`

fn main() -> anyhow::Result<()> {
    vbpr::bench::run_gemm(0.5)?;
    Ok(())
}
