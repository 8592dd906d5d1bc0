//! `toolchain predict-pose --checkpoint checkpoints/pose --data BOP_DIR [--split test] --out PRED.json [--csv F]
//! [--refine silhouette|none] [--tilt DIR|none] [--verify DIR|none] [--starts 6] [--all-starts] [--limit N]`.

use crate::cli::{PoseRefine, PredictPoseArgs};
use anyhow::Context;
use formats::bop::PoseResult;
use std::process::ExitCode;

pub fn run(a: PredictPoseArgs) -> anyhow::Result<ExitCode> {
    let checkpoint = match &a.checkpoint {
        Some(c) => c.clone(),
        None => planner::checkpoints::Checkpoints::resolve(None)?.model("pose")?,
    };
    let chain = a.chain.resolve(&checkpoint);
    let images = (a.split.as_str(), a.limit);
    if a.all_starts && a.chain.refine != PoseRefine::Silhouette {
        anyhow::bail!("--all-starts needs --refine silhouette (the starts are the silhouette refinement's)");
    }
    let results = crate::poses::predict(&checkpoint, &a.data, images, &chain, (a.all_starts, a.common.quiet))?;
    let poses: Vec<PoseResult> = results.iter().map(|r| r.0.clone()).collect();
    planner::pose::write_results(&a.out, &poses)?;
    if let Some(csv) = &a.csv {
        formats::io::write_atomic(csv, planner::pose::bop19_csv(&results).as_bytes())
            .with_context(|| format!("writing {}", csv.display()))?;
    }
    if !a.common.quiet {
        let ms = results.iter().map(|r| r.1).sum::<f64>() * 1e3 / results.len().max(1) as f64;
        eprintln!("{} poses ({ms:.1} ms a frame) written to {}", results.len(), a.out.display());
    }
    Ok(ExitCode::SUCCESS)
}
