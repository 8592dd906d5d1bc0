//! COCO run-length encoding, exactly as pycocotools' `maskApi.c` writes it: runs over
//! the mask in column-major (Fortran) order, starting with a run of zeros, compressed to
//! a string of 6-bit characters with each count after the second stored as the
//! difference to the count two places back.

use geom::Mask;

/// Uncompressed runs of a mask in column-major order, starting with background.
pub fn runs(mask: &Mask) -> Vec<u32> {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let data = mask.as_raw();
    let mut counts = Vec::new();
    let (mut current, mut run) = (0u8, 0u32);
    for x in 0..w {
        for y in 0..h {
            let v = data[y * w + x];
            if v != current {
                counts.push(run);
                run = 0;
                current = v;
            }
            run += 1;
        }
    }
    counts.push(run);
    counts
}

/// pycocotools' `rleToString`.
pub fn compress(counts: &[u32]) -> String {
    let mut s = Vec::with_capacity(counts.len() * 2);
    for i in 0..counts.len() {
        let mut x = i64::from(counts[i]);
        if i > 2 {
            x -= i64::from(counts[i - 2]);
        }
        loop {
            let mut c = (x & 0x1f) as u8;
            x >>= 5;
            let more = if c & 0x10 != 0 { x != -1 } else { x != 0 };
            if more {
                c |= 0x20;
            }
            s.push(c + 48);
            if !more {
                break;
            }
        }
    }
    // Every byte is in 48..=111, so this is ASCII.
    String::from_utf8(s).unwrap_or_default()
}

/// pycocotools' `rleFrString`; `None` for a malformed string.
pub fn decompress(s: &str) -> Option<Vec<u32>> {
    let b = s.as_bytes();
    let mut counts: Vec<u32> = Vec::new();
    let mut p = 0;
    while p < b.len() {
        let (mut x, mut k) = (0i64, 0u32);
        loop {
            let c = i64::from(b.get(p)?.checked_sub(48)?);
            if c > 63 || k > 12 {
                return None;
            }
            x |= (c & 0x1f) << (5 * k);
            let more = c & 0x20 != 0;
            p += 1;
            k += 1;
            if !more {
                if c & 0x10 != 0 {
                    x |= -1i64 << (5 * k);
                }
                break;
            }
        }
        if counts.len() > 2 {
            x += i64::from(counts[counts.len() - 2]);
        }
        counts.push(u32::try_from(x).ok()?);
    }
    Some(counts)
}

/// Compressed RLE string of a mask.
pub fn encode(mask: &Mask) -> String {
    compress(&runs(mask))
}

/// Decodes a compressed RLE string of a `width x height` mask; `None` when the string
/// is malformed or its runs do not add up to the image.
pub fn decode(s: &str, width: u32, height: u32) -> Option<Mask> {
    from_runs(&decompress(s)?, width, height)
}

/// The mask of uncompressed column-major runs (background first, as [`runs`] gives and
/// COCO's uncompressed `{"counts": [..]}` holds); `None` when they do not add up to the
/// image.
pub fn from_runs(counts: &[u32], width: u32, height: u32) -> Option<Mask> {
    let (w, h) = (width as usize, height as usize);
    if counts.iter().map(|&c| c as usize).sum::<usize>() != w * h {
        return None;
    }
    let mut mask = Mask::new(width, height);
    let data = mask.as_raw_mut();
    let mut pos = 0usize;
    for (i, &c) in counts.iter().enumerate() {
        if i % 2 == 1 {
            for j in pos..pos + c as usize {
                let (x, y) = (j / h, j % h);
                data[y * w + x] = 1;
            }
        }
        pos += c as usize;
    }
    Some(mask)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_pycocotools_string() {
        // The string pycocotools' mask.encode(np.asfortranarray(m)) gives for this mask.
        let mut m = Mask::new(4, 3);
        for (x, y) in [(0, 1), (1, 0), (1, 1), (3, 1), (3, 2)] {
            m.set(x, y, true);
        }
        // Column-major: x0: [0,1,0], x1: [1,1,0], x2: [0,0,0], x3: [0,1,1]
        assert_eq!(runs(&m), vec![1, 1, 1, 2, 5, 2]);
        let s = encode(&m);
        assert_eq!(s, "111140");
        assert_eq!(decompress(&s).unwrap(), runs(&m));
        assert_eq!(decode(&s, 4, 3).unwrap(), m);
    }

    #[test]
    fn large_counts_and_negative_deltas_round_trip() {
        let counts = vec![100_000, 3, 7, 1, 250_000, 2, 0, 40];
        let s = compress(&counts);
        assert_eq!(decompress(&s).unwrap(), counts);
        assert!(decompress("~~~~~~~~~~~~~~~~").is_none());
        assert!(decode(&compress(&[5]), 2, 2).is_none());
    }
}
