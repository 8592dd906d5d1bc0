//! The pix2pix reconstruction's time per mask: median over the visible masks of the
//! clamped test images of a gen-soles folder (window, network, paste-back; the model
//! loaded once), and of the planner's whole stage, which unites it with the 25 mm closing
//! (at the folder's camera).
//!
//!     cargo run --release -p planner --example recon_speed -- checkpoints/pix2pix DATA [N]

use formats::coco::Coco;
use formats::truth::Truth;
use planner::reconstruct::Pix2pixModel;
use std::path::PathBuf;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let ck = PathBuf::from(args.next().ok_or("usage: recon_speed CHECKPOINT DATA [N]")?);
    let data = PathBuf::from(args.next().ok_or("usage: recon_speed CHECKPOINT DATA [N]")?);
    let n: usize = args.next().map_or(Ok(50), |s| s.parse())?;
    let model = Pix2pixModel::load(&ck)?;
    let cam: formats::camera::CameraFile = formats::io::read_json(&data.join("camera.json"))?;
    let cam = cam.to_camera(&data.join("camera.json"), None)?;
    let closing_px = planner::pipeline::closing_px_of(&cam);
    let hull_px = planner::pipeline::hull_margin_px_of(&cam);
    let coco: Coco = formats::io::read_json(&data.join("annotations/test.json"))?;
    let mut masks = Vec::new();
    for (img, ann) in coco.images.iter().zip(&coco.annotations) {
        let t: Truth = formats::io::read_json(&data.join(format!("truth/test/{:06}.json", img.id)))?;
        if !t.clamps.is_empty() {
            masks.push(formats::rle::decode(&ann.segmentation.counts, img.width, img.height).ok_or("bad RLE")?);
        }
        if masks.len() == n {
            break;
        }
    }
    // One warm-up.
    let first = masks.first().ok_or("no clamped test image")?;
    model.reconstruct(first, hull_px)?;
    let mut ms: Vec<f64> = Vec::with_capacity(masks.len());
    let mut net_ms: Vec<f64> = Vec::with_capacity(masks.len());
    let mut stage_ms: Vec<f64> = Vec::with_capacity(masks.len());
    for m in &masks {
        let t = Instant::now();
        let win = Pix2pixModel::window(m).ok_or("empty mask")?;
        let input = model.input(m, win);
        let t_net = Instant::now();
        let out = model.run(input.clone())?;
        net_ms.push(t_net.elapsed().as_secs_f64() * 1e3);
        let pasted = planner::reconstruct::near_hull(
            &planner::reconstruct::paste(m, &input, &out, model.size(), win),
            m,
            hull_px,
        );
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        let _ = pasted.or(&geom::morph::close_disc(m, closing_px));
        stage_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "pix2pix reconstruction ({} masks, {}x{} network): median {:.1} ms a mask, of which the network {:.1} ms; \
         with the {:.0} px closing (the planner's stage) {:.1} ms",
        ms.len(),
        model.size(),
        model.size(),
        median(&mut ms),
        median(&mut net_ms),
        closing_px,
        median(&mut stage_ms)
    );
    Ok(())
}
