//! Burr identification by P.O.A. maximisation (Alg. 1, eq. (2)-(4)).
//!
//! The template's outline is placed on the sole's mask A_burr as
//! `p -> c + s R(theta) (p - c_nom)`, rotating and scaling about the centre `c_nom` of its
//! minimum-area rectangle. Line 1 aligns the rectangles (eq. 3); the search then walks
//! rotation and translation to maximise P.O.A. at a fixed scale, with steps from a
//! lookup table on the current P.O.A. (eq. 4), and lowers the scale from the largest
//! downwards (steps again from the table) until P.O.A. > 1 - eps (lines 6-7). Both
//! readings of the rectangle's direction (heel and toe swapped) and both feet (the
//! mirrored template) are tried, for every template: the best by IoU after a short
//! search wins, so the 180-degree ambiguity is resolved by the data, not guessed.

use crate::PlanError;
use crate::poa::{Overlap, Score};
use crate::template::Template;
use geom::{Mask, Point, RotatedRect, Vector, contour, rect};

/// A placement of the template.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Pixels per template unit (the template's bounding box has longest side 1).
    pub scale: f64,
    /// Rotation, radians, clockwise on screen.
    pub angle: f64,
    /// Where the template's rectangle centre lands, pixels.
    pub center: Point,
}

/// Settings of the search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchConfig {
    /// Stop when P.O.A. > 1 - eps. Pixelation keeps P.O.A. near 0.996 at the true pose,
    /// so eps below 0.005 never stops at the right scale.
    pub eps: f64,
    /// Hypotheses of other templates kept for the full search when they screen within
    /// 0.01 IoU of the best (all four readings of the best template always are).
    pub finalists: usize,
    /// The least IoU of the fitted template with the mask that is planned from: the right
    /// class fits well above it, the best of the wrong classes well below (measurements: `docs/experiments.md`).
    pub min_iou: f64,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self { eps: 0.006, finalists: 2, min_iou: 0.9 }
    }
}

/// The result of the match.
#[derive(Debug, Clone)]
pub struct Match {
    /// Index of the template that matched.
    pub template: usize,
    /// Whether its mirror image matched (the other foot).
    pub mirrored: bool,
    /// The pose found.
    pub pose: Pose,
    /// Its P.O.A. and overlap.
    pub score: Score,
    /// The placed outline C_nom, pixels, clockwise on screen.
    pub outline: Vec<Point>,
    /// Overlap evaluations spent.
    pub evaluations: usize,
    /// BB_burr, the minimum-area rectangle of the sole's contour (Alg. 1, line 1), which
    /// Alg. 2 uses again.
    pub burr_rect: RotatedRect,
}

/// Step sizes for a P.O.A. (eq. 4): relative scale, rotation (radians), translation
/// (pixels). Coarse while the overlap is poor, pixel-level once it is high.
pub fn lut(poa: f64) -> (f64, f64, f64) {
    // The scale steps follow P.O.A. ~ (s_fit / s)^2 for an oversized template: about
    // half the deficit, so the descent neither crawls nor jumps far past the fit.
    if poa < 0.90 {
        (0.05, 3f64.to_radians(), 6.0)
    } else if poa < 0.96 {
        (0.02, 1f64.to_radians(), 2.0)
    } else if poa < 0.985 {
        (0.008, 0.4f64.to_radians(), 1.0)
    } else if poa < 0.99 {
        (0.003, 0.2f64.to_radians(), 0.5)
    } else {
        (0.0015, 0.15f64.to_radians(), 0.5)
    }
}

/// Smallest translation step before a local search gives up while the scale is still
/// coming down, and in the final refinement, pixels.
const COARSE_STEP_PX: f64 = 0.5;
/// How far the IoU may fall below its best on the way down before the descent returns
/// to that best (a dent in the mask, such as a clamp's bite) (measurements: `docs/experiments.md`).
const DENT_IOU_DROP: f64 = 0.02;
/// How far below the other reading of its template and foot a reading may start and
/// still descend.
const FLIP_MARGIN: f64 = 0.06;
const FINE_STEP_PX: f64 = 0.12;

struct Searcher<'a> {
    overlap: &'a Overlap,
    outline: &'a [Point],
    pivot: Point,
    placed: Vec<Point>,
    evaluations: usize,
}

impl<'a> Searcher<'a> {
    fn new(overlap: &'a Overlap, outline: &'a [Point], pivot: Point) -> Self {
        Self { overlap, outline, pivot, placed: Vec::new(), evaluations: 0 }
    }

    fn place(&mut self, p: &Pose) {
        let (s, c) = p.angle.sin_cos();
        let (a, b) = (p.scale * c, p.scale * s);
        self.placed.clear();
        self.placed.extend(self.outline.iter().map(|q| {
            let (x, y) = (q.x - self.pivot.x, q.y - self.pivot.y);
            Point::new(p.center.x + a * x - b * y, p.center.y + b * x + a * y)
        }));
    }

    fn score(&mut self, p: &Pose) -> Score {
        self.place(p);
        self.evaluations += 1;
        self.overlap.score(&self.placed)
    }

    /// Walks rotation and translation at the pose's scale to a local P.O.A. maximum.
    fn local(&mut self, start: Pose, budget: usize, min_step: f64) -> (Pose, Score) {
        let mut pose = start;
        let mut best = self.score(&pose);
        let (_, mut da, mut dt) = lut(best.poa());
        let mut spent = 1;
        // The move just taken, whose reverse leads back to a worse pose while the steps
        // stay the same: not evaluated again.
        let mut back = None;
        while spent < budget {
            let moves =
                [(da, 0.0, 0.0), (-da, 0.0, 0.0), (0.0, dt, 0.0), (0.0, -dt, 0.0), (0.0, 0.0, dt), (0.0, 0.0, -dt)];
            let mut improved = None;
            for (i, (a, x, y)) in moves.into_iter().enumerate() {
                if back == Some(i) {
                    continue;
                }
                let cand = Pose { angle: pose.angle + a, center: pose.center + Vector::new(x, y), ..pose };
                let s = self.score(&cand);
                spent += 1;
                if s.poa() > improved.map_or(best.poa(), |(_, _, b): (usize, Pose, Score)| b.poa()) + 1e-12 {
                    improved = Some((i, cand, s));
                }
            }
            match improved {
                Some((i, p, s)) => {
                    pose = p;
                    best = s;
                    let (_, a, t) = lut(best.poa());
                    back = (a >= da && t >= dt).then_some(i ^ 1);
                    da = da.min(a);
                    dt = dt.min(t);
                }
                None => {
                    back = None;
                    da /= 2.0;
                    dt /= 2.0;
                    if dt < min_step {
                        break;
                    }
                }
            }
        }
        (pose, best)
    }

    /// Lines 6-7: lower the scale from `start` until P.O.A. > 1 - eps on the coarse
    /// outline, then on the `fine` one, and refine the pose at that scale.
    /// Gives up (returning what it has) once, near the scale `best.1` where the best so
    /// far stopped, the IoU is 0.05 below `best.0`, or 0.02 below it past that scale:
    /// a wrong hypothesis only shrinks towards the floor.
    fn descend(&mut self, start: Pose, eps: f64, best: (f64, f64), fine: &'a [Point]) -> (Pose, Score) {
        let floor = start.scale * 0.7;
        let (mut pose, mut s) = self.local(start, 200, COARSE_STEP_PX);
        // The IoU-best pose on the way down: a dent the mask keeps (a clamp's bite that
        // reconstruction left) holds P.O.A. under the threshold until the template has
        // shrunk inside the dent everywhere; once the IoU has fallen this far below its
        // best, the descent goes back there instead.
        let (mut peak, mut dent) = ((pose, s), false);
        while s.poa() <= 1.0 - eps && pose.scale > floor {
            // Compare only near the best one's scale: an oversized start always scores low.
            if (s.iou() < best.0 - 0.05 && pose.scale < best.1 * 1.01)
                || (s.iou() < best.0 - 0.02 && pose.scale < best.1 * 0.97)
            {
                return (pose, s);
            }
            if s.iou() > peak.1.iou() {
                peak = (pose, s);
            } else if s.iou() < peak.1.iou() - DENT_IOU_DROP {
                (pose, dent) = (peak.0, true);
                break;
            }
            let (ds, _, _) = lut(s.poa());
            let next = Pose { scale: pose.scale * (1.0 - ds), ..pose };
            // Between scale steps a short walk suffices: the pose moves little.
            (pose, s) = self.local(next, 24, COARSE_STEP_PX);
        }
        // The coarse outline's chords cut inside the fine one, so its P.O.A. passes the
        // threshold a little early: on the fine outline the scale may come down a step
        // or two more, then the pixel-level refinement.
        self.outline = fine;
        (pose, s) = self.local(pose, 24, COARSE_STEP_PX);
        while !dent && s.poa() <= 1.0 - eps && pose.scale > floor {
            let (ds, _, _) = lut(s.poa());
            (pose, s) = self.local(Pose { scale: pose.scale * (1.0 - ds), ..pose }, 24, COARSE_STEP_PX);
        }
        self.local(pose, 200, FINE_STEP_PX)
    }
}

/// A reading of a template for one search: index, mirrored, the template, its
/// screening (half resolution), coarse (search) and fine (final refinement) outlines.
type Variant<'a> = (usize, bool, &'a Template, Vec<Point>, Vec<Point>, Vec<Point>);

/// The templates with their mirror images, prepared once.
#[derive(Debug, Clone)]
pub struct Library {
    /// The templates, as photographed.
    pub templates: Vec<Template>,
    /// Their mirror images (the other foot), index for index.
    pub mirrored: Vec<Template>,
}

impl Library {
    /// Prepares the templates.
    pub fn new(templates: Vec<Template>) -> Self {
        let mirrored = templates.iter().map(Template::mirrored).collect();
        Self { templates, mirrored }
    }

    /// Template `i`, mirrored or not.
    pub fn get(&self, i: usize, mirrored: bool) -> &Template {
        if mirrored { &self.mirrored[i] } else { &self.templates[i] }
    }
}

/// Matches the templates (and their mirror images) to the sole's mask, which must be
/// one cleaned component (`segment::clean_up`), and returns the best placement by IoU.
pub fn match_templates(mask: &Mask, library: &Library, cfg: &MatchConfig) -> Result<Match, PlanError> {
    match_templates_of(mask, library, cfg, None)
}

/// [`match_templates`] restricted to template `only` (and its mirror image) when a
/// model has said the class.
pub fn match_templates_of(
    mask: &Mask,
    library: &Library,
    cfg: &MatchConfig,
    only: Option<usize>,
) -> Result<Match, PlanError> {
    if library.templates.is_empty() || only.is_some_and(|i| i >= library.templates.len()) {
        return Err(PlanError::NoTemplates);
    }
    // The mask is one cleaned component (segment::clean_up), so its first pixel's
    // contour is its outer contour.
    let c_burr = contour::outer_contour_first(mask)?;
    let bb_burr = rect::min_area_rect(&c_burr)?; // Alg. 1, line 1: BB_burr
    let overlap = Overlap::new(mask);
    // Screening runs at half resolution: a quarter of the pixels, half the rows.
    let half = Overlap::new(&downsample(mask));
    // The search runs on an outline with a vertex about every 6 pixels at the sole's
    // scale, its final pixel-level refinement on one every 3 pixels (a chord error of a
    // few hundredths of a pixel on a smooth sole).
    let decimate = |t: &Template, px: f64| {
        let per_px = bb_burr.length / t.rect.length * geom::polygon::perimeter(&t.outline);
        let n = (per_px / px).round().max(16.0) as usize;
        geom::polygon::resample_closed(&t.outline, n).unwrap_or(t.outline.clone())
    };
    // Per variant: the template and its outline with a vertex every 12 full-resolution
    // px for screening at half resolution, every 6 px for the search and every 3 px for
    // the final refinement.
    let variants: Vec<Variant> = (0..library.templates.len())
        .filter(|i| only.is_none_or(|o| o == *i))
        .flat_map(|i| [(i, false), (i, true)])
        .map(|(i, m)| {
            let t = library.get(i, m);
            (i, m, t, decimate(t, 12.0), decimate(t, 6.0), decimate(t, 3.0))
        })
        .collect();
    let mut evaluations = 0;
    // Screening: eq. (3) for both readings of each rectangle, a short search on the
    // coarse outline, ranked by IoU; the three best search on a while longer.
    let mut ranked: Vec<(f64, usize, Pose)> = Vec::new();
    for (v, (_, _, t, screen, _, _)) in variants.iter().enumerate() {
        for flip in [0.0, std::f64::consts::PI] {
            let scale = bb_burr.length / t.rect.length;
            let pose =
                Pose { scale: scale * 0.985, angle: bb_burr.angle - t.rect.angle + flip, center: bb_burr.center };
            let mut s = Searcher::new(&half, screen, t.rect.center);
            let (p, score) = s.local(to_half(pose), 13, COARSE_STEP_PX);
            evaluations += s.evaluations;
            ranked.push((score.iou(), v, p));
        }
    }
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    for r in ranked.iter_mut().take(3) {
        let (_, _, t, screen, _, _) = &variants[r.1];
        let mut s = Searcher::new(&half, screen, t.rect.center);
        let (p, score) = s.local(r.2, 30, COARSE_STEP_PX);
        evaluations += s.evaluations;
        *r = (score.iou(), r.1, p);
    }
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut best: Option<Match> = None;
    // Finalists: every reading of the best template (both feet, both directions of
    // the rectangle: the confusions a short search can leave, since left and right
    // differ only in the arch and heel and toe only in width), and any other
    // hypothesis within 0.01 IoU of the best, up to `finalists` more.
    let mut finalists: Vec<(usize, Pose)> = Vec::new();
    if let Some(&(top, v0, _)) = ranked.first() {
        let best_template = variants[v0].0;
        finalists.extend(ranked.iter().filter(|r| variants[r.1].0 == best_template).map(|r| (r.1, r.2)));
        let others = ranked.iter().filter(|r| variants[r.1].0 != best_template && r.0 >= top - 0.01);
        finalists.extend(others.take(cfg.finalists).map(|r| (r.1, r.2)));
    }
    // Order the finalists by a short full-resolution search, so the likely winner
    // descends first and sets the bar that aborts the others.
    let mut starts: Vec<(f64, usize, Pose)> = finalists
        .into_iter()
        .map(|(v, pose)| {
            let (_, _, t, _, coarse, _) = &variants[v];
            let pose = from_half(pose);
            let start = Pose { scale: pose.scale / 0.985 * 1.03, ..pose };
            let mut s = Searcher::new(&overlap, coarse, t.rect.center);
            let (p, score) = s.local(start, 25, COARSE_STEP_PX);
            evaluations += s.evaluations;
            (score.iou(), v, p)
        })
        .collect();
    starts.sort_by(|a, b| b.0.total_cmp(&a.0));
    // A reading that starts far below the other reading of the same template and foot
    // (heel and toe swapped) does not descend: the rectangle's wrong reading starts well
    // below the right one and never overtakes it, while the other foot may start a little
    // below the right one and overtake it, so feet are not compared here (measurements:
    // docs/experiments.md).
    let flipped_far_below = |s: &(f64, usize, Pose)| starts.iter().any(|o| o.1 == s.1 && o.0 > s.0 + FLIP_MARGIN);
    let starts: Vec<(f64, usize, Pose)> = starts.iter().filter(|s| !flipped_far_below(s)).copied().collect();
    let mut best_fit = 0.0;
    for (_, v, start) in starts {
        let (template, mirrored, t, _, coarse, fine) = &variants[v];
        let mut s = Searcher::new(&overlap, coarse, t.rect.center);
        // Sole lengths in pixels are comparable across templates (all are normalised to
        // a unit bounding box).
        let abort = best.as_ref().map_or((0.0, 0.0), |b| (b.score.iou(), b.pose.scale));
        let (p, score) = s.descend(start, cfg.eps, abort, fine);
        evaluations += s.evaluations;
        // The placed outline at full resolution.
        let mut f = Searcher::new(&overlap, &t.outline, t.rect.center);
        f.place(&p);
        let fit = hug(mask, &f.placed);
        // IoU decides; within 0.01 IoU (left and right soles, a large burr tipping the
        // balance) the outline that hugs the mask's edge over more of its length wins.
        let better = best.as_ref().is_none_or(|b| {
            if (score.iou() - b.score.iou()).abs() < 0.01 { fit > best_fit } else { score.iou() > b.score.iou() }
        });
        if better {
            best_fit = fit;
            best = Some(Match {
                template: *template,
                mirrored: *mirrored,
                pose: p,
                score,
                outline: f.placed,
                evaluations: 0,
                burr_rect: bb_burr,
            });
        }
    }
    let mut m = best.ok_or(PlanError::NoTemplates)?;
    m.evaluations = evaluations;
    Ok(m)
}

/// Half-resolution pixel `(x, y)` covers full-resolution pixels `2x, 2x + 1` (and the
/// same rows): centre `2x + 0.5`.
fn to_half(p: Pose) -> Pose {
    Pose {
        scale: p.scale / 2.0,
        angle: p.angle,
        center: Point::new((p.center.x - 0.5) / 2.0, (p.center.y - 0.5) / 2.0),
    }
}

fn from_half(p: Pose) -> Pose {
    Pose { scale: p.scale * 2.0, angle: p.angle, center: Point::new(p.center.x * 2.0 + 0.5, p.center.y * 2.0 + 0.5) }
}

/// 2x2 blocks to one pixel, on when at least two of the four are.
fn downsample(m: &Mask) -> Mask {
    let (w, h) = (m.width().div_ceil(2), m.height().div_ceil(2));
    let mut out = Mask::new(w, h);
    let Some([x0, y0, x1, y1]) = m.bounds() else { return out };
    for y in y0 / 2..=y1 / 2 {
        for x in x0 / 2..=x1 / 2 {
            let (fx, fy) = (i64::from(2 * x), i64::from(2 * y));
            let n = u8::from(m.get(fx, fy))
                + u8::from(m.get(fx + 1, fy))
                + u8::from(m.get(fx, fy + 1))
                + u8::from(m.get(fx + 1, fy + 1));
            if n >= 2 {
                out.set(x, y, true);
            }
        }
    }
    out
}

/// Share of the placed outline's vertices where the mask's edge lies within a pixel:
/// inside a pixel in is sole, a pixel out is not.
fn hug(mask: &Mask, outline: &[Point]) -> f64 {
    let normals = geom::polygon::vertex_normals(outline);
    let on = |q: Point| mask.get(q.x.round() as i64, q.y.round() as i64);
    let n = outline.iter().zip(&normals).filter(|(v, nv)| on(*v - *nv * 1.0) && !on(*v + *nv * 1.0)).count();
    n as f64 / outline.len().max(1) as f64
}
