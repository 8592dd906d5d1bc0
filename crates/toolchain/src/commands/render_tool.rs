//! `toolchain render-tool`.

use crate::cli::RenderToolArgs;
use crate::progress;
use anyhow::{Context, bail};
use std::process::ExitCode;
use synth::render_tool::{self, RenderTool};
use synth::soles::Shard;

/// Renders the frames (or a shard of the scenes) and prints what it wrote.
pub fn run(a: RenderToolArgs) -> anyhow::Result<ExitCode> {
    let shard: Option<Shard> = a.shard.as_deref().map(str::parse).transpose()?;
    let (w, h) = match a.size.split_once('x').map(|(w, h)| (w.parse::<u32>(), h.parse::<u32>())) {
        Some((Ok(w), Ok(h))) => (w, h),
        _ => bail!("--size must be WxH, got {:?}", a.size),
    };
    if a.n == 0 {
        bail!("--n must be at least 1");
    }
    let camera = match &a.camera {
        Some(p) => {
            let c = formats::camera::read_camera(p, None).context("reading --camera")?;
            formats::bop::BopCamera {
                cx: c.cx,
                cy: c.cy,
                fx: c.fx,
                fy: c.fy,
                width: c.width,
                height: c.height,
                depth_scale: 1.0,
            }
        }
        None => RenderTool::camera_for(w, h),
    };
    // About 1.7 bytes a pixel a frame (colour, depth, masks, visible masks).
    let (cw, ch) = (u64::from(camera.width), u64::from(camera.height));
    let todo = shard.map_or(a.n, |s| a.n.div_ceil(s.count));
    crate::budget::check(&a.out, (a.n, "frames", "--n"), (cw, ch), todo as f64 * (cw * ch) as f64 * 1.7)?;
    let cfg = RenderTool { n: a.n, seed: a.seed, camera };
    let bar = progress::bar(a.n, "render-tool", a.common.quiet);
    let start = std::time::Instant::now();
    let n = render_tool::generate(&a.out, &cfg, shard, &|| bar.inc(1))
        .with_context(|| format!("rendering tool frames into {}", a.out.display()))?;
    bar.finish_and_clear();
    if !a.common.quiet {
        let secs = start.elapsed().as_secs_f64();
        eprintln!("wrote {n} frames to {} in {secs:.1} s ({:.1} frames/s)", a.out.display(), n as f64 / secs.max(1e-9));
    }
    Ok(ExitCode::SUCCESS)
}
