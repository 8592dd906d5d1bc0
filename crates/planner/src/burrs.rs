//! Alg. 1, lines 8-9: the material outside the fitted template, split into burrs and
//! filtered to the thick parts.
//!
//! The paper takes `A_burr XOR A_nom`; only the part outside the template is material
//! to cut (the part of the template outside the mask is a clamp's bite or a
//! segmentation gap, never a burr), so this keeps `A_burr \ A_nom`. Its thickest
//! regions are found on the *height profile* along the fitted outline: at every vertex,
//! how far the mask stands out along the outward normal. A burr is a run of vertices
//! standing out by at least `low_px` that reaches `min_height_px` somewhere
//! (hysteresis): thin slivers left by a fit a pixel off never reach the high threshold,
//! and they cannot join two burrs into one region as connected components would. No
//! opening, which would erase 2-3 px burrs.

use geom::{Mask, Point, raster};

/// Settings of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BurrConfig {
    /// A burr reaches at least this height above the fitted outline, pixels.
    pub min_height_px: f64,
    /// Its extent: where it stands out by at least this much, pixels.
    pub low_px: f64,
    /// Least area, pixels.
    pub min_area_px: u64,
    /// Heights are searched up to this far, pixels.
    pub max_height_px: f64,
}

impl Default for BurrConfig {
    fn default() -> Self {
        Self { min_height_px: 2.0, low_px: 1.0, min_area_px: 30, max_height_px: 25.0 }
    }
}

/// One burr found.
#[derive(Debug, Clone)]
pub struct FoundBurr {
    /// Its pixels `(x, y)`.
    pub pixels: Vec<(u32, u32)>,
    /// Largest height above the fitted outline, pixels.
    pub height_px: f64,
    /// Indices into the outline of the vertices under the burr, in clockwise order.
    pub under: Vec<usize>,
}

/// Height of the mask above each vertex of the outline along its outward normal, in
/// steps of a quarter pixel, pixels.
pub fn height_profile(mask: &Mask, outline: &[Point], max_px: f64) -> Vec<f64> {
    let normals = geom::polygon::vertex_normals(outline);
    let step = 0.25;
    outline
        .iter()
        .zip(&normals)
        .map(|(v, n)| {
            // The outline lies on the pixel boundary: start half a pixel out.
            let mut h = 0.0;
            let mut t = step;
            while t <= max_px {
                let q = v + n * t;
                if !mask.get(q.x.round() as i64, q.y.round() as i64) {
                    break;
                }
                h = t;
                t += step;
            }
            h
        })
        .collect()
}

/// Finds the burrs of `mask` outside the fitted `outline` (clockwise, about one vertex a
/// pixel). Returns the burrs in clockwise order of their first vertex, and A_nom.
pub fn find_burrs(mask: &Mask, outline: &[Point], cfg: &BurrConfig) -> (Vec<FoundBurr>, Mask) {
    let nominal = raster::fill_polygon(outline, mask.width(), mask.height());
    let outside = mask.and_not(&nominal);
    let heights = height_profile(mask, outline, cfg.max_height_px);
    let n = outline.len();
    let mut found = Vec::new();
    for run in runs(&heights.iter().map(|&h| h >= cfg.low_px).collect::<Vec<_>>()) {
        let peak = run.iter().map(|&i| heights[i]).fold(0.0, f64::max);
        if peak < cfg.min_height_px {
            continue;
        }
        // The burr's pixels: outside pixels closest to a vertex of the run, within its
        // height (plus a pixel) of it. Candidates come from the run's bounding box.
        let pts: Vec<Point> = run.iter().map(|&i| outline[i]).collect();
        let b = geom::polygon::bounds(&pts).unwrap_or([0.0; 4]);
        let pad = peak + 2.0;
        let (x0, y0) = ((b[0] - pad).floor().max(0.0) as u32, (b[1] - pad).floor().max(0.0) as u32);
        let (x1, y1) =
            (((b[2] + pad).ceil() as u32).min(mask.width() - 1), ((b[3] + pad).ceil() as u32).min(mask.height() - 1));
        let in_run: std::collections::HashSet<usize> = run.iter().copied().collect();
        let mut pixels = Vec::new();
        for y in y0..=y1 {
            for x in x0..=x1 {
                if !outside.get(i64::from(x), i64::from(y)) {
                    continue;
                }
                let p = Point::new(f64::from(x), f64::from(y));
                // Nearest vertex of the whole outline (searched around the run).
                let (mut best, mut bd) = (usize::MAX, f64::MAX);
                let margin = (pad as usize).max(4);
                let first = (run[0] + n - margin) % n;
                for k in 0..run.len() + 2 * margin {
                    let i = (first + k) % n;
                    let d = (outline[i] - p).norm_squared();
                    if d < bd {
                        (best, bd) = (i, d);
                    }
                }
                if in_run.contains(&best) && bd.sqrt() <= heights[best] + 1.0 {
                    pixels.push((x, y));
                }
            }
        }
        if (pixels.len() as u64) >= cfg.min_area_px {
            found.push(FoundBurr { pixels, height_px: peak, under: run });
        }
    }
    found.sort_by_key(|b| b.under[0]);
    (found, nominal)
}

/// Every maximal run of `true` on a ring, as indices in order (a run may wrap past the
/// end).
fn runs(flags: &[bool]) -> Vec<Vec<usize>> {
    let n = flags.len();
    if n == 0 || !flags.iter().any(|&f| f) {
        return Vec::new();
    }
    if flags.iter().all(|&f| f) {
        return vec![(0..n).collect()];
    }
    let first_false = flags.iter().position(|&f| !f).unwrap_or(0);
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for k in 1..=n {
        let i = (first_false + k) % n;
        if flags[i] {
            cur.push(i);
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_wrap_round_the_ring() {
        assert_eq!(runs(&[true, false, true, true, false, true]), vec![vec![2, 3], vec![5, 0]]);
        assert_eq!(runs(&[false, true, true, true, false, false]), vec![vec![1, 2, 3]]);
        assert!(runs(&[false; 4]).is_empty());
        assert_eq!(runs(&[true; 3]), vec![vec![0, 1, 2]]);
    }
}
