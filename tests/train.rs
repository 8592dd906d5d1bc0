//! `toolchain train seg` (issue 5) on a tiny generated set and a tiny network: the loss
//! falls, a resumed run repeats the uninterrupted one, the checkpoint loads for eval and
//! `segm-ap` agrees with pycocotools; bad recipes, data and checkpoints are refused.

use crate::util::{self, fails_with, ok};
use serde_json::Value;
use std::path::Path;

pub(crate) const RECIPE: &str = r#"seed = 5

[data]
dir = "unused: --data overrides it"

[model]
widths = [4, 4, 8, 8, 8]
fpn = 8
refine = 4

[optim]
lr = 1e-2
warmup_steps = 2
decay = "cosine"

[schedule]
steps = 12
batch = 2
checkpoint_every = 4
log_every = 4
val_images = 1

[loss]
mask = 1.0
coarse = 0.5
dice = 1.0
class = 0.2
keypoints = 0.5

[augment]
brightness = 0.3
contrast = 0.2
colour = 0.1
gamma = 0.2
blur = 0.3
noise = 0.02
flip = true
"#;

/// `toolchain eval ARGS --data DATA --checkpoint CK --json JSON`, which must succeed; the JSON.
fn eval_with(data: &Path, ck: &Path, args: &[&str], json: &Path) -> Value {
    ok(tc!("eval").args(args).arg("--data").arg(data).arg("--checkpoint").arg(ck).arg("--json").arg(json));
    util::json(json)
}

/// A tiny gen-soles folder `dir/d` (10 scenes, seed 3).
fn soles(dir: &Path) -> std::path::PathBuf {
    let data = dir.join("d");
    ok(&mut tc!("gen-soles --quiet --n 10 --seed 3 --out", &data));
    data
}

/// `toolchain train seg` on `data` with `recipe`, runs in `dir/runs`, checkpoint `dir/out`,
/// which must succeed.
fn train_seg(data: &Path, recipe: &Path, dir: &Path, (runs, out): (&str, &str), extra: &[&str]) {
    ok(&mut util::train_command("seg", data, recipe, (&dir.join(runs), &dir.join(out)), extra));
}

#[test]
fn training_lowers_the_loss_resumes_exactly_and_evaluates() {
    let dir = util::tempdir();
    let data = soles(dir.path());
    let recipe = util::written(dir.path(), "seg-test.toml", RECIPE);
    let train = |runs: &str, out: &str, extra: &[&str]| train_seg(&data, &recipe, dir.path(), (runs, out), extra);
    // Uninterrupted.
    train("runs-a", "ck-a", &[]);
    // Stopped after 4 steps (a checkpoint), then resumed.
    train("runs-b", "ck-b", &["--stop-after", "6"]);
    assert!(!dir.path().join("ck-b").exists(), "no inference checkpoint before the schedule ends");
    train("runs-b", "ck-b", &["--resume"]);
    let a = util::jsonl(&dir.path().join("ck-a/log.jsonl"));
    let b = util::jsonl(&dir.path().join("ck-b/log.jsonl"));
    assert_eq!(a.len(), 3, "a line every 4 steps");
    assert_eq!(b.iter().map(|l| l["step"].as_u64().unwrap()).collect::<Vec<_>>(), vec![4, 8, 12]);
    util::assert_resumed_alike(&a, &b, &["total"]);
    let la = util::losses(&a, "total");
    assert!(la[2] < la[0], "the loss falls: {la:?}");
    for f in ["model.bpk", "config.json", "recipe.toml", "log.jsonl", "loss.png"] {
        assert!(dir.path().join("ck-a").join(f).is_file(), "{f}");
    }
    let png = formats::image::read_png(&dir.path().join("ck-a/loss.png")).unwrap();
    assert_eq!((png.width, png.height), (800, 400));
    // A run is not silently replaced.
    let mut again = tc!("train seg --quiet --data", &data, "--recipe", &recipe);
    again.arg("--runs").arg(dir.path().join("runs-a")).arg("--out").arg(dir.path().join("ck-c"));
    fails_with(&mut again, "--resume");
    // Nor a finished checkpoint in --out (issue 40), but with --overwrite.
    let mut again = tc!("train seg --quiet --data", &data, "--recipe", &recipe);
    again.arg("--runs").arg(dir.path().join("runs-c")).arg("--out").arg(dir.path().join("ck-a"));
    fails_with(&mut again, "holds a trained checkpoint already");

    // The checkpoint evaluates with the inference backend, and pycocotools agrees.
    let ck = dir.path().join("ck-a");
    let json = dir.path().join("ap.json");
    let preds = dir.path().join("preds.json");
    ok(&mut tc!(
        "eval --metric segm-ap --data",
        &data,
        "--checkpoint",
        &ck,
        "--predictions-out",
        &preds,
        "--json",
        &json
    ));
    let v = util::json(&json);
    assert_eq!(v["metric"], "segm-ap");
    assert_eq!(v["n"], 3);
    for k in ["mask_ap_975", "mask_ap_99", "kp_ap_975", "coco_kp_ap", "class_accuracy", "tip_px_mean"] {
        assert!(v["by"][k].is_number(), "{k}");
    }
    let py = util::run(
        std::process::Command::new(util::python())
            .arg(util::repo().join("scripts/check_segm_ap.py"))
            .arg(&data)
            .arg("test")
            .arg(&preds)
            .arg(&json),
    );
    assert!(py.status.success(), "{}{}", String::from_utf8_lossy(&py.stdout), String::from_utf8_lossy(&py.stderr));
    let v = eval_with(&data, &ck, &["--metric", "segm-iou", "--segmenter", "model"], &dir.path().join("iou.json"));
    assert!((0.0..=1.0).contains(&v["value"].as_f64().unwrap()));

    // Another model's checkpoint is named as such.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::copy(ck.join("model.bpk"), other.join("model.bpk")).unwrap();
    std::fs::write(other.join("config.json"), r#"{"model": "pose", "version": 1, "config": {}}"#).unwrap();
    let mut e = tc!("eval --metric segm-iou --segmenter model --data", &data, "--checkpoint", &other);
    fails_with(&mut e, "a checkpoint of pose version 1, not of seg");
}

#[test]
fn bad_recipes_and_data_are_named() {
    let dir = util::tempdir();
    let data = soles(dir.path());
    let recipe = dir.path().join("bad.toml");
    let cmd = |data: &Path| util::train_in("seg", dir.path(), data, &recipe, ("runs", "ck"), &[]);
    std::fs::write(&recipe, RECIPE.replace("fpn = 8", "fpn = 8\nfnp = 9")).unwrap();
    let e = fails_with(&mut cmd(&data), "bad.toml");
    assert!(e.contains("fnp"), "{e}");
    std::fs::write(&recipe, RECIPE.replace("steps = 12", "steps = \"twelve\"")).unwrap();
    fails_with(&mut cmd(&data), "steps");
    std::fs::write(&recipe, RECIPE.replace("refine = 4", "refine = 4\ninput_downsample = 5")).unwrap();
    fails_with(&mut cmd(&data), "input_downsample must be 1 to 4, not 5");
    // Issue 40: every field's range is checked before training, by key.
    for (from, to, key) in [
        ("lr = 1e-2", "lr = nan", "optim.lr = NaN: must be a finite number"),
        ("lr = 1e-2", "lr = inf", "optim.lr = inf: must be a finite number"),
        ("lr = 1e-2", "lr = -1e-2", "optim.lr = -0.01: must not be negative"),
        ("steps = 12", "steps = 0", "schedule.steps = 0"),
        ("batch = 2", "batch = 0", "schedule.batch = 0"),
        ("checkpoint_every = 4", "checkpoint_every = 0", "schedule.checkpoint_every = 0"),
        ("noise = 0.02", "noise = -0.02", "augment.noise = -0.02"),
        ("widths = [4, 4, 8, 8, 8]", "widths = [4, 0, 8, 8, 8]", "model.widths[1] = 0"),
    ] {
        std::fs::write(&recipe, RECIPE.replace(from, to)).unwrap();
        let e = fails_with(&mut cmd(&data), key);
        assert!(e.contains("bad.toml"), "{e}");
    }
    // A loss that becomes non-finite stops the run; no checkpoint of broken weights.
    std::fs::write(&recipe, RECIPE.replace("lr = 1e-2", "lr = 1e30")).unwrap();
    fails_with(&mut cmd(&data), "loss is");
    std::fs::write(&recipe, RECIPE).unwrap();
    fails_with(&mut cmd(dir.path()), "not a gen-soles folder");
    // Issue 42: data.also's folders join the training split, each checked; init names a
    // seg checkpoint of this very network.
    let missing = dir.path().join("missing");
    let also = format!("dir = \"unused: --data overrides it\"\nalso = [{:?}]", missing.display().to_string());
    std::fs::write(&recipe, RECIPE.replace("dir = \"unused: --data overrides it\"", &also)).unwrap();
    fails_with(&mut cmd(&data), "missing: not a gen-soles folder");
    let init = |ck: &str| format!("seed = 5\ninit = {:?}\n", util::repo().join(ck).display().to_string());
    std::fs::write(&recipe, RECIPE.replace("seed = 5\n", &init("checkpoints/pix2pix"))).unwrap();
    fails_with(&mut cmd(&data), "a checkpoint of pix2pix");
    std::fs::write(&recipe, RECIPE.replace("seed = 5\n", &init("checkpoints/seg"))).unwrap();
    fails_with(&mut cmd(&data), "holds another network than this recipe's");
    // A backend the build lacks (tch comes with scripts/setup-tch.sh's build) is an error,
    // never flex in its place.
    std::fs::write(&recipe, RECIPE).unwrap();
    let mut tch = util::train_in("seg", dir.path(), &data, &recipe, ("runs", "ck"), &["--device", "tch"]);
    fails_with(&mut tch, "--device tch: not in this build");
    assert!(!dir.path().join("ck").exists());
}

/// The shipped recipe's kind of network: the photo read at half resolution, keypoints from
/// heatmap peaks. It trains (the loss falls), its checkpoint says so, and eval reads
/// photos at full resolution through it.
#[test]
fn a_half_resolution_heatmap_network_trains_evaluates_and_plans() {
    let dir = util::tempdir();
    let data = soles(dir.path());
    let recipe = dir.path().join("half.toml");
    let text = RECIPE.replace("refine = 4", "refine = 4\ninput_downsample = 2\nkeypoint_peak = true");
    std::fs::write(&recipe, text).unwrap();
    train_seg(&data, &recipe, dir.path(), ("runs", "ck"), &[]);
    let ck = dir.path().join("ck");
    let log = util::jsonl(&ck.join("log.jsonl"));
    let la = util::losses(&log, "total");
    assert!(la[2] < la[0], "the loss falls: {la:?}");
    let cfg = util::json(&ck.join("config.json"));
    assert_eq!(
        (cfg["config"]["input_downsample"].as_u64(), cfg["config"]["keypoint_peak"].as_bool()),
        (Some(2), Some(true))
    );
    let v = eval_with(&data, &ck, &["--metric", "segm-ap"], &dir.path().join("ap.json"));
    let tip = v["by"]["tip_px_mean"].as_f64().unwrap();
    assert!(tip.is_finite() && tip >= 0.0, "{v}");
    // The planner's path (full-resolution photo in, the network at half, the logits
    // upsampled, the edge refinement): every test photo is planned or counted as failed.
    let v = eval_with(&data, &ck, &["--metric", "burrs", "--reconstruct", "closing"], &dir.path().join("burrs.json"));
    assert_eq!(v["n"], 3, "{v}");
    // A config.json whose input_downsample the network cannot read is refused by name.
    let text = std::fs::read_to_string(ck.join("config.json")).unwrap();
    std::fs::write(ck.join("config.json"), text.replace("\"input_downsample\": 2", "\"input_downsample\": 0")).unwrap();
    let mut e = tc!("eval --metric segm-iou --segmenter model --data", &data, "--checkpoint", &ck);
    let err = fails_with(&mut e, "config.json");
    assert!(err.contains("input_downsample must be 1 to 4, not 0"), "{err}");
    std::fs::write(ck.join("config.json"), text).unwrap();

    // Issue 42: the same network with a full-resolution head, begun from that checkpoint
    // (which has none: a fresh head is grafted on), gives its mask at the photo's size
    // and plans; a full head on a photo read at full resolution is refused by name.
    let full = dir.path().join("full.toml");
    let init = format!("seed = 5\ninit = {:?}\n", ck.display().to_string());
    let with_head =
        |t: &str| t.replace("seed = 5\n", &init).replace("keypoint_peak = true", "keypoint_peak = true\nfull_head = 4");
    std::fs::write(
        &full,
        with_head(&RECIPE.replace("refine = 4", "refine = 4\ninput_downsample = 2\nkeypoint_peak = true")),
    )
    .unwrap();
    train_seg(&data, &full, dir.path(), ("runs-full", "ck-full"), &[]);
    let fck = dir.path().join("ck-full");
    assert_eq!(util::json(&fck.join("config.json"))["config"]["full_head"].as_u64(), Some(4));
    let v = eval_with(&data, &fck, &["--metric", "burrs", "--reconstruct", "closing"], &dir.path().join("fb.json"));
    assert_eq!(v["n"], 3, "{v}");
    let v = eval_with(&data, &fck, &["--metric", "segm-iou", "--edges", "none"], &dir.path().join("fi.json"));
    assert!(v["value"].as_f64().is_some_and(|i| (0.0..=1.0).contains(&i)), "{v}");
    std::fs::write(&full, with_head(&RECIPE.replace("refine = 4", "refine = 4\nkeypoint_peak = true"))).unwrap();
    let mut bad =
        util::train_command("seg", &data, &full, (&dir.path().join("runs-bad"), &dir.path().join("ck-bad")), &[]);
    fails_with(&mut bad, "full_head");
}
