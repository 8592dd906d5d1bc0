//! `toolchain gen-occlusions`.

use crate::cli::GenOcclusionsArgs;
use crate::progress;
use anyhow::Context;
use std::process::ExitCode;
use synth::occlusions::{self, OcclusionConfig, Outcome};
use synth::soles::Shard;

/// Parses `MIN..MAX`.
fn range<T: std::str::FromStr + Copy>(flag: &str, s: &str) -> anyhow::Result<[T; 2]> {
    let parse = |v: &str| v.trim().parse::<T>().ok();
    match s.split_once("..").map(|(a, b)| (parse(a), parse(b))) {
        Some((Some(a), Some(b))) => Ok([a, b]),
        _ => anyhow::bail!("{flag} must be MIN..MAX, got {s:?}"),
    }
}

/// Generates the pairs (or one shard) and prints what it did.
pub fn run(a: GenOcclusionsArgs) -> anyhow::Result<ExitCode> {
    let shard: Option<Shard> = a.shard.as_deref().map(str::parse).transpose()?;
    let (sources, masks) = match &a.masks {
        Some(dir) => {
            let (s, m) = occlusions::mask_sources(dir).context("reading --masks")?;
            (Some(s), m)
        }
        None => (None, Vec::new()),
    };
    let cfg = OcclusionConfig {
        seed: a.seed,
        n_masks: a.n_masks,
        n_gt: a.n_gt,
        per_gt: a.per_gt,
        size: a.size,
        radius_at_256: range("--radius", &a.radius)?,
        discs: range("--discs", &a.discs)?,
        val_frac: a.val_frac,
        masks: sources,
        offset: a.offset,
    };
    // The count and the size are checked before anything is drawn (a pair is 2S x S, about
    // 0.05 bytes a pixel as a PNG of a binary mask).
    let pairs = (cfg.n_base() as u64).saturating_mul(a.n_gt as u64).saturating_mul(a.per_gt as u64);
    let side = u64::from(a.size);
    let todo = shard.map_or(pairs, |s| pairs.div_ceil(s.count));
    let bytes = todo as f64 * (2 * side * side) as f64 * 0.05;
    crate::budget::check(&a.out, (pairs, "pairs", "--n-masks x --n-gt x --per-gt"), (2 * side, side), bytes)?;
    let n_gts = cfg.total() / cfg.per_gt.max(1);
    let bar = progress::bar(n_gts as u64, "gen-occlusions", a.common.quiet);
    let start = std::time::Instant::now();
    let outcome = occlusions::generate(&a.out, &cfg, masks, shard, &|| bar.inc(1))
        .with_context(|| format!("generating occlusion pairs into {}", a.out.display()))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    match outcome {
        Outcome::AlreadyComplete(n) => {
            eprintln!("{} already holds these {n} pairs: nothing to do", a.out.display());
        }
        Outcome::Wrote(n) if !a.common.quiet => {
            let rest = match shard {
                None => format!(" ({} train, {} val)", cfg.total() - cfg.n_val(), cfg.n_val()),
                Some(s) => format!(
                    " (shard {}/{}; run `toolchain merge-shards {}` once all shards are done)",
                    s.index,
                    s.count,
                    a.out.display()
                ),
            };
            eprintln!(
                "wrote {n} pairs to {} in {secs:.2} s ({:.0} pairs/s){rest}",
                a.out.display(),
                n as f64 / secs.max(1e-9)
            );
        }
        Outcome::Wrote(_) => {}
    }
    Ok(ExitCode::SUCCESS)
}
