//! `toolchain train seg`: the segmentation + keypoint network on gen-soles data.
//!
//! Losses: binary cross-entropy on the full-resolution mask logits and on the coarse
//! (1/4) logits against the area-averaged target, a soft Dice term on the full mask (the
//! metric is IoU, and a sole is a large object: Dice keeps the boundary honest where BCE
//! is dominated by easy pixels), cross-entropy on the class, and on the keypoints either
//! L1 on their soft-argmax in units of 16 px or, with `keypoint_peak`, cross-entropy of
//! their heatmaps against Gaussian soft labels (sigma one cell), which lets a map hold
//! both ends of a sole while it learns which is the tip.
//!
//! With `input_downsample`, images and masks are augmented at full resolution and then
//! averaged to the network's resolution ([`models::seg::prepare`]): the mask target is
//! the share of each block that is sole. With a `full_head` too, the network takes the
//! photo and the mask target at full resolution (it averages its input itself).

use crate::data::{index_of, prefetch, sample_rng};
use crate::recipe::{DataSpec, Optim, Schedule};
use crate::{Job, Progress, Summary, TrainError};
use burn::module::Module;
use burn::tensor::activation::{log_sigmoid, log_softmax, sigmoid};
use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::AvgPoolOptions;
use burn::tensor::{Device, Int, Tensor, TensorData};
use formats::coco::Coco;
use models::seg::{SegConfig, SegNet, SegOutput};
use rand::RngExt;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `recipes/seg-<scale>.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegRecipe {
    /// The seed every random choice flows from (weights, order, augmentation).
    pub seed: u64,
    /// Data.
    pub data: DataSpec,
    /// The network (its classes come from the data, its threshold from calibration).
    pub model: SegConfig,
    /// Optimiser and schedule.
    pub optim: Optim,
    /// Steps, batch, checkpoints.
    pub schedule: Schedule,
    /// Loss weights.
    pub loss: LossWeights,
    /// Augmentation.
    pub augment: Augment,
    /// A seg checkpoint to start from (fine-tuning), whose network is this recipe's.
    #[serde(default)]
    pub init: Option<PathBuf>,
}

run_recipe!(SegRecipe, "seg");
trainable!(SegConfig, SegNet, init_from);

/// The Gaussian soft labels' sigma, heatmap cells.
const KEYPOINT_SIGMA: f32 = 1.0;

/// Loss weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// BCE on the full mask.
    pub mask: f32,
    /// BCE on the coarse mask.
    pub coarse: f32,
    /// Soft Dice on the full mask.
    pub dice: f32,
    /// Class cross-entropy.
    pub class: f32,
    /// Keypoint L1 (per 16 px), or the heatmaps' cross-entropy with `keypoint_peak`.
    pub keypoints: f32,
}

/// The photometric augmentation every model's recipe shares (its keys stand in the
/// model's `[augment]` table; ranges are symmetric in log space).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Photometric {
    /// Brightness gain `exp(U(-b, b))`.
    pub brightness: f32,
    /// Contrast about the image mean, `exp(U(-c, c))`.
    pub contrast: f32,
    /// Per-channel gain `exp(U(-c, c))`.
    pub colour: f32,
    /// Gamma `exp(U(-g, g))`.
    pub gamma: f32,
    /// Probability of a 3x3 binomial blur.
    pub blur: f32,
    /// Gaussian noise sigma `U(0, s)` (of the [0, 1] range).
    pub noise: f32,
}

impl Photometric {
    /// No photometric change.
    pub const NONE: Self = Self { brightness: 0.0, contrast: 0.0, colour: 0.0, gamma: 0.0, blur: 0.0, noise: 0.0 };
}

/// Photometric, flip and shift augmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Augment {
    /// Brightness, contrast, colour, gamma, blur, noise.
    #[serde(flatten)]
    pub photometric: Photometric,
    /// Random horizontal and vertical flips (the class of a sole does not change with its side).
    pub flip: bool,
    /// Probability of translating the photo and its mask by up to a quarter of the image
    /// each way, the edges replicated. gen-soles keeps every sole clear of the frame, so
    /// without it a network never sees a sole cross an edge and learns to stop short of
    /// one (the planner then cannot tell a cut sole from a whole one).
    #[serde(default)]
    pub shift: f32,
}

/// One training image of the index.
#[derive(Debug, Clone)]
struct Item {
    path: PathBuf,
    rle: String,
    class: usize,
    keypoints: [f32; 4],
}

/// The split's images, classes in category order.
struct Index {
    items: Vec<Item>,
    classes: Vec<String>,
    width: usize,
    height: usize,
}

fn index(dir: &Path, split: &str) -> Result<Index, TrainError> {
    let ann = dir.join("annotations").join(format!("{split}.json"));
    if !ann.exists() {
        return Err(TrainError::Invalid(format!(
            "{}: not a gen-soles folder (no annotations/{split}.json)",
            dir.display()
        )));
    }
    let coco: Coco = formats::io::read_json(&ann)?;
    let mut cats = coco.categories.clone();
    cats.sort_by_key(|c| c.id);
    let classes: Vec<String> = cats.iter().map(|c| c.name.clone()).collect();
    let (Some(first), true) = (coco.images.first(), coco.images.len() == coco.annotations.len()) else {
        return Err(TrainError::Invalid(format!("{}: expected one annotation per image, and images", ann.display())));
    };
    let (width, height) = (first.width as usize, first.height as usize);
    let mut items = Vec::with_capacity(coco.images.len());
    for (img, a) in coco.images.iter().zip(&coco.annotations) {
        let class = cats.iter().position(|c| c.id == a.category_id);
        let bad = |what: &str| TrainError::Invalid(format!("{}: image {}: {what}", ann.display(), img.id));
        let class = class.ok_or_else(|| bad("unknown category"))?;
        if a.image_id != img.id || a.keypoints.len() != 6 {
            return Err(bad("annotation out of order or without two keypoints"));
        }
        if img.width as usize != width || img.height as usize != height {
            return Err(bad("images of several sizes"));
        }
        let k = &a.keypoints;
        items.push(Item {
            path: dir.join("images").join(split).join(&img.file_name),
            rle: a.segmentation.counts.clone(),
            class,
            keypoints: [k[0] as f32, k[1] as f32, k[3] as f32, k[4] as f32],
        });
    }
    Ok(Index { items, classes, width, height })
}

/// One batch, host side.
struct Batch {
    images: Vec<f32>,
    masks: Vec<f32>,
    classes: Vec<i64>,
    keypoints: Vec<f32>,
    /// Keypoint soft labels `[B, 2, H/4 * W/4]` with `keypoint_peak`, else empty.
    labels: Vec<f32>,
    n: usize,
}

/// One image decoded at the network's resolution: planar RGB in [0, 1], the mask (the
/// share of each pixel that is sole), KP1 and KP2 `[u1, v1, u2, v2]` in its pixels.
type Decoded = (Vec<f32>, Vec<f32>, [f32; 4]);

/// Decodes and augments one `w x h` image, then brings it to the network's resolution.
fn load_item(
    it: &Item,
    (w, h): (usize, usize),
    cfg: &SegConfig,
    aug: Option<(&Augment, &mut rand_chacha::ChaCha8Rng)>,
) -> Result<Decoded, TrainError> {
    let img = formats::image::read_png(&it.path)?;
    if img.width as usize != w || img.height as usize != h {
        return Err(TrainError::Invalid(format!("{}: not {w}x{h}", it.path.display())));
    }
    let rgb = img.into_rgb();
    let mask = formats::rle::decode(&it.rle, w as u32, h as u32)
        .ok_or_else(|| TrainError::Invalid(format!("{}: bad RLE", it.path.display())))?;
    let mut x = models::seg::planar_rgb(&rgb);
    let mut m: Vec<f32> = mask.as_raw().iter().map(|&b| f32::from(b)).collect();
    let mut kp = it.keypoints;
    if let Some((a, rng)) = aug {
        photometric(&mut x, w, h, &a.photometric, rng);
        if a.flip {
            if rng.random::<bool>() {
                flip(&mut x, 3, w, h, true);
                flip(&mut m, 1, w, h, true);
                kp[0] = (w - 1) as f32 - kp[0];
                kp[2] = (w - 1) as f32 - kp[2];
            }
            if rng.random::<bool>() {
                flip(&mut x, 3, w, h, false);
                flip(&mut m, 1, w, h, false);
                kp[1] = (h - 1) as f32 - kp[1];
                kp[3] = (h - 1) as f32 - kp[3];
            }
        }
        if a.shift > 0.0 && rng.random::<f32>() < a.shift {
            let (qx, qy) = ((w / 4) as i64, (h / 4) as i64);
            let (dx, dy) = (rng.random_range(-qx..=qx), rng.random_range(-qy..=qy));
            shift(&mut x, 3, w, h, (dx, dy));
            shift(&mut m, 1, w, h, (dx, dy));
            for (i, k) in kp.iter_mut().enumerate() {
                *k += if i % 2 == 0 { dx } else { dy } as f32;
            }
        }
    }
    let s = cfg.io_scale();
    if s == 1 && cfg.input_size(w, h) == (w, h) {
        return Ok((x, m, kp));
    }
    let (x, _, _) = cfg.prepare(&x, 3, w, h);
    let (m, _, _) = cfg.prepare(&m, 1, w, h);
    // Pixel centres: full-resolution u lies at (u + 0.5) / s - 0.5 in the blocks.
    let kp = kp.map(|u| (u + 0.5) / s as f32 - 0.5);
    Ok((x, m, kp))
}

/// Soft labels `[K, hh * ww]` for keypoints `[u1, v1, u2, v2]` (input pixels) on a
/// heatmap of stride `stride`: a Gaussian of [`KEYPOINT_SIGMA`] cells round each, summing
/// to one.
fn soft_labels(kp: &[f32; 4], hh: usize, ww: usize, stride: f32) -> Vec<f32> {
    let mut out = Vec::with_capacity(2 * hh * ww);
    for j in 0..2 {
        // Cell i is centred on input pixel stride i + (stride - 1) / 2.
        let (gx, gy) = ((kp[2 * j] - (stride - 1.0) / 2.0) / stride, (kp[2 * j + 1] - (stride - 1.0) / 2.0) / stride);
        let start = out.len();
        for y in 0..hh {
            for x in 0..ww {
                let d2 = (x as f32 - gx).powi(2) + (y as f32 - gy).powi(2);
                out.push((-d2 / (2.0 * KEYPOINT_SIGMA * KEYPOINT_SIGMA)).exp());
            }
        }
        let z: f32 = out[start..].iter().sum();
        if z > 0.0 {
            out[start..].iter_mut().for_each(|v| *v /= z);
        }
    }
    out
}

fn flip(v: &mut [f32], planes: usize, w: usize, h: usize, horizontal: bool) {
    for p in 0..planes {
        let plane = &mut v[p * w * h..(p + 1) * w * h];
        if horizontal {
            plane.chunks_exact_mut(w).for_each(<[f32]>::reverse);
        } else {
            for y in 0..h / 2 {
                let (top, bottom) = plane.split_at_mut((h - 1 - y) * w);
                top[y * w..(y + 1) * w].swap_with_slice(&mut bottom[..w]);
            }
        }
    }
}

/// Moves each of `planes` planes by `(dx, dy)` pixels, the uncovered part taking the
/// nearest edge pixel of the source.
fn shift(v: &mut [f32], planes: usize, w: usize, h: usize, (dx, dy): (i64, i64)) {
    let (wi, hi) = (w as i64, h as i64);
    for p in 0..planes {
        let plane = &mut v[p * w * h..(p + 1) * w * h];
        let src = plane.to_vec();
        for (y, row) in plane.chunks_exact_mut(w).enumerate() {
            let sy = (y as i64 - dy).clamp(0, hi - 1) as usize;
            for (x, out) in row.iter_mut().enumerate() {
                *out = src[sy * w + (x as i64 - dx).clamp(0, wi - 1) as usize];
            }
        }
    }
}

pub(crate) fn photometric(x: &mut [f32], w: usize, h: usize, a: &Photometric, rng: &mut rand_chacha::ChaCha8Rng) {
    let plane = w * h;
    let mut sym = |r: f32| if r > 0.0 { rng.random_range(-r..r).exp() } else { 1.0 };
    let gain = sym(a.brightness);
    let contrast = sym(a.contrast);
    let colour = [sym(a.colour), sym(a.colour), sym(a.colour)];
    let gamma = sym(a.gamma);
    let blur = rng.random::<f32>() < a.blur;
    let sigma = if a.noise > 0.0 { rng.random_range(0.0..a.noise) } else { 0.0 };
    let mean = x.iter().sum::<f32>() / x.len() as f32;
    for c in 0..3 {
        for v in &mut x[c * plane..(c + 1) * plane] {
            let y = ((*v - mean) * contrast + mean) * gain * colour[c];
            *v = y.clamp(0.0, 1.0).powf(gamma);
        }
    }
    if blur {
        for c in 0..3 {
            binomial_blur(&mut x[c * plane..(c + 1) * plane], w, h);
        }
    }
    if sigma > 0.0 {
        for v in x.iter_mut() {
            // Box-Muller on the run's generator.
            let u1: f32 = rng.random_range(f32::EPSILON..1.0);
            let u2: f32 = rng.random();
            let n = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
            *v = (*v + sigma * n).clamp(0.0, 1.0);
        }
    }
}

/// A separable [1 2 1]/4 blur with clamped borders.
fn binomial_blur(p: &mut [f32], w: usize, h: usize) {
    let src = p.to_vec();
    let mut tmp = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let l = src[y * w + x.saturating_sub(1)];
            let r = src[y * w + (x + 1).min(w - 1)];
            tmp[y * w + x] = 0.25 * l + 0.5 * src[y * w + x] + 0.25 * r;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let u = tmp[y.saturating_sub(1) * w + x];
            let d = tmp[(y + 1).min(h - 1) * w + x];
            p[y * w + x] = 0.25 * u + 0.5 * tmp[y * w + x] + 0.25 * d;
        }
    }
}

fn make_batch(
    idx: &Index,
    model: &SegConfig,
    (seed, batch, step): (u64, usize, usize),
    aug: &Augment,
) -> Result<Batch, TrainError> {
    let (w, h) = (idx.width, idx.height);
    let (nw, nh) = model.input_size(w, h);
    // The heatmaps lie at a quarter of the encoder's input, in the network's input pixels.
    let stride = 4 * model.input_downsample.max(1) / model.io_scale();
    let n = idx.items.len();
    let parts: Vec<_> = (0..batch)
        .into_par_iter()
        .map(|j| {
            let p = (step * batch + j) as u64;
            let it = &idx.items[index_of(seed, n, p)];
            let mut rng = sample_rng(seed, p);
            let (x, m, kp) = load_item(it, (w, h), model, Some((aug, &mut rng)))?;
            let labels = model.keypoint_peak.then(|| soft_labels(&kp, nh / stride, nw / stride, stride as f32));
            Ok((x, m, kp, labels, it.class))
        })
        .collect::<Result<_, TrainError>>()?;
    let mut b = Batch {
        images: Vec::new(),
        masks: Vec::new(),
        classes: Vec::new(),
        keypoints: Vec::new(),
        labels: Vec::new(),
        n: batch,
    };
    for (x, m, kp, labels, c) in parts {
        b.images.extend(x);
        b.masks.extend(m);
        b.keypoints.extend(kp);
        b.labels.extend(labels.unwrap_or_default());
        b.classes.push(c as i64);
    }
    Ok(b)
}

/// BCE with logits against (soft) targets, mean over elements.
fn bce(logits: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let pos = log_sigmoid(logits.clone());
    let neg = log_sigmoid(logits.neg());
    (target.clone() * pos + (target.neg().add_scalar(1.0)) * neg).neg().mean()
}

/// The losses of a batch: (weighted total, named parts).
fn losses(
    out: SegOutput,
    b: &Batch,
    w: usize,
    h: usize,
    lw: &LossWeights,
    device: &Device,
) -> (Tensor<1>, Vec<(&'static str, Tensor<1>)>) {
    let n = b.n;
    let target = Tensor::<4>::from_data(TensorData::new(b.masks.clone(), [n, 1, h, w]), device);
    let k = h / out.coarse.dims()[2];
    let coarse_t = avg_pool2d(target.clone(), AvgPoolOptions::new([k, k]).with_stride([k, k]));
    let l_mask = bce(out.mask.clone(), target.clone());
    let l_coarse = bce(out.coarse, coarse_t);
    let p = sigmoid(out.mask).reshape([n, h * w]);
    let t = target.reshape([n, h * w]);
    let inter = (p.clone() * t.clone()).sum_dim(1);
    let total = p.sum_dim(1) + t.sum_dim(1);
    let l_dice = (inter.mul_scalar(2.0).add_scalar(1.0) / total.add_scalar(1.0)).neg().add_scalar(1.0).mean();
    let classes = Tensor::<1, Int>::from_data(TensorData::new(b.classes.clone(), [n]), device);
    let k = out.class.dims()[1];
    let onehot = classes.one_hot::<2>(k).float();
    let l_class = (log_softmax(out.class, 1) * onehot).sum_dim(1).neg().mean();
    let l_kp = if b.labels.is_empty() {
        let kt = Tensor::<3>::from_data(TensorData::new(b.keypoints.clone(), [n, 2, 2]), device);
        (out.keypoints - kt).abs().mean().div_scalar(16.0)
    } else {
        let [_, k, hh, ww] = out.heat.dims();
        let labels = Tensor::<3>::from_data(TensorData::new(b.labels.clone(), [n, k, hh * ww]), device);
        (log_softmax(out.heat.reshape([n, k, hh * ww]), 2) * labels).sum_dim(2).neg().mean()
    };
    let total = l_mask.clone().mul_scalar(lw.mask)
        + l_coarse.clone().mul_scalar(lw.coarse)
        + l_dice.clone().mul_scalar(lw.dice)
        + l_class.clone().mul_scalar(lw.class)
        + l_kp.clone().mul_scalar(lw.keypoints);
    (total, vec![("mask", l_mask), ("coarse", l_coarse), ("dice", l_dice), ("class", l_class), ("keypoints", l_kp)])
}

/// Trains (or resumes) the segmentation network.
pub fn train(job: &Job, device: &Device, progress: &dyn Progress) -> Result<Summary, TrainError> {
    let recipe: SegRecipe = crate::recipe::read(&job.recipe_path)?;
    let data = crate::recipe::data_dir(&recipe.data.dir, job.data.as_deref());
    let mut idx = index(&data, &recipe.data.train)?;
    for more in &recipe.data.also {
        let dir = Path::new(more);
        let other = index(dir, &recipe.data.train)?;
        if (other.classes != idx.classes) || (other.width, other.height) != (idx.width, idx.height) {
            return Err(TrainError::Invalid(format!(
                "{}: data.also: {} has other categories or another image size than {}",
                job.recipe_path.display(),
                dir.display(),
                data.display()
            )));
        }
        idx.items.extend(other.items);
    }
    let val = index(&data, &recipe.data.val)?;
    if val.classes != idx.classes {
        return Err(TrainError::Invalid(format!("{}: train and val categories differ", data.display())));
    }
    if !recipe.model.classes.is_empty() || recipe.model.threshold != 0.0 {
        return Err(TrainError::Recipe(
            job.recipe_path.clone(),
            "model.classes and model.threshold come from the data and the calibration, not the recipe".into(),
        ));
    }
    let cfg = SegConfig { classes: idx.classes.clone(), ..recipe.model.clone() };
    cfg.check().map_err(|e| TrainError::Invalid(format!("{}: model.{e}", job.recipe_path.display())))?;
    let (w, h) = cfg.input_size(idx.width, idx.height);
    let (ad, mut model, mut trainer) = crate::run::Trainer::begin(job, &recipe, &cfg, device, progress)?;
    let (start, end, total) = (trainer.start, trainer.end, trainer.total);
    let sched = recipe.schedule.clone();
    let aug = recipe.augment.clone();
    let spec = recipe.model.clone();
    let seed = recipe.seed;
    let idx = std::sync::Arc::new(idx);
    let rx = {
        let idx = idx.clone();
        prefetch(start, end, 3, move |step| make_batch(&idx, &spec, (seed, sched.batch, step), &aug))
    };
    for step in start..end {
        let mut b = rx.recv().map_err(|_| TrainError::Invalid("the data loader stopped".into()))??;
        let x = Tensor::<4>::from_data(TensorData::new(std::mem::take(&mut b.images), [b.n, 3, h, w]), &ad);
        let (loss, parts) = losses(model.forward(x), &b, w, h, &recipe.loss, &ad);
        let vals = crate::run::named(&loss, &parts);
        model = trainer.step((step, recipe.optim.lr_at(step, total)), (model, loss), &vals, |m| {
            validate(&m.valid(), &cfg, &val, recipe.schedule.val_images, device)
        })?;
    }
    let (log, finished) = trainer.finish();
    if finished {
        let net = model.valid();
        let cfg = SegConfig { threshold: calibrate(&net, &cfg, &val, device)?, ..cfg };
        crate::write_checkpoint(&job.out, "seg", &cfg, &net, &job.recipe_path, &log)?;
    }
    Ok(Summary { steps: end, finished, log })
}

/// The weights of the seg checkpoint in `dir` for a run of `cfg`: an error naming the
/// folder when it is not a seg checkpoint or its network (classes included) differs. A
/// network without the recipe's `full_head` but otherwise its own gets a fresh one.
fn init_from(dir: &Path, cfg: &SegConfig, device: &Device) -> Result<SegNet, String> {
    let meta: models::checkpoint::Meta<SegConfig> =
        models::checkpoint::read_meta(dir, "seg").map_err(|e| format!("init: {e}"))?;
    let have = SegConfig { threshold: cfg.threshold, ..meta.config };
    let base = SegConfig { full_head: 0, ..cfg.clone() };
    if have == base && cfg.full_head > 0 {
        return Ok(cfg.with_full_head(crate::run::init_weights(base.init(device), dir)?, device));
    }
    if have != *cfg {
        return Err(format!(
            "init: {} holds another network than this recipe's ({have:?} against {cfg:?})",
            dir.display()
        ));
    }
    crate::run::init_weights(cfg.init(device), dir)
}

/// Mean IoU (at the network's resolution), class accuracy and keypoint error (photo
/// pixels) on the first `n` validation images.
fn validate(
    model: &SegNet,
    cfg: &SegConfig,
    val: &Index,
    n: usize,
    device: &Device,
) -> Result<serde_json::Map<String, serde_json::Value>, TrainError> {
    let (w, h) = cfg.input_size(val.width, val.height);
    let mut iou = 0.0;
    let mut right = 0usize;
    let mut kp_err = 0.0;
    let n = n.min(val.items.len());
    for it in val.items.iter().take(n) {
        let (x, m, kp) = load_item(it, (val.width, val.height), cfg, None)?;
        let out = model.forward(Tensor::<4>::from_data(TensorData::new(x, [1, 3, h, w]), device));
        let k = out.read_keypoints(cfg).unwrap_or_default();
        let logits = out.mask.into_data().try_to_vec::<f32>().unwrap_or_default();
        iou += iou_at(&logits, &m, 0.0);
        let cls = out.class.into_data().try_to_vec::<f32>().unwrap_or_default();
        let best = cls.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |b| b.0);
        right += usize::from(best == it.class);
        for j in 0..2 {
            let d = ((k[2 * j] - kp[2 * j]).powi(2) + (k[2 * j + 1] - kp[2 * j + 1]).powi(2)).sqrt();
            kp_err += f64::from(d) * cfg.io_scale() as f64;
        }
    }
    let mut m = serde_json::Map::new();
    m.insert("iou".into(), serde_json::json!(iou / n as f64));
    m.insert("class_accuracy".into(), serde_json::json!(right as f64 / n as f64));
    m.insert("keypoint_px".into(), serde_json::json!(kp_err / (2 * n) as f64));
    m.insert("images".into(), serde_json::json!(n));
    Ok(m)
}

/// IoU of the mask `logits > t` with the 0/1 target (1 when both are empty).
fn iou_at(logits: &[f32], target: &[f32], t: f32) -> f64 {
    let (mut i, mut u) = (0usize, 0usize);
    for (l, g) in logits.iter().zip(target) {
        let (p, g) = (*l > t, *g > 0.5);
        i += usize::from(p && g);
        u += usize::from(p || g);
    }
    if u == 0 { 1.0 } else { i as f64 / u as f64 }
}

/// The mask logit threshold with the best mean IoU over the validation split, from -3
/// to 1 in steps of 0.25 (0 is p = 0.5; a lower level takes in more of the partly
/// covered boundary pixels the centre-rule truth counts as sole).
fn calibrate(model: &SegNet, cfg: &SegConfig, val: &Index, device: &Device) -> Result<f32, TrainError> {
    let (w, h) = cfg.input_size(val.width, val.height);
    let levels: Vec<f32> = (0..=16).map(|i| -3.0 + 0.25 * i as f32).collect();
    let mut sums = vec![0.0f64; levels.len()];
    for it in &val.items {
        let (x, m, _) = load_item(it, (val.width, val.height), cfg, None)?;
        let out = model.forward(Tensor::<4>::from_data(TensorData::new(x, [1, 3, h, w]), device));
        let logits = out.mask.into_data().try_to_vec::<f32>().unwrap_or_default();
        for (k, &t) in levels.iter().enumerate() {
            sums[k] += iou_at(&logits, &m, t);
        }
    }
    let best = sums.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |b| b.0);
    Ok(levels[best])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scalar;

    #[test]
    fn the_committed_recipes_parse() {
        for r in crate::recipe::committed::<SegRecipe>("seg") {
            assert!(r.schedule.steps > 0 && r.schedule.batch > 0);
        }
    }

    #[test]
    fn flips_are_involutions_and_move_pixels_where_expected() {
        let (w, h) = (5, 3);
        let v: Vec<f32> = (0..w * h).map(|i| i as f32).collect();
        let mut a = v.clone();
        flip(&mut a, 1, w, h, true);
        assert_eq!(a[0], 4.0);
        flip(&mut a, 1, w, h, true);
        assert_eq!(a, v);
        flip(&mut a, 1, w, h, false);
        assert_eq!(a[0], 10.0);
        assert_eq!(a[5], 5.0);
        flip(&mut a, 1, w, h, false);
        assert_eq!(a, v);
    }

    #[test]
    fn a_shift_moves_pixels_and_replicates_the_edge() {
        let (w, h) = (4, 3);
        let v: Vec<f32> = (0..w * h).map(|i| i as f32).collect();
        let mut a = v.clone();
        shift(&mut a, 1, w, h, (1, 0));
        assert_eq!(&a[..4], &[0.0, 0.0, 1.0, 2.0]);
        let mut b = v.clone();
        shift(&mut b, 1, w, h, (0, -1));
        assert_eq!(&b[..4], &v[4..8]);
        assert_eq!(&b[8..], &v[8..]);
        let mut c = v.clone();
        shift(&mut c, 1, w, h, (0, 0));
        assert_eq!(c, v);
    }

    /// `augment.shift` moves the photo, its mask and keypoints together; at 0 it is off.
    #[test]
    fn load_item_shifts_photo_mask_and_keypoints_together() {
        use rand::SeedableRng;
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (64usize, 32usize);
        let mut mask = geom::Mask::new(w as u32, h as u32);
        mask.fill_disc(geom::Point::new(30.0, 16.0), 6.0);
        let rgb: Vec<u8> = mask.as_raw().iter().flat_map(|&b| [if b != 0 { 20u8 } else { 200 }; 3]).collect();
        let path = dir.path().join("a.png");
        formats::image::write_png(&path, w as u32, h as u32, formats::image::Channels::Rgb, &rgb).unwrap();
        let it = Item { path, rle: formats::rle::encode(&mask), class: 0, keypoints: [30.0, 16.0, 36.0, 16.0] };
        let quiet = Augment { photometric: Photometric::NONE, flip: false, shift: 0.0 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let one = SegConfig { input_downsample: 1, ..SegConfig::cpu(vec!["a".into()]) };
        let (x0, m0, k0) = load_item(&it, (w, h), &one, Some((&quiet, &mut rng))).unwrap();
        assert_eq!(k0, it.keypoints, "shift 0 leaves the photo alone");
        let shifting = Augment { shift: 1.0, ..quiet.clone() };
        let (x1, m1, k1) = load_item(&it, (w, h), &one, Some((&shifting, &mut rng))).unwrap();
        let (dx, dy) = (k1[0] - k0[0], k1[1] - k0[1]);
        assert!(dx != 0.0 || dy != 0.0, "shift 1 moves every photo");
        assert_eq!((k1[2] - k0[2], k1[3] - k0[3]), (dx, dy));
        // The sole's pixel under the moved centre keypoint, in the photo and the mask.
        let at = |v: &[f32], u: f32, v_: f32| v[v_ as usize * w + u as usize];
        assert_eq!(at(&m1, k1[0], k1[1]), at(&m0, k0[0], k0[1]));
        assert_eq!(at(&x1, k1[0], k1[1]), at(&x0, k0[0], k0[1]));
        assert_ne!(m1, m0);
        // A network with a full-resolution head takes the photo and its 0/1 mask at full
        // resolution (padded so that their half is a multiple of 32), the keypoints as they are.
        let full = SegConfig { input_downsample: 2, full_head: 4, ..one.clone() };
        let (xf, mf, kf) = load_item(&it, (w, h), &full, Some((&quiet, &mut rng))).unwrap();
        assert_eq!((xf.len(), mf.len(), kf), (3 * 64 * 64, 64 * 64, it.keypoints));
        assert_eq!(&mf[..w * h], &m0[..], "the mask's own rows, unaveraged");
        let half = SegConfig { full_head: 0, ..full };
        let (_, mh, kh) = load_item(&it, (w, h), &half, Some((&quiet, &mut rng))).unwrap();
        assert_eq!((mh.len(), kh[0]), (32 * 32, (30.0 + 0.5) / 2.0 - 0.5));
    }

    #[test]
    fn soft_labels_sum_to_one_and_their_peak_reads_the_keypoint_back() {
        // A 64 x 48 input, stride 4: 16 x 12 cells.
        let kp = [21.0f32, 13.0, 50.25, 30.5];
        let labels = soft_labels(&kp, 12, 16, 4.0);
        assert_eq!(labels.len(), 2 * 12 * 16);
        for map in labels.chunks_exact(12 * 16) {
            assert!((map.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
        // Log-labels as logits: the peak decode lands within a fraction of a pixel.
        let logits: Vec<f32> = labels.iter().map(|v| v.max(1e-30).ln()).collect();
        let back = models::seg::peak_keypoints(&logits, [1, 2, 12, 16], 64, 48);
        for (b, k) in back.iter().zip(kp) {
            assert!((b - k).abs() < 0.75, "{back:?} vs {kp:?}");
        }
    }

    #[test]
    fn net_size_pads_the_downsampled_photo_to_the_stride() {
        use models::seg::net_size;
        assert_eq!(net_size(640, 480, 1), (640, 480));
        assert_eq!(net_size(640, 480, 2), (320, 256));
        assert_eq!(net_size(100, 30, 1), (128, 32));
        // With a full-resolution head the network takes the photo, padded so its half is that.
        let full = SegConfig { full_head: 8, ..SegConfig::cpu(vec!["a".into()]) };
        assert_eq!((full.input_size(640, 480), full.io_scale()), ((640, 512), 1));
    }

    #[test]
    fn bce_of_a_confident_right_answer_is_small() {
        let d = Device::flex();
        let logits = Tensor::<1>::from_floats([10.0f32, -10.0].as_slice(), &d).reshape([1, 1, 1, 2]);
        let t = Tensor::<1>::from_floats([1.0f32, 0.0].as_slice(), &d).reshape([1, 1, 1, 2]);
        assert!(scalar(&bce(logits.clone(), t.clone())) < 1e-4);
        let wrong = bce(logits, t.neg().add_scalar(1.0));
        assert!((scalar(&wrong) - 10.0).abs() < 1e-3);
    }
}
