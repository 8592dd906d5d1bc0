//! Property tests of the planner (issue 4): a template placed with a known similarity
//! and burrs added is recovered; the path runs clockwise with orthonormal right-handed
//! frames; the NURBS passes through its points.

#![allow(clippy::unwrap_used)]

use geom::{Camera, Point, polygon, raster};
use planner::burrs::{BurrConfig, find_burrs};
use planner::matching::{Library, MatchConfig, match_templates};
use planner::pipeline::{Planner, Reconstruct};
use planner::template::Template;
use proptest::prelude::*;

/// The three gen-soles outlines as templates (any outline would do).
fn templates() -> Vec<Template> {
    synth::classes::classes().iter().map(|c| Template::from_outline(c.name, &c.canonical().outline).unwrap()).collect()
}

/// Places template `k` (mirrored or not) with a similarity, pushes `bumps` out of its
/// outline (arc position in [0, 1), length in vertices, height in px) and rasterises.
fn scene(
    t: &Template,
    scale: f64,
    angle: f64,
    centre: Point,
    bumps: &[(f64, usize, f64)],
) -> (geom::Mask, Vec<Point>, Vec<geom::Mask>) {
    let sim = geom::Similarity::new(scale, angle, centre.x, centre.y);
    let dense = polygon::resample_closed(&sim.apply_all(&t.outline), 1400).unwrap();
    let normals = polygon::vertex_normals(&dense);
    let n = dense.len();
    let mut full = dense.clone();
    let mut burr_masks = Vec::new();
    for &(at, len, h) in bumps {
        let start = (at * n as f64) as usize;
        let mut region = Vec::new();
        for j in 0..=len {
            let i = (start + j) % n;
            let s = (std::f64::consts::PI * j as f64 / len as f64).sin();
            full[i] = dense[i] + normals[i] * (h * s.max(0.0).sqrt());
            region.push(full[i]);
        }
        region.extend((0..=len).rev().map(|j| dense[(start + j) % n]));
        burr_masks.push(raster::fill_polygon(&region, 640, 480));
    }
    (raster::fill_polygon(&full, 640, 480), dense, burr_masks)
}

proptest! {
    // A fixed seed: the same cases every run (failures found are kept in the
    // regressions file beside this one).
    #![proptest_config(ProptestConfig { cases: 48, rng_seed: proptest::test_runner::RngSeed::Fixed(4), ..ProptestConfig::default() })]

    #[test]
    fn known_similarity_and_burrs_are_recovered(
        k in 0usize..3, mirrored in any::<bool>(), angle in 0.0f64..std::f64::consts::TAU,
        scale in 0.85f64..1.1, dx in -40.0f64..40.0, dy in -30.0f64..30.0,
        bumps in prop::collection::vec((0.0f64..1.0, 30usize..90, 3.0f64..15.0), 0..4),
    ) {
        let lib = Library::new(templates());
        let t = lib.get(k, mirrored).clone();
        // Template units to pixels: a sole about 300-420 px long, kept inside the image.
        let s = 380.0 * scale;
        let centre = Point::new(320.0 + dx, 240.0 + dy);
        // Keep bumps apart so that each is one region.
        let mut bumps = bumps;
        bumps.sort_by(|a, b| a.0.total_cmp(&b.0));
        bumps.dedup_by(|a, b| (a.0 - b.0).abs() < 0.12);
        if bumps.len() > 1 && bumps[0].0 + 1.0 - bumps[bumps.len() - 1].0 < 0.12 {
            bumps.pop();
        }
        let (mask, truth_outline, burr_masks) = scene(&t, s, angle, centre, &bumps);
        let b = mask.bounds().unwrap();
        prop_assume!(b[0] > 2 && b[1] > 2 && b[2] < 637 && b[3] < 477);
        let m = match_templates(&mask, &lib, &MatchConfig::default()).unwrap();
        prop_assert_eq!((m.template, m.mirrored), (k, mirrored));
        // The placed outline lies within a pixel of the true one on average, and within
        // a pixel and a half everywhere (the transform is recovered within a pixel).
        let dense = polygon::resample_closed(&m.outline, 700).unwrap();
        let d: Vec<f64> = dense.iter().map(|&p| geom::distance::distance_to_polyline(p, &truth_outline, true)).collect();
        let (worst, mean) = (d.iter().cloned().fold(0.0, f64::max), d.iter().sum::<f64>() / d.len() as f64);
        prop_assert!(mean <= 0.5 && worst <= 1.5, "outline off by {mean:.2} px on average, {worst:.2} at worst");
        // Rotation within half a degree (modulo a full turn).
        let da = (m.pose.angle - angle).rem_euclid(std::f64::consts::TAU);
        let da = da.min(std::f64::consts::TAU - da).to_degrees();
        prop_assert!(da <= 0.5, "rotation off by {da} degrees");
        // Every burr of 3-15 px is found as a region overlapping it (the default filter
        // keeps burrs of 2.5 px and 30 px area or more).
        let outline = polygon::resample_closed(&m.outline, polygon::perimeter(&m.outline).round() as usize).unwrap();
        let (found, _) = find_burrs(&mask, &outline, &BurrConfig::default());
        for (bm, &(_, _, h)) in burr_masks.iter().zip(&bumps) {
            let best = found.iter().map(|f| {
                let mut fm = geom::Mask::new(640, 480);
                for &(x, y) in &f.pixels { fm.set(x, y, true); }
                fm.iou(bm)
            }).fold(0.0, f64::max);
            prop_assert!(best >= 0.3, "a {h:.1} px burr was not found (best IoU {best:.2})");
        }
        prop_assert!(found.len() <= bumps.len(), "{} regions for {} burrs", found.len(), bumps.len());
    }
}

#[test]
fn path_is_clockwise_with_right_handed_frames() {
    let lib_templates = templates();
    let t = lib_templates[0].clone();
    let (mask, _, _) = scene(&t, 400.0, 0.4, Point::new(320.0, 240.0), &[(0.2, 60, 8.0), (0.65, 50, 6.0)]);
    let mut planner = Planner::new(lib_templates, Camera::default());
    planner.reconstruct = Reconstruct::None;
    let plan = planner.plan_mask(mask).unwrap();
    assert_eq!(plan.burrs.len(), 2);
    let c = plan.center_px;
    for b in &plan.burrs {
        assert!(b.waypoints.len() > 10);
        // Clockwise on screen round KP1: the cross product of (p - c) and the step is
        // positive with v down.
        for w in b.waypoints.windows(2) {
            let (r, d) = (w[0].px - c, w[1].px - w[0].px);
            assert!(r.perp(&d) > 0.0, "counter-clockwise step");
        }
        for w in &b.waypoints {
            let f = w.frame;
            assert!((f.transpose() * f - nalgebra::Matrix3::identity()).abs().max() < 1e-9);
            assert!((f.determinant() - 1.0).abs() < 1e-9);
            // z' is up (base +z for the default camera); n points away from KP1.
            assert!((f.column(2) - nalgebra::Vector3::z()).norm() < 1e-9);
            let kp1 = Camera::default().pixel_to_base(c).unwrap().coords;
            assert!(f.column(1).dot(&(w.p_mm - kp1)) > 0.0);
            // Waypoints lie on the working plane.
            assert!(w.p_mm.z.abs() < 1e-9);
        }
        // About a waypoint a millimetre.
        let step = (b.waypoints[1].p_mm - b.waypoints[0].p_mm).norm();
        assert!((step - 1.0).abs() < 0.3, "{step}");
    }
}
