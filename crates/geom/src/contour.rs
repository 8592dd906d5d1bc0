//! Outer contours of binary masks (8-connected Moore-neighbour tracing).
//!
//! A contour is the ordered, closed chain of boundary pixel centres of one 8-connected
//! component, clockwise on screen, starting at the component's top-most, then left-most
//! pixel; the last point joins the first. Holes are ignored: this is OpenCV's
//! `RETR_EXTERNAL` with `CHAIN_APPROX_NONE`.

use crate::{GeomError, Mask, Point};

/// Neighbour offsets, clockwise on screen starting east.
const DIRS: [(i64, i64); 8] = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)];

fn dir_of(dx: i64, dy: i64) -> usize {
    DIRS.iter().position(|&d| d == (dx, dy)).unwrap_or(4)
}

/// Traces the outer boundary of the component that contains `start`, which must be its
/// top-most, then left-most pixel (so its west neighbour is background).
pub fn trace_from(mask: &Mask, start: (i64, i64)) -> Vec<[i64; 2]> {
    let mut out = vec![[start.0, start.1]];
    let mut p = start;
    let mut back = 4usize; // the west neighbour is background
    let mut first_move: Option<(i64, i64)> = None;
    loop {
        // Search clockwise from the background neighbour.
        let mut found = None;
        for k in 1..=8 {
            let d = (back + k) % 8;
            let q = (p.0 + DIRS[d].0, p.1 + DIRS[d].1);
            if mask.get(q.0, q.1) {
                let prev = (back + k - 1) % 8;
                let b = (p.0 + DIRS[prev].0, p.1 + DIRS[prev].1);
                found = Some((q, b));
                break;
            }
        }
        let Some((q, b)) = found else {
            return out; // an isolated pixel
        };
        if p == start {
            match first_move {
                None => first_move = Some(q),
                Some(f) if f == q => {
                    out.pop(); // the start was pushed again on arrival
                    return out;
                }
                Some(_) => {}
            }
        }
        back = dir_of(b.0 - q.0, b.1 - q.1);
        p = q;
        out.push([p.0, p.1]);
    }
}

/// One 8-connected component: its pixel count and its first pixel in raster order
/// (top-most, then left-most).
pub type Component = (u64, (i64, i64));

/// 8-connected component labels (0 background, 1.. in raster order of first pixel) and
/// each component's size and first pixel.
pub fn components(mask: &Mask) -> (Vec<u32>, Vec<Component>) {
    let (w, h) = (mask.width() as i64, mask.height() as i64);
    let mut labels = vec![0u32; (w * h) as usize];
    let mut info = Vec::new();
    let mut stack = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            if labels[i] != 0 || !mask.get(x, y) {
                continue;
            }
            let id = info.len() as u32 + 1;
            labels[i] = id;
            stack.push((x, y));
            let mut size = 0u64;
            while let Some((cx, cy)) = stack.pop() {
                size += 1;
                for (dx, dy) in DIRS {
                    let (nx, ny) = (cx + dx, cy + dy);
                    if mask.get(nx, ny) {
                        let j = (ny * w + nx) as usize;
                        if labels[j] == 0 {
                            labels[j] = id;
                            stack.push((nx, ny));
                        }
                    }
                }
            }
            info.push((size, (x, y)));
        }
    }
    (labels, info)
}

/// Outer contour of the largest 8-connected component (ties: the first in raster order).
pub fn outer_contour(mask: &Mask) -> Result<Vec<Point>, GeomError> {
    let (_, info) = components(mask);
    let best = info
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.0.cmp(&b.1.0).then(b.0.cmp(&a.0)))
        .map(|(_, c)| c.1)
        .ok_or(GeomError::EmptyMask)?;
    Ok(to_points(&trace_from(mask, best)))
}

/// Outer contour of the component holding the mask's first foreground pixel in raster
/// order: for a mask known to hold one component (a cleaned sole), the same as
/// [`outer_contour`] without labelling the image.
pub fn outer_contour_first(mask: &Mask) -> Result<Vec<Point>, GeomError> {
    let w = mask.width() as usize;
    let i = mask.as_raw().iter().position(|&v| v != 0).ok_or(GeomError::EmptyMask)?;
    Ok(to_points(&trace_from(mask, ((i % w) as i64, (i / w) as i64))))
}

/// Outer contours of every 8-connected component, in raster order of their first pixel.
pub fn outer_contours(mask: &Mask) -> Vec<Vec<Point>> {
    let (_, info) = components(mask);
    info.iter().map(|&(_, s)| to_points(&trace_from(mask, s))).collect()
}

fn to_points(px: &[[i64; 2]]) -> Vec<Point> {
    px.iter().map(|p| Point::new(p[0] as f64, p[1] as f64)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::polygon;

    #[test]
    fn square_is_traced_clockwise_from_top_left() {
        let mut m = Mask::new(6, 6);
        for y in 1..4 {
            for x in 2..5 {
                m.set(x, y, true);
            }
        }
        let c = outer_contour(&m).unwrap();
        assert_eq!(c.len(), 8);
        assert_eq!(c[0], Point::new(2.0, 1.0));
        assert_eq!(c[1], Point::new(3.0, 1.0));
        assert!(polygon::is_clockwise(&c));
    }

    #[test]
    fn single_pixel_and_line_and_holes() {
        let mut m = Mask::new(5, 5);
        m.set(2, 2, true);
        assert_eq!(outer_contour(&m).unwrap(), vec![Point::new(2.0, 2.0)]);
        m.set(3, 2, true);
        assert_eq!(outer_contour(&m).unwrap().len(), 2);
        // A ring: the hole is ignored.
        let mut r = Mask::new(5, 5);
        for y in 0..5 {
            for x in 0..5 {
                r.set(x, y, !(x == 2 && y == 2));
            }
        }
        assert_eq!(outer_contour(&r).unwrap().len(), 16);
        assert_eq!(outer_contours(&r).len(), 1);
        assert_eq!(outer_contour(&Mask::new(3, 3)), Err(GeomError::EmptyMask));
    }

    #[test]
    fn largest_component_wins() {
        let mut m = Mask::new(10, 4);
        m.set(0, 0, true);
        for x in 4..9 {
            m.set(x, 2, true);
        }
        let c = outer_contour(&m).unwrap();
        assert_eq!(c[0], Point::new(4.0, 2.0));
        assert_eq!(outer_contours(&m).len(), 2);
    }
}
