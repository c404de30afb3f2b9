//! `vbpr`: parse the command line, run it, and turn any error into one line and exit status 1.

use clap::Parser;

fn main() {
    let cli = vbpr::cli::Cli::parse();
    // Everything runs on the compute pool's threads (why: `device::on_compute_threads`).
    if let Err(e) = vbpr::device::on_compute_threads(|| vbpr::cli::run(cli)) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
