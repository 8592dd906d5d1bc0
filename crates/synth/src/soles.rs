//! `toolchain gen-soles`: the dataset on disk (`DESIGN.md`, "Files on disk").
//!
//! Scenes `0..n` are split 80/10/10 in index order (train first, test last; at least
//! one val and one test scene once `n >= 3`). A train or val scene is one image under a
//! lighting condition drawn from its stream (standard half the time, brighter and
//! darker a quarter each, so a learned segmenter sees all three); a test scene is three
//! images, one per condition. Image ids are `3 * scene + k + 1`, `k` the condition's
//! index for test scenes and 0 otherwise; files are named by id.

use crate::SynthError;
use crate::classes::{self, CanonicalSole};
use crate::noise::mix64;
use crate::render::{self, Background, Look};
use crate::scene::{self, SceneGeometry};
use crate::world::{World, heldout, random};
use formats::coco::{self, Annotation, Category, Coco, ImageEntry, Info, Rle};
use formats::image::{Channels, write_mask_png, write_png};
use formats::io::{create_dir_all, read_json, write_json, write_json_compact};
use formats::truth::{self, Areas, BurrTruth, ClampTruth, Keypoints, Lighting, SolePose, Truth};
use geom::{Camera, Mask, Point, raster};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Version of the files this module writes.
pub const FORMAT_VERSION: u32 = 1;
/// The three splits, in scene order.
pub const SPLITS: [&str; 3] = ["train", "val", "test"];

/// What to generate.
#[derive(Debug, Clone)]
pub struct GenSoles {
    /// Number of scenes.
    pub n: u64,
    /// The seed everything flows from.
    pub seed: u64,
    /// The camera (also written as `camera.json`).
    pub camera: Camera,
    /// The appearance model (`--world`).
    pub world: World,
}

/// One shard of a job array: scenes `i` with `i % count == index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, from 0.
    pub index: u64,
    /// How many shards.
    pub count: u64,
}

impl std::str::FromStr for Shard {
    type Err = SynthError;

    /// Parses `I/N`, `I` from 0 and below `N`.
    fn from_str(s: &str) -> Result<Self, SynthError> {
        let bad = || SynthError::InvalidArgument(format!("--shard must be I/N with 0 <= I < N, got {s:?}"));
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (u64, u64) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }
}

/// Scenes per split for `n` scenes: `[train, val, test]`.
pub fn split_counts(n: u64) -> [u64; 3] {
    let tenth = ((n as f64) / 10.0).round() as u64;
    let k = if n >= 3 { tenth.max(1) } else { 0 };
    [n - 2 * k, k, k]
}

/// The split of scene `i` of `n`.
pub fn split_of(i: u64, n: u64) -> usize {
    let [tr, va, _] = split_counts(n);
    if i < tr {
        0
    } else if i < tr + va {
        1
    } else {
        2
    }
}

/// `dataset.json`: what the folder holds (no time stamps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always `toolchain gen-soles`.
    pub generator: String,
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The seed.
    pub seed: u64,
    /// Number of scenes.
    pub n_scenes: u64,
    /// Scenes and images per split.
    pub splits: Vec<SplitCount>,
    /// The sole classes.
    pub classes: Vec<ClassInfo>,
    /// Lighting of each split.
    pub lighting: String,
    /// The world recipe, where it is not the default world.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world: Option<World>,
}

/// Counts of one split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitCount {
    /// `train`, `val` or `test`.
    pub split: String,
    /// Scenes.
    pub scenes: u64,
    /// Images (three a test scene).
    pub images: u64,
}

/// One class in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassInfo {
    /// COCO category id.
    pub id: u32,
    /// Name.
    pub name: String,
    /// Length at size scale 1, mm.
    pub nominal_length_mm: f64,
    /// Lengths of the sizes, mm.
    pub sizes_mm: Vec<f64>,
}

impl GenSoles {
    /// The manifest of this dataset.
    pub fn manifest(&self) -> Manifest {
        let counts = split_counts(self.n);
        Manifest {
            generator: "toolchain gen-soles".into(),
            format_version: FORMAT_VERSION,
            seed: self.seed,
            n_scenes: self.n,
            splits: SPLITS
                .iter()
                .zip(counts)
                .map(|(s, c)| SplitCount { split: (*s).into(), scenes: c, images: if *s == "test" { 3 * c } else { c } })
                .collect(),
            classes: classes::classes()
                .iter()
                .enumerate()
                .map(|(i, c)| ClassInfo {
                    id: i as u32 + 1,
                    name: c.name.into(),
                    nominal_length_mm: c.nominal_length_mm,
                    sizes_mm: classes::SIZE_SCALES.iter().map(|s| round(s * c.nominal_length_mm, 2)).collect(),
                })
                .collect(),
            lighting: "train and val: one image a scene, standard 1/2, brighter 1/4, darker 1/4; test: every scene under all three".into(),
            world: (self.world != World::Default).then(|| self.world.clone()),
        }
    }
}

fn round(v: f64, decimals: i32) -> f64 {
    let k = 10f64.powi(decimals);
    (v * k).round() / k
}

fn px(p: Point) -> [f64; 2] {
    [round(p.x, 3), round(p.y, 3)]
}

/// One rendered image of a scene with all its annotations.
pub struct RenderedImage {
    /// COCO image id.
    pub id: u64,
    /// Split index into [`SPLITS`].
    pub split: usize,
    /// Lighting condition.
    pub lighting: Lighting,
    /// 8-bit RGB, row-major.
    pub rgb: Vec<u8>,
}

/// A scene: its geometry, its masks and its images.
pub struct RenderedScene {
    /// Scene index.
    pub index: u64,
    /// Geometry in pixels of the ideal (undistorted) image; [`photo_px`] maps them into
    /// the photo of a camera with distortion.
    pub geometry: SceneGeometry,
    /// The full sole with burrs.
    pub full: Mask,
    /// The visible sole (clamps cut out).
    pub visible: Mask,
    /// The nominal sole.
    pub nominal: Mask,
    /// One image, or three for a test scene.
    pub images: Vec<RenderedImage>,
}

/// Canonical outlines of the classes (computed once per run).
pub fn canonical_soles() -> Vec<CanonicalSole> {
    classes::classes().iter().map(|c| c.canonical()).collect()
}

/// A point of the ideal image in the photo of `cam` (itself for a camera without
/// distortion, bit for bit).
pub fn photo_px(cam: &Camera, p: Point) -> Point {
    if cam.is_distorted() { cam.distort_pixel(p) } else { p }
}

/// The warp from the ideal image to the photo of a camera with distortion, computed
/// once a camera for the run.
fn lens_of(cam: &Camera) -> Result<std::sync::Arc<geom::lens::Remap>, geom::GeomError> {
    use std::sync::{Arc, Mutex, OnceLock};
    static CACHE: OnceLock<Mutex<Vec<(Camera, Arc<geom::lens::Remap>)>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(Vec::new()));
    // A poisoned lock still holds finished warps only.
    let lock = || cache.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some((_, m)) = lock().iter().find(|(c, _)| c == cam) {
        return Ok(m.clone());
    }
    let m = Arc::new(geom::lens::Remap::distort(cam)?);
    lock().push((cam.clone(), m.clone()));
    Ok(m)
}

/// Salt of the appearance stream of the worlds other than the default.
const WORLD_STREAM: u64 = 0x574F_524C_44;

/// Renders scene `i`: a pure function of `(seed, i)` (and `n`, which decides the split).
pub fn render_scene(cfg: &GenSoles, soles: &[CanonicalSole], i: u64) -> RenderedScene {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(i);
    // Drawn through the ideal pinhole; a lens's distortion is applied to the images below.
    let ideal = cfg.camera.ideal();
    let cam = &ideal;
    let geometry = scene::sample(&mut rng, soles, cam);
    let look = Look::sample(&mut rng, &geometry, cam.width, cam.height);
    let split = split_of(i, cfg.n);
    let lightings: Vec<Lighting> = if split == 2 {
        Lighting::ALL.to_vec()
    } else {
        let r: f64 = rng.random();
        vec![if r < 0.5 {
            Lighting::Standard
        } else if r < 0.75 {
            Lighting::Brighter
        } else {
            Lighting::Darker
        }]
    };
    let seeds: Vec<(Lighting, u64, u64)> = lightings
        .iter()
        .map(|&l| {
            let k = if split == 2 { Lighting::ALL.iter().position(|&x| x == l).unwrap_or(0) as u64 } else { 0 };
            (l, k, mix64(cfg.seed ^ mix64(i.wrapping_mul(3) + k)))
        })
        .collect();
    // Other worlds draw their look from a stream of their own, after the default
    // world's draws: the geometry and the lighting tags stay those of the seed.
    let mut appearance = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ WORLD_STREAM));
    appearance.set_stream(i);
    let rgbs: Vec<Vec<u8>> = match &cfg.world {
        World::Default => {
            let rad = render::radiance(&geometry, &look, cam.width, cam.height);
            seeds.iter().map(|&(l, _, s)| render::expose(&rad, &look, l, s)).collect()
        }
        World::Random(w) => {
            let look = random::RandomLook::sample(&mut appearance, w, &geometry, cam.width, cam.height);
            let rad = random::radiance(&geometry, &look, cam.width, cam.height);
            seeds.iter().map(|&(l, _, s)| random::expose(&rad, &look, l, s)).collect()
        }
        World::Heldout(_) => {
            let look = heldout::HeldoutLook::sample(&mut appearance, &geometry, cam.width, cam.height);
            let scene = heldout::shade(&geometry, &look, cam.width, cam.height);
            seeds.iter().map(|&(l, _, s)| heldout::photograph(&scene, &look, l, s)).collect()
        }
    };
    let (mut full, mut visible, mut nominal) = masks(&geometry, cam);
    // A camera with distortion: the ideal image drawn above, warped into its photo
    // (`generate` checks first that the warp exists; a camera whose lens cannot be
    // inverted draws the ideal image, and `generate` refuses it).
    let lens = if cfg.camera.is_distorted() { lens_of(&cfg.camera).ok() } else { None };
    let rgbs: Vec<Vec<u8>> = match &lens {
        Some(l) => {
            (full, visible, nominal) = (l.mask(&full), l.mask(&visible), l.mask(&nominal));
            rgbs.iter().map(|rgb| l.image(rgb, 3)).collect()
        }
        None => rgbs,
    };
    let images = seeds
        .iter()
        .zip(rgbs)
        .map(|(&(l, k, _), rgb)| RenderedImage { id: 3 * i + k + 1, split, lighting: l, rgb })
        .collect();
    RenderedScene { index: i, geometry, full, visible, nominal, images }
}

/// The full, visible and nominal masks of a scene.
pub fn masks(g: &SceneGeometry, cam: &Camera) -> (Mask, Mask, Mask) {
    let full = raster::fill_polygon(&g.full_px, cam.width, cam.height);
    let mut visible = full.clone();
    for k in &g.clamps {
        visible.clear_disc(k.center_px, k.r_px);
    }
    (full, visible, raster::fill_polygon(&g.nominal_px, cam.width, cam.height))
}

fn image_name(id: u64) -> String {
    format!("{id:06}.png")
}

/// The truth of one image of a scene.
pub fn truth_of(cfg: &GenSoles, s: &RenderedScene, img: &RenderedImage) -> Result<Truth, SynthError> {
    let g = &s.geometry;
    let class = &classes::classes()[g.class_index];
    let split = SPLITS[img.split];
    // The geometry is the ideal image's: millimetres through the ideal pinhole, pixels
    // where the photo shows them.
    let ideal = cfg.camera.ideal();
    let to_mm = |p: &Point| -> Result<[f64; 3], SynthError> {
        let b = ideal.pixel_to_base(*p).map_err(|e| SynthError::InvalidArgument(e.to_string()))?;
        Ok([round(b.x, 3), round(b.y, 3), round(b.z, 3)])
    };
    let px = |p: Point| px(photo_px(&cfg.camera, p));
    let burrs = g
        .burrs
        .iter()
        .enumerate()
        .map(|(j, b)| {
            Ok(BurrTruth {
                id: j as u32,
                height_mm: round(b.height_mm, 3),
                length_mm: round(b.length_mm, 3),
                region_px: b.region_px.iter().map(|&p| px(p)).collect(),
                path_px: b.path_px.iter().map(|&p| px(p)).collect(),
                path_mm: b.path_px.iter().map(to_mm).collect::<Result<_, SynthError>>()?,
            })
        })
        .collect::<Result<Vec<_>, SynthError>>()?;
    Ok(Truth {
        version: FORMAT_VERSION,
        image_id: img.id,
        scene: s.index,
        split: split.into(),
        file: format!("images/{split}/{}", image_name(img.id)),
        full_mask: format!("masks/{split}/{:06}_full.png", img.id),
        class: class.name.into(),
        category_id: g.class_index as u32 + 1,
        lighting: img.lighting,
        side: g.side,
        pose: SolePose {
            scale_px_per_mm: round(g.px_per_mm * g.size_scale, 6),
            size_scale: g.size_scale,
            length_mm: round(class.nominal_length_mm * g.size_scale, 3),
            rotation_deg: round(g.rotation.to_degrees(), 6),
            translation_px: px(g.origin_px),
            mirrored: g.side == truth::Side::Left,
        },
        keypoints: Keypoints { center_px: px(g.center_px), tip_px: px(g.tip_px) },
        nominal: g.nominal_px.iter().map(|&p| px(p)).collect(),
        burrs,
        clamps: g.clamps.iter().map(|k| ClampTruth { center_px: px(k.center_px), r_px: round(k.r_px, 3) }).collect(),
        areas: Areas { visible_px: s.visible.area(), full_px: s.full.area(), nominal_px: s.nominal.area() },
    })
}

/// The COCO image and annotation of one image.
pub fn coco_of(s: &RenderedScene, img: &RenderedImage, cam: &Camera) -> (ImageEntry, Annotation) {
    let g = &s.geometry;
    let px = |p: Point| px(photo_px(cam, p));
    let entry = ImageEntry { id: img.id, file_name: image_name(img.id), width: cam.width, height: cam.height };
    let [cx, cy] = px(g.center_px);
    let [tx, ty] = px(g.tip_px);
    let ann = Annotation {
        id: img.id,
        image_id: img.id,
        category_id: g.class_index as u32 + 1,
        segmentation: Rle { size: [cam.height, cam.width], counts: formats::rle::encode(&s.visible) },
        area: s.visible.area() as f64,
        bbox: coco::mask_bbox(&s.visible),
        iscrowd: 0,
        keypoints: vec![round(cx, 2), round(cy, 2), 2.0, round(tx, 2), round(ty, 2), 2.0],
        num_keypoints: 2,
    };
    (entry, ann)
}

/// Writes one scene's files: image, full mask and truth for each of its images.
fn write_scene(
    out: &Path,
    cfg: &GenSoles,
    s: &RenderedScene,
) -> Result<Vec<(usize, ImageEntry, Annotation)>, SynthError> {
    let cam = &cfg.camera;
    let mut entries = Vec::with_capacity(s.images.len());
    for img in &s.images {
        let t = truth_of(cfg, s, img)?;
        write_png(&out.join(&t.file), cam.width, cam.height, Channels::Rgb, &img.rgb)?;
        write_mask_png(&out.join(&t.full_mask), &s.full)?;
        write_json_compact(&out.join(format!("truth/{}/{:06}.json", SPLITS[img.split], img.id)), &t)?;
        let (e, a) = coco_of(s, img, cam);
        entries.push((img.split, e, a));
    }
    Ok(entries)
}

fn categories() -> Vec<Category> {
    classes::classes().iter().enumerate().map(|(i, c)| Category::sole(i as u32 + 1, c.name)).collect()
}

fn coco_file(seed: u64, split: &str, mut images: Vec<ImageEntry>, mut annotations: Vec<Annotation>) -> Coco {
    images.sort_unstable_by_key(|e| e.id);
    annotations.sort_unstable_by_key(|a| a.id);
    Coco {
        info: Info {
            description: format!("toolchain gen-soles, seed {seed}, split {split}"),
            version: FORMAT_VERSION.to_string(),
        },
        licenses: Vec::new(),
        images,
        annotations,
        categories: categories(),
    }
}

/// A shard's share of the COCO files (`annotations/parts/<split>.<I>-of-<N>.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CocoPart {
    /// `[I, N]`.
    pub shard: [u64; 2],
    /// The shard's images of the split.
    pub images: Vec<ImageEntry>,
    /// Their annotations.
    pub annotations: Vec<Annotation>,
}

/// Checks `out` and prepares it: a new or empty folder, or one that holds this very
/// dataset (so that shards and re-runs write into it). Nothing is written before the
/// checks pass.
fn prepare_output(out: &Path, cfg: &GenSoles) -> Result<(), SynthError> {
    let want = cfg.manifest();
    crate::output::check::<Manifest>(out, "dataset.json", "gen-soles", |m| {
        if *m == want {
            Ok(())
        } else {
            Err(format!("seed {}, {} scenes, format {}", m.seed, m.n_scenes, m.format_version))
        }
    })?;
    create_dir_all(out)?;
    for sub in ["images", "masks", "truth"] {
        for split in SPLITS {
            create_dir_all(&out.join(sub).join(split))?;
        }
    }
    create_dir_all(&out.join("annotations"))?;
    create_dir_all(&out.join("templates"))?;
    Ok(())
}

/// What a run wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Scenes written by this run.
    pub scenes: u64,
    /// Images written by this run.
    pub images: u64,
}

/// Renders the template photograph of each class: the nominal right sole on white.
pub fn render_template(cfg: &GenSoles, soles: &[CanonicalSole], class_index: usize) -> Vec<u8> {
    // Templates are the ideal pinhole's: the planner matches undistorted photos.
    let ideal = cfg.camera.ideal();
    let cam = &ideal;
    let g = scene::template_geometry(soles, class_index, cam);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(u64::MAX - class_index as u64);
    let look = Look::sample_on(&mut rng, &g, cam.width, cam.height, Background::White);
    let rad = render::radiance(&g, &look, cam.width, cam.height);
    render::expose(&rad, &look, Lighting::Standard, mix64(cfg.seed ^ (u64::MAX - class_index as u64)))
}

/// Generates the dataset (or one shard of it) into `out`. `progress` is called once per
/// finished scene, from worker threads.
pub fn generate(
    out: &Path,
    cfg: &GenSoles,
    shard: Option<Shard>,
    progress: &(dyn Fn() + Sync),
) -> Result<Summary, SynthError> {
    if cfg.n == 0 {
        return Err(SynthError::InvalidArgument("--n must be at least 1".into()));
    }
    cfg.camera.validate().map_err(|e| SynthError::InvalidArgument(e.to_string()))?;
    if cfg.camera.is_distorted() {
        // Once here, so that render_scene finds the warp in the cache.
        lens_of(&cfg.camera).map_err(|e| {
            SynthError::InvalidArgument(format!("--camera: its distortion cannot be inverted over the image: {e}"))
        })?;
    }
    prepare_output(out, cfg)?;
    write_json(&out.join("dataset.json"), &cfg.manifest())?;
    formats::camera::write_camera(&out.join("camera.json"), &cfg.camera)?;
    let soles = canonical_soles();
    for (c, class) in classes::classes().iter().enumerate() {
        let rgb = render_template(cfg, &soles, c);
        write_png(
            &out.join(format!("templates/{}.png", class.name)),
            cfg.camera.width,
            cfg.camera.height,
            Channels::Rgb,
            &rgb,
        )?;
    }
    let (first, step) = shard.map_or((0, 1), |s| (s.index, s.count));
    let todo = if first >= cfg.n { 0 } else { (cfg.n - first).div_ceil(step) };
    // The scenes in chunks: each chunk's COCO entries are streamed to disk as they come,
    // so memory stays flat in `n`.
    let mut streams = SPLITS.map(|split| CocoStream::new(out, split));
    let mut images = 0;
    let mut k = 0;
    while k < todo {
        let chunk: Vec<u64> = (k..todo.min(k + SCENE_CHUNK)).map(|j| first + j * step).collect();
        let per_scene: Vec<Vec<(usize, ImageEntry, Annotation)>> = chunk
            .par_iter()
            .map(|&i| {
                let scene = render_scene(cfg, &soles, i);
                let r = write_scene(out, cfg, &scene);
                progress();
                r
            })
            .collect::<Result<_, _>>()?;
        for (split, e, a) in per_scene.into_iter().flatten() {
            streams[split].push(&e, &a)?;
            images += 1;
        }
        k += SCENE_CHUNK;
    }
    for (split, stream) in SPLITS.iter().zip(streams) {
        match shard {
            None => {
                let info = Info {
                    description: format!("toolchain gen-soles, seed {}, split {split}", cfg.seed),
                    version: FORMAT_VERSION.to_string(),
                };
                let head = format!("{{\"info\":{},\"licenses\":[],\"images\":[", json(&info, out)?);
                let tail = format!("],\"categories\":{}}}", json(&categories(), out)?);
                stream.finish(&out.join(format!("annotations/{split}.json")), &head, "],\"annotations\":[", &tail)?;
            }
            Some(s) => {
                create_dir_all(&out.join("annotations/parts"))?;
                let head = format!("{{\"shard\":[{},{}],\"images\":[", s.index, s.count);
                let path = out.join(format!("annotations/parts/{split}.{}-of-{}.json", s.index, s.count));
                stream.finish(&path, &head, "],\"annotations\":[", "]}")?;
            }
        }
    }
    Ok(Summary { scenes: todo, images })
}

/// Scenes rendered at once between two appends to the COCO streams.
const SCENE_CHUNK: u64 = 2048;

/// Compact JSON of `v` (a COCO file's piece), errors naming `out`.
fn json<T: Serialize>(v: &T, out: &Path) -> Result<String, SynthError> {
    serde_json::to_string(v).map_err(|e| formats::FormatError::invalid(out, e.to_string()).into())
}

/// One split's COCO images and annotations, streamed to two temporary files in
/// `annotations/` as the scenes come, in id order, then joined into the final file: the
/// bytes `serde_json::to_vec` of the whole [`Coco`] (or [`CocoPart`]) would give.
struct CocoStream {
    parts: [(PathBuf, Option<std::io::BufWriter<std::fs::File>>, bool); 2],
}

impl CocoStream {
    fn new(out: &Path, split: &str) -> Self {
        let tmp = |what: &str| out.join(format!("annotations/.{split}.{what}.tmp-{}", std::process::id()));
        Self { parts: [(tmp("images"), None, true), (tmp("annotations"), None, true)] }
    }

    /// Appends an image and its annotation.
    fn push(&mut self, e: &ImageEntry, a: &Annotation) -> Result<(), SynthError> {
        use std::io::Write;
        let texts = [serde_json::to_vec(e), serde_json::to_vec(a)];
        for ((path, writer, first), text) in self.parts.iter_mut().zip(texts) {
            let text = text.map_err(|err| formats::FormatError::invalid(&*path, err.to_string()))?;
            if writer.is_none() {
                let f = std::fs::File::create(&*path).map_err(|err| formats::FormatError::io(&*path, err))?;
                *writer = Some(std::io::BufWriter::new(f));
            }
            let w = writer.as_mut().ok_or_else(|| formats::FormatError::invalid(&*path, "not open"))?;
            let r = if *first { Ok(()) } else { w.write_all(b",") }.and_then(|()| w.write_all(&text));
            r.map_err(|err| formats::FormatError::io(&*path, err))?;
            *first = false;
        }
        Ok(())
    }

    /// Writes `head`, the images, `mid`, the annotations, `tail` and a line break to
    /// `path` atomically, and removes the temporary files.
    fn finish(self, path: &Path, head: &str, mid: &str, tail: &str) -> Result<(), SynthError> {
        use std::io::Write;
        let mut parts = Vec::with_capacity(2);
        for (p, w, _) in self.parts {
            // Closed before it is read back.
            if let Some(w) = w {
                w.into_inner().map_err(|e| formats::FormatError::io(&p, e.into_error()))?;
            }
            parts.push(p);
        }
        let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
        tmp_name.push(format!(".tmp-{}", std::process::id()));
        let tmp = path.with_file_name(tmp_name);
        let result = (|| -> std::io::Result<()> {
            let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
            for (piece, part) in [head, mid].iter().zip(&parts) {
                f.write_all(piece.as_bytes())?;
                if part.exists() {
                    std::io::copy(&mut std::fs::File::open(part)?, &mut f)?;
                }
            }
            f.write_all(tail.as_bytes())?;
            f.write_all(b"\n")?;
            f.flush()
        })();
        for p in &parts {
            let _ = std::fs::remove_file(p);
        }
        if let Err(e) = result {
            let _ = std::fs::remove_file(&tmp);
            return Err(formats::FormatError::io(path, e).into());
        }
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            formats::FormatError::io(path, e).into()
        })
    }
}

/// `toolchain merge-shards DIR`: writes `annotations/<split>.json` from the parts that
/// every shard wrote, after checking that all shards of one count are there and that
/// the images add up to the manifest's counts, then removes `annotations/parts`.
pub fn merge_shards(dir: &Path) -> Result<Summary, SynthError> {
    let manifest: Manifest = read_json(&dir.join("dataset.json"))?;
    let parts_dir = dir.join("annotations/parts");
    let err = |msg: String| SynthError::Shards { path: dir.into(), msg };
    let listing = std::fs::read_dir(&parts_dir).map_err(|e| formats::FormatError::io(&parts_dir, e))?;
    let mut found: Vec<(String, u64, u64, PathBuf)> = Vec::new();
    for entry in listing {
        let path = entry.map_err(|e| formats::FormatError::io(&parts_dir, e))?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_owned();
        let Some(stem) = name.strip_suffix(".json") else {
            continue;
        };
        let parsed = stem.split_once('.').and_then(|(split, rest)| {
            let (i, n) = rest.split_once("-of-")?;
            Some((split.to_owned(), i.parse().ok()?, n.parse().ok()?))
        });
        match parsed {
            Some((split, i, n)) if SPLITS.contains(&split.as_str()) => found.push((split, i, n, path)),
            _ => return Err(err(format!("unexpected file {name} in annotations/parts"))),
        }
    }
    let counts: std::collections::BTreeSet<u64> = found.iter().map(|f| f.2).collect();
    let n = match counts.len() {
        0 => {
            return Err(err("no shard parts in annotations/parts: run gen-soles with --shard first".into()));
        }
        1 => *counts.iter().next().unwrap_or(&1),
        _ => return Err(err(format!("parts from different shard counts {counts:?}"))),
    };
    let mut total = 0;
    let mut merged = Vec::with_capacity(SPLITS.len());
    for (k, split) in SPLITS.iter().enumerate() {
        let (mut imgs, mut anns) = (Vec::new(), Vec::new());
        let mut missing = Vec::new();
        for i in 0..n {
            match found.iter().find(|f| f.0 == *split && f.1 == i) {
                Some(f) => {
                    let part: CocoPart = read_json(&f.3)?;
                    imgs.extend(part.images);
                    anns.extend(part.annotations);
                }
                None => missing.push(i),
            }
        }
        if !missing.is_empty() {
            return Err(err(format!("shards {missing:?} of {n} have not written their {split} part yet")));
        }
        let expected = manifest.splits.get(k).map_or(0, |s| s.images);
        if imgs.len() as u64 != expected {
            return Err(err(format!("{split}: the parts hold {} images, the manifest says {expected}", imgs.len())));
        }
        total += imgs.len() as u64;
        merged.push((split, coco_file(manifest.seed, split, imgs, anns)));
    }
    // Every part checked and read: the COCO files are written, then the parts go, so the
    // folder is the one a single run writes.
    for (split, coco) in &merged {
        write_json_compact(&dir.join(format!("annotations/{split}.json")), coco)?;
    }
    std::fs::remove_dir_all(&parts_dir).map_err(|e| formats::FormatError::io(&parts_dir, e))?;
    Ok(Summary { scenes: manifest.n_scenes, images: total })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_add_up() {
        assert_eq!(split_counts(1), [1, 0, 0]);
        assert_eq!(split_counts(3), [1, 1, 1]);
        assert_eq!(split_counts(10), [8, 1, 1]);
        assert_eq!(split_counts(10_000), [8000, 1000, 1000]);
        assert_eq!((0..10).map(|i| split_of(i, 10)).collect::<Vec<_>>(), [0, 0, 0, 0, 0, 0, 0, 0, 1, 2]);
    }

    #[test]
    fn shard_parsing() {
        assert_eq!("1/4".parse::<Shard>().unwrap(), Shard { index: 1, count: 4 });
        for bad in ["4/4", "1", "a/2", "1/0", "-1/2", ""] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn scenes_are_pure_functions_of_seed_and_index() {
        let cfg = GenSoles { n: 20, seed: 11, camera: Camera::default(), world: World::Default };
        let soles = canonical_soles();
        let a = render_scene(&cfg, &soles, 19);
        let b = render_scene(&cfg, &soles, 19);
        assert_eq!(a.images.len(), 3);
        for (x, y) in a.images.iter().zip(&b.images) {
            assert_eq!(x.rgb, y.rgb);
        }
        let other = GenSoles { seed: 12, ..cfg.clone() };
        assert_ne!(render_scene(&other, &soles, 19).images[0].rgb, a.images[0].rgb);
    }
}
