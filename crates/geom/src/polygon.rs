//! Measures and resampling of closed polygons (the last vertex joins the first).

use crate::{GeomError, Point, Vector};

/// Signed shoelace area. Positive for a polygon that runs clockwise on screen (`v` down).
pub fn area(poly: &[Point]) -> f64 {
    let n = poly.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        s += a.x * b.y - b.x * a.y;
    }
    s / 2.0
}

/// Whether the polygon runs clockwise as seen on screen (positive [`area`]).
pub fn is_clockwise(poly: &[Point]) -> bool {
    area(poly) > 0.0
}

/// Area centroid of a simple polygon.
pub fn centroid(poly: &[Point]) -> Result<Point, GeomError> {
    let n = poly.len();
    if n < 3 {
        return Err(GeomError::TooFewVertices(n));
    }
    // Relative to the first vertex, for precision far from the origin.
    let o = poly[0].coords;
    let (mut a2, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (p, q) = (poly[i].coords - o, poly[(i + 1) % n].coords - o);
        let cross = p.x * q.y - q.x * p.y;
        a2 += cross;
        cx += (p.x + q.x) * cross;
        cy += (p.y + q.y) * cross;
    }
    if a2.abs() < 1e-12 {
        return Err(GeomError::Degenerate);
    }
    Ok(Point::new(cx / (3.0 * a2) + o.x, cy / (3.0 * a2) + o.y))
}

/// Perimeter of the closed polygon.
pub fn perimeter(poly: &[Point]) -> f64 {
    let n = poly.len();
    (0..n).map(|i| (poly[(i + 1) % n] - poly[i]).norm()).sum()
}

/// Axis-aligned bounds `[x_min, y_min, x_max, y_max]`; `None` for no vertices.
pub fn bounds(poly: &[Point]) -> Option<[f64; 4]> {
    let first = poly.first()?;
    Some(poly.iter().fold([first.x, first.y, first.x, first.y], |b, p| {
        [b[0].min(p.x), b[1].min(p.y), b[2].max(p.x), b[3].max(p.y)]
    }))
}

/// Even-odd point-in-polygon test (a point on an edge may go either way).
pub fn contains(poly: &[Point], p: Point) -> bool {
    let n = poly.len();
    let mut inside = false;
    let mut j = n.wrapping_sub(1);
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Resamples a closed polygon at `n` points evenly spaced along its perimeter,
/// starting at its first vertex.
pub fn resample_closed(poly: &[Point], n: usize) -> Result<Vec<Point>, GeomError> {
    if poly.len() < 3 {
        return Err(GeomError::TooFewVertices(poly.len()));
    }
    let total = perimeter(poly);
    if total <= 0.0 || n == 0 {
        return Err(GeomError::Degenerate);
    }
    let step = total / n as f64;
    let mut out = Vec::with_capacity(n);
    let (mut seg, mut seg_start) = (0usize, 0.0f64);
    let m = poly.len();
    for k in 0..n {
        let s = k as f64 * step;
        loop {
            let len = (poly[(seg + 1) % m] - poly[seg]).norm();
            if s <= seg_start + len || seg + 1 >= m {
                let t = if len > 0.0 { ((s - seg_start) / len).clamp(0.0, 1.0) } else { 0.0 };
                out.push(poly[seg] + (poly[(seg + 1) % m] - poly[seg]) * t);
                break;
            }
            seg_start += len;
            seg += 1;
        }
    }
    Ok(out)
}

/// Outward unit normals at the vertices of a closed polygon (the average of the two
/// adjacent edges' normals), whichever way it runs.
pub fn vertex_normals(poly: &[Point]) -> Vec<Vector> {
    let n = poly.len();
    // For a clockwise-on-screen polygon (positive area), the outward normal of edge
    // direction (dx, dy) is (dy, -dx) in v-down coordinates.
    let sign = if is_clockwise(poly) { 1.0 } else { -1.0 };
    (0..n)
        .map(|i| {
            let t = poly[(i + 1) % n] - poly[(i + n - 1) % n];
            let nv = Vector::new(t.y, -t.x) * sign;
            let len = nv.norm();
            if len > 0.0 { nv / len } else { Vector::zeros() }
        })
        .collect()
}

/// Cumulative arc length at each vertex (0 at the first), and the perimeter.
pub fn arc_lengths(poly: &[Point]) -> (Vec<f64>, f64) {
    let n = poly.len();
    let mut s = Vec::with_capacity(n);
    let mut acc = 0.0;
    for i in 0..n {
        s.push(acc);
        acc += (poly[(i + 1) % n] - poly[i]).norm();
    }
    (s, acc)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Vec<Point> {
        // Clockwise on screen: right along the top, down the right side.
        vec![Point::new(0.0, 0.0), Point::new(2.0, 0.0), Point::new(2.0, 2.0), Point::new(0.0, 2.0)]
    }

    #[test]
    fn area_sign_follows_screen_orientation() {
        let mut sq = square();
        assert_eq!(area(&sq), 4.0);
        assert!(is_clockwise(&sq));
        sq.reverse();
        assert_eq!(area(&sq), -4.0);
    }

    #[test]
    fn centroid_and_perimeter() {
        let c = centroid(&square()).unwrap();
        assert!((c - Point::new(1.0, 1.0)).norm() < 1e-12);
        assert_eq!(perimeter(&square()), 8.0);
        let line = [Point::new(0.0, 0.0), Point::new(1.0, 1.0), Point::new(2.0, 2.0)];
        assert_eq!(centroid(&line), Err(GeomError::Degenerate));
    }

    #[test]
    fn normals_point_outward_either_way() {
        for rev in [false, true] {
            let mut sq = square();
            if rev {
                sq.reverse();
            }
            let c = Point::new(1.0, 1.0);
            for (p, n) in sq.iter().zip(vertex_normals(&sq)) {
                assert!((p - c).dot(&n) > 0.0);
            }
        }
    }

    #[test]
    fn resample_is_even() {
        let r = resample_closed(&square(), 16).unwrap();
        assert_eq!(r.len(), 16);
        for i in 0..16 {
            let d = (r[(i + 1) % 16] - r[i]).norm();
            assert!((d - 0.5).abs() < 1e-9, "{d}");
        }
        assert!(contains(&square(), Point::new(1.0, 1.5)));
        assert!(!contains(&square(), Point::new(3.0, 1.0)));
    }
}
