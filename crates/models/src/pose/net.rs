//! The network: EfficientNet backbone, BiFPN, heads ([`PoseNet`]) and its forward pass.

use super::*;

/// GroupNorm with up to 8 groups that divide the channels.
pub(super) fn norm(c: usize, device: &Device) -> GroupNorm {
    let g = [8, 4, 2, 1].into_iter().find(|g| c.is_multiple_of(*g)).unwrap_or(1);
    GroupNormConfig::new(g, c).init(device)
}

pub(super) fn conv(cin: usize, cout: usize, k: usize, stride: usize, groups: usize, device: &Device) -> Conv2d {
    let p = k / 2;
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_groups(groups)
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .init(device)
}

/// A convolution (grouped when `groups > 1`) followed by GroupNorm.
#[derive(Module, Debug)]
pub struct ConvNorm {
    pub(super) conv: Conv2d,
    pub(super) norm: GroupNorm,
}

impl ConvNorm {
    pub(super) fn new(cin: usize, cout: usize, k: usize, stride: usize, groups: usize, device: &Device) -> Self {
        Self { conv: conv(cin, cout, k, stride, groups, device), norm: norm(cout, device) }
    }

    pub(super) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.norm.forward(self.conv.forward(x))
    }
}

/// EfficientNet's mobile inverted bottleneck with squeeze-excitation.
#[derive(Module, Debug)]
pub struct MbConv {
    pub(super) expand: Option<ConvNorm>,
    pub(super) depthwise: ConvNorm,
    pub(super) se_reduce: Conv2d,
    pub(super) se_expand: Conv2d,
    pub(super) project: ConvNorm,
    #[module(skip)]
    pub(super) residual: bool,
}

impl MbConv {
    pub(super) fn new(cin: usize, cout: usize, expand: usize, k: usize, stride: usize, device: &Device) -> Self {
        let mid = cin * expand;
        let se = (cin / 4).max(1);
        Self {
            expand: (expand != 1).then(|| ConvNorm::new(cin, mid, 1, 1, 1, device)),
            depthwise: ConvNorm::new(mid, mid, k, stride, mid, device),
            se_reduce: conv(mid, se, 1, 1, 1, device),
            se_expand: conv(se, mid, 1, 1, 1, device),
            project: ConvNorm::new(mid, cout, 1, 1, 1, device),
            residual: cin == cout && stride == 1,
        }
    }

    pub(super) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let h = match &self.expand {
            Some(e) => silu(e.forward(x.clone())),
            None => x.clone(),
        };
        let h = silu(self.depthwise.forward(h));
        let s = adaptive_avg_pool2d(h.clone(), [1, 1]);
        let s = sigmoid(self.se_expand.forward(silu(self.se_reduce.forward(s))));
        let h = self.project.forward(h * s);
        if self.residual { h + x } else { h }
    }
}

/// A depthwise 3x3 convolution, a pointwise one and GroupNorm.
#[derive(Module, Debug)]
pub struct SepConv {
    pub(super) depthwise: Conv2d,
    pub(super) pointwise: Conv2d,
    pub(super) norm: GroupNorm,
}

impl SepConv {
    pub(super) fn new(cin: usize, cout: usize, device: &Device) -> Self {
        Self {
            depthwise: conv(cin, cin, 3, 1, cin, device),
            pointwise: conv(cin, cout, 1, 1, 1, device),
            norm: norm(cout, device),
        }
    }

    pub(super) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.norm.forward(self.pointwise.forward(self.depthwise.forward(x)))
    }

    /// Without the norm: an output layer.
    pub(super) fn forward_plain(&self, x: Tensor<4>) -> Tensor<4> {
        self.pointwise.forward(self.depthwise.forward(x))
    }
}

/// A weighted fusion node: `conv(swish(sum w_i x_i / (sum w + eps)))`.
#[derive(Module, Debug)]
pub struct Fuse {
    pub(super) weights: Param<Tensor<1>>,
    pub(super) conv: SepConv,
}

impl Fuse {
    pub(super) fn new(w: usize, inputs: usize, device: &Device) -> Self {
        Self { weights: Param::from_tensor(Tensor::ones([inputs], device)), conv: SepConv::new(w, w, device) }
    }

    pub(super) fn forward(&self, xs: Vec<Tensor<4>>) -> Tensor<4> {
        let w = relu(self.weights.val());
        let norm = w.clone().sum().add_scalar(1e-4);
        let w = w / norm;
        let mut acc: Option<Tensor<4>> = None;
        for (i, x) in xs.into_iter().enumerate() {
            let wi = w.clone().slice(i..i + 1).reshape([1, 1, 1, 1]);
            let term = x * wi;
            acc = Some(match acc {
                Some(a) => a + term,
                None => term,
            });
        }
        self.conv.forward(silu(acc.expect("a fusion has inputs")))
    }
}

/// One BiFPN layer over P3..P7.
#[derive(Module, Debug)]
pub struct BiFpnLayer {
    /// Top-down nodes of P6, P5, P4, P3.
    pub(super) down: Vec<Fuse>,
    /// Bottom-up nodes of P4, P5, P6, P7.
    pub(super) up: Vec<Fuse>,
}

impl BiFpnLayer {
    pub(super) fn new(w: usize, device: &Device) -> Self {
        Self {
            down: (0..4).map(|_| Fuse::new(w, 2, device)).collect(),
            up: (0..4).map(|k| Fuse::new(w, if k == 3 { 2 } else { 3 }, device)).collect(),
        }
    }

    pub(super) fn forward(&self, p: Vec<Tensor<4>>) -> Vec<Tensor<4>> {
        // Top-down: td[4] = P7; td[i] = fuse(P_i, up(td[i + 1])).
        let mut td: Vec<Option<Tensor<4>>> = vec![None; 5];
        td[4] = Some(p[4].clone());
        for (k, i) in (0..4).rev().enumerate() {
            let above = td[i + 1].clone().expect("filled");
            let size = [p[i].dims()[2], p[i].dims()[3]];
            td[i] = Some(self.down[k].forward(vec![p[i].clone(), upsample(above, size)]));
        }
        // Bottom-up: out[0] = td[0]; out[i] = fuse(P_i, td[i], down(out[i - 1])).
        let mut out = vec![td[0].clone().expect("filled")];
        for i in 1..5 {
            let below = downsample(out[i - 1].clone());
            let node = &self.up[i - 1];
            let o = if i == 4 {
                node.forward(vec![p[4].clone(), below])
            } else {
                node.forward(vec![p[i].clone(), td[i].clone().expect("filled"), below])
            };
            out.push(o);
        }
        out
    }
}

pub(super) fn upsample(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    interpolate(x, InterpolateOptions::new(InterpolateMode::Nearest).with_output_size(size))
}

/// 3x3 max pool with stride 2 and padding 1: `ceil(n / 2)`, as the stride-2 convolutions.
pub(super) fn downsample(x: Tensor<4>) -> Tensor<4> {
    max_pool2d(x, MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]))
}

/// A head: `depth` separable convolutions with GroupNorm and swish, then an output
/// separable convolution; a refinement head reads the features with the current
/// estimate (`extra` channels) concatenated.
#[derive(Module, Debug)]
pub struct Head {
    pub(super) layers: Vec<SepConv>,
    pub(super) out: SepConv,
}

impl Head {
    pub(super) fn new(w: usize, depth: usize, outs: usize, extra: usize, device: &Device) -> Self {
        let layers = (0..depth).map(|k| SepConv::new(if k == 0 { w + extra } else { w }, w, device)).collect();
        Self { layers, out: SepConv::new(w, outs, device) }
    }

    /// The output and the last features.
    pub(super) fn forward(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let mut h = x;
        for l in &self.layers {
            h = silu(l.forward(h));
        }
        (self.out.forward_plain(h.clone()), h)
    }
}

/// The network.
#[derive(Module, Debug)]
pub struct PoseNet {
    pub(super) stem: ConvNorm,
    pub(super) blocks: Vec<MbConv>,
    /// Block indices of C3, C4, C5.
    #[module(skip)]
    pub(super) taps: Vec<usize>,
    /// 1x1 laterals of C3, C4, C5 and of C5 for P6.
    pub(super) lateral: Vec<ConvNorm>,
    pub(super) bifpn: Vec<BiFpnLayer>,
    pub(super) objectness: Head,
    pub(super) rotation: Head,
    pub(super) rotation_refine: Vec<Head>,
    pub(super) translation: Head,
    pub(super) translation_refine: Vec<Head>,
    /// 1x1 lateral of the backbone's stride-4 features for the keypoint head.
    pub(super) keypoint_lateral: Option<ConvNorm>,
    pub(super) keypoint_head: Option<Head>,
    /// Block index of the stride-4 features.
    #[module(skip)]
    pub(super) tap2: Option<usize>,
}

/// Per level, `[B, C, H, W]` maps.
#[derive(Debug, Clone)]
pub struct PoseOutput {
    /// Objectness logits, `[B, 1, H, W]` per level.
    pub objectness: Vec<Tensor<4>>,
    /// Axis-angle rotation (model to camera), `[B, 3, H, W]` per level.
    pub rotation: Vec<Tensor<4>>,
    /// `[dx, dy, z]` per cell: the centre's offset from the cell's centre in strides,
    /// and `z` with `Tz = 400 exp(z) fx / focal_ref` mm, `[B, 3, H, W]` per level.
    pub translation: Vec<Tensor<4>>,
    /// Keypoint heatmap logits at stride 4, `[B, KEYPOINTS, H/4, W/4]`, with a keypoint
    /// head.
    pub keypoints: Option<Tensor<4>>,
}

/// The per-channel mean and standard deviation the network's input is normalised by
/// (ImageNet's, as EfficientNet's), in both forward passes.
pub(super) const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub(super) const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

impl PoseNet {
    /// `[B, 3, H, W]` RGB in [0, 1] at the configured input size.
    pub fn forward(&self, x: Tensor<4>) -> PoseOutput {
        // ImageNet normalisation, as EfficientNet's.
        let device = x.device();
        let stat =
            |v: [f32; 3]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [3]), &device).reshape([1, 3, 1, 1]);
        let (mean, std) = (stat(IMAGENET_MEAN), stat(IMAGENET_STD));
        let h = silu(self.stem.forward((x - mean) / std));
        let (c, c2) = super::tapped(&self.blocks, (&self.taps, self.tap2), h, |b, h| b.forward(h));
        let mut p = super::pyramid(&c, |i, x| self.lateral[i].forward(x.clone()), |x| downsample(x.clone()));
        for layer in &self.bifpn {
            p = layer.forward(p);
        }
        let keypoints = match (&self.keypoint_lateral, &self.keypoint_head, c2) {
            (Some(lat), Some(head), Some(c2)) => {
                let size = [c2.dims()[2], c2.dims()[3]];
                Some(head.forward(upsample(p[0].clone(), size) + lat.forward(c2)).0)
            }
            _ => None,
        };
        let mut out = PoseOutput { objectness: Vec::new(), rotation: Vec::new(), translation: Vec::new(), keypoints };
        for f in p {
            out.objectness.push(self.objectness.forward(f.clone()).0);
            let (mut r, rf) = self.rotation.forward(f.clone());
            for sub in &self.rotation_refine {
                r = r.clone() + sub.forward(Tensor::cat(vec![rf.clone(), r], 1)).0;
            }
            let (mut t, tf) = self.translation.forward(f);
            for sub in &self.translation_refine {
                t = t.clone() + sub.forward(Tensor::cat(vec![tf.clone(), t], 1)).0;
            }
            out.rotation.push(r);
            out.translation.push(t);
        }
        out
    }
}
