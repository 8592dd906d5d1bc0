//! Sole templates (eq. 1): the deburred sole of each class, photographed once on a
//! white background, thresholded, its contour normalised so that the bounding box's
//! longest side is 1 and its centre is the origin.

use crate::PlanError;
use crate::segment::Segmenter;
use geom::{Mask, Point, RotatedRect, contour, polygon, rect};

/// One sole type.
#[derive(Debug, Clone)]
pub struct Template {
    /// Class name.
    pub class: String,
    /// Normalised outline, clockwise on screen, about a vertex per 1/1000 of the length.
    pub outline: Vec<Point>,
    /// Its minimum-area rectangle (BB_nom).
    pub rect: RotatedRect,
    /// KP1: the outline's area centroid.
    pub centroid: Point,
    /// KP2: where the long axis leaves the outline at the toe (templates are
    /// photographed toe to the right, +x).
    pub tip: Point,
}

/// The smallest sole a photo may show, mm² on the working plane (1500 px on the default
/// camera; the smallest template sole covers about 20 times as much).
pub const MIN_SOLE_MM2: f64 = 634.5;

/// The free space a sole's mask keeps from every edge of the photo, mm on the working
/// plane (3 px on the default camera), and at least [`EDGE_MARGIN_MIN_PX`]. Nearer, the
/// sole is taken as cut by the edge: a threshold's mask reaches a crossed edge, a
/// segmentation network trained with shifted photos (`augment.shift`) stops a pixel or
/// two short of it, and the closing of the clean-up erodes a crossed edge by a pixel.
pub const EDGE_MARGIN_MM: f64 = 2.0;

/// The least edge margin, pixels: what the closing and the network lose at a crossed
/// edge is pixels, whatever the scale.
pub const EDGE_MARGIN_MIN_PX: u32 = 3;

/// [`MIN_SOLE_MM2`] and [`EDGE_MARGIN_MM`] in pixels of one camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SoleLimits {
    /// The smallest sole, pixels.
    pub min_area_px: u64,
    /// The free space kept from every edge, pixels (at least [`EDGE_MARGIN_MIN_PX`]).
    pub edge_margin_px: u32,
}

impl SoleLimits {
    /// The limits on `camera`'s working plane.
    pub fn of(camera: &geom::Camera) -> Self {
        let s = camera.fx / camera.z_c_mm;
        Self {
            min_area_px: (MIN_SOLE_MM2 * s * s).round() as u64,
            edge_margin_px: ((EDGE_MARGIN_MM * s).round() as u32).max(EDGE_MARGIN_MIN_PX),
        }
    }
}

impl Default for SoleLimits {
    /// The default camera's: 1500 px and 3 px.
    fn default() -> Self {
        Self::of(&geom::Camera::default())
    }
}

/// Checks a segmented photo: exactly one sole, inside the frame. Returns the cleaned
/// mask of that sole.
pub fn single_sole(raw: &Mask, limits: SoleLimits) -> Result<Mask, PlanError> {
    // The clean-up of segment::clean_up, done once: closing, components, the largest
    // kept, holes filled.
    let closed = geom::morph::close_square(raw, 1);
    let (labels, comps) = contour::components(&closed);
    let (best, largest) =
        comps.iter().enumerate().max_by_key(|(_, c)| c.0).map_or((0, 0), |(i, c)| (i as u32 + 1, c.0));
    if largest < limits.min_area_px {
        return Err(PlanError::NoSole(largest));
    }
    // A second region of more than a quarter of the largest is another sole.
    let big = comps.iter().filter(|c| c.0 * 4 > largest).count();
    if big > 1 {
        return Err(PlanError::SeveralSoles(big));
    }
    let data = labels.iter().map(|&l| u8::from(l == best)).collect();
    let sole = geom::morph::fill_holes(&Mask::from_raw(raw.width(), raw.height(), data)?);
    if near_edge(&sole, limits) {
        return Err(PlanError::CutByBorder);
    }
    Ok(sole)
}

/// Whether `mask` has a pixel within the limits' edge margin of the image's edge (an
/// empty mask has none).
pub fn near_edge(mask: &Mask, limits: SoleLimits) -> bool {
    let Some([x0, y0, x1, y1]) = mask.bounds() else { return false };
    let m = limits.edge_margin_px;
    x0 < m || y0 < m || x1 + m >= mask.width() || y1 + m >= mask.height()
}

/// The outline of a mask as a smooth polygon on the pixel boundary: the traced centres
/// pushed out by half a pixel (where the true edge lies) and smoothed over 5 vertices,
/// resampled at about one pixel.
pub fn mask_outline(mask: &Mask) -> Result<Vec<Point>, PlanError> {
    let c = contour::outer_contour(mask)?;
    if c.len() < 8 {
        return Err(PlanError::NoSole(mask.area()));
    }
    let n = c.len();
    let smooth: Vec<Point> = (0..n)
        .map(|i| {
            let s = (0..5).map(|k| c[(i + n + k - 2) % n].coords).sum::<geom::Vector>() / 5.0;
            Point::from(s)
        })
        .collect();
    let normals = polygon::vertex_normals(&smooth);
    let pushed: Vec<Point> = smooth.iter().zip(&normals).map(|(p, nv)| p + nv * 0.5).collect();
    let per = polygon::perimeter(&pushed).round().max(8.0) as usize;
    Ok(polygon::resample_closed(&pushed, per)?)
}

impl Template {
    /// A template from a grey photo of a deburred sole on white (global Otsu threshold).
    pub fn from_grey(class: &str, grey: &[u8], width: u32, height: u32) -> Result<Self, PlanError> {
        let bad = |msg: String| PlanError::BadTemplate { class: class.into(), msg };
        let raw = Segmenter::Otsu.raw(grey, width, height);
        let sole = single_sole(&raw, SoleLimits::default()).map_err(|e| bad(e.to_string()))?;
        let outline = mask_outline(&sole).map_err(|e| bad(e.to_string()))?;
        Self::from_outline(class, &outline)
    }

    /// A template from an outline in any units: normalised per eq. (1).
    pub fn from_outline(class: &str, outline: &[Point]) -> Result<Self, PlanError> {
        let b = polygon::bounds(outline).ok_or(PlanError::NoTemplates)?;
        let (cx, cy) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
        let k = 1.0 / (b[2] - b[0]).max(b[3] - b[1]).max(1e-12);
        let mut pts: Vec<Point> = outline.iter().map(|p| Point::new((p.x - cx) * k, (p.y - cy) * k)).collect();
        if !polygon::is_clockwise(&pts) {
            pts.reverse();
        }
        let rect = rect::min_area_rect(&pts)?;
        let centroid = polygon::centroid(&pts)?;
        let axis = if rect.axis().x >= 0.0 { rect.axis() } else { -rect.axis() };
        let tip = ray_exit(&pts, centroid, axis);
        Ok(Self { class: class.into(), outline: pts, rect, centroid, tip })
    }

    /// The mirror image (`y -> -y`, the other foot), still clockwise.
    pub fn mirrored(&self) -> Self {
        let mut pts: Vec<Point> = self.outline.iter().map(|p| Point::new(p.x, -p.y)).collect();
        pts.reverse();
        let rect = rect::min_area_rect(&pts).unwrap_or(self.rect);
        let flip = |p: Point| Point::new(p.x, -p.y);
        Self { class: self.class.clone(), outline: pts, rect, centroid: flip(self.centroid), tip: flip(self.tip) }
    }
}

/// The farthest point where the ray from `from` along `dir` crosses the closed outline.
pub fn ray_exit(outline: &[Point], from: Point, dir: geom::Vector) -> Point {
    let n = outline.len();
    let mut best = (0.0, from);
    for i in 0..n {
        let (a, b) = (outline[i], outline[(i + 1) % n]);
        let e = b - a;
        let denom = dir.perp(&e);
        if denom.abs() < 1e-15 {
            continue;
        }
        let w = a - from;
        let t = w.perp(&e) / denom; // along the ray
        let s = w.perp(&dir) / denom; // along the edge
        if t > best.0 && (0.0..=1.0).contains(&s) {
            best = (t, from + dir * t);
        }
    }
    best.1
}

/// The grey image of a decoded PNG (BT.601 luma for RGB).
pub fn grey_of(img: &formats::image::Image8) -> Vec<u8> {
    match img.channels {
        formats::image::Channels::Grey => img.data.clone(),
        formats::image::Channels::Rgb => geom::threshold::rgb_to_grey(&img.data),
    }
}

/// A template from a PNG photo; errors name the file.
pub fn from_png(class: &str, path: &std::path::Path) -> Result<Template, PlanError> {
    let img = formats::image::read_png(path).map_err(|e| PlanError::File(e.to_string()))?;
    Template::from_grey(class, &grey_of(&img), img.width, img.height)
        .map_err(|e| PlanError::File(format!("{}: {e}", path.display())))
}

/// Every `<class>.png` in `dir`, sorted by class name.
pub fn load_dir(dir: &std::path::Path) -> Result<Vec<Template>, PlanError> {
    let listing = std::fs::read_dir(dir).map_err(|e| PlanError::File(format!("{}: {e}", dir.display())))?;
    let mut paths: Vec<std::path::PathBuf> = listing
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(PlanError::File(format!("{}: no <class>.png templates", dir.display())));
    }
    // Each template is a photo to decode and segment: one a core.
    use rayon::prelude::*;
    paths
        .par_iter()
        .map(|p| from_png(&p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(), p))
        .collect()
}
