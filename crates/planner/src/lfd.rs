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

/// The depth (camera-frame `z`, mm) of the working plane under the plan's waypoints, the
/// plane normal to the optical axis at their mean depth; `None` without waypoints. A tool
/// at work on the sole has its tip there: [`on_depth`] places it.
pub fn waypoint_depth(plan: &Plan, camera: &Camera) -> Option<f64> {
    let points: Vec<Vector3<f64>> = plan.burrs.iter().flat_map(|b| &b.waypoints).map(|w| w.p_mm).collect();
    depth_under(&points, camera)
}

/// [`waypoint_depth`] of base-frame points (mm).
fn depth_under(points: &[Vector3<f64>], camera: &Camera) -> Option<f64> {
    let inv = camera.t_base_cam.try_inverse()?;
    let (r_cb, t_cb) = (inv.fixed_view::<3, 3>(0, 0).into_owned(), inv.fixed_view::<3, 1>(0, 3).into_owned());
    if points.is_empty() {
        return None;
    }
    Some(points.iter().map(|p| (r_cb * p + t_cb).z).sum::<f64>() / points.len() as f64)
}

/// Where the camera ray of direction `ray` (camera frame) meets the plane normal to the
/// optical axis at `depth` mm; `None` where the ray does not run into it.
pub fn on_depth(depth: f64, ray: &Vector3<f64>) -> Option<Vector3<f64>> {
    (ray.z >= 1e-9 && depth > 0.0).then(|| ray * (depth / ray.z))
}

#[cfg(test)]
mod tests {
    use geom::frames::{mean_rotation, quaternion_wxyz, rotation_of};
    use nalgebra::{Matrix3, Rotation3, Vector3};

    #[test]
    fn a_ray_meets_the_working_plane_where_its_pixel_lies() {
        let cam = geom::Camera::default();
        let on = |u: f64, v: f64| cam.pixel_to_base(geom::Point::new(u, v)).unwrap().coords;
        let points = [on(100.0, 80.0), on(500.0, 300.0), on(320.0, 400.0)];
        for (u, v) in [(320.0, 240.0), (12.0, 470.0), (600.0, 30.0)] {
            let want = cam.pixel_to_cam(geom::Point::new(u, v)).unwrap().coords;
            // Any direction along the pixel's ray: the same point.
            let got = super::on_depth(super::depth_under(&points, &cam).unwrap(), &(want * 0.37)).unwrap();
            assert!((got - want).norm() < 1e-9, "{got} against {want}");
        }
        // A plane 5 mm nearer the camera (points lifted along the up direction).
        let up = cam.up_base() * 5.0;
        let lifted: Vec<_> = points.iter().map(|p| p + up).collect();
        let got = super::on_depth(super::depth_under(&lifted, &cam).unwrap(), &Vector3::new(0.0, 0.0, 1.0)).unwrap();
        assert!((got.z - (cam.z_c_mm - 5.0)).abs() < 1e-9, "{got}");
        assert!(super::depth_under(&[], &cam).is_none());
        assert!(super::on_depth(super::depth_under(&points, &cam).unwrap(), &-Vector3::z()).is_none());
    }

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
