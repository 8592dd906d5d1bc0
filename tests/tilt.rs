//! `toolchain train tilt` and the tilt reader after the pose network (issue 8) on a tiny
//! render-tool dataset and tiny networks: the loss falls, a resumed run repeats the
//! uninterrupted one, `predict-pose` and `eval --metric add-s` use the reader beside the
//! pose checkpoint or the one `--tilt` names, and bad input is named and writes nothing.

use crate::util::{self, fails_with, ok};
use std::path::Path;

const RECIPE: &str = r#"seed = 3

[data]
dir = "unused: --data overrides it"
train = "train_pbr"
val = "val"

[model]
strip = [32, 16]
mm_per_px = 6.0
centre_z_mm = 68.0
widths = [4, 4, 4, 4, 4, 4, 4]
squeeze = 2
hidden = 8

[optim]
lr = 3e-3

[schedule]
steps = 16
batch = 4
checkpoint_every = 8
log_every = 4
val_images = 4

[loss]
tilt = 2.0
sign = 1.0

[augment]
shift_px = 2.0
angle_deg = 3.0
scale = 0.04
flip = 0.5
min_visib = 0.1
brightness = 0.2
contrast = 0.2
colour = 0.05
gamma = 0.2
blur = 0.2
noise = 0.02
"#;

/// The verifier's samples (as recipes/verify-cpu.toml's).
const VERIFY: &str = "
[verify]
share = 0.5
predicted = 0.35
elsewhere = 0.15
reversed = 0.15
shift_px = 60.0
angle_deg = 90.0
depth_log = 0.5
threshold = 0.1
";

#[test]
fn the_tilt_reader_trains_resumes_exactly_and_follows_the_pose_network() {
    let dir = util::tempdir();
    let data = util::made(dir.path(), "tool", "render-tool --quiet --n 40 --size 160x120 --seed 6");
    let recipe = util::written(dir.path(), "tilt-test.toml", RECIPE);
    // The pose network first (as tests/pose.rs's), to follow.
    let pose_recipe = util::written(dir.path(), "pose-test.toml", crate::pose::RECIPE);
    let models = dir.path().join("models");
    ok(&mut util::train_command("pose", &data, &pose_recipe, (&dir.path().join("runs-p"), &models.join("pose")), &[]));
    // Its poses of the training frames, for strips cut where the reader will be given
    // them, and a depth to read.
    let preds = dir.path().join("train-poses.json");
    ok(&mut tc!(
        "predict-pose --quiet --tilt none --split train_pbr --checkpoint",
        models.join("pose"),
        "--data",
        &data,
        "--out",
        &preds
    ));
    let recipe_text = RECIPE
        .replace("hidden = 8", "hidden = 8\ndepth = true")
        .replace("sign = 1.0", "sign = 1.0\ndepth = 2.0")
        + &format!(
            "\n[predicted]\ntrain = {:?}\nshare = 0.5\nmax_shift_px = 1000.0\nmax_angle_deg = 180.0\nmax_depth_log = 10.0\n",
            preds.display().to_string()
        );
    std::fs::write(&recipe, &recipe_text).unwrap();

    ok(&mut util::train_in("tilt", dir.path(), &data, &recipe, ("runs-a", "models/tilt"), &[]));
    ok(&mut util::train_in("tilt", dir.path(), &data, &recipe, ("runs-b", "ck-b"), &["--stop-after", "8"]));
    assert!(!dir.path().join("ck-b").exists(), "no inference checkpoint before the schedule ends");
    ok(&mut util::train_in("tilt", dir.path(), &data, &recipe, ("runs-b", "ck-b"), &["--resume"]));
    let a = util::jsonl(&models.join("tilt/log.jsonl"));
    let b = util::jsonl(&dir.path().join("ck-b/log.jsonl"));
    assert_eq!(a.len(), 4);
    util::assert_resumed_alike(&a, &b, &["total", "tilt_l1", "sign_bce", "depth_l1"]);
    let total = util::losses(&a, "total");
    assert!(total[3] < total[0], "the loss falls: {total:?}");
    for key in ["sign_accuracy", "tilt_error_deg", "depth_error_log"] {
        assert!(a[3]["val"][key].is_number(), "{key}");
    }
    util::assert_checkpoint(&models.join("tilt"), "tilt");

    // predict-pose: the reader beside the pose checkpoint by default, --tilt none
    // without it; a reader that moves the tilt changes some pose.
    let predict = |extra: &[&str], out: &str| {
        let f = dir.path().join(out);
        let mut c = tc!("predict-pose --quiet --checkpoint", models.join("pose"));
        c.arg("--data").arg(&data).arg("--out").arg(&f).args(extra);
        ok(&mut c);
        util::json(&f)
    };
    let with = predict(&[], "with.json");
    let named = predict(&["--tilt", models.join("tilt").to_str().unwrap()], "named.json");
    let without = predict(&["--tilt", "none"], "without.json");
    assert_eq!(with, named);
    let (with, without) = (with.as_array().unwrap(), without.as_array().unwrap());
    assert_eq!(with.len(), without.len());
    assert!(with.iter().zip(without).any(|(x, y)| x["R"] != y["R"]), "the reader moves a tilt");
    // eval says which reader it used.
    let eval = |out: &str| {
        let jf = dir.path().join(out);
        let mut c = tc!("eval --metric add-s --data", &data, "--checkpoint", models.join("pose"));
        ok(c.arg("--json").arg(&jf));
        util::json(&jf)
    };
    assert_eq!(eval("adds.json")["by"]["tilt"], models.join("tilt").display().to_string());

    // A verifier started from the reader's weights (`init`; `verify`: a fourth output):
    // its loss is logged and validated, and predict-pose and eval take it beside the
    // pose checkpoint (`verify`) or as named; a reader that does not verify is refused.
    // It learns from every start's refined pose of some training frames too
    // (`predict-pose --all-starts`: one result per start, before the reader).
    let starts = dir.path().join("train-starts.json");
    let all_starts = "predict-pose --quiet --all-starts --starts 3 --split train_pbr --checkpoint";
    ok(&mut tc!(all_starts, models.join("pose"), "--data", &data, "--out", &starts));
    let hyps = util::json(&starts);
    let hyps = hyps.as_array().unwrap();
    let frames = util::json(&preds).as_array().unwrap().len();
    assert_eq!(hyps.len(), 3 * frames, "three starts for each frame");
    assert!(hyps.chunks(3).all(|c| c.iter().all(|h| h["im_id"] == c[0]["im_id"] && h["scene_id"] == c[0]["scene_id"])));
    assert!(hyps.chunks(3).any(|c| c[0]["t"] != c[1]["t"]), "the starts differ");
    let verify_recipe = dir.path().join("verify-test.toml");
    let verify_text = recipe_text
        .replace("seed = 3\n", &format!("seed = 3\ninit = {:?}\n", models.join("tilt").display().to_string()))
        .replace("depth = true", "depth = true\nverify = true")
        .replace("depth = 2.0", "depth = 2.0\nverify = 1.0")
        + VERIFY;
    std::fs::write(&verify_recipe, &verify_text).unwrap();
    ok(&mut util::train_in("tilt", dir.path(), &data, &verify_recipe, ("runs-v", "models/verify"), &[]));
    let v = util::jsonl(&models.join("verify/log.jsonl"));
    assert!(v.iter().all(|l| l["losses"]["verify_bce"].is_number()), "{v:?}");
    for key in ["verify_accuracy", "verify_auc", "verify_right_share", "sign_accuracy"] {
        assert!(v[3]["val"][key].is_number(), "{key}");
    }
    assert_eq!(util::json(&models.join("verify/config.json"))["config"]["verify"], true);
    // Started from the reader: its first losses are near the reader's last, not a fresh
    // network's.
    let (first, last) = (v[0]["losses"]["tilt_l1"].as_f64().unwrap(), a[3]["losses"]["tilt_l1"].as_f64().unwrap());
    let fresh = a[0]["losses"]["tilt_l1"].as_f64().unwrap();
    assert!((first - last).abs() < (fresh - last).abs() + 1e-9, "{first} {last} {fresh}");
    // With the starts among its hypotheses it trains on other samples.
    let starts_recipe = dir.path().join("verify-starts.toml");
    // (The starts' share takes the place of the pose elsewhere's, its fallback, so that
    // only a drawn start changes a sample.)
    let on_starts = format!("elsewhere = 0.0\nstarts = 0.15\nstarts_train = {:?}", starts.display().to_string());
    std::fs::write(&starts_recipe, verify_text.replace("elsewhere = 0.15", &on_starts)).unwrap();
    ok(&mut util::train_in("tilt", dir.path(), &data, &starts_recipe, ("runs-s", "ck-s"), &[]));
    let s = util::jsonl(&dir.path().join("ck-s/log.jsonl"));
    assert!(s.iter().all(|l| l["losses"]["verify_bce"].is_number()), "{s:?}");
    let bce =
        |log: &[serde_json::Value]| log.iter().map(|l| l["losses"]["verify_bce"].as_f64().unwrap()).collect::<Vec<_>>();
    assert_ne!(bce(&s), bce(&v), "the starts change the verifier's samples");
    // --limit: the first images only.
    assert_eq!(predict(&["--limit", "2"], "two.json").as_array().unwrap().len(), 2);
    let beside = predict(&[], "beside.json");
    let named = predict(&["--verify", models.join("verify").to_str().unwrap()], "named-v.json");
    assert_eq!(beside, named);
    assert_eq!(beside.as_array().unwrap().len(), with.len());
    assert_eq!(eval("adds-v.json")["by"]["verify"], models.join("verify").display().to_string());
    let out = dir.path().join("bad-v.json");
    let mut c = tc!("predict-pose --quiet --checkpoint", models.join("pose"));
    c.arg("--data").arg(&data).arg("--out").arg(&out).arg("--verify").arg(models.join("tilt"));
    fails_with(&mut c, "does not verify");
    assert!(!out.exists());

    // A reader folder that is not there, or holds another model, is named; nothing is
    // written.
    let out = dir.path().join("bad.json");
    let bad = |tilt: &Path| {
        let mut c = tc!("predict-pose --quiet --checkpoint", models.join("pose"));
        c.arg("--data").arg(&data).arg("--out").arg(&out).arg("--tilt").arg(tilt);
        c
    };
    fails_with(&mut bad(&dir.path().join("no-such")), "no-such");
    fails_with(&mut bad(&models.join("pose")), "a checkpoint of pose");
    assert!(!out.exists());
}

#[test]
fn bad_tilt_recipes_and_data_are_named() {
    let dir = util::tempdir();
    let recipe = dir.path().join("bad.toml");
    let data = util::made(dir.path(), "tool", "render-tool --quiet --n 10 --size 160x120");
    let cmd = |data: &Path| util::train_in("tilt", dir.path(), data, &recipe, ("runs", "ck"), &[]);
    std::fs::write(&recipe, RECIPE.replace("strip = [32, 16]", "strip = [30, 16]")).unwrap();
    fails_with(&mut cmd(&data), "multiples of 8");
    std::fs::write(&recipe, RECIPE.replace("sign = 1.0", "sign = 1.0\nroll = 2.0")).unwrap();
    fails_with(&mut cmd(&data), "roll");
    let missing = dir.path().join("no-such-poses.json");
    let predicted = format!(
        "\n[predicted]\ntrain = {:?}\nshare = 0.5\nmax_shift_px = 40.0\nmax_angle_deg = 30.0\nmax_depth_log = 0.7\n",
        missing.display().to_string()
    );
    std::fs::write(&recipe, RECIPE.to_string() + &predicted).unwrap();
    fails_with(&mut cmd(&data), "no-such-poses.json");
    std::fs::write(&recipe, RECIPE.to_string() + &predicted.replace("share = 0.5", "share = 1.5")).unwrap();
    fails_with(&mut cmd(&data), "share must be between 0 and 1");
    // A verifier without its samples, samples without a verifier, a share out of range,
    // and a start from a folder that is not a tilt checkpoint.
    let verifier = RECIPE.replace("hidden = 8", "hidden = 8\nverify = true");
    std::fs::write(&recipe, &verifier).unwrap();
    fails_with(&mut cmd(&data), "needs a [verify] section");
    std::fs::write(&recipe, RECIPE.to_string() + VERIFY).unwrap();
    fails_with(&mut cmd(&data), "needs model.verify");
    std::fs::write(&recipe, verifier.clone() + &VERIFY.replace("share = 0.5", "share = 1.5")).unwrap();
    fails_with(&mut cmd(&data), "share must be between 0 and 1");
    std::fs::write(&recipe, verifier.replace("seed = 3\n", "seed = 3\ninit = \"no-such-reader\"\n") + VERIFY).unwrap();
    fails_with(&mut cmd(&data), "no-such-reader");
    std::fs::write(&recipe, verifier.clone() + &VERIFY.replace("predicted = 0.35", "predicted = 0.35\nstarts = 0.2"))
        .unwrap();
    fails_with(&mut cmd(&data), "starts needs starts_train");
    let no_starts = "predicted = 0.35\nstarts = 0.2\nstarts_train = \"no-such-starts.json\"";
    std::fs::write(&recipe, verifier.clone() + &VERIFY.replace("predicted = 0.35", no_starts)).unwrap();
    fails_with(&mut cmd(&data), "no-such-starts.json");
    std::fs::write(&recipe, RECIPE).unwrap();
    fails_with(&mut cmd(dir.path()), "not a BOP split");
    assert!(!dir.path().join("ck").exists());
}
