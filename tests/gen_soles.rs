//! `toolchain gen-soles` and `merge-shards` (the foundation issue): a small dataset
//! whose COCO, masks, keypoints and truth agree, byte-identical reruns and shards, and
//! clean refusals of bad input.

use crate::util::{self, fails_with, files, ok};
use formats::coco::Coco;
use formats::image::read_mask_png;
use formats::io::read_json;
use formats::truth::{Lighting, Truth};
use geom::{Camera, Point, distance, polygon, raster};
use std::path::Path;

fn generate(out: &Path, n: u64, seed: u64) {
    ok(&mut tc!("gen-soles --quiet --n", &n.to_string(), "--seed", &seed.to_string(), "--out", out));
}

fn pts(v: &[[f64; 2]]) -> Vec<Point> {
    v.iter().map(|p| Point::new(p[0], p[1])).collect()
}

#[test]
fn dataset_masks_keypoints_and_truth_agree() {
    let dir = util::tempdir();
    let out = dir.path().join("soles");
    generate(&out, 12, 5);
    let cam = formats::camera::read_camera(&out.join("camera.json"), None).unwrap();
    assert_eq!(cam, Camera::default());
    for class in ["sneaker", "women", "child"] {
        assert!(out.join(format!("templates/{class}.png")).is_file());
    }
    let mut scenes_with = [0, 0, 0]; // burrs, clamps, neither
    let mut lightings_of_scene = std::collections::BTreeMap::<u64, Vec<Lighting>>::new();
    for (split, expected) in [("train", 10), ("val", 1), ("test", 3)] {
        let coco: Coco = read_json(&out.join(format!("annotations/{split}.json"))).unwrap();
        assert_eq!(coco.images.len(), expected, "{split}");
        assert_eq!(coco.annotations.len(), expected, "{split}: one annotation an image");
        assert_eq!(coco.categories.len(), 3);
        for (img, ann) in coco.images.iter().zip(&coco.annotations) {
            assert_eq!(ann.image_id, img.id);
            assert!(out.join("images").join(split).join(&img.file_name).is_file());
            let t: Truth = read_json(&out.join(format!("truth/{split}/{:06}.json", img.id))).unwrap();
            assert_eq!((t.image_id, t.split.as_str(), t.category_id), (img.id, split, ann.category_id));
            lightings_of_scene.entry(t.scene).or_default().push(t.lighting);

            // The COCO mask is the full mask with the clamp discs cut out.
            let full = read_mask_png(&out.join(&t.full_mask)).unwrap();
            let visible = formats::rle::decode(&ann.segmentation.counts, img.width, img.height).unwrap();
            assert_eq!(ann.segmentation.size, [img.height, img.width]);
            let mut expect = full.clone();
            for k in &t.clamps {
                expect.clear_disc(Point::new(k.center_px[0], k.center_px[1]), k.r_px);
            }
            assert!(visible.xor(&expect).area() <= 2 * t.clamps.len() as u64, "image {}", img.id);
            assert_eq!(ann.area as u64, visible.area());
            assert_eq!(ann.bbox, formats::coco::mask_bbox(&visible));
            assert_eq!((t.areas.visible_px, t.areas.full_px), (visible.area(), full.area()));

            // The nominal outline lies inside the full sole, clockwise, and burrs are the
            // difference: their regions are outside the nominal sole, inside the full one.
            let nominal = pts(&t.nominal);
            assert!(polygon::is_clockwise(&nominal));
            let nom_mask = raster::fill_polygon(&nominal, img.width, img.height);
            // (The truth rounds vertices to 1e-3 px: a pixel centre on an edge may flip.)
            assert!(nom_mask.and_not(&full).area() <= 2, "image {}: nominal outside full", img.id);
            assert!(nom_mask.area().abs_diff(t.areas.nominal_px) <= 2);
            let burr_px = full.and_not(&nom_mask).area();
            assert_eq!(t.burrs.is_empty(), burr_px == 0, "image {}: {burr_px} burr pixels", img.id);
            let mm_per_px = cam.mm_per_px();
            for b in &t.burrs {
                assert!((1.0..=6.0 + 1e-9).contains(&b.height_mm) && (10.0..=70.0 + 1e-9).contains(&b.length_mm));
                let region = raster::fill_polygon(&pts(&b.region_px), img.width, img.height);
                assert!(region.and_not(&full).area() <= 2, "burr region outside the full sole");
                // Its path lies on the nominal outline, its mm match the camera.
                for (p, mm) in b.path_px.iter().zip(&b.path_mm) {
                    let p = Point::new(p[0], p[1]);
                    assert!(distance::distance_to_polyline(p, &nominal, true) < 1e-2);
                    let back = cam.base_to_pixel(geom::types::Point3::new(mm[0], mm[1], mm[2])).unwrap();
                    assert!((back - p).norm() < 0.01);
                }
                // Its largest height shows in the mask: pixels that far from the outline.
                let far = b
                    .region_px
                    .iter()
                    .map(|q| distance::distance_to_polyline(Point::new(q[0], q[1]), &nominal, true))
                    .fold(0.0, f64::max);
                assert!(
                    (far * mm_per_px - b.height_mm).abs() < 0.05,
                    "burr height {} vs {}",
                    b.height_mm,
                    far * mm_per_px
                );
            }
            // Clamps sit on the profile, away from every burr.
            for k in &t.clamps {
                let c = Point::new(k.center_px[0], k.center_px[1]);
                assert!(distance::distance_to_polyline(c, &nominal, true) <= 0.31 * k.r_px);
                for b in &t.burrs {
                    let d = b.path_px.iter().map(|p| (Point::new(p[0], p[1]) - c).norm()).fold(f64::MAX, f64::min);
                    assert!(d > k.r_px, "clamp over a burr in image {}", img.id);
                }
            }
            // Keypoints: the centre is the nominal centroid, the tip on the outline.
            let c = polygon::centroid(&nominal).unwrap();
            let [u, v, vis, tu, tv, tvis] = ann.keypoints[..] else { panic!("6 numbers") };
            assert_eq!((vis, tvis, ann.num_keypoints), (2.0, 2.0, 2));
            assert!((Point::new(u, v) - c).norm() < 0.05, "centre {u},{v} vs centroid {c}");
            assert!(nom_mask.get(u.round() as i64, v.round() as i64));
            assert!(distance::distance_to_polyline(Point::new(tu, tv), &nominal, true) < 0.05);
            // The tip is the far end of the long axis: farther from the centre than 40 %
            // of the sole's length.
            let len_px = t.pose.length_mm / mm_per_px;
            assert!((Point::new(tu, tv) - c).norm() > 0.4 * len_px);
            let i = usize::from(!t.burrs.is_empty()) + 2 * usize::from(!t.clamps.is_empty());
            scenes_with[[2, 0, 1, 0][i]] += 1;
        }
    }
    // Every test scene exists under the three conditions; train and val once.
    for (scene, l) in &lightings_of_scene {
        if *scene >= 11 {
            assert_eq!(l, &Lighting::ALL.to_vec(), "test scene {scene}");
        } else {
            assert_eq!(l.len(), 1);
        }
    }
    assert!(scenes_with.iter().sum::<i32>() == 14);

    // pycocotools reads the files and agrees with masks and truth.
    let script = util::repo().join("scripts/check_coco.py");
    let py = util::run(std::process::Command::new(util::python()).arg(&script).arg(&out));
    assert!(
        py.status.success(),
        "pycocotools check failed (run scripts/test.sh, which installs it):\n{}",
        String::from_utf8_lossy(&py.stderr)
    );
}

#[test]
fn same_seed_same_bytes_and_shards_merge_to_the_same_dataset() {
    let dir = util::tempdir();
    let (whole, sharded) = (dir.path().join("whole"), dir.path().join("sharded"));
    generate(&whole, 7, 9);
    for s in ["1/3", "0/3", "2/3"] {
        ok(&mut tc!("gen-soles --quiet --n 7 --seed 9 --shard", s, "--out", &sharded));
    }
    // Before the merge there are no COCO files, and merge-shards writes them.
    assert!(!sharded.join("annotations/train.json").exists());
    ok(&mut tc!("merge-shards", &sharded));
    let a: Vec<_> = files(&whole);
    // The parts are gone: the folder is the one a single run writes (issue 40).
    assert_eq!(files(&sharded), a);
    assert!(!sharded.join("annotations/parts").exists());
    for f in &a {
        assert!(
            std::fs::read(whole.join(f)).unwrap() == std::fs::read(sharded.join(f)).unwrap(),
            "{} differs",
            f.display()
        );
    }
    // A re-run into the same folder is allowed and changes nothing.
    generate(&whole, 7, 9);
    assert_eq!(files(&whole), a);
    assert!(!a.iter().any(|f| f.to_string_lossy().contains(".tmp-")));
}

/// scripts/slurm/shard.sbatch as three tasks of a job array (Slurm's variables set by
/// hand, the array numbered from 1) writes the shards that merge into a single run's
/// dataset; outside an array it refuses to run.
#[test]
fn the_slurm_array_script_writes_the_shards() {
    let dir = util::tempdir();
    let (whole, sharded) = (dir.path().join("whole"), dir.path().join("sharded"));
    generate(&whole, 5, 4);
    let script = util::repo().join("scripts/slurm/shard.sbatch");
    let task = |id: Option<u32>| {
        let mut c = std::process::Command::new("bash");
        c.arg(&script)
            .args(["gen-soles", "--quiet", "--n", "5", "--seed", "4", "--out"])
            .arg(&sharded)
            .env("TOOLCHAIN", env!("CARGO_BIN_EXE_toolchain"))
            .env_remove("SLURM_ARRAY_TASK_ID");
        if let Some(id) = id {
            c.env("SLURM_ARRAY_TASK_ID", id.to_string())
                .env("SLURM_ARRAY_TASK_COUNT", "3")
                .env("SLURM_ARRAY_TASK_MIN", "1");
        }
        c
    };
    let out = task(None).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("run as a job array"));
    for id in [3, 1, 2] {
        ok(&mut task(Some(id)));
    }
    ok(&mut tc!("merge-shards", &sharded));
    let a = files(&whole);
    assert_eq!(files(&sharded), a);
    for f in &a {
        assert!(std::fs::read(whole.join(f)).unwrap() == std::fs::read(sharded.join(f)).unwrap(), "{}", f.display());
    }
}

#[test]
fn bad_input_is_refused_and_nothing_is_overwritten() {
    let dir = util::tempdir();
    let out = dir.path().join("d");
    fails_with(&mut tc!("gen-soles --n 0 --out", &out), "--n must be at least 1");
    for bad in ["2/2", "x", "1", "0/0"] {
        fails_with(&mut tc!("gen-soles --n 4 --shard", bad, "--out", &out), "--shard must be I/N");
    }
    assert!(!out.exists(), "nothing written on bad arguments");

    generate(&out, 3, 1);
    let before = std::fs::read(out.join("dataset.json")).unwrap();
    let img = std::fs::read(out.join("images/test/000009.png")).unwrap();
    fails_with(&mut tc!("gen-soles --n 3 --seed 2 --out", &out), "different dataset (seed 1, 3 scenes");
    assert_eq!(std::fs::read(out.join("dataset.json")).unwrap(), before);
    assert_eq!(std::fs::read(out.join("images/test/000009.png")).unwrap(), img);

    let file = util::written(dir.path(), "a-file", "x");
    fails_with(&mut tc!("gen-soles --n 3 --out", &file), "not a directory");
    let busy = dir.path().join("busy");
    std::fs::create_dir(&busy).unwrap();
    std::fs::write(busy.join("notes.txt"), "mine").unwrap();
    fails_with(&mut tc!("gen-soles --n 3 --out", &busy), "holds no gen-soles dataset");
    assert_eq!(std::fs::read_to_string(busy.join("notes.txt")).unwrap(), "mine");
    fails_with(&mut tc!("gen-soles --n 3 --out /proc/no-such-place/d"), "/proc/no-such-place/d");

    // merge-shards names what is missing.
    let sh = util::made(dir.path(), "sh", "gen-soles --quiet --n 5 --shard 0/2");
    fails_with(&mut tc!("merge-shards", &sh), "shards [1] of 2");
    fails_with(&mut tc!("merge-shards", dir.path().join("nothing")), "dataset.json");
}

/// Issue 40: a count or size past its cap, or a dataset larger than the free disk, is
/// refused at once, before `--out` is created (these once aborted or took gigabytes).
#[test]
fn huge_requests_are_refused_before_anything_is_written() {
    let dir = util::tempdir();
    let out = dir.path().join("d");
    let start = std::time::Instant::now();
    fails_with(&mut tc!("gen-soles --n 4000000000 --out", &out), "at most 10000000 scenes");
    fails_with(&mut tc!("gen-soles --n 9000000 --out", &out), "free");
    fails_with(&mut tc!("gen-occlusions --size 100000 --out", &out), "each side must be 1 to 4096");
    fails_with(&mut tc!("render-tool --size 100000x100000 --out", &out), "each side must be 1 to 4096");
    assert!(start.elapsed().as_secs() < 20, "refused at once");
    assert!(!out.exists(), "nothing written");
}

/// `--world` (issue 42): the randomised and the held-out world draw other photos of the
/// same scenes: truth, masks, COCO files and templates are the default world's bytes.
#[test]
fn worlds_redraw_the_photos_of_the_same_scenes() {
    let dir = util::tempdir();
    let base = dir.path().join("default");
    generate(&base, 6, 3);
    let names = files(&base);
    for world in ["random", "heldout"] {
        let out = dir.path().join(world);
        let recipe = util::repo().join(format!("recipes/world-{world}.toml"));
        ok(&mut tc!("gen-soles --quiet --n 6 --seed 3 --world", &recipe, "--out", &out));
        assert_eq!(files(&out), names, "{world}");
        let mut photos = 0;
        for f in &names {
            let (a, b) = (std::fs::read(base.join(f)).unwrap(), std::fs::read(out.join(f)).unwrap());
            let name = f.to_string_lossy();
            if name.starts_with("images/") {
                assert!(a != b, "{world}: {name} is the default world's photo");
                photos += 1;
            } else if name == "dataset.json" {
                let m: serde_json::Value = serde_json::from_slice(&b).unwrap();
                assert_eq!(m["world"]["appearance"], world);
            } else {
                assert!(a == b, "{world}: {name} differs from the default world's");
            }
        }
        assert_eq!(photos, 8, "{world}");
        // A re-run with another world into the folder is another dataset: refused.
        fails_with(&mut tc!("gen-soles --quiet --n 6 --seed 3 --out", &out), "different dataset");
    }
    // The same seed and recipe give the same bytes.
    let again = dir.path().join("again");
    let recipe = util::repo().join("recipes/world-random.toml");
    ok(&mut tc!("gen-soles --quiet --n 6 --seed 3 --world", &recipe, "--out", &again));
    for f in &names {
        assert!(std::fs::read(again.join(f)).unwrap() == std::fs::read(dir.path().join("random").join(f)).unwrap());
    }
    // A bad recipe names its file and the problem; nothing is written.
    let bad = util::written(dir.path(), "bad.toml", "appearance = \"random\"\n[sole]\nlightness = [0.9, 0.1]\n");
    let out = dir.path().join("never");
    fails_with(&mut tc!("gen-soles --quiet --n 6 --world", &bad, "--out", &out), "bad.toml");
    assert!(!out.exists());
}

/// Issue 43: a camera with distortion. gen-soles draws the ideal image and distorts it
/// (photos, masks, truth and COCO pixels alike; the millimetres unchanged), and the
/// planner undistorts the photo first: the path error stays under 1 mm as on an ideal
/// camera, and planning the same photos as if the lens were ideal multiplies it.
#[test]
fn a_distorted_camera_is_drawn_distorted_and_planned_undistorted() {
    let dir = util::tempdir();
    let cam = Camera { dist: [-0.3, 0.1, 0.001, -0.001, 0.0, 0.0, 0.0, 0.0], ..Camera::default() };
    let camera = dir.path().join("camera.json");
    formats::camera::write_camera(&camera, &cam).unwrap();
    let (ideal, bent) = (dir.path().join("ideal"), dir.path().join("bent"));
    generate(&ideal, 100, 100);
    ok(&mut tc!("gen-soles --quiet --n 100 --seed 100 --camera", &camera, "--out", &bent));
    let name = "truth/test/000271.json";
    let (ti, tb): (Truth, Truth) = (read_json(&ideal.join(name)).unwrap(), read_json(&bent.join(name)).unwrap());
    // The same burrs in mm; their pixels where the distorted photo shows them.
    assert_eq!(ti.burrs[0].path_mm, tb.burrs[0].path_mm);
    let p = Point::new(ti.keypoints.tip_px[0], ti.keypoints.tip_px[1]);
    let q = cam.distort_pixel(p);
    assert!((tb.keypoints.tip_px[0] - q.x).abs() < 0.01 && (tb.keypoints.tip_px[1] - q.y).abs() < 0.01);
    // The outline's vertex farthest from the image centre moves by pixels.
    let far = |t: &Truth| -> Point {
        let v = pts(&t.nominal);
        let d = |p: &Point| (p - Point::new(320.0, 240.0)).norm();
        v.iter().copied().max_by(|a, b| d(a).total_cmp(&d(b))).unwrap()
    };
    assert!((far(&tb) - far(&ti)).norm() > 1.0, "{} -> {}", far(&ti), far(&tb));
    let full = read_mask_png(&bent.join(&tb.full_mask)).unwrap();
    let c = tb.keypoints.center_px;
    assert!(full.get(c[0].round() as i64, c[1].round() as i64));
    assert_ne!(std::fs::read(bent.join(&tb.file)).unwrap(), std::fs::read(ideal.join(&ti.file)).unwrap());
    let error = |data: &Path| -> f64 {
        let json = data.join("pe.json");
        ok(&mut tc!("eval --metric path-error --segmenter otsu --reconstruct closing --data", data, "--json", &json));
        util::json(&json)["value"].as_f64().unwrap()
    };
    let (e_ideal, e_bent) = (error(&ideal), error(&bent));
    // On these 30 photos: 0.52 mm distorted, 0.60 ideal, 4.0 with the distortion ignored.
    assert!(e_bent < 1.0, "distorted {e_bent} mm, ideal {e_ideal} mm");
    // The same photos planned as if the lens were ideal.
    std::fs::copy(ideal.join("camera.json"), bent.join("camera.json")).unwrap();
    let e_ignored = error(&bent);
    assert!(e_ignored > e_bent + 0.3, "ignoring the distortion: {e_ignored} mm against {e_bent}");
}
