//! `toolchain merge-shards`.

use crate::cli::MergeShardsArgs;
use anyhow::Context;
use std::process::ExitCode;

/// Writes the COCO files from the shards' parts.
pub fn run(a: MergeShardsArgs) -> anyhow::Result<ExitCode> {
    let s = synth::soles::merge_shards(&a.dir).with_context(|| format!("merging shards in {}", a.dir.display()))?;
    eprintln!("merged {} images of {} scenes into {}/annotations", s.images, s.scenes, a.dir.display());
    Ok(ExitCode::SUCCESS)
}
