//! Summed-area tables: the sum of any box of a window in four lookups.

use std::ops::{Add, Sub};

/// The sums of a `w x h` window's values over every box from its top-left corner, kept to
/// be refilled (the shadow fit fills one table again for every offset it tries).
#[derive(Debug, Clone)]
pub struct SummedArea<T> {
    w: usize,
    h: usize,
    sum: Vec<T>,
}

impl<T: Copy + Default + Add<Output = T> + Sub<Output = T>> SummedArea<T> {
    /// A table of zeros for a `w x h` window.
    pub fn new(w: usize, h: usize) -> Self {
        Self { w, h, sum: vec![T::default(); (w + 1) * (h + 1)] }
    }

    /// Fills the table with the values `row_of(y, row)` writes into each row `y`.
    pub fn fill_rows(&mut self, mut row_of: impl FnMut(usize, &mut [T])) {
        let w1 = self.w + 1;
        let mut row = vec![T::default(); self.w];
        for y in 0..self.h {
            row_of(y, &mut row);
            let mut run = T::default();
            for (x, &v) in row.iter().enumerate() {
                run = run + v;
                self.sum[(y + 1) * w1 + x + 1] = self.sum[y * w1 + x + 1] + run;
            }
        }
    }

    /// The sum over the box `[x0, x1) x [y0, y1)`, each bound clipped to the window.
    pub fn sum(&self, (x0, y0): (i64, i64), (x1, y1): (i64, i64)) -> T {
        let c = |v: i64, n: usize| v.clamp(0, n as i64) as usize;
        let (x0, x1, y0, y1) = (c(x0, self.w), c(x1, self.w), c(y0, self.h), c(y1, self.h));
        let w1 = self.w + 1;
        self.sum[y1 * w1 + x1] + self.sum[y0 * w1 + x0] - self.sum[y0 * w1 + x1] - self.sum[y1 * w1 + x0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        /// Every box's sum is the values' own sum, boxes reaching past the window
        /// included.
        #[test]
        fn box_sums_are_the_values_sums(
            w in 1usize..12,
            h in 1usize..12,
            vals in proptest::collection::vec(0u32..50, 144),
            b in proptest::array::uniform4(-3i64..15),
        ) {
            let mut t = SummedArea::<u32>::new(w, h);
            t.fill_rows(|y, row| row.copy_from_slice(&vals[y * w..(y + 1) * w]));
            let (x0, x1, y0, y1) = (b[0].min(b[1]), b[0].max(b[1]), b[2].min(b[3]), b[2].max(b[3]));
            let mut want = 0;
            for y in 0..h as i64 {
                for x in 0..w as i64 {
                    if (x0..x1).contains(&x) && (y0..y1).contains(&y) {
                        want += vals[y as usize * w + x as usize];
                    }
                }
            }
            proptest::prop_assert_eq!(t.sum((x0, y0), (x1, y1)), want);
        }
    }
}
