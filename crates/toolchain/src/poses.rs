//! The pose chain over a BOP split, as `predict-pose` and `eval --metric add-s` run it
//! (`planner::pose::PoseModel` does the work).

use anyhow::Context;
use formats::bop::PoseResult;
use planner::pose::{Chain, PoseModel};
use std::path::Path;
use std::time::Instant;

/// The pose results of every image of `split` (its first `limit`, where given) with their
/// run times (seconds), by the checkpoint with `chain` after it; with `all_starts` every
/// start's refined pose before the tilt reader (`PoseModel::all_starts`, `--all-starts`).
pub fn predict(
    checkpoint: &Path,
    data: &Path,
    (split, limit): (&str, Option<usize>),
    chain: &Chain,
    (all_starts, quiet): (bool, bool),
) -> anyhow::Result<Vec<(PoseResult, f64)>> {
    let images = (split, limit);
    if all_starts {
        let chain = Chain { refine: planner::pose::Refine::Silhouette, tilt: None, ..chain.clone() };
        let model = PoseModel::load_chain(checkpoint, &chain)?;
        each_image(data, images, quiet, |im| model.all_starts_image(im))
    } else {
        let model = PoseModel::load_chain(checkpoint, chain)?;
        each_image(data, images, quiet, |im| Ok(vec![model.predict_image(im)?]))
    }
}

/// `results` of each image of the split (its first `limit`), each with the image's run time.
fn each_image(
    data: &Path,
    (split, limit): (&str, Option<usize>),
    quiet: bool,
    results: impl Fn(&formats::bop::SplitImage) -> Result<Vec<PoseResult>, planner::PlanError>,
) -> anyhow::Result<Vec<(PoseResult, f64)>> {
    let mut images = formats::bop::read_split(data, split).with_context(|| format!("reading {}", data.display()))?;
    images.truncate(limit.unwrap_or(usize::MAX));
    let bar = crate::progress::bar(images.len() as u64, "poses", quiet);
    let mut out = Vec::with_capacity(images.len());
    for im in &images {
        let t0 = Instant::now();
        let rs = results(im).with_context(|| format!("predicting {}", im.rgb.display()))?;
        let time = t0.elapsed().as_secs_f64();
        out.extend(rs.into_iter().map(|r| (r, time)));
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(out)
}
