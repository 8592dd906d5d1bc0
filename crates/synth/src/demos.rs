//! `toolchain gen-demos`: synthetic expert demonstrations with a truth the paper never
//! had (Sec. V-2). Each video: a sole scene of the sole generator (standard light, the
//! default camera and `T_base_cam`), and the tool, rendered into the same camera, moving
//! along one true burr path with the demonstration set's hidden orientation `R'_true` in
//! the local frame `[t, n, z']`, plus smooth hand tremor and a hand on the handle.
//!
//! Layout: `DIR/demos.json` (settings and `R'_true`), `DIR/camera.json`, and per video
//! `DIR/video_<v:02>/sole.png` (the scene without the tool), `frames/<f:06>.png` and
//! `truth.json` (every frame's true tool pose: model to camera, and the TCP in the base
//! frame).

use crate::SynthError;
use crate::noise::mix64;
use crate::render_tool::{Occluders, RenderTool, compose};
use crate::soles::{GenSoles, canonical_soles, render_scene, truth_of};
use crate::tool::tool_model;
use formats::image::{Channels, write_png};
use formats::io::{create_dir_all, write_json};
use geom::{Camera, Point};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenDemos {
    /// Videos.
    pub videos: u32,
    /// Frames a video.
    pub frames: u32,
    /// Seed.
    pub seed: u64,
}

/// `demos.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemosFile {
    /// Always `toolchain gen-demos`.
    pub generator: String,
    /// The settings.
    pub config: GenDemos,
    /// The expert's orientation of the tool (its model axes, which are the TCP's) in the
    /// local frame `[t, n, z']` of the path.
    pub r_prime_true: [[f64; 3]; 3],
    /// The video folders.
    pub videos: Vec<String>,
}

/// One frame's truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoFrame {
    /// The frame, relative to the video folder.
    pub file: String,
    /// Model to camera rotation, row-major (BOP's `cam_R_m2c`).
    #[serde(rename = "cam_R_m2c")]
    pub cam_r_m2c: [f64; 9],
    /// Model to camera translation, mm.
    #[serde(rename = "cam_t_m2c")]
    pub cam_t_m2c: [f64; 3],
    /// The TCP's position in the base frame, mm.
    pub tcp_base_mm: [f64; 3],
    /// The TCP's rotation in the base frame (`R_TCP`, its axes the model's), row-major.
    pub base_r_tcp: [f64; 9],
    /// The waypoint of the true path the tool is at.
    pub waypoint: usize,
    /// Whether the blade's tip (the TCP) is in view: a visible tool pixel within 2 px of
    /// its projection, not hidden by the hand or the handle.
    pub tip_visible: bool,
}

/// A video's `truth.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoTruth {
    /// The gen-soles scene (seed and index) the sole comes from.
    pub scene: (u64, u64),
    /// The true burr path followed, base frame, mm.
    pub path_mm: Vec<[f64; 3]>,
    /// Every frame.
    pub frames: Vec<DemoFrame>,
}

/// A frame's waypoint, model-to-camera rotation and translation, and TCP in the base frame.
type FramePose = (usize, Matrix3<f64>, Vector3<f64>, Vector3<f64>);

/// The local frames `[t, n, z']` along a path in the base frame.
pub fn path_frames(path: &[Vector3<f64>], kp1: &Vector3<f64>, up: &Vector3<f64>) -> Vec<Matrix3<f64>> {
    let n = path.len();
    (0..n)
        .map(|i| {
            let (a, b) = (path[i.saturating_sub(1)], path[(i + 1).min(n - 1)]);
            geom::frames::frame(&path[i], &(b - a), kp1, up)
        })
        .collect()
}

/// The expert's orientation: the tool pulled along the path like a pen, its handle leading
/// the blade by 30-50 degrees from the vertical (so that the blade, below and behind the
/// hand, is in view of the top camera), tilted 10-30 degrees about the path with the
/// blade's edge (the inside of the hook, model `-x`) towards the burr (along `n`), and
/// turned up to 10 degrees about the vertical. The handle's axis ends 31-56 degrees from
/// the vertical.
pub fn sample_r_prime(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
    // Columns: model x = -n, y = -t, z = -z' in [t, n, z'] coordinates.
    let base = Matrix3::new(0.0, -1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
    let lean = rng.random_range(30.0f64..50.0).to_radians();
    let tilt = rng.random_range(10.0f64..30.0).to_radians() * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let yaw = rng.random_range(-10.0f64..10.0).to_radians();
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), tilt)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), lean);
    r.matrix() * base
}

/// Generates the demonstrations into `out`; returns how many frames show the blade's tip.
pub fn generate(out: &Path, cfg: &GenDemos, progress: &(dyn Fn() + Sync)) -> Result<usize, SynthError> {
    if cfg.videos == 0 || cfg.frames < 2 {
        return Err(SynthError::InvalidArgument("--videos must be at least 1 and --frames at least 2".into()));
    }
    if out.exists()
        && std::fs::read_dir(out).map_err(|e| formats::FormatError::io(out, e))?.next().is_some()
        && !out.join("demos.json").exists()
    {
        return Err(SynthError::BadOutput {
            path: out.into(),
            msg: "is not empty and holds no gen-demos dataset".into(),
        });
    }
    let cam = Camera::default();
    let bop = RenderTool::camera_for(cam.width, cam.height);
    let model = tool_model();
    let tcp = Vector3::from(model.tcp);
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ 0xDE30));
    let r_prime = sample_r_prime(&mut rng);
    create_dir_all(out)?;
    formats::camera::write_camera(&out.join("camera.json"), &cam)?;
    let soles = canonical_soles();
    let scenes =
        GenSoles { n: 10_000, seed: mix64(cfg.seed ^ 0xD3), camera: cam.clone(), world: crate::world::World::Default };
    let inv =
        cam.t_base_cam.try_inverse().ok_or_else(|| SynthError::InvalidArgument("camera pose not invertible".into()))?;
    let (r_cb, t_cb) = (inv.fixed_view::<3, 3>(0, 0).into_owned(), inv.fixed_view::<3, 1>(0, 3).into_owned());
    let up = cam.up_base();
    let mut names = Vec::new();
    let (mut next_scene, mut tips) = (0u64, 0);
    let pixel = |p: &Vector3<f64>| (bop.fx * p.x / p.z + bop.cx, bop.fy * p.y / p.z + bop.cy);
    let in_view = |p: &Vector3<f64>| {
        let (u, v) = pixel(p);
        p.z > 50.0
            && (10.0..f64::from(cam.width) - 10.0).contains(&u)
            && (10.0..f64::from(cam.height) - 10.0).contains(&v)
    };
    for v in 0..cfg.videos {
        // A scene with a burr of 30 mm or more, no clamp on the way, and the whole tool
        // (the handle's end and the blade's tip) in the frame all along it: the expert is
        // filmed.
        let (scene, path, poses) = loop {
            let s = render_scene(&scenes, &soles, next_scene);
            next_scene += 1;
            if !s.geometry.clamps.is_empty() || s.images[0].lighting != formats::truth::Lighting::Standard {
                continue;
            }
            let Some(burr) = s
                .geometry
                .burrs
                .iter()
                .filter(|b| b.length_mm >= 30.0)
                .max_by(|a, b| a.length_mm.total_cmp(&b.length_mm))
            else {
                continue;
            };
            let truth = truth_of(&scenes, &s, &s.images[0])?;
            let path: Vec<Vector3<f64>> = burr
                .path_px
                .iter()
                .map(|p| cam.pixel_to_base(*p).map(|b| b.coords))
                .collect::<Result<_, _>>()
                .map_err(|e| SynthError::InvalidArgument(e.to_string()))?;
            let c = truth.keypoints.center_px;
            let kp1 = cam
                .pixel_to_base(Point::new(c[0], c[1]))
                .map_err(|e| SynthError::InvalidArgument(e.to_string()))?
                .coords;
            let frames_r = path_frames(&path, &kp1, &up);
            // Hand tremor: smooth in time, a few degrees and millimetres.
            let phases: Vec<f64> = (0..6).map(|_| rng.random_range(0.0..std::f64::consts::TAU)).collect();
            let (amp_deg, amp_mm): (f64, f64) = (rng.random_range(1.0..3.0), rng.random_range(0.5..1.5));
            let poses: Vec<FramePose> = (0..cfg.frames)
                .map(|f| {
                    let s = f64::from(f) / f64::from(cfg.frames - 1);
                    let wp = (s * (path.len() - 1) as f64).round() as usize;
                    let wave = |k: usize| (std::f64::consts::TAU * (1.3 + 0.4 * k as f64) * s + phases[k]).sin();
                    let tremor = Rotation3::from_euler_angles(
                        amp_deg.to_radians() * wave(0),
                        amp_deg.to_radians() * wave(1),
                        amp_deg.to_radians() * wave(2),
                    );
                    let r_tcp = frames_r[wp] * r_prime * tremor.matrix(); // eq. (7), and the tremor
                    let p_tcp = path[wp] + Vector3::new(wave(3), wave(4), 0.5 * wave(5)) * amp_mm;
                    // Model (= TCP axes, origin at the handle's end) to camera.
                    let r_cm = r_cb * r_tcp;
                    (wp, r_cm, r_cb * (p_tcp - r_tcp * tcp) + t_cb, p_tcp)
                })
                .collect();
            if poses.iter().all(|(_, r, t, _)| in_view(t) && in_view(&(r * tcp + t))) {
                break (s, path, poses);
            }
        };
        let name = format!("video_{v:02}");
        let dir = out.join(&name);
        create_dir_all(&dir.join("frames"))?;
        let sole_rgb = &scene.images[0].rgb;
        write_png(&dir.join("sole.png"), cam.width, cam.height, Channels::Rgb, sole_rgb)?;
        let frames = poses
            .par_iter()
            .enumerate()
            .map(|(f, &(wp, r_cm, t_cm, p_tcp))| {
                let img: Vec<f32> = sole_rgb.iter().map(|&v| f32::from(v)).collect();
                let mut frng = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ 0xF7A3));
                frng.set_stream(u64::from(v) << 32 | f as u64);
                let frame = compose(
                    &bop,
                    &model,
                    (r_cm, t_cm),
                    img,
                    &mut frng,
                    Occluders { hand: 1.0, sole_edge: 0.0 },
                    mix64(cfg.seed ^ f as u64),
                );
                let (tu, tv) = pixel(&(r_cm * tcp + t_cm));
                let tip_visible = (-2..=2i64)
                    .any(|dy| (-2..=2i64).any(|dx| frame.visib.get(tu.round() as i64 + dx, tv.round() as i64 + dy)));
                let r_tcp = r_cb.transpose() * r_cm;
                let file = format!("frames/{f:06}.png");
                write_png(&dir.join(&file), cam.width, cam.height, Channels::Rgb, &frame.rgb)?;
                progress();
                Ok(DemoFrame {
                    file,
                    cam_r_m2c: std::array::from_fn(|i| r_cm[(i / 3, i % 3)]),
                    cam_t_m2c: [t_cm.x, t_cm.y, t_cm.z],
                    tcp_base_mm: [p_tcp.x, p_tcp.y, p_tcp.z],
                    base_r_tcp: std::array::from_fn(|i| r_tcp[(i / 3, i % 3)]),
                    waypoint: wp,
                    tip_visible,
                })
            })
            .collect::<Result<Vec<_>, SynthError>>()?;
        tips += frames.iter().filter(|f| f.tip_visible).count();
        let t = DemoTruth {
            scene: (scenes.seed, next_scene - 1),
            path_mm: path.iter().map(|p| [p.x, p.y, p.z]).collect(),
            frames,
        };
        write_json(&dir.join("truth.json"), &t)?;
        names.push(name);
    }
    let file = DemosFile {
        generator: "toolchain gen-demos".into(),
        config: cfg.clone(),
        r_prime_true: std::array::from_fn(|i| std::array::from_fn(|j| r_prime[(i, j)])),
        videos: names,
    };
    write_json(&out.join("demos.json"), &file)?;
    Ok(tips)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expert_orientation_points_down_with_the_edge_towards_the_burr() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            let r = sample_r_prime(&mut rng);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            // Model z (handle to tip) points down, 31-56 degrees from the vertical, the
            // handle ahead of the tip along the path.
            let tilt = (-r[(2, 2)]).acos().to_degrees();
            assert!((31.0..56.5).contains(&tilt), "{tilt}");
            assert!(r[(0, 2)] < -0.45, "{r}");
            // The edge (model -x) faces outward, along n.
            assert!(-r[(1, 0)] > 0.8);
        }
    }
}
