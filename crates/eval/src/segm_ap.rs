//! `segm-ap` (Table I): mask AP at IoU 0.975 and 0.99, keypoint AP as the paper
//! computes it, COCO's OKS AP, keypoint pixel errors and class accuracy.
//!
//! AP is COCO's: per category, detections sorted by score, a detection is a true
//! positive when its image's annotation has the same category and the match criterion
//! holds, precision made monotone and read at the 101 recall points 0, 0.01, .., 1,
//! averaged over the categories that have annotations. With one sole and one prediction
//! an image, this is what pycocotools' COCOeval computes (`scripts/check_segm_ap.py`
//! checks it on the `--predictions-out` file).
//!
//! - Mask AP at t: IoU >= t.
//! - The paper's keypoint AP at t (Sec. VI-A-1: "at each IoU threshold, we take the
//!   average results from 0.5, 0.3, and 0.1 OKS"): the mean over o in {0.5, 0.3, 0.1} of
//!   the AP with the criterion IoU >= t and OKS >= o.
//! - COCO's keypoint AP: the mean AP over OKS 0.50, 0.55, .., 0.95.
//!
//! OKS = mean_k exp(-d_k^2 / (2 s^2 (2 sigma_k)^2)), s^2 the annotation's area, with
//! the per-keypoint sigmas [`SIGMAS`]: 0.05 for the centre (a centroid, not a visible
//! feature: about twice COCO's hips), 0.025 for the tip (a sharp point, COCO's eyes and
//! nose). pycocotools takes them as `kpt_oks_sigmas`.

use crate::{EvalError, Report, Selection, load_masks, rgb};
use planner::model::SegModel;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{Value, json};
use std::path::Path;

/// OKS sigmas of (centre, tip).
pub const SIGMAS: [f64; 2] = [0.05, 0.025];

/// One image's prediction against its annotation.
#[derive(Debug, Clone)]
pub struct Scored {
    /// The annotation's category (index into the categories).
    pub gt_class: usize,
    /// The predicted category.
    pub class: usize,
    /// The prediction's confidence.
    pub score: f64,
    /// Mask IoU with the annotation.
    pub iou: f64,
    /// Object keypoint similarity with the annotation.
    pub oks: f64,
    /// Pixel errors of (centre, tip).
    pub kp_err: [f64; 2],
}

/// COCO's 101-point interpolated AP of one category: `dets` are (score, true positive).
pub fn average_precision(mut dets: Vec<(f64, bool)>, n_gt: usize) -> f64 {
    if n_gt == 0 {
        return f64::NAN;
    }
    // Stable sort by score, descending (pycocotools uses a mergesort on -score).
    dets.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut tp = 0usize;
    let mut prec = Vec::with_capacity(dets.len());
    let mut rec = Vec::with_capacity(dets.len());
    for (i, &(_, hit)) in dets.iter().enumerate() {
        tp += usize::from(hit);
        prec.push(tp as f64 / (i + 1) as f64);
        rec.push(tp as f64 / n_gt as f64);
    }
    for i in (1..prec.len()).rev() {
        prec[i - 1] = prec[i - 1].max(prec[i]);
    }
    let mut sum = 0.0;
    for k in 0..=100 {
        let r = k as f64 / 100.0;
        // First detection whose recall reaches r (searchsorted, side left).
        let i = rec.partition_point(|&x| x < r);
        sum += prec.get(i).copied().unwrap_or(0.0);
    }
    sum / 101.0
}

/// Mean AP over categories of `scored` under a per-image criterion.
pub fn mean_ap(scored: &[Scored], classes: usize, hit: impl Fn(&Scored) -> bool) -> f64 {
    let mut aps = Vec::new();
    for c in 0..classes {
        let n_gt = scored.iter().filter(|s| s.gt_class == c).count();
        let dets: Vec<(f64, bool)> =
            scored.iter().filter(|s| s.class == c).map(|s| (s.score, s.gt_class == c && hit(s))).collect();
        let ap = average_precision(dets, n_gt);
        if ap.is_finite() {
            aps.push(ap);
        }
    }
    if aps.is_empty() { 0.0 } else { aps.iter().sum::<f64>() / aps.len() as f64 }
}

/// OKS of predicted against true keypoints `[(u, v); 2]` for an object of `area` px.
pub fn oks(pred: [[f64; 2]; 2], truth: [[f64; 2]; 2], area: f64) -> f64 {
    let mut s = 0.0;
    for k in 0..2 {
        let d2 = (pred[k][0] - truth[k][0]).powi(2) + (pred[k][1] - truth[k][1]).powi(2);
        let var = (2.0 * SIGMAS[k]).powi(2);
        s += (-d2 / (2.0 * area.max(f64::EPSILON) * var)).exp();
    }
    s / 2.0
}

/// A COCO result (pycocotools' `loadRes` format).
#[derive(Debug, Clone, Serialize)]
struct CocoResult {
    image_id: u64,
    category_id: u32,
    segmentation: formats::coco::Rle,
    bbox: [f64; 4],
    score: f64,
    keypoints: [f64; 6],
}

/// Table I on a split, with the model's predictions written as COCO results to
/// `predictions_out` when given. The masks get `planner`'s edge refinement (none when
/// its `edge_refine` is `None`), shadow band trim (when its `shadow_band` is set) and
/// colour band trim (when its `colour_band` is set), as in `plan`.
pub fn segm_ap(
    dir: &Path,
    split: &str,
    sel: &Selection,
    model: &SegModel,
    planner: &planner::pipeline::Planner,
    predictions_out: Option<&Path>,
) -> Result<Report, EvalError> {
    let ann_path = dir.join(format!("annotations/{split}.json"));
    let coco: formats::coco::Coco = formats::io::read_json(&ann_path)?;
    let mut cats = coco.categories.clone();
    cats.sort_by_key(|c| c.id);
    // The model's classes must be the dataset's, by name.
    let class_of: Vec<Option<usize>> = model.classes().iter().map(|n| cats.iter().position(|c| &c.name == n)).collect();
    if class_of.iter().any(Option::is_none) {
        return Err(EvalError::Invalid(format!(
            "{}: the model's classes {:?} are not all categories of the dataset",
            ann_path.display(),
            model.classes()
        )));
    }
    let items = load_masks(dir, split, sel)?;
    let by_file: std::collections::HashMap<String, (&formats::coco::ImageEntry, &formats::coco::Annotation)> = coco
        .images
        .iter()
        .zip(&coco.annotations)
        .map(|(i, a)| (dir.join("images").join(split).join(&i.file_name).display().to_string(), (i, a)))
        .collect();
    let out: Vec<(Scored, CocoResult)> = items
        .par_iter()
        .map(|it| {
            let (img, ann) = by_file
                .get(&it.path.display().to_string())
                .copied()
                .ok_or_else(|| EvalError::Invalid(format!("{}: not in the annotations", it.path.display())))?;
            let (c, w, h) = rgb(&it.path)?;
            let pred =
                model.predict(&c, w, h).map_err(|e| EvalError::Invalid(format!("{}: {e}", it.path.display())))?;
            let mask = planner.sole_mask(&pred.raw, &c, 3).unwrap_or_else(|_| planner::segment::clean_up(&pred.raw));
            let gt_class = cats.iter().position(|c| c.id == ann.category_id).unwrap_or(usize::MAX);
            let class = class_of[pred.class_index].unwrap_or(usize::MAX);
            let k = &ann.keypoints;
            let truth = [[k[0], k[1]], [k[3], k[4]]];
            let p = [[pred.center_px.x, pred.center_px.y], [pred.tip_px.x, pred.tip_px.y]];
            let err = |i: usize| ((p[i][0] - truth[i][0]).powi(2) + (p[i][1] - truth[i][1]).powi(2)).sqrt();
            let score = pred.mask_score(&c, 3, &mask);
            let scored = Scored {
                gt_class,
                class,
                score,
                iou: mask.iou(&it.visible),
                oks: oks(p, truth, ann.area),
                kp_err: [err(0), err(1)],
            };
            let result = CocoResult {
                image_id: img.id,
                category_id: cats.get(class).map_or(0, |c| c.id),
                segmentation: formats::coco::Rle { size: [h, w], counts: formats::rle::encode(&mask) },
                bbox: formats::coco::mask_bbox(&mask),
                score,
                keypoints: [p[0][0], p[0][1], 1.0, p[1][0], p[1][1], 1.0],
            };
            Ok((scored, result))
        })
        .collect::<Result<_, EvalError>>()?;
    let (scored, results): (Vec<Scored>, Vec<CocoResult>) = out.into_iter().unzip();
    if let Some(p) = predictions_out {
        formats::io::write_json(p, &results)?;
    }
    let k = cats.len();
    let mask_ap = |t: f64| mean_ap(&scored, k, |s| s.iou >= t);
    let paper_kp_ap =
        |t: f64| [0.5, 0.3, 0.1].iter().map(|&o| mean_ap(&scored, k, |s| s.iou >= t && s.oks >= o)).sum::<f64>() / 3.0;
    let coco_kp_ap = (0..10).map(|i| mean_ap(&scored, k, |s| s.oks >= 0.5 + 0.05 * f64::from(i))).sum::<f64>() / 10.0;
    let n = scored.len();
    let mean = |f: &dyn Fn(&Scored) -> f64| scored.iter().map(f).sum::<f64>() / n as f64;
    let median = |f: &dyn Fn(&Scored) -> f64| {
        let mut v: Vec<f64> = scored.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let by = json!({
        "mask_ap_975": mask_ap(0.975),
        "mask_ap_99": mask_ap(0.99),
        "kp_ap_975": paper_kp_ap(0.975),
        "kp_ap_99": paper_kp_ap(0.99),
        "coco_kp_ap": coco_kp_ap,
        "class_accuracy": mean(&|s| f64::from(u8::from(s.class == s.gt_class))),
        "mean_iou": mean(&|s| s.iou),
        "center_px_mean": mean(&|s| s.kp_err[0]),
        "center_px_median": median(&|s| s.kp_err[0]),
        "tip_px_mean": mean(&|s| s.kp_err[1]),
        "tip_px_median": median(&|s| s.kp_err[1]),
        "oks_sigmas": SIGMAS,
    });
    Ok(Report {
        metric: "segm-ap".into(),
        value: mask_ap(0.975),
        n,
        by: Value::Object(by.as_object().cloned().unwrap_or_default()),
        extra: Default::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ap_of_perfect_and_of_ranked_detections() {
        assert!((average_precision(vec![(0.9, true), (0.8, true)], 2) - 1.0).abs() < 1e-12);
        // One miss ranked first: precision 1/2 at recall 1/2.. then 2/3 at recall 1.
        let ap = average_precision(vec![(0.9, false), (0.8, true), (0.7, true)], 2);
        // Interpolated precision is 2/3 at every recall point.
        assert!((ap - 2.0 / 3.0).abs() < 1e-12, "{ap}");
        // Half the annotations never found: precision 1 up to recall 0.5 (51 of 101 points).
        let ap = average_precision(vec![(0.9, true)], 2);
        assert!((ap - 51.0 / 101.0).abs() < 1e-12, "{ap}");
        assert!(average_precision(vec![], 0).is_nan());
    }

    #[test]
    fn a_mask_shifted_by_one_pixel_has_the_iou_computed_by_hand() {
        // A 10x10 square and the same one pixel to the right: 90 shared pixels, 110 in all.
        let mut a = geom::Mask::new(20, 20);
        let mut b = geom::Mask::new(20, 20);
        for y in 5..15 {
            for x in 5..15 {
                a.set(x, y, true);
                b.set(x + 1, y, true);
            }
        }
        assert!((a.iou(&b) - 90.0 / 110.0).abs() < 1e-12);
        // One image, right class: AP 1 at IoU 0.8, 0 at 0.9 (0.818 < 0.9).
        let s = [Scored { gt_class: 0, class: 0, score: 0.9, iou: a.iou(&b), oks: 1.0, kp_err: [0.0; 2] }];
        assert_eq!(mean_ap(&s, 1, |s| s.iou >= 0.8), 1.0);
        assert_eq!(mean_ap(&s, 1, |s| s.iou >= 0.9), 0.0);
        // The wrong class is a false positive of its class and a miss of the true one.
        let wrong = [Scored { class: 1, ..s[0].clone() }];
        assert_eq!(mean_ap(&wrong, 2, |s| s.iou >= 0.8), 0.0);
    }

    #[test]
    fn oks_is_one_at_the_truth_and_falls_with_distance() {
        let t = [[100.0, 100.0], [200.0, 100.0]];
        assert!((oks(t, t, 10_000.0) - 1.0).abs() < 1e-12);
        // The tip 5 px off on a 10 000 px object: exp(-25 / (2 * 10000 * 0.0025)) = exp(-0.5).
        let p = [[100.0, 100.0], [205.0, 100.0]];
        assert!((oks(p, t, 10_000.0) - (1.0 + (-0.5f64).exp()) / 2.0).abs() < 1e-12);
    }
}
