//! `vbpr`: parse the command line, run it, and turn any error into one line and exit status 1.

use clap::Parser;

fn main() {
    if let Err(e) = vbpr::cli::run(vbpr::cli::Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
