//! `toolchain train tilt`: the tilt reader (`models::tilt`) on render-tool's BOP renders.
//!
//! A sample is a strip cut along the true pose's projected axis, displaced by a jitter
//! drawn as large as the silhouette refinement's errors (the pose the reader is given at
//! inference): `shift_px` pixels in the frame, `angle_deg` about the axis point and
//! `scale` of the depth. Then photometric augmentation (as the segmentation's) and, with
//! `flip` probability, the strip mirrored across the axis (the view mirrored in the plane
//! of the axis and the ray: the tilt is unchanged). Frames where the tool is less than
//! `min_visib` visible are left out, as are those seen end-on.
//!
//! Losses: L1 on the tilt in radians (`loss.tilt`) and the binary cross-entropy of the
//! sign's logit (`loss.sign`). Validation: on the first `val_images` usable frames of the
//! validation split, with the same kind of jitter drawn from the seed, the share of those
//! tilted more than 10 degrees whose sign is right and the mean tilt error in degrees.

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
}

/// Loss weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltLoss {
    /// L1 on the tilt, radians.
    pub tilt: f32,
    /// Binary cross-entropy of the sign's logit.
    pub sign: f32,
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
        Jitter {
            dx: sym(self.shift_px),
            dy: sym(self.shift_px),
            angle: sym(self.angle_deg).to_radians(),
            scale: sym(self.scale),
        }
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

/// One sample: the strip (planar RGB, 0..1) and the true tilt, radians.
fn load_sample(
    cfg: &TiltConfig,
    im: &SplitImage,
    aug: &TiltAugment,
    rng: &mut rand_chacha::ChaCha8Rng,
    photometric: bool,
) -> Result<(Vec<f32>, f32), TrainError> {
    let (rgb, size, r, t) = crate::pose::read_frame(im)?;
    let (r, t) = (Matrix3::from_fn(|i, j| r[i][j]), Vector3::from(t));
    let frame = Frame { rgb: &rgb, width: size.0, height: size.1 };
    let j = aug.jitter(rng);
    let mut s = models::tilt::strip(cfg, &frame, im.k, &r, &t, j)
        .ok_or_else(|| TrainError::Invalid(format!("{}: no strip on the true pose", im.rgb.display())))?;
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
    Ok((s, models::tilt::tilt_of(cfg, &r, &t) as f32))
}

struct Batch {
    strips: Vec<f32>,
    tilts: Vec<f32>,
}

fn make_batch(
    cfg: &TiltConfig,
    items: &[SplitImage],
    (seed, batch, step): (u64, usize, usize),
    aug: &TiltAugment,
) -> Result<Batch, TrainError> {
    let samples: Vec<(Vec<f32>, f32)> = (0..batch)
        .into_par_iter()
        .map(|j| {
            let p = (step * batch + j) as u64;
            let im = &items[index_of(seed, items.len(), p)];
            load_sample(cfg, im, aug, &mut sample_rng(seed, p), true)
        })
        .collect::<Result<_, TrainError>>()?;
    let tilts = samples.iter().map(|s| s.1).collect();
    Ok(Batch { strips: samples.into_iter().flat_map(|s| s.0).collect(), tilts })
}

/// The losses of a batch: the weighted sum, the L1 on the tilt and the sign's BCE.
fn losses(net: &TiltNet, b: &Batch, cfg: &TiltConfig, w: &TiltLoss, device: &Device) -> [Tensor<1>; 3] {
    let n = b.tilts.len();
    let [sw, sh] = cfg.strip;
    let x = Tensor::<4>::from_data(TensorData::new(b.strips.clone(), [n, 3, sh, sw]), device);
    let out = net.forward(x);
    let tilt = out.clone().slice([0..n, 0..1]).reshape([n]);
    let logit = out.slice([0..n, 1..2]).reshape([n]);
    let target = Tensor::<1>::from_data(TensorData::new(b.tilts.clone(), [n]), device);
    let sign: Vec<f32> = b.tilts.iter().map(|&t| if t > 0.0 { 1.0 } else { 0.0 }).collect();
    let sign = Tensor::<1>::from_data(TensorData::new(sign, [n]), device);
    let l1 = (tilt - target).abs().mean();
    let bce = (log_sigmoid(logit.clone()) * sign.clone() + log_sigmoid(logit.neg()) * sign.neg().add_scalar(1.0))
        .mean()
        .neg();
    let total = l1.clone().mul_scalar(w.tilt) + bce.clone().mul_scalar(w.sign);
    [total, l1, bce]
}

/// Trains the reader as `job` says (see the module notes).
pub fn train(job: &Job, device: &Device, progress: &dyn Progress) -> Result<Summary, TrainError> {
    let recipe: TiltRecipe = crate::recipe::read(&job.recipe_path)?;
    recipe.model.check().map_err(|e| TrainError::Recipe(job.recipe_path.clone(), format!("[model]: {e}")))?;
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
        prefetch(start, end, 3, move |step| make_batch(&cfg, &items, (seed, batch, step), &aug))
    };
    progress.start(start, total);
    let mut ledger = crate::run::Ledger::new(&pending);
    for step in start..end {
        let b = rx.recv().map_err(|_| TrainError::Invalid("the data loader stopped".into()))??;
        ad.seed(recipe.seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let [loss, l1, bce] = losses(&net, &b, &cfg, &recipe.loss, &ad);
        let lr = recipe.optim.lr_at(step, total);
        let vals = [("total", scalar(&loss)), ("tilt_l1", scalar(&l1)), ("sign_bce", scalar(&bce))];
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
    let samples: Vec<(Vec<f32>, f32)> = val[..n]
        .par_iter()
        .enumerate()
        .map(|(i, im)| {
            let mut rng = sample_rng(recipe.seed ^ 0x7A11_0FF5, i as u64);
            load_sample(cfg, im, &recipe.augment, &mut rng, false)
        })
        .collect::<Result<_, TrainError>>()?;
    let [w, h] = cfg.strip;
    let (mut tilted, mut right, mut err) = (0usize, 0usize, 0.0);
    for chunk in samples.chunks(32) {
        let x: Vec<f32> = chunk.iter().flat_map(|s| s.0.iter().copied()).collect();
        let out = net.forward(Tensor::<4>::from_data(TensorData::new(x, [chunk.len(), 3, h, w]), device));
        let v = out.into_data().try_to_vec::<f32>().map_err(|e| TrainError::Invalid(format!("{e:?}")))?;
        for (s, o) in chunk.iter().zip(v.chunks_exact(2)) {
            err += f64::from((o[0] - s.1).abs()).to_degrees();
            if s.1.abs() > 10f32.to_radians() {
                tilted += 1;
                right += usize::from((o[1] > 0.0) == (s.1 > 0.0));
            }
        }
    }
    let mut m = serde_json::Map::new();
    m.insert("sign_accuracy".into(), serde_json::json!(right as f64 / tilted.max(1) as f64));
    m.insert("tilt_error_deg".into(), serde_json::json!(err / n.max(1) as f64));
    m.insert("frames".into(), serde_json::json!(n));
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_jitter_stays_within_its_bounds_and_follows_the_seed() {
        let aug = TiltAugment {
            shift_px: 3.0,
            angle_deg: 3.0,
            scale: 0.04,
            flip: 0.5,
            min_visib: 0.3,
            brightness: 0.0,
            contrast: 0.0,
            colour: 0.0,
            gamma: 0.0,
            blur: 0.0,
            noise: 0.0,
        };
        for p in 0..200 {
            let j = aug.jitter(&mut sample_rng(4, p));
            assert!(j.dx.abs() <= 3.0 && j.dy.abs() <= 3.0 && j.angle.abs() <= 3f64.to_radians());
            assert!(j.scale.abs() <= 0.04);
            assert_eq!(j, aug.jitter(&mut sample_rng(4, p)));
        }
    }
}
