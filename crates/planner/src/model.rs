//! The learned segmenter (the Detectron-2 role): the sole's mask, class, KP1 and KP2
//! from the segmentation checkpoint. The checkpoint is loaded with Burn (no autodiff)
//! and run as plain-Rust layers ([`models::seg::SegCpu`], direct convolutions: about
//! three times Burn's CPU backend on this network's few channels).
//!
//! One sole a photo is the paper's setting. The network predicts one mask for the whole
//! image; its connected regions are then read as [`crate::template::single_sole`] reads
//! a thresholded mask: no region of sole size is [`PlanError::NoSole`], two regions of
//! sole size are [`PlanError::SeveralSoles`], and small specks are dropped.

use crate::PlanError;
use geom::{Mask, Point};
use models::cpu::Planes;
use models::seg::{SegConfig, SegCpu};
use std::path::Path;

/// A loaded segmentation checkpoint.
#[derive(Debug)]
pub struct SegModel {
    config: SegConfig,
    /// The network as plain-Rust layers ([`models::cpu`]).
    net: SegCpu,
}

/// What the model says of one photo.
#[derive(Debug, Clone)]
pub struct SegPrediction {
    /// The raw mask (logit above the checkpoint's calibrated threshold), before the
    /// one-sole clean-up.
    pub raw: Mask,
    /// Per-pixel mask logits, row-major (the sole's probability is their sigmoid).
    pub logits: Vec<f32>,
    /// The class name.
    pub class: String,
    /// Its index in the model's classes.
    pub class_index: usize,
    /// Softmax probability of every class.
    pub class_probs: Vec<f64>,
    /// KP1, the sole's centre, pixels.
    pub center_px: Point,
    /// KP2, its tip, pixels.
    pub tip_px: Point,
}

impl SegPrediction {
    /// The confidence: the class probability times the mean certainty `|2p - 1|` of the
    /// pixels the mask claims (low when the mask is unsure, as on a photo without a sole).
    pub fn score(&self) -> f64 {
        let (mut s, mut n) = (0.0, 0usize);
        for (&l, &m) in self.logits.iter().zip(self.raw.as_raw()) {
            if m != 0 {
                let p = 1.0 / (1.0 + (-l).exp());
                s += f64::from((2.0 * p - 1.0).abs());
                n += 1;
            }
        }
        let certainty = if n == 0 { 0.0 } else { s / n as f64 };
        self.class_probs.get(self.class_index).copied().unwrap_or(0.0) * certainty
    }

    /// The confidence of the finished mask `mask` (after the clean-up and the boundary
    /// steps) on the photo `image` (`channels` interleaved bytes a pixel): [`Self::score`]
    /// times the share of its outline on a sharp edge of the photo
    /// ([`geom::quality::edge_support`]; 0 where none is measured). The network is as sure
    /// of a band of shadow the colour of the sole as of the sole; the share of the outline
    /// on a weak edge is what tells them (Mask Scoring R-CNN's point: a detection's score
    /// should rank its mask's quality, which AP at a strict IoU counts). `plan` reports it
    /// and `eval --metric segm-ap` ranks by it (measurements: `docs/experiments.md`).
    pub fn mask_score(&self, image: &[u8], channels: usize, mask: &Mask) -> f64 {
        self.score() * geom::quality::edge_support(image, channels, mask).unwrap_or(0.0)
    }
}

impl SegModel {
    /// Loads `dir/config.json` and `dir/model.bpk`.
    pub fn load(dir: &Path) -> Result<Self, PlanError> {
        let device = burn::tensor::Device::flex();
        let (config, net) = models::checkpoint::load_seg(dir, &device).map_err(|e| PlanError::File(e.to_string()))?;
        let net = net.to_cpu().map_err(|e| PlanError::File(format!("{}: {e}", dir.display())))?;
        Ok(Self { config, net })
    }

    /// The class names, in the model's order.
    pub fn classes(&self) -> &[String] {
        &self.config.classes
    }

    /// Runs the network on an interleaved 8-bit RGB image of any size (padded by edge
    /// replication to a multiple of 32, the padding cropped off again).
    pub fn predict(&self, rgb: &[u8], width: u32, height: u32) -> Result<SegPrediction, PlanError> {
        let (w, h) = (width as usize, height as usize);
        if rgb.len() != w * h * 3 || w == 0 || h == 0 {
            return Err(PlanError::File(format!("an RGB image of {width}x{height} needs {} bytes", w * h * 3)));
        }
        let ds = self.config.io_scale();
        let (x, pw, ph) = self.config.prepare_rgb(rgb, w, h);
        let input = Planes::new(3, ph, pw, x).ok_or_else(|| PlanError::File("segmentation input size".into()))?;
        let out = self.net.forward(input);
        let kp = out.keypoints(&self.config);
        let (logits, cls) = (out.mask.data, out.class);
        // Back to the photo's pixels: u at the network's resolution is ds (u + 0.5) - 0.5.
        let kp: Vec<f32> = kp.iter().map(|u| (u + 0.5) * ds as f32 - 0.5).collect();
        let logits = upsample(&logits, pw, ph, ds, w, h);
        let on = logits.iter().map(|&l| u8::from(l > self.config.threshold)).collect();
        let raw = Mask::from_raw(width, height, on)?;
        let m = cls.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let e: Vec<f64> = cls.iter().map(|&c| f64::from((c - m).exp())).collect();
        let z: f64 = e.iter().sum();
        let class_probs: Vec<f64> = e.iter().map(|v| v / z).collect();
        let class_index = class_probs.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |b| b.0);
        let class = self.config.classes.get(class_index).cloned().unwrap_or_default();
        Ok(SegPrediction {
            raw,
            logits,
            class,
            class_index,
            class_probs,
            center_px: Point::new(f64::from(kp[0]), f64::from(kp[1])),
            tip_px: Point::new(f64::from(kp[2]), f64::from(kp[3])),
        })
    }
}

/// The `w x h` photo's logits from the network's `pw x ph` ones at `1 / ds` of its
/// resolution: bilinear between block centres (photo pixel x lies at (x + 0.5) / ds - 0.5),
/// clamped at the edges; with `ds` 1 the crop of the padded map.
fn upsample(logits: &[f32], pw: usize, ph: usize, ds: usize, w: usize, h: usize) -> Vec<f32> {
    if ds == 1 {
        return (0..h).flat_map(|y| logits[y * pw..y * pw + w].iter().copied()).collect();
    }
    // Per column: the left block and the weight of the right one (the same for every row).
    let coord = |x: usize, n: usize| {
        let t = ((x as f32 + 0.5) / ds as f32 - 0.5).clamp(0.0, (n - 1) as f32);
        let i = (t.floor() as usize).min(n.saturating_sub(2));
        (i, t - i as f32)
    };
    let cols: Vec<(usize, f32)> = (0..w).map(|x| coord(x, pw)).collect();
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let (j, fy) = coord(y, ph);
        let (r0, r1) = (&logits[j * pw..(j + 1) * pw], &logits[(j + 1).min(ph - 1) * pw..]);
        for &(i, fx) in &cols {
            let top = r0[i] + (r0[(i + 1).min(pw - 1)] - r0[i]) * fx;
            let bottom = r1[i] + (r1[(i + 1).min(pw - 1)] - r1[i]) * fx;
            out.push(top + (bottom - top) * fy);
        }
    }
    out
}

#[cfg(test)]
mod score_tests {
    use super::SegPrediction;
    use geom::{Mask, Point};

    /// A sure prediction of a 40 x 40 square in an 80 x 80 photo.
    fn square() -> (SegPrediction, Mask) {
        let mut raw = Mask::new(80, 80);
        let mut logits = vec![-8.0f32; 80 * 80];
        for y in 20..60 {
            for x in 20..60 {
                raw.set(x, y, true);
                logits[(y * 80 + x) as usize] = 8.0;
            }
        }
        let p = SegPrediction {
            raw: raw.clone(),
            logits,
            class: "sneaker".into(),
            class_index: 0,
            class_probs: vec![0.9, 0.1],
            center_px: Point::new(40.0, 40.0),
            tip_px: Point::new(40.0, 20.0),
        };
        (p, raw)
    }

    #[test]
    fn the_mask_score_is_the_networks_where_the_outline_is_on_the_photos_edge() {
        let (p, mask) = square();
        let score = p.score();
        assert!((score - 0.9).abs() < 1e-3, "{score}");
        // The square drawn in the photo, a dark sole on a light plane.
        let photo: Vec<u8> =
            (0..80 * 80).flat_map(|i| if mask.as_raw()[i] != 0 { [60, 30, 30] } else { [200, 180, 150] }).collect();
        assert!((p.mask_score(&photo, 3, &mask) - score).abs() < 1e-12);
        // A flat photo: no edge anywhere, so no confidence in the outline.
        assert_eq!(p.mask_score(&vec![128; 80 * 80 * 3], 3, &mask), 0.0);
        // A photo of another size: nothing measured.
        assert_eq!(p.mask_score(&photo[3..], 3, &mask), 0.0);
    }
}

#[cfg(test)]
mod upsample_tests {
    use super::upsample;

    #[test]
    fn upsampling_interpolates_between_block_centres_and_clamps_at_the_edges() {
        // A 2 x 1 map (values 0 and 4) to 4 x 2 pixels at ds 2: pixel x sits at
        // (x + 0.5) / 2 - 0.5 = -0.25, 0.25, 0.75, 1.25 -> clamped 0, 1, 3, 4.
        let out = upsample(&[0.0, 4.0], 2, 1, 2, 4, 2);
        assert_eq!(out, vec![0.0, 1.0, 3.0, 4.0, 0.0, 1.0, 3.0, 4.0]);
        // ds 1 crops the padding.
        assert_eq!(upsample(&[1.0, 2.0, 9.0, 3.0, 4.0, 9.0], 3, 2, 1, 2, 2), vec![1.0, 2.0, 3.0, 4.0]);
    }
}

#[cfg(test)]
mod cpu_tests {
    use burn::tensor::{Device, Tensor, TensorData};
    use std::path::Path;

    /// The plain-Rust network the planner runs and Burn's forward pass of the committed
    /// checkpoint agree on the demo photo: the logits to 1e-3, the mask and the class.
    #[test]
    fn the_cpu_network_is_the_committed_checkpoint() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../checkpoints/seg");
        let device = Device::flex();
        let (config, net) = models::checkpoint::load_seg(&dir, &device).expect("checkpoint");
        let img = formats::image::decode_png(Path::new("scene.png"), crate::bundled::DEMO_SCENE).expect("demo scene");
        let (w, h) = (img.width as usize, img.height as usize);
        let (x, pw, ph) = config.prepare_rgb(&img.into_rgb(), w, h);
        let want = net.forward(Tensor::<4>::from_data(TensorData::new(x.clone(), [1, 3, ph, pw]), &device));
        let got = net.to_cpu().expect("cpu").forward(models::cpu::Planes::new(3, ph, pw, x).expect("shape"));
        let mask = want.mask.into_data().try_to_vec::<f32>().expect("f32");
        let err = mask.iter().zip(&got.mask.data).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(err < 1e-3, "mask logits differ by {err}");
        let flipped =
            mask.iter().zip(&got.mask.data).filter(|(a, b)| (**a > config.threshold) != (**b > config.threshold));
        assert!(flipped.count() <= 2);
        let class = want.class.into_data().try_to_vec::<f32>().expect("f32");
        let best = |v: &[f32]| v.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|m| m.0);
        assert_eq!(best(&class), best(&got.class));
    }
}
