//! `toolchain train edge` on a tiny generated set and a tiny network, its inputs the
//! committed segmentation checkpoint's outlines: the loss falls, a resumed run repeats
//! the uninterrupted one, the checkpoint refines masks in `eval` (`tests/plan.rs` plans with the committed one), and bad
//! recipes and checkpoints are refused by name.

use crate::util::{self, fails_with, ok, toolchain};
use serde_json::Value;
use std::path::Path;

fn recipe(segmenter: &Path) -> String {
    format!(
        r#"seed = 4

[data]
dir = "unused: --data overrides it"

[input]
segmenter = "{}"

[model]
width = 4
dilations = [1, 2]
band_px = 6.0
input_logit = 3.0

[optim]
lr = 1e-2
warmup_steps = 2
decay = "cosine"

[schedule]
steps = 12
batch = 4
checkpoint_every = 4
log_every = 4
val_images = 2

[patches]
size = 32
per_image = 2
error_share = 0.5
error_power = 1.5

[augment]
brightness = 0.3
contrast = 0.2
colour = 0.05
gamma = 0.2
blur = 0.2
noise = 0.01
flip = true
"#,
        segmenter.display()
    )
}

fn losses(lines: &[Value]) -> Vec<f64> {
    lines.iter().map(|l| l["losses"]["total"].as_f64().unwrap()).collect()
}

#[test]
fn edge_training_lowers_the_loss_resumes_exactly_and_refines_in_eval() {
    let dir = util::tempdir();
    let data = dir.path().join("d");
    ok(toolchain().args(["gen-soles", "--quiet", "--n", "10", "--seed", "3", "--out"]).arg(&data));
    let seg = util::repo().join("checkpoints/seg");
    let recipe_path = dir.path().join("edge-test.toml");
    std::fs::write(&recipe_path, recipe(&seg)).unwrap();
    let train = |runs: &str, out: &str, extra: &[&str]| {
        let (runs, out) = (dir.path().join(runs), dir.path().join(out));
        ok(&mut util::train_command("edge", &data, &recipe_path, (&runs, &out), extra));
    };
    train("runs-a", "ck/edge", &[]);
    train("runs-b", "ck-b", &["--stop-after", "6"]);
    assert!(!dir.path().join("ck-b").exists(), "no inference checkpoint before the schedule ends");
    train("runs-b", "ck-b", &["--resume"]);
    let a = util::jsonl(&dir.path().join("ck/edge/log.jsonl"));
    let b = util::jsonl(&dir.path().join("ck-b/log.jsonl"));
    assert_eq!(b.iter().map(|l| l["step"].as_u64().unwrap()).collect::<Vec<_>>(), vec![4, 8, 12]);
    let (la, lb) = (losses(&a), losses(&b));
    for (x, y) in la.iter().zip(&lb) {
        assert!((x - y).abs() <= 1e-4 * x.abs().max(1.0), "resumed {lb:?} vs uninterrupted {la:?}");
    }
    assert!(la[2] < la[0], "the loss falls: {la:?}");
    let val = &a[2]["val"];
    for k in ["iou", "iou_input", "under_975", "under_975_input"] {
        assert!(val[k].is_number(), "{k} in {val}");
    }
    for f in ["model.bpk", "config.json", "recipe.toml", "log.jsonl", "loss.png"] {
        assert!(dir.path().join("ck/edge").join(f).is_file(), "{f}");
    }
    // The input masks a run made are kept for --resume.
    assert!(dir.path().join("runs-b/edge/input-train.json").is_file());

    // eval uses it from --checkpoints (here beside a copy of the segmentation
    // checkpoint) with --edges learned.
    let ck = dir.path().join("ck");
    std::fs::create_dir_all(ck.join("seg")).unwrap();
    for f in ["config.json", "model.bpk"] {
        std::fs::copy(seg.join(f), ck.join("seg").join(f)).unwrap();
    }
    let json = dir.path().join("iou.json");
    ok(toolchain()
        .args(["eval", "--metric", "segm-iou", "--segmenter", "model", "--edges", "learned", "--data"])
        .arg(&data)
        .arg("--checkpoints")
        .arg(&ck)
        .arg("--json")
        .arg(&json));
    let v = util::json(&json);
    assert!((0.5..=1.0).contains(&v["value"].as_f64().unwrap()), "{v}");
    // Another model's checkpoint in edge/ is named as such.
    std::fs::write(ck.join("edge/config.json"), r#"{"model": "seg", "version": 1, "config": {}}"#).unwrap();
    let mut e = toolchain();
    e.args(["eval", "--metric", "segm-iou", "--segmenter", "model", "--edges", "learned", "--data"])
        .arg(&data)
        .arg("--checkpoints")
        .arg(&ck);
    fails_with(&mut e, "a checkpoint of seg version 1, not of edge");
    // A recipe with a bad size is refused by name, and nothing is written.
    std::fs::write(&recipe_path, recipe(&seg).replace("width = 4", "width = 0")).unwrap();
    let (runs, out) = (dir.path().join("runs-c"), dir.path().join("ck-c"));
    let err = fails_with(&mut util::train_command("edge", &data, &recipe_path, (&runs, &out), &[]), "edge-test.toml");
    assert!(err.contains("width must be 1 to 64, not 0"), "{err}");
    assert!(!out.exists());
    // So is a segmenter that is not there.
    std::fs::write(&recipe_path, recipe(&dir.path().join("nowhere"))).unwrap();
    fails_with(&mut util::train_command("edge", &data, &recipe_path, (&runs, &out), &[]), "nowhere");
}
