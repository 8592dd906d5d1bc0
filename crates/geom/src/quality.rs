//! How well a mask's outline sits on the photo's edges: a quality estimate of a mask
//! that needs no truth, for the confidence a segmenter reports.
//!
//! A sole's edge against the plane is a step, blurred by the lens only, all the way
//! round, however the light and its shadow change the two colours. Where a mask keeps a
//! band of soft drop shadow of the sole's colour, its outline ends on the shadow's
//! ramp, a few pixels wide, instead; where it cuts across the plane, on no edge at all.
//! [`sharpness`] measures each outline pixel's edge strength against the local contrast
//! of sole and plane round it (so the shadow's side of a sound mask, where the darkened
//! plane makes the edge weaker, still counts as sharp), and [`edge_support`] is the
//! share of the outline at [`MIN_SHARPNESS`] or more.

use crate::mask::Mask;
use crate::watershed::{Outline, sobel};

/// An outline pixel is on a sharp edge when its edge strength is at least this many
/// times the local contrast of sole and plane.
pub const MIN_SHARPNESS: f64 = 1.5;
/// The local colours ([`crate::watershed::Outline::local_colours`]: the means of the
/// pixels at least 3 px inside the outline and at least 3 px outside it) within this
/// radius (chessboard) of the outline pixel.
const LOCAL_PX: usize = 4;
/// Under this local contrast (grey levels, the channels' differences in quadrature) no
/// edge is told from the noise: the pixel is on a weak edge.
const MIN_CONTRAST: f64 = 10.0;

/// The sharpness of each outline pixel of `mask` (its pixels with an 8-neighbour
/// outside) on `image` (`channels` interleaved bytes a pixel, the mask's size): the
/// colour Sobel magnitude of [`crate::watershed::sobel`], the strongest within its 3 x 3
/// (an outline a pixel off the ridge still counts), over the local contrast of sole and
/// plane ([`LOCAL_PX`]); 0 where that contrast is under [`MIN_CONTRAST`]. A step between
/// two colours has a Sobel magnitude of 4 times their difference, a little less through
/// the lens blur; a ramp `2r + 1` px wide (a soft shadow's edge) about `8 / (2r + 1)`
/// times. Outline pixels within [`LOCAL_PX`] of the photo's border, or without a core
/// pixel of either side round them, are not measured. `None` for an image of another
/// size, no channels or more than 4, or an empty mask.
pub fn sharpness(image: &[u8], channels: usize, mask: &Mask) -> Option<Vec<f64>> {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    if channels == 0 || channels > 4 || image.len() != w * h * channels {
        return None;
    }
    let o = Outline::new(image, channels, mask, LOCAL_PX + 3)?;
    // Squared colour Sobel magnitude summed over the channels (at most 2 x 1020^2 a
    // channel, so 4 stay far under the u32::MAX that marks a pixel not yet measured),
    // measured only round the outline; image coordinates.
    let grad = |x: usize, y: usize| -> u32 {
        (0..channels)
            .map(|c| {
                let (gx, gy) = sobel(|x, y| i32::from(image[(y * w + x) * channels + c]), x, y);
                (gx * gx + gy * gy) as u32
            })
            .sum()
    };
    let mut memo = vec![u32::MAX; o.ww * o.wh];
    let mut out = Vec::new();
    let r = LOCAL_PX;
    // Window rows and columns whose image pixels are at least r from the border.
    let (ya, yb) = (r.saturating_sub(o.y0), h.saturating_sub(r).saturating_sub(o.y0).min(o.wh));
    let (xa, xb) = (r.saturating_sub(o.x0), w.saturating_sub(r).saturating_sub(o.x0).min(o.ww));
    for y in ya..yb {
        for x in xa..xb {
            if !o.is_sole(x, y) || !o.on_outline(x, y) {
                continue;
            }
            let Some((sole, plane)) = o.local_colours(x, y, r) else { continue };
            let contrast = (0..channels).map(|c| f64::from(sole[c] - plane[c]).powi(2)).sum::<f64>().sqrt();
            if contrast < MIN_CONTRAST {
                out.push(0.0);
                continue;
            }
            let mut m = 0;
            for v in y - 1..=y + 1 {
                for u in x - 1..=x + 1 {
                    let k = v * o.ww + u;
                    if memo[k] == u32::MAX {
                        memo[k] = grad(u + o.x0, v + o.y0);
                    }
                    m = m.max(memo[k]);
                }
            }
            out.push(f64::from(m).sqrt() / contrast);
        }
    }
    Some(out)
}

/// The share, 0 to 1, of the outline of `mask` on `image` that lies on a sharp edge:
/// [`sharpness`] at least [`MIN_SHARPNESS`]. `None` where [`sharpness`] is, or where no
/// outline pixel is measured.
pub fn edge_support(image: &[u8], channels: usize, mask: &Mask) -> Option<f64> {
    let s = sharpness(image, channels, mask)?;
    if s.is_empty() {
        return None;
    }
    Some(s.iter().filter(|&&v| v >= MIN_SHARPNESS).count() as f64 / s.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Point;

    /// A grey photo: 200 inside the disc, 60 outside, and over the angles `arc` (radians)
    /// a ramp `soft` px wide from the disc's edge outward, to whose middle the mask there
    /// reaches, as a mask keeping a band of soft shadow of the sole's colour does.
    fn scene(soft: f64, arc: (f64, f64)) -> (Vec<u8>, Mask) {
        let (w, h) = (120u32, 100u32);
        let c = Point::new(60.0, 50.0);
        let r = 30.0;
        let mut img = vec![0u8; (w * h) as usize];
        let mut mask = Mask::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (f64::from(x) - c.x, f64::from(y) - c.y);
                let d = (dx * dx + dy * dy).sqrt();
                let a = dy.atan2(dx);
                let in_arc = a >= arc.0 && a < arc.1;
                let v = if d <= r {
                    200.0
                } else if in_arc && d <= r + soft {
                    200.0 - 140.0 * (d - r) / soft
                } else {
                    60.0
                };
                img[(y * w + x) as usize] = v as u8;
                let reach = if in_arc { r + soft / 2.0 } else { r };
                mask.set(x, y, d <= reach);
            }
        }
        (img, mask)
    }

    #[test]
    fn an_outline_on_a_sharp_edge_is_fully_supported() {
        let (img, mask) = scene(1.0, (0.0, 0.0));
        assert_eq!(edge_support(&img, 1, &mask), Some(1.0));
    }

    #[test]
    fn a_stretch_of_outline_on_a_soft_ramp_is_weak() {
        // A quarter of the outline ends in the middle of a 12 px ramp: its gradient is a
        // twelfth of the step's, its local contrast about two thirds.
        let (img, mask) = scene(12.0, (0.0, std::f64::consts::FRAC_PI_2));
        let quarter = edge_support(&img, 1, &mask).unwrap();
        assert!((0.65..0.85).contains(&quarter), "{quarter}");
        // The share follows the stretch's length, whatever the rest of the outline does.
        let (img, mask) = scene(12.0, (0.0, std::f64::consts::FRAC_PI_4));
        let eighth = edge_support(&img, 1, &mask).unwrap();
        let (img, mask) = scene(12.0, (0.0, std::f64::consts::PI));
        let half = edge_support(&img, 1, &mask).unwrap();
        assert!(half < 0.6 && quarter < eighth && eighth < 0.95, "{half} {quarter} {eighth}");
        // A ramp of 3 px is still an edge (the lens blur's own width).
        let (img, mask) = scene(3.0, (0.0, std::f64::consts::PI));
        assert!(edge_support(&img, 1, &mask).unwrap() > 0.95);
    }

    #[test]
    fn the_colour_channels_count_together() {
        // Grey levels alike, but the sole is red and the plane blue: an edge in colour.
        let (w, h) = (60u32, 60u32);
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        let mut mask = Mask::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let inside = (15..45).contains(&x) && (15..45).contains(&y);
                mask.set(x, y, inside);
                let i = ((y * w + x) * 3) as usize;
                rgb[i..i + 3].copy_from_slice(if inside { &[180, 60, 60] } else { &[60, 60, 180] });
            }
        }
        assert_eq!(edge_support(&rgb, 3, &mask), Some(1.0));
        // Half the square's outline moved 6 px out onto the flat plane: weak there.
        let mut grown = mask.clone();
        for y in 15..45 {
            for x in 45..51 {
                grown.set(x, y, true);
            }
        }
        let s = edge_support(&rgb, 3, &grown).unwrap();
        assert!(s < 0.85, "{s}");
    }

    #[test]
    fn degenerate_input_has_no_support() {
        let (img, mask) = scene(1.0, (0.0, 0.0));
        assert_eq!(edge_support(&img, 1, &Mask::new(120, 100)), None);
        assert_eq!(edge_support(&img[1..], 1, &mask), None);
        assert_eq!(edge_support(&img, 0, &mask), None);
        let five = vec![0u8; 120 * 100 * 5];
        assert_eq!(edge_support(&five, 5, &mask), None);
        // The whole photo: its outline is all on the border.
        let full = Mask::from_raw(120, 100, vec![1; 120 * 100]).unwrap();
        assert_eq!(edge_support(&img, 1, &full), None);
    }
}
