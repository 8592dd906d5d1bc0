//! The band of plane a sole's mask keeps, told by its colour.
//!
//! Where the sole's drop shadow darkens the plane to the sole's own brightness, the mask
//! keeps a band of it that no edge of brightness parts from the sole, and the shadow
//! model of [`crate::shadow`] cannot always tell it either: the mask grown by a band on
//! the far side casts, beyond its outline, the same shadow as the sole does. Its colour
//! can: a shadow scales the plane's light, so the shadowed plane keeps the plane's
//! chromaticity, a little off the sole's when the two are different materials (on the
//! gen-soles test split's last failures, a chromaticity of 0.406 / 0.246 red / blue
//! against the sole's 0.393 / 0.260 at the same brightness, about one noise level a pixel).
//!
//! So each pixel within [`MAX_DEPTH`] of the outline is split into the sole's colour and
//! the plane's, both measured per angular sector (the sole [`SOLE_DEPTH`] inside the
//! outline, the plane [`PLANE_DEPTH`] outside it): `c = a * sole + b * plane_direction`
//! by least squares, where `b`, the plane's brightness, is free (the shade) and `1 - a`
//! is how much of the pixel is plane. Mixing is linear in that split, so a sole pixel
//! blurred with a little bright plane at a sharp edge stays mostly sole (chromaticity
//! alone is not: a black sole's edge pixels take the plane's hue). One pixel says little,
//! so the share is averaged over the pixels at the same depth within [`ALONG_PX`] along
//! the outline, and a pixel leaves the mask where that average is over a half at its
//! depth and at every depth between it and the outline (at least [`MIN_BAND`] deep: a
//! sound mask's outline pixels are part plane).
//!
//! A sector whose sole and plane have nearly one chromaticity ([`MIN_CHROMA`],
//! [`MIN_SEPARATION`]) is left alone: there the split is noise. Clamps ([`Disc`]) are
//! neither sole nor plane, and the pixels near them are left alone too.

use crate::mask::Mask;
use crate::shadow::Disc;

/// Angular sectors around the mask's centroid, each with its own sole and plane colour
/// (the light falls off across the photo; a sole and its plane each vary).
const SECTORS: usize = 16;
/// The sole's colour is measured this deep inside the outline (city-block px)...
const SOLE_DEPTH: std::ops::RangeInclusive<u16> = 8..=20;
/// ...and the plane's this far outside it.
const PLANE_DEPTH: std::ops::RangeInclusive<u16> = 8..=25;
/// The deepest a band of plane may reach into the mask, px (gen-soles' shadow reaches
/// 3-9 px and blurs by 2-5).
pub const MAX_DEPTH: u16 = 10;
/// A band is at least this deep, px: the averages at depths 1 to this must all say
/// plane before any pixel leaves.
const MIN_BAND: u16 = 2;
/// The shares are averaged over a (2 n + 1) square of pixels at one depth, px.
const ALONG_PX: usize = 8;
/// A sector is judged only where the chromaticities of its sole and plane differ by this
/// much (red and blue shares of the channel sum, Euclidean)...
const MIN_CHROMA: f64 = 0.006;
/// ...and by this many times the sole's chromaticity noise over the averaged pixels
/// (a pixel's noise over the root of the 2 [`ALONG_PX`] + 1 along the outline).
const MIN_SEPARATION: f64 = 3.0;
/// Pixels within a clamp's radius and this much more are left as they are, px.
const CLAMP_MARGIN_PX: f64 = 3.0;
/// A pixel is plane where its averaged share of plane is over this.
const PLANE_SHARE: f64 = 0.5;
/// Fewer reference pixels in a sector than this: the sector is left alone.
const MIN_REF_PX: usize = 30;
/// Distances are counted up to this (more than any depth used).
const FAR: u16 = 255;

/// The mask without the band of plane colour it keeps along its outline, or `None`
/// where it keeps none (or the image is not colour, `channels < 3`, or not of the mask's
/// size). `image` is row-major with `channels` interleaved bytes a pixel (RGB first);
/// `discs` are the clamps over the sole ([`crate::shadow::clamp_discs`]).
pub fn remove_plane_band(image: &[u8], channels: usize, mask: &Mask, discs: &[Disc]) -> Option<Mask> {
    let iw = mask.width() as usize;
    if channels < 3 || image.len() < iw * mask.height() as usize * channels {
        return None;
    }
    let pad = *PLANE_DEPTH.end() as usize + 1;
    let (x0, y0, w, h) = crate::watershed::window(mask, pad)?;
    let a: Vec<bool> = (0..w * h).map(|k| mask.get((k % w + x0) as i64, (k / w + y0) as i64)).collect();
    let din = city_block(&a, w, h, false);
    let dout = city_block(&a.iter().map(|v| !v).collect::<Vec<_>>(), w, h, true);
    let rgb = |k: usize| {
        let j = ((k / w + y0) * iw + k % w + x0) * channels;
        [f64::from(image[j]), f64::from(image[j + 1]), f64::from(image[j + 2])]
    };
    let clamped = |k: usize| {
        let (x, y) = ((k % w + x0) as f64, (k / w + y0) as f64);
        discs.iter().any(|d| d.near(x, y, CLAMP_MARGIN_PX))
    };
    let sector_of = sectors(&a, w)?;

    // Per sector: the sole's and the plane's reference pixels.
    let mut sole_px: Vec<Vec<usize>> = vec![Vec::new(); SECTORS];
    let mut plane_px: Vec<Vec<usize>> = vec![Vec::new(); SECTORS];
    // The band's pixels with their sectors (the only pixels whose sector is needed).
    let mut band = Vec::new();
    for k in 0..w * h {
        let (in_band, sole, plane) = (
            a[k] && (1..=MAX_DEPTH).contains(&din[k]),
            a[k] && SOLE_DEPTH.contains(&din[k]),
            !a[k] && PLANE_DEPTH.contains(&dout[k]),
        );
        if !(in_band || sole || plane) {
            continue;
        }
        let s = sector_of(k);
        if in_band {
            band.push((k, s));
        }
        if (sole || plane) && !clamped(k) {
            let refs = if sole { &mut sole_px } else { &mut plane_px };
            refs[s].push(k);
        }
    }
    let splits: Vec<Option<[f64; 3]>> = (0..SECTORS).map(|s| sole_share_row(&sole_px[s], &plane_px[s], &rgb)).collect();

    // Each band pixel's share of plane, where its sector is judged.
    let mut share = vec![f64::NAN; w * h];
    let mut candidates = Vec::new();
    for &(k, s) in &band {
        if let Some(row) = splits[s]
            && !clamped(k)
        {
            let c = rgb(k);
            share[k] = 1.0 - (row[0] * c[0] + row[1] * c[1] + row[2] * c[2]);
            candidates.push(k);
        }
    }
    if candidates.is_empty() {
        return None;
    }
    // A pixel at depth d stays a candidate while the averaged share at every depth up to
    // max(d, MIN_BAND) round it says plane.
    let mut sum = Integral::new(w, h);
    for depth in 1..=MAX_DEPTH {
        sum.fill(|k| (din[k] == depth && !share[k].is_nan()).then(|| share[k]));
        candidates.retain(|&k| {
            if din[k] < depth && depth > MIN_BAND {
                return true;
            }
            sum.mean(k % w, k / w, ALONG_PX).is_some_and(|m| m > PLANE_SHARE)
        });
        if candidates.is_empty() {
            return None;
        }
    }
    let mut out = mask.clone();
    for &k in &candidates {
        out.set((k % w + x0) as u32, (k / w + y0) as u32, false);
    }
    Some(out)
}

/// The row `r` with `r . c` the share of colour `c` that is the sole's, in the split of
/// `c` into the sole's median colour and the direction of the plane's (least squares);
/// `None` where the sector is not judged (too few reference pixels, or chromaticities
/// too near).
fn sole_share_row(sole: &[usize], plane: &[usize], rgb: &impl Fn(usize) -> [f64; 3]) -> Option<[f64; 3]> {
    if sole.len() < MIN_REF_PX || plane.len() < MIN_REF_PX {
        return None;
    }
    let chroma = |c: [f64; 3]| {
        let s = c[0] + c[1] + c[2] + 1.0;
        [c[0] / s, c[2] / s]
    };
    let sole_chroma: Vec<[f64; 2]> = sole.iter().map(|&k| chroma(rgb(k))).collect();
    let plane_chroma: Vec<[f64; 2]> = plane.iter().map(|&k| chroma(rgb(k))).collect();
    let (cs, cp) = (median2(&sole_chroma), median2(&plane_chroma));
    let sep = (cs[0] - cp[0]).hypot(cs[1] - cp[1]);
    let noise = (sole_chroma.iter().map(|c| (c[0] - cs[0]).powi(2) + (c[1] - cs[1]).powi(2)).sum::<f64>()
        / sole_chroma.len() as f64)
        .sqrt();
    let averaged = noise / ((2 * ALONG_PX + 1) as f64).sqrt();
    if sep < MIN_CHROMA || sep < MIN_SEPARATION * averaged {
        return None;
    }
    let s = median_rgb(sole, rgb);
    let p = median_rgb(plane, rgb);
    let pn = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    if pn <= 0.0 {
        return None;
    }
    let p = p.map(|v| v / pn);
    // Normal equations of [s p] [a b]^T = c; the first row of their inverse times [s p]^T.
    let (g11, g12) = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2], s[0] * p[0] + s[1] * p[1] + s[2] * p[2]);
    let det = g11 - g12 * g12;
    if det <= 1e-9 * g11 {
        return None;
    }
    Some([0, 1, 2].map(|i| (s[i] - g12 * p[i]) / det))
}

/// The per-component median of 2-vectors (the upper middle of an even count).
fn median2(v: &[[f64; 2]]) -> [f64; 2] {
    [0, 1].map(|i| {
        let mut c: Vec<f64> = v.iter().map(|x| x[i]).collect();
        let mid = c.len() / 2;
        *c.select_nth_unstable_by(mid, f64::total_cmp).1
    })
}

/// The per-channel median colour of pixels `px` (their byte histograms).
fn median_rgb(px: &[usize], rgb: &impl Fn(usize) -> [f64; 3]) -> [f64; 3] {
    let mut hist = [[0u32; 256]; 3];
    for &k in px {
        for (h, v) in hist.iter_mut().zip(rgb(k)) {
            h[v as usize] += 1;
        }
    }
    let half = px.len() as u32 / 2;
    hist.map(|h| {
        let mut run = 0;
        h.iter()
            .position(|&n| {
                run += n;
                run > half
            })
            .unwrap_or(255) as f64
    })
}

/// The sector of a window pixel round the centroid of the window's mask `a`; `None` for
/// an empty mask.
fn sectors(a: &[bool], w: usize) -> Option<impl Fn(usize) -> usize> {
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (k, _) in a.iter().enumerate().filter(|(_, v)| **v) {
        n += 1.0;
        sx += (k % w) as f64;
        sy += (k / w) as f64;
    }
    if n == 0.0 {
        return None;
    }
    let (cx, cy) = (sx / n, sy / n);
    Some(move |k: usize| {
        let turn = ((k / w) as f64 - cy).atan2((k % w) as f64 - cx) + std::f64::consts::PI;
        ((turn / std::f64::consts::TAU * SECTORS as f64) as usize).min(SECTORS - 1)
    })
}

/// The city-block distance of each set pixel of `a` (`w` x `h`) to the nearest unset
/// one, 0 for unset pixels, at most [`FAR`]. Beyond the window counts as unset unless
/// `beyond_set` (then it is not there at all).
fn city_block(a: &[bool], w: usize, h: usize, beyond_set: bool) -> Vec<u16> {
    let edge = if beyond_set { FAR } else { 0 };
    let mut d: Vec<u16> = a.iter().map(|&v| if v { FAR } else { 0 }).collect();
    for y in 0..h {
        for x in 0..w {
            let k = y * w + x;
            let left = if x > 0 { d[k - 1] } else { edge };
            let up = if y > 0 { d[k - w] } else { edge };
            d[k] = d[k].min(left.saturating_add(1)).min(up.saturating_add(1)).min(FAR);
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let k = y * w + x;
            let right = if x + 1 < w { d[k + 1] } else { edge };
            let down = if y + 1 < h { d[k + w] } else { edge };
            d[k] = d[k].min(right.saturating_add(1)).min(down.saturating_add(1));
        }
    }
    d
}

/// Sums and counts of the values a window's pixels have (some have none), by integral
/// images.
struct Integral {
    w: usize,
    h: usize,
    sum: Vec<f64>,
    count: Vec<u32>,
}

impl Integral {
    fn new(w: usize, h: usize) -> Self {
        Self { w, h, sum: vec![0.0; (w + 1) * (h + 1)], count: vec![0; (w + 1) * (h + 1)] }
    }

    /// Fills the integrals of the values `value(k)` of the window's pixels `k`.
    fn fill(&mut self, value: impl Fn(usize) -> Option<f64>) {
        let w1 = self.w + 1;
        for y in 0..self.h {
            let (mut run, mut n) = (0.0, 0);
            for x in 0..self.w {
                if let Some(v) = value(y * self.w + x) {
                    run += v;
                    n += 1;
                }
                let i = (y + 1) * w1 + x + 1;
                self.sum[i] = self.sum[i - w1] + run;
                self.count[i] = self.count[i - w1] + n;
            }
        }
    }

    /// The mean of the values in the (2 r + 1) square round `(x, y)`, clipped to the
    /// window; `None` where it holds none.
    fn mean(&self, x: usize, y: usize, r: usize) -> Option<f64> {
        let (xa, ya) = (x.saturating_sub(r), y.saturating_sub(r));
        let (xb, yb) = ((x + r + 1).min(self.w), (y + r + 1).min(self.h));
        let w1 = self.w + 1;
        let n =
            self.count[yb * w1 + xb] + self.count[ya * w1 + xa] - self.count[ya * w1 + xb] - self.count[yb * w1 + xa];
        (n > 0).then(|| {
            (self.sum[yb * w1 + xb] + self.sum[ya * w1 + xa] - self.sum[ya * w1 + xb] - self.sum[yb * w1 + xa])
                / f64::from(n)
        })
    }
}
