//! Probe of `geom::shadow` on the masks of `eval --metric segm-ap --predictions-out`
//! (COCO results, before the shadow step: run that eval with `--shadow-band keep`). Per
//! photo: the mask's IoU with the truth, the band's fit (ratio, offset, radius), the
//! clamps found (`geom::shadow::clamp_discs`: count, then centre and radius each), the
//! IoU of the trimmed mask (trimmed wherever the ratio is under 1; `plan` trims under
//! `geom::shadow::MAX_RATIO`), the best IoU any trim `A AND (A - d)` reaches (d up to 10
//! px, chosen with the truth; `oraclec` the same with the clamps' bites, the mask closed
//! by a 24 px disc, as the partner's mask), and the fit's time. `NO_ORACLE=1` skips the
//! two oracles (0), which take most of the time. With `PNG=DIR`, a picture per photo: the
//! crop, and beside it the truth's outline (green), the mask's (red) and the trimmed
//! mask's (blue). `ONLY=id,id` picks photos. Last, `colour` is the IoU of the trimmed
//! mask after `geom::colour_band::remove_plane_band` (with the same clamps, not yet
//! cleaned to one component as `plan` does) and `colour_ms` its time.
//! usage: shadow_fit DATA PRED.json [SPLIT]
use rayon::prelude::*;
use serde_json::Value;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = std::path::Path::new(&args[1]);
    let split = args.get(3).map_or("test", String::as_str);
    let read = |p: &std::path::Path| -> Value {
        serde_json::from_str(&std::fs::read_to_string(p).expect("readable")).expect("JSON")
    };
    let ann = read(&dir.join(format!("annotations/{split}.json")));
    let pred = read(std::path::Path::new(&args[2]));
    let pred: std::collections::HashMap<u64, &Value> =
        pred.as_array().expect("a list").iter().map(|p| (p["image_id"].as_u64().expect("id"), p)).collect();
    let only: Option<Vec<u64>> =
        std::env::var("ONLY").ok().map(|v| v.split(',').map(|s| s.parse().expect("an id")).collect());
    let png = std::env::var("PNG").ok();
    let images = ann["images"].as_array().expect("images");
    let anns = ann["annotations"].as_array().expect("annotations");
    let rows: Vec<String> = images
        .par_iter()
        .zip(anns.par_iter())
        .filter(|(img, _)| only.as_ref().is_none_or(|o| o.contains(&img["id"].as_u64().unwrap_or(0))))
        .map(|(img, a)| {
            let id = img["id"].as_u64().expect("id");
            let (w, h) = (img["width"].as_u64().expect("width") as u32, img["height"].as_u64().expect("height") as u32);
            let rle = |v: &Value| {
                formats::rle::decode(v["segmentation"]["counts"].as_str().expect("RLE"), w, h).expect("RLE")
            };
            let (truth, mask) = (rle(a), rle(pred[&id]));
            let file = dir.join("images").join(split).join(img["file_name"].as_str().expect("file"));
            let photo = formats::image::read_png(&file).expect("PNG").into_rgb();
            let t = std::time::Instant::now();
            let band = geom::shadow::find_band(&photo, 3, &mask);
            let ms = t.elapsed().as_secs_f64() * 1e3;
            let t = std::time::Instant::now();
            let discs = geom::shadow::clamp_discs(&mask);
            let clamp_ms = t.elapsed().as_secs_f64() * 1e3;
            let trimmed = band.map_or_else(|| mask.clone(), |b| geom::shadow::trim_clamped(&mask, b.offset, &discs));
            let t = std::time::Instant::now();
            let coloured = geom::colour_band::remove_plane_band(&photo, 3, &trimmed, &discs);
            let colour_ms = t.elapsed().as_secs_f64() * 1e3;
            let coloured = coloured.unwrap_or_else(|| trimmed.clone());
            let oracles = std::env::var("NO_ORACLE").is_err();
            let oracle = (-10i64..=10)
                .flat_map(|dx| (-10i64..=10).map(move |dy| [dx, dy]))
                .filter(|d| oracles && d[0] * d[0] + d[1] * d[1] <= 100)
                .map(|d| geom::shadow::trim(&mask, d).iou(&truth))
                .fold(0.0, f64::max);
            // The same trim where the pixel d away may be a clamp's bite (the mask closed
            // by a disc, less the mask) as well as the mask.
            let closed = geom::morph::close_disc(&mask, 24.0);
            let oracle_c = (-10i64..=10)
                .flat_map(|dx| (-10i64..=10).map(move |dy| [dx, dy]))
                .filter(|d| oracles && d[0] * d[0] + d[1] * d[1] <= 100)
                .map(|d| geom::shadow::trim(&mask, d).or(&mask.and(&geom::shadow::trim(&closed, d))).iou(&truth))
                .fold(0.0, f64::max);
            if let Some(dir) = &png {
                picture(&photo, w, h, [&truth, &mask, &trimmed], &std::path::Path::new(dir).join(format!("{id}.png")));
            }
            let fit = band.map_or_else(
                || "ratio 1".to_string(),
                |b| format!("ratio {:.4} d {:?} r {}", b.ratio, b.offset, b.radius),
            );
            let fit = format!(
                "{fit} clamps {}{}",
                discs.len(),
                discs
                    .iter()
                    .map(|d| format!(" {:.0},{:.0},{:.1}", d.centre[0], d.centre[1], d.radius))
                    .collect::<String>()
            );
            format!(
                "{id} iou {:.4} {fit} trimmed {:.4} colour {:.4} oracle {oracle:.4} oraclec {oracle_c:.4} ms {ms:.1} clamp_ms {clamp_ms:.1} colour_ms {colour_ms:.1}",
                mask.iou(&truth),
                trimmed.iou(&truth),
                coloured.iou(&truth)
            )
        })
        .collect();
    for r in rows {
        println!("{r}");
    }
}

/// The photo's crop about the mask, and beside it the three outlines drawn over it.
fn picture(photo: &[u8], w: u32, h: u32, masks: [&geom::Mask; 3], path: &std::path::Path) {
    let b = masks[1].bounds().unwrap_or([0, 0, w - 1, h - 1]);
    let (x0, y0) = (b[0].saturating_sub(20), b[1].saturating_sub(20));
    let (cw, ch) = ((b[2] + 20).min(w - 1) - x0 + 1, (b[3] + 20).min(h - 1) - y0 + 1);
    let edge = |m: &geom::Mask, x: i64, y: i64| {
        m.get(x, y) && (!m.get(x + 1, y) || !m.get(x - 1, y) || !m.get(x, y + 1) || !m.get(x, y - 1))
    };
    let mut out = vec![0u8; (2 * cw * ch * 3) as usize];
    for y in 0..ch {
        for x in 0..cw {
            let (ix, iy) = (x0 + x, y0 + y);
            let j = ((iy * w + ix) * 3) as usize;
            let o = ((y * 2 * cw + x) * 3) as usize;
            out[o..o + 3].copy_from_slice(&photo[j..j + 3]);
            let mut c = [photo[j], photo[j + 1], photo[j + 2]];
            for (m, colour) in masks.iter().zip([[0, 255, 0], [255, 0, 0], [0, 0, 255]]) {
                if edge(m, ix.into(), iy.into()) {
                    c = colour;
                }
            }
            let o = o + (cw * 3) as usize;
            out[o..o + 3].copy_from_slice(&c);
        }
    }
    formats::image::write_png(path, 2 * cw, ch, formats::image::Channels::Rgb, &out).expect("written");
}
