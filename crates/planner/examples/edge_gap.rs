//! How far short of each image edge a segmentation checkpoint's raw mask stops on photos
//! whose sole crosses that edge: prints, per photo, the gap (pixels) between the mask's
//! bounding box and the four edges (left, top, right, bottom), before and after the
//! watershed edge refinement. Sizes `template::EDGE_MARGIN_MM` for a network.
//!
//!     cargo run --release -p planner --example edge_gap -- CHECKPOINT IMG...
use planner::model::SegModel;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let ck = args.next().ok_or("usage: edge_gap CHECKPOINT IMG...")?;
    let seg = SegModel::load(Path::new(&ck))?;
    for f in args {
        let img = formats::image::read_png(Path::new(&f))?;
        let (w, h) = (img.width, img.height);
        let rgb = img.into_rgb();
        let pred = seg.predict(&rgb, w, h)?;
        let gaps = |m: &geom::Mask| m.bounds().map(|[x0, y0, x1, y1]| [x0, y0, w - 1 - x1, h - 1 - y1]);
        let raw = planner::segment::clean_up(&pred.raw);
        let refined = geom::watershed::refine(&rgb, 3, &raw, planner::pipeline::EDGE_BAND);
        println!("{f}: raw {:?} refined {:?}", gaps(&raw), gaps(&refined));
    }
    Ok(())
}
