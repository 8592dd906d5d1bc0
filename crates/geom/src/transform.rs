//! Similarity transforms of the plane: `p -> s R(theta) p + t`.

use crate::{GeomError, Point, Vector};

/// A similarity (uniform scale, rotation, translation). Rotation is counter-clockwise in
/// maths terms for positive `angle` with `y` up, which is clockwise on screen (`v` down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Uniform scale (> 0 to be invertible).
    pub scale: f64,
    /// Rotation, radians.
    pub angle: f64,
    /// Translation, applied last.
    pub translation: Vector,
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Self {
        Self { scale: 1.0, angle: 0.0, translation: Vector::zeros() }
    }

    /// Scale, then rotate, then translate.
    pub fn new(scale: f64, angle: f64, tx: f64, ty: f64) -> Self {
        Self { scale, angle, translation: Vector::new(tx, ty) }
    }

    /// Applies the transform to a point.
    #[inline]
    pub fn apply(&self, p: Point) -> Point {
        let (s, c) = self.angle.sin_cos();
        Point::new(
            self.scale * (c * p.x - s * p.y) + self.translation.x,
            self.scale * (s * p.x + c * p.y) + self.translation.y,
        )
    }

    /// Applies the transform to every point, into a new vector.
    pub fn apply_all(&self, pts: &[Point]) -> Vec<Point> {
        let mut out = pts.to_vec();
        self.apply_mut(&mut out);
        out
    }

    /// Applies the transform to every point in place (no allocation).
    pub fn apply_mut(&self, pts: &mut [Point]) {
        let (s, c) = self.angle.sin_cos();
        let (a, b) = (self.scale * c, self.scale * s);
        for p in pts {
            *p = Point::new(a * p.x - b * p.y + self.translation.x, b * p.x + a * p.y + self.translation.y);
        }
    }

    /// The inverse transform.
    pub fn try_inverse(&self) -> Result<Self, GeomError> {
        if self.scale == 0.0 || !self.scale.is_finite() {
            return Err(GeomError::NotInvertible("zero or non-finite scale"));
        }
        let inv = Self { scale: 1.0 / self.scale, angle: -self.angle, translation: Vector::zeros() };
        let t = inv.apply(Point::from(self.translation));
        Ok(Self { translation: -t.coords, ..inv })
    }

    /// `self` after `first`: `(self ∘ first)(p) = self(first(p))`.
    pub fn compose(&self, first: &Similarity) -> Self {
        let t = self.apply(Point::from(first.translation));
        Self { scale: self.scale * first.scale, angle: self.angle + first.angle, translation: t.coords }
    }
}

/// Mirrors points across the horizontal axis through `y = 0` (`y -> -y`), the left-right
/// flip of a sole in its canonical frame; reverses the orientation of a polygon.
pub fn mirror_y(pts: &mut [Point]) {
    for p in pts {
        p.y = -p.y;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_and_compose() {
        let t = Similarity::new(2.5, 0.7, 10.0, -3.0);
        let p = Point::new(1.5, -4.0);
        let back = t.try_inverse().unwrap().apply(t.apply(p));
        assert!((back - p).norm() < 1e-12);
        let u = Similarity::new(0.5, -1.1, 2.0, 8.0);
        let q = u.compose(&t).apply(p);
        assert!((q - u.apply(t.apply(p))).norm() < 1e-12);
        assert!(Similarity::new(0.0, 0.0, 0.0, 0.0).try_inverse().is_err());
    }
}
