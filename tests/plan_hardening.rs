//! Issue 40: what a new user hit with `plan`. Each test names the item it guards; each
//! failed on the main the issue was filed against.

use super::{fails_with, plan, run_ok};
use formats::image::{Channels, write_png};
use formats::plan::PlanFile;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn sample() -> PathBuf {
    root().join("datasets/samples/sole/scene.png")
}

/// The sample scene shifted by `(dx, dy)` pixels, the uncovered part filled with its
/// corner's colour.
fn shifted(dir: &Path, name: &str, (dx, dy): (i64, i64)) -> PathBuf {
    let img = formats::image::read_png(&sample()).unwrap();
    let (w, h) = (i64::from(img.width), i64::from(img.height));
    let rgb = img.into_rgb();
    let fill = [rgb[0], rgb[1], rgb[2]];
    let mut out = vec![0u8; rgb.len()];
    for y in 0..h {
        for x in 0..w {
            let (sx, sy) = (x - dx, y - dy);
            let px = if (0..w).contains(&sx) && (0..h).contains(&sy) {
                let k = ((sy * w + sx) * 3) as usize;
                [rgb[k], rgb[k + 1], rgb[k + 2]]
            } else {
                fill
            };
            out[((y * w + x) * 3) as usize..((y * w + x) * 3 + 3) as usize].copy_from_slice(&px);
        }
    }
    let p = dir.join(name);
    write_png(&p, w as u32, h as u32, Channels::Rgb, &out).unwrap();
    p
}

/// Item 1: the network's mask stops two pixels short of a top or left edge the sole
/// crosses; such a sole is refused as Otsu refuses it, on every edge.
#[test]
fn a_sole_cut_by_any_edge_is_refused_by_the_network_path() {
    let dir = tempfile::tempdir().unwrap();
    for (name, shift) in [("up", (0, -100)), ("left", (0 - 150, 0)), ("down", (0, 120)), ("right", (200, 0))] {
        let p = shifted(dir.path(), &format!("{name}.png"), shift);
        for seg in ["model", "otsu"] {
            fails_with(plan().args(["--segmenter", seg, "--image"]).arg(&p), "the sole touches the image border");
        }
    }
}

/// Item 2: a blank photo says it is blank, not "2 separate soles".
#[test]
fn a_blank_photo_says_so() {
    let dir = tempfile::tempdir().unwrap();
    for (name, level) in [("black.png", 0u8), ("white.png", 255)] {
        let p = dir.path().join(name);
        write_png(&p, 640, 480, Channels::Rgb, &vec![level; 640 * 480 * 3]).unwrap();
        fails_with(plan().arg("--image").arg(&p), "the photo is blank");
    }
}

/// Item 3: one rule for the checkpoints folder (the flag, `SOLE_CHECKPOINTS`, then
/// `checkpoints/` in the working directory, beside the binary, in the source tree), and
/// a model a default stage needs is an error naming the path, never Otsu in its place.
#[test]
fn the_checkpoints_folder_is_found_one_way_and_a_missing_model_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let demo = || {
        let mut c = plan();
        c.args(["--demo", "--quiet"]).current_dir(dir.path()).env_remove("SOLE_CHECKPOINTS");
        c
    };
    fails_with(demo().args(["--checkpoints", "no-such-folder"]), "--checkpoints: no-such-folder: no such folder");
    fails_with(demo().env("SOLE_CHECKPOINTS", "nowhere"), "SOLE_CHECKPOINTS: nowhere: no such folder");
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    fails_with(demo().arg("--checkpoints").arg(&empty), "empty/seg/config.json");
    fails_with(demo().env("SOLE_CHECKPOINTS", &empty), "empty/seg/config.json");
    // A seg/ without its weights.
    let no_weights = dir.path().join("no-weights");
    std::fs::create_dir_all(no_weights.join("seg")).unwrap();
    std::fs::copy(root().join("checkpoints/seg/config.json"), no_weights.join("seg/config.json")).unwrap();
    fails_with(demo().arg("--checkpoints").arg(&no_weights), "model.bpk");
    // Pix2Pix and the learned orientation are defaults too.
    fails_with(demo().arg("--checkpoints").arg(&empty).args(["--segmenter", "otsu"]), "empty/pix2pix");
    fails_with(
        demo().arg("--checkpoints").arg(&empty).args(["--segmenter", "otsu", "--reconstruct", "closing"]),
        "orientation.json",
    );
    // Every stage named classic: no model is needed.
    let classic = ["--segmenter", "otsu", "--reconstruct", "closing", "--orientation", "fixed"];
    run_ok(demo().arg("--checkpoints").arg(&empty).args(classic));
    // The shipped folder through the variable plans the sample as the README says.
    run_ok(demo().env("SOLE_CHECKPOINTS", root().join("checkpoints")));
    let p: PlanFile = formats::io::read_json(&dir.path().join("plan.json")).unwrap();
    assert_eq!(p.burrs.len(), 3, "the learned pipeline's plan of the sample (Otsu and the closing find 4)");
    // Beside the binary comes before the source tree: a copy of `plan` with its own
    // checkpoints/ (an identity R') plans with that R'.
    let bin = dir.path().join("bin");
    std::fs::create_dir_all(bin.join("checkpoints")).unwrap();
    std::fs::copy(env!("CARGO_BIN_EXE_plan"), bin.join("plan")).unwrap();
    std::fs::write(bin.join("checkpoints/orientation.json"), r#"{"R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}"#).unwrap();
    let beside = |args: &[&str]| -> PlanFile {
        let mut c = Command::new(bin.join("plan"));
        c.args(["--demo", "--quiet", "--segmenter", "otsu", "--reconstruct", "closing"]).args(args);
        run_ok(c.current_dir(dir.path()).env_remove("SOLE_CHECKPOINTS"));
        formats::io::read_json(&dir.path().join("plan.json")).unwrap()
    };
    let (own, fixed) = (beside(&[]), beside(&["--orientation", "fixed"]));
    let (a, b) = (own.burrs[0].waypoints[0].q_wxyz, fixed.burrs[0].waypoints[0].q_wxyz);
    let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    assert!(dot.abs() < 1e-6, "identity R' and the fixed half turn are half a turn apart: {a:?} {b:?}");
}

/// Item 4: weights of random bytes or NaNs are refused at load, by checksum and by
/// finiteness; `toolchain seal` is what vouches for weights.
#[test]
fn random_or_non_finite_weights_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ck");
    std::fs::create_dir_all(ck.join("seg")).unwrap();
    for f in ["config.json", "model.bpk"] {
        std::fs::copy(root().join("checkpoints/seg").join(f), ck.join("seg").join(f)).unwrap();
    }
    let weights = ck.join("seg/model.bpk");
    let mut bytes = std::fs::read(&weights).unwrap();
    // A pseudo-random byte in every 97: the file still parses as burnpack where the
    // header is spared, so only the checksum can tell.
    let mut x = 0x9E37_79B9u32;
    for b in bytes.iter_mut().skip(4096).step_by(97) {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        *b = x as u8;
    }
    std::fs::write(&weights, &bytes).unwrap();
    let args = ["--reconstruct", "closing", "--orientation", "fixed", "--image"];
    fails_with(plan().arg("--checkpoints").arg(&ck).args(args).arg(sample()), "sha256");
    // A manifest without a checksum is refused too.
    let cfg = ck.join("seg/config.json");
    let mut meta: serde_json::Value = formats::io::read_json(&cfg).unwrap();
    meta.as_object_mut().unwrap().remove("sha256");
    std::fs::write(&cfg, meta.to_string()).unwrap();
    fails_with(plan().arg("--checkpoints").arg(&ck).args(args).arg(sample()), "no sha256 of model.bpk");
    // NaN weights, sealed as they are: refused as non-finite.
    let p2p = ck.join("pix2pix");
    super::save_pix2pix(
        &p2p,
        super::tiny_config(),
        models::checkpoint::nan_weights(super::tiny_config().init(&burn::tensor::Device::flex())),
    );
    fails_with(
        plan()
            .arg("--checkpoints")
            .arg(&ck)
            .args(["--segmenter", "otsu", "--orientation", "fixed", "--image"])
            .arg(sample()),
        "non-finite",
    );
}

/// Item 5: `--out` follows a symlink and writes a FIFO or device straight through; a full
/// disk is an error on `--out` and on standard output; a reader that closes early is not.
#[cfg(unix)]
#[test]
fn out_never_replaces_a_link_a_fifo_or_a_device() {
    use std::os::unix::fs::FileTypeExt;
    let dir = tempfile::tempdir().unwrap();
    let classic = ["--segmenter", "otsu", "--reconstruct", "closing", "--orientation", "fixed", "--quiet", "--image"];
    let target = dir.path().join("target.json");
    let link = dir.path().join("link.json");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    run_ok(plan().args(classic).arg(sample()).arg("--out").arg(&link));
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link stays a link");
    let _: PlanFile = formats::io::read_json(&target).unwrap();
    // A FIFO: the plan goes through it to its reader.
    let fifo = dir.path().join("plan.fifo");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    run_ok(plan().args(classic).arg(sample()).arg("--out").arg(&fifo));
    let text = reader.join().unwrap();
    let _: PlanFile = serde_json::from_str(&text).unwrap();
    assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
    if Path::new("/dev/full").exists() {
        fails_with(plan().args(classic).arg(sample()).args(["--out", "/dev/full"]), "/dev/full");
        assert!(std::fs::metadata("/dev/full").unwrap().file_type().is_char_device());
        let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
        fails_with(plan().args(classic).arg(sample()).stdout(Stdio::from(full)), "writing the plan to standard output");
    }
    // /dev/stdout, a link the kernel resolves to the pipe: written through it.
    let piped = run_ok(plan().args(classic).arg(sample()).args(["--out", "/dev/stdout"]));
    let _: PlanFile = serde_json::from_str(&piped).unwrap();
    // A reader that is gone before the plan is written: not an error.
    let mut child = plan().args(classic).arg(sample()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// Item 6: finite but absurd cameras and poses are refused; a flange-pose file takes no
/// unknown key.
#[test]
fn absurd_cameras_and_poses_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let camera: serde_json::Value = formats::io::read_json(&root().join("datasets/samples/sole/camera.json")).unwrap();
    let classic = ["--segmenter", "otsu", "--reconstruct", "closing", "--orientation", "fixed", "--image"];
    let with_camera = |name: &str, edit: &dyn Fn(&mut serde_json::Value), needle: &str| {
        let mut c = camera.clone();
        edit(&mut c);
        let p = dir.path().join(name);
        std::fs::write(&p, c.to_string()).unwrap();
        fails_with(plan().args(classic).arg(sample()).arg("--camera").arg(&p), needle);
    };
    with_camera("far.json", &|c| c["T_base_cam"][0][3] = 1e308.into(), "translation");
    with_camera("focal.json", &|c| c["K"][0][0] = 1e-300.into(), "focal lengths must lie");
    // A flange camera: the flange's pose 1e308 mm away, or with a key the format lacks.
    let mut flange_cam = camera.clone();
    flange_cam["T_flange_cam"] = flange_cam["T_base_cam"].clone();
    flange_cam.as_object_mut().unwrap().remove("T_base_cam");
    let cam = dir.path().join("flange-cam.json");
    std::fs::write(&cam, flange_cam.to_string()).unwrap();
    let id = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let mut far = id;
    far[0][3] = 1e308;
    for (name, pose, needle) in [
        ("far-pose.json", serde_json::json!({ "T": far }), "translation"),
        ("typo-pose.json", serde_json::json!({ "T": id, "frame": "base" }), "unknown field"),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, pose.to_string()).unwrap();
        fails_with(plan().args(classic).arg(sample()).arg("--camera").arg(&cam).arg("--flange-pose").arg(&p), needle);
    }
}

/// The CRC-32 of PNG chunks (ISO 3309).
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// Item 7: a small PNG that claims 12000 x 12000 is refused from its header, before any
/// decoding (the decoder would otherwise take 144 MB and then fail on the data), and a
/// dangling link in `--images` gets its row in the summary.
#[test]
fn a_huge_claimed_size_is_refused_from_the_header_and_a_dangling_link_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let mut png = formats::image::encode_png(64, 48, Channels::Grey, &[128u8; 64 * 48]);
    // IHDR: length (4), type (4), width, height (4 each) at byte 16.
    png[16..20].copy_from_slice(&12000u32.to_be_bytes());
    png[20..24].copy_from_slice(&12000u32.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    let huge = dir.path().join("huge.png");
    std::fs::write(&huge, &png).unwrap();
    fails_with(plan().arg("--image").arg(&huge), "huge.png is 12000x12000 but the camera is 640x480");
    // A batch folder with a good photo and a dangling link.
    let photos = dir.path().join("photos");
    std::fs::create_dir(&photos).unwrap();
    std::fs::copy(sample(), photos.join("a.png")).unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(dir.path().join("gone.png"), photos.join("b.png")).unwrap();
    let out = dir.path().join("out");
    let o = plan()
        .args(["--segmenter", "otsu", "--reconstruct", "closing", "--orientation", "fixed", "--quiet", "--images"])
        .arg(&photos)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    assert_eq!(summary.lines().count(), 3, "{summary}");
    let row = summary.lines().find(|l| l.contains("b.png")).expect("the dangling link's row");
    assert!(row.contains(",error,") && row.contains("No such file"), "{row}");
}

/// Item 8: `-h` fits a screen and shows the three ways in; with no argument the error
/// names all three; `--quiet` prints nothing on success. Item 12: an OS error's text
/// comes once.
#[test]
fn help_fits_a_screen_and_quiet_is_quiet() {
    let h = run_ok(plan().arg("-h"));
    assert!(h.lines().count() <= 60, "{} lines:\n{h}", h.lines().count());
    for heading in ["Input:", "Models:", "Stages:", "Output:"] {
        assert!(h.contains(heading), "{heading} in\n{h}");
    }
    let usage = h.lines().find(|l| l.starts_with("Usage:")).unwrap();
    for way in ["--image", "--images", "--demo"] {
        assert!(usage.contains(way), "{usage}");
    }
    let o = plan().output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && ["--image", "--images", "--demo"].iter().all(|w| err.contains(w)), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let o = plan().args(["--demo", "--quiet"]).current_dir(dir.path()).output().unwrap();
    assert!(o.status.success() && o.stderr.is_empty(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = plan().args(["--demo", "--camera", "missing.json"]).current_dir(dir.path()).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
}
