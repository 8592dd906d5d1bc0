//! `gen-demos`, `learn-orientation` and `eval --metric orientation` (issue 9, without the
//! pose model yet): learned from the true poses, R' comes back within the frames' spread.

use crate::util::{self, fails_with, ok};
use serde_json::Value;

#[test]
fn orientation_is_learned_back_from_true_poses() {
    let dir = util::tempdir();
    let demos = util::made(dir.path(), "demos", "gen-demos --quiet --videos 2 --frames 12 --seed 3");
    for v in ["video_00", "video_01"] {
        assert!(demos.join(v).join("sole.png").is_file() && demos.join(v).join("frames/000011.png").is_file());
        // The expert is filmed: the blade's tip is in view in every frame.
        let t: Value = formats::io::read_json(&demos.join(v).join("truth.json")).unwrap();
        assert!(t["frames"].as_array().unwrap().iter().all(|f| f["tip_visible"] == true), "{v}");
        // The true pose in the base frame too: R_TCP = R_base_cam R_cam_model.
        let cam = formats::camera::read_camera(&demos.join("camera.json"), None).unwrap();
        let r_bc = cam.t_base_cam.fixed_view::<3, 3>(0, 0).into_owned();
        for f in t["frames"].as_array().unwrap() {
            let m = |k: &str| nalgebra::Matrix3::from_iterator((0..9).map(|i| f[k][i].as_f64().unwrap())).transpose();
            assert!((r_bc * m("cam_R_m2c") - m("base_r_tcp")).abs().max() < 1e-9, "{v}");
        }
    }
    let learned = dir.path().join("orientation.json");
    ok(&mut tc!("learn-orientation --poses truth --demos", &demos, "--out", &learned));
    let l: Value = formats::io::read_json(&learned).unwrap();
    assert_eq!(l["frames_used"], 24);
    assert_eq!(l["frames_outliers"], 0, "{l}");
    assert_eq!(l["videos_skipped"].as_array().map(Vec::len), Some(0));
    let json = dir.path().join("eval.json");
    ok(&mut tc!("eval --metric orientation --demos", &demos, "--orientation", &learned, "--json", &json));
    let e: Value = formats::io::read_json(&json).unwrap();
    // The mean of 24 frames whose R' spreads about 3-4 degrees (the tremor, and the
    // vision module's burr frames, one per video): measured 0.17-0.97 degrees over seeds
    // 1-8 of this size (0.2-1.4 before the chord tangents), so half a degree (the issue's
    // target, for the 348-frame set: 0.23 there) is not this sample's to meet; a wrong
    // frame or sign is tens of degrees.
    assert!(e["value"].as_f64().unwrap() < 2.0, "{e}");
    // Poses from a results file: the truth rewritten as BOP results gives the same R'.
    let mut results = Vec::new();
    for (v, name) in ["video_00", "video_01"].iter().enumerate() {
        let t: Value = formats::io::read_json(&demos.join(name).join("truth.json")).unwrap();
        for (f, fr) in t["frames"].as_array().unwrap().iter().enumerate() {
            results.push(serde_json::json!({"scene_id": v, "im_id": f, "obj_id": 1, "score": 1.0, "R": fr["cam_R_m2c"], "t": fr["cam_t_m2c"]}));
        }
    }
    let pf = util::written(dir.path(), "poses.json", serde_json::to_string(&results).unwrap());
    let again = dir.path().join("again.json");
    ok(&mut tc!("learn-orientation --demos", &demos, "--poses", &pf, "--out", &again));
    let a: Value = formats::io::read_json(&again).unwrap();
    assert_eq!(a["R"], l["R"]);
    fails_with(&mut tc!("eval --metric orientation --demos", &demos), "--orientation");
    let bad = dir.path().join("bad.json");
    fails_with(&mut tc!("learn-orientation --poses truth --gate-deg 0 --demos", &demos, "--out", &bad), "--gate-deg");
    assert!(!bad.exists());
    fails_with(&mut tc!("gen-demos --frames 1 --out", dir.path().join("x")), "--frames at least 2");
}
