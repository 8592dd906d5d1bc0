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

use crate::data::{index_of, prefetch, sample_rng};
use crate::recipe::{DataSpec, Optim, Schedule};
use crate::run::Run;
use crate::{Job, Progress, Summary, TrainError, scalar};
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::log_sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use formats::bop::SplitImage;
use geom::silhouette::Frame;
use models::tilt::{Jitter, TiltConfig, TiltNet};
use nalgebra::{Matrix3, Vector3};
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
    /// Brightness gain `exp(U(-b, b))`.
    pub brightness: f32,
    /// Contrast `exp(U(-c, c))`.
    pub contrast: f32,
    /// Per-channel gain `exp(U(-c, c))`.
    pub colour: f32,
    /// Gamma `exp(U(-g, g))`.
    pub gamma: f32,
    /// Probability of a 3x3 blur.
    pub blur: f32,
    /// Gaussian noise sigma `U(0, s)`.
    pub noise: f32,
}

impl TiltAugment {
    fn photometric(&self) -> crate::seg::Augment {
        crate::seg::Augment {
            brightness: self.brightness,
            contrast: self.contrast,
            colour: self.colour,
            gamma: self.gamma,
            blur: self.blur,
            noise: self.noise,
            flip: false,
        }
    }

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

/// A frame to train on, with its predicted pose where [`Predicted`] gives a usable one.
type Item = (SplitImage, Option<Rt>);

/// The usable predicted pose of every frame in `items` (see [`Predicted`]); the pose
/// results file is an error naming it where it cannot be read.
fn with_predictions(cfg: &TiltConfig, items: Vec<SplitImage>, p: Option<&Predicted>) -> Result<Vec<Item>, TrainError> {
    let Some(p) = p else { return Ok(items.into_iter().map(|im| (im, None)).collect()) };
    let path = std::path::Path::new(&p.train);
    let results: Vec<formats::bop::PoseResult> = formats::io::read_json(path)?;
    let poses: std::collections::HashMap<(u32, u32), &formats::bop::PoseResult> =
        results.iter().filter(|r| r.obj_id == 1).map(|r| ((r.scene_id, r.im_id), r)).collect();
    let mut found = 0;
    let out: Vec<Item> = items
        .into_iter()
        .map(|im| {
            let pose = poses.get(&(im.scene_id, im.im_id)).and_then(|q| {
                found += 1;
                let (rp, tp) = (Matrix3::from_row_slice(&q.r), Vector3::from(q.t));
                let (r, t) = truth(&im)?;
                let (g0, g1) = (
                    models::tilt::strip_geometry(cfg, im.k, &r, &t)?,
                    models::tilt::strip_geometry(cfg, im.k, &rp, &tp)?,
                );
                let close = (g1.0 - g0.0).norm() <= p.max_shift_px
                    && g1.1.angle(&g0.1).to_degrees() <= p.max_angle_deg
                    && depth_log(cfg, (&r, &t), (&rp, &tp)).abs() <= p.max_depth_log;
                close.then_some((rp, tp))
            });
            (im, pose)
        })
        .collect();
    if found == 0 {
        return Err(TrainError::Invalid(format!("{}: no pose result for any training frame", path.display())));
    }
    Ok(out)
}

/// `ln(z / z')` of the axis point of the true pose `(r, t)` and of the pose `(r', t')`.
fn depth_log(
    cfg: &TiltConfig,
    (r, t): (&Matrix3<f64>, &Vector3<f64>),
    (rp, tp): (&Matrix3<f64>, &Vector3<f64>),
) -> f64 {
    (models::tilt::axis_point(cfg, r, t).z / models::tilt::axis_point(cfg, rp, tp).z).ln()
}

/// One sample: the strip (planar RGB, 0..1), the true tilt (radians) and the depth's log
/// ratio, cut on the predicted pose `pred` where given, else on the true pose jittered.
fn load_sample(
    cfg: &TiltConfig,
    (im, pred): (&SplitImage, Option<&Rt>),
    aug: &TiltAugment,
    rng: &mut rand_chacha::ChaCha8Rng,
    photometric: bool,
) -> Result<(Vec<f32>, f32, f32), TrainError> {
    let (rgb, size, r, t) = crate::pose::read_frame(im)?;
    let (r, t) = (Matrix3::from_fn(|i, j| r[i][j]), Vector3::from(t));
    let frame = Frame { rgb: &rgb, width: size.0, height: size.1 };
    let j = aug.jitter(rng);
    let (s, depth) = match pred {
        Some((rp, tp)) => {
            (models::tilt::strip(cfg, &frame, im.k, rp, tp, Jitter::default()), depth_log(cfg, (&r, &t), (rp, tp)))
        }
        // A strip scaled by 1 + s is the true pose's seen at a depth 1 + s times nearer.
        None => (models::tilt::strip(cfg, &frame, im.k, &r, &t, j), (1.0 + j.scale).ln()),
    };
    let mut s = s.ok_or_else(|| TrainError::Invalid(format!("{}: no strip on the pose", im.rgb.display())))?;
    let [w, h] = cfg.strip;
    if photometric {
        crate::seg::photometric(&mut s, w, h, &aug.photometric(), rng);
        if rng.random::<f32>() < aug.flip {
            for p in s.chunks_exact_mut(w * h) {
                for y in 0..h / 2 {
                    let (top, bottom) = p.split_at_mut((h - 1 - y) * w);
                    top[y * w..(y + 1) * w].swap_with_slice(&mut bottom[..w]);
                }
            }
        }
    }
    Ok((s, models::tilt::tilt_of(cfg, &r, &t) as f32, depth as f32))
}

struct Batch {
    strips: Vec<f32>,
    tilts: Vec<f32>,
    depths: Vec<f32>,
}

fn make_batch(
    cfg: &TiltConfig,
    items: &[Item],
    (seed, batch, step): (u64, usize, usize),
    aug: &TiltAugment,
    share: f32,
) -> Result<Batch, TrainError> {
    let samples: Vec<(Vec<f32>, f32, f32)> = (0..batch)
        .into_par_iter()
        .map(|j| {
            let p = (step * batch + j) as u64;
            let (im, pred) = &items[index_of(seed, items.len(), p)];
            let mut rng = sample_rng(seed, p);
            let on_pred = rng.random::<f32>() < share;
            load_sample(cfg, (im, pred.as_ref().filter(|_| on_pred)), aug, &mut rng, true)
        })
        .collect::<Result<_, TrainError>>()?;
    let tilts = samples.iter().map(|s| s.1).collect();
    let depths = samples.iter().map(|s| s.2).collect();
    Ok(Batch { strips: samples.into_iter().flat_map(|s| s.0).collect(), tilts, depths })
}

/// The losses of a batch: the weighted sum, the L1 on the tilt, the sign's BCE and the L1
/// on the depth's log ratio (zero where the model reads no depth).
fn losses(net: &TiltNet, b: &Batch, cfg: &TiltConfig, w: &TiltLoss, device: &Device) -> [Tensor<1>; 4] {
    let n = b.tilts.len();
    let [sw, sh] = cfg.strip;
    let x = Tensor::<4>::from_data(TensorData::new(b.strips.clone(), [n, 3, sh, sw]), device);
    let out = net.forward(x);
    let tilt = out.clone().slice([0..n, 0..1]).reshape([n]);
    let logit = out.clone().slice([0..n, 1..2]).reshape([n]);
    let target = Tensor::<1>::from_data(TensorData::new(b.tilts.clone(), [n]), device);
    let sign: Vec<f32> = b.tilts.iter().map(|&t| if t > 0.0 { 1.0 } else { 0.0 }).collect();
    let sign = Tensor::<1>::from_data(TensorData::new(sign, [n]), device);
    let l1 = (tilt - target).abs().mean();
    let bce = (log_sigmoid(logit.clone()) * sign.clone() + log_sigmoid(logit.neg()) * sign.neg().add_scalar(1.0))
        .mean()
        .neg();
    let total = l1.clone().mul_scalar(w.tilt) + bce.clone().mul_scalar(w.sign);
    if !cfg.depth {
        return [total, l1, bce, Tensor::<1>::zeros([1], device)];
    }
    let depth = out.slice([0..n, 2..3]).reshape([n]);
    let target = Tensor::<1>::from_data(TensorData::new(b.depths.clone(), [n]), device);
    let dl1 = (depth - target).abs().mean();
    [total + dl1.clone().mul_scalar(w.depth), l1, bce, dl1]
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
    let recipe_toml = toml::to_string(&recipe).map_err(|e| TrainError::Invalid(e.to_string()))?;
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
    let ad = device.clone().autodiff();
    ad.seed(recipe.seed);
    let run = Run::new(&job.runs, "tilt");
    let fresh: (_, ModuleOptimizer) = (cfg.init(&ad), recipe.optim.adam());
    let (mut net, mut optim, resumed) = run.begin(job, &recipe_toml, fresh, &ad)?;
    let (start, mut log, pending) = (resumed.step, resumed.log, resumed.pending);
    let total = recipe.schedule.steps;
    let end = crate::run::end_step(job, start, total)?;
    let rx = {
        let (cfg, items, aug) = (cfg.clone(), items.clone(), recipe.augment.clone());
        let (seed, batch) = (recipe.seed, recipe.schedule.batch);
        prefetch(start, end, 3, move |step| make_batch(&cfg, &items, (seed, batch, step), &aug, share))
    };
    progress.start(start, total);
    let mut ledger = crate::run::Ledger::new(&pending);
    for step in start..end {
        let b = rx.recv().map_err(|_| TrainError::Invalid("the data loader stopped".into()))??;
        ad.seed(recipe.seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let [loss, l1, bce, dl1] = losses(&net, &b, &cfg, &recipe.loss, &ad);
        let lr = recipe.optim.lr_at(step, total);
        let mut vals = vec![("total", scalar(&loss)), ("tilt_l1", scalar(&l1)), ("sign_bce", scalar(&bce))];
        if cfg.depth {
            vals.push(("depth_l1", scalar(&dl1)));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(lr, net, grads);
        ledger.add(&vals);
        let done = step + 1;
        progress.step(done, vals[0].1, lr);
        run.after_step(
            (done, end, total),
            (lr, &recipe.schedule),
            (&mut ledger, &mut log),
            (&net, &optim, &recipe_toml),
            || validate(&net.valid(), &cfg, &val, &recipe, device),
        )?;
    }
    progress.finish();
    let finished = end == total;
    if finished {
        crate::write_checkpoint(&job.out, "tilt", &cfg, &net.valid(), &job.recipe_path, &log)?;
    }
    Ok(Summary { steps: end, finished, log })
}

/// The sign's accuracy on the frames tilted over 10 degrees and the mean tilt error
/// (degrees) on the first `val_images` usable validation frames, jittered from the seed.
fn validate(
    net: &TiltNet,
    cfg: &TiltConfig,
    val: &[SplitImage],
    recipe: &TiltRecipe,
    device: &Device,
) -> Result<serde_json::Map<String, serde_json::Value>, TrainError> {
    let n = recipe.schedule.val_images.min(val.len());
    let samples: Vec<(Vec<f32>, f32, f32)> = val[..n]
        .par_iter()
        .enumerate()
        .map(|(i, im)| {
            let mut rng = sample_rng(recipe.seed ^ 0x7A11_0FF5, i as u64);
            load_sample(cfg, (im, None), &recipe.augment, &mut rng, false)
        })
        .collect::<Result<_, TrainError>>()?;
    let [w, h] = cfg.strip;
    let outs = cfg.outputs();
    let (mut tilted, mut right, mut err, mut derr) = (0usize, 0usize, 0.0, 0.0);
    for chunk in samples.chunks(32) {
        let x: Vec<f32> = chunk.iter().flat_map(|s| s.0.iter().copied()).collect();
        let out = net.forward(Tensor::<4>::from_data(TensorData::new(x, [chunk.len(), 3, h, w]), device));
        let v = out.into_data().try_to_vec::<f32>().map_err(|e| TrainError::Invalid(format!("{e:?}")))?;
        for (s, o) in chunk.iter().zip(v.chunks_exact(outs)) {
            err += f64::from((o[0] - s.1).abs()).to_degrees();
            if cfg.depth {
                derr += f64::from((o[2] - s.2).abs());
            }
            if s.1.abs() > 10f32.to_radians() {
                tilted += 1;
                right += usize::from((o[1] > 0.0) == (s.1 > 0.0));
            }
        }
    }
    let mut m = serde_json::Map::new();
    m.insert("sign_accuracy".into(), serde_json::json!(right as f64 / tilted.max(1) as f64));
    m.insert("tilt_error_deg".into(), serde_json::json!(err / n.max(1) as f64));
    if cfg.depth {
        m.insert("depth_error_log".into(), serde_json::json!(derr / n.max(1) as f64));
    }
    m.insert("frames".into(), serde_json::json!(n));
    Ok(m)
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
            brightness: 0.0,
            contrast: 0.0,
            colour: 0.0,
            gamma: 0.0,
            blur: 0.0,
            noise: 0.0,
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
}
