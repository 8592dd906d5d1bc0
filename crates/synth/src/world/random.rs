//! The randomised world: today's scenes under appearances drawn from ranges a recipe
//! sets (`recipes/world-random.toml` documents each), wide enough that the default look
//! is one corner of it.
//!
//! Shading happens in linear display units (a white plane under the key light about
//! 255): albedo times the irradiance of a coloured ambient and one to three coloured
//! area lights, each with its own soft shadow (so shadows shift hue), Lambert and
//! Blinn-Phong sheen on the tread's normals, translucent flash. The camera then applies
//! exposure (the lighting tag), white balance, flare, vignetting, defocus or motion
//! blur, a tone curve, signal-dependent noise, 8-bit quantisation and JPEG.

// Pixel loops index the three channels of interleaved buffers side by side.
#![allow(clippy::needless_range_loop)]

use super::{Range, check_share};
use crate::noise::{self, Lattice};
use crate::render::ClampPart;
use crate::scene::SceneGeometry;
use formats::truth::Lighting;
use geom::raster;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The ranges of the randomised world (`recipes/world-random.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomWorld {
    /// The sole's material.
    pub sole: SoleRanges,
    /// The working plane.
    pub plane: PlaneRanges,
    /// The lights.
    pub light: LightRanges,
    /// The camera.
    pub camera: CameraRanges,
}

/// The sole's material.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SoleRanges {
    /// Albedo's value (HSV's V, 0 black to 1 white).
    pub lightness: Range,
    /// Saturation (0 grey to 1 pure hue).
    pub saturation: Range,
    /// Share of soles with a second colour over the heel or the toe.
    pub two_tone: f32,
    /// Tread relief, a share of the albedo.
    pub tread_depth: Range,
    /// Tread period, mm.
    pub tread_period_mm: Range,
    /// Rubber grain, a share of the albedo.
    pub grain: Range,
    /// Specular strength (Blinn-Phong).
    pub sheen: Range,
    /// Specular exponent.
    pub shininess: Range,
    /// The flash's albedo over the sole's.
    pub flash_shade: Range,
    /// How much of the plane shows through the flash.
    pub flash_translucency: Range,
    /// Height of the sole's top over the plane, mm (how far its shadows fall).
    pub height_mm: Range,
}

/// The working plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneRanges {
    /// Albedo's value.
    pub lightness: Range,
    /// Saturation.
    pub saturation: Range,
    /// Texture contrast, a share of the albedo.
    pub texture: Range,
    /// Least colour distance between sole and plane (RGB albedo, 0-1 a channel,
    /// Euclidean): a person still sees the sole.
    pub min_contrast: f32,
    /// Share of planes with things lying about.
    pub clutter: f32,
}

/// The lights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightRanges {
    /// How many area lights.
    pub count: [u32; 2],
    /// Height over the plane, in image widths.
    pub height: Range,
    /// Area light size over its height: the penumbra is this times the sole's height.
    pub size: Range,
    /// Ambient share of the light on the plane.
    pub ambient: Range,
    /// Hue shift of each light and of the ambient (0 white; 1 a strong tint).
    pub tint: Range,
    /// Share of photos with lens flare (a glow and a veil).
    pub flare: f32,
}

/// The camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraRanges {
    /// Exposure gain in standard light.
    pub exposure: Range,
    /// Extra gain of the brighter tag (clipped highlights, lifted blacks).
    pub brighter: Range,
    /// Gain of the darker tag.
    pub darker: Range,
    /// White-balance error per channel (red and blue against green).
    pub white_balance: Range,
    /// Corner darkening by vignetting.
    pub vignetting: Range,
    /// Tone-curve exponent.
    pub gamma: Range,
    /// Defocus blur, Gaussian sigma in pixels.
    pub defocus_px: Range,
    /// Share of photos with motion blur.
    pub motion_blur: f32,
    /// Motion blur length, pixels.
    pub motion_px: Range,
    /// Read noise, sigma in levels.
    pub read_noise: Range,
    /// Shot noise: variance per level of signal.
    pub shot_noise: Range,
    /// Share of photos saved through JPEG.
    pub jpeg: f32,
    /// JPEG quality (libjpeg's 1-100 scale of the standard tables).
    pub jpeg_quality: Range,
}

impl RandomWorld {
    /// Checks every range.
    pub fn check(&self) -> Result<(), String> {
        let s = &self.sole;
        s.lightness.check("sole.lightness", 0.0, 1.0)?;
        s.saturation.check("sole.saturation", 0.0, 1.0)?;
        check_share("sole.two_tone", s.two_tone)?;
        s.tread_depth.check("sole.tread_depth", 0.0, 1.0)?;
        s.tread_period_mm.check("sole.tread_period_mm", 0.5, 100.0)?;
        s.grain.check("sole.grain", 0.0, 1.0)?;
        s.sheen.check("sole.sheen", 0.0, 2.0)?;
        s.shininess.check("sole.shininess", 1.0, 1000.0)?;
        s.flash_shade.check("sole.flash_shade", 0.0, 4.0)?;
        s.flash_translucency.check("sole.flash_translucency", 0.0, 1.0)?;
        s.height_mm.check("sole.height_mm", 0.0, 200.0)?;
        let p = &self.plane;
        p.lightness.check("plane.lightness", 0.0, 1.0)?;
        p.saturation.check("plane.saturation", 0.0, 1.0)?;
        p.texture.check("plane.texture", 0.0, 1.0)?;
        if !(0.0..=1.0).contains(&p.min_contrast) {
            return Err(format!("plane.min_contrast = {}: want a distance within [0, 1]", p.min_contrast));
        }
        check_share("plane.clutter", p.clutter)?;
        let l = &self.light;
        if !(1..=3).contains(&l.count[0]) || !(l.count[0]..=3).contains(&l.count[1]) {
            return Err(format!("light.count = {:?}: want min <= max within [1, 3]", l.count));
        }
        l.height.check("light.height", 0.1, 100.0)?;
        l.size.check("light.size", 0.0, 10.0)?;
        l.ambient.check("light.ambient", 0.0, 0.95)?;
        l.tint.check("light.tint", 0.0, 1.0)?;
        check_share("light.flare", l.flare)?;
        let c = &self.camera;
        c.exposure.check("camera.exposure", 0.05, 10.0)?;
        c.brighter.check("camera.brighter", 1.0, 10.0)?;
        c.darker.check("camera.darker", 0.05, 1.0)?;
        c.white_balance.check("camera.white_balance", 0.0, 1.0)?;
        c.vignetting.check("camera.vignetting", 0.0, 1.0)?;
        c.gamma.check("camera.gamma", 0.2, 5.0)?;
        c.defocus_px.check("camera.defocus_px", 0.0, 20.0)?;
        check_share("camera.motion_blur", c.motion_blur)?;
        c.motion_px.check("camera.motion_px", 0.0, 50.0)?;
        c.read_noise.check("camera.read_noise", 0.0, 64.0)?;
        c.shot_noise.check("camera.shot_noise", 0.0, 16.0)?;
        check_share("camera.jpeg", c.jpeg)?;
        c.jpeg_quality.check("camera.jpeg_quality", 1.0, 100.0)
    }
}

/// The plane's texture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Plane {
    Wood,
    Brushed,
    Weave,
    Stone,
    Tiles,
    CuttingMat,
    Painted,
}

/// The tread's relief.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Tread {
    Grooves,
    Studs,
    Zigzag,
    Hexes,
    Smooth,
}

#[derive(Debug, Clone)]
struct Light {
    pos: [f32; 3],
    colour: [f32; 3],
    shadow_offset: [f32; 2],
    penumbra_px: f32,
}

/// One scene's appearance in the randomised world.
#[derive(Debug, Clone)]
pub struct RandomLook {
    plane: Plane,
    plane_colour: [f32; 3],
    line_colour: [f32; 3],
    texture: f32,
    texture_angle: f32,
    texture_period: f32,
    tex_seed: u64,
    clutter: Vec<crate::render::Clutter>,
    sole_colour: [f32; 3],
    second_colour: Option<([f32; 3], f32, bool)>,
    tread: Tread,
    tread_depth: f32,
    tread_period_mm: f32,
    tread_angle: f32,
    grain: f32,
    sheen: f32,
    shininess: f32,
    flash_colour: [f32; 3],
    flash_alpha: f32,
    clamp_colour: [f32; 3],
    ambient: [f32; 3],
    lights: Vec<Light>,
    camera: CameraLook,
}

/// The camera's draws for one scene (shared by its lighting tags).
#[derive(Debug, Clone)]
struct CameraLook {
    gain: [f32; 3],
    white_balance: [f32; 3],
    flare: Option<([f32; 2], f32, f32)>,
    vignetting: f32,
    vignette_centre: [f32; 2],
    gamma: f32,
    defocus: f32,
    motion: Option<(f32, f32)>,
    read_noise: f32,
    shot_noise: f32,
    jpeg_quality: Option<f32>,
}

/// An RGB albedo (0-1 a channel) from HSV.
fn hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let k = |n: f32| {
        let k = (n + h6) % 6.0;
        v - v * s * (k.min(4.0 - k).clamp(0.0, 1.0))
    };
    [k(5.0), k(3.0), k(1.0)]
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}

/// A colour of light: white tinted toward a random hue by up to `tint`.
fn light_colour(rng: &mut ChaCha8Rng, tint: f32) -> [f32; 3] {
    let c = hsv(rng.random(), tint, 1.0);
    let mean = (c[0] + c[1] + c[2]) / 3.0;
    c.map(|v| v / mean)
}

impl RandomLook {
    /// Draws an appearance for `geom` from the world's ranges.
    pub fn sample(rng: &mut ChaCha8Rng, world: &RandomWorld, geom: &SceneGeometry, width: u32, height: u32) -> Self {
        let (s, p, l, c) = (&world.sole, &world.plane, &world.light, &world.camera);
        let colour = |rng: &mut ChaCha8Rng, v: Range, sat: Range| {
            // Half the draws nearly grey: soles and benches are often neutral.
            let sat = if rng.random_bool(0.5) { sat.draw(rng) * 0.15 } else { sat.draw(rng) };
            hsv(rng.random(), sat, v.draw(rng))
        };
        let sole_colour = colour(rng, s.lightness, s.saturation);
        let mut plane_colour = colour(rng, p.lightness, p.saturation);
        for _ in 0..32 {
            if distance(sole_colour, plane_colour) >= p.min_contrast {
                break;
            }
            plane_colour = colour(rng, p.lightness, p.saturation);
        }
        if distance(sole_colour, plane_colour) < p.min_contrast {
            // Push the plane's value away from the sole's.
            let dark = sole_colour.iter().sum::<f32>() > 1.5;
            plane_colour = if dark { [0.12, 0.12, 0.12] } else { [0.88, 0.88, 0.88] };
        }
        let plane =
            [Plane::Wood, Plane::Brushed, Plane::Weave, Plane::Stone, Plane::Tiles, Plane::CuttingMat, Plane::Painted]
                [rng.random_range(0..7)];
        let line_colour = colour(rng, Range(0.05, 0.95), p.saturation);
        let clutter = if rng.random_bool(f64::from(p.clutter)) {
            crate::render::sample_clutter(rng, geom, width, height)
        } else {
            Vec::new()
        };
        // A second compound, as visible on the plane as the first (else none).
        let second_colour = rng
            .random_bool(f64::from(s.two_tone))
            .then(|| (colour(rng, s.lightness, s.saturation), rng.random_range(0.3..0.7), rng.random_bool(0.5)))
            .filter(|(c2, _, _)| distance(*c2, plane_colour) >= p.min_contrast);
        let tread = [Tread::Grooves, Tread::Studs, Tread::Zigzag, Tread::Hexes, Tread::Smooth][rng.random_range(0..5)];
        let shade = s.flash_shade.draw(rng);
        let flash_colour = sole_colour.map(|v| (v * shade).clamp(0.01, 1.0));
        let clamp_grey = rng.random_range(0.45..0.9);

        let (w, h) = (width as f32, height as f32);
        let n_lights = rng.random_range(l.count[0]..=l.count[1]) as usize;
        let ambient_share = l.ambient.draw(rng);
        let tint = l.tint.draw(rng);
        let ambient = light_colour(rng, tint).map(|v| v * ambient_share);
        let sole_height_px = s.height_mm.draw(rng) * geom.px_per_mm as f32;
        let c0 = geom.center_px;
        let mut weights: Vec<f32> = (0..n_lights).map(|_| rng.random_range(0.3..1.0)).collect();
        let total: f32 = weights.iter().sum();
        weights.iter_mut().for_each(|v| *v *= (1.0 - ambient_share) / total);
        let lights = weights
            .iter()
            .map(|&wt| {
                let pos =
                    [rng.random_range(-0.4 * w..1.4 * w), rng.random_range(-0.4 * h..1.4 * h), l.height.draw(rng) * w];
                let (dx, dy) = (c0.x as f32 - pos[0], c0.y as f32 - pos[1]);
                let k = sole_height_px / pos[2];
                let tint = l.tint.draw(rng);
                Light {
                    pos,
                    colour: light_colour(rng, tint).map(|v| v * wt),
                    shadow_offset: [dx * k, dy * k],
                    penumbra_px: l.size.draw(rng) * sole_height_px,
                }
            })
            .collect();
        let wb = c.white_balance.draw(rng);
        let camera = CameraLook {
            gain: [c.exposure.draw(rng), c.brighter.draw(rng), c.darker.draw(rng)],
            white_balance: [1.0 + wb * rng.random_range(-1.0..1.0), 1.0, 1.0 + wb * rng.random_range(-1.0..1.0)],
            flare: rng.random_bool(f64::from(l.flare)).then(|| {
                (
                    [rng.random_range(-0.2 * w..1.2 * w), rng.random_range(-0.2 * h..1.2 * h)],
                    rng.random_range(0.1..0.5) * w,
                    rng.random_range(10.0..60.0),
                )
            }),
            vignetting: c.vignetting.draw(rng),
            vignette_centre: [w * rng.random_range(0.4..0.6), h * rng.random_range(0.4..0.6)],
            gamma: c.gamma.draw(rng),
            defocus: c.defocus_px.draw(rng),
            motion: rng
                .random_bool(f64::from(c.motion_blur))
                .then(|| (c.motion_px.draw(rng), rng.random_range(0.0..std::f32::consts::PI))),
            read_noise: c.read_noise.draw(rng),
            shot_noise: c.shot_noise.draw(rng),
            jpeg_quality: rng.random_bool(f64::from(c.jpeg)).then(|| c.jpeg_quality.draw(rng)),
        };
        Self {
            plane,
            plane_colour,
            line_colour,
            texture: p.texture.draw(rng),
            texture_angle: rng.random_range(0.0..std::f32::consts::PI),
            texture_period: rng.random_range(8.0..40.0),
            tex_seed: rng.random(),
            clutter,
            sole_colour,
            second_colour,
            tread,
            tread_depth: s.tread_depth.draw(rng),
            tread_period_mm: s.tread_period_mm.draw(rng),
            tread_angle: rng.random_range(-0.5..0.5),
            grain: s.grain.draw(rng),
            sheen: s.sheen.draw(rng),
            shininess: s.shininess.draw(rng),
            flash_colour,
            flash_alpha: s.flash_translucency.draw(rng),
            clamp_colour: [clamp_grey, clamp_grey * rng.random_range(0.95..1.05), clamp_grey],
            ambient,
            lights,
            camera,
        }
    }
}

/// The plane's texture value at `(x, y)` (`(ca, sa)` the texture angle's cosine and
/// sine) and the share of the line colour there: about 0 mean, within +-1.
fn plane_texture(look: &RandomLook, lat: &Lattice, (ca, sa): (f32, f32), x: f32, y: f32) -> (f32, f32) {
    let (a, b) = (ca * x + sa * y, -sa * x + ca * y);
    let p = look.texture_period;
    let tau = std::f32::consts::TAU;
    // (texture, share of the line colour)
    match look.plane {
        Plane::Wood => {
            let warp = 5.0 * lat.fbm2(a / 90.0, b / 30.0);
            (0.6 * (tau * b / p + warp).sin() + 0.8 * (lat.sample(a / 40.0, b / 1.5) - 0.5), 0.0)
        }
        Plane::Brushed => {
            (1.2 * (lat.sample(a / 80.0, b / 0.8) - 0.5) + 0.6 * (lat.fbm2(x / 60.0, y / 60.0) - 0.5), 0.0)
        }
        Plane::Weave => {
            let q = p / 4.0;
            ((tau * a / q).sin() * (tau * b / q).sin() + 0.5 * (lat.fbm2(x / 50.0, y / 50.0) - 0.5), 0.0)
        }
        Plane::Stone => {
            let n = lat.fbm2(x / 25.0, y / 25.0) + 0.5 * lat.sample(x / 3.0, y / 3.0);
            (2.0 * (n - 0.75), 0.0)
        }
        Plane::Tiles => {
            let (u, v) = ((a / (4.0 * p)).rem_euclid(1.0), (b / (4.0 * p)).rem_euclid(1.0));
            let edge = u.min(1.0 - u).min(v.min(1.0 - v)) * 4.0 * p;
            (0.5 * (lat.fbm2(x / 40.0, y / 40.0) - 0.5), (1.5 - edge).clamp(0.0, 1.0))
        }
        Plane::CuttingMat => {
            let (u, v) = ((a / (2.0 * p)).rem_euclid(1.0), (b / (2.0 * p)).rem_euclid(1.0));
            let edge = u.min(1.0 - u).min(v.min(1.0 - v)) * 2.0 * p;
            (0.3 * (lat.sample(x / 20.0, y / 20.0) - 0.5), 0.7 * (1.0 - edge).clamp(0.0, 1.0))
        }
        Plane::Painted => (0.8 * (lat.fbm2(x / 120.0, y / 120.0) - 0.5), 0.0),
    }
}

/// The tread's height at a point of the sole frame (mm), 0-1.
fn tread_height(look: &RandomLook, a: f32, b: f32) -> f32 {
    let p = look.tread_period_mm;
    let tau = std::f32::consts::TAU;
    match look.tread {
        Tread::Grooves => 1.0 - (tau * a / p).cos().max(0.0).powi(8),
        Tread::Studs => ((tau * a / p).sin() * (tau * b / p).sin()).max(0.0),
        Tread::Zigzag => {
            let zig = ((b / p).fract() - 0.5).abs() * 2.0 * p;
            1.0 - (tau * (a + zig) / p).cos().max(0.0).powi(6)
        }
        Tread::Hexes => {
            let (u, v) = (a / p, (b / p) * 1.1547);
            let (fu, fv) = ((u + 0.5 * v.floor()).rem_euclid(1.0), v.rem_euclid(1.0));
            let d = (fu - 0.5).abs().max((fv - 0.5).abs());
            ((0.45 - d) * 20.0).clamp(0.0, 1.0)
        }
        Tread::Smooth => 0.5,
    }
}

/// A light's soft shadow over the window `[x0, x1) x [y0, y1)` of the image.
struct ShadowWindow {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    shadow: Vec<f32>,
}

impl ShadowWindow {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        if x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1 {
            self.shadow[(y - self.y0) * (self.x1 - self.x0) + x - self.x0]
        } else {
            0.0
        }
    }
}

/// The randomised scene before the camera: interleaved RGB `f32`, display units.
pub struct Radiance {
    width: u32,
    height: u32,
    data: Vec<f32>,
}

/// Blurs a single-channel `w x h` buffer with two box passes approximating a Gaussian
/// of `sigma` (edges clamped).
pub(crate) fn gauss_blur(buf: &mut [f32], w: usize, h: usize, sigma: f32) {
    // Two boxes of radius r have variance 2 r (r + 1) / 3.
    let r = ((1.5 * sigma * sigma + 0.25).sqrt() - 0.5).round().max(0.0) as usize;
    crate::render::box_blur_once(buf, w, h, r);
    crate::render::box_blur_once(buf, w, h, r);
}

/// Shades the scene under its lights.
pub fn radiance(geom: &SceneGeometry, look: &RandomLook, width: u32, height: u32) -> Radiance {
    let (w, h) = (width as usize, height as usize);
    let lat = Lattice::new(look.tex_seed);
    let mut albedo = vec![0f32; w * h * 3];
    let rot = (look.texture_angle.cos(), look.texture_angle.sin());
    for y in 0..h {
        for x in 0..w {
            let (t, line) = plane_texture(look, &lat, rot, x as f32, y as f32);
            let m = (1.0 + look.texture * t).max(0.0);
            let i = (y * w + x) * 3;
            for c in 0..3 {
                albedo[i + c] = (look.plane_colour[c] * m * (1.0 - line) + look.line_colour[c] * line).min(1.0);
            }
        }
    }
    for thing in &look.clutter {
        let cov = raster::coverage(&thing.poly, width, height, 4);
        for (i, &a) in cov.iter().enumerate().filter(|(_, a)| **a > 0.0) {
            let a = a.min(1.0);
            for c in 0..3 {
                albedo[i * 3 + c] = albedo[i * 3 + c] * (1.0 - a) + thing.colour[c] / 255.0 * a;
            }
        }
    }

    // The plane's irradiance: the ambient and each light through its soft shadow.
    let full = raster::coverage(&geom.full_px, width, height, 4);
    let mut occluder: Vec<f32> = full.iter().map(|v| v.min(1.0)).collect();
    for k in &geom.clamps {
        geom::mask::for_disc(width, height, k.center_px, k.r_px, |x, y| occluder[y as usize * w + x as usize] = 1.0);
    }
    // Only a window around the sole and clamps can be in shadow.
    let b = geom::polygon::bounds(&geom.full_px).unwrap_or([0.0; 4]);
    let reach = geom.clamps.iter().map(|k| k.r_px).fold(0.0, f64::max) + 2.0;
    let shadows: Vec<ShadowWindow> = look
        .lights
        .iter()
        .map(|light| {
            let [ox, oy] = light.shadow_offset.map(|v| v.round() as i64);
            let pad = 3.5 * f64::from(light.penumbra_px) + reach + 4.0;
            let x0 = (b[0] + (ox.min(0) as f64) - pad).max(0.0) as usize;
            let y0 = (b[1] + (oy.min(0) as f64) - pad).max(0.0) as usize;
            let x1 = ((b[2] + ox.max(0) as f64 + pad).ceil().max(0.0) as usize).min(w);
            let y1 = ((b[3] + oy.max(0) as f64 + pad).ceil().max(0.0) as usize).min(h);
            let (ww, wh) = (x1.saturating_sub(x0), y1.saturating_sub(y0));
            let mut shadow = vec![0f32; ww * wh];
            for y in 0..wh {
                let sy = (y + y0) as i64 - oy;
                if sy < 0 || sy >= h as i64 {
                    continue;
                }
                for x in 0..ww {
                    let sx = (x + x0) as i64 - ox;
                    if sx >= 0 && sx < w as i64 {
                        shadow[y * ww + x] = occluder[sy as usize * w + sx as usize];
                    }
                }
            }
            gauss_blur(&mut shadow, ww, wh, light.penumbra_px);
            ShadowWindow { x0, y0, x1, y1, shadow }
        })
        .collect();
    // Albedo times irradiance: the ambient, then each light through its shadow.
    let mut data = albedo;
    for y in 0..h {
        for x in 0..w {
            let mut e = look.ambient;
            for (light, win) in look.lights.iter().zip(&shadows) {
                let [lx, ly, lz] = light.pos;
                let h2 = lz * lz;
                let (dx, dy) = (x as f32 - lx, y as f32 - ly);
                let t = h2 / (h2 + dx * dx + dy * dy);
                let s = win.at(x, y);
                let f = t * t.sqrt() * (1.0 - s);
                for c in 0..3 {
                    e[c] += light.colour[c] * f;
                }
            }
            let i = (y * w + x) * 3;
            for c in 0..3 {
                data[i + c] = data[i + c] * e[c] * 255.0;
            }
        }
    }

    // The sole's top: tread normals under every light, sheen, translucent flash.
    let nominal = raster::coverage(&geom.nominal_px, width, height, 4);
    let to_sole = geom.px_to_sole_mm();
    let (ta, tb) = (look.tread_angle.cos(), look.tread_angle.sin());
    let split_at = look.second_colour.map(|(_, f, heel)| {
        let xs: Vec<f64> = geom.nominal_px.iter().map(|p| to_sole(p.x, p.y).0).collect();
        let (lo, hi) = xs.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        (lo + f64::from(f) * (hi - lo), heel)
    });
    let relief = look.tread_depth * 0.8;
    // The flash's light: flat, under the ambient and every light.
    let flat: [f32; 3] =
        std::array::from_fn(|c| look.ambient[c] + look.lights.iter().map(|l| l.colour[c] * 0.9).sum::<f32>());
    crate::render::for_sole_pixels(geom, (&full, &nominal), (w, h), |i, (cf, cn), (sx, sy)| {
        let (x, y) = (i % w, i / w);
        let (fx, fy) = (sx as f32, sy as f32);
        let (a, b) = (ta * fx - tb * fy, tb * fx + ta * fy);
        let e = 0.15;
        let h0 = tread_height(look, a, b);
        let (ha, hb) = (tread_height(look, a + e, b), tread_height(look, a, b + e));
        // Normal from the relief's slope (height in tread periods' tenths).
        let k = relief * look.tread_period_mm * 0.6;
        let (gx, gy) = ((ha - h0) / e * k, (hb - h0) / e * k);
        let nl = (gx * gx + gy * gy + 1.0).sqrt();
        let n = [-gx / nl, -gy / nl, 1.0 / nl];
        let grain = 1.0 + look.grain * 2.0 * (lat.sample(fx / 2.5 + 100.0, fy / 2.5 + 100.0) - 0.5);
        let base = match (look.second_colour, split_at) {
            (Some((c2, _, _)), Some((at, heel))) if (sx < at) == heel => c2,
            _ => look.sole_colour,
        };
        let albedo_sole = base.map(|v| v * (1.0 - look.tread_depth * 0.5 * (1.0 - h0)) * grain);
        let mut diffuse = look.ambient;
        let mut spec = [0f32; 3];
        for light in &look.lights {
            let [lx, ly, lz] = light.pos;
            let (dx, dy) = (lx - x as f32, ly - y as f32);
            let d = (dx * dx + dy * dy + lz * lz).sqrt();
            let l = [dx / d, dy / d, lz / d];
            let t = (lz / d) * (lz / d);
            let ndl = (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]).max(0.0);
            let hv = [l[0], l[1], l[2] + 1.0];
            let hn = (hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2]).sqrt();
            let ndh = ((n[0] * hv[0] + n[1] * hv[1] + n[2] * hv[2]) / hn).max(0.0);
            let s = look.sheen * ndh.powf(look.shininess) * t;
            for c in 0..3 {
                diffuse[c] += light.colour[c] * ndl * t;
                spec[c] += light.colour[c] * s;
            }
        }
        let px = &mut data[i * 3..i * 3 + 3];
        for c in 0..3 {
            let top = (albedo_sole[c] * diffuse[c] + spec[c]) * 255.0;
            let flash = look.flash_colour[c] * flat[c] * 255.0;
            let flash = flash * (1.0 - look.flash_alpha) + px[c] * look.flash_alpha;
            px[c] = px[c] * (1.0 - cf) + top * cn + flash * (cf - cn);
        }
    });

    // Clamps: a metal ring with a darker screw head and its slot, a highlight.
    let lit: [f32; 3] = std::array::from_fn(|c| look.ambient[c] + look.lights.iter().map(|l| l.colour[c]).sum::<f32>());
    for k in &geom.clamps {
        crate::render::for_clamp_pixels(k, w, h, |i, px| {
            let v = match px.part {
                ClampPart::Slot => 0.2,
                ClampPart::Head => 0.55,
                ClampPart::HeadRim | ClampPart::Ring => {
                    0.85 + 0.15 * (-(px.dx + px.dy) / (px.d.max(1.0) * std::f32::consts::SQRT_2))
                }
            };
            let out = &mut data[i * 3..i * 3 + 3];
            for c in 0..3 {
                out[c] = out[c] * (1.0 - px.cov) + look.clamp_colour[c] * v * lit[c] * 255.0 * px.cov;
            }
        });
    }
    Radiance { width, height, data }
}

/// Photographs the radiance under one lighting tag: exposure, white balance, flare,
/// vignetting, blur, tone curve, noise, 8-bit quantisation and JPEG.
pub fn expose(rad: &Radiance, look: &RandomLook, lighting: Lighting, noise_seed: u64) -> Vec<u8> {
    let (w, h) = (rad.width as usize, rad.height as usize);
    let cam = &look.camera;
    let gain = match lighting {
        Lighting::Standard => cam.gain[0],
        Lighting::Brighter => cam.gain[0] * cam.gain[1],
        Lighting::Darker => cam.gain[0] * cam.gain[2],
    };
    let veil = if lighting == Lighting::Brighter { 12.0 } else { 0.0 };
    let [vx, vy] = cam.vignette_centre;
    let r2max = (w * w + h * h) as f32 / 4.0;
    let mut planes: Vec<Vec<f32>> = vec![vec![0f32; w * h]; 3];
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = (x as f32 - vx, y as f32 - vy);
            let vig = 1.0 - cam.vignetting * ((dx * dx + dy * dy) / r2max).min(1.5);
            let glow = cam.flare.map_or(0.0, |([fx, fy], radius, amp)| {
                let d2 = (x as f32 - fx).powi(2) + (y as f32 - fy).powi(2);
                amp * (-d2 / (2.0 * radius * radius)).exp() + amp * 0.15
            });
            let i = y * w + x;
            for c in 0..3 {
                planes[c][i] = (rad.data[i * 3 + c] * gain * cam.white_balance[c] + glow + veil) * vig;
            }
        }
    }
    for p in &mut planes {
        gauss_blur(p, w, h, cam.defocus);
        if let Some((len, angle)) = cam.motion {
            motion_blur(p, w, h, len, angle);
        }
    }
    // The tone curve with a soft shoulder (highlights roll off into 255 instead of a
    // hard clip), tabulated over 0-512 levels at quarter-level steps.
    let inv_gamma = 1.0 / cam.gamma;
    let tone: Vec<[f32; 2]> = (0..=TONE_STEPS)
        .map(|k| {
            let v = 255.0 * (k as f32 / TONE_SCALE / 255.0).powf(inv_gamma);
            let v = if v > 180.0 { 180.0 + 75.0 * (1.0 - (-(v - 180.0) / 75.0).exp()) } else { v };
            // The noise's sigma at that signal: read noise and shot noise.
            [v, (cam.read_noise * cam.read_noise + cam.shot_noise * v).sqrt()]
        })
        .collect();
    let mut out = vec![0u8; w * h * 3];
    for i in 0..w * h {
        let hash = [noise::mix64(noise_seed ^ i as u64), noise::mix64(!noise_seed ^ i as u64)];
        for c in 0..3 {
            let t = (planes[c][i].max(0.0) * TONE_SCALE).min(TONE_STEPS as f32 - 1.0);
            let k = t as usize;
            let f = t - k as f32;
            let [v0, s0] = tone[k];
            let [v1, s1] = tone[k + 1];
            let v = v0 + (v1 - v0) * f + (s0 + (s1 - s0) * f) * noise::triangular(hash[c / 2] >> (32 * (c % 2)));
            out[i * 3 + c] = (v.clamp(0.0, 255.0) + 0.5) as u8;
        }
    }
    if let Some(q) = cam.jpeg_quality {
        crate::world::jpeg::roundtrip(&mut out, w, h, q);
    }
    out
}

/// Steps of the tone curve's table a level.
const TONE_SCALE: f32 = 4.0;
/// The table's entries: 0-512 levels.
const TONE_STEPS: usize = 2048;

/// Averages along a line of `len` pixels at `angle` (nearest samples).
fn motion_blur(buf: &mut [f32], w: usize, h: usize, len: f32, angle: f32) {
    let n = len.round().max(1.0) as i64;
    if n <= 1 {
        return;
    }
    let (ca, sa) = (angle.cos(), angle.sin());
    let taps: Vec<(i64, i64)> = (0..n)
        .map(|k| {
            let t = k as f32 - (n - 1) as f32 / 2.0;
            ((t * ca).round() as i64, (t * sa).round() as i64)
        })
        .collect();
    let src = buf.to_vec();
    let norm = 1.0 / n as f32;
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let mut s = 0.0;
            for &(dx, dy) in &taps {
                let (sx, sy) = ((x + dx).clamp(0, w as i64 - 1), (y + dy).clamp(0, h as i64 - 1));
                s += src[sy as usize * w + sx as usize];
            }
            buf[y as usize * w + x as usize] = s * norm;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::World;

    fn world() -> RandomWorld {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes/world-random.toml");
        match World::from_file(&path).unwrap() {
            World::Random(w) => *w,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn colours_cover_light_and_dark_soles_on_light_and_dark_planes() {
        let w = world();
        let soles = crate::soles::canonical_soles();
        let cam = geom::Camera::default();
        let mut pairs = [0usize; 4];
        for i in 0..400 {
            let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(i);
            let g = crate::scene::sample(&mut rng, &soles, &cam);
            let look = RandomLook::sample(&mut rng, &w, &g, cam.width, cam.height);
            let v = |c: [f32; 3]| c.iter().sum::<f32>() / 3.0;
            let (s, p) = (v(look.sole_colour), v(look.plane_colour));
            assert!(distance(look.sole_colour, look.plane_colour) >= w.plane.min_contrast - 1e-6);
            pairs[usize::from(s > 0.5) * 2 + usize::from(p > s)] += 1;
        }
        // Every pairing (dark or light sole, plane lighter or darker) comes up often.
        assert!(pairs.iter().all(|&n| n >= 20), "{pairs:?}");
    }

    #[test]
    fn hsv_primaries() {
        assert_eq!(hsv(0.0, 1.0, 1.0), [1.0, 0.0, 0.0]);
        assert_eq!(hsv(1.0 / 3.0, 1.0, 1.0).map(|v| v.round()), [0.0, 1.0, 0.0]);
        assert_eq!(hsv(0.5, 0.0, 0.5), [0.5, 0.5, 0.5]);
    }
}
