//! Rasterising polygons into masks and coverage maps.
//!
//! Coverage rule (exact, and the one every mask of the toolchain is made with): a pixel
//! is inside when its centre is inside the polygon under the even-odd rule; a centre
//! exactly on an edge belongs to the polygon when the edge is a left or a top edge
//! (half-open spans `[x_left, x_right)` on half-open rows `[y_min, y_max)`). So two
//! polygons sharing an edge tile the plane without a gap or a doubly covered pixel.
//! Vertices are pixel coordinates (`DESIGN.md`: origin at the top-left pixel's centre).

use crate::{Mask, Point};

/// Crossings of the polygon's edges with horizontal lines `y = y0 + k * dy`, as
/// `(k, x)` pairs sorted by line then `x`, for `k` in `0..rows`, into `out`. Rows are
/// half-open: an edge from `ya` to `yb` crosses the lines with
/// `min(ya, yb) <= y < max(ya, yb)`. Consecutive pairs of a line bound the inside
/// (even-odd); pixel `x` of line `k` is inside when `x_a <= x < x_b`.
pub fn crossings(poly: &[Point], y0: f64, dy: f64, rows: usize, out: &mut Vec<(u32, f64)>) {
    out.clear();
    let n = poly.len();
    if n < 3 || rows == 0 {
        return;
    }
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if a.y == b.y || !a.y.is_finite() || !b.y.is_finite() {
            continue; // horizontal edges never cross a half-open row
        }
        let (lo, hi) = if a.y < b.y { (a, b) } else { (b, a) };
        // First and last row index k with lo.y <= y0 + k dy < hi.y.
        let k0 = ((lo.y - y0) / dy).ceil().max(0.0);
        let k1 = (((hi.y - y0) / dy).ceil() - 1.0).min(rows as f64 - 1.0);
        if k0 > k1 {
            continue;
        }
        let slope = (hi.x - lo.x) / (hi.y - lo.y);
        for k in k0 as u32..=k1 as u32 {
            let y = y0 + f64::from(k) * dy;
            out.push((k, lo.x + (y - lo.y) * slope));
        }
    }
    out.sort_unstable_by(|p, q| p.0.cmp(&q.0).then(p.1.total_cmp(&q.1)));
}

/// Rasterises a closed polygon (any orientation, the last vertex joins the first) into a
/// new `width x height` mask with the exact coverage rule of this module.
pub fn fill_polygon(poly: &[Point], width: u32, height: u32) -> Mask {
    let mut mask = Mask::new(width, height);
    fill_polygon_mut(&mut mask, poly, true);
    mask
}

/// Sets (or, with `on = false`, clears) the pixels of `poly` in `mask`.
pub fn fill_polygon_mut(mask: &mut Mask, poly: &[Point], on: bool) {
    let (w, h) = (mask.width(), mask.height());
    let mut xs = Vec::with_capacity(2 * h as usize);
    crossings(poly, 0.0, 1.0, h as usize, &mut xs);
    let value = u8::from(on);
    let data = mask.as_raw_mut();
    for pair in xs.chunks_exact(2) {
        let ((row, xa), (row_b, xb)) = (pair[0], pair[1]);
        debug_assert_eq!(row, row_b, "even-odd crossings pair up within a row");
        // Pixel x is in when xa <= x < xb.
        let x0 = xa.ceil().max(0.0);
        let x1 = (xb.ceil() - 1.0).min(f64::from(w) - 1.0);
        if x0 > x1 {
            continue;
        }
        let base = row as usize * w as usize;
        data[base + x0 as usize..=base + x1 as usize].fill(value);
    }
}

/// Anti-aliased coverage of a closed polygon: for every pixel the fraction of its square
/// inside the polygon (even-odd), estimated on `sub` evenly spaced scanlines per pixel
/// row with exact horizontal spans. Returned row-major, `width * height` values in
/// `[0, 1]`. Used for rendering; masks use [`fill_polygon`].
pub fn coverage(poly: &[Point], width: u32, height: u32, sub: u32) -> Vec<f32> {
    let mut cov = vec![0f32; width as usize * height as usize];
    add_coverage(&mut cov, width, height, poly, sub);
    cov
}

/// Adds the coverage of `poly` to `cov` (see [`coverage`]); values can exceed 1 where
/// polygons overlap, so callers clamp when they mix several.
pub fn add_coverage(cov: &mut [f32], width: u32, height: u32, poly: &[Point], sub: u32) {
    let sub = sub.max(1);
    let dy = 1.0 / f64::from(sub);
    let y0 = -0.5 + dy / 2.0;
    let rows = (height * sub) as usize;
    let mut xs = Vec::with_capacity(4 * rows.min(4096));
    crossings(poly, y0, dy, rows, &mut xs);
    let wgt = 1.0 / sub as f32;
    let wf = f64::from(width);
    for pair in xs.chunks_exact(2) {
        let ((k, xa), (_, xb)) = (pair[0], pair[1]);
        let row = (k / sub) as usize * width as usize;
        // Pixel x covers [x - 0.5, x + 0.5); shift so pixel x covers [x, x + 1).
        let (a, b) = ((xa + 0.5).clamp(0.0, wf), (xb + 0.5).clamp(0.0, wf));
        if b <= a {
            continue;
        }
        let (ia, ib) = (a.floor() as usize, b.floor() as usize);
        if ia == ib {
            cov[row + ia] += wgt * (b - a) as f32;
            continue;
        }
        cov[row + ia] += wgt * (ia as f64 + 1.0 - a) as f32;
        for c in &mut cov[row + ia + 1..row + ib] {
            *c += wgt;
        }
        if ib < width as usize {
            cov[row + ib] += wgt * (b - ib as f64) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<Point> {
        vec![Point::new(x0, y0), Point::new(x1, y0), Point::new(x1, y1), Point::new(x0, y1)]
    }

    #[test]
    fn integer_rectangle_covers_top_left_centres_only() {
        // [1, 4) x [2, 5) in centre coordinates: columns 1..=3, rows 2..=4.
        let m = fill_polygon(&rect(1.0, 2.0, 4.0, 5.0), 8, 8);
        assert_eq!(m.area(), 9);
        assert!(m.get(1, 2) && m.get(3, 4) && !m.get(4, 4) && !m.get(3, 5));
    }

    #[test]
    fn shared_edges_tile_without_gap_or_overlap() {
        let a = fill_polygon(&[Point::new(0.3, 0.2), Point::new(9.7, 3.1), Point::new(2.2, 9.4)], 12, 12);
        let b = fill_polygon(&[Point::new(9.7, 3.1), Point::new(11.0, 11.0), Point::new(2.2, 9.4)], 12, 12);
        let whole = fill_polygon(
            &[Point::new(0.3, 0.2), Point::new(9.7, 3.1), Point::new(11.0, 11.0), Point::new(2.2, 9.4)],
            12,
            12,
        );
        assert_eq!(a.and(&b).area(), 0);
        assert_eq!(a.or(&b), whole);
    }

    #[test]
    fn orientation_does_not_matter_and_clipping_is_safe() {
        let mut p = rect(-5.0, -5.0, 20.0, 3.5);
        let a = fill_polygon(&p, 10, 10);
        p.reverse();
        assert_eq!(a, fill_polygon(&p, 10, 10));
        assert_eq!(a.area(), 10 * 4);
    }

    #[test]
    fn coverage_integrates_to_area() {
        let tri = [Point::new(2.1, 1.3), Point::new(30.4, 6.7), Point::new(12.9, 25.2)];
        let cov = coverage(&tri, 40, 40, 16);
        let area = crate::polygon::area(&tri).abs();
        let sum: f32 = cov.iter().sum();
        assert!((f64::from(sum) - area).abs() < 0.02 * area, "{sum} vs {area}");
        assert!(cov.iter().all(|&c| (0.0..=1.0001).contains(&c)));
    }
}
