//! Where the learned pipeline's segment and reconstruct stages spend their time, on one
//! thread or all (RAYON_NUM_THREADS), the models loaded once: over the first N test
//! images of a gen-soles folder, the median of the segmentation network, the one-sole
//! clean-up, the edge refinement, the whole mask step, the pix2pix window, network and
//! paste-back (always run here), and the closing united with it. EACH=1 prints every
//! image's times too (the first image shows what a model's first inference costs).
//!
//!     cargo run --release -p planner --example stage_split -- DATA [N]

use planner::model::SegModel;
use planner::pipeline::{Planner, closing_px_of, hull_margin_px_of};
use planner::reconstruct::{Pix2pixModel, near_hull, paste};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let data = PathBuf::from(args.next().ok_or("usage: stage_split DATA [N]")?);
    let n: usize = args.next().map_or(Ok(40), |s| s.parse())?;
    let seg = SegModel::load(Path::new("checkpoints/seg"))?;
    let p2p = Pix2pixModel::load(Path::new("checkpoints/pix2pix"))?;
    let planner = Planner::new(planner::bundled::templates()?, geom::Camera::default());
    let (closing, hull) = (closing_px_of(&planner.camera), hull_margin_px_of(&planner.camera));
    let mut files: Vec<PathBuf> =
        std::fs::read_dir(data.join("images/test"))?.map(|e| e.map(|e| e.path())).collect::<Result<_, _>>()?;
    files.sort();
    let names = [
        "seg net",
        "single_sole",
        "refine",
        "sole_mask (all)",
        "p2p input",
        "p2p net",
        "paste+hull",
        "close_disc",
        "or",
    ];
    let mut t: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for f in files.iter().take(n) {
        let img = formats::image::read_png(f)?;
        let (w, h) = (img.width, img.height);
        let rgb = img.into_rgb();
        let mut lap = Instant::now();
        let mut tick = |i: usize| {
            t[i].push(lap.elapsed().as_secs_f64() * 1e3);
            lap = Instant::now();
        };
        let Ok(pred) = seg.predict(&rgb, w, h) else { continue };
        tick(0);
        let Ok(single) = planner::template::single_sole(&pred.raw, Default::default()) else { continue };
        tick(1);
        let _refined = geom::watershed::refine(&rgb, 3, &single, planner::pipeline::EDGE_BAND);
        tick(2);
        // The whole of the planner's step (the clean-up, the refinement, the windowed
        // clean-up after it) once more.
        let mask = planner.sole_mask(&pred.raw, &rgb, 3)?;
        tick(3);
        let win = Pix2pixModel::window(&mask).ok_or("empty")?;
        let input = p2p.input(&mask, win);
        tick(4);
        let out = p2p.run(input.clone())?;
        tick(5);
        let rec = near_hull(&paste(&mask, &input, &out, p2p.size(), win), &mask, hull);
        tick(6);
        let closed = geom::morph::close_disc(&mask, closing);
        tick(7);
        let _ = rec.or(&closed);
        tick(8);
        if std::env::var_os("EACH").is_some() {
            println!(
                "{:?}",
                t.iter().map(|v| (v.last().copied().unwrap_or(0.0) * 10.0).round() / 10.0).collect::<Vec<_>>()
            );
        }
    }
    for (name, mut v) in names.iter().zip(t) {
        v.sort_by(f64::total_cmp);
        println!("{name:>14}: median {:7.2} ms over {}", v.get(v.len() / 2).copied().unwrap_or(0.0), v.len());
    }
    Ok(())
}
