//! The template match's time on one thread: Otsu masks (with the planner's clean-up,
//! edge refinement and closing) of the unclamped, standard-light test images of a gen-soles folder, each
//! matched against every bundled template and its mirror image `REPEAT` times; the
//! median per mask, the overlap evaluations and the IoU with the mask.
//!
//!     cargo run --release -p planner --example match_speed -- DATA [N [REPEAT]]
//!
//! With `TRUTH=1`, the true visible masks of the COCO annotations instead of Otsu's.

use formats::coco::Coco;
use formats::truth::{Lighting, Truth};
use planner::matching::{MatchConfig, match_templates};
use planner::pipeline::Planner;
use std::path::PathBuf;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let data = PathBuf::from(args.next().ok_or("usage: match_speed DATA [N [REPEAT]]")?);
    let n: usize = args.next().map_or(Ok(40), |s| s.parse())?;
    let repeat: usize = args.next().map_or(Ok(5), |s| s.parse())?;
    let planner = Planner::new(planner::bundled::templates()?, geom::Camera::default());
    let coco: Coco = formats::io::read_json(&data.join("annotations/test.json"))?;
    let mut masks = Vec::new();
    // With TRUTH set, the true visible masks instead (a perfect segmenter).
    let truth = std::env::var_os("TRUTH").is_some();
    for (img, ann) in coco.images.iter().zip(&coco.annotations) {
        let t: Truth = formats::io::read_json(&data.join(format!("truth/test/{:06}.json", img.id)))?;
        if !t.clamps.is_empty() || t.lighting != Lighting::Standard {
            continue;
        }
        let seen = if truth {
            let raw = formats::rle::decode(&ann.segmentation.counts, img.width, img.height).ok_or("bad RLE")?;
            planner::template::single_sole(&raw, Default::default())?
        } else {
            let rgb = formats::image::read_png(&data.join("images/test").join(&img.file_name))?.into_rgb();
            let grey = geom::threshold::rgb_to_grey(&rgb);
            let raw = match &planner.segmentation {
                planner::pipeline::Segmentation::Classic(s) => s.raw(&grey, img.width, img.height),
                planner::pipeline::Segmentation::Learned(_) => unreachable!("the example plans classically"),
            };
            planner.sole_mask(&raw, &rgb, 3)?
        };
        let mask = planner.reconstruct(seen)?;
        masks.push(mask);
        if masks.len() == n {
            break;
        }
    }
    let cfg = MatchConfig::default();
    let (mut ms, mut evals, mut ious) = (Vec::new(), Vec::new(), Vec::new());
    for m in &masks {
        let mut best = f64::MAX;
        let mut last = None;
        for _ in 0..repeat {
            let t = Instant::now();
            let r = match_templates(m, &planner.library, &cfg)?;
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
            last = Some(r);
        }
        let r = last.ok_or("no repeat")?;
        ms.push(best);
        evals.push(r.evaluations as f64);
        ious.push(r.score.iou());
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mean_iou = ious.iter().sum::<f64>() / ious.len() as f64;
    println!(
        "match ({} masks, {} templates and mirrors): median {:.2} ms (best of {repeat}), {:.0} evaluations, mean IoU with the mask {:.4}",
        masks.len(),
        planner.library.templates.len(),
        median(&mut ms),
        median(&mut evals),
        mean_iou
    );
    Ok(())
}
