//! The overlay picture: the photo with the visible mask's outline (green), the fitted
//! template (cyan), the burrs filled (red), each path with order arrows (yellow), a few
//! local frames (t red, n green) and the keypoints (magenta).

use geom::{Point, Vector, contour};
use planner::pipeline::Plan;

struct Canvas {
    w: i64,
    h: i64,
    rgb: Vec<u8>,
}

impl Canvas {
    fn dot(&mut self, p: Point, r: f64, c: [u8; 3]) {
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let (x, y) = (p.x.round() as i64 + dx, p.y.round() as i64 + dy);
                if x >= 0 && y >= 0 && x < self.w && y < self.h && ((dx * dx + dy * dy) as f64) <= r * r + 0.25 {
                    let i = ((y * self.w + x) * 3) as usize;
                    self.rgb[i..i + 3].copy_from_slice(&c);
                }
            }
        }
    }

    fn line(&mut self, a: Point, b: Point, r: f64, c: [u8; 3]) {
        let steps = ((b - a).norm() * 2.0).ceil().max(1.0) as usize;
        for k in 0..=steps {
            self.dot(a + (b - a) * (k as f64 / steps as f64), r, c);
        }
    }

    fn polyline(&mut self, pts: &[Point], closed: bool, r: f64, c: [u8; 3]) {
        for w in pts.windows(2) {
            self.line(w[0], w[1], r, c);
        }
        if closed && pts.len() > 2 {
            self.line(pts[pts.len() - 1], pts[0], r, c);
        }
    }

    fn arrow(&mut self, at: Point, dir: Vector, c: [u8; 3]) {
        if dir.norm() == 0.0 {
            return;
        }
        let d = dir.normalize() * 7.0;
        let side = Vector::new(-d.y, d.x) * 0.6;
        self.line(at, at - d + side, 1.0, c);
        self.line(at, at - d - side, 1.0, c);
    }
}

/// Draws the plan over the photo (interleaved RGB, `width x height`).
pub fn draw(rgb: &[u8], width: u32, height: u32, plan: &Plan) -> Vec<u8> {
    let mut cv = Canvas { w: i64::from(width), h: i64::from(height), rgb: rgb.to_vec() };
    for b in &plan.burrs {
        for &(x, y) in &b.found.pixels {
            let i = ((i64::from(y) * cv.w + i64::from(x)) * 3) as usize;
            let px = &mut cv.rgb[i..i + 3];
            px[0] = ((u16::from(px[0]) + 3 * 255) / 4) as u8;
            px[1] /= 4;
            px[2] /= 4;
        }
    }
    if let Ok(c) = contour::outer_contour(&plan.mask) {
        cv.polyline(&c, true, 0.5, [0, 220, 0]);
    }
    cv.polyline(&plan.matched.outline, true, 0.5, [0, 220, 255]);
    for b in &plan.burrs {
        let pts: Vec<Point> = b.waypoints.iter().map(|w| w.px).collect();
        cv.polyline(&pts, false, 1.0, [255, 230, 0]);
        let every = (pts.len() / 3).max(1);
        for k in (every / 2..pts.len().saturating_sub(1)).step_by(every) {
            cv.arrow(pts[k + 1], pts[k + 1] - pts[k], [255, 230, 0]);
            // The local frame: t and n drawn in the image (v is base -y).
            let f = &b.waypoints[k].frame;
            let (t, n) = (Vector::new(f[(0, 0)], -f[(1, 0)]), Vector::new(f[(0, 1)], -f[(1, 1)]));
            cv.line(pts[k], pts[k] + t * 14.0, 0.8, [255, 40, 40]);
            cv.line(pts[k], pts[k] + n * 14.0, 0.8, [40, 255, 40]);
        }
    }
    cv.dot(plan.center_px, 3.0, [255, 0, 255]);
    cv.dot(plan.tip_px, 3.0, [255, 0, 255]);
    cv.rgb
}
