//! Appearance: backgrounds, sole colour and tread, the point light with its soft
//! shadow, clamps, exposure (the three lighting conditions), blur and sensor noise.
//!
//! Rendering happens in two steps so the three lighting conditions of a test scene
//! share the expensive part: [`radiance`] computes the scene under the light in display
//! units (about 0-255 at standard exposure), [`expose`] applies one condition's
//! exposure, the lens blur and the sensor noise and quantises to 8-bit RGB.

// Pixel loops index the three channels of interleaved buffers side by side.
#![allow(clippy::needless_range_loop)]

use crate::noise::{self, Lattice};
use crate::scene::SceneGeometry;
use formats::truth::Lighting;
use geom::{Point, raster};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// The working plane under the sole.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Background {
    /// A wooden board with grain.
    Wood,
    /// A brushed metal plate.
    Metal,
    /// A woven fabric mat.
    Fabric,
    /// A workbench with tools and parts lying about.
    Bench,
    /// Plain white paper (templates).
    White,
}

/// The tread pattern moulded into the sole, seen from above.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Tread {
    Grooves,
    Studs,
    Zigzag,
}

/// A thing lying on the bench.
#[derive(Debug, Clone)]
pub(crate) struct Clutter {
    pub(crate) poly: Vec<Point>,
    pub(crate) colour: [f32; 3],
}

/// Everything about a scene's appearance that is not geometry.
#[derive(Debug, Clone)]
pub struct Look {
    /// The working plane.
    pub background: Background,
    bg_colour: [f32; 3],
    grain_angle: f32,
    grain_period: f32,
    tex_seed: u64,
    clutter: Vec<Clutter>,
    sole_colour: [f32; 3],
    tread: Tread,
    tread_period_mm: f32,
    tread_depth: f32,
    tread_angle: f32,
    burr_lift: f32,
    light_px: [f32; 2],
    light_height_px: f32,
    ambient: f32,
    shadow_offset: [i32; 2],
    shadow_blur: usize,
    shadow_strength: f32,
    noise_sigma: f32,
    /// Per condition: standard gain, brighter flare factor, darker gain.
    exposure: [f32; 3],
}

const SOLE_COLOURS: [[f32; 3]; 7] = [
    [34.0, 33.0, 35.0], // black rubber
    [62.0, 60.0, 62.0], // dark grey
    [78.0, 52.0, 34.0], // brown
    [34.0, 40.0, 70.0], // navy
    [40.0, 62.0, 44.0], // dark green
    [88.0, 34.0, 32.0], // oxblood
    [92.0, 80.0, 62.0], // tan gum
];

impl Look {
    /// Samples a look for `geom` on a random background.
    pub fn sample(rng: &mut ChaCha8Rng, geom: &SceneGeometry, width: u32, height: u32) -> Self {
        let background =
            [Background::Wood, Background::Metal, Background::Fabric, Background::Bench][rng.random_range(0..4)];
        Self::sample_on(rng, geom, width, height, background)
    }

    /// Samples a look on a given background (white for templates: even light, no
    /// shadow, standard exposure).
    pub fn sample_on(
        rng: &mut ChaCha8Rng,
        geom: &SceneGeometry,
        width: u32,
        height: u32,
        background: Background,
    ) -> Self {
        let jitter = |rng: &mut ChaCha8Rng, c: [f32; 3], j: f32| c.map(|v| v * rng.random_range(1.0 - j..1.0 + j));
        let bg_colour = match background {
            Background::Wood => jitter(rng, [226.0, 190.0, 142.0], 0.05),
            Background::Metal => jitter(rng, [196.0, 200.0, 204.0], 0.05),
            Background::Fabric => {
                let base =
                    [[206.0, 198.0, 182.0], [184.0, 198.0, 214.0], [200.0, 200.0, 196.0]][rng.random_range(0..3)];
                jitter(rng, base, 0.04)
            }
            Background::Bench => jitter(rng, [180.0, 192.0, 182.0], 0.05),
            Background::White => jitter(rng, [244.0, 243.0, 240.0], 0.01),
        };
        let white = background == Background::White;
        let clutter =
            if background == Background::Bench { sample_clutter(rng, geom, width, height) } else { Vec::new() };
        let base = SOLE_COLOURS[rng.random_range(0..SOLE_COLOURS.len())];
        let sole_colour = jitter(rng, base, 0.12);
        let tread = [Tread::Grooves, Tread::Studs, Tread::Zigzag][rng.random_range(0..3)];
        let (w, h) = (width as f32, height as f32);
        let light_px = [rng.random_range(-0.3 * w..1.3 * w), rng.random_range(-0.3 * h..1.3 * h)];
        // The shadow falls away from the light.
        let c = geom.center_px;
        let (dx, dy) = (c.x as f32 - light_px[0], c.y as f32 - light_px[1]);
        let d = (dx * dx + dy * dy).sqrt().max(1.0);
        let reach = if white { 0.0 } else { rng.random_range(3.0..9.0) };
        Self {
            background,
            bg_colour,
            grain_angle: rng.random_range(0.0..std::f32::consts::PI),
            grain_period: rng.random_range(10.0..26.0),
            tex_seed: rng.random(),
            clutter,
            sole_colour,
            tread,
            tread_period_mm: rng.random_range(4.0..9.0),
            tread_depth: rng.random_range(0.08..0.22),
            tread_angle: rng.random_range(-0.4..0.4),
            burr_lift: rng.random_range(1.05..1.35),
            light_px,
            light_height_px: rng.random_range(500.0..1100.0),
            ambient: if white { 0.85 } else { rng.random_range(0.6..0.75) },
            shadow_offset: [(dx / d * reach).round() as i32, (dy / d * reach).round() as i32],
            shadow_blur: rng.random_range(2..6),
            shadow_strength: if white { 0.0 } else { rng.random_range(0.3..0.6) },
            noise_sigma: rng.random_range(1.5..4.0),
            exposure: [rng.random_range(0.95..1.05), rng.random_range(0.36..0.46), rng.random_range(0.34..0.46)],
        }
    }
}

pub(crate) fn sample_clutter(rng: &mut ChaCha8Rng, geom: &SceneGeometry, width: u32, height: u32) -> Vec<Clutter> {
    let mut out = Vec::new();
    for _ in 0..rng.random_range(3..8) {
        for _ in 0..30 {
            let (cx, cy) = (rng.random_range(0.0..f64::from(width)), rng.random_range(0.0..f64::from(height)));
            let (len, wid) = (rng.random_range(8.0..70.0), rng.random_range(4.0..18.0));
            let c = Point::new(cx, cy);
            let far = geom::distance::distance_to_polyline(c, &geom.full_px, true) > len / 2.0 + 24.0
                && !geom::polygon::contains(&geom.full_px, c)
                && geom.clamps.iter().all(|k| (k.center_px - c).norm() > k.r_px + len / 2.0 + 10.0);
            if !far {
                continue;
            }
            let a = rng.random_range(0.0..std::f64::consts::PI);
            let (u, v) =
                (geom::Vector::new(a.cos(), a.sin()) * (len / 2.0), geom::Vector::new(-a.sin(), a.cos()) * (wid / 2.0));
            let poly = vec![c - u - v, c + u - v, c + u + v, c - u + v];
            let grey = rng.random_range(40.0..235.0);
            let tint: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.8..1.2));
            out.push(Clutter { poly, colour: tint.map(|t| (grey * t).min(250.0)) });
            break;
        }
    }
    out
}

/// The scene under the light before exposure: interleaved RGB `f32`, display units.
pub struct Radiance {
    width: u32,
    height: u32,
    data: Vec<f32>,
}

/// Two passes of a running-sum box blur of radius `r` (edges clamped) over a
/// `w x h` buffer.
fn box_blur(buf: &mut [f32], w: usize, h: usize, r: usize) {
    box_blur_once(buf, w, h, r);
    box_blur_once(buf, w, h, r);
}

/// One running-sum box blur of radius `r` (edges clamped) over a `w x h` buffer: along
/// rows, then down the columns a whole row at a time, so that memory is read in order.
pub(crate) fn box_blur_once(buf: &mut [f32], w: usize, h: usize, r: usize) {
    if r == 0 || w == 0 || h == 0 {
        return;
    }
    let norm = 1.0 / (2 * r + 1) as f32;
    let ri = r as isize;
    let mut line = vec![0f32; w];
    let mut acc = vec![0f32; w];
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        let row = &mut buf[y * w..(y + 1) * w];
        let at = |i: isize| row[i.clamp(0, w as isize - 1) as usize];
        let mut a: f32 = (-ri..=ri).map(at).sum();
        // Where both ends of the window lie inside the row, no clamping is needed.
        let (lo, hi) = (r.min(w), w.saturating_sub(r + 1).max(r.min(w)));
        for x in 0..lo {
            line[x] = a * norm;
            a += at(x as isize + ri + 1) - at(x as isize - ri);
        }
        for x in lo..hi {
            line[x] = a * norm;
            a += row[x + r + 1] - row[x - r];
        }
        for x in hi..w {
            line[x] = a * norm;
            a += at(x as isize + ri + 1) - at(x as isize - ri);
        }
        row.copy_from_slice(&line);
    }
    let row_at = |y: isize| y.clamp(0, h as isize - 1) as usize * w;
    acc.fill(0.0);
    for y in -ri..=ri {
        let o = row_at(y);
        for (a, v) in acc.iter_mut().zip(&buf[o..o + w]) {
            *a += v;
        }
    }
    for y in 0..h {
        for (o, a) in out[y * w..(y + 1) * w].iter_mut().zip(&acc) {
            *o = a * norm;
        }
        let (add, sub) = (row_at(y as isize + ri + 1), row_at(y as isize - ri));
        for x in 0..w {
            acc[x] += buf[add + x] - buf[sub + x];
        }
    }
    buf.copy_from_slice(&out);
}

/// Renders the scene under its light (no exposure, blur or noise yet).
pub fn radiance(geom: &SceneGeometry, look: &Look, width: u32, height: u32) -> Radiance {
    let (w, h) = (width as usize, height as usize);
    let lat = Lattice::new(look.tex_seed);
    let mut data = vec![0f32; w * h * 3];

    // 1. The working plane's albedo.
    let (ga, gb) = (look.grain_angle.cos(), look.grain_angle.sin());
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f32, y as f32);
            let (a, b) = (ga * xf + gb * yf, -gb * xf + ga * yf);
            let m = match look.background {
                Background::Wood => {
                    let warp = 5.0 * lat.fbm2(a / 90.0, b / 30.0);
                    let ring = (std::f32::consts::TAU * b / look.grain_period + warp).sin();
                    0.9 + 0.06 * ring + 0.08 * (lat.sample(a / 40.0, b / 1.5) - 0.5)
                }
                Background::Metal => {
                    0.95 + 0.1 * (lat.sample(a / 80.0, b / 0.8) - 0.5) + 0.08 * (lat.fbm2(xf / 60.0, yf / 60.0) - 0.5)
                }
                Background::Fabric => {
                    let p = look.grain_period / 4.0;
                    let weave = (std::f32::consts::TAU * a / p).sin() * (std::f32::consts::TAU * b / p).sin();
                    0.95 + 0.05 * weave + 0.08 * (lat.fbm2(xf / 50.0, yf / 50.0) - 0.5)
                }
                Background::Bench => 0.94 + 0.14 * (lat.fbm2(xf / 45.0, yf / 45.0) - 0.5),
                Background::White => 1.0 + 0.01 * (lat.sample(xf / 30.0, yf / 30.0) - 0.5),
            };
            let px = &mut data[(y * w + x) * 3..(y * w + x) * 3 + 3];
            for c in 0..3 {
                px[c] = look.bg_colour[c] * m;
            }
        }
    }
    for thing in &look.clutter {
        let cov = raster::coverage(&thing.poly, width, height, 4);
        composite(&mut data, &cov, |_, _| thing.colour);
    }

    // 2. The soft shadow the sole and clamps cast on the plane.
    let full = raster::coverage(&geom.full_px, width, height, 4);
    if look.shadow_strength > 0.0 {
        // Only a window around the sole can be in shadow.
        let [ox, oy] = look.shadow_offset;
        let b = geom::polygon::bounds(&geom.full_px).unwrap_or([0.0; 4]);
        let pad = 3.0 * look.shadow_blur as f64 + f64::from(ox.abs().max(oy.abs())) + 4.0;
        let clamp_pad = geom.clamps.iter().map(|k| k.r_px).fold(0.0, f64::max);
        let (wx0, wy0) = ((b[0] - pad - clamp_pad).max(0.0) as usize, (b[1] - pad - clamp_pad).max(0.0) as usize);
        let (wx1, wy1) =
            (((b[2] + pad + clamp_pad).ceil() as usize).min(w), ((b[3] + pad + clamp_pad).ceil() as usize).min(h));
        let (ww, wh) = (wx1.saturating_sub(wx0), wy1.saturating_sub(wy0));
        let mut shadow = vec![0f32; ww * wh];
        for y in 0..wh {
            for x in 0..ww {
                let (sx, sy) = ((x + wx0) as i64 - i64::from(ox), (y + wy0) as i64 - i64::from(oy));
                if sx >= 0 && sy >= 0 && (sx as usize) < w && (sy as usize) < h {
                    shadow[y * ww + x] = full[sy as usize * w + sx as usize].min(1.0);
                }
            }
        }
        for k in &geom.clamps {
            let c = Point::new(k.center_px.x + f64::from(ox) - wx0 as f64, k.center_px.y + f64::from(oy) - wy0 as f64);
            geom::mask::for_disc(ww as u32, wh as u32, c, k.r_px, |x, y| shadow[y as usize * ww + x as usize] = 1.0);
        }
        box_blur(&mut shadow, ww, wh, look.shadow_blur);
        for y in 0..wh {
            for x in 0..ww {
                let f = 1.0 - look.shadow_strength * shadow[y * ww + x];
                let i = ((y + wy0) * w + x + wx0) * 3;
                for c in 0..3 {
                    data[i + c] *= f;
                }
            }
        }
    }

    // 3. The sole: tread on the nominal part, lighter thin flash on the burrs.
    let nominal = raster::coverage(&geom.nominal_px, width, height, 4);
    let (ta, tb) = (look.tread_angle.cos(), look.tread_angle.sin());
    let period = look.tread_period_mm;
    for_sole_pixels(geom, (&full, &nominal), (w, h), |i, (cf, cn), (sx, sy)| {
        let (sx, sy) = (sx as f32, sy as f32);
        let (a, b) = (ta * sx - tb * sy, tb * sx + ta * sy);
        let t = match look.tread {
            Tread::Grooves => {
                let s = (std::f32::consts::TAU * a / period).cos();
                1.0 - look.tread_depth * s.max(0.0).powi(8)
            }
            Tread::Studs => {
                let s = (std::f32::consts::TAU * a / period).sin() * (std::f32::consts::TAU * b / period).sin();
                1.0 + look.tread_depth * (s.max(0.0) - 0.25)
            }
            Tread::Zigzag => {
                let zig = ((b / period).fract() - 0.5).abs() * 2.0 * period;
                let s = (std::f32::consts::TAU * (a + zig) / period).cos();
                1.0 - look.tread_depth * s.max(0.0).powi(6)
            }
        };
        let grain = 1.0 + 0.06 * (lat.sample(sx / 3.0 + 100.0, sy / 3.0 + 100.0) - 0.5);
        let px = &mut data[i * 3..i * 3 + 3];
        for c in 0..3 {
            let sole = look.sole_colour[c] * t * grain;
            let burr = look.sole_colour[c] * look.burr_lift * grain;
            px[c] = px[c] * (1.0 - cf) + sole * cn + burr * (cf - cn);
        }
    });

    // 4. Clamps: a brushed steel ring with a screw head and its slot.
    for k in &geom.clamps {
        for_clamp_pixels(k, w, h, |i, px| {
            let v = match px.part {
                ClampPart::Slot => 40.0,
                ClampPart::Head => 110.0 + 20.0 * (1.0 - px.d / px.head),
                ClampPart::HeadRim => 70.0,
                ClampPart::Ring => {
                    // Brushed ring with a highlight toward the top-left.
                    let hl = 0.5 + 0.5 * (-(px.dx + px.dy) / (px.d.max(1.0) * std::f32::consts::SQRT_2));
                    180.0 + 35.0 * hl + 10.0 * (lat.sample(px.along / 6.0, px.across / 0.7) - 0.5)
                }
            };
            let out = &mut data[i * 3..i * 3 + 3];
            for c in 0..3 {
                out[c] = out[c] * (1.0 - px.cov) + v * px.cov;
            }
        });
    }

    // 5. The point light: an inverse-square falloff over an ambient floor.
    let [lx, ly] = look.light_px;
    let h2 = look.light_height_px * look.light_height_px;
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = (x as f32 - lx, y as f32 - ly);
            let t = h2 / (h2 + dx * dx + dy * dy);
            let cos3 = t * t.sqrt();
            let l = look.ambient + (1.0 - look.ambient) * cos3;
            let i = (y * w + x) * 3;
            for c in 0..3 {
                data[i + c] *= l;
            }
        }
    }
    // A light directly overhead gives about 1 at its foot; renormalise so the brightest
    // background point sits where a photographer would set the exposure.
    let scale = 1.0 / (look.ambient + (1.0 - look.ambient) * 0.9);
    for v in &mut data {
        *v *= scale.min(1.15);
    }
    Radiance { width, height, data }
}

/// Calls `f(index, (full, nominal), sole_mm)` for each pixel of a `w x h` image the
/// sole's full outline covers (`full` and `nominal`: the coverages of the full and the
/// nominal outline, `nominal` at most `full`; `sole_mm`: the pixel in the sole's frame).
pub(crate) fn for_sole_pixels(
    geom: &SceneGeometry,
    (full, nominal): (&[f32], &[f32]),
    (w, h): (usize, usize),
    mut f: impl FnMut(usize, (f32, f32), (f64, f64)),
) {
    let to_sole = geom.px_to_sole_mm();
    let bounds = geom::polygon::bounds(&geom.full_px).unwrap_or([0.0; 4]);
    let (x0, y0) = ((bounds[0].floor() as usize).saturating_sub(1), (bounds[1].floor() as usize).saturating_sub(1));
    let (x1, y1) = ((bounds[2].ceil() as usize + 2).min(w), (bounds[3].ceil() as usize + 2).min(h));
    for y in y0..y1 {
        for x in x0..x1 {
            let i = y * w + x;
            let cf = full[i].min(1.0);
            if cf <= 0.0 {
                continue;
            }
            f(i, (cf, nominal[i].min(cf)), to_sole(x as f64, y as f64));
        }
    }
}

/// Where a pixel lies on a clamp: the slot of the screw, its head, the head's rim, the
/// ring.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ClampPart {
    Slot,
    Head,
    HeadRim,
    Ring,
}

/// A pixel a clamp covers, in the clamp's frame.
pub(crate) struct ClampPixel {
    /// Offset from the centre and its length, px.
    pub(crate) dx: f32,
    pub(crate) dy: f32,
    pub(crate) d: f32,
    /// Along and across the screw's slot.
    pub(crate) along: f32,
    pub(crate) across: f32,
    /// The screw head's radius.
    pub(crate) head: f32,
    /// The share of the pixel the clamp covers.
    pub(crate) cov: f32,
    pub(crate) part: ClampPart,
}

/// Calls `f(index, pixel)` for each pixel of a `w x h` image that clamp `k` covers.
pub(crate) fn for_clamp_pixels(k: &crate::scene::Clamp, w: usize, h: usize, mut f: impl FnMut(usize, ClampPixel)) {
    let r = k.r_px as f32;
    let (cx, cy) = (k.center_px.x as f32, k.center_px.y as f32);
    let (sa, sb) = (k.slot_angle.cos() as f32, k.slot_angle.sin() as f32);
    let ext = r + 1.0;
    let (xa, xb) = (((cx - ext).floor().max(0.0)) as usize, ((cx + ext).ceil() as usize + 1).min(w));
    let (ya, yb) = (((cy - ext).floor().max(0.0)) as usize, ((cy + ext).ceil() as usize + 1).min(h));
    for y in ya..yb {
        for x in xa..xb {
            let (dx, dy) = (x as f32 - cx, y as f32 - cy);
            let d = (dx * dx + dy * dy).sqrt();
            let cov = (r - d + 0.5).clamp(0.0, 1.0);
            if cov <= 0.0 {
                continue;
            }
            let head = 0.45 * r;
            let (along, across) = (dx * sa + dy * sb, -dx * sb + dy * sa);
            let part = if d < head {
                if across.abs() < 1.2 && along.abs() < head * 0.8 { ClampPart::Slot } else { ClampPart::Head }
            } else if d < head + 1.5 {
                ClampPart::HeadRim
            } else {
                ClampPart::Ring
            };
            f(y * w + x, ClampPixel { dx, dy, d, along, across, head, cov, part });
        }
    }
}

fn composite(data: &mut [f32], cov: &[f32], colour: impl Fn(usize, usize) -> [f32; 3]) {
    for (i, &c) in cov.iter().enumerate() {
        let c = c.min(1.0);
        if c > 0.0 {
            let col = colour(i, 0);
            for k in 0..3 {
                data[i * 3 + k] = data[i * 3 + k] * (1.0 - c) + col[k] * c;
            }
        }
    }
}

/// Exposes the radiance under one lighting condition, blurs it slightly (a binomial
/// 3x3 kernel, the lens), adds sensor noise and quantises to RGB bytes.
pub fn expose(rad: &Radiance, look: &Look, lighting: Lighting, noise_seed: u64) -> Vec<u8> {
    let (w, h) = (rad.width as usize, rad.height as usize);
    let gain = look.exposure;
    let map = |v: f32| match lighting {
        Lighting::Standard => v * gain[0],
        // Over-exposure with flare: blacks lift, whites clip.
        Lighting::Brighter => 255.0 - (255.0 - v * 1.1).max(0.0) * gain[1],
        Lighting::Darker => v * gain[2],
    };
    // Horizontal [1 2 1] pass of the exposed image, edges clamped.
    let stride = w * 3;
    let mut horiz = vec![0f32; w * h * 3];
    let mut row = vec![0f32; stride];
    for y in 0..h {
        for (d, &v) in row.iter_mut().zip(&rad.data[y * stride..(y + 1) * stride]) {
            *d = map(v);
        }
        let out = &mut horiz[y * stride..(y + 1) * stride];
        for x in 0..w {
            let (xm, xp) = (x.saturating_sub(1) * 3, (x + 1).min(w - 1) * 3);
            for c in 0..3 {
                out[x * 3 + c] = row[xm + c] + 2.0 * row[x * 3 + c] + row[xp + c];
            }
        }
    }
    // Vertical pass, then noise: shot noise grows with the signal, read noise is the floor.
    let mut out = vec![0u8; w * h * 3];
    let sigma0 = look.noise_sigma;
    for y in 0..h {
        let (up, mid, down) = (y.saturating_sub(1) * stride, y * stride, (y + 1).min(h - 1) * stride);
        for x in 0..w {
            let hash =
                [noise::mix64(noise_seed ^ ((y * w + x) as u64)), noise::mix64(!noise_seed ^ ((y * w + x) as u64))];
            for c in 0..3 {
                let i = x * 3 + c;
                let v = (horiz[up + i] + 2.0 * horiz[mid + i] + horiz[down + i]) / 16.0;
                let sigma = sigma0 * (0.6 + 0.4 * (v.max(0.0) * (1.0 / 128.0)).sqrt());
                let v = v + sigma * noise::triangular(hash[c / 2] >> (32 * (c % 2)));
                out[mid + i] = (v.clamp(0.0, 255.0) + 0.5) as u8;
            }
        }
    }
    out
}
