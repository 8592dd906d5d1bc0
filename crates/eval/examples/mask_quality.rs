//! Probe of the mask confidence (`planner::model::SegPrediction::mask_score`) on a
//! gen-soles split: per photo the finished mask's IoU with the truth, the network's
//! class and its probability, the network's confidence (`score`), the outline's edge
//! support (`geom::quality::edge_support`), the share of the outline at other
//! sharpnesses (`k1` ... `k3`), and the time `edge_support` took (`ms`).
//! `scripts/rank_scores.py` turns the rows into mask AP per ranking.
//! usage: mask_quality DATA CHECKPOINT [SPLIT]
use rayon::prelude::*;
use serde_json::Value;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = std::path::Path::new(&args[1]);
    let split = args.get(3).map_or("test", String::as_str);
    let model = planner::model::SegModel::load(std::path::Path::new(&args[2])).expect("checkpoint");
    let read = |p: &std::path::Path| -> Value {
        serde_json::from_str(&std::fs::read_to_string(p).expect("readable")).expect("JSON")
    };
    let ann = read(&dir.join(format!("annotations/{split}.json")));
    let templates = planner::template::load_dir(&dir.join("templates")).expect("templates");
    let camera = formats::camera::read_camera(&dir.join("camera.json"), None).expect("camera");
    let planner = planner::pipeline::Planner::new(templates, camera);
    let images = ann["images"].as_array().expect("images");
    let anns = ann["annotations"].as_array().expect("annotations");
    let rows: Vec<String> = images
        .par_iter()
        .zip(anns.par_iter())
        .map(|(img, a)| {
            let id = img["id"].as_u64().expect("id");
            let (w, h) = (img["width"].as_u64().expect("width") as u32, img["height"].as_u64().expect("height") as u32);
            let truth = formats::rle::decode(a["segmentation"]["counts"].as_str().expect("RLE"), w, h).expect("RLE");
            let file = dir.join("images").join(split).join(img["file_name"].as_str().expect("file"));
            let photo = formats::image::read_png(&file).expect("PNG").into_rgb();
            let pred = model.predict(&photo, w, h).expect("predict");
            let mask =
                planner.sole_mask(&pred.raw, &photo, 3).unwrap_or_else(|_| planner::segment::clean_up(&pred.raw));
            let t = std::time::Instant::now();
            let support = geom::quality::edge_support(&photo, 3, &mask).unwrap_or(0.0);
            let ms = t.elapsed().as_secs_f64() * 1e3;
            let sharp = geom::quality::sharpness(&photo, 3, &mask).unwrap_or_default();
            let share = |k: f64| sharp.iter().filter(|&&v| v >= k).count() as f64 / sharp.len().max(1) as f64;
            let shares: Vec<String> =
                [1.0, 1.5, 2.0, 2.5, 3.0].iter().map(|&k| format!("k{k} {:.4}", share(k))).collect();
            format!(
                "{id} iou {:.6} class {} cls {:.4} score {:.4} support {support:.4} {} ms {ms:.2}",
                mask.iou(&truth),
                pred.class_index,
                pred.class_probs[pred.class_index],
                pred.score(),
                shares.join(" "),
            )
        })
        .collect();
    for r in rows {
        println!("{r}");
    }
}
