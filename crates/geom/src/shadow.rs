//! The band of drop shadow a sole's outline can keep.
//!
//! A sole casts a soft shadow on the plane: its own mask moved a few pixels away from the
//! light, blurred and darkening what it covers. Where the shadowed plane has the sole's
//! colour (a brown sole on wood, a grey one on a light grey bench), no edge separates the
//! two and every segmentation, thresholded, learned or watershed-refined, keeps a band
//! of shadow on one side. What tells it is the shadow's shape: it is the sole moved by
//! one vector, so it shows beyond the outline on the far side only, and its edge there is
//! the blurred ramp of the sole's own edge on the near side.
//!
//! [`find_band`] fits that model to the plane around a mask `A`. For a shadow vector `d`
//! and blur radius `r` the plane is `b - c * box_r(S + d)` per angular sector (`b`, `c`
//! fitted, `c >= 0`; the sole's own pixels a constant per sector), once with `S = A` (the
//! mask holds no shadow) and once with `S = A AND (A - d)` (its band on the far side is
//! shadow). The trimmed model wins when its residual is under [`MAX_RATIO`] times the
//! best untrimmed one's over the same pixels: a sound mask's dark band of visible shadow just
//! outside it, or its sharp edge on the far side, fits only the untrimmed model.
//!
//! Clamps over the sole ([`clamp_discs`], found as the circular bites they leave in the
//! mask) are part of the model: they cast their shadow with the sole, their own bright
//! pixels are left out of the fitted ring, and a sole pixel whose partner `d` away lies
//! under a clamp stays in the trimmed mask. Blind to them, the fit took a clamp's disc
//! and its shadow for shade, and a trim bit a strip of sole off the side of each bite
//! (docs/experiments.md, "geom::shadow::clamp_discs").
//!
//! The search is coarse to fine (eight directions at three reaches, then each model's
//! best at every radius, then the best neighbouring vector of each while one is better),
//! over an integral image of each candidate sole: 14 ms a photo median on one core (20 ms
//! p90), the search for clamps 3 ms of it.

use crate::integral::SummedArea;
use crate::mask::Mask;
use crate::morph;

/// The longest shadow vector sought, px.
pub const MAX_OFFSET_PX: i64 = 10;
/// The box blur radii sought, px.
const RADII: std::ops::RangeInclusive<i64> = 2..=5;
/// The radius of the coarse search.
const COARSE_RADIUS: i64 = 4;
/// At most this many steps of the fine search to a better neighbouring vector: one step
/// alone stopped short of the best (docs/experiments.md, "geom::shadow::CLIMB_STEPS").
const CLIMB_STEPS: usize = 8;
/// Angular sectors around the mask's centroid, each with its own plane and sole level.
pub(crate) const SECTORS: usize = 16;
/// The fitted ring: pixels within this many (as a square) outside the mask...
const OUT_PX: u32 = 15;
/// ...and within this many inside it...
const IN_PX: u32 = 10;
/// ...but not within this many of its outline. A sharp edge's partly covered pixels fit
/// neither a constant sole nor the plane; a blurred ramp explains them better, so with
/// them in, the trimmed model (a ramp at the outline) would win on sound masks
/// (measurements: `docs/experiments.md`).
const EDGE_SKIP_PX: u32 = 1;
/// The window round the mask: the ring, the longest vector and the widest blur.
const WINDOW_PAD: usize = OUT_PX as usize + MAX_OFFSET_PX as usize + *RADII.end() as usize + 1;
/// Fewer ring pixels than this (a mask of a few pixels) are no evidence either way.
const MIN_RING_PX: usize = 200;
/// [`remove_band`] trims where the trimmed model's residual is under this share of the
/// untrimmed one's: a clear win only, so that a sound mask stays as it is (measurements: `docs/experiments.md`).
pub const MAX_RATIO: f64 = 0.98;
/// A clamp's bite is sought as what a closing by a disc of this radius adds to the mask,
/// px: wider than a clamp's disc on the default camera (9-14 mm at about 1.5 px/mm),
/// narrower than a sole's gentle concavities.
const BITE_CLOSE_PX: f64 = 24.0;
/// A bite is at least this many pixels (a burr's root or a pixel notch is not one).
const MIN_BITE_PX: u64 = 60;
/// A clamp's arc is fitted by at least this many of its pixels.
const MIN_ARC_PX: usize = 16;
/// The radii a clamp's disc may have, px.
const DISC_RADII: (f64, f64) = (10.0, 34.0);
/// The arc's pixels lie within this root mean square distance of the fitted circle, px.
const MAX_ARC_RMS_PX: f64 = 1.5;
/// The share of a bite's edge pixels the circle is refitted to, nearest first.
const ARC_KEEP: f64 = 0.7;
/// A disc covers the pixels within its radius and this much more (its anti-aliased rim,
/// and the fitted arc's pixels lie half a pixel inside it).
const DISC_MARGIN_PX: f64 = 1.0;

/// A clamp's disc over the sole, found from the circular bite it leaves in the mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    /// The centre, image px.
    pub centre: [f64; 2],
    /// The radius, px.
    pub radius: f64,
}

impl Disc {
    fn covers(&self, x: f64, y: f64) -> bool {
        self.near(x, y, DISC_MARGIN_PX)
    }

    /// Whether `(x, y)` lies within the radius and `margin` more.
    pub fn near(&self, x: f64, y: f64, margin: f64) -> bool {
        let (dx, dy) = (x - self.centre[0], y - self.centre[1]);
        let r = self.radius + margin;
        dx * dx + dy * dy <= r * r
    }
}

/// A band of shadow found in a mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    /// The shadow's offset from the sole, px (`u` right, `v` down).
    pub offset: [i64; 2],
    /// The shadow's box blur radius, px.
    pub radius: i64,
    /// The trimmed model's residual over the untrimmed one's (under 1: the trim fits better).
    pub ratio: f64,
}

/// The share of the box of radius `r` about `(x, y)` of a binary window (its table `t`)
/// that is set; outside the window counts as unset.
fn box_share_at(t: &SummedArea<u32>, x: i64, y: i64, r: i64) -> f64 {
    f64::from(t.sum((x - r, y - r), (x + r + 1, y + r + 1))) / ((2 * r + 1) * (2 * r + 1)) as f64
}

/// One ring pixel: window position and index, brightness (the channels' sum), sector.
struct RingPx {
    x: i64,
    y: i64,
    i: usize,
    v: f64,
    sector: usize,
}

/// Sums for a least-squares line `v = b - c g` (plane pixels) and a constant (sole pixels).
#[derive(Clone, Copy, Default)]
struct Sums {
    n: f64,
    v: f64,
    g: f64,
    gg: f64,
    vg: f64,
    vv: f64,
    sole_n: f64,
    sole_v: f64,
    sole_vv: f64,
}

impl Sums {
    fn residual(&self) -> f64 {
        let mut r = 0.0;
        if self.n >= 2.0 {
            let svv = self.vv - self.v * self.v / self.n;
            let sgg = self.gg - self.g * self.g / self.n;
            let svg = self.vg - self.v * self.g / self.n;
            // The shadow only darkens: a line that brightens with g is no shadow.
            r += if sgg > 1e-9 && svg < 0.0 { svv - svg * svg / sgg } else { svv };
        }
        if self.sole_n >= 1.0 {
            r += self.sole_vv - self.sole_v * self.sole_v / self.sole_n;
        }
        r.max(0.0)
    }
}

/// The ring around a mask with the window it lies in.
struct Ring {
    w: usize,
    h: usize,
    /// The mask in the window.
    a: Vec<bool>,
    /// The clamps' discs in the window.
    k: Vec<bool>,
    px: Vec<RingPx>,
}

impl Ring {
    fn new(image: &[u8], channels: usize, mask: &Mask, discs: &[Disc]) -> Option<Self> {
        let iw = mask.width() as usize;
        if channels == 0 || image.len() < iw * mask.height() as usize * channels {
            return None;
        }
        let (x0, y0, w, h) = crate::watershed::window(mask, WINDOW_PAD)?;
        let win = crop(mask, x0, y0, w, h);
        let c = win.centroid().ok()?;
        let clamped: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w + x0) as f64, (i / w + y0) as f64);
                discs.iter().any(|d| d.covers(x, y))
            })
            .collect();
        let (outer, inner) = (morph::dilate_square(&win, OUT_PX), morph::erode_square(&win, IN_PX));
        let (edge_out, edge_in) = (morph::dilate_square(&win, EDGE_SKIP_PX), morph::erode_square(&win, EDGE_SKIP_PX));
        let mut px = Vec::new();
        let rings = outer.as_raw().iter().zip(inner.as_raw()).zip(edge_out.as_raw().iter().zip(edge_in.as_raw()));
        for (k, ((&o, &i), (&eo, &ei))) in rings.enumerate() {
            let (x, y) = ((k % w) as i64, (k / w) as i64);
            // Every other pixel, as a checkerboard, is enough for the fit.
            if o == 0 || i != 0 || (eo != 0 && ei == 0) || (x + y) % 2 != 0 || clamped[k] {
                continue;
            }
            let j = ((y as usize + y0) * iw + x as usize + x0) * channels;
            let v = image[j..j + channels].iter().map(|&c| f64::from(c)).sum();
            px.push(RingPx { x, y, i: k, v, sector: sector(x as f64 - c.x, y as f64 - c.y) });
        }
        let a = win.as_raw().iter().map(|&v| v != 0).collect();
        Some(Self { w, h, a, k: clamped, px })
    }

    /// Row `y` of the trimmed mask in the window (1 in, 0 out): a pixel of A stays where
    /// the pixel `d` from it is in A or under a clamp.
    fn trimmed_row(&self, d: [i64; 2], y: usize, out: &mut [u32]) {
        out.fill(0);
        let py = y as i64 + d[1];
        if !(0..self.h as i64).contains(&py) || d[0].unsigned_abs() as usize >= self.w {
            return;
        }
        let row = &self.a[y * self.w..(y + 1) * self.w];
        let (pa, pk) = (&self.a[py as usize * self.w..][..self.w], &self.k[py as usize * self.w..][..self.w]);
        // Pixel x pairs with partner x + dx, where both are in the window.
        let s = d[0].unsigned_abs() as usize;
        let (out, row, pa, pk) = if d[0] >= 0 {
            (&mut out[..self.w - s], &row[..self.w - s], &pa[s..], &pk[s..])
        } else {
            (&mut out[s..], &row[s..], &pa[..self.w - s], &pk[..self.w - s])
        };
        for (((o, &a), &b), &k) in out.iter_mut().zip(row).zip(pa).zip(pk) {
            *o = u32::from(a && (b || k));
        }
    }

    /// Whether window pixel `i` at `(x, y)` is in the trimmed mask.
    fn in_trimmed(&self, d: [i64; 2], x: i64, y: i64, i: usize) -> bool {
        let (px, py) = (x + d[0], y + d[1]);
        self.a[i] && px >= 0 && py >= 0 && px < self.w as i64 && py < self.h as i64 && {
            let j = (py * self.w as i64 + px) as usize;
            self.a[j] || self.k[j]
        }
    }

    /// The model's residual for sole `s` (its integral `si`), shadow vector `d`, radius `r`.
    fn residual(&self, trimmed: bool, si: &SummedArea<u32>, d: [i64; 2], r: i64) -> f64 {
        let mut sums = [Sums::default(); SECTORS];
        for p in &self.px {
            let t = &mut sums[p.sector];
            let sole = if trimmed { self.in_trimmed(d, p.x, p.y, p.i) } else { self.a[p.i] };
            if sole {
                t.sole_n += 1.0;
                t.sole_v += p.v;
                t.sole_vv += p.v * p.v;
            } else {
                let g = box_share_at(si, p.x - d[0], p.y - d[1], r);
                t.n += 1.0;
                t.v += p.v;
                t.g += g;
                t.gg += g * g;
                t.vg += p.v * g;
                t.vv += p.v * p.v;
            }
        }
        sums.iter().map(Sums::residual).sum()
    }
}

/// The clamps over a sole: each bite of the mask (what a closing by a
/// [`BITE_CLOSE_PX`] disc adds, one 8-connected part of at least [`MIN_BITE_PX`]) whose
/// edge against the mask is an arc of a circle (`fit_circle`).
/// A clamp hides part of the sole and part of the plane and casts its own shadow; the
/// shadow model that leaves it out mistakes it for shade.
pub fn clamp_discs(mask: &Mask) -> Vec<Disc> {
    // A closing adds nothing outside the mask's bounds: work in its window.
    let Some((x0, y0, w, h)) = crate::watershed::window(mask, 2) else { return Vec::new() };
    let win = crop(mask, x0, y0, w, h);
    let bites = morph::close_disc(&win, BITE_CLOSE_PX).and_not(&win);
    let (labels, parts) = crate::contour::components(&bites);
    let mut arcs: Vec<Vec<[f64; 2]>> = vec![Vec::new(); parts.len()];
    for (k, &l) in labels.iter().enumerate() {
        if l == 0 || parts[l as usize - 1].0 < MIN_BITE_PX {
            continue;
        }
        let (x, y) = ((k % w) as i64, (k / w) as i64);
        if win.get(x + 1, y) || win.get(x - 1, y) || win.get(x, y + 1) || win.get(x, y - 1) {
            arcs[l as usize - 1].push([(x as usize + x0) as f64, (y as usize + y0) as f64]);
        }
    }
    arcs.iter().filter(|a| a.len() >= MIN_ARC_PX).filter_map(|a| fit_circle(a)).collect()
}

/// The sector of [`SECTORS`] of the direction `(dx, dy)` from a mask's centroid (the
/// first from -pi, counted the way `atan2` turns).
pub(crate) fn sector(dx: f64, dy: f64) -> usize {
    let turn = dy.atan2(dx) + std::f64::consts::PI;
    ((turn / std::f64::consts::TAU * SECTORS as f64) as usize).min(SECTORS - 1)
}

/// The `w` x `h` part of `mask` from `(x0, y0)` (inside it).
pub(crate) fn crop(mask: &Mask, x0: usize, y0: usize, w: usize, h: usize) -> Mask {
    let iw = mask.width() as usize;
    let mut win = Mask::new(w as u32, h as u32);
    for (row, src) in win.as_raw_mut().chunks_exact_mut(w).zip(mask.as_raw()[y0 * iw..].chunks_exact(iw)) {
        row.copy_from_slice(&src[x0..x0 + w]);
    }
    win
}

/// The circle through a bite's arc, robust to the bite's other edges (where the closing
/// bridged a gap beside the clamp): Kasa's fit, then four times again on the nearest
/// [`ARC_KEEP`] of the points; kept when those lie within [`MAX_ARC_RMS_PX`] of it
/// (root mean square), at least [`MIN_ARC_PX`] of all the points and half of them lie
/// within that distance, and its radius is a clamp's.
fn fit_circle(points: &[[f64; 2]]) -> Option<Disc> {
    let mut disc = kasa(points)?;
    let mut kept: Vec<[f64; 2]> = Vec::with_capacity(points.len());
    let keep = ((points.len() as f64 * ARC_KEEP) as usize).max(3);
    for _ in 0..4 {
        kept.clear();
        kept.extend_from_slice(points);
        kept.sort_by(|p, q| arc_miss(&disc, p).total_cmp(&arc_miss(&disc, q)));
        kept.truncate(keep);
        disc = kasa(&kept)?;
    }
    let near = points.iter().filter(|p| arc_miss(&disc, p) <= MAX_ARC_RMS_PX).count();
    let rms = (kept.iter().map(|p| arc_miss(&disc, p).powi(2)).sum::<f64>() / kept.len() as f64).sqrt();
    (rms <= MAX_ARC_RMS_PX
        && near >= MIN_ARC_PX
        && 2 * near >= points.len()
        && (DISC_RADII.0..=DISC_RADII.1).contains(&disc.radius))
    .then_some(disc)
}

/// How far a point lies from a disc's circle, px.
fn arc_miss(disc: &Disc, p: &[f64; 2]) -> f64 {
    ((p[0] - disc.centre[0]).hypot(p[1] - disc.centre[1]) - disc.radius).abs()
}

/// Kasa's algebraic circle fit: `x^2 + y^2 + D x + E y + F = 0` by least squares, about
/// the points' mean; `None` for collinear points.
fn kasa(points: &[[f64; 2]]) -> Option<Disc> {
    let n = points.len() as f64;
    let m = points.iter().fold([0.0, 0.0], |s, p| [s[0] + p[0] / n, s[1] + p[1] / n]);
    let (mut suu, mut suv, mut svv, mut suz, mut svz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let (u, v) = (p[0] - m[0], p[1] - m[1]);
        let z = u * u + v * v;
        suu += u * u;
        suv += u * v;
        svv += v * v;
        suz += u * z;
        svz += v * z;
    }
    // With the points centred the circle's centre (a, b) solves
    // [suu suv; suv svv] (a, b) = (suz, svz) / 2.
    let det = suu * svv - suv * suv;
    if det.abs() < 1e-9 * (suu + svv).powi(2).max(1e-12) {
        return None;
    }
    let a = (svv * suz - suv * svz) / (2.0 * det);
    let b = (suu * svz - suv * suz) / (2.0 * det);
    let radius = (a * a + b * b + (suu + svv) / n).sqrt();
    radius.is_finite().then_some(Disc { centre: [m[0] + a, m[1] + b], radius })
}

/// The coarse search's vectors: eight directions at reaches 3, 6 and 9 px.
fn coarse_offsets() -> impl Iterator<Item = [i64; 2]> {
    (0..8).flat_map(|k| {
        let t = f64::from(k) * std::f64::consts::FRAC_PI_4;
        [3.0, 6.0, 9.0].map(|m: f64| [(m * t.cos()).round() as i64, (m * t.sin()).round() as i64])
    })
}

/// Fits the shadow model to the plane around `mask` (the photo `image`, `channels`
/// interleaved bytes a pixel, of the mask's size): the band of shadow the mask keeps, if
/// the trimmed model fits better than the untrimmed one at all (`ratio < 1`); `None` for
/// an empty mask or an image of another size.
pub fn find_band(image: &[u8], channels: usize, mask: &Mask) -> Option<Band> {
    find_band_among(image, channels, mask, &clamp_discs(mask))
}

/// [`find_band`] with the clamps' discs known: they cast shadow with the sole, their
/// pixels are left out of the fitted ring, and a sole pixel whose partner `d` away is
/// under a clamp stays.
fn find_band_among(image: &[u8], channels: usize, mask: &Mask, discs: &[Disc]) -> Option<Band> {
    let ring = Ring::new(image, channels, mask, discs)?;
    if ring.px.len() < MIN_RING_PX {
        return None;
    }
    let with_clamps = |y: usize, row: &mut [u32]| {
        for (o, &k) in row.iter_mut().zip(&ring.k[y * ring.w..(y + 1) * ring.w]) {
            *o |= u32::from(k);
        }
    };
    let mut ai = SummedArea::new(ring.w, ring.h);
    ai.fill_rows(|y, row| {
        for (o, &a) in row.iter_mut().zip(&ring.a[y * ring.w..(y + 1) * ring.w]) {
            *o = u32::from(a);
        }
        with_clamps(y, row);
    });
    let mut ti = SummedArea::new(ring.w, ring.h);
    let mut trimmed_residual = |d: [i64; 2], radii: std::ops::RangeInclusive<i64>| {
        ti.fill_rows(|y, row| {
            ring.trimmed_row(d, y, row);
            with_clamps(y, row);
        });
        radii
            .map(|r| (ring.residual(true, &ti, d, r), r))
            .fold((f64::INFINITY, 0), |b, e| if e.0 < b.0 { e } else { b })
    };
    let untrimmed = |d: [i64; 2], r: i64| ring.residual(false, &ai, d, r);
    // Coarse: the untrimmed model also with no shadow beyond the mask at all.
    let (mut best_a, mut best_t) = ((f64::INFINITY, [0, 0], 0), (f64::INFINITY, [0, 0], 0));
    for d in std::iter::once([0, 0]).chain(coarse_offsets()) {
        let e = untrimmed(d, COARSE_RADIUS);
        if e < best_a.0 {
            best_a = (e, d, COARSE_RADIUS);
        }
        if d != [0, 0] {
            let (e, r) = trimmed_residual(d, COARSE_RADIUS..=COARSE_RADIUS);
            if e < best_t.0 {
                best_t = (e, d, r);
            }
        }
    }
    // Fine: each model's best at every radius, then its neighbours at the best radius.
    for r in RADII {
        let e = untrimmed(best_a.1, r);
        if e < best_a.0 {
            best_a = (e, best_a.1, r);
        }
    }
    let (e, r) = trimmed_residual(best_t.1, RADII);
    if e < best_t.0 {
        best_t = (e, best_t.1, r);
    }
    // Then the neighbours of each model's best, from the new best while one is better
    // (each model at its best radius; a vector is evaluated once).
    let span = 2 * MAX_OFFSET_PX + 1;
    let at = |d: [i64; 2]| ((d[0] + MAX_OFFSET_PX) * span + d[1] + MAX_OFFSET_PX) as usize;
    let (mut seen_a, mut seen_t) = (vec![false; (span * span) as usize], vec![false; (span * span) as usize]);
    seen_a[at(best_a.1)] = true;
    seen_t[at(best_t.1)] = true;
    for _ in 0..CLIMB_STEPS {
        let (ca, ct) = (best_a, best_t);
        for (dx, dy) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy))).filter(|&d| d != (0, 0)) {
            let d = [ca.1[0] + dx, ca.1[1] + dy];
            if d[0] * d[0] + d[1] * d[1] <= MAX_OFFSET_PX * MAX_OFFSET_PX
                && !std::mem::replace(&mut seen_a[at(d)], true)
            {
                let e = untrimmed(d, ca.2);
                if e < best_a.0 {
                    best_a = (e, d, ca.2);
                }
            }
            let d = [ct.1[0] + dx, ct.1[1] + dy];
            if (4..=MAX_OFFSET_PX * MAX_OFFSET_PX).contains(&(d[0] * d[0] + d[1] * d[1]))
                && !std::mem::replace(&mut seen_t[at(d)], true)
            {
                let (e, r) = trimmed_residual(d, ct.2..=ct.2);
                if e < best_t.0 {
                    best_t = (e, d, r);
                }
            }
        }
        if (best_a.1, best_t.1) == (ca.1, ct.1) {
            break;
        }
    }
    // A plane the untrimmed model fits exactly (a flat synthetic one) has nothing to
    // gain from a trim.
    if best_a.0 <= 0.0 {
        return None;
    }
    let ratio = best_t.0 / best_a.0;
    (ratio < 1.0).then_some(Band { offset: best_t.1, radius: best_t.2, ratio })
}

/// The mask without the band of shadow [`find_band`] finds in it, where the trimmed
/// model wins by [`MAX_RATIO`] and the trim keeps at least three quarters of the mask;
/// `None` where it keeps no band.
pub fn remove_band(image: &[u8], channels: usize, mask: &Mask) -> Option<(Mask, Band)> {
    remove_band_among(image, channels, mask, &clamp_discs(mask))
}

/// [`remove_band`] with the clamps' discs known ([`clamp_discs`] of `mask`).
pub fn remove_band_among(image: &[u8], channels: usize, mask: &Mask, discs: &[Disc]) -> Option<(Mask, Band)> {
    let band = find_band_among(image, channels, mask, discs).filter(|b| b.ratio < MAX_RATIO)?;
    let trimmed = trim_clamped(mask, band.offset, discs);
    // A band is a rim, not most of the mask (a sole's is a few per cent of it).
    (trimmed.area() * 4 >= mask.area() * 3).then_some((trimmed, band))
}

/// `mask AND (mask - offset)`: the mask without the band its shadow, moved by `offset`,
/// adds on the far side.
pub fn trim(mask: &Mask, offset: [i64; 2]) -> Mask {
    trim_clamped(mask, offset, &[])
}

/// [`trim`] under clamps: a pixel also stays where the pixel `offset` from it is under
/// one of `discs` (the clamp hides the sole's own shadow there, so no band was kept).
pub fn trim_clamped(mask: &Mask, offset: [i64; 2], discs: &[Disc]) -> Mask {
    let (w, h) = (mask.width(), mask.height());
    let mut out = Mask::new(w, h);
    let src = mask.as_raw();
    for (k, o) in out.as_raw_mut().iter_mut().enumerate() {
        let (x, y) = ((k % w as usize) as i64, (k / w as usize) as i64);
        let (px, py) = (x + offset[0], y + offset[1]);
        *o = u8::from(src[k] != 0 && (mask.get(px, py) || discs.iter().any(|d| d.covers(px as f64, py as f64))));
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The test photos' size (`crate::colour_band`'s tests share the sole).
    pub(crate) const W: u32 = 220;
    pub(crate) const H: u32 = 170;

    /// Whether `(x, y)` lies in the test sole, an ellipse of 70 x 45 px semi-axes about
    /// the photo's centre, moved by `(dx, dy)`.
    pub(crate) fn inside(x: f64, y: f64, dx: f64, dy: f64) -> bool {
        let (u, v) = ((x - 110.0 - dx) / 70.0, (y - 85.0 - dy) / 45.0);
        u * u + v * v <= 1.0
    }

    /// The test sole's mask, moved by `(dx, dy)`.
    pub(crate) fn ellipse(dx: f64, dy: f64) -> Mask {
        let mut m = Mask::new(W, H);
        for y in 0..H {
            for x in 0..W {
                m.set(x, y, inside(f64::from(x), f64::from(y), dx, dy));
            }
        }
        m
    }

    /// The share of pixel (x, y) the unmoved ellipse covers (4 x 4 samples).
    pub(crate) fn coverage(x: u32, y: u32) -> f64 {
        let mut n = 0;
        for i in 0..16 {
            let (sx, sy) = (f64::from(i % 4) * 0.25 - 0.375, f64::from(i / 4) * 0.25 - 0.375);
            n += usize::from(inside(f64::from(x) + sx, f64::from(y) + sy, 0.0, 0.0));
        }
        n as f64 / 16.0
    }

    /// The share of the (2 r + 1) square round each pixel that `moved` covers: the
    /// shadow it casts, box-blurred by radius `r`.
    pub(crate) fn box_share(moved: &Mask, r: i64) -> Vec<f64> {
        let mut shade = vec![0.0; (W * H) as usize];
        for y in 0..H as i64 {
            for x in 0..W as i64 {
                let mut n = 0;
                for yy in y - r..=y + r {
                    for xx in x - r..=x + r {
                        n += usize::from(moved.get(xx, yy));
                    }
                }
                shade[(y * i64::from(W) + x) as usize] = n as f64 / ((2 * r + 1) * (2 * r + 1)) as f64;
            }
        }
        shade
    }

    /// A grey photo: a sole of brightness `sole` (its edge pixels mixed with the plane by
    /// their coverage) on a plane of 200 with the sole's
    /// shadow moved by `d`, box-blurred by radius `r`, darkening by 40 %; a fixed
    /// pseudo-random texture of +-4 over all. Returns the photo (RGB) and the share of
    /// shadow per pixel.
    fn scene(sole: f64, d: [i64; 2], r: i64) -> (Vec<u8>, Vec<f64>) {
        scene_with_clamps(sole, d, r, &[])
    }

    /// [`scene`] with clamps: discs of brightness 230 over the sole and plane, casting
    /// their shadow with it.
    fn scene_with_clamps(sole: f64, d: [i64; 2], r: i64, clamps: &[Disc]) -> (Vec<u8>, Vec<f64>) {
        let mut moved = ellipse(d[0] as f64, d[1] as f64);
        for k in clamps {
            let c = crate::Point::new(k.centre[0] + d[0] as f64, k.centre[1] + d[1] as f64);
            moved.fill_disc(c, k.radius);
        }
        let shade = box_share(&moved, r);
        let sharp: Vec<f64> = shade
            .iter()
            .enumerate()
            .map(|(k, &g)| {
                let (x, y) = (k as u32 % W, k as u32 / W);
                if clamps.iter().any(|c| (f64::from(x) - c.centre[0]).hypot(f64::from(y) - c.centre[1]) <= c.radius) {
                    return 230.0;
                }
                let c = coverage(x, y);
                c * sole + (1.0 - c) * 200.0 * (1.0 - 0.4 * g)
            })
            .collect();
        // The lens: a 3 x 3 mean.
        let at = |x: i64, y: i64| {
            sharp[(y.clamp(0, i64::from(H) - 1) * i64::from(W) + x.clamp(0, i64::from(W) - 1)) as usize]
        };
        let mut img = Vec::with_capacity((W * H * 3) as usize);
        let mut state = 12345u64;
        for k in 0..(W * H) as i64 {
            let (x, y) = (k % i64::from(W), k / i64::from(W));
            let v = (-1..=1)
                .flat_map(|dy| (-1..=1).map(move |dx| (dx, dy)))
                .map(|(dx, dy)| at(x + dx, y + dy))
                .sum::<f64>()
                / 9.0;
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let noise = ((state >> 33) % 9) as f64 - 4.0;
            img.extend([(v + noise).clamp(0.0, 255.0) as u8; 3]);
        }
        (img, shade)
    }

    #[test]
    fn a_band_of_shadow_in_the_sole_colour_is_found_and_trimmed() {
        // The shadowed plane is 120, the sole too: no edge parts them, and a segmentation
        // keeps the shadow out to the middle of its ramp.
        let (d, r) = ([5, 3], 3);
        let (img, shade) = scene(120.0, d, r);
        let sole = ellipse(0.0, 0.0);
        let mut kept = sole.clone();
        for (k, &g) in shade.iter().enumerate() {
            if g > 0.5 {
                kept.set(k as u32 % W, k as u32 / W, true);
            }
        }
        let before = kept.iou(&sole);
        assert!(before < 0.95, "the band is there: IoU {before}");
        let (trimmed, band) = remove_band(&img, 3, &kept).expect("a band");
        assert!(band.ratio < MAX_RATIO);
        // The shadow falls down and to the right.
        assert!(band.offset[0] > 0 && band.offset[1] > 0, "{band:?}");
        // The fit knows the band's direction better than its length (here 7 4 for the true
        // 5 3: where the sole has exactly the shadow's colour, a longer vector makes sole
        // pixels shadowed plane of the same colour, which fits as well; 3 3 before the
        // search climbed).
        let after = trimmed.iou(&sole);
        assert!(after > 0.97 && after > before + 0.03, "IoU {before} -> {after} ({band:?})");
    }

    #[test]
    fn clamps_on_the_shadow_side_are_found_and_their_bites_kept() {
        // Two clamps over the outline on the far side from the light, where the band is:
        // their bright discs and their shadows lie in the fitted ring.
        let (d, r) = ([5, 3], 3);
        let clamps = [Disc { centre: [171.0, 107.0], radius: 16.0 }, Disc { centre: [129.0, 128.0], radius: 15.0 }];
        let (img, shade) = scene_with_clamps(120.0, d, r, &clamps);
        let mut sole = ellipse(0.0, 0.0);
        for k in &clamps {
            sole.clear_disc(crate::Point::new(k.centre[0], k.centre[1]), k.radius);
        }
        let mut kept = sole.clone();
        for (k, &g) in shade.iter().enumerate() {
            if g > 0.5 {
                kept.set(k as u32 % W, k as u32 / W, true);
            }
        }
        for k in &clamps {
            kept.clear_disc(crate::Point::new(k.centre[0], k.centre[1]), k.radius);
        }
        let found = clamp_discs(&kept);
        assert_eq!(found.len(), 2, "{found:?}");
        for k in &clamps {
            let f = found.iter().find(|f| (f.centre[0] - k.centre[0]).hypot(f.centre[1] - k.centre[1]) < 1.5);
            assert!(f.is_some_and(|f| (f.radius - k.radius).abs() < 1.5), "{k:?} in {found:?}");
        }
        let before = kept.iou(&sole);
        let (trimmed, band) = remove_band(&img, 3, &kept).expect("a band");
        assert!(band.offset[0] > 0 && band.offset[1] > 0, "{band:?}");
        let after = trimmed.iou(&sole);
        // Blind to the clamps the same fit and trim do worse.
        let blind = find_band_among(&img, 3, &kept, &[])
            .filter(|b| b.ratio < MAX_RATIO)
            .map_or(before, |b| trim(&kept, b.offset).iou(&sole));
        let at_truth = trim_clamped(&kept, d, &found).iou(&sole);
        assert!(
            after > 0.975 && after > blind + 0.005,
            "IoU {before} -> {after}, blind {blind} ({band:?}) truth d {at_truth}"
        );
    }

    #[test]
    fn a_circle_is_fitted_to_a_clamps_arc_and_nothing_else() {
        let arc: Vec<[f64; 2]> = (0..40)
            .map(|i| {
                let t = -1.2 + f64::from(i) * 0.06;
                [50.0 + 18.0 * t.cos(), 40.0 + 18.0 * t.sin()]
            })
            .collect();
        let disc = fit_circle(&arc).expect("a disc");
        assert!((disc.centre[0] - 50.0).abs() < 1e-6 && (disc.centre[1] - 40.0).abs() < 1e-6, "{disc:?}");
        assert!((disc.radius - 18.0).abs() < 1e-6);
        // A straight line, a circle too wide for a clamp and a ragged arc are no clamp.
        assert_eq!(fit_circle(&(0..30).map(|i| [f64::from(i), 5.0]).collect::<Vec<_>>()), None);
        let wide: Vec<[f64; 2]> =
            arc.iter().map(|p| [50.0 + 3.0 * (p[0] - 50.0), 40.0 + 3.0 * (p[1] - 40.0)]).collect();
        assert_eq!(fit_circle(&wide), None);
        let mut state = 7u64;
        let ragged: Vec<[f64; 2]> = arc
            .iter()
            .map(|p| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let e = ((state >> 33) % 1000) as f64 / 1000.0 * 12.0 - 6.0;
                [50.0 + (p[0] - 50.0) * (1.0 + e / 18.0), 40.0 + (p[1] - 40.0) * (1.0 + e / 18.0)]
            })
            .collect();
        assert_eq!(fit_circle(&ragged), None);
        // A mask with no bite has no clamp; a sole under the clamps' bites keeps the
        // pixels whose partner lies under one.
        assert!(clamp_discs(&ellipse(0.0, 0.0)).is_empty());
        let mut m = ellipse(0.0, 0.0);
        let k = Disc { centre: [180.0, 85.0], radius: 15.0 };
        m.clear_disc(crate::Point::new(180.0, 85.0), 15.0);
        let (blind, aware) = (trim(&m, [6, 0]), trim_clamped(&m, [6, 0], &[k]));
        assert!(aware.area() > blind.area() && aware.and_not(&m).area() == 0);
        assert!(aware.get(160, 85) && !blind.get(160, 85));
    }

    #[test]
    fn a_sound_mask_beside_a_visible_shadow_is_kept() {
        // A dark sole, its shadow a visible band outside it: the mask is the sole.
        let (img, _) = scene(60.0, [5, 3], 3);
        let sole = ellipse(0.0, 0.0);
        assert_eq!(remove_band(&img, 3, &sole), None);
        // Nor does a sole of the shadow's colour lose anything where its mask is right
        // and no shadow is kept (a shadow moved by 1 px hides under the sole).
        let (img, _) = scene(120.0, [1, 0], 2);
        assert!(remove_band(&img, 3, &sole).is_none_or(|(t, _)| t.iou(&sole) > 0.99));
    }

    #[test]
    fn no_band_without_a_mask_or_with_an_image_of_another_size() {
        let (img, _) = scene(120.0, [5, 3], 3);
        assert_eq!(find_band(&img, 3, &Mask::new(W, H)), None);
        assert_eq!(find_band(&img[..img.len() / 2], 3, &ellipse(0.0, 0.0)), None);
        assert_eq!(find_band(&img, 0, &ellipse(0.0, 0.0)), None);
        // A mask of a few pixels, and a mask on a flat photo, keep what they are.
        let mut dot = Mask::new(W, H);
        dot.set(100, 80, true);
        dot.set(101, 80, true);
        assert_eq!(remove_band(&img, 3, &dot), None);
        assert_eq!(find_band(&vec![128; (W * H * 3) as usize], 3, &ellipse(0.0, 0.0)), None);
    }

    #[test]
    fn the_windowed_trim_is_the_whole_one() {
        // The ring's rows of A AND (A - d) against `trim`, in the window and out of it.
        let (img, _) = scene(120.0, [5, 3], 3);
        let m = ellipse(-40.0, -30.0);
        let ring = Ring::new(&img, 3, &m, &[]).expect("a ring");
        let (x0, y0, _, _) = crate::watershed::window(&m, WINDOW_PAD).expect("a window");
        let (x0, y0) = (x0 as i64, y0 as i64);
        let mut row = vec![0; ring.w];
        for d in [[0, 0], [4, 2], [-3, 5], [-6, -6], [10, 0], [0, -10]] {
            let whole = trim(&m, d);
            for y in 0..ring.h {
                ring.trimmed_row(d, y, &mut row);
                for (x, v) in row.iter().map(|&v| v == 1).enumerate() {
                    assert_eq!(v, whole.get(x as i64 + x0, y as i64 + y0), "{d:?} at {x} {y}");
                    assert_eq!(v, ring.in_trimmed(d, x as i64, y as i64, y * ring.w + x));
                }
            }
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 128, ..Default::default() })]

        /// A clamp's disc anywhere along either long side of the outline, of radius 14-20
        /// px, centred from 0.3 radii inside the outline to 0.2 outside, is recovered from
        /// the bite it leaves, within 2 px (Kasa's fit runs short on a short arc). Where
        /// the bite is a shallow dent the closing's 24 px disc nearly fits into, no clamp
        /// is found: on an end whose curvature radius is near the clamp's own (29 px
        /// here), or for a disc of over 20 px centred farther outside (measurements:
        /// docs/experiments.md).
        #[test]
        fn a_clamp_is_recovered_from_its_bite(
            side in 0..2u8, u in 0.0f64..1.0, r in 14.0f64..20.0, off in -0.3f64..0.2,
        ) {
            let t = f64::from(side) * std::f64::consts::PI + std::f64::consts::FRAC_PI_4 * (1.0 + 2.0 * u);
            // The outline point and its outward normal on the ellipse of `ellipse`.
            let (px, py) = (110.0 + 70.0 * t.cos(), 85.0 + 45.0 * t.sin());
            let (nx, ny) = (t.cos() / 70.0, t.sin() / 45.0);
            let n = nx.hypot(ny);
            let c = [px + off * r * nx / n, py + off * r * ny / n];
            let mut m = ellipse(0.0, 0.0);
            m.clear_disc(crate::Point::new(c[0], c[1]), r);
            let found = clamp_discs(&m);
            proptest::prop_assert_eq!(found.len(), 1, "{:?}", found);
            let f = found[0];
            proptest::prop_assert!((f.centre[0] - c[0]).hypot(f.centre[1] - c[1]) < 2.0, "{:?} for {:?} {}", f, c, r);
            proptest::prop_assert!((f.radius - r).abs() < 2.0, "{:?} for {}", f, r);
        }

        /// A rectangle anywhere (border included) trimmed by any offset up to the search's
        /// longest keeps exactly its part whose partner `d` away is in it, and no pixel
        /// outside it.
        #[test]
        fn trim_keeps_exactly_the_pixels_whose_partner_is_in_the_mask(
            x0 in 0u32..30, y0 in 0u32..30, rw in 1u32..30, rh in 1u32..30,
            dx in -MAX_OFFSET_PX..=MAX_OFFSET_PX, dy in -MAX_OFFSET_PX..=MAX_OFFSET_PX,
        ) {
            let mut m = Mask::new(40, 40);
            let (x1, y1) = ((x0 + rw).min(40), (y0 + rh).min(40));
            for y in y0..y1 {
                for x in x0..x1 {
                    m.set(x, y, true);
                }
            }
            let t = trim(&m, [dx, dy]);
            let keep = |n: u32, d: i64| (n as i64 - d.abs()).max(0) as u64;
            proptest::prop_assert_eq!(t.area(), keep(x1 - x0, dx) * keep(y1 - y0, dy));
            proptest::prop_assert_eq!(t.and_not(&m).area(), 0);
        }
    }

    #[test]
    fn trim_cuts_the_far_side_by_the_offset() {
        // A 40 x 20 rectangle loses |dx| columns and |dy| rows, on the side d points to.
        let mut m = Mask::new(60, 40);
        for y in 10..30 {
            for x in 10..50 {
                m.set(x, y, true);
            }
        }
        for d in [[3, 0], [-2, 4], [0, -5], [7, 7]] {
            let t = trim(&m, d);
            assert_eq!(t.area(), (40 - d[0].unsigned_abs()) * (20 - d[1].unsigned_abs()), "{d:?}");
            assert_eq!(t.and_not(&m).area(), 0);
            let (x, y) = (if d[0] > 0 { 49 } else { 10 }, if d[1] > 0 { 29 } else { 10 });
            assert_eq!(t.get(x, y), d[0] == 0 && d[1] == 0);
        }
        assert_eq!(trim(&m, [0, 0]), m);
    }
}
