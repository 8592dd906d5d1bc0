//! The learned segmenter (the Detectron-2 role): the sole's mask, class, KP1 and KP2
//! from the segmentation checkpoint, on Burn's CPU backend without autodiff.
//!
//! One sole a photo is the paper's setting. The network predicts one mask for the whole
//! image; its connected regions are then read as [`crate::template::single_sole`] reads
//! a thresholded mask: no region of sole size is [`PlanError::NoSole`], two regions of
//! sole size are [`PlanError::SeveralSoles`], and small specks are dropped.

use crate::PlanError;
use burn::tensor::{Device, Tensor, TensorData};
use geom::{Mask, Point};
use models::seg::{SegConfig, SegNet};
use std::path::Path;

/// A loaded segmentation checkpoint.
#[derive(Debug)]
pub struct SegModel {
    config: SegConfig,
    net: SegNet,
    device: Device,
}

/// What the model says of one photo.
#[derive(Debug, Clone)]
pub struct SegPrediction {
    /// The raw mask (logit above the checkpoint's calibrated threshold), before the
    /// one-sole clean-up.
    pub raw: Mask,
    /// Per-pixel sole probability, row-major.
    pub prob: Vec<f32>,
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
        for (&p, &m) in self.prob.iter().zip(self.raw.as_raw()) {
            if m != 0 {
                s += f64::from((2.0 * p - 1.0).abs());
                n += 1;
            }
        }
        let certainty = if n == 0 { 0.0 } else { s / n as f64 };
        self.class_probs.get(self.class_index).copied().unwrap_or(0.0) * certainty
    }
}

impl SegModel {
    /// Loads `dir/config.json` and `dir/model.bpk`.
    pub fn load(dir: &Path) -> Result<Self, PlanError> {
        let device = Device::flex();
        let (config, net) = models::checkpoint::load_seg(dir, &device).map_err(|e| PlanError::File(e.to_string()))?;
        Ok(Self { config, net, device })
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
        let s = SegConfig::STRIDE;
        let (pw, ph) = (w.div_ceil(s) * s, h.div_ceil(s) * s);
        let plane = pw * ph;
        let mut x = vec![0f32; 3 * plane];
        for y in 0..ph {
            let sy = y.min(h - 1);
            for xx in 0..pw {
                let sx = xx.min(w - 1);
                let i = (sy * w + sx) * 3;
                for c in 0..3 {
                    x[c * plane + y * pw + xx] = f32::from(rgb[i + c]) / 255.0;
                }
            }
        }
        let input = Tensor::<4>::from_data(TensorData::new(x, [1, 3, ph, pw]), &self.device);
        let out = self.net.forward(input);
        let bad = |what: &str| PlanError::File(format!("segmentation model: {what}"));
        let logits = out.mask.into_data().try_to_vec::<f32>().map_err(|_| bad("mask is not f32"))?;
        let cls = out.class.into_data().try_to_vec::<f32>().map_err(|_| bad("class is not f32"))?;
        let kp = out.keypoints.into_data().try_to_vec::<f32>().map_err(|_| bad("keypoints are not f32"))?;
        let mut prob = Vec::with_capacity(w * h);
        let mut on = Vec::with_capacity(w * h);
        for y in 0..h {
            for l in &logits[y * pw..y * pw + w] {
                prob.push(1.0 / (1.0 + (-l).exp()));
                on.push(u8::from(*l > self.config.threshold));
            }
        }
        let raw = Mask::from_raw(width, height, on)?;
        let m = cls.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let e: Vec<f64> = cls.iter().map(|&c| f64::from((c - m).exp())).collect();
        let z: f64 = e.iter().sum();
        let class_probs: Vec<f64> = e.iter().map(|v| v / z).collect();
        let class_index = class_probs.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |b| b.0);
        let class = self.config.classes.get(class_index).cloned().unwrap_or_default();
        Ok(SegPrediction {
            raw,
            prob,
            class,
            class_index,
            class_probs,
            center_px: Point::new(f64::from(kp[0]), f64::from(kp[1])),
            tip_px: Point::new(f64::from(kp[2]), f64::from(kp[3])),
        })
    }
}
