//! Distances from points to segments and polylines.

use crate::Point;

/// Distance from `p` to the segment `a`-`b`, and the parameter `t` in `[0, 1]` of the
/// closest point `a + t (b - a)`.
#[inline]
pub fn point_segment(p: Point, a: Point, b: Point) -> (f64, f64) {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 { ((p - a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    ((p - (a + ab * t)).norm(), t)
}

/// The closest point of a polyline to `p`: distance, segment index and parameter.
/// `closed` joins the last vertex to the first. `None` for an empty polyline.
pub fn point_polyline(p: Point, line: &[Point], closed: bool) -> Option<(f64, usize, f64)> {
    match line.len() {
        0 => None,
        1 => Some(((p - line[0]).norm(), 0, 0.0)),
        n => {
            let segs = if closed { n } else { n - 1 };
            (0..segs)
                .map(|i| {
                    let (d, t) = point_segment(p, line[i], line[(i + 1) % n]);
                    (d, i, t)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
        }
    }
}

/// Distance from `p` to a polyline (`f64::INFINITY` when it is empty).
pub fn distance_to_polyline(p: Point, line: &[Point], closed: bool) -> f64 {
    point_polyline(p, line, closed).map_or(f64::INFINITY, |r| r.0)
}

/// Symmetric Hausdorff distance between the vertex sets of `a` and the polyline `b`
/// (and back), both treated as closed when `closed`.
pub fn hausdorff(a: &[Point], b: &[Point], closed: bool) -> f64 {
    let one = |x: &[Point], y: &[Point]| x.iter().map(|&p| distance_to_polyline(p, y, closed)).fold(0.0f64, f64::max);
    one(a, b).max(one(b, a))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_and_polyline() {
        let (a, b) = (Point::new(0.0, 0.0), Point::new(10.0, 0.0));
        assert_eq!(point_segment(Point::new(5.0, 3.0), a, b), (3.0, 0.5));
        assert_eq!(point_segment(Point::new(-4.0, 3.0), a, b), (5.0, 0.0));
        let sq = [a, b, Point::new(10.0, 10.0), Point::new(0.0, 10.0)];
        assert_eq!(distance_to_polyline(Point::new(1.0, 5.0), &sq, true), 1.0);
        assert_eq!(distance_to_polyline(Point::new(1.0, 5.0), &sq, false), 5.0);
        assert_eq!(point_polyline(Point::new(0.0, 0.0), &[], true), None);
    }
}
