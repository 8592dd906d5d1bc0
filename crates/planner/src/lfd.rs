//! Learning the tool orientation from demonstrations (Sec. V-2, eq. 6): every frame's
//! tool pose, expressed in the local frame of the path waypoint nearest its TCP, and the
//! quaternion mean of those local orientations, R'.

use crate::pipeline::Plan;
use geom::Camera;
use nalgebra::{Matrix3, Vector3};

/// A tool pose seen by the camera: model to camera rotation and translation (mm).
pub type CameraPose = (Matrix3<f64>, Vector3<f64>);

/// The local orientations (eq. 6, rotation part) of the demonstration frames, as
/// quaternions `[w, x, y, z]`, and how many frames were rejected because their TCP was
/// farther than `max_dist_mm` from every waypoint. The TCP frame's axes are the model's
/// (`tool.json`), its origin `tcp_in_model`.
pub fn local_orientations(
    plan: &Plan,
    poses: &[CameraPose],
    camera: &Camera,
    tcp_in_model: &Vector3<f64>,
    max_dist_mm: f64,
) -> (Vec<[f64; 4]>, usize) {
    let r_bc = camera.t_base_cam.fixed_view::<3, 3>(0, 0).into_owned();
    let t_bc = camera.t_base_cam.fixed_view::<3, 1>(0, 3).into_owned();
    let waypoints: Vec<&crate::pipeline::Waypoint> = plan.burrs.iter().flat_map(|b| &b.waypoints).collect();
    let mut quats = Vec::new();
    let mut rejected = 0;
    for (r_cm, t_cm) in poses {
        // T_base_tcp = T_base_cam T_cam_tcp.
        let p_tcp = r_bc * (r_cm * tcp_in_model + t_cm) + t_bc;
        let r_tcp = r_bc * r_cm;
        let nearest = waypoints.iter().min_by(|a, b| (a.p_mm - p_tcp).norm().total_cmp(&(b.p_mm - p_tcp).norm()));
        match nearest {
            Some(w) if (w.p_mm - p_tcp).norm() <= max_dist_mm => {
                // Eq. (6): T' = (T_burr)^-1 T_cam T_TCP-cam, rotation part.
                let r_local = w.frame.transpose() * r_tcp;
                quats.push(geom::frames::quaternion_wxyz(&r_local));
            }
            _ => rejected += 1,
        }
    }
    (quats, rejected)
}

#[cfg(test)]
mod tests {
    use geom::frames::{mean_rotation, quaternion_wxyz, rotation_of};
    use nalgebra::{Matrix3, Rotation3, Vector3};

    #[test]
    fn frames_exactly_at_r_prime_give_it_back() {
        // Eq. (7) forwards, eq. (6) back: R_TCP = R_burr R', R' = R_burr^T R_TCP.
        let r_prime = *Rotation3::from_euler_angles(2.9, 0.3, -0.4).matrix();
        let quats: Vec<[f64; 4]> = (0..30)
            .map(|k| {
                let r_burr = *Rotation3::from_axis_angle(&Vector3::z_axis(), 0.2 * f64::from(k)).matrix();
                let r_tcp = r_burr * r_prime;
                quaternion_wxyz(&(r_burr.transpose() * r_tcp))
            })
            .collect();
        let (q, spread) = mean_rotation(&quats).unwrap();
        let back: Matrix3<f64> = rotation_of(q);
        assert!((back - r_prime).abs().max() < 1e-9);
        assert!(spread < 1e-6);
    }
}
