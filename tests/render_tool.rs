//! `toolchain render-tool` (issue 7): masks, depth and pose agree; the BOP layout reads
//! back with a small reader; output is deterministic and shardable; bad arguments fail.

use crate::util::{self, fails_with, files, ok};
use formats::bop::{BopCamera, ModelInfo, SceneCameras, SceneGt, SceneGtInfo, read_ply};
use formats::image::{read_mask_png, read_png16};
use formats::io::read_json;
use nalgebra::{Matrix3, Vector3};
use std::collections::BTreeMap;
use std::path::Path;

/// Nearest hit of the ray through pixel (u, v) with the posed mesh: camera-frame z.
fn ray_z(cam: &BopCamera, tris: &[[Vector3<f64>; 3]], u: f64, v: f64) -> Option<f64> {
    let d = Vector3::new((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
    let mut best: Option<f64> = None;
    for [a, b, c] in tris {
        // Moller-Trumbore.
        let (e1, e2) = (b - a, c - a);
        let p = d.cross(&e2);
        let det = e1.dot(&p);
        if det.abs() < 1e-12 {
            continue;
        }
        let s = -a;
        let bu = s.dot(&p) / det;
        let q = s.cross(&e1);
        let bv = d.dot(&q) / det;
        let t = e2.dot(&q) / det;
        if bu >= -1e-9 && bv >= -1e-9 && bu + bv <= 1.0 + 1e-9 && t > 0.0 && best.is_none_or(|z| t < z) {
            best = Some(t); // d.z = 1, so t is the camera-frame z
        }
    }
    best
}

fn check_dataset(dir: &Path, frames: [usize; 3]) {
    let cam: BopCamera = read_json(&dir.join("camera.json")).unwrap();
    let mesh = read_ply(&dir.join("models/obj_000001.ply")).unwrap();
    let info: BTreeMap<String, ModelInfo> = read_json(&dir.join("models/models_info.json")).unwrap();
    let verts: Vec<Vector3<f64>> =
        mesh.vertices.iter().map(|v| Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]))).collect();
    let diameter = verts.iter().flat_map(|a| verts.iter().map(move |b| (a - b).norm())).fold(0.0, f64::max);
    assert!((info["1"].diameter - diameter).abs() < 1e-6);
    let tool: serde_json::Value = read_json(&dir.join("tool.json")).unwrap();
    assert_eq!(tool["T_flange_tcp"][3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    for (part, want) in ["train_pbr", "val", "test"].iter().zip(frames) {
        let scene = dir.join(part).join("000000");
        let gt: SceneGt = read_json(&scene.join("scene_gt.json")).unwrap();
        let cams: SceneCameras = read_json(&scene.join("scene_camera.json")).unwrap();
        let infos: SceneGtInfo = read_json(&scene.join("scene_gt_info.json")).unwrap();
        assert_eq!((gt.len(), cams.len(), infos.len()), (want, want, want), "{part}");
        for (im, poses) in &gt {
            let im: u32 = im.parse().unwrap();
            let p = &poses[0];
            assert_eq!(p.obj_id, 1);
            assert_eq!(cams[&im.to_string()].cam_k, [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]);
            let r = Matrix3::from_row_slice(&p.cam_r_m2c);
            assert!(
                (r.transpose() * r - Matrix3::identity()).abs().max() < 1e-9 && (r.determinant() - 1.0).abs() < 1e-9
            );
            let t = Vector3::from(p.cam_t_m2c);
            let mask = read_mask_png(&scene.join(format!("mask/{im:06}_000000.png"))).unwrap();
            let visib = read_mask_png(&scene.join(format!("mask_visib/{im:06}_000000.png"))).unwrap();
            let (w, h, depth) = read_png16(&scene.join(format!("depth/{im:06}.png"))).unwrap();
            assert_eq!((w, h), (cam.width, cam.height));
            assert_eq!(visib.and_not(&mask).area(), 0, "visible part outside the silhouette");
            let gi = &infos[&im.to_string()][0];
            // As bop_toolkit: the whole silhouette, also outside the image, is `px_count_all`.
            assert_eq!((gi.px_count_valid, gi.px_count_visib), (mask.area(), visib.area()));
            assert!(gi.px_count_all >= mask.area());
            // bop_toolkit's boxes: w = max x - min x.
            let [bx, by, bw, bh] = gi.bbox_obj;
            let inside = bx >= 0 && by >= 0 && bx + bw < i64::from(w) && by + bh < i64::from(h);
            if let Some([x0, y0, x1, y1]) = visib.bounds() {
                assert_eq!(gi.bbox_visib, [i64::from(x0), i64::from(y0), i64::from(x1 - x0), i64::from(y1 - y0)]);
            } else {
                assert_eq!((gi.bbox_visib, gi.bbox_obj), ([-1; 4], [-1; 4]), "nothing visible, no boxes");
            }
            if gi.px_count_visib > 0 {
                assert_eq!(inside, gi.px_count_all == mask.area(), "{part} {im}: bbox_obj {:?}", gi.bbox_obj);
            }
            assert!((gi.visib_fract - visib.area() as f64 / gi.px_count_all.max(1) as f64).abs() < 1e-12);
            // Every model vertex projects onto the silhouette (within a pixel).
            let posed: Vec<Vector3<f64>> = verts.iter().map(|v| r * v + t).collect();
            for q in &posed {
                let (u, v) = (cam.fx * q.x / q.z + cam.cx, cam.fy * q.y / q.z + cam.cy);
                if u < 1.0 || v < 1.0 || u > f64::from(w) - 2.0 || v > f64::from(h) - 2.0 {
                    continue;
                }
                let near = (-1..=1).any(|dy| (-1..=1).any(|dx| mask.get(u.round() as i64 + dx, v.round() as i64 + dy)));
                assert!(near, "{part} {im}: vertex projects to ({u:.1}, {v:.1}) off the mask");
            }
            // The depth at visible pixels is the camera-frame z of the surface there, by
            // ray casting against the posed mesh (an independent computation).
            let tris: Vec<[Vector3<f64>; 3]> = mesh.faces.iter().map(|f| f.map(|i| posed[i as usize])).collect();
            // Issue 40: a port of bop_toolkit's calc_gt_info.py (visibility.py, bop19, delta
            // 15 mm), with the ray caster as its renderer of the model alone: a pixel of the
            // silhouette is visible where the scene's distance is not nearer than the
            // model's by more than delta, or missing.
            let mut visible = 0u64;
            for y in 0..h {
                for x in 0..w {
                    if !mask.get(i64::from(x), i64::from(y)) {
                        continue;
                    }
                    let (u, v) = (f64::from(x), f64::from(y));
                    let Some(dm) = ray_z(&cam, &tris, u, v) else {
                        // A pixel centre on a triangle's edge the caster's tolerance
                        // misses: as the renderer's own visible mask has it.
                        visible += u64::from(visib.get(i64::from(x), i64::from(y)));
                        continue;
                    };
                    let ray = (1.0 + ((u - cam.cx) / cam.fx).powi(2) + ((v - cam.cy) / cam.fy).powi(2)).sqrt();
                    let dt = f64::from(depth[(y * w + x) as usize]);
                    let seen = dt == 0.0 || (dm - dt) * ray <= 15.0;
                    visible += u64::from(seen);
                    // An occluder is in front of the tool where it hides it, by more than delta.
                    assert_eq!(
                        seen,
                        visib.get(i64::from(x), i64::from(y)),
                        "{part} {im} ({x}, {y}): depth {dt} vs tool {dm:.1}"
                    );
                }
            }
            assert_eq!(gi.px_count_visib, visible, "{part} {im}: px_count_visib as calc_gt_info counts it");
            let fract = visible as f64 / gi.px_count_all.max(1) as f64;
            assert!((gi.visib_fract - fract).abs() < 1e-3, "{part} {im}: visib_fract {} vs {fract}", gi.visib_fract);
            let pixels: Vec<(u32, u32)> = (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .filter(|&(x, y)| visib.get(i64::from(x), i64::from(y)))
                .collect();
            for &(x, y) in pixels.iter().step_by((pixels.len() / 25).max(1)) {
                let z = ray_z(&cam, &tris, f64::from(x), f64::from(y)).expect("a visible pixel's ray hits the tool");
                let d = f64::from(depth[(y * w + x) as usize]);
                assert!((d - z).abs() <= 1.0, "{part} {im} ({x}, {y}): depth {d} vs surface z {z:.2}");
            }
        }
    }
}

#[test]
fn frames_masks_depth_and_poses_agree() {
    let dir = util::tempdir();
    let out = util::made(dir.path(), "bop", "render-tool --quiet --n 12 --seed 5");
    check_dataset(&out, [10, 1, 1]);
    // Same seed, same bytes; two shards of scene folders make the same dataset.
    let (again, sh) = (dir.path().join("again"), dir.path().join("sh"));
    ok(&mut tc!("render-tool --quiet --n 12 --seed 5 --out", &again));
    for s in ["1/2", "0/2"] {
        ok(&mut tc!("render-tool --quiet --n 12 --seed 5 --shard", s, "--out", &sh));
    }
    let a = files(&out);
    for other in [&again, &sh] {
        assert_eq!(files(other), a);
        for f in &a {
            assert!(std::fs::read(out.join(f)).unwrap() == std::fs::read(other.join(f)).unwrap(), "{}", f.display());
        }
    }
    // add-s on the true poses is perfect; on poses shifted by 20 % of the diameter it fails.
    let mut preds = Vec::new();
    let mut shifted = Vec::new();
    let gt: SceneGt = read_json(&out.join("test/000000/scene_gt.json")).unwrap();
    for (im, poses) in &gt {
        let p = &poses[0];
        let entry = |dx: f64| serde_json::json!({"scene_id": 0, "im_id": im.parse::<u32>().unwrap(), "obj_id": 1, "score": 1.0, "R": p.cam_r_m2c, "t": [p.cam_t_m2c[0] + dx, p.cam_t_m2c[1], p.cam_t_m2c[2]]});
        preds.push(entry(0.0));
        shifted.push(entry(0.2 * 152.6));
    }
    for (list, want) in [(preds, 1.0), (shifted, 0.0)] {
        let pf = util::written(dir.path(), "pred.json", serde_json::to_string(&list).unwrap());
        let jf = dir.path().join("adds.json");
        ok(&mut tc!("eval --metric add-s --data", &out, "--poses", &pf, "--json", &jf));
        let v: serde_json::Value = read_json(&jf).unwrap();
        assert_eq!((v["metric"].as_str(), v["value"].as_f64(), v["n"].as_u64()), (Some("add-s"), Some(want), Some(1)));
    }
    // A tool all but hidden (5 % visible) is no target by default, as bop_toolkit's
    // visib_gt_min = 0.1 has it; --visib-gt-min 0 scores it.
    let info_path = out.join("test/000000/scene_gt_info.json");
    let mut info: serde_json::Value = read_json(&info_path).unwrap();
    for (_, v) in info.as_object_mut().unwrap() {
        v[0]["visib_fract"] = serde_json::json!(0.05);
    }
    std::fs::write(&info_path, serde_json::to_string(&info).unwrap()).unwrap();
    let pf = dir.path().join("pred.json");
    let eval = || {
        let c = tc!("eval --metric add-s --data", &out, "--poses", &pf);
        c
    };
    fails_with(&mut eval(), "at least 0.1 visible (1 less)");
    let jf = dir.path().join("adds.json");
    ok(eval().args(["--visib-gt-min", "0", "--json"]).arg(&jf));
    let v: serde_json::Value = read_json(&jf).unwrap();
    assert_eq!((v["n"].as_u64(), v["by"]["excluded_low_visibility"].as_u64()), (Some(1), Some(0)));
    fails_with(eval().args(["--visib-gt-min", "1.5"]), "--visib-gt-min");
}

#[test]
fn render_tool_refuses_bad_arguments() {
    let dir = util::tempdir();
    let out = dir.path().join("bop");
    fails_with(&mut tc!("render-tool --n 0 --out", &out), "--n must be at least 1");
    fails_with(&mut tc!("render-tool --size big --out", &out), "--size must be WxH");
    fails_with(&mut tc!("render-tool --size 8x8 --n 3 --out", &out), "at least 16x16");
    fails_with(&mut tc!("render-tool --shard 3/2 --out", &out), "--shard");
    ok(&mut tc!("render-tool --quiet --n 3 --size 64x48 --out", &out));
    fails_with(&mut tc!("render-tool --n 4 --size 64x48 --out", &out), "different dataset");
    // Without --poses, add-s predicts with --checkpoint: a folder that holds none is named.
    fails_with(&mut tc!("eval --metric add-s --data", &out, "--checkpoint", dir.path().join("no-ck")), "no-ck");
    fails_with(
        &mut tc!("render-tool --camera /no/such/camera.json --out", dir.path().join("c")),
        "/no/such/camera.json",
    );
    // A camera.json of our own sets the intrinsics and the size.
    let cam_file = dir.path().join("camera.json");
    let small =
        geom::Camera { width: 80, height: 60, fx: 77.0, fy: 77.0, cx: 40.0, cy: 30.0, ..geom::Camera::default() };
    formats::camera::write_camera(&cam_file, &small).unwrap();
    let c = dir.path().join("c");
    ok(&mut tc!("render-tool --quiet --n 3 --camera", &cam_file, "--out", &c));
    let bc: BopCamera = read_json(&c.join("camera.json")).unwrap();
    assert_eq!((bc.width, bc.height, bc.fx, bc.cx), (80, 60, 77.0, 40.0));
}
