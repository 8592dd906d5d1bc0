//! `toolchain train pix2pix`: the occluded-profile reconstructor on gen-occlusions pairs
//! (or any pix2pix `aligned` folder: `train/` and `val/` of `2S x S` PNGs, A left, B right).
//!
//! One step is the reference's `Pix2PixModel.optimize_parameters`: the generator's
//! output `G(A)`; the discriminator's step on `(A, B)` as real and `(A, G(A))` (detached)
//! as fake, its loss halved; then the generator's step against the updated
//! discriminator, GAN loss plus `lambda_l1` times L1. The GAN loss is the recipe's:
//! `lsgan` (least squares, what the reference's maintainers advise for masks),
//! `vanilla` (the paper's BCE) or `none` (L1 alone, no discriminator).
//!
//! Images are grey in [-1, 1], the sole black; A and B get the same random resize
//! (to `load_size`), crop (to the network's size) and horizontal flip, as the reference's
//! `resize_and_crop` with `--no_flip` unset. The device's generator (dropout) is reseeded
//! from `(seed, step)` every step, so a resumed run repeats an uninterrupted one.

use crate::data::{index_of, prefetch, sample_rng};
use crate::recipe::{DataSpec, Optim, Schedule};
use crate::run::{Pending, Run};
use crate::{Job, Progress, Summary, TrainError, scalar};
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::log_sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use models::pix2pix::{PatchConfig, PatchGan, UnetConfig, UnetGenerator};
use rand::RngExt;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `recipes/pix2pix-<scale>.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pix2pixRecipe {
    /// The seed every random choice flows from.
    pub seed: u64,
    /// Data.
    pub data: DataSpec,
    /// The generator (grey in, grey out: `input_nc` and `output_nc` default to 1).
    pub generator: UnetConfig,
    /// The PatchGAN (`input_nc` defaults to 2: A and B concatenated).
    pub discriminator: PatchConfig,
    /// Losses.
    pub loss: LossSpec,
    /// Adam for both networks (the reference: lr 2e-4, beta1 0.5, linear decay).
    pub optim: Optim,
    /// Steps, batch, checkpoints.
    pub schedule: Schedule,
    /// Augmentation.
    pub augment: Augment,
}

/// Which adversarial loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GanMode {
    /// Least squares on the patch outputs.
    Lsgan,
    /// Binary cross-entropy with logits.
    Vanilla,
    /// No discriminator: L1 alone.
    None,
}

/// Losses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossSpec {
    /// Adversarial loss.
    pub gan: GanMode,
    /// Weight of L1 (the reference's 100).
    pub lambda_l1: f32,
}

/// The reference's `resize_and_crop` and flip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Augment {
    /// Both images are resized (bilinear) to this side, then cropped at random to the
    /// network's (equal: no jitter).
    pub load_size: usize,
    /// Random horizontal flip.
    pub flip: bool,
}

/// The PNGs of a split, sorted, and their side.
struct Index {
    files: Vec<PathBuf>,
    side: usize,
}

fn index(dir: &Path, split: &str) -> Result<Index, TrainError> {
    let d = dir.join(split);
    let rd = std::fs::read_dir(&d).map_err(|e| {
        TrainError::Invalid(format!("{}: not a pix2pix aligned folder (no {split}/ of pairs: {e})", dir.display()))
    })?;
    let mut files: Vec<PathBuf> = rd
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    files.sort();
    let Some(first) = files.first() else {
        return Err(TrainError::Invalid(format!("{}: no PNG pairs", d.display())));
    };
    let img = formats::image::read_png(first)?;
    if img.width != 2 * img.height {
        return Err(TrainError::Invalid(format!(
            "{}: {}x{} is not a 2S x S pair (A left, B right)",
            first.display(),
            img.width,
            img.height
        )));
    }
    Ok(Index { files, side: img.height as usize })
}

/// A and B of one pair in [-1, 1] (grey; an RGB pair is averaged).
fn load_pair(p: &Path, side: usize) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
    let img = formats::image::read_png(p)?;
    if img.width as usize != 2 * side || img.height as usize != side {
        return Err(TrainError::Invalid(format!(
            "{}: {}x{}, not {}x{side} as the first pair",
            p.display(),
            img.width,
            img.height,
            2 * side
        )));
    }
    let grey: Vec<u8> = match img.channels {
        formats::image::Channels::Grey => img.data,
        formats::image::Channels::Rgb => img
            .data
            .chunks_exact(3)
            .map(|c| ((u16::from(c[0]) + u16::from(c[1]) + u16::from(c[2])) / 3) as u8)
            .collect(),
    };
    let w = 2 * side;
    let mut a = Vec::with_capacity(side * side);
    let mut b = Vec::with_capacity(side * side);
    for row in grey.chunks_exact(w) {
        a.extend(row[..side].iter().map(|&v| f32::from(v) / 127.5 - 1.0));
        b.extend(row[side..].iter().map(|&v| f32::from(v) / 127.5 - 1.0));
    }
    Ok((a, b))
}

/// Bilinear resize of a square plane (half-pixel centres, edges clamped).
fn resize(src: &[f32], s: usize, d: usize) -> Vec<f32> {
    if s == d {
        return src.to_vec();
    }
    let k = s as f32 / d as f32;
    let coord = |i: usize| {
        let x = ((i as f32 + 0.5) * k - 0.5).clamp(0.0, (s - 1) as f32);
        let x0 = x.floor() as usize;
        (x0, (x0 + 1).min(s - 1), x - x0 as f32)
    };
    let cols: Vec<_> = (0..d).map(coord).collect();
    let mut out = Vec::with_capacity(d * d);
    for y in 0..d {
        let (y0, y1, fy) = coord(y);
        for &(x0, x1, fx) in &cols {
            let top = src[y0 * s + x0] * (1.0 - fx) + src[y0 * s + x1] * fx;
            let bot = src[y1 * s + x0] * (1.0 - fx) + src[y1 * s + x1] * fx;
            out.push(top * (1.0 - fy) + bot * fy);
        }
    }
    out
}

/// The crop `[x0, y0]` of side `c` from a plane of side `l`, optionally mirrored.
fn crop(src: &[f32], l: usize, x0: usize, y0: usize, c: usize, mirror: bool) -> Vec<f32> {
    let mut out = Vec::with_capacity(c * c);
    for y in 0..c {
        let row = &src[(y0 + y) * l + x0..(y0 + y) * l + x0 + c];
        if mirror {
            out.extend(row.iter().rev());
        } else {
            out.extend_from_slice(row);
        }
    }
    out
}

/// One pair prepared for the network: resized to `load`, cropped to `size`, flipped.
fn prepare(
    a: &[f32],
    b: &[f32],
    side: usize,
    size: usize,
    aug: Option<(&Augment, &mut rand_chacha::ChaCha8Rng)>,
) -> (Vec<f32>, Vec<f32>) {
    match aug {
        Some((g, rng)) => {
            let l = g.load_size.max(size);
            let (ra, rb) = (resize(a, side, l), resize(b, side, l));
            let x0 = rng.random_range(0..=l - size);
            let y0 = rng.random_range(0..=l - size);
            let m = g.flip && rng.random::<bool>();
            (crop(&ra, l, x0, y0, size, m), crop(&rb, l, x0, y0, size, m))
        }
        None => (resize(a, side, size), resize(b, side, size)),
    }
}

struct Batch {
    a: Vec<f32>,
    b: Vec<f32>,
    n: usize,
}

fn make_batch(
    idx: &Index,
    seed: u64,
    batch: usize,
    step: usize,
    size: usize,
    aug: &Augment,
) -> Result<Batch, TrainError> {
    let n = idx.files.len();
    let parts: Vec<_> = (0..batch)
        .into_par_iter()
        .map(|j| {
            let p = (step * batch + j) as u64;
            let (a, b) = load_pair(&idx.files[index_of(seed, n, p)], idx.side)?;
            let mut rng = sample_rng(seed, p);
            Ok(prepare(&a, &b, idx.side, size, Some((aug, &mut rng))))
        })
        .collect::<Result<_, TrainError>>()?;
    let mut out =
        Batch { a: Vec::with_capacity(batch * size * size), b: Vec::with_capacity(batch * size * size), n: batch };
    for (a, b) in parts {
        out.a.extend(a);
        out.b.extend(b);
    }
    Ok(out)
}

/// The adversarial loss of patch logits against "real" or "fake".
fn gan_loss(mode: GanMode, pred: Tensor<4>, real: bool) -> Tensor<1> {
    match mode {
        GanMode::Lsgan => {
            let t = if real { 1.0 } else { 0.0 };
            pred.sub_scalar(t).powi_scalar(2).mean()
        }
        GanMode::Vanilla => {
            // BCE with logits: -log sigmoid(x) for real, -log sigmoid(-x) for fake.
            let x = if real { pred } else { pred.neg() };
            log_sigmoid(x).neg().mean()
        }
        GanMode::None => pred.mean().mul_scalar(0.0),
    }
}

/// Trains (or resumes) the generator and its discriminator.
pub fn train(job: &Job, device: &Device, progress: &dyn Progress) -> Result<Summary, TrainError> {
    let recipe: Pix2pixRecipe = crate::recipe::read(&job.recipe_path)?;
    let recipe_toml = toml::to_string(&recipe).map_err(|e| TrainError::Invalid(e.to_string()))?;
    let cfg = recipe.generator.clone();
    if (cfg.input_nc, cfg.output_nc, recipe.discriminator.input_nc) != (1, 1, 2) {
        return Err(TrainError::Recipe(
            job.recipe_path.clone(),
            "the networks see grey masks: generator input_nc and output_nc 1, discriminator input_nc 2".into(),
        ));
    }
    cfg.check().map_err(|e| TrainError::Recipe(job.recipe_path.clone(), format!("[generator]: {e}")))?;
    recipe.data.only_one(&job.recipe_path)?;
    let data = crate::recipe::data_dir(&recipe.data.dir, job.data.as_deref());
    let idx = index(&data, &recipe.data.train)?;
    let val = index(&data, &recipe.data.val)?;
    let size = cfg.size;
    let ad = device.clone().autodiff();
    ad.seed(recipe.seed);
    let gan = recipe.loss.gan;
    let run = Run::new(&job.runs, "pix2pix");
    let mut g = cfg.init(&ad);
    let mut opt_g = recipe.optim.adam();
    // The discriminator and its Adam state, unless the loss is L1 alone.
    let dcfg = recipe.discriminator.clone();
    let mut disc: Option<(PatchGan, ModuleOptimizer)> =
        (gan != GanMode::None).then(|| (dcfg.init(&ad), recipe.optim.adam()));
    let mut start = 0;
    let mut log = Vec::new();
    let mut pending = Pending::default();
    if job.resume {
        let latest = run.latest(&recipe_toml)?;
        let dir = run.dir().join(&latest.dir);
        let rec = |p: PathBuf| move |e| TrainError::Record(p, e);
        g = g.try_load_file(dir.join("model.bpk")).map_err(rec(dir.join("model.bpk")))?;
        opt_g = opt_g.load(dir.join("optim.bpk")).map_err(rec(dir.join("optim.bpk")))?;
        if let Some((d, opt_d)) = disc.take() {
            disc = Some((
                d.try_load_file(dir.join("disc.bpk")).map_err(rec(dir.join("disc.bpk")))?,
                opt_d.load(dir.join("disc-optim.bpk")).map_err(rec(dir.join("disc-optim.bpk")))?,
            ));
        }
        start = latest.step;
        log = run.log_until(start)?;
        pending = latest.pending.clone();
    } else {
        run.start(job.overwrite)?;
    }
    let total = recipe.schedule.steps;
    let end = crate::run::end_step(job, start, total)?;
    let sched = recipe.schedule.clone();
    let aug = recipe.augment.clone();
    let seed = recipe.seed;
    let idx = std::sync::Arc::new(idx);
    let rx = {
        let idx = idx.clone();
        prefetch(start, end, 3, move |step| make_batch(&idx, seed, sched.batch, step, size, &aug))
    };
    progress.start(start, total);
    let mut ledger = crate::run::Ledger::new(&pending);
    for step in start..end {
        let b = rx.recv().map_err(|_| TrainError::Invalid("the data loader stopped".into()))??;
        ad.seed(seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let a = Tensor::<4>::from_data(TensorData::new(b.a.clone(), [b.n, 1, size, size]), &ad);
        let real = Tensor::<4>::from_data(TensorData::new(b.b.clone(), [b.n, 1, size, size]), &ad);
        let fake = g.forward(a.clone());
        let lr = recipe.optim.lr_at(step, total);
        let (mut d_real, mut d_fake) = (0.0, 0.0);
        let l1 = (fake.clone() - real.clone()).abs().mean();
        // The discriminator's step, then the generator's GAN loss against the updated one.
        let mut g_gan = None;
        if let Some((mut d, mut opt_d)) = disc.take() {
            let pf = d.forward(Tensor::cat(vec![a.clone(), fake.clone().detach()], 1));
            let pr = d.forward(Tensor::cat(vec![a.clone(), real], 1));
            let (lf, lr_) = (gan_loss(gan, pf, false), gan_loss(gan, pr, true));
            (d_fake, d_real) = (scalar(&lf), scalar(&lr_));
            let loss_d = (lf + lr_).mul_scalar(0.5);
            let grads = GradientsParams::from_grads(loss_d.backward(), &d);
            d = opt_d.step(lr, d, grads);
            let frozen = d.clone().no_grad();
            g_gan = Some(gan_loss(gan, frozen.forward(Tensor::cat(vec![a, fake], 1)), true));
            disc = Some((d, opt_d));
        }
        let g_gan_v = g_gan.as_ref().map_or(0.0, scalar);
        let loss_g = match g_gan {
            Some(t) => t + l1.clone().mul_scalar(recipe.loss.lambda_l1),
            None => l1.clone().mul_scalar(recipe.loss.lambda_l1),
        };
        let l1_v = scalar(&l1);
        let grads = GradientsParams::from_grads(loss_g.backward(), &g);
        g = opt_g.step(lr, g, grads);
        let total_v = g_gan_v + f64::from(recipe.loss.lambda_l1) * l1_v;
        let vals = [("total", total_v), ("g_l1", l1_v), ("g_gan", g_gan_v), ("d_real", d_real), ("d_fake", d_fake)];
        let done = step + 1;
        ledger.add(done, &vals)?;
        progress.step(done, total_v, lr);
        let checkpoint = done % recipe.schedule.checkpoint_every == 0 || done == end;
        if done % recipe.schedule.log_every == 0 || done == total {
            let line = ledger.line(done, lr, recipe.schedule.batch, || {
                ((checkpoint || done == total) && recipe.schedule.val_images > 0)
                    .then(|| validate(&g.valid(), &val, size, recipe.schedule.val_images, device))
                    .transpose()
            })?;
            run.append_log(&line)?;
            log.push(line);
        }
        if checkpoint {
            run.save_with(done, &recipe_toml, ledger.pending(), |tmp| {
                let rec = |p: PathBuf| move |e| TrainError::Record(p, e);
                g.clone().save_file(tmp.join("model.bpk")).map_err(rec(tmp.join("model.bpk")))?;
                opt_g.save(tmp.join("optim.bpk")).map_err(rec(tmp.join("optim.bpk")))?;
                if let Some((d, opt_d)) = &disc {
                    d.clone().save_file(tmp.join("disc.bpk")).map_err(rec(tmp.join("disc.bpk")))?;
                    opt_d.save(tmp.join("disc-optim.bpk")).map_err(rec(tmp.join("disc-optim.bpk")))?;
                }
                Ok(())
            })?;
        }
    }
    progress.finish();
    let finished = end == total;
    if finished {
        let g = precise_bn(g, &idx, seed, &recipe.schedule, size, &recipe.augment, &ad)?;
        crate::write_checkpoint(&job.out, "pix2pix", &cfg, &g.valid(), &job.recipe_path, &log)?;
    }
    Ok(Summary { steps: end, finished, log })
}

/// Batches the BatchNorm statistics of the inference checkpoint are averaged over.
pub const PRECISE_BN_BATCHES: usize = 100;

/// "Precise BN" (Wu and Johnson 2021): the generator's BatchNorm running statistics
/// replaced by the plain average of the batch statistics of [`PRECISE_BN_BATCHES`]
/// training batches, with the weights frozen. The running averages that training keeps
/// (momentum 0.1) remember the last few batches only, and the innermost levels of a
/// U-Net see a 2x2 or 1x1 map: their batch statistics are so noisy that the eval-mode
/// generator of the shipped recipe swung between IoU 0.98 and 0.29 on the validation
/// pairs from one checkpoint to the next (log.jsonl). The batches are those that steps
/// `total..` would have drawn, so the result is a function of the recipe and the seed.
fn precise_bn(
    mut g: UnetGenerator,
    idx: &Index,
    seed: u64,
    sched: &Schedule,
    size: usize,
    aug: &Augment,
    ad: &Device,
) -> Result<UnetGenerator, TrainError> {
    let set_momentum = |g: &mut UnetGenerator, m: f64| {
        for l in &mut g.levels {
            for n in [l.down_norm.as_mut(), l.up_norm.as_mut()].into_iter().flatten() {
                n.momentum = m;
            }
        }
    };
    let momentum = g.levels.iter().find_map(|l| l.up_norm.as_ref().map(|n| n.momentum)).unwrap_or(0.1);
    for k in 0..PRECISE_BN_BATCHES {
        let step = sched.steps + k;
        let b = make_batch(idx, seed, sched.batch, step, size, aug)?;
        ad.seed(seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        // Momentum 1 / (k + 1): after batch k the statistics are the mean of batches 0..=k.
        set_momentum(&mut g, 1.0 / (k + 1) as f64);
        let a = Tensor::<4>::from_data(TensorData::new(b.a, [b.n, 1, size, size]), ad);
        let _ = g.forward(a.detach());
    }
    set_momentum(&mut g, momentum);
    Ok(g)
}

/// Scores of a generator's outputs against B over the first `n` validation pairs (the
/// sole is `< 0`): mean L1, whole-mask IoU, the recall of the pixels A hides (sole in B,
/// background in A) and the IoU within 10 px of them.
fn validate(
    g: &UnetGenerator,
    val: &Index,
    size: usize,
    n: usize,
    device: &Device,
) -> Result<serde_json::Map<String, serde_json::Value>, TrainError> {
    let n = n.min(val.files.len());
    let (mut l1, mut iou, mut rec, mut local) = (0.0, 0.0, 0.0, 0.0);
    let (mut with_hidden, mut with_local) = (0usize, 0usize);
    for p in val.files.iter().take(n) {
        let (a, b) = load_pair(p, val.side)?;
        let (a, b) = prepare(&a, &b, val.side, size, None);
        let y = g.forward(Tensor::<4>::from_data(TensorData::new(a.clone(), [1, 1, size, size]), device));
        let y = y.into_data().try_to_vec::<f32>().unwrap_or_default();
        let s = scores(&a, &b, &y, size);
        l1 += s.l1;
        iou += s.iou;
        if let Some(r) = s.hidden_recall {
            rec += r;
            with_hidden += 1;
        }
        if let Some(r) = s.local_iou {
            local += r;
            with_local += 1;
        }
    }
    let mut m = serde_json::Map::new();
    m.insert("l1".into(), serde_json::json!(l1 / n.max(1) as f64));
    m.insert("iou".into(), serde_json::json!(iou / n.max(1) as f64));
    m.insert("hidden_recall".into(), serde_json::json!(rec / with_hidden.max(1) as f64));
    m.insert("occluded_iou".into(), serde_json::json!(local / with_local.max(1) as f64));
    m.insert("pairs".into(), serde_json::json!(n));
    Ok(m)
}

/// Scores of one output (see [`validate`]).
struct Scores {
    l1: f64,
    iou: f64,
    hidden_recall: Option<f64>,
    local_iou: Option<f64>,
}

fn scores(a: &[f32], b: &[f32], y: &[f32], size: usize) -> Scores {
    let l1 = y.iter().zip(b).map(|(p, t)| f64::from((p - t).abs())).sum::<f64>() / y.len().max(1) as f64;
    let iou_over = |keep: &dyn Fn(usize) -> bool| {
        let (mut i, mut u) = (0usize, 0usize);
        for k in 0..y.len() {
            if keep(k) {
                let (p, t) = (y[k] < 0.0, b[k] < 0.0);
                i += usize::from(p && t);
                u += usize::from(p || t);
            }
        }
        (u > 0).then(|| i as f64 / u as f64)
    };
    let hidden: Vec<usize> = (0..b.len()).filter(|&k| b[k] < 0.0 && a[k] >= 0.0).collect();
    let hidden_recall =
        (!hidden.is_empty()).then(|| hidden.iter().filter(|&&k| y[k] < 0.0).count() as f64 / hidden.len() as f64);
    // Within 10 px (Chebyshev) of a hidden pixel.
    let mut near = vec![false; b.len()];
    for &k in &hidden {
        let (x, yy) = ((k % size) as isize, (k / size) as isize);
        for dy in -10..=10isize {
            let v = yy + dy;
            if v < 0 || v >= size as isize {
                continue;
            }
            let lo = (x - 10).max(0) as usize;
            let hi = ((x + 10) as usize).min(size - 1);
            near[v as usize * size + lo..=v as usize * size + hi].iter_mut().for_each(|n| *n = true);
        }
    }
    Scores {
        l1,
        iou: iou_over(&|_| true).unwrap_or(1.0),
        hidden_recall,
        local_iou: if hidden.is_empty() { None } else { iou_over(&|k| near[k]) },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_recipes_parse_and_make_networks() {
        for r in crate::recipe::committed::<Pix2pixRecipe>("pix2pix") {
            r.generator.check().expect("a network");
            assert!(r.augment.load_size >= r.generator.size);
        }
    }

    #[test]
    fn resize_keeps_constants_and_crop_mirrors() {
        let v = vec![0.5f32; 16];
        assert!(resize(&v, 4, 7).iter().all(|&x| (x - 0.5).abs() < 1e-6));
        let ramp: Vec<f32> = (0..16).map(|i| (i % 4) as f32).collect();
        let c = crop(&ramp, 4, 1, 1, 2, true);
        assert_eq!(c, vec![2.0, 1.0, 2.0, 1.0]);
    }

    #[test]
    fn scores_of_a_perfect_and_of_an_unreconstructed_output() {
        // B: a 20x20 sole in a 48x48 frame; A hides its right 4 columns.
        let size = 48;
        let inside = |k: usize| (5..25).contains(&(k % size)) && (5..25).contains(&(k / size));
        let b: Vec<f32> = (0..size * size).map(|k| if inside(k) { -1.0 } else { 1.0 }).collect();
        let a: Vec<f32> = b.iter().enumerate().map(|(k, &v)| if k % size >= 21 { 1.0 } else { v }).collect();
        let perfect = scores(&a, &b, &b, size);
        assert_eq!((perfect.iou, perfect.hidden_recall, perfect.local_iou), (1.0, Some(1.0), Some(1.0)));
        let none = scores(&a, &b, &a, size);
        assert_eq!(none.hidden_recall, Some(0.0));
        assert!((none.iou - 16.0 / 20.0).abs() < 1e-12);
        assert!(none.local_iou.expect("hidden pixels") < none.iou);
    }

    #[test]
    fn lsgan_and_vanilla_are_zero_or_small_where_they_should_be() {
        let d = Device::flex();
        let ones = Tensor::<4>::ones([1, 1, 2, 2], &d);
        assert!(scalar(&gan_loss(GanMode::Lsgan, ones.clone(), true)) < 1e-9);
        assert!((scalar(&gan_loss(GanMode::Lsgan, ones.clone(), false)) - 1.0).abs() < 1e-6);
        let big = ones.mul_scalar(20.0);
        assert!(scalar(&gan_loss(GanMode::Vanilla, big.clone(), true)) < 1e-6);
        assert!(scalar(&gan_loss(GanMode::Vanilla, big, false)) > 19.0);
    }
}
