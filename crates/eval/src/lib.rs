//! `toolchain eval`: the planner measured against the truth of a gen-soles split.
//!
//! - `segm-iou` (Table II): IoU of the segmentation (before reconstruction) with the
//!   visible COCO mask, per lighting condition.
//! - `burrs`: a predicted burr counts when its region overlaps a true burr with IoU >=
//!   0.3 (one to one, best IoU first); `value` is the recall for burrs at least 2 mm
//!   high (a prediction matched to a lower burr is neither right nor wrong there), `by`
//!   the same for all burrs, and the pixel IoU of the burr masks.
//! - `path-error` (Table III): for every matched burr, the mean distance in mm from the
//!   planned waypoints to the true path (the nominal outline under the burr, base frame).

use formats::coco::Coco;
use formats::io::read_json;
use formats::truth::Truth;
use geom::{Mask, Point, distance, raster};
use nalgebra::Vector3;
use planner::pipeline::{Plan, Planner, Segmentation, Waypoint};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

pub mod recon;
pub mod segm_ap;

/// What stops an evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A dataset file is missing or malformed.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// The selection is empty or an argument is wrong.
    #[error("{0}")]
    Invalid(String),
}

/// Which images of the split to score.
#[derive(Debug, Clone, Default)]
pub struct Selection {
    /// Plan from the true visible mask (COCO) instead of segmenting the image: the
    /// planner's accuracy with a perfect segmenter.
    pub oracle_mask: bool,
    /// Only this lighting condition.
    pub lighting: Option<formats::truth::Lighting>,
    /// Only scenes with (`Some(true)`) or without (`Some(false)`) clamps.
    pub clamps: Option<bool>,
}

/// One image of the split with its truth.
pub(crate) struct Item {
    pub(crate) truth: Truth,
    pub(crate) visible: Mask,
    pub(crate) path: PathBuf,
}

/// Refuses a split without gen-soles' truth files (a COCO-only set of `import coco`),
/// for the metrics that need them.
pub fn require_truth(dir: &Path, split: &str) -> Result<(), EvalError> {
    if dir.join("truth").join(split).is_dir() {
        return Ok(());
    }
    Err(EvalError::Invalid(format!(
        "{}: no truth/{split}/: this metric needs gen-soles' truth files; a COCO-only set (`toolchain import coco`) is scored by segm-iou and segm-ap",
        dir.display()
    )))
}

pub(crate) fn load(dir: &Path, split: &str, sel: &Selection) -> Result<Vec<Item>, EvalError> {
    require_truth(dir, split)?;
    let coco: Coco = read_json(&dir.join(format!("annotations/{split}.json")))?;
    let mut items = Vec::new();
    for (img, ann) in coco.images.iter().zip(&coco.annotations) {
        let tp = dir.join(format!("truth/{split}/{:06}.json", img.id));
        let truth: Truth = read_json(&tp)?;
        if sel.lighting.is_some_and(|l| l != truth.lighting) || sel.clamps.is_some_and(|c| c == truth.clamps.is_empty())
        {
            continue;
        }
        let visible = formats::rle::decode(&ann.segmentation.counts, img.width, img.height).ok_or_else(|| {
            formats::FormatError::invalid(
                dir.join(format!("annotations/{split}.json")),
                format!("annotation {}: bad RLE", ann.id),
            )
        })?;
        items.push(Item { path: dir.join("images").join(split).join(&img.file_name), truth, visible });
    }
    if items.is_empty() {
        return Err(EvalError::Invalid(format!("{}: no {split} image matches the selection", dir.display())));
    }
    Ok(items)
}

/// One image of a split with its true visible mask, and its lighting where the set
/// has truth files.
pub(crate) struct MaskItem {
    pub(crate) path: PathBuf,
    pub(crate) visible: Mask,
    pub(crate) lighting: Option<formats::truth::Lighting>,
}

/// The images and true masks of a split: of a gen-soles set (its truth files give the
/// lighting and the selection), or of a COCO-only one (`toolchain import coco`: the
/// annotations alone, no selection).
pub(crate) fn load_masks(dir: &Path, split: &str, sel: &Selection) -> Result<Vec<MaskItem>, EvalError> {
    if dir.join("truth").join(split).is_dir() {
        let items = load(dir, split, sel)?;
        return Ok(items
            .into_iter()
            .map(|it| MaskItem { path: it.path, visible: it.visible, lighting: Some(it.truth.lighting) })
            .collect());
    }
    if sel.lighting.is_some() || sel.clamps.is_some() || sel.oracle_mask {
        return Err(EvalError::Invalid(format!(
            "{}: no truth/{split}/ (a COCO-only set): --lighting, --clamps and --segmenter truth need gen-soles' truth files",
            dir.display()
        )));
    }
    let ann = dir.join(format!("annotations/{split}.json"));
    let coco: Coco = read_json(&ann)?;
    let mut items = Vec::with_capacity(coco.images.len());
    for (img, a) in coco.images.iter().zip(&coco.annotations) {
        if a.image_id != img.id {
            return Err(
                formats::FormatError::invalid(&ann, format!("annotation {}: not image {}'s", a.id, img.id)).into()
            );
        }
        let visible = formats::rle::decode(&a.segmentation.counts, img.width, img.height)
            .ok_or_else(|| formats::FormatError::invalid(&ann, format!("annotation {}: bad RLE", a.id)))?;
        items.push(MaskItem { path: dir.join("images").join(split).join(&img.file_name), visible, lighting: None });
    }
    if items.is_empty() {
        return Err(EvalError::Invalid(format!("{}: no {split} image", ann.display())));
    }
    Ok(items)
}

pub(crate) fn rgb(path: &Path) -> Result<(Vec<u8>, u32, u32), EvalError> {
    let img = formats::image::read_png(path)?;
    let (w, h) = (img.width, img.height);
    Ok((img.into_rgb(), w, h))
}

/// The sole's mask as the planner would segment it (before reconstruction): the model's
/// when the planner has one, else the classic segmenter's, with the planner's edge
/// refinement and the shadow and colour band trims; a photo the one-sole clean-up refuses scores its raw
/// mask.
fn segment(planner: &Planner, path: &Path) -> Result<Mask, EvalError> {
    let (c, w, h) = rgb(path)?;
    let raw = match &planner.segmentation {
        Segmentation::Learned(m) => {
            m.predict(&c, w, h).map_err(|e| EvalError::Invalid(format!("{}: {e}", path.display())))?.raw
        }
        Segmentation::Classic(s) => s.raw(&geom::threshold::rgb_to_grey(&c), w, h),
    };
    Ok(planner.sole_mask(&raw, &c, 3).unwrap_or_else(|_| planner::segment::clean_up(&raw)))
}

/// `{"metric", "value", "n", "by"}` and extra top-level keys.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The metric.
    pub metric: String,
    /// Its value.
    pub value: f64,
    /// Images scored.
    pub n: usize,
    /// Breakdown.
    pub by: Value,
    /// Extra top-level keys (`precision`, `recall`, `pixel_iou` for burrs).
    #[serde(flatten)]
    pub extra: serde_json::Map<String, Value>,
}

/// Table II: segmentation IoU per lighting condition.
pub fn segm_iou(dir: &Path, split: &str, sel: &Selection, planner: &Planner) -> Result<Report, EvalError> {
    let items = load_masks(dir, split, sel)?;
    let scores: Vec<(Option<formats::truth::Lighting>, f64)> = items
        .par_iter()
        .map(|it| {
            let mask = segment(planner, &it.path)?;
            Ok((it.lighting, mask.iou(&it.visible)))
        })
        .collect::<Result<_, EvalError>>()?;
    let mean = |f: &dyn Fn(&Option<formats::truth::Lighting>) -> bool| {
        let v: Vec<f64> = scores.iter().filter(|s| f(&s.0)).map(|s| s.1).collect();
        if v.is_empty() { Value::Null } else { json!(v.iter().sum::<f64>() / v.len() as f64) }
    };
    let mut by = serde_json::Map::new();
    for l in formats::truth::Lighting::ALL {
        by.insert(l.name().into(), mean(&|x| *x == Some(l)));
    }
    let value = scores.iter().map(|s| s.1).sum::<f64>() / scores.len() as f64;
    Ok(Report { metric: "segm-iou".into(), value, n: scores.len(), by: Value::Object(by), extra: Default::default() })
}

/// Per-image outcome of the planner against the truth.
struct Scored {
    /// (truth height mm, matched prediction index) per true burr.
    truth: Vec<(f64, Option<usize>)>,
    preds: Vec<Pred>,
    /// The image file's name.
    image: String,
    inter: u64,
    union: u64,
    template_iou: f64,
    /// Per matched burr: (truth height, mean waypoint distance mm, symmetric mm, share
    /// of waypoint steps that advance along the true, clockwise path, mean angle of the
    /// waypoints' local frames from the true ones in degrees).
    paths: Vec<(f64, f64, f64, f64, f64)>,
    scene: u64,
    failed: bool,
    /// The planned class is the true one (false where `plan` refused).
    class_ok: bool,
}

/// One predicted burr against the truth.
#[derive(Debug, Clone, Copy)]
struct Pred {
    /// The matched true burr's height, mm.
    matched: Option<f64>,
    /// Its own height, mm: above the fitted outline in pixels, at the plane's scale under
    /// its middle.
    height_mm: f64,
    /// The middle of its pixels.
    px: [f64; 2],
}

/// The mean angle, degrees, between the planned waypoints' local frames `[t, n, z']` and
/// the true frames at the nearest points of the true path (base frame, mm): the same
/// construction (`geom::frames::frame`) on the true tangent and the true KP1. `R_TCP =
/// R_burr R'` with one R' for both, so this is also the angle of the planned tool
/// orientation from the true one, whatever R'. `nearest` is each waypoint's
/// `distance::point_polyline` on the true path seen from above. `None` without a
/// waypoint.
fn frame_error_deg(
    waypoints: &[Waypoint],
    nearest: &[Option<(f64, usize, f64)>],
    true_path: &[Vector3<f64>],
    kp1: &Vector3<f64>,
    up: &Vector3<f64>,
) -> Option<f64> {
    let angles: Vec<f64> = waypoints
        .iter()
        .zip(nearest)
        .filter_map(|(w, near)| {
            let (_, seg, t) = (*near)?;
            let (a, b) = (true_path[seg], true_path[(seg + 1).min(true_path.len() - 1)]);
            let truth = geom::frames::frame(&(a + (b - a) * t), &(b - a), kp1, up);
            Some(geom::frames::angle_between_deg(&w.frame, &truth))
        })
        .collect();
    (!angles.is_empty()).then(|| angles.iter().sum::<f64>() / angles.len() as f64)
}

/// Scores one photo's plan. With a `lens`, the plan's pixels are the undistorted
/// photo's: the truth's photo pixels are undistorted the same way before they meet.
fn score(it: &Item, plan: Option<&Plan>, cam: &geom::Camera, lens: Option<&geom::lens::Lens>) -> Scored {
    let (w, h) = (it.visible.width(), it.visible.height());
    let ideal = |m: Mask| match lens {
        Some(l) => l.undistort.mask(&m),
        None => m,
    };
    let truth_masks: Vec<Mask> = it
        .truth
        .burrs
        .iter()
        .map(|b| {
            ideal(raster::fill_polygon(&b.region_px.iter().map(|p| Point::new(p[0], p[1])).collect::<Vec<_>>(), w, h))
        })
        .collect();
    let mut all_truth = Mask::new(w, h);
    for m in &truth_masks {
        all_truth = all_truth.or(m);
    }
    let Some(plan) = plan else {
        return Scored {
            truth: it.truth.burrs.iter().map(|b| (b.height_mm, None)).collect(),
            preds: Vec::new(),
            image: image_name(&it.path),
            inter: 0,
            union: all_truth.area(),
            template_iou: 0.0,
            paths: Vec::new(),
            scene: it.truth.scene,
            failed: true,
            class_ok: false,
        };
    };
    let pred_masks: Vec<Mask> = plan
        .burrs
        .iter()
        .map(|b| {
            let mut m = Mask::new(w, h);
            for &(x, y) in &b.found.pixels {
                m.set(x, y, true);
            }
            m
        })
        .collect();
    let mut all_pred = Mask::new(w, h);
    for m in &pred_masks {
        all_pred = all_pred.or(m);
    }
    let [cx, cy] = it.truth.keypoints.center_px;
    let kp1 = lens.map_or(cam, |l| &l.camera).pixel_to_base(Point::new(cx, cy)).ok().map(|p| p.coords);
    let up = cam.up_base();
    // One-to-one matching, best IoU first.
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, t) in truth_masks.iter().enumerate() {
        for (j, p) in pred_masks.iter().enumerate() {
            let iou = t.iou(p);
            if iou >= 0.3 {
                pairs.push((iou, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut truth: Vec<(f64, Option<usize>)> = it.truth.burrs.iter().map(|b| (b.height_mm, None)).collect();
    let mut preds: Vec<Pred> = plan
        .burrs
        .iter()
        .map(|b| {
            let n = b.found.pixels.len().max(1) as f64;
            let (sx, sy) =
                b.found.pixels.iter().fold((0.0, 0.0), |a, &(x, y)| (a.0 + f64::from(x), a.1 + f64::from(y)));
            let px = [sx / n, sy / n];
            Pred { matched: None, height_mm: b.found.height_px * mm_per_px(cam, px), px }
        })
        .collect();
    let mut paths = Vec::new();
    for (_, i, j) in pairs {
        if truth[i].1.is_some() || preds[j].matched.is_some() {
            continue;
        }
        truth[i].1 = Some(j);
        preds[j].matched = Some(it.truth.burrs[i].height_mm);
        let true_path: Vec<Point> = it.truth.burrs[i].path_mm.iter().map(|p| Point::new(p[0], p[1])).collect();
        let planned: Vec<Point> = plan.burrs[j].waypoints.iter().map(|w| Point::new(w.p_mm.x, w.p_mm.y)).collect();
        // Each waypoint's nearest point on the true path, for the distance, the order and
        // the frames.
        let nearest: Vec<Option<(f64, usize, f64)>> =
            planned.iter().map(|&p| distance::point_polyline(p, &true_path, false)).collect();
        let fwd = nearest.iter().map(|n| n.map_or(f64::INFINITY, |n| n.0)).sum::<f64>() / planned.len().max(1) as f64;
        let back = true_path.iter().map(|&p| distance::distance_to_polyline(p, &planned, false)).sum::<f64>()
            / true_path.len().max(1) as f64;
        // Order: how many steps advance along the true path (clockwise by construction).
        let (arcs, _) = geom::polygon::arc_lengths(&true_path);
        let pos: Vec<f64> = nearest
            .iter()
            .flatten()
            .map(|&(_, seg, t)| arcs[seg] + t * (true_path[(seg + 1).min(true_path.len() - 1)] - true_path[seg]).norm())
            .collect();
        let steps = pos.windows(2).filter(|w| (w[1] - w[0]).abs() > 1e-9).count();
        let forward = pos.windows(2).filter(|w| w[1] - w[0] > 1e-9).count();
        let share = if steps == 0 { 1.0 } else { forward as f64 / steps as f64 };
        let true3: Vec<Vector3<f64>> = it.truth.burrs[i].path_mm.iter().map(|p| Vector3::from(*p)).collect();
        let frame = kp1.and_then(|k| frame_error_deg(&plan.burrs[j].waypoints, &nearest, &true3, &k, &up));
        paths.push((it.truth.burrs[i].height_mm, fwd, (fwd + back) / 2.0, share, frame.unwrap_or(f64::NAN)));
    }
    let nominal =
        ideal(raster::fill_polygon(&it.truth.nominal.iter().map(|p| Point::new(p[0], p[1])).collect::<Vec<_>>(), w, h));
    Scored {
        truth,
        preds,
        image: image_name(&it.path),
        inter: all_pred.and(&all_truth).area(),
        union: all_pred.or(&all_truth).area(),
        template_iou: plan.nominal.iou(&nominal),
        paths,
        scene: it.truth.scene,
        class_ok: plan.class == it.truth.class,
        failed: false,
    }
}

fn run_planner(dir: &Path, split: &str, sel: &Selection, planner: &Planner) -> Result<(Vec<Scored>, usize), EvalError> {
    let items = load(dir, split, sel)?;
    let scored: Vec<Scored> = items
        .par_iter()
        .map(|it| {
            let plan = if sel.oracle_mask {
                planner.plan_observed(it.visible.clone()).ok()
            } else {
                let (c, w, h) = rgb(&it.path)?;
                planner.plan_rgb(&c, w, h).ok()
            };
            Ok(score(it, plan.as_ref(), &planner.camera, planner.lens.as_deref()))
        })
        .collect::<Result<_, EvalError>>()?;
    let n = scored.len();
    Ok((scored, n))
}

fn pr(scored: &[Scored], min_h: f64, strict: bool) -> (f64, f64) {
    let (mut tp_t, mut n_t, mut tp_p, mut n_p) = (0usize, 0usize, 0usize, 0usize);
    for s in scored {
        for &(h, m) in &s.truth {
            if h >= min_h {
                n_t += 1;
                tp_t += usize::from(m.is_some());
            }
        }
        for p in &s.preds {
            match p.matched {
                Some(h) if h < min_h => {} // matched a lower burr: ignored at this height
                Some(_) => {
                    tp_p += 1;
                    n_p += 1;
                }
                // A false detection lower than the stratum is not a claim about it
                // (COCO's rule for detections outside an area range), unless strict.
                None if !strict && p.height_mm < min_h => {}
                None => n_p += 1,
            }
        }
    }
    let ratio = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
    (ratio(tp_p, n_p), ratio(tp_t, n_t))
}

fn image_name(p: &Path) -> String {
    p.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned())
}

/// Millimetres a pixel on the working plane at the pixel `[x, y]` (1 when the camera
/// cannot map it).
fn mm_per_px(cam: &geom::Camera, [x, y]: [f64; 2]) -> f64 {
    let at = |x: f64, y: f64| cam.pixel_to_base(Point::new(x, y)).ok();
    match (at(x, y), at(x + 1.0, y), at(x, y + 1.0)) {
        (Some(c), Some(a), Some(b)) => ((a - c).norm() + (b - c).norm()) / 2.0,
        _ => 1.0,
    }
}

/// Burr precision, recall and pixel IoU.
pub fn burrs(dir: &Path, split: &str, sel: &Selection, planner: &Planner) -> Result<Report, EvalError> {
    let (scored, n) = run_planner(dir, split, sel, planner)?;
    let (precision, recall) = pr(&scored, 2.0, false);
    let (precision_strict, _) = pr(&scored, 2.0, true);
    let (p_all, r_all) = pr(&scored, 0.0, false);
    let (inter, union): (u64, u64) = scored.iter().fold((0, 0), |a, s| (a.0 + s.inter, a.1 + s.union));
    let pixel_iou = if union == 0 { 1.0 } else { inter as f64 / union as f64 };
    let template_iou: Vec<f64> = scored.iter().filter(|s| !s.failed).map(|s| s.template_iou).collect();
    let mut extra = serde_json::Map::new();
    extra.insert("precision".into(), json!(precision));
    extra.insert("recall".into(), json!(recall));
    extra.insert("pixel_iou".into(), json!(pixel_iou));
    let by = json!({
        "min_height_mm": 2.0,
        "precision_strict": precision_strict,
        "all": {"precision": p_all, "recall": r_all, "pixel_iou": pixel_iou},
        "true_burrs_2mm": scored.iter().map(|s| s.truth.iter().filter(|t| t.0 >= 2.0).count()).sum::<usize>(),
        "true_burrs": scored.iter().map(|s| s.truth.len()).sum::<usize>(),
        "predicted": scored.iter().map(|s| s.preds.len()).sum::<usize>(),
        "template_iou_mean": template_iou.iter().sum::<f64>() / template_iou.len().max(1) as f64,
        "template_iou_min": template_iou.iter().cloned().fold(1.0, f64::min),
        "failed_images": scored.iter().filter(|s| s.failed).count(),
        "refused": scored.iter().filter(|s| s.failed).map(|s| s.image.as_str()).collect::<Vec<_>>(),
        // The planned class (the matched template's) against the truth, over every
        // image: a refused photo is not a right class.
        "class_accuracy": scored.iter().filter(|s| s.class_ok).count() as f64 / n.max(1) as f64,
        // Every prediction matching no true burr, for a look at the photo.
        "false_detections": scored
            .iter()
            .flat_map(|s| {
                s.preds.iter().filter(|p| p.matched.is_none()).map(|p| {
                    json!({"image": s.image, "height_mm": (p.height_mm * 1000.0).round() / 1000.0, "px": p.px.map(f64::round)})
                })
            })
            .collect::<Vec<_>>(),
    });
    Ok(Report { metric: "burrs".into(), value: recall, n, by, extra })
}

/// Table III: mean distance between planned and true paths over matched burrs, mm.
pub fn path_error(dir: &Path, split: &str, sel: &Selection, planner: &Planner) -> Result<Report, EvalError> {
    let (scored, n) = run_planner(dir, split, sel, planner)?;
    let all: Vec<(u64, f64, f64, f64, f64, f64)> = scored
        .iter()
        .flat_map(|s| s.paths.iter().map(move |&(h, f, sym, o, fr)| (s.scene, h, f, sym, o, fr)))
        .collect();
    if all.is_empty() {
        return Err(EvalError::Invalid("no planned burr matched a true one: no path to compare".into()));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let value = mean(&all.iter().map(|a| a.2).collect::<Vec<_>>());
    let mut frames: Vec<f64> = all.iter().map(|a| a.5).filter(|f| f.is_finite()).collect();
    frames.sort_by(f64::total_cmp);
    let mut per_scene = serde_json::Map::new();
    for s in &scored {
        if !s.paths.is_empty() {
            per_scene.insert(s.scene.to_string(), json!(mean(&s.paths.iter().map(|p| p.1).collect::<Vec<_>>())));
        }
    }
    let by = json!({
        "per_burr": all.iter().map(|a| json!({"scene": a.0, "height_mm": a.1, "mm": a.2, "frame_deg": a.5})).collect::<Vec<_>>(),
        "per_scene": per_scene,
        "symmetric_mm": mean(&all.iter().map(|a| a.3).collect::<Vec<_>>()),
        "clockwise_steps": mean(&all.iter().map(|a| a.4).collect::<Vec<_>>()),
        "clockwise_burrs": all.iter().filter(|a| a.4 >= 0.9).count() as f64 / all.len() as f64,
        "matched_burrs": all.len(),
        "frame_error_deg": mean(&frames),
        "frame_error_deg_p95": frames.get((frames.len() * 95 / 100).min(frames.len().saturating_sub(1))).copied(),
    });
    Ok(Report { metric: "path-error".into(), value, n, by, extra: Default::default() })
}

pub use geom::frames::add_errors;

/// ADD, ADD-S (mm), rotation error (degrees) and translation error (mm) of one pose.
type PoseErrors = (f64, f64, f64, f64);

/// bop_toolkit's default least visible fraction of a ground-truth instance that is a
/// target (`visib_gt_min` of `eval_bop19_pose.py`): a tool out of view or all but hidden
/// is not scored.
pub const VISIB_GT_MIN: f64 = 0.1;

/// `eval --metric add-s` on the pose results of a file (DESIGN.md's JSON list).
pub fn add_s(dir: &Path, split: &str, poses: &Path, visib_gt_min: f64) -> Result<Report, EvalError> {
    let preds: Vec<formats::bop::PoseResult> = read_json(poses)?;
    add_s_of(dir, split, &preds, visib_gt_min)
}

/// Refuses pose results that would be scored as silent misses: an image or object the
/// split does not hold, a rotation that is not one (orthonormal within 1e-4, determinant
/// 1), a non-finite translation or score.
fn check_pose_results<'a>(
    preds: &[formats::bop::PoseResult],
    images: &[formats::bop::SplitImage],
    objects: impl Iterator<Item = &'a String>,
) -> Result<(), EvalError> {
    let known: std::collections::BTreeSet<(u32, u32)> = images.iter().map(|i| (i.scene_id, i.im_id)).collect();
    let objects: std::collections::BTreeSet<u32> = objects.filter_map(|k| k.parse().ok()).collect();
    for (k, p) in preds.iter().enumerate() {
        let what = |msg: String| {
            EvalError::Invalid(format!(
                "pose result {k} (scene {}, image {}, object {}): {msg}",
                p.scene_id, p.im_id, p.obj_id
            ))
        };
        if !known.contains(&(p.scene_id, p.im_id)) {
            return Err(what("no such image in the split".into()));
        }
        if !objects.contains(&p.obj_id) {
            return Err(what(format!("no such object in models_info.json (it has {objects:?})")));
        }
        if p.r.iter().chain(&p.t).chain([&p.score]).any(|v| !v.is_finite()) {
            return Err(what("R, t or score is not finite".into()));
        }
        let r = nalgebra::Matrix3::from_row_slice(&p.r);
        let off = (r.transpose() * r - nalgebra::Matrix3::identity()).abs().max();
        if off > 1e-4 || (r.determinant() - 1.0).abs() > 1e-4 {
            return Err(what(format!(
                "R is not a rotation (R^T R off the identity by {off:.2e}, determinant {:.6})",
                r.determinant()
            )));
        }
    }
    Ok(())
}

/// `eval --metric add-s`: every ground-truth instance of the BOP split at least
/// `visib_gt_min` visible (`scene_gt_info.json`; all when it is missing) is a target, as
/// bop_toolkit counts them ([`VISIB_GT_MIN`]; 0 keeps every one); the best-scored
/// prediction for its (scene, image, object) is scored, a missing one fails.
/// `value` is the ADD-S recall at 10 % of the diameter over every model vertex (the
/// paper's ADD(-S) for this tool); `by` has the ADD recall, the mean errors, and both
/// recalls by distance (`Tz` bands) and by visible fraction (`scene_gt_info.json`).
pub fn add_s_of(
    dir: &Path,
    split: &str,
    preds: &[formats::bop::PoseResult],
    visib_gt_min: f64,
) -> Result<Report, EvalError> {
    use nalgebra::Matrix3;
    let mesh = formats::bop::read_ply(&dir.join("models/obj_000001.ply"))?;
    let infos: std::collections::BTreeMap<String, formats::bop::ModelInfo> =
        read_json(&dir.join("models/models_info.json"))?;
    let diameter = infos.get("1").map(|i| i.diameter).ok_or_else(|| {
        EvalError::Format(formats::FormatError::invalid(dir.join("models/models_info.json"), "no entry for object 1"))
    })?;
    let vertices: Vec<Vector3<f64>> =
        mesh.vertices.iter().map(|v| Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]))).collect();
    let images = formats::bop::read_split(dir, split)?;
    check_pose_results(preds, &images, infos.keys())?;
    // (scene, image, truth, visible fraction when known)
    let mut targets = Vec::new();
    let mut excluded = 0usize;
    for im in images {
        for (g, visib) in im.gt.into_iter().zip(im.visib_fract) {
            if visib.is_some_and(|v| v < visib_gt_min) {
                excluded += 1;
            } else {
                targets.push((im.scene_id, im.im_id, g, visib));
            }
        }
    }
    if targets.is_empty() {
        return Err(EvalError::Invalid(format!(
            "{}: no ground truth in {split} at least {visib_gt_min} visible ({excluded} less)",
            dir.display()
        )));
    }
    let mat = |r: &[f64; 9]| Matrix3::from_row_slice(r);
    let scored: Vec<Option<PoseErrors>> = targets
        .par_iter()
        .map(|(scene, im, g, _)| {
            let p = preds
                .iter()
                .filter(|p| p.scene_id == *scene && p.im_id == *im && p.obj_id == g.obj_id)
                .max_by(|a, b| a.score.total_cmp(&b.score))?;
            let (rg, tg) = (mat(&g.cam_r_m2c), Vector3::from(g.cam_t_m2c));
            let (re, te) = (mat(&p.r), Vector3::from(p.t));
            let (add, adds) = add_errors(&vertices, (&rg, &tg), (&re, &te));
            let cos = (((rg.transpose() * re).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
            Some((add, adds, cos.acos().to_degrees(), (tg - te).norm()))
        })
        .collect();
    let n = scored.len();
    let thr = 0.1 * diameter;
    let recall = |sel: &dyn Fn(usize) -> bool, k: usize| {
        let idx: Vec<usize> = (0..n).filter(|&i| sel(i)).collect();
        let hits = idx.iter().filter(|&&i| scored[i].is_some_and(|v| [v.0, v.1][k] < thr)).count();
        (hits as f64 / idx.len().max(1) as f64, idx.len())
    };
    let hit = |k: usize| recall(&|_| true, k).0;
    let found: Vec<PoseErrors> = scored.iter().flatten().copied().collect();
    let mean = |f: &dyn Fn(&PoseErrors) -> f64| {
        if found.is_empty() { Value::Null } else { json!(found.iter().map(f).sum::<f64>() / found.len() as f64) }
    };
    let band = |sel: &dyn Fn(usize) -> bool| {
        let (adds, count) = recall(sel, 1);
        json!({"add_s": adds, "add": recall(sel, 0).0, "n": count})
    };
    let tz = |i: usize| targets[i].2.cam_t_m2c[2];
    let visib = |i: usize| targets[i].3.unwrap_or(1.0);
    let by = json!({
        "add": hit(0),
        "diameter_mm": diameter,
        "threshold_mm": thr,
        "mean_add_mm": mean(&|v| v.0),
        "mean_adds_mm": mean(&|v| v.1),
        "rotation_error_deg": mean(&|v| v.2),
        "translation_error_mm": mean(&|v| v.3),
        "missing": n - found.len(),
        "visib_gt_min": visib_gt_min,
        "excluded_low_visibility": excluded,
        "by_distance_mm": {
            "<350": band(&|i| tz(i) < 350.0),
            "350-450": band(&|i| (350.0..450.0).contains(&tz(i))),
            ">=450": band(&|i| tz(i) >= 450.0),
        },
        "by_visible_fraction": {
            "<0.5": band(&|i| visib(i) < 0.5),
            "0.5-0.9": band(&|i| (0.5..0.9).contains(&visib(i))),
            ">=0.9": band(&|i| visib(i) >= 0.9),
        },
    });
    Ok(Report { metric: "add-s".into(), value: hit(1), n, by, extra: Default::default() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Vector3};

    #[test]
    fn frames_on_the_true_path_score_zero_and_a_turn_scores_its_angle() {
        // A quarter circle of radius 100 mm on the plane z = 0, clockwise seen from +z
        // (x towards y negative), KP1 at its centre; waypoints between its vertices.
        let (up, kp1) = (Vector3::z(), Vector3::zeros());
        let path: Vec<Vector3<f64>> = (0..=90)
            .map(|i| {
                let a = -f64::from(i).to_radians();
                Vector3::new(100.0 * a.cos(), 100.0 * a.sin(), 0.0)
            })
            .collect();
        let waypoints = |turn: f64| -> Vec<Waypoint> {
            (0..30)
                .map(|k| {
                    let a = -(f64::from(k) * 3.0 + 1.5).to_radians();
                    let p = Vector3::new(100.0 * a.cos(), 100.0 * a.sin(), 0.0);
                    let tangent = Vector3::new(a.sin(), -a.cos(), 0.0);
                    let f = geom::frames::frame(&p, &tangent, &kp1, &up);
                    let frame = f * Rotation3::from_axis_angle(&Vector3::z_axis(), turn.to_radians()).into_inner();
                    Waypoint { px: Point::origin(), p_mm: p, frame, rotation: frame }
                })
                .collect()
        };
        let flat: Vec<Point> = path.iter().map(|p| Point::new(p.x, p.y)).collect();
        let nearest = |w: &[Waypoint]| -> Vec<_> {
            w.iter().map(|w| distance::point_polyline(Point::new(w.p_mm.x, w.p_mm.y), &flat, false)).collect()
        };
        let score = |w: &[Waypoint]| frame_error_deg(w, &nearest(w), &path, &kp1, &up);
        let exact = score(&waypoints(0.0)).unwrap();
        // The true path is a polyline of 1-degree chords: its tangent is off by at most half a degree.
        assert!(exact < 0.5, "{exact}");
        let turned = score(&waypoints(10.0)).unwrap();
        assert!((turned - 10.0).abs() < 0.5, "{turned}");
        assert!(score(&[]).is_none());
    }

    #[test]
    fn precision_at_a_height_ignores_false_detections_below_it_unless_strict() {
        let s = Scored {
            // A 3 mm burr found, a 1 mm burr found, a 4 mm burr missed.
            truth: vec![(3.0, Some(0)), (1.0, Some(1)), (4.0, None)],
            // The two matches, a 1.5 mm false bump and a 2.5 mm false burr.
            preds: [(Some(3.0), 3.1), (Some(1.0), 1.2), (None, 1.5), (None, 2.5)]
                .map(|(matched, height_mm)| Pred { matched, height_mm, px: [0.0; 2] })
                .to_vec(),
            image: String::new(),
            inter: 0,
            union: 0,
            template_iou: 1.0,
            paths: vec![],
            scene: 0,
            failed: false,
            class_ok: true,
        };
        let scored = [s];
        // At 2 mm: the 1 mm match and the 1.5 mm bump are not counted, the 2.5 mm one is.
        assert_eq!(pr(&scored, 2.0, false), (0.5, 0.5));
        assert_eq!(pr(&scored, 2.0, true), (1.0 / 3.0, 0.5));
        // At 0 every prediction counts.
        assert_eq!(pr(&scored, 0.0, false), (0.5, 2.0 / 3.0));
    }

    /// The real tool model's vertices and diameter.
    fn tool() -> (Vec<Vector3<f64>>, f64) {
        let t = synth::tool::tool_model();
        let v: Vec<Vector3<f64>> =
            t.mesh.vertices.iter().map(|p| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))).collect();
        (v, synth::tool::model_info(&t.mesh).diameter)
    }

    #[test]
    fn translations_pass_and_fail_at_the_threshold() {
        let (v, d) = tool();
        let (r, t) = (Matrix3::identity(), Vector3::new(0.0, 0.0, 400.0));
        for (frac, pass) in [(0.05, true), (0.15, false)] {
            let te = t + Vector3::new(frac * d, 0.0, 0.0);
            let (add, adds) = add_errors(&v, (&r, &t), (&r, &te));
            assert_eq!(add < 0.1 * d, pass, "{frac}: ADD {add}");
            assert!(adds <= add + 1e-9);
        }
    }

    #[test]
    fn adds_is_the_nearest_neighbour_and_never_above_add() {
        let (v, _) = tool();
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..20 {
            let r1 = *Rotation3::from_euler_angles(rnd() * 6.0, rnd() * 6.0, rnd() * 6.0).matrix();
            let r2 = *Rotation3::from_euler_angles(rnd() * 6.0, rnd() * 6.0, rnd() * 6.0).matrix();
            let (t1, t2) =
                (Vector3::new(rnd() * 50.0, rnd() * 50.0, 400.0), Vector3::new(rnd() * 50.0, rnd() * 50.0, 420.0));
            let (add, adds) = add_errors(&v, (&r1, &t1), (&r2, &t2));
            assert!(adds <= add + 1e-9);
            // bop_toolkit's pose_error.adi: a KD-tree of the estimated points, queried with
            // every true one (each true vertex to its nearest estimated vertex).
            let brute: f64 = v
                .iter()
                .map(|p| {
                    let g = r1 * p + t1;
                    v.iter().map(|q| (g - (r2 * q + t2)).norm()).fold(f64::MAX, f64::min)
                })
                .sum::<f64>()
                / v.len() as f64;
            assert!((adds - brute).abs() < 1e-9);
        }
    }

    #[test]
    fn a_roll_about_the_handle_hurts_add_far_more() {
        let (v, _) = tool();
        let (r, t) = (Matrix3::identity(), Vector3::new(0.0, 0.0, 400.0));
        let roll = *Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI).matrix();
        let (add, adds) = add_errors(&v, (&r, &t), (&roll, &t));
        assert!(add > 5.0 * adds, "ADD {add} vs ADD-S {adds}");
    }
}
