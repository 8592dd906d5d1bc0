//! Alg. 1, lines 8-9: the material outside the fitted template, split into burrs and
//! filtered to the thick parts.
//!
//! The paper takes `A_burr XOR A_nom`; only the part outside the template is material
//! to cut (the part of the template outside the mask is a clamp's bite or a
//! segmentation gap, never a burr), so this keeps `A_burr \ A_nom`. Its 8-connected
//! components are candidate burrs; the filter keeps those that stand out of the fitted
//! outline by at least `min_height_px` (the thickest regions), measured as the largest
//! distance of their pixels from the outline, not by an opening, which would erase 2-3
//! px burrs.

use geom::{Mask, Point, contour, distance, raster};

/// Settings of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BurrConfig {
    /// Least height above the fitted outline, pixels.
    pub min_height_px: f64,
    /// Least area, pixels.
    pub min_area_px: u64,
    /// A nominal vertex lies under a burr when a burr pixel is this close, pixels.
    pub reach_px: f64,
}

impl Default for BurrConfig {
    fn default() -> Self {
        Self { min_height_px: 2.0, min_area_px: 5, reach_px: 1.5 }
    }
}

/// One burr found.
#[derive(Debug, Clone)]
pub struct FoundBurr {
    /// Its pixels `(x, y)`.
    pub pixels: Vec<(u32, u32)>,
    /// Largest distance of a pixel from the fitted outline, pixels.
    pub height_px: f64,
    /// Indices into the outline of the vertices under the burr, in clockwise order.
    pub under: Vec<usize>,
}

/// Finds the burrs of `mask` outside the fitted `outline` (clockwise, about one vertex a
/// pixel). Returns the burrs in clockwise order of their first vertex, and A_nom.
pub fn find_burrs(mask: &Mask, outline: &[Point], cfg: &BurrConfig) -> (Vec<FoundBurr>, Mask) {
    let nominal = raster::fill_polygon(outline, mask.width(), mask.height());
    let outside = mask.and_not(&nominal);
    let (labels, comps) = contour::components(&outside);
    let w = mask.width() as usize;
    let mut pixels: Vec<Vec<(u32, u32)>> = vec![Vec::new(); comps.len()];
    for (i, &l) in labels.iter().enumerate() {
        if l > 0 {
            pixels[l as usize - 1].push(((i % w) as u32, (i / w) as u32));
        }
    }
    let n = outline.len();
    let mut found = Vec::new();
    for px in pixels {
        if (px.len() as u64) < cfg.min_area_px {
            continue;
        }
        // Vertices under the burr: a burr pixel within reach.
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for &(x, y) in &px {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        // A local grid of the burr grown by the reach, to look vertices up in.
        let reach = cfg.reach_px;
        let pad = reach.ceil() as i64 + 1;
        let (gx, gy) = (i64::from(x0) - pad, i64::from(y0) - pad);
        let (gw, gh) = ((i64::from(x1) + pad - gx + 1) as u32, (i64::from(y1) + pad - gy + 1) as u32);
        let mut grid = Mask::new(gw, gh);
        for &(x, y) in &px {
            grid.fill_disc(Point::new((i64::from(x) - gx) as f64, (i64::from(y) - gy) as f64), reach);
        }
        let near: Vec<bool> = outline
            .iter()
            .map(|v| {
                // The vertex is within reach of a burr pixel centre when a pixel of the
                // grown burr is within half a pixel of it: test the nearest one.
                grid.get((v.x - gx as f64).round() as i64, (v.y - gy as f64).round() as i64)
            })
            .collect();
        let under = longest_cyclic_run(&near);
        if under.is_empty() {
            continue;
        }
        // Height: the farthest pixel from the outline under the burr (with a margin of
        // vertices either side).
        let margin = 10;
        let start = (under[0] + n - margin) % n;
        let span: Vec<Point> = (0..under.len() + 2 * margin).map(|k| outline[(start + k) % n]).collect();
        let height_px = px
            .iter()
            .map(|&(x, y)| distance::distance_to_polyline(Point::new(f64::from(x), f64::from(y)), &span, false))
            .fold(0.0, f64::max);
        if height_px >= cfg.min_height_px {
            found.push(FoundBurr { pixels: px, height_px, under });
        }
    }
    found.sort_by_key(|b| b.under[0]);
    (found, nominal)
}

/// The longest run of `true` on a ring, as indices in order (wrapping past the end).
fn longest_cyclic_run(flags: &[bool]) -> Vec<usize> {
    let n = flags.len();
    if n == 0 || !flags.iter().any(|&f| f) {
        return Vec::new();
    }
    if flags.iter().all(|&f| f) {
        return (0..n).collect();
    }
    // Start just after a false, so no run wraps.
    let first_false = flags.iter().position(|&f| !f).unwrap_or(0);
    let (mut best, mut cur): (Vec<usize>, Vec<usize>) = (Vec::new(), Vec::new());
    for k in 1..=n {
        let i = (first_false + k) % n;
        if flags[i] {
            cur.push(i);
        } else {
            if cur.len() > best.len() {
                best = std::mem::take(&mut cur);
            }
            cur.clear();
        }
    }
    if cur.len() > best.len() {
        best = cur;
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_wrap_round_the_ring() {
        assert_eq!(longest_cyclic_run(&[true, false, true, false, false, true]), vec![5, 0]);
        assert_eq!(longest_cyclic_run(&[false, true, true, true, false, true]), vec![1, 2, 3]);
        assert!(longest_cyclic_run(&[false; 4]).is_empty());
    }
}
