//! `toolchain merge-shards`: finishes a gen-soles or gen-occlusions dataset written in
//! shards, whichever the folder holds.

use crate::cli::MergeShardsArgs;
use anyhow::Context;
use std::process::ExitCode;

/// Writes the COCO files (gen-soles) or `pairs.jsonl` (gen-occlusions) from the parts.
pub fn run(a: MergeShardsArgs) -> anyhow::Result<ExitCode> {
    let ctx = || format!("merging shards in {}", a.dir.display());
    if a.dir.join("manifest.json").exists() && !a.dir.join("dataset.json").exists() {
        let n = synth::occlusions::merge_shards(&a.dir).with_context(ctx)?;
        eprintln!("merged {n} pairs into {}/pairs.jsonl", a.dir.display());
    } else {
        let s = synth::soles::merge_shards(&a.dir).with_context(ctx)?;
        eprintln!("merged {} images of {} scenes into {}/annotations", s.images, s.scenes, a.dir.display());
    }
    Ok(ExitCode::SUCCESS)
}
