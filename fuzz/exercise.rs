// What the fuzz target runs on one input, shared with `tests/fuzz_regressions.rs`
// (`include!`d by both, so the corpus replays exactly what was fuzzed).

/// The small camera of the fuzzed scenes: the bundled one at a quarter of the size, so
/// that one plan takes a few milliseconds.
fn fuzz_camera() -> geom::Camera {
    let c = geom::Camera::default();
    geom::Camera { width: 160, height: 120, fx: c.fx / 4.0, fy: c.fy / 4.0, cx: c.cx / 4.0, cy: c.cy / 4.0, ..c }
}

fn fuzz_planner() -> &'static planner::pipeline::Planner {
    static PLANNER: std::sync::OnceLock<planner::pipeline::Planner> = std::sync::OnceLock::new();
    PLANNER.get_or_init(|| {
        let templates = planner::bundled::templates().expect("the bundled templates load");
        let mut p = planner::pipeline::Planner::new(templates, fuzz_camera());
        // Every sole found goes on to the burrs and paths, however poorly it fits, so
        // that those stages are fuzzed too.
        p.matching.min_iou = 0.0;
        p
    })
}

/// A 160 x 120 RGB scene drawn from `data`: a background grey, then up to 12 shapes of
/// 7 bytes (kind, centre, half sizes, angle, grey: ellipses, rectangles), then the rest
/// of the bytes XORed over the pixels (noise, thin lines, speckle).
fn fuzz_scene(data: &[u8]) -> Vec<u8> {
    let (w, h) = (160usize, 120usize);
    let mut grey = vec![data.first().copied().unwrap_or(200); w * h];
    let shapes = data.get(1..).unwrap_or(&[]).chunks_exact(7).take(12);
    let used = 1 + 7 * shapes.len();
    for s in shapes {
        let (cx, cy) = (f64::from(s[1]) / 255.0 * w as f64, f64::from(s[2]) / 255.0 * h as f64);
        let (rx, ry) = (f64::from(s[3]) / 2.0 + 0.5, f64::from(s[4]) / 2.0 + 0.5);
        let (sa, ca) = (f64::from(s[5]) / 255.0 * std::f64::consts::PI).sin_cos();
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                let (u, v) = ((ca * dx + sa * dy) / rx, (-sa * dx + ca * dy) / ry);
                let inside = if s[0] % 2 == 0 { u * u + v * v <= 1.0 } else { u.abs() <= 1.0 && v.abs() <= 1.0 };
                if inside {
                    grey[y * w + x] = s[6];
                }
            }
        }
    }
    for (g, b) in grey.iter_mut().zip(data.get(used..).unwrap_or(&[])) {
        *g ^= b;
    }
    grey.iter().flat_map(|&g| [g, g, g]).collect()
}

/// One input: decoded as a PNG or JPEG file the way `plan --image` reads one (and
/// planned when it is the small camera's size), and drawn as a scene and planned. Any
/// `Err` is fine; a panic, a hang or a runaway allocation is the bug.
pub fn exercise(data: &[u8]) {
    let planner = fuzz_planner();
    if let Ok(img) = image::load_from_memory(data) {
        let rgb = img.to_rgb8();
        if rgb.dimensions() == (160, 120) {
            let _ = planner.plan_rgb(rgb.as_raw(), 160, 120);
        }
    }
    let _ = planner.plan_rgb(&fuzz_scene(data), 160, 120);
}
