//! `toolchain seal DIR..`: the weights' checksums into each checkpoint's manifest.

use crate::cli::SealArgs;
use anyhow::Context;
use std::process::ExitCode;

/// Seals every folder ([`models::checkpoint::seal`]: a folder whose weights do not fit
/// its config or hold a non-finite value is left unsealed, and the command fails).
pub fn run(a: SealArgs) -> anyhow::Result<ExitCode> {
    for dir in &a.dirs {
        let hex = models::checkpoint::seal(dir).with_context(|| format!("sealing {}", dir.display()))?;
        eprintln!("{}: model.bpk sha256 {hex}", dir.display());
    }
    Ok(ExitCode::SUCCESS)
}
