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
    label_runs(mask, true, true)
}

/// Connected components by runs and union-find: `on` picks the pixel value labelled
/// (foreground or background), `eight` the connectivity. Labels from 1 in raster order
/// of each component's first pixel; 0 for pixels of the other value.
pub fn label_runs(mask: &Mask, on: bool, eight: bool) -> (Vec<u32>, Vec<Component>) {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let data = mask.as_raw();
    let want = u8::from(on);
    // Runs (y, x0, x1) in raster order, with the first run of each row.
    let mut runs: Vec<(u32, u32, u32)> = Vec::new();
    let mut row_start = Vec::with_capacity(h + 1);
    for y in 0..h {
        row_start.push(runs.len());
        let row = &data[y * w..(y + 1) * w];
        let mut x = 0;
        while x < w {
            if (row[x] != 0) as u8 == want {
                let x0 = x;
                while x < w && (row[x] != 0) as u8 == want {
                    x += 1;
                }
                runs.push((y as u32, x0 as u32, x as u32 - 1));
            } else {
                x += 1;
            }
        }
    }
    row_start.push(runs.len());
    let mut parent: Vec<u32> = (0..runs.len() as u32).collect();
    fn find(p: &mut [u32], mut i: u32) -> u32 {
        while p[i as usize] != i {
            p[i as usize] = p[p[i as usize] as usize];
            i = p[i as usize];
        }
        i
    }
    let reach = i64::from(eight);
    for y in 1..h {
        let (mut j, prev_end) = (row_start[y - 1], row_start[y]);
        for i in row_start[y]..row_start[y + 1] {
            let (_, x0, x1) = runs[i];
            // Skip previous-row runs that end too far left.
            while j < prev_end && i64::from(runs[j].2) < i64::from(x0) - reach {
                j += 1;
            }
            let mut k = j;
            while k < prev_end && i64::from(runs[k].1) <= i64::from(x1) + reach {
                let (a, b) = (find(&mut parent, i as u32), find(&mut parent, k as u32));
                if a != b {
                    // The earlier run stays the root, so roots come in raster order.
                    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                    parent[hi as usize] = lo;
                }
                k += 1;
            }
        }
    }
    let mut labels = vec![0u32; w * h];
    let mut id_of = vec![0u32; runs.len()];
    let mut info: Vec<Component> = Vec::new();
    for i in 0..runs.len() {
        let r = find(&mut parent, i as u32) as usize;
        if r == i {
            info.push((0, (i64::from(runs[i].1), i64::from(runs[i].0))));
            id_of[i] = info.len() as u32;
        }
        let id = id_of[r];
        let (y, x0, x1) = runs[i];
        info[id as usize - 1].0 += u64::from(x1 - x0 + 1);
        labels[y as usize * w + x0 as usize..=y as usize * w + x1 as usize].fill(id);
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
