//! The whole planner on one image: segment, match, burrs, paths, frames (Fig. 1).

use crate::PlanError;
use crate::burrs::{BurrConfig, FoundBurr, find_burrs};
use crate::matching::{Library, Match, MatchConfig, match_templates_of};
use crate::model::SegModel;
use crate::nurbs::Curve;
use crate::path::{self, Order};
use crate::segment::Segmenter;
use crate::template::{SoleLimits, Template, single_sole};
use geom::{Camera, Mask, Point, polygon};
use nalgebra::{Matrix3, Vector3};
use std::time::Instant;

/// How occluded parts of the profile (clamp rings and screws) are restored before the
/// match.
#[derive(Debug, Clone)]
pub enum Reconstruct {
    /// Not at all.
    None,
    /// The pix2pix generator of `checkpoints/pix2pix` (Sec. IV-2), pasted back near the
    /// occlusions only and no farther than [`HULL_MARGIN_MM`] past the visible sole's
    /// convex hull ([`crate::reconstruct`]), united with the closing by a disc of
    /// [`CLOSING_RADIUS_MM`]: the closing fills the notches a segmentation leaves along a
    /// soft edge, which would shrink the template Alg. 1 fits inside the mask and turn the
    /// strip beside it into false burrs (measurements: `docs/experiments.md`).
    Pix2pix(std::sync::Arc<crate::reconstruct::Pix2pixModel>),
    /// A morphological closing with a disc of this radius, pixels: fills a clamp's bite
    /// (leaving a dent of about r^2 / 2R for a bite of half-width r) and leaves convex
    /// parts and gentle concavities as they are. The classic stand-in for Pix2Pix.
    Closing(f64),
}

/// Default radius of the closing, mm on the working plane: about three clamp radii, so
/// that a clamp's bite fills and a sole's gentle concavities stay (measurements: `docs/experiments.md`).
pub const CLOSING_RADIUS_MM: f64 = 25.0;

/// [`CLOSING_RADIUS_MM`] in pixels on the working plane of `camera`.
pub fn closing_px_of(camera: &Camera) -> f64 {
    CLOSING_RADIUS_MM * camera.fx / camera.z_c_mm
}

/// How far past the visible sole's convex hull the Pix2Pix reconstruction may add, mm on
/// the working plane ([`crate::reconstruct::near_hull`]): farther out, the generator's
/// additions are overshoot, not sole (measurements: `docs/experiments.md`).
pub const HULL_MARGIN_MM: f64 = 3.0;

/// Pix2Pix runs only when the closing by [`CLOSING_RADIUS_MM`] fills at least this much
/// of the mask, mm^2 on the working plane; below it the closing alone is the
/// reconstruction. A clamp's bite is a notch the closing fills; a sole in full view is
/// convex but for its gentle waist, which the closing barely touches, so the network
/// has nothing to restore and its 30-40 ms (a third of the pipeline) buy nothing. The
/// rule misses an occlusion the closing cannot see (a clamp over the whole toe cuts a
/// convex part straight off); set the planner's `pix2pix_min_fill_mm2`
/// (`--pix2pix-min-fill`) to 0 to run the network on every photo (measurements: `docs/experiments.md`).
pub const PIX2PIX_MIN_FILL_MM2: f64 = 40.0;

/// [`HULL_MARGIN_MM`] in pixels on the working plane of `camera`.
pub fn hull_margin_px_of(camera: &Camera) -> f64 {
    HULL_MARGIN_MM * camera.fx / camera.z_c_mm
}

/// How far from the observed mask a reconstructed pixel may still belong to a burr,
/// pixels (a square's half side): a burr seen only in the reconstruction is a guess (measurements: `docs/experiments.md`).
pub const OBSERVED_TOLERANCE_PX: u32 = 2;

/// A waypoint's tangent, which sets its frame and so the tool's orientation, is the
/// chord of the path from this far before it to this far after it, mm (clamped at the
/// path's ends), not the NURBS's derivative: the curve interpolates outline points a few
/// pixels apart, and their sub-pixel wobble turns its derivative by up to 10 degrees
/// from one waypoint to the next. The positions stay the curve's (measurements: `docs/experiments.md`).
pub const TANGENT_HALF_SPAN_MM: f64 = 6.0;

/// The band of the edge refinement on the reference camera ([`REFERENCE_PX_PER_MM`]),
/// pixels inside and outside the mask (6.5 and 3.25 mm on the working plane): wide
/// enough to take back a soft shadow's ramp and a thin burr the mask stopped short of,
/// narrow enough to keep the refinement at the outline (measurements:
/// `docs/experiments.md`). [`edge_band_of`] scales it to a camera.
pub const EDGE_BAND: geom::watershed::Band = geom::watershed::Band { inside_px: 10.0, outside_px: 5.0 };

/// The scale the pixel constants were set at: the default camera's 615 px focal length
/// over 400 mm, pixels a millimetre on the working plane.
pub const REFERENCE_PX_PER_MM: f64 = 615.0 / 400.0;

/// The class probability at which the network's class alone picks the template; below
/// it every template is tried, as without a network.
pub const CLASS_CONFIDENCE: f64 = 0.9;

/// The material check's share: a burr's median grey must lie within this share of the way
/// from the sole's median grey to the background's (a shadow or a screw head lies
/// farther).
pub const MATERIAL_SHARE: f64 = 0.4;

/// Nominal spacing of the outline points the NURBS interpolates, pixels (every third
/// pixel of the traced outline: a smooth curve through the sub-pixel wobble).
pub const FIT_SPACING_PX: f64 = 3.0;

/// [`EDGE_BAND`] in pixels of `camera`: the same millimetres on the working plane
/// (exactly [`EDGE_BAND`] on the default camera).
pub fn edge_band_of(camera: &Camera) -> geom::watershed::Band {
    let s = (camera.fx / camera.z_c_mm) / REFERENCE_PX_PER_MM;
    geom::watershed::Band { inside_px: EDGE_BAND.inside_px * s, outside_px: EDGE_BAND.outside_px * s }
}

/// Everything the planner needs besides the image.
#[derive(Debug, Clone)]
pub struct Planner {
    /// Sole templates to match, with their mirror images.
    pub library: Library,
    /// The camera that took the photo; its ideal pinhole when [`Planner::lens`] is set.
    pub camera: Camera,
    /// A distorted camera's undistortion ([`geom::lens`]): every photo and observed mask
    /// is warped to the ideal pinhole's image first, so the templates, the network and
    /// the millimetres see pinhole geometry; a plan's pixels are then the ideal image's.
    pub lens: Option<std::sync::Arc<geom::lens::Lens>>,
    /// How the photo is segmented.
    pub segmentation: Segmentation,
    /// The class probability above which the model's class alone picks the template.
    pub class_confidence: f64,
    /// Occluded-profile reconstruction.
    pub reconstruct: Reconstruct,
    /// Alg. 1 settings.
    pub matching: MatchConfig,
    /// Burr filter.
    pub burrs: BurrConfig,
    /// Waypoint spacing along the NURBS, mm.
    pub step_mm: f64,
    /// Waypoint order.
    pub order: Order,
    /// Nominal spacing of the points the NURBS interpolates, pixels.
    pub fit_spacing_px: f64,
    /// R': the tool's orientation in the local frame `[t, n, z']` (eq. 7).
    pub tool_rotation: Matrix3<f64>,
    /// Keep only burrs made of the sole's material: a burr's median grey must lie within
    /// this share of the way from the sole's median grey to the background's (a shadow or
    /// a screw head lies farther). `None` keeps every burr.
    pub material_check: Option<f64>,
    /// With the material check, on a colour image: drop burrs whose colour a shadow on
    /// the background explains better than the sole's material ([`shadow_like`]).
    pub shadow_check: bool,
    /// Keep only burrs whose outer rim is an edge: the median, over the rim, of the
    /// image's gradient there must reach this many times the background's median
    /// gradient (its noise and texture) ([`keep_seen_rims`]). `None` keeps every burr.
    pub rim_evidence: Option<f64>,
    /// The refinements of the segmented mask, in the order they run ([`MaskStage`]);
    /// empty keeps the mask as segmented.
    pub mask_stages: Vec<MaskStage>,
    /// With [`Reconstruct::Pix2pix`], the network runs only when the closing fills at
    /// least this many mm^2 of the mask ([`PIX2PIX_MIN_FILL_MM2`]); 0 runs it always.
    pub pix2pix_min_fill_mm2: f64,
}

impl Planner {
    /// A planner with the defaults: Otsu, contour order, 1 mm waypoints, and a tool
    /// turned half a turn about `t` (its z axis pointing down into the plane, x along the
    /// cut) until a learned R' replaces it.
    pub fn new(templates: Vec<Template>, camera: Camera) -> Self {
        let closing_px = closing_px_of(&camera);
        let lens = camera.is_distorted().then(|| std::sync::Arc::new(geom::lens::Lens::new(&camera)));
        Self {
            library: Library::new(templates),
            camera: camera.ideal(),
            lens,
            segmentation: Segmentation::Classic(Segmenter::Otsu),
            class_confidence: CLASS_CONFIDENCE,
            reconstruct: Reconstruct::Closing(closing_px),
            matching: MatchConfig::default(),
            burrs: BurrConfig::default(),
            step_mm: 1.0,
            order: Order::Contour,
            fit_spacing_px: FIT_SPACING_PX,
            tool_rotation: Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
            material_check: Some(MATERIAL_SHARE),
            shadow_check: true,
            rim_evidence: Some(RIM_EVIDENCE),
            mask_stages: MaskStage::DEFAULT.to_vec(),
            pix2pix_min_fill_mm2: PIX2PIX_MIN_FILL_MM2,
        }
    }
}

/// How the planner segments a photo.
#[derive(Debug, Clone)]
pub enum Segmentation {
    /// A classic threshold of the grey image: a mask, no class.
    Classic(Segmenter),
    /// The learned segmenter: mask, class (which then chooses the template), KP1, KP2.
    Learned(std::sync::Arc<SegModel>),
}

/// A refinement of the segmented mask ([`Planner::sole_mask`] runs them in the order
/// [`Planner::mask_stages`] gives; each result is cleaned to one sole without holes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MaskStage {
    /// Moves the outline to the strongest image edge within [`edge_band_of`] the camera
    /// ([`geom::watershed`]): a soft shadow a threshold takes for sole is cut off at the
    /// sole's sharp edge.
    Watershed,
    /// Trims the band of drop shadow a mask keeps where the shadowed plane has the
    /// sole's colour and no edge parts them ([`geom::shadow::remove_band_among`]: where a
    /// shadow model, the clamps over the sole in it, fits the plane around the mask
    /// better with the band as shadow than as sole).
    ShadowBand,
    /// Trims the band of plane a mask keeps along its outline where the colour says
    /// plane ([`geom::colour_band::remove_plane_band`]: the shadowed plane keeps the
    /// plane's chromaticity, a little off the sole's, where no edge and no shadow model
    /// parts them).
    ColourBand,
}

impl MaskStage {
    /// Every stage, in the order they run when named.
    pub const ALL: [Self; 3] = [Self::Watershed, Self::ShadowBand, Self::ColourBand];
    /// The stages `plan` runs unless told otherwise: the edge refinement alone. The two
    /// bands model the default world's shadow and gain nothing on the randomised world's
    /// tuning split with the network trained on both worlds (docs/results/worlds.md).
    pub const DEFAULT: [Self; 1] = [Self::Watershed];
}

/// One waypoint of a burr's path.
#[derive(Debug, Clone)]
pub struct Waypoint {
    /// In the image, pixels.
    pub px: Point,
    /// In the robot base frame, mm.
    pub p_mm: Vector3<f64>,
    /// The local frame `[t, n, z']` (columns).
    pub frame: Matrix3<f64>,
    /// The tool's orientation `R_TCP = R_burr R'`.
    pub rotation: Matrix3<f64>,
}

/// One burr with its path.
#[derive(Debug, Clone)]
pub struct PlannedBurr {
    /// Index in clockwise order round the sole.
    pub id: usize,
    /// The burr's region A_j.
    pub found: FoundBurr,
    /// The nominal outline under it, clockwise, pixels.
    pub path_px: Vec<Point>,
    /// Waypoints in execution order.
    pub waypoints: Vec<Waypoint>,
}

/// Wall times of the stages, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    /// Segmentation and clean-up.
    pub segment: f64,
    /// Profile reconstruction (none in the classic pipeline).
    pub reconstruct: f64,
    /// The template match, choosing the class included.
    pub match_: f64,
    /// Burrs, NURBS, order and frames.
    pub path: f64,
    /// From the decoded image to the finished plan.
    pub total: f64,
}

/// A finished plan.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The sole's mask A_burr.
    pub mask: Mask,
    /// The template match.
    pub matched: Match,
    /// The class of the matched template.
    pub class: String,
    /// KP1 and KP2 of the matched template, pixels.
    pub center_px: Point,
    /// KP2.
    pub tip_px: Point,
    /// The segmentation model's confidence in the finished mask
    /// ([`crate::model::SegPrediction::mask_score`]; `None` for classic segmentation,
    /// where the JSON's score is the template IoU).
    pub score: Option<f64>,
    /// The rasterised fitted template A_nom.
    pub nominal: Mask,
    /// Burrs in clockwise order.
    pub burrs: Vec<PlannedBurr>,
    /// Stage times.
    pub timings: Timings,
}

/// Median of sampled grey values (0 for none).
fn median(mut v: Vec<u8>) -> f64 {
    geom::median::upper_median(&mut v, u8::cmp).map_or(0.0, f64::from)
}

/// Drops burrs whose grey is not the sole's (see [`Planner::material_check`]) and, in a
/// colour image (`channels` 3, interleaved in `image`), burrs whose colour a shadow on
/// the background explains better than the sole's material ([`shadow_like`]).
fn keep_sole_material(plan: &mut Plan, grey: &[u8], image: &[u8], channels: usize, alpha: f64, bg: &[usize]) {
    let w = plan.mask.width() as usize;
    // The sole: the fitted template's pixels; the background: `bg`.
    let nominal = plan.nominal.as_raw();
    let sole: Vec<usize> = (0..nominal.len()).step_by(7).filter(|&i| nominal[i] != 0).collect();
    let grey_of = |px: &[usize]| median(px.iter().map(|&i| grey[i]).collect());
    let (s, b) = (grey_of(&sole), grey_of(bg));
    let span = b - s;
    let colour_of =
        |px: &[usize]| -> [f64; 3] { std::array::from_fn(|c| median(px.iter().map(|&i| image[i * 3 + c]).collect())) };
    let colour = (channels == 3 && image.len() == grey.len() * 3).then(|| (colour_of(&sole), colour_of(bg)));
    plan.burrs.retain(|burr| {
        let px: Vec<usize> = burr.found.pixels.iter().map(|&(x, y)| y as usize * w + x as usize).collect();
        if span.abs() >= 1.0 && (grey_of(&px) - s) / span > alpha {
            return false;
        }
        !colour.is_some_and(|(sole, bg)| shadow_like(colour_of(&px), sole, bg))
    });
}

/// Default of [`Planner::rim_evidence`]: a burr's rim at least twice as strong an edge
/// as the background's median gradient. Where the sole meets its own shadow with little
/// contrast, the edge refinement's outline meanders into the shadow and every bulge is a
/// burr to the filter; such a bulge's rim runs through the shadow's soft ramp, about as
/// strong as the plane's noise, while a burr's rim is the flash's edge. A trade, not a
/// free gain: the true burrs it drops lie on those same faint edges (measurements: `docs/experiments.md`).
pub const RIM_EVIDENCE: f64 = 2.0;

/// Drops the burrs whose outer rim is no edge (see [`Planner::rim_evidence`]): the
/// median of [`rim_strengths`] under `evidence` times [`background_gradient`] (`image`
/// with `channels` interleaved values a pixel).
fn keep_seen_rims(plan: &mut Plan, image: &[u8], channels: usize, evidence: f64, bg: &[usize]) {
    let size = (plan.mask.width() as usize, plan.mask.height() as usize);
    let Some(noise) = background_gradient(bg, size, image, channels).filter(|&n| n > 0.0) else { return };
    let mask = &plan.mask;
    plan.burrs.retain(|burr| {
        median_f64(rim_strengths(mask, &burr.found.pixels, image, channels)).is_none_or(|r| r >= evidence * noise)
    });
}

fn median_f64(mut v: Vec<f64>) -> Option<f64> {
    geom::median::upper_median(&mut v, f64::total_cmp)
}

/// The background the material checks compare with: every seventh pixel (row-major
/// index) farther than 8 px from `mask`.
fn background_sample(mask: &Mask) -> Vec<usize> {
    let far = geom::morph::dilate_square(mask, 8);
    let far = far.as_raw();
    (0..far.len()).step_by(7).filter(|&i| far[i] == 0).collect()
}

/// The median gradient of the background: over every fourth pixel of `bg` (of a
/// [`background_sample`] of an image of `size`) off the image's border (`None` for an
/// image of another size or no such pixel).
fn background_gradient(bg: &[usize], size: (usize, usize), image: &[u8], channels: usize) -> Option<f64> {
    let (w, h) = size;
    if channels == 0 || image.len() != w * h * channels {
        return None;
    }
    let g = bg.iter().step_by(4).filter(|&&i| i < w * h);
    median_f64(g.filter_map(|&i| geom::watershed::gradient_at(image, (w, h), channels, i % w, i / w)).collect())
}

/// The edge strength at each rim pixel of a region of `mask`: a pixel of `pixels` with a
/// 4-neighbour outside the mask, its strength the largest gradient at it and at those
/// neighbours (the edge's ridge lies on either side of the outline). Empty for an image
/// of another size.
fn rim_strengths(mask: &Mask, pixels: &[(u32, u32)], image: &[u8], channels: usize) -> Vec<f64> {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    if channels == 0 || image.len() != w * h * channels {
        return Vec::new();
    }
    let grad = |x: usize, y: usize| geom::watershed::gradient_at(image, (w, h), channels, x, y).unwrap_or(0.0);
    pixels
        .iter()
        .filter_map(|&(x, y)| {
            let (x, y) = (x as usize, y as usize);
            if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
                return None;
            }
            [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)]
                .into_iter()
                .filter(|&(a, b)| !mask.get(a as i64, b as i64))
                .fold(None, |m: Option<f64>, (a, b)| Some(m.unwrap_or_else(|| grad(x, y)).max(grad(a, b))))
        })
        .collect()
}

/// The least a sole's colour lies from every shade of the background's (RGB levels) for
/// [`shadow_like`] to tell them apart.
const SHADOW_MIN_LEVELS: f64 = 6.0;

/// Whether a region of median colour `c` is a shadow on the background (`bg` darkened, as
/// a shadow darkens a surface and keeps its colour: `k bg`, `k` from 0.3 to 1) rather
/// than the sole's material (`sole`, or a pixel shared by sole and background, on the
/// segment between them): nearer the shadows by 2 levels. Never where the sole's own
/// colour is within [`SHADOW_MIN_LEVELS`] of a shade of the background (a grey sole on a
/// grey bench), where colour cannot tell them apart. Under the brighter light a sole and
/// its shadow can have one grey (the grey check keeps such a strip), not one colour.
fn shadow_like(c: [f64; 3], sole: [f64; 3], bg: [f64; 3]) -> bool {
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    // Distance from p to the segment a + u (b - a), u in [lo, hi] of its length.
    let to_segment = |p: [f64; 3], a: [f64; 3], b: [f64; 3], lo: f64, hi: f64| {
        let d = sub(b, a);
        let len2 = dot(d, d);
        let u = if len2 < 1e-12 { lo } else { (dot(sub(p, a), d) / len2).clamp(lo, hi) };
        let q = [a[0] + u * d[0], a[1] + u * d[1], a[2] + u * d[2]];
        dot(sub(p, q), sub(p, q)).sqrt()
    };
    let shadow = |p: [f64; 3]| to_segment(p, [0.0; 3], bg, 0.3, 1.0);
    if shadow(sole) < SHADOW_MIN_LEVELS {
        return false;
    }
    shadow(c) + 2.0 < to_segment(c, sole, bg, 0.0, 1.0)
}

/// The largest component with its holes filled, worked out in a window one pixel round
/// the mask (the same as over the whole image, in a third of the time).
fn clean_in_window(m: &Mask) -> Mask {
    let Some([bx0, by0, bx1, by1]) = m.bounds() else { return m.clone() };
    let (w, h) = (m.width() as usize, m.height() as usize);
    let (x0, y0) = ((bx0 as usize).saturating_sub(1), (by0 as usize).saturating_sub(1));
    let (x1, y1) = ((bx1 as usize + 2).min(w), (by1 as usize + 2).min(h));
    let ww = x1 - x0;
    let mut data = Vec::with_capacity(ww * (y1 - y0));
    for y in y0..y1 {
        data.extend_from_slice(&m.as_raw()[y * w + x0..y * w + x1]);
    }
    let Ok(win) = Mask::from_raw(ww as u32, (y1 - y0) as u32, data) else { return m.clone() };
    let clean = geom::morph::fill_holes(&geom::morph::largest_component(&win));
    let mut out = Mask::new(m.width(), m.height());
    let dst = out.as_raw_mut();
    for (k, y) in (y0..y1).enumerate() {
        dst[y * w + x0..y * w + x1].copy_from_slice(&clean.as_raw()[k * ww..(k + 1) * ww]);
    }
    out
}

/// [`TANGENT_HALF_SPAN_MM`] in samples `step_mm` apart, at least one.
fn tangent_span(step_mm: f64) -> usize {
    ((TANGENT_HALF_SPAN_MM / step_mm.max(1e-6)).round() as usize).max(1)
}

/// The direction from sample `k - span` to `k + span` (clamped to the path's ends), or
/// `None` for a zero span or a chord of no length.
fn chord_tangent(samples: &[(Vector3<f64>, Vector3<f64>)], k: usize, span: usize) -> Option<Vector3<f64>> {
    if span == 0 || samples.len() < 2 {
        return None;
    }
    let (a, b) = (samples[k.saturating_sub(span)].0, samples[(k + span).min(samples.len() - 1)].0);
    let d = b - a;
    (d.norm() > 1e-9).then_some(d)
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Planner {
    /// `image` (`channels` interleaved values a pixel) as the ideal pinhole would have
    /// taken it: itself without a [`Planner::lens`]. An error if its size is not the
    /// camera's.
    pub fn undistort<'a>(
        &self,
        image: &'a [u8],
        channels: usize,
        (width, height): (u32, u32),
    ) -> Result<std::borrow::Cow<'a, [u8]>, PlanError> {
        let Some(lens) = self.lens.as_ref().map(|l| &l.undistort) else { return Ok(std::borrow::Cow::Borrowed(image)) };
        if (width, height) != (lens.width, lens.height) || image.len() != width as usize * height as usize * channels {
            return Err(PlanError::ImageSize { width, height, camera_width: lens.width, camera_height: lens.height });
        }
        Ok(std::borrow::Cow::Owned(lens.image(image, channels)))
    }

    /// Plans from a grey image (the learned segmenter reads it as a colour photo of three
    /// equal channels).
    pub fn plan_grey(&self, grey: &[u8], width: u32, height: u32) -> Result<Plan, PlanError> {
        let Segmentation::Classic(segmenter) = &self.segmentation else {
            let rgb: Vec<u8> = grey.iter().flat_map(|&g| [g, g, g]).collect();
            return self.plan_rgb(&rgb, width, height);
        };
        let grey = self.undistort(grey, 1, (width, height))?;
        self.plan_classic(segmenter, &grey, (&grey, 1), (width, height))
    }

    /// `segmenter`'s segmentation of `grey`, the edges refined on `image` (its values and
    /// how many a pixel: the grey image itself or the colour one).
    fn plan_classic(
        &self,
        segmenter: &Segmenter,
        grey: &[u8],
        (image, channels): (&[u8], usize),
        (width, height): (u32, u32),
    ) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        let mask = self.sole_mask(&segmenter.raw(grey, width, height), image, channels)?;
        self.plan_segmented(mask, None, None, grey, (image, channels), t0)
    }

    /// The stages after segmentation, shared by both segmenters: reconstruction, the
    /// match (against template `only` when the class is known), the material check on
    /// `grey` and on `image` (its interleaved values and how many a pixel: the grey image
    /// itself or the colour one) and the timings, counted from `t0`, the start of
    /// segmentation.
    fn plan_segmented(
        &self,
        mask: Mask,
        only: Option<usize>,
        score: Option<f64>,
        grey: &[u8],
        image: (&[u8], usize),
        t0: Instant,
    ) -> Result<Plan, PlanError> {
        let segment = ms(t0);
        let (mut plan, reconstruct) = self.plan_observed_of(mask, only)?;
        plan.score = score;
        if !plan.burrs.is_empty() && (self.material_check.is_some() || self.rim_evidence.is_some()) {
            let t2 = Instant::now();
            let bg = background_sample(&plan.mask);
            if let Some(alpha) = self.material_check {
                let channels = if self.shadow_check { image.1 } else { 1 };
                keep_sole_material(&mut plan, grey, image.0, channels, alpha, &bg);
            }
            if let Some(evidence) = self.rim_evidence {
                keep_seen_rims(&mut plan, image.0, image.1, evidence, &bg);
            }
            for (i, b) in plan.burrs.iter_mut().enumerate() {
                b.id = i;
            }
            plan.timings.path += ms(t2);
        }
        plan.timings.segment = segment;
        plan.timings.reconstruct = reconstruct;
        plan.timings.total = ms(t0);
        Ok(plan)
    }

    /// Plans from an interleaved RGB image: with the learned segmenter (its class picks the
    /// template where the library has it), or classically from the grey image.
    pub fn plan_rgb(&self, rgb: &[u8], width: u32, height: u32) -> Result<Plan, PlanError> {
        let rgb = &*self.undistort(rgb, 3, (width, height))?;
        let grey = geom::threshold::rgb_to_grey(rgb);
        check_contrast(&grey)?;
        let model = match &self.segmentation {
            Segmentation::Learned(model) => model,
            Segmentation::Classic(s) => return self.plan_classic(s, &grey, (rgb, 3), (width, height)),
        };
        let t0 = Instant::now();
        let pred = model.predict(rgb, width, height)?;
        let mask = self.sole_mask(&pred.raw, rgb, 3)?;
        // The model's class picks the template when it is sure; otherwise every template
        // is tried, as without a model. KP1 and KP2 stay those of the placed template:
        // exact on the matched outline, and at the shipped training scale more precise
        // than the network's heatmaps (checkpoints/seg/eval-segm-ap.json has both errors).
        let sure = pred.class_probs.get(pred.class_index).is_some_and(|&p| p >= self.class_confidence);
        let only = if sure { self.library.templates.iter().position(|t| t.class == pred.class) } else { None };
        let score = pred.mask_score(rgb, 3, &mask);
        self.plan_segmented(mask, only, Some(score), &grey, (rgb, 3), t0)
    }

    /// The sole's mask from a segmenter's raw foreground: the one-sole clean-up
    /// ([`single_sole`]: an error for no sole, two soles or a sole cut by the border),
    /// then each of [`Planner::mask_stages`] in order on `image` (`channels` interleaved
    /// values a pixel), its result cleaned to the largest component with holes filled.
    pub fn sole_mask(&self, raw: &Mask, image: &[u8], channels: usize) -> Result<Mask, PlanError> {
        let limits = SoleLimits::of(&self.camera);
        let mut mask = single_sole(raw, limits)?;
        // The clamps' discs, found once on the mask the first trim sees, serve every trim.
        let mut discs = None;
        let cleaned = |mask: Mask, trimmed: Option<Mask>| trimmed.map_or(mask, |t| clean_in_window(&t));
        for stage in &self.mask_stages {
            mask = match stage {
                MaskStage::Watershed => {
                    let grown =
                        clean_in_window(&geom::watershed::refine(image, channels, &mask, edge_band_of(&self.camera)));
                    // The refinement may grow the outline onto the photo's edge: the sole is cut.
                    if crate::template::near_edge(&grown, limits) {
                        return Err(PlanError::CutByBorder);
                    }
                    grown
                }
                MaskStage::ShadowBand => {
                    let d = discs.get_or_insert_with(|| geom::shadow::clamp_discs(&mask));
                    let band = geom::shadow::remove_band_among(image, channels, &mask, d);
                    cleaned(mask, band.map(|(trimmed, _)| trimmed))
                }
                MaskStage::ColourBand => {
                    let d = discs.get_or_insert_with(|| geom::shadow::clamp_discs(&mask));
                    let plane = geom::colour_band::remove_plane_band(image, channels, &mask, d);
                    cleaned(mask, plane)
                }
            };
        }
        Ok(mask)
    }

    /// Reconstructs the occluded profile of an observed mask and plans from it: the
    /// template is matched to the reconstruction, burrs are sought in what was observed.
    pub fn plan_observed(&self, observed: Mask) -> Result<Plan, PlanError> {
        let observed = match &self.lens {
            Some(lens) => lens.undistort.mask(&observed),
            None => observed,
        };
        self.plan_observed_of(observed, None).map(|(plan, _)| plan)
    }

    /// [`Planner::plan_observed`] against template `only` when the class is known, with
    /// the reconstruction's time, ms.
    fn plan_observed_of(&self, observed: Mask, only: Option<usize>) -> Result<(Plan, f64), PlanError> {
        if matches!(self.reconstruct, Reconstruct::None) {
            // Nothing is invented: burrs are sought in the mask itself.
            return Ok((self.plan_match(observed, None, only)?, 0.0));
        }
        let t0 = Instant::now();
        let mask = self.reconstruct(observed.clone())?;
        let reconstruct = ms(t0);
        Ok((self.plan_match(mask, Some(&observed), only)?, reconstruct))
    }

    /// Restores the occluded profile as configured.
    pub fn reconstruct(&self, mask: Mask) -> Result<Mask, PlanError> {
        Ok(match &self.reconstruct {
            Reconstruct::None => mask,
            Reconstruct::Closing(r) => geom::morph::close_disc(&mask, *r),
            Reconstruct::Pix2pix(m) => {
                let closed = geom::morph::close_disc(&mask, closing_px_of(&self.camera));
                // The closing only adds: what it fills is the difference of the areas.
                let filled_px = closed.area().saturating_sub(mask.area());
                let filled_mm2 = filled_px as f64 * self.camera.mm_per_px().powi(2);
                if filled_mm2 < self.pix2pix_min_fill_mm2 {
                    closed
                } else {
                    m.reconstruct(&mask, hull_margin_px_of(&self.camera))?.or(&closed)
                }
            }
        })
    }

    /// Plans from the sole's mask (segmented by any means).
    pub fn plan_mask(&self, mask: Mask) -> Result<Plan, PlanError> {
        self.plan_mask_of(mask, None)
    }

    /// [`Planner::plan_mask`] against template `only` when the class is known.
    pub fn plan_mask_of(&self, mask: Mask, only: Option<usize>) -> Result<Plan, PlanError> {
        self.plan_match(mask, None, only)
    }

    /// The match on `mask`; burrs in what of it lies within [`OBSERVED_TOLERANCE_PX`] of
    /// `observed`, the mask before reconstruction (material a reconstruction invents over
    /// a clamp is no burr to cut, a gap of a pixel or two it closes is), or in all of
    /// `mask` without it.
    fn plan_match(&self, mask: Mask, observed: Option<&Mask>, only: Option<usize>) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        let mut matched = match_templates_of(&mask, &self.library, &self.matching, only)?;
        if only.is_some() && matched.score.iou() < self.matching.min_iou {
            // The model's class does not fit: every template gets its chance.
            matched = match_templates_of(&mask, &self.library, &self.matching, None)?;
        }
        if matched.score.iou() < self.matching.min_iou {
            return Err(PlanError::NoMatch {
                class: self.library.templates[matched.template].class.clone(),
                iou: matched.score.iou(),
                min: self.matching.min_iou,
            });
        }
        let t_match = ms(t0);
        let t1 = Instant::now();
        let tpl = self.library.get(matched.template, matched.mirrored);
        let place = |p: Point| {
            let pose = &matched.pose;
            let (s, c) = pose.angle.sin_cos();
            let (x, y) = (p.x - tpl.rect.center.x, p.y - tpl.rect.center.y);
            Point::new(pose.center.x + pose.scale * (c * x - s * y), pose.center.y + pose.scale * (s * x + c * y))
        };
        let (center_px, tip_px) = (place(tpl.centroid), place(tpl.tip));
        // About one outline vertex a pixel.
        let per = polygon::perimeter(&matched.outline).round().max(8.0) as usize;
        let outline = polygon::resample_closed(&matched.outline, per)?;
        let near_observed = observed.map(|o| mask.and(&geom::morph::dilate_square(o, OBSERVED_TOLERANCE_PX)));
        let (found, nominal) = find_burrs(near_observed.as_ref().unwrap_or(&mask), &outline, &self.burrs);
        let cam = &self.camera;
        let kp1 = cam.pixel_to_base(center_px)?.coords;
        let up = cam.up_base();
        let mut burrs = Vec::with_capacity(found.len());
        for (id, f) in found.into_iter().enumerate() {
            let path_px: Vec<Point> = f.under.iter().map(|&i| outline[i]).collect();
            let stride = (self.fit_spacing_px.max(1.0)).round() as usize;
            let mut fit: Vec<Point> = path_px.iter().step_by(stride).copied().collect();
            if let (Some(last), Some(end)) = (fit.last().copied(), path_px.last().copied())
                && last != end
            {
                fit.push(end);
            }
            let pts_mm = fit.iter().map(|&p| cam.pixel_to_base(p).map(|b| b.coords)).collect::<Result<Vec<_>, _>>()?;
            let samples = match Curve::interpolate(&pts_mm, 2) {
                Some(c) => c.sample(self.step_mm),
                None => pts_mm.iter().map(|p| (*p, Vector3::zeros())).collect(),
            };
            let order: Vec<usize> = match self.order {
                Order::Contour => (0..samples.len()).collect(),
                Order::Alg2 => {
                    let px: Vec<Point> =
                        f.pixels.iter().map(|&(x, y)| Point::new(f64::from(x), f64::from(y))).collect();
                    let pts: Vec<Vector3<f64>> = samples.iter().map(|s| s.0).collect();
                    path::alg2_permutation(&pts, &matched.burr_rect, &px)
                }
            };
            let span = tangent_span(self.step_mm);
            let waypoints = order
                .iter()
                .map(|&k| {
                    let (p, t) = samples[k];
                    let frame = path::frame(&p, &chord_tangent(&samples, k, span).unwrap_or(t), &kp1, &up);
                    let px = cam.base_to_pixel(geom::types::Point3::from(p)).unwrap_or(Point::origin());
                    Waypoint { px, p_mm: p, frame, rotation: frame * self.tool_rotation }
                })
                .collect();
            burrs.push(PlannedBurr { id, found: f, path_px, waypoints });
        }
        let path = ms(t1);
        Ok(Plan {
            mask,
            class: tpl.class.clone(),
            matched,
            center_px,
            tip_px,
            score: None,
            nominal,
            burrs,
            timings: Timings { segment: 0.0, reconstruct: 0.0, match_: t_match, path, total: ms(t0) },
        })
    }
}

/// The least spread of a photo's grey levels, 1st to 99th percentile, to segment it: a
/// black, white or covered photo spreads over a few, and a segmenter would find noise in
/// it; a dim photo of a sole on a plane spreads over tens (measurements: `docs/experiments.md`).
pub const MIN_CONTRAST_LEVELS: u8 = 8;

/// [`PlanError::Blank`] for a grey photo whose levels spread less than
/// [`MIN_CONTRAST_LEVELS`].
pub fn check_contrast(grey: &[u8]) -> Result<(), PlanError> {
    let mut hist = [0usize; 256];
    for &g in grey {
        hist[usize::from(g)] += 1;
    }
    let n = grey.len();
    let level_at = |share: usize| {
        let want = n * share / 100;
        let mut seen = 0;
        (0..=255u8).find(|&l| {
            seen += hist[usize::from(l)];
            seen > want
        })
    };
    match (level_at(1), level_at(99)) {
        (Some(lo), Some(hi)) if hi - lo < MIN_CONTRAST_LEVELS => Err(PlanError::Blank { lo, hi }),
        _ => Ok(()),
    }
}

fn r(v: f64, d: i32) -> f64 {
    let k = 10f64.powi(d);
    (v * k).round() / k
}

impl Plan {
    /// The plan as `plan.json` holds it (`load` is the caller's to fill).
    pub fn to_file(&self, image: &str, library: &Library) -> formats::plan::PlanFile {
        use formats::plan::{BurrPlan, PlanFile, Sole, TemplatePose, Timings as T, WaypointPlan};
        let tpl = library.get(self.matched.template, self.matched.mirrored);
        let p = &self.matched.pose;
        let (s, c) = p.angle.sin_cos();
        let (x, y) = (-tpl.rect.center.x, -tpl.rect.center.y);
        let origin = Point::new(p.center.x + p.scale * (c * x - s * y), p.center.y + p.scale * (s * x + c * y));
        PlanFile {
            version: 1,
            image: image.to_owned(),
            sole: Sole {
                class: self.class.clone(),
                score: r(self.score.unwrap_or_else(|| self.matched.score.iou()), 5),
                center_px: [r(self.center_px.x, 3), r(self.center_px.y, 3)],
                tip_px: [r(self.tip_px.x, 3), r(self.tip_px.y, 3)],
                mirrored: self.matched.mirrored,
            },
            poa: r(self.matched.score.poa(), 5),
            template: TemplatePose {
                scale: r(p.scale, 4),
                rotation_deg: r(p.angle.to_degrees().rem_euclid(360.0), 4),
                dx_px: r(origin.x, 3),
                dy_px: r(origin.y, 3),
            },
            burrs: self
                .burrs
                .iter()
                .map(|b| BurrPlan {
                    id: b.id,
                    area_px: b.found.pixels.len() as u64,
                    height_px: r(b.found.height_px, 3),
                    waypoints: b
                        .waypoints
                        .iter()
                        .map(|w| WaypointPlan {
                            px: [r(w.px.x, 3), r(w.px.y, 3)],
                            p_mm: [r(w.p_mm.x, 4), r(w.p_mm.y, 4), r(w.p_mm.z, 4)],
                            q_wxyz: path::quaternion_wxyz(&w.rotation).map(|q| r(q, 7)),
                        })
                        .collect(),
                })
                .collect(),
            timings_ms: T {
                load: 0.0,
                segment: r(self.timings.segment, 3),
                reconstruct: r(self.timings.reconstruct, 3),
                match_: r(self.timings.match_, 3),
                path: r(self.timings.path, 3),
                total: r(self.timings.total, 3),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_edge_band_is_millimetres_through_the_camera() {
        let cam = Camera::default();
        assert_eq!(edge_band_of(&cam), EDGE_BAND, "the reference camera keeps the pixels exactly");
        // A camera twice as close sees the same millimetres over twice the pixels.
        let near = Camera { z_c_mm: cam.z_c_mm / 2.0, ..cam.clone() };
        let b = edge_band_of(&near);
        assert!(
            (b.inside_px - 2.0 * EDGE_BAND.inside_px).abs() < 1e-9
                && (b.outside_px - 2.0 * EDGE_BAND.outside_px).abs() < 1e-9
        );
    }

    #[test]
    fn a_shadow_is_told_from_the_sole_by_its_colour_not_its_grey() {
        // A grey-purple sole on sand under the brighter light: its shadow, the sand
        // darkened, has the sole's grey.
        let (sole, bg) = ([182.0, 172.0, 167.0], [229.0, 216.0, 194.0]);
        let shade = |k: f64| bg.map(|v| k * v);
        assert!(shadow_like(shade(0.82), sole, bg));
        assert!(shadow_like([187.0, 178.0, 160.0], sole, bg));
        // The sole's material, and pixels shared by sole and sand, are not.
        assert!(!shadow_like(sole, sole, bg));
        let mix = |f: f64| std::array::from_fn(|c| (1.0 - f) * sole[c] + f * bg[c]);
        assert!(!shadow_like(mix(0.4), sole, bg));
        assert!(!shadow_like([190.0, 179.0, 172.0], sole, bg));
        // A sole that is itself a shade of the background: colour cannot tell.
        let grey_sole = shade(0.5);
        assert!(!shadow_like(shade(0.8), grey_sole, bg));
    }

    #[test]
    fn a_bulge_with_no_edge_has_a_rim_as_weak_as_the_background_and_a_burr_a_strong_one() {
        // A plane of 200 with fixed noise, a sole of 100 (x < 40), and two
        // 6 x 10 px bulges of the mask past its edge: one of flash (150), one of plane
        // (what a meandering outline takes from a shadow as faint as the noise). Measured:
        // the burr's rim 11 times the plane's median gradient, the bulge's 1.6 (the
        // largest of a pixel and its outside neighbours is above the median of one).
        let (w, h) = (80usize, 60usize);
        let mut state = 12345u32;
        let mut image = vec![0u8; w * h];
        let mut mask = Mask::new(w as u32, h as u32);
        for y in 0..h {
            for x in 0..w {
                // Near-Gaussian noise: the sum of four uniform draws, sd about 3.5 levels.
                let mut noise = -30i32;
                for _ in 0..4 {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    noise += i32::try_from(state >> 28).unwrap_or(0);
                }
                let flash = (10..20).contains(&y) && (40..46).contains(&x);
                let base = if x < 40 {
                    100
                } else if flash {
                    150
                } else {
                    200
                };
                image[y * w + x] = (base + noise / 2).clamp(0, 255) as u8;
                let bulge = ((10..20).contains(&y) || (35..45).contains(&y)) && (40..46).contains(&x);
                if x < 40 || bulge {
                    mask.set(x as u32, y as u32, true);
                }
            }
        }
        let bg = background_sample(&mask);
        let noise = background_gradient(&bg, (w, h), &image, 1).unwrap();
        let region =
            |y0: u32| -> Vec<(u32, u32)> { (y0..y0 + 10).flat_map(|y| (40..46).map(move |x| (x, y))).collect() };
        let burr = median_f64(rim_strengths(&mask, &region(10), &image, 1)).unwrap();
        let bulge = median_f64(rim_strengths(&mask, &region(35), &image, 1)).unwrap();
        assert!(burr > 4.0 * RIM_EVIDENCE * noise, "burr rim {burr}, noise {noise}");
        assert!(bulge < RIM_EVIDENCE * noise, "bulge rim {bulge}, noise {noise}");
        // Another size of image: no evidence either way.
        assert!(background_gradient(&bg, (w, h), &image[1..], 1).is_none());
        assert!(rim_strengths(&mask, &region(10), &image, 3).is_empty());
    }

    #[test]
    fn a_chord_tangent_ignores_a_wobble_the_derivative_follows() {
        // Samples 1 mm apart along x, wobbling 0.1 mm across; the local derivative
        // swings by about 11 degrees, the chord over 6 mm either side by at most
        // atan(0.2 / 7) = 1.6 (next to an end, where the chord is shortest).
        let samples: Vec<(Vector3<f64>, Vector3<f64>)> = (0..40)
            .map(|i| {
                let y = if i % 2 == 0 { 0.1 } else { -0.1 };
                (Vector3::new(f64::from(i), y, 0.0), Vector3::new(1.0, if i % 2 == 0 { -0.2 } else { 0.2 }, 0.0))
            })
            .collect();
        let span = tangent_span(1.0);
        assert_eq!(span, 6);
        let angle = |v: Vector3<f64>| v.y.atan2(v.x).to_degrees().abs();
        for k in [0, 1, 10, 20, 39] {
            let t = chord_tangent(&samples, k, span).unwrap();
            assert!(angle(t) < 1.7, "{k}: {}", angle(t));
            assert!(angle(samples[k].1) > 10.0);
        }
        // A single sample, or a zero span: no chord, the caller keeps the derivative.
        assert!(chord_tangent(&samples[..1], 0, span).is_none());
        assert!(chord_tangent(&samples, 5, 0).is_none());
    }

    #[test]
    fn a_blank_photo_is_refused_and_a_sole_on_a_plane_is_not() {
        assert_eq!(check_contrast(&[0u8; 1000]), Err(PlanError::Blank { lo: 0, hi: 0 }));
        // Sensor noise of a few levels on white is still blank.
        let noisy: Vec<u8> = (0..1000).map(|i| 250 + (i % 5) as u8).collect();
        assert!(matches!(check_contrast(&noisy), Err(PlanError::Blank { .. })));
        // A tenth of the photo a dark sole: plenty of contrast.
        let sole: Vec<u8> = (0..1000).map(|i| if i % 10 == 0 { 40 } else { 200 }).collect();
        assert_eq!(check_contrast(&sole), Ok(()));
    }

    #[test]
    fn a_sole_near_the_photos_edge_is_cut() {
        let mut m = Mask::new(100, 80);
        m.fill_disc(Point::new(50.0, 40.0), 20.0);
        let limits = SoleLimits::default();
        assert_eq!(limits, SoleLimits { min_area_px: 1500, edge_margin_px: 3 });
        assert!(!crate::template::near_edge(&m, limits));
        // Two rows short of the top edge, as the network's mask of a sole the edge crosses.
        for x in 30..70 {
            m.set(x, 2, true);
        }
        assert!(crate::template::near_edge(&m, limits));
        let mut r = Mask::new(100, 80);
        r.fill_disc(Point::new(80.0, 40.0), 17.0);
        assert!(crate::template::near_edge(&r, limits), "within 3 px of the right edge");
        assert!(!crate::template::near_edge(&Mask::new(10, 10), limits));
        // The same millimetres on a camera twice as close: 6 px.
        let near = Camera { z_c_mm: 200.0, ..Camera::default() };
        assert_eq!(SoleLimits::of(&near), SoleLimits { min_area_px: 6000, edge_margin_px: 6 });
        let mut q = Mask::new(100, 80);
        q.fill_disc(Point::new(50.0, 40.0), 20.0);
        for x in 30..70 {
            q.set(x, 5, true);
        }
        assert!(!crate::template::near_edge(&q, limits));
        assert!(crate::template::near_edge(&q, SoleLimits::of(&near)));
        // A camera twice as far: 1 mm is under a pixel, and the margin stays 3 px.
        let far = Camera { z_c_mm: 800.0, ..Camera::default() };
        assert_eq!(SoleLimits::of(&far), SoleLimits { min_area_px: 375, edge_margin_px: 3 });
    }

    #[test]
    fn the_windowed_clean_up_is_the_whole_image_one() {
        let mut m = Mask::new(60, 40);
        m.fill_disc(Point::new(20.0, 20.0), 12.0);
        m.clear_disc(Point::new(20.0, 20.0), 3.0); // a hole
        m.fill_disc(Point::new(50.0, 10.0), 3.0); // a speck
        let whole = geom::morph::fill_holes(&geom::morph::largest_component(&m));
        assert_eq!(clean_in_window(&m), whole);
        assert_eq!(whole.area(), {
            let mut d = Mask::new(60, 40);
            d.fill_disc(Point::new(20.0, 20.0), 12.0);
            d.area()
        });
        // Touching the image border.
        let mut b = Mask::new(30, 30);
        b.fill_disc(Point::new(0.0, 15.0), 10.0);
        assert_eq!(clean_in_window(&b), geom::morph::fill_holes(&geom::morph::largest_component(&b)));
        assert_eq!(clean_in_window(&Mask::new(5, 5)), Mask::new(5, 5));
    }
}
