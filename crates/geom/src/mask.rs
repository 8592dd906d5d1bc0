//! Binary masks: one byte a pixel, 0 or 1, row-major.

use crate::{GeomError, Point};

/// A binary image. Pixel `(x, y)` is foreground when its byte is non-zero.
#[derive(Clone, PartialEq, Eq)]
pub struct Mask {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl std::fmt::Debug for Mask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Mask({}x{}, {} on)", self.width, self.height, self.area())
    }
}

impl Mask {
    /// An all-background mask.
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, data: vec![0; width as usize * height as usize] }
    }

    /// A mask from row-major bytes; any non-zero byte is foreground (stored as 1).
    pub fn from_raw(width: u32, height: u32, mut data: Vec<u8>) -> Result<Self, GeomError> {
        if data.len() != width as usize * height as usize {
            return Err(GeomError::BadBuffer { len: data.len(), width, height });
        }
        for b in &mut data {
            *b = u8::from(*b != 0);
        }
        Ok(Self { width, height, data })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The bytes, row-major, 0 or 1.
    pub fn as_raw(&self) -> &[u8] {
        &self.data
    }

    /// Mutable bytes; callers keep them 0 or 1.
    pub fn as_raw_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// Whether `(x, y)` is foreground; outside the image is background.
    #[inline]
    pub fn get(&self, x: i64, y: i64) -> bool {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return false;
        }
        self.data[y as usize * self.width as usize + x as usize] != 0
    }

    /// Sets `(x, y)`; panics when out of bounds.
    #[inline]
    pub fn set(&mut self, x: u32, y: u32, on: bool) {
        let w = self.width as usize;
        self.data[y as usize * w + x as usize] = u8::from(on);
    }

    /// Number of foreground pixels.
    pub fn area(&self) -> u64 {
        self.data.iter().map(|&b| u64::from(b)).sum()
    }

    /// Mean of the foreground pixel centres.
    pub fn centroid(&self) -> Result<Point, GeomError> {
        let (mut n, mut sx, mut sy) = (0u64, 0f64, 0f64);
        for (y, row) in self.data.chunks_exact(self.width.max(1) as usize).enumerate() {
            let mut row_n = 0u64;
            let mut row_sx = 0u64;
            for (x, &b) in row.iter().enumerate() {
                if b != 0 {
                    row_n += 1;
                    row_sx += x as u64;
                }
            }
            n += row_n;
            sx += row_sx as f64;
            sy += (row_n * y as u64) as f64;
        }
        if n == 0 {
            return Err(GeomError::EmptyMask);
        }
        Ok(Point::new(sx / n as f64, sy / n as f64))
    }

    /// Bounding box of the foreground as `[x_min, y_min, x_max, y_max]`, inclusive.
    pub fn bounds(&self) -> Option<[u32; 4]> {
        let w = self.width as usize;
        if w == 0 {
            return None;
        }
        let rows: Vec<&[u8]> = self.data.chunks_exact(w).collect();
        let y0 = rows.iter().position(|r| r.iter().any(|&v| v != 0))?;
        let y1 = rows.iter().rposition(|r| r.iter().any(|&v| v != 0))?;
        let (mut x0, mut x1) = (w, 0);
        for r in &rows[y0..=y1] {
            if let Some(a) = r[..x0.min(w)].iter().position(|&v| v != 0) {
                x0 = a;
            }
            if let Some(b) = r[x1..].iter().rposition(|&v| v != 0) {
                x1 = x1.max(x1 + b);
            }
        }
        Some([x0 as u32, y0 as u32, x1 as u32, y1 as u32])
    }

    fn zip_with(&self, other: &Mask, f: impl Fn(u8, u8) -> u8) -> Mask {
        assert_eq!((self.width, self.height), (other.width, other.height), "mask sizes differ");
        let data = self.data.iter().zip(&other.data).map(|(&a, &b)| f(a, b)).collect();
        Mask { width: self.width, height: self.height, data }
    }

    /// Pixel-wise AND. Panics when the sizes differ.
    pub fn and(&self, other: &Mask) -> Mask {
        self.zip_with(other, |a, b| a & b)
    }

    /// Pixel-wise OR. Panics when the sizes differ.
    pub fn or(&self, other: &Mask) -> Mask {
        self.zip_with(other, |a, b| a | b)
    }

    /// Pixel-wise XOR. Panics when the sizes differ.
    pub fn xor(&self, other: &Mask) -> Mask {
        self.zip_with(other, |a, b| a ^ b)
    }

    /// Pixels of `self` that are not in `other`. Panics when the sizes differ.
    pub fn and_not(&self, other: &Mask) -> Mask {
        self.zip_with(other, |a, b| a & (b ^ 1))
    }

    /// Intersection over union; 1 when both are empty. Panics when the sizes differ.
    pub fn iou(&self, other: &Mask) -> f64 {
        assert_eq!((self.width, self.height), (other.width, other.height), "mask sizes differ");
        let (mut inter, mut union) = (0u64, 0u64);
        for (&a, &b) in self.data.iter().zip(&other.data) {
            inter += u64::from(a & b);
            union += u64::from(a | b);
        }
        if union == 0 { 1.0 } else { inter as f64 / union as f64 }
    }

    /// Clears a disc (centre and radius in pixels): pixels whose centre lies within `r`.
    pub fn clear_disc(&mut self, c: Point, r: f64) {
        for_disc(self.width, self.height, c, r, |x, y| self.set(x, y, false));
    }

    /// Sets a disc (centre and radius in pixels): pixels whose centre lies within `r`.
    pub fn fill_disc(&mut self, c: Point, r: f64) {
        for_disc(self.width, self.height, c, r, |x, y| self.set(x, y, true));
    }
}

/// Calls `f` for every in-image pixel whose centre is within distance `r` of `c`.
pub fn for_disc(width: u32, height: u32, c: Point, r: f64, mut f: impl FnMut(u32, u32)) {
    if r < 0.0 || width == 0 || height == 0 {
        return;
    }
    let y0 = (c.y - r).ceil().max(0.0) as i64;
    let y1 = (c.y + r).floor().min(f64::from(height) - 1.0) as i64;
    for y in y0..=y1 {
        let dy = y as f64 - c.y;
        let half = (r * r - dy * dy).max(0.0).sqrt();
        let x0 = (c.x - half).ceil().max(0.0) as i64;
        let x1 = (c.x + half).floor().min(f64::from(width) - 1.0) as i64;
        for x in x0..=x1 {
            f(x as u32, y as u32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_ops_and_iou() {
        let mut a = Mask::new(4, 3);
        let mut b = Mask::new(4, 3);
        a.set(0, 0, true);
        a.set(1, 0, true);
        b.set(1, 0, true);
        b.set(2, 2, true);
        assert_eq!(a.and(&b).area(), 1);
        assert_eq!(a.or(&b).area(), 3);
        assert_eq!(a.xor(&b).area(), 2);
        assert_eq!(a.and_not(&b).area(), 1);
        assert!((a.iou(&b) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(a.bounds(), Some([0, 0, 1, 0]));
        assert_eq!(a.centroid().unwrap(), Point::new(0.5, 0.0));
        assert_eq!(Mask::new(2, 2).centroid(), Err(GeomError::EmptyMask));
    }

    #[test]
    fn from_raw_checks_length_and_binarises() {
        assert!(Mask::from_raw(2, 2, vec![0; 3]).is_err());
        let m = Mask::from_raw(2, 1, vec![0, 255]).unwrap();
        assert_eq!(m.as_raw(), &[0, 1]);
    }

    #[test]
    fn disc_counts_centres() {
        let mut m = Mask::new(11, 11);
        m.fill_disc(Point::new(5.0, 5.0), 1.0);
        assert_eq!(m.area(), 5); // centre and its four neighbours at distance exactly 1
        m.clear_disc(Point::new(5.0, 5.0), 0.5);
        assert_eq!(m.area(), 4);
    }
}
