//! `toolchain gen-demos`.

use crate::cli::GenDemosArgs;
use crate::progress;
use anyhow::Context;
use std::process::ExitCode;
use synth::demos::{self, GenDemos};

/// Writes the demonstrations.
pub fn run(a: GenDemosArgs) -> anyhow::Result<ExitCode> {
    let cfg = GenDemos { videos: a.videos, frames: a.frames, seed: a.seed };
    let bar = progress::bar(u64::from(a.videos) * u64::from(a.frames), "gen-demos", a.common.quiet);
    let tips = demos::generate(&a.out, &cfg, &|| bar.inc(1))
        .with_context(|| format!("generating demonstrations into {}", a.out.display()))?;
    bar.finish_and_clear();
    if !a.common.quiet {
        let n = u64::from(a.videos) * u64::from(a.frames);
        eprintln!(
            "wrote {} videos of {} frames to {} (the blade's tip in view in {tips} of {n})",
            a.videos,
            a.frames,
            a.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
