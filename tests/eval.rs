//! `toolchain eval` and `toolchain add-template` (issue 4) on a small generated set.

use crate::util::{self, fails_with, ok};
use serde_json::Value;

#[test]
fn eval_writes_the_design_keys() {
    let dir = util::tempdir();
    let data = util::made(dir.path(), "d", "gen-soles --quiet --n 30 --seed 3");
    // The classic stages, named (issue 40: the defaults are the learned ones).
    let classic = ["--segmenter", "otsu", "--reconstruct", "closing"];
    for metric in ["segm-iou", "burrs", "path-error"] {
        let json = dir.path().join(format!("{metric}.json"));
        ok(tc!("eval --metric", metric).args(classic).arg("--data").arg(&data).arg("--json").arg(&json));
        let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(v["metric"], metric);
        assert_eq!(v["n"], 9, "3 test scenes, three lighting conditions each");
        let value = v["value"].as_f64().unwrap();
        match metric {
            "segm-iou" => {
                assert!((0.9..=1.0).contains(&value), "{value}");
                for l in ["standard", "brighter", "darker"] {
                    assert!(v["by"][l].as_f64().unwrap() > 0.9);
                }
            }
            "burrs" => {
                for k in ["precision", "recall", "pixel_iou"] {
                    assert!((0.0..=1.0).contains(&v[k].as_f64().unwrap()), "{k}");
                }
                assert_eq!(v["recall"], v["value"]);
                // The planned class over every photo (issue 42): a refused one counts as wrong.
                let refused = v["by"]["refused"].as_array().unwrap().len();
                assert_eq!(refused as u64, v["by"]["failed_images"].as_u64().unwrap());
                let class = v["by"]["class_accuracy"].as_f64().unwrap();
                assert!(class > 0.5 && class <= 1.0 - refused as f64 / 9.0 + 1e-9, "{class}");
            }
            _ => assert!(value > 0.0 && value < 10.0, "{value} mm"),
        }
    }
    // The defaults are the shipped models, found as `plan` finds them; an empty
    // checkpoints folder is an error naming what is missing, not Otsu in their place.
    let learned = dir.path().join("learned.json");
    ok(&mut tc!(
        "eval --metric segm-iou --data",
        &data,
        "--checkpoints",
        util::repo().join("checkpoints"),
        "--json",
        &learned
    ));
    assert!(util::json(&learned)["value"].as_f64().unwrap() > 0.98);
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    fails_with(&mut tc!("eval --metric segm-iou --data", &data, "--checkpoints", &empty), "empty/seg/config.json");
    fails_with(
        &mut tc!("eval --metric segm-iou --segmenter otsu --data", &data, "--checkpoints", &empty),
        "empty/pix2pix",
    );
    // The simple threshold breaks under the modified light, as in Table II.
    let json = dir.path().join("simple.json");
    ok(&mut tc!("eval --metric segm-iou --segmenter simple --reconstruct closing --data", &data, "--json", &json));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["by"]["brighter"].as_f64().unwrap() < 0.5);
    // The shadow band's trim and the colour band's can each be left out; a wrong word is
    // refused.
    let keep = dir.path().join("keep.json");
    for (flag, refused) in [
        ("--shadow-band", "invalid value 'maybe' for '--shadow-band"),
        ("--colour-band", "invalid value 'maybe' for '--colour-band"),
    ] {
        ok(tc!("eval --metric segm-iou", flag, "keep").args(classic).arg("--data").arg(&data).arg("--json").arg(&keep));
        let v: Value = serde_json::from_str(&std::fs::read_to_string(&keep).unwrap()).unwrap();
        assert!((0.9..=1.0).contains(&v["value"].as_f64().unwrap()));
        // Refused by the command line's parser (the flag is `plan`'s, shared).
        let o = util::run(&mut tc!("eval --metric segm-iou", flag, "maybe --data", &data));
        assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains(refused));
    }
    fails_with(&mut tc!("eval --metric segm-apx --data", &data), "--metric must be");
    // segm-ap needs a segmentation checkpoint, and says which folder it looked in.
    fails_with(
        &mut tc!("eval --metric segm-ap --checkpoint no-such-dir --data", &data),
        "loading the segmentation checkpoint no-such-dir",
    );
    fails_with(tc!("eval --metric burrs --lighting dim").args(classic).arg("--data").arg(&data), "--lighting");
    fails_with(tc!("eval --metric burrs").args(classic).arg("--data").arg(dir.path().join("none")), "templates");
}

#[test]
fn add_template_checks_the_photo() {
    let dir = util::tempdir();
    let data = util::made(dir.path(), "d", "gen-soles --quiet --n 3");
    let tdir = dir.path().join("templates");
    ok(&mut tc!("add-template --class clog --templates", &tdir, "--image", data.join("templates/child.png")));
    assert!(tdir.join("clog.png").is_file());
    fails_with(
        &mut tc!("add-template --class clog --templates", &tdir, "--image", data.join("templates/women.png")),
        "already exists",
    );
    let blank = dir.path().join("blank.png");
    formats::image::write_png(&blank, 64, 48, formats::image::Channels::Grey, &[250u8; 64 * 48]).unwrap();
    fails_with(&mut tc!("add-template --class x --templates", &tdir, "--image", &blank), "no sole found");
    fails_with(&mut tc!("add-template --class a/b --templates", &tdir, "--image", &blank), "--class");
    assert!(!tdir.join("x.png").exists());
    // Issue 40: what the README asks of the photo is checked, each refusal with its
    // reason: a white background, the long axis along x, the toe to the right.
    let wood = data.join("images/test/000007.png");
    fails_with(
        &mut tc!("add-template --class wood --templates", &tdir, "--image", &wood),
        "the background is not white",
    );
    let t = formats::image::read_png(&data.join("templates/child.png")).unwrap();
    let (w, h) = (t.width as usize, t.height as usize);
    let rgb = t.into_rgb();
    let at = |x: usize, y: usize| &rgb[3 * (y * w + x)..3 * (y * w + x) + 3];
    let turned: Vec<u8> = (0..w).flat_map(|y| (0..h).flat_map(move |x| at(y, h - 1 - x).to_vec())).collect();
    let flipped: Vec<u8> = (0..h).flat_map(|y| (0..w).flat_map(move |x| at(w - 1 - x, y).to_vec())).collect();
    for (name, (pw, ph), pixels, needle) in
        [("turned", (h, w), turned, "long axis leans"), ("flipped", (w, h), flipped, "the toe is to the left")]
    {
        let p = dir.path().join(format!("{name}.png"));
        formats::image::write_png(&p, pw as u32, ph as u32, formats::image::Channels::Rgb, &pixels).unwrap();
        fails_with(&mut tc!("add-template --class", name, "--templates", &tdir, "--image", &p), needle);
        assert!(!tdir.join(format!("{name}.png")).exists());
    }
}
