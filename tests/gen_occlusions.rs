//! `toolchain gen-occlusions` (issue 3): every pixel of every pair obeys the rule, the
//! discs sit on B's contour with radii in range, the split is exact, and the output is
//! deterministic, shardable and refuses bad masks by name.

use crate::util::{self, fails_with, files, ok};
use formats::image::{Channels, read_png, write_png};
use geom::{Mask, contour};
use std::collections::HashSet;
use std::path::Path;
use synth::occlusions::{OcclusionManifest, PairRecord};

const SMALL: [&str; 8] = ["--n-masks", "3", "--n-gt", "2", "--per-gt", "5", "--size", "128"];

fn records(dir: &Path) -> Vec<PairRecord> {
    std::fs::read_to_string(dir.join("pairs.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Checks every pair of a finished dataset against the rule; returns the pair count.
fn check_pairs(dir: &Path, s: usize, radius: [f64; 2], discs: [usize; 2]) -> usize {
    let recs = records(dir);
    let manifest: OcclusionManifest = formats::io::read_json(&dir.join("manifest.json")).unwrap();
    assert!(manifest.complete);
    assert_eq!(recs.len(), manifest.total);
    let n_val = recs.iter().filter(|r| r.file.starts_with("val/")).count();
    assert_eq!(n_val, (0.2 * recs.len() as f64).round() as usize);
    assert_eq!((manifest.train, manifest.val), (recs.len() - n_val, n_val));
    // No PNG but the pairs.
    let listed: HashSet<String> = recs.iter().map(|r| r.file.clone()).collect();
    let pngs: Vec<String> =
        files(dir).into_iter().map(|p| p.to_string_lossy().into_owned()).filter(|p| p.ends_with(".png")).collect();
    assert_eq!(pngs.len(), listed.len());
    assert!(pngs.iter().all(|p| listed.contains(p)));
    for (k, r) in recs.iter().enumerate() {
        assert!(r.file.ends_with(&format!("{k:06}.png")));
        let img = read_png(&dir.join(&r.file)).unwrap();
        assert_eq!((img.width as usize, img.height as usize, img.channels), (2 * s, s, Channels::Grey));
        let (a, b): (Vec<u8>, Vec<u8>) = (
            img.data.chunks_exact(2 * s).flat_map(|row| row[..s].to_vec()).collect(),
            img.data.chunks_exact(2 * s).flat_map(|row| row[s..].to_vec()).collect(),
        );
        assert!(b.iter().all(|&v| v == 0 || v == 255), "{}: B is not binary", r.file);
        let truth = Mask::from_raw(s as u32, s as u32, b.iter().map(|&v| u8::from(v == 0)).collect()).unwrap();
        let [x0, y0, x1, y1] = truth.bounds().expect("a sole in B");
        assert!(
            x0 > 0 && y0 > 0 && (x1 as usize) < s - 1 && (y1 as usize) < s - 1,
            "{}: sole leaves the frame",
            r.file
        );
        let contour: HashSet<(i64, i64)> =
            contour::outer_contours(&truth).into_iter().flatten().map(|p| (p.x as i64, p.y as i64)).collect();
        assert!((discs[0]..=discs[1]).contains(&r.discs.len()));
        for &(cx, cy, rad) in &r.discs {
            assert!(contour.contains(&(cx, cy)), "{}: disc centre ({cx}, {cy}) is not on B's contour", r.file);
            let k256 = s as f64 / 256.0;
            assert!(rad >= radius[0] * k256 - 1e-3 && rad <= radius[1] * k256 + 1e-3, "radius {rad}");
        }
        for y in 0..s {
            for x in 0..s {
                let covered = r.discs.iter().any(|&(cx, cy, rad)| {
                    let (dx, dy) = (x as f64 - cx as f64, y as f64 - cy as f64);
                    dx * dx + dy * dy <= rad * rad
                });
                let want = if covered { 255 } else { b[y * s + x] };
                assert_eq!(a[y * s + x], want, "{}: A at ({x}, {y})", r.file);
            }
        }
    }
    recs.len()
}

#[test]
fn pairs_obey_the_rule_and_are_deterministic() {
    let dir = util::tempdir();
    let (one, two, sh) = (dir.path().join("one"), dir.path().join("two"), dir.path().join("sh"));
    for out in [&one, &two] {
        ok(tc!("gen-occlusions --quiet --seed 4").args(SMALL).arg("--out").arg(out));
    }
    assert_eq!(check_pairs(&one, 128, [10.0, 30.0], [1, 4]), 30);
    // PIL reads them as the reference pix2pix's aligned dataset does.
    let py = util::run(
        std::process::Command::new(util::python()).arg(util::repo().join("scripts/check_pairs.py")).arg(&one),
    );
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    for s in ["0/2", "1/2"] {
        ok(tc!("gen-occlusions --quiet --seed 4 --shard", s).args(SMALL).arg("--out").arg(&sh));
    }
    assert!(!sh.join("pairs.jsonl").exists());
    ok(&mut tc!("merge-shards", &sh));
    let a = files(&one);
    for other in [&two, &sh] {
        let b: Vec<_> = files(other).into_iter().filter(|p| !p.to_string_lossy().contains("-of-")).collect();
        assert_eq!(a, b);
        for f in &a {
            assert!(std::fs::read(one.join(f)).unwrap() == std::fs::read(other.join(f)).unwrap(), "{}", f.display());
        }
    }
    // A re-run into the complete dataset is a no-op that says so.
    let out = ok(tc!("gen-occlusions --seed 4").args(SMALL).arg("--out").arg(&one));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nothing to do"));
    fails_with(tc!("gen-occlusions --seed 5").args(SMALL).arg("--out").arg(&one), "different dataset");
    // Other settings are honoured: disc counts, radii scaled with the size.
    let custom = dir.path().join("custom");
    ok(&mut tc!(
        "gen-occlusions --quiet --n-masks 2 --n-gt 1 --per-gt 4 --size 64 --radius 8..12 --discs 2..3 --out",
        &custom
    ));
    assert_eq!(check_pairs(&custom, 64, [8.0, 12.0], [2, 3]), 8);
}

#[test]
fn masks_from_files_are_checked_and_used() {
    let dir = util::tempdir();
    let soles = util::made(dir.path(), "soles", "gen-soles --quiet --n 3");
    let masks = soles.join("masks/test"); // three files, one a lighting condition
    let out = dir.path().join("occ");
    ok(&mut tc!("gen-occlusions --quiet --n-gt 2 --per-gt 3 --size 96 --masks", &masks, "--out", &out));
    // One base mask per file, --n-masks ignored.
    let recs = records(&out);
    assert_eq!(recs.len(), 3 * 2 * 3);
    assert_eq!(recs.iter().map(|r| r.base_mask).max(), Some(2));
    check_pairs(&out, 96, [10.0, 30.0], [1, 4]);

    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    std::fs::copy(masks.join("000007_full.png"), bad.join("a.png")).unwrap();
    let mut grey = vec![0u8; 40 * 30];
    grey[15 * 40 + 20] = 128;
    write_png(&bad.join("b.png"), 40, 30, Channels::Grey, &grey).unwrap();
    let run = |d: &Path| {
        let c = tc!("gen-occlusions --masks", d, "--out", dir.path().join("never"));
        c
    };
    fails_with(&mut run(&bad), "b.png: not a binary mask");
    write_png(&bad.join("b.png"), 40, 30, Channels::Grey, &[0u8; 40 * 30]).unwrap();
    fails_with(&mut run(&bad), "b.png: the mask is empty");
    let mut edge = vec![0u8; 40 * 30];
    edge[10 * 40] = 255;
    write_png(&bad.join("b.png"), 40, 30, Channels::Grey, &edge).unwrap();
    fails_with(&mut run(&bad), "b.png: the sole touches the image border");
    assert!(!dir.path().join("never").exists(), "nothing written when a mask is refused");
    fails_with(&mut tc!("gen-occlusions --radius 30..10 --out", dir.path().join("x")), "--radius");
    fails_with(&mut tc!("gen-occlusions --discs a..b --out", dir.path().join("x")), "--discs");
    fails_with(&mut tc!("gen-occlusions --val-frac 2 --out", dir.path().join("x")), "--val-frac");
}
