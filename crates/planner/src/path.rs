//! Waypoint order and local frames (Sec. IV-4, Alg. 2, Fig. 4b).

use geom::{Point, RotatedRect};
use nalgebra::Vector3;

/// How the waypoints of a burr are ordered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Order {
    /// Along the fitted nominal contour, clockwise as seen from above (the default).
    Contour,
    /// The paper's Alg. 2: by increasing or decreasing x or y, from the burr's side of
    /// the rectangle's centre line and the variances of the coordinates.
    Alg2,
}

/// Centre of the smallest circle enclosing `pts` (incremental algorithm).
pub fn min_enclosing_circle(pts: &[Point]) -> (Point, f64) {
    let mut c = pts.first().copied().unwrap_or(Point::origin());
    let mut r = 0.0;
    let inside = |c: Point, r: f64, p: Point| (p - c).norm() <= r + 1e-9;
    for i in 0..pts.len() {
        if inside(c, r, pts[i]) {
            continue;
        }
        (c, r) = (pts[i], 0.0);
        for j in 0..i {
            if inside(c, r, pts[j]) {
                continue;
            }
            c = Point::from((pts[i].coords + pts[j].coords) / 2.0);
            r = (pts[i] - c).norm();
            for k in 0..j {
                if !inside(c, r, pts[k]) {
                    (c, r) = circumcircle(pts[i], pts[j], pts[k]).unwrap_or((c, r));
                }
            }
        }
    }
    (c, r)
}

fn circumcircle(a: Point, b: Point, c: Point) -> Option<(Point, f64)> {
    let d = 2.0 * (a.x * (b.y - c.y) + b.x * (c.y - a.y) + c.x * (a.y - b.y));
    if d.abs() < 1e-12 {
        return None;
    }
    let (a2, b2, c2) = (a.coords.norm_squared(), b.coords.norm_squared(), c.coords.norm_squared());
    let ux = (a2 * (b.y - c.y) + b2 * (c.y - a.y) + c2 * (a.y - b.y)) / d;
    let uy = (a2 * (c.x - b.x) + b2 * (a.x - c.x) + c2 * (b.x - a.x)) / d;
    let o = Point::new(ux, uy);
    Some((o, (a - o).norm()))
}

/// Alg. 2 as written: the permutation that orders `pts_mm` (base-frame x, y) given the
/// sole's rectangle `bb` and the burr's pixels `burr_px`.
pub fn alg2_permutation(pts_mm: &[Vector3<f64>], bb: &RotatedRect, burr_px: &[Point]) -> Vec<usize> {
    // Line 1: the centre line along the long side, v = f(u).
    let (cu, cv) = {
        let (c, _) = min_enclosing_circle(burr_px); // line 2
        (c.x, c.y)
    };
    let axis = bb.axis();
    // Line 4: is_above = C_v < f(C_u); for a vertical axis, compare across it.
    let is_above = if axis.x.abs() > 1e-9 {
        let slope = axis.y / axis.x;
        cv < bb.center.y + slope * (cu - bb.center.x)
    } else {
        cu < bb.center.x
    };
    // Line 3: variances of x and y.
    let n = pts_mm.len().max(1) as f64;
    let (mx, my) = (pts_mm.iter().map(|p| p.x).sum::<f64>() / n, pts_mm.iter().map(|p| p.y).sum::<f64>() / n);
    let var_x = pts_mm.iter().map(|p| (p.x - mx).powi(2)).sum::<f64>() / n;
    let var_y = pts_mm.iter().map(|p| (p.y - my).powi(2)).sum::<f64>() / n;
    let mut idx: Vec<usize> = (0..pts_mm.len()).collect();
    let key = |i: &usize| if var_x >= var_y { pts_mm[*i].x } else { pts_mm[*i].y };
    idx.sort_by(|a, b| key(a).total_cmp(&key(b)));
    if !is_above {
        idx.reverse(); // lines 10-13: decreasing x or y
    }
    idx
}

pub use geom::frames::{frame, quaternion_wxyz};

#[cfg(test)]
mod tests {
    use super::*;

    /// Alg. 2 orders by the coordinate of the larger variance, increasing for a burr above
    /// the rectangle's centre line and decreasing below it, whatever order the points
    /// came in.
    #[test]
    fn alg2_sorts_by_the_wider_coordinate_in_the_burrs_direction() {
        let bb = RotatedRect { center: Point::new(100.0, 100.0), length: 200.0, width: 80.0, angle: 0.0 };
        // Points along x (spread 0-9 mm), shuffled.
        let xs = [3.0, 0.0, 7.0, 1.0, 9.0, 5.0];
        let pts: Vec<Vector3<f64>> = xs.iter().map(|&x| Vector3::new(x, 0.1 * x, 0.0)).collect();
        let sorted = |order: Vec<usize>| order.iter().map(|&i| xs[i]).collect::<Vec<_>>();
        // Above the centre line (image v smaller than the line's): increasing x.
        let above = [Point::new(100.0, 50.0), Point::new(104.0, 52.0)];
        assert_eq!(sorted(alg2_permutation(&pts, &bb, &above)), vec![0.0, 1.0, 3.0, 5.0, 7.0, 9.0]);
        let below = [Point::new(100.0, 150.0), Point::new(104.0, 152.0)];
        assert_eq!(sorted(alg2_permutation(&pts, &bb, &below)), vec![9.0, 7.0, 5.0, 3.0, 1.0, 0.0]);
        // Spread along y instead: sorted by y.
        let tall: Vec<Vector3<f64>> = xs.iter().map(|&y| Vector3::new(0.1 * y, y, 0.0)).collect();
        assert_eq!(sorted(alg2_permutation(&tall, &bb, &above)), vec![0.0, 1.0, 3.0, 5.0, 7.0, 9.0]);
    }

    #[test]
    fn frames_are_right_handed_and_point_out() {
        let up = Vector3::z();
        let kp1 = Vector3::new(0.0, 0.0, 0.0);
        // The top of a clockwise loop seen from above runs towards +x at y > 0.
        let f = frame(&Vector3::new(0.0, 10.0, 0.0), &Vector3::x(), &kp1, &up);
        assert!((f.column(0) - Vector3::x()).norm() < 1e-12);
        assert!((f.column(1) - Vector3::y()).norm() < 1e-12);
        assert!((f.determinant() - 1.0).abs() < 1e-12);
        let q = quaternion_wxyz(&f);
        assert!((q[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn enclosing_circle() {
        let pts = [Point::new(0.0, 0.0), Point::new(4.0, 0.0), Point::new(2.0, 1.0), Point::new(2.0, -1.0)];
        let (c, r) = min_enclosing_circle(&pts);
        assert!((c - Point::new(2.0, 0.0)).norm() < 1e-9 && (r - 2.0).abs() < 1e-9);
    }
}
