//! `toolchain gen-soles`.

use crate::cli::GenSolesArgs;
use crate::progress;
use anyhow::Context;
use std::process::ExitCode;
use synth::soles::{self, GenSoles, Shard};

/// Generates the dataset (or one shard) and prints what it wrote.
pub fn run(a: GenSolesArgs) -> anyhow::Result<ExitCode> {
    if a.n == 0 {
        anyhow::bail!("--n must be at least 1");
    }
    let shard: Option<Shard> = a.shard.as_deref().map(str::parse).transpose()?;
    let camera = match &a.camera {
        Some(p) => formats::camera::read_camera(p, None).context("reading --camera")?,
        None => geom::Camera::default(),
    };
    let todo = match shard {
        None => a.n,
        Some(s) => (a.n + s.count - 1 - s.index) / s.count,
    };
    // About 2.2 bytes a pixel a scene (three lights of the test scenes, masks, truth).
    let (w, h) = (u64::from(camera.width), u64::from(camera.height));
    crate::budget::check(&a.out, (a.n, "scenes", "--n"), (w, h), todo as f64 * (w * h) as f64 * 2.2)?;
    let world = match &a.world {
        Some(p) => synth::world::World::from_file(p)?,
        None => synth::world::World::Default,
    };
    let cfg = GenSoles { n: a.n, seed: a.seed, camera, world };
    let bar = progress::bar(todo, "gen-soles", a.common.quiet);
    let start = std::time::Instant::now();
    let summary = soles::generate(&a.out, &cfg, shard, &|| bar.inc(1))
        .with_context(|| format!("generating sole scenes into {}", a.out.display()))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let what = match shard {
        None => String::new(),
        Some(s) => format!(
            " (shard {}/{}; run `toolchain merge-shards {}` once all shards are done)",
            s.index,
            s.count,
            a.out.display()
        ),
    };
    if a.common.quiet {
        return Ok(ExitCode::SUCCESS);
    }
    eprintln!(
        "wrote {} scenes, {} images to {} in {:.1} s ({:.1} scenes/s){what}",
        summary.scenes,
        summary.images,
        a.out.display(),
        secs,
        summary.scenes as f64 / secs.max(1e-9)
    );
    Ok(ExitCode::SUCCESS)
}
