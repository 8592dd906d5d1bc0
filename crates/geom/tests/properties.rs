//! Property tests of the geometry core: rasterise-and-trace, transforms, rectangles and
//! the camera (the foundation issue's list).

use geom::camera::Camera;
use geom::types::{Matrix4, Point3};
use geom::{Point, Similarity, contour, distance, polygon, raster, rect};
use proptest::prelude::*;

/// A smooth star-shaped polygon: a radius made of a few low harmonics, so its features
/// are much larger than a pixel (what a sole's outline looks like at camera scale).
fn smooth_polygon() -> impl Strategy<Value = Vec<Point>> {
    (
        20.0f64..80.0,
        prop::collection::vec((-0.12f64..0.12, 0.0f64..6.3), 1..4),
        120.0f64..200.0,
        120.0f64..200.0,
        0.4f64..1.0,
    )
        .prop_map(|(r0, harmonics, cx, cy, squash)| {
            (0..256)
                .map(|i| {
                    let t = i as f64 / 256.0 * std::f64::consts::TAU;
                    let r = r0
                        * (1.0
                            + harmonics
                                .iter()
                                .enumerate()
                                .map(|(k, (a, ph))| a * ((k as f64 + 2.0) * t + ph).cos())
                                .sum::<f64>());
                    Point::new(cx + r * t.cos(), cy + squash * r * t.sin())
                })
                .collect()
        })
}

proptest! {
    // A fixed seed: the same cases every run.
    #![proptest_config(ProptestConfig { cases: 64, rng_seed: proptest::test_runner::RngSeed::Fixed(2), ..ProptestConfig::default() })]

    /// A polygon rasterised and traced back gives the same outline within a pixel.
    #[test]
    fn rasterise_then_trace_recovers_outline(poly in smooth_polygon()) {
        let mask = raster::fill_polygon(&poly, 320, 320);
        let traced = contour::outer_contour(&mask).unwrap();
        prop_assert!(polygon::is_clockwise(&traced) || traced.len() < 3);
        // Every traced centre lies within a pixel of the true outline. Back the other way
        // the chain of centres cuts corners on diagonal steps, so an outline point can
        // sit up to half a diagonal beyond a pixel from it: 1.25 px bounds that.
        let out = traced.iter().map(|&p| distance::distance_to_polyline(p, &poly, true)).fold(0.0, f64::max);
        let back = poly.iter().map(|&p| distance::distance_to_polyline(p, &traced, true)).fold(0.0, f64::max);
        prop_assert!(out <= 1.0 && back <= 1.25, "traced->outline {out} px, outline->traced {back} px");
        // Consecutive contour pixels are 8-neighbours, and the chain closes.
        for i in 0..traced.len() {
            let step = traced[(i + 1) % traced.len()] - traced[i];
            prop_assert!(step.x.abs() <= 1.0 && step.y.abs() <= 1.0 && step.norm() > 0.0);
        }
        // Pixel count and area agree to within the boundary's width.
        let area = polygon::area(&poly).abs();
        let per = polygon::perimeter(&poly);
        prop_assert!((mask.area() as f64 - area).abs() <= 0.5 * per);
        let c_mask = mask.centroid().unwrap();
        let c_poly = polygon::centroid(&poly).unwrap();
        prop_assert!((c_mask - c_poly).norm() < 0.5, "{c_mask} vs {c_poly}");
    }

    /// Our tracing agrees with imageproc's (Suzuki-Abe) outer border, as a set of pixels.
    #[test]
    fn trace_matches_imageproc(poly in smooth_polygon()) {
        let mask = raster::fill_polygon(&poly, 320, 320);
        let img = image::GrayImage::from_raw(320, 320, mask.as_raw().iter().map(|&b| b * 255).collect()).unwrap();
        let theirs = imageproc::contours::find_contours::<i32>(&img);
        let outer: Vec<_> = theirs.iter().filter(|c| c.parent.is_none()).collect();
        prop_assert_eq!(outer.len(), 1);
        let mut a: Vec<(i64, i64)> = outer[0].points.iter().map(|p| (i64::from(p.x), i64::from(p.y))).collect();
        let mut b: Vec<(i64, i64)> = contour::outer_contour(&mask).unwrap().iter().map(|p| (p.x as i64, p.y as i64)).collect();
        a.sort_unstable();
        a.dedup();
        b.sort_unstable();
        b.dedup();
        prop_assert_eq!(a, b);
    }

    /// Run-based labelling agrees with a plain flood fill (8-connected foreground,
    /// 4-connected background), and hole filling leaves no enclosed background.
    #[test]
    fn labelling_matches_flood_fill(bits in prop::collection::vec(prop::bool::weighted(0.45), 24 * 18)) {
        let m = geom::Mask::from_raw(24, 18, bits.iter().map(|&b| u8::from(b)).collect()).unwrap();
        for (on, eight) in [(true, true), (false, false)] {
            let (labels, comps) = contour::label_runs(&m, on, eight);
            // Reference: flood fill in raster order.
            let mut reference = vec![0u32; 24 * 18];
            let mut sizes = Vec::new();
            for start in 0..24 * 18 {
                if m.as_raw()[start] != u8::from(on) || reference[start] != 0 {
                    continue;
                }
                sizes.push(0u64);
                let id = sizes.len() as u32;
                let mut stack = vec![start];
                reference[start] = id;
                while let Some(i) = stack.pop() {
                    *sizes.last_mut().unwrap() += 1;
                    let (x, y) = ((i % 24) as i64, (i / 24) as i64);
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            if (dx == 0 && dy == 0) || (!eight && dx != 0 && dy != 0) {
                                continue;
                            }
                            let (nx, ny) = (x + dx, y + dy);
                            if nx < 0 || ny < 0 || nx >= 24 || ny >= 18 {
                                continue;
                            }
                            let j = (ny * 24 + nx) as usize;
                            if m.as_raw()[j] == u8::from(on) && reference[j] == 0 {
                                reference[j] = id;
                                stack.push(j);
                            }
                        }
                    }
                }
            }
            prop_assert_eq!(&labels, &reference);
            prop_assert_eq!(comps.iter().map(|c| c.0).collect::<Vec<_>>(), sizes);
        }
        let filled = geom::morph::fill_holes(&m);
        let (bg, comps) = contour::label_runs(&filled, false, false);
        prop_assert_eq!(filled.and(&m), m.clone());
        // Every background component left reaches the border.
        let mut on_border = vec![false; comps.len() + 1];
        for (i, &l) in bg.iter().enumerate() {
            let (x, y) = (i % 24, i / 24);
            if x == 0 || y == 0 || x == 23 || y == 17 {
                on_border[l as usize] = true;
            }
        }
        prop_assert!(on_border[1..].iter().all(|&b| b));
    }

    /// A similarity then its inverse is the identity; composition matches sequencing.
    #[test]
    fn similarity_inverse_is_identity(
        s in 0.05f64..20.0, a in -7.0f64..7.0, tx in -500.0f64..500.0, ty in -500.0f64..500.0,
        px in -1000.0f64..1000.0, py in -1000.0f64..1000.0,
    ) {
        let t = Similarity::new(s, a, tx, ty);
        let p = Point::new(px, py);
        let back = t.try_inverse().unwrap().apply(t.apply(p));
        prop_assert!((back - p).norm() < 1e-9 * (1.0 + p.coords.norm()));
        let both = t.try_inverse().unwrap().compose(&t);
        prop_assert!((both.scale - 1.0).abs() < 1e-12 && both.translation.norm() < 1e-8 * (1.0 + t.translation.norm() / s));
    }

    /// A known rotated rectangle is recovered from points on and inside it.
    #[test]
    fn min_area_rect_recovers_known_rectangle(
        cx in 0.0f64..600.0, cy in 0.0f64..400.0, l in 20.0f64..300.0, ratio in 0.1f64..0.9,
        angle in -1.5f64..1.5, inner in prop::collection::vec((-0.49f64..0.49, -0.49f64..0.49), 0..40),
    ) {
        let r = rect::RotatedRect { center: Point::new(cx, cy), length: l, width: l * ratio, angle };
        let mut pts = r.corners().to_vec();
        let (u, v) = (r.axis(), geom::Vector::new(-r.axis().y, r.axis().x));
        pts.extend(inner.iter().map(|&(a, b)| r.center + u * (a * l) + v * (b * l * ratio)));
        let got = rect::min_area_rect(&pts).unwrap();
        prop_assert!((got.center - r.center).norm() < 1e-6);
        prop_assert!((got.length - r.length).abs() < 1e-6 && (got.width - r.width).abs() < 1e-6);
        // Same axis up to the rectangle's 180-degree ambiguity.
        prop_assert!(got.axis().dot(&r.axis()).abs() > 1.0 - 1e-9);
    }

    /// Every point lies inside its convex hull; a point pushed out of a hull's edge by
    /// more than the margin is not near it, by less it is.
    #[test]
    fn points_lie_in_their_hull_and_the_margin_is_a_distance(
        pts in prop::collection::vec((0.0f64..300.0, 0.0f64..300.0), 3..60), edge in 0usize..1000,
        along in 0.05f64..0.95, margin in 0.5f64..20.0, over in 0.01f64..0.99,
    ) {
        let pts: Vec<Point> = pts.iter().map(|&(x, y)| Point::new(x, y)).collect();
        let hull = rect::convex_hull(&pts);
        prop_assume!(hull.len() >= 3);
        for &p in &pts {
            prop_assert!(rect::near_convex(&hull, p, 1e-9));
        }
        // Out of an edge's middle along its outward normal.
        let (a, b) = (hull[edge % hull.len()], hull[(edge + 1) % hull.len()]);
        let e = (b - a).normalize();
        let q = a + (b - a) * along;
        let out = geom::Vector::new(e.y, -e.x);
        let inside = q - out * 1e-6;
        prop_assert!(rect::near_convex(&hull, inside, 0.0), "the normal points inwards");
        prop_assert!(rect::near_convex(&hull, q + out * (margin * over), margin));
        // Past the margin: farther than it from this edge, and the hull is on the other side.
        prop_assert!(!rect::near_convex(&hull, q + out * (margin * (1.0 + over)), margin));
    }

    /// pixel -> base mm -> pixel round-trips, with distortion (OpenCV's rational model
    /// included) and any camera pose.
    #[test]
    fn pixel_mm_pixel_round_trips(
        u in 0.0f64..640.0, v in 0.0f64..480.0,
        k1 in -0.15f64..0.15, k2 in -0.05f64..0.05, p1 in -0.002f64..0.002, p2 in -0.002f64..0.002,
        k3 in -0.02f64..0.02, k4 in -0.1f64..0.1, k5 in -0.02f64..0.02,
        rx in -3.0f64..3.0, ry in -3.0f64..3.0, rz in -3.0f64..3.0, t in prop::array::uniform3(-800.0f64..800.0),
        z in 200.0f64..900.0,
    ) {
        let rot = nalgebra::Rotation3::from_euler_angles(rx, ry, rz);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(rot.matrix());
        m[(0, 3)] = t[0];
        m[(1, 3)] = t[1];
        m[(2, 3)] = t[2];
        let cam = Camera { dist: [k1, k2, p1, p2, k3, k4, k5, 0.0], z_c_mm: z, t_base_cam: m, ..Camera::default() };
        cam.validate().unwrap();
        let px = Point::new(u, v);
        let base: Point3 = cam.pixel_to_base(px).unwrap();
        let back = cam.base_to_pixel(base).unwrap();
        prop_assert!((back - px).norm() < 1e-6, "{px} -> {base} -> {back}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, rng_seed: proptest::test_runner::RngSeed::Fixed(5), ..ProptestConfig::default() })]

    /// PnP: a known pose is recovered from the exact projections of 5-9 points in a
    /// tool-sized box, seen 250-600 mm away, and stays close with half a pixel of noise.
    #[test]
    fn pnp_recovers_a_known_pose(
        euler in (-3.1f64..3.1, -1.5f64..1.5, -3.1f64..3.1),
        at in (-0.3f64..0.3, -0.3f64..0.3, 250.0f64..600.0),
        points in prop::collection::vec((-15.0f64..15.0, -15.0f64..15.0, 0.0f64..150.0), 5..10),
        noise in prop::collection::vec((-0.5f64..0.5, -0.5f64..0.5), 10),
    ) {
        use nalgebra::{Rotation3, Vector3};
        let r = Rotation3::from_euler_angles(euler.0, euler.1, euler.2).into_inner();
        let model: Vec<Vector3<f64>> = points.iter().map(|p| Vector3::new(p.0, p.1, p.2)).collect();
        // Spread enough to define a pose: not all on one line.
        let c = model.iter().sum::<Vector3<f64>>() / model.len() as f64;
        let cov = model.iter().fold(nalgebra::Matrix3::zeros(), |a, p| a + (p - c) * (p - c).transpose());
        let ev = cov.symmetric_eigenvalues();
        let mut ev: Vec<f64> = ev.iter().copied().collect();
        ev.sort_by(f64::total_cmp);
        prop_assume!(ev[1] > 40.0 * model.len() as f64);
        let k = [615.0, 615.0, 320.0, 240.0];
        let t = Vector3::new(at.0 * at.2, at.1 * at.2, at.2) - r * c;
        let project = |p: &Vector3<f64>| {
            let q = r * p + t;
            [k[0] * q.x / q.z + k[2], k[1] * q.y / q.z + k[3]]
        };
        let px: Vec<[f64; 2]> = model.iter().map(project).collect();
        let w = vec![1.0; model.len()];
        let exact = geom::pnp::solve(&model, &px, &w, k).expect("solved");
        prop_assert!(exact.rms_px < 1e-4, "{exact:?}");
        prop_assert!(geom::frames::angle_between_deg(&exact.r, &r) < 1e-3, "{exact:?}");
        prop_assert!((exact.t - t).norm() < 1e-2, "{exact:?} vs {t}");
        let noisy: Vec<[f64; 2]> = px.iter().zip(&noise).map(|(p, n)| [p[0] + n.0, p[1] + n.1]).collect();
        let sol = geom::pnp::solve(&model, &noisy, &w, k).expect("solved");
        prop_assert!(sol.rms_px < 0.6, "{sol:?}");
        // Its reprojection is at least as good as the truth's (the global minimum found).
        let truth_rms = (noisy.iter().zip(&px).map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sum::<f64>()
            / model.len() as f64)
            .sqrt();
        prop_assert!(sol.rms_px <= truth_rms + 1e-6, "{} vs truth {truth_rms}", sol.rms_px);
    }
}
