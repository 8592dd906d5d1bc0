//! Fast overlap of a polygon with a mask: P.O.A. (eq. 2) and IoU without drawing.
//!
//! The polygon is scan-converted with the exact coverage rule of `geom::raster`, and
//! each span's overlap with the mask is read from per-row prefix sums, so one evaluation
//! costs a pass over the polygon's edges plus one lookup a span, whatever the area.

use geom::{Mask, Point};

/// A mask prepared for overlap queries.
pub struct Overlap {
    /// The foreground's bounding box `[x0, y0, x1, y1]` (inclusive); nothing outside.
    bbox: [i64; 4],
    /// Per bounding-box row, `x1 - x0 + 2` running counts of foreground pixels.
    prefix: Vec<u32>,
    area: u64,
}

/// The overlap of one polygon with the mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// `|A_burr ∩ A_nom|`.
    pub inter: u64,
    /// `|A_nom|`, pixels inside the polygon (also outside the image).
    pub nom: u64,
    /// `|A_burr|`.
    pub burr: u64,
}

impl Score {
    /// P.O.A. = `|A_burr ∩ A_nom| / |A_nom|` (0 for an empty polygon).
    pub fn poa(&self) -> f64 {
        if self.nom == 0 { 0.0 } else { self.inter as f64 / self.nom as f64 }
    }

    /// Intersection over union.
    pub fn iou(&self) -> f64 {
        let union = self.nom + self.burr - self.inter;
        if union == 0 { 0.0 } else { self.inter as f64 / union as f64 }
    }
}

/// `ceil` without a libm call (x86-64's baseline has no rounding instruction): exact
/// for `|x| < 2^52`.
#[inline(always)]
fn ceil(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t < x { t + 1.0 } else { t }
}

impl Overlap {
    /// Prepares `mask` (A_burr).
    pub fn new(mask: &Mask) -> Self {
        let Some([x0, y0, x1, y1]) = mask.bounds() else {
            return Self { bbox: [0, 0, -1, -1], prefix: Vec::new(), area: 0 };
        };
        let (w, bw) = (mask.width() as usize, (x1 - x0 + 2) as usize);
        let mut prefix = vec![0u32; bw * (y1 - y0 + 1) as usize];
        let mut area = 0u64;
        for (r, y) in (y0..=y1).enumerate() {
            let row = &mask.as_raw()[y as usize * w + x0 as usize..=y as usize * w + x1 as usize];
            let p = &mut prefix[r * bw..(r + 1) * bw];
            for (x, &v) in row.iter().enumerate() {
                p[x + 1] = p[x] + u32::from(v);
            }
            area += u64::from(p[bw - 1]);
        }
        Self { bbox: [i64::from(x0), i64::from(y0), i64::from(x1), i64::from(y1)], prefix, area }
    }

    /// Scores a simple polygon in pixel coordinates (any orientation).
    ///
    /// No crossings are sorted: on every row the inside spans are `[x_in, x_out)`, and for
    /// a simple polygon the edges that enter run the opposite way (up or down) to those
    /// that leave, so a row's pixels are `sum(sign * ceil(x))` and its overlap with the
    /// mask `sum(sign * P(ceil(x)))`, `P(X)` the mask pixels left of `X`, over all
    /// crossings, `sign` the edge's vertical direction. The sums come out as plus or minus
    /// the true values, whichever way the polygon runs.
    pub fn score(&self, poly: &[Point]) -> Score {
        let [bx0, by0, bx1, by1] = self.bbox;
        let bw = (bx1 - bx0 + 2) as usize;
        let last = bw as i64 - 1;
        let (mut inter, mut nom) = (0i64, 0i64);
        let Some(&first) = poly.last() else { return Score { inter: 0, nom: 0, burr: self.area } };
        let mut a = first;
        for &b in poly {
            let (lo, hi, sign) = if a.y < b.y { (a, b, 1i64) } else { (b, a, -1i64) };
            a = b;
            if lo.y == hi.y {
                continue;
            }
            let (r0, r1) = (ceil(lo.y) as i64, ceil(hi.y) as i64 - 1);
            if r1 < r0 {
                continue;
            }
            let slope = (hi.x - lo.x) / (hi.y - lo.y);
            let mut x = lo.x + (r0 as f64 - lo.y) * slope;
            // Rows outside the mask's box count towards |A_nom| only.
            let (m0, m1) = (r0.max(by0), r1.min(by1));
            let (mut row_sum, mut hit) = (0i64, 0i64);
            for _ in r0..m0.min(r1 + 1) {
                row_sum += ceil(x) as i64;
                x += slope;
            }
            if m0 <= m1 {
                let rows = &self.prefix[(m0 - by0) as usize * bw..(m1 - by0 + 1) as usize * bw];
                for chunk in rows.chunks_exact(bw) {
                    let cx = ceil(x) as i64;
                    row_sum += cx;
                    hit += i64::from(chunk[(cx - bx0).clamp(0, last) as usize]);
                    x += slope;
                }
            }
            for _ in m1.max(m0 - 1) + 1..=r1 {
                row_sum += ceil(x) as i64;
                x += slope;
            }
            nom += sign * row_sum;
            inter += sign * hit;
        }
        Score { inter: inter.unsigned_abs(), nom: nom.unsigned_abs(), burr: self.area }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_rasterised_overlap() {
        let poly = [Point::new(-5.0, 3.2), Point::new(30.5, 8.1), Point::new(12.3, 45.0)];
        let mut mask = Mask::new(32, 32);
        for y in 0..32 {
            for x in 0..32 {
                mask.set(x, y, (x * 7 + y * 3) % 5 < 2);
            }
        }
        let o = Overlap::new(&mask);
        let s = o.score(&poly);
        let drawn = geom::raster::fill_polygon(&poly, 32, 32);
        assert_eq!(s.inter, drawn.and(&mask).area());
        // The polygon reaches outside the image: its full area counts.
        assert!(s.nom > drawn.area());
        let inside = [Point::new(2.0, 2.0), Point::new(20.0, 2.0), Point::new(20.0, 20.0), Point::new(2.0, 20.0)];
        assert_eq!(o.score(&inside).nom, geom::raster::fill_polygon(&inside, 32, 32).area());
        let mut rev = inside;
        rev.reverse();
        assert_eq!(o.score(&rev), o.score(&inside));
    }

    #[test]
    fn rows_above_below_and_inside_a_small_masks_box_count_exactly() {
        // A mask whose box covers rows 10-19 only; polygons reaching above, below and
        // through it, each checked against drawing it.
        let mut mask = Mask::new(40, 40);
        for y in 10..20 {
            for x in 5..30 {
                mask.set(x, y, (x + 2 * y) % 3 != 0);
            }
        }
        let o = Overlap::new(&mask);
        let polys: [&[Point]; 4] = [
            &[Point::new(1.3, 0.4), Point::new(35.2, 4.6), Point::new(20.7, 38.9)],
            &[Point::new(2.5, 2.5), Point::new(30.5, 3.0), Point::new(31.0, 8.9), Point::new(2.0, 9.4)],
            &[Point::new(3.1, 25.0), Point::new(33.3, 22.2), Point::new(18.0, 37.5)],
            &[Point::new(8.2, 12.3), Point::new(26.6, 11.1), Point::new(25.0, 18.8), Point::new(6.0, 33.0)],
        ];
        for poly in polys {
            let drawn = geom::raster::fill_polygon(poly, 40, 40);
            let s = o.score(poly);
            assert_eq!((s.inter, s.nom), (drawn.and(&mask).area(), drawn.area()), "{poly:?}");
        }
    }
}
