//! Local frames on the working plane and rotation averages (Sec. IV-4, V-2, eq. 6-7).

use nalgebra::{Matrix3, Matrix4, UnitQuaternion, Vector3};

/// The local frame `[t, n, z']` (columns) at a waypoint: `z'` the working plane's up
/// direction, `n` in the plane pointing away from KP1, `t = n x z'`, which runs
/// clockwise as seen from above. Orthonormal and right-handed (`t x n = z'`).
pub fn frame(p: &Vector3<f64>, tangent: &Vector3<f64>, kp1: &Vector3<f64>, up: &Vector3<f64>) -> Matrix3<f64> {
    let z = up.normalize();
    // The outward normal: perpendicular to the tangent in the plane, away from KP1.
    let t_plane = tangent - z * tangent.dot(&z);
    let mut n = z.cross(&t_plane);
    if n.norm() < 1e-12 {
        n = p - kp1 - z * (p - kp1).dot(&z);
    }
    let mut n = n.normalize();
    if n.dot(&(p - kp1)) < 0.0 {
        n = -n;
    }
    let t = n.cross(&z);
    Matrix3::from_columns(&[t, n, z])
}

/// `[w, x, y, z]` of a rotation matrix.
pub fn quaternion_wxyz(r: &Matrix3<f64>) -> [f64; 4] {
    // The closed form (Shepperd's method): nalgebra's from_matrix iterates from the
    // identity and stalls on half turns, which the default R' makes common.
    let q = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(*r));
    let q = if q.w < 0.0 { UnitQuaternion::new_unchecked(-q.into_inner()) } else { q };
    [q.w, q.i, q.j, q.k]
}

/// The angle of the rotation taking `a` to `b`, degrees.
pub fn angle_between_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    (((a.transpose() * b).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The mean of rotations given as quaternions `[w, x, y, z]` by Markley's method: the
/// eigenvector of the largest eigenvalue of `sum q q^T`, so `q` and `-q` count the same.
/// Returns the mean (with `w >= 0`) and the root-mean-square angle of the inputs from it,
/// degrees. `None` for no input.
pub fn mean_rotation(quats: &[[f64; 4]]) -> Option<([f64; 4], f64)> {
    if quats.is_empty() {
        return None;
    }
    let mut m = Matrix4::zeros();
    for q in quats {
        let v = nalgebra::Vector4::from(*q).normalize();
        m += v * v.transpose();
    }
    let eig = m.symmetric_eigen();
    let (i, _) = eig.eigenvalues.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(i).into_owned();
    let v = if v[0] < 0.0 { -v } else { v };
    let mean = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[0], v[1], v[2], v[3]));
    let rms = (quats
        .iter()
        .map(|q| {
            let u = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
            u.angle_to(&mean).to_degrees().powi(2)
        })
        .sum::<f64>()
        / quats.len() as f64)
        .sqrt();
    Some(([mean.w, mean.i, mean.j, mean.k], rms))
}

/// A mean robust to outliers (frames whose pose estimate flipped or lost its roll): the
/// input with the most others within `gate_deg` of it seeds a consensus: the inliers are
/// the inputs within `gate_deg` of the seed, then, twice, those within `gate_deg` of
/// Markley's mean (`mean_rotation`) of the inliers, and the result is their mean. Returns the mean, the root-mean-square angle of the
/// inliers from it (degrees) and which inputs are inliers. `None` for no input. With
/// `gate_deg >= 180` every input is an inlier and the mean is `mean_rotation`'s.
pub fn consensus_rotation(quats: &[[f64; 4]], gate_deg: f64) -> Option<([f64; 4], f64, Vec<bool>)> {
    if quats.is_empty() {
        return None;
    }
    let unit: Vec<UnitQuaternion<f64>> = quats
        .iter()
        .map(|q| UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3])))
        .collect();
    let gate = gate_deg.to_radians();
    let within = |c: &UnitQuaternion<f64>| -> Vec<bool> { unit.iter().map(|u| u.angle_to(c) <= gate).collect() };
    let seed = (0..unit.len())
        .max_by_key(|&i| (unit.iter().filter(|u| u.angle_to(&unit[i]) <= gate).count(), std::cmp::Reverse(i)))?;
    let mut inliers = within(&unit[seed]);
    let mean_of = |inliers: &[bool]| {
        let kept: Vec<[f64; 4]> = quats.iter().zip(inliers).filter(|(_, k)| **k).map(|(q, _)| *q).collect();
        mean_rotation(&kept)
    };
    for _ in 0..2 {
        let (m, _) = mean_of(&inliers)?;
        let next = within(&UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(m[0], m[1], m[2], m[3])));
        if !next.contains(&true) {
            break;
        }
        inliers = next;
    }
    let (mean, spread) = mean_of(&inliers)?;
    Some((mean, spread, inliers))
}

/// A rotation from `[w, x, y, z]`.
pub fn rotation_of(q: [f64; 4]) -> Matrix3<f64> {
    *UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3])).to_rotation_matrix().matrix()
}

/// ADD and ADD-S of a pose against the truth over the model's vertices (mm): the mean
/// distance between corresponding points, and the mean distance from each true point to
/// the nearest estimated one (bop_toolkit's `pose_error.adi`, Hinterstoisser et al.: a
/// KD-tree of the estimated points queried with the true ones).
pub fn add_errors(
    vertices: &[nalgebra::Vector3<f64>],
    truth: (&nalgebra::Matrix3<f64>, &nalgebra::Vector3<f64>),
    est: (&nalgebra::Matrix3<f64>, &nalgebra::Vector3<f64>),
) -> (f64, f64) {
    let gt: Vec<nalgebra::Vector3<f64>> = vertices.iter().map(|v| truth.0 * v + truth.1).collect();
    let es: Vec<nalgebra::Vector3<f64>> = vertices.iter().map(|v| est.0 * v + est.1).collect();
    let n = vertices.len().max(1) as f64;
    let add = gt.iter().zip(&es).map(|(a, b)| (a - b).norm()).sum::<f64>() / n;
    let adds =
        gt.iter().map(|g| es.iter().map(|e| (e - g).norm_squared()).fold(f64::MAX, f64::min).sqrt()).sum::<f64>() / n;
    (add, adds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn add_s_goes_from_each_true_vertex_to_the_nearest_estimated_one() {
        // A row of three points and one far off, turned a quarter about z and shifted:
        // from the truth the mean nearest distance is 3.636, from the estimate 2.913.
        // bop_toolkit's adi is the first.
        let v = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(2.0, 0.0, 0.0),
            Vector3::new(0.0, 10.0, 0.0),
        ];
        let (i, t0) = (Matrix3::identity(), Vector3::zeros());
        let r = *Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2).matrix();
        let t = Vector3::new(3.0, 0.0, 0.0);
        let (_, adds) = add_errors(&v, (&i, &t0), (&r, &t));
        assert!((adds - 3.636_000_936_329_382_6).abs() < 1e-9, "{adds}");
    }

    #[test]
    fn half_turns_convert_exactly() {
        for r in [
            Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
            Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, -1.0)),
        ] {
            let back = rotation_of(quaternion_wxyz(&r));
            assert!((back - r).abs().max() < 1e-12, "{back}");
        }
    }

    #[test]
    fn mean_is_sign_invariant_and_exact_on_a_closed_form_case() {
        // Rotations of +-a about z average to the identity; of a and b to (a + b) / 2.
        let q = |r: Rotation3<f64>| quaternion_wxyz(r.matrix());
        let (a, b) =
            (Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3), Rotation3::from_axis_angle(&Vector3::z_axis(), 0.7));
        let (m, _) = mean_rotation(&[q(a), q(b)]).unwrap();
        let want = quaternion_wxyz(Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5).matrix());
        assert!(m.iter().zip(want).all(|(x, y)| (x - y).abs() < 1e-12), "{m:?}");
        let mut flipped = q(b);
        flipped.iter_mut().for_each(|v| *v = -*v);
        let (m2, _) = mean_rotation(&[q(a), flipped]).unwrap();
        assert!(m.iter().zip(m2).all(|(x, y)| (x - y).abs() < 1e-12));
        let (id, spread) = mean_rotation(&[
            q(Rotation3::from_axis_angle(&Vector3::x_axis(), 0.2)),
            q(Rotation3::from_axis_angle(&Vector3::x_axis(), -0.2)),
        ])
        .unwrap();
        assert!((id[0] - 1.0).abs() < 1e-12 && (spread - 0.2f64.to_degrees()).abs() < 1e-9);
        assert!(mean_rotation(&[]).is_none());
    }

    #[test]
    fn consensus_mean_leaves_out_flipped_and_random_rotations() {
        // 40 rotations within 3 degrees of r0, 25 with the roll (about model z) a third
        // of a turn off, 25 at random: Markley's mean of all is far off, the consensus is not.
        let r0 = Rotation3::from_euler_angles(2.6, -0.4, 0.9);
        let mut state = 7u64;
        let mut unif = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut quats = Vec::new();
        for k in 0..90 {
            let r = if k < 40 {
                r0 * Rotation3::from_euler_angles(0.05 * unif(), 0.05 * unif(), 0.05 * unif())
            } else if k < 65 {
                r0 * Rotation3::from_axis_angle(&Vector3::z_axis(), 2.1 + 0.3 * unif())
            } else {
                Rotation3::from_euler_angles(6.0 * unif(), 3.0 * unif(), 6.0 * unif())
            };
            let mut q = quaternion_wxyz(r.matrix());
            if k % 3 == 0 {
                q.iter_mut().for_each(|v| *v = -*v); // the same rotation
            }
            quats.push(q);
        }
        let (plain, _) = mean_rotation(&quats).unwrap();
        assert!(angle_between_deg(&rotation_of(plain), r0.matrix()) > 10.0);
        let (m, spread, inliers) = consensus_rotation(&quats, 15.0).unwrap();
        assert!(angle_between_deg(&rotation_of(m), r0.matrix()) < 1.0);
        assert!(spread < 3.0, "{spread}");
        assert!(inliers[..40].iter().all(|&k| k) && inliers[40..65].iter().all(|&k| !k), "{inliers:?}");
        // A gate of half a turn or more keeps every input: Markley's mean.
        let (all, _, kept) = consensus_rotation(&quats, 180.0).unwrap();
        assert!(kept.iter().all(|&k| k) && all.iter().zip(plain).all(|(a, b)| (a - b).abs() < 1e-12));
        assert!(consensus_rotation(&[], 15.0).is_none());
    }
}
