//! `toolchain train pix2pix`, `import pix2pix`, `export safetensors` and `eval --metric
//! recon-ap` (issue 6) on tiny generated data and a tiny network: the L1 loss falls, a
//! resumed run repeats the uninterrupted one (dropout included), the checkpoint and an
//! imported reference generator evaluate; bad input is named. (`plan` with a pix2pix
//! checkpoint: tests/plan.rs.)

use crate::util::{self, fails_with, ok};
use serde_json::Value;
use std::path::Path;

const RECIPE: &str = r#"seed = 3

[data]
dir = "unused: --data overrides it"

[generator]
ngf = 2
depth = 6
size = 64
dropout = true

[discriminator]
ndf = 4
n_layers = 3

[loss]
gan = "lsgan"
lambda_l1 = 100.0

[optim]
lr = 2e-3
beta1 = 0.5
decay = "linear"

[schedule]
steps = 12
batch = 2
checkpoint_every = 4
log_every = 4
val_images = 2

[augment]
load_size = 68
flip = true
"#;

#[test]
fn training_lowers_l1_resumes_exactly_and_the_checkpoint_reconstructs() {
    let dir = util::tempdir();
    let pairs = util::made(dir.path(), "pairs", "gen-occlusions --quiet --n-masks 2 --n-gt 2 --per-gt 4 --size 64");
    let recipe = util::written(dir.path(), "p2p-test.toml", RECIPE);
    let train = |runs: &str, out: &str, extra: &[&str]| {
        ok(tc!(
            "train pix2pix --quiet --data",
            &pairs,
            "--recipe",
            &recipe,
            "--runs",
            dir.path().join(runs),
            "--out",
            dir.path().join(out)
        )
        .args(extra));
    };
    train("runs-a", "ck-a", &[]);
    train("runs-b", "ck-b", &["--stop-after", "6"]);
    assert!(!dir.path().join("ck-b").exists(), "no inference checkpoint before the schedule ends");
    for f in ["model.bpk", "optim.bpk", "disc.bpk", "disc-optim.bpk"] {
        assert!(dir.path().join("runs-b/pix2pix/step-0000006").join(f).is_file(), "{f}");
    }
    train("runs-b", "ck-b", &["--resume"]);
    let (a, b) = (util::jsonl(&dir.path().join("ck-a/log.jsonl")), util::jsonl(&dir.path().join("ck-b/log.jsonl")));
    assert_eq!(a.len(), 3);
    util::assert_resumed_alike(&a, &b, &["total", "g_l1", "d_real", "d_fake"]);
    let l1 = util::losses(&a, "g_l1");
    assert!(l1[2] < l1[0], "L1 falls: {l1:?}");
    assert!(a[2]["val"]["hidden_recall"].is_number());
    util::assert_checkpoint(&dir.path().join("ck-a"), "pix2pix");

    // The checkpoint reconstructs in eval; the baselines score beside it.
    let data = util::made(dir.path(), "soles", "gen-soles --quiet --n 30 --seed 4");
    let mut values = Vec::new();
    for rec in ["pix2pix", "closing", "none"] {
        let json = dir.path().join(format!("recon-{rec}.json"));
        ok(&mut tc!(
            "eval --metric recon-ap --segmenter truth --reconstruct",
            rec,
            "--data",
            &data,
            "--checkpoint",
            dir.path().join("ck-a"),
            "--json",
            &json
        ));
        let v = util::json(&json);
        assert_eq!(v["metric"], "recon-ap");
        for k in ["whole_mask_ap90", "occluded_iou_mean", "whole_iou_mean", "hidden_recall", "boundary_px"] {
            assert!(v["by"][k].is_number(), "{rec}: {k}");
        }
        values.push(v["by"]["hidden_recall"].as_f64().unwrap());
    }
    // The true visible mask, not reconstructed, restores none of what the clamps hide;
    // the closing restores some.
    assert_eq!(values[2], 0.0);
    assert!(values[1] > 0.3, "closing: {values:?}");
    let mut bad = tc!("eval --metric recon-ap --segmenter truth --data", &data, "--checkpoint", &data);
    fails_with(&mut bad, "config.json");
}

#[test]
fn a_reference_generator_imports_exports_and_is_refused_when_it_is_none() {
    let dir = util::tempdir();
    let fixture = util::repo().join("tests/fixtures/pix2pix");
    let out = dir.path().join("imported");
    ok(&mut tc!("import pix2pix --pth", fixture.join("netG.pth"), "--out", &out));
    let cfg = util::json(&out.join("config.json"));
    assert_eq!(cfg["model"], "pix2pix");
    assert_eq!((cfg["config"]["ngf"].as_u64(), cfg["config"]["depth"].as_u64()), (Some(2), Some(6)));
    assert_eq!(cfg["config"]["size"], 64);
    assert!(out.join("model.bpk").is_file() && out.join("source.json").is_file());
    // Not replaced silently.
    let mut again = tc!("import pix2pix --pth", fixture.join("netG.pth"), "--out", &out);
    fails_with(&mut again, "--overwrite");
    // Exported for other frameworks: a safetensors file with the generator's tensors.
    let st = dir.path().join("g.safetensors");
    ok(&mut tc!("export safetensors --checkpoint", &out, "--out", &st));
    let bytes = std::fs::read(&st).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    assert_eq!(header["levels.0.down.weight"]["shape"], serde_json::json!([2, 1, 4, 4]));
    assert!(header["levels.1.down_norm.running_var"].is_object(), "{header}");
    // A file that is no state_dict, and a missing one, are named.
    let junk = util::written(dir.path(), "junk.pth", b"not a pickle");
    let mut e = tc!("import pix2pix --pth", &junk, "--out", dir.path().join("x"));
    fails_with(&mut e, "junk.pth");
    let mut e = tc!("import pix2pix --pth", dir.path().join("missing.pth"), "--out", dir.path().join("x"));
    fails_with(&mut e, "missing.pth");
    assert!(!dir.path().join("x").exists(), "nothing written for bad input");
}

#[test]
fn bad_pix2pix_recipes_and_data_are_named() {
    let dir = util::tempdir();
    let recipe = dir.path().join("bad.toml");
    let cmd = |data: &Path| util::train_in("pix2pix", dir.path(), data, &recipe, ("runs", "ck"), &[]);
    std::fs::write(&recipe, RECIPE.replace("size = 64", "size = 60")).unwrap();
    fails_with(&mut cmd(dir.path()), "multiple of 2^depth");
    std::fs::write(&recipe, RECIPE.replace("gan = \"lsgan\"", "gan = \"wgan\"")).unwrap();
    fails_with(&mut cmd(dir.path()), "gan");
    std::fs::write(&recipe, RECIPE).unwrap();
    fails_with(&mut cmd(dir.path()), "not a pix2pix aligned folder");
    assert!(!dir.path().join("ck").exists());
}
