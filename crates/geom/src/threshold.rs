//! Global thresholds of grey images: a fixed level and Otsu's (the paper's classic
//! segmenters of Sec. IV-1).

/// Luma of an RGB pixel (ITU-R BT.601, as OpenCV's `COLOR_RGB2GRAY`), rounded.
#[inline]
pub fn luma(r: u8, g: u8, b: u8) -> u8 {
    ((299 * u32::from(r) + 587 * u32::from(g) + 114 * u32::from(b) + 500) / 1000) as u8
}

/// Grey image of an interleaved RGB buffer.
pub fn rgb_to_grey(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3).map(|p| luma(p[0], p[1], p[2])).collect()
}

/// Histogram of 8-bit values.
pub fn histogram(grey: &[u8]) -> [u64; 256] {
    let mut h = [0u64; 256];
    for &g in grey {
        h[g as usize] += 1;
    }
    h
}

/// Otsu's level: the `t` maximising the between-class variance of `{<= t}` and `{> t}`
/// (OpenCV's `THRESH_OTSU` convention: pixels `> t` are the upper class).
pub fn otsu_level(hist: &[u64; 256]) -> u8 {
    let total: u64 = hist.iter().sum();
    if total == 0 {
        return 0;
    }
    let sum_all: f64 = hist.iter().enumerate().map(|(i, &c)| i as f64 * c as f64).sum();
    let (mut w0, mut sum0) = (0f64, 0f64);
    let (mut best, mut best_t) = (-1f64, 0u8);
    for (t, &c) in hist.iter().enumerate() {
        w0 += c as f64;
        sum0 += t as f64 * c as f64;
        let w1 = total as f64 - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / w1);
        let var = w0 * w1 * (m0 - m1) * (m0 - m1);
        if var > best {
            best = var;
            best_t = t as u8;
        }
    }
    best_t
}

/// Foreground mask of the pixels at or below `level` (dark objects on a light
/// background, as soles on the working plane), 0 or 1 each.
pub fn below_or_at(grey: &[u8], level: u8) -> Vec<u8> {
    grey.iter().map(|&g| u8::from(g <= level)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn otsu_splits_two_modes() {
        let mut g = vec![40u8; 300];
        g.extend(vec![200u8; 700]);
        let t = otsu_level(&histogram(&g));
        assert!((40..200).contains(&t));
        assert_eq!(below_or_at(&g, t).iter().map(|&b| b as usize).sum::<usize>(), 300);
        assert_eq!(luma(255, 255, 255), 255);
        assert_eq!(luma(0, 0, 0), 0);
    }
}
