//! Pix2Pix reconstruction of the occluded profile (Sec. IV-2): the segmented mask, seen
//! through an `S x S` window, goes through the generator of the pix2pix checkpoint, and
//! only what it restores near the occlusions comes back into the full-resolution mask.
//!
//! - The window is a square centred on the sole's bounding box, its side the box's longest
//!   side over [`SOLE_SHARE`]: the share of the frame a sole takes in gen-occlusions'
//!   pairs, so the network sees soles at the scale it was trained on. Outside the image
//!   the window is background.
//! - The mask is area-sampled into the window (partly covered pixels grey, as the
//!   bilinear resize of training makes them) in the pairs' convention: sole -1, background 1.
//! - What the network adds (sole in its output, background in its input) is judged at
//!   its own resolution. Any resampled outline differs from the original by a ring about
//!   a network pixel thick; an occlusion filled is thicker. So an addition is kept where
//!   it touches the visible sole and reaches [`DEEP_PX`] from it somewhere (an island in
//!   the background is the network's invention, a thin ring resampling), together with
//!   what lies within [`NEAR_PX`] of such deep parts, or inside the visible sole's
//!   closing by [`NOTCH_PX`] (a notch too narrow to be deep, such as a clamp's shadow
//!   segmented away beside its bite).
//! - Those pixels are set at full resolution where the bilinearly upsampled output says
//!   sole; nothing is ever taken away, so every visible part of the profile keeps its
//!   full-resolution outline.
//! - Additions farther than a margin from the visible sole's convex hull are dropped
//!   ([`near_hull`]): a clamp on a convex rim hides an arc that bulges past the chord of
//!   its bite by only about `c^2 / 8R` (chord c, rim radius R: 1.4 px for a 34 px bite on
//!   a 100 px rim), while the generator, seeing the bite's two corners, often
//!   extrapolates them into a wedge several pixels beyond the true outline. A concave
//!   part (the waist) lies inside the hull, so its fills are untouched.

use crate::PlanError;
use burn::tensor::{Device, Tensor, TensorData};
use geom::Mask;
use geom::morph::distance_sq_to_foreground;
use models::pix2pix::{UnetConfig, UnetGenerator};
use std::path::Path;

/// The share of the frame's side that a sole's longest bounding-box side takes in the
/// pairs gen-occlusions writes (0.8 of the frame is the largest sole's diameter; a
/// typical sole's box is about 0.72 of the frame).
pub const SOLE_SHARE: f64 = 0.72;

/// A loaded pix2pix checkpoint.
#[derive(Debug)]
pub struct Pix2pixModel {
    config: UnetConfig,
    net: UnetGenerator,
    device: Device,
}

/// Where the window lies in the image: its top-left corner and side, image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Left edge.
    pub x0: f64,
    /// Top edge.
    pub y0: f64,
    /// Side.
    pub side: f64,
}

impl Pix2pixModel {
    /// Loads `dir/config.json` and `dir/model.bpk` (the generator in eval mode).
    pub fn load(dir: &Path) -> Result<Self, PlanError> {
        let device = Device::flex();
        let (config, net) =
            models::checkpoint::load_pix2pix(dir, &device).map_err(|e| PlanError::File(e.to_string()))?;
        Ok(Self { config, net, device })
    }

    /// The network's side `S`.
    pub fn size(&self) -> usize {
        self.config.size
    }

    /// The window the sole of `mask` is seen through (`None` for an empty mask).
    pub fn window(mask: &Mask) -> Option<Window> {
        let [x0, y0, x1, y1] = mask.bounds()?;
        let (bw, bh) = (f64::from(x1 - x0 + 1), f64::from(y1 - y0 + 1));
        let side = (bw.max(bh) / SOLE_SHARE).max(16.0);
        let (cx, cy) = (f64::from(x0) + bw / 2.0, f64::from(y0) + bh / 2.0);
        Some(Window { x0: cx - side / 2.0, y0: cy - side / 2.0, side })
    }

    /// The generator's view of `mask` through `win`: `S x S` in [-1, 1], sole -1.
    pub fn input(&self, mask: &Mask, win: Window) -> Vec<f32> {
        let s = self.config.size;
        let k = win.side / s as f64;
        // Area sampling with a few points per source pixel along each axis: the image
        // columns and rows of the sample points, `None` outside the image (background).
        let n = (k.ceil() as usize).clamp(1, 4);
        let (w, h) = (mask.width() as usize, mask.height() as usize);
        let at = |origin: f64, t: usize, len: usize| {
            (0..t * n)
                .map(|q| {
                    let (x, i) = (q / n, q % n);
                    let u = (origin + (x as f64 + (i as f64 + 0.5) / n as f64) * k).floor();
                    (u >= 0.0 && u < len as f64).then_some(u as usize)
                })
                .collect::<Vec<Option<usize>>>()
        };
        let (cols, rows) = (at(win.x0, s, w), at(win.y0, s, h));
        let raw = mask.as_raw();
        let mut out = Vec::with_capacity(s * s);
        for row_samples in rows.chunks_exact(n) {
            for col_samples in cols.chunks_exact(n) {
                let mut on = 0usize;
                for v in row_samples.iter().flatten() {
                    let line = &raw[v * w..(v + 1) * w];
                    on += col_samples.iter().flatten().filter(|&&u| line[u] != 0).count();
                }
                out.push(1.0 - 2.0 * on as f32 / (n * n) as f32);
            }
        }
        out
    }

    /// The generator's output for an `S x S` input.
    pub fn run(&self, input: Vec<f32>) -> Result<Vec<f32>, PlanError> {
        let s = self.config.size;
        if input.len() != s * s {
            return Err(PlanError::File(format!("pix2pix input of {} values, not {s} x {s}", input.len())));
        }
        let y = self.net.forward(Tensor::<4>::from_data(TensorData::new(input, [1, 1, s, s]), &self.device));
        y.into_data().try_to_vec::<f32>().map_err(|_| PlanError::File("pix2pix output is not f32".into()))
    }

    /// The mask with its occluded parts restored, no addition farther than
    /// `hull_margin_px` from the mask's convex hull ([`near_hull`]).
    pub fn reconstruct(&self, mask: &Mask, hull_margin_px: f64) -> Result<Mask, PlanError> {
        let Some(win) = Self::window(mask) else { return Ok(mask.clone()) };
        let input = self.input(mask, win);
        let out = self.run(input.clone())?;
        Ok(near_hull(&paste(mask, &input, &out, self.config.size, win), mask, hull_margin_px))
    }
}

/// The output level below which an added pixel is sole (tanh -0.6, p = 0.2: sure
/// additions only). The generator's additions overshoot the true outline by a pixel or
/// two beside a bite and fill a wedge towards a clamp that barely touches the sole; what
/// a stricter level leaves unfilled, the closing the planner unites with the
/// reconstruction fills ([`crate::pipeline::Reconstruct::Pix2pix`]) (measurements: `docs/experiments.md`).
pub const LEVEL: f32 = -0.6;
/// Network pixels of additions farther than this from the visible sole are what a
/// reconstruction of an occlusion consists of; thinner additions are the resampled
/// outline's ring.
pub const DEEP_PX: f64 = 1.5;
/// Additions within this many network pixels of a deep one are pasted with it.
pub const NEAR_PX: f64 = 2.0;
/// Additions inside the visible sole's closing by a disc of this radius (network
/// pixels) are pasted too: notches too narrow to hold a deep addition.
pub const NOTCH_PX: f64 = 3.0;

/// `rec` without its additions to `visible` that lie farther than `margin_px` from the
/// convex hull of `visible`'s outline (the module documentation says why). Only the
/// added pixels are tested, each against the hull's few dozen edges.
pub fn near_hull(rec: &Mask, visible: &Mask, margin_px: f64) -> Mask {
    // Every component's outline: a clamp may cut the visible sole in two.
    let outline: Vec<geom::Point> = geom::contour::outer_contours(visible).concat();
    let hull = geom::rect::convex_hull(&outline);
    let Some([x0, y0, x1, y1]) = rec.bounds() else { return rec.clone() };
    let mut out = rec.clone();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (xi, yi) = (i64::from(x), i64::from(y));
            if rec.get(xi, yi)
                && !visible.get(xi, yi)
                && !geom::rect::near_convex(&hull, geom::Point::new(f64::from(x), f64::from(y)), margin_px)
            {
                out.set(x, y, false);
            }
        }
    }
    out
}

/// Pastes the generator's output `out` for `input` (both `s x s`, seen through `win`)
/// into `mask` where it restores occluded parts (see the module documentation). The
/// decisions are taken at the network's resolution (cheap: two distance transforms of
/// `s x s`), the pixels set at the image's.
pub fn paste(mask: &Mask, input: &[f32], out: &[f32], s: usize, win: Window) -> Mask {
    let (w, h) = (mask.width(), mask.height());
    let k = win.side / s as f64;
    let side = s as u32;
    let mut visible = Mask::new(side, side);
    let mut seeds = Mask::new(side, side);
    for (i, (&a, &o)) in input.iter().zip(out).enumerate() {
        visible.as_raw_mut()[i] = u8::from(a < 0.0);
        seeds.as_raw_mut()[i] = u8::from(o < LEVEL && a >= 0.0);
    }
    // Only additions that touch the visible sole restore its profile; an island in the
    // background is the network's invention.
    let (labels, comps) = geom::contour::components(&seeds);
    let mut touching = vec![false; comps.len() + 1];
    for (i, &l) in labels.iter().enumerate() {
        if l != 0 && !touching[l as usize] {
            let (x, y) = ((i % s) as i64, (i / s) as i64);
            touching[l as usize] =
                [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().any(|(dx, dy)| visible.get(x + dx, y + dy));
        }
    }
    let d_vis = distance_sq_to_foreground(&visible);
    for ((sd, &d), &l) in seeds.as_raw_mut().iter_mut().zip(&d_vis).zip(&labels) {
        *sd &= u8::from(d > DEEP_PX * DEEP_PX && touching[l as usize]);
    }
    // Notches narrower than a deep addition (a clamp's shadow segmented away beside its
    // bite) are the visible sole's closing by a small disc.
    let closed = geom::morph::close_disc(&visible, NOTCH_PX);
    let d_seed = distance_sq_to_foreground(&seeds);
    let near: Vec<bool> = d_seed.iter().zip(closed.as_raw()).map(|(&d, &c)| d <= NEAR_PX * NEAR_PX || c != 0).collect();
    // The image rectangle the window covers.
    let x_lo = win.x0.floor().max(0.0) as u32;
    let y_lo = win.y0.floor().max(0.0) as u32;
    let x_hi = ((win.x0 + win.side).ceil().max(0.0) as u32).min(w);
    let y_hi = ((win.y0 + win.side).ceil().max(0.0) as u32).min(h);
    let mut res = mask.clone();
    let last = (s - 1) as f64;
    // Where an image column or row falls in the network's grid: the nearest cell, the
    // cell to its left (above), the one after it and the weight of that one.
    let cell = |u: u32, origin: f64| {
        let f = ((f64::from(u) + 0.5 - origin) / k - 0.5).clamp(0.0, last);
        let i = f.floor() as usize;
        ((f.round() as usize).min(s - 1), i, (i + 1).min(s - 1), (f - i as f64) as f32)
    };
    let cols: Vec<(usize, usize, usize, f32)> = (x_lo..x_hi).map(|ux| cell(ux, win.x0)).collect();
    let w = w as usize;
    for uy in y_lo..y_hi {
        let (ny, iy, jy, ay) = cell(uy, win.y0);
        let row = uy as usize * w;
        for (ux, &(nx, ix, jx, ax)) in (x_lo..x_hi).zip(&cols) {
            if res.as_raw()[row + ux as usize] != 0 || !near[ny * s + nx] {
                continue;
            }
            let top = out[iy * s + ix] * (1.0 - ax) + out[iy * s + jx] * ax;
            let bot = out[jy * s + ix] * (1.0 - ax) + out[jy * s + jx] * ax;
            if top * (1.0 - ay) + bot * ay < LEVEL {
                res.as_raw_mut()[row + ux as usize] = 1;
            }
        }
    }
    res
}

#[cfg(test)]
mod tests {
    use super::*;
    use geom::Point;

    fn rect_mask(w: u32, h: u32, x0: u32, y0: u32, x1: u32, y1: u32) -> Mask {
        let mut m = Mask::new(w, h);
        for y in y0..y1 {
            for x in x0..x1 {
                m.set(x, y, true);
            }
        }
        m
    }

    #[test]
    fn the_window_is_square_round_the_sole_at_the_training_share() {
        let m = rect_mask(640, 480, 100, 200, 400, 300);
        let w = Pix2pixModel::window(&m).expect("a sole");
        assert!((w.side - 300.0 / SOLE_SHARE).abs() < 1e-9);
        assert!((w.x0 + w.side / 2.0 - 250.0).abs() < 1e-9 && (w.y0 + w.side / 2.0 - 250.0).abs() < 1e-9);
        assert!(Pix2pixModel::window(&Mask::new(8, 8)).is_none());
    }

    /// The network's output for a perfect reconstruction: the full sole, resampled.
    fn output_of(full: &Mask, win: Window, s: usize) -> Vec<f32> {
        let k = win.side / s as f64;
        (0..s * s)
            .map(|i| {
                let (x, y) = ((i % s) as f64, (i / s) as f64);
                let on = full.get((win.x0 + (x + 0.5) * k).floor() as i64, (win.y0 + (y + 0.5) * k).floor() as i64);
                if on { -1.0 } else { 1.0 }
            })
            .collect()
    }

    #[test]
    fn a_bite_is_filled_and_the_visible_outline_kept() {
        let full = rect_mask(320, 240, 60, 80, 260, 160);
        let mut bitten = full.clone();
        bitten.clear_disc(Point::new(160.0, 80.0), 14.0);
        let win = Pix2pixModel::window(&bitten).expect("a sole");
        let s = 64;
        let out = output_of(&full, win, s);
        let input = output_of(&bitten, win, s);
        let res = paste(&bitten, &input, &out, s, win);
        // Nothing visible is lost, nothing is added outside the true sole, and most of the
        // bite comes back: all but the rim of about a fifth of a network pixel (here 0.9
        // px) that the strict LEVEL leaves for the planner's closing.
        assert_eq!(bitten.and_not(&res).area(), 0);
        assert_eq!(res.and_not(&full).area(), 0);
        let hidden = full.and_not(&bitten).area() as f64;
        let back = res.and(&full).and_not(&bitten).area() as f64;
        assert!(back / hidden > 0.8, "restored {back} of {hidden}");
        // And nothing far from the bite changes (the resampled outline's ring is dropped).
        let changed = res.xor(&bitten);
        let far = changed.as_raw().iter().enumerate().filter(|(i, v)| {
            let (x, y) = ((*i % 320) as f64, (*i / 320) as f64);
            **v != 0 && ((x - 160.0).powi(2) + (y - 80.0).powi(2)).sqrt() > 30.0
        });
        assert_eq!(far.count(), 0);
    }

    #[test]
    fn additions_past_the_hull_margin_are_dropped_and_a_bite_fill_kept() {
        // A 60 x 40 sole with a bite of radius 8 out of its top edge (y = 20).
        let full = rect_mask(120, 100, 30, 20, 90, 60);
        let mut visible = full.clone();
        visible.clear_disc(Point::new(60.0, 20.0), 8.0);
        // The generator fills the bite and pushes a wedge 10 px above the edge.
        let mut rec = full.clone();
        for y in 10..20 {
            for x in 55 + (20 - y) / 2..65 - (20 - y) / 2 {
                rec.set(x, y, true);
            }
        }
        let kept = near_hull(&rec, &visible, 3.0);
        // The bite's fill lies inside the hull (the chord of the top edge): all kept.
        assert_eq!(full.and_not(&kept).area(), 0);
        // Of the wedge only the rows within 3 px of the edge remain.
        assert!(kept.get(60, 17) && !kept.get(60, 16) && !kept.get(60, 11));
        // Nothing visible is ever taken away, and nothing is added.
        assert_eq!(visible.and_not(&kept).area(), 0);
        assert_eq!(kept.and_not(&rec).area(), 0);
    }

    #[test]
    fn an_output_that_adds_nothing_leaves_the_mask_as_it_is() {
        let m = rect_mask(100, 80, 20, 20, 80, 60);
        let win = Pix2pixModel::window(&m).expect("a sole");
        let out = vec![1.0f32; 32 * 32];
        assert_eq!(paste(&m, &out, &out, 32, win), m);
    }
}
