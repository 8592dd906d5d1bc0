//! JPEG's loss without its entropy coding: baseline JFIF colour conversion, 4:2:0
//! chroma, 8x8 DCT quantised with the standard tables at libjpeg's quality scale, and
//! back. The artefacts (blocking, ringing, chroma bleed) are a real encoder's.

const LUMA: [u16; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56, 14, 17, 22, 29, 51,
    87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92, 49, 64, 78, 87, 103, 121, 120, 101,
    72, 92, 95, 98, 112, 100, 103, 99,
];
const CHROMA: [u16; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99, 99, 47, 66, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99,
];

/// A standard table scaled to `quality` (1-100) as libjpeg's `jpeg_quality_scaling`.
fn table(base: &[u16; 64], quality: f32) -> [f32; 64] {
    let q = quality.clamp(1.0, 100.0);
    let scale = if q < 50.0 { 5000.0 / q } else { 200.0 - 2.0 * q };
    base.map(|t| ((f32::from(t) * scale + 50.0) / 100.0).floor().clamp(1.0, 255.0))
}

/// The orthonormal 8-point DCT-II matrix.
fn dct_matrix() -> [[f32; 8]; 8] {
    std::array::from_fn(|k| {
        std::array::from_fn(|n| {
            let a = if k == 0 { (1.0f32 / 8.0).sqrt() } else { (2.0f32 / 8.0).sqrt() };
            a * ((std::f32::consts::PI / 8.0) * (n as f32 + 0.5) * k as f32).cos()
        })
    })
}

/// Quantises every 8x8 block of a `w x h` plane (values centred on 0) in place.
fn quantise_plane(p: &mut [f32], w: usize, h: usize, q: &[f32; 64], m: &[[f32; 8]; 8]) {
    let mut block = [[0f32; 8]; 8];
    let mut tmp = [[0f32; 8]; 8];
    for by in (0..h).step_by(8) {
        for bx in (0..w).step_by(8) {
            // Edge blocks replicate the last row and column, as encoders pad.
            for (j, row) in block.iter_mut().enumerate() {
                for (i, v) in row.iter_mut().enumerate() {
                    *v = p[(by + j).min(h - 1) * w + (bx + i).min(w - 1)];
                }
            }
            // F = M B M^T, quantise, B = M^T F M.
            for k in 0..8 {
                for j in 0..8 {
                    tmp[k][j] = (0..8).map(|n| m[k][n] * block[n][j]).sum();
                }
            }
            for k in 0..8 {
                for l in 0..8 {
                    let f: f32 = (0..8).map(|n| tmp[k][n] * m[l][n]).sum();
                    let s = q[k * 8 + l];
                    block[k][l] = (f / s).round() * s;
                }
            }
            for n in 0..8 {
                for l in 0..8 {
                    tmp[n][l] = (0..8).map(|k| m[k][n] * block[k][l]).sum();
                }
            }
            for n in 0..8 {
                for i in 0..8 {
                    let v: f32 = (0..8).map(|l| tmp[n][l] * m[l][i]).sum();
                    let (y, x) = (by + n, bx + i);
                    if y < h && x < w {
                        p[y * w + x] = v;
                    }
                }
            }
        }
    }
}

/// Passes interleaved 8-bit RGB through JPEG's loss at `quality` (1-100).
pub fn roundtrip(rgb: &mut [u8], w: usize, h: usize, quality: f32) {
    let m = dct_matrix();
    let (ql, qc) = (table(&LUMA, quality), table(&CHROMA, quality));
    let mut luma = vec![0f32; w * h];
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let (mut cb, mut cr) = (vec![0f32; cw * ch], vec![0f32; cw * ch]);
    let mut count = vec![0f32; cw * ch];
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            let [r, g, b] = [rgb[i], rgb[i + 1], rgb[i + 2]].map(f32::from);
            luma[y * w + x] = 0.299 * r + 0.587 * g + 0.114 * b - 128.0;
            let j = (y / 2) * cw + x / 2;
            cb[j] += -0.168_736 * r - 0.331_264 * g + 0.5 * b;
            cr[j] += 0.5 * r - 0.418_688 * g - 0.081_312 * b;
            count[j] += 1.0;
        }
    }
    for ((b, r), n) in cb.iter_mut().zip(cr.iter_mut()).zip(&count) {
        *b /= n;
        *r /= n;
    }
    quantise_plane(&mut luma, w, h, &ql, &m);
    quantise_plane(&mut cb, cw, ch, &qc, &m);
    quantise_plane(&mut cr, cw, ch, &qc, &m);
    for y in 0..h {
        for x in 0..w {
            let (l, j) = (luma[y * w + x] + 128.0, (y / 2) * cw + x / 2);
            let out = [l + 1.402 * cr[j], l - 0.344_136 * cb[j] - 0.714_136 * cr[j], l + 1.772 * cb[j]];
            let i = (y * w + x) * 3;
            for c in 0..3 {
                rgb[i + c] = (out[c].clamp(0.0, 255.0) + 0.5) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quality_100_keeps_a_smooth_image_and_low_quality_blocks_it() {
        let (w, h) = (37, 21);
        let img: Vec<u8> = (0..w * h * 3).map(|i| ((i / 3 % w) * 4 + (i / 3 / w) * 3) as u8).collect();
        let mut hi = img.clone();
        roundtrip(&mut hi, w, h, 100.0);
        let err = |a: &[u8]| a.iter().zip(&img).map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs()).max().unwrap_or(0);
        assert!(err(&hi) <= 4, "{}", err(&hi));
        let mut lo = img.clone();
        roundtrip(&mut lo, w, h, 5.0);
        assert!(err(&lo) > 8, "{}", err(&lo));
    }
}
