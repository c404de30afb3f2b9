//! `vbpr`: parse the command line, run it, and turn any error into one line and exit status 1
//! — or, for a run stopped by a signal after its checkpoint, a line with the command that
//! resumes it and exit status 75 (`interrupt::EXIT_INTERRUPTED`).

use clap::Parser;
use vbpr::interrupt::{resume_command, Interrupted, EXIT_INTERRUPTED};

fn main() {
    let cli = vbpr::cli::Cli::parse();
    if cli.no_tensorboard {
        // Set before any thread exists; the processes a sweep starts inherit it.
        std::env::set_var("VBPR_NO_TENSORBOARD", "1");
    }
    vbpr::interrupt::install();
    vbpr::keep_freed_memory();
    // Everything runs on the compute pool's threads (why: `device::on_compute_threads`).
    let result = vbpr::device::on_compute_threads(|| vbpr::cli::run(cli));
    vbpr::checkpoint::record_end(&result);
    if let Err(e) = result {
        if let Some(stop) = e.downcast_ref::<Interrupted>() {
            eprintln!("interrupted: {stop}; resume with: {}", resume_command());
            std::process::exit(EXIT_INTERRUPTED);
        }
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
