//! A pose refined on the silhouette of a body of revolution: the edges of a handle.
//!
//! A learned pose (the tool pose network's) puts the handle's image in the right place
//! and direction (within a couple of degrees) but its depth some 5 % off and its tilt out
//! of the image some 15 degrees off: a window of 128 pixels shows the handle's width to
//! a pixel or two. The handle is a body of revolution of known profile `r(z)`; seen from
//! any side its silhouette is two edges `2 r(z) f / Z` pixels apart across the projected
//! axis, whatever the roll and the tilt, and its ends and steps show where along the axis
//! it is. So the full frame is read along normals to the pose's projected axis (a
//! station every 2.5 mm, from 20 mm before the profile to 20 mm after it), at each the
//! strongest pair of colour edges of a plausible width centred on the axis; the widths
//! found are fitted with the profile seen at a depth `1 / ratio` times the pose's,
//! shifted along the axis, and stretched along it by the foreshortening (`stretch`: how
//! much longer the handle looks than the pose says). The depth and the position along
//! the axis come from the first two, the tilt's size from the stretch; then both signs
//! of the tilt (towards or away from the camera), each searched a few degrees, per cent
//! and millimetres round it, are scored on the same widths in full perspective (each
//! station's ray meets the axis where it meets it, and the nearer end looks wider), and
//! the better kept. The roll about the axis is not seen and stays the pose's. The width
//! expected at a station is the silhouette's, not the profile's radius alone: a slanted
//! view shows each cross-section as an ellipse, so a rounded end reaches past the axis's
//! end (`RadiusTable::slanted`, at the start's slant and at each sign's).
//!
//! Model-based trackers read edges along the normals of a projected model the same way
//! (RAPiD and its successors).

use nalgebra::{Matrix3, Rotation3, Unit, Vector2, Vector3};

/// An interleaved RGB frame read at sub-pixel points.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// `width * height * 3` bytes.
    pub rgb: &'a [u8],
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
}

impl Frame<'_> {
    /// Bilinear RGB at `(x, y)` (pixel centres at integers); `None` outside the frame.
    pub fn at(&self, x: f64, y: f64) -> Option<[f64; 3]> {
        let (w, h) = (self.width, self.height);
        if w < 2 || h < 2 || self.rgb.len() < w * h * 3 {
            return None;
        }
        if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64) {
            return None;
        }
        let (x0, y0) = ((x as usize).min(w - 2), (y as usize).min(h - 2));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let px = |x: usize, y: usize, c: usize| f64::from(self.rgb[(y * w + x) * 3 + c]);
        Some(std::array::from_fn(|c| {
            (px(x0, y0, c) * (1.0 - fx) + px(x0 + 1, y0, c) * fx) * (1.0 - fy)
                + (px(x0, y0 + 1, c) * (1.0 - fx) + px(x0 + 1, y0 + 1, c) * fx) * fy
        }))
    }
}

/// A body of revolution about its model's `z`: the `(z, r)` vertices of its profile, mm,
/// `z` increasing, `r` positive.
#[derive(Debug, Clone, Copy)]
pub struct Lathe<'a> {
    /// The profile.
    pub profile: &'a [(f64, f64)],
    /// How far the object goes on past the profile's end, mm, in parts that are no body
    /// of revolution (a blade): what the stations find there counts neither way.
    pub beyond_mm: f64,
}

/// Spacing of the stations, mm.
const STATION_MM: f64 = 2.5;
/// Stations reach this far beyond both ends of the profile, mm.
const BEYOND_MM: f64 = 20.0;
/// A station's width error counts up to this many pixels; so does a pair of edges
/// where the body is not.
const CAP_PX: f64 = 3.0;
/// What a station costs with no pair of edges where the body is (hidden, or its edges
/// too faint), pixels: less than a wrong width, or the fit would shrink the body to the
/// stations that found it and tilt it too steeply (docs/experiments.md,
/// "geom::tool::silhouette::MISSED_PX").
const MISSED_PX: f64 = CAP_PX / 3.0;
/// Least stations with a pair of edges for a fit.
const MIN_MEASURED: usize = 6;

impl Lathe<'_> {
    /// The radius at `z`, 0 off the profile.
    pub fn radius(&self, z: f64) -> f64 {
        self.profile
            .windows(2)
            .find(|w| w[0].0 <= z && z <= w[1].0)
            .map_or(0.0, |w| w[0].1 + (z - w[0].0) / (w[1].0 - w[0].0) * (w[1].1 - w[0].1))
    }

    fn r_min(&self) -> f64 {
        self.profile.iter().map(|p| p.1).fold(f64::INFINITY, f64::min)
    }

    fn r_max(&self) -> f64 {
        self.profile.iter().map(|p| p.1).fold(0.0, f64::max)
    }

    /// The station positions along the axis, model mm.
    fn stations(&self) -> Vec<f64> {
        let (z0, z1) = (self.profile[0].0 - BEYOND_MM, self.profile[self.profile.len() - 1].0 + BEYOND_MM);
        let n = ((z1 - z0) / STATION_MM).floor() as usize;
        (0..=n).map(|i| z0 + i as f64 * STATION_MM).collect()
    }
}

/// One station read along a pose's axis.
#[derive(Debug, Clone, Copy)]
struct Station {
    /// Model `z` of the pose's axis point it was read at, mm.
    z: f64,
    /// Pixels of silhouette width per mm of radius the pose predicts there.
    kappa: f64,
    /// The width of the edge pair found, pixels.
    width: Option<f64>,
    /// Where on the pose's projected axis it was read, pixels.
    pixel: Vector2<f64>,
}

fn project(p: &Vector3<f64>, k: [f64; 4]) -> Option<Vector2<f64>> {
    (p.z > 1.0).then(|| Vector2::new(k[0] * p.x / p.z + k[2], k[1] * p.y / p.z + k[3]))
}

/// The strongest pair of colour edges (the sum of both) either side of `p` along the unit
/// normal `nrm` (the axis runs along `d`) whose width lies in `widths` pixels and whose
/// midpoint is within `mid_tol` pixels of `p`, each edge a local maximum of at least 12
/// grey levels (the colour difference across 1.5 px, averaged over 5 px along the axis);
/// the sub-pixel offsets `(left, right)` along `nrm`.
fn edge_pair(
    frame: &Frame,
    p: Vector2<f64>,
    d: Vector2<f64>,
    nrm: Vector2<f64>,
    widths: (f64, f64),
    mid_tol: f64,
) -> Option<(f64, f64)> {
    const STEP: f64 = 0.5;
    let step_at = |c: Vector2<f64>| -> Option<f64> {
        let (u, v) =
            (frame.at(c.x + nrm.x * 0.75, c.y + nrm.y * 0.75)?, frame.at(c.x - nrm.x * 0.75, c.y - nrm.y * 0.75)?);
        Some(((u[0] - v[0]).powi(2) + (u[1] - v[1]).powi(2) + (u[2] - v[2]).powi(2)).sqrt())
    };
    let reach = 0.5 * widths.1 + mid_tol + 2.0;
    let steps = (2.0 * reach / STEP) as usize + 1;
    let s_of = |i: usize| -reach + STEP * i as f64;
    let g: Vec<f64> = (0..steps)
        .map(|i| {
            let (mut sum, mut n) = (0.0, 0u32);
            for b in -2..=2 {
                if let Some(v) = step_at(p + nrm * s_of(i) + d * f64::from(b)) {
                    sum += v;
                    n += 1;
                }
            }
            if n < 3 { 0.0 } else { sum / f64::from(n) }
        })
        .collect();
    let peaks: Vec<usize> =
        (1..steps.saturating_sub(1)).filter(|&i| g[i] >= 12.0 && g[i] >= g[i - 1] && g[i] >= g[i + 1]).collect();
    let sub = |i: usize| {
        let (l, c, r) = (g[i - 1], g[i], g[i + 1]);
        let den = l - 2.0 * c + r;
        s_of(i) + if den.abs() > 1e-9 { 0.5 * STEP * (l - r) / den } else { 0.0 }
    };
    let (mut best, mut pair) = (0.0, None);
    for (a, &i) in peaks.iter().enumerate() {
        for &j in &peaks[a + 1..] {
            let (w, mid) = (s_of(j) - s_of(i), 0.5 * (s_of(i) + s_of(j)));
            if w >= widths.0 && w <= widths.1 && mid.abs() <= mid_tol && g[i] + g[j] > best {
                best = g[i] + g[j];
                pair = Some((sub(i), sub(j)));
            }
        }
    }
    pair
}

/// The stations along the axis of the pose `(r, t)` (model to camera, mm): `None` when a
/// station is behind the camera, the axis is seen end-on, or the body would be under 6
/// pixels wide.
fn read_stations(
    frame: &Frame,
    lathe: &Lathe,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    k: [f64; 4],
) -> Option<Vec<Station>> {
    let a: Vector3<f64> = r.column(2).into();
    let r_max = lathe.r_max();
    // Pairs as narrow as three quarters of the thinnest part, as wide as 1.5 the widest.
    let narrow = 0.75 * lathe.r_min() / r_max;
    lathe
        .stations()
        .into_iter()
        .map(|z| {
            let pc = r * Vector3::new(0.0, 0.0, z) + t;
            let p = project(&pc, k)?;
            let d = project(&(pc + a), k)? - p;
            let d = d.try_normalize(0.05)?;
            let u = a.cross(&pc).try_normalize(1e-9)?;
            let kappa = 2.0 * (project(&(pc + u), k)? - p).norm();
            let full = kappa * r_max;
            if full < 6.0 {
                return None;
            }
            let nrm = Vector2::new(-d.y, d.x);
            let width = edge_pair(frame, p, d, nrm, (narrow * full, 1.5 * full), 0.25 * full + 3.0).map(|(l, r)| r - l);
            Some(Station { z, kappa, width, pixel: p })
        })
        .collect()
}

/// What a station costs, pixels: the width read there against the width `model` the
/// fit predicts (0 off the body, NaN where the object goes on past it and nothing
/// counts).
fn station_cost(width: Option<f64>, model: f64) -> f64 {
    if model.is_nan() {
        return 0.0;
    }
    match (width, model > 0.0) {
        (Some(w), true) => (w - model).abs().min(CAP_PX),
        (None, false) => 0.0,
        (None, true) => MISSED_PX,
        (Some(_), false) => CAP_PX,
    }
}

/// The robust misfit of the widths read with the profile scaled by `ratio`, the model
/// point `z_ref` at the station of `z_ref + shift` and the axis stretched `stretch` times:
/// a station at `z` sees the model at `z_ref + (z - z_ref - shift) / stretch`. Stops
/// counting once past `bound`.
fn misfit(
    table: &RadiusTable,
    st: &[Station],
    z_ref: f64,
    (ratio, shift, stretch): (f64, f64, f64),
    bound: f64,
) -> f64 {
    let mut sum = 0.0;
    for s in st {
        let model = ratio * s.kappa * table.at(z_ref + (s.z - z_ref - shift) / stretch);
        sum += station_cost(s.width, model);
        if sum > bound {
            break;
        }
    }
    sum
}

/// The misfit of the axis through `c` (the model's `z_ref` point, camera frame, mm)
/// along the unit `a` to the widths read, in full perspective: each station's ray meets
/// the axis (nearest points) at the model `z` it sees there, with the scale there.
fn misfit_exact(
    table: &RadiusTable,
    st: &[Station],
    k: [f64; 4],
    c: &Vector3<f64>,
    a: &Vector3<f64>,
    z_ref: f64,
) -> f64 {
    let mut sum = 0.0;
    for s in st {
        let d = Vector3::new((s.pixel.x - k[2]) / k[0], (s.pixel.y - k[3]) / k[1], 1.0).normalize();
        let b = a.dot(&d);
        let den = 1.0 - b * b;
        let model = if den < 1e-9 {
            0.0
        } else {
            let u = (b * d.dot(c) - a.dot(c)) / den;
            let x = c + u * a;
            let scale = a
                .cross(&x)
                .try_normalize(1e-12)
                .and_then(|n| Some(2.0 * (project(&(x + n), k)? - project(&x, k)?).norm()));
            scale.map_or(0.0, |kappa| kappa * table.at(z_ref + u))
        };
        sum += station_cost(s.width, model);
    }
    sum
}

/// The least misfit over a grid of `(ratio, shift, ln stretch)` round `centre`, `n`
/// steps of `step` either way in each.
fn search(
    table: &RadiusTable,
    st: &[Station],
    z_ref: f64,
    centre: (f64, f64, f64),
    step: (f64, f64, f64),
    n: i32,
    mut best: (f64, (f64, f64, f64)),
) -> (f64, (f64, f64, f64)) {
    for i in -n..=n {
        let ratio = centre.0 + step.0 * f64::from(i);
        if ratio <= 0.3 {
            continue;
        }
        for j in -n..=n {
            let shift = centre.1 + step.1 * f64::from(j);
            for l in -n..=n {
                let b = centre.2 + step.2 * f64::from(l);
                let c = misfit(table, st, z_ref, (ratio, shift, b.exp()), best.0);
                if c < best.0 {
                    best = (c, (ratio, shift, b));
                }
            }
        }
    }
    best
}

/// The profile's radius tabulated every 0.25 mm, for the fit's inner loop.
struct RadiusTable {
    z0: f64,
    r: Vec<f64>,
}

impl RadiusTable {
    const STEP: f64 = 0.25;

    fn new(lathe: &Lathe) -> Self {
        let (z0, z1) = (lathe.profile[0].0, lathe.profile[lathe.profile.len() - 1].0);
        let n = ((z1 - z0) / Self::STEP).ceil() as usize + 1;
        let tail = (lathe.beyond_mm.max(0.0) / Self::STEP).round() as usize;
        let r = (0..n).map(|i| lathe.radius((z0 + i as f64 * Self::STEP).min(z1))).chain((0..tail).map(|_| f64::NAN));
        Self { z0, r: r.collect() }
    }

    /// The half-width of the body's image across its axis, in mm of radius, at `z` seen
    /// with the axis at `tan_g` (the tangent of its angle from the line of sight): each
    /// cross-section is a circle that a slanted view shows as an ellipse, `r` across the
    /// axis and `r cos g` along it, `(z' - z) sin g` from `z`'s place on the image, so the
    /// silhouette's width at `z` is the widest chord of those ellipses there,
    /// `max r(z') (1 - ((z - z') tan g / r(z'))^2)^(1/2)`. Past a rounded end it reaches on
    /// (4 mm past the handle's end seen at 45 degrees); the profile's own radius where the
    /// axis lies across the view. Reaches out at most [`BEYOND_MM`] past either end.
    fn slanted(&self, tan_g: f64) -> Self {
        if !tan_g.is_finite() || tan_g <= 0.0 {
            return Self { z0: self.z0, r: self.r.clone() };
        }
        let r_max = self.r.iter().copied().filter(|r| r.is_finite()).fold(0.0, f64::max);
        let lead = ((r_max / tan_g).min(BEYOND_MM) / Self::STEP).ceil() as usize;
        let window = ((r_max / tan_g) / Self::STEP).ceil().min(self.r.len() as f64) as usize;
        let n = self.r.len() + 2 * lead;
        let z0 = self.z0 - lead as f64 * Self::STEP;
        let r = (0..n)
            .map(|i| {
                let own = i.checked_sub(lead).and_then(|j| self.r.get(j)).copied().unwrap_or(0.0);
                if own.is_nan() {
                    return own;
                }
                let z = z0 + i as f64 * Self::STEP;
                let (lo, hi) = (i.saturating_sub(window).max(lead), (i + window + 1).min(lead + self.r.len()));
                (lo..hi).fold(own, |best, j| {
                    let rj = self.r[j - lead];
                    let off = (z - (z0 + j as f64 * Self::STEP)) * tan_g;
                    if rj.is_nan() || off.abs() >= rj { best } else { best.max(rj * (1.0 - (off / rj).powi(2)).sqrt()) }
                })
            })
            .collect();
        Self { z0, r }
    }

    /// The radius at `z`: 0 off the object, NaN past the profile where the object goes on.
    fn at(&self, z: f64) -> f64 {
        let i = ((z - self.z0) / Self::STEP).round();
        if i < 0.0 || i >= self.r.len() as f64 { 0.0 } else { self.r[i as usize] }
    }
}

/// What [`refine_pose`] found.
#[derive(Debug, Clone, Copy)]
pub struct Refined {
    /// The refined rotation, model to camera (the pose's roll about the axis kept).
    pub r: Matrix3<f64>,
    /// The refined translation, mm.
    pub t: Vector3<f64>,
    /// The pose's depth over the refined one.
    pub ratio: f64,
    /// How far along the pose's axis the body was found, mm.
    pub shift_mm: f64,
    /// How many times longer than the pose says the body looks along its axis.
    pub stretch: f64,
    /// Stations with a pair of edges (of the pose's).
    pub measured: usize,
    /// Mean misfit per station at the refined pose, pixels.
    pub misfit: f64,
}

/// Which way the axis may tilt out of the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Tilt {
    /// Either way, the better fit (the pose's own on a tie).
    #[default]
    Either,
    /// Away from the camera along the model's `z` (the model's `+z` end the farther): a
    /// tool at work on a surface the camera looks down at, its tip below its handle.
    Away,
    /// Towards the camera along the model's `z` (the model's `+z` end the nearer).
    Toward,
}

/// The pose `(r, t)` (model to camera, mm) of an object whose model holds the body of
/// revolution `lathe` about its `z`, refined on the body's silhouette in `frame`
/// (intrinsics `k = [fx, fy, cx, cy]`); see the module notes. `z_ref` is the model point
/// on the axis that is placed (the middle of the body is a good one). With [`Tilt::Away`]
/// only the fit whose axis points away from the camera is searched and kept, a pose
/// pointing towards it mirrored first ([`Tilt::Toward`] the other way round) (its silhouette is the same either way, to first
/// order). `None` when the body is seen end-on, too small, or fewer than 6 stations find
/// a pair of edges.
pub fn refine_pose(
    frame: &Frame,
    lathe: &Lathe,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    k: [f64; 4],
    z_ref: f64,
    tilt: Tilt,
) -> Option<Refined> {
    // A start tilted the other way is mirrored first (its axis's part along the ray
    // through its `z_ref` point flipped): the same image, to first order, with the
    // nearer end the one the fit is to find.
    let c0 = r * Vector3::new(0.0, 0.0, z_ref) + t;
    let a0: Vector3<f64> = r.column(2).into();
    let ray0 = c0.try_normalize(1e-9)?;
    let mirror = match tilt {
        Tilt::Either => false,
        Tilt::Away => a0.dot(&ray0) < 0.0,
        Tilt::Toward => a0.dot(&ray0) > 0.0,
    };
    let (r, t) = if mirror {
        let rm = with_axis(r, &(a0 - ray0 * (2.0 * a0.dot(&ray0))));
        (rm, c0 - rm * Vector3::new(0.0, 0.0, z_ref))
    } else {
        (*r, *t)
    };
    let (r, t) = (&r, &t);
    let st = read_stations(frame, lathe, r, t, k)?;
    let measured = st.iter().filter(|s| s.width.is_some()).count();
    if measured < MIN_MEASURED {
        return None;
    }
    // The widths the profile makes seen at the pose's slant (see `RadiusTable::slanted`).
    let plain = RadiusTable::new(lathe);
    let slant = |a: &Vector3<f64>, ray: &Vector3<f64>| {
        let cos = a.dot(ray).abs().min(1.0);
        plain.slanted((1.0 - cos * cos).sqrt() / cos.max(1e-9))
    };
    let table = slant(&a0, &ray0);
    // Coarse to fine: ratio 0.64-1.36, shift +-30 mm, stretch e^+-0.9, then twice
    // three times finer round the best.
    let mut best = search(&table, &st, z_ref, (1.0, 0.0, 0.0), (0.04, 3.0, 0.09), 9, (f64::INFINITY, (1.0, 0.0, 0.0)));
    for f in [3.0, 9.0] {
        best = search(&table, &st, z_ref, best.1, (0.04 / f, 3.0 / f, 0.09 / f), 4, best);
    }
    let (ratio, shift, b) = best.1;
    let stretch = b.exp();
    // The model's z_ref point: the pose's point at z_ref + shift, `1 / ratio` as deep.
    let c = (r * Vector3::new(0.0, 0.0, z_ref + shift) + t) / ratio;
    let ray = c.try_normalize(1e-9)?;
    let a: Vector3<f64> = r.column(2).into();
    let across = a - ray * a.dot(&ray);
    let e = across.try_normalize(1e-9)?;
    // The image length goes with the axis's part across the ray over the depth.
    let m = (stretch * across.norm() / ratio).min(1.0);
    let along = (1.0 - m * m).max(0.0).sqrt();
    // Both tilts, each with the best tilt, depth and shift near the grid's (2 degrees, 1 %
    // and 1 mm steps), scored in full perspective on the stations read; the better one,
    // the pose's own on a tie.
    let own = if a.dot(&ray) >= 0.0 { 1.0 } else { -1.0 };
    let signs: &[f64] = match tilt {
        Tilt::Either => &[own, -own],
        Tilt::Away => &[1.0],
        Tilt::Toward => &[-1.0],
    };
    let mut out: Option<Refined> = None;
    for &sign in signs {
        let tilt0 = (sign * along).atan2(m);
        let table = slant(&(e * tilt0.cos() + ray * tilt0.sin()), &ray);
        let mut best = (f64::INFINITY, c, a);
        for l in -3..=3 {
            let tilt = tilt0 + (2.0 * f64::from(l)).to_radians();
            let axis = (e * tilt.cos() + ray * tilt.sin()).normalize();
            for i in -3..=3 {
                for j in -2..=2 {
                    let cc = (c + axis * f64::from(j)) * (1.0 + 0.01 * f64::from(i));
                    let f = misfit_exact(&table, &st, k, &cc, &axis, z_ref);
                    if f < best.0 {
                        best = (f, cc, axis);
                    }
                }
            }
        }
        let fit = best.0 / st.len() as f64;
        if out.as_ref().is_none_or(|o| fit < o.misfit) {
            let rn = with_axis(r, &best.2);
            let tn = best.1 - rn * Vector3::new(0.0, 0.0, z_ref);
            out = Some(Refined { r: rn, t: tn, ratio, shift_mm: shift, stretch, measured, misfit: fit });
        }
    }
    out.filter(|o| o.r.iter().chain(o.t.iter()).all(|v| v.is_finite()))
}

/// The pose `(r, t)` with its axis (model `z`) tilted `tilt` radians out of the image at
/// the model point `(0, 0, z_ref)`: that point and the axis's direction across the ray
/// through it stay, so the point's image and the axis's image direction do; positive
/// tilts the `+z` end away from the camera. The roll about the axis stays. `None` where
/// the point is at the camera or the axis lies along its ray.
pub fn with_tilt(r: &Matrix3<f64>, t: &Vector3<f64>, z_ref: f64, tilt: f64) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let c = r * Vector3::new(0.0, 0.0, z_ref) + t;
    let ray = c.try_normalize(1e-9)?;
    let a: Vector3<f64> = r.column(2).into();
    let e = (a - ray * a.dot(&ray)).try_normalize(1e-9)?;
    let rn = with_axis(r, &(e * tilt.cos() + ray * tilt.sin()));
    Some((rn, c - rn * Vector3::new(0.0, 0.0, z_ref)))
}

/// The rotation `r` turned by the least rotation that takes its `z` column to `a`
/// (unit): the roll about the axis stays what it was.
pub fn with_axis(r: &Matrix3<f64>, a: &Vector3<f64>) -> Matrix3<f64> {
    let z: Vector3<f64> = r.column(2).into();
    let a = a.normalize();
    let cross = z.cross(&a);
    // atan2, not acos of the dot product, which rounding can push past 1 (NaN).
    let angle = cross.norm().atan2(z.dot(&a));
    match Unit::try_new(cross, 1e-12) {
        Some(axis) => Rotation3::from_axis_angle(&axis, angle).into_inner() * r,
        None if angle < 1.0 => *r,
        // Opposite: a half turn about the rotation's x.
        None => {
            Rotation3::from_axis_angle(&Unit::new_normalize(r.column(0).into_owned()), std::f64::consts::PI)
                .into_inner()
                * r
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PROFILE: [(f64, f64); 8] =
        [(0.5, 5.0), (2.0, 9.0), (5.0, 11.0), (30.0, 12.5), (60.0, 13.0), (85.0, 11.5), (96.0, 8.0), (100.0, 5.0)];

    /// A frame of a uniform light lathe on a darker background, drawn by its silhouette:
    /// each pixel whose ray meets some cross-section (every quarter millimetre of the
    /// axis) inside the body, in full perspective (so a slanted view shows the rounded
    /// end reaching past the axis's end).
    fn draw(lathe: &Lathe, r: &Matrix3<f64>, t: &Vector3<f64>, k: [f64; 4], (w, h): (usize, usize)) -> Vec<u8> {
        let mut rgb = vec![60u8; w * h * 3];
        let a: Vector3<f64> = r.column(2).into();
        let mut z = lathe.profile[0].0;
        while z <= lathe.profile[lathe.profile.len() - 1].0 {
            let p3 = r * Vector3::new(0.0, 0.0, z) + t;
            let rad = lathe.radius(z);
            let u = a.cross(&p3).normalize();
            let p = project(&p3, k).unwrap();
            let hw = (project(&(p3 + rad * u), k).unwrap() - p).norm() + 2.0;
            let (x0, x1) = ((p.x - hw).max(0.0) as usize, ((p.x + hw) as usize).min(w - 1));
            let (y0, y1) = ((p.y - hw).max(0.0) as usize, ((p.y + hw) as usize).min(h - 1));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let d = Vector3::new((x as f64 - k[2]) / k[0], (y as f64 - k[3]) / k[1], 1.0);
                    let hit = d * (a.dot(&p3) / a.dot(&d));
                    if (hit - p3).norm() <= rad {
                        for ch in 0..3 {
                            rgb[(y * w + x) * 3 + ch] = 200;
                        }
                    }
                }
            }
            z += 0.25;
        }
        rgb
    }

    fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config {
            cases: 24,
            rng_seed: proptest::test_runner::RngSeed::Fixed(7),
            ..Default::default()
        })]

        /// A drawn lathe's pose is recovered from a start too deep, shifted along the axis
        /// and tilted wrongly, for tilts of either sign, any direction in the image and
        /// any roll (which is kept). Tilts of 25 degrees or more: below that the
        /// foreshortening is under 10 % and the tilt is read to 7 degrees or so (15
        /// degrees at 474 mm came out 7 degrees off).
        #[test]
        fn a_known_pose_is_recovered_from_a_wrong_start(
            tilt_deg in 25.0f64..55.0,
            towards in proptest::bool::ANY,
            heading in 0.0f64..std::f64::consts::TAU,
            roll in 0.0f64..std::f64::consts::TAU,
            depth in 360.0f64..480.0,
            (too_deep, shift, tilt_off) in (0.93f64..1.08, -6.0f64..6.0, -10.0f64..10.0),
        ) {
            let lathe = Lathe { profile: &PROFILE, beyond_mm: 0.0 };
            let k = [600.0, 600.0, 320.0, 240.0];
            let tilt = tilt_deg.to_radians() * if towards { -1.0 } else { 1.0 };
            let a = Vector3::new(tilt.cos() * heading.cos(), tilt.cos() * heading.sin(), tilt.sin());
            let r = with_axis(&Rotation3::from_axis_angle(&Vector3::z_axis(), roll).into_inner(), &a);
            let t = Vector3::new(8.0, -6.0, depth) - r * Vector3::new(0.0, 0.0, 50.0);
            let rgb = draw(&lathe, &r, &t, k, (640, 480));
            let frame = Frame { rgb: &rgb, width: 640, height: 480 };
            let a0 = Rotation3::from_axis_angle(&Unit::new_normalize(a.cross(&Vector3::z())), tilt_off.to_radians()) * a;
            let r0 = with_axis(&r, &a0);
            let c0 = (r * Vector3::new(0.0, 0.0, 50.0 + shift) + t) * too_deep;
            let t0 = c0 - r0 * Vector3::new(0.0, 0.0, 50.0);
            let f = refine_pose(&frame, &lathe, &r0, &t0, k, 50.0, Tilt::Either).expect("a fit");
            let (c, cf) = (r * Vector3::new(0.0, 0.0, 50.0) + t, f.r * Vector3::new(0.0, 0.0, 50.0) + f.t);
            proptest::prop_assert!((cf - c).norm() < 4.0, "centre {} vs {}", cf, c);
            let (az, fz): (Vector3<f64>, Vector3<f64>) = (r.column(2).into(), f.r.column(2).into());
            proptest::prop_assert!(angle_deg(&fz, &az) < 4.0, "axis {} deg off", angle_deg(&fz, &az));
            // The roll about the axis is the start's, the truth's: the result is the truth
            // turned the least way onto the axis found (within the small twist two such
            // turns in a row leave about the axis).
            let same_roll = with_axis(&r, &fz);
            let twist = Rotation3::from_matrix(&(same_roll.transpose() * f.r)).angle().to_degrees();
            proptest::prop_assert!(twist < 1.0, "roll {} deg off", twist);
            let e = (f.r.transpose() * f.r - Matrix3::identity()).norm();
            proptest::prop_assert!(e < 1e-9, "not a rotation: {}", e);
        }
    }

    #[test]
    fn a_tilt_given_away_is_found_from_a_start_tilted_towards() {
        // A lathe tilted 40 degrees away from the camera, started from its mirror image
        // (the same silhouette to first order, tilted towards): with Tilt::Away the fit
        // turns it back; with either tilt it may keep the mirror, but never points a fit
        // away that was asked to.
        let lathe = Lathe { profile: &PROFILE, beyond_mm: 0.0 };
        let k = [600.0, 600.0, 320.0, 240.0];
        for (heading, tilt_deg) in [(0.3f64, 40.0f64), (2.2, 32.0), (4.0, 48.0)] {
            let tilt = tilt_deg.to_radians();
            let a = Vector3::new(tilt.cos() * heading.cos(), tilt.cos() * heading.sin(), tilt.sin());
            let r = with_axis(&Matrix3::identity(), &a);
            let t = Vector3::new(5.0, 4.0, 420.0) - r * Vector3::new(0.0, 0.0, 50.0);
            let rgb = draw(&lathe, &r, &t, k, (640, 480));
            let frame = Frame { rgb: &rgb, width: 640, height: 480 };
            let c = r * Vector3::new(0.0, 0.0, 50.0) + t;
            let ray = c.normalize();
            let mirror = a - ray * (2.0 * a.dot(&ray));
            let r0 = with_axis(&r, &mirror);
            let t0 = c - r0 * Vector3::new(0.0, 0.0, 50.0);
            let f = refine_pose(&frame, &lathe, &r0, &t0, k, 50.0, Tilt::Away).expect("a fit");
            let fz: Vector3<f64> = f.r.column(2).into();
            assert!(angle_deg(&fz, &a) < 4.0, "axis {} deg off at heading {heading}", angle_deg(&fz, &a));
            assert!(fz.dot(&ray) > 0.0);
        }
    }

    #[test]
    fn a_tilt_given_towards_turns_a_start_tilted_away() {
        // The mirror of the test above: tilted towards the camera, started away from it.
        let lathe = Lathe { profile: &PROFILE, beyond_mm: 0.0 };
        let k = [600.0, 600.0, 320.0, 240.0];
        for (heading, tilt_deg) in [(0.3f64, -40.0f64), (4.0, -35.0)] {
            let tilt = tilt_deg.to_radians();
            let a = Vector3::new(tilt.cos() * heading.cos(), tilt.cos() * heading.sin(), tilt.sin());
            let r = with_axis(&Matrix3::identity(), &a);
            let t = Vector3::new(-6.0, 3.0, 430.0) - r * Vector3::new(0.0, 0.0, 50.0);
            let rgb = draw(&lathe, &r, &t, k, (640, 480));
            let frame = Frame { rgb: &rgb, width: 640, height: 480 };
            let c = r * Vector3::new(0.0, 0.0, 50.0) + t;
            let ray = c.normalize();
            let r0 = with_axis(&r, &(a - ray * (2.0 * a.dot(&ray))));
            let t0 = c - r0 * Vector3::new(0.0, 0.0, 50.0);
            let f = refine_pose(&frame, &lathe, &r0, &t0, k, 50.0, Tilt::Toward).expect("a fit");
            let fz: Vector3<f64> = f.r.column(2).into();
            assert!(angle_deg(&fz, &a) < 4.0, "axis {} deg off at heading {heading}", angle_deg(&fz, &a));
            assert!(fz.dot(&ray) < 0.0);
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config {
            cases: 64,
            rng_seed: proptest::test_runner::RngSeed::Fixed(11),
            ..Default::default()
        })]

        /// `with_tilt` sets the tilt it is given and keeps the reference point, the axis's
        /// image direction there and the roll; the rotation stays orthonormal.
        #[test]
        fn with_tilt_sets_the_tilt_and_keeps_the_point_and_the_image_direction(
            (ex, ey, ez) in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
            (x, y, depth) in (-150.0f64..150.0, -100.0f64..100.0, 250.0f64..600.0),
            tilt_deg in -70.0f64..70.0,
        ) {
            let r = Rotation3::from_euler_angles(ex, ey, ez).into_inner();
            let c = Vector3::new(x, y, depth);
            let t = c - r * Vector3::new(0.0, 0.0, 50.0);
            let a: Vector3<f64> = r.column(2).into();
            proptest::prop_assume!(a.dot(&c.normalize()).abs() < 0.95);
            let (rn, tn) = with_tilt(&r, &t, 50.0, tilt_deg.to_radians()).expect("a pose");
            let cn = rn * Vector3::new(0.0, 0.0, 50.0) + tn;
            proptest::prop_assert!((cn - c).norm() < 1e-9);
            let an: Vector3<f64> = rn.column(2).into();
            let got = an.dot(&c.normalize()).asin().to_degrees();
            proptest::prop_assert!((got - tilt_deg).abs() < 1e-6, "tilt {got} for {tilt_deg}");
            // The image direction: both axes' parts across the ray are parallel.
            let across = |v: Vector3<f64>| (v - c.normalize() * v.dot(&c.normalize())).normalize();
            proptest::prop_assert!((across(an) - across(a)).norm() < 1e-9);
            proptest::prop_assert!((rn.transpose() * rn - Matrix3::identity()).norm() < 1e-9);
            let same_roll = with_axis(&r, &an);
            proptest::prop_assert!((same_roll - rn).norm() < 1e-9);
        }
    }

    #[test]
    fn a_slanted_view_widens_the_body_past_its_end() {
        let cylinder = Lathe { profile: &[(0.0, 10.0), (50.0, 10.0)], beyond_mm: 0.0 };
        let plain = RadiusTable::new(&cylinder);
        // At 45 degrees the end disc's ellipse reaches 10 mm past the end along the
        // axis's image (r cos g over sin g): 5 mm past it, a chord of 10 (3/4)^(1/2).
        let slanted = plain.slanted(1.0);
        assert!((slanted.at(-5.0) - 10.0 * 0.75f64.sqrt()).abs() < 0.05, "{}", slanted.at(-5.0));
        assert!((slanted.at(25.0) - 10.0).abs() < 1e-12);
        assert!((slanted.at(55.0) - 10.0 * 0.75f64.sqrt()).abs() < 0.05);
        assert_eq!(slanted.at(-10.5), 0.0);
        // Across the view (the axis normal to the line of sight) nothing reaches past.
        let across = plain.slanted(1e9);
        assert_eq!((across.at(-1.0), across.at(25.0)), (0.0, 10.0));
        // A blade past the profile still counts neither way.
        let tool = RadiusTable::new(&Lathe { profile: &[(0.0, 10.0), (50.0, 10.0)], beyond_mm: 10.0 });
        assert!(tool.slanted(1.0).at(55.0).is_nan());
    }

    #[test]
    fn a_blank_frame_gives_no_fit_and_with_axis_keeps_the_roll() {
        let lathe = Lathe { profile: &PROFILE, beyond_mm: 0.0 };
        let k = [600.0, 600.0, 320.0, 240.0];
        let rgb = vec![90u8; 640 * 480 * 3];
        let frame = Frame { rgb: &rgb, width: 640, height: 480 };
        let r = Rotation3::from_euler_angles(0.4, -0.2, 1.1).into_inner();
        let t = Vector3::new(0.0, 0.0, 400.0);
        assert!(refine_pose(&frame, &lathe, &r, &t, k, 50.0, Tilt::Either).is_none());
        // Behind the camera, or a frame too short for its size: none either.
        assert!(refine_pose(&frame, &lathe, &r, &Vector3::new(0.0, 0.0, -300.0), k, 50.0, Tilt::Either).is_none());
        let short = Frame { rgb: &rgb[..100], width: 640, height: 480 };
        assert!(short.at(10.0, 10.0).is_none());
        let a = Vector3::new(0.1, 0.9, -0.2).normalize();
        let q = with_axis(&r, &a);
        assert!((q.column(2) - a).norm() < 1e-12);
        assert!((q.transpose() * q - Matrix3::identity()).norm() < 1e-12);
        // Nothing moved by more than the axis did.
        let turn = r.column(2).dot(&a).acos();
        assert!(r.column(0).dot(&q.column(0)).clamp(-1.0, 1.0).acos() <= turn + 1e-9);
        // An axis a rounding error away, its own or its opposite: finite rotations.
        for a in [r.column(2) * (1.0 + 1e-15) + Vector3::new(1e-13, 0.0, 0.0), -r.column(2)] {
            let q = with_axis(&r, &a);
            assert!(q.iter().all(|v| v.is_finite()), "{q}");
            assert!((q.column(2) - a.normalize()).norm() < 1e-9);
        }
    }
}
