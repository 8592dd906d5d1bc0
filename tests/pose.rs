//! `toolchain train pose`, `predict-pose` and `eval --metric add-s` (issue 8) on a tiny
//! render-tool dataset and a tiny network: the transformation loss falls, a resumed run
//! repeats the uninterrupted one, the predictions are read back by the eval (from the
//! file and straight from the checkpoint alike); bad input is named and writes nothing.

use crate::util::{self, fails_with, ok, toolchain};
use std::path::Path;

pub(crate) const RECIPE: &str = r#"seed = 2

[data]
dir = "unused: --data overrides it"
train = "train_pbr"
val = "val"

[model]
input = [64, 64]
stem = 8
bifpn_width = 8
bifpn_depth = 1
head_depth = 2
refine = 1
passes = 2
keypoints = true
stages = [
  { expand = 1, kernel = 3, stride = 2, channels = 8, repeats = 1 },
  { expand = 2, kernel = 3, stride = 2, channels = 8, repeats = 1 },
  { expand = 2, kernel = 5, stride = 2, channels = 16, repeats = 1 },
  { expand = 2, kernel = 3, stride = 2, channels = 16, repeats = 1 },
]

[optim]
lr = 3e-3

[schedule]
steps = 16
batch = 2
checkpoint_every = 8
log_every = 4
val_images = 2

[loss]
objectness = 1.0
transformation = 1.0
rotation = 1.0
translation = 1.0
points = 64
keypoints = 1.0

[augment]
brightness = 0.2
contrast = 0.2
colour = 0.05
gamma = 0.2
blur = 0.2
noise = 0.02
rotate = 0.5
rotate_deg = 180.0
full_frame = 0.3
shift = 0.1
"#;

fn train(dir: &Path, data: &Path, recipe: &Path, runs: &str, out: &str, extra: &[&str]) {
    ok(&mut util::train_in("pose", dir, data, recipe, (runs, out), extra));
}

#[test]
fn training_lowers_the_loss_resumes_exactly_and_predictions_score() {
    let dir = util::tempdir();
    let data = util::made(dir.path(), "tool", "render-tool --quiet --n 40 --size 160x120 --seed 6");
    let recipe = util::written(dir.path(), "pose-test.toml", RECIPE);
    train(dir.path(), &data, &recipe, "runs-a", "ck-a", &[]);
    train(dir.path(), &data, &recipe, "runs-b", "ck-b", &["--stop-after", "8"]);
    assert!(!dir.path().join("ck-b").exists(), "no inference checkpoint before the schedule ends");
    fails_with(
        &mut util::train_in("pose", dir.path(), &data, &recipe, ("runs-b", "ck-b"), &["--resume", "--stop-after", "4"]),
        "is at step 8 already",
    );
    train(dir.path(), &data, &recipe, "runs-b", "ck-b", &["--resume"]);
    let (a, b) = (util::jsonl(&dir.path().join("ck-a/log.jsonl")), util::jsonl(&dir.path().join("ck-b/log.jsonl")));
    assert_eq!(a.len(), 4);
    util::assert_resumed_alike(
        &a,
        &b,
        &["total", "objectness", "transformation", "rotation", "translation", "keypoints"],
    );
    let tr = util::losses(&a, "transformation");
    assert!(tr[3] < tr[0], "the transformation loss falls: {tr:?}");
    assert!(a[3]["val"]["add_s"].is_number());
    let ck_a = dir.path().join("ck-a");
    util::assert_checkpoint(&ck_a, "pose");

    // predict-pose writes one result a test frame, as JSON and BOP19 CSV; eval reads it.
    let (pred, csv) = (dir.path().join("pred.json"), dir.path().join("pred.csv"));
    ok(&mut tc!("predict-pose --quiet --checkpoint", &ck_a, "--data", &data, "--out", &pred, "--csv", &csv));
    let list = util::json(&pred);
    let list = list.as_array().unwrap();
    assert_eq!(list.len(), 4);
    assert_eq!(list[0]["R"].as_array().unwrap().len(), 9);
    assert!(std::fs::read_to_string(&csv).unwrap().starts_with("scene_id,im_id,obj_id,score,R,t,time\n"));
    let score = |extra: &[&str], poses: Option<&Path>| {
        let jf = dir.path().join("adds.json");
        let mut c = toolchain();
        c.args(["eval", "--metric", "add-s", "--data"]).arg(&data).arg("--json").arg(&jf).args(extra);
        if let Some(p) = poses {
            c.arg("--poses").arg(p);
        }
        ok(&mut c);
        util::json(&jf)
    };
    let from_file = score(&[], Some(&pred));
    // Every frame is predicted; those with the tool under 10 % visible are no targets.
    let excluded = from_file["by"]["excluded_low_visibility"].as_u64().unwrap();
    assert_eq!(from_file["n"].as_u64().unwrap() + excluded, 4);
    assert_eq!(score(&["--visib-gt-min", "0"], Some(&pred))["n"], 4);
    assert!(from_file["by"]["by_distance_mm"]["<350"]["n"].is_number());
    let direct = score(&["--checkpoint", ck_a.to_str().unwrap()], None);
    assert_eq!(direct["value"], from_file["value"]);
    assert_eq!(direct["by"]["refine"], "silhouette");
    assert_eq!(direct["by"]["starts"], 6);
    // One start follows the first pass's best cell alone; none is refused by name.
    let one = score(&["--checkpoint", ck_a.to_str().unwrap(), "--starts", "1"], None);
    assert_eq!(one["by"]["starts"], 1);
    assert_eq!(one["n"], direct["n"]);
    let zero = util::run(&mut tc!(
        "predict-pose --starts 0 --checkpoint",
        &ck_a,
        "--data",
        &data,
        "--out",
        dir.path().join("p0.json")
    ));
    assert!(!zero.status.success() && String::from_utf8_lossy(&zero.stderr).contains("--starts"));
    assert!(!dir.path().join("p0.json").exists());
    let (x, y) = (direct["by"]["mean_add_mm"].as_f64().unwrap(), from_file["by"]["mean_add_mm"].as_f64().unwrap());
    assert!((x - y).abs() < 1e-6 * x.abs(), "{x} vs {y}");
    // Results that would be silent misses are refused by place (issue 40): a rotation
    // that scales, an image or an object the split does not hold.
    for (key, value, needle) in [
        ("R", serde_json::json!([2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]), "R is not a rotation"),
        ("im_id", serde_json::json!(99_999), "no such image in the split"),
        ("obj_id", serde_json::json!(7), "no such object"),
    ] {
        let mut bad = util::json(&pred);
        bad[1][key] = value;
        let bad_path = util::written(dir.path(), "bad-poses.json", bad.to_string());
        fails_with(&mut tc!("eval --metric add-s --data", &data, "--poses", &bad_path), needle);
    }

    // A recipe's `init` starts from a checkpoint's weights: at learning rate 0 they come
    // out unchanged, so the rotations predicted are ck-a's; the closer last pass
    // (depth_pass) moves only the centre.
    let tune = dir.path().join("tune.toml");
    let init_line = format!("seed = 2\ninit = {:?}\n", ck_a.display().to_string());
    let tuned = RECIPE
        .replacen("seed = 2\n", &init_line, 1)
        .replace("lr = 3e-3", "lr = 0.0")
        .replace("steps = 16", "steps = 4")
        .replace("passes = 2\n", "passes = 2\ndepth_pass = 0.6\n")
        .replace("shift = 0.1", "shift = 0.1\nwindow_factors = [0.5, 1.6]");
    std::fs::write(&tune, &tuned).unwrap();
    train(dir.path(), &data, &tune, "runs-t", "ck-t", &[]);
    // The networks' own poses (the silhouette refinement moves a rotation's tilt with
    // the centre it starts from).
    let raw = |ck: &str, out: &str| {
        let f = dir.path().join(out);
        ok(&mut tc!(
            "predict-pose --quiet --refine none --checkpoint",
            dir.path().join(ck),
            "--data",
            &data,
            "--out",
            &f
        ));
        util::json(&f)
    };
    let (base, closer) = (raw("ck-a", "pred-a.json"), raw("ck-t", "pred-t.json"));
    let (base, closer) = (base.as_array().unwrap(), closer.as_array().unwrap());
    assert_eq!(base.len(), closer.len());
    assert!(base.iter().zip(closer).all(|(a, b)| a["R"] == b["R"]), "the same weights, the same rotations");
    assert!(base.iter().zip(closer).any(|(a, b)| a["t"] != b["t"]), "the closer pass moves the centre");
    // An init that is no pose checkpoint, or holds another network, is named.
    std::fs::write(&tune, tuned.replace(&*ck_a.display().to_string(), "/no/such/ck")).unwrap();
    fails_with(&mut util::train_in("pose", dir.path(), &data, &tune, ("runs-u", "ck-u"), &[]), "/no/such/ck");
    std::fs::write(&tune, tuned.replace("bifpn_width = 8", "bifpn_width = 16")).unwrap();
    fails_with(&mut util::train_in("pose", dir.path(), &data, &tune, ("runs-u", "ck-u"), &[]), "another network");
    std::fs::write(&tune, tuned.replace("[0.5, 1.6]", "[1.6, 0.5]")).unwrap();
    fails_with(&mut util::train_in("pose", dir.path(), &data, &tune, ("runs-u", "ck-u"), &[]), "window_factors");
    std::fs::write(&tune, tuned.replace("depth_pass = 0.6", "depth_pass = 5.0")).unwrap();
    fails_with(&mut util::train_in("pose", dir.path(), &data, &tune, ("runs-u", "ck-u"), &[]), "depth_pass");
    assert!(!dir.path().join("ck-u").exists());

    // learn-orientation reads demonstration frames with the pose model (every frame
    // kept here: the tiny model's poses are far from any path).
    let demos = util::made(dir.path(), "demos", "gen-demos --quiet --videos 1 --frames 3 --seed 2");
    let learned = dir.path().join("orientation.json");
    ok(&mut tc!("learn-orientation --max-dist-mm 1e9 --demos", &demos, "--pose", &ck_a, "--out", &learned));
    let l = util::json(&learned);
    assert_eq!(l["frames_used"].as_u64().unwrap() + l["frames_outliers"].as_u64().unwrap(), 3, "{l}");
    assert!(l["poses"].as_str().unwrap().ends_with("ck-a"));
    // The model's poses written as BOP results give the same R' read back.
    let (poses, again) = (dir.path().join("demo-poses.json"), dir.path().join("again.json"));
    ok(&mut tc!(
        "learn-orientation --max-dist-mm 1e9 --demos",
        &demos,
        "--pose",
        &ck_a,
        "--poses-out",
        &poses,
        "--out",
        &again
    ));
    assert_eq!(util::json(&poses).as_array().map(Vec::len), Some(3));
    ok(&mut tc!("learn-orientation --max-dist-mm 1e9 --demos", &demos, "--poses", &poses, "--out", &again));
    assert_eq!(util::json(&again)["R"], l["R"]);
    // A recorded demonstration has no truth and no demos.json: its folders with a
    // sole.png, their frames/*.png in name order, give the same R'.
    let recorded = dir.path().join("recorded");
    std::fs::create_dir_all(recorded.join("take_1/frames")).unwrap();
    std::fs::copy(demos.join("camera.json"), recorded.join("camera.json")).unwrap();
    std::fs::copy(demos.join("video_00/sole.png"), recorded.join("take_1/sole.png")).unwrap();
    for f in 0..3 {
        let name = format!("frames/{f:06}.png");
        std::fs::copy(demos.join("video_00").join(&name), recorded.join("take_1").join(&name)).unwrap();
    }
    let from_recorded = dir.path().join("recorded.json");
    let learn_recorded = || {
        let c = tc!("learn-orientation --max-dist-mm 1e9 --demos", &recorded, "--pose", &ck_a, "--out", &from_recorded);
        c
    };
    ok(&mut learn_recorded());
    assert_eq!(util::json(&from_recorded)["R"], l["R"]);
    fails_with(
        &mut tc!("learn-orientation --poses truth --demos", &recorded, "--out", dir.path().join("t.json")),
        "--poses truth needs",
    );
    // A video file in place of the frames is decoded by ffmpeg, and named where there is
    // none on the PATH.
    std::fs::remove_dir_all(recorded.join("take_1/frames")).unwrap();
    std::fs::write(recorded.join("take_1/take.mp4"), b"not a video").unwrap();
    std::fs::remove_file(&from_recorded).unwrap();
    let empty_path = dir.path().join("no-bin");
    std::fs::create_dir_all(&empty_path).unwrap();
    fails_with(learn_recorded().env("PATH", &empty_path), "take.mp4: decoding a video needs ffmpeg on the PATH");
    assert!(!from_recorded.exists());
    let (at, learn) = (|name: &str| dir.path().join(name), "learn-orientation --max-dist-mm 1e9 --demos");
    fails_with(&mut tc!(learn, &demos, "--pose", at("none"), "--out", at("o2.json")), "none");
    assert!(!at("o2.json").exists());
    // A frame another size than the video's sole.png cannot be laid over it: named.
    let frame = demos.join("video_00/frames/000001.png");
    formats::image::write_png(&frame, 320, 240, formats::image::Channels::Rgb, &vec![90u8; 320 * 240 * 3]).unwrap();
    fails_with(&mut tc!(learn, &demos, "--pose", at("ck-a"), "--out", at("o3.json")), "000001.png over");
    assert!(!dir.path().join("o3.json").exists());

    // A checkpoint of another model, and a corrupt frame, are named; no result is written.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::copy(dir.path().join("ck-a/model.bpk"), other.join("model.bpk")).unwrap();
    let cfg = std::fs::read_to_string(dir.path().join("ck-a/config.json")).unwrap();
    std::fs::write(other.join("config.json"), cfg.replace("\"pose\"", "\"seg\"")).unwrap();
    let out2 = dir.path().join("pred2.json");
    let predict = |ck: &Path| {
        let c = tc!("predict-pose --quiet --checkpoint", ck, "--data", &data, "--out", &out2);
        c
    };
    fails_with(&mut predict(&other), "not of pose");
    let frame = data.join("test/000000/rgb/000000.png");
    let bytes = std::fs::read(&frame).unwrap();
    std::fs::write(&frame, &bytes[..bytes.len() / 2]).unwrap();
    fails_with(&mut predict(&ck_a), "000000.png");
    assert!(!out2.exists(), "nothing written for bad input");
}

#[test]
fn bad_pose_recipes_and_data_are_named() {
    let dir = util::tempdir();
    let recipe = dir.path().join("bad.toml");
    let cmd = |data: &Path| util::train_in("pose", dir.path(), data, &recipe, ("runs", "ck"), &[]);
    let data = util::made(dir.path(), "tool", "render-tool --quiet --n 10 --size 160x120");
    std::fs::write(
        &recipe,
        RECIPE.replace("stride = 2, channels = 16, repeats = 1 },\n]", "stride = 1, channels = 16, repeats = 1 },\n]"),
    )
    .unwrap();
    fails_with(&mut cmd(&data), "stride 16");
    std::fs::write(&recipe, RECIPE.replace("points = 64", "points = 64\nweight = 2")).unwrap();
    fails_with(&mut cmd(&data), "weight");
    std::fs::write(&recipe, RECIPE).unwrap();
    fails_with(&mut cmd(dir.path()), "not a BOP split");
    assert!(!dir.path().join("ck").exists());
}
