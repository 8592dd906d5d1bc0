//! `toolchain import coco`: a labelling tool's export of gen-soles photos (JPEG at twice
//! the size, polygons traced on the boundary, other category names, ids from 0, some
//! keypoints labelled and some not) comes back as a training set whose masks and
//! keypoints are the originals'; `--val-frac`, `--seed` and `--category` each change it;
//! a bad annotation is named and nothing written; the set trains and evaluates as a
//! COCO-only set.

use crate::util::{self, fails_with, ok, tempdir, toolchain};
use formats::coco::Coco;
use serde_json::{Value, json};
use std::path::Path;

/// `dir/d`: 5 gen-soles scenes (3 training photos), seed 3.
fn soles(dir: &Path) -> std::path::PathBuf {
    let d = dir.join("d");
    ok(&mut tc!("gen-soles --quiet --n 5 --seed 3 --out", &d));
    d
}

/// The [`export`] of [`soles`] in `dir`.
fn exported(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf, Coco) {
    export(&soles(dir), dir)
}

/// The export: `dir/export/*.jpg` at 1280x960 and `dir/export.json`; every second
/// annotation keeps its keypoints (named, tip first), the others have none.
fn export(d: &Path, dir: &Path) -> (std::path::PathBuf, std::path::PathBuf, Coco) {
    let coco: Coco = formats::io::read_json(&d.join("annotations/train.json")).unwrap();
    let img_dir = dir.join("export");
    std::fs::create_dir_all(&img_dir).unwrap();
    let (mut images, mut anns) = (Vec::new(), Vec::new());
    for (i, (im, a)) in coco.images.iter().zip(&coco.annotations).enumerate() {
        let png = image::open(d.join("images/train").join(&im.file_name)).unwrap().into_rgb8();
        let big = image::imageops::resize(&png, 1280, 960, image::imageops::FilterType::Triangle);
        let name = format!("frame_{i:03}.jpg");
        big.save(img_dir.join(&name)).unwrap();
        let mask = formats::rle::decode(&a.segmentation.counts, im.width, im.height).unwrap();
        // The boundary a person draws: pixel centres out by half a pixel, at twice the size.
        let c = geom::contour::outer_contour(&mask).unwrap();
        let poly: Vec<f64> = c.iter().flat_map(|p| [2.0 * (p.x + 0.5), 2.0 * (p.y + 0.5)]).collect();
        let k = &a.keypoints;
        let kp = if i % 2 == 0 {
            // tip, then center, as the category lists them; pixel centres at twice the size.
            json!([2.0 * k[3] + 0.5, 2.0 * k[4] + 0.5, 2, 2.0 * k[0] + 0.5, 2.0 * k[1] + 0.5, 2])
        } else {
            json!([])
        };
        images.push(json!({"id": i, "file_name": format!("task_1/{name}"), "width": 1280, "height": 960}));
        anns.push(json!({"id": 100 + i, "image_id": i, "category_id": a.category_id - 1, "segmentation": [poly],
            "iscrowd": 0, "keypoints": kp, "area": 0, "bbox": [0, 0, 0, 0]}));
    }
    let cats = json!([
        {"id": 0, "name": "Sneaker", "keypoints": ["tip", "center"]},
        {"id": 1, "name": "Women's sole", "keypoints": ["tip", "center"]},
        {"id": 2, "name": "child", "keypoints": ["tip", "center"]}
    ]);
    let f = dir.join("export.json");
    std::fs::write(&f, json!({"images": images, "annotations": anns, "categories": cats}).to_string()).unwrap();
    (img_dir, f, coco)
}

fn import(images: &Path, ann: &Path, out: &Path, extra: &[&str]) -> std::process::Command {
    let mut c = toolchain();
    c.args(["import", "coco", "--images"]).arg(images).arg("--annotations").arg(ann).arg("--out").arg(out).args(extra);
    c
}

#[test]
fn a_labelling_tools_export_comes_back_as_the_training_set() {
    let dir = tempdir();
    let (images, ann, orig) = exported(dir.path());
    let out = dir.path().join("set");
    // "Women's sole" is no class name until --category names it.
    fails_with(&mut import(&images, &ann, &out, &[]), "unknown category \"Women's sole\"");
    assert!(!out.exists(), "a refused import writes nothing");
    let women = ["--category", "Women's sole=women"];
    ok(&mut import(&images, &ann, &out, &[&women[..], &["--val-frac", "0.5"]].concat()));
    let train: Coco = formats::io::read_json(&out.join("annotations/train.json")).unwrap();
    let val: Coco = formats::io::read_json(&out.join("annotations/val.json")).unwrap();
    let n = orig.images.len();
    assert!(n >= 3, "{n} photos");
    assert_eq!((train.images.len(), val.images.len()), (n - n.div_ceil(2), n.div_ceil(2)), "--val-frac 0.5 of {n}");
    assert_eq!(train.categories, orig.categories, "the sole classes, as gen-soles writes them");
    let record: Value = formats::io::read_json(&out.join("import.json")).unwrap();
    for c in [&train, &val] {
        let split = if std::ptr::eq(c, &train) { "train" } else { "val" };
        for (im, a) in c.images.iter().zip(&c.annotations) {
            let r = record["images"].as_array().unwrap().iter().find(|r| r["id"] == im.id).unwrap();
            let i: usize = r["source_image_id"].as_u64().unwrap() as usize;
            let (oi, oa) = (&orig.images[i], &orig.annotations[i]);
            assert_eq!((im.width, im.height), (640, 480));
            assert!(out.join("images").join(split).join(&im.file_name).is_file());
            assert_eq!(a.category_id, oa.category_id, "image {i}: the class");
            let m = formats::rle::decode(&a.segmentation.counts, 640, 480).unwrap();
            let o = formats::rle::decode(&oa.segmentation.counts, oi.width, oi.height).unwrap();
            assert!(m.iou(&o) > 0.97, "image {i}: mask IoU {}", m.iou(&o));
            let err = |j: usize| {
                ((a.keypoints[j] - oa.keypoints[j]).powi(2) + (a.keypoints[j + 1] - oa.keypoints[j + 1]).powi(2)).sqrt()
            };
            // Labelled keypoints come back where they were; derived ones near the truth
            // (the centroid of the visible sole, the tip on its axis).
            let tol = if i % 2 == 0 { (0.5, 0.5) } else { (8.0, 12.0) };
            assert!(err(0) < tol.0 && err(3) < tol.1, "image {i}: keypoints off by {} and {} px", err(0), err(3));
            assert_eq!(r["keypoints"], if i % 2 == 0 { "labelled" } else { "derived" });
        }
    }
    // Another seed, another split; an existing set is kept unless --overwrite.
    let ids = |c: &Coco| c.images.iter().map(|im| im.id).collect::<Vec<_>>();
    let first = ids(&val);
    fails_with(&mut import(&images, &ann, &out, &women), "already there; --overwrite replaces it");
    ok(&mut import(&images, &ann, &out, &[&women[..], &["--val-frac", "0.5", "--seed", "4", "--overwrite"]].concat()));
    let again: Coco = formats::io::read_json(&out.join("annotations/val.json")).unwrap();
    assert_eq!(again.images.len(), n.div_ceil(2));
    assert_ne!(ids(&again), first, "--seed 4 draws another val split");
    // A bad annotation: named by file and id, and the set already there is untouched.
    let before = std::fs::read(out.join("annotations/val.json")).unwrap();
    let mut v: Value = formats::io::read_json(&ann).unwrap();
    v["annotations"][2]["segmentation"] = json!([[10, 10, 1400, 10, 10, 900]]);
    std::fs::write(&ann, v.to_string()).unwrap();
    fails_with(
        &mut import(&images, &ann, &out, &[&women[..], &["--overwrite"]].concat()),
        "export.json: annotation 102 (image 2, task_1/frame_002.jpg): polygon 0: vertex (1400, 10) outside the 1280x960 image",
    );
    assert_eq!(std::fs::read(out.join("annotations/val.json")).unwrap(), before);
}

#[test]
fn an_imported_set_trains_and_is_scored_without_truth_files() {
    let dir = tempdir();
    let (images, ann, _) = exported(dir.path());
    let out = dir.path().join("set");
    ok(&mut import(&images, &ann, &out, &["--category", "Women's sole=women", "--val-frac", "0.25"]));
    // Padded: a photo of another aspect is scaled to fit and centred on grey.
    let mut v: Value = formats::io::read_json(&ann).unwrap();
    v["images"][0]["height"] = json!(1120);
    let tall = image::open(images.join("frame_000.jpg")).unwrap().into_rgb8();
    let mut canvas = image::RgbImage::new(1280, 1120);
    image::imageops::replace(&mut canvas, &tall, 0, 0);
    canvas.save(images.join("frame_000.jpg")).unwrap();
    std::fs::write(&ann, v.to_string()).unwrap();
    let padded = dir.path().join("padded");
    ok(&mut import(&images, &ann, &padded, &["--category", "Women's sole=women", "--val-frac", "0"]));
    let c: Coco = formats::io::read_json(&padded.join("annotations/train.json")).unwrap();
    let first = image::open(padded.join("images/train").join(&c.images[0].file_name)).unwrap().into_rgb8();
    assert_eq!(first.dimensions(), (640, 480));
    assert_eq!(first.get_pixel(2, 240).0, [114, 114, 114], "the pad");
    assert_ne!(first.get_pixel(320, 240).0, [114, 114, 114], "the photo");
    // segm-iou on the COCO-only val split; burrs needs the truth files, and says so.
    let json = dir.path().join("iou.json");
    ok(&mut tc!("eval --metric segm-iou --split val --data", &out, "--json", &json));
    let r: Value = formats::io::read_json(&json).unwrap();
    assert_eq!(r["n"], 1);
    assert!(r["value"].as_f64().unwrap() > 0.5, "{r}");
    fails_with(
        &mut tc!("eval --metric burrs --split val --data", &out),
        "a COCO-only set (`toolchain import coco`) is scored by segm-iou and segm-ap",
    );
    // A few steps of recipes/seg-finetune.toml from the shipped weights lower its loss.
    let root = crate::util::repo();
    let text = std::fs::read_to_string(root.join("recipes/seg-finetune.toml")).unwrap();
    let init = root.join("checkpoints/seg").display().to_string();
    let text = text
        .replace("init = \"checkpoints/seg\"", &format!("init = {init:?}"))
        .replace("steps = 300", "steps = 12")
        .replace("batch = 4", "batch = 2")
        .replace("checkpoint_every = 100", "checkpoint_every = 4")
        .replace("log_every = 10", "log_every = 4")
        .replace("val_images = 10", "val_images = 1")
        .replace("warmup_steps = 20", "warmup_steps = 2");
    let recipe = util::written(dir.path(), "finetune.toml", text);
    ok(&mut crate::util::train_in("seg", dir.path(), &out, &recipe, ("runs", "ck"), &[]));
    let log = crate::util::jsonl(&dir.path().join("ck/log.jsonl"));
    let total: Vec<f64> = log.iter().map(|l| l["losses"]["total"].as_f64().unwrap()).collect();
    assert!(total.len() >= 3 && total[total.len() - 1] < total[0], "the fine-tune's loss: {total:?}");
}
