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

/// A square's dilation (OR over the window) or erosion (AND, outside the image counting
/// as background) as two separable passes of shifted ORs or ANDs of whole rows: `2r`
/// passes a direction, each a branch-free loop over contiguous bytes that the compiler
/// vectorises (a running count a pixel took about 2 ms a pass on 640 x 480).
fn morph_square(m: &Mask, r: u32, dilate: bool) -> Mask {
    if r == 0 {
        return m.clone();
    }
    let (w, h, r) = (m.width() as usize, m.height() as usize, r as usize);
    if w == 0 || h == 0 {
        return m.clone();
    }
    let combine = |acc: &mut [u8], other: &[u8]| {
        if dilate {
            acc.iter_mut().zip(other).for_each(|(a, &b)| *a |= b);
        } else {
            acc.iter_mut().zip(other).for_each(|(a, &b)| *a &= b);
        }
    };
    // Rows.
    let mut tmp = m.as_raw().to_vec();
    for (row, src) in tmp.chunks_exact_mut(w).zip(m.as_raw().chunks_exact(w)) {
        for k in 1..=r.min(w - 1) {
            combine(&mut row[k..], &src[..w - k]);
            combine(&mut row[..w - k], &src[k..]);
        }
        if !dilate {
            // A window reaching past the row's ends holds background.
            let edge = r.min(w);
            row[..edge].fill(0);
            row[w - edge..].fill(0);
        }
    }
    // Columns: whole rows combined with the rows above and below.
    let mut out = tmp.clone();
    for y in 0..h {
        let dst = &mut out[y * w..(y + 1) * w];
        if !dilate && (y < r || y + r >= h) {
            dst.fill(0);
            continue;
        }
        for k in 1..=r {
            if y >= k {
                combine(dst, &tmp[(y - k) * w..(y - k + 1) * w]);
            }
            if y + k < h {
                combine(dst, &tmp[(y + k) * w..(y + k + 1) * w]);
            }
        }
    }
    Mask::from_raw(m.width(), m.height(), out).unwrap_or_else(|_| m.clone())
}

/// Fills holes: background pixels not 4-connected to the image border become
/// foreground.
pub fn fill_holes(m: &Mask) -> Mask {
    let (w, h) = (m.width() as usize, m.height() as usize);
    if w == 0 || h == 0 {
        return m.clone();
    }
    let (labels, comps) = contour::label_runs(m, false, false);
    // Background components that reach the border are outside; the rest are holes.
    let mut outside = vec![false; comps.len() + 1];
    let mut mark = |i: usize| outside[labels[i] as usize] = true;
    for x in 0..w {
        mark(x);
        mark((h - 1) * w + x);
    }
    for y in 0..h {
        mark(y * w);
        mark(y * w + w - 1);
    }
    let data = labels.iter().map(|&l| u8::from(l == 0 || !outside[l as usize])).collect();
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

/// Squared Euclidean distance from every pixel to the nearest foreground pixel
/// (Felzenszwalb and Huttenlocher's exact transform; `f64::INFINITY` for an empty mask).
///
/// The first pass is along the columns, as in Meijster et al.: each pixel's distance to
/// the nearest foreground pixel of its column, swept down and then up a row at a time
/// over every column at once (contiguous and branch-free, so the compiler vectorises it;
/// a column at a time strides through memory). The second pass is the lower envelope of
/// parabolas along each row.
pub fn distance_sq_to_foreground(m: &Mask) -> Vec<f64> {
    let (w, h) = (m.width() as usize, m.height() as usize);
    let src = m.as_raw();
    if !src.iter().any(|&v| v != 0) {
        return vec![f64::INFINITY; w * h];
    }
    // Column distances in pixels; `FAR` (more than any image side) where the column has
    // no foreground on that side yet. The squares of `FAR` stand in for infinity below
    // (1e20, as a parabola with an infinite offset would make the envelope NaN).
    const FAR: u32 = 1 << 24;
    let mut g = vec![FAR; w * h];
    for (y, s) in src.chunks_exact(w).enumerate() {
        let (done, rest) = g.split_at_mut(y * w);
        let row = &mut rest[..w];
        if y == 0 {
            for (r, &v) in row.iter_mut().zip(s) {
                *r = if v != 0 { 0 } else { FAR };
            }
        } else {
            for ((r, &v), &a) in row.iter_mut().zip(s).zip(&done[(y - 1) * w..]) {
                *r = if v != 0 { 0 } else { (a + 1).min(FAR) };
            }
        }
    }
    for y in (0..h.saturating_sub(1)).rev() {
        let (head, tail) = g.split_at_mut((y + 1) * w);
        for (r, &b) in head[y * w..].iter_mut().zip(&tail[..w]) {
            *r = (*r).min(b + 1);
        }
    }
    let mut d: Vec<f64> = g.iter().map(|&v| if v >= FAR { 1e20 } else { f64::from(v) * f64::from(v) }).collect();
    let (mut f, mut v, mut z) = (vec![0.0; w], vec![0usize; w], vec![0.0; w + 1]);
    for row in d.chunks_exact_mut(w) {
        f.copy_from_slice(row);
        edt_1d(&f, row, &mut v, &mut z);
    }
    d
}

fn edt_1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0: replace the first parabola.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, dq) in d.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *dq = (q as f64 - p as f64).powi(2) + f[p];
    }
}

/// Dilation by a disc of radius `r`: pixels within `r` of the foreground.
pub fn dilate_disc(m: &Mask, r: f64) -> Mask {
    let d = distance_sq_to_foreground(m);
    let data = d.iter().map(|&v| u8::from(v <= r * r)).collect();
    Mask::from_raw(m.width(), m.height(), data).unwrap_or_else(|_| m.clone())
}

/// Erosion by a disc of radius `r`: pixels farther than `r` from the background
/// (outside the image counts as background).
pub fn erode_disc(m: &Mask, r: f64) -> Mask {
    let (w, h) = (m.width() as usize, m.height() as usize);
    // The background, padded by one pixel of it so the border erodes.
    let pw = w + 2;
    let mut padded = vec![1u8; pw * (h + 2)];
    for (row, src) in padded.chunks_exact_mut(pw).skip(1).zip(m.as_raw().chunks_exact(w.max(1))) {
        for (p, &v) in row[1..=w].iter_mut().zip(src) {
            *p = u8::from(v == 0);
        }
    }
    let padded = Mask::from_raw(w as u32 + 2, h as u32 + 2, padded).unwrap_or_else(|_| Mask::new(0, 0));
    let d = distance_sq_to_foreground(&padded);
    let mut out = Mask::new(m.width(), m.height());
    for (row, dist) in out.as_raw_mut().chunks_exact_mut(w.max(1)).zip(d.chunks_exact(pw).skip(1)) {
        for (o, &v) in row.iter_mut().zip(&dist[1..=w]) {
            *o = u8::from(v > r * r);
        }
    }
    out
}

/// Closing by a disc of radius `r`: fills notches and gaps narrower than the disc (a
/// clamp's bite in a sole's outline) and leaves convex parts and gentle concavities.
pub fn close_disc(m: &Mask, r: f64) -> Mask {
    // Work in a window around the foreground padded by the radius, so the dilation is
    // not clipped by the image border, the erosion does not eat in from it, and no time
    // goes on empty background.
    let Some([bx0, by0, bx1, by1]) = m.bounds() else { return m.clone() };
    let pad = r.ceil().max(0.0) as u32 + 1;
    let (ww, wh) = (bx1 - bx0 + 1 + 2 * pad, by1 - by0 + 1 + 2 * pad);
    let (w, pad_u) = (m.width() as usize, pad as usize);
    let mut win = Mask::new(ww, wh);
    let (x0, x1) = (bx0 as usize, bx1 as usize + 1);
    for (row, src) in win
        .as_raw_mut()
        .chunks_exact_mut(ww as usize)
        .skip(pad_u)
        .zip(m.as_raw().chunks_exact(w).skip(by0 as usize))
        .take((by1 - by0 + 1) as usize)
    {
        row[pad_u..pad_u + x1 - x0].copy_from_slice(&src[x0..x1]);
    }
    let closed = erode_disc(&dilate_disc(&win, r), r);
    // Back into the image: window pixel (wx, wy) is image pixel (wx + bx0 - pad, wy + by0 - pad).
    let mut out = Mask::new(m.width(), m.height());
    let (h, ww) = (m.height() as usize, ww as usize);
    let (ox, oy) = (x0 as i64 - pad_u as i64, by0 as i64 - pad_u as i64);
    let (ix0, ix1) = (ox.max(0) as usize, ((ox + ww as i64).min(w as i64)) as usize);
    let (iy0, iy1) = (oy.max(0) as usize, ((oy + wh as i64).min(h as i64)) as usize);
    for y in iy0..iy1 {
        let wy = (y as i64 - oy) as usize;
        let wx0 = (ix0 as i64 - ox) as usize;
        out.as_raw_mut()[y * w + ix0..y * w + ix1]
            .copy_from_slice(&closed.as_raw()[wy * ww + wx0..wy * ww + wx0 + ix1 - ix0]);
    }
    out
}

#[cfg(test)]
mod disc_tests {
    use super::*;

    #[test]
    fn edt_matches_brute_force() {
        let mut m = Mask::new(23, 17);
        for (x, y) in [(3, 4), (15, 2), (20, 16), (8, 12)] {
            m.set(x, y, true);
        }
        let d = distance_sq_to_foreground(&m);
        for y in 0..17i64 {
            for x in 0..23i64 {
                let brute = [(3, 4), (15, 2), (20, 16), (8, 12)]
                    .iter()
                    .map(|&(a, b): &(i64, i64)| ((x - a).pow(2) + (y - b).pow(2)) as f64)
                    .fold(f64::MAX, f64::min);
                assert_eq!(d[(y * 23 + x) as usize], brute, "({x}, {y})");
            }
        }
    }

    #[test]
    fn closing_fills_a_bite() {
        let mut m = Mask::new(60, 60);
        m.fill_disc(crate::Point::new(30.0, 30.0), 20.0);
        let mut bitten = m.clone();
        bitten.clear_disc(crate::Point::new(30.0, 10.0), 6.0);
        // A disc of radius R dips r^2 / 2R into a notch of half-width r: the bite of 57
        // pixels shrinks to a shallow dent, and nothing outside the sole is added.
        let bite = m.xor(&bitten).area();
        let closed = close_disc(&bitten, 8.0);
        assert!(closed.xor(&m).area() * 2 < bite, "{} of {bite}", closed.xor(&m).area());
        assert_eq!(closed.and_not(&m).area(), 0);
        let wide = close_disc(&bitten, 24.0).xor(&m).area();
        assert!(wide * 4 < bite, "{wide} of {bite}");
    }

    /// A `w x h` mask with pixel `(x, y)` set where `on(x, y)`.
    fn mask_where(w: u32, h: u32, on: impl Fn(u32, u32) -> bool) -> Mask {
        let mut m = Mask::new(w, h);
        for y in 0..h {
            for x in 0..w {
                m.set(x, y, on(x, y));
            }
        }
        m
    }

    /// Every pixel's squared distance to the nearest foreground pixel, by trying them all.
    fn brute_distance_sq(m: &Mask) -> Vec<f64> {
        let (w, h) = (i64::from(m.width()), i64::from(m.height()));
        let fg: Vec<(i64, i64)> =
            (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).filter(|&(x, y)| m.get(x, y)).collect();
        (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| {
                fg.iter().map(|&(a, b)| ((x - a).pow(2) + (y - b).pow(2)) as f64).fold(f64::INFINITY, f64::min)
            })
            .collect()
    }

    /// A disc closing by its definition: a pixel is in the dilation when a foreground
    /// pixel lies within `r`, and in the closing when no pixel of the dilation's
    /// complement (the unbounded plane beyond the image included) lies within `r`.
    fn brute_close_disc(m: &Mask, r: f64) -> Mask {
        let (w, h) = (i64::from(m.width()), i64::from(m.height()));
        let k = r.ceil() as i64 + 1;
        let near = |x: i64, y: i64, f: &dyn Fn(i64, i64) -> bool| {
            (-k..=k).any(|dy| (-k..=k).any(|dx| ((dx * dx + dy * dy) as f64) <= r * r && f(x + dx, y + dy)))
        };
        let dilated = |x: i64, y: i64| near(x, y, &|a, b| m.get(a, b));
        let mut out = Mask::new(m.width(), m.height());
        for y in 0..h {
            for x in 0..w {
                if !near(x, y, &|a, b| !dilated(a, b)) {
                    out.set(x as u32, y as u32, true);
                }
            }
        }
        out
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 256, ..Default::default() })]

        /// The separable transform is exact on sparse and dense random masks, with empty
        /// rows and columns and masks touching the border.
        #[test]
        fn the_distance_transform_is_exact(
            w in 1u32..24,
            h in 1u32..24,
            bits in proptest::collection::vec(0u8..8, 24 * 24),
            dense in proptest::bool::ANY,
        ) {
            let m = mask_where(w, h, |x, y| {
                let b = bits[(y * 24 + x) as usize];
                if dense { b < 5 } else { b == 0 && (x + y) % 3 == 0 }
            });
            proptest::prop_assert_eq!(distance_sq_to_foreground(&m), brute_distance_sq(&m));
        }

        /// The windowed closing is the closing by definition.
        #[test]
        fn the_disc_closing_is_the_definitions(
            w in 1u32..28,
            h in 1u32..28,
            bits in proptest::collection::vec(0u8..4, 28 * 28),
            r in 0.5f64..4.0,
        ) {
            let m = mask_where(w, h, |x, y| bits[(y * 28 + x) as usize] == 0);
            proptest::prop_assert_eq!(close_disc(&m, r), brute_close_disc(&m, r));
        }
    }

    /// A square's dilation and erosion by their definitions.
    fn brute_square(m: &Mask, r: i64, dilate: bool) -> Mask {
        let mut out = Mask::new(m.width(), m.height());
        for y in 0..i64::from(m.height()) {
            for x in 0..i64::from(m.width()) {
                let window = (-r..=r).flat_map(|dy| (-r..=r).map(move |dx| (x + dx, y + dy)));
                let on = if dilate {
                    window.into_iter().any(|(a, b)| m.get(a, b))
                } else {
                    window.into_iter().all(|(a, b)| m.get(a, b))
                };
                out.set(x as u32, y as u32, on);
            }
        }
        out
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 256, ..Default::default() })]

        /// The row-pass square morphology is the definition's, windows wider than the
        /// image included.
        #[test]
        fn the_square_morphology_is_the_definitions(
            w in 1u32..20,
            h in 1u32..20,
            bits in proptest::collection::vec(0u8..3, 20 * 20),
            r in 0u32..6,
        ) {
            let m = mask_where(w, h, |x, y| bits[(y * 20 + x) as usize] != 0);
            proptest::prop_assert_eq!(dilate_square(&m, r), brute_square(&m, i64::from(r), true));
            proptest::prop_assert_eq!(erode_square(&m, r), brute_square(&m, i64::from(r), false));
        }
    }
}
