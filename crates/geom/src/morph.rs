//! Binary morphology and mask clean-up: dilation, erosion, closing with a square or
//! disc, hole filling, keeping the largest component.

use crate::{Mask, contour};

/// Dilation by a `(2r + 1)` square (separable: rows then columns).
pub fn dilate_square(m: &Mask, r: u32) -> Mask {
    morph_square(m, r, true)
}

/// Erosion by a `(2r + 1)` square; outside the image counts as background.
pub fn erode_square(m: &Mask, r: u32) -> Mask {
    morph_square(m, r, false)
}

/// Closing (dilation then erosion) by a `(2r + 1)` square: fills isolated background
/// pixels and gaps narrower than the square without growing the mask.
pub fn close_square(m: &Mask, r: u32) -> Mask {
    erode_square(&dilate_square(m, r), r)
}

fn morph_square(m: &Mask, r: u32, dilate: bool) -> Mask {
    if r == 0 {
        return m.clone();
    }
    let (w, h, r) = (m.width() as usize, m.height() as usize, r as usize);
    let src = m.as_raw();
    let target = u8::from(dilate);
    // Rows: count of `target` pixels in the window via running sums.
    let mut tmp = vec![0u8; w * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let mut count = 0usize;
        for &v in row.iter().take(r.min(w)) {
            count += usize::from(v == target);
        }
        for x in 0..w {
            if x + r < w {
                count += usize::from(row[x + r] == target);
            }
            if x > r {
                count -= usize::from(row[x - r - 1] == target);
            }
            // Dilation: any foreground in the window; erosion: any background (outside
            // the image counts as background).
            let hit = if dilate { count > 0 } else { count > 0 || x < r || x + r >= w };
            tmp[y * w + x] = u8::from(hit == dilate);
        }
    }
    let mut out = Mask::new(m.width(), m.height());
    let dst = out.as_raw_mut();
    let mut count = vec![0usize; w];
    for y in 0..r.min(h) {
        for x in 0..w {
            count[x] += usize::from(tmp[y * w + x] == target);
        }
    }
    for y in 0..h {
        if y + r < h {
            for x in 0..w {
                count[x] += usize::from(tmp[(y + r) * w + x] == target);
            }
        }
        if y > r {
            for x in 0..w {
                count[x] -= usize::from(tmp[(y - r - 1) * w + x] == target);
            }
        }
        let edge = y < r || y + r >= h;
        for x in 0..w {
            let hit = if dilate { count[x] > 0 } else { count[x] > 0 || edge };
            dst[y * w + x] = u8::from(hit == dilate);
        }
    }
    out
}

/// Fills holes: background pixels not 4-connected to the image border become
/// foreground.
pub fn fill_holes(m: &Mask) -> Mask {
    let (w, h) = (m.width() as usize, m.height() as usize);
    let src = m.as_raw();
    let mut outside = vec![false; w * h];
    let mut stack = Vec::new();
    let seed = |x: usize, y: usize, outside: &mut Vec<bool>, stack: &mut Vec<(usize, usize)>| {
        let i = y * w + x;
        if src[i] == 0 && !outside[i] {
            outside[i] = true;
            stack.push((x, y));
        }
    };
    for x in 0..w {
        seed(x, 0, &mut outside, &mut stack);
        seed(x, h.saturating_sub(1), &mut outside, &mut stack);
    }
    for y in 0..h {
        seed(0, y, &mut outside, &mut stack);
        seed(w.saturating_sub(1), y, &mut outside, &mut stack);
    }
    while let Some((x, y)) = stack.pop() {
        if x > 0 {
            seed(x - 1, y, &mut outside, &mut stack);
        }
        if x + 1 < w {
            seed(x + 1, y, &mut outside, &mut stack);
        }
        if y > 0 {
            seed(x, y - 1, &mut outside, &mut stack);
        }
        if y + 1 < h {
            seed(x, y + 1, &mut outside, &mut stack);
        }
    }
    let data = outside.iter().map(|&o| u8::from(!o)).collect();
    Mask::from_raw(m.width(), m.height(), data).unwrap_or_else(|_| m.clone())
}

/// The largest 8-connected component alone (an empty mask stays empty).
pub fn largest_component(m: &Mask) -> Mask {
    let (labels, info) = contour::components(m);
    let Some(best) =
        info.iter().enumerate().max_by(|a, b| a.1.0.cmp(&b.1.0).then(b.0.cmp(&a.0))).map(|(i, _)| i as u32 + 1)
    else {
        return m.clone();
    };
    let data = labels.iter().map(|&l| u8::from(l == best)).collect();
    Mask::from_raw(m.width(), m.height(), data).unwrap_or_else(|_| m.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(w: u32, x0: u32, x1: u32) -> Mask {
        let mut m = Mask::new(w, w);
        for y in x0..x1 {
            for x in x0..x1 {
                m.set(x, y, true);
            }
        }
        m
    }

    #[test]
    fn dilate_erode_close() {
        let m = square(12, 4, 7);
        assert_eq!(dilate_square(&m, 1), square(12, 3, 8));
        assert_eq!(erode_square(&m, 1), square(12, 5, 6));
        let mut holed = square(12, 2, 9);
        holed.set(5, 5, false);
        assert_eq!(close_square(&holed, 1), square(12, 2, 9));
        // A mask touching the border erodes from it.
        let full = square(5, 0, 5);
        assert_eq!(erode_square(&full, 1), square(5, 1, 4));
    }

    #[test]
    fn holes_and_components() {
        let mut m = square(12, 2, 9);
        m.set(4, 4, false);
        m.set(5, 4, false);
        m.set(0, 11, true);
        let f = fill_holes(&m);
        assert!(f.get(4, 4) && f.get(0, 11));
        let l = largest_component(&f);
        assert!(!l.get(0, 11) && l.get(4, 4));
        assert_eq!(l.area(), 49);
    }
}
