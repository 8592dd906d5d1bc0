//! Classic segmentation of a top-view image (Sec. IV-1): simple global, Otsu and
//! adaptive (local mean) thresholding, and the mask clean-up.
//!
//! The sole is taken to be whichever class of the threshold does *not* dominate the
//! image border (a sole never touches the border in a valid photo), so a light sole on a
//! dark plane segments as well as a dark one on a light plane.

use geom::{Mask, morph, threshold};

/// A classic segmenter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Segmenter {
    /// A fixed grey level (127, as in the paper's Table II).
    Simple(u8),
    /// Otsu's global level.
    Otsu,
    /// Local mean over a square `block` (odd, pixels) minus `c`.
    Adaptive {
        /// Window side, pixels.
        block: u32,
        /// Offset below the local mean, grey levels.
        c: f32,
    },
}

impl Segmenter {
    /// The CLI names: `simple`, `otsu`, `adaptive`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "simple" => Some(Self::Simple(127)),
            "otsu" => Some(Self::Otsu),
            "adaptive" => Some(Self::Adaptive { block: 101, c: 10.0 }),
            _ => None,
        }
    }

    /// The raw foreground of a grey image, before clean-up.
    pub fn raw(&self, grey: &[u8], width: u32, height: u32) -> Mask {
        let dark = match *self {
            Self::Simple(level) => threshold::below_or_at(grey, level),
            Self::Otsu => threshold::below_or_at(grey, threshold::otsu_level(&threshold::histogram(grey))),
            Self::Adaptive { block, c } => adaptive_dark(grey, width, height, block, c),
        };
        let mut m = Mask::from_raw(width, height, dark).unwrap_or_else(|_| Mask::new(width, height));
        // The fixed level stays the paper's naive baseline: dark is the sole, whatever
        // the light does to the plane.
        if !matches!(self, Self::Simple(_)) && border_share(&m) > 0.5 {
            // The dark class is the background: the sole is the light one.
            let inv: Vec<u8> = match *self {
                Self::Adaptive { block, c } => {
                    adaptive_dark(&grey.iter().map(|g| 255 - g).collect::<Vec<_>>(), width, height, block, c)
                }
                _ => m.as_raw().iter().map(|&b| 1 - b).collect(),
            };
            m = Mask::from_raw(width, height, inv).unwrap_or_else(|_| Mask::new(width, height));
        }
        m
    }

    /// Segments and cleans up: the mask of the sole.
    pub fn segment(&self, grey: &[u8], width: u32, height: u32) -> Mask {
        clean_up(&self.raw(grey, width, height))
    }
}

/// Share of border pixels that are foreground.
fn border_share(m: &Mask) -> f64 {
    let (w, h) = (i64::from(m.width()), i64::from(m.height()));
    let mut on = 0usize;
    let mut all = 0usize;
    for x in 0..w {
        for y in [0, h - 1] {
            on += usize::from(m.get(x, y));
            all += 1;
        }
    }
    for y in 1..h - 1 {
        for x in [0, w - 1] {
            on += usize::from(m.get(x, y));
            all += 1;
        }
    }
    on as f64 / all.max(1) as f64
}

/// Pixels darker than their local mean by more than `c` (an integral image, so any
/// window costs the same).
fn adaptive_dark(grey: &[u8], width: u32, height: u32, block: u32, c: f32) -> Vec<u8> {
    let (w, h) = (width as usize, height as usize);
    let mut integral = vec![0u64; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0u64;
        for x in 0..w {
            row += u64::from(grey[y * w + x]);
            integral[(y + 1) * (w + 1) + x + 1] = integral[y * (w + 1) + x + 1] + row;
        }
    }
    let r = (block / 2) as usize;
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let sum = integral[y1 * (w + 1) + x1] + integral[y0 * (w + 1) + x0]
                - integral[y0 * (w + 1) + x1]
                - integral[y1 * (w + 1) + x0];
            let mean = sum as f32 / ((y1 - y0) * (x1 - x0)) as f32;
            out[y * w + x] = u8::from(f32::from(grey[y * w + x]) < mean - c);
        }
    }
    out
}

/// The paper's clean-up: isolated pixels filled (a 3x3 closing: dilation, then erosion
/// so the outline does not grow), the largest connected component kept, holes filled.
pub fn clean_up(m: &Mask) -> Mask {
    morph::fill_holes(&morph::largest_component(&morph::close_square(m, 1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polarity_follows_the_border() {
        let (w, h) = (40u32, 30u32);
        let mut dark_on_light = vec![200u8; (w * h) as usize];
        for y in 10..20 {
            for x in 10..30 {
                dark_on_light[(y * w + x) as usize] = 40;
            }
        }
        let light_on_dark: Vec<u8> = dark_on_light.iter().map(|g| 255 - g).collect();
        for s in [Segmenter::Simple(127), Segmenter::Otsu, Segmenter::Adaptive { block: 31, c: 5.0 }] {
            let images: &[&Vec<u8>] =
                if s == Segmenter::Simple(127) { &[&dark_on_light] } else { &[&dark_on_light, &light_on_dark] };
            for img in images {
                let m = s.segment(img, w, h);
                assert_eq!(m.bounds(), Some([10, 10, 29, 19]), "{s:?}");
            }
        }
        assert_eq!(Segmenter::from_name("otsu"), Some(Segmenter::Otsu));
        assert_eq!(Segmenter::from_name("x"), None);
    }
}
