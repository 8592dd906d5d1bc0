//! Replays the fuzz target's corpus (`fuzz/corpus/plan`: the seeds and the inputs the
//! fuzzer kept for new coverage) through the same code the target runs
//! (`fuzz/exercise.rs`), so that a panic it once found stays fixed without nightly.

#![allow(clippy::unwrap_used, clippy::expect_used)]

include!("../fuzz/exercise.rs");

#[test]
fn the_fuzz_corpus_replays_without_a_panic() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/plan");
    let mut inputs: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    inputs.sort();
    assert!(inputs.len() >= 5, "{}: the seeds are missing", dir.display());
    for p in &inputs {
        let data = std::fs::read(p).unwrap();
        let r = std::panic::catch_unwind(|| exercise(&data));
        assert!(r.is_ok(), "{} panics", p.display());
    }
}

#[test]
fn the_seed_sole_is_planned_and_the_bad_scenes_are_refused() {
    let planner = fuzz_planner();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/plan");
    // The seeds do reach the planner's later stages (a target that only ever met
    // decoding errors would fuzz nothing).
    let img = image::load_from_memory(&std::fs::read(dir.join("sole-160x120.png")).unwrap()).unwrap().to_rgb8();
    let plan = planner.plan_rgb(img.as_raw(), 160, 120).unwrap();
    assert!(plan.matched.score.iou() > 0.8, "{}", plan.matched.score.iou());
    let drawn = fuzz_scene(&std::fs::read(dir.join("drawn-sole")).unwrap());
    assert!(planner.plan_rgb(&drawn, 160, 120).is_ok());
    for bad in ["drawn-two", "drawn-cut", "empty"] {
        let scene = fuzz_scene(&std::fs::read(dir.join(bad)).unwrap());
        assert!(planner.plan_rgb(&scene, 160, 120).is_err(), "{bad} is planned");
    }
}
