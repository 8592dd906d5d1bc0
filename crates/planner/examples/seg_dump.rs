//! Writes Otsu's segmentation of one photo before and after the edge refinement as an
//! RGB picture: white both, red Otsu only, blue refinement only; with a truth mask (the
//! scene's `masks/<split>/<id>_full.png`), the refined mask against it instead (red too
//! much, blue too little) and the two pixel counts, plus the refinement's time.
//! usage: seg_dump IMG OUT.png [INSIDE_PX OUTSIDE_PX [TRUTH.png]]
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let img = formats::image::read_png(std::path::Path::new(&args[1])).expect("image");
    let (w, h) = (img.width, img.height);
    let grey = planner::template::grey_of(&img);
    let raw = planner::segment::Segmenter::Otsu.raw(&grey, w, h);
    let otsu = planner::template::single_sole(&raw, Default::default()).expect("one sole");
    let band = geom::watershed::Band {
        inside_px: args.get(3).map_or(10.0, |v| v.parse().expect("inside")),
        outside_px: args.get(4).map_or(5.0, |v| v.parse().expect("outside")),
    };
    let rgb_in = img.clone().into_rgb();
    let t = std::time::Instant::now();
    let refined = geom::watershed::refine(&rgb_in, 3, &otsu, band);
    eprintln!("refinement {:.2} ms", t.elapsed().as_secs_f64() * 1e3);
    // With a truth mask: red the refined mask's extra pixels, blue those it misses.
    let (otsu, refined) = match args.get(5) {
        Some(t) => {
            let truth = formats::image::read_mask_png(std::path::Path::new(t)).expect("truth");
            eprintln!("over {} under {}", refined.and_not(&truth).area(), truth.and_not(&refined).area());
            (refined, truth)
        }
        None => (otsu, refined),
    };
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (otsu.get(x.into(), y.into()), refined.get(x.into(), y.into()));
            let i = ((y * w + x) * 3) as usize;
            let g = grey[(y * w + x) as usize] / 3;
            rgb[i..i + 3].copy_from_slice(&match (a, b) {
                (true, true) => [255, 255, 255],
                (true, false) => [255, 0, 0],
                (false, true) => [0, 0, 255],
                _ => [g, g, g],
            });
        }
    }
    formats::image::write_png(std::path::Path::new(&args[2]), w, h, formats::image::Channels::Rgb, &rgb)
        .expect("write");
}
