//! Perspective-n-point: the pose `(R, t)` that projects model points onto given pixels
//! with a pinhole camera, for the tool pose network's keypoints.
//!
//! Levenberg-Marquardt on the weighted reprojection error from a fixed set of starting
//! rotations (24 axis directions x 4 rolls about them: [`START_ROTATIONS`]), each with the
//! translation that fits best for it (linear least squares given the rotation); the
//! solution of least error wins. A fixed grid makes
//! the result a pure function of the input, needs no closed-form initialisation (EPnP's
//! planar and non-planar cases), and copes with keypoints that are nearly coplanar or
//! collinear, as a tool's often are; with 96 starts and 4-16 points it costs well under
//! a millisecond.

use nalgebra::{Matrix3, Matrix6, Rotation3, Unit, Vector3, Vector6};

/// Starting rotations: 24 axis directions (a Fibonacci sphere) times 4 rolls.
pub const START_ROTATIONS: usize = 96;

/// Iterations of Levenberg-Marquardt from each start.
const ITERATIONS: usize = 30;

/// A PnP solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpPose {
    /// Model to camera rotation.
    pub r: Matrix3<f64>,
    /// Model to camera translation, the model's units.
    pub t: Vector3<f64>,
    /// Root-mean-square reprojection error, pixels (weighted).
    pub rms_px: f64,
}

/// The pose that projects `model` (model frame) onto `pixels` with intrinsics
/// `[fx, fy, cx, cy]`, each point weighted by `weights` (its confidence; non-negative).
/// `None` with fewer than four points of positive weight or mismatched lengths.
pub fn solve(model: &[Vector3<f64>], pixels: &[[f64; 2]], weights: &[f64], k: [f64; 4]) -> Option<PnpPose> {
    if model.len() != pixels.len() || model.len() != weights.len() {
        return None;
    }
    if weights.iter().filter(|w| **w > 0.0).count() < 4 || weights.iter().any(|w| !w.is_finite() || *w < 0.0) {
        return None;
    }
    let wsum: f64 = weights.iter().sum();
    // Normalised image coordinates, so that errors weigh the same in u and v.
    let obs: Vec<[f64; 2]> = pixels.iter().map(|p| [(p[0] - k[2]) / k[0], (p[1] - k[3]) / k[1]]).collect();
    let c3 = model.iter().zip(weights).fold(Vector3::zeros(), |a, (p, w)| a + p * *w) / wsum;
    let c2 = obs.iter().zip(weights).fold([0.0, 0.0], |a, (p, w)| [a[0] + p[0] * w, a[1] + p[1] * w]);
    let c2 = [c2[0] / wsum, c2[1] / wsum];
    let spread3 = (model.iter().zip(weights).map(|(p, w)| w * (p - c3).norm_squared()).sum::<f64>() / wsum).sqrt();
    let spread2 =
        (obs.iter().zip(weights).map(|(p, w)| w * ((p[0] - c2[0]).powi(2) + (p[1] - c2[1]).powi(2))).sum::<f64>()
            / wsum)
            .sqrt();
    // A rigid body seen side on spreads as its size over the depth; at an angle, less,
    // so this depth errs long, and the iterations pull it in.
    let z0 = if spread2 > 1e-12 { (spread3 / spread2).max(1e-6) } else { 1.0 };
    let mut best: Option<PnpPose> = None;
    for r0 in start_rotations() {
        let t0 = translation_for(model, &obs, weights, &r0)
            .filter(|t| t.z > 0.0)
            .unwrap_or_else(|| Vector3::new(c2[0] * z0, c2[1] * z0, z0) - r0 * c3);
        let (r, t, cost) = refine(model, &obs, weights, r0, t0);
        if !cost.is_finite() {
            continue;
        }
        if best.as_ref().is_none_or(|b| cost < b.rms_px) {
            best = Some(PnpPose { r, t, rms_px: cost });
        }
    }
    // The cost so far is in normalised coordinates; report pixels.
    best.map(|mut b| {
        b.rms_px = (b.rms_px / wsum).sqrt() * (k[0] * k[1]).sqrt();
        b
    })
}

/// The fixed starting rotations: for each of 24 directions `d` on a Fibonacci sphere, the
/// rotations taking the model's z axis onto `d`, rolled by 0, 90, 180 and 270 degrees.
pub fn start_rotations() -> Vec<Matrix3<f64>> {
    let n = START_ROTATIONS / 4;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut out = Vec::with_capacity(START_ROTATIONS);
    for i in 0..n {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let a = golden * i as f64;
        let d = Vector3::new(r * a.cos(), r * a.sin(), z);
        let aim = Rotation3::rotation_between(&Vector3::z(), &d)
            .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
        for roll in 0..4 {
            let spin = Rotation3::from_axis_angle(&Vector3::z_axis(), f64::from(roll) * std::f64::consts::FRAC_PI_2);
            out.push((aim * spin).into_inner());
        }
    }
    out
}

/// The translation that best fits the observations for a given rotation: with `q = R p +
/// t`, `u q_z = q_x` and `v q_z = q_y` are linear in `t` (least squares, weighted).
fn translation_for(
    model: &[Vector3<f64>],
    obs: &[[f64; 2]],
    weights: &[f64],
    r: &Matrix3<f64>,
) -> Option<Vector3<f64>> {
    let (mut a, mut b) = (Matrix3::zeros(), Vector3::zeros());
    for ((p, o), &w) in model.iter().zip(obs).zip(weights) {
        let rp = r * p;
        // Rows: [1, 0, -u] t = u rp_z - rp_x and [0, 1, -v] t = v rp_z - rp_y.
        for (row, rhs) in
            [(Vector3::new(1.0, 0.0, -o[0]), o[0] * rp.z - rp.x), (Vector3::new(0.0, 1.0, -o[1]), o[1] * rp.z - rp.y)]
        {
            a += row * row.transpose() * w;
            b += row * (rhs * w);
        }
    }
    a.lu().solve(&b)
}

/// The weighted sum of squared residuals (normalised coordinates) and its Gauss-Newton
/// system in the increment `[omega, dt]` (`R <- exp(omega) R`, `t <- t + dt`).
fn system(
    model: &[Vector3<f64>],
    obs: &[[f64; 2]],
    weights: &[f64],
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
) -> (f64, Matrix6<f64>, Vector6<f64>) {
    let (mut cost, mut jtj, mut jtr) = (0.0, Matrix6::zeros(), Vector6::zeros());
    for ((p, o), &w) in model.iter().zip(obs).zip(weights) {
        if w <= 0.0 {
            continue;
        }
        let rp = r * p;
        let q = rp + t;
        if q.z <= 1e-9 {
            // Behind the camera: a large, smooth penalty towards the front.
            cost += w * (1.0 + (1e-9 - q.z).powi(2));
            continue;
        }
        let iz = 1.0 / q.z;
        let (u, v) = (q.x * iz, q.y * iz);
        let res = [u - o[0], v - o[1]];
        cost += w * (res[0] * res[0] + res[1] * res[1]);
        // d(u, v)/dq, and dq/d[omega, dt] = [-[Rp]x, I].
        let du = Vector3::new(iz, 0.0, -q.x * iz * iz);
        let dv = Vector3::new(0.0, iz, -q.y * iz * iz);
        for (row, g) in [(res[0], du), (res[1], dv)] {
            let jw = rp.cross(&g);
            let j = Vector6::new(jw.x, jw.y, jw.z, g.x, g.y, g.z);
            jtj += j * j.transpose() * w;
            jtr += j * (row * w);
        }
    }
    (cost, jtj, jtr)
}

/// Levenberg-Marquardt from `(r, t)`: the refined pose and its cost.
fn refine(
    model: &[Vector3<f64>],
    obs: &[[f64; 2]],
    weights: &[f64],
    mut r: Matrix3<f64>,
    mut t: Vector3<f64>,
) -> (Matrix3<f64>, Vector3<f64>, f64) {
    let mut lambda = 1e-3;
    let (mut cost, mut jtj, mut jtr) = system(model, obs, weights, &r, &t);
    for _ in 0..ITERATIONS {
        let mut a = jtj;
        for i in 0..6 {
            a[(i, i)] += lambda * (1.0 + jtj[(i, i)]);
        }
        let Some(step) = a.lu().solve(&(-jtr)) else { break };
        let omega = Vector3::new(step[0], step[1], step[2]);
        let dr = match Unit::try_new_and_get(omega, 1e-15) {
            Some((axis, angle)) => Rotation3::from_axis_angle(&axis, angle).into_inner(),
            None => Matrix3::identity(),
        };
        let (r2, t2) = (dr * r, t + Vector3::new(step[3], step[4], step[5]));
        let (c2, j2, g2) = system(model, obs, weights, &r2, &t2);
        if c2 < cost {
            let done = cost - c2 < 1e-14 * (1.0 + cost);
            (r, t, cost, jtj, jtr) = (r2, t2, c2, j2, g2);
            lambda = (lambda * 0.3).max(1e-9);
            if done {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    // Re-orthonormalise against drift (the nearest rotation, by SVD; the steps are
    // exact rotations, so this moves it by rounding error only).
    let svd = r.svd(true, true);
    let r = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) if (u * v_t).determinant() > 0.0 => u * v_t,
        _ => r,
    };
    (r, t, cost)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn project(r: &Matrix3<f64>, t: &Vector3<f64>, p: &Vector3<f64>, k: [f64; 4]) -> [f64; 2] {
        let q = r * p + t;
        [k[0] * q.x / q.z + k[2], k[1] * q.y / q.z + k[3]]
    }

    #[test]
    fn too_few_points_or_bad_weights_give_none() {
        let m = vec![Vector3::zeros(); 3];
        let px = vec![[0.0, 0.0]; 3];
        assert!(solve(&m, &px, &[1.0; 3], [500.0, 500.0, 320.0, 240.0]).is_none());
        let m = vec![Vector3::zeros(); 4];
        let px = vec![[0.0, 0.0]; 4];
        assert!(solve(&m, &px, &[1.0, 1.0, 1.0, -1.0], [500.0, 500.0, 320.0, 240.0]).is_none());
        assert!(solve(&m, &px[..3], &[1.0; 4], [500.0, 500.0, 320.0, 240.0]).is_none());
    }

    #[test]
    fn the_start_rotations_are_rotations() {
        let s = start_rotations();
        assert_eq!(s.len(), START_ROTATIONS);
        for r in s {
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn a_tool_like_set_of_keypoints_is_solved_exactly() {
        // Points along a handle and a hook at its tip: nearly coplanar, as the tool's.
        let model: Vec<Vector3<f64>> = [
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 76.0],
            [0.0, 0.0, 152.0],
            [8.7, 0.0, 140.7],
            [0.0, 13.0, 0.0],
            [13.0, 0.0, 0.0],
        ]
        .iter()
        .map(|p| Vector3::from(*p))
        .collect();
        let k = [615.0, 615.0, 320.0, 240.0];
        let r = Rotation3::from_euler_angles(0.4, -1.1, 2.5).into_inner();
        let t = Vector3::new(-40.0, 25.0, 420.0);
        let px: Vec<[f64; 2]> = model.iter().map(|p| project(&r, &t, p, k)).collect();
        let sol = solve(&model, &px, &[1.0; 6], k).expect("solved");
        assert!(sol.rms_px < 1e-6, "{sol:?}");
        assert!((sol.r - r).norm() < 1e-5 && (sol.t - t).norm() < 1e-3, "{sol:?} vs {r} {t}");
    }
}
