//! Scene geometry: which sole, where, its burrs and clamps, all a pure function of the
//! scene's random stream.

use crate::classes::{self, CanonicalSole, SIZE_SCALES, VERTEX_SPACING_MM};
use formats::truth::Side;
use geom::{Camera, Point, Vector, polygon};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// Burr heights, mm (moulding flash: 1-6 mm above the nominal outline).
pub const BURR_HEIGHT_MM: (f64, f64) = (1.0, 6.0);
/// Burr lengths along the outline, mm.
pub const BURR_LENGTH_MM: (f64, f64) = (10.0, 70.0);
/// Clamp ring radii, mm.
pub const CLAMP_RADIUS_MM: (f64, f64) = (9.0, 14.0);
/// Free space kept between the sole (with clamps) and the image border, pixels.
const BORDER_PX: f64 = 6.0;

/// One burr of a scene.
#[derive(Debug, Clone)]
pub struct Burr {
    /// Largest height, mm.
    pub height_mm: f64,
    /// Length along the nominal outline, mm.
    pub length_mm: f64,
    /// First nominal vertex under the burr and the number of vertices it spans.
    pub start: usize,
    /// Vertices spanned.
    pub count: usize,
    /// Region polygon in pixels.
    pub region_px: Vec<Point>,
    /// Nominal outline under the burr, clockwise on screen, pixels.
    pub path_px: Vec<Point>,
}

/// One clamp (ring and screw head), occluding a disc.
#[derive(Debug, Clone, Copy)]
pub struct Clamp {
    /// Disc centre, pixels.
    pub center_px: Point,
    /// Disc radius, pixels.
    pub r_px: f64,
    /// Screw slot direction, radians.
    pub slot_angle: f64,
}

/// The geometry of one scene, in pixels.
#[derive(Debug, Clone)]
pub struct SceneGeometry {
    /// Index into [`classes::classes`].
    pub class_index: usize,
    /// Left or right.
    pub side: Side,
    /// Size scale of the class outline.
    pub size_scale: f64,
    /// Rotation of the canonical frame, radians, clockwise on screen.
    pub rotation: f64,
    /// Canonical origin in pixels.
    pub origin_px: Point,
    /// Pixels per millimetre on the working plane.
    pub px_per_mm: f64,
    /// Nominal outline, clockwise on screen, pixels.
    pub nominal_px: Vec<Point>,
    /// Outline with burrs, pixels.
    pub full_px: Vec<Point>,
    /// Burrs.
    pub burrs: Vec<Burr>,
    /// Clamps.
    pub clamps: Vec<Clamp>,
    /// KP1.
    pub center_px: Point,
    /// KP2.
    pub tip_px: Point,
}

impl SceneGeometry {
    /// Maps a pixel to the sized, mirrored canonical frame (mm): for textures that move
    /// with the sole. Exact for a camera without distortion.
    pub fn px_to_sole_mm(&self) -> impl Fn(f64, f64) -> (f64, f64) + '_ {
        let (s, c) = self.rotation.sin_cos();
        let k = 1.0 / self.px_per_mm;
        move |u, v| {
            let (dx, dy) = ((u - self.origin_px.x) * k, (v - self.origin_px.y) * k);
            (c * dx + s * dy, -s * dx + c * dy)
        }
    }
}

/// Samples a scene. `sole` is the canonical outline of each class (precomputed once).
pub fn sample(rng: &mut ChaCha8Rng, soles: &[CanonicalSole], cam: &Camera) -> SceneGeometry {
    let class_index = rng.random_range(0..soles.len());
    let size_scale = SIZE_SCALES[rng.random_range(0..SIZE_SCALES.len())];
    let side = if rng.random_bool(0.5) { Side::Right } else { Side::Left };
    let SoleOutline { nominal, full, normals, tip, burrs: intervals } =
        sample_outline(rng, &soles[class_index], size_scale, side);
    let n = nominal.len();
    let heights_mm: Vec<f64> = intervals.iter().map(|b| b.2).collect();

    // Clamps over burr-free parts of the profile: half the scenes none, else 1-3.
    let n_clamps = if rng.random_bool(0.5) { 0 } else { rng.random_range(1..=3usize) };
    let mut clamp_mm: Vec<(usize, f64, f64, f64)> = Vec::new(); // vertex, r, normal offset, slot
    for _ in 0..n_clamps {
        let r = rng.random_range(CLAMP_RADIUS_MM.0..=CLAMP_RADIUS_MM.1);
        let offset = rng.random_range(-0.3..=0.3) * r;
        let slot = rng.random_range(0.0..std::f64::consts::PI);
        for _ in 0..100 {
            let c = rng.random_range(0..n);
            let clear = ((r + 6.0) / VERTEX_SPACING_MM) as usize;
            let ok_burrs = intervals.iter().all(|&(s, cnt, _)| arc_gap(c, 1, s, cnt, n) >= clear);
            let ok_clamps = clamp_mm
                .iter()
                .all(|&(o, ro, _, _)| arc_gap(c, 1, o, 1, n) as f64 * VERTEX_SPACING_MM >= r + ro + 10.0);
            if ok_burrs && ok_clamps {
                clamp_mm.push((c, r, offset, slot));
                break;
            }
        }
    }

    // Pose: rotate a full turn, then place anywhere the sole and its clamps fit.
    let px_per_mm = cam.fx / cam.z_c_mm;
    let margin_mm = (CLAMP_RADIUS_MM.1 * 1.3) + BORDER_PX / px_per_mm;
    let (w_mm, h_mm) = (f64::from(cam.width - 1) / px_per_mm, f64::from(cam.height - 1) / px_per_mm);
    let mut rotation = 0.0;
    let mut extent = [0.0; 4];
    for attempt in 0..200 {
        rotation = if attempt < 199 {
            rng.random_range(0.0..std::f64::consts::TAU)
        } else {
            // A sole too long for any sampled angle lies along the image's long side.
            if rng.random_bool(0.5) { 0.0 } else { std::f64::consts::PI }
        };
        let rot = geom::Similarity::new(1.0, rotation, 0.0, 0.0);
        extent = polygon::bounds(&rot.apply_all(&full)).unwrap_or([0.0; 4]);
        if extent[2] - extent[0] + 2.0 * margin_mm <= w_mm && extent[3] - extent[1] + 2.0 * margin_mm <= h_mm {
            break;
        }
    }
    // Plane coordinates of the image's first pixel centre, in camera-plane mm.
    let (x0, y0) = (-cam.cx / px_per_mm, -cam.cy / (cam.fy / cam.z_c_mm));
    let lo_x = x0 + margin_mm - extent[0];
    let hi_x = (x0 + w_mm - margin_mm - extent[2]).max(lo_x);
    let lo_y = y0 + margin_mm - extent[1];
    let hi_y = (y0 + h_mm - margin_mm - extent[3]).max(lo_y);
    let t = Vector::new(rng.random_range(lo_x..=hi_x), rng.random_range(lo_y..=hi_y));
    let place = geom::Similarity { scale: 1.0, angle: rotation, translation: t };
    let to_px = |p: Point| cam.plane_mm_to_pixel(place.apply(p));

    let nominal_px: Vec<Point> = nominal.iter().map(|&p| to_px(p)).collect();
    let full_px: Vec<Point> = full.iter().map(|&p| to_px(p)).collect();
    let burrs = intervals
        .iter()
        .zip(&heights_mm)
        .map(|(&(start, count, _), &height_mm)| {
            let path_px: Vec<Point> = (0..count).map(|j| nominal_px[(start + j) % n]).collect();
            let mut region_px: Vec<Point> = (0..count).map(|j| full_px[(start + j) % n]).collect();
            region_px.extend(path_px.iter().rev().skip(1).take(count.saturating_sub(2)));
            Burr { height_mm, length_mm: (count - 1) as f64 * VERTEX_SPACING_MM, start, count, region_px, path_px }
        })
        .collect();
    let clamps = clamp_mm
        .iter()
        .map(|&(c, r, offset, slot_angle)| Clamp {
            center_px: to_px(nominal[c] + normals[c] * offset),
            r_px: r * px_per_mm,
            slot_angle,
        })
        .collect();
    SceneGeometry {
        class_index,
        side,
        size_scale,
        rotation,
        origin_px: to_px(Point::origin()),
        px_per_mm,
        nominal_px,
        full_px,
        burrs,
        clamps,
        center_px: to_px(Point::origin()),
        tip_px: to_px(tip),
    }
}

/// A sole's outline in its sized, mirrored canonical frame (mm), with burrs.
#[derive(Debug, Clone)]
pub struct SoleOutline {
    /// Nominal outline, clockwise on screen.
    pub nominal: Vec<Point>,
    /// The outline with burrs: nominal vertices pushed out along their normals.
    pub full: Vec<Point>,
    /// Outward unit normals of the nominal outline.
    pub normals: Vec<Vector>,
    /// KP2.
    pub tip: Point,
    /// Burrs as (first vertex, vertex count, largest height in mm), by first vertex.
    pub burrs: Vec<(usize, usize, f64)>,
}

/// Samples the burrs of a sole of one class, size and side (none in a fifth of the
/// draws, else one to four, on the lateral edges: the sides of the profile, not the toe
/// and heel caps).
pub fn sample_outline(rng: &mut ChaCha8Rng, canon: &CanonicalSole, size_scale: f64, side: Side) -> SoleOutline {
    // Sized and, for a left sole, mirrored, kept clockwise on screen.
    let mut nominal: Vec<Point> = canon.outline.iter().map(|p| Point::from(p.coords * size_scale)).collect();
    let mut tip = Point::from(canon.tip.coords * size_scale);
    if side == Side::Left {
        geom::transform::mirror_y(&mut nominal);
        nominal.reverse();
        tip.y = -tip.y;
    }
    let normals = classes::normals(&nominal);
    let n = nominal.len();
    let half_len = polygon::bounds(&nominal).map_or(100.0, |b| (b[2] - b[0]) / 2.0);

    // Burrs: none in a fifth of the scenes, else one to four, on the lateral edges
    // (the sides of the profile, not the toe and heel caps).
    let lateral: Vec<bool> = (0..n).map(|i| normals[i].x.abs() < 0.7 && nominal[i].x.abs() < 0.85 * half_len).collect();
    let n_burrs = if rng.random_bool(0.2) { 0 } else { rng.random_range(1..=4usize) };
    let gap = (8.0 / VERTEX_SPACING_MM) as usize;
    let mut intervals: Vec<(usize, usize, f64)> = Vec::new();
    for _ in 0..n_burrs {
        let length = rng.random_range(BURR_LENGTH_MM.0..=BURR_LENGTH_MM.1);
        let height = rng.random_range(BURR_HEIGHT_MM.0..=BURR_HEIGHT_MM.1);
        let count = (length / VERTEX_SPACING_MM).round() as usize + 1;
        for _ in 0..100 {
            let start = rng.random_range(0..n);
            let ok_side = (0..count).all(|j| lateral[(start + j) % n]);
            let ok_gap = intervals.iter().all(|&(s, c, _)| arc_gap(start, count, s, c, n) >= gap);
            if ok_side && ok_gap {
                intervals.push((start, count, height));
                break;
            }
        }
    }
    intervals.sort_unstable_by_key(|b| b.0);

    // The outline with burrs: nominal vertices pushed out along their normals.
    let mut full = nominal.clone();
    for burr in &mut intervals {
        let profile = burr_profile(rng, burr.1, burr.2);
        for (j, h) in profile.iter().enumerate() {
            let i = (burr.0 + j) % n;
            full[i] = nominal[i] + normals[i] * *h;
        }
        burr.2 = profile.iter().cloned().fold(0.0, f64::max);
    }
    SoleOutline { nominal, full, normals, tip, burrs: intervals }
}

/// Vertices between two intervals `[a, a + na)` and `[b, b + nb)` on a ring of `n`
/// (0 when they overlap).
fn arc_gap(a: usize, na: usize, b: usize, nb: usize, n: usize) -> usize {
    let fwd = |from: usize, to: usize| (to + n - from) % n;
    if fwd(a, b) < na || fwd(b, a) < nb {
        return 0;
    }
    // Vertices strictly between the end of one and the start of the other, the short way.
    (fwd((a + na - 1) % n, b) - 1).min(fwd((b + nb - 1) % n, a) - 1)
}

/// Height above the nominal outline along a burr, mm: tapered ends, an irregular
/// body, its maximum exactly `height`.
fn burr_profile(rng: &mut ChaCha8Rng, count: usize, height: f64) -> Vec<f64> {
    let waves: Vec<(f64, f64, f64)> = (0..3)
        .map(|_| (rng.random_range(1.5..6.0), rng.random_range(0.0..std::f64::consts::TAU), rng.random_range(0.3..1.0)))
        .collect();
    let jag: Vec<f64> = (0..count).map(|_| rng.random_range(-0.08..0.08)).collect();
    let power = rng.random_range(0.4..0.9);
    let norm: f64 = waves.iter().map(|w| w.2).sum();
    let raw: Vec<f64> = (0..count)
        .map(|j| {
            let u = j as f64 / (count - 1).max(1) as f64;
            let env = (std::f64::consts::PI * u).sin().max(0.0).powf(power);
            let wave: f64 =
                waves.iter().map(|&(f, ph, a)| a * (std::f64::consts::TAU * f * u + ph).sin()).sum::<f64>() / norm;
            let irregular = 0.65 + 0.35 * (0.5 + 0.5 * wave) + jag[j];
            env * irregular.max(0.0)
        })
        .collect();
    let max = raw.iter().cloned().fold(0.0, f64::max);
    raw.iter().map(|r| if max > 0.0 { r / max * height } else { 0.0 }).collect()
}

/// The geometry of a class's template photograph: the nominal right sole at size
/// scale 1, toe to the right, its centroid at the image centre, no burr, no clamp.
pub fn template_geometry(soles: &[CanonicalSole], class_index: usize, cam: &Camera) -> SceneGeometry {
    let canon = &soles[class_index];
    let px_per_mm = cam.fx / cam.z_c_mm;
    // The plane point under the image centre.
    let centre = Vector::new(
        (f64::from(cam.width - 1) / 2.0 - cam.cx) / px_per_mm,
        (f64::from(cam.height - 1) / 2.0 - cam.cy) / px_per_mm,
    );
    let place = geom::Similarity { scale: 1.0, angle: 0.0, translation: centre };
    let to_px = |p: Point| cam.plane_mm_to_pixel(place.apply(p));
    let nominal_px: Vec<Point> = canon.outline.iter().map(|&p| to_px(p)).collect();
    SceneGeometry {
        class_index,
        side: Side::Right,
        size_scale: 1.0,
        rotation: 0.0,
        origin_px: to_px(Point::origin()),
        px_per_mm,
        full_px: nominal_px.clone(),
        nominal_px,
        burrs: Vec::new(),
        clamps: Vec::new(),
        center_px: to_px(Point::origin()),
        tip_px: to_px(canon.tip),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_gap_on_a_ring() {
        assert_eq!(arc_gap(0, 10, 20, 5, 100), 10);
        assert_eq!(arc_gap(20, 5, 0, 10, 100), 10);
        assert_eq!(arc_gap(95, 10, 20, 5, 100), 15);
        assert_eq!(arc_gap(0, 10, 5, 5, 100), 0);
        assert_eq!(arc_gap(5, 5, 0, 10, 100), 0);
    }
}
