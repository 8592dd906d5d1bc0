//! `plan`: one top-view photo of a sole in, the ordered 6D tool poses that deburr it out
//! (the paper's vision module with the classic segmentation until a learned one is
//! bundled). `main` parses the command line and prints the error chain on failure.

mod cli;
mod overlay;

use anyhow::{Context, bail};
use clap::Parser;
use cli::{Cli, Format, OrderArg, ReconstructArg, SegmenterArg};
use nalgebra::Matrix3;
use planner::path::Order;
use planner::pipeline::Planner;
use planner::segment::Segmenter;
use planner::template;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// R' from `{"R": [[...], [...], [...]]}`, checked to be a rotation.
fn read_orientation(path: &Path) -> anyhow::Result<Matrix3<f64>> {
    #[derive(serde::Deserialize)]
    struct File {
        #[serde(rename = "R")]
        r: [[f64; 3]; 3],
    }
    let f: File = formats::io::read_json(path)?;
    let m = Matrix3::from_fn(|i, j| f.r[i][j]);
    if (m.transpose() * m - Matrix3::identity()).abs().max() > 1e-6 || (m.determinant() - 1.0).abs() > 1e-6 {
        bail!("{}: \"R\" is not a rotation matrix (orthonormal, determinant 1)", path.display());
    }
    Ok(m)
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let t_load = Instant::now();
    let (name, bytes, out, overlay) = if cli.demo {
        (
            "datasets/samples/sole/scene.png".to_owned(),
            planner::bundled::DEMO_SCENE.to_vec(),
            Some(PathBuf::from("plan.json")),
            Some(PathBuf::from("overlay.png")),
        )
    } else {
        let p = cli.image.clone().context("--image is required")?;
        let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
        (p.display().to_string(), bytes, cli.out.clone(), cli.overlay.clone())
    };
    let img = image::load_from_memory(&bytes).with_context(|| format!("{name}: not a readable PNG or JPEG"))?.to_rgb8();
    let (w, h) = img.dimensions();
    let templates = match &cli.templates {
        Some(dir) => template::load_dir(dir).with_context(|| format!("loading templates from {}", dir.display()))?,
        None => planner::bundled::templates().context("loading the bundled templates")?,
    };
    let camera = match &cli.camera {
        Some(p) => formats::camera::read_camera(p, None)?,
        None => geom::Camera::default(),
    };
    if (camera.width, camera.height) != (w, h) {
        bail!("{name} is {w}x{h} but the camera is {}x{}", camera.width, camera.height);
    }
    let mut planner = Planner::new(templates, camera);
    planner.segmenter = match cli.segmenter {
        SegmenterArg::Otsu => Segmenter::Otsu,
        SegmenterArg::Adaptive => Segmenter::from_name("adaptive").unwrap_or(Segmenter::Otsu),
        SegmenterArg::Simple => Segmenter::Simple(127),
    };
    if let ReconstructArg::None = cli.reconstruct {
        planner.reconstruct = planner::pipeline::Reconstruct::None;
    }
    planner.order = match cli.order {
        OrderArg::Contour => Order::Contour,
        OrderArg::Alg2 => Order::Alg2,
    };
    if cli.step_mm.is_nan() || cli.step_mm <= 0.0 {
        bail!("--step-mm must be positive, got {}", cli.step_mm);
    }
    planner.step_mm = cli.step_mm;
    if cli.min_burr_px.is_nan() || cli.min_burr_px <= 0.0 {
        bail!("--min-burr-px must be positive, got {}", cli.min_burr_px);
    }
    planner.burrs.min_height_px = cli.min_burr_px;
    planner.burrs.low_px = planner.burrs.low_px.min(cli.min_burr_px / 2.0);
    // R' (eq. 7): --orientation, else a learned checkpoints/orientation.json, else the
    // fixed default.
    let learned = Path::new("checkpoints/orientation.json");
    match &cli.orientation {
        Some(p) => planner.tool_rotation = read_orientation(p)?,
        None if learned.is_file() => planner.tool_rotation = read_orientation(learned)?,
        None => {}
    }
    let load = t_load.elapsed().as_secs_f64() * 1e3;

    let grey = geom::threshold::rgb_to_grey(img.as_raw());
    let plan = planner.plan_grey(&grey, w, h).with_context(|| format!("planning {name}"))?;
    let mut file = plan.to_file(&name, &planner.library);
    file.timings_ms.load = (load * 1000.0).round() / 1000.0;
    let text = match cli.format {
        Format::Json => serde_json::to_string_pretty(&file)? + "\n",
        Format::Csv => file.to_csv(),
        Format::RosYaml => file.to_ros_yaml(),
    };
    match &out {
        Some(p) => formats::io::write_atomic(p, text.as_bytes())?,
        None => print!("{text}"),
    }
    if let Some(p) = &overlay {
        let pic = overlay::draw(img.as_raw(), w, h, &plan);
        formats::image::write_png(p, w, h, formats::image::Channels::Rgb, &pic)?;
    }
    let n: usize = file.burrs.iter().map(|b| b.waypoints.len()).sum();
    eprintln!(
        "{name}: {} sole (IoU {:.3}), {} burrs, {n} waypoints; match {:.1} ms, total {:.1} ms{}",
        file.sole.class,
        file.sole.score,
        file.burrs.len(),
        file.timings_ms.match_,
        file.timings_ms.total,
        out.as_ref().map_or(String::new(), |p| format!("; wrote {}", p.display()))
    );
    Ok(())
}
