//! The bundled sample under `datasets/samples/sole/` is gen-soles output, byte for
//! byte: this regenerates it and compares. After a deliberate change to the generator,
//! rewrite it with `REGENERATE=1 scripts/test.sh samples`.

use crate::util::{self, ok};

/// The sample: test scene 9 of `gen-soles --n 10 --seed 8` (image 28, standard light):
/// a left sneaker with three burrs and two clamps.
const SEED: &str = "8";
const N: &str = "10";
const FILES: [(&str, &str); 7] = [
    ("images/test/000028.png", "scene.png"),
    ("masks/test/000028_full.png", "scene_full.png"),
    ("truth/test/000028.json", "scene.truth.json"),
    ("camera.json", "camera.json"),
    ("templates/sneaker.png", "templates/sneaker.png"),
    ("templates/women.png", "templates/women.png"),
    ("templates/child.png", "templates/child.png"),
];

#[test]
fn bundled_sample_is_reproducible() {
    let dir = util::tempdir();
    let out = dir.path().join("d");
    ok(&mut tc!("gen-soles --quiet --n", N, "--seed", SEED, "--out", &out));
    assert_bundled(&out, &FILES, &util::repo().join("datasets/samples/sole"), "gen-soles");
}

/// Each `(from, to)` of `files`: `out/from` is `bundle/to`, byte for byte, or with
/// `REGENERATE` set is written there.
fn assert_bundled(out: &std::path::Path, files: &[(&str, &str)], bundle: &std::path::Path, what: &str) {
    for (from, to) in files {
        let fresh = std::fs::read(out.join(from)).unwrap();
        let path = bundle.join(to);
        if std::env::var_os("REGENERATE").is_some() {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, &fresh).unwrap();
            continue;
        }
        let kept = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(kept == fresh, "{} is no longer what {what} writes (REGENERATE=1 rewrites it)", path.display());
    }
}

/// The bundled tool model and `tool.json` under `datasets/tool/` are render-tool's
/// output, byte for byte (rewrite with `REGENERATE=1`).
#[test]
fn bundled_tool_model_is_reproducible() {
    let dir = util::tempdir();
    let out = util::made(dir.path(), "bop", "render-tool --quiet --n 1 --size 64x48");
    let files = [
        ("models/obj_000001.ply", "obj_000001.ply"),
        ("models/models_info.json", "models_info.json"),
        ("tool.json", "tool.json"),
    ];
    assert_bundled(&out, &files, &util::repo().join("datasets/tool"), "render-tool");
}

/// The command reference's description of the bundled tool model gives the PLY's own
/// vertex count (issue 40: it said 337, the header says 385).
#[test]
fn the_readme_gives_the_tool_models_vertex_count() {
    let ply = std::fs::read(util::repo().join("datasets/tool/obj_000001.ply")).unwrap();
    let header =
        String::from_utf8_lossy(&ply[..ply.windows(10).position(|w| w == b"end_header").unwrap()]).into_owned();
    let n: u64 = header.lines().find_map(|l| l.strip_prefix("element vertex ")).unwrap().trim().parse().unwrap();
    let doc = std::fs::read_to_string(util::repo().join("docs/cli.md")).unwrap().replace('\n', " ");
    let claim = doc.split("152.6 mm diameter, ").nth(1).expect("docs/cli.md describes the tool model");
    let said: u64 = claim.split_whitespace().next().unwrap().parse().unwrap();
    assert_eq!(said, n, "docs/cli.md gives {said} vertices, the PLY has {n}");
}
