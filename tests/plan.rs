//! End-to-end tests of the `plan` binary (issue 4) on generated scenes: the plan agrees
//! with the truth, every output format is well formed, and bad input fails clearly.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use formats::image::{Channels, write_png};
use formats::plan::PlanFile;
use formats::truth::Lighting;
use geom::{Camera, Point, distance};
use std::path::{Path, PathBuf};
use std::process::Command;
use synth::soles::{GenSoles, canonical_soles, render_scene, truth_of};

mod plan_hardening;

fn plan() -> Command {
    Command::new(env!("CARGO_BIN_EXE_plan"))
}

fn run_ok(c: &mut Command) -> String {
    let out = c.output().unwrap();
    assert!(out.status.success(), "{c:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn fails_with(c: &mut Command, needle: &str) {
    let out = c.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{c:?} should fail");
    assert!(err.contains(needle), "{c:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
}

#[test]
fn demo_writes_plan_json_and_overlay() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(plan().arg("--demo").current_dir(dir.path()));
    let p: PlanFile = formats::io::read_json(&dir.path().join("plan.json")).unwrap();
    assert_eq!(
        (p.version, p.sole.class.as_str(), p.sole.mirrored),
        (1, "sneaker", true),
        "the sample is a left sneaker"
    );
    assert!(!p.burrs.is_empty());
    // A sound mask: the network is sure of it and its outline lies on the photo's edge.
    assert!(p.sole.score > 0.95 && p.sole.score <= 1.0, "{}", p.sole.score);
    for b in &p.burrs {
        for w in &b.waypoints {
            let n: f64 = w.q_wxyz.iter().map(|q| q * q).sum();
            assert!((n - 1.0).abs() < 1e-5);
            assert!(w.p_mm[2].abs() < 1e-6, "waypoints on the plane z = 0");
        }
    }
    assert!(p.timings_ms.total > 0.0 && p.timings_ms.total >= p.timings_ms.match_);
    let img = formats::image::read_png(&dir.path().join("overlay.png")).unwrap();
    assert_eq!((img.width, img.height, img.channels), (640, 480, Channels::Rgb));
    // The sample keeps no band of shadow: the trim (off by default) leaves its plan as it is.
    run_ok(plan().args(["--demo", "--shadow-band", "trim"]).current_dir(dir.path()));
    let k: PlanFile = formats::io::read_json(&dir.path().join("plan.json")).unwrap();
    assert_eq!(k.burrs.len(), p.burrs.len());
    // Nor a band of the plane's colour.
    run_ok(plan().args(["--demo", "--colour-band", "trim"]).current_dir(dir.path()));
    let k: PlanFile = formats::io::read_json(&dir.path().join("plan.json")).unwrap();
    assert_eq!(k.burrs.len(), p.burrs.len());
}

/// Writes the standard-light image of scene `i` and returns its truth.
fn scene(dir: &Path, cfg: &GenSoles, i: u64) -> (std::path::PathBuf, formats::truth::Truth) {
    let s = render_scene(cfg, &canonical_soles(), i);
    let img = s.images.iter().find(|im| im.lighting == Lighting::Standard).unwrap_or(&s.images[0]);
    let path = dir.join(format!("{i}.png"));
    write_png(&path, 640, 480, Channels::Rgb, &img.rgb).unwrap();
    (path, truth_of(cfg, &s, img).unwrap())
}

/// `--order alg2` (the paper's Alg. 2) visits each burr's waypoints in another order
/// than along the contour on some photo, always the same points.
#[test]
fn the_alg2_order_reorders_the_same_waypoints() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenSoles { n: 400, seed: 8, camera: Camera::default(), world: Default::default() };
    let points = |b: &formats::plan::BurrPlan| {
        b.waypoints.iter().map(|w| w.p_mm.map(|v| (v * 1e6).round() as i64)).collect::<Vec<_>>()
    };
    let mut reordered = 0;
    for i in 1..=8 {
        let (path, _) = scene(dir.path(), &cfg, i);
        let run = |order: &str| -> PlanFile {
            serde_json::from_str(&run_ok(plan().args(["--order", order, "--image"]).arg(&path))).unwrap()
        };
        let (c, a) = (run("contour"), run("alg2"));
        assert_eq!(c.burrs.len(), a.burrs.len(), "scene {i}");
        for (x, y) in c.burrs.iter().zip(&a.burrs) {
            let (px, py) = (points(x), points(y));
            let (mut sx, mut sy) = (px.clone(), py.clone());
            sx.sort_unstable();
            sy.sort_unstable();
            assert_eq!(sx, sy, "scene {i}: the same waypoints");
            reordered += usize::from(px != py);
        }
    }
    assert!(reordered > 0, "--order alg2 reorders some burr's waypoints");
}

#[test]
fn plans_agree_with_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenSoles { n: 400, seed: 8, camera: Camera::default(), world: Default::default() };
    let (mut checked, mut found, mut wanted) = (0, 0, 0);
    let mut errors = Vec::new();
    let mut i = 0;
    while checked < 12 {
        i += 1;
        let (path, truth) = scene(dir.path(), &cfg, i);
        if !truth.clamps.is_empty() || truth.lighting != Lighting::Standard {
            continue;
        }
        checked += 1;
        let p: PlanFile =
            serde_json::from_str(&run_ok(plan().args(["--segmenter", "otsu", "--image"]).arg(&path))).unwrap();
        assert_eq!(p.sole.class, truth.class, "scene {i}");
        assert_eq!(p.sole.mirrored, truth.side == formats::truth::Side::Left, "scene {i}");
        let c = Point::new(truth.keypoints.center_px[0], truth.keypoints.center_px[1]);
        assert!((Point::new(p.sole.center_px[0], p.sole.center_px[1]) - c).norm() < 6.0, "scene {i}: KP1");
        // Every planned burr of 2 mm or more whose path lies along a true one: count and
        // measure the distance of its waypoints to the true path.
        for t in truth.burrs.iter().filter(|b| b.height_mm >= 2.0) {
            wanted += 1;
            let true_path: Vec<Point> = t.path_mm.iter().map(|q| Point::new(q[0], q[1])).collect();
            let best = p
                .burrs
                .iter()
                .map(|b| {
                    let d: Vec<f64> = b
                        .waypoints
                        .iter()
                        .map(|w| distance::distance_to_polyline(Point::new(w.p_mm[0], w.p_mm[1]), &true_path, false))
                        .collect();
                    d.iter().sum::<f64>() / d.len().max(1) as f64
                })
                .fold(f64::MAX, f64::min);
            if best < 4.16 {
                found += 1;
                errors.push(best);
            }
        }
    }
    // Measured on these scenes with Otsu (see the README): most burrs of 2 mm and more
    // are found, and their paths are well inside the paper's 4.16 mm.
    assert!(found * 10 >= wanted * 6, "{found} of {wanted} burrs found");
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    assert!(mean < 2.0, "mean path error {mean} mm");
}

#[test]
fn formats_and_empty_plans() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenSoles { n: 400, seed: 8, camera: Camera::default(), world: Default::default() };
    // A scene without burrs and clamps gives an empty plan, not an error.
    let mut i = 0;
    let (path, _) = loop {
        i += 1;
        let (path, t) = scene(dir.path(), &cfg, i);
        if t.burrs.is_empty() && t.clamps.is_empty() {
            break (path, t);
        }
    };
    let p: PlanFile =
        serde_json::from_str(&run_ok(plan().args(["--segmenter", "otsu", "--image"]).arg(&path))).unwrap();
    assert!(p.burrs.is_empty(), "{} burrs on a clean sole", p.burrs.len());

    // A scene with burrs.
    let (path, _) =
        (1..).map(|i| scene(dir.path(), &cfg, i)).find(|(_, t)| t.burrs.len() >= 2 && t.clamps.is_empty()).unwrap();
    let json: PlanFile = serde_json::from_str(&run_ok(plan().arg("--image").arg(&path))).unwrap();
    let n: usize = json.burrs.iter().map(|b| b.waypoints.len()).sum();
    let csv = run_ok(plan().arg("--image").arg(&path).args(["--format", "csv"]));
    assert_eq!(csv.lines().next(), Some("burr,index,u,v,x_mm,y_mm,z_mm,qw,qx,qy,qz"));
    assert_eq!(csv.lines().count(), n + 1);
    let out = dir.path().join("poses.yaml");
    run_ok(plan().arg("--image").arg(&path).args(["--format", "ros-yaml", "--out"]).arg(&out));
    let yaml = std::fs::read_to_string(&out).unwrap();
    assert!(yaml.starts_with("header:\n  frame_id: base_link\nposes:"));
    assert_eq!(yaml.matches("- position:").count(), n);
    assert!(n > 0 || yaml.ends_with("poses: []\n"));
    if let Some(w) = json.burrs.first().and_then(|b| b.waypoints.first()) {
        // Metres in ROS.
        assert!(yaml.contains(&format!("x: {:.6}", w.p_mm[0] / 1000.0)));
    }
}

#[test]
fn a_batch_plans_every_photo_and_a_bad_one_only_fails_its_row() {
    let dir = tempfile::tempdir().unwrap();
    let photos = dir.path().join("photos");
    std::fs::create_dir(&photos).unwrap();
    let cfg = GenSoles { n: 400, seed: 8, camera: Camera::default(), world: Default::default() };
    let singles: Vec<PlanFile> = (1..=3)
        .map(|i| {
            let (path, _) = scene(&photos, &cfg, i);
            serde_json::from_str(&run_ok(plan().args(["--segmenter", "otsu", "--image"]).arg(&path))).unwrap()
        })
        .collect();
    let out = dir.path().join("plans");
    let overlays = dir.path().join("overlays");
    run_ok(
        plan()
            .args(["--segmenter", "otsu", "--images"])
            .arg(&photos)
            .arg("--out")
            .arg(&out)
            .arg("--overlay")
            .arg(&overlays),
    );
    let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let rows: Vec<Vec<&str>> = summary.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 3, "{summary}");
    for (i, (row, single)) in rows.iter().zip(&singles).enumerate() {
        assert!(row[0].ends_with(&format!("{}.png", i + 1)), "name order: {summary}");
        assert_eq!((row[1], row[2]), ("ok", single.sole.class.as_str()));
        // The batch plans what one photo at a time does.
        let p: PlanFile = formats::io::read_json(&out.join(format!("{}.json", i + 1))).unwrap();
        assert_eq!(p.burrs.len(), single.burrs.len());
        let n: usize = p.burrs.iter().map(|b| b.waypoints.len()).sum();
        assert_eq!(row[7], n.to_string());
        for (a, b) in p.burrs.iter().flat_map(|b| &b.waypoints).zip(single.burrs.iter().flat_map(|b| &b.waypoints)) {
            assert_eq!((a.p_mm, a.q_wxyz), (b.p_mm, b.q_wxyz));
        }
        assert!(overlays.join(format!("{}.png", i + 1)).is_file());
    }
    // A broken photo fails its row and the exit status, not the others, and its stale
    // plan of an earlier run goes.
    std::fs::write(photos.join("4.png"), "not an image").unwrap();
    std::fs::write(out.join("4.json"), "{}").unwrap();
    let o = plan().args(["--segmenter", "otsu", "--images"]).arg(&photos).arg("--out").arg(&out).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("1 of 4 photos failed"), "{err}");
    let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let last = summary.lines().last().unwrap();
    assert!(last.contains("4.png,error,") && last.contains("not a readable PNG or JPEG"), "{summary}");
    assert_eq!(summary.lines().filter(|l| l.contains(",ok,")).count(), 3);
    assert!(!out.join("4.json").exists());
    // Two photos of one name, no --out, an empty folder: refused before anything runs.
    std::fs::write(photos.join("1.jpg"), "x").unwrap();
    fails_with(plan().arg("--images").arg(&photos).arg("--out").arg(&out), "would both write 1.json");
    fails_with(plan().arg("--images").arg(&photos), "a batch needs --out DIR");
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    fails_with(plan().arg("--images").arg(&empty).arg("--out").arg(&out), "no PNG or JPEG photos");
}

#[test]
fn bad_input_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let blank = dir.path().join("blank.png");
    write_png(&blank, 640, 480, Channels::Rgb, &vec![200u8; 640 * 480 * 3]).unwrap();
    fails_with(plan().arg("--image").arg(&blank), "the photo is blank");
    // Two soles: the left and right halves of two scenes side by side would cut them;
    // instead draw two dark ellipses.
    let mut two = vec![210u8; 640 * 480 * 3];
    for (cx, cy) in [(170.0, 240.0), (470.0, 240.0)] {
        for y in 0..480 {
            for x in 0..640 {
                let (dx, dy) = ((x as f64 - cx) / 120.0, (y as f64 - cy) / 50.0);
                if dx * dx + dy * dy <= 1.0 {
                    two[(y * 640 + x) * 3..(y * 640 + x) * 3 + 3].fill(40);
                }
            }
        }
    }
    let p2 = dir.path().join("two.png");
    write_png(&p2, 640, 480, Channels::Rgb, &two).unwrap();
    fails_with(plan().arg("--image").arg(&p2), "2 separate soles");
    let mut cut = vec![210u8; 640 * 480 * 3];
    for y in 100..300 {
        for x in 0..300 {
            cut[(y * 640 + x) * 3..(y * 640 + x) * 3 + 3].fill(40);
        }
    }
    let p3 = dir.path().join("cut.png");
    write_png(&p3, 640, 480, Channels::Rgb, &cut).unwrap();
    fails_with(plan().arg("--image").arg(&p3), "touches the image border");
    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, "not an image").unwrap();
    fails_with(plan().arg("--image").arg(&junk), "junk.png: not a readable PNG or JPEG");
    fails_with(plan().arg("--image").arg(dir.path().join("missing.png")), "missing.png");
    let small = dir.path().join("small.png");
    write_png(&small, 64, 48, Channels::Rgb, &vec![0u8; 64 * 48 * 3]).unwrap();
    fails_with(plan().arg("--image").arg(&small), "is 64x48 but the camera is 640x480");
}

#[test]
fn broken_cameras_checkpoints_and_templates_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let scene = root.join("datasets/samples/sole/scene.png");
    let camera: serde_json::Value = formats::io::read_json(&root.join("datasets/samples/sole/camera.json")).unwrap();
    let otsu = || {
        let mut c = plan();
        c.args(["--segmenter", "otsu", "--image"]).arg(&scene);
        c
    };
    // A singular K, a T_base_cam that scales.
    let mut singular = camera.clone();
    singular["K"][0][0] = 0.0.into();
    let p = dir.path().join("singular.json");
    std::fs::write(&p, singular.to_string()).unwrap();
    fails_with(otsu().arg("--camera").arg(&p), "singular.json: invalid camera: focal lengths must be positive");
    let mut scaled = camera.clone();
    scaled["T_base_cam"][0][0] = 2.0.into();
    let p = dir.path().join("scaled.json");
    std::fs::write(&p, scaled.to_string()).unwrap();
    fails_with(otsu().arg("--camera").arg(&p), "scaled.json: invalid camera: T_base_cam's rotation is not orthonormal");
    // A truncated segmentation checkpoint, and one of another model in its place.
    let seg = root.join("checkpoints/seg");
    let truncated = dir.path().join("truncated/seg");
    std::fs::create_dir_all(&truncated).unwrap();
    std::fs::copy(seg.join("config.json"), truncated.join("config.json")).unwrap();
    let bytes = std::fs::read(seg.join("model.bpk")).unwrap();
    std::fs::write(truncated.join("model.bpk"), &bytes[..bytes.len() / 3]).unwrap();
    let with = |ck: &Path| {
        let mut c = plan();
        c.arg("--image").arg(&scene).arg("--checkpoints").arg(ck);
        c
    };
    // Its checksum no longer matches (issue 40: checked before the weights are read).
    fails_with(&mut with(&dir.path().join("truncated")), "model.bpk: sha256");
    let other = dir.path().join("other/seg");
    std::fs::create_dir_all(&other).unwrap();
    for f in ["config.json", "model.bpk"] {
        std::fs::copy(root.join("checkpoints/pix2pix").join(f), other.join(f)).unwrap();
    }
    fails_with(&mut with(&dir.path().join("other")), "a checkpoint of pix2pix version 1, not of seg");
    // Templates that hold no sole of this type: refused, not planned along a bad fit.
    let blob = dir.path().join("blob");
    std::fs::create_dir(&blob).unwrap();
    let mut pic = vec![230u8; 300 * 200 * 3];
    for y in 40..160 {
        for x in 40..260 {
            pic[(y * 300 + x) * 3..(y * 300 + x) * 3 + 3].fill(30);
        }
    }
    write_png(&blob.join("brick.png"), 300, 200, Channels::Rgb, &pic).unwrap();
    fails_with(
        otsu().arg("--templates").arg(&blob),
        "no template fits the sole: the best, \"brick\", overlaps it at IoU",
    );
    let out = dir.path().join("plan.json");
    run_ok(otsu().arg("--templates").arg(&blob).args(["--min-template-iou", "0.3", "--out"]).arg(&out));
    fails_with(otsu().args(["--min-template-iou", "1.5"]), "--min-template-iou must be between 0 and 1");
    fails_with(otsu().arg("--rim-evidence=-1"), "--rim-evidence must be 0 or more, got -1");
    let empty = dir.path().join("none");
    std::fs::create_dir(&empty).unwrap();
    fails_with(otsu().arg("--templates").arg(&empty), "no <class>.png templates");
}

#[test]
fn a_learned_orientation_is_imposed() {
    // Eq. (7): R_TCP = R_burr R'. With R' = identity the tool frame is the local frame;
    // the default turns it half a turn about t.
    let dir = tempfile::tempdir().unwrap();
    // Without ./checkpoints the source tree's are used, with its learned R'.
    let classic = ["--demo", "--segmenter", "otsu", "--reconstruct", "closing"];
    run_ok(plan().args(classic).current_dir(dir.path()));
    let bundled: PlanFile = formats::io::read_json(&dir.path().join("plan.json")).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../checkpoints/orientation.json");
    run_ok(plan().args(classic).arg("--orientation").arg(&shipped).current_dir(dir.path()));
    let named: PlanFile = formats::io::read_json(&dir.path().join("plan.json")).unwrap();
    assert_eq!(bundled.burrs[0].waypoints[0].q_wxyz, named.burrs[0].waypoints[0].q_wxyz);
    // The same classic stages in both runs: the first with the fixed default R' (asked
    // for: a missing orientation.json is an error), the second with ./checkpoints holding
    // only R'.
    std::fs::create_dir(dir.path().join("checkpoints")).unwrap();
    fails_with(plan().args(classic).current_dir(dir.path()), "orientation.json");
    run_ok(plan().args(classic).args(["--orientation", "fixed"]).current_dir(dir.path()));
    let default: PlanFile = formats::io::read_json(&dir.path().join("plan.json")).unwrap();
    std::fs::write(dir.path().join("checkpoints/orientation.json"), r#"{"R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}"#)
        .unwrap();
    run_ok(plan().args(classic).current_dir(dir.path()));
    let learned: PlanFile = formats::io::read_json(&dir.path().join("plan.json")).unwrap();
    let (a, b) = (&default.burrs[0].waypoints[0], &learned.burrs[0].waypoints[0]);
    assert_eq!(a.p_mm, b.p_mm);
    // q_default = q_burr * q(pi about x): the w of one is minus the x of the other, etc.
    let (qa, qb) = (a.q_wxyz, b.q_wxyz);
    let dot: f64 = qa.iter().zip(&qb).map(|(x, y)| x * y).sum();
    assert!(dot.abs() < 1e-6, "half a turn apart: {qa:?} {qb:?}");
    std::fs::write(dir.path().join("checkpoints/orientation.json"), r#"{"R": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}"#)
        .unwrap();
    fails_with(plan().args(classic).current_dir(dir.path()), "not a rotation matrix");
}

#[test]
fn flange_camera_and_flange_poses() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenSoles { n: 400, seed: 8, camera: Camera::default(), world: Default::default() };
    let (path, _) =
        (1..).map(|i| scene(dir.path(), &cfg, i)).find(|(_, t)| t.burrs.len() >= 2 && t.clamps.is_empty()).unwrap();
    let fixed: PlanFile = serde_json::from_str(&run_ok(plan().arg("--image").arg(&path))).unwrap();
    // A camera on the flange: T_base_cam = T_base_flange T_flange_cam.
    let pose = nalgebra::Matrix4::new_translation(&nalgebra::Vector3::new(300.0, -50.0, 420.0))
        * nalgebra::Rotation3::from_euler_angles(0.0, 0.0, 0.5).to_homogeneous();
    let flange_cam = pose.try_inverse().unwrap() * Camera::default().t_base_cam;
    let mut cam_file = formats::camera::CameraFile::from_camera(&Camera::default());
    cam_file.t_base_cam = None;
    cam_file.t_flange_cam = Some(std::array::from_fn(|r| std::array::from_fn(|c| flange_cam[(r, c)])));
    let cam_path = dir.path().join("camera.json");
    formats::io::write_json(&cam_path, &cam_file).unwrap();
    let pose_path = dir.path().join("flange.json");
    let t: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| pose[(r, c)]));
    formats::io::write_json(&pose_path, &serde_json::json!({ "T": t })).unwrap();
    fails_with(plan().arg("--image").arg(&path).arg("--camera").arg(&cam_path), "flange pose");
    let moving: PlanFile = serde_json::from_str(&run_ok(
        plan().arg("--image").arg(&path).arg("--camera").arg(&cam_path).arg("--flange-pose").arg(&pose_path),
    ))
    .unwrap();
    let (a, b) = (&fixed.burrs[0].waypoints, &moving.burrs[0].waypoints);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        for k in 0..3 {
            assert!((x.p_mm[k] - y.p_mm[k]).abs() < 1e-3);
        }
    }
    // Flange poses: each flange sits |t_flange_tcp| from its TCP.
    let flange: PlanFile = serde_json::from_str(&run_ok(plan().arg("--image").arg(&path).arg("--flange"))).unwrap();
    let tool: serde_json::Value = serde_json::from_str(planner::bundled::TOOL_JSON).unwrap();
    let off: f64 = (0..3).map(|k| tool["T_flange_tcp"][k][3].as_f64().unwrap().powi(2)).sum::<f64>().sqrt();
    for (tcp, fl) in fixed.burrs.iter().flat_map(|b| &b.waypoints).zip(flange.burrs.iter().flat_map(|b| &b.waypoints)) {
        let d: f64 = (0..3).map(|k| (tcp.p_mm[k] - fl.p_mm[k]).powi(2)).sum::<f64>().sqrt();
        assert!((d - off).abs() < 1e-3, "{d} vs {off}");
        // The default tool orientation points the tool's z down: the flange is above.
        assert!(fl.p_mm[2] > tcp.p_mm[2] + 100.0, "{:?} {:?}", fl, tcp);
    }
}

#[test]
fn the_plan_package_has_no_training_code() {
    // Burn's default features include the optimiser and autodiff: the lean side turns
    // them off, and `cargo tree` of `plan` (features resolved for it alone) shows none.
    let out = Command::new(env!("CARGO"))
        .args(["tree", "--locked", "--offline", "-p", "plan", "-e", "normal", "--prefix", "none"])
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let tree = String::from_utf8_lossy(&out.stdout);
    assert!(tree.contains("burn-flex"), "the inference backend is there:\n{tree}");
    for banned in ["burn-autodiff", "burn-optim", "burn-train", "train v"] {
        assert!(!tree.lines().any(|l| l.starts_with(banned)), "{banned} in plan's tree");
    }
}

/// A pix2pix checkpoint folder with an untrained tiny generator (what `plan` loads is
/// the format; what it restores is measured by `toolchain eval --metric recon-ap`).
/// The tiny generator's sizes.
fn tiny_config() -> models::pix2pix::UnetConfig {
    models::pix2pix::UnetConfig { input_nc: 1, output_nc: 1, ngf: 2, depth: 6, size: 64, dropout: true }
}

fn tiny_pix2pix(dir: &Path) {
    let cfg = tiny_config();
    save_pix2pix(dir, cfg.clone(), cfg.init(&burn::tensor::Device::flex()));
}

/// Sets every weight of a module to 0 and every bias to -5: a generator whose output is
/// tanh(-5), sole, everywhere.
struct SoleEverywhere(Vec<String>);

impl burn::module::ModuleMapper for SoleEverywhere {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.0.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.0.pop();
    }
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<burn::tensor::Tensor<D>>,
    ) -> burn::module::Param<burn::tensor::Tensor<D>> {
        let v = if self.0.last().is_some_and(|n| n == "bias") { -5.0 } else { 0.0 };
        param.map(|t| t.zeros_like().add_scalar(v))
    }
}

/// A pix2pix checkpoint whose generator fills every pixel of its window with sole.
fn filling_pix2pix(dir: &Path) {
    use burn::module::Module;
    let cfg = tiny_config();
    let net = cfg.init(&burn::tensor::Device::flex()).map(&mut SoleEverywhere(Vec::new()));
    save_pix2pix(dir, cfg, net);
}

fn save_pix2pix(dir: &Path, cfg: models::pix2pix::UnetConfig, net: models::pix2pix::UnetGenerator) {
    models::checkpoint::save(dir, "pix2pix", &cfg, &net).unwrap();
}

/// A temporary folder and the checkpoints folder to be made in it.
fn with_checkpoints() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("checkpoints");
    (dir, ck)
}

#[test]
fn a_pix2pix_checkpoint_is_the_default_reconstruction_and_a_bad_one_is_named() {
    let (dir, ck) = with_checkpoints();
    tiny_pix2pix(&ck.join("pix2pix"));
    let cfg = GenSoles { n: 400, seed: 8, camera: Camera::default(), world: Default::default() };
    let (image, _) = scene(dir.path(), &cfg, 3);
    let out = dir.path().join("p.json");
    // The untrained generator adds whatever its random weights say, so the fit may be
    // poor: the threshold is off for this wiring check.
    let any_fit = ["--min-template-iou", "0", "--segmenter", "otsu", "--orientation", "fixed"];
    let plan_with = |args: &[&str]| -> PlanFile {
        run_ok(
            plan()
                .arg("--image")
                .arg(&image)
                .arg("--checkpoints")
                .arg(&ck)
                .args(any_fit)
                .args(args)
                .arg("--out")
                .arg(&out),
        );
        formats::io::read_json(&out).unwrap()
    };
    // The generator runs on every photo with --pix2pix-min-fill 0.
    let with = plan_with(&["--pix2pix-min-fill", "0"]);
    let without = plan_with(&["--reconstruct", "none"]);
    // The generator ran: its stage took time that the plan without it does not spend.
    assert!(
        with.timings_ms.reconstruct > without.timings_ms.reconstruct,
        "{:?} vs {:?}",
        with.timings_ms,
        without.timings_ms
    );
    fails_with(
        plan().arg("--image").arg(&image).arg("--pix2pix-min-fill=-1"),
        "--pix2pix-min-fill must be 0 or more, got -1",
    );
    // Truncated weights are named, and nothing is written.
    let weights = ck.join("pix2pix/model.bpk");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let out2 = dir.path().join("p2.json");
    fails_with(
        plan().arg("--image").arg(&image).arg("--checkpoints").arg(&ck).args(any_fit).arg("--out").arg(&out2),
        "model.bpk",
    );
    assert!(!out2.exists());
    std::fs::write(&weights, &bytes).unwrap();
    // Another model's checkpoint in pix2pix/ is refused with the file named.
    std::fs::write(ck.join("pix2pix/config.json"), r#"{"model": "seg", "version": 1, "config": {}}"#).unwrap();
    fails_with(plan().arg("--image").arg(&image).arg("--checkpoints").arg(&ck).args(any_fit), "not of pix2pix");
    assert!(!dir.path().join("plan.json").exists());
}

#[test]
fn pix2pix_is_skipped_where_the_closing_fills_no_occlusion() {
    let (dir, ck) = with_checkpoints();
    filling_pix2pix(&ck.join("pix2pix"));
    let cfg = GenSoles { n: 400, seed: 8, camera: Camera::default(), world: Default::default() };
    let out = dir.path().join("p.json");
    let plan_of = |image: &Path, args: &[&str]| {
        let classic = ["--segmenter", "otsu", "--orientation", "fixed"];
        run_ok(
            plan()
                .arg("--image")
                .arg(image)
                .arg("--checkpoints")
                .arg(&ck)
                .args(classic)
                .args(args)
                .arg("--out")
                .arg(&out),
        );
        let mut v: serde_json::Value = formats::io::read_json(&out).unwrap();
        v.as_object_mut().unwrap().remove("timings_ms");
        v
    };
    let scenes: Vec<_> = (0..40).map(|i| scene(dir.path(), &cfg, i)).collect();
    // A sole in full view, whose outline the closing leaves almost as it is: by default
    // the network is not run and the plan is the closing's (on one of the first
    // unclamped scenes at least: Otsu's outline can carry a notch of shadow); made to run,
    // the generator's sole everywhere grows the mask to the hull's margin, and the plan
    // changes.
    let any_fit = ["--min-template-iou", "0"];
    let gated = scenes
        .iter()
        .filter(|(_, t)| t.clamps.is_empty())
        .take(5)
        .find(|(p, _)| plan_of(p, &any_fit) == plan_of(p, &["--reconstruct", "closing", any_fit[0], any_fit[1]]))
        .expect("an unclamped scene the closing leaves as it is");
    let closing = plan_of(&gated.0, &["--reconstruct", "closing", any_fit[0], any_fit[1]]);
    assert_ne!(plan_of(&gated.0, &["--pix2pix-min-fill", "0", any_fit[0], any_fit[1]]), closing);
    // A clamped sole: the closing fills the bites, so the network runs by default.
    let (clamped, _) = scenes.iter().find(|(_, t)| t.clamps.len() >= 2).unwrap();
    let closing = plan_of(clamped, &["--reconstruct", "closing", any_fit[0], any_fit[1]]);
    assert_ne!(plan_of(clamped, &any_fit), closing);
}

/// Issue 41: one planner configuration, a cell's `--config plan.toml`, with the flags
/// over it; the mask refinements are a stage list the band flags edit.
#[test]
fn a_config_file_sets_the_stages_and_the_flags_override_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let scene = root.join("datasets/samples/sole/scene.png");
    let plan_with = |args: &[&str]| -> serde_json::Value {
        let out = dir.path().join("p.json");
        run_ok(plan().arg("--image").arg(&scene).args(args).arg("--out").arg(&out));
        let mut v: serde_json::Value = formats::io::read_json(&out).unwrap();
        v.as_object_mut().unwrap().remove("timings_ms");
        v
    };
    let cfg = dir.path().join("plan.toml");
    std::fs::write(&cfg, "segmenter = \"otsu\"\nmask_stages = []\nstep_mm = 2.0\n").unwrap();
    let cfg_arg = cfg.to_str().unwrap();
    let from_file = plan_with(&["--config", cfg_arg]);
    let from_flags = plan_with(&[
        "--segmenter",
        "otsu",
        "--edges",
        "none",
        "--shadow-band",
        "keep",
        "--colour-band",
        "keep",
        "--step-mm",
        "2",
    ]);
    assert_eq!(from_file, from_flags);
    // The file changed the plan: its step and stages are not the defaults'.
    assert_ne!(from_file, plan_with(&["--segmenter", "otsu"]));
    // A flag overrides the file.
    assert_eq!(
        plan_with(&["--config", cfg_arg, "--step-mm", "1"]),
        plan_with(&["--segmenter", "otsu", "--edges", "none", "--shadow-band", "keep", "--colour-band", "keep"])
    );
    std::fs::write(&cfg, "stepmm = 2.0\n").unwrap();
    fails_with(plan().arg("--image").arg(&scene).args(["--config", cfg_arg]), "plan.toml: unknown field `stepmm`");
    fails_with(plan().args(["--segmenter", "truth", "--image"]).arg(&scene), "it is for `toolchain eval`");
}

/// Issue 41: each mask stage's flag changes the plan on a photo the test names, both
/// values named (so the test holds whatever the defaults are), on Otsu's mask (so it
/// holds whatever the shipped network is). On the seed-100 test split (`gen-soles --n
/// 1000 --seed 100`), photo 2807 (scene 935, brighter light; 2 burrs in the truth) keeps
/// a band of shadow beside the sole: 3 burrs with neither band, 1 with either trim; the
/// burr filters' flags change the count too.
#[test]
fn each_mask_stage_flag_changes_the_plan_of_a_named_photo() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenSoles { n: 1000, seed: 100, camera: Camera::default(), world: Default::default() };
    let s = render_scene(&cfg, &canonical_soles(), 935);
    let img = &s.images[1];
    assert_eq!(img.id, 2807);
    let path = dir.path().join("002807.png");
    write_png(&path, 640, 480, Channels::Rgb, &img.rgb).unwrap();
    let plan_of = |args: &[&str]| -> PlanFile {
        let out = run_ok(plan().args(["--segmenter", "otsu", "-q", "--image"]).arg(&path).args(args));
        serde_json::from_str(&out).unwrap()
    };
    let burrs = |shadow: &str, colour: &str| plan_of(&["--shadow-band", shadow, "--colour-band", colour]).burrs.len();
    let neither = burrs("keep", "keep");
    assert_ne!(burrs("trim", "keep"), neither, "--shadow-band trim");
    assert_ne!(burrs("keep", "trim"), neither, "--colour-band trim");
    // The watershed moves the outline on every photo: the template's fit changes.
    assert_ne!(plan_of(&["--edges", "none"]).poa, plan_of(&["--edges", "watershed"]).poa);
    // Of its three burrs (with neither band) two are under 6 px high, and none has a rim
    // 20 times the background's gradient.
    let count = |flag: &str, value: &str| plan_of(&[flag, value]).burrs.len();
    assert_eq!((count("--min-burr-px", "2"), count("--min-burr-px", "6")), (3, 1), "--min-burr-px");
    assert_eq!((count("--rim-evidence", "2"), count("--rim-evidence", "20")), (3, 0), "--rim-evidence");
}

/// Issue 41: the default pipeline's plans of eight fixed photos (gen-soles seed 100,
/// test scenes 900-903 in the default and the randomised world, each scene's light in
/// turn), timings aside, hashed and held in `tests/fixtures/golden-plans.json`: a change
/// that moves a mask, a match or a waypoint fails here. After a change meant to alter
/// plans, `SOLE_BLESS_GOLDEN=1 cargo test --release -p plan --test plan_e2e golden`
/// rewrites the file (commit it with the reason).
#[test]
fn the_default_pipeline_plans_the_golden_photos_as_committed() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = tempfile::tempdir().unwrap();
    let photos = dir.path().join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    for world in ["default", "random"] {
        let world_file = root.join(format!("recipes/world-{world}.toml"));
        let w = synth::world::World::from_file(&world_file).unwrap();
        let cfg = GenSoles { n: 1000, seed: 100, camera: Camera::default(), world: w };
        for scene in 900..904u64 {
            let s = render_scene(&cfg, &canonical_soles(), scene);
            let img = &s.images[(scene % 3) as usize];
            write_png(&photos.join(format!("{world}-{:06}.png", img.id)), 640, 480, Channels::Rgb, &img.rgb).unwrap();
        }
    }
    let out = dir.path().join("plans");
    // Every photo planned or refused; the summary names which.
    let _ = plan().arg("--images").arg(&photos).arg("--out").arg(&out).arg("-q").output().unwrap();
    let mut got = serde_json::Map::new();
    let mut names: Vec<_> = std::fs::read_dir(&photos).unwrap().map(|e| e.unwrap().path()).collect();
    names.sort();
    for p in names {
        let stem = p.file_stem().unwrap().to_string_lossy().into_owned();
        let text = match std::fs::read(out.join(format!("{stem}.json"))) {
            Ok(b) => {
                let mut v: serde_json::Value = serde_json::from_slice(&b).unwrap();
                v.as_object_mut().unwrap().remove("timings_ms");
                v["image"] = serde_json::json!(stem);
                v.to_string()
            }
            Err(_) => {
                let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
                let row = summary.lines().find(|l| l.contains(&stem)).unwrap().to_owned();
                format!("refused: {}", row.rsplit(",error,").next().unwrap().split(": ").last().unwrap())
            }
        };
        got.insert(stem, serde_json::json!(format!("{:016x}", synth::occlusions::fnv1a64(text.as_bytes()))));
    }
    let fixture = root.join("tests/fixtures/golden-plans.json");
    let got = serde_json::Value::Object(got);
    if std::env::var_os("SOLE_BLESS_GOLDEN").is_some() {
        std::fs::write(&fixture, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
    }
    let want: serde_json::Value = serde_json::from_slice(&std::fs::read(&fixture).unwrap()).unwrap();
    assert_eq!(got, want, "the default pipeline's plans changed (see this test's doc comment)");
}
