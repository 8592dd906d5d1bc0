//! The band of plane a sole's mask keeps, told by its colour.
//!
//! Where the sole's drop shadow darkens the plane to the sole's own brightness, the mask
//! keeps a band of it that no edge of brightness parts from the sole, and the shadow
//! model of [`crate::shadow`] cannot always tell it either: the mask grown by a band on
//! the far side casts, beyond its outline, the same shadow as the sole does. Its colour
//! can: a shadow scales the plane's light, so the shadowed plane keeps the plane's
//! chromaticity, a little off the sole's when the two are different materials (about one
//! noise level a pixel).
//!
//! So each pixel within `MAX_DEPTH` of the outline is split into the sole's colour and
//! the plane's, both measured per angular sector (the sole `SOLE_DEPTH` inside the
//! outline, the plane `PLANE_DEPTH` outside it): `c = a * sole + b * plane_direction`
//! by least squares, where `b`, the plane's brightness, is free (the shade) and `1 - a`
//! is how much of the pixel is plane. Mixing is linear in that split, so a sole pixel
//! blurred with a little bright plane at a sharp edge stays mostly sole (chromaticity
//! alone is not: a black sole's edge pixels take the plane's hue). One pixel says little,
//! so the share is averaged over the pixels at the same depth within `ALONG_PX` along
//! the outline, and a pixel leaves the mask where that average is over a half at its
//! depth and at every depth between it and the outline (at least `MIN_BAND` deep: a
//! sound mask's outline pixels are part plane).
//!
//! A sector whose sole and plane have nearly one chromaticity (`MIN_CHROMA`,
//! `MIN_SEPARATION`), or whose split is too noisy to decide (`MIN_SHARE_MARGIN`), is
//! left alone. Clamps ([`Disc`]) are neither sole nor plane, and the pixels near them are
//! left alone too.
//!
//! It takes about 3 ms a photo on one core (measurements: `docs/experiments.md`). The
//! stage assumes a shadow keeps the plane's hue, which a coloured ambient breaks.

use crate::integral::SummedArea;
use crate::mask::Mask;
use crate::shadow::{Disc, SECTORS};

/// The sole's colour is measured this deep inside the outline (city-block px)...
const SOLE_DEPTH: std::ops::RangeInclusive<u16> = 8..=20;
/// ...and the plane's this far outside it.
const PLANE_DEPTH: std::ops::RangeInclusive<u16> = 8..=25;
/// The deepest a band of plane may reach into the mask, px: a soft shadow's width and
/// blur, not a part of the sole.
const MAX_DEPTH: u16 = 10;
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
/// ...and where the noise of the share of the sole's own pixels, over the root of the
/// 2 [`ALONG_PX`] + 1 averaged, is under the half share that decides by this many times.
const MIN_SHARE_MARGIN: f64 = 2.0;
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
    let a: Vec<bool> = crate::shadow::crop(mask, x0, y0, w, h).as_raw().iter().map(|&v| v != 0).collect();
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
/// `None` where the sector is not judged (too few reference pixels, chromaticities too
/// near, or a split too noisy).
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
    let row = [0, 1, 2].map(|i| (s[i] - g12 * p[i]) / det);
    // Where the two colours are nearly parallel (a near-black sole) the split amplifies
    // the noise: judge only where the sole's own pixels, averaged as the band's are,
    // stay clear of the half share that decides.
    let shares: Vec<f64> =
        sole.iter().map(|&k| rgb(k)).map(|c| row[0] * c[0] + row[1] * c[1] + row[2] * c[2]).collect();
    let mean = shares.iter().sum::<f64>() / shares.len() as f64;
    let sd = (shares.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / shares.len() as f64).sqrt();
    (PLANE_SHARE >= MIN_SHARE_MARGIN * sd / ((2 * ALONG_PX + 1) as f64).sqrt()).then_some(row)
}

/// The per-component median of 2-vectors (the upper middle of an even count).
fn median2(v: &[[f64; 2]]) -> [f64; 2] {
    [0, 1].map(|i| {
        let mut c: Vec<f64> = v.iter().map(|x| x[i]).collect();
        crate::median::upper_median(&mut c, f64::total_cmp).unwrap_or(f64::NAN)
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

/// The sector of a window pixel round the centroid of the window's mask `a` (16, each
/// with its own sole and plane colour: the light falls off across the photo, and a sole
/// and its plane each vary); `None` for an empty mask.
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
    Some(move |k: usize| crate::shadow::sector((k % w) as f64 - cx, (k / w) as f64 - cy))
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

/// Sums and counts of the values a window's pixels have (some have none), by
/// summed-area tables.
struct Integral {
    w: usize,
    h: usize,
    sum: SummedArea<f64>,
    count: SummedArea<u32>,
    /// The values of the last fill, each pixel's read once for both tables.
    values: Vec<Option<f64>>,
}

impl Integral {
    fn new(w: usize, h: usize) -> Self {
        Self { w, h, sum: SummedArea::new(w, h), count: SummedArea::new(w, h), values: Vec::with_capacity(w * h) }
    }

    /// Fills the integrals of the values `value(k)` of the window's pixels `k`.
    fn fill(&mut self, value: impl Fn(usize) -> Option<f64>) {
        let (w, n) = (self.w, self.w * self.h);
        self.values.clear();
        self.values.extend((0..n).map(value));
        let values = &self.values;
        self.sum.fill_rows(|y, row| {
            for (o, v) in row.iter_mut().zip(&values[y * w..]) {
                *o = v.unwrap_or(0.0);
            }
        });
        self.count.fill_rows(|y, row| {
            for (o, v) in row.iter_mut().zip(&values[y * w..]) {
                *o = u32::from(v.is_some());
            }
        });
    }

    /// The mean of the values in the (2 r + 1) square round `(x, y)`, clipped to the
    /// window; `None` where it holds none.
    fn mean(&self, x: usize, y: usize, r: usize) -> Option<f64> {
        let (x, y, r) = (x as i64, y as i64, r as i64);
        let (a, b) = ((x - r, y - r), (x + r + 1, y + r + 1));
        let n = self.count.sum(a, b);
        (n > 0).then(|| self.sum.sum(a, b) / f64::from(n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shadow::tests::{H, W, box_share, coverage, ellipse};
    use proptest::prelude::*;

    /// A colour photo: a sole of colour `sole` (its edge pixels mixed with the plane by
    /// their coverage, 4 x 4 samples) on a plane of colour `plane` darkened by 45 % under
    /// the sole's shadow (the ellipse moved by `d`, box-blurred by radius 3), a 3 x 3 lens
    /// blur, and a fixed noise of +-4 per channel. Returns the photo and the shadow's
    /// share per pixel.
    fn scene(sole: [f64; 3], plane: [f64; 3], d: [i64; 2]) -> (Vec<u8>, Vec<f64>) {
        let shade = box_share(&ellipse(d[0] as f64, d[1] as f64), 3);
        let sharp: Vec<[f64; 3]> = (0..(W * H) as usize)
            .map(|k| {
                let c = coverage(k as u32 % W, k as u32 / W);
                let f = 1.0 - 0.45 * shade[k];
                [0, 1, 2].map(|i| c * sole[i] + (1.0 - c) * plane[i] * f)
            })
            .collect();
        let at = |x: i64, y: i64| {
            sharp[(y.clamp(0, i64::from(H) - 1) * i64::from(W) + x.clamp(0, i64::from(W) - 1)) as usize]
        };
        let mut img = Vec::with_capacity((W * H * 3) as usize);
        let mut state = 12345u64;
        for k in 0..i64::from(W * H) {
            let (x, y) = (k % i64::from(W), k / i64::from(W));
            for i in 0..3 {
                let v = (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dx, dy))).map(|(dx, dy)| at(x + dx, y + dy)[i]);
                let v = v.sum::<f64>() / 9.0;
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let noise = ((state >> 33) % 9) as f64 - 4.0;
                img.push((v + noise).clamp(0.0, 255.0) as u8);
            }
        }
        (img, shade)
    }

    /// The sole and the mask a segmentation keeps of `scene`: the sole and its shadow out
    /// to the middle of the shadow's ramp.
    fn kept(shade: &[f64]) -> (Mask, Mask) {
        let sole = ellipse(0.0, 0.0);
        let mut kept = sole.clone();
        for (k, &g) in shade.iter().enumerate() {
            if g > 0.5 {
                kept.set(k as u32 % W, k as u32 / W, true);
            }
        }
        (sole, kept)
    }

    /// A wood-coloured plane, and a sole of the fully shadowed plane's brightness (sum
    /// 291) but not its chromaticity (red 0.378 against 0.396, blue 0.282 against 0.264).
    const PLANE: [f64; 3] = [210.0, 180.0, 140.0];
    const SOLE: [f64; 3] = [110.0, 99.0, 82.0];

    #[test]
    fn a_band_of_shadow_of_the_soles_brightness_is_told_by_its_colour() {
        let (img, shade) = scene(SOLE, PLANE, [5, 4]);
        let (sole, kept) = kept(&shade);
        let before = kept.iou(&sole);
        assert!(before < 0.96, "the band is there: IoU {before}");
        let trimmed = remove_plane_band(&img, 3, &kept, &[]).expect("a band");
        let after = trimmed.iou(&sole);
        assert!(after > 0.985, "IoU {before} -> {after}");
        // It only removes, and what it removes is nearly all plane.
        assert_eq!(trimmed.and_not(&kept).area(), 0);
        let removed = kept.and_not(&trimmed);
        let wrong = removed.and(&sole).area();
        assert!(wrong * 20 < removed.area(), "{wrong} of {} removed pixels are sole", removed.area());
    }

    #[test]
    fn a_sound_mask_keeps_its_outline() {
        // The same photo with the mask on the sole's own outline: its edge pixels are part
        // plane, but no band of plane is two pixels deep.
        let (img, _) = scene(SOLE, PLANE, [5, 4]);
        let sole = ellipse(0.0, 0.0);
        let after = remove_plane_band(&img, 3, &sole, &[]).map_or(1.0, |m| m.iou(&sole));
        assert!(after > 0.998, "IoU {after}");
    }

    #[test]
    fn a_black_soles_blurred_edge_is_not_plane() {
        // Its edge pixels take the plane's hue (chromaticity alone would call them plane),
        // but they are mostly sole.
        let (img, _) = scene([12.0, 11.0, 10.0], PLANE, [0, 0]);
        let sole = ellipse(0.0, 0.0);
        let after = remove_plane_band(&img, 3, &sole, &[]).map_or(1.0, |m| m.iou(&sole));
        assert!(after > 0.998, "IoU {after}");
    }

    #[test]
    fn a_plane_of_the_soles_chromaticity_is_not_judged() {
        // A grey sole on a grey plane: the split is noise, so nothing is trimmed, band or not.
        let (img, shade) = scene([120.0, 120.0, 120.0], [200.0, 200.0, 200.0], [5, 4]);
        let (_, kept) = kept(&shade);
        assert_eq!(remove_plane_band(&img, 3, &kept, &[]), None);
    }

    #[test]
    fn a_grey_photo_or_a_photo_of_another_size_is_left_alone() {
        let (img, shade) = scene(SOLE, PLANE, [5, 4]);
        let (_, kept) = kept(&shade);
        let grey: Vec<u8> = img.chunks_exact(3).map(|c| c[0]).collect();
        assert_eq!(remove_plane_band(&grey, 1, &kept, &[]), None);
        assert_eq!(remove_plane_band(&img[..img.len() / 2], 3, &kept, &[]), None);
        assert_eq!(remove_plane_band(&img, 3, &Mask::new(W, H), &[]), None);
    }

    #[test]
    fn pixels_beside_a_clamp_stay() {
        let (img, shade) = scene(SOLE, PLANE, [5, 4]);
        let (_, kept) = kept(&shade);
        let free = remove_plane_band(&img, 3, &kept, &[]).expect("a band");
        // A disc over the far side's band (the shadow falls down and right).
        let disc = Disc { centre: [170.0, 125.0], radius: 15.0 };
        let clamped = remove_plane_band(&img, 3, &kept, &[disc]).expect("a band");
        let mut near = 0;
        for y in 0..H {
            for x in 0..W {
                if disc.near(f64::from(x), f64::from(y), CLAMP_MARGIN_PX) {
                    assert_eq!(clamped.get(x.into(), y.into()), kept.get(x.into(), y.into()), "({x}, {y})");
                    near += usize::from(kept.get(x.into(), y.into()) != free.get(x.into(), y.into()));
                }
            }
        }
        assert!(near > 20, "the disc covers some of the band the free trim removes: {near} px");
    }

    fn brute_city_block(a: &[bool], w: usize, h: usize, beyond_set: bool) -> Vec<u16> {
        (0..w * h)
            .map(|k| {
                if !a[k] {
                    return 0;
                }
                let (x, y) = ((k % w) as i64, (k / w) as i64);
                let mut best = i64::from(FAR);
                for j in (0..w * h).filter(|&j| !a[j]) {
                    best = best.min(((j % w) as i64 - x).abs() + ((j / w) as i64 - y).abs());
                }
                if !beyond_set {
                    // The nearest pixel beyond the window.
                    best = best.min((x + 1).min(y + 1).min(w as i64 - x).min(h as i64 - y));
                }
                best as u16
            })
            .collect()
    }

    proptest! {
        #[test]
        fn city_block_distances_are_the_brute_forces(
            w in 1usize..14,
            h in 1usize..14,
            seed in any::<u64>(),
            density in 0.3f64..0.97,
            beyond_set in any::<bool>(),
        ) {
            let mut state = seed;
            let a: Vec<bool> = (0..w * h)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    ((state >> 11) as f64 / (1u64 << 53) as f64) < density
                })
                .collect();
            prop_assert_eq!(city_block(&a, w, h, beyond_set), brute_city_block(&a, w, h, beyond_set));
        }

        #[test]
        fn integral_means_are_the_brute_forces(
            w in 1usize..12,
            h in 1usize..12,
            values in proptest::collection::vec(proptest::option::of(-2.0f64..2.0), 144),
            x in 0usize..12,
            y in 0usize..12,
            r in 0usize..5,
        ) {
            let (x, y) = (x % w, y % h);
            let mut sum = Integral::new(w, h);
            sum.fill(|k| values[k]);
            let inside: Vec<f64> = (0..w * h)
                .filter(|k| (k % w).abs_diff(x) <= r && (k / w).abs_diff(y) <= r)
                .filter_map(|k| values[k])
                .collect();
            let want = (!inside.is_empty()).then(|| inside.iter().sum::<f64>() / inside.len() as f64);
            match (sum.mean(x, y, r), want) {
                (Some(a), Some(b)) => prop_assert!((a - b).abs() < 1e-9, "{} {}", a, b),
                (a, b) => prop_assert_eq!(a, b),
            }
        }
    }
}
