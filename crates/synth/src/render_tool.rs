//! `toolchain render-tool`: BlenderProc-style renders of the hand deburring tool in BOP
//! format (Sec. V-1 and VI-B-1 of the paper), rasterised on the CPU.
//!
//! Each frame: the tool at a known pose 250-600 mm in front of a pinhole camera, drawn
//! with a z-buffer (perspective-correct depth and normals at pixel centres: pixel
//! `(x, y)` is sampled at `u = x, v = y` of the camera's K, OpenCV's convention; the
//! renderers of bop_toolkit sample at `x + 0.5`, half a pixel off along each axis), shaded by a
//! point light (ambient, Lambert diffuse, Blinn-Phong specular) with surface roughness
//! (normals perturbed per pixel) and per-part material colours; a background from a pool
//! of our own sole scenes (random flips and shifts) with hand-like skin blobs in some
//! frames; occluders in front of the tool in
//! some frames (a hand-like blob holding the handle, a dome of skin; the edge of a
//! sole), each at least 20 mm in front of the tool where it hides it, so that
//! `scene_gt_info.json`, counted from the depth as bop_toolkit's `calc_gt_info.py`
//! counts it, agrees with `mask_visib`; blur and sensor noise. Frame `k` is a pure function of `(seed, k)`.
//! Frames are split 80/10/10 into `train_pbr`, `val`, `test` in index order, 1000 a
//! scene folder; `--shard I/N` takes whole scenes (scene `s` of the run when
//! `s % N == I`), so the per-scene JSON files are written by one shard only.

use crate::SynthError;
use crate::noise::{self, mix64};
use crate::soles::{GenSoles, Shard, canonical_soles, render_scene};
use crate::tool::{Part, ToolModel, model_info, tool_model};
use formats::bop::{self, BopCamera, GtInfo, GtPose, SceneCamera, SceneCameras, SceneGt, SceneGtInfo};
use formats::image::{Channels, encode_png, encode_png16};
use formats::io::{create_dir_all, write_atomic, write_json};
use geom::{Camera, Mask};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Frames a scene folder holds.
pub const FRAMES_PER_SCENE: u64 = 1000;
/// The three parts, in frame order.
pub const PARTS: [&str; 3] = ["train_pbr", "val", "test"];

/// What to render.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderTool {
    /// Frames in all.
    pub n: u64,
    /// Seed.
    pub seed: u64,
    /// The camera (intrinsics and image size).
    pub camera: BopCamera,
}

impl RenderTool {
    /// The default camera of the toolchain (gen-soles' RealSense), at `width x height`.
    pub fn camera_for(width: u32, height: u32) -> BopCamera {
        let c = Camera::default();
        let (sx, sy) = (f64::from(width) / f64::from(c.width), f64::from(height) / f64::from(c.height));
        BopCamera { cx: c.cx * sx, cy: c.cy * sy, fx: c.fx * sx, fy: c.fy * sy, width, height, depth_scale: 1.0 }
    }

    /// Frames per part: `[train, val, test]`.
    pub fn split(&self) -> [u64; 3] {
        // The same 80/10/10 rule as gen-soles' scenes.
        crate::soles::split_counts(self.n)
    }

    /// Part, scene and image of frame `k`.
    pub fn place(&self, k: u64) -> (usize, u64, u64) {
        let [tr, va, _] = self.split();
        let (part, local) = if k < tr {
            (0, k)
        } else if k < tr + va {
            (1, k - tr)
        } else {
            (2, k - tr - va)
        };
        (part, local / FRAMES_PER_SCENE, local % FRAMES_PER_SCENE)
    }
}

/// One rendered frame with its truth.
pub struct Frame {
    /// RGB, row-major.
    pub rgb: Vec<u8>,
    /// The full silhouette.
    pub mask: Mask,
    /// Its visible part.
    pub visib: Mask,
    /// Depth of the visible surface, mm (0 on the background).
    pub depth: Vec<u16>,
    /// Depth of the tool alone, mm (infinite where it is not): what bop_toolkit's
    /// renderer draws of the model in its true pose.
    pub tool_depth: Vec<f32>,
    /// Model to camera rotation.
    pub r: Matrix3<f64>,
    /// Model to camera translation, mm.
    pub t: Vector3<f64>,
}

/// Backgrounds: sole scenes rendered once per run.
pub struct Pool {
    images: Vec<Vec<u8>>,
}

/// Renders the background pool (16 sole scenes at the frame size).
pub fn pool(cfg: &RenderTool) -> Pool {
    let cam = Camera {
        width: cfg.camera.width,
        height: cfg.camera.height,
        fx: cfg.camera.fx,
        fy: cfg.camera.fy,
        cx: cfg.camera.cx,
        cy: cfg.camera.cy,
        ..Camera::default()
    };
    let soles =
        GenSoles { n: 16, seed: mix64(cfg.seed ^ 0x544F_4F4C), camera: cam, world: crate::world::World::Default };
    let shapes = canonical_soles();
    let images =
        (0..16u64).into_par_iter().map(|i| render_scene(&soles, &shapes, i).images.swap_remove(0).rgb).collect();
    Pool { images }
}

/// A rotation taking the model's `z` axis to `dir`, then rolled by `roll` about it.
fn aim(dir: Vector3<f64>, roll: f64) -> Matrix3<f64> {
    let z = dir.normalize();
    let helper = if z.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let x0 = (helper - z * helper.dot(&z)).normalize();
    let y0 = z.cross(&x0);
    let (s, c) = roll.sin_cos();
    let x = x0 * c + y0 * s;
    let y = z.cross(&x);
    Matrix3::from_columns(&[x, y, z])
}

/// A skin colour: red dominant, green and blue in the proportions of human skin.
fn skin_tone(rng: &mut ChaCha8Rng) -> [f32; 3] {
    let r = rng.random_range(150.0..235.0f32);
    [r, r * rng.random_range(0.68..0.80), r * rng.random_range(0.52..0.66)]
}

/// Calls `f(pixel index, squared elliptic radius)` for the pixels of a `w x h` image
/// inside the ellipse with `centre`, semi-axes `(a, b)` and angle `ang`.
fn for_ellipse(w: usize, h: usize, centre: (f64, f64), (a, b, ang): (f64, f64, f64), mut f: impl FnMut(usize, f64)) {
    let (sa, ca) = ang.sin_cos();
    let ((x0, x1), (y0, y1)) = (span(centre.0, a, w), span(centre.1, a, h));
    for y in y0..y1 {
        for x in x0..x1 {
            let (dx, dy) = (x as f64 - centre.0, y as f64 - centre.1);
            let (e1, e2) = ((ca * dx + sa * dy) / a, (-sa * dx + ca * dy) / b);
            let d2 = e1 * e1 + e2 * e2;
            if d2 <= 1.0 {
                f(y * w + x, d2);
            }
        }
    }
}

/// The pixel range `[lo, hi)` within `centre +- radius`, clipped to `0..n`.
fn span(centre: f64, radius: f64, n: usize) -> (usize, usize) {
    ((centre - radius).floor().max(0.0) as usize, ((centre + radius).ceil() + 1.0).clamp(0.0, n as f64) as usize)
}

/// Renders frame `k`.
pub fn render_frame(cfg: &RenderTool, model: &ToolModel, pool: &Pool, k: u64) -> Frame {
    let cam = &cfg.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ 0x544F_4F4C));
    rng.set_stream(k);
    // Pose: a hand's orientations mostly, a fifth uniformly random.
    let r = if rng.random_bool(0.2) {
        let q = nalgebra::Quaternion::new(
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
        );
        *UnitQuaternion::from_quaternion(if q.norm() > 1e-6 { q } else { nalgebra::Quaternion::identity() })
            .to_rotation_matrix()
            .matrix()
    } else {
        let (e, a) = (rng.random_range(-1.05..1.05f64), rng.random_range(0.0..std::f64::consts::TAU));
        let dir = Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
        aim(dir, rng.random_range(0.0..std::f64::consts::TAU))
    };
    let z = rng.random_range(250.0..600.0);
    // Where the tool's middle lands: inside the image, or partly out of it sometimes.
    let out = if rng.random_bool(0.15) { 0.2 } else { -0.1 };
    let u = rng.random_range(-out..1.0 + out) * f64::from(cam.width);
    let v = rng.random_range(-out..1.0 + out) * f64::from(cam.height);
    let mid = Vector3::new(0.0, 0.0, 75.0);
    let t = Vector3::new((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z) - r * mid;

    // Background: a pooled sole scene, flipped and shifted.
    let bg = &pool.images[rng.random_range(0..pool.images.len())];
    let (fx, fy) = (rng.random_bool(0.5), rng.random_bool(0.5));
    let (sx, sy) = (rng.random_range(0..w), rng.random_range(0..h));
    let mut img = vec![0f32; w * h * 3];
    for y in 0..h {
        let by = (if fy { h - 1 - y } else { y } + sy) % h;
        for x in 0..w {
            let bx = (if fx { w - 1 - x } else { x } + sx) % w;
            for c in 0..3 {
                img[(y * w + x) * 3 + c] = f32::from(bg[(by * w + bx) * 3 + c]);
            }
        }
    }
    // Hand-like textures in the background of some frames: skin-coloured blobs with a
    // little shading (the paper's backgrounds show soles and hands).
    if rng.random_bool(0.25) {
        for _ in 0..rng.random_range(1..3) {
            let (bu, bv) = (rng.random_range(0.0..w as f64), rng.random_range(0.0..h as f64));
            let (ra, rb, ang) = (
                rng.random_range(40.0..120.0),
                rng.random_range(25.0..60.0),
                rng.random_range(0.0..std::f64::consts::PI),
            );
            let skin = skin_tone(&mut rng);
            for_ellipse(w, h, (bu, bv), (ra, rb, ang), |i, d2| {
                let shade = 0.7 + 0.3 * (1.0 - d2 as f32);
                for c in 0..3 {
                    img[i * 3 + c] = skin[c] * shade;
                }
            });
        }
    }
    let noise_seed = mix64(cfg.seed ^ mix64(k ^ 0x5EED));
    compose(cam, model, (r, t), img, &mut rng, Occluders { hand: 0.3, sole_edge: 0.1 }, noise_seed)
}

/// How often each occluder appears in front of the tool.
#[derive(Debug, Clone, Copy)]
pub struct Occluders {
    /// Probability of a hand-like blob on the handle.
    pub hand: f64,
    /// Probability of a sole's edge.
    pub sole_edge: f64,
}

/// Draws the tool at pose `(r, t)` (model to camera, mm) over a background (RGB `f32`,
/// display units), adds occluders, blur and noise: the frame with its masks and depth.
pub fn compose(
    cam: &BopCamera,
    model: &ToolModel,
    (r, t): (Matrix3<f64>, Vector3<f64>),
    mut img: Vec<f32>,
    rng: &mut ChaCha8Rng,
    occluders: Occluders,
    noise_seed: u64,
) -> Frame {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mid = Vector3::new(0.0, 0.0, 75.0);
    // Rasterise: depth, normal and part at every pixel centre the tool covers.
    let mut zbuf = vec![f32::INFINITY; w * h];
    let mut nbuf = vec![[0f32; 3]; w * h];
    let mut pbuf = vec![0u8; w * h];
    let verts: Vec<Vector3<f64>> = model
        .mesh
        .vertices
        .iter()
        .map(|p| r * Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])) + t)
        .collect();
    let norms: Vec<Vector3<f64>> = model
        .mesh
        .normals
        .iter()
        .map(|p| r * Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
        .collect();
    let proj: Vec<(f64, f64)> =
        verts.iter().map(|p| (cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy)).collect();
    for (f, part) in model.mesh.faces.iter().zip(&model.parts) {
        let [a, b, c] = f.map(|i| i as usize);
        if verts[a].z < 10.0 || verts[b].z < 10.0 || verts[c].z < 10.0 {
            continue;
        }
        let (iz_a, iz_b, iz_c) = (1.0 / verts[a].z, 1.0 / verts[b].z, 1.0 / verts[c].z);
        let bounds = [0, w as i64 - 1, 0, h as i64 - 1];
        raster_triangle([proj[a], proj[b], proj[c]], bounds, |x, y, [w0, w1, w2]| {
            // Perspective-correct: 1/z is linear in screen space.
            let iz = w0 * iz_a + w1 * iz_b + w2 * iz_c;
            let depth = 1.0 / iz;
            let i = y as usize * w + x as usize;
            if (depth as f32) < zbuf[i] {
                zbuf[i] = depth as f32;
                let nrm = (norms[a] * (w0 * iz_a) + norms[b] * (w1 * iz_b) + norms[c] * (w2 * iz_c)) * depth;
                nbuf[i] = [nrm.x as f32, nrm.y as f32, nrm.z as f32];
                pbuf[i] = match part {
                    Part::Handle => 1,
                    Part::Shaft => 2,
                    Part::Blade => 3,
                };
            }
        });
    }

    // Materials and light.
    let handle =
        [[180.0, 30.0, 30.0], [40.0, 40.0, 45.0], [220.0, 170.0, 30.0], [30.0, 90.0, 170.0]][rng.random_range(0..4)];
    let jitter = rng.random_range(0.85..1.15f32);
    let albedo = [handle.map(|c: f32| c * jitter), [150.0, 150.0, 155.0], [205.0, 208.0, 215.0]];
    let shininess = [12.0f32, 40.0, 80.0];
    let spec = [0.25f32, 0.6, 0.9];
    let light =
        Vector3::new(rng.random_range(-400.0..400.0), rng.random_range(-400.0..400.0), rng.random_range(-100.0..300.0))
            + t;
    let (ambient, gain) = (rng.random_range(0.25..0.45f32), rng.random_range(0.8..1.2f32));
    let roughness = rng.random_range(0.02..0.15f32);
    let rough_seed: u64 = rng.random();
    let mut mask = Mask::new(cam.width, cam.height);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if pbuf[i] == 0 {
                continue;
            }
            mask.set(x as u32, y as u32, true);
            let p = Vector3::new((x as f64 - cam.cx) / cam.fx, (y as f64 - cam.cy) / cam.fy, 1.0) * f64::from(zbuf[i]);
            let [nx, ny, nz] = nbuf[i];
            let jit = |s: u64| noise::triangular(mix64(rough_seed ^ (i as u64 * 3 + s))) * roughness;
            let mut nv = Vector3::new(nx + jit(0), ny + jit(1), nz + jit(2)).normalize();
            let view = (-p).normalize().cast::<f32>();
            if nv.dot(&view) < 0.0 {
                nv = -nv;
            }
            let l = (light - p).normalize().cast::<f32>();
            let hv = (l + view).normalize();
            let m = (pbuf[i] - 1) as usize;
            let diffuse = nv.dot(&l).max(0.0);
            let specular = spec[m] * nv.dot(&hv).max(0.0).powf(shininess[m]) * 255.0;
            for c in 0..3 {
                img[i * 3 + c] = gain * (albedo[m][c] * (ambient + (1.0 - ambient) * diffuse) + specular);
            }
        }
    }
    // A hand-like blob holding the handle, in front of it, in some frames.
    let mut visib = mask.clone();
    let mut depth: Vec<u16> =
        zbuf.iter().map(|&d| if d.is_finite() { d.round().clamp(0.0, 65535.0) as u16 } else { 0 }).collect();
    if rng.random_bool(occluders.hand) {
        let grip = r * Vector3::new(0.0, 0.0, rng.random_range(25.0..75.0)) + t;
        if grip.z > 60.0 {
            let (gu, gv) = (cam.fx * grip.x / grip.z + cam.cx, cam.fy * grip.y / grip.z + cam.cy);
            let scale = 400.0 / grip.z;
            let (ra, rb, ang) = (
                rng.random_range(30.0..50.0) * scale,
                rng.random_range(18.0..30.0) * scale,
                rng.random_range(0.0..std::f64::consts::PI),
            );
            let skin = skin_tone(rng);
            let hand_depth = (grip.z - 35.0).max(20.0);
            for_ellipse(w, h, (gu, gv), (ra, rb, ang), |i, d2| {
                let shade = 0.75 + 0.25 * (1.0 - d2 as f32);
                for c in 0..3 {
                    img[i * 3 + c] = skin[c] * shade;
                }
                visib.set((i % w) as u32, (i / w) as u32, false);
                // The hand's surface: a dome, and in front of the tool wherever it hides it.
                let dome = hand_depth - HAND_BULGE_MM * (1.0 - d2).max(0.0).sqrt();
                depth[i] = occluder_depth(dome, zbuf[i]);
            });
        }
    }
    // The edge of a sole in front of the tool, in some frames: a dark rubber band whose
    // curved border crosses near the tool's middle.
    if rng.random_bool(occluders.sole_edge) {
        let mid_c = r * mid + t;
        let (mu, mv) = (cam.fx * mid_c.x / mid_c.z + cam.cx, cam.fy * mid_c.y / mid_c.z + cam.cy);
        let a = rng.random_range(0.0..std::f64::consts::TAU);
        let radius = rng.random_range(300.0..700.0);
        let reach = rng.random_range(10.0..60.0);
        // A big disc whose rim passes `reach` pixels past the middle.
        let (ox, oy) = (mu + a.cos() * (radius - reach), mv + a.sin() * (radius - reach));
        let rubber = rng.random_range(25.0..70.0f32);
        let sole_depth = (mid_c.z - rng.random_range(30.0..80.0)).max(20.0);
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - ox, y as f64 - oy);
                if dx * dx + dy * dy > radius * radius {
                    continue;
                }
                let i = y * w + x;
                for c in 0..3 {
                    img[i * 3 + c] = rubber * (0.9 + 0.1 * c as f32);
                }
                visib.set(x as u32, y as u32, false);
                depth[i] = occluder_depth(sole_depth, zbuf[i]);
            }
        }
    }
    // Lens blur (binomial 3x3) and sensor noise.
    let noise_sigma = rng.random_range(1.5..4.0f32);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        let (ym, yp) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for x in 0..w {
            let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let hash = noise::mix64(noise_seed ^ (y * w + x) as u64);
            for c in 0..3 {
                let at = |xx: usize, yy: usize| img[(yy * w + xx) * 3 + c];
                let v = (at(xm, ym)
                    + 2.0 * at(x, ym)
                    + at(xp, ym)
                    + 2.0 * (at(xm, y) + 2.0 * at(x, y) + at(xp, y))
                    + at(xm, yp)
                    + 2.0 * at(x, yp)
                    + at(xp, yp))
                    / 16.0;
                let v = v + noise_sigma * noise::triangular(hash >> (20 * c));
                rgb[(y * w + x) * 3 + c] = (v.clamp(0.0, 255.0) + 0.5) as u8;
            }
        }
    }
    Frame { rgb, mask, visib, depth, tool_depth: zbuf, r, t }
}

/// `render_tool.json`: what the folder holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderManifest {
    /// Always `toolchain render-tool`.
    pub generator: String,
    /// Format version, 3 (2 drew the hand at one depth, sometimes behind the tool, and
    /// gave boxes a pixel wider than bop_toolkit's; 1 counted `px_count_all` and
    /// `bbox_obj` only inside the image).
    pub format_version: u32,
    /// The settings.
    pub config: RenderTool,
    /// Frames per part.
    pub frames: [u64; 3],
}

/// How far the hand's palm bulges towards the camera from its rim, mm.
const HAND_BULGE_MM: f64 = 15.0;

/// The least an occluder lies in front of the tool where it hides it, mm: more than
/// bop_toolkit's visibility tolerance (15 mm), so its test from the depth agrees with
/// `mask_visib` pixel for pixel.
const OCCLUDER_GAP_MM: f64 = 20.0;

/// The depth of an occluder at `z` mm over a pixel where the tool lies at `tool` mm
/// (infinite where it does not): never behind the tool, at least 20 mm from the camera.
fn occluder_depth(z: f64, tool: f32) -> u16 {
    let z = if tool.is_finite() { z.min(f64::from(tool) - OCCLUDER_GAP_MM) } else { z };
    z.max(20.0).round().clamp(0.0, 65535.0) as u16
}

/// bop_toolkit's visibility test (`calc_gt_info.py` with `visibility.estimate_visib_mask_gt`,
/// mode bop19, `delta` mm): a pixel of the tool's own depth `tool` (mm, infinite off the
/// tool) is visible where the scene's depth `scene` (mm, 0 where missing) is not nearer
/// by more than `delta`, both as distances along the pixel's ray. The pixel count.
pub fn visible_px(cam: &BopCamera, tool: &[f32], scene: &[u16], delta: f64) -> u64 {
    let w = cam.width as usize;
    let mut n = 0;
    for (i, (&dm, &dt)) in tool.iter().zip(scene).enumerate() {
        if !dm.is_finite() || dm <= 0.0 {
            continue;
        }
        let (u, v) = ((i % w) as f64, (i / w) as f64);
        let ray = (1.0 + ((u - cam.cx) / cam.fx).powi(2) + ((v - cam.cy) / cam.fy).powi(2)).sqrt();
        let diff = (f64::from(dm) - f64::from(dt)) * ray;
        n += u64::from(dt == 0 || diff <= delta);
    }
    n
}

/// bop_toolkit's visibility tolerance, mm.
pub const VISIB_DELTA_MM: f64 = 15.0;

/// Calls `f(x, y, [w0, w1, w2])` for every pixel centre `(x, y)` within `[x0, x1, y0, y1]`
/// (inclusive) that the triangle `p` (image pixels) covers, with its barycentric weights;
/// nothing for a degenerate triangle. [`compose`] and [`full_silhouette`] share it, so
/// their coverage is the same pixel for pixel.
#[inline(always)]
fn raster_triangle(p: [(f64, f64); 3], [x0, x1, y0, y1]: [i64; 4], mut f: impl FnMut(i64, i64, [f64; 3])) {
    let [pa, pb, pc] = p;
    let area = (pb.0 - pa.0) * (pc.1 - pa.1) - (pb.1 - pa.1) * (pc.0 - pa.0);
    if area.abs() < 1e-12 {
        return;
    }
    let fx0 = (pa.0.min(pb.0).min(pc.0).ceil() as i64).max(x0);
    let fx1 = (pa.0.max(pb.0).max(pc.0).floor() as i64).min(x1);
    let fy0 = (pa.1.min(pb.1).min(pc.1).ceil() as i64).max(y0);
    let fy1 = (pa.1.max(pb.1).max(pc.1).floor() as i64).min(y1);
    for y in fy0..=fy1 {
        for x in fx0..=fx1 {
            let (px, py) = (x as f64, y as f64);
            let w0 = ((pb.0 - px) * (pc.1 - py) - (pb.1 - py) * (pc.0 - px)) / area;
            let w1 = ((pc.0 - px) * (pa.1 - py) - (pc.1 - py) * (pa.0 - px)) / area;
            let w2 = 1.0 - w0 - w1;
            if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                f(x, y, [w0, w1, w2]);
            }
        }
    }
}

/// The whole silhouette of the tool at pose `(r, t)`, also where it falls outside the
/// image, as bop_toolkit's `calc_gt_info.py` counts it (on a canvas three times the
/// image's each way, the image in its middle): its pixel count and `[x, y, w, h]` box in
/// image pixels (`[-1, -1, -1, -1]` when empty). Pixel centres are covered as in
/// [`compose`] ([`raster_triangle`]), so where the tool lies inside the image the count
/// is the mask's area.
pub fn full_silhouette(cam: &BopCamera, model: &ToolModel, (r, t): (&Matrix3<f64>, &Vector3<f64>)) -> (u64, [i64; 4]) {
    let (w, h) = (f64::from(cam.width), f64::from(cam.height));
    let proj: Vec<Option<(f64, f64)>> = model
        .mesh
        .vertices
        .iter()
        .map(|p| {
            let q = r * Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])) + t;
            (q.z >= 10.0).then(|| (cam.fx * q.x / q.z + cam.cx, cam.fy * q.y / q.z + cam.cy))
        })
        .collect();
    // The canvas, clipped to where the tool's vertices project.
    let (mut lo, mut hi) = ((2.0 * w, 2.0 * h), (-w, -h));
    for &(u, v) in proj.iter().flatten() {
        lo = (lo.0.min(u), lo.1.min(v));
        hi = (hi.0.max(u), hi.1.max(v));
    }
    let (x0, y0) = (lo.0.ceil().max(-w) as i64, lo.1.ceil().max(-h) as i64);
    let (x1, y1) = (hi.0.floor().min(2.0 * w - 1.0) as i64, hi.1.floor().min(2.0 * h - 1.0) as i64);
    if x1 < x0 || y1 < y0 {
        return (0, [-1, -1, -1, -1]);
    }
    let cw = (x1 - x0 + 1) as usize;
    let mut cover = vec![false; cw * (y1 - y0 + 1) as usize];
    for f in &model.mesh.faces {
        let [Some(pa), Some(pb), Some(pc)] = f.map(|i| proj[i as usize]) else { continue };
        raster_triangle([pa, pb, pc], [x0, x1, y0, y1], |x, y, _| {
            cover[(y - y0) as usize * cw + (x - x0) as usize] = true;
        });
    }
    let (mut n, mut bx) = (0u64, [i64::MAX, i64::MAX, i64::MIN, i64::MIN]);
    for (i, _) in cover.iter().enumerate().filter(|(_, c)| **c) {
        let (x, y) = ((i % cw) as i64 + x0, (i / cw) as i64 + y0);
        n += 1;
        bx = [bx[0].min(x), bx[1].min(y), bx[2].max(x), bx[3].max(y)];
    }
    if n == 0 {
        return (0, [-1, -1, -1, -1]);
    }
    (n, [bx[0], bx[1], bx[2] - bx[0], bx[3] - bx[1]])
}

/// `[x, y, w, h]` of a mask as bop_toolkit's `misc.calc_2d_bbox` gives it (`w` = max x -
/// min x), `[-1, -1, -1, -1]` when empty.
fn bbox(m: &Mask) -> [i64; 4] {
    m.bounds().map_or([-1, -1, -1, -1], |[x0, y0, x1, y1]| {
        [i64::from(x0), i64::from(y0), i64::from(x1 - x0), i64::from(y1 - y0)]
    })
}

/// Renders the dataset (or a shard of its scenes) into `out`; `progress` is called once
/// per frame written.
pub fn generate(
    out: &Path,
    cfg: &RenderTool,
    shard: Option<Shard>,
    progress: &(dyn Fn() + Sync),
) -> Result<u64, SynthError> {
    if cfg.n == 0 {
        return Err(SynthError::InvalidArgument("--n must be at least 1".into()));
    }
    if cfg.camera.width < 16 || cfg.camera.height < 16 {
        return Err(SynthError::InvalidArgument(format!(
            "--size must be at least 16x16, got {}x{}",
            cfg.camera.width, cfg.camera.height
        )));
    }
    let manifest = RenderManifest {
        generator: "toolchain render-tool".into(),
        format_version: 3,
        config: cfg.clone(),
        frames: cfg.split(),
    };
    let mpath = out.join("render_tool.json");
    crate::output::check::<RenderManifest>(out, "render_tool.json", "render-tool", |m| {
        if *m == manifest {
            Ok(())
        } else if m.format_version != manifest.format_version {
            Err(format!("format version {} (this toolchain writes {})", m.format_version, manifest.format_version))
        } else {
            Err(format!("seed {}, {} frames", m.config.seed, m.config.n))
        }
    })?;
    create_dir_all(&out.join("models"))?;
    write_json(&mpath, &manifest)?;
    write_json(&out.join("camera.json"), &cfg.camera)?;
    let model = tool_model();
    write_atomic(&out.join("models/obj_000001.ply"), &bop::encode_ply(&model.mesh))?;
    let info = model_info(&model.mesh);
    write_json(&out.join("models/models_info.json"), &std::collections::BTreeMap::from([("1", &info)]))?;
    write_json(&out.join("tool.json"), &tool_json(&model))?;

    // Whole scenes, in frame order; a shard takes every N-th.
    let mut scenes: Vec<(usize, u64, Vec<u64>)> = Vec::new();
    for k in 0..cfg.n {
        let (part, scene, _) = cfg.place(k);
        match scenes.last_mut() {
            Some(s) if s.0 == part && s.1 == scene => s.2.push(k),
            _ => scenes.push((part, scene, vec![k])),
        }
    }
    let pool = pool(cfg);
    let cam_k = [cfg.camera.fx, 0.0, cfg.camera.cx, 0.0, cfg.camera.fy, cfg.camera.cy, 0.0, 0.0, 1.0];
    let mut written = 0;
    for (index, (part, scene, frames)) in scenes.iter().enumerate() {
        if shard.is_some_and(|s| index as u64 % s.count != s.index) {
            continue;
        }
        let dir = out.join(PARTS[*part]).join(format!("{scene:06}"));
        for sub in ["rgb", "mask", "mask_visib", "depth"] {
            create_dir_all(&dir.join(sub))?;
        }
        let results: Vec<(u64, GtPose, GtInfo)> = frames
            .par_iter()
            .map(|&k| {
                let (_, _, im) = cfg.place(k);
                let f = render_frame(cfg, &model, &pool, k);
                let (w, h) = (cfg.camera.width, cfg.camera.height);
                write_atomic(&dir.join(format!("rgb/{im:06}.png")), &encode_png(w, h, Channels::Rgb, &f.rgb))?;
                formats::image::write_mask_png(&dir.join(format!("mask/{im:06}_000000.png")), &f.mask)?;
                formats::image::write_mask_png(&dir.join(format!("mask_visib/{im:06}_000000.png")), &f.visib)?;
                write_atomic(&dir.join(format!("depth/{im:06}.png")), &encode_png16(w, h, &f.depth))?;
                let pose = GtPose {
                    cam_r_m2c: std::array::from_fn(|i| f.r[(i / 3, i % 3)]),
                    cam_t_m2c: [f.t.x, f.t.y, f.t.z],
                    obj_id: 1,
                };
                // As bop_toolkit: the whole silhouette counts, also outside the image, so a
                // tool mostly out of view is mostly not visible; the visible pixels are
                // those its test finds from the depth; no box where none is visible.
                let (all, bbox_obj) = full_silhouette(&cfg.camera, &model, (&f.r, &f.t));
                let inside = f.mask.area();
                let vis = visible_px(&cfg.camera, &f.tool_depth, &f.depth, VISIB_DELTA_MM);
                let info = GtInfo {
                    bbox_obj: if vis == 0 { [-1; 4] } else { bbox_obj },
                    bbox_visib: bbox(&f.visib),
                    px_count_all: all,
                    px_count_valid: inside,
                    px_count_visib: vis,
                    visib_fract: if all == 0 { 0.0 } else { vis as f64 / all as f64 },
                };
                progress();
                Ok((im, pose, info))
            })
            .collect::<Result<_, SynthError>>()?;
        let mut gt = SceneGt::new();
        let mut cams = SceneCameras::new();
        let mut infos = SceneGtInfo::new();
        for (im, pose, info) in results {
            gt.insert(im.to_string(), vec![pose]);
            cams.insert(im.to_string(), SceneCamera { cam_k, depth_scale: 1.0 });
            infos.insert(im.to_string(), vec![info]);
        }
        write_json(&dir.join("scene_gt.json"), &gt)?;
        write_json(&dir.join("scene_camera.json"), &cams)?;
        write_json(&dir.join("scene_gt_info.json"), &infos)?;
        written += frames.len() as u64;
    }
    Ok(written)
}

/// `tool.json`: the TCP (the blade's tip) in the model frame and `T_flange_tcp` for the
/// 3D-printed holder, which puts the handle's end 30 mm along the flange's z with the
/// tool's axes parallel to the flange's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToolFile {
    /// TCP to flange, mm.
    #[serde(rename = "T_flange_tcp")]
    pub t_flange_tcp: [[f64; 4]; 4],
    /// The TCP in the model frame, mm.
    pub tcp_in_model_mm: [f64; 3],
}

/// The tool file of a model.
pub fn tool_json(model: &ToolModel) -> ToolFile {
    let [x, y, z] = model.tcp;
    let r = |v: f64| (v * 1e4).round() / 1e4;
    ToolFile {
        t_flange_tcp: [
            [1.0, 0.0, 0.0, r(x)],
            [0.0, 1.0, 0.0, r(y)],
            [0.0, 0.0, 1.0, r(z + 30.0)],
            [0.0, 0.0, 0.0, 1.0],
        ],
        tcp_in_model_mm: [r(x), r(y), r(z)],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tool's mask in a camera three times as large each way, the original image in
    /// its middle: the canvas bop_toolkit counts the whole silhouette on.
    fn mask_on_large_canvas(cam: &BopCamera, model: &ToolModel, r: Matrix3<f64>, t: Vector3<f64>) -> Mask {
        let (w, h) = (f64::from(cam.width), f64::from(cam.height));
        let large = BopCamera { cx: cam.cx + w, cy: cam.cy + h, width: 3 * cam.width, height: 3 * cam.height, ..*cam };
        let img = vec![0f32; large.width as usize * large.height as usize * 3];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        compose(&large, model, (r, t), img, &mut rng, Occluders { hand: 0.0, sole_edge: 0.0 }, 1).mask
    }

    #[test]
    fn the_whole_silhouette_counts_the_part_outside_the_image() {
        let cam = RenderTool::camera_for(160, 120);
        let model = tool_model();
        let r = aim(Vector3::new(1.0, 0.3, 0.2).normalize(), 0.7);
        let mid = Vector3::new(0.0, 0.0, 75.0);
        // The tool's middle at the image's centre, on its right edge, and well off it.
        for (u, want_inside) in [(80.0, true), (160.0, false), (230.0, false)] {
            let z = 300.0;
            let t = Vector3::new((u - cam.cx) / cam.fx * z, (60.0 - cam.cy) / cam.fy * z, z) - r * mid;
            let (all, bbox_obj) = full_silhouette(&cam, &model, (&r, &t));
            let large = mask_on_large_canvas(&cam, &model, r, t);
            let [x0, y0, x1, y1] = large.bounds().expect("the tool is on the large canvas");
            let (w, h) = (i64::from(cam.width), i64::from(cam.height));
            assert_eq!(all, large.area(), "u {u}");
            assert_eq!(
                bbox_obj,
                [i64::from(x0) - w, i64::from(y0) - h, i64::from(x1 - x0), i64::from(y1 - y0)],
                "u {u}"
            );
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let img = vec![0f32; 160 * 120 * 3];
            let inside = compose(&cam, &model, (r, t), img, &mut rng, Occluders { hand: 0.0, sole_edge: 0.0 }, 1).mask;
            assert_eq!(all == inside.area(), want_inside, "u {u}: all {all}, inside {}", inside.area());
            assert!(all >= inside.area());
        }
        // Behind the camera: nothing.
        let t = Vector3::new(0.0, 0.0, -500.0);
        assert_eq!(full_silhouette(&cam, &model, (&r, &t)), (0, [-1, -1, -1, -1]));
    }
}
