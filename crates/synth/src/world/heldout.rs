//! The held-out world: an appearance model written apart from the others and used for
//! evaluation only. No constant, threshold or training choice of the project is made on
//! its photos; its own code draws every part of the look:
//! - materials from a palette of real sole compounds (white EVA, gum, neon, black, ...)
//!   with a bevelled rim, a rim band of a second compound, tread ridges that follow
//!   the outline, pores, and a flash film that may be lighter, darker or clear;
//! - planes of conveyor belt, concrete, perforated steel, kraft paper, plastic tray;
//! - a softbox whose shadow falls off exponentially with the distance to the shifted
//!   silhouette, a contact shadow, a sky-tinted fill;
//! - a camera that works in linear light on a Bayer mosaic: raw noise, bilinear
//!   demosaicing, white balance, a colour matrix, the sRGB curve, cos^4 falloff,
//!   lateral chromatic aberration and an unsharp mask.

// Pixel loops index the three channels of interleaved buffers side by side.
#![allow(clippy::needless_range_loop)]

use crate::scene::SceneGeometry;
use formats::truth::Lighting;
use geom::raster;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The held-out world has no settings: it is one fixed appearance model.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeldoutWorld {}

impl HeldoutWorld {
    /// Nothing to check.
    pub fn check(&self) -> Result<(), String> {
        Ok(())
    }
}

/// Sole compounds, sRGB.
const COMPOUNDS: [[u8; 3]; 12] = [
    [242, 241, 236], // white EVA
    [226, 219, 201], // off-white
    [186, 189, 191], // light grey
    [196, 148, 86],  // gum
    [213, 194, 160], // beige
    [28, 28, 30],    // black
    [88, 60, 44],    // chocolate
    [176, 36, 40],   // red
    [38, 78, 168],   // royal blue
    [214, 228, 58],  // neon yellow
    [120, 128, 70],  // olive
    [232, 150, 170], // pink
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Surface {
    Belt,
    Concrete,
    Perforated,
    Kraft,
    Tray,
}

/// sRGB byte to linear.
fn linear(v: u8) -> f32 {
    let c = f32::from(v) / 255.0;
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

/// Linear to sRGB (0-1).
fn encode(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 { 12.92 * c } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 }
}

/// A 32-bit integer hash to [0, 1).
fn hash(x: i32, y: i32, s: u32) -> f32 {
    let mut h =
        (x as u32).wrapping_mul(0x27d4_eb2d) ^ (y as u32).wrapping_mul(0x1656_67b1) ^ s.wrapping_mul(0x9e37_79b9);
    h ^= h >> 15;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    h = h.wrapping_mul(0xc2b2_ae35);
    h ^= h >> 16;
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Gradient-free cellular noise: the distance to the nearest jittered point, 0-1.
fn cells(x: f32, y: f32, s: u32) -> f32 {
    let (ix, iy) = (x.floor() as i32, y.floor() as i32);
    let mut best = 2.0f32;
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (cx, cy) = (ix + dx, iy + dy);
            let px = cx as f32 + hash(cx, cy, s);
            let py = cy as f32 + hash(cx, cy, s ^ 0xABCD);
            best = best.min(((px - x).powi(2) + (py - y).powi(2)).sqrt());
        }
    }
    best.min(1.0)
}

/// Smooth noise from the hash, by cubic interpolation of lattice values.
fn smooth(x: f32, y: f32, s: u32) -> f32 {
    let (ix, iy) = (x.floor() as i32, y.floor() as i32);
    let (fx, fy) = (x - ix as f32, y - iy as f32);
    let (u, v) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let a = hash(ix, iy, s) + (hash(ix + 1, iy, s) - hash(ix, iy, s)) * u;
    let b = hash(ix, iy + 1, s) + (hash(ix + 1, iy + 1, s) - hash(ix, iy + 1, s)) * u;
    a + (b - a) * v
}

/// Chamfer (3-4) distance in pixels from every pixel to the nearest set one.
fn chamfer(set: &[bool], w: usize, h: usize) -> Vec<f32> {
    let big = 1.0e6f32;
    let mut d: Vec<f32> = set.iter().map(|&s| if s { 0.0 } else { big }).collect();
    let (a, b) = (1.0f32, std::f32::consts::SQRT_2);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut v = d[i];
            if x > 0 {
                v = v.min(d[i - 1] + a);
            }
            if y > 0 {
                v = v.min(d[i - w] + a);
                if x > 0 {
                    v = v.min(d[i - w - 1] + b);
                }
                if x + 1 < w {
                    v = v.min(d[i - w + 1] + b);
                }
            }
            d[i] = v;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            let mut v = d[i];
            if x + 1 < w {
                v = v.min(d[i + 1] + a);
            }
            if y + 1 < h {
                v = v.min(d[i + w] + a);
                if x + 1 < w {
                    v = v.min(d[i + w + 1] + b);
                }
                if x > 0 {
                    v = v.min(d[i + w - 1] + b);
                }
            }
            d[i] = v;
        }
    }
    d
}

/// One scene's draws in the held-out world.
#[derive(Debug, Clone)]
pub struct HeldoutLook {
    surface: Surface,
    surface_rgb: [f32; 3],
    seed: u32,
    sole_rgb: [f32; 3],
    rim_rgb: Option<([f32; 3], f32)>,
    ridge_mm: f32,
    ridge_depth: f32,
    bevel_px: f32,
    pores: f32,
    film: ([f32; 3], f32),
    softbox: [f32; 3],
    key_rgb: [f32; 3],
    fill_rgb: [f32; 3],
    shadow_shift: [f32; 2],
    shadow_reach_px: f32,
    exposure: f32,
    wb_error: [f32; 3],
    saturation: f32,
    sharpen: f32,
    aberration: f32,
    iso_noise: f32,
}

fn compound(rng: &mut ChaCha8Rng) -> [f32; 3] {
    let c = COMPOUNDS[rng.random_range(0..COMPOUNDS.len())];
    let k = rng.random_range(0.9..1.1f32);
    c.map(|v| (linear(v) * k).min(1.0))
}

impl HeldoutLook {
    /// Draws the look of `geom`.
    pub fn sample(rng: &mut ChaCha8Rng, geom: &SceneGeometry, width: u32, height: u32) -> Self {
        let surface = [Surface::Belt, Surface::Concrete, Surface::Perforated, Surface::Kraft, Surface::Tray]
            [rng.random_range(0..5)];
        let surface_srgb: [u8; 3] = match surface {
            Surface::Belt => [[38, 40, 42], [24, 60, 40], [60, 64, 90]][rng.random_range(0..3)],
            Surface::Concrete => [[150, 148, 142], [110, 108, 104]][rng.random_range(0..2)],
            Surface::Perforated => [200, 204, 208],
            Surface::Kraft => [176, 140, 96],
            Surface::Tray => [[236, 236, 232], [90, 140, 200], [230, 120, 40]][rng.random_range(0..3)],
        };
        let surface_rgb = surface_srgb.map(|v| linear(v) * rng.random_range(0.85..1.15f32));
        let mut sole_rgb = compound(rng);
        let lum = |c: [f32; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
        // A person must see the sole: at least a 1.6 contrast ratio or a clear hue change.
        for _ in 0..16 {
            let (a, b) = (lum(sole_rgb) + 0.05, lum(surface_rgb) + 0.05);
            let hue = (0..3).map(|c| (sole_rgb[c] / a - surface_rgb[c] / b).abs()).sum::<f32>();
            if a.max(b) / a.min(b) >= 1.6 || hue > 1.2 {
                break;
            }
            sole_rgb = compound(rng);
        }
        let rim_rgb = rng.random_bool(0.35).then(|| (compound(rng), rng.random_range(3.0..9.0f32)));
        let film_rgb = match rng.random_range(0..3) {
            0 => sole_rgb.map(|v| (v * 1.6 + 0.05).min(1.0)),
            1 => sole_rgb.map(|v| v * 0.6),
            _ => sole_rgb,
        };
        let (w, h) = (width as f32, height as f32);
        let softbox =
            [rng.random_range(0.1 * w..0.9 * w), rng.random_range(0.1 * h..0.9 * h), rng.random_range(0.8..2.0) * w];
        let c = geom.center_px;
        let lift_px = rng.random_range(8.0..25.0f32) * geom.px_per_mm as f32;
        let (dx, dy) = (c.x as f32 - softbox[0], c.y as f32 - softbox[1]);
        let warm = rng.random_range(0.0..0.25f32);
        let sky = rng.random_range(0.0..0.3f32);
        Self {
            surface,
            surface_rgb,
            seed: rng.random(),
            sole_rgb,
            rim_rgb,
            ridge_mm: rng.random_range(2.5..7.0),
            ridge_depth: rng.random_range(0.05..0.35),
            bevel_px: rng.random_range(1.0..4.0),
            pores: rng.random_range(0.0..0.2),
            film: (film_rgb, rng.random_range(0.0..0.6)),
            softbox,
            key_rgb: [1.0 + warm, 1.0, 1.0 - warm],
            fill_rgb: [1.0 - sky, 1.0 - 0.3 * sky, 1.0 + sky].map(|v| v * rng.random_range(0.25..0.6)),
            shadow_shift: [dx * lift_px / softbox[2], dy * lift_px / softbox[2]],
            shadow_reach_px: rng.random_range(2.0..14.0),
            exposure: rng.random_range(0.85..1.2),
            wb_error: [rng.random_range(0.85..1.15), 1.0, rng.random_range(0.85..1.15)],
            saturation: rng.random_range(0.8..1.3),
            sharpen: rng.random_range(0.0..1.2),
            aberration: rng.random_range(0.0..1.5),
            iso_noise: rng.random_range(0.002..0.012),
        }
    }
}

/// The held-out scene in linear light, before the camera.
pub struct Scene {
    width: u32,
    height: u32,
    linear: Vec<f32>,
}

/// Renders the scene in linear light.
pub fn shade(geom: &SceneGeometry, look: &HeldoutLook, width: u32, height: u32) -> Scene {
    let (w, h) = (width as usize, height as usize);
    let s = look.seed;
    // The silhouette (sole and clamps) and its shadow distance field.
    let full = raster::coverage(&geom.full_px, width, height, 4);
    let nominal = raster::coverage(&geom.nominal_px, width, height, 4);
    let mut solid: Vec<bool> = full.iter().map(|&v| v >= 0.5).collect();
    for k in &geom.clamps {
        geom::mask::for_disc(width, height, k.center_px, k.r_px, |x, y| solid[y as usize * w + x as usize] = true);
    }
    let [sx, sy] = look.shadow_shift.map(|v| v.round() as i64);
    let shifted: Vec<bool> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as i64 - sx, (i / w) as i64 - sy);
            x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h && solid[y as usize * w + x as usize]
        })
        .collect();
    let to_shadow = chamfer(&shifted, w, h);
    let to_solid = chamfer(&solid, w, h);
    let inside: Vec<bool> = nominal.iter().map(|&v| v < 0.5).collect();
    let to_rim = chamfer(&inside, w, h);

    let [bx, by, bz] = look.softbox;
    let mut out = vec![0f32; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let (xf, yf) = (x as f32, y as f32);
            let m = match look.surface {
                Surface::Belt => {
                    let rib = ((xf + yf) / 6.0).sin().abs();
                    0.85 + 0.2 * rib + 0.1 * smooth(xf / 30.0, yf / 30.0, s)
                }
                Surface::Concrete => {
                    let speck = if hash(x as i32, y as i32, s) > 0.97 { 0.6 } else { 1.0 };
                    let stones = 0.1 * cells(xf / 9.0, yf / 9.0, s);
                    (0.75 + 0.35 * smooth(xf / 18.0, yf / 18.0, s) + 0.15 * smooth(xf / 4.0, yf / 4.0, s + 1) + stones)
                        * speck
                }
                Surface::Perforated => {
                    let d = ((xf / 14.0).fract() - 0.5).hypot((yf / 14.0).fract() - 0.5);
                    if d < 0.22 { 0.08 } else { 0.95 + 0.08 * smooth(xf / 3.0, yf / 60.0, s) }
                }
                Surface::Kraft => {
                    let fibre = smooth(xf / 1.5, yf / 9.0, s) - 0.5;
                    0.9 + 0.25 * fibre + 0.1 * smooth(xf / 50.0, yf / 50.0, s + 2)
                }
                Surface::Tray => 0.97 + 0.06 * smooth(xf / 80.0, yf / 80.0, s),
            };
            let (dx, dy) = (xf - bx, yf - by);
            let key = (bz * bz / (bz * bz + dx * dx + dy * dy)).powi(2);
            let lit = 1.0 - (-to_shadow[i] / look.shadow_reach_px).exp();
            let contact = 1.0 - 0.5 * (-to_solid[i] / 1.5).exp();
            let fill = look.fill_rgb;
            let sole_key = key.sqrt();
            let cf = full[i].min(1.0);
            let cn = nominal[i].min(cf);
            let px = &mut out[i * 3..i * 3 + 3];
            for c in 0..3 {
                let e = (look.key_rgb[c] * key * lit + fill[c]) * contact;
                px[c] = look.surface_rgb[c] * m * e;
            }
            if cf > 0.0 {
                let d = to_rim[i];
                let ridge = (d / (look.ridge_mm * geom.px_per_mm as f32) * std::f32::consts::TAU).cos();
                let bevel = if d < look.bevel_px { 0.6 + 0.4 * d / look.bevel_px } else { 1.0 };
                let pore = if hash(x as i32, y as i32, s ^ 77) < look.pores * 0.1 { 0.5 } else { 1.0 };
                let rubber = match look.rim_rgb {
                    Some((rim, width_mm)) if d < width_mm * geom.px_per_mm as f32 => rim,
                    _ => look.sole_rgb,
                };
                let relief =
                    1.0 - look.ridge_depth * 0.5 * (1.0 + ridge) * f32::from(u8::from(d > 2.0 * look.bevel_px));
                let (film, clear) = look.film;
                for c in 0..3 {
                    let e = look.key_rgb[c] * sole_key + look.fill_rgb[c];
                    let top = rubber[c] * relief * bevel * pore * e;
                    let flash = film[c] * e * (1.0 - clear) + px[c] * clear;
                    px[c] = px[c] * (1.0 - cf) + top * cn + flash * (cf - cn);
                }
            }
        }
    }
    // Clamps: dull anodised aluminium with a hex socket.
    for k in &geom.clamps {
        let r = k.r_px as f32;
        let (cx, cy) = (k.center_px.x as f32, k.center_px.y as f32);
        let (x0, x1) = (((cx - r - 1.0).max(0.0)) as usize, ((cx + r + 2.0) as usize).min(w));
        let (y0, y1) = (((cy - r - 1.0).max(0.0)) as usize, ((cy + r + 2.0) as usize).min(h));
        for y in y0..y1 {
            for x in x0..x1 {
                let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                let d = dx.hypot(dy);
                let cov = (r + 0.5 - d).clamp(0.0, 1.0);
                if cov <= 0.0 {
                    continue;
                }
                let hex = dx.abs().max((dx.abs() * 0.5 + dy.abs() * 0.866).abs()) < 0.3 * r;
                let v = if hex { 0.03 } else { 0.35 + 0.1 * (d / r) };
                let i = (y * w + x) * 3;
                for c in 0..3 {
                    out[i + c] = out[i + c] * (1.0 - cov) + v * (look.key_rgb[c] + look.fill_rgb[c]) * cov;
                }
            }
        }
    }
    Scene { width, height, linear: out }
}

/// The camera: exposure (the lighting tag), Bayer mosaic with noise, demosaicing,
/// white balance, colour matrix, cos^4 falloff, aberration, sRGB, sharpening.
pub fn photograph(scene: &Scene, look: &HeldoutLook, lighting: Lighting, seed: u64) -> Vec<u8> {
    let (w, h) = (scene.width as usize, scene.height as usize);
    let stops: f32 = match lighting {
        Lighting::Standard => 0.0,
        Lighting::Brighter => 1.4,
        Lighting::Darker => -1.6,
    };
    let gain = look.exposure * 2f32.powf(stops);
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    let focal = w as f32 * 0.9;
    // Raw: one colour per pixel (RGGB), cos^4 falloff, shot and read noise.
    let mut raw = vec![0f32; w * h];
    let channel = |x: usize, y: usize| match (y % 2, x % 2) {
        (0, 0) => 0,
        (1, 1) => 2,
        _ => 1,
    };
    let s = (seed ^ (seed >> 32)) as u32;
    for y in 0..h {
        for x in 0..w {
            let c = channel(x, y);
            let (dx, dy) = (x as f32 - cx, y as f32 - cy);
            // Lateral chromatic aberration: red and blue sampled at scaled radii.
            let k = 1.0 + (c as f32 - 1.0) * look.aberration * 1.0e-3;
            let (sx, sy) =
                ((cx + dx * k).round().clamp(0.0, w as f32 - 1.0), (cy + dy * k).round().clamp(0.0, h as f32 - 1.0));
            let v = scene.linear[(sy as usize * w + sx as usize) * 3 + c];
            let t = focal * focal / (focal * focal + dx * dx + dy * dy);
            let signal = (v * gain * t * t / look.wb_error[c]).max(0.0);
            let noise_sd = (look.iso_noise * signal / gain.max(0.2) + (look.iso_noise * 0.3).powi(2)).sqrt();
            let n = (hash(x as i32, y as i32, s) + hash(x as i32, y as i32, s ^ 0x5555) - 1.0) * 2.449;
            raw[y * w + x] = (signal + noise_sd * n).min(1.0);
        }
    }
    // Bilinear demosaicing.
    let at = |x: i64, y: i64| raw[y.clamp(0, h as i64 - 1) as usize * w + x.clamp(0, w as i64 - 1) as usize];
    let mut rgb = vec![0f32; w * h * 3];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let c = channel(x as usize, y as usize);
            let cross = (at(x - 1, y) + at(x + 1, y) + at(x, y - 1) + at(x, y + 1)) / 4.0;
            let diag = (at(x - 1, y - 1) + at(x + 1, y - 1) + at(x - 1, y + 1) + at(x + 1, y + 1)) / 4.0;
            let horiz = (at(x - 1, y) + at(x + 1, y)) / 2.0;
            let vert = (at(x, y - 1) + at(x, y + 1)) / 2.0;
            let here = at(x, y);
            let (r, g, b) = match c {
                0 => (here, cross, diag),
                2 => (diag, cross, here),
                _ if y % 2 == 0 => (horiz, here, vert),
                _ => (vert, here, horiz),
            };
            let i = (y as usize * w + x as usize) * 3;
            // White balance (with its error undone imperfectly) and saturation.
            let (r, g, b) = (r * look.wb_error[0], g, b * look.wb_error[2]);
            let l = 0.2126 * r + 0.7152 * g + 0.0722 * b;
            rgb[i] = l + (r - l) * look.saturation;
            rgb[i + 1] = l + (g - l) * look.saturation;
            rgb[i + 2] = l + (b - l) * look.saturation;
        }
    }
    // sRGB, then an unsharp mask on the encoded image (as camera firmware does).
    let enc: Vec<f32> = rgb.iter().map(|&v| encode(v)).collect();
    let mut out = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let e = |xx: usize, yy: usize| enc[(yy * w + xx) * 3 + c];
                let (xm, xp, ym, yp) =
                    (x.saturating_sub(1), (x + 1).min(w - 1), y.saturating_sub(1), (y + 1).min(h - 1));
                let blur = (e(xm, y) + e(xp, y) + e(x, ym) + e(x, yp) + 4.0 * e(x, y)) / 8.0;
                let v = e(x, y) + look.sharpen * (e(x, y) - blur);
                out[(y * w + x) * 3 + c] = (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chamfer_distance_is_within_9_percent_of_euclid() {
        let (w, h) = (41, 37);
        let mut set = vec![false; w * h];
        set[18 * w + 20] = true;
        let d = chamfer(&set, w, h);
        for y in 0..h {
            for x in 0..w {
                let e = ((x as f32 - 20.0).powi(2) + (y as f32 - 18.0).powi(2)).sqrt();
                assert!((d[y * w + x] - e).abs() <= 0.09 * e + 1e-4, "({x}, {y}): {} against {e}", d[y * w + x]);
            }
        }
    }

    #[test]
    fn srgb_round_trips() {
        for v in 0..=255u8 {
            assert_eq!((encode(linear(v)) * 255.0).round() as u8, v);
        }
    }
}
