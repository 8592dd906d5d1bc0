//! The pinhole camera over the working plane, and pixel <-> base-frame mm mappings.
//!
//! OpenCV conventions: camera `x` right, `y` down, `z` forward; distortion
//! `[k1, k2, p1, p2, k3, k4, k5, k6]` (Brown-Conrady, with OpenCV's rational radial term;
//! `k4..k6` zero for its 4- and 5-coefficient models). The camera looks straight down at the working
//! plane from `z_c_mm`, so a pixel maps to the camera point `(x, y, z_c_mm)`;
//! `t_base_cam` maps camera points to the robot base frame (Sec. IV-4 of the paper).

use crate::types::{Matrix4, Point3};
use crate::{GeomError, Point};

/// Intrinsics, distortion, plane distance and extrinsics.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal lengths and principal point, pixels.
    pub fx: f64,
    /// Vertical focal length, pixels.
    pub fy: f64,
    /// Principal point `u`.
    pub cx: f64,
    /// Principal point `v`.
    pub cy: f64,
    /// `[k1, k2, p1, p2, k3, k4, k5, k6]`, OpenCV's order.
    pub dist: [f64; 8],
    /// Distance from the camera centre to the working plane along the optical axis, mm.
    pub z_c_mm: f64,
    /// Camera frame to robot base frame, mm.
    pub t_base_cam: Matrix4,
}

impl Default for Camera {
    /// The paper's RealSense at 640x480 (fx = fy = 615, principal point at the centre),
    /// 400 mm above the plane, looking straight down; the base frame has `z` up with the
    /// working plane at `z = 0`, and the camera is 450 mm in front of the robot along
    /// base `x`, its image `u` along base `x` and `v` along base `-y`.
    fn default() -> Self {
        #[rustfmt::skip]
        let t = Matrix4::new(
            1.0,  0.0,  0.0, 450.0,
            0.0, -1.0,  0.0,   0.0,
            0.0,  0.0, -1.0, 400.0,
            0.0,  0.0,  0.0,   1.0,
        );
        Self {
            width: 640,
            height: 480,
            fx: 615.0,
            fy: 615.0,
            cx: 320.0,
            cy: 240.0,
            dist: [0.0; 8],
            z_c_mm: 400.0,
            t_base_cam: t,
        }
    }
}

/// The focal lengths a camera may have, pixels.
pub const FOCAL_RANGE_PX: (f64, f64) = (1.0, 1e6);

/// The farthest a camera or a pose may be from the robot's base (or the plane), mm: a
/// kilometre.
pub const MAX_DISTANCE_MM: f64 = 1e6;

/// The largest distortion coefficient accepted (OpenCV's fits stay within tens).
pub const MAX_DISTORTION: f64 = 1e3;

impl Camera {
    /// Checks that the parameters describe a usable camera: positive, finite and within
    /// the physical ranges above, so every mapping stays finite.
    pub fn validate(&self) -> Result<(), GeomError> {
        let bad = |m: String| Err(GeomError::InvalidCamera(m));
        if self.width == 0 || self.height == 0 {
            return bad(format!("image size {}x{}", self.width, self.height));
        }
        if self.fx.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
            || self.fy.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
        {
            return bad(format!("focal lengths must be positive (fx {}, fy {})", self.fx, self.fy));
        }
        if self.z_c_mm.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return bad(format!("z_c_mm must be positive, got {}", self.z_c_mm));
        }
        if self.dist.iter().chain(self.t_base_cam.iter()).chain([&self.cx, &self.cy]).any(|v| !v.is_finite()) {
            return bad("non-finite principal point, distortion or transform".into());
        }
        // Past these no lens or cell is built, and the mappings overflow to infinity.
        let (f_lo, f_hi) = FOCAL_RANGE_PX;
        if [self.fx, self.fy].iter().any(|f| !(f_lo..=f_hi).contains(f)) {
            return bad(format!("focal lengths must lie in {f_lo}-{f_hi} px (fx {}, fy {})", self.fx, self.fy));
        }
        let size = f64::from(self.width.max(self.height));
        if self.cx.abs().max(self.cy.abs()) > 10.0 * size {
            return bad(format!("principal point ({}, {}) is far outside the image", self.cx, self.cy));
        }
        if self.z_c_mm > MAX_DISTANCE_MM {
            return bad(format!("z_c_mm must be at most {MAX_DISTANCE_MM} mm, got {}", self.z_c_mm));
        }
        let t = self.t_base_cam.fixed_view::<3, 1>(0, 3).norm();
        if t > MAX_DISTANCE_MM {
            return bad(format!("T_base_cam's translation is {t:e} mm, past {MAX_DISTANCE_MM} mm"));
        }
        if let Some(k) = self.dist.iter().find(|k| k.abs() > MAX_DISTORTION) {
            return bad(format!("distortion coefficient {k} is past {MAX_DISTORTION} in size"));
        }
        let r = self.t_base_cam.fixed_view::<3, 3>(0, 0).into_owned();
        let err = (r.transpose() * r - nalgebra::Matrix3::identity()).abs().max();
        if err > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
            return bad("T_base_cam's rotation is not orthonormal with determinant 1".into());
        }
        let last = self.t_base_cam.row(3);
        if (last[0], last[1], last[2], last[3]) != (0.0, 0.0, 0.0, 1.0) {
            return bad("T_base_cam's last row must be [0, 0, 0, 1]".into());
        }
        Ok(())
    }

    /// Millimetres on the working plane per pixel (at the principal point, horizontally).
    pub fn mm_per_px(&self) -> f64 {
        self.z_c_mm / self.fx
    }

    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3, k4, k5, k6] = self.dist;
        let r2 = x * x + y * y;
        let radial = (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Whether the lens has distortion.
    pub fn is_distorted(&self) -> bool {
        self.dist.iter().any(|&d| d != 0.0)
    }

    /// The same camera without distortion: the pinhole an undistorted photo is taken by.
    pub fn ideal(&self) -> Camera {
        Camera { dist: [0.0; 8], ..self.clone() }
    }

    /// Where a pixel of the ideal (undistorted) image lies in the photo.
    pub fn distort_pixel(&self, ideal: Point) -> Point {
        let (x, y) = self.distort((ideal.x - self.cx) / self.fx, (ideal.y - self.cy) / self.fy);
        Point::new(self.fx * x + self.cx, self.fy * y + self.cy)
    }

    /// Where a pixel of the photo lies in the ideal image (iteratively, as
    /// [`Camera::pixel_to_cam`]).
    pub fn undistort_pixel(&self, px: Point) -> Result<Point, GeomError> {
        let p = self.pixel_to_cam(px)?;
        Ok(Point::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Camera-frame point to pixel (with distortion). `None` behind the camera.
    pub fn project(&self, p: Point3) -> Option<Point> {
        if p.z <= 0.0 {
            return None;
        }
        let (x, y) = self.distort(p.x / p.z, p.y / p.z);
        Some(Point::new(self.fx * x + self.cx, self.fy * y + self.cy))
    }

    /// Pixel to the camera-frame point on the working plane (`z = z_c_mm`), undistorting
    /// iteratively as OpenCV's `undistortPoints` does.
    pub fn pixel_to_cam(&self, px: Point) -> Result<Point3, GeomError> {
        let (xd, yd) = ((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy);
        let (mut x, mut y) = (xd, yd);
        if self.dist.iter().any(|&d| d != 0.0) {
            for _ in 0..50 {
                let (dx, dy) = self.distort(x, y);
                let (ex, ey) = (dx - xd, dy - yd);
                if ex.abs() < 1e-14 && ey.abs() < 1e-14 {
                    break;
                }
                // Fixed-point step on the residual; converges for moderate distortion.
                x -= ex;
                y -= ey;
            }
            let (dx, dy) = self.distort(x, y);
            if !((dx - xd).abs() < 1e-9 && (dy - yd).abs() < 1e-9) {
                return Err(GeomError::Unprojectable(px.x, px.y));
            }
        }
        Ok(Point3::new(x * self.z_c_mm, y * self.z_c_mm, self.z_c_mm))
    }

    /// Pixel to the robot base frame (mm), through the working plane.
    pub fn pixel_to_base(&self, px: Point) -> Result<Point3, GeomError> {
        Ok(self.t_base_cam.transform_point(&self.pixel_to_cam(px)?))
    }

    /// The working plane's up direction in the base frame: towards the camera, the
    /// camera's optical axis reversed (the plane is `z = z_c_mm` in the camera frame).
    pub fn up_base(&self) -> nalgebra::Vector3<f64> {
        -self.t_base_cam.fixed_view::<3, 1>(0, 2).into_owned()
    }

    /// Base-frame point (mm) to pixel. `None` when it is behind the camera.
    pub fn base_to_pixel(&self, p: Point3) -> Option<Point> {
        let inv = self.t_base_cam.try_inverse()?;
        self.project(inv.transform_point(&p))
    }

    /// A point on the working plane given in camera-plane millimetres `(x, y)` (camera
    /// frame, `z = z_c_mm`) to pixel.
    pub fn plane_mm_to_pixel(&self, p: Point) -> Point {
        let (x, y) = self.distort(p.x / self.z_c_mm, p.y / self.z_c_mm);
        Point::new(self.fx * x + self.cx, self.fy * y + self.cy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_camera_maps_centre_below_itself() {
        let cam = Camera::default();
        cam.validate().unwrap();
        let b = cam.pixel_to_base(Point::new(320.0, 240.0)).unwrap();
        assert!((b - Point3::new(450.0, 0.0, 0.0)).norm() < 1e-9);
        // One pixel right is z/fx mm along base x; one pixel down is along base -y.
        let r = cam.pixel_to_base(Point::new(321.0, 241.0)).unwrap();
        assert!((r.x - 450.0 - 400.0 / 615.0).abs() < 1e-9 && (r.y + 400.0 / 615.0).abs() < 1e-9);
    }

    #[test]
    fn invalid_cameras_are_refused() {
        assert!(Camera { fx: 0.0, ..Camera::default() }.validate().is_err());
        assert!(Camera { z_c_mm: f64::NAN, ..Camera::default() }.validate().is_err());
        let mut c = Camera::default();
        c.t_base_cam[(0, 0)] = 2.0;
        assert!(c.validate().is_err());
        // Finite but absurd values, whose mappings overflow (issue 40): refused.
        assert!(Camera { fx: 1e-300, ..Camera::default() }.validate().is_err());
        assert!(Camera { dist: [1e300, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], ..Camera::default() }.validate().is_err());
        assert!(Camera { cx: f64::INFINITY, ..Camera::default() }.validate().is_err());
        let mut far = Camera::default();
        far.t_base_cam[(0, 3)] = 1e308;
        assert!(far.validate().unwrap_err().to_string().contains("translation"));
        Camera::default().validate().unwrap();
    }
}
