//! Convex hull and the minimum-area enclosing rectangle (OpenCV's `minAreaRect`).

use crate::{GeomError, Point, Vector};

/// A rotated rectangle. `angle` (radians, in `(-pi/2, pi/2]`) is the direction of the
/// long side `length`; `width` is the short side. A rectangle has a 180-degree
/// ambiguity: `angle` and `angle + pi` describe the same one, and callers that need a
/// direction (toe versus heel) must resolve it from other evidence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotatedRect {
    /// Centre.
    pub center: Point,
    /// Long side.
    pub length: f64,
    /// Short side.
    pub width: f64,
    /// Direction of the long side, radians in `(-pi/2, pi/2]`.
    pub angle: f64,
}

impl RotatedRect {
    /// Unit vector along the long side.
    pub fn axis(&self) -> Vector {
        Vector::new(self.angle.cos(), self.angle.sin())
    }

    /// Corners, clockwise on screen.
    pub fn corners(&self) -> [Point; 4] {
        let a = self.axis() * (self.length / 2.0);
        let b = Vector::new(-self.axis().y, self.axis().x) * (self.width / 2.0);
        let c = self.center;
        let mut k = [c - a - b, c + a - b, c + a + b, c - a + b];
        if crate::polygon::area(&k) < 0.0 {
            k.reverse();
        }
        k
    }

    /// Area.
    pub fn area(&self) -> f64 {
        self.length * self.width
    }
}

/// Convex hull (Andrew's monotone chain), clockwise on screen, without collinear points.
pub fn convex_hull(points: &[Point]) -> Vec<Point> {
    let mut p: Vec<Point> = points.to_vec();
    p.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: Point, a: Point, b: Point| (a - o).perp(&(b - o));
    let mut hull: Vec<Point> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point>> =
            if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
        for &q in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0 {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    // Monotone chain with `cross <= 0` popped keeps left turns in y-up terms, which is
    // counter-clockwise in maths and clockwise on screen (v down).
    hull
}

/// Whether `p` lies inside the convex polygon `hull` (vertices in [`convex_hull`]'s
/// order) or within `margin` of its outline. A hull of one or two points is a point or a
/// segment; an empty one holds nothing.
pub fn near_convex(hull: &[Point], p: Point, margin: f64) -> bool {
    let n = hull.len();
    if n == 0 {
        return false;
    }
    let seg_dist_sq = |a: Point, b: Point| {
        let (ab, ap) = (b - a, p - a);
        let len_sq = ab.norm_squared();
        let t = if len_sq > 0.0 { (ap.dot(&ab) / len_sq).clamp(0.0, 1.0) } else { 0.0 };
        (ap - ab * t).norm_squared()
    };
    if n >= 3 && (0..n).all(|i| (hull[(i + 1) % n] - hull[i]).perp(&(p - hull[i])) >= 0.0) {
        return true;
    }
    let m2 = margin * margin;
    (0..n).any(|i| seg_dist_sq(hull[i], hull[(i + 1) % n]) <= m2)
}

/// Minimum-area rectangle around the points (rotating calipers over the hull's edges).
pub fn min_area_rect(points: &[Point]) -> Result<RotatedRect, GeomError> {
    let hull = convex_hull(points);
    match hull.len() {
        0 => return Err(GeomError::TooFewVertices(0)),
        1 => {
            return Ok(RotatedRect { center: hull[0], length: 0.0, width: 0.0, angle: 0.0 });
        }
        _ => {}
    }
    let n = hull.len();
    let mut best: Option<(f64, RotatedRect)> = None;
    for i in 0..n {
        let e = hull[(i + 1) % n] - hull[i];
        let len = e.norm();
        if len == 0.0 {
            continue;
        }
        let u = e / len;
        let v = Vector::new(-u.y, u.x);
        let (mut a0, mut a1, mut b0, mut b1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for q in &hull {
            let d = q - hull[i];
            let (a, b) = (d.dot(&u), d.dot(&v));
            a0 = a0.min(a);
            a1 = a1.max(a);
            b0 = b0.min(b);
            b1 = b1.max(b);
        }
        let area = (a1 - a0) * (b1 - b0);
        if best.as_ref().is_some_and(|(ba, _)| *ba <= area) {
            continue;
        }
        let center = hull[i] + u * ((a0 + a1) / 2.0) + v * ((b0 + b1) / 2.0);
        let (da, db) = (a1 - a0, b1 - b0);
        let (length, width, dir) = if da >= db { (da, db, u) } else { (db, da, v) };
        best = Some((area, RotatedRect { center, length, width, angle: normalise_axis(dir.y.atan2(dir.x)) }));
    }
    best.map(|b| b.1).ok_or(GeomError::Degenerate)
}

/// Maps an axis direction to `(-pi/2, pi/2]`.
pub fn normalise_axis(mut a: f64) -> f64 {
    use std::f64::consts::PI;
    while a > PI / 2.0 {
        a -= PI;
    }
    while a <= -PI / 2.0 {
        a += PI;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_square_with_inner_points() {
        let pts: Vec<Point> = [(0., 0.), (4., 0.), (4., 4.), (0., 4.), (2., 2.), (1., 3.), (2., 0.)]
            .iter()
            .map(|&(x, y)| Point::new(x, y))
            .collect();
        let h = convex_hull(&pts);
        assert_eq!(h.len(), 4);
        assert!(crate::polygon::is_clockwise(&h));
    }

    #[test]
    fn near_a_convex_polygon_is_inside_or_within_the_margin_of_its_outline() {
        let sq: Vec<Point> = [(0., 0.), (4., 0.), (4., 4.), (0., 4.)].iter().map(|&(x, y)| Point::new(x, y)).collect();
        let h = convex_hull(&sq);
        let near = |x: f64, y: f64, m: f64| near_convex(&h, Point::new(x, y), m);
        assert!(near(2.0, 2.0, 0.0) && near(0.0, 2.0, 0.0) && near(4.0, 4.0, 0.0));
        assert!(near(4.9, 2.0, 1.0) && !near(5.1, 2.0, 1.0) && !near(4.1, 2.0, 0.0));
        // Round the corner, not mitred: (5, 5) is sqrt 2 from (4, 4).
        assert!(!near(5.0, 5.0, 1.3) && near(5.0, 5.0, 1.5));
        // Degenerate hulls: a point, a segment, nothing.
        assert!(near_convex(&[Point::new(1.0, 1.0)], Point::new(1.5, 1.0), 0.6));
        assert!(near_convex(&h[..2], Point::new(2.0, -0.5), 0.6) || near_convex(&h[..2], Point::new(4.5, 2.0), 0.6));
        assert!(!near_convex(&[], Point::new(0.0, 0.0), 10.0));
    }

    #[test]
    fn rotated_rectangle_is_recovered() {
        let r = RotatedRect { center: Point::new(50.0, 40.0), length: 30.0, width: 10.0, angle: 0.6 };
        let got = min_area_rect(&r.corners()).unwrap();
        assert!((got.center - r.center).norm() < 1e-9);
        assert!((got.length - 30.0).abs() < 1e-9 && (got.width - 10.0).abs() < 1e-9);
        assert!((got.angle - 0.6).abs() < 1e-9);
    }
}
