//! Lens distortion as an image warp: a photo of a distorted camera becomes the photo its
//! ideal pinhole would take (as OpenCV's `initUndistortRectifyMap` + `remap`), and back.
//! The planner undistorts a photo before anything reads it, so the templates, the
//! network and every millimetre work on pinhole geometry; gen-soles renders the ideal
//! image and distorts it.

use crate::{Camera, GeomError, Mask, Point};

/// A camera with distortion and the warp that undistorts its photos.
#[derive(Debug, Clone, PartialEq)]
pub struct Lens {
    /// The camera as calibrated, distortion included.
    pub camera: Camera,
    /// Its photos to its ideal pinhole's images ([`Remap::undistort`]).
    pub undistort: Remap,
}

impl Lens {
    /// The lens of `camera`.
    pub fn new(camera: &Camera) -> Self {
        Self { camera: camera.clone(), undistort: Remap::undistort(camera) }
    }
}

/// For each pixel of a `width x height` output image, where to read the source image
/// (its pixel coordinates; outside it, the nearest edge pixel is read).
#[derive(Debug, Clone, PartialEq)]
pub struct Remap {
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
    map: Vec<[f32; 2]>,
}

impl Remap {
    /// The warp that undistorts `camera`'s photos: output pixel `u` of the ideal image
    /// reads the photo at `distort(u)` (one evaluation a pixel).
    pub fn undistort(camera: &Camera) -> Self {
        match Self::from_fn(camera, |p| Ok::<_, std::convert::Infallible>(camera.distort_pixel(p))) {
            Ok(m) => m,
            Err(never) => match never {},
        }
    }

    /// The warp that distorts ideal images into `camera`'s photos: output pixel `u` of
    /// the photo reads the ideal image at `undistort(u)`. An error if a pixel of the
    /// photo cannot be undistorted (a lens past what its coefficients model).
    pub fn distort(camera: &Camera) -> Result<Self, GeomError> {
        Self::from_fn(camera, |p| camera.undistort_pixel(p))
    }

    fn from_fn<E>(camera: &Camera, f: impl Fn(Point) -> Result<Point, E>) -> Result<Self, E> {
        let (w, h) = (camera.width, camera.height);
        let mut map = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h {
            for x in 0..w {
                let s = f(Point::new(f64::from(x), f64::from(y)))?;
                map.push([s.x as f32, s.y as f32]);
            }
        }
        Ok(Self { width: w, height: h, map })
    }

    /// Warps an interleaved image of `channels` values a pixel (bilinear).
    pub fn image(&self, src: &[u8], channels: usize) -> Vec<u8> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut out = vec![0u8; w * h * channels];
        let at = |x: i64, y: i64, c: usize| -> f32 {
            let (x, y) = (x.clamp(0, w as i64 - 1) as usize, y.clamp(0, h as i64 - 1) as usize);
            f32::from(src[(y * w + x) * channels + c])
        };
        for (i, &[sx, sy]) in self.map.iter().enumerate() {
            let (x0, y0) = (sx.floor(), sy.floor());
            let (fx, fy) = (sx - x0, sy - y0);
            let (x0, y0) = (x0 as i64, y0 as i64);
            for c in 0..channels {
                let top = at(x0, y0, c) * (1.0 - fx) + at(x0 + 1, y0, c) * fx;
                let bottom = at(x0, y0 + 1, c) * (1.0 - fx) + at(x0 + 1, y0 + 1, c) * fx;
                out[i * channels + c] = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
            }
        }
        out
    }

    /// Warps a mask (the nearest source pixel; outside the source, off).
    pub fn mask(&self, src: &Mask) -> Mask {
        let mut out = Mask::new(self.width, self.height);
        for (i, &[sx, sy]) in self.map.iter().enumerate() {
            if src.get(sx.round() as i64, sy.round() as i64) {
                out.as_raw_mut()[i] = 1;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn barrel() -> Camera {
        Camera { dist: [-0.25, 0.08, 0.001, -0.001, 0.0, 0.0, 0.0, 0.0], ..Camera::default() }
    }

    #[test]
    fn an_ideal_camera_s_warp_is_the_identity() {
        let cam = Camera::default();
        let rgb: Vec<u8> = (0..640 * 480 * 3).map(|i| (i % 251) as u8).collect();
        assert_eq!(Remap::undistort(&cam).image(&rgb, 3), rgb);
        assert_eq!(Remap::distort(&cam).unwrap().image(&rgb, 3), rgb);
    }

    #[test]
    fn distorting_then_undistorting_gives_the_ideal_disc_back() {
        let cam = barrel();
        let mut ideal = Mask::new(640, 480);
        ideal.fill_disc(Point::new(500.0, 120.0), 60.0);
        let photo = Remap::distort(&cam).unwrap().mask(&ideal);
        // Barrel distortion pulls a disc near the corner towards the centre.
        let [x0, y0, x1, y1] = photo.bounds().unwrap();
        let c = Point::new(f64::from(x0 + x1) / 2.0, f64::from(y0 + y1) / 2.0);
        assert!(c.x < 497.0 && c.y > 122.0, "{c}");
        let back = Remap::undistort(&cam).mask(&photo);
        let (a, b) = (back.and_not(&ideal).area(), ideal.and_not(&back).area());
        assert!(a + b < ideal.area() / 40, "{a} + {b} of {}", ideal.area());
        // A pixel's round trip.
        let p = Point::new(600.0, 40.0);
        assert!((cam.undistort_pixel(cam.distort_pixel(p)).unwrap() - p).norm() < 1e-6);
    }
}
