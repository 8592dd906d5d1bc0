//! The sole segmentation + keypoint network (the Detectron-2 role of Sec. IV-1).
//!
//! One sole per top-view image is the paper's setting, so a detector with region
//! proposals (Mask R-CNN) is more machinery than the task needs: this is a single-shot
//! encoder-decoder that predicts, for the whole image,
//! - the sole's mask as full-resolution logits,
//! - its class among the template classes (logits),
//! - KP1 (centre) and KP2 (tip) as two heatmaps read out by a soft-argmax (sub-pixel,
//!   differentiable, no heatmap-peak quantisation).
//!
//! Why this shape, for boundary precision on a 2-core CPU:
//! - An encoder of five stride-2 stages (1/2 .. 1/32) carries the context the class and
//!   the tip need (a 640x480 sole spans most of the 15x20 deepest grid); its widths stay
//!   small because the task is one dark object on a plain plane, not eighty COCO classes.
//! - An FPN-style top-down path (1x1 laterals, nearest upsampling, sum) brings that
//!   context back to 1/4 resolution, where the coarse mask and the keypoint heatmaps are
//!   read.
//! - A mask at 1/4 resolution loses the burrs (1-6 mm, 1.5-9 px here), and a refinement
//!   convolution at full resolution costs more than the whole encoder on a CPU (a 3x3
//!   convolution with few channels over 307 200 pixels is memory-bound: 20-30 ms each
//!   here). So the refinement head runs at 1/2 resolution on the first encoder stage
//!   (which saw every full-resolution pixel through its stride-2 3x3 kernel), the
//!   upsampled coarse logits and a few upsampled features, and predicts four sub-pixel
//!   logits per cell, rearranged to full resolution (depth-to-space, as in ESPCN): a
//!   residual on the bilinearly upsampled coarse logits, one logit per input pixel.
//! - GroupNorm instead of BatchNorm: training batches on a CPU are a few images, and the
//!   network must behave the same in training and at inference.
//! - The shipped CPU checkpoint reads the photo at half resolution
//!   ([`SegConfig::input_downsample`]): once the planner's watershed refinement moves the
//!   outline to the photo's strongest edge, the network's own boundary precision buys
//!   little, and a quarter of the pixels costs a quarter of the time
//!   (docs/experiments.md, "models::seg::SegConfig::input_downsample").
//! - An optional second head ([`SegConfig::full_head`]) gives the mask back at the photo's
//!   own resolution from a half-resolution encoder: at the first head's cells it reads
//!   the 4x4 photo pixels of each (space-to-depth) beside that head's features and
//!   logits, and predicts 16 sub-pixel logits a cell, a residual on the upsampled mask.
//! - The keypoints are read at the peaks of their heatmaps ([`SegConfig::keypoint_peak`]):
//!   a soft-argmax trained with L1 learnt the centre (2 px) but never the tip (101 px: the
//!   average of toe and heel while the two cannot be told apart); cross-entropy against
//!   Gaussian labels lets the map hold both ends until it learns which is which (tip 7 px,
//!   centre 6 px at half resolution, on the same 100 images).
//!
//! The input is RGB scaled to [0, 1] with height and width multiples of 32
//! ([`SegConfig::STRIDE`]); [`SegNet::forward`] takes `[B, 3, H, W]`.

use crate::cpu;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::module::{adaptive_avg_pool2d, avg_pool2d, interpolate};
use burn::tensor::ops::{AvgPoolOptions, InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Int, Tensor};
use serde::{Deserialize, Serialize};

/// The network's sizes (serialised in recipes and checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegConfig {
    /// Output channels of the five encoder stages (1/2 .. 1/32).
    pub widths: [usize; 5],
    /// Channels of the top-down (FPN) path.
    pub fpn: usize,
    /// Channels of the full-resolution refinement head.
    pub refine: usize,
    /// Class names, in the order of the class logits (none in a recipe: training takes
    /// them from the data).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub classes: Vec<String>,
    /// The mask logit above which a pixel is sole: chosen by training on the validation
    /// split (the IoU-best level; 0, i.e. p > 0.5, before calibration).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub threshold: f32,
    /// Feed the refinement head the input pixels themselves too (space-to-depth: the
    /// four full-resolution RGB pixels of each half-resolution cell, 12 channels), so the
    /// boundary is read from the photo and not only from blurred features.
    #[serde(default)]
    pub input_skip: bool,
    /// Pool the deepest features by their mean and their maximum for the class (the
    /// maximum keeps where a shape cue is, not only how much of it there is).
    #[serde(default)]
    pub max_pool: bool,
    /// The network reads the photo averaged over blocks of this many pixels a side (1:
    /// the photo itself), padded to multiples of [`SegConfig::STRIDE`] ([`prepare`]); the
    /// mask logits come back at that resolution and the planner upsamples them. Half
    /// resolution costs a quarter of the time, and the edge refinement that follows
    /// (`geom::watershed`) puts the outline back on the photo's pixels.
    #[serde(default = "one")]
    pub input_downsample: usize,
    /// The keypoints are read at the peak of their heatmaps ([`peak_keypoints`]; trained
    /// with cross-entropy against Gaussian soft labels) instead of as the soft-argmax of
    /// the whole map (trained with L1). A soft-argmax averages the two ends of a sole it
    /// cannot yet tell apart into the middle, so an L1 loss on it never learns the tip.
    #[serde(default)]
    pub keypoint_peak: bool,
    /// Channels of a second refinement head that gives the mask at the photo's own
    /// resolution when the network reads it downsampled (0: none, the mask comes back at
    /// the network's resolution). The network then takes the full-resolution photo
    /// ([`SegConfig::prepare_rgb`]), averages it to `input_downsample` itself, and the
    /// head reads each photo pixel (space-to-depth) beside the first head's features and
    /// logits, so the outline is learnt on the photo's pixels rather than left to the
    /// planner's edge refinement.
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub full_head: usize,
}

fn is_zero_usize(v: &usize) -> bool {
    *v == 0
}

fn one() -> usize {
    1
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

impl SegConfig {
    /// Height and width must be multiples of this.
    pub const STRIDE: usize = 32;
    /// Number of keypoints (centre, tip).
    pub const KEYPOINTS: usize = 2;
    /// Upsampled features fed to the refinement head.
    const REFINE_FEATURES: usize = 4;

    /// The CPU preset.
    pub fn cpu(classes: Vec<String>) -> Self {
        Self {
            widths: [8, 16, 32, 64, 128],
            fpn: 24,
            refine: 12,
            classes,
            threshold: 0.0,
            input_skip: true,
            max_pool: true,
            input_downsample: 2,
            keypoint_peak: true,
            full_head: 0,
        }
    }

    /// How many photo pixels a side one pixel of the network's input and mask covers:
    /// `input_downsample`, or 1 with a [`SegConfig::full_head`] (the network then takes
    /// and returns the photo's own resolution).
    pub fn io_scale(&self) -> usize {
        if self.full_head > 0 { 1 } else { self.input_downsample.max(1) }
    }

    /// The network's input size for a `w x h` photo: [`net_size`], scaled back to the
    /// photo's resolution with a [`SegConfig::full_head`] (so its own averaging gives a
    /// multiple of [`SegConfig::STRIDE`]).
    pub fn input_size(&self, w: usize, h: usize) -> (usize, usize) {
        let (pw, ph) = net_size(w, h, self.input_downsample);
        let k = self.input_downsample.max(1) / self.io_scale();
        (pw * k, ph * k)
    }

    /// The network's input from planar channels `[c, h, w]` ([`prepare`], or with a
    /// [`SegConfig::full_head`] the photo itself padded to [`SegConfig::input_size`]).
    pub fn prepare(&self, planar: &[f32], c: usize, w: usize, h: usize) -> (Vec<f32>, usize, usize) {
        planar_means(planar, c, (w, h), self.io_scale(), self.input_size(w, h))
    }

    /// [`SegConfig::prepare`] of interleaved RGB bytes, as [`prepare_rgb`].
    pub fn prepare_rgb(&self, rgb: &[u8], w: usize, h: usize) -> (Vec<f32>, usize, usize) {
        rgb_means(rgb, (w, h), self.io_scale(), self.input_size(w, h))
    }

    /// What a config file may get wrong: no classes named, `input_downsample` outside 1
    /// to 4, a `full_head` without a downsampled input.
    pub fn check(&self) -> Result<(), String> {
        if self.classes.is_empty() {
            return Err("classes: none (a checkpoint's config.json names its network's classes)".into());
        }
        if !(1..=4).contains(&self.input_downsample) {
            return Err(format!("input_downsample must be 1 to 4, not {}", self.input_downsample));
        }
        if self.full_head > 0 && self.input_downsample < 2 {
            return Err(
                "full_head: the network reads the photo at its own resolution already (input_downsample 1)".into()
            );
        }
        Ok(())
    }

    /// Builds the network with freshly initialised weights.
    pub fn init(&self, device: &Device) -> SegNet {
        let w = self.widths;
        let ins = [3, w[0], w[1], w[2], w[3]];
        let stages = (0..5).map(|i| Stage::new(ins[i], w[i], device)).collect();
        // Laterals from stages 2..5 (1/4 .. 1/32).
        let laterals = (1..5).map(|i| conv(w[i], self.fpn, 1, device)).collect();
        SegNet {
            stages,
            laterals,
            smooth: conv(self.fpn, self.fpn, 3, device),
            smooth_norm: GroupNormConfig::new(4, self.fpn).init(device),
            coarse: conv(self.fpn, 1, 1, device),
            keypoints: conv(self.fpn, SegConfig::KEYPOINTS, 1, device),
            features: conv(self.fpn, Self::REFINE_FEATURES, 1, device),
            refine1: conv(
                w[0] + 1 + Self::REFINE_FEATURES + if self.input_skip { 12 } else { 0 },
                self.refine,
                3,
                device,
            ),
            refine2: conv(self.refine, 4, 3, device),
            class_head: LinearConfig::new(if self.max_pool { 2 * w[4] } else { w[4] }, self.classes.len()).init(device),
            full: (self.full_head > 0).then(|| self.init_full_head(device, false)),
            input_skip: self.input_skip,
            max_pool: self.max_pool,
            pool: if self.full_head > 0 { self.input_downsample.max(1) } else { 1 },
        }
    }

    /// A fresh [`SegConfig::full_head`]: at the first head's cells (1/2 of the network's
    /// input), its hidden features, its four logits and the `(2 ds)^2` photo pixels of
    /// each cell in, `(2 ds)^2` sub-pixel logits out (1x1, then two 3x3 convolutions:
    /// the photo's pixels mixed within a cell first, then across neighbours). With `zero`
    /// its last layer is zero, so that it adds nothing until trained.
    fn init_full_head(&self, device: &Device, zero: bool) -> FullHead {
        let r = 2 * self.input_downsample.max(1);
        let c = self.full_head;
        FullHead {
            mix: conv(self.refine + 4 + 3 * r * r, c, 1, device),
            conv1: conv(c, c, 3, device),
            conv2: if zero {
                Conv2dConfig::new([c, r * r], [3, 3])
                    .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .with_initializer(burn::nn::Initializer::Zeros)
                    .init(device)
            } else {
                conv(c, r * r, 3, device)
            },
        }
    }

    /// `net` (a network of this config without its [`SegConfig::full_head`]) with a fresh
    /// one whose output starts at zero, so the network first predicts what it did
    /// (upsampled): fine-tuning a trained network to the photo's resolution.
    pub fn with_full_head(&self, mut net: SegNet, device: &Device) -> SegNet {
        net.full = (self.full_head > 0).then(|| self.init_full_head(device, true));
        net.pool = if self.full_head > 0 { self.input_downsample.max(1) } else { 1 };
        net
    }
}

/// The full-resolution refinement head ([`SegConfig::full_head`]).
#[derive(Module, Debug)]
pub struct FullHead {
    mix: Conv2d,
    conv1: Conv2d,
    conv2: Conv2d,
}

fn conv(cin: usize, cout: usize, k: usize, device: &Device) -> Conv2d {
    let p = k / 2;
    Conv2dConfig::new([cin, cout], [k, k]).with_padding(PaddingConfig2d::Explicit(p, p, p, p)).init(device)
}

/// An encoder stage: a stride-2 3x3 convolution and a 3x3 convolution, each with
/// GroupNorm and ReLU.
#[derive(Module, Debug)]
pub struct Stage {
    down: Conv2d,
    norm1: GroupNorm,
    conv: Conv2d,
    norm2: GroupNorm,
}

impl Stage {
    fn new(cin: usize, cout: usize, device: &Device) -> Self {
        let groups = if cout.is_multiple_of(4) { 4 } else { 1 };
        Self {
            down: Conv2dConfig::new([cin, cout], [3, 3])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device),
            norm1: GroupNormConfig::new(groups, cout).init(device),
            conv: conv(cout, cout, 3, device),
            norm2: GroupNormConfig::new(groups, cout).init(device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = relu(self.norm1.forward(self.down.forward(x)));
        relu(self.norm2.forward(self.conv.forward(x)))
    }
}

/// The network (see the module documentation).
#[derive(Module, Debug)]
pub struct SegNet {
    stages: Vec<Stage>,
    laterals: Vec<Conv2d>,
    smooth: Conv2d,
    smooth_norm: GroupNorm,
    coarse: Conv2d,
    keypoints: Conv2d,
    features: Conv2d,
    refine1: Conv2d,
    refine2: Conv2d,
    class_head: Linear,
    full: Option<FullHead>,
    #[module(skip)]
    input_skip: bool,
    #[module(skip)]
    max_pool: bool,
    /// The averaging of a full-resolution input ([`SegConfig::full_head`]; 1 without).
    #[module(skip)]
    pool: usize,
}

/// What the network predicts for a batch.
#[derive(Debug, Clone)]
pub struct SegOutput {
    /// Full-resolution mask logits `[B, 1, H, W]`.
    pub mask: Tensor<4>,
    /// Quarter-resolution mask logits `[B, 1, H/4, W/4]` (deep supervision).
    pub coarse: Tensor<4>,
    /// Class logits `[B, C]`.
    pub class: Tensor<2>,
    /// Keypoints `[B, 2, 2]`: (centre, tip) x (u, v) in input pixels, the soft-argmax of
    /// `heat`.
    pub keypoints: Tensor<3>,
    /// Keypoint heatmap logits `[B, 2, H/4, W/4]`.
    pub heat: Tensor<4>,
}

fn resize(x: Tensor<4>, size: [usize; 2], mode: InterpolateMode) -> Tensor<4> {
    interpolate(x, InterpolateOptions::new(mode).with_align_corners(false).with_output_size(size))
}

impl SegNet {
    /// Runs the network on `[B, 3, H, W]` RGB in [0, 1], H and W multiples of 32 (of 32
    /// `input_downsample` with a [`SegConfig::full_head`], as [`SegConfig::prepare`] pads them).
    pub fn forward(&self, x: Tensor<4>) -> SegOutput {
        let [b, _, h, w] = x.dims();
        let device = x.device();
        // Centre the input: the plane is bright, the sole dark, whatever the light.
        let xfull = x.sub_scalar(0.5).mul_scalar(4.0);
        let xin = if self.pool > 1 {
            let k = [self.pool, self.pool];
            avg_pool2d(xfull.clone(), AvgPoolOptions::new(k).with_stride(k))
        } else {
            xfull.clone()
        };
        let [_, _, hn, wn] = xin.dims();
        debug_assert!(hn * self.pool == h && wn * self.pool == w);
        let xin_skip = xin.clone();
        let mut feats = Vec::with_capacity(5);
        let mut y = xin;
        for s in &self.stages {
            y = s.forward(y);
            feats.push(y.clone());
        }
        // Top-down path from 1/32 to 1/4.
        let mut top = self.laterals[3].forward(feats[4].clone());
        for level in (1..4).rev() {
            let lat = self.laterals[level - 1].forward(feats[level].clone());
            let [_, _, lh, lw] = lat.dims();
            top = lat + resize(top, [lh, lw], InterpolateMode::Nearest);
        }
        let p2 = relu(self.smooth_norm.forward(self.smooth.forward(top)));
        let coarse = self.coarse.forward(p2.clone());
        let heat = self.keypoints.forward(p2.clone());
        let feat = self.features.forward(p2);

        // Refinement at 1/2 resolution, four sub-pixel logits a cell: a residual on the
        // upsampled coarse logits at full resolution.
        let [_, _, h2, w2] = feats[0].dims();
        let up2 = resize(coarse.clone(), [h2, w2], InterpolateMode::Bilinear);
        let up2_feat = resize(feat, [h2, w2], InterpolateMode::Bilinear);
        let mut parts = vec![feats[0].clone(), up2, up2_feat];
        if self.input_skip {
            parts.push(space_to_depth(xin_skip, 2));
        }
        let r = relu(self.refine1.forward(Tensor::cat(parts, 1)));
        let sub = depth_to_space(self.refine2.forward(r.clone()), 2);
        let mut mask = resize(coarse.clone(), [hn, wn], InterpolateMode::Bilinear) + sub;
        if let Some(f) = &self.full {
            let k = 2 * self.pool;
            let cells = vec![r, space_to_depth(mask.clone(), 2), space_to_depth(xfull, k)];
            let y = relu(f.mix.forward(Tensor::cat(cells, 1)));
            let y = f.conv2.forward(relu(f.conv1.forward(y)));
            mask = resize(mask, [h, w], InterpolateMode::Bilinear) + depth_to_space(y, k);
        }

        let [_, c4, h4, w4] = feats[4].dims();
        let mut pooled = adaptive_avg_pool2d(feats[4].clone(), [1, 1]).reshape([b, c4]);
        if self.max_pool {
            let max = feats[4].clone().reshape([b, c4, h4 * w4]).max_dim(2).reshape([b, c4]);
            pooled = Tensor::cat(vec![pooled, max], 1);
        }
        let class = self.class_head.forward(pooled);
        let keypoints = soft_argmax(heat.clone(), h, w, &device);
        SegOutput { mask, coarse, class, keypoints, heat }
    }
}

/// [`SegNet`] for inference on the CPU without Burn ([`crate::cpu`]'s direct
/// convolutions): the same layers in the same order as [`SegNet::forward`], for one
/// image. Built once from a loaded network ([`SegNet::to_cpu`]), which reads every
/// weight then.
#[derive(Debug, Clone)]
pub struct SegCpu {
    stages: Vec<[(cpu::Conv, cpu::GroupNorm); 2]>,
    laterals: Vec<cpu::Conv>,
    smooth: (cpu::Conv, cpu::GroupNorm),
    coarse: cpu::Conv,
    keypoints: cpu::Conv,
    features: cpu::Conv,
    refine1: cpu::Conv,
    refine2: cpu::Conv,
    class_head: cpu::Linear,
    full: Option<(cpu::Pointwise, cpu::Conv, cpu::Conv)>,
    input_skip: bool,
    max_pool: bool,
    pool: usize,
}

/// What [`SegCpu`] predicts for one image (the batch-1 fields of [`SegOutput`]).
#[derive(Debug, Clone)]
pub struct SegCpuOutput {
    /// Mask logits `[1, H, W]`.
    pub mask: cpu::Planes,
    /// Keypoint heatmap logits `[2, H/4, W/4]`.
    pub heat: cpu::Planes,
    /// Class logits.
    pub class: Vec<f32>,
}

impl SegNet {
    /// The network as plain-Rust layers ([`SegCpu`]); fails for a layer those do not
    /// cover (none of [`SegConfig`]'s).
    pub fn to_cpu(&self) -> Result<SegCpu, String> {
        let pair =
            |c: &Conv2d, n: &GroupNorm| Ok::<_, String>((cpu::Conv::from_burn(c)?, cpu::GroupNorm::from_burn(n)?));
        Ok(SegCpu {
            stages: self
                .stages
                .iter()
                .map(|s| Ok([pair(&s.down, &s.norm1)?, pair(&s.conv, &s.norm2)?]))
                .collect::<Result<_, String>>()?,
            laterals: self.laterals.iter().map(cpu::Conv::from_burn).collect::<Result<_, _>>()?,
            smooth: pair(&self.smooth, &self.smooth_norm)?,
            coarse: cpu::Conv::from_burn(&self.coarse)?,
            keypoints: cpu::Conv::from_burn(&self.keypoints)?,
            features: cpu::Conv::from_burn(&self.features)?,
            refine1: cpu::Conv::from_burn(&self.refine1)?,
            refine2: cpu::Conv::from_burn(&self.refine2)?,
            class_head: cpu::Linear::from_burn(&self.class_head)?,
            full: match &self.full {
                Some(f) => Some((
                    cpu::Pointwise::from_burn(&f.mix)?,
                    cpu::Conv::from_burn(&f.conv1)?,
                    cpu::Conv::from_burn(&f.conv2)?,
                )),
                None => None,
            },
            input_skip: self.input_skip,
            max_pool: self.max_pool,
            pool: self.pool,
        })
    }
}

impl SegCpu {
    /// [`SegNet::forward`] of one `[3, H, W]` RGB image in [0, 1] (sized as
    /// [`SegConfig::prepare`] pads it).
    pub fn forward(&self, x: cpu::Planes) -> SegCpuOutput {
        let (h, w) = (x.h, x.w);
        let mut xfull = x;
        for v in &mut xfull.data {
            *v = (*v - 0.5) * 4.0;
        }
        let (xin, xfull) = match (self.pool > 1, self.full.is_some()) {
            (true, _) => (pool_planes(&xfull, self.pool), Some(xfull)),
            (false, true) => (xfull.clone(), Some(xfull)),
            (false, false) => (xfull, None),
        };
        let mut feats: Vec<cpu::Planes> = Vec::with_capacity(5);
        for [(down, n1), (conv, n2)] in &self.stages {
            let y = n1.forward(down.forward(feats.last().unwrap_or(&xin)), true);
            feats.push(n2.forward(conv.forward(&y), true));
        }
        let mut top = self.laterals[3].forward(&feats[4]);
        for level in (1..4).rev() {
            let lat = self.laterals[level - 1].forward(&feats[level]);
            let (lh, lw) = (lat.h, lat.w);
            top = lat.plus(&cpu::resize_nearest(&top, lh, lw));
        }
        let p2 = self.smooth.1.forward(self.smooth.0.forward(&top), true);
        let coarse = self.coarse.forward(&p2);
        let heat = self.keypoints.forward(&p2);
        let feat = self.features.forward(&p2);

        let (h2, w2) = (feats[0].h, feats[0].w);
        let up2 = cpu::resize_bilinear(&coarse, h2, w2);
        let up2_feat = cpu::resize_bilinear(&feat, h2, w2);
        let skip = if self.input_skip { Some(space_to_depth_planes(&xin, 2)) } else { None };
        let mut parts = vec![&feats[0], &up2, &up2_feat];
        parts.extend(skip.as_ref());
        let r = self.refine1.forward(&cpu::Planes::cat(&parts)).relu();
        let sub = depth_to_space_planes(&self.refine2.forward(&r), 2);
        let mut mask = cpu::resize_bilinear(&coarse, xin.h, xin.w).plus(&sub);
        if let (Some((mix, conv1, conv2)), Some(xfull)) = (&self.full, &xfull) {
            let k = 2 * self.pool;
            let cells = cpu::Planes::cat(&[&r, &space_to_depth_planes(&mask, 2), &space_to_depth_planes(xfull, k)]);
            let y = conv2.forward(&conv1.forward(&mix.forward(&cells).relu()).relu());
            mask = cpu::resize_bilinear(&mask, h, w).plus(&depth_to_space_planes(&y, k));
        }

        let deep = &feats[4];
        let plane = deep.h * deep.w;
        let mut pooled: Vec<f32> = (0..deep.c).map(|c| deep.plane(c).iter().sum::<f32>() / plane as f32).collect();
        if self.max_pool {
            pooled.extend((0..deep.c).map(|c| deep.plane(c).iter().copied().fold(f32::NEG_INFINITY, f32::max)));
        }
        let class = self.class_head.forward(&pooled);
        SegCpuOutput { mask, heat, class }
    }
}

impl SegCpuOutput {
    /// The keypoints (centre u, v, tip u, v in input pixels) as `config` reads them: at
    /// the heatmaps' peaks with `keypoint_peak` ([`peak_keypoints`]), else their
    /// soft-argmax, as [`SegOutput::read_keypoints`].
    pub fn keypoints(&self, config: &SegConfig) -> Vec<f32> {
        let (h, w) = (self.mask.h, self.mask.w);
        let heat = &self.heat;
        if config.keypoint_peak {
            return peak_keypoints(&heat.data, [1, heat.c, heat.h, heat.w], w, h);
        }
        let (sx, sy) = (w as f32 / heat.w as f32, h as f32 / heat.h as f32);
        let mut out = Vec::with_capacity(2 * heat.c);
        for k in 0..heat.c {
            let map = heat.plane(k);
            let m = map.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let e: Vec<f32> = map.iter().map(|&l| (l - m).exp()).collect();
            let z: f32 = e.iter().sum();
            let (mut u, mut v) = (0f32, 0f32);
            for (i, p) in e.iter().enumerate() {
                let (x, y) = ((i % heat.w) as f32, (i / heat.w) as f32);
                u += p / z * (x * sx + (sx - 1.0) / 2.0);
                v += p / z * (y * sy + (sy - 1.0) / 2.0);
            }
            out.extend([u, v]);
        }
        out
    }
}

/// [`space_to_depth`] of one image: channel `r^2 c + r dy + dx` of cell (i, j) is pixel
/// (r i + dy, r j + dx) of channel c.
fn space_to_depth_planes(x: &cpu::Planes, r: usize) -> cpu::Planes {
    let (h, w) = (x.h / r, x.w / r);
    let mut data = Vec::with_capacity(x.c * r * r * h * w);
    for c in 0..x.c {
        let plane = x.plane(c);
        for dy in 0..r {
            for dx in 0..r {
                for i in 0..h {
                    let row = &plane[(r * i + dy) * x.w..];
                    data.extend((0..w).map(|j| row[r * j + dx]));
                }
            }
        }
    }
    cpu::Planes { c: r * r * x.c, h, w, data }
}

/// [`depth_to_space`] of one image: channel `r dy + dx` of cell (i, j) becomes pixel
/// (r i + dy, r j + dx).
fn depth_to_space_planes(x: &cpu::Planes, r: usize) -> cpu::Planes {
    let (h, w) = (r * x.h, r * x.w);
    let mut data = vec![0f32; h * w];
    for dy in 0..r {
        for dx in 0..r {
            let plane = x.plane(r * dy + dx);
            for i in 0..x.h {
                let row = &mut data[(r * i + dy) * w..(r * i + dy + 1) * w];
                for j in 0..x.w {
                    row[r * j + dx] = plane[i * x.w + j];
                }
            }
        }
    }
    cpu::Planes { c: 1, h, w, data }
}

/// The means of `r x r` blocks of each plane (`x`'s sides multiples of `r`), as Burn's
/// `avg_pool2d` with kernel and stride `r`.
fn pool_planes(x: &cpu::Planes, r: usize) -> cpu::Planes {
    let (h, w) = (x.h / r, x.w / r);
    let mut data = vec![0f32; x.c * h * w];
    let inv = 1.0 / (r * r) as f32;
    for (c, dst) in data.chunks_exact_mut(h * w).enumerate() {
        let plane = x.plane(c);
        for (i, row) in dst.chunks_exact_mut(w).enumerate() {
            for (j, out) in row.iter_mut().enumerate() {
                let mut sum = 0f32;
                for dy in 0..r {
                    sum += plane[(r * i + dy) * x.w + r * j..][..r].iter().sum::<f32>();
                }
                *out = sum * inv;
            }
        }
    }
    cpu::Planes { c: x.c, h, w, data }
}

/// `[B, r^2, h, w]` to `[B, 1, r h, r w]`: channel `r dy + dx` of cell (i, j) becomes
/// pixel (r i + dy, r j + dx).
fn depth_to_space(x: Tensor<4>, r: usize) -> Tensor<4> {
    let [b, _, h, w] = x.dims();
    x.reshape([b, r, r, h, w]).permute([0, 3, 1, 4, 2]).reshape([b, 1, r * h, r * w])
}

/// `[B, C, r h, r w]` to `[B, r^2 C, h, w]`, the inverse arrangement of [`depth_to_space`]:
/// channel `r^2 c + r dy + dx` of cell (i, j) is pixel (r i + dy, r j + dx) of channel c.
fn space_to_depth(x: Tensor<4>, r: usize) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    x.reshape([b, c, h / r, r, w / r, r]).permute([0, 1, 3, 5, 2, 4]).reshape([b, r * r * c, h / r, w / r])
}

/// Expected (u, v) of each heatmap channel under its softmax, in input pixels (a
/// heatmap cell of stride s covers input pixels `[s i, s i + s)`, centre `s i + (s-1)/2`).
fn soft_argmax(heat: Tensor<4>, h: usize, w: usize, device: &Device) -> Tensor<3> {
    let [b, k, hh, ww] = heat.dims();
    let sy = h as f32 / hh as f32;
    let sx = w as f32 / ww as f32;
    let p = softmax(heat.reshape([b, k, hh * ww]), 2).reshape([b, k, hh, ww]);
    let us = Tensor::<1, Int>::arange(0..ww as i64, device).float().mul_scalar(sx).add_scalar((sx - 1.0) / 2.0);
    let vs = Tensor::<1, Int>::arange(0..hh as i64, device).float().mul_scalar(sy).add_scalar((sy - 1.0) / 2.0);
    let pu = p.clone().sum_dim(2).reshape([b, k, ww]); // marginal over rows
    let pv = p.sum_dim(3).reshape([b, k, hh]);
    let u = (pu * us.reshape([1, 1, ww])).sum_dim(2);
    let v = (pv * vs.reshape([1, 1, hh])).sum_dim(2);
    Tensor::cat(vec![u, v], 2)
}

impl SegOutput {
    /// The keypoints `[B, 2, 2]` (u, v in input pixels) as `config` reads them: at the
    /// heatmaps' peaks ([`peak_keypoints`]) with `keypoint_peak`, else the soft-argmax.
    /// `None` when the backend's values are not f32.
    pub fn read_keypoints(&self, config: &SegConfig) -> Option<Vec<f32>> {
        if config.keypoint_peak {
            let [_, _, h, w] = self.mask.dims();
            let heat = self.heat.clone().into_data().try_to_vec::<f32>().ok()?;
            Some(peak_keypoints(&heat, self.heat.dims(), w, h))
        } else {
            self.keypoints.clone().into_data().try_to_vec::<f32>().ok()
        }
    }
}

/// Interleaved RGB bytes as the network's planar `[3, h, w]` values in [0, 1].
pub fn planar_rgb(rgb: &[u8]) -> Vec<f32> {
    let plane = rgb.len() / 3;
    let mut x = vec![0f32; 3 * plane];
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            x[c * plane + i] = f32::from(px[c]) / 255.0;
        }
    }
    x
}

/// The network's input size for a `w x h` photo averaged over `ds x ds` blocks: the
/// blocks padded to multiples of [`SegConfig::STRIDE`].
pub fn net_size(w: usize, h: usize, ds: usize) -> (usize, usize) {
    let s = SegConfig::STRIDE;
    let ds = ds.max(1);
    (w.div_ceil(ds).div_ceil(s) * s, h.div_ceil(ds).div_ceil(s) * s)
}

/// The network's input from planar channels `[c, h, w]`: averaged over `ds x ds` blocks
/// (a partial block at the right or bottom edge averages what it has), then padded to
/// [`net_size`] by repeating the last row and column. Returns the planes and their width
/// and height.
pub fn prepare(planar: &[f32], c: usize, w: usize, h: usize, ds: usize) -> (Vec<f32>, usize, usize) {
    planar_means(planar, c, (w, h), ds, net_size(w, h, ds))
}

/// [`prepare`] of [`planar_rgb`] of interleaved RGB bytes, with no planar copy (the same
/// sums in the same order, so the same values bit for bit): what the planner feeds the
/// network for a photo. An image of another size than `w x h` gives zeros.
pub fn prepare_rgb(rgb: &[u8], w: usize, h: usize, ds: usize) -> (Vec<f32>, usize, usize) {
    rgb_means(rgb, (w, h), ds, net_size(w, h, ds))
}

/// The `ds` block means of planar channels, padded to `size` (a short buffer reads as
/// zeros past its end).
fn planar_means(
    planar: &[f32],
    c: usize,
    (w, h): (usize, usize),
    ds: usize,
    size: (usize, usize),
) -> (Vec<f32>, usize, usize) {
    block_means(c, w, h, ds, size, |ch, i| planar.get(ch * w * h + i).copied().unwrap_or(0.0))
}

/// The `ds` block means of interleaved RGB bytes in [0, 1], padded to `size`; zeros for
/// an image of another size than `w x h`.
fn rgb_means(rgb: &[u8], (w, h): (usize, usize), ds: usize, (pw, ph): (usize, usize)) -> (Vec<f32>, usize, usize) {
    if rgb.len() != w * h * 3 {
        return (vec![0.0; 3 * pw * ph], pw, ph);
    }
    let level: [f32; 256] = std::array::from_fn(|b| f32::from(b as u8) / 255.0);
    block_means(3, w, h, ds, (pw, ph), |ch, i| level[usize::from(rgb[i * 3 + ch])])
}

/// [`prepare`] of the `c` channels `value(channel, row-major pixel index)` gives, padded
/// to `pw x ph` (at least the blocks): each block's mean is the sum of its rows' sums,
/// each from -0.0 (as `Iterator::sum` does).
fn block_means(
    c: usize,
    w: usize,
    h: usize,
    ds: usize,
    (pw, ph): (usize, usize),
    value: impl Fn(usize, usize) -> f32,
) -> (Vec<f32>, usize, usize) {
    let ds = ds.max(1);
    let (dw, dh) = (w.div_ceil(ds), h.div_ceil(ds));
    let (pw, ph) = (pw.max(dw), ph.max(dh));
    let mut out = vec![0f32; c * pw * ph];
    if w == 0 || h == 0 {
        return (out, pw, ph);
    }
    for (ch, dst) in out.chunks_exact_mut(pw * ph).enumerate() {
        for y in 0..dh {
            let (y0, y1) = (y * ds, ((y + 1) * ds).min(h));
            let line = &mut dst[y * pw..(y + 1) * pw];
            for (x, r) in line[..dw].iter_mut().enumerate() {
                let (x0, x1) = (x * ds, ((x + 1) * ds).min(w));
                let mut sum = -0.0f32;
                for yy in y0..y1 {
                    let mut row = -0.0f32;
                    for xx in x0..x1 {
                        row += value(ch, yy * w + xx);
                    }
                    sum += row;
                }
                *r = sum / ((y1 - y0) * (x1 - x0)) as f32;
            }
            let last = line[dw - 1];
            line[dw..].fill(last);
        }
        for y in dh..ph {
            dst.copy_within((dh - 1) * pw..dh * pw, y * pw);
        }
    }
    (out, pw, ph)
}

/// The keypoints `[B, K, 2]` (u, v in input pixels of an `in_w x in_h` input) at the
/// peaks of heatmap logits `[B, K, hh, ww]`: the best cell, moved to the vertex of the
/// parabola through it and its two neighbours along each axis (the logits of a map
/// trained against Gaussian labels are a paraboloid near the peak, so this is exact for
/// them: the quadratic step of DARK, Zhang et al. 2020), by at most half a cell. Cell i of
/// stride s is centred on input pixel `s i + (s - 1) / 2`, as in the soft-argmax.
pub fn peak_keypoints(heat: &[f32], [b, k, hh, ww]: [usize; 4], in_w: usize, in_h: usize) -> Vec<f32> {
    let (sx, sy) = (in_w as f32 / ww as f32, in_h as f32 / hh as f32);
    // The vertex offset of the parabola through (-1, l), (0, c), (1, r).
    let vertex = |l: f32, c: f32, r: f32| {
        let curv = l - 2.0 * c + r;
        if curv < 0.0 { (0.5 * (l - r) / curv).clamp(-0.5, 0.5) } else { 0.0 }
    };
    let mut out = Vec::with_capacity(b * k * 2);
    for map in heat.chunks_exact(hh * ww).take(b * k) {
        let best = map.iter().enumerate().max_by(|a, c| a.1.total_cmp(c.1)).map_or(0, |m| m.0);
        let (x, y) = (best % ww, best / ww);
        let at = |x: usize, y: usize| map[y * ww + x];
        let dx = if x > 0 && x + 1 < ww { vertex(at(x - 1, y), at(x, y), at(x + 1, y)) } else { 0.0 };
        let dy = if y > 0 && y + 1 < hh { vertex(at(x, y - 1), at(x, y), at(x, y + 1)) } else { 0.0 };
        out.push((x as f32 + dx) * sx + (sx - 1.0) / 2.0);
        out.push((y as f32 + dy) * sy + (sy - 1.0) / 2.0);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn classes() -> Vec<String> {
        vec!["a".into(), "b".into(), "c".into()]
    }

    #[test]
    fn the_one_pass_input_is_the_planar_one_bit_for_bit() {
        // Odd sizes leave partial blocks at the right and bottom.
        for (w, h, ds) in [(37, 23, 2), (64, 32, 1), (33, 65, 3), (5, 3, 4)] {
            let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919 + i / 3 * 31) % 256) as u8).collect();
            let (a, aw, ah) = prepare(&planar_rgb(&rgb), 3, w, h, ds);
            let (b, bw, bh) = prepare_rgb(&rgb, w, h, ds);
            assert_eq!((aw, ah), (bw, bh));
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "{w}x{h} ds {ds}");
        }
    }

    /// A network small enough for a unit test.
    fn tiny() -> SegConfig {
        SegConfig {
            widths: [4, 4, 8, 8, 8],
            fpn: 8,
            refine: 4,
            classes: classes(),
            threshold: 0.0,
            input_skip: true,
            max_pool: true,
            input_downsample: 1,
            keypoint_peak: false,
            full_head: 0,
        }
    }

    /// [`tiny`] reading a photo at half resolution, its mask back at full resolution.
    fn tiny_full() -> SegConfig {
        SegConfig { input_downsample: 2, full_head: 4, ..tiny() }
    }

    #[test]
    fn the_full_head_is_the_same_network_in_plain_rust_at_the_photo_s_resolution() {
        let device = Device::flex();
        let cfg = tiny_full();
        let (w, h) = (100, 60);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919 + i / 3 * 31) % 256) as u8).collect();
        let (x, pw, ph) = cfg.prepare_rgb(&rgb, w, h);
        assert_eq!((pw, ph, cfg.io_scale()), (128, 64, 1), "the photo padded so that its half is 64 x 32");
        let (planar, _, _) = cfg.prepare(&planar_rgb(&rgb), 3, w, h);
        assert!(planar.iter().zip(&x).all(|(a, b)| a.to_bits() == b.to_bits()));
        let net = cfg.init(&device);
        let want =
            net.forward(Tensor::<4>::from_data(burn::tensor::TensorData::new(x.clone(), [1, 3, ph, pw]), &device));
        assert_eq!(want.mask.dims(), [1, 1, ph, pw]);
        assert_eq!(want.coarse.dims(), [1, 1, ph / 8, pw / 8]);
        let got = net.to_cpu().expect("cpu layers").forward(cpu::Planes::new(3, ph, pw, x).expect("shape"));
        let mask = want.mask.into_data().try_to_vec::<f32>().expect("f32");
        let err = mask.iter().zip(&got.mask.data).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(err < 1e-4, "mask logits differ by {err}");
        assert_eq!((got.heat.h, got.heat.w), (ph / 8, pw / 8));
    }

    #[test]
    fn a_full_head_added_to_a_trained_network_keeps_what_it_had() {
        let device = Device::flex();
        let base = SegConfig { input_downsample: 2, ..tiny() };
        let (w, h) = (64, 64);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 31 + i / 3 * 7) % 256) as u8).collect();
        let net = base.init(&device);
        let (xs, sw, sh) = base.prepare_rgb(&rgb, w, h);
        let small = net.forward(Tensor::<4>::from_data(burn::tensor::TensorData::new(xs, [1, 3, sh, sw]), &device));
        let full = tiny_full().with_full_head(net, &device);
        let (xf, fw, fh) = tiny_full().prepare_rgb(&rgb, w, h);
        let out = full.forward(Tensor::<4>::from_data(burn::tensor::TensorData::new(xf, [1, 3, fh, fw]), &device));
        assert_eq!(out.mask.dims(), [1, 1, 64, 64]);
        let up = resize(small.mask, [64, 64], InterpolateMode::Bilinear).into_data().try_to_vec::<f32>().expect("f32");
        let mask = out.mask.into_data().try_to_vec::<f32>().expect("f32");
        assert!(up.iter().zip(&mask).all(|(p, q)| (p - q).abs() < 1e-4), "the fresh head adds nothing yet");
        let f32s = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().expect("f32");
        let (a, b) = (f32s(small.class), f32s(out.class));
        assert!(a.iter().zip(&b).all(|(p, q)| (p - q).abs() < 1e-4), "the encoder reads the same averaged photo");
        assert!(tiny_full().check().is_ok());
        assert!(SegConfig { input_downsample: 1, ..tiny_full() }.check().unwrap_err().contains("full_head"));
    }

    #[test]
    fn the_cpu_network_predicts_what_the_burn_network_does() {
        let device = Device::flex();
        let (w, h) = (96, 64);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919 + i / 3 * 31) % 256) as u8).collect();
        let (x, pw, ph) = prepare_rgb(&rgb, w, h, 1);
        for max_pool in [true, false] {
            let net = SegConfig { max_pool, ..tiny() }.init(&device);
            let want: SegOutput =
                net.forward(Tensor::<4>::from_data(burn::tensor::TensorData::new(x.clone(), [1, 3, ph, pw]), &device));
            let got = net.to_cpu().expect("cpu layers").forward(cpu::Planes::new(3, ph, pw, x.clone()).expect("shape"));
            let diff = |a: Vec<f32>, b: &[f32]| {
                assert_eq!(a.len(), b.len());
                a.iter().zip(b).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max)
            };
            let f32s = |t: burn::tensor::TensorData| t.try_to_vec::<f32>().expect("f32");
            assert_eq!((got.mask.h, got.mask.w, got.heat.c, got.heat.h, got.heat.w), (ph, pw, 2, ph / 4, pw / 4));
            assert!(diff(f32s(want.mask.clone().into_data()), &got.mask.data) < 1e-4);
            assert!(diff(f32s(want.heat.clone().into_data()), &got.heat.data) < 1e-4);
            assert!(diff(f32s(want.class.clone().into_data()), &got.class) < 1e-4);
            for keypoint_peak in [true, false] {
                let config = SegConfig { keypoint_peak, ..tiny() };
                let kp = want.read_keypoints(&config).expect("f32");
                assert!(diff(kp, &got.keypoints(&config)) < 1e-2, "keypoint_peak {keypoint_peak}");
            }
        }
    }

    #[test]
    fn prepare_averages_blocks_and_pads_by_repeating_the_edge() {
        // One channel, 5 x 3, values x + 10 y; halved: 3 x 2 blocks, padded to 32 x 32.
        let v: Vec<f32> = (0..15).map(|i| (i % 5) as f32 + 10.0 * (i / 5) as f32).collect();
        let (p, pw, ph) = prepare(&v, 1, 5, 3, 2);
        assert_eq!((pw, ph), (32, 32));
        // Block (0, 0): 0, 1, 10, 11; block (2, 0): the lone column 4, 14; block (1, 1): 22, 23.
        assert_eq!(p[0], 5.5);
        assert_eq!(p[2], 9.0);
        assert_eq!(p[32 + 1], 22.5);
        assert_eq!(p[31], p[2], "the last column repeats");
        assert_eq!(&p[31 * 32..32 * 32], &p[32..64], "the last row repeats");
        let (same, w1, h1) = prepare(&v, 1, 5, 3, 1);
        assert_eq!((w1, h1, same[32 + 2], same[32 + 7]), (32, 32, 12.0, 14.0));
    }

    #[test]
    fn peak_keypoints_recover_the_centre_of_a_log_gaussian() {
        // Two maps of 8 x 6 cells over a 32 x 24 input (stride 4): log-Gaussian logits
        // centred between cells read their centre back exactly; a lone peak reads its cell.
        let (hh, ww) = (6, 8);
        let centre = (3.3f32, 2.8f32);
        let mut heat: Vec<f32> = (0..hh * ww)
            .map(|i| {
                let (x, y) = ((i % ww) as f32, (i / ww) as f32);
                -((x - centre.0).powi(2) + (y - centre.1).powi(2)) / 2.0 + 7.0
            })
            .collect();
        let mut lone = vec![0f32; hh * ww];
        lone[2 * ww + 5] = 20.0;
        heat.extend(lone);
        let k = peak_keypoints(&heat, [1, 2, hh, ww], 32, 24);
        assert!((k[0] - (3.3 * 4.0 + 1.5)).abs() < 1e-4 && (k[1] - (2.8 * 4.0 + 1.5)).abs() < 1e-4, "{k:?}");
        assert!((k[2] - 21.5).abs() < 1e-4 && (k[3] - 9.5).abs() < 1e-4, "{k:?}");
    }

    #[test]
    fn shapes_follow_the_input() {
        let device = Device::flex();
        let net = tiny().init(&device);
        let out = net.forward(Tensor::zeros([2, 3, 64, 96], &device));
        assert_eq!(out.mask.dims(), [2, 1, 64, 96]);
        assert_eq!(out.coarse.dims(), [2, 1, 16, 24]);
        assert_eq!(out.class.dims(), [2, 3]);
        assert_eq!(out.keypoints.dims(), [2, 2, 2]);
        assert_eq!(out.heat.dims(), [2, 2, 16, 24]);
    }

    #[test]
    fn weights_round_trip_through_burnpack() {
        let device = Device::flex();
        let cfg = tiny();
        device.seed(3);
        let net = cfg.init(&device);
        let x = Tensor::<4>::ones([1, 3, 64, 64], &device).mul_scalar(0.4);
        let before = net.forward(x.clone()).mask.into_data().try_to_vec::<f32>().expect("f32");
        let dir = std::env::temp_dir().join(format!("seg-roundtrip-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let p = dir.join("model.bpk");
        net.save_file(&p).expect("save");
        device.seed(4);
        let fresh = cfg.init(&device);
        let differs = fresh.forward(x.clone()).mask.into_data().try_to_vec::<f32>().expect("f32");
        assert_ne!(before, differs, "another seed, other weights");
        let loaded = fresh.try_load_file(&p).expect("load");
        let after = loaded.forward(x).mask.into_data().try_to_vec::<f32>().expect("f32");
        assert_eq!(before, after);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn space_to_depth_inverts_depth_to_space() {
        let device = Device::flex();
        let v: Vec<f32> = (0..4 * 6).map(|i| i as f32).collect();
        let x = Tensor::<1>::from_floats(v.as_slice(), &device).reshape([1, 4, 2, 3]);
        let back = space_to_depth(depth_to_space(x, 2), 2).into_data().try_to_vec::<f32>().expect("f32");
        assert_eq!(back, v);
        let v: Vec<f32> = (0..16 * 6).map(|i| i as f32).collect();
        let x = Tensor::<1>::from_floats(v.as_slice(), &device).reshape([1, 16, 2, 3]);
        let y = depth_to_space(x.clone(), 4);
        assert_eq!(y.dims(), [1, 1, 8, 12]);
        let back = space_to_depth(y, 4).into_data().try_to_vec::<f32>().expect("f32");
        assert_eq!(back, v);
        let planes = cpu::Planes::new(16, 2, 3, v.clone()).expect("shape");
        assert_eq!(space_to_depth_planes(&depth_to_space_planes(&planes, 4), 4).data, v);
    }

    #[test]
    fn depth_to_space_places_sub_pixels() {
        let device = Device::flex();
        // Channels 0..4 of a 1x2 grid: values 10 c + j.
        let v: Vec<f32> = (0..4).flat_map(|c| (0..2).map(move |j| (10 * c + j) as f32)).collect();
        let x = Tensor::<1>::from_floats(v.as_slice(), &device).reshape([1, 4, 1, 2]);
        let y = depth_to_space(x, 2).into_data().try_to_vec::<f32>().expect("f32");
        // Row 0: (c0,j0) (c1,j0) (c0,j1) (c1,j1); row 1 the same with c2, c3.
        assert_eq!(y, vec![0.0, 10.0, 1.0, 11.0, 20.0, 30.0, 21.0, 31.0]);
    }

    #[test]
    fn soft_argmax_reads_a_peak_at_its_pixel_centre() {
        let device = Device::flex();
        // A 4x8 heatmap of stride 4 over a 16x32 input, one sharp peak at row 1, col 5.
        let mut v = vec![-50.0f32; 32];
        v[8 + 5] = 50.0;
        let heat = Tensor::<1>::from_floats(v.as_slice(), &device).reshape([1, 1, 4, 8]);
        let kp = soft_argmax(heat, 16, 32, &device).into_data().try_to_vec::<f32>().expect("f32");
        assert!((kp[0] - (5.0 * 4.0 + 1.5)).abs() < 1e-4, "{kp:?}");
        assert!((kp[1] - (4.0 + 1.5)).abs() < 1e-4, "{kp:?}");
    }
}
