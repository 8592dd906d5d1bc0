//! The three lighting conditions are as hard as the paper's Table II: a fixed global
//! threshold (127 on the grey image) breaks under at least one of brighter and darker,
//! while Otsu's threshold stays in the 0.93-0.98 IoU band in all three.

use formats::truth::Lighting;
use geom::{Camera, Mask, contour, threshold};
use synth::soles::{GenSoles, canonical_soles, render_scene};

/// Keeps the largest 8-connected component: the paper's mask clean-up keeps the sole's.
fn largest_component(m: &Mask) -> Mask {
    let (labels, info) = contour::components(m);
    let Some(best) = info.iter().enumerate().max_by_key(|(_, c)| c.0).map(|(i, _)| i as u32 + 1) else {
        return m.clone();
    };
    Mask::from_raw(m.width(), m.height(), labels.iter().map(|&l| u8::from(l == best)).collect()).expect("same size")
}

#[test]
fn lighting_conditions_are_as_hard_as_table_ii() {
    let n = 200u64; // the last 20 scenes are the test split
    let cfg = GenSoles { n, seed: 2024, camera: Camera::default(), world: synth::world::World::Default };
    let soles = canonical_soles();
    let mut simple = [0.0f64; 3];
    let mut otsu = [0.0f64; 3];
    let mut otsu_raw = [0.0f64; 3];
    let mut count = 0.0;
    for i in 180..n {
        let s = render_scene(&cfg, &soles, i);
        assert_eq!(s.images.len(), 3);
        for img in &s.images {
            let k = Lighting::ALL.iter().position(|&l| l == img.lighting).unwrap();
            let grey = threshold::rgb_to_grey(&img.rgb);
            let fixed = Mask::from_raw(640, 480, threshold::below_or_at(&grey, 127)).unwrap();
            let level = threshold::otsu_level(&threshold::histogram(&grey));
            let ot = Mask::from_raw(640, 480, threshold::below_or_at(&grey, level)).unwrap();

            simple[k] += fixed.iou(&s.visible);
            otsu_raw[k] += ot.iou(&s.visible);
            otsu[k] += largest_component(&ot).iou(&s.visible);
        }
        count += 1.0;
    }
    for v in simple.iter_mut().chain(&mut otsu).chain(&mut otsu_raw) {
        *v /= count;
    }
    eprintln!("mean IoU over {count} test scenes [standard, brighter, darker]:");
    eprintln!("  simple 127:                 {simple:.4?}");
    eprintln!("  Otsu:                       {otsu_raw:.4?}");
    eprintln!("  Otsu, largest component:    {otsu:.4?}");
    assert!(simple[0] > 0.9, "a fixed threshold works under standard light: {simple:?}");
    assert!(simple[1] < 0.5 || simple[2] < 0.5, "a fixed threshold must break: {simple:?}");
    for k in 0..3 {
        assert!((0.93..=0.985).contains(&otsu[k]), "Otsu {otsu:?}");
    }
}
