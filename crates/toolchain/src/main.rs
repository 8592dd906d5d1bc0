//! `toolchain`: dataset generation, training and evaluation for the sole deburring
//! pipeline. `main` parses the command line and prints the error chain on failure.

mod budget;
mod cli;
mod commands;
mod poses;
mod progress;

use clap::Parser;
use std::process::ExitCode;

/// mimalloc keeps freed frame-sized buffers for the next image instead of unmapping them:
/// `gen-soles --world recipes/world-random.toml` 12-30 % faster (docs/results/speed.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match commands::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
