//! The sole classes: smooth closed outlines in millimetres, designed as right soles.
//!
//! Each class is a control polygon through which a closed uniform cubic B-spline runs
//! (C2-smooth, so no corner the planner could mistake for a burr). The outline is then
//! put in its canonical frame: centroid at the origin, the principal (long) axis along
//! +x with the toe at +x, clockwise on screen (`y` down), and scaled so that its
//! heel-to-toe extent is the class's nominal length.

use geom::{Point, Vector, polygon};

/// Spacing of the canonical outline's vertices, mm.
pub const VERTEX_SPACING_MM: f64 = 0.5;

/// Size scales of every class (five sizes, as a size run of one model).
pub const SIZE_SCALES: [f64; 5] = [0.92, 0.96, 1.0, 1.04, 1.08];

/// A sole type.
#[derive(Debug, Clone)]
pub struct SoleClass {
    /// Class name (COCO category and template file name).
    pub name: &'static str,
    /// Heel-to-toe length at size scale 1, mm.
    pub nominal_length_mm: f64,
    /// Control polygon, mm, heel near -x, toe near +x, lateral side +y (right sole).
    control: &'static [(f64, f64)],
}

/// The three built-in classes: a sneaker, a narrow women's sole with a deep waist, a
/// wide child's sole.
pub fn classes() -> [SoleClass; 3] {
    [
        SoleClass {
            name: "sneaker",
            nominal_length_mm: 270.0,
            control: &[
                (-142.0, 0.0),
                (-136.0, 30.0),
                (-112.0, 44.0),
                (-62.0, 41.0),
                (-12.0, 38.0),
                (38.0, 47.0),
                (88.0, 54.0),
                (124.0, 46.0),
                (146.0, 22.0),
                (150.0, -6.0),
                (136.0, -36.0),
                (100.0, -53.0),
                (50.0, -51.0),
                (2.0, -36.0),
                (-40.0, -33.0),
                (-90.0, -40.0),
                (-126.0, -36.0),
                (-141.0, -22.0),
            ],
        },
        SoleClass {
            name: "women",
            nominal_length_mm: 240.0,
            control: &[
                (-123.0, 0.0),
                (-119.0, 22.0),
                (-101.0, 30.0),
                (-60.0, 25.0),
                (-20.0, 21.0),
                (20.0, 33.0),
                (62.0, 43.0),
                (97.0, 37.0),
                (120.0, 18.0),
                (132.0, -6.0),
                (117.0, -28.0),
                (80.0, -43.0),
                (40.0, -39.0),
                (0.0, -20.0),
                (-32.0, -15.0),
                (-72.0, -25.0),
                (-106.0, -28.0),
                (-121.0, -16.0),
            ],
        },
        SoleClass {
            name: "child",
            nominal_length_mm: 205.0,
            control: &[
                (-98.0, 0.0),
                (-93.0, 28.0),
                (-70.0, 40.0),
                (-35.0, 39.0),
                (0.0, 42.0),
                (35.0, 50.0),
                (70.0, 52.0),
                (94.0, 36.0),
                (104.0, 10.0),
                (102.0, -19.0),
                (86.0, -44.0),
                (50.0, -54.0),
                (14.0, -46.0),
                (-20.0, -40.0),
                (-55.0, -40.0),
                (-83.0, -37.0),
                (-96.0, -21.0),
            ],
        },
    ]
}

/// A class's outline in its canonical frame with its keypoints.
#[derive(Debug, Clone)]
pub struct CanonicalSole {
    /// Vertices every [`VERTEX_SPACING_MM`], clockwise on screen, mm.
    pub outline: Vec<Point>,
    /// KP2 in the canonical frame: where the +x ray from the centroid leaves the outline.
    pub tip: Point,
}

impl SoleClass {
    /// The canonical outline at size scale 1.
    pub fn canonical(&self) -> CanonicalSole {
        let cps: Vec<Point> = self.control.iter().map(|&(x, y)| Point::new(x, y)).collect();
        let curve = closed_bspline(&cps, 32);
        // Centroid to the origin, principal axis to x, toe to +x.
        let c = polygon::centroid(&curve).unwrap_or(Point::origin());
        let mut pts: Vec<Point> = curve.iter().map(|p| Point::from(p - c)).collect();
        let angle = principal_angle(&pts);
        let (s, co) = (-angle).sin_cos();
        let toe = pts.iter().map(|p| p.x).fold(f64::MIN, f64::max);
        let flip = if (co * toe) < 0.0 { -1.0 } else { 1.0 };
        for p in &mut pts {
            *p = Point::new(flip * (co * p.x - s * p.y), flip * (s * p.x + co * p.y));
        }
        // Scale to the nominal length.
        let b = polygon::bounds(&pts).unwrap_or([-1.0, -1.0, 1.0, 1.0]);
        let k = self.nominal_length_mm / (b[2] - b[0]);
        for p in &mut pts {
            *p = Point::from(p.coords * k);
        }
        if !polygon::is_clockwise(&pts) {
            pts.reverse();
        }
        let n = (polygon::perimeter(&pts) / VERTEX_SPACING_MM).round() as usize;
        let outline = polygon::resample_closed(&pts, n).unwrap_or(pts);
        let tip = ray_exit(&outline);
        CanonicalSole { outline, tip }
    }
}

/// Samples a closed uniform cubic B-spline with `per_segment` points per span.
fn closed_bspline(cps: &[Point], per_segment: usize) -> Vec<Point> {
    let n = cps.len();
    let mut out = Vec::with_capacity(n * per_segment);
    for i in 0..n {
        let [p0, p1, p2, p3] = [cps[(i + n - 1) % n], cps[i], cps[(i + 1) % n], cps[(i + 2) % n]];
        for k in 0..per_segment {
            let t = k as f64 / per_segment as f64;
            let (t2, t3) = (t * t, t * t * t);
            let b0 = (1.0 - t).powi(3) / 6.0;
            let b1 = (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0;
            let b2 = (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0;
            let b3 = t3 / 6.0;
            out.push(Point::from(p0.coords * b0 + p1.coords * b1 + p2.coords * b2 + p3.coords * b3));
        }
    }
    out
}

/// Angle of the principal axis of a polygon's area about the origin (its centroid).
fn principal_angle(poly: &[Point]) -> f64 {
    let n = poly.len();
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        let cross = a.x * b.y - b.x * a.y;
        sxx += cross * (a.x * a.x + a.x * b.x + b.x * b.x);
        syy += cross * (a.y * a.y + a.y * b.y + b.y * b.y);
        sxy += cross * (a.x * b.y + 2.0 * a.x * a.y + 2.0 * b.x * b.y + b.x * a.y);
    }
    // Second moments; the sums carry the polygon's orientation, which the sign of its
    // area removes.
    let sign = polygon::area(poly).signum();
    let (ixx, iyy, ixy) = (sign * sxx / 12.0, sign * syy / 12.0, sign * sxy / 24.0);
    0.5 * (2.0 * ixy).atan2(ixx - iyy)
}

/// Where the ray from the origin along +x leaves the closed outline (the farthest
/// crossing).
fn ray_exit(outline: &[Point]) -> Point {
    let n = outline.len();
    let mut best = Point::new(0.0, 0.0);
    for i in 0..n {
        let (a, b) = (outline[i], outline[(i + 1) % n]);
        if (a.y > 0.0) != (b.y > 0.0) {
            let x = a.x + (0.0 - a.y) * (b.x - a.x) / (b.y - a.y);
            if x > best.x {
                best = Point::new(x, 0.0);
            }
        }
    }
    best
}

/// Outward unit normal of the canonical outline at each vertex.
pub fn normals(outline: &[Point]) -> Vec<Vector> {
    polygon::vertex_normals(outline)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outlines_are_canonical_and_distinct() {
        let mut widths = Vec::new();
        for class in classes() {
            let c = class.canonical();
            let b = polygon::bounds(&c.outline).unwrap();
            assert!((b[2] - b[0] - class.nominal_length_mm).abs() < 0.6, "{}: {b:?}", class.name);
            let centroid = polygon::centroid(&c.outline).unwrap();
            assert!(centroid.coords.norm() < 0.5, "{}: centroid {centroid}", class.name);
            assert!(polygon::is_clockwise(&c.outline));
            assert!((c.tip.x - b[2]).abs() < 8.0 && c.tip.x > 0.0, "{}: tip {}", class.name, c.tip);
            // Every size stays in the 180-300 mm range of real soles.
            for s in SIZE_SCALES {
                let l = class.nominal_length_mm * s;
                assert!((180.0..=300.0).contains(&l), "{}: {l}", class.name);
            }
            widths.push((b[3] - b[1]) / (b[2] - b[0]));
        }
        // Aspect ratios differ clearly: the child's is widest, the women's narrowest.
        assert!(widths[2] > widths[0] + 0.03 && widths[0] > widths[1] + 0.03, "{widths:?}");
    }
}
