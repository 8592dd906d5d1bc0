//! Boundary refinement of a thresholded mask by a marker-controlled watershed on the
//! image gradient (Meyer's flooding, as `cv2.watershed` or `skimage.segmentation.
//! watershed` with markers do it).
//!
//! A global threshold puts the outline wherever the grey level crosses one value: a soft
//! shadow next to a dark sole is dark enough to join it, so the mask grows a band of
//! shadow on one side. The sole's own edge is sharp (lens blur only) and the shadow's
//! is soft, so the strongest gradient between the sole and the plane is the sole's edge.
//! Markers: the mask eroded by [`Band::inside_px`] is surely sole, the background
//! farther than [`Band::outside_px`] from the mask surely plane; the band between is flooded from both in
//! order of gradient magnitude, and the two floods meet on the gradient's ridge.
//! Last, each pixel on the new outline takes the side its colour is nearer
//! ([`snap_outline`]): the ridge pixel is itself part sole, part plane.

use crate::Mask;

/// Which pixels a refinement may change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    /// Pixels farther than this inside the mask stay foreground, pixels.
    pub inside_px: f64,
    /// Pixels farther than this outside the mask stay background, pixels.
    pub outside_px: f64,
}

/// Weight of the chromaticity against the brightness, and the share of the plane's
/// brightness added to a pixel's channel sum before dividing (so the chromaticity of
/// dark, noisy pixels does not swing; kept small, as a larger share makes a shadow's
/// chromaticity depend on how dark it is) (measurements: `docs/experiments.md`).
const CHROMA_WEIGHT: f32 = 16.0;
const CHROMA_DARK: f32 = 0.05;
/// The chromaticity is read from the mean colour of the (2r + 1)^2 box round a pixel,
/// the brightness from the pixel itself: per pixel, the sensor noise of a dark sole
/// swings its chromaticity by tens of levels (a channel of 20 +- 3 over a sum of 60),
/// edges inside the sole stronger than its faint edge against its own dark shadow
/// (measurements: `docs/experiments.md`).
const CHROMA_SMOOTH_PX: usize = 1;

const UNKNOWN: u8 = 0;
const FG: u8 = 1;
const BG: u8 = 2;

/// The Sobel derivatives `(gx, gy)` at `(x, y)` of the values `v` gives (the 3 x 3
/// kernels with weights 1, 2, 1, unscaled); `x` and `y` at least 1 and `v` defined on the
/// pixels round them.
pub fn sobel<T>(v: impl Fn(usize, usize) -> T, x: usize, y: usize) -> (T, T)
where
    T: Copy + From<u8> + std::ops::Add<Output = T> + std::ops::Sub<Output = T> + std::ops::Mul<Output = T>,
{
    let two = T::from(2);
    let gx =
        v(x + 1, y - 1) + two * v(x + 1, y) + v(x + 1, y + 1) - v(x - 1, y - 1) - two * v(x - 1, y) - v(x - 1, y + 1);
    let gy =
        v(x - 1, y + 1) + two * v(x, y + 1) + v(x + 1, y + 1) - v(x - 1, y - 1) - two * v(x, y - 1) - v(x + 1, y - 1);
    (gx, gy)
}

/// The Sobel gradient's magnitude of `image` (`w` x `h`, `channels` interleaved values a
/// pixel; the root of the summed squares over the channels) at `(x, y)`; `None` on the
/// border.
pub fn gradient_at(image: &[u8], (w, h): (usize, usize), channels: usize, x: usize, y: usize) -> Option<f64> {
    if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
        return None;
    }
    let mut sq = 0.0;
    for c in 0..channels {
        let (gx, gy) = sobel(|a, b| f64::from(image[(b * w + a) * channels + c]), x, y);
        sq += gx * gx + gy * gy;
    }
    Some(sq.sqrt())
}

/// The mask's bounding box grown by `pad` on every side and clipped to the mask, as
/// `(x0, y0, width, height)`; `None` for an empty mask or a window under 3 x 3 (no
/// pixel with all its neighbours inside).
pub(crate) fn window(mask: &Mask, pad: usize) -> Option<(usize, usize, usize, usize)> {
    let [bx0, by0, bx1, by1] = mask.bounds()?;
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let (x0, y0) = ((bx0 as usize).saturating_sub(pad), (by0 as usize).saturating_sub(pad));
    let (x1, y1) = ((bx1 as usize + pad + 1).min(w), (by1 as usize + pad + 1).min(h));
    (x1 - x0 >= 3 && y1 - y0 >= 3).then_some((x0, y0, x1 - x0, y1 - y0))
}

/// Moves the outline of `mask` to the strongest edge of `image` (row-major, the mask's
/// size, `channels` interleaved values a pixel: 1 for grey, 3 for RGB) within `band` of
/// it. In colour the edge strength is the root of the summed squared channel gradients,
/// so a brown sole next to a grey shadow of the same brightness still has an edge. A
/// mask of another size than the image, or one whose window is under 3 x 3 pixels,
/// comes back unchanged.
pub fn refine(image: &[u8], channels: usize, mask: &Mask, band: Band) -> Mask {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    if channels == 0 || image.len() != w * h * channels {
        return mask.clone();
    }
    // A window around the mask, two pixels wider than the outside band (inside the
    // image, so no index below needs clamping).
    let Some((x0, y0, ww, wh)) = window(mask, band.outside_px.ceil().max(0.0) as usize + 2) else {
        return mask.clone();
    };
    let src = mask.as_raw();
    let on = |x: usize, y: usize| src[(y + y0) * w + x + x0] == 1;
    let mut label: Vec<u8> = (0..ww * wh).map(|i| if on(i % ww, i / ww) { FG } else { BG }).collect();
    // The band: the pixels on the sole's side within the inside radius of a plane pixel
    // next to it, and those on the plane's side within the outside radius of a sole
    // pixel next to it. Those pixels form chains with steps under 1.5 px, so stamping
    // the ring of offsets between r - 1.5 and r from each covers every disc's inside
    // too (walking the chain away, the distance crosses the ring), at a third of the
    // work; only a part smaller than the disc (a speck, a pinhole) is not banded, and it
    // keeps its label.
    let disc = |r: f64| {
        let k = r.floor().max(0.0) as i64;
        let inner = (r - 1.5).max(0.0);
        let mut v = Vec::new();
        for dy in -k..=k {
            for dx in -k..=k {
                let d2 = (dx * dx + dy * dy) as f64;
                if d2 <= r * r && (inner == 0.0 || d2 > inner * inner) {
                    v.push((dx, dy));
                }
            }
        }
        v
    };
    let (disc_in, disc_out) = (disc(band.inside_px), disc(band.outside_px));
    for y in 1..wh - 1 {
        for x in 1..ww - 1 {
            let here = on(x, y);
            if on(x - 1, y) == here && on(x + 1, y) == here && on(x, y - 1) == here && on(x, y + 1) == here {
                continue;
            }
            // Stamp onto the other side: sole pixels near this plane pixel, or plane
            // pixels near this sole pixel.
            let stamp = if here { &disc_out } else { &disc_in };
            for &(dx, dy) in stamp {
                let (qx, qy) = (x as i64 + dx, y as i64 + dy);
                if qx < 0 || qy < 0 || qx >= ww as i64 || qy >= wh as i64 {
                    continue;
                }
                let (qx, qy) = (qx as usize, qy as usize);
                if on(qx, qy) != here {
                    label[qy * ww + qx] = UNKNOWN;
                }
            }
        }
    }
    // The window's own border counts as plane so every flood is bounded.
    for x in 0..ww {
        label[x] = BG;
        label[(wh - 1) * ww + x] = BG;
    }
    for y in 0..wh {
        label[y * ww] = BG;
        label[y * ww + ww - 1] = BG;
    }
    // The features the edge is sought in, per pixel of the band and its neighbours: the
    // values, and in colour also the chromaticity (each channel over their sum, of the
    // mean colour of the box of CHROMA_SMOOTH_PX round the pixel), which a shadow leaves
    // as the plane's while a coloured sole differs from it.
    let nf = if channels == 3 { 6 } else { channels };
    let px = |x: usize, y: usize| &image[((y + y0) * w + x + x0) * channels..][..channels];
    // The plane's brightness (mean over the surely-plane pixels, every fourth row and
    // column): the chromaticity is scaled by it, so its edges weigh the same against the
    // brightness edges under every exposure, and the dark offset is a share of it.
    let (mut plane_sum, mut plane_n) = (0u64, 0u64);
    for y in (0..wh).step_by(4) {
        for x in (0..ww).step_by(4) {
            if label[y * ww + x] == BG {
                plane_sum += px(x, y).iter().map(|&v| u64::from(v)).sum::<u64>();
                plane_n += 1;
            }
        }
    }
    let plane = (plane_sum as f32 / plane_n.max(1) as f32).max(1.0);
    let (scale, offset) = (CHROMA_WEIGHT * plane / channels as f32, CHROMA_DARK * plane);
    let mut feat = vec![0f32; ww * wh * nf];
    let mut have = vec![false; ww * wh];
    for y in 1..wh - 1 {
        for x in 1..ww - 1 {
            if label[y * ww + x] != UNKNOWN {
                continue;
            }
            for (qx, qy) in [
                (x - 1, y - 1),
                (x, y - 1),
                (x + 1, y - 1),
                (x - 1, y),
                (x, y),
                (x + 1, y),
                (x - 1, y + 1),
                (x, y + 1),
                (x + 1, y + 1),
            ] {
                let q = qy * ww + qx;
                if have[q] {
                    continue;
                }
                have[q] = true;
                let v = px(qx, qy);
                let f = &mut feat[q * nf..][..nf];
                for c in 0..channels {
                    f[c] = f32::from(v[c]);
                }
                if channels == 3 {
                    let r = CHROMA_SMOOTH_PX;
                    let mut m = [0f32; 3];
                    let mut n = 0f32;
                    for sy in qy.saturating_sub(r)..(qy + r + 1).min(wh) {
                        for sx in qx.saturating_sub(r)..(qx + r + 1).min(ww) {
                            let s = px(sx, sy);
                            for c in 0..3 {
                                m[c] += f32::from(s[c]);
                            }
                            n += 1.0;
                        }
                    }
                    let sum = (m[0] + m[1] + m[2]) / n + offset;
                    for c in 0..3 {
                        f[3 + c] = scale * m[c] / n / sum;
                    }
                }
            }
        }
    }
    let fv = |x: usize, y: usize, c: usize| feat[(y * ww + x) * nf + c];
    let mut grad = vec![0u16; ww * wh];
    for y in 1..wh - 1 {
        for x in 1..ww - 1 {
            if label[y * ww + x] != UNKNOWN {
                continue;
            }
            let mut sq = 0f32;
            for c in 0..nf {
                let (gx, gy) = sobel(|a, b| fv(a, b, c), x, y);
                sq += gx * gx + gy * gy;
            }
            grad[y * ww + x] = sq.sqrt().round().min(f32::from(u16::MAX)) as u16;
        }
    }
    // Distance between two pixels' features.
    let dist = |a: usize, b: usize| (0..nf).map(|c| (fv(a % ww, a / ww, c) - fv(b % ww, b / ww, c)).abs()).sum::<f32>();
    // Hierarchical queue: one FIFO per gradient level, so ties go in arrival order and
    // the result is deterministic.
    let levels = usize::from(grad.iter().copied().max().unwrap_or(0)) + 1;
    let mut queue: Vec<Vec<u32>> = vec![Vec::new(); levels];
    let mut heads = vec![0usize; levels];
    let mut queued = vec![false; ww * wh];
    let neighbours = |i: usize| [i - 1, i + 1, i - ww, i + ww];
    for i in 0..ww * wh {
        if label[i] == UNKNOWN {
            continue;
        }
        let (x, y) = (i % ww, i / ww);
        if x == 0 || y == 0 || x + 1 == ww || y + 1 == wh {
            continue;
        }
        for n in neighbours(i) {
            if label[n] == UNKNOWN && !queued[n] {
                queued[n] = true;
                queue[usize::from(grad[n])].push(n as u32);
            }
        }
    }
    let mut level = 0;
    while level < levels {
        if heads[level] == queue[level].len() {
            level += 1;
            continue;
        }
        let i = queue[level][heads[level]] as usize;
        heads[level] += 1;
        // The label of the labelled neighbours; where both floods meet, the side whose
        // features the pixel's are closer to.
        let (mut fg, mut bg) = (None, None);
        for n in neighbours(i) {
            match label[n] {
                FG => fg = Some(n),
                BG => bg = Some(n),
                _ => {}
            }
        }
        label[i] = match (fg, bg) {
            (Some(f), Some(b)) => {
                if dist(i, f) <= dist(i, b) {
                    FG
                } else {
                    BG
                }
            }
            (Some(_), None) => FG,
            _ => BG,
        };
        for n in neighbours(i) {
            if label[n] == UNKNOWN && !queued[n] {
                queued[n] = true;
                // Never below the current level: the flood only rises.
                let l = usize::from(grad[n]).max(level);
                queue[l].push(n as u32);
            }
        }
    }
    let mut out = Mask::new(mask.width(), mask.height());
    let dst = out.as_raw_mut();
    for y in 0..wh {
        for x in 0..ww {
            if label[y * ww + x] == FG {
                dst[(y + y0) * w + x + x0] = 1;
            }
        }
    }
    snap_outline(image, channels, &out)
}

/// Where between the plane's local colour (0) and the sole's (1) a pixel on the outline
/// must lie to count as sole. The image mixes the two by the pixel's coverage (then the
/// lens blur, symmetric about a straight edge), and a mask takes a pixel whose centre is
/// inside, about coverage 0.5; a little more, because the plane next to a sole is
/// darkened by its shadow, which pulls its local colour towards the sole's (measurements: `docs/experiments.md`).
const SNAP_MIDPOINT: f32 = 0.55;
/// The local colours: the means of the pixels at least 3 px (chessboard) inside and
/// outside the outline within this radius (chessboard) of the pixel.
const SNAP_RADIUS: usize = 3;
/// Least distance between the two local colours (summed over the channels' differences
/// in quadrature, grey levels) for the rule to apply; below it the pixel keeps its side.
const SNAP_MIN_CONTRAST: f32 = 10.0;

/// Sets each pixel on the outline of `mask` (one with an 8-neighbour on the other side)
/// by its colour: sole when it lies [`SNAP_MIDPOINT`] or more of the way from the plane's
/// local colour to the sole's, projected on the line between them. A watershed puts the
/// outline on the gradient's ridge, and the ridge pixel is itself half sole, so which
/// side it joins is a coin toss of the flood; its colour says to a fraction of a pixel.
/// Every pixel is decided from `mask` as given (the order does not matter). A mask of
/// another size than the image, or an image of more than 4 channels, comes back
/// unchanged.
pub fn snap_outline(image: &[u8], channels: usize, mask: &Mask) -> Mask {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    if channels == 0 || channels > 4 || image.len() != w * h * channels {
        return mask.clone();
    }
    let Some(o) = Outline::new(image, channels, mask, SNAP_RADIUS + 4) else { return mask.clone() };
    let mut out = mask.clone();
    let dst = out.as_raw_mut();
    for y in 1..o.wh - 1 {
        for x in 1..o.ww - 1 {
            if !o.on_outline(x, y) {
                continue;
            }
            let Some((sole, plane)) = o.local_colours(x, y, SNAP_RADIUS) else { continue };
            let (mut dot, mut norm) = (0f32, 0f32);
            for c in 0..channels {
                let (s, p) = (sole[c], plane[c]);
                let d = s - p;
                dot += (o.value(x, y, c) - p) * d;
                norm += d * d;
            }
            if norm < SNAP_MIN_CONTRAST * SNAP_MIN_CONTRAST {
                continue;
            }
            dst[(y + o.y0) * w + x + o.x0] = u8::from(dot >= SNAP_MIDPOINT * norm);
        }
    }
    out
}

/// A mask about its outline, for reading the local colours of sole and plane there: the
/// summed-area table of the mask over a window round it ([`window`]), whose one table
/// answers which pixels are on the outline (a 3x3 box neither empty nor full) and which
/// are at least 3 px from it (a 5x5 box all alike). Coordinates are the window's.
pub(crate) struct Outline<'a> {
    image: &'a [u8],
    channels: usize,
    /// The image's width.
    w: usize,
    /// The window's corner in the image and its size.
    pub(crate) x0: usize,
    pub(crate) y0: usize,
    pub(crate) ww: usize,
    pub(crate) wh: usize,
    /// The table, (ww + 1) x (wh + 1).
    fg: Vec<u32>,
}

impl<'a> Outline<'a> {
    /// The table of `mask` over its window padded by `pad`, on `image` (`channels`
    /// interleaved bytes a pixel, of the mask's size, which the caller has checked);
    /// `None` where [`window`] has no window.
    pub(crate) fn new(image: &'a [u8], channels: usize, mask: &Mask, pad: usize) -> Option<Self> {
        let (x0, y0, ww, wh) = window(mask, pad)?;
        let (w, src) = (mask.width() as usize, mask.as_raw());
        let stride = ww + 1;
        let mut fg = vec![0u32; stride * (wh + 1)];
        for y in 0..wh {
            let mut row = 0u32;
            for x in 0..ww {
                row += u32::from(src[(y + y0) * w + x + x0]);
                fg[(y + 1) * stride + x + 1] = fg[y * stride + x + 1] + row;
            }
        }
        Some(Self { image, channels, w, x0, y0, ww, wh, fg })
    }

    /// The mask's pixels in the box of chessboard radius r round (x, y), clipped to the
    /// window, and the box's size.
    fn boxed(&self, x: usize, y: usize, r: usize) -> (u32, u32) {
        let stride = self.ww + 1;
        let (xa, ya) = (x.saturating_sub(r), y.saturating_sub(r));
        let (xb, yb) = ((x + r + 1).min(self.ww), (y + r + 1).min(self.wh));
        let fg = &self.fg;
        let n = fg[yb * stride + xb] + fg[ya * stride + xa] - fg[ya * stride + xb] - fg[yb * stride + xa];
        (n, ((xb - xa) * (yb - ya)) as u32)
    }

    /// Whether (x, y) is in the mask.
    pub(crate) fn is_sole(&self, x: usize, y: usize) -> bool {
        self.boxed(x, y, 0).0 == 1
    }

    /// Whether (x, y) is on the outline: an 8-neighbour of it, or itself, is on the
    /// other side.
    pub(crate) fn on_outline(&self, x: usize, y: usize) -> bool {
        let (n3, _) = self.boxed(x, y, 1);
        n3 != 0 && n3 != 9
    }

    /// Channel `c` of (x, y).
    pub(crate) fn value(&self, x: usize, y: usize, c: usize) -> f32 {
        f32::from(self.image[((y + self.y0) * self.w + x + self.x0) * self.channels + c])
    }

    /// The local colours round (x, y): the means of the pixels within chessboard radius
    /// `r` whose 5x5 box is all sole, and all plane (the first `channels` of each);
    /// `None` where either side has no such pixel.
    pub(crate) fn local_colours(&self, x: usize, y: usize, r: usize) -> Option<([f32; 4], [f32; 4])> {
        let (mut sole, mut plane) = ([0f32; 4], [0f32; 4]);
        let (mut ni, mut no) = (0u32, 0u32);
        for qy in y.saturating_sub(r)..(y + r + 1).min(self.wh) {
            for qx in x.saturating_sub(r)..(x + r + 1).min(self.ww) {
                let (n5, size) = self.boxed(qx, qy, 2);
                let acc = if n5 == 0 {
                    no += 1;
                    &mut plane
                } else if n5 == size {
                    ni += 1;
                    &mut sole
                } else {
                    continue;
                };
                for (c, a) in acc.iter_mut().enumerate().take(self.channels) {
                    *a += self.value(qx, qy, c);
                }
            }
        }
        if ni == 0 || no == 0 {
            return None;
        }
        for c in 0..self.channels {
            sole[c] /= ni as f32;
            plane[c] /= no as f32;
        }
        Some((sole, plane))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::morph;

    /// A dark disc on a light plane with a soft dark band (a shadow) beside it on the right.
    fn scene(w: usize, h: usize, shadow: bool) -> (Vec<u8>, Mask) {
        let (cx, cy, r) = (40.0, 30.0, 15.0);
        let mut grey = vec![200u8; w * h];
        let mut truth = Mask::new(w as u32, h as u32);
        for y in 0..h {
            for x in 0..w {
                let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
                if d <= r {
                    grey[y * w + x] = 40;
                    truth.set(x as u32, y as u32, true);
                } else if shadow && x as f64 > cx {
                    // Darkest at the edge, fading over 8 px.
                    let t = ((d - r) / 8.0).min(1.0);
                    grey[y * w + x] = (90.0 + 110.0 * t) as u8;
                }
            }
        }
        (grey, truth)
    }

    /// A dark disc on a light plane, each pixel the mix of the two by its coverage (8 x 8
    /// samples), and the mask of the pixels whose centre is inside.
    fn antialiased_disc(w: usize, h: usize) -> (Vec<u8>, Mask) {
        let (cx, cy, r) = (40.3, 30.6, 15.4);
        let mut grey = vec![0u8; w * h];
        let mut truth = Mask::new(w as u32, h as u32);
        for y in 0..h {
            for x in 0..w {
                let mut cov = 0.0;
                for k in 0..64 {
                    let (sx, sy) = (
                        x as f64 - 0.5 + (k % 8) as f64 / 8.0 + 1.0 / 16.0,
                        y as f64 - 0.5 + (k / 8) as f64 / 8.0 + 1.0 / 16.0,
                    );
                    cov += f64::from(u8::from((sx - cx).powi(2) + (sy - cy).powi(2) <= r * r)) / 64.0;
                }
                grey[y * w + x] = (200.0 - 150.0 * cov).round() as u8;
                truth.set(x as u32, y as u32, (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r);
            }
        }
        (grey, truth)
    }

    #[test]
    fn the_outline_snaps_to_the_pixels_whose_centre_is_inside() {
        let (w, h) = (80, 60);
        let (grey, truth) = antialiased_disc(w, h);
        // One pixel too small and one too large all round.
        let small = morph::erode_square(&truth, 1);
        let large = morph::dilate_square(&truth, 1);
        for (name, m) in [("eroded", small), ("dilated", large)] {
            assert!(m.xor(&truth).area() > 60, "{name}: the test needs an outline that is off");
            let snapped = snap_outline(&grey, 1, &m);
            // Only pixels within a few hundredths of coverage 0.5-0.55 may differ.
            assert!(snapped.xor(&truth).area() <= 8, "{name}: {} pixels off", snapped.xor(&truth).area());
        }
    }

    #[test]
    fn without_contrast_the_outline_stays() {
        let (w, h) = (80, 60);
        let (_, truth) = antialiased_disc(w, h);
        let flat = vec![120u8; w * h];
        assert_eq!(snap_outline(&flat, 1, &truth), truth);
        // Another size than the image, or an empty mask: unchanged.
        assert_eq!(snap_outline(&flat[..10], 1, &truth), truth);
        assert_eq!(snap_outline(&vec![0u8; w * h * 5], 5, &truth), truth);
        let empty = Mask::new(w as u32, h as u32);
        assert_eq!(snap_outline(&flat, 1, &empty), empty);
    }

    #[test]
    fn a_shadow_band_is_cut_off_at_the_sharp_edge() {
        let (w, h) = (80, 60);
        let (grey, truth) = scene(w, h, true);
        // A threshold at 128 takes the darker half of the shadow.
        let thresholded =
            Mask::from_raw(w as u32, h as u32, grey.iter().map(|&g| u8::from(g <= 128)).collect()).unwrap();
        assert!(thresholded.and_not(&truth).area() > 40, "the shadow leaks in");
        let refined = refine(&grey, 1, &thresholded, Band { inside_px: 6.0, outside_px: 2.0 });
        assert!(refined.xor(&truth).area() <= 4, "{} pixels off", refined.xor(&truth).area());
    }

    #[test]
    fn in_colour_a_grey_shadow_as_dark_as_a_brown_sole_is_cut_off() {
        // A brown disc (grey level about 60) on a grey plane with a sharp-edged grey
        // shadow band of the same brightness on its right: in grey the strongest edge is
        // the shadow's outer one, in colour the sole's own.
        let (w, h, cx, cy, r) = (80usize, 60usize, 40.0, 30.0, 15.0);
        let mut rgb = vec![190u8; w * h * 3];
        let mut truth = Mask::new(w as u32, h as u32);
        let mut with_shadow = Mask::new(w as u32, h as u32);
        for y in 0..h {
            for x in 0..w {
                let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
                let px = &mut rgb[(y * w + x) * 3..][..3];
                if d <= r {
                    px.copy_from_slice(&[90, 55, 30]);
                    truth.set(x as u32, y as u32, true);
                    with_shadow.set(x as u32, y as u32, true);
                } else if x as f64 > cx && d <= r + 5.0 {
                    px.copy_from_slice(&[60, 60, 60]);
                    with_shadow.set(x as u32, y as u32, true);
                }
            }
        }
        let grey: Vec<u8> =
            rgb.chunks(3).map(|p| ((u16::from(p[0]) + u16::from(p[1]) + u16::from(p[2])) / 3) as u8).collect();
        let band = Band { inside_px: 8.0, outside_px: 2.0 };
        let in_grey = refine(&grey, 1, &with_shadow, band);
        assert!(in_grey.and_not(&truth).area() > 40, "grey alone keeps the shadow");
        let in_colour = refine(&rgb, 3, &with_shadow, band);
        assert!(in_colour.xor(&truth).area() <= 6, "{} pixels off", in_colour.xor(&truth).area());
    }

    #[test]
    fn a_noisy_dark_sole_beside_its_dark_shadow_keeps_its_rim() {
        // A near-black disc beside a shadow band not much lighter, on a dark grey plane,
        // with sensor noise (+-6 levels, a fixed sequence): per pixel the noise swings the
        // chromaticity of the dark pixels more than the sole's edge against the shadow.
        let (w, h, cx, cy, r) = (80usize, 60usize, 40.0, 30.0, 15.0);
        let mut rgb = vec![0u8; w * h * 3];
        let mut truth = Mask::new(w as u32, h as u32);
        let mut state = 12345u32;
        for y in 0..h {
            for x in 0..w {
                let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
                let base: [f32; 3] = if d <= r {
                    truth.set(x as u32, y as u32, true);
                    [24.0, 21.0, 20.0]
                } else if x as f64 > cx && d <= r + 6.0 {
                    [38.0, 38.0, 36.0]
                } else {
                    [80.0, 80.0, 76.0]
                };
                for c in 0..3 {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    let noise = (state >> 24) as f32 / 255.0 * 12.0 - 6.0;
                    rgb[(y * w + x) * 3 + c] = (base[c] + noise).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        let start = morph::dilate_square(&truth, 2);
        let refined = refine(&rgb, 3, &start, Band { inside_px: 8.0, outside_px: 3.0 });
        let missing = truth.and_not(&refined).area();
        assert!(missing <= 4, "{missing} sole pixels lost");
    }

    #[test]
    fn the_same_input_gives_the_same_mask() {
        let (w, h) = (80, 60);
        let (grey, truth) = scene(w, h, true);
        let grown = morph::dilate_square(&truth, 4);
        let band = Band { inside_px: 6.0, outside_px: 2.0 };
        assert_eq!(refine(&grey, 1, &grown, band), refine(&grey, 1, &grown, band));
    }

    #[test]
    fn a_clean_mask_stays_put() {
        let (w, h) = (80, 60);
        let (grey, truth) = scene(w, h, false);
        let refined = refine(&grey, 1, &truth, Band { inside_px: 6.0, outside_px: 2.0 });
        assert_eq!(refined, truth);
        // A mask one pixel too small or too large moves back to the edge.
        let grown = morph::dilate_square(&truth, 1);
        assert_eq!(refine(&grey, 1, &grown, Band { inside_px: 6.0, outside_px: 2.0 }), truth);
    }

    #[test]
    fn an_empty_mask_or_wrong_size_comes_back() {
        let m = Mask::new(10, 10);
        assert_eq!(refine(&[0; 100], 1, &m, Band { inside_px: 3.0, outside_px: 2.0 }), m);
        let mut one = Mask::new(10, 10);
        one.set(5, 5, true);
        assert_eq!(refine(&[0; 7], 1, &one, Band { inside_px: 3.0, outside_px: 2.0 }), one);
    }
}
