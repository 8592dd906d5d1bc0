//! `recon-ap`: how well the occluded profile is restored, on the clamped scenes of a
//! gen-soles split (real clamp occlusions after segmentation, as the paper tested).
//!
//! A clamp hides about 2 % of a sole, so a whole-mask IoU is near 1 even for a
//! reconstructor that does nothing. Every figure but the paper's is therefore taken in
//! the occluded regions: the clamp discs of the truth, dilated by [`MARGIN_PX`].
//! - `value`: the share of images whose reconstruction reaches IoU >= 0.9 with the full
//!   sole (`masks/<split>/<id>_full.png`) inside the occluded regions;
//! - `by.whole_mask_ap90`: the paper's AP@IoU0.9 on whole masks; with one sole per image
//!   and one prediction for it, the share of images whose whole mask reaches IoU 0.9;
//! - `by.occluded_iou_mean`, `by.whole_iou_mean`;
//! - `by.hidden_recall`: of the sole pixels the clamps hide (full sole, not in the
//!   visible truth), the share the reconstruction marks sole (pooled over images);
//! - `by.boundary_px`: the mean distance between the reconstructed and the true outline
//!   inside the occluded regions, both ways (pixels).

use crate::{EvalError, Item, Report, Selection, load, segment};
use geom::Mask;
use geom::morph::distance_sq_to_foreground;
use planner::pipeline::Planner;
use rayon::prelude::*;
use serde_json::json;
use std::path::Path;

/// Growth of the clamp discs into the scored region, pixels.
pub const MARGIN_PX: f64 = 10.0;

/// The scores of one reconstruction against the full mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReconScores {
    /// IoU inside the region.
    pub region_iou: f64,
    /// IoU of the whole masks.
    pub whole_iou: f64,
    /// Hidden sole pixels, and how many of them the reconstruction has.
    pub hidden: (u64, u64),
    /// Sum and count of outline-to-outline distances inside the region.
    pub boundary: (f64, u64),
}

/// Outline pixels: foreground with a 4-neighbour outside it (or on the image border).
fn outline(m: &Mask) -> Mask {
    let mut o = Mask::new(m.width(), m.height());
    for y in 0..i64::from(m.height()) {
        for x in 0..i64::from(m.width()) {
            if m.get(x, y) && (!m.get(x - 1, y) || !m.get(x + 1, y) || !m.get(x, y - 1) || !m.get(x, y + 1)) {
                o.set(x as u32, y as u32, true);
            }
        }
    }
    o
}

/// Scores `rec` against `full` in `region`; `visible` is what the camera saw of the sole.
pub fn score(rec: &Mask, full: &Mask, visible: &Mask, region: &Mask) -> ReconScores {
    let (mut i, mut u) = (0u64, 0u64);
    let (mut hid, mut got) = (0u64, 0u64);
    for (((&r, &f), &v), &g) in rec.as_raw().iter().zip(full.as_raw()).zip(visible.as_raw()).zip(region.as_raw()) {
        let (r, f) = (r != 0, f != 0);
        if g != 0 {
            i += u64::from(r && f);
            u += u64::from(r || f);
        }
        if f && v == 0 {
            hid += 1;
            got += u64::from(r);
        }
    }
    let region_iou = if u == 0 { 1.0 } else { i as f64 / u as f64 };
    let (ro, fo) = (outline(rec), outline(full));
    let (dr, df) = (distance_sq_to_foreground(&fo), distance_sq_to_foreground(&ro));
    let (mut sum, mut n) = (0.0, 0u64);
    for (k, &g) in region.as_raw().iter().enumerate() {
        if g == 0 {
            continue;
        }
        if ro.as_raw()[k] != 0 && dr[k].is_finite() {
            sum += dr[k].sqrt();
            n += 1;
        }
        if fo.as_raw()[k] != 0 && df[k].is_finite() {
            sum += df[k].sqrt();
            n += 1;
        }
    }
    ReconScores { region_iou, whole_iou: rec.iou(full), hidden: (hid, got), boundary: (sum, n) }
}

/// The occluded regions of a scene: its clamp discs grown by [`MARGIN_PX`].
pub(crate) fn region(it: &Item) -> Mask {
    let mut m = Mask::new(it.visible.width(), it.visible.height());
    for c in &it.truth.clamps {
        m.fill_disc(geom::Point::new(c.center_px[0], c.center_px[1]), c.r_px + MARGIN_PX);
    }
    m
}

/// `recon-ap` over the clamped images of the split, with the planner's segmentation
/// (or the true visible mask with `sel.oracle_mask`) and its reconstruction.
/// With `masks_out`, each reconstruction is written there as `<image id>.png` (sole 255).
pub fn recon_ap(
    dir: &Path,
    split: &str,
    sel: &Selection,
    planner: &Planner,
    masks_out: Option<&Path>,
) -> Result<Report, EvalError> {
    let sel = Selection { clamps: Some(true), ..sel.clone() };
    let items = load(dir, split, &sel)?;
    if let Some(d) = masks_out {
        formats::io::create_dir_all(d)?;
    }
    let scores: Vec<ReconScores> = items
        .par_iter()
        .map(|it| {
            let seg = if sel.oracle_mask { it.visible.clone() } else { segment(planner, &it.path)? };
            let rec =
                planner.reconstruct(seg).map_err(|e| EvalError::Invalid(format!("{}: {e}", it.path.display())))?;
            let full = formats::image::read_mask_png(&dir.join(&it.truth.full_mask))?;
            if (full.width(), full.height()) != (rec.width(), rec.height()) {
                return Err(EvalError::Invalid(format!("{}: not the image's size", it.truth.full_mask)));
            }
            if let Some(d) = masks_out {
                formats::image::write_mask_png(&d.join(format!("{:06}.png", it.truth.image_id)), &rec)?;
            }
            Ok(score(&rec, &full, &it.visible, &region(it)))
        })
        .collect::<Result<_, EvalError>>()?;
    let n = scores.len();
    let share = |f: &dyn Fn(&ReconScores) -> bool| scores.iter().filter(|s| f(s)).count() as f64 / n as f64;
    let mean = |f: &dyn Fn(&ReconScores) -> f64| scores.iter().map(f).sum::<f64>() / n as f64;
    let (hid, got) = scores.iter().fold((0, 0), |a, s| (a.0 + s.hidden.0, a.1 + s.hidden.1));
    let (bs, bn) = scores.iter().fold((0.0, 0), |a, s| (a.0 + s.boundary.0, a.1 + s.boundary.1));
    let value = share(&|s| s.region_iou >= 0.9);
    let by = json!({
        "occluded_ap90": value,
        "whole_mask_ap90": share(&|s| s.whole_iou >= 0.9),
        "occluded_iou_mean": mean(&|s| s.region_iou),
        "occluded_iou_min": scores.iter().map(|s| s.region_iou).fold(1.0, f64::min),
        "whole_iou_mean": mean(&|s| s.whole_iou),
        "hidden_recall": if hid == 0 { 1.0 } else { got as f64 / hid as f64 },
        "hidden_px": hid,
        "boundary_px": if bn == 0 { 0.0 } else { bs / bn as f64 },
        "margin_px": MARGIN_PX,
    });
    Ok(Report { metric: "recon-ap".into(), value, n, by, extra: Default::default() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use geom::Point;

    fn disc(w: u32, h: u32, c: (f64, f64), r: f64) -> Mask {
        let mut m = Mask::new(w, h);
        m.fill_disc(Point::new(c.0, c.1), r);
        m
    }

    #[test]
    fn a_perfect_reconstruction_scores_one_and_none_scores_what_the_clamp_leaves() {
        // A 40 px sole disc; a clamp of radius 10 on its rim hides part of it.
        let full = disc(120, 120, (60.0, 60.0), 40.0);
        let clamp = disc(120, 120, (100.0, 60.0), 10.0);
        let visible = full.and_not(&clamp);
        let region = disc(120, 120, (100.0, 60.0), 10.0 + MARGIN_PX);
        let perfect = score(&full, &full, &visible, &region);
        assert_eq!(perfect.region_iou, 1.0);
        assert_eq!(perfect.hidden.0, perfect.hidden.1);
        assert_eq!(perfect.boundary.0, 0.0);
        let none = score(&visible, &full, &visible, &region);
        assert_eq!(none.hidden.1, 0);
        assert!(none.hidden.0 > 50);
        // By hand: inside the region, IoU = visible part / full part.
        let inside = |m: &Mask| m.and(&region).area() as f64;
        assert!((none.region_iou - inside(&visible) / inside(&full)).abs() < 1e-12);
        // The whole-mask IoU hardly notices (why the headline is taken in the region).
        assert!(none.whole_iou > 0.96 && none.region_iou < 0.8, "{none:?}");
        assert!(none.boundary.0 / none.boundary.1 as f64 > 1.0);
    }

    #[test]
    fn a_one_pixel_shift_costs_a_pixel_of_boundary() {
        let full = disc(100, 100, (50.0, 50.0), 30.0);
        let shifted = disc(100, 100, (51.0, 50.0), 30.0);
        let region = Mask::from_raw(100, 100, vec![1; 100 * 100]).expect("mask");
        let s = score(&shifted, &full, &full, &region);
        let mean = s.boundary.0 / s.boundary.1 as f64;
        assert!(mean > 0.3 && mean < 1.0, "{mean}");
    }
}
