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

/// Scratch space for [`Overlap::score`]: crossings bucketed by row (a counting sort, so
/// no comparison sort over all of them), reused across calls.
#[derive(Debug, Default)]
pub struct Scratch {
    raw: Vec<(u32, f64)>,
    counts: Vec<u32>,
    next: Vec<u32>,
    sorted: Vec<(u32, f64)>,
}

impl Scratch {
    /// The same crossings as `geom::raster::crossings` (unit rows from `y0`), sorted.
    fn crossings(&mut self, poly: &[Point], y0: f64, rows: usize) {
        self.raw.clear();
        let n = poly.len();
        for i in 0..n {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            if a.y == b.y {
                continue;
            }
            let (lo, hi) = if a.y < b.y { (a, b) } else { (b, a) };
            let k0 = ceil(lo.y - y0).max(0.0);
            let k1 = (ceil(hi.y - y0) - 1.0).min(rows as f64 - 1.0);
            if k0 > k1 {
                continue;
            }
            let slope = (hi.x - lo.x) / (hi.y - lo.y);
            for k in k0 as u32..=k1 as u32 {
                self.raw.push((k, lo.x + (y0 + f64::from(k) - lo.y) * slope));
            }
        }
        self.counts.clear();
        self.counts.resize(rows + 1, 0);
        for &(k, _) in &self.raw {
            self.counts[k as usize + 1] += 1;
        }
        for k in 0..rows {
            self.counts[k + 1] += self.counts[k];
        }
        self.sorted.clear();
        self.sorted.resize(self.raw.len(), (0, 0.0));
        self.next.clear();
        self.next.extend_from_slice(&self.counts);
        for &(k, x) in &self.raw {
            let slot = &mut self.next[k as usize];
            self.sorted[*slot as usize] = (k, x);
            *slot += 1;
        }
        for k in 0..rows {
            let row = &mut self.sorted[self.counts[k] as usize..self.counts[k + 1] as usize];
            if row.len() > 2 {
                row.sort_unstable_by(|p, q| p.1.total_cmp(&q.1));
            } else if row.len() == 2 && row[0].1 > row[1].1 {
                row.swap(0, 1);
            }
        }
    }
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

    /// Scores a polygon in pixel coordinates; `buf` is scratch space reused across calls.
    pub fn score(&self, poly: &[Point], buf: &mut Scratch) -> Score {
        let Some(b) = geom::polygon::bounds(poly) else {
            return Score { inter: 0, nom: 0, burr: self.area };
        };
        let y0 = ceil(b[1]);
        let rows = (ceil(b[3]) - y0).max(0.0) as usize;
        buf.crossings(poly, y0, rows);
        let buf = &buf.sorted;
        let [bx0, by0, bx1, by1] = self.bbox;
        let bw = (bx1 - bx0 + 2) as usize;
        let (mut inter, mut nom) = (0u64, 0u64);
        for pair in buf.chunks_exact(2) {
            let ((k, xa), (_, xb)) = (pair[0], pair[1]);
            let (x0, x1) = (ceil(xa) as i64, ceil(xb) as i64 - 1);
            if x1 < x0 {
                continue;
            }
            nom += (x1 - x0 + 1) as u64;
            let row = y0 as i64 + i64::from(k);
            if row < by0 || row > by1 {
                continue;
            }
            let (c0, c1) = (x0.max(bx0) - bx0, x1.min(bx1) - bx0);
            if c1 >= c0 {
                let base = (row - by0) as usize * bw;
                inter += u64::from(self.prefix[base + c1 as usize + 1] - self.prefix[base + c0 as usize]);
            }
        }
        Score { inter, nom, burr: self.area }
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
        let s = o.score(&poly, &mut Scratch::default());
        let drawn = geom::raster::fill_polygon(&poly, 32, 32);
        assert_eq!(s.inter, drawn.and(&mask).area());
        // The polygon reaches outside the image: its full area counts.
        assert!(s.nom > drawn.area());
        let inside = [Point::new(2.0, 2.0), Point::new(20.0, 2.0), Point::new(20.0, 20.0), Point::new(2.0, 20.0)];
        assert_eq!(o.score(&inside, &mut Scratch::default()).nom, geom::raster::fill_polygon(&inside, 32, 32).area());
    }
}
