//! `toolchain eval`.

use crate::cli::EvalArgs;
use anyhow::{Context, bail};
use formats::truth::Lighting;
use planner::config::{ReconstructKind, SegmenterKind};
use planner::pipeline::{Planner, Reconstruct};
use std::process::ExitCode;

/// Runs one metric, prints a table, writes `--json`.
pub fn run(a: EvalArgs) -> anyhow::Result<ExitCode> {
    if a.metric == "orientation" {
        let demos = a.demos.as_ref().context("--metric orientation needs --demos DIR")?;
        let learned = a.orientation.as_ref().context("--metric orientation needs --orientation F")?;
        let m: synth::demos::DemosFile = formats::io::read_json(&demos.join("demos.json"))?;
        #[derive(serde::Deserialize)]
        struct Learned {
            #[serde(rename = "R")]
            r: [[f64; 3]; 3],
            frames_used: Option<usize>,
        }
        let raw: serde_json::Value = formats::io::read_json(learned)?;
        let l: Learned = serde_json::from_value(raw.clone())
            .with_context(|| format!("{}: not a learned orientation (R, frames_used)", learned.display()))?;
        let to = |r: [[f64; 3]; 3]| nalgebra::Matrix3::from_fn(|i, j| r[i][j]);
        let angle = geom::frames::angle_between_deg(&to(l.r), &to(m.r_prime_true));
        // What the learned file says of itself: where its poses came from, and how many
        // frames its gates kept.
        let mut by = serde_json::json!({"videos": m.videos.len(), "learned": learned.display().to_string()});
        for key in ["poses", "frames_rejected", "frames_outliers", "videos_skipped", "spread_deg"] {
            if let Some(v) = raw.get(key) {
                by[key] = v.clone();
            }
        }
        let report = eval::Report {
            metric: "orientation".into(),
            value: angle,
            n: l.frames_used.unwrap_or(0),
            by,
            extra: Default::default(),
        };
        return print(&a, &report);
    }
    let data = a.data.clone().with_context(|| format!("--metric {} needs --data DIR", a.metric))?;
    if a.metric == "add-s" {
        if !(0.0..=1.0).contains(&a.visib_gt_min) {
            bail!("--visib-gt-min {}: a visible share between 0 and 1", a.visib_gt_min);
        }
        // Pose results from --poses, or predicted here by --checkpoint (checkpoints/pose).
        let report = match &a.poses {
            Some(poses) => eval::add_s(&data, &a.split, poses, a.visib_gt_min).with_context(|| {
                format!("evaluating add-s of {} on {} ({})", poses.display(), data.display(), a.split)
            })?,
            None => {
                let ckpt = match &a.checkpoint {
                    Some(c) => c.clone(),
                    None => planner::checkpoints::Checkpoints::resolve(a.checkpoints.as_deref())?.model("pose")?,
                };
                let chain = a.chain.resolve(&ckpt);
                let results = crate::poses::predict(&ckpt, &data, (&a.split, None), &chain, (false, false))?;
                let poses: Vec<_> = results.iter().map(|r| r.0.clone()).collect();
                let mut report = eval::add_s_of(&data, &a.split, &poses, a.visib_gt_min).with_context(|| {
                    format!("evaluating add-s of {} on {} ({})", ckpt.display(), data.display(), a.split)
                })?;
                let ms = results.iter().map(|r| r.1).sum::<f64>() * 1e3 / results.len().max(1) as f64;
                report.by["ms_per_frame"] = serde_json::json!(ms);
                report.by["checkpoint"] = serde_json::json!(ckpt.display().to_string());
                let refine = clap::ValueEnum::to_possible_value(&a.chain.refine).map(|v| v.get_name().to_owned());
                report.by["refine"] = serde_json::json!(refine);
                report.by["tilt"] = serde_json::json!(chain.tilt.map(|d| d.display().to_string()));
                report.by["verify"] = serde_json::json!(chain.verify.map(|d| d.display().to_string()));
                report.by["starts"] = serde_json::json!(a.chain.starts);
                report
            }
        };
        return print(&a, &report);
    }
    // --checkpoint names the folder of the model the metric concerns; the others come
    // from the checkpoints folder (found as `plan` finds it). The learned stages are the
    // defaults, and a model one needs and cannot load is an error naming its folder.
    let concerned = if a.metric == "recon-ap" { "pix2pix" } else { "seg" };
    let root = planner::checkpoints::Checkpoints::resolve(a.checkpoints.as_deref())?;
    let folder = |model: &str| -> anyhow::Result<std::path::PathBuf> {
        match &a.checkpoint {
            Some(c) if model == concerned => Ok(c.clone()),
            _ => Ok(root.model(model)?),
        }
    };
    let cfg = a.planner.config()?;
    let oracle_mask = cfg.segmenter == SegmenterKind::Truth;
    let use_model = cfg.segmenter == SegmenterKind::Model || a.metric == "segm-ap";
    let model = if use_model {
        let ckpt = folder("seg")?;
        Some(std::sync::Arc::new(
            planner::model::SegModel::load(&ckpt)
                .with_context(|| format!("loading the segmentation checkpoint {}", ckpt.display()))?,
        ))
    } else {
        None
    };
    let tdir = a.templates.clone().unwrap_or_else(|| data.join("templates"));
    // The mask metrics match no template: a COCO-only set (`import coco`) has none.
    let masks_only = matches!(a.metric.as_str(), "segm-iou" | "segm-ap");
    if !masks_only && data.join(format!("annotations/{}.json", a.split)).is_file() {
        // A COCO-only set: say so before its missing templates do.
        eval::require_truth(&data, &a.split)?;
    }
    let templates = if masks_only && a.templates.is_none() && !tdir.exists() {
        Vec::new()
    } else {
        planner::template::load_dir(&tdir).with_context(|| format!("loading templates from {}", tdir.display()))?
    };
    let camera = formats::camera::read_camera(&data.join("camera.json"), None)?;
    let mut planner = Planner::new(templates, camera);
    cfg.apply(&mut planner);
    if let Some(m) = &model {
        planner.segmentation = planner::pipeline::Segmentation::Learned(m.clone());
    }
    if cfg.reconstruct == ReconstructKind::Pix2pix {
        let p2p = folder("pix2pix")?;
        planner.reconstruct = Reconstruct::Pix2pix(std::sync::Arc::new(
            planner::reconstruct::Pix2pixModel::load(&p2p)
                .with_context(|| format!("loading the pix2pix checkpoint {}", p2p.display()))?,
        ));
    }
    let lighting = match a.lighting.as_deref() {
        None => None,
        Some(l) => Some(
            Lighting::ALL
                .into_iter()
                .find(|x| x.name() == l)
                .with_context(|| format!("--lighting must be standard, brighter or darker, got {l:?}"))?,
        ),
    };
    let clamps = match a.clamps.as_deref() {
        None => None,
        Some("with") => Some(true),
        Some("without") => Some(false),
        Some(o) => bail!("--clamps must be with or without, got {o:?}"),
    };
    let sel = eval::Selection { oracle_mask, lighting, clamps };
    let ctx = || format!("evaluating {} on {} ({})", a.metric, data.display(), a.split);
    let report = match a.metric.as_str() {
        "segm-iou" => eval::segm_iou(&data, &a.split, &sel, &planner),
        "segm-ap" => match &model {
            Some(m) => eval::segm_ap::segm_ap(&data, &a.split, &sel, m, &planner, a.predictions_out.as_deref()),
            None => bail!("--metric segm-ap needs a segmentation checkpoint"),
        },
        "recon-ap" => eval::recon::recon_ap(&data, &a.split, &sel, &planner, a.predictions_out.as_deref()),
        "burrs" => eval::burrs(&data, &a.split, &sel, &planner),
        "path-error" => eval::path_error(&data, &a.split, &sel, &planner),
        other => bail!(
            "--metric must be segm-iou, segm-ap, recon-ap, burrs, path-error, add-s or orientation, got {other:?}"
        ),
    }
    .with_context(ctx)?;
    print(&a, &report)
}

fn print(a: &EvalArgs, report: &eval::Report) -> anyhow::Result<ExitCode> {
    // A table on stdout; a reader that stops early (`| head`) is not an error, a full
    // disk is.
    let mut table = String::new();
    table.push_str(&format!("{:<12} {:>10} {:>6}\n", "metric", "value", "n"));
    table.push_str(&format!("{:<12} {:>10.4} {:>6}\n", report.metric, report.value, report.n));
    for (k, v) in &report.extra {
        table.push_str(&format!("  {k:<24} {v}\n"));
    }
    if let Some(by) = report.by.as_object() {
        for (k, v) in by {
            if !matches!(v, serde_json::Value::Array(_)) && k != "per_scene" {
                table.push_str(&format!("  {k:<24} {v}\n"));
            }
        }
    }
    formats::io::write_stdout(table.as_bytes()).context("writing the table to standard output")?;
    if let Some(p) = &a.json {
        formats::io::write_json(p, &report)?;
    }
    Ok(ExitCode::SUCCESS)
}
