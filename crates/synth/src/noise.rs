//! Fast deterministic noise for textures and the sensor: a hashed lattice sampled
//! bilinearly, and a per-pixel generator. Everything derives from a `u64` seed.

/// SplitMix64: a good 64-bit mix, used to derive seeds and per-pixel values.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A wrapping lattice of random values in `[0, 1]`, sampled with smooth bilinear
/// interpolation at any real coordinate (value noise). Power-of-two sized for cheap
/// wrapping.
pub struct Lattice {
    values: Vec<f32>,
}

const SIZE: usize = 256;
const OFFSET: f32 = (SIZE * 64) as f32;

impl Lattice {
    /// A lattice from a seed.
    pub fn new(seed: u64) -> Self {
        let values =
            (0..SIZE * SIZE).map(|i| (mix64(seed ^ mix64(i as u64)) >> 40) as f32 / (1u64 << 24) as f32).collect();
        Self { values }
    }

    /// Value noise at `(x, y)` in lattice cells, in `[0, 1]`.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        // Shift to positive coordinates (by a multiple of the lattice size) so that a
        // truncating cast is the floor.
        let (x, y) = (x + OFFSET, y + OFFSET);
        let (fx, fy) = ((x as i64) as f32, (y as i64) as f32);
        let (tx, ty) = (x - fx, y - fy);
        let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
        let (ix, iy) = ((fx as i64 as usize) & (SIZE - 1), (fy as i64 as usize) & (SIZE - 1));
        let (jx, jy) = ((ix + 1) & (SIZE - 1), (iy + 1) & (SIZE - 1));
        let v = &self.values;
        let a = v[iy * SIZE + ix] + (v[iy * SIZE + jx] - v[iy * SIZE + ix]) * sx;
        let b = v[jy * SIZE + ix] + (v[jy * SIZE + jx] - v[jy * SIZE + ix]) * sx;
        a + (b - a) * sy
    }

    /// Two octaves, in `[0, 1]`.
    #[inline]
    pub fn fbm2(&self, x: f32, y: f32) -> f32 {
        (self.sample(x, y) * 2.0 + self.sample(x * 2.03 + 17.0, y * 2.03 + 31.0)) / 3.0
    }
}

/// Triangular noise with unit variance from the low 32 bits of `h` (two 16-bit
/// uniforms summed): cheap sensor noise, range +-2.45.
#[inline]
pub fn triangular(h: u64) -> f32 {
    let (a, b) = ((h & 0xFFFF) as f32, ((h >> 16) & 0xFFFF) as f32);
    // (a + b) / 65535 - 1 has variance 1/6.
    ((a + b) * (1.0 / 65535.0) - 1.0) * 2.449_489_7
}

/// Approximately standard-normal noise for pixel `i` of stream `seed` (sum of four
/// uniform bytes, rescaled: variance 1, range about +-3.5).
#[inline]
pub fn gauss(seed: u64, i: u64) -> f32 {
    let h = mix64(seed ^ i.wrapping_mul(0xD6E8_FEB8_6659_FD93));
    let s = (h & 0xFFFF) + ((h >> 16) & 0xFFFF) + ((h >> 32) & 0xFFFF) + (h >> 48);
    // Mean of four U(0, 65535) is 131070; the sum's sd is 65535 * sqrt(4/12).
    (s as f32 - 131_070.0) / 37_836.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_is_bounded_and_deterministic() {
        let (a, b) = (Lattice::new(7), Lattice::new(7));
        for i in 0..1000 {
            let (x, y) = (i as f32 * 0.37 - 50.0, i as f32 * 0.11);
            let v = a.sample(x, y);
            assert!((0.0..=1.0).contains(&v));
            assert_eq!(v, b.sample(x, y));
        }
    }

    #[test]
    fn gauss_has_unit_variance() {
        let n = 100_000;
        let xs: Vec<f32> = (0..n).map(|i| gauss(3, i)).collect();
        let mean = xs.iter().sum::<f32>() / n as f32;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n as f32;
        assert!(mean.abs() < 0.02 && (var - 1.0).abs() < 0.03, "{mean} {var}");
    }
}
