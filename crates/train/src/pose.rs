//! `toolchain train pose`: the EfficientPose-style tool pose network on render-tool's BOP
//! renders.
//!
//! Targets, as the reference assigns them with one anchor a cell: an object belongs to
//! the level whose anchor size (4 strides) is nearest its projected box in log scale;
//! the cell holding its projected centre (clamped into the map) and the cells around it
//! are positive. Losses: the focal loss (alpha 0.25, gamma 2) on every cell's
//! objectness, normalised by the positives, and the reference's transformation loss on
//! the positives: the mean distance between the model points under the predicted and
//! the true pose, in the asymmetric (ADD) form, divided by the model's diameter. A roll
//! about the handle moves the blade and so costs; a symmetric loss would forgive it.
//!
//! Windows: the network reads square windows of the frame (see `models::pose`). A
//! sample is the whole frame's window (with `augment.full_frame` probability, its scale
//! and place jittered a little: the first pass at inference) or a window on the tool's
//! projected centre, `WINDOW_FACTORS` times the size its extent appears at its depth
//! (`Window::on_centre`), its centre moved by up to `augment.shift` of the side (the
//! second pass, with the first pass's errors in place and depth).
//!
//! Rotation targets are the model-to-camera rotations; the head's output is taken
//! relative to the window's ray (`models::pose::window_ray`) before every loss.
//! `loss.matrix` adds the squared Frobenius distance of the rotation matrices, a direct
//! supervision of the rotation beside the ADD, whose gradient fades while the handle's
//! axis is right and the roll is not.
//!
//! Augmentation: photometric (as the segmentation's) and the reference's 6D
//! augmentation in its exact part: the frame rotated about the principal point and the
//! pose rotated with it about the optical axis.

use crate::data::{index_of, prefetch, sample_rng};
use crate::recipe::{DataSpec, Optim, Schedule};
use crate::{Job, Progress, Summary, TrainError};
use burn::module::Module;
use burn::tensor::activation::log_sigmoid;
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Int, Tensor, TensorData};
use formats::bop::{ModelInfo, SplitImage};
use models::pose::{ObjectFrame, PoseConfig, PoseNet, PoseOutput, Window, rotation_matrices};
use rand::RngExt;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `recipes/pose-<scale>.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseRecipe {
    /// The seed every random choice flows from (weights, order, augmentation).
    pub seed: u64,
    /// Data: a render-tool BOP folder and its parts.
    pub data: DataSpec,
    /// Network sizes; `object` is left out, it comes from the data.
    pub model: PoseConfig,
    /// Optimiser and schedule.
    pub optim: Optim,
    /// Steps, batch, checkpoints.
    pub schedule: Schedule,
    /// Loss weights.
    pub loss: LossWeights,
    /// Augmentation.
    pub augment: Augment,
    /// A pose checkpoint folder whose weights start the run instead of random ones (its
    /// network must be this recipe's; `passes` and `depth_pass` may differ).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<std::path::PathBuf>,
}

run_recipe!(PoseRecipe, "pose");
trainable!(PoseConfig, PoseNet, init_from);

/// Loss weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// Focal objectness loss.
    pub objectness: f32,
    /// Transformation (ADD) loss, in diameters.
    pub transformation: f32,
    /// The ADD loss with the true translation (the rotation's part).
    pub rotation: f32,
    /// L1 on the translation head's targets.
    pub translation: f32,
    /// Model points the transformation loss averages over (an even subsample of the
    /// vertices).
    pub points: usize,
    /// Squared Frobenius distance between the predicted and the true rotation matrix:
    /// direct supervision of the rotation, which, unlike the ADD, does not fade while the
    /// handle's axis is right and the roll is not.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub matrix: f32,
    /// Softmax cross-entropy of the keypoint heatmaps (a network with `keypoints`)
    /// against Gaussian soft labels (sigma one cell) round each keypoint's projection,
    /// over the keypoints inside the window.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub keypoints: f32,
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

/// Augmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Augment {
    /// Brightness, contrast, colour, gamma, blur, noise.
    #[serde(flatten)]
    pub photometric: crate::seg::Photometric,
    /// Probability of the 6D rotation augmentation.
    pub rotate: f32,
    /// Its largest angle, degrees (uniform in `[-a, a]`).
    pub rotate_deg: f32,
    /// Probability of a whole-frame window (else a window round the tool).
    pub full_frame: f32,
    /// The largest shift of a tool window's centre, as a share of its side.
    pub shift: f32,
    /// The range a tool window's factor is drawn from, uniformly (times the extent the
    /// tool appears at its depth); default [`models::pose::WINDOW_FACTORS`]. Below 1 it
    /// trains the closer window of [`PoseConfig::depth_pass`] too.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_factors: Option<[f64; 2]>,
}

/// The model and its points.
pub struct Object {
    /// Bounding-box middle, model frame, mm.
    pub centre: [f64; 3],
    /// Bounding-box size, mm.
    pub size: [f64; 3],
    /// Diameter, mm.
    pub diameter: f64,
    /// Every vertex, mm.
    pub vertices: Vec<[f64; 3]>,
}

impl Object {
    /// Reads `models/obj_000001.ply` and `models/models_info.json` of a BOP folder.
    pub fn read(dir: &Path) -> Result<Self, TrainError> {
        let mesh = formats::bop::read_ply(&dir.join("models/obj_000001.ply"))?;
        let info_path = dir.join("models/models_info.json");
        let infos: std::collections::BTreeMap<String, ModelInfo> = formats::io::read_json(&info_path)?;
        let info = infos
            .get("1")
            .ok_or_else(|| TrainError::Invalid(format!("{}: no entry for object 1", info_path.display())))?;
        let vertices: Vec<[f64; 3]> = mesh.vertices.iter().map(|v| v.map(f64::from)).collect();
        if vertices.is_empty() || info.diameter <= 0.0 {
            return Err(TrainError::Invalid(format!("{}: an empty model or no diameter", dir.display())));
        }
        Ok(Self {
            centre: [info.min_x + info.size_x / 2.0, info.min_y + info.size_y / 2.0, info.min_z + info.size_z / 2.0],
            size: [info.size_x, info.size_y, info.size_z],
            diameter: info.diameter,
            vertices,
        })
    }

    /// `n` vertices evenly through the list.
    fn subsample(&self, n: usize) -> Vec<[f64; 3]> {
        let n = n.clamp(1, self.vertices.len());
        (0..n).map(|i| self.vertices[i * self.vertices.len() / n]).collect()
    }

    /// Every `len / 500`-th vertex (at least every one), for ADD(-S) on the host.
    pub fn scoring_vertices(&self) -> Vec<nalgebra::Vector3<f64>> {
        let step = (self.vertices.len() / 500).max(1);
        self.vertices.iter().step_by(step).map(|v| nalgebra::Vector3::from(*v)).collect()
    }
}

/// One window's input and truth, host side.
struct Sample {
    x: Vec<f32>,
    /// Model to camera, after augmentation.
    r: [[f64; 3]; 3],
    t: [f64; 3],
    /// `[fx, fy, cx, cy]` of the window at the input resolution.
    k: [f32; 4],
}

/// A frame's pixels (interleaved RGB), its size and the tool's pose `(R, t)`.
pub type Frame = (Vec<u8>, (usize, usize), [[f64; 3]; 3], [f64; 3]);

/// The frame's pixels and size, and the tool's pose.
pub fn read_frame(im: &SplitImage) -> Result<Frame, TrainError> {
    let img = formats::image::read_png(&im.rgb)?;
    let size = (img.width as usize, img.height as usize);
    let rgb = img.into_rgb();
    let g = im
        .gt
        .iter()
        .find(|g| g.obj_id == 1)
        .ok_or_else(|| TrainError::Invalid(format!("{}: no ground truth for object 1", im.rgb.display())))?;
    let m = &g.cam_r_m2c;
    Ok((rgb, size, [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]], g.cam_t_m2c))
}

/// Decodes one frame and cuts a training window from it, with the 6D and photometric
/// augmentation.
fn load_sample(
    im: &SplitImage,
    cfg: &PoseConfig,
    a: &Augment,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Sample, TrainError> {
    let (rgb, (w0, h0), r0, t0) = read_frame(im)?;
    let angle = if a.rotate > 0.0 && rng.random::<f32>() < a.rotate {
        f64::from(rng.random_range(-a.rotate_deg..=a.rotate_deg)).to_radians()
    } else {
        0.0
    };
    let (r, t) = models::pose::rotate_pose(r0, t0, angle);
    let win = if rng.random::<f32>() < a.full_frame {
        let full = Window::full((w0, h0));
        let side = full.side * rng.random_range(0.9..1.1);
        let (dx, dy) = (rng.random_range(-0.05..0.05) * side, rng.random_range(-0.05..0.05) * side);
        Window { x0: full.x0 + (full.side - side) / 2.0 + dx, y0: full.y0 + (full.side - side) / 2.0 + dy, side }
    } else {
        let c = apply(&r, &t, &cfg.object.centre_mm.map(f64::from));
        let factor = match a.window_factors {
            Some([lo, hi]) => rng.random_range(lo..hi),
            None => rng.random_range(models::pose::WINDOW_FACTORS),
        };
        let mut w = Window::on_centre(c, cfg.object.extent(), im.k, factor);
        let shift = f64::from(a.shift);
        if shift > 0.0 {
            w.x0 += rng.random_range(-shift..shift) * w.side;
            w.y0 += rng.random_range(-shift..shift) * w.side;
        }
        w
    };
    let size = cfg.input[0];
    let mut x = models::pose::warp_frame(&rgb, (w0, h0), win, size, (im.k[2], im.k[3]), angle);
    crate::seg::photometric(&mut x, size, size, &a.photometric, rng);
    Ok(Sample { x, r, t, k: win.intrinsics(im.k, size) })
}

fn apply(r: &[[f64; 3]; 3], t: &[f64; 3], p: &[f64; 3]) -> [f64; 3] {
    let mut o = [0.0; 3];
    for i in 0..3 {
        o[i] = r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i];
    }
    o
}

/// A positive cell.
#[derive(Debug, Clone, Copy)]
struct Positive {
    /// Row in the flattening of every level's `[B * H * W]` after another (level 0
    /// first).
    global: usize,
    anchor: [f32; 2],
    stride: f32,
    k: [f32; 4],
}

/// The level and positive cells of one object: the level whose anchor (4 strides) is
/// nearest the longer side of its projected bounding box in log scale, and the 3x3
/// cells around the projected centre there.
fn assign(cfg: &PoseConfig, obj: &Object, s: &Sample) -> (usize, Vec<(usize, usize)>) {
    let k = s.k.map(f64::from);
    let proj = |p: [f64; 3]| {
        let z = p[2].max(1.0);
        (k[0] * p[0] / z + k[2], k[1] * p[1] / z + k[3])
    };
    let [u0, v0, u1, v1] = cfg.object.projected_box(&s.r, &s.t, k);
    let size = (u1 - u0).max(v1 - v0).max(1.0);
    // Nearest anchor in log scale, but no coarser than the level whose anchor is the
    // window's side: a closer window (`PoseConfig::depth_pass`) sees the tool larger
    // than itself, and its centre is read where a tool window's is.
    let level = PoseConfig::level_of(size).min(cfg.window_level());
    let (cu, cv) = proj(apply(&s.r, &s.t, &obj.centre));
    let stride = PoseConfig::STRIDES[level] as f64;
    let [h, w] = cfg.level_sizes()[level];
    let col = ((cu + 0.5) / stride).floor().clamp(0.0, (w - 1) as f64) as i64;
    let row = ((cv + 0.5) / stride).floor().clamp(0.0, (h - 1) as f64) as i64;
    let mut cells = Vec::with_capacity(9);
    for dr in -1..=1 {
        for dc in -1..=1 {
            let (r, c) = (row + dr, col + dc);
            if r >= 0 && c >= 0 && r < h as i64 && c < w as i64 {
                cells.push((r as usize, c as usize));
            }
        }
    }
    (level, cells)
}

/// One batch, host side.
struct Batch {
    images: Vec<f32>,
    n: usize,
    /// Objectness targets per level, `[B, 1, H, W]`.
    targets: Vec<Vec<f32>>,
    positives: Vec<Positive>,
    /// Per positive, the model points under the true pose, `[P, 3, M]`.
    truth: Vec<f32>,
    /// Per positive, the translation head's targets `[dx, dy, z]` and the centre's true
    /// camera point, `[P, 6]`.
    centres: Vec<f32>,
    /// Per positive, the true rotation row by row, `[P, 9]`.
    rotations: Vec<f32>,
    /// Per positive, its window's ray ([`models::pose::window_ray`]), `[P, 9]`.
    rays: Vec<f32>,
    /// Keypoint soft labels `[B, K, H/4 * W/4]` and weights `[B, K]` (1 inside the
    /// window), with a keypoint head.
    keypoints: Option<(Vec<f32>, Vec<f32>)>,
}

fn make_batch(
    cfg: &PoseConfig,
    obj: &Object,
    points: &[[f64; 3]],
    items: &[SplitImage],
    (seed, batch, step): (u64, usize, usize),
    aug: &Augment,
) -> Result<Batch, TrainError> {
    let samples: Vec<Sample> = (0..batch)
        .into_par_iter()
        .map(|j| {
            let p = (step * batch + j) as u64;
            let im = &items[index_of(seed, items.len(), p)];
            let mut rng = sample_rng(seed, p);
            load_sample(im, cfg, aug, &mut rng)
        })
        .collect::<Result<_, TrainError>>()?;
    batch_of(cfg, obj, points, samples)
}

fn batch_of(cfg: &PoseConfig, obj: &Object, points: &[[f64; 3]], samples: Vec<Sample>) -> Result<Batch, TrainError> {
    let n = samples.len();
    let sizes = cfg.level_sizes();
    let mut targets: Vec<Vec<f32>> = sizes.iter().map(|s| vec![0f32; n * s[0] * s[1]]).collect();
    let mut positives = Vec::new();
    let mut truth = Vec::new();
    let mut centres = Vec::new();
    let mut rotations = Vec::new();
    let mut rays = Vec::new();
    let mut kp_labels = Vec::new();
    let mut kp_weights = Vec::new();
    let model_kp = cfg.keypoint_model();
    let grid = cfg.input[0].div_ceil(models::pose::KEYPOINT_STRIDE);
    let mut images = Vec::with_capacity(n * 3 * cfg.input[0] * cfg.input[1]);
    let m = points.len();
    let offsets: Vec<usize> = sizes
        .iter()
        .scan(0, |acc, s| {
            let o = *acc;
            *acc += n * s[0] * s[1];
            Some(o)
        })
        .collect();
    for (b, s) in samples.into_iter().enumerate() {
        let (level, cells) = assign(cfg, obj, &s);
        let [h, w] = sizes[level];
        let stride = PoseConfig::STRIDES[level];
        let pts: Vec<[f64; 3]> = points.iter().map(|p| apply(&s.r, &s.t, p)).collect();
        let c = apply(&s.r, &s.t, &obj.centre);
        let k = s.k.map(f64::from);
        let z = c[2].max(1.0);
        let (cu, cv) = (k[0] * c[0] / z + k[2], k[1] * c[1] / z + k[3]);
        let depth = (z * f64::from(cfg.object.focal_ref) / (400.0 * k[0])).ln();
        let ray: Vec<f32> = models::pose::window_ray(s.k, cfg.input[0]).iter().flatten().map(|&v| v as f32).collect();
        for (row, col) in cells {
            let flat = b * h * w + row * w + col;
            targets[level][flat] = 1.0;
            positives.push(Positive {
                global: offsets[level] + flat,
                anchor: models::pose::anchor(row, col, stride),
                stride: stride as f32,
                k: s.k,
            });
            for axis in 0..3 {
                truth.extend(pts.iter().map(|p| p[axis] as f32));
            }
            let a = models::pose::anchor(row, col, stride);
            let st = stride as f64;
            centres.extend(
                [(cu - f64::from(a[0])) / st, (cv - f64::from(a[1])) / st, depth, c[0], c[1], c[2]].map(|v| v as f32),
            );
            rotations.extend(s.r.iter().flatten().map(|&v| v as f32));
            rays.extend_from_slice(&ray);
        }
        if cfg.keypoints {
            let k = s.k.map(f64::from);
            for p in &model_kp {
                let q = apply(&s.r, &s.t, p);
                let (u, v) = (k[0] * q[0] / q[2].max(1.0) + k[2], k[1] * q[1] / q[2].max(1.0) + k[3]);
                let (cu, cv) = (models::pose::keypoint_cell(u), models::pose::keypoint_cell(v));
                let inside =
                    q[2] > 1.0 && (-0.5..grid as f64 - 0.5).contains(&cu) && (-0.5..grid as f64 - 0.5).contains(&cv);
                kp_weights.push(if inside { 1.0f32 } else { 0.0 });
                let w: Vec<f64> = (0..grid * grid)
                    .map(|i| {
                        let (x, y) = ((i % grid) as f64, (i / grid) as f64);
                        (-((x - cu).powi(2) + (y - cv).powi(2)) / 2.0).exp()
                    })
                    .collect();
                let z = w.iter().sum::<f64>().max(1e-12);
                kp_labels.extend(w.iter().map(|x| (x / z) as f32));
            }
        }
        debug_assert_eq!(truth.len() % (3 * m), 0);
        images.extend(s.x);
    }
    let keypoints = cfg.keypoints.then_some((kp_labels, kp_weights));
    Ok(Batch { images, n, targets, positives, truth, centres, rotations, rays, keypoints })
}

/// Focal loss with logits (alpha 0.25, gamma 2), summed.
fn focal_sum(logits: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let p = sigmoid(logits.clone());
    let pos = log_sigmoid(logits.clone());
    let neg = log_sigmoid(logits.neg());
    let one_minus_t = target.clone().neg().add_scalar(1.0);
    let fg = target * p.clone().neg().add_scalar(1.0).powi_scalar(2) * pos * 0.25;
    let bg = one_minus_t * p.powi_scalar(2) * neg * 0.75;
    (fg + bg).sum().neg()
}

/// The rows of per-level `[B, C, H, W]` maps at the positives, `[P, C]`, in the
/// positives' order: every level flattened to `[B * H * W, C]`, one after another, and the
/// positives' global rows selected.
fn gather(maps: &[Tensor<4>], positives: &[Positive], device: &Device) -> Tensor<2> {
    let flat: Vec<Tensor<2>> = maps
        .iter()
        .map(|m| {
            let [b, c, h, w] = m.dims();
            m.clone().permute([0, 2, 3, 1]).reshape([b * h * w, c])
        })
        .collect();
    let rows: Vec<i64> = positives.iter().map(|p| p.global as i64).collect();
    let idx = Tensor::<1, Int>::from_data(TensorData::new(rows.clone(), [rows.len()]), device);
    Tensor::cat(flat, 0).select(0, idx)
}

/// The pose losses of the positives: the transformation (ADD) loss in diameters, the
/// mean over positives and points of `|R p + t - (R* p + t*)|`; the same with the true
/// translation (the rotation's part: while the translation is far off, the ADD's
/// gradient on the rotation averages out over the centred points); and the L1 error of
/// the translation head against its targets (`dx`, `dy` in strides, `z` x 10, so 0.1 is
/// a 1 % depth error); and the mean squared Frobenius distance of the rotation matrices.
/// `centres` holds `[dx*, dy*, z*, c*]` a positive, `rotations` `R*`, `rays` the
/// window's ray the head's rotation is relative to.
fn pose_losses(
    out: &PoseOutput,
    positives: &[Positive],
    (truth, centres, rotations, rays): (Tensor<3>, Tensor<2>, Tensor<3>, Tensor<3>),
    local: Tensor<2>,
    (diameter, focal_ref): (f64, f32),
    device: &Device,
) -> [Tensor<1>; 4] {
    let p = positives.len();
    let rot = gather(&out.rotation, positives, device);
    let tr = gather(&out.translation, positives, device);
    let r = rays.matmul(rotation_matrices(rot));
    let matrix = (r.clone() - rotations).powi_scalar(2).sum().div_scalar(p.max(1) as f32);
    let col = |f: &dyn Fn(&Positive) -> f32| {
        let v: Vec<f32> = positives.iter().map(f).collect();
        Tensor::<2>::from_data(TensorData::new(v, [p, 1]), device)
    };
    let dx = tr.clone().slice([0..p, 0..1]);
    let dy = tr.clone().slice([0..p, 1..2]);
    let dz = tr.clone().slice([0..p, 2..3]);
    let u = col(&|q| q.anchor[0]) + dx * col(&|q| q.stride);
    let v = col(&|q| q.anchor[1]) + dy * col(&|q| q.stride);
    let tz = dz.exp().mul_scalar(400.0 / focal_ref) * col(&|q| q.k[0]);
    let x = (u - col(&|q| q.k[2])) * tz.clone() / col(&|q| q.k[0]);
    let y = (v - col(&|q| q.k[3])) * tz.clone() / col(&|q| q.k[1]);
    let c = Tensor::cat(vec![x, y, tz], 1); // [P, 3]
    let m = local.dims()[1];
    let rotated = r.matmul(local.unsqueeze::<3>().repeat_dim(0, p)); // [P, 3, M]
    let dist = |pts: Tensor<3>| {
        (pts - truth.clone())
            .powi_scalar(2)
            .sum_dim(1)
            .add_scalar(1e-6)
            .sqrt()
            .reshape([p * m])
            .mean()
            .div_scalar(diameter as f32)
    };
    let full = dist(rotated.clone() + c.unsqueeze_dim::<3>(2));
    let c_true = centres.clone().slice([0..p, 3..6]);
    let rotation = dist(rotated + c_true.unsqueeze_dim::<3>(2));
    let target = centres.slice([0..p, 0..3]);
    let scale = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 1.0, 10.0], [3]), device).reshape([1, 3]);
    let translation = ((tr - target).abs() * scale).sum_dim(1).mean();
    [full, rotation, translation, matrix]
}

fn losses(
    out: &PoseOutput,
    b: &Batch,
    cfg: &PoseConfig,
    local: &Tensor<2>,
    diameter: f64,
    lw: &LossWeights,
    device: &Device,
) -> (Tensor<1>, Vec<(&'static str, Tensor<1>)>) {
    let sizes = cfg.level_sizes();
    let mut focal: Option<Tensor<1>> = None;
    for (l, logits) in out.objectness.iter().enumerate() {
        let [h, w] = sizes[l];
        let t = Tensor::<4>::from_data(TensorData::new(b.targets[l].clone(), [b.n, 1, h, w]), device);
        let f = focal_sum(logits.clone(), t);
        focal = Some(match focal {
            Some(a) => a + f,
            None => f,
        });
    }
    let npos = b.positives.len().max(1) as f32;
    let l_obj = focal.expect("five levels").div_scalar(npos);
    let (np, m) = (b.positives.len(), local.dims()[1]);
    let truth = Tensor::<3>::from_data(TensorData::new(b.truth.clone(), [np, 3, m]), device);
    let centres = Tensor::<2>::from_data(TensorData::new(b.centres.clone(), [np, 6]), device);
    let rotations = Tensor::<3>::from_data(TensorData::new(b.rotations.clone(), [np, 3, 3]), device);
    let rays = Tensor::<3>::from_data(TensorData::new(b.rays.clone(), [np, 3, 3]), device);
    let [l_tr, l_rot, l_xyz, l_mat] = pose_losses(
        out,
        &b.positives,
        (truth, centres, rotations, rays),
        local.clone(),
        (diameter, cfg.object.focal_ref),
        device,
    );
    let mut total = l_obj.clone().mul_scalar(lw.objectness)
        + l_tr.clone().mul_scalar(lw.transformation)
        + l_rot.clone().mul_scalar(lw.rotation)
        + l_xyz.clone().mul_scalar(lw.translation);
    let mut parts = vec![("objectness", l_obj), ("transformation", l_tr), ("rotation", l_rot), ("translation", l_xyz)];
    if lw.matrix > 0.0 {
        total = total + l_mat.clone().mul_scalar(lw.matrix);
        parts.push(("matrix", l_mat));
    }
    if let (Some(logits), Some((labels, weights)), true) = (&out.keypoints, &b.keypoints, lw.keypoints > 0.0) {
        let l_kp = keypoint_loss(logits.clone(), labels, weights, device);
        total = total + l_kp.clone().mul_scalar(lw.keypoints);
        parts.push(("keypoints", l_kp));
    }
    (total, parts)
}

/// The mean softmax cross-entropy of keypoint heatmap logits `[B, K, H, W]` against soft
/// labels `[B, K, H * W]`, over the keypoints of weight 1.
fn keypoint_loss(logits: Tensor<4>, labels: &[f32], weights: &[f32], device: &Device) -> Tensor<1> {
    let [b, k, h, w] = logits.dims();
    let logp = burn::tensor::activation::log_softmax(logits.reshape([b, k, h * w]), 2);
    let y = Tensor::<3>::from_data(TensorData::new(labels.to_vec(), [b, k, h * w]), device);
    let wt = Tensor::<2>::from_data(TensorData::new(weights.to_vec(), [b, k]), device);
    let n = weights.iter().sum::<f32>().max(1.0);
    ((logp * y).sum_dim(2).reshape([b, k]) * wt).sum().neg().div_scalar(n)
}

/// The model points relative to the centre, `[3, M]`.
fn local_points(points: &[[f64; 3]], centre: [f64; 3], device: &Device) -> Tensor<2> {
    let m = points.len();
    let mut v = Vec::with_capacity(3 * m);
    for axis in 0..3 {
        v.extend(points.iter().map(|p| (p[axis] - centre[axis]) as f32));
    }
    Tensor::<2>::from_data(TensorData::new(v, [3, m]), device)
}

/// The network's config for a recipe's sizes, an object and the frames' focal length and
/// size.
pub fn config_of(spec: &PoseConfig, obj: &Object, fx: f64, frame: (usize, usize)) -> PoseConfig {
    PoseConfig {
        object: ObjectFrame {
            centre_mm: obj.centre.map(|c| c as f32),
            size_mm: obj.size.map(|c| c as f32),
            focal_ref: (fx * spec.input[0] as f64 / frame.0.max(frame.1) as f64) as f32,
        },
        ..spec.clone()
    }
}

/// Trains (or resumes) the pose network.
pub fn train(job: &Job, device: &Device, progress: &dyn Progress) -> Result<Summary, TrainError> {
    let recipe: PoseRecipe = crate::recipe::read(&job.recipe_path)?;
    if recipe.model.object != ObjectFrame::default() {
        return Err(TrainError::Recipe(
            job.recipe_path.clone(),
            "[model.object] comes from the data (models_info.json and the camera); leave it out".into(),
        ));
    }
    if let Some([lo, hi]) = recipe.augment.window_factors
        && !(lo > 0.0 && lo < hi && hi.is_finite())
    {
        return Err(TrainError::Recipe(
            job.recipe_path.clone(),
            format!("augment.window_factors [{lo}, {hi}]: needs 0 < low < high"),
        ));
    }
    recipe.data.only_one(&job.recipe_path)?;
    let data = crate::recipe::data_dir(&recipe.data.dir, job.data.as_deref());
    let items: Vec<SplitImage> = formats::bop::read_split(&data, &recipe.data.train)?
        .into_iter()
        .filter(|i| i.gt.iter().any(|g| g.obj_id == 1))
        .collect();
    let val: Vec<SplitImage> = formats::bop::read_split(&data, &recipe.data.val)?
        .into_iter()
        .filter(|i| i.gt.iter().any(|g| g.obj_id == 1))
        .collect();
    if items.is_empty() {
        return Err(TrainError::Invalid(format!(
            "{}: no training image with the tool",
            data.join(&recipe.data.train).display()
        )));
    }
    let obj = Object::read(&data)?;
    let first = &items[0];
    let cam: formats::bop::BopCamera = formats::io::read_json(&data.join("camera.json"))?;
    let cfg = config_of(&recipe.model, &obj, first.k[0], (cam.width as usize, cam.height as usize));
    cfg.check().map_err(|e| TrainError::Recipe(job.recipe_path.clone(), e))?;
    let (ad, mut model, mut trainer) = crate::run::Trainer::begin(job, &recipe, &cfg, device, progress)?;
    let (start, end, total) = (trainer.start, trainer.end, trainer.total);
    let points = obj.subsample(recipe.loss.points);
    let local = local_points(&points, obj.centre, &ad);
    let obj = std::sync::Arc::new(obj);
    let rx = {
        let (cfg, obj, points, items) = (cfg.clone(), obj.clone(), points.clone(), items.clone());
        let (aug, seed, batch) = (recipe.augment.clone(), recipe.seed, recipe.schedule.batch);
        prefetch(start, end, 3, move |step| make_batch(&cfg, &obj, &points, &items, (seed, batch, step), &aug))
    };
    let (w, h) = (cfg.input[0], cfg.input[1]);
    for step in start..end {
        let mut b = rx.recv().map_err(|_| TrainError::Invalid("the data loader stopped".into()))??;
        let x = Tensor::<4>::from_data(TensorData::new(std::mem::take(&mut b.images), [b.n, 3, h, w]), &ad);
        let (loss, parts) = losses(&model.forward(x), &b, &cfg, &local, obj.diameter, &recipe.loss, &ad);
        let vals = crate::run::named(&loss, &parts);
        model = trainer.step((step, recipe.optim.lr_at(step, total)), (model, loss), &vals, |m| {
            validate(&m.valid(), &cfg, &obj, &val, recipe.schedule.val_images, device)
        })?;
    }
    let (log, finished) = trainer.finish();
    if finished {
        crate::write_checkpoint(&job.out, "pose", &cfg, &model.valid(), &job.recipe_path, &log)?;
    }
    Ok(Summary { steps: end, finished, log })
}

/// The weights of the pose checkpoint in `dir` for a run of `cfg`: an error naming the
/// folder when it is not a pose checkpoint or its network differs from `cfg`'s (the
/// passes of inference aside).
fn init_from(dir: &std::path::Path, cfg: &PoseConfig, device: &Device) -> Result<PoseNet, String> {
    let meta: models::checkpoint::Meta<PoseConfig> =
        models::checkpoint::read_meta(dir, "pose").map_err(|e| format!("init: {e}"))?;
    let have = meta.config;
    let same = PoseConfig { passes: cfg.passes, depth_pass: cfg.depth_pass, ..have.clone() };
    if same != *cfg {
        return Err(format!(
            "init: {} holds another network than this recipe's ({:?} against {:?})",
            dir.display(),
            have,
            cfg
        ));
    }
    crate::run::init_weights(cfg.init(device), dir)
}

/// ADD-S and ADD recall at 0.1 d and the mean errors on the first `n` validation frames.
fn validate(
    model: &PoseNet,
    cfg: &PoseConfig,
    obj: &Object,
    val: &[SplitImage],
    n: usize,
    device: &Device,
) -> Result<serde_json::Map<String, serde_json::Value>, TrainError> {
    let n = n.min(val.len());
    let verts = obj.scoring_vertices();
    let mat = |r: &[[f64; 3]; 3]| nalgebra::Matrix3::from_fn(|i, j| r[i][j]);
    let (mut adds_ok, mut add_ok, mut terr, mut rerr) = (0usize, 0usize, 0.0, 0.0);
    for im in val.iter().take(n) {
        let (rgb, size, r, t) = read_frame(im)?;
        let p = model.estimate(cfg, (&rgb, size, im.k), cfg.passes, device);
        let (add, adds) = geom::frames::add_errors(
            &verts,
            (&mat(&r), &nalgebra::Vector3::from(t)),
            (&mat(&p.r), &nalgebra::Vector3::from(p.t)),
        );
        adds_ok += usize::from(adds < 0.1 * obj.diameter);
        add_ok += usize::from(add < 0.1 * obj.diameter);
        terr += ((p.t[0] - t[0]).powi(2) + (p.t[1] - t[1]).powi(2) + (p.t[2] - t[2]).powi(2)).sqrt();
        rerr += geom::frames::angle_between_deg(&mat(&r), &mat(&p.r));
    }
    let mut m = serde_json::Map::new();
    let nf = n.max(1) as f64;
    m.insert("add_s".into(), serde_json::json!(adds_ok as f64 / nf));
    m.insert("add".into(), serde_json::json!(add_ok as f64 / nf));
    m.insert("translation_error_mm".into(), serde_json::json!(terr / nf));
    m.insert("rotation_error_deg".into(), serde_json::json!(rerr / nf));
    m.insert("images".into(), serde_json::json!(n));
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scalar;

    fn obj() -> Object {
        // A rod along z with a hook at the tip towards +x, like the tool.
        let mut vertices: Vec<[f64; 3]> = (0..=20).map(|i| [0.0, 0.0, 7.0 * f64::from(i)]).collect();
        vertices.extend((0..5).map(|i| [3.0 * f64::from(i), 0.0, 140.0]));
        Object { centre: [6.0, 0.0, 70.0], size: [12.0, 1.0, 140.0], diameter: 141.0, vertices }
    }

    #[test]
    fn the_transformation_loss_grows_with_a_roll_about_the_handle() {
        let d = Device::flex();
        let o = obj();
        let local = local_points(&o.vertices, o.centre, &d);
        let m = o.vertices.len();
        let k = [300.0f32, 300.0, 160.0, 120.0];
        // The true pose: the tool's axis along the camera's x, 400 mm away, centred.
        let r = models::pose::rotation_of([0.0, std::f32::consts::FRAC_PI_2, 0.0]);
        let c = [0.0f64, 0.0, 400.0];
        let t: [f64; 3] = std::array::from_fn(|i| c[i] - (0..3).map(|j| r[i][j] * o.centre[j]).sum::<f64>());
        let mut truth = Vec::new();
        let pts: Vec<[f64; 3]> = o.vertices.iter().map(|p| apply(&r, &t, p)).collect();
        for axis in 0..3 {
            truth.extend(pts.iter().map(|p| p[axis] as f32));
        }
        let loss_for = |roll: f64| {
            // Roll about the model's own z (the handle's axis) before the pose.
            let rr = models::pose::rotation_of([0.0, 0.0, roll as f32]);
            let mut comp = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    comp[i][j] = (0..3).map(|q| r[i][q] * rr[q][j]).sum();
                }
            }
            let aa = axis_angle_of(&comp);
            let rot = Tensor::<4>::from_data(TensorData::new(aa.to_vec(), [1, 3, 1, 1]), &d);
            // The head's translation: the centre exactly on the anchor at 400 mm.
            let tr = Tensor::<4>::from_data(TensorData::new(vec![0.0f32, 0.0, 0.0], [1, 3, 1, 1]), &d);
            let out = PoseOutput { objectness: vec![], rotation: vec![rot], translation: vec![tr], keypoints: None };
            let pos = [Positive { global: 0, anchor: [160.0, 120.0], stride: 8.0, k }];
            let truth = Tensor::<3>::from_data(TensorData::new(truth.clone(), [1, 3, m]), &d);
            let centres = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0, 0.0, 0.0, 0.0, 400.0], [1, 6]), &d);
            let rot_true: Vec<f32> = r.iter().flatten().map(|&v| v as f32).collect();
            let rotations = Tensor::<3>::from_data(TensorData::new(rot_true, [1, 3, 3]), &d);
            // The window is centred on the principal point: its ray is the optical axis.
            let eye = vec![1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
            let rays = Tensor::<3>::from_data(TensorData::new(eye, [1, 3, 3]), &d);
            let [full, rotation, translation, matrix] =
                pose_losses(&out, &pos, (truth, centres, rotations, rays), local.clone(), (o.diameter, 300.0), &d);
            // A roll of a costs 4 (1 - cos a) in the Frobenius term.
            let want = 4.0 * (1.0 - roll.cos());
            assert!((scalar(&matrix) - want).abs() < 1e-3 * (1.0 + want), "{} {want}", scalar(&matrix));
            // The translation is right: the rotation's part is the whole loss.
            assert!(scalar(&translation) < 1e-6);
            assert!((scalar(&full) - scalar(&rotation)).abs() < 1e-5);
            scalar(&full)
        };
        let (l0, l1, l2) = (loss_for(0.0), loss_for(0.5), loss_for(std::f64::consts::PI));
        assert!(l0 < 1e-4, "{l0}");
        assert!(l1 > l0 + 1e-3 && l2 > l1, "{l0} {l1} {l2}");
    }

    /// Axis-angle of a rotation matrix (for angles below pi).
    fn axis_angle_of(r: &[[f64; 3]; 3]) -> [f32; 3] {
        let c = ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
        let a = c.acos();
        if a < 1e-9 {
            return [0.0; 3];
        }
        let s = 2.0 * a.sin();
        let axis = [(r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s];
        axis.map(|x| (x * a) as f32)
    }

    #[test]
    fn the_keypoint_loss_is_least_at_the_labels_and_skips_keypoints_outside() {
        let d = Device::flex();
        // Two keypoints on a 2x2 grid; the second is outside the window (weight 0).
        let labels = [0.7f32, 0.1, 0.1, 0.1, 0.25, 0.25, 0.25, 0.25];
        let weights = [1.0f32, 0.0];
        let at = |l: [f32; 8]| {
            let t = Tensor::<4>::from_data(TensorData::new(l.to_vec(), [1, 2, 2, 2]), &d);
            scalar(&keypoint_loss(t, &labels, &weights, &d))
        };
        let exact = at(labels.map(f32::ln));
        let entropy: f64 = labels[..4].iter().map(|&p| -f64::from(p) * f64::from(p).ln()).sum();
        assert!((exact - entropy).abs() < 1e-5, "{exact} vs {entropy}");
        let shifted = at([0.1f32, 0.7, 0.1, 0.1, 0.25, 0.25, 0.25, 0.25].map(f32::ln));
        assert!(shifted > exact + 0.5);
        // Whatever the second keypoint's logits, the loss is the first's.
        let other = at([0.7f32.ln(), 0.1f32.ln(), 0.1f32.ln(), 0.1f32.ln(), 9.0, -9.0, 0.0, 3.0]);
        assert!((other - exact).abs() < 1e-6);
    }

    #[test]
    fn the_committed_recipes_parse() {
        for r in crate::recipe::committed::<PoseRecipe>("pose") {
            let cfg = config_of(&r.model, &obj(), 615.0, (640, 480));
            cfg.check().expect("valid sizes");
        }
    }

    #[test]
    fn an_object_is_assigned_to_the_cells_round_its_centre() {
        let o = obj();
        let spec = PoseConfig { input: [320, 320], bifpn_width: 8, ..PoseConfig::phi0() };
        let cfg = config_of(&spec, &o, 615.0, (640, 480));
        assert_eq!(cfg.object.focal_ref, 307.5);
        let r = models::pose::rotation_of([0.0, std::f32::consts::FRAC_PI_2, 0.0]);
        let c = [0.0f64, 0.0, 400.0];
        let t: [f64; 3] = std::array::from_fn(|i| c[i] - (0..3).map(|j| r[i][j] * o.centre[j]).sum::<f64>());
        let s = Sample { x: vec![], r, t, k: [307.5, 307.5, 159.75, 119.75] };
        let (level, cells) = assign(&cfg, &o, &s);
        // 140 mm at 400 mm and f 307.5: about 108 px, nearest anchor 128 (P5, stride 32).
        assert_eq!(level, 2);
        assert_eq!(cells.len(), 9);
        // The centre (159.75, 119.75) lies in cell (3, 5) of stride 32.
        assert!(cells.contains(&(3, 5)) && cells.contains(&(2, 4)) && cells.contains(&(4, 6)));
    }
}
