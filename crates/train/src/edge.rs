//! `toolchain train edge`: the edge refinement network ([`models::edge`]) on gen-soles
//! data.
//!
//! The network corrects the outline the planner's segmentation gives, so it is trained
//! on those outlines: the masks the segmenter the recipe names (with its watershed
//! refinement, exactly as `plan` runs it) makes of every training and validation image,
//! computed once at the start of a run and kept in the run folder
//! (`runs/edge/input-<split>.json`, compressed RLE) for `--resume`. A step is a batch of
//! square patches at full resolution, a few from each image it reads, each centred on a
//! pixel of the band round such an outline. With the recipe's `error_share` an image is
//! drawn with a probability that grows with how many band pixels its input mask has
//! wrong (`error_power`), and its patches are centred on those pixels: the outlines that
//! keep a shadow are one or two per cent of the images, and most other errors are single
//! pixels along the outline. Otherwise the next image of the epoch's order is read, and
//! its patches are centred anywhere on the band. The
//! loss is binary cross-entropy against the truth's visible mask on the band pixels of
//! the patch's centre (a margin of the receptive field's radius is left out, whose
//! context the patch cuts off). With `augment.flip`, patches are flipped and transposed
//! at random (a shadow falls to any side); all get the segmentation recipe's photometric
//! augmentation.

use crate::data::{index_of, prefetch, sample_rng};
use crate::recipe::{DataSpec, Optim, Schedule};
use crate::run::Run;
use crate::seg::Augment;
use crate::{Job, Progress, Summary, TrainError, scalar};
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::log_sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use formats::coco::Coco;
use geom::Mask;
use models::edge::{EdgeConfig, EdgeNet};
use rand::RngExt;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `recipes/edge-<scale>.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdgeRecipe {
    /// The seed every random choice flows from (weights, order, patches, augmentation).
    pub seed: u64,
    /// Data: a gen-soles folder.
    pub data: DataSpec,
    /// Where the outlines to correct come from.
    pub input: InputSpec,
    /// Network sizes.
    pub model: ModelSpec,
    /// Optimiser.
    pub optim: Optim,
    /// Steps, batch (patches a step), checkpoints.
    pub schedule: Schedule,
    /// Patch sampling.
    pub patches: PatchSpec,
    /// Photometric augmentation; `flip` flips and transposes the patches.
    pub augment: Augment,
}

/// The segmenter whose outlines the network learns to correct.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// The segmentation checkpoint folder (`plan`'s learned segmenter and its watershed
    /// edge refinement).
    pub segmenter: String,
}

/// The network's sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// See [`EdgeConfig::width`].
    pub width: usize,
    /// See [`EdgeConfig::dilations`].
    pub dilations: Vec<usize>,
    /// See [`EdgeConfig::band_px`].
    pub band_px: f64,
    /// See [`EdgeConfig::input_logit`].
    pub input_logit: f32,
}

/// Patch sampling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatchSpec {
    /// Side, pixels.
    pub size: usize,
    /// Patches cut from each image a step reads (a batch of `schedule.batch` patches reads
    /// `batch / per_image` images).
    pub per_image: usize,
    /// The share of the images a step reads that are drawn by their errors, their
    /// patches centred on pixels the input mask has wrong.
    pub error_share: f64,
    /// Such an image is drawn with a probability proportional to its wrong band pixels
    /// to this power.
    pub error_power: f64,
}

/// The input masks of one split, as the run folder keeps them.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct InputMasks {
    /// The segmentation checkpoint they came from.
    segmenter: String,
    /// Image width and height.
    size: [u32; 2],
    /// One compressed RLE (COCO's column-major counts) an image, in the split's order.
    rle: Vec<String>,
}

/// What makes an input mask of an interleaved RGB photo: the planner's segmentation.
pub type Segment<'a> = &'a (dyn Fn(&[u8], u32, u32) -> Result<Mask, String> + Sync);

/// One image of a split: its photo and the truth's visible mask.
#[derive(Debug, Clone)]
struct Item {
    path: PathBuf,
    truth: String,
}

struct Split {
    items: Vec<Item>,
    inputs: Vec<String>,
    width: u32,
    height: u32,
}

/// The training split with the cumulative weights of drawing each image by its errors.
struct Train {
    split: Split,
    cumulative: Vec<f64>,
}

impl Train {
    fn new(split: Split, cfg: &EdgeConfig, power: f64) -> Result<Self, TrainError> {
        let (w, h) = (split.width, split.height);
        let wrong = (0..split.items.len())
            .into_par_iter()
            .map(|i| {
                let it = &split.items[i];
                let truth = decode(&it.truth, w, h, &it.path)?;
                let input = decode(&split.inputs[i], w, h, &it.path)?;
                let band = models::edge::band(input.as_raw(), w as usize, h as usize, cfg.band_px);
                let n = band.iter().zip(input.as_raw().iter().zip(truth.as_raw())).filter(|(b, (a, t))| **b && a != t);
                Ok(n.count())
            })
            .collect::<Result<Vec<usize>, TrainError>>()?;
        let mut acc = 0.0;
        let cumulative = wrong
            .iter()
            .map(|&n| {
                acc += (n as f64).powf(power);
                acc
            })
            .collect();
        Ok(Self { split, cumulative })
    }

    /// The image a uniform `u` in [0, 1) draws by the weights (`None` when no image has
    /// an error).
    fn draw(&self, u: f64) -> Option<usize> {
        let total = *self.cumulative.last()?;
        (total > 0.0).then(|| self.cumulative.partition_point(|&c| c <= u * total).min(self.cumulative.len() - 1))
    }
}

fn items(dir: &Path, split: &str) -> Result<(Vec<Item>, u32, u32), TrainError> {
    let ann = dir.join("annotations").join(format!("{split}.json"));
    if !ann.exists() {
        return Err(TrainError::Invalid(format!(
            "{}: not a gen-soles folder (no annotations/{split}.json)",
            dir.display()
        )));
    }
    let coco: Coco = formats::io::read_json(&ann)?;
    let (Some(first), true) = (coco.images.first(), coco.images.len() == coco.annotations.len()) else {
        return Err(TrainError::Invalid(format!("{}: expected one annotation per image, and images", ann.display())));
    };
    let (w, h) = (first.width, first.height);
    let mut out = Vec::with_capacity(coco.images.len());
    for (img, a) in coco.images.iter().zip(&coco.annotations) {
        if a.image_id != img.id || img.width != w || img.height != h {
            return Err(TrainError::Invalid(format!(
                "{}: image {}: annotation out of order, or images of several sizes",
                ann.display(),
                img.id
            )));
        }
        out.push(Item {
            path: dir.join("images").join(split).join(&img.file_name),
            truth: a.segmentation.counts.clone(),
        });
    }
    Ok((out, w, h))
}

/// The split's items with their input masks: read from the run folder when a resumed
/// run made them, else computed with `segment` on every image (rayon) and written there.
fn split(
    dir: &Path,
    name: &str,
    run: &Run,
    recipe: &EdgeRecipe,
    segment: Segment<'_>,
    resume: bool,
) -> Result<Split, TrainError> {
    let (items, width, height) = items(dir, name)?;
    let cache = run.dir().join(format!("input-{name}.json"));
    if resume && cache.exists() {
        let m: InputMasks = formats::io::read_json(&cache)?;
        if m.segmenter != recipe.input.segmenter || m.size != [width, height] || m.rle.len() != items.len() {
            return Err(TrainError::Invalid(format!("{}: made for other data or another segmenter", cache.display())));
        }
        return Ok(Split { items, inputs: m.rle, width, height });
    }
    let inputs = items
        .par_iter()
        .map(|it| {
            let img = formats::image::read_png(&it.path)?;
            if (img.width, img.height) != (width, height) {
                return Err(TrainError::Invalid(format!("{}: not {width}x{height}", it.path.display())));
            }
            let mask = segment(&img.into_rgb(), width, height)
                .map_err(|e| TrainError::Invalid(format!("{}: {e}", it.path.display())))?;
            Ok(formats::rle::encode(&mask))
        })
        .collect::<Result<Vec<_>, TrainError>>()?;
    let m = InputMasks { segmenter: recipe.input.segmenter.clone(), size: [width, height], rle: inputs };
    formats::io::write_json_compact(&cache, &m)?;
    Ok(Split { items, inputs: m.rle, width, height })
}

fn decode(rle: &str, w: u32, h: u32, what: &Path) -> Result<Mask, TrainError> {
    formats::rle::decode(rle, w, h).ok_or_else(|| TrainError::Invalid(format!("{}: bad RLE", what.display())))
}

/// One batch, host side: inputs `[B, 4, S, S]`, targets and loss weights `[B, 1, S, S]`.
struct Batch {
    x: Vec<f32>,
    target: Vec<f32>,
    weight: Vec<f32>,
    n: usize,
}

/// The patches of image `i`, centred on the pixels its input mask has wrong when
/// `on_errors` (on any band pixel if it has none), else on any band pixel.
fn patches_of(
    sp: &Split,
    i: usize,
    on_errors: bool,
    cfg: &EdgeConfig,
    recipe: &EdgeRecipe,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Vec<Patch>, TrainError> {
    let it = &sp.items[i];
    let (w, h) = (sp.width as usize, sp.height as usize);
    let img = formats::image::read_png(&it.path)?;
    let rgb = img.into_rgb();
    let truth = decode(&it.truth, sp.width, sp.height, &it.path)?;
    let input = decode(&sp.inputs[i], sp.width, sp.height, &it.path)?;
    let band = models::edge::band(input.as_raw(), w, h, cfg.band_px);
    let near: Vec<usize> = (0..w * h).filter(|&k| band[k]).collect();
    let wrong: Vec<usize> = if on_errors {
        near.iter().copied().filter(|&k| input.as_raw()[k] != truth.as_raw()[k]).collect()
    } else {
        Vec::new()
    };
    let pool = if wrong.is_empty() { &near } else { &wrong };
    if pool.is_empty() {
        return Err(TrainError::Invalid(format!("{}: the input mask is empty", it.path.display())));
    }
    let s = recipe.patches.size;
    let margin = cfg.reach().min(s / 4);
    let mut out = Vec::with_capacity(recipe.patches.per_image);
    for _ in 0..recipe.patches.per_image {
        let c = pool[rng.random_range(0..pool.len())];
        let (cx, cy) = ((c % w) as i64, (c / w) as i64);
        let (x0, y0) = (cx - (s / 2) as i64, cy - (s / 2) as i64);
        let n = s * s;
        let mut x = vec![0f32; EdgeConfig::INPUTS * n];
        let mut target = vec![0f32; n];
        let mut weight = vec![0f32; n];
        for py in 0..s {
            for px in 0..s {
                let (ix, iy) = (x0 + px as i64, y0 + py as i64);
                if ix < 0 || iy < 0 || ix >= w as i64 || iy >= h as i64 {
                    continue;
                }
                let (k, j) = (py * s + px, iy as usize * w + ix as usize);
                for ch in 0..3 {
                    x[ch * n + k] = f32::from(rgb[j * 3 + ch]) / 255.0;
                }
                x[3 * n + k] = f32::from(input.as_raw()[j]);
                target[k] = f32::from(truth.as_raw()[j]);
                let centre = (margin..s - margin).contains(&px) && (margin..s - margin).contains(&py);
                weight[k] = f32::from(u8::from(centre && band[j]));
            }
        }
        // Photometric augmentation on the colour planes (in [0, 1]), then the network's
        // scaling, as `models::edge::input_planes` does.
        crate::seg::photometric(&mut x[..3 * n], s, s, &recipe.augment, rng);
        for (k, v) in x.iter_mut().enumerate() {
            *v = if k < 3 * n { (*v - 0.5) * 4.0 } else { 2.0 * *v - 1.0 };
        }
        // Outside the image the inputs are zeros, as the convolutions' padding is.
        for py in 0..s {
            for px in 0..s {
                let (ix, iy) = (x0 + px as i64, y0 + py as i64);
                if ix < 0 || iy < 0 || ix >= w as i64 || iy >= h as i64 {
                    for ch in 0..EdgeConfig::INPUTS {
                        x[ch * n + py * s + px] = 0.0;
                    }
                }
            }
        }
        let flips = recipe.augment.flip;
        let (flip_x, flip_y, transpose) =
            (flips && rng.random::<bool>(), flips && rng.random::<bool>(), flips && rng.random::<bool>());
        let planes = |v: &[f32], c: usize| {
            let mut o = vec![0f32; v.len()];
            for ch in 0..c {
                for py in 0..s {
                    for px in 0..s {
                        let (mut qx, mut qy) = (px, py);
                        if flip_x {
                            qx = s - 1 - qx;
                        }
                        if flip_y {
                            qy = s - 1 - qy;
                        }
                        if transpose {
                            std::mem::swap(&mut qx, &mut qy);
                        }
                        o[ch * n + qy * s + qx] = v[ch * n + py * s + px];
                    }
                }
            }
            o
        };
        out.push((planes(&x, EdgeConfig::INPUTS), planes(&target, 1), planes(&weight, 1)));
    }
    Ok(out)
}

/// A patch's input planes, target and loss weights.
type Patch = (Vec<f32>, Vec<f32>, Vec<f32>);

fn make_batch(tr: &Train, cfg: &EdgeConfig, recipe: &EdgeRecipe, step: usize) -> Result<Batch, TrainError> {
    let per = recipe.patches.per_image.max(1);
    let images = recipe.schedule.batch.div_ceil(per);
    let n = tr.split.items.len();
    let parts: Vec<_> = (0..images)
        .into_par_iter()
        .map(|j| {
            let p = (step * images + j) as u64;
            let mut rng = sample_rng(recipe.seed, p);
            let by_errors = rng.random::<f64>() < recipe.patches.error_share;
            let drawn = if by_errors { tr.draw(rng.random::<f64>()) } else { None };
            let i = drawn.unwrap_or_else(|| index_of(recipe.seed, n, p));
            patches_of(&tr.split, i, drawn.is_some(), cfg, recipe, &mut rng)
        })
        .collect::<Result<_, TrainError>>()?;
    let mut b = Batch { x: Vec::new(), target: Vec::new(), weight: Vec::new(), n: 0 };
    for (x, t, w) in parts.into_iter().flatten().take(recipe.schedule.batch) {
        b.x.extend(x);
        b.target.extend(t);
        b.weight.extend(w);
        b.n += 1;
    }
    Ok(b)
}

/// Weighted binary cross-entropy with logits: the sum over pixels of `weight` times the
/// pixel's loss, over the sum of the weights.
fn weighted_bce(logits: Tensor<4>, target: Tensor<4>, weight: Tensor<4>) -> Tensor<1> {
    let pos = log_sigmoid(logits.clone());
    let neg = log_sigmoid(logits.neg());
    let per = (target.clone() * pos + target.neg().add_scalar(1.0) * neg).neg();
    (per * weight.clone()).sum() / weight.sum().add_scalar(1e-6)
}

/// The config of a recipe.
pub fn config(recipe: &EdgeRecipe) -> EdgeConfig {
    EdgeConfig {
        width: recipe.model.width,
        dilations: recipe.model.dilations.clone(),
        band_px: recipe.model.band_px,
        threshold: 0.0,
        input_logit: recipe.model.input_logit,
    }
}

/// Trains (or resumes) the edge network; `segment` makes the input masks (see the module
/// documentation).
pub fn train(job: &Job, device: &Device, progress: &dyn Progress, segment: Segment<'_>) -> Result<Summary, TrainError> {
    let recipe: EdgeRecipe = crate::recipe::read(&job.recipe_path)?;
    let recipe_toml = toml::to_string(&recipe).map_err(|e| TrainError::Invalid(e.to_string()))?;
    let cfg = config(&recipe);
    cfg.check().map_err(|e| TrainError::Invalid(format!("{}: model.{e}", job.recipe_path.display())))?;
    let p = &recipe.patches;
    if p.size < 8 || p.per_image == 0 || !(0.0..=1.0).contains(&p.error_share) || !(0.0..=4.0).contains(&p.error_power)
    {
        return Err(TrainError::Invalid(format!(
            "{}: patches: size at least 8, per_image at least 1, error_share 0 to 1, error_power 0 to 4",
            job.recipe_path.display()
        )));
    }
    let data = crate::recipe::data_dir(&recipe.data.dir, job.data.as_deref());
    let ad = device.clone().autodiff();
    ad.seed(recipe.seed);
    let run = Run::new(&job.runs, "edge");
    let fresh: (EdgeNet, ModuleOptimizer) = (cfg.init(&ad), recipe.optim.adam());
    let (mut model, mut optim, resumed) = run.begin(job, &recipe_toml, fresh, &ad)?;
    let train_split = split(&data, &recipe.data.train, &run, &recipe, segment, job.resume)?;
    let train_split = std::sync::Arc::new(Train::new(train_split, &cfg, recipe.patches.error_power)?);
    let val = split(&data, &recipe.data.val, &run, &recipe, segment, job.resume)?;
    let (start, mut log, pending) = (resumed.step, resumed.log, resumed.pending);
    let total = recipe.schedule.steps;
    let end = crate::run::end_step(job, start, total)?;
    let s = recipe.patches.size;
    let rx = {
        let (sp, cfg, recipe) = (train_split.clone(), cfg.clone(), recipe.clone());
        prefetch(start, end, 3, move |step| make_batch(&sp, &cfg, &recipe, step))
    };
    progress.start(start, total);
    let mut ledger = crate::run::Ledger::new(&pending);
    for step in start..end {
        let b = rx.recv().map_err(|_| TrainError::Invalid("the data loader stopped".into()))??;
        let t = |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [b.n, c, s, s]), &ad);
        let x = t(b.x, EdgeConfig::INPUTS);
        let (target, weight) = (t(b.target, 1), t(b.weight, 1));
        let loss = weighted_bce(model.forward(x), target, weight);
        let lr = recipe.optim.lr_at(step, total);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(lr, model, grads);
        let vals = [("total", scalar(&loss))];
        ledger.add(&vals);
        let done = step + 1;
        progress.step(done, vals[0].1, lr);
        let checkpoint = done % recipe.schedule.checkpoint_every == 0 || done == end;
        if done % recipe.schedule.log_every == 0 || done == total {
            let line = ledger.line(done, lr, recipe.schedule.batch, || {
                ((checkpoint || done == total) && recipe.schedule.val_images > 0)
                    .then(|| validate(&model.valid(), &cfg, &val, recipe.schedule.val_images))
                    .transpose()
            })?;
            run.append_log(&line)?;
            log.push(line);
        }
        if checkpoint {
            run.save(done, &model, &optim, &recipe_toml, ledger.pending())?;
        }
    }
    progress.finish();
    let finished = end == total;
    if finished {
        crate::write_checkpoint(&job.out, "edge", &cfg, &model.valid(), &job.recipe_path, &log)?;
    }
    Ok(Summary { steps: end, finished, log })
}

/// On the first `n` validation images: the mean IoU of the input masks and of the
/// refined ones against the truth, and how many of each are under IoU 0.975 (Table I's
/// stricter threshold).
fn validate(
    net: &EdgeNet,
    cfg: &EdgeConfig,
    val: &Split,
    n: usize,
) -> Result<serde_json::Map<String, serde_json::Value>, TrainError> {
    let cpu = net.to_cpu().map_err(TrainError::Invalid)?;
    let n = n.min(val.items.len());
    let scores = (0..n)
        .into_par_iter()
        .map(|i| {
            let it = &val.items[i];
            let rgb = formats::image::read_png(&it.path)?.into_rgb();
            let truth = decode(&it.truth, val.width, val.height, &it.path)?;
            let input = decode(&val.inputs[i], val.width, val.height, &it.path)?;
            let out = cpu.refine(cfg, &rgb, &input);
            Ok((input.iou(&truth), out.iou(&truth)))
        })
        .collect::<Result<Vec<_>, TrainError>>()?;
    let mean = |f: fn(&(f64, f64)) -> f64| scores.iter().map(f).sum::<f64>() / n.max(1) as f64;
    let under = |f: fn(&(f64, f64)) -> f64| scores.iter().filter(|s| f(s) < 0.975).count();
    let mut m = serde_json::Map::new();
    m.insert("iou_input".into(), serde_json::json!(mean(|s| s.0)));
    m.insert("iou".into(), serde_json::json!(mean(|s| s.1)));
    m.insert("under_975_input".into(), serde_json::json!(under(|s| s.0)));
    m.insert("under_975".into(), serde_json::json!(under(|s| s.1)));
    m.insert("images".into(), serde_json::json!(n));
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_recipes_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes");
        for scale in ["cpu", "paper"] {
            let r: EdgeRecipe = crate::recipe::read(&dir.join(format!("edge-{scale}.toml"))).expect("parses");
            assert!(r.schedule.steps > 0 && r.schedule.batch > 0);
            config(&r).check().expect("valid sizes");
        }
    }

    #[test]
    fn the_weighted_bce_counts_only_weighted_pixels() {
        let d = Device::flex();
        let t4 = |v: &[f32]| Tensor::<1>::from_floats(v, &d).reshape([1, 1, 1, v.len()]);
        // A wrong confident pixel of weight 0 costs nothing.
        let l = weighted_bce(t4(&[10.0, -10.0]), t4(&[1.0, 1.0]), t4(&[1.0, 0.0]));
        assert!(scalar(&l) < 1e-3);
        let l = weighted_bce(t4(&[10.0, -10.0]), t4(&[1.0, 1.0]), t4(&[1.0, 1.0]));
        assert!((scalar(&l) - 5.0).abs() < 1e-2);
    }
}
