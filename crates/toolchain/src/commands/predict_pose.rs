//! `toolchain predict-pose --checkpoint checkpoints/pose --data BOP_DIR [--split test] --out PRED.json [--csv F]
//! [--refine silhouette|none] [--tilt DIR|none] [--verify DIR|none] [--starts 6] [--all-starts] [--limit N]`.

use crate::cli::{PoseRefine, PredictPoseArgs};
use anyhow::Context;
use formats::bop::PoseResult;
use planner::pose::PoseModel;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// The tilt reader's folder `--tilt` names for the pose checkpoint `checkpoint`: the one
/// given, none for `none`, and by default `tilt` beside the checkpoint where it holds a
/// `config.json`.
pub fn tilt_dir(checkpoint: &Path, tilt: Option<&str>) -> Option<PathBuf> {
    beside(checkpoint, tilt, "tilt")
}

/// The verifier's folder `--verify` names, as [`tilt_dir`] (`verify` beside the checkpoint
/// by default).
pub fn verify_dir(checkpoint: &Path, verify: Option<&str>) -> Option<PathBuf> {
    beside(checkpoint, verify, "verify")
}

/// The folder `flag` names: none for `none`, and by default `name` beside the checkpoint
/// where it holds a `config.json`.
fn beside(checkpoint: &Path, flag: Option<&str>, name: &str) -> Option<PathBuf> {
    match flag {
        Some("none") => None,
        Some(dir) => Some(PathBuf::from(dir)),
        None => {
            let beside = checkpoint.parent().map_or_else(|| PathBuf::from(name), |p| p.join(name));
            beside.join("config.json").is_file().then_some(beside)
        }
    }
}

/// The models after the pose network: the tilt reader's folder and the verifier's.
#[derive(Debug, Clone, Copy, Default)]
pub struct After<'a> {
    /// The tilt reader's folder ([`tilt_dir`]).
    pub tilt: Option<&'a Path>,
    /// The verifier's folder ([`verify_dir`]).
    pub verify: Option<&'a Path>,
}

/// The pose results of every image of `split` (its first `limit`, where given) with their
/// run times (seconds); `after` the reader's and the verifier's folders ([`tilt_dir`],
/// [`verify_dir`]), used with `--refine silhouette`, as are `starts`
/// (`planner::pose::MultiStart`).
pub fn predict(
    checkpoint: &Path,
    data: &Path,
    (split, limit): (&str, Option<usize>),
    (refine, after, starts): (PoseRefine, After, u32),
    quiet: bool,
) -> anyhow::Result<Vec<(PoseResult, f64)>> {
    let model = load(checkpoint, (refine, after, starts))?;
    each_image(data, (split, limit), quiet, |im| Ok(vec![model.predict_image(im)?]))
}

/// As [`predict`] with `--all-starts`: every start's refined pose before the tilt reader
/// (`planner::pose::PoseModel::all_starts`), each with its frame's run time.
pub fn predict_all_starts(
    checkpoint: &Path,
    data: &Path,
    (split, limit): (&str, Option<usize>),
    (after, starts): (After, u32),
    quiet: bool,
) -> anyhow::Result<Vec<(PoseResult, f64)>> {
    let model = load(checkpoint, (PoseRefine::Silhouette, After { tilt: None, ..after }, starts))?;
    each_image(data, (split, limit), quiet, |im| model.all_starts_image(im))
}

/// The pose checkpoint with what follows it ([`predict`]).
fn load(checkpoint: &Path, (refine, after, starts): (PoseRefine, After, u32)) -> anyhow::Result<PoseModel> {
    let mut model = PoseModel::load(checkpoint)
        .with_context(|| format!("loading {}", checkpoint.display()))?
        .with_refine(refine.into())
        .with_starts(planner::pose::MultiStart {
            starts: models::pose::Starts { n: starts as usize, ..planner::pose::MultiStart::default().starts },
            ..Default::default()
        });
    if let Some(dir) = after.tilt {
        model = model.with_tilt_reader(dir).with_context(|| format!("loading the tilt reader {}", dir.display()))?;
    }
    if let Some(dir) = after.verify {
        model = model.with_verifier(dir).with_context(|| format!("loading the verifier {}", dir.display()))?;
    }
    Ok(model)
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

pub fn run(a: PredictPoseArgs) -> anyhow::Result<ExitCode> {
    let checkpoint = match &a.checkpoint {
        Some(c) => c.clone(),
        None => planner::checkpoints::Checkpoints::resolve(None)?.model("pose")?,
    };
    let tilt = tilt_dir(&checkpoint, a.chain.tilt.as_deref());
    let verify = verify_dir(&checkpoint, a.chain.verify.as_deref());
    let after = After { tilt: tilt.as_deref(), verify: verify.as_deref() };
    let images = (a.split.as_str(), a.limit);
    let results = if a.all_starts {
        if a.chain.refine != PoseRefine::Silhouette {
            anyhow::bail!("--all-starts needs --refine silhouette (the starts are the silhouette refinement's)");
        }
        predict_all_starts(&checkpoint, &a.data, images, (after, a.chain.starts), a.common.quiet)?
    } else {
        predict(&checkpoint, &a.data, images, (a.chain.refine, after, a.chain.starts), a.common.quiet)?
    };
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
