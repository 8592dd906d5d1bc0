//! `camera.json`: intrinsics, distortion, plane distance and either the fixed
//! `T_base_cam` or the hand-eye `T_flange_cam` (`DESIGN.md`, "Frames and units").

use crate::FormatError;
use geom::Camera;
use geom::types::Matrix4;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The file as written on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFile {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    #[serde(rename = "K")]
    pub k: [[f64; 3]; 3],
    /// `[k1, k2, p1, p2]`, `[k1, k2, p1, p2, k3]` or `[k1, k2, p1, p2, k3, k4, k5, k6]`
    /// (OpenCV's 4-, 5- and 8-coefficient models); written with 5 unless `k4..k6` are set.
    pub dist: Vec<f64>,
    /// Camera-to-plane distance, mm.
    pub z_c_mm: f64,
    /// Camera to robot base (a fixed camera).
    #[serde(rename = "T_base_cam", default, skip_serializing_if = "Option::is_none")]
    pub t_base_cam: Option<[[f64; 4]; 4]>,
    /// Camera to flange (a camera on the robot's flange, as in the paper).
    #[serde(rename = "T_flange_cam", default, skip_serializing_if = "Option::is_none")]
    pub t_flange_cam: Option<[[f64; 4]; 4]>,
}

fn to_matrix(m: &[[f64; 4]; 4]) -> Matrix4 {
    Matrix4::from_fn(|r, c| m[r][c])
}

fn from_matrix(m: &Matrix4) -> [[f64; 4]; 4] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

impl CameraFile {
    /// The file for a camera with a fixed `T_base_cam`.
    pub fn from_camera(cam: &Camera) -> Self {
        Self {
            width: cam.width,
            height: cam.height,
            k: [[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]],
            dist: if cam.dist[5..].iter().all(|&k| k == 0.0) { cam.dist[..5].to_vec() } else { cam.dist.to_vec() },
            z_c_mm: cam.z_c_mm,
            t_base_cam: Some(from_matrix(&cam.t_base_cam)),
            t_flange_cam: None,
        }
    }

    /// The camera, validated. A file with `T_flange_cam` needs the flange's pose in the
    /// base frame when the photo was taken (`plan --flange-pose`); `path` names the file
    /// in errors.
    pub fn to_camera(&self, path: &Path, flange_pose: Option<&Matrix4>) -> Result<Camera, FormatError> {
        let bad = |m: String| FormatError::invalid(path, m);
        let k = self.k;
        if k[0][1] != 0.0 || k[1][0] != 0.0 || k[2] != [0.0, 0.0, 1.0] {
            return Err(bad("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]".into()));
        }
        let mut dist = [0.0; 8];
        match self.dist.len() {
            4 | 5 | 8 => dist[..self.dist.len()].copy_from_slice(&self.dist),
            n => return Err(bad(format!("dist has {n} coefficients; OpenCV's models have 4, 5 or 8"))),
        }
        let t_base_cam = match (&self.t_base_cam, &self.t_flange_cam, flange_pose) {
            (Some(_), Some(_), _) => {
                return Err(bad("give either T_base_cam or T_flange_cam, not both".into()));
            }
            (Some(t), None, _) => to_matrix(t),
            (None, Some(t), Some(flange)) => flange * to_matrix(t),
            (None, Some(_), None) => {
                return Err(bad("the camera is on the flange (T_flange_cam): the flange pose is needed too".into()));
            }
            (None, None, _) => return Err(bad("missing T_base_cam (or T_flange_cam)".into())),
        };
        let cam = Camera {
            width: self.width,
            height: self.height,
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
            dist,
            z_c_mm: self.z_c_mm,
            t_base_cam,
        };
        cam.validate().map_err(|e| bad(e.to_string()))?;
        Ok(cam)
    }
}

/// Reads and validates `camera.json` with a fixed camera (or a flange camera and pose).
pub fn read_camera(path: &Path, flange_pose: Option<&Matrix4>) -> Result<Camera, FormatError> {
    crate::io::read_json::<CameraFile>(path)?.to_camera(path, flange_pose)
}

/// Writes `camera.json` for a fixed camera, atomically.
pub fn write_camera(path: &Path, cam: &Camera) -> Result<(), FormatError> {
    crate::io::write_json(path, &CameraFile::from_camera(cam))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camera.json");
        write_camera(&p, &Camera::default()).unwrap();
        assert_eq!(read_camera(&p, None).unwrap(), Camera::default());
        let mut f = CameraFile::from_camera(&Camera::default());
        f.t_flange_cam = f.t_base_cam.take();
        let e = f.to_camera(&p, None).unwrap_err().to_string();
        assert!(e.contains("camera.json") && e.contains("flange pose"), "{e}");
        let pose = Matrix4::identity();
        assert_eq!(f.to_camera(&p, Some(&pose)).unwrap(), Camera::default());
        // 4 and 8 coefficients read; 8 written back as 8, 5 as 5; 6 refused by name.
        let mut g = CameraFile::from_camera(&Camera::default());
        assert_eq!(g.dist.len(), 5);
        g.dist = vec![0.1, -0.2, 0.001, 0.002];
        assert_eq!(g.to_camera(&p, None).unwrap().dist, [0.1, -0.2, 0.001, 0.002, 0.0, 0.0, 0.0, 0.0]);
        g.dist = vec![0.1, -0.2, 0.001, 0.002, 0.03, 0.01, 0.0, 0.0];
        let rational = g.to_camera(&p, None).unwrap();
        assert_eq!(CameraFile::from_camera(&rational).dist.len(), 8);
        g.dist = vec![0.0; 6];
        let e = g.to_camera(&p, None).unwrap_err().to_string();
        assert!(e.contains("camera.json") && e.contains("6 coefficients"), "{e}");
        std::fs::write(&p, "{\"width\": 640}").unwrap();
        assert!(read_camera(&p, None).unwrap_err().to_string().contains("camera.json"));
    }
}
