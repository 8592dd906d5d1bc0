//! `toolchain gen-occlusions`: the paper's Pix2Pix training pairs (Sec. VI-A-2).
//!
//! Ground truth `g` is base mask `g / n_gt` under a random rotation and translation that
//! keep the whole sole inside the `S x S` frame; pair `k` is ground truth `k / per_gt`
//! with 1-4 white discs (radius 10-30 px at `S = 256`) centred on contour pixels of the
//! truth. Each pair is one `2S x S` grey PNG in the pix2pix `aligned` layout: left `A`,
//! the occluded input, right `B`, the truth; the sole is black (0) on white (255), and
//! `A` is `B` with the discs painted white, not one other pixel differing. Ground truth
//! `g` and pair `k` are pure functions of `(seed, g)` and `(seed, k)`.

use crate::SynthError;
use crate::classes::SIZE_SCALES;
use crate::noise::mix64;
use crate::scene::sample_outline;
use crate::soles::{Shard, canonical_soles};
use formats::image::{Channels, encode_png, read_mask_png};
use formats::io::{create_dir_all, read_json, write_atomic, write_json};
use formats::truth::Side;
use geom::{Mask, Point, Similarity, contour, polygon, raster, rect};
use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Share of the frame (`S - 2`) that the longest base mask's diameter spans; all base
/// masks share one scale, so their relative sizes survive, and no rotation can push a
/// sole out of the frame.
pub const SOLE_FRACTION: f64 = 0.8;

/// The settings (everything that decides the bytes written).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OcclusionConfig {
    /// Seed.
    pub seed: u64,
    /// Base masks drawn from the generator (ignored with `masks_dir`).
    pub n_masks: usize,
    /// Ground truths per base mask.
    pub n_gt: usize,
    /// Occluded images per ground truth.
    pub per_gt: usize,
    /// Frame side `S`, pixels.
    pub size: u32,
    /// Disc radius range at `S = 256`, pixels (scaled by `S / 256`).
    pub radius_at_256: [f64; 2],
    /// Discs per occluded image, inclusive range.
    pub discs: [usize; 2],
    /// Share of all pairs in `val`.
    pub val_frac: f64,
    /// Base masks from these files (sorted by name), if given.
    pub masks: Option<Vec<MaskSource>>,
    /// Disc centres moved off the contour pixel, in a random direction, by up to this
    /// share of the radius (0, the paper's recipe: centred on the contour). A clamp's
    /// centre is rarely on the outline: with centres always on it, a network can learn
    /// that the true outline runs through the centre of the bite's arc, and fills past
    /// it where a clamp sits farther out.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub offset: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// A base mask file and the FNV-1a hash of its bytes (so that a re-run with other files
/// of the same names is a different dataset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaskSource {
    /// File name within `--masks`.
    pub file: String,
    /// FNV-1a 64 of the file's bytes, hex.
    pub fnv1a64: String,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OcclusionManifest {
    /// Always `toolchain gen-occlusions`.
    pub generator: String,
    /// Format version, 1.
    pub format_version: u32,
    /// The settings.
    pub config: OcclusionConfig,
    /// Base masks used, as `class/size/side` or file names.
    pub base_masks: Vec<String>,
    /// Pairs in all.
    pub total: usize,
    /// Pairs in train.
    pub train: usize,
    /// Pairs in val.
    pub val: usize,
    /// Whether every pair and `pairs.jsonl` are written.
    pub complete: bool,
}

/// One line of `pairs.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairRecord {
    /// The PNG, relative to the dataset folder.
    pub file: String,
    /// Ground-truth index.
    pub gt: usize,
    /// Base-mask index.
    pub base_mask: usize,
    /// `[cx, cy, r]` in B's pixels: the centre is a contour pixel of B (integers).
    pub discs: Vec<(i64, i64, f64)>,
}

impl OcclusionConfig {
    /// The paper's recipe: 10 masks, 25 ground truths each, 40 occlusions each, S = 256.
    pub fn paper(seed: u64) -> Self {
        Self {
            seed,
            n_masks: 10,
            n_gt: 25,
            per_gt: 40,
            size: 256,
            radius_at_256: [10.0, 30.0],
            discs: [1, 4],
            val_frac: 0.2,
            masks: None,
            offset: 0.0,
        }
    }

    /// Base masks: those read with `--masks`, else `n_masks`.
    pub fn n_base(&self) -> usize {
        self.masks.as_ref().map_or(self.n_masks, Vec::len)
    }

    /// Pairs in all.
    pub fn total(&self) -> usize {
        self.n_base() * self.n_gt * self.per_gt
    }

    /// Pairs in val: `round(val_frac * total)`.
    pub fn n_val(&self) -> usize {
        (self.val_frac * self.total() as f64).round() as usize
    }

    fn check(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::InvalidArgument(m));
        if self.n_base() == 0 || self.n_gt == 0 || self.per_gt == 0 {
            return bad("--n-masks, --n-gt and --per-gt must be at least 1".into());
        }
        if self.size < 16 {
            return bad(format!("--size must be at least 16, got {}", self.size));
        }
        let [lo, hi] = self.radius_at_256;
        if !(lo > 0.0 && lo <= hi && hi.is_finite()) {
            return bad(format!("--radius must be MIN..MAX with 0 < MIN <= MAX, got {lo}..{hi}"));
        }
        if self.discs[0] > self.discs[1] {
            return bad(format!("--discs must be MIN..MAX with MIN <= MAX, got {}..{}", self.discs[0], self.discs[1]));
        }
        if !(0.0..=1.0).contains(&self.offset) {
            return bad(format!("--offset must be in [0, 1], got {}", self.offset));
        }
        if !(0.0..=1.0).contains(&self.val_frac) {
            return bad(format!("--val-frac must be in [0, 1], got {}", self.val_frac));
        }
        Ok(())
    }
}

/// A base mask: an outline (generator) or a bitmap (`--masks`), in its own pixels.
enum Base {
    Outline(Vec<Point>),
    Bitmap(Mask),
}

impl Base {
    /// Points whose convex hull bounds the sole, and its centre.
    fn extent_points(&self) -> Vec<Point> {
        match self {
            Base::Outline(p) => p.clone(),
            Base::Bitmap(m) => contour::outer_contours(m).into_iter().flatten().collect(),
        }
    }
}

/// FNV-1a 64 of bytes.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// Reads and checks every PNG in `dir` (sorted by name): binary, not empty, not touching
/// the border. The first bad file stops everything, named in the error.
pub fn mask_sources(dir: &Path) -> Result<(Vec<MaskSource>, Vec<Mask>), SynthError> {
    let listing = std::fs::read_dir(dir).map_err(|e| formats::FormatError::io(dir, e))?;
    let mut paths: Vec<PathBuf> = listing
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(SynthError::BadOutput { path: dir.into(), msg: "holds no PNG mask".into() });
    }
    let mut sources = Vec::new();
    let mut masks = Vec::new();
    for p in &paths {
        let bytes = std::fs::read(p).map_err(|e| formats::FormatError::io(p, e))?;
        let m = read_mask_png(p)?;
        let bad = |msg: &str| SynthError::Format(formats::FormatError::invalid(p, msg));
        let Some([x0, y0, x1, y1]) = m.bounds() else { return Err(bad("the mask is empty")) };
        if x0 == 0 || y0 == 0 || x1 + 1 == m.width() || y1 + 1 == m.height() {
            return Err(bad("the sole touches the image border, so part of it may be missing"));
        }
        let file = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        sources.push(MaskSource { file, fnv1a64: format!("{:016x}", fnv1a64(&bytes)) });
        masks.push(m);
    }
    Ok((sources, masks))
}

/// The generator's base masks: classes in turn, sizes and sides varied, with burrs as a
/// segmentation of a moulded sole shows them (outline in mm).
fn generator_bases(cfg: &OcclusionConfig) -> (Vec<String>, Vec<Base>) {
    let soles = canonical_soles();
    let names = crate::classes::classes();
    (0..cfg.n_masks)
        .map(|k| {
            let class = k % soles.len();
            let size = SIZE_SCALES[(k + k / soles.len()) % SIZE_SCALES.len()];
            let side = if (k / soles.len()).is_multiple_of(2) { Side::Right } else { Side::Left };
            let mut rng = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ 0x4F43_434C));
            rng.set_stream(1 << 60 | k as u64);
            let o = sample_outline(&mut rng, &soles[class], size, side);
            let side_name = if side == Side::Right { "right" } else { "left" };
            (format!("{}/{size}/{side_name}/{} burrs", names[class].name, o.burrs.len()), Base::Outline(o.full))
        })
        .unzip()
}

/// A ground truth: the mask and its distinct contour pixels.
struct GroundTruth {
    mask: Mask,
    contour: Vec<[i64; 2]>,
}

fn ground_truth(cfg: &OcclusionConfig, base: &Base, centre: Point, scale: f64, g: usize) -> GroundTruth {
    let s = cfg.size;
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ 0x4F43_434C));
    rng.set_stream(g as u64);
    let angle = rng.random_range(0.0..std::f64::consts::TAU);
    // Scale and rotate about the centre, then find the translations that keep the sole
    // one pixel inside the frame.
    let about = Similarity::new(scale, angle, 0.0, 0.0).compose(&Similarity {
        scale: 1.0,
        angle: 0.0,
        translation: -centre.coords,
    });
    let hull: Vec<Point> = rect::convex_hull(&base.extent_points()).iter().map(|&p| about.apply(p)).collect();
    let b = polygon::bounds(&hull).unwrap_or([0.0; 4]);
    let (lo_x, hi_x) = (1.0 - b[0], (f64::from(s) - 2.0 - b[2]).max(1.0 - b[0]));
    let (lo_y, hi_y) = (1.0 - b[1], (f64::from(s) - 2.0 - b[3]).max(1.0 - b[1]));
    let t = geom::Vector::new(rng.random_range(lo_x..=hi_x), rng.random_range(lo_y..=hi_y));
    let place = Similarity { translation: about.translation + t, ..about };
    let mask = match base {
        Base::Outline(p) => raster::fill_polygon(&place.apply_all(p), s, s),
        Base::Bitmap(m) => resample_bitmap(m, &place, s),
    };
    let mut px: Vec<[i64; 2]> =
        contour::outer_contours(&mask).into_iter().flatten().map(|p| [p.x as i64, p.y as i64]).collect();
    px.sort_unstable();
    px.dedup();
    GroundTruth { mask, contour: px }
}

/// Maps a bitmap through `place` into an `s x s` mask: each output pixel is on when at
/// least 5 of its 3x3 sub-samples land on foreground (a box filter, so downscaling does
/// not alias).
fn resample_bitmap(m: &Mask, place: &Similarity, s: u32) -> Mask {
    let inv = place.try_inverse().unwrap_or(Similarity::identity());
    let mut out = Mask::new(s, s);
    let hull: Vec<Point> = contour::outer_contours(m).into_iter().flatten().map(|p| place.apply(p)).collect();
    let Some(b) = polygon::bounds(&hull) else { return out };
    let pad = place.scale + 1.0;
    let (x0, y0) = ((b[0] - pad).floor().max(0.0) as u32, (b[1] - pad).floor().max(0.0) as u32);
    let (x1, y1) = (((b[2] + pad).ceil() as u32).min(s - 1), ((b[3] + pad).ceil() as u32).min(s - 1));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let mut on = 0;
            for j in [-1.0 / 3.0, 0.0, 1.0 / 3.0] {
                for i in [-1.0 / 3.0, 0.0, 1.0 / 3.0] {
                    let q = inv.apply(Point::new(f64::from(x) + i, f64::from(y) + j));
                    on += i32::from(m.get(q.x.round() as i64, q.y.round() as i64));
                }
            }
            if on >= 5 {
                out.set(x, y, true);
            }
        }
    }
    out
}

/// Draws the discs of pair `k` on contour pixels of its truth (moved off them by up to
/// `offset` radii).
fn discs_of(cfg: &OcclusionConfig, gt: &GroundTruth, k: usize) -> Vec<(i64, i64, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ 0x4F43_434C));
    rng.set_stream(1 << 40 | k as u64);
    let count = rng.random_range(cfg.discs[0]..=cfg.discs[1]);
    let k256 = f64::from(cfg.size) / 256.0;
    (0..count)
        .map(|_| {
            let [cx, cy] = gt.contour[rng.random_range(0..gt.contour.len())];
            let r = rng.random_range(cfg.radius_at_256[0]..=cfg.radius_at_256[1]) * k256;
            // No draw without an offset: the paper's recipe keeps its bytes.
            let (cx, cy) = if cfg.offset > 0.0 {
                let (a, d) = (rng.random_range(0.0..std::f64::consts::TAU), rng.random_range(0.0..=cfg.offset) * r);
                ((cx as f64 + d * a.cos()).round() as i64, (cy as f64 + d * a.sin()).round() as i64)
            } else {
                (cx, cy)
            };
            (cx, cy, (r * 1000.0).round() / 1000.0)
        })
        .collect()
}

/// The `2S x S` grey pair: A (B with the discs white) left, B right; sole 0 on 255.
pub fn pair_image(truth: &Mask, discs: &[(i64, i64, f64)]) -> Vec<u8> {
    let s = truth.width() as usize;
    let mut img = vec![255u8; 2 * s * s];
    for (y, row) in truth.as_raw().chunks_exact(s).enumerate() {
        let line = &mut img[y * 2 * s..(y + 1) * 2 * s];
        for (x, &v) in row.iter().enumerate() {
            let g = if v != 0 { 0 } else { 255 };
            line[x] = g;
            line[s + x] = g;
        }
    }
    for &(cx, cy, r) in discs {
        paint_disc(&mut img, s, cx as f64, cy as f64, r);
    }
    img
}

/// Paints white, in the left half, every pixel with `(x - cx)^2 + (y - cy)^2 <= r^2`.
fn paint_disc(img: &mut [u8], s: usize, cx: f64, cy: f64, r: f64) {
    let r2 = r * r;
    let y0 = (cy - r).floor().max(0.0) as usize;
    let y1 = ((cy + r).ceil() as usize).min(s - 1);
    for y in y0..=y1 {
        let dy = y as f64 - cy;
        let half = (r2 - dy * dy).max(0.0).sqrt();
        // The span from the square root, widened by one and then trimmed with the exact
        // test, so no rounding can flip a pixel.
        let xa = ((cx - half).floor() - 1.0).max(0.0) as usize;
        let xb = (((cx + half).ceil() + 1.0) as usize).min(s - 1);
        let row = &mut img[y * 2 * s..y * 2 * s + s];
        for (x, p) in row.iter_mut().enumerate().take(xb + 1).skip(xa) {
            let dx = x as f64 - cx;
            if dx * dx + dy * dy <= r2 {
                *p = 255;
            }
        }
    }
}

/// Which pairs go to val: the first `round(val_frac * total)` of a seeded shuffle.
pub fn val_set(cfg: &OcclusionConfig) -> Vec<bool> {
    let mut order: Vec<usize> = (0..cfg.total()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ 0x4F43_434C));
    rng.set_stream(u64::MAX);
    order.shuffle(&mut rng);
    let mut val = vec![false; cfg.total()];
    for &k in &order[..cfg.n_val()] {
        val[k] = true;
    }
    val
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Pairs written.
    Wrote(usize),
    /// The folder already held this complete dataset.
    AlreadyComplete(usize),
}

fn manifest(cfg: &OcclusionConfig, base_masks: Vec<String>, complete: bool) -> OcclusionManifest {
    OcclusionManifest {
        generator: "toolchain gen-occlusions".into(),
        format_version: 1,
        config: cfg.clone(),
        base_masks,
        total: cfg.total(),
        train: cfg.total() - cfg.n_val(),
        val: cfg.n_val(),
        complete,
    }
}

/// Generates the pairs (or one shard of them) into `out`. `masks` are the bitmaps of
/// `cfg.masks` (from [`mask_sources`]); `progress` is called once per ground truth done.
pub fn generate(
    out: &Path,
    cfg: &OcclusionConfig,
    masks: Vec<Mask>,
    shard: Option<Shard>,
    progress: &(dyn Fn() + Sync),
) -> Result<Outcome, SynthError> {
    cfg.check()?;
    let (names, bases): (Vec<String>, Vec<Base>) = match &cfg.masks {
        Some(src) => (src.iter().map(|m| m.file.clone()).collect(), masks.into_iter().map(Base::Bitmap).collect()),
        None => generator_bases(cfg),
    };
    let path = out.join("manifest.json");
    let found = crate::output::check::<OcclusionManifest>(out, "manifest.json", "gen-occlusions", |m| {
        if m.config == *cfg {
            Ok(())
        } else {
            Err(format!("seed {}, {} pairs of {} px", m.config.seed, m.total, m.config.size))
        }
    })?;
    if let Some(m) = found
        && m.complete
    {
        return Ok(Outcome::AlreadyComplete(m.total));
    }
    for sub in ["train", "val"] {
        create_dir_all(&out.join(sub))?;
    }
    write_json(&path, &manifest(cfg, names.clone(), false))?;

    // One scale for every base mask: the largest diameter spans SOLE_FRACTION of the frame.
    let hulls: Vec<Vec<Point>> = bases.iter().map(|b| rect::convex_hull(&b.extent_points())).collect();
    let diameter = |h: &[Point]| h.iter().flat_map(|a| h.iter().map(move |b| (a - b).norm())).fold(0.0f64, f64::max);
    let largest = hulls.iter().map(|h| diameter(h)).fold(0.0, f64::max).max(1e-9);
    let scale = SOLE_FRACTION * (f64::from(cfg.size) - 2.0) / largest;
    let centres: Vec<Point> = hulls.iter().map(|h| polygon::centroid(h).unwrap_or(h[0])).collect();

    let val = val_set(cfg);
    let n_gts = bases.len() * cfg.n_gt;
    let mine = |k: usize| shard.is_none_or(|s| k as u64 % s.count == s.index);
    let records: Vec<Vec<(usize, PairRecord)>> = (0..n_gts)
        .into_par_iter()
        .map(|g| {
            let b = g / cfg.n_gt;
            let ks: Vec<usize> = (g * cfg.per_gt..(g + 1) * cfg.per_gt).filter(|&k| mine(k)).collect();
            if ks.is_empty() {
                progress();
                return Ok(Vec::new());
            }
            let gt = ground_truth(cfg, &bases[b], centres[b], scale, g);
            let mut recs = Vec::with_capacity(ks.len());
            for k in ks {
                let discs = discs_of(cfg, &gt, k);
                let file = format!("{}/{k:06}.png", if val[k] { "val" } else { "train" });
                let png = encode_png(2 * cfg.size, cfg.size, Channels::Grey, &pair_image(&gt.mask, &discs));
                write_atomic(&out.join(&file), &png)?;
                recs.push((k, PairRecord { file, gt: g, base_mask: b, discs }));
            }
            progress();
            Ok(recs)
        })
        .collect::<Result<_, SynthError>>()?;
    let lines = jsonl(records.into_iter().flatten().map(|r| r.1));
    match shard {
        None => {
            write_atomic(&out.join("pairs.jsonl"), lines.as_bytes())?;
            write_json(&path, &manifest(cfg, names, true))?;
        }
        Some(s) => write_atomic(&out.join(format!("pairs.{}-of-{}.jsonl", s.index, s.count)), lines.as_bytes())?,
    }
    Ok(Outcome::Wrote((0..cfg.total()).filter(|&k| mine(k)).count()))
}

fn jsonl(records: impl Iterator<Item = PairRecord>) -> String {
    let mut s = String::new();
    for r in records {
        // A record always serialises.
        s.push_str(&serde_json::to_string(&r).unwrap_or_default());
        s.push('\n');
    }
    s
}

/// Merges the shards' `pairs.<I>-of-<N>.jsonl` into `pairs.jsonl` (sorted by pair) and
/// marks the manifest complete; refuses when a shard is missing or pairs are missing.
pub fn merge_shards(dir: &Path) -> Result<usize, SynthError> {
    let path = dir.join("manifest.json");
    let m: OcclusionManifest = read_json(&path)?;
    let err = |msg: String| SynthError::Shards { path: dir.into(), msg };
    let mut parts: Vec<(u64, u64, PathBuf)> = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| formats::FormatError::io(dir, e))? {
        let p = e.map_err(|e| formats::FormatError::io(dir, e))?.path();
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let parsed = name.strip_prefix("pairs.").and_then(|r| r.strip_suffix(".jsonl")).and_then(|r| {
            let (i, n) = r.split_once("-of-")?;
            Some((i.parse().ok()?, n.parse().ok()?))
        });
        if let Some((i, n)) = parsed {
            parts.push((i, n, p));
        }
    }
    let counts: std::collections::BTreeSet<u64> = parts.iter().map(|p| p.1).collect();
    let n = match (counts.len(), counts.iter().next()) {
        (1, Some(&n)) => n,
        (0, _) => return Err(err("no pairs.<I>-of-<N>.jsonl parts: run gen-occlusions with --shard first".into())),
        _ => return Err(err(format!("parts from different shard counts {counts:?}"))),
    };
    let missing: Vec<u64> = (0..n).filter(|i| !parts.iter().any(|p| p.0 == *i)).collect();
    if !missing.is_empty() {
        return Err(err(format!("shards {missing:?} of {n} have not written their pairs yet")));
    }
    let mut records: Vec<(usize, PairRecord)> = Vec::new();
    for (_, _, p) in &parts {
        let text = std::fs::read_to_string(p).map_err(|e| formats::FormatError::io(p, e))?;
        for (line_no, line) in text.lines().enumerate() {
            let r: PairRecord =
                serde_json::from_str(line).map_err(|e| err(format!("{}: line {}: {e}", p.display(), line_no + 1)))?;
            let k = pair_index(&r.file).ok_or_else(|| err(format!("{}: bad file name {}", p.display(), r.file)))?;
            records.push((k, r));
        }
    }
    records.sort_unstable_by_key(|r| r.0);
    if records.len() != m.total || records.iter().enumerate().any(|(i, r)| r.0 != i) {
        return Err(err(format!("the parts hold {} pairs, the manifest says {}", records.len(), m.total)));
    }
    write_atomic(&dir.join("pairs.jsonl"), jsonl(records.into_iter().map(|r| r.1)).as_bytes())?;
    write_json(&path, &OcclusionManifest { complete: true, ..m.clone() })?;
    Ok(m.total)
}

fn pair_index(file: &str) -> Option<usize> {
    Path::new(file).file_stem()?.to_str()?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disc_painting_is_exact() {
        let s = 32;
        let mut full = Mask::new(s, s);
        full.as_raw_mut().fill(1);
        let img = pair_image(&full, &[(10, 12, 5.5), (31, 0, 3.0)]);
        for y in 0..s as usize {
            for x in 0..s as usize {
                let inside = |cx: f64, cy: f64, r: f64| (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r;
                let want = if inside(10.0, 12.0, 5.5) || inside(31.0, 0.0, 3.0) { 255 } else { 0 };
                assert_eq!(img[y * 2 * s as usize + x], want, "A at ({x}, {y})");
                assert_eq!(img[y * 2 * s as usize + s as usize + x], 0, "B at ({x}, {y})");
            }
        }
    }

    #[test]
    fn offsets_move_centres_by_at_most_the_share_of_the_radius() {
        let contour: Vec<[i64; 2]> = (0..40).map(|i| [20 + i, 50]).collect();
        let gt = GroundTruth { mask: Mask::new(128, 128), contour };
        let plain = OcclusionConfig::paper(9);
        let moved = OcclusionConfig { offset: 0.5, ..plain.clone() };
        let mut off_contour = 0;
        for k in 0..200 {
            let (a, b) = (discs_of(&plain, &gt, k), discs_of(&moved, &gt, k));
            assert_eq!(a.len(), b.len());
            for (&(_, y, _), &(mx, my, r)) in a.iter().zip(&b) {
                assert_eq!(y, 50, "without an offset every centre is a contour pixel");
                // The nearest contour pixel is within half a radius (and rounding).
                let d = gt
                    .contour
                    .iter()
                    .map(|p| (((p[0] - mx).pow(2) + (p[1] - my).pow(2)) as f64).sqrt())
                    .fold(f64::MAX, f64::min);
                assert!(d <= 0.5 * r + 0.75, "{d} > {r} / 2");
                off_contour += usize::from(my != 50);
            }
        }
        assert!(off_contour > 100, "most centres move: {off_contour}");
        // The radii are drawn as without an offset only for the first disc of a pair (the
        // offset's draws come after it).
        assert_eq!(discs_of(&plain, &gt, 0)[0].2, discs_of(&moved, &gt, 0)[0].2);
    }

    #[test]
    fn val_set_has_the_exact_size() {
        let mut cfg = OcclusionConfig::paper(3);
        cfg.n_masks = 3;
        cfg.per_gt = 7;
        let v = val_set(&cfg);
        assert_eq!(v.len(), 3 * 25 * 7);
        assert_eq!(v.iter().filter(|&&b| b).count(), (0.2f64 * 525.0).round() as usize);
    }
}
