//! What [`planner::pipeline::PIX2PIX_MIN_FILL_MM2`] was chosen from: per test image of a
//! gen-soles folder, the clamps its truth has, the pixels the closing adds to the sole's
//! mask (the bundled segmentation network, the edge refinement) and the pixels Pix2Pix
//! adds on top of the closing; then, with and without clamps, the closing's fill in mm^2
//! (least, median, 95th percentile) and how many images Pix2Pix changes.
//!
//!     cargo run --release -p planner --example pix2pix_gate -- DATA > per-image.txt

use planner::model::SegModel;
use planner::pipeline::{Planner, closing_px_of, hull_margin_px_of};
use planner::reconstruct::Pix2pixModel;
use std::path::{Path, PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let data = PathBuf::from(std::env::args().nth(1).ok_or("usage: pix2pix_gate DATA")?);
    let seg = SegModel::load(Path::new("checkpoints/seg"))?;
    let p2p = Pix2pixModel::load(Path::new("checkpoints/pix2pix"))?;
    let camera = formats::camera::read_camera(&data.join("camera.json"), None)?;
    let planner = Planner::new(planner::bundled::templates()?, camera);
    let (closing, hull) = (closing_px_of(&planner.camera), hull_margin_px_of(&planner.camera));
    let mm2_per_px = planner.camera.mm_per_px().powi(2);
    let mut files: Vec<PathBuf> =
        std::fs::read_dir(data.join("images/test"))?.map(|e| e.map(|e| e.path())).collect::<Result<_, _>>()?;
    files.sort();
    // (clamped, closing's fill mm^2, pix2pix's extra px)
    let mut rows: Vec<(bool, f64, u64)> = Vec::new();
    println!("image clamps closing_added_px pix2pix_extra_px");
    for f in &files {
        let stem = f.file_stem().and_then(|s| s.to_str()).ok_or("a file name")?;
        let t: formats::truth::Truth = formats::io::read_json(&data.join(format!("truth/test/{stem}.json")))?;
        let img = formats::image::read_png(f)?;
        let (w, h) = (img.width, img.height);
        let rgb = img.into_rgb();
        let Ok(pred) = seg.predict(&rgb, w, h) else { continue };
        let Ok(mask) = planner.sole_mask(&pred.raw, &rgb, 3) else { continue };
        let closed = geom::morph::close_disc(&mask, closing);
        let rec = p2p.reconstruct(&mask, hull)?.or(&closed);
        let (added, extra) = (closed.and_not(&mask).area(), rec.and_not(&closed).area());
        println!("{stem} {} {added} {extra}", t.clamps.len());
        rows.push((!t.clamps.is_empty(), added as f64 * mm2_per_px, extra));
    }
    for (clamped, label) in [(true, "clamped"), (false, "unclamped")] {
        let mut fill: Vec<f64> = rows.iter().filter(|r| r.0 == clamped).map(|r| r.1).collect();
        fill.sort_by(f64::total_cmp);
        let changed = rows.iter().filter(|r| r.0 == clamped && r.2 > 0).count();
        let q = |p: f64| fill.get(((fill.len().max(1) - 1) as f64 * p) as usize).copied().unwrap_or(0.0);
        eprintln!(
            "{label}: {} images, closing fills least {:.1} / median {:.1} / 95th percentile {:.1} mm^2; Pix2Pix changes {changed}",
            fill.len(),
            q(0.0),
            q(0.5),
            q(0.95)
        );
    }
    Ok(())
}
