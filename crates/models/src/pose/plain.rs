//! The pose network in plain Rust ([`PoseCpu`], built by [`PoseNet::to_cpu`]), for
//! `predict-pose`, `eval --metric add-s` and `learn-orientation` (through `planner::pose::PoseModel`).
//!
//! At the CPU preset's 128 x 128 input the network is about 30 million multiply-adds a
//! pass, spread over some 400 layers on maps of 1 to 64 x 64 cells; Burn's CPU backend
//! spends most of a pass dispatching those operations (about 25-35 ms a pass here
//! against a few ms of arithmetic). These are the same layers as loops over whole planes
//! ([`crate::cpu`]), with the same weights; the outputs are put back into Burn tensors so
//! that [`PoseNet::decode`] and the keypoints' PnP read them unchanged. The values differ
//! from Burn's in the last bits (another summation order): the tests check the whole
//! forward pass against Burn's on a small random network.

use super::{BiFpnLayer, ConvNorm, Fuse, Head, MbConv, Pose, PoseConfig, PoseNet, PoseOutput, SepConv};
use crate::cpu::{Conv, Depthwise, GroupNorm, Planes, Pointwise, resize_nearest};
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor, TensorData};

/// A convolution of any of the kinds the network has.
#[derive(Debug, Clone)]
enum Layer {
    Point(Pointwise),
    Depth(Depthwise),
    Full(Conv),
}

impl Layer {
    fn from_burn(c: &Conv2d) -> Result<Self, String> {
        let [cout, _, k, _] = c.weight.dims();
        Ok(if c.groups > 1 && c.groups == cout {
            Self::Depth(Depthwise::from_burn(c)?)
        } else if k == 1 {
            Self::Point(Pointwise::from_burn(c)?)
        } else {
            Self::Full(Conv::from_burn(c)?)
        })
    }

    fn forward(&self, x: &Planes) -> Planes {
        match self {
            Self::Point(l) => l.forward(x),
            Self::Depth(l) => l.forward(x),
            Self::Full(l) => l.forward(x),
        }
    }
}

#[derive(Debug, Clone)]
struct ConvNormCpu {
    conv: Layer,
    norm: GroupNorm,
}

impl ConvNormCpu {
    fn new(c: &ConvNorm) -> Result<Self, String> {
        Ok(Self { conv: Layer::from_burn(&c.conv)?, norm: GroupNorm::from_burn(&c.norm)? })
    }

    fn forward(&self, x: &Planes) -> Planes {
        self.norm.forward(self.conv.forward(x), false)
    }
}

#[derive(Debug, Clone)]
struct MbConvCpu {
    expand: Option<ConvNormCpu>,
    depthwise: ConvNormCpu,
    se_reduce: Pointwise,
    se_expand: Pointwise,
    project: ConvNormCpu,
    residual: bool,
}

impl MbConvCpu {
    fn new(b: &MbConv) -> Result<Self, String> {
        Ok(Self {
            expand: b.expand.as_ref().map(ConvNormCpu::new).transpose()?,
            depthwise: ConvNormCpu::new(&b.depthwise)?,
            se_reduce: Pointwise::from_burn(&b.se_reduce)?,
            se_expand: Pointwise::from_burn(&b.se_expand)?,
            project: ConvNormCpu::new(&b.project)?,
            residual: b.residual,
        })
    }

    fn forward(&self, x: Planes) -> Planes {
        let h = match &self.expand {
            Some(e) => e.forward(&x).silu(),
            None => x.clone(),
        };
        let h = self.depthwise.forward(&h).silu();
        let m = h.channel_means();
        let s = Planes { c: m.len(), h: 1, w: 1, data: m };
        let s = self.se_expand.forward(&self.se_reduce.forward(&s).silu());
        let gains: Vec<f32> = s.data.iter().map(|&v| 1.0 / (1.0 + (-v).exp())).collect();
        let h = self.project.forward(&h.scale_channels(&gains));
        if self.residual { h.plus(&x) } else { h }
    }
}

#[derive(Debug, Clone)]
struct SepConvCpu {
    depthwise: Depthwise,
    pointwise: Pointwise,
    norm: GroupNorm,
}

impl SepConvCpu {
    fn new(c: &SepConv) -> Result<Self, String> {
        Ok(Self {
            depthwise: Depthwise::from_burn(&c.depthwise)?,
            pointwise: Pointwise::from_burn(&c.pointwise)?,
            norm: GroupNorm::from_burn(&c.norm)?,
        })
    }

    fn forward(&self, x: &Planes) -> Planes {
        self.norm.forward(self.forward_plain(x), false)
    }

    fn forward_plain(&self, x: &Planes) -> Planes {
        self.pointwise.forward(&self.depthwise.forward(x))
    }
}

#[derive(Debug, Clone)]
struct FuseCpu {
    /// `relu(w) / (sum + 1e-4)`, as the training graph computes them.
    weights: Vec<f32>,
    conv: SepConvCpu,
}

impl FuseCpu {
    fn new(f: &Fuse) -> Result<Self, String> {
        let w: Vec<f32> = crate::cpu::values(f.weights.val())?.into_iter().map(|v| v.max(0.0)).collect();
        let norm = w.iter().sum::<f32>() + 1e-4;
        Ok(Self { weights: w.iter().map(|v| v / norm).collect(), conv: SepConvCpu::new(&f.conv)? })
    }

    fn forward(&self, xs: &[&Planes]) -> Planes {
        self.conv.forward(&Planes::weighted_sum(xs, &self.weights).silu())
    }
}

#[derive(Debug, Clone)]
struct BiFpnCpu {
    down: Vec<FuseCpu>,
    up: Vec<FuseCpu>,
}

impl BiFpnCpu {
    fn new(l: &BiFpnLayer) -> Result<Self, String> {
        Ok(Self {
            down: l.down.iter().map(FuseCpu::new).collect::<Result<_, _>>()?,
            up: l.up.iter().map(FuseCpu::new).collect::<Result<_, _>>()?,
        })
    }

    /// As [`BiFpnLayer::forward`].
    fn forward(&self, p: Vec<Planes>) -> Vec<Planes> {
        let mut td: Vec<Option<Planes>> = vec![None; 5];
        td[4] = Some(p[4].clone());
        for (k, i) in (0..4).rev().enumerate() {
            let above = td[i + 1].as_ref().expect("filled");
            let up = resize_nearest(above, p[i].h, p[i].w);
            td[i] = Some(self.down[k].forward(&[&p[i], &up]));
        }
        let mut out = vec![td[0].take().expect("filled")];
        for i in 1..5 {
            let below = out[i - 1].max_pool3_s2();
            let node = &self.up[i - 1];
            let o = if i == 4 {
                node.forward(&[&p[4], &below])
            } else {
                node.forward(&[&p[i], td[i].as_ref().expect("filled"), &below])
            };
            out.push(o);
        }
        out
    }
}

#[derive(Debug, Clone)]
struct HeadCpu {
    layers: Vec<SepConvCpu>,
    out: SepConvCpu,
}

impl HeadCpu {
    fn new(h: &Head) -> Result<Self, String> {
        Ok(Self {
            layers: h.layers.iter().map(SepConvCpu::new).collect::<Result<_, _>>()?,
            out: SepConvCpu::new(&h.out)?,
        })
    }

    /// The output and the last features, as [`Head::forward`].
    fn forward(&self, x: &Planes) -> (Planes, Planes) {
        let mut h: Option<Planes> = None;
        for l in &self.layers {
            h = Some(l.forward(h.as_ref().unwrap_or(x)).silu());
        }
        let h = h.unwrap_or_else(|| x.clone());
        (self.out.forward_plain(&h), h)
    }
}

/// The pose network's layers with their weights read out of a loaded [`PoseNet`], for
/// inference on one frame at a time without Burn's per-operation overhead.
#[derive(Debug, Clone)]
pub struct PoseCpu {
    stem: ConvNormCpu,
    blocks: Vec<MbConvCpu>,
    taps: Vec<usize>,
    lateral: Vec<ConvNormCpu>,
    bifpn: Vec<BiFpnCpu>,
    objectness: HeadCpu,
    rotation: HeadCpu,
    rotation_refine: Vec<HeadCpu>,
    translation: HeadCpu,
    translation_refine: Vec<HeadCpu>,
    keypoint_lateral: Option<ConvNormCpu>,
    keypoint_head: Option<HeadCpu>,
    tap2: Option<usize>,
}

impl PoseNet {
    /// This network's weights read out into [`PoseCpu`]; an error naming the layer kind
    /// that it cannot run (none of [`PoseConfig::init`]'s).
    pub fn to_cpu(&self) -> Result<PoseCpu, String> {
        let heads = |v: &[Head]| v.iter().map(HeadCpu::new).collect::<Result<Vec<_>, _>>();
        Ok(PoseCpu {
            stem: ConvNormCpu::new(&self.stem)?,
            blocks: self.blocks.iter().map(MbConvCpu::new).collect::<Result<_, _>>()?,
            taps: self.taps.clone(),
            lateral: self.lateral.iter().map(ConvNormCpu::new).collect::<Result<_, _>>()?,
            bifpn: self.bifpn.iter().map(BiFpnCpu::new).collect::<Result<_, _>>()?,
            objectness: HeadCpu::new(&self.objectness)?,
            rotation: HeadCpu::new(&self.rotation)?,
            rotation_refine: heads(&self.rotation_refine)?,
            translation: HeadCpu::new(&self.translation)?,
            translation_refine: heads(&self.translation_refine)?,
            keypoint_lateral: self.keypoint_lateral.as_ref().map(ConvNormCpu::new).transpose()?,
            keypoint_head: self.keypoint_head.as_ref().map(HeadCpu::new).transpose()?,
            tap2: self.tap2,
        })
    }
}

/// The per-level outputs as planes (see [`PoseOutput`]).
#[derive(Debug, Clone)]
pub struct PoseCpuOutput {
    /// Objectness logits per level.
    pub objectness: Vec<Planes>,
    /// The rotation per level.
    pub rotation: Vec<Planes>,
    /// `[dx, dy, z]` per level.
    pub translation: Vec<Planes>,
    /// Keypoint heatmap logits, with a keypoint head.
    pub keypoints: Option<Planes>,
}

impl PoseCpuOutput {
    /// As Burn tensors of batch 1 on `device`, for [`PoseNet::decode`] and the keypoints.
    pub fn to_burn(self, device: &Device) -> PoseOutput {
        let t = |p: Planes| Tensor::<4>::from_data(TensorData::new(p.data, [1, p.c, p.h, p.w]), device);
        PoseOutput {
            objectness: self.objectness.into_iter().map(t).collect(),
            rotation: self.rotation.into_iter().map(t).collect(),
            translation: self.translation.into_iter().map(t).collect(),
            keypoints: self.keypoints.map(t),
        }
    }
}

impl PoseCpu {
    /// The network on one frame: RGB planes in [0, 1] at the configured input size, as
    /// [`PoseNet::forward`] on a batch of one.
    pub fn forward(&self, x: Planes) -> PoseCpuOutput {
        // On one of rayon's threads, so that the layers large enough to split their work
        // hand it on within the pool instead of each waking the pool from outside.
        rayon::scope(|_| self.forward_in_pool(x))
    }

    fn forward_in_pool(&self, x: Planes) -> PoseCpuOutput {
        // ImageNet normalisation, as EfficientNet's.
        let (mean, std) = (super::IMAGENET_MEAN, super::IMAGENET_STD);
        let mut x = x;
        let n = x.h * x.w;
        if n > 0 {
            for (i, plane) in x.data.chunks_exact_mut(n).enumerate().take(3) {
                plane.iter_mut().for_each(|v| *v = (*v - mean[i]) / std[i]);
            }
        }
        let h = self.stem.forward(&x).silu();
        let (c, c2) = super::tapped(&self.blocks, (&self.taps, self.tap2), h, |b, h| b.forward(h));
        let mut p = super::pyramid(&c, |i, x| self.lateral[i].forward(x), Planes::max_pool3_s2);
        for layer in &self.bifpn {
            p = layer.forward(p);
        }
        let keypoints = match (&self.keypoint_lateral, &self.keypoint_head, c2) {
            (Some(lat), Some(head), Some(c2)) => {
                let up = resize_nearest(&p[0], c2.h, c2.w);
                Some(head.forward(&up.plus(&lat.forward(&c2))).0)
            }
            _ => None,
        };
        let mut out =
            PoseCpuOutput { objectness: Vec::new(), rotation: Vec::new(), translation: Vec::new(), keypoints };
        for f in p {
            out.objectness.push(self.objectness.forward(&f).0);
            let (mut r, rf) = self.rotation.forward(&f);
            for sub in &self.rotation_refine {
                let step = sub.forward(&Planes::cat(&[&rf, &r])).0;
                r = r.plus(&step);
            }
            let (mut t, tf) = self.translation.forward(&f);
            for sub in &self.translation_refine {
                let step = sub.forward(&Planes::cat(&[&tf, &t])).0;
                t = t.plus(&step);
            }
            out.rotation.push(r);
            out.translation.push(t);
        }
        out
    }

    /// The first pass on the whole frame, with up to `starts.n` places the later passes
    /// may start from ([`super::FirstPass`]; [`PoseCpu::estimate`] takes the first).
    pub fn first_pass(
        &self,
        cfg: &PoseConfig,
        (rgb, size, k): super::Photo,
        starts: super::Starts,
        device: &Device,
    ) -> super::FirstPass {
        super::first_pass_with(cfg, (rgb, size, k), starts, |x| self.run(cfg, x, device))
    }

    /// The later passes from the start `centre` (camera frame, mm; one of
    /// [`super::FirstPass::starts`]): `passes - 1` windows, each on the centre the one
    /// before found; the last one's pose.
    pub fn follow(
        &self,
        cfg: &PoseConfig,
        (rgb, size, k): super::Photo,
        passes: usize,
        centre: [f64; 3],
        device: &Device,
    ) -> Pose {
        super::follow_with(cfg, (rgb, size, k), passes, centre, |x| self.run(cfg, x, device))
    }

    /// The network on one window of the configured size (planar RGB in 0..1).
    fn run(&self, cfg: &PoseConfig, x: Vec<f32>, device: &Device) -> PoseOutput {
        let s = cfg.input[0];
        let planes = Planes::new(3, s, s, x).expect("the window is 3 x size x size");
        self.forward(planes).to_burn(device)
    }

    /// [`PoseNet::estimate`] with this network: the same windows, passes and decoding.
    pub fn estimate(&self, cfg: &PoseConfig, (rgb, size, k): super::Photo, passes: usize, device: &Device) -> Pose {
        super::estimate_with(cfg, rgb, size, k, passes, |x| self.run(cfg, x, device))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::MbStage;

    fn small() -> PoseConfig {
        let s = |expand, kernel, stride, channels, repeats| MbStage { expand, kernel, stride, channels, repeats };
        let stages = vec![s(1, 3, 1, 8, 1), s(4, 3, 2, 8, 1), s(4, 5, 2, 16, 1), s(4, 3, 2, 16, 2), s(4, 5, 2, 24, 1)];
        PoseConfig::small(64, stages, (16, 2), 60.0)
    }

    fn max_diff(a: &Tensor<4>, b: &Tensor<4>) -> f32 {
        assert_eq!(a.dims(), b.dims());
        let (x, y) = (
            a.clone().into_data().try_to_vec::<f32>().expect("f32"),
            b.clone().into_data().try_to_vec::<f32>().expect("f32"),
        );
        x.iter().zip(&y).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn the_first_pass_offers_starts_apart_and_the_best_one_is_the_estimates() {
        let device = Device::flex();
        let cfg = small();
        let cpu = cfg.init(&device).to_cpu().expect("every layer is supported");
        let (w, h) = (160, 120);
        let frame: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 253) as u8).collect();
        let k = [140.0, 140.0, 80.0, 60.0];
        let image = |c: &[f64; 3]| [k[0] * c[0] / c[2] + k[2], k[1] * c[1] / c[2] + k[3]];
        let one = cpu.first_pass(&cfg, (&frame, (w, h), k), super::super::Starts::ONE, &device);
        assert_eq!(one.starts.len(), 1);
        let starts = super::super::Starts { n: 5, sep_px: 12.0 };
        let many = cpu.first_pass(&cfg, (&frame, (w, h), k), starts, &device);
        assert!((1..=5).contains(&many.starts.len()));
        assert_eq!(many.starts[0], one.starts[0], "the best cell first");
        assert_eq!(many.pose, one.pose);
        for (i, a) in many.starts.iter().enumerate() {
            for b in &many.starts[..i] {
                let (p, q) = (image(a), image(b));
                assert!((p[0] - q[0]).hypot(p[1] - q[1]) >= 12.0, "{a:?} and {b:?} closer than 12 px");
            }
        }
        // With so small a separation every start the cells give is taken.
        let dense = cpu.first_pass(&cfg, (&frame, (w, h), k), super::super::Starts { n: 5, sep_px: 1e-9 }, &device);
        assert_eq!(dense.starts.len(), 5);
        // The later passes from the best start are the estimate, bit for bit; one pass
        // is the first pass's own pose.
        for passes in [2, 3] {
            let followed = cpu.follow(&cfg, (&frame, (w, h), k), passes, one.starts[0], &device);
            assert_eq!(followed, cpu.estimate(&cfg, (&frame, (w, h), k), passes, &device), "{passes} passes");
        }
        assert_eq!(one.pose, cpu.estimate(&cfg, (&frame, (w, h), k), 1, &device));
    }

    #[test]
    fn the_plain_network_is_burns_forward_pass() {
        let device = Device::flex();
        let cfg = small();
        cfg.check().expect("a valid config");
        let net = cfg.init(&device);
        let cpu = net.to_cpu().expect("every layer is supported");
        let n = 3 * 64 * 64;
        let x: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 1000.0).collect();
        let want = net.forward(Tensor::<4>::from_data(TensorData::new(x.clone(), [1, 3, 64, 64]), &device));
        let got = cpu.forward(Planes::new(3, 64, 64, x).expect("shape")).to_burn(&device);
        for l in 0..PoseConfig::LEVELS {
            for (name, a, b) in [
                ("objectness", &got.objectness[l], &want.objectness[l]),
                ("rotation", &got.rotation[l], &want.rotation[l]),
                ("translation", &got.translation[l], &want.translation[l]),
            ] {
                let d = max_diff(a, b);
                assert!(d < 1e-3, "level {l} {name}: max difference {d}");
            }
        }
        let d = max_diff(got.keypoints.as_ref().expect("keypoints"), want.keypoints.as_ref().expect("keypoints"));
        assert!(d < 1e-3, "keypoints: max difference {d}");
        // And the whole estimate, windows and decoding included, on a frame.
        let frame: Vec<u8> = (0..80 * 60 * 3).map(|i| ((i * 31) % 251) as u8).collect();
        let k = [70.0, 70.0, 40.0, 30.0];
        let a = net.estimate(&cfg, (&frame, (80, 60), k), 2, &device);
        let b = cpu.estimate(&cfg, (&frame, (80, 60), k), 2, &device);
        assert!(a.t.iter().all(|v| v.is_finite()), "{:?}", a.t);
        for i in 0..3 {
            assert!((a.t[i] - b.t[i]).abs() < 1e-3 * a.t[i].abs().max(1.0), "t {:?} against {:?}", a.t, b.t);
            for j in 0..3 {
                assert!((a.r[i][j] - b.r[i][j]).abs() < 1e-3, "r {:?} against {:?}", a.r, b.r);
            }
        }
    }
}
