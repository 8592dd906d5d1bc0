//! `toolchain train tilt`: the tilt reader (`models::tilt`) on render-tool's BOP renders.
//!
//! A sample is a strip cut along the true pose's projected axis, displaced by a jitter
//! drawn as large as the silhouette refinement's errors (the pose the reader is given at
//! inference): `shift_px` pixels in the frame, `angle_deg` about the axis point and
//! `scale` of the depth. Then photometric augmentation (as the segmentation's) and, with
//! `flip` probability, the strip mirrored across the axis (the view mirrored in the plane
//! of the axis and the ray: the tilt is unchanged). Frames where the tool is less than
//! `min_visib` visible are left out, as are those seen end-on. With a `[predicted]`
//! section, `share` of the samples are cut instead on the pose `predict-pose --tilt none`
//! gave the frame (a pose results file, its path relative to the working directory as
//! `data.dir` is), where that pose's strip is near enough the truth's ([`Predicted`]).
//!
//! Losses: L1 on the tilt in radians (`loss.tilt`), the binary cross-entropy of the
//! sign's logit (`loss.sign`) and, where the model reads depth (`model.depth`), L1 on the
//! log of the axis point's true depth over the pose's (`loss.depth`; `ln(1 + scale)` for
//! a jittered truth). Validation: on the first `val_images` usable frames of the
//! validation split, with the same kind of jitter drawn from the seed, the share of those
//! tilted more than 10 degrees whose sign is right, the mean tilt error in degrees and
//! the mean depth error (log).
//!
//! The verifier (`model.verify`, `[verify]`: [`VerifySpec`]; `recipes/verify-cpu.toml`)
//! is the same network with a fourth output, the logit that the pose a strip is cut on is
//! right, trained with the reader's samples and, on `verify.share` of them, strips cut on
//! pose hypotheses labelled by their ADD-S (only its binary cross-entropy counts there;
//! the reader's losses are means over the reader's samples). `init` starts a run from a
//! tilt checkpoint's weights (the verifier's output fresh). Validation adds its accuracy,
//! ROC AUC and the share of right hypotheses on a hypothesis drawn on each frame.

use crate::data::{index_of, prefetch, sample_rng};
use crate::recipe::{DataSpec, Optim, Schedule};
use crate::{Job, Progress, Summary, TrainError, scalar};
use burn::module::Module;
use burn::tensor::activation::log_sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use formats::bop::SplitImage;
use geom::tool::silhouette::Frame;
use models::tilt::{Jitter, TiltConfig, TiltNet};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rand::RngExt;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// `recipes/tilt-<scale>.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltRecipe {
    /// The seed every random choice flows from (weights, order, jitter, augmentation).
    pub seed: u64,
    /// Data: a render-tool BOP folder and its parts.
    pub data: DataSpec,
    /// Network and strip sizes.
    pub model: TiltConfig,
    /// Optimiser and schedule.
    pub optim: Optim,
    /// Steps, batch, checkpoints.
    pub schedule: Schedule,
    /// Loss weights.
    pub loss: TiltLoss,
    /// Jitter and augmentation.
    pub augment: TiltAugment,
    /// Strips cut on predicted poses as well (absent: on the true pose only).
    #[serde(default)]
    pub predicted: Option<Predicted>,
    /// A tilt checkpoint whose weights this run starts from (absent: fresh weights). Its
    /// network must be this recipe's but for `verify`: a verifier's last output starts
    /// fresh where the reader's checkpoint has none.
    #[serde(default)]
    pub init: Option<std::path::PathBuf>,
    /// The verifier's samples, where the model verifies (`model.verify`).
    #[serde(default)]
    pub verify: Option<VerifySpec>,
}

run_recipe!(TiltRecipe, "tilt");
trainable!(TiltConfig, TiltNet, init_from);

/// Samples for the verifier's output (`model.verify`): strips cut on pose hypotheses like
/// those the starts of `planner::pose::MultiStart` end in, each labelled by whether it is
/// right (ADD-S within `threshold` diameters of the truth). Only the verifier's loss
/// counts on them; the reader's losses count on the other samples as without it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifySpec {
    /// The share of samples cut on a hypothesis.
    pub share: f32,
    /// Of those, the share on the frame's predicted pose (`[predicted]`'s file, near the
    /// truth or not; on the pose elsewhere where the frame has none) ...
    pub predicted: f32,
    /// ... the share on one of the frame's starts (`starts_train`'s file: `predict-pose
    /// --all-starts`, the very hypotheses the verifier chooses among at inference; one
    /// drawn uniformly, on the pose elsewhere where the frame has none) ...
    #[serde(default)]
    pub starts: f32,
    /// The pose results file of [`VerifySpec::starts`], several results an image, its path
    /// relative to the working directory (as `[predicted]`'s); read only where `starts` is
    /// over 0.
    #[serde(default)]
    pub starts_train: Option<String>,
    /// ... the share on another training frame's true pose (the tool's place and turn in
    /// another view: mostly background here) ...
    pub elsewhere: f32,
    /// ... the share on the true pose turned end for end about the ray through its axis
    /// point (the handle where the blade is), then perturbed as the rest ...
    pub reversed: f32,
    /// ... and the rest on the true pose perturbed: its axis point moved up to this many
    /// frame pixels in x and y ...
    pub shift_px: f64,
    /// ... the pose turned up to this many degrees about a random axis through it ...
    pub angle_deg: f64,
    /// ... and its depth scaled by up to this log ratio either way; each of the three drawn
    /// as its bound times `u |u|`, `u` uniform in -1..1 (mostly small, now and then large).
    pub depth_log: f64,
    /// The ADD-S threshold of a right pose, in the model's diameters (the paper's 0.1).
    pub threshold: f64,
}

/// Strips cut on the poses the reader is given at inference: `predict-pose --tilt none`'s
/// output over the training part (the pose network and the silhouette refinement), so
/// that the reader learns their errors, not only a jitter drawn to resemble them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Predicted {
    /// The pose results (DESIGN.md's JSON) of the training part.
    pub train: String,
    /// The share of samples cut on the predicted pose, where the frame has a usable one.
    pub share: f32,
    /// A predicted pose is used only where its strip's middle is within this many frame
    /// pixels of the true pose's ...
    pub max_shift_px: f64,
    /// ... its direction within this many degrees (a strip turned round reads the other
    /// sign) ...
    pub max_angle_deg: f64,
    /// ... and its depth within this log ratio (a strip at twice the scale shows little).
    pub max_depth_log: f64,
}

/// Loss weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltLoss {
    /// L1 on the tilt, radians.
    pub tilt: f32,
    /// Binary cross-entropy of the sign's logit.
    pub sign: f32,
    /// L1 on the depth's log ratio, where the model reads depth.
    #[serde(default)]
    pub depth: f32,
    /// Binary cross-entropy of the verifier's logit, where the model verifies.
    #[serde(default)]
    pub verify: f32,
}

/// Jitter of the strip and photometric augmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltAugment {
    /// The strip's middle moved up to this many frame pixels either way, in x and y.
    pub shift_px: f64,
    /// Turned up to this many degrees either way about it.
    pub angle_deg: f64,
    /// Scaled by up to this fraction either way.
    pub scale: f64,
    /// On this share of the jittered samples the scale is drawn instead log-uniformly
    /// within `exp(+-wide_scale_log)`: the refinement's rare large depth errors (a third
    /// of its depth failures are more than 0.3 off in the log), which the narrow jitter
    /// never shows the depth head. 0 (the default) draws none.
    #[serde(default)]
    pub wide_share: f32,
    /// The log half-width of those scales (0.7: half to twice the size).
    #[serde(default)]
    pub wide_scale_log: f64,
    /// Probability of mirroring the strip across the axis.
    pub flip: f32,
    /// Frames with the tool less visible than this are left out.
    pub min_visib: f64,
    /// Brightness, contrast, colour, gamma, blur, noise.
    #[serde(flatten)]
    pub photometric: crate::seg::Photometric,
}

impl TiltAugment {
    fn jitter(&self, rng: &mut rand_chacha::ChaCha8Rng) -> Jitter {
        let mut sym = |a: f64| if a > 0.0 { rng.random_range(-a..a) } else { 0.0 };
        let mut j = Jitter {
            dx: sym(self.shift_px),
            dy: sym(self.shift_px),
            angle: sym(self.angle_deg).to_radians(),
            scale: sym(self.scale),
        };
        // Drawn only where asked for, so that recipes without it keep their samples.
        if self.wide_share > 0.0 && self.wide_scale_log > 0.0 && rng.random::<f32>() < self.wide_share {
            j.scale = rng.random_range(-self.wide_scale_log..self.wide_scale_log).exp() - 1.0;
        }
        j
    }
}

/// The true pose of object 1 in `im`, model to camera.
fn truth(im: &SplitImage) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let g = im.gt.iter().find(|g| g.obj_id == 1)?;
    let m = &g.cam_r_m2c;
    Some((Matrix3::from_row_slice(m), Vector3::from(g.cam_t_m2c)))
}

/// The usable frames of a split: the tool at least `min_visib` visible (frames without
/// `scene_gt_info.json` count as visible) and a strip to cut on its true pose.
fn usable(cfg: &TiltConfig, items: Vec<SplitImage>, min_visib: f64) -> Vec<SplitImage> {
    items
        .into_iter()
        .filter(|im| {
            let Some(i) = im.gt.iter().position(|g| g.obj_id == 1) else { return false };
            let vis = im.visib_fract.get(i).copied().flatten().unwrap_or(1.0);
            vis >= min_visib
                && truth(im).is_some_and(|(r, t)| models::tilt::strip_geometry(cfg, im.k, &r, &t).is_some())
        })
        .collect()
}

/// A pose, model to camera (mm).
type Rt = (Matrix3<f64>, Vector3<f64>);

/// A frame to train on, with the pose `[predicted]`'s file gives it: `near` where that
/// pose is near enough the truth for the reader's samples ([`Predicted`]), `any` where
/// there is one at all (the verifier's samples).
#[derive(Clone)]
struct Item {
    im: SplitImage,
    near: Option<Rt>,
    any: Option<Rt>,
    /// The frame's starts ([`VerifySpec::starts`]).
    starts: Vec<Rt>,
}

/// The predicted pose of every frame in `items` (see [`Predicted`]); the pose results file
/// is an error naming it where it cannot be read.
fn with_predictions(cfg: &TiltConfig, items: Vec<SplitImage>, p: Option<&Predicted>) -> Result<Vec<Item>, TrainError> {
    let Some(p) = p else {
        return Ok(items.into_iter().map(|im| Item { im, near: None, any: None, starts: Vec::new() }).collect());
    };
    let path = std::path::Path::new(&p.train);
    let results: Vec<formats::bop::PoseResult> = formats::io::read_json(path)?;
    let poses: std::collections::HashMap<(u32, u32), &formats::bop::PoseResult> =
        results.iter().filter(|r| r.obj_id == 1).map(|r| ((r.scene_id, r.im_id), r)).collect();
    let mut found = 0;
    let out: Vec<Item> = items
        .into_iter()
        .map(|im| {
            let any = poses.get(&(im.scene_id, im.im_id)).map(|q| {
                found += 1;
                rt_of(q)
            });
            let near = any.filter(|(rp, tp)| {
                let Some((r, t)) = truth(&im) else { return false };
                let (Some(g0), Some(g1)) =
                    (models::tilt::strip_geometry(cfg, im.k, &r, &t), models::tilt::strip_geometry(cfg, im.k, rp, tp))
                else {
                    return false;
                };
                (g1.0 - g0.0).norm() <= p.max_shift_px
                    && g1.1.angle(&g0.1).to_degrees() <= p.max_angle_deg
                    && depth_log(cfg, (&r, &t), (rp, tp)).abs() <= p.max_depth_log
            });
            Item { im, near, any, starts: Vec::new() }
        })
        .collect();
    if found == 0 {
        return Err(TrainError::Invalid(format!("{}: no pose result for any training frame", path.display())));
    }
    Ok(out)
}

/// A pose result's pose.
fn rt_of(q: &formats::bop::PoseResult) -> Rt {
    (Matrix3::from_row_slice(&q.r), Vector3::from(q.t))
}

/// `items` with the starts of `spec.starts_train`'s file where `spec.starts` draws them
/// ([`VerifySpec::starts`]), in the file's order; an error naming the file where it cannot
/// be read or gives no training frame a start.
fn with_starts(mut items: Vec<Item>, spec: Option<&VerifySpec>) -> Result<Vec<Item>, TrainError> {
    let Some(file) = spec.filter(|s| s.starts > 0.0).and_then(|s| s.starts_train.as_ref()) else { return Ok(items) };
    let path = std::path::Path::new(file);
    let results: Vec<formats::bop::PoseResult> = formats::io::read_json(path)?;
    let mut by_image: std::collections::HashMap<(u32, u32), Vec<Rt>> = std::collections::HashMap::new();
    for q in results.iter().filter(|r| r.obj_id == 1) {
        by_image.entry((q.scene_id, q.im_id)).or_default().push(rt_of(q));
    }
    let mut found = false;
    for it in &mut items {
        if let Some(v) = by_image.remove(&(it.im.scene_id, it.im.im_id)) {
            found = true;
            it.starts = v;
        }
    }
    if !found {
        return Err(TrainError::Invalid(format!("{}: no pose result for any training frame", path.display())));
    }
    Ok(items)
}

/// What the verifier's samples need beside the frame: the spec, the model's scoring
/// vertices and its diameter (mm).
#[derive(Clone)]
struct VerifyCtx {
    spec: VerifySpec,
    vertices: Vec<Vector3<f64>>,
    diameter: f64,
}

/// A pose hypothesis for a verifier's sample of the frame whose true pose is `(r, t)`,
/// drawn as [`VerifySpec`] says: the frame's `predicted` pose, one of its `starts`, the pose
/// `elsewhere` (another frame's truth), or the truth (turned end for end or not) perturbed.
fn hypothesis(
    cfg: &TiltConfig,
    spec: &VerifySpec,
    (r, t): (&Matrix3<f64>, &Vector3<f64>),
    k: [f64; 4],
    (predicted, starts, elsewhere): (Option<&Rt>, &[Rt], &Rt),
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Rt {
    let choice = rng.random::<f32>();
    if choice < spec.predicted
        && let Some(p) = predicted
    {
        return *p;
    }
    let to_starts = spec.predicted + spec.starts;
    if choice >= spec.predicted && choice < to_starts && !starts.is_empty() {
        return starts[rng.random_range(0..starts.len())];
    }
    if choice < to_starts + spec.elsewhere {
        return *elsewhere;
    }
    let c = models::tilt::axis_point(cfg, r, t);
    let mut rr = *r;
    if choice < to_starts + spec.elsewhere + spec.reversed {
        rr = Rotation3::from_axis_angle(&Unit::new_normalize(c), std::f64::consts::PI).into_inner() * rr;
    }
    // Signed `bound * u * |u|`: mostly small, now and then near the bound.
    let mut draw = |bound: f64| {
        let u: f64 = rng.random_range(-1.0..1.0);
        bound * u * u.abs()
    };
    let axis = loop {
        let v = Vector3::new(draw(1.0), draw(1.0), draw(1.0));
        if v.norm() > 1e-3 {
            break Unit::new_normalize(v);
        }
    };
    rr = Rotation3::from_axis_angle(&axis, draw(spec.angle_deg).to_radians()).into_inner() * rr;
    let z = c.z * draw(spec.depth_log).exp();
    let (u, v) = (c.x / c.z * k[0] + draw(spec.shift_px), c.y / c.z * k[1] + draw(spec.shift_px));
    let moved = Vector3::new(u / k[0] * z, v / k[1] * z, z);
    (rr, moved - rr * Vector3::new(0.0, 0.0, cfg.centre_z_mm))
}

/// `ln(z / z')` of the axis point of the true pose `(r, t)` and of the pose `(r', t')`.
fn depth_log(
    cfg: &TiltConfig,
    (r, t): (&Matrix3<f64>, &Vector3<f64>),
    (rp, tp): (&Matrix3<f64>, &Vector3<f64>),
) -> f64 {
    (models::tilt::axis_point(cfg, r, t).z / models::tilt::axis_point(cfg, rp, tp).z).ln()
}

/// What a sample is cut on: the true pose jittered, the frame's predicted pose, or (for
/// the verifier) a hypothesis drawn with the pose `elsewhere` as one of its choices.
#[derive(Clone, Copy)]
enum On<'a> {
    Jittered,
    Predicted(&'a Rt),
    Hypothesis { predicted: Option<&'a Rt>, starts: &'a [Rt], elsewhere: &'a Rt, ctx: &'a VerifyCtx },
}

/// One sample: the strip (planar RGB, 0..1), the true tilt (radians), the depth's log
/// ratio and, on a hypothesis, whether it is right (1) or not (0).
struct Sample {
    strip: Vec<f32>,
    tilt: f32,
    depth: f32,
    verify: Option<f32>,
}

/// One sample of the frame `im`, cut as `on` says.
fn load_sample(
    cfg: &TiltConfig,
    im: &SplitImage,
    on: On,
    aug: &TiltAugment,
    rng: &mut rand_chacha::ChaCha8Rng,
    photometric: bool,
) -> Result<Sample, TrainError> {
    let (rgb, size, r, t) = crate::pose::read_frame(im)?;
    let (r, t) = (Matrix3::from_fn(|i, j| r[i][j]), Vector3::from(t));
    let frame = Frame { rgb: &rgb, width: size.0, height: size.1 };
    let j = aug.jitter(rng);
    let mut verify = None;
    let (s, depth) = match on {
        On::Predicted((rp, tp)) => {
            (models::tilt::strip(cfg, &frame, im.k, rp, tp, Jitter::default()), depth_log(cfg, (&r, &t), (rp, tp)))
        }
        On::Hypothesis { predicted, starts, elsewhere, ctx } => {
            let (rh, th) = hypothesis(cfg, &ctx.spec, (&r, &t), im.k, (predicted, starts, elsewhere), rng);
            let adds = geom::frames::add_errors(&ctx.vertices, (&r, &t), (&rh, &th)).1;
            verify = Some(if adds < ctx.spec.threshold * ctx.diameter { 1.0 } else { 0.0 });
            match models::tilt::strip(cfg, &frame, im.k, &rh, &th, Jitter::default()) {
                Some(s) => (Some(s), depth_log(cfg, (&r, &t), (&rh, &th))),
                // Seen end-on or behind the camera: a jittered sample instead.
                None => {
                    verify = None;
                    (models::tilt::strip(cfg, &frame, im.k, &r, &t, j), (1.0 + j.scale).ln())
                }
            }
        }
        // A strip scaled by 1 + s is the true pose's seen at a depth 1 + s times nearer.
        On::Jittered => (models::tilt::strip(cfg, &frame, im.k, &r, &t, j), (1.0 + j.scale).ln()),
    };
    let mut s = s.ok_or_else(|| TrainError::Invalid(format!("{}: no strip on the pose", im.rgb.display())))?;
    let [w, h] = cfg.strip;
    if photometric {
        crate::seg::photometric(&mut s, w, h, &aug.photometric, rng);
        if rng.random::<f32>() < aug.flip {
            for p in s.chunks_exact_mut(w * h) {
                for y in 0..h / 2 {
                    let (top, bottom) = p.split_at_mut((h - 1 - y) * w);
                    top[y * w..(y + 1) * w].swap_with_slice(&mut bottom[..w]);
                }
            }
        }
    }
    Ok(Sample { strip: s, tilt: models::tilt::tilt_of(cfg, &r, &t) as f32, depth: depth as f32, verify })
}

struct Batch {
    strips: Vec<f32>,
    tilts: Vec<f32>,
    depths: Vec<f32>,
    /// 1 on the verifier's samples, 0 on the reader's.
    on_hypothesis: Vec<f32>,
    /// Whether the hypothesis is right (0 on the reader's samples).
    right: Vec<f32>,
}

impl Batch {
    fn of(samples: Vec<Sample>) -> Self {
        Self {
            tilts: samples.iter().map(|s| s.tilt).collect(),
            depths: samples.iter().map(|s| s.depth).collect(),
            on_hypothesis: samples.iter().map(|s| f32::from(u8::from(s.verify.is_some()))).collect(),
            right: samples.iter().map(|s| s.verify.unwrap_or(0.0)).collect(),
            strips: samples.into_iter().flat_map(|s| s.strip).collect(),
        }
    }
}

fn make_batch(
    cfg: &TiltConfig,
    items: &[Item],
    (seed, batch, step): (u64, usize, usize),
    aug: &TiltAugment,
    (share, verify): (f32, Option<&VerifyCtx>),
) -> Result<Batch, TrainError> {
    let samples: Vec<Sample> = (0..batch)
        .into_par_iter()
        .map(|j| {
            let p = (step * batch + j) as u64;
            let item = &items[index_of(seed, items.len(), p)];
            let mut rng = sample_rng(seed, p);
            let on_pred = rng.random::<f32>() < share;
            let on = match verify {
                // Drawn only where the model verifies, so that readers keep their samples.
                Some(ctx) if rng.random::<f32>() < ctx.spec.share => {
                    let other = &items[index_of(seed ^ 0xE15E_3EE7, items.len(), p)].im;
                    let Some(elsewhere) = truth(other) else {
                        return Err(TrainError::Invalid(format!("{}: no true pose", other.rgb.display())));
                    };
                    return load_sample(
                        cfg,
                        &item.im,
                        On::Hypothesis {
                            predicted: item.any.as_ref(),
                            starts: &item.starts,
                            elsewhere: &elsewhere,
                            ctx,
                        },
                        aug,
                        &mut rng,
                        true,
                    );
                }
                _ => match item.near.as_ref().filter(|_| on_pred) {
                    Some(p) => On::Predicted(p),
                    None => On::Jittered,
                },
            };
            load_sample(cfg, &item.im, on, aug, &mut rng, true)
        })
        .collect::<Result<_, TrainError>>()?;
    Ok(Batch::of(samples))
}

/// `sum(x * m) / max(sum(m), 1)`: the mean of `x` over the samples `m` marks.
fn masked_mean(x: Tensor<1>, m: &Tensor<1>) -> Tensor<1> {
    (x * m.clone()).sum().div(m.clone().sum().clamp_min(1.0))
}

/// The losses of a batch: the weighted sum, the L1 on the tilt, the sign's BCE, the L1 on
/// the depth's log ratio (zero where the model reads no depth) and the verifier's BCE
/// (zero where it does not verify). The reader's over its samples, the verifier's over
/// the hypotheses.
fn losses(net: &TiltNet, b: &Batch, cfg: &TiltConfig, w: &TiltLoss, device: &Device) -> [Tensor<1>; 5] {
    let n = b.tilts.len();
    let [sw, sh] = cfg.strip;
    let x = Tensor::<4>::from_data(TensorData::new(b.strips.clone(), [n, 3, sh, sw]), device);
    let out = net.forward(x);
    let vec = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [n]), device);
    let on_hypothesis = vec(&b.on_hypothesis);
    let reader = on_hypothesis.clone().neg().add_scalar(1.0);
    let bce = |logit: Tensor<1>, y: Tensor<1>| {
        (log_sigmoid(logit.clone()) * y.clone() + log_sigmoid(logit.neg()) * y.neg().add_scalar(1.0)).neg()
    };
    let tilt = out.clone().slice([0..n, 0..1]).reshape([n]);
    let logit = out.clone().slice([0..n, 1..2]).reshape([n]);
    let sign: Vec<f32> = b.tilts.iter().map(|&t| if t > 0.0 { 1.0 } else { 0.0 }).collect();
    let l1 = masked_mean((tilt - vec(&b.tilts)).abs(), &reader);
    let sign_bce = masked_mean(bce(logit, vec(&sign)), &reader);
    let mut total = l1.clone().mul_scalar(w.tilt) + sign_bce.clone().mul_scalar(w.sign);
    let zero = || Tensor::<1>::zeros([1], device);
    let dl1 = if cfg.depth {
        let depth = out.clone().slice([0..n, 2..3]).reshape([n]);
        let dl1 = masked_mean((depth - vec(&b.depths)).abs(), &reader);
        total = total + dl1.clone().mul_scalar(w.depth);
        dl1
    } else {
        zero()
    };
    let vbce = if cfg.verify {
        let i = cfg.outputs() - 1;
        let v = out.slice([0..n, i..i + 1]).reshape([n]);
        let vbce = masked_mean(bce(v, vec(&b.right)), &on_hypothesis);
        total = total + vbce.clone().mul_scalar(w.verify);
        vbce
    } else {
        zero()
    };
    [total, l1, sign_bce, dl1, vbce]
}

/// The weights of the tilt checkpoint in `dir` for a run of `cfg`: an error naming the
/// folder when it is not a tilt checkpoint or its network differs from `cfg`'s but for
/// `verify`. A verifier's last output starts fresh where the checkpoint has none (its
/// weights and bias from `cfg.init`), the other outputs as the checkpoint has them.
fn init_from(dir: &std::path::Path, cfg: &TiltConfig, device: &Device) -> Result<TiltNet, String> {
    let meta: models::checkpoint::Meta<TiltConfig> =
        models::checkpoint::read_meta(dir, "tilt").map_err(|e| format!("init: {e}"))?;
    let have = meta.config;
    if (TiltConfig { verify: cfg.verify, ..have.clone() }) != *cfg || (have.verify && !cfg.verify) {
        return Err(format!(
            "init: {} holds another network than this recipe's ({have:?} against {cfg:?})",
            dir.display()
        ));
    }
    let old = crate::run::init_weights(have.init(device), dir)?;
    if have == *cfg {
        return Ok(old);
    }
    let fresh = cfg.init(device);
    let (h, a, b) = (cfg.hidden, have.outputs(), cfg.outputs());
    let values = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().map_err(|e| format!("init: {e:?}"));
    let (w_old, w_new) =
        (values(old.fc2.weight.val().reshape([h * a]))?, values(fresh.fc2.weight.val().reshape([h * b]))?);
    // `[d_input, d_output]`: row `i` holds input `i`'s weights to every output.
    let w: Vec<f32> =
        w_old.chunks_exact(a).zip(w_new.chunks_exact(b)).flat_map(|(o, n)| o.iter().chain(&n[a..])).copied().collect();
    let bias = |l: &burn::nn::Linear| l.bias.as_ref().map(|b| values(b.val())).transpose();
    let (b_old, b_new) = (bias(&old.fc2)?.ok_or("init: no bias")?, bias(&fresh.fc2)?.ok_or("init: no bias")?);
    let bias: Vec<f32> = b_old.iter().chain(&b_new[a..]).copied().collect();
    let mut fc2 = fresh.fc2;
    fc2.weight = burn::module::Param::from_data(TensorData::new(w, [h, b]), device);
    fc2.bias = Some(burn::module::Param::from_data(TensorData::new(bias, [b]), device));
    Ok(TiltNet { fc2, ..old })
}

/// Trains the reader as `job` says (see the module notes).
pub fn train(job: &Job, device: &Device, progress: &dyn Progress) -> Result<Summary, TrainError> {
    let recipe: TiltRecipe = crate::recipe::read(&job.recipe_path)?;
    recipe.model.check().map_err(|e| TrainError::Recipe(job.recipe_path.clone(), format!("[model]: {e}")))?;
    if let Some(p) = &recipe.predicted
        && !(0.0..=1.0).contains(&p.share)
    {
        return Err(TrainError::Recipe(
            job.recipe_path.clone(),
            format!("[predicted] share must be between 0 and 1, not {}", p.share),
        ));
    }
    recipe.data.only_one(&job.recipe_path)?;
    let data = crate::recipe::data_dir(&recipe.data.dir, job.data.as_deref());
    let cfg = recipe.model.clone();
    let min_visib = recipe.augment.min_visib;
    let items = usable(&cfg, formats::bop::read_split(&data, &recipe.data.train)?, min_visib);
    let val = usable(&cfg, formats::bop::read_split(&data, &recipe.data.val)?, min_visib);
    if items.is_empty() {
        return Err(TrainError::Invalid(format!(
            "{}: no training image with the tool at least {min_visib} visible",
            data.join(&recipe.data.train).display()
        )));
    }
    let items = with_predictions(&cfg, items, recipe.predicted.as_ref())?;
    let share = recipe.predicted.as_ref().map_or(0.0, |p| p.share);
    let verify = verify_ctx(&recipe, &data).map_err(|e| TrainError::Recipe(job.recipe_path.clone(), e))?;
    let items = with_starts(items, verify.as_ref().map(|v| &v.spec))?;
    let (ad, mut net, mut trainer) = crate::run::Trainer::begin(job, &recipe, &cfg, device, progress)?;
    let (start, end, total) = (trainer.start, trainer.end, trainer.total);
    let rx = {
        let (cfg, items, aug, verify) = (cfg.clone(), items.clone(), recipe.augment.clone(), verify.clone());
        let (seed, batch) = (recipe.seed, recipe.schedule.batch);
        prefetch(start, end, 3, move |step| {
            make_batch(&cfg, &items, (seed, batch, step), &aug, (share, verify.as_ref()))
        })
    };
    for step in start..end {
        let b = rx.recv().map_err(|_| TrainError::Invalid("the data loader stopped".into()))??;
        ad.seed(recipe.seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let [loss, l1, bce, dl1, vbce] = losses(&net, &b, &cfg, &recipe.loss, &ad);
        let lr = recipe.optim.lr_at(step, total);
        let mut vals = vec![("total", scalar(&loss)), ("tilt_l1", scalar(&l1)), ("sign_bce", scalar(&bce))];
        if cfg.depth {
            vals.push(("depth_l1", scalar(&dl1)));
        }
        if cfg.verify {
            vals.push(("verify_bce", scalar(&vbce)));
        }
        net = trainer.step((step, lr), (net, loss), &vals, |n| {
            validate(&n.valid(), &cfg, &val, &recipe, verify.as_ref(), device)
        })?;
    }
    let (log, finished) = trainer.finish();
    if finished {
        crate::write_checkpoint(&job.out, "tilt", &cfg, &net.valid(), &job.recipe_path, &log)?;
    }
    Ok(Summary { steps: end, finished, log })
}

/// The verifier's samples' context where the recipe's model verifies: an error where
/// `model.verify` and `[verify]` disagree or a share is out of 0..1.
fn verify_ctx(recipe: &TiltRecipe, data: &std::path::Path) -> Result<Option<VerifyCtx>, String> {
    let spec = match (&recipe.verify, recipe.model.verify) {
        (None, false) => return Ok(None),
        (Some(spec), true) => spec.clone(),
        (None, true) => return Err("model.verify needs a [verify] section".into()),
        (Some(_), false) => return Err("[verify] needs model.verify = true".into()),
    };
    let shares = [
        ("share", spec.share),
        ("predicted", spec.predicted),
        ("starts", spec.starts),
        ("elsewhere", spec.elsewhere),
        ("reversed", spec.reversed),
    ];
    if let Some((name, v)) = shares.iter().find(|(_, v)| !(0.0..=1.0).contains(v)) {
        return Err(format!("[verify] {name} must be between 0 and 1, not {v}"));
    }
    if spec.predicted + spec.starts + spec.elsewhere + spec.reversed > 1.0 {
        return Err("[verify] predicted + starts + elsewhere + reversed must be at most 1".into());
    }
    if spec.starts > 0.0 && spec.starts_train.is_none() {
        return Err("[verify] starts needs starts_train, the pose results of predict-pose --all-starts".into());
    }
    if spec.threshold.is_nan() || spec.threshold <= 0.0 {
        return Err(format!("[verify] threshold must be positive, not {}", spec.threshold));
    }
    let obj = crate::pose::Object::read(data).map_err(|e| e.to_string())?;
    Ok(Some(VerifyCtx { spec, vertices: obj.scoring_vertices(), diameter: obj.diameter }))
}

/// The sign's accuracy on the frames tilted over 10 degrees and the mean tilt error
/// (degrees) on the first `val_images` usable validation frames, jittered from the seed;
/// where the model verifies, also its accuracy and AUC on a hypothesis drawn on each of
/// them (the next frame's truth as the pose elsewhere; no predicted poses).
fn validate(
    net: &TiltNet,
    cfg: &TiltConfig,
    val: &[SplitImage],
    recipe: &TiltRecipe,
    verify: Option<&VerifyCtx>,
    device: &Device,
) -> Result<serde_json::Map<String, serde_json::Value>, TrainError> {
    let n = recipe.schedule.val_images.min(val.len());
    let sample = |i: usize, hypothesis: bool| {
        let mut rng = sample_rng(recipe.seed ^ 0x7A11_0FF5 ^ u64::from(hypothesis), i as u64);
        let on = match verify.filter(|_| hypothesis) {
            Some(ctx) => {
                let other = &val[(i + 1) % n];
                let elsewhere = truth(other)
                    .ok_or_else(|| TrainError::Invalid(format!("{}: no true pose", other.rgb.display())))?;
                return load_sample(
                    cfg,
                    &val[i],
                    On::Hypothesis { predicted: None, starts: &[], elsewhere: &elsewhere, ctx },
                    &recipe.augment,
                    &mut rng,
                    false,
                );
            }
            None => On::Jittered,
        };
        load_sample(cfg, &val[i], on, &recipe.augment, &mut rng, false)
    };
    let samples: Vec<Sample> = (0..n).into_par_iter().map(|i| sample(i, false)).collect::<Result<_, TrainError>>()?;
    let hypotheses: Vec<Sample> = if verify.is_some() {
        (0..n).into_par_iter().map(|i| sample(i, true)).collect::<Result<_, TrainError>>()?
    } else {
        Vec::new()
    };
    let [w, h] = cfg.strip;
    let outs = cfg.outputs();
    let forward = |set: &[Sample]| -> Result<Vec<f32>, TrainError> {
        let mut all = Vec::with_capacity(set.len() * outs);
        for chunk in set.chunks(32) {
            let x: Vec<f32> = chunk.iter().flat_map(|s| s.strip.iter().copied()).collect();
            let out = net.forward(Tensor::<4>::from_data(TensorData::new(x, [chunk.len(), 3, h, w]), device));
            all.extend(out.into_data().try_to_vec::<f32>().map_err(|e| TrainError::Invalid(format!("{e:?}")))?);
        }
        Ok(all)
    };
    let (mut tilted, mut right, mut err, mut derr) = (0usize, 0usize, 0.0, 0.0);
    for (s, o) in samples.iter().zip(forward(&samples)?.chunks_exact(outs)) {
        err += f64::from((o[0] - s.tilt).abs()).to_degrees();
        if cfg.depth {
            derr += f64::from((o[2] - s.depth).abs());
        }
        if s.tilt.abs() > 10f32.to_radians() {
            tilted += 1;
            right += usize::from((o[1] > 0.0) == (s.tilt > 0.0));
        }
    }
    let mut m = serde_json::Map::new();
    m.insert("sign_accuracy".into(), serde_json::json!(right as f64 / tilted.max(1) as f64));
    m.insert("tilt_error_deg".into(), serde_json::json!(err / n.max(1) as f64));
    if cfg.depth {
        m.insert("depth_error_log".into(), serde_json::json!(derr / n.max(1) as f64));
    }
    if verify.is_some() {
        let scored: Vec<(f32, bool)> = hypotheses
            .iter()
            .zip(forward(&hypotheses)?.chunks_exact(outs))
            .filter_map(|(s, o)| Some((o[outs - 1], s.verify? > 0.5)))
            .collect();
        let acc = scored.iter().filter(|(v, y)| (*v > 0.0) == *y).count() as f64 / scored.len().max(1) as f64;
        m.insert("verify_accuracy".into(), serde_json::json!(acc));
        m.insert("verify_auc".into(), serde_json::json!(auc(&scored)));
        let pos = scored.iter().filter(|s| s.1).count();
        m.insert("verify_right_share".into(), serde_json::json!(pos as f64 / scored.len().max(1) as f64));
    }
    m.insert("frames".into(), serde_json::json!(n));
    Ok(m)
}

/// The area under the ROC curve of `(score, label)` pairs: the chance that a right one
/// scores above a wrong one (ties half); 0.5 where either kind is missing.
fn auc(scored: &[(f32, bool)]) -> f64 {
    let (mut wins, mut pairs) = (0.0, 0usize);
    for (a, _) in scored.iter().filter(|s| s.1) {
        for (b, _) in scored.iter().filter(|s| !s.1) {
            pairs += 1;
            wins += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    if pairs == 0 { 0.5 } else { wins / pairs as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A jitter of 3 px, 3 degrees and 4 %, no wide scales, no photometric change.
    fn narrow() -> TiltAugment {
        TiltAugment {
            shift_px: 3.0,
            angle_deg: 3.0,
            scale: 0.04,
            wide_share: 0.0,
            wide_scale_log: 0.0,
            flip: 0.5,
            min_visib: 0.3,
            photometric: crate::seg::Photometric::NONE,
        }
    }

    #[test]
    fn the_jitter_stays_within_its_bounds_and_follows_the_seed() {
        let aug = narrow();
        for p in 0..200 {
            let j = aug.jitter(&mut sample_rng(4, p));
            assert!(j.dx.abs() <= 3.0 && j.dy.abs() <= 3.0 && j.angle.abs() <= 3f64.to_radians());
            assert!(j.scale.abs() <= 0.04);
            assert_eq!(j, aug.jitter(&mut sample_rng(4, p)));
        }
    }

    #[test]
    fn the_wide_scales_reach_their_log_bounds_on_their_share() {
        let narrow = narrow();
        let aug = TiltAugment { wide_share: 0.25, wide_scale_log: 0.7, ..narrow.clone() };
        let (mut wide, mut far, mut near) = (0, 0, 0);
        for p in 0..2000 {
            let j = aug.jitter(&mut sample_rng(4, p));
            let l = (1.0 + j.scale).ln();
            assert!(l.abs() <= 0.7 + 1e-12, "{l}");
            wide += usize::from(j.scale.abs() > 0.04);
            far += usize::from(l > 0.5);
            near += usize::from(l < -0.5);
            // The shift and the turn are drawn first, as without the wide scales.
            let n = narrow.jitter(&mut sample_rng(4, p));
            assert_eq!((j.dx, j.dy, j.angle), (n.dx, n.dy, n.angle));
        }
        // A quarter drawn wide, most of those (94 %) beyond the narrow bound.
        assert!((400..=540).contains(&wide), "{wide}");
        assert!(far > 50 && near > 50, "{far} {near}");
    }

    fn spec() -> VerifySpec {
        VerifySpec {
            share: 0.5,
            predicted: 0.0,
            starts: 0.0,
            starts_train: None,
            elsewhere: 0.0,
            reversed: 0.0,
            shift_px: 20.0,
            angle_deg: 30.0,
            depth_log: 0.2,
            threshold: 0.1,
        }
    }

    /// The tool 400 mm in front of the camera, its axis across the image, tilted 20 degrees.
    fn truth_pose() -> Rt {
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 70f64.to_radians()).into_inner();
        (r, Vector3::new(-30.0, 10.0, 400.0))
    }

    #[test]
    fn hypotheses_stay_within_their_bounds_follow_the_seed_and_turn_end_for_end() {
        let cfg = TiltConfig::cpu();
        let k = [615.0, 615.0, 320.0, 240.0];
        let (r, t) = truth_pose();
        let c = models::tilt::axis_point(&cfg, &r, &t);
        let px = |p: &Vector3<f64>| nalgebra::Vector2::new(p.x / p.z * k[0], p.y / p.z * k[1]);
        let elsewhere = (Matrix3::identity(), Vector3::new(50.0, 0.0, 300.0));
        let predicted = (r, t + Vector3::new(1.0, 2.0, 3.0));
        let (mut big, mut small) = (0, 0);
        for p in 0..300 {
            let h = hypothesis(&cfg, &spec(), (&r, &t), k, (Some(&predicted), &[], &elsewhere), &mut sample_rng(9, p));
            assert_eq!(
                h,
                hypothesis(&cfg, &spec(), (&r, &t), k, (Some(&predicted), &[], &elsewhere), &mut sample_rng(9, p))
            );
            let ch = models::tilt::axis_point(&cfg, &h.0, &h.1);
            let d = px(&ch) - px(&c);
            assert!(d.x.abs() <= 20.0 + 1e-9 && d.y.abs() <= 20.0 + 1e-9, "{d}");
            assert!((ch.z / c.z).ln().abs() <= 0.2 + 1e-9);
            let turn = Rotation3::from_matrix(&(h.0 * r.transpose())).angle().to_degrees();
            assert!(turn <= 30.0 + 1e-6, "{turn}");
            // A rotation still.
            assert!((h.0.transpose() * h.0 - Matrix3::identity()).abs().max() < 1e-9 && h.0.determinant() > 0.0);
            big += usize::from(turn > 15.0);
            small += usize::from(turn < 5.0);
        }
        // Mostly small, now and then near the bound (u |u|: a quarter beyond half of it).
        assert!(small > 100 && big > 30, "{small} {big}");
        // The shares pick the predicted pose, the pose elsewhere and the reversed truth.
        let all = |s: VerifySpec, p: u64| {
            hypothesis(&cfg, &s, (&r, &t), k, (Some(&predicted), &[], &elsewhere), &mut sample_rng(9, p))
        };
        assert_eq!(all(VerifySpec { predicted: 1.0, ..spec() }, 0), predicted);
        assert_eq!(all(VerifySpec { elsewhere: 1.0, ..spec() }, 0), elsewhere);
        // Without a predicted pose the draw falls to the pose elsewhere.
        let h = hypothesis(
            &cfg,
            &VerifySpec { predicted: 1.0, ..spec() },
            (&r, &t),
            k,
            (None, &[], &elsewhere),
            &mut sample_rng(9, 0),
        );
        assert_eq!(h, elsewhere);
        // The starts' share draws each of the frame's starts, and the pose elsewhere where
        // it has none.
        let starts = [(r, t + Vector3::new(5.0, 0.0, 0.0)), (r, t + Vector3::new(0.0, 5.0, 0.0))];
        let on_starts = VerifySpec { starts: 1.0, ..spec() };
        let drawn: Vec<Rt> = (0..40)
            .map(|p| {
                hypothesis(
                    &cfg,
                    &on_starts,
                    (&r, &t),
                    k,
                    (Some(&predicted), &starts, &elsewhere),
                    &mut sample_rng(9, p),
                )
            })
            .collect();
        assert!(drawn.iter().all(|h| starts.contains(h)));
        assert!(starts.iter().all(|s| drawn.contains(s)));
        let h = hypothesis(&cfg, &on_starts, (&r, &t), k, (Some(&predicted), &[], &elsewhere), &mut sample_rng(9, 0));
        assert_eq!(h, elsewhere);
        let still = VerifySpec { reversed: 1.0, shift_px: 0.0, angle_deg: 0.0, depth_log: 0.0, ..spec() };
        let (rr, tr) = all(still, 0);
        // The axis point stays; the axis's image turns half round.
        assert!((models::tilt::axis_point(&cfg, &rr, &tr) - c).norm() < 1e-9);
        let tip = |r: &Matrix3<f64>, t: &Vector3<f64>| px(&(r * Vector3::new(0.0, 0.0, 150.0) + t)) - px(&c);
        let (a, b) = (tip(&r, &t), tip(&rr, &tr));
        assert!(a.normalize().dot(&b.normalize()) < -0.999, "{a} {b}");
    }

    #[test]
    fn the_auc_counts_right_over_wrong_pairs() {
        assert_eq!(auc(&[(2.0, true), (1.0, false)]), 1.0);
        assert_eq!(auc(&[(0.0, true), (1.0, false)]), 0.0);
        // 2 right x 2 wrong: (3 > 1, 3 > 2, 1 = 1 half, 1 < 2) = 2.5 of 4.
        assert_eq!(auc(&[(3.0, true), (1.0, true), (1.0, false), (2.0, false)]), 0.625);
        assert_eq!(auc(&[(3.0, true)]), 0.5);
    }

    #[test]
    fn a_masked_mean_averages_the_marked_samples_only() {
        let device = Device::flex();
        let x = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 10.0, 3.0], [3]), &device);
        let m = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 0.0, 1.0], [3]), &device);
        assert_eq!(scalar(&masked_mean(x.clone(), &m)), 2.0);
        // None marked: zero, not a division by zero.
        assert_eq!(scalar(&masked_mean(x, &Tensor::<1>::zeros([3], &device))), 0.0);
    }
}
