//! The tool pose network: EfficientPose (Bukschat and Vetter 2020) in Burn, for the one
//! object the paper tracks (Sec. V-1 and VI-B-1).
//!
//! Where it follows the reference (`ybkscht/EfficientPose`):
//! - The backbone is EfficientNet: a 3x3 stride-2 stem and stages of MBConv blocks
//!   (1x1 expansion, depthwise kxk, squeeze-excitation at 0.25 of the block's input,
//!   1x1 projection, a residual where the shape allows), swish throughout. [`PoseConfig::phi0`]
//!   is EfficientNet-B0's table (16-24-40-80-112-192-320, repeats 1-2-2-3-3-4-1).
//! - A BiFPN over C3-C5 (the last blocks of stride 8, 16 and 32) gives P3-P7 (P6 a 1x1
//!   convolution and a 3x3 stride-2 max pool of C5, P7 a max pool of P6): top-down then
//!   bottom-up, fast normalised fusion (`relu(w) / (sum + 1e-4)`), a separable 3x3
//!   convolution after each fusion. Width 64 and 3 layers at phi 0.
//! - Heads shared by all levels, of separable 3x3 convolutions with GroupNorm and swish:
//!   a rotation head predicting axis-angle and an iterative refinement subnet that reads
//!   the head's features with the current estimate and adds a correction (`refine`
//!   times), and a translation head predicting the offset of the object's projected
//!   centre from the cell's centre (in units of the level's stride) and its depth Tz,
//!   refined the same way. Tx and Ty follow from the intrinsics:
//!   `Tx = (x - cx) Tz / fx`, `Ty = (y - cy) Tz / fy` ([`decode_translation`]).
//!
//! Where it departs, and why:
//! - One object: the classification head shrinks to one objectness logit a cell, and one
//!   anchor a cell instead of nine (there is no box to regress: the pose is the output).
//!   A frame's pose is read at the cell with the highest objectness over all levels.
//! - GroupNorm instead of BatchNorm in the backbone and the BiFPN too: CPU batches are a
//!   few frames, and the network must behave the same in training and at inference.
//! - The "centre" is the middle of the model's bounding box (`centre_mm`, model frame),
//!   not the model's origin, which for the tool is the end of the handle: the middle
//!   lies on the tool and in the image more often. `t = c - R centre_mm`.
//! - The network reads a square window of the frame resampled to `input`, with the
//!   window's own intrinsics, and runs twice ([`PoseNet::estimate`]): on the whole frame
//!   (a square round it, padded black) to find the tool, then on a window on the centre
//!   the first pass's translation head puts it at, sized by the depth it reads
//!   ([`Window::on_centre`]), so that the tool fills the input whatever the first
//!   rotation. [`PoseCpu::first_pass`] also offers the first pass's next best cells
//!   apart ([`Starts`]) for [`PoseCpu::follow`] to start the later passes from (the
//!   commands try them where the refinement fits the best cell's pose poorly:
//!   `planner::pose::MultiStart`). On 2 cores a network
//!   reading every pixel of a 640 x 480 frame is too slow to train (4.2 s a step of 8 at
//!   320 x 240 with the CPU preset, against 1.0 s at 128 x 128), and a tool 140 mm long
//!   seen from 600 mm is only 35 px long in a 160 x 120 resize of the frame, where depth
//!   cannot be read to the 2 % the ADD threshold asks for.
//! - Since a window's focal length varies with its size, Tz is predicted as a virtual
//!   depth at the reference focal length `focal_ref` (the whole-frame window's):
//!   `Tz = 400 exp(z) fx / focal_ref` mm (the reference predicts `Tz / 1000` m directly
//!   from frames of one focal length).
//! - An optional keypoint head (`keypoints`, the CPU recipe's): heatmaps at stride 4 of
//!   seven points (`keypoints_mm`, or the object's box: [`ObjectFrame::keypoints`])
//!   from P3 upsampled and the backbone's stride-4 features, the rotation from them by
//!   PnP ([`PoseNet::decode_keypoints`], `geom::pnp`), the centre from the translation
//!   head: on held-out renders its centre is several times closer than PnP's, whose
//!   depth a few pixels of error along a nearly straight tool throw far off. Measured here, direct regression of
//!   the rotation from scratch learns nothing on 2 cores in the time there is (neither
//!   this network nor a plain CNN, not even the image-plane direction of the handle:
//!   `train` examples `pose_general`), while dense heatmaps of keypoints do
//!   (`pose_kp`); the heads of the reference stay, and give the pose where PnP fails.
//! - With [`PoseConfig::depth_pass`] (measured, not used by the shipped recipes), one
//!   more pass on a closer window round the centre found (0.65 times the extent instead of
//!   [`WINDOW_FACTOR`]'s 1.3: the handle twice as many pixels wide) gives the centre,
//!   its depth above all; the rotation stays the previous pass's, since a window that
//!   shows only the handle shows little of the blade. Its training windows come from
//!   `augment.window_factors`, and an object larger than the window is assigned to the
//!   level whose anchor is the window's side. Measured on the base checkpoint
//!   (`train` example `pose_oracle`): the true depth alone would take held-out ADD-S
//!   from 22 to 55 %, the true rotation alone to 32 %; but 3000 steps of fine-tuning
//!   with windows of 0.5-1.6 left the closer pass's centre 33 mm off against 27 mm
//!   without it (validation renders), so the CPU recipe reads three passes instead.
//! - After the network, [`refine_on_silhouette`] (the default of `predict-pose`, `eval
//!   --metric add-s` and `learn-orientation`) refines the pose on the full frame's edges
//!   of the handle and shaft, a body of revolution of known profile ([`TOOL_LATHE`],
//!   `geom::silhouette`): their widths give the depth the 128 px windows cannot, the
//!   profile's ends the position along the axis, the foreshortening and perspective the
//!   tilt; the roll stays the network's. Held out: ADD-S 24.2 -> 65.8 %. Then the tilt
//!   reader (`crate::tilt`, a small CNN on a strip along the refined axis) corrects the
//!   tilt's sign and size, which the silhouette reads worst: 65.8 -> 72.7 %.
//! - Rotations are predicted relative to the ray through the window's middle
//!   ([`window_ray`], allocentric as in CDPN and GDR-Net): a window does not show where
//!   in the frame it was cut, so an egocentric rotation could not be read from it.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d};
use burn::tensor::activation::{relu, sigmoid, silu};
use burn::tensor::module::{adaptive_avg_pool2d, interpolate, max_pool2d};
use burn::tensor::ops::{InterpolateMode, InterpolateOptions, MaxPoolOptions};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

mod plain;
pub use plain::{PoseCpu, PoseCpuOutput};

/// One stage of MBConv blocks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MbStage {
    /// Expansion ratio of the 1x1 convolution (1: none).
    pub expand: usize,
    /// Depthwise kernel size.
    pub kernel: usize,
    /// Stride of the stage's first block.
    pub stride: usize,
    /// Output channels.
    pub channels: usize,
    /// Blocks.
    pub repeats: usize,
}

/// The network's sizes (serialised in recipes and checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// Network input `[width, height]`: the frame is resized to it.
    pub input: [usize; 2],
    /// Stem channels.
    pub stem: usize,
    /// Backbone stages; the last stages of stride 8, 16 and 32 give C3, C4, C5.
    pub stages: Vec<MbStage>,
    /// BiFPN width.
    pub bifpn_width: usize,
    /// BiFPN layers.
    pub bifpn_depth: usize,
    /// Head layers (the refinement subnets have one fewer).
    pub head_depth: usize,
    /// Refinement iterations of the rotation and translation.
    pub refine: usize,
    /// Passes of [`PoseNet::estimate`]: the whole frame, then windows round the tool.
    pub passes: usize,
    /// A last pass of [`PoseNet::estimate`] on a closer window round the centre found,
    /// this factor times the extent the object appears at its depth (the other passes use
    /// [`WINDOW_FACTOR`]): only its translation head's centre is taken, its depth read
    /// where the handle is twice as many pixels wide; the rotation stays the previous
    /// passes'. `None`: no such pass.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_pass: Option<f64>,
    /// How the rotation head parametrises a rotation: `axis_angle` (the reference's, 3
    /// numbers) or `six_d` (two columns of the matrix, orthonormalised: Zhou et al. 2019,
    /// continuous where axis-angle is not).
    #[serde(default, skip_serializing_if = "RotationRepr::is_default")]
    pub rotation: RotationRepr,
    /// A keypoint head: heatmaps at stride 4 of the object's [`ObjectFrame::keypoints`],
    /// from P3 upsampled and the backbone's stride-4 features, and the pose from them by
    /// PnP ([`PoseNet::decode_keypoints`]); without it the pose is the rotation and
    /// translation heads' alone.
    #[serde(default, skip_serializing_if = "is_false")]
    pub keypoints: bool,
    /// The keypoints, mm in the model's frame, exactly [`KEYPOINTS`] of them; empty:
    /// the box's middle and face middles ([`ObjectFrame::keypoints`]). Points an image
    /// shows (the ends of a handle, a blade's tip) are learnt faster than the box's,
    /// and a symmetric handle cannot tell its box's side faces apart at all.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub keypoints_mm: Vec<[f32; 3]>,
    /// The object: its box in its own frame and the reference focal length (filled in
    /// from the data by training; recipes leave it out).
    #[serde(default, skip_serializing_if = "ObjectFrame::is_default")]
    pub object: ObjectFrame,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// The rotation head's parametrisation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationRepr {
    /// Axis times angle (the reference's).
    #[default]
    AxisAngle,
    /// Two columns, Gram-Schmidt orthonormalised, the model's z axis first
    /// ([`six_d_to_matrix`]); all zeros is the identity.
    SixD,
}

impl RotationRepr {
    /// Whether it is the reference's axis-angle.
    pub fn is_default(&self) -> bool {
        *self == Self::AxisAngle
    }

    /// Channels of the head.
    pub fn channels(self) -> usize {
        match self {
            Self::AxisAngle => 3,
            Self::SixD => 6,
        }
    }
}

/// Keypoints of [`ObjectFrame::keypoints`].
pub const KEYPOINTS: usize = 7;
/// Stride of the keypoint heatmaps.
pub const KEYPOINT_STRIDE: usize = 4;

/// The heatmap cell coordinate of an input pixel coordinate (cell `i` covers pixels
/// `[s i, s i + s)`, its centre at `s i + (s - 1) / 2`, `s` = [`KEYPOINT_STRIDE`]).
pub fn keypoint_cell(px: f64) -> f64 {
    let s = KEYPOINT_STRIDE as f64;
    (px - (s - 1.0) / 2.0) / s
}

/// What the network knows of the object and the camera it was trained with.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectFrame {
    /// The model's bounding-box middle in its own frame, mm: the point whose projection
    /// and depth the translation head predicts.
    pub centre_mm: [f32; 3],
    /// The bounding box's size, mm: its projected corners give the tool's box in a frame.
    pub size_mm: [f32; 3],
    /// The focal length (px) of the whole-frame window at the input size: depth is
    /// predicted as seen at this focal length.
    pub focal_ref: f32,
}

impl ObjectFrame {
    /// Whether nothing is filled in.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The eight corners of the model's bounding box, mm.
    pub fn corners(&self) -> [[f64; 3]; 8] {
        let (c, s) = (self.centre_mm.map(f64::from), self.size_mm.map(f64::from));
        std::array::from_fn(|i| {
            let sign = |b: usize| if i >> b & 1 == 1 { 0.5 } else { -0.5 };
            [c[0] + sign(0) * s[0], c[1] + sign(1) * s[1], c[2] + sign(2) * s[2]]
        })
    }

    /// Keypoints: the middle of the model's bounding box and the middles of its six
    /// faces, mm (model frame). For an elongated object the two ends of its long axis and
    /// the middle are well defined whatever the roll about it; the four side points carry
    /// the roll.
    pub fn keypoints(&self) -> [[f64; 3]; KEYPOINTS] {
        let (c, s) = (self.centre_mm.map(f64::from), self.size_mm.map(f64::from));
        let mut out = [c; KEYPOINTS];
        for axis in 0..3 {
            out[1 + 2 * axis][axis] -= s[axis] / 2.0;
            out[2 + 2 * axis][axis] += s[axis] / 2.0;
        }
        out
    }

    /// The diagonal of the model's bounding box, mm: the scale of the windows round it.
    pub fn extent(&self) -> f64 {
        self.size_mm.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>().sqrt()
    }

    /// The box `[u0, v0, u1, v1]` (frame pixels) the model's bounding box projects to under
    /// the pose `(r, t)` with intrinsics `[fx, fy, cx, cy]` (corners behind the camera
    /// are taken 1 mm in front of it).
    pub fn projected_box(&self, r: &[[f64; 3]; 3], t: &[f64; 3], k: [f64; 4]) -> [f64; 4] {
        let mut b = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        for p in self.corners() {
            let q: [f64; 3] = std::array::from_fn(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i]);
            let z = q[2].max(1.0);
            let (u, v) = (k[0] * q[0] / z + k[2], k[1] * q[1] / z + k[3]);
            b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
        }
        b
    }
}

impl PoseConfig {
    /// Levels P3..P7.
    pub const LEVELS: usize = 5;
    /// Strides of P3..P7.
    pub const STRIDES: [usize; 5] = [8, 16, 32, 64, 128];

    /// EfficientPose at phi 0: EfficientNet-B0, BiFPN 64 x 3, heads of depth 3, 512 px,
    /// one refinement iteration (the object is filled in from the data when training).
    pub fn phi0() -> Self {
        let s = |expand, kernel, stride, channels, repeats| MbStage { expand, kernel, stride, channels, repeats };
        Self {
            input: [512, 512],
            stem: 32,
            stages: vec![
                s(1, 3, 1, 16, 1),
                s(6, 3, 2, 24, 2),
                s(6, 5, 2, 40, 2),
                s(6, 3, 2, 80, 3),
                s(6, 5, 1, 112, 3),
                s(6, 5, 2, 192, 4),
                s(6, 3, 1, 320, 1),
            ],
            bifpn_width: 64,
            bifpn_depth: 3,
            head_depth: 3,
            refine: 1,
            passes: 2,
            depth_pass: None,
            rotation: RotationRepr::AxisAngle,
            keypoints: false,
            keypoints_mm: Vec::new(),
            object: ObjectFrame::default(),
        }
    }

    /// `[height, width]` of P3..P7 for the configured input (`ceil(n / 2)` a halving).
    pub fn level_sizes(&self) -> [[usize; 2]; 5] {
        let half = |n: usize| n.div_ceil(2);
        let (mut h, mut w) = (half(half(half(self.input[1]))), half(half(half(self.input[0]))));
        let mut out = [[0; 2]; 5];
        for o in &mut out {
            *o = [h, w];
            (h, w) = (half(h), half(w));
        }
        out
    }

    /// The level whose anchor (4 strides: 32 px at P3) is nearest `size_px` in log scale.
    pub fn level_of(size_px: f64) -> usize {
        ((size_px / 32.0).log2().round().max(0.0) as usize).min(Self::LEVELS - 1)
    }

    /// The level whose anchor is the input's side: where an object as large as the window
    /// or larger is assigned in training (the closer pass of [`PoseConfig::depth_pass`]
    /// sees the tool so), and where that pass reads it.
    pub fn window_level(&self) -> usize {
        Self::level_of(self.input[0] as f64)
    }

    /// Checks the sizes: a stage of stride 8, 16 and 32 each, positive widths.
    pub fn check(&self) -> Result<(), String> {
        if self.input.iter().any(|&d| d < 64) {
            return Err(format!("input {:?} is smaller than 64 px", self.input));
        }
        let mut stride = 2;
        for st in &self.stages {
            if st.channels == 0
                || st.repeats == 0
                || st.expand == 0
                || st.kernel % 2 == 0
                || !(1..=2).contains(&st.stride)
            {
                return Err(format!(
                    "stage {st:?}: channels, repeats and expansion must be positive, the kernel odd, the stride 1 or 2"
                ));
            }
            stride *= st.stride;
        }
        if stride != 32 {
            return Err(format!("the stages reach stride {stride}, not 32"));
        }
        if self.input[0] != self.input[1] {
            return Err(format!("input {:?} is not square: the network reads square windows", self.input));
        }
        if let Some(f) = self.depth_pass
            && !(0.2..=2.0).contains(&f)
        {
            return Err(format!("depth_pass {f}: a window factor between 0.2 and 2"));
        }
        if self.bifpn_width == 0 || self.bifpn_depth == 0 || self.head_depth < 2 {
            return Err("BiFPN width and depth must be positive and the heads at least 2 deep".into());
        }
        if !self.keypoints_mm.is_empty() && self.keypoints_mm.len() != KEYPOINTS {
            return Err(format!("keypoints_mm has {} points, not {KEYPOINTS}", self.keypoints_mm.len()));
        }
        if self.keypoints_mm.iter().flatten().any(|c| !c.is_finite()) {
            return Err("keypoints_mm has a coordinate that is not a finite number".into());
        }
        Ok(())
    }

    /// The keypoints the heatmaps stand for, mm in the model's frame: `keypoints_mm`, or
    /// the box's ([`ObjectFrame::keypoints`]) without it.
    pub fn keypoint_model(&self) -> [[f64; 3]; KEYPOINTS] {
        if self.keypoints_mm.len() == KEYPOINTS {
            std::array::from_fn(|i| self.keypoints_mm[i].map(f64::from))
        } else {
            self.object.keypoints()
        }
    }

    /// Builds the network with freshly initialised weights.
    pub fn init(&self, device: &Device) -> PoseNet {
        let mut blocks = Vec::new();
        let mut taps = Vec::new();
        let mut tap2 = None;
        let mut cin = self.stem;
        let mut stride = 2;
        for st in &self.stages {
            for r in 0..st.repeats {
                let s = if r == 0 { st.stride } else { 1 };
                blocks.push(MbConv::new(cin, st.channels, st.expand, st.kernel, s, device));
                cin = st.channels;
            }
            stride *= st.stride;
            let last = blocks.len() - 1;
            if stride == 4 {
                tap2 = Some((last, cin));
            }
            match stride {
                8 | 16 | 32 => {
                    // The last stage of each stride wins.
                    if let Some(t) = taps.iter_mut().find(|t: &&mut (usize, usize, usize)| t.0 == stride) {
                        *t = (stride, last, cin);
                    } else {
                        taps.push((stride, last, cin));
                    }
                }
                _ => {}
            }
        }
        let w = self.bifpn_width;
        let c = |s: usize| taps.iter().find(|t| t.0 == s).map_or(1, |t| t.2);
        let head = |outs: usize| Head::new(w, self.head_depth, outs, 0, device);
        let refine = |outs: usize| Head::new(w, self.head_depth - 1, outs, outs, device);
        PoseNet {
            stem: ConvNorm::new(3, self.stem, 3, 2, 1, device),
            blocks,
            taps: taps.iter().map(|t| t.1).collect(),
            lateral: vec![
                ConvNorm::new(c(8), w, 1, 1, 1, device),
                ConvNorm::new(c(16), w, 1, 1, 1, device),
                ConvNorm::new(c(32), w, 1, 1, 1, device),
                ConvNorm::new(c(32), w, 1, 1, 1, device),
            ],
            bifpn: (0..self.bifpn_depth).map(|_| BiFpnLayer::new(w, device)).collect(),
            objectness: head(1),
            rotation: head(self.rotation.channels()),
            rotation_refine: (0..self.refine).map(|_| refine(self.rotation.channels())).collect(),
            translation: head(3),
            translation_refine: (0..self.refine).map(|_| refine(3)).collect(),
            keypoint_lateral: tap2.filter(|_| self.keypoints).map(|t| ConvNorm::new(t.1, w, 1, 1, 1, device)),
            keypoint_head: self.keypoints.then(|| head(KEYPOINTS)),
            tap2: tap2.filter(|_| self.keypoints).map(|t| t.0),
        }
    }
}

/// GroupNorm with up to 8 groups that divide the channels.
fn norm(c: usize, device: &Device) -> GroupNorm {
    let g = [8, 4, 2, 1].into_iter().find(|g| c.is_multiple_of(*g)).unwrap_or(1);
    GroupNormConfig::new(g, c).init(device)
}

fn conv(cin: usize, cout: usize, k: usize, stride: usize, groups: usize, device: &Device) -> Conv2d {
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
    conv: Conv2d,
    norm: GroupNorm,
}

impl ConvNorm {
    fn new(cin: usize, cout: usize, k: usize, stride: usize, groups: usize, device: &Device) -> Self {
        Self { conv: conv(cin, cout, k, stride, groups, device), norm: norm(cout, device) }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.norm.forward(self.conv.forward(x))
    }
}

/// EfficientNet's mobile inverted bottleneck with squeeze-excitation.
#[derive(Module, Debug)]
pub struct MbConv {
    expand: Option<ConvNorm>,
    depthwise: ConvNorm,
    se_reduce: Conv2d,
    se_expand: Conv2d,
    project: ConvNorm,
    #[module(skip)]
    residual: bool,
}

impl MbConv {
    fn new(cin: usize, cout: usize, expand: usize, k: usize, stride: usize, device: &Device) -> Self {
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

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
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
    depthwise: Conv2d,
    pointwise: Conv2d,
    norm: GroupNorm,
}

impl SepConv {
    fn new(cin: usize, cout: usize, device: &Device) -> Self {
        Self {
            depthwise: conv(cin, cin, 3, 1, cin, device),
            pointwise: conv(cin, cout, 1, 1, 1, device),
            norm: norm(cout, device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.norm.forward(self.pointwise.forward(self.depthwise.forward(x)))
    }

    /// Without the norm: an output layer.
    fn forward_plain(&self, x: Tensor<4>) -> Tensor<4> {
        self.pointwise.forward(self.depthwise.forward(x))
    }
}

/// A weighted fusion node: `conv(swish(sum w_i x_i / (sum w + eps)))`.
#[derive(Module, Debug)]
pub struct Fuse {
    weights: Param<Tensor<1>>,
    conv: SepConv,
}

impl Fuse {
    fn new(w: usize, inputs: usize, device: &Device) -> Self {
        Self { weights: Param::from_tensor(Tensor::ones([inputs], device)), conv: SepConv::new(w, w, device) }
    }

    fn forward(&self, xs: Vec<Tensor<4>>) -> Tensor<4> {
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
    down: Vec<Fuse>,
    /// Bottom-up nodes of P4, P5, P6, P7.
    up: Vec<Fuse>,
}

impl BiFpnLayer {
    fn new(w: usize, device: &Device) -> Self {
        Self {
            down: (0..4).map(|_| Fuse::new(w, 2, device)).collect(),
            up: (0..4).map(|k| Fuse::new(w, if k == 3 { 2 } else { 3 }, device)).collect(),
        }
    }

    fn forward(&self, p: Vec<Tensor<4>>) -> Vec<Tensor<4>> {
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

fn upsample(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    interpolate(x, InterpolateOptions::new(InterpolateMode::Nearest).with_output_size(size))
}

/// 3x3 max pool with stride 2 and padding 1: `ceil(n / 2)`, as the stride-2 convolutions.
fn downsample(x: Tensor<4>) -> Tensor<4> {
    max_pool2d(x, MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]))
}

/// A head: `depth` separable convolutions with GroupNorm and swish, then an output
/// separable convolution; a refinement head reads the features with the current
/// estimate (`extra` channels) concatenated.
#[derive(Module, Debug)]
pub struct Head {
    layers: Vec<SepConv>,
    out: SepConv,
}

impl Head {
    fn new(w: usize, depth: usize, outs: usize, extra: usize, device: &Device) -> Self {
        let layers = (0..depth).map(|k| SepConv::new(if k == 0 { w + extra } else { w }, w, device)).collect();
        Self { layers, out: SepConv::new(w, outs, device) }
    }

    /// The output and the last features.
    fn forward(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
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
    stem: ConvNorm,
    blocks: Vec<MbConv>,
    /// Block indices of C3, C4, C5.
    #[module(skip)]
    taps: Vec<usize>,
    /// 1x1 laterals of C3, C4, C5 and of C5 for P6.
    lateral: Vec<ConvNorm>,
    bifpn: Vec<BiFpnLayer>,
    objectness: Head,
    rotation: Head,
    rotation_refine: Vec<Head>,
    translation: Head,
    translation_refine: Vec<Head>,
    /// 1x1 lateral of the backbone's stride-4 features for the keypoint head.
    keypoint_lateral: Option<ConvNorm>,
    keypoint_head: Option<Head>,
    /// Block index of the stride-4 features.
    #[module(skip)]
    tap2: Option<usize>,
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
const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

impl PoseNet {
    /// `[B, 3, H, W]` RGB in [0, 1] at the configured input size.
    pub fn forward(&self, x: Tensor<4>) -> PoseOutput {
        // ImageNet normalisation, as EfficientNet's.
        let device = x.device();
        let stat =
            |v: [f32; 3]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [3]), &device).reshape([1, 3, 1, 1]);
        let (mean, std) = (stat(IMAGENET_MEAN), stat(IMAGENET_STD));
        let mut h = silu(self.stem.forward((x - mean) / std));
        let mut c = Vec::with_capacity(3);
        let mut c2 = None;
        for (i, b) in self.blocks.iter().enumerate() {
            h = b.forward(h);
            if self.taps.contains(&i) {
                c.push(h.clone());
            }
            if self.tap2 == Some(i) {
                c2 = Some(h.clone());
            }
        }
        let p6 = downsample(self.lateral[3].forward(c[2].clone()));
        let p7 = downsample(p6.clone());
        let mut p = vec![
            self.lateral[0].forward(c[0].clone()),
            self.lateral[1].forward(c[1].clone()),
            self.lateral[2].forward(c[2].clone()),
            p6,
            p7,
        ];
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

/// Rodrigues: axis-angle `[N, 3]` to rotation matrices `[N, 3, 3]` (differentiable; an
/// angle of 0 gives the identity).
pub fn axis_angle_to_matrix(r: Tensor<2>) -> Tensor<3> {
    let n = r.dims()[0];
    let device = r.device();
    let theta2 = r.clone().powi_scalar(2).sum_dim(1).add_scalar(1e-12); // [N, 1]
    let theta = theta2.clone().sqrt();
    // sin(t)/t and (1 - cos t)/t^2, with their limits near 0 by a series.
    let small = theta2.clone().lower_elem(1e-6).float();
    let a = (theta.clone().sin() / theta.clone()) * small.clone().neg().add_scalar(1.0)
        + (theta2.clone().div_scalar(-6.0).add_scalar(1.0)) * small.clone();
    let b = (theta.clone().cos().neg().add_scalar(1.0) / theta2.clone()) * small.clone().neg().add_scalar(1.0)
        + (theta2.div_scalar(-24.0).add_scalar(0.5)) * small;
    let x = r.clone().slice([0..n, 0..1]);
    let y = r.clone().slice([0..n, 1..2]);
    let z = r.slice([0..n, 2..3]);
    let zero = Tensor::<2>::zeros([n, 1], &device);
    // K = [[0, -z, y], [z, 0, -x], [-y, x, 0]].
    let k = Tensor::cat(
        vec![zero.clone(), z.clone().neg(), y.clone(), z, zero.clone(), x.clone().neg(), y.neg(), x, zero],
        1,
    )
    .reshape([n, 3, 3]);
    let eye = Tensor::<2>::eye(3, &device).unsqueeze::<3>().repeat_dim(0, n);
    let k2 = k.clone().matmul(k.clone());
    eye + k * a.reshape([n, 1, 1]) + k2 * b.reshape([n, 1, 1])
}

/// The centre's camera point `[x, y, z]` (mm) from the head's `[dx, dy, z]` at a cell:
/// its pixel `(u, v) = anchor + stride (dx, dy)` at the network's input resolution,
/// `Tz = 400 exp(z) fx / focal_ref`, `Tx = (u - cx) Tz / fx`, `Ty = (v - cy) Tz / fy` with
/// the window's intrinsics `[fx, fy, cx, cy]` at that resolution. (The model's origin is
/// `centre - R centre_mm`.)
pub fn decode_translation(head: [f32; 3], anchor: [f32; 2], stride: f32, k: [f32; 4], focal_ref: f32) -> [f32; 3] {
    let u = anchor[0] + stride * head[0];
    let v = anchor[1] + stride * head[1];
    let tz = 400.0 * head[2].exp() * k[0] / focal_ref;
    [(u - k[2]) * tz / k[0], (v - k[3]) * tz / k[1], tz]
}

/// The centre of cell `(row, col)` at a level of `stride`, input pixels.
pub fn anchor(row: usize, col: usize, stride: usize) -> [f32; 2] {
    [(col as f32 + 0.5) * stride as f32 - 0.5, (row as f32 + 0.5) * stride as f32 - 0.5]
}

/// Rotation matrices `[N, 3, 3]` from the rotation head's rows `[N, C]`: axis-angle
/// when `C` is 3, the 6D parametrisation when it is 6.
pub fn rotation_matrices(r: Tensor<2>) -> Tensor<3> {
    if r.dims()[1] == 6 { six_d_to_matrix(r) } else { axis_angle_to_matrix(r) }
}

/// The 6D parametrisation `[N, 6]` to rotation matrices `[N, 3, 3]`: `a1` stands for the
/// matrix's third column (the model's z axis, the tool's handle) and `a2` for its first
/// (the model's x, the way the blade points), each offset by the identity's; `b1 = a1 /
/// |a1|` is the z column, `b2` the unit part of `a2` normal to it the x column, and
/// `b3 = b1 x b2` the y column. Zhou et al. orthonormalise the first column first; here
/// the axis that a view of the tool shows best goes first, so that the roll about the
/// handle, which only the small blade shows, cannot pull the handle's axis with it.
pub fn six_d_to_matrix(r: Tensor<2>) -> Tensor<3> {
    let n = r.dims()[0];
    let device = r.device();
    let offset =
        Tensor::<1>::from_data(TensorData::new(vec![0.0f32, 0.0, 1.0, 1.0, 0.0, 0.0], [6]), &device).reshape([1, 6]);
    let r = r + offset;
    let a1 = r.clone().slice([0..n, 0..3]);
    let a2 = r.slice([0..n, 3..6]);
    let unit = |v: Tensor<2>| v.clone() / v.powi_scalar(2).sum_dim(1).add_scalar(1e-8).sqrt();
    let b1 = unit(a1);
    let b2 = unit(a2.clone() - b1.clone() * (b1.clone() * a2).sum_dim(1));
    let c = |v: &Tensor<2>, i: usize| v.clone().slice([0..n, i..i + 1]);
    let b3 = Tensor::cat(
        vec![
            c(&b1, 1) * c(&b2, 2) - c(&b1, 2) * c(&b2, 1),
            c(&b1, 2) * c(&b2, 0) - c(&b1, 0) * c(&b2, 2),
            c(&b1, 0) * c(&b2, 1) - c(&b1, 1) * c(&b2, 0),
        ],
        1,
    );
    // Row i of the matrix is (x_i, y_i, z_i) = (b2_i, b3_i, b1_i).
    Tensor::cat(
        vec![c(&b2, 0), c(&b3, 0), c(&b1, 0), c(&b2, 1), c(&b3, 1), c(&b1, 1), c(&b2, 2), c(&b3, 2), c(&b1, 2)],
        1,
    )
    .reshape([n, 3, 3])
}

/// [`six_d_to_matrix`] on the host.
pub fn six_d_of(v: [f32; 6]) -> [[f64; 3]; 3] {
    let a1 = [f64::from(v[0]), f64::from(v[1]), f64::from(v[2]) + 1.0];
    let a2 = [f64::from(v[3]) + 1.0, f64::from(v[4]), f64::from(v[5])];
    let unit = |x: [f64; 3]| {
        let n = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + 1e-8).sqrt();
        x.map(|c| c / n)
    };
    let b1 = unit(a1);
    let d = b1[0] * a2[0] + b1[1] * a2[1] + b1[2] * a2[2];
    let b2 = unit([a2[0] - d * b1[0], a2[1] - d * b1[1], a2[2] - d * b1[2]]);
    let b3 = [b1[1] * b2[2] - b1[2] * b2[1], b1[2] * b2[0] - b1[0] * b2[2], b1[0] * b2[1] - b1[1] * b2[0]];
    [[b2[0], b3[0], b1[0]], [b2[1], b3[1], b1[1]], [b2[2], b3[2], b1[2]]]
}

/// Rotation matrix (row-major) from axis-angle, for decoding on the host.
pub fn rotation_of(r: [f32; 3]) -> [[f64; 3]; 3] {
    let (x, y, z) = (f64::from(r[0]), f64::from(r[1]), f64::from(r[2]));
    let t = (x * x + y * y + z * z).sqrt();
    if t < 1e-9 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let (kx, ky, kz) = (x / t, y / t, z / t);
    let (s, c) = t.sin_cos();
    let v = 1.0 - c;
    [
        [c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s],
        [ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s],
        [kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v],
    ]
}

/// One decoded pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Objectness probability of the cell it was read at.
    pub score: f32,
    /// Model to camera rotation, row-major.
    pub r: [[f64; 3]; 3],
    /// Model origin in the camera frame, mm.
    pub t: [f64; 3],
}

impl Pose {
    /// A pose of rotation `r` and translation `t` (model to camera, mm).
    pub fn from_rt(score: f32, r: &nalgebra::Matrix3<f64>, t: &nalgebra::Vector3<f64>) -> Self {
        Self { score, r: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])), t: (*t).into() }
    }

    /// Its rotation and translation as matrices.
    pub fn rt(&self) -> (nalgebra::Matrix3<f64>, nalgebra::Vector3<f64>) {
        (nalgebra::Matrix3::from_fn(|i, j| self.r[i][j]), nalgebra::Vector3::from(self.t))
    }

    /// The camera point of the object's centre (`centre_mm`), mm.
    pub fn centre(&self, object: &ObjectFrame) -> [f64; 3] {
        let m = object.centre_mm.map(f64::from);
        std::array::from_fn(|i| self.t[i] + (0..3).map(|j| self.r[i][j] * m[j]).sum::<f64>())
    }

    /// The same rotation with the object's centre moved to the camera point `c`, mm.
    pub fn moved_to(self, c: [f64; 3], object: &ObjectFrame) -> Self {
        let m = object.centre_mm.map(f64::from);
        let t = std::array::from_fn(|i| c[i] - (0..3).map(|j| self.r[i][j] * m[j]).sum::<f64>());
        Self { t, ..self }
    }
}

impl PoseNet {
    /// The pose of image `b` of a batch: the cell of highest objectness over all levels,
    /// decoded with the window's intrinsics `[fx, fy, cx, cy]` at the network's input
    /// resolution `size` (the rotation relative to the window's ray, [`window_ray`]).
    pub fn decode(out: &PoseOutput, b: usize, k: [f32; 4], size: usize, object: &ObjectFrame) -> Pose {
        Self::decode_levels(out, b, k, size, object, 0..PoseConfig::LEVELS)
    }

    /// [`PoseNet::decode`] at the best cell of the `levels` only.
    pub fn decode_levels(
        out: &PoseOutput,
        b: usize,
        k: [f32; 4],
        size: usize,
        object: &ObjectFrame,
        levels: std::ops::Range<usize>,
    ) -> Pose {
        let mut best = (f32::NEG_INFINITY, 0usize, 0usize, 0usize);
        for (l, o) in out.objectness.iter().enumerate() {
            if !levels.contains(&l) {
                continue;
            }
            let [_, _, h, w] = o.dims();
            let v = o.clone().slice([b..b + 1, 0..1, 0..h, 0..w]).into_data().try_to_vec::<f32>().unwrap_or_default();
            for (i, &x) in v.iter().enumerate() {
                if x > best.0 {
                    best = (x, l, i / w, i % w);
                }
            }
        }
        let (logit, l, row, col) = best;
        Self::decode_cell(out, b, k, size, object, (l, row, col), logit)
    }

    /// The pose the cell `(level, row, col)` of `out`'s batch item `b` reads, its score
    /// the sigmoid of `logit` (that cell's objectness).
    pub fn decode_cell(
        out: &PoseOutput,
        b: usize,
        k: [f32; 4],
        size: usize,
        object: &ObjectFrame,
        (l, row, col): (usize, usize, usize),
        logit: f32,
    ) -> Pose {
        let cell = |t: &Tensor<4>| -> Vec<f32> {
            let c = t.dims()[1];
            t.clone()
                .slice([b..b + 1, 0..c, row..row + 1, col..col + 1])
                .into_data()
                .try_to_vec::<f32>()
                .unwrap_or_default()
        };
        let at = |v: &[f32], i: usize| v.get(i).copied().unwrap_or(0.0);
        let stride = PoseConfig::STRIDES[l.min(PoseConfig::LEVELS - 1)];
        let rv = cell(&out.rotation[l]);
        let r_net = if rv.len() == 6 {
            six_d_of(std::array::from_fn(|i| at(&rv, i)))
        } else {
            rotation_of([at(&rv, 0), at(&rv, 1), at(&rv, 2)])
        };
        let r = matmul3(&window_ray(k, size), &r_net);
        let tv = cell(&out.translation[l]);
        let c = decode_translation(
            [at(&tv, 0), at(&tv, 1), at(&tv, 2)],
            anchor(row, col, stride),
            stride as f32,
            k,
            object.focal_ref,
        );
        let m = object.centre_mm.map(f64::from);
        let mut t = [0.0; 3];
        for i in 0..3 {
            t[i] = f64::from(c[i]) - (r[i][0] * m[0] + r[i][1] * m[1] + r[i][2] * m[2]);
        }
        Pose { score: 1.0 / (1.0 + (-logit).exp()), r, t }
    }
}

impl PoseNet {
    /// The keypoints of image `b` of a batch in window pixels, each with its confidence:
    /// the heatmap's peak refined by the probability-weighted mean of the 3x3 cells round
    /// it, the confidence the probability there. `None` without a keypoint head.
    pub fn keypoint_pixels(out: &PoseOutput, b: usize) -> Option<Vec<([f64; 2], f64)>> {
        let t = out.keypoints.as_ref()?;
        let [_, k, h, w] = t.dims();
        let v = t.clone().slice([b..b + 1, 0..k, 0..h, 0..w]).into_data().try_to_vec::<f32>().ok()?;
        let s = KEYPOINT_STRIDE as f64;
        Some(
            v.chunks(h * w)
                .map(|logits| {
                    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let e: Vec<f64> = logits.iter().map(|&x| f64::from(x - m).exp()).collect();
                    let z: f64 = e.iter().sum();
                    let i = (0..h * w).max_by(|&a, &c| e[a].total_cmp(&e[c])).unwrap_or(0);
                    let (r0, c0) = ((i / w) as i64, (i % w) as i64);
                    let (mut acc, mut su, mut sv) = (0.0, 0.0, 0.0);
                    for r in (r0 - 1).max(0)..=(r0 + 1).min(h as i64 - 1) {
                        for c in (c0 - 1).max(0)..=(c0 + 1).min(w as i64 - 1) {
                            let p = e[r as usize * w + c as usize] / z;
                            acc += p;
                            su += p * c as f64;
                            sv += p * r as f64;
                        }
                    }
                    let (cu, cv) = if acc > 0.0 { (su / acc, sv / acc) } else { (c0 as f64, r0 as f64) };
                    // Cell i covers pixels [s i, s i + s): its centre is s i + (s - 1) / 2.
                    ([s * cu + (s - 1.0) / 2.0, s * cv + (s - 1.0) / 2.0], acc)
                })
                .collect(),
        )
    }

    /// The pose of image `b` from its keypoints (`points`, mm in the model's frame:
    /// [`PoseConfig::keypoint_model`]) by PnP ([`geom::pnp::solve`]) with the window's
    /// intrinsics `[fx, fy, cx, cy]`, each keypoint weighted by its confidence; the score
    /// is the mean confidence. `None` without a keypoint head or when PnP fails.
    pub fn decode_keypoints(out: &PoseOutput, b: usize, k: [f32; 4], points: &[[f64; 3]]) -> Option<Pose> {
        let kp = Self::keypoint_pixels(out, b)?;
        let model: Vec<nalgebra::Vector3<f64>> = points.iter().map(|p| nalgebra::Vector3::from(*p)).collect();
        let pixels: Vec<[f64; 2]> = kp.iter().map(|p| p.0).collect();
        let weights: Vec<f64> = kp.iter().map(|p| p.1.max(1e-3)).collect();
        let sol = geom::pnp::solve(&model, &pixels, &weights, k.map(f64::from))?;
        let score = (weights.iter().sum::<f64>() / weights.len() as f64) as f32;
        Some(Pose::from_rt(score, &sol.r, &sol.t))
    }
}

/// A square window of a frame that the network reads, resampled to its input size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Left edge, frame pixels (pixel `u` spans `u - 0.5 .. u + 0.5`, so the frame's
    /// left edge is at -0.5).
    pub x0: f64,
    /// Top edge.
    pub y0: f64,
    /// Side, frame pixels.
    pub side: f64,
}

impl Window {
    /// The square round a whole `w x h` frame, centred (the shorter side padded).
    pub fn full((w, h): (usize, usize)) -> Self {
        let side = w.max(h) as f64;
        Self { x0: (w as f64 - side) / 2.0 - 0.5, y0: (h as f64 - side) / 2.0 - 0.5, side }
    }

    /// The square on the projection of the camera point `c` (mm) with intrinsics
    /// `[fx, fy, cx, cy]`, of side `factor` times the size an object of `extent` mm
    /// appears at that depth (at least 16 px): a window that does not depend on the
    /// object's orientation, only on where its centre is.
    pub fn on_centre(c: [f64; 3], extent: f64, k: [f64; 4], factor: f64) -> Self {
        let z = c[2].max(1.0);
        let (u, v) = (k[0] * c[0] / z + k[2], k[1] * c[1] / z + k[3]);
        let side = (factor * extent * k[0] / z).max(16.0);
        Self { x0: u - side / 2.0, y0: v - side / 2.0, side }
    }

    /// The intrinsics `[fx, fy, cx, cy]` of this window resampled to `size x size`, from
    /// the frame's (pixel centres at integers in both).
    pub fn intrinsics(&self, k: [f64; 4], size: usize) -> [f32; 4] {
        let s = self.side / size as f64;
        [(k[0] / s) as f32, (k[1] / s) as f32, ((k[2] - self.x0) / s - 0.5) as f32, ((k[3] - self.y0) / s - 0.5) as f32]
    }
}

/// The rotation taking the camera's optical axis onto the ray through the middle of a
/// `size x size` window with intrinsics `[fx, fy, cx, cy]` (the shortest such rotation).
/// The network predicts rotations relative to it (allocentric, as if the camera looked
/// straight at the window), since a window does not show where in the frame it lies:
/// the same view of the tool in a corner of the frame and in its middle belongs to
/// rotations up to 30 degrees apart. The model-to-camera rotation is `ray * R_net`.
pub fn window_ray(k: [f32; 4], size: usize) -> [[f64; 3]; 3] {
    let m = size as f64 / 2.0 - 0.5;
    let d = [(m - f64::from(k[2])) / f64::from(k[0]), (m - f64::from(k[3])) / f64::from(k[1]), 1.0];
    let n = (d[0] * d[0] + d[1] * d[1] + 1.0).sqrt();
    let d = d.map(|x| x / n);
    // Axis z x d = (-d_y, d_x, 0), angle acos(d_z); Rodrigues with the unnormalised axis.
    let (ax, ay) = (-d[1], d[0]);
    let c = d[2];
    let s2 = ax * ax + ay * ay;
    if s2 < 1e-18 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let f = (1.0 - c) / s2;
    [[1.0 - f * ay * ay, f * ax * ay, ay], [f * ax * ay, 1.0 - f * ax * ax, -ax], [-ay, ax, c]]
}

fn matmul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|q| a[i][q] * b[q][j]).sum()))
}

/// Resamples a window of an interleaved RGB frame of `w0 x h0` to the network's planar
/// input in [0, 1] at `size x size`, the frame first rotated by `angle` radians about the
/// frame pixel `centre` (positive turns `+u` towards `+v`, as [`rotate_pose`] turns the
/// camera's `+x` towards `+y`). Each output pixel averages `n x n` bilinear taps, `n` the
/// window's reduction rounded up (so a 5x reduction does not alias); what comes from
/// outside the frame is black.
pub fn warp_frame(
    rgb: &[u8],
    (w0, h0): (usize, usize),
    win: Window,
    size: usize,
    centre: (f64, f64),
    angle: f64,
) -> Vec<f32> {
    let plane = size * size;
    let mut out = vec![0f32; 3 * plane];
    let scale = win.side / size as f64;
    let taps = (scale.ceil() as usize).clamp(1, 6);
    let (s, c) = angle.sin_cos();
    let px = |x: i64, y: i64| -> [f32; 3] {
        if x < 0 || y < 0 || x >= w0 as i64 || y >= h0 as i64 {
            [0.0; 3]
        } else {
            let i = (y as usize * w0 + x as usize) * 3;
            match rgb.get(i..i + 3) {
                Some(p) => [f32::from(p[0]), f32::from(p[1]), f32::from(p[2])],
                None => [0.0; 3],
            }
        }
    };
    let norm = 1.0 / (255.0 * (taps * taps) as f32);
    // Where tap (tx, ty) of output pixel (x, y) samples the frame: the integer part and
    // the fraction of each coordinate.
    let at = |x: usize, y: usize, tx: usize, ty: usize| {
        // The tap's position in the (rotated) frame, pixel-centre coordinates.
        let fx = x as f64 + (tx as f64 + 0.5) / taps as f64;
        let fy = y as f64 + (ty as f64 + 0.5) / taps as f64;
        let (u, v) = (win.x0 + fx * scale - centre.0, win.y0 + fy * scale - centre.1);
        // The inverse rotation finds where its content came from.
        let (su, sv) = (c * u + s * v + centre.0, -s * u + c * v + centre.1);
        let (fu, fv) = (su.floor(), sv.floor());
        (fu as i64, (su - fu) as f32, fv as i64, (sv - fv) as f32)
    };
    // Unrotated (inference), a tap's column depends on x and tx alone and its row on y
    // and ty: both tables are read off `at` itself, so the values are the same bits.
    type Taps = Vec<(i64, f32)>;
    let (cols, rows): (Taps, Taps) = if angle == 0.0 {
        (
            (0..size * taps).map(|i| at(i / taps, 0, i % taps, 0)).map(|a| (a.0, a.1)).collect(),
            (0..size * taps).map(|i| at(0, i / taps, 0, i % taps)).map(|a| (a.2, a.3)).collect(),
        )
    } else {
        (Vec::new(), Vec::new())
    };
    let tap = |x: usize, y: usize, tx: usize, ty: usize| match (cols.get(x * taps + tx), rows.get(y * taps + ty)) {
        (Some(&(iu, au)), Some(&(iv, av))) => (iu, au, iv, av),
        _ => at(x, y, tx, ty),
    };
    for y in 0..size {
        for x in 0..size {
            let mut acc = [0f32; 3];
            for ty in 0..taps {
                for tx in 0..taps {
                    let (iu, au, iv, av) = tap(x, y, tx, ty);
                    let (p00, p10, p01, p11) = (px(iu, iv), px(iu + 1, iv), px(iu, iv + 1), px(iu + 1, iv + 1));
                    for ch in 0..3 {
                        let top = p00[ch] * (1.0 - au) + p10[ch] * au;
                        let bottom = p01[ch] * (1.0 - au) + p11[ch] * au;
                        acc[ch] += top * (1.0 - av) + bottom * av;
                    }
                }
            }
            for ch in 0..3 {
                out[ch * plane + y * size + x] = acc[ch] * norm;
            }
        }
    }
    out
}

/// The pose `(R, t)` (model to camera) seen by a camera rolled by `-angle` about its
/// optical axis: the pose that matches a frame rotated by `angle` with [`warp_frame`]
/// (exact for square pixels, `fx = fy`).
pub fn rotate_pose(r: [[f64; 3]; 3], t: [f64; 3], angle: f64) -> ([[f64; 3]; 3], [f64; 3]) {
    let (s, c) = angle.sin_cos();
    let rz = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    let mut r2 = [[0.0; 3]; 3];
    let mut t2 = [0.0; 3];
    for i in 0..3 {
        for j in 0..3 {
            r2[i][j] = (0..3).map(|k| rz[i][k] * r[k][j]).sum();
        }
        t2[i] = (0..3).map(|k| rz[i][k] * t[k]).sum();
    }
    (r2, t2)
}

/// The window of the second pass: on the centre the first pass's translation head puts the object at, this
/// many times the size the object's extent appears at its depth ([`Window::on_centre`];
/// the middle of the training windows' range).
pub const WINDOW_FACTOR: f64 = 1.3;
/// The range of the training windows' factor, uniform.
pub const WINDOW_FACTORS: std::ops::Range<f64> = 1.0..1.6;

impl PoseNet {
    /// The tool's pose in an interleaved RGB frame of `w0 x h0` pixels with intrinsics
    /// `[fx, fy, cx, cy]`: the network on the whole frame, then `passes - 1` times on
    /// the window on the centre the last pass found (see the module notes). The same as
    /// [`PoseCpu::estimate`], which the commands use (faster for one frame on a CPU).
    pub fn estimate(
        &self,
        cfg: &PoseConfig,
        rgb: &[u8],
        size: (usize, usize),
        k: [f64; 4],
        passes: usize,
        device: &Device,
    ) -> Pose {
        let s = cfg.input[0];
        estimate_with(cfg, rgb, size, k, passes, |x| {
            self.forward(Tensor::<4>::from_data(TensorData::new(x, [1, 3, s, s]), device))
        })
    }
}

/// How many places the first pass offers the later passes ([`PoseCpu::first_pass`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Starts {
    /// At most this many (1: the best cell alone, as [`PoseNet::estimate`] does).
    pub n: usize,
    /// Each this many frame pixels at least from those before it, where the cells put
    /// the object's centre.
    pub sep_px: f64,
}

impl Starts {
    /// The best cell alone.
    pub const ONE: Self = Self { n: 1, sep_px: 0.0 };
}

/// What the first pass, on the whole frame, reads ([`PoseCpu::first_pass`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FirstPass {
    /// The pose of the best cell (the keypoints' rotation on the translation head's
    /// centre): the estimate where there is one pass.
    pub pose: Pose,
    /// Where the later passes may start: the object's centre (camera frame, mm) at the
    /// cells of highest objectness, [`Starts::sep_px`] apart in the frame, best first;
    /// the first is `pose`'s. Never empty.
    pub starts: Vec<[f64; 3]>,
}

/// The network (`forward`, on planar RGB in 0..1) on the window `win` of the frame, and
/// that window's intrinsics.
fn run_window(
    cfg: &PoseConfig,
    (rgb, size0, k): (&[u8], (usize, usize), [f64; 4]),
    win: Window,
    forward: impl Fn(Vec<f32>) -> PoseOutput,
) -> (PoseOutput, [f32; 4]) {
    let size = cfg.input[0];
    (forward(warp_frame(rgb, size0, win, size, (k[2], k[3]), 0.0)), win.intrinsics(k, size))
}

/// What one pass reads: the pose (the keypoints' rotation, where there is a keypoint head,
/// on the translation head's centre) and the centre (camera frame, mm) the next window
/// sits on. That is the translation head's: measured on held-out renders it is several
/// times closer than the PnP centre, whose depth a few pixels of keypoint error along a
/// nearly straight tool throw far off.
fn read_pass(cfg: &PoseConfig, out: &PoseOutput, kw: [f32; 4]) -> (Pose, [f64; 3]) {
    let heads = PoseNet::decode(out, 0, kw, cfg.input[0], &cfg.object);
    let centre = heads.centre(&cfg.object);
    let pose = match PoseNet::decode_keypoints(out, 0, kw, &cfg.keypoint_model()) {
        Some(kp) => kp.moved_to(centre, &cfg.object),
        None => heads,
    };
    (pose, centre)
}

/// The network's first pass on the whole frame (planar RGB windows through `forward`, as
/// [`estimate_with`]), with up to `starts.n` places to start the later passes from.
fn first_pass_with(
    cfg: &PoseConfig,
    frame: (&[u8], (usize, usize), [f64; 4]),
    starts: Starts,
    forward: impl Fn(Vec<f32>) -> PoseOutput,
) -> FirstPass {
    let (out, kw) = run_window(cfg, frame, Window::full(frame.1), forward);
    let (pose, best) = read_pass(cfg, &out, kw);
    let mut centres = vec![best];
    if starts.n > 1 {
        let k = frame.2;
        let mut cells: Vec<(f32, usize, usize, usize)> = Vec::new();
        for (l, o) in out.objectness.iter().enumerate() {
            let w = o.dims()[3];
            let v = o.clone().into_data().try_to_vec::<f32>().unwrap_or_default();
            cells.extend(v.iter().enumerate().filter(|x| x.1.is_finite()).map(|(i, &x)| (x, l, i / w, i % w)));
        }
        // Stable: among equal logits the first in the order `decode` reads them.
        cells.sort_by(|a, b| b.0.total_cmp(&a.0));
        let image = |c: &[f64; 3]| [k[0] * c[0] / c[2] + k[2], k[1] * c[1] / c[2] + k[3]];
        let mut seen = vec![image(&best)];
        for &(logit, l, row, col) in &cells {
            if centres.len() >= starts.n {
                break;
            }
            let c =
                PoseNet::decode_cell(&out, 0, kw, cfg.input[0], &cfg.object, (l, row, col), logit).centre(&cfg.object);
            if !(c[2] > 1.0 && c.iter().all(|v| v.is_finite())) {
                continue;
            }
            let u = image(&c);
            if seen.iter().all(|q| (q[0] - u[0]).hypot(q[1] - u[1]) >= starts.sep_px) {
                seen.push(u);
                centres.push(c);
            }
        }
    }
    FirstPass { pose, starts: centres }
}

/// The later passes: `passes - 1` times (at least once) the network on the window on the
/// centre the pass before found, from the start `centre`; the last pass's pose.
fn follow_with(
    cfg: &PoseConfig,
    frame: (&[u8], (usize, usize), [f64; 4]),
    passes: usize,
    centre: [f64; 3],
    forward: impl Fn(Vec<f32>) -> PoseOutput,
) -> Pose {
    let mut centre = centre;
    let mut pose = None;
    for _ in 1..passes.max(2) {
        let win = Window::on_centre(centre, cfg.object.extent(), frame.2, WINDOW_FACTOR);
        let (out, kw) = run_window(cfg, frame, win, &forward);
        let (p, c) = read_pass(cfg, &out, kw);
        (pose, centre) = (Some(p), c);
    }
    pose.expect("at least one later pass")
}

/// [`PoseNet::estimate`] with `forward` the network on one window (planar RGB in 0..1,
/// `3 x size x size`): the first pass, the later passes from its best cell, and the
/// depth pass where the config has one.
fn estimate_with(
    cfg: &PoseConfig,
    rgb: &[u8],
    size0: (usize, usize),
    k: [f64; 4],
    passes: usize,
    forward: impl Fn(Vec<f32>) -> PoseOutput,
) -> Pose {
    let frame = (rgb, size0, k);
    let first = first_pass_with(cfg, frame, Starts::ONE, &forward);
    let pose = if passes > 1 { follow_with(cfg, frame, passes, first.starts[0], &forward) } else { first.pose };
    let Some(factor) = cfg.depth_pass else { return pose };
    let win = Window::on_centre(pose.centre(&cfg.object), cfg.object.extent(), k, factor);
    let (out, kw) = run_window(cfg, frame, win, &forward);
    // At the level the window's own size is assigned to in training: the finer
    // levels' detectors take a part of a tool seen this close for a whole one.
    let l = cfg.window_level();
    let heads = PoseNet::decode_levels(&out, 0, kw, cfg.input[0], &cfg.object, l..l + 1);
    pose.moved_to(heads.centre(&cfg.object), &cfg.object)
}

/// How far the blade goes on past [`TOOL_LATHE`]'s end, mm (to the hook's top at 152).
pub const TOOL_BEYOND_MM: f64 = 16.0;

/// The tool's handle and shaft, the body of revolution [`geom::silhouette`] refines a
/// pose on: `(z, r)` of its profile from the handle's rounded end to where the shaft
/// meets the blade, mm (`synth::tool`'s lathe). With the shaft the body is 137 mm long
/// instead of 100, which reads its tilt better: on 182 validation renders the refined
/// ADD-S was 59.9 % against 56.0 % with the handle alone (the shaft's pairs of edges are
/// 3-6 px apart; measured before the misses' costs were split, see `geom::silhouette`).
pub const TOOL_LATHE: [(f64, f64); 12] = [
    (0.5, 5.0),
    (2.0, 9.0),
    (5.0, 11.0),
    (30.0, 12.5),
    (60.0, 13.0),
    (85.0, 11.5),
    (96.0, 8.0),
    (100.0, 5.0),
    (100.5, 2.4),
    (120.0, 2.2),
    (134.0, 2.0),
    (137.0, 1.6),
];

/// The hook at the shaft's end (`synth::tool`'s blade, 3.2 mm wide): its centre line,
/// straight on from the shaft to 146 mm, then an arc of radius 6 mm about `(6, 0, 146)`
/// curling towards `+x` over 1.35 half turns to the tip (the TCP), model coordinates, mm.
pub fn tool_hook_line() -> [[f64; 3]; 18] {
    std::array::from_fn(|i| {
        if i == 0 {
            return [0.0, 0.0, 138.0];
        }
        let a = std::f64::consts::PI * (1.0 - 1.35 * (i - 1) as f64 / 16.0);
        [6.0 + 6.0 * a.cos(), 0.0, 146.0 + 6.0 * a.sin()]
    })
}

/// The pose refined on a foreground mask of the tool (a frame over a photo of the scene
/// without it): turned about the camera ray to the heading, and moved across the view,
/// at which the handle's end and the shaft (from 96 mm) best overlap the mask
/// ([`geom::roll::refine`], shifts up to 8 px), then turned about its own axis to
/// the roll, and moved again, at which the hook of [`tool_hook_line`] on the shaft (from
/// 100.5 mm) does (the same, by roll; with the shaft's last 20 mm alone, R'
/// learned from the true poses of `gen-demos --seed 7` came out 3.5 degrees off, with the
/// whole shaft 1.7). Each step keeps the pose as it was where it finds nothing. The score
/// kept. On `gen-demos --seed 7` and `8`: see `docs/results/pose.md`.
pub fn refine_roll_on_foreground(pose: Pose, fg: &geom::mask::Mask, k: [f64; 4]) -> Pose {
    let line = tool_hook_line();
    let (mut r, mut t) = pose.rt();
    let body = geom::roll::Hook { centre: &[], half_width_mm: 0.0, body: &TOOL_LATHE[6..] };
    if let Some(f) = geom::roll::refine(fg, &body, &r, &t, k, 8, geom::roll::Search::Heading) {
        (r, t) = (f.r, f.t);
    }
    let hook = geom::roll::Hook { centre: &line, half_width_mm: 1.6, body: &TOOL_LATHE[8..] };
    if let Some(f) = geom::roll::refine(fg, &hook, &r, &t, k, 8, geom::roll::Search::Roll) {
        (r, t) = (f.r, f.t);
    }
    Pose::from_rt(pose.score, &r, &t)
}

/// The blade's tip, the TCP, in model coordinates, mm (`tool.json`'s `tcp_in_model_mm`).
pub const TOOL_TCP_MM: [f64; 3] = [8.7239, 0.0, 140.654];

/// The pose with its blade's tip moved to `at` (camera frame, mm: where a tool at work
/// touches the part), then turned about the tip to the heading and tilt at which the
/// whole handle and shaft ([`TOOL_LATHE`]) best overlap the foreground mask
/// ([`geom::roll::pin`]: the handle's far end, 140 mm from the tip, reads the tilt that
/// the widths of the handle's image read poorly), then turned about its axis to the roll
/// at which the hook fits (as in [`refine_roll_on_foreground`], shifts up to 2 px: the
/// roll found before the tilt was corrected was off by 5 degrees on `gen-demos --seed 7`),
/// and pinned and turned again. Each step keeps the pose as it was where it finds
/// nothing; the score kept.
pub fn pin_on_foreground(pose: Pose, fg: &geom::mask::Mask, k: [f64; 4], at: &nalgebra::Vector3<f64>) -> Pose {
    let tip = nalgebra::Vector3::from(TOOL_TCP_MM);
    let line = tool_hook_line();
    let hook = geom::roll::Hook { centre: &line, half_width_mm: 1.6, body: &TOOL_LATHE[8..] };
    let (mut r, mut t) = pose.rt();
    let pin = |r: &nalgebra::Matrix3<f64>| geom::roll::pin(fg, &TOOL_LATHE, r, k, &tip, at);
    if let Some(f) = pin(&r) {
        (r, t) = (f.r, f.t);
        if let Some(f) = geom::roll::refine(fg, &hook, &r, &t, k, 2, geom::roll::Search::Roll) {
            (r, t) = (f.r, f.t);
        }
        if let Some(f) = pin(&r) {
            (r, t) = (f.r, f.t);
        }
    }
    Pose::from_rt(pose.score, &r, &t)
}

/// A pose of the tool refined on the silhouette of its handle and shaft
/// ([`geom::silhouette::refine_pose`] on [`TOOL_LATHE`], placing the axis point 50 mm
/// along it): the depth, the position along the axis and the tilt out of the image
/// from the widths of the handle's image, the roll kept; the score kept. The pose as it
/// was where no handle is found along it (end-on, hidden, too small). `rgb` is the
/// interleaved frame of `w x h` pixels, `k = [fx, fy, cx, cy]`.
pub fn refine_on_silhouette(pose: Pose, rgb: &[u8], size: (usize, usize), k: [f64; 4]) -> Pose {
    refine_on_silhouette_tilted(pose, rgb, size, k, geom::silhouette::Tilt::Either)
}

/// [`refine_on_silhouette`] with the tilt's sign given ([`geom::silhouette::Tilt`]).
pub fn refine_on_silhouette_tilted(
    pose: Pose,
    rgb: &[u8],
    (w, h): (usize, usize),
    k: [f64; 4],
    tilt: geom::silhouette::Tilt,
) -> Pose {
    refine_on_silhouette_fit(pose, rgb, (w, h), k, tilt).0
}

/// [`refine_on_silhouette_tilted`] with what the fit found (how many stations saw the
/// body's edges and how far they were from its silhouette: [`geom::silhouette::Refined`]),
/// `None` where it refined nothing.
pub fn refine_on_silhouette_fit(
    pose: Pose,
    rgb: &[u8],
    (w, h): (usize, usize),
    k: [f64; 4],
    tilt: geom::silhouette::Tilt,
) -> (Pose, Option<geom::silhouette::Refined>) {
    let frame = geom::silhouette::Frame { rgb, width: w, height: h };
    let lathe = geom::silhouette::Lathe { profile: &TOOL_LATHE, beyond_mm: TOOL_BEYOND_MM };
    let (r, t) = pose.rt();
    match geom::silhouette::refine_pose(&frame, &lathe, &r, &t, k, 50.0, tilt) {
        Some(f) => (Pose::from_rt(pose.score, &f.r, &f.t), Some(f)),
        None => (pose, None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn translation_decoding_matches_hand_computed_cases() {
        // fx 307.5, principal point (160, 120), the reference focal length the same.
        let k = [307.5, 307.5, 160.0, 120.0];
        // The centre right on the principal point, 400 mm away.
        let t = decode_translation([0.0, 0.0, 0.0], [160.0, 120.0], 16.0, k, 307.5);
        assert_eq!(t, [0.0, 0.0, 400.0]);
        // Two strides right of the anchor (160 + 32 = 192 px) at 400 e^0.25 mm:
        // x = 32 Tz / 307.5, y = -16 Tz / 307.5.
        let t = decode_translation([2.0, -1.0, 0.25], [160.0, 120.0], 16.0, k, 307.5);
        let tz = 400.0 * 0.25f32.exp();
        assert!((t[2] - tz).abs() < 1e-3);
        assert!((t[0] - 32.0 * tz / 307.5).abs() < 1e-3);
        assert!((t[1] + 16.0 * tz / 307.5).abs() < 1e-3);
        // A window zoomed in 4 times (fx 4 x the reference) reads the same virtual depth
        // as 4 times as far.
        let t = decode_translation([0.0, 0.0, 0.0], [160.0, 120.0], 16.0, [1230.0, 1230.0, 160.0, 120.0], 307.5);
        assert_eq!(t[2], 1600.0);
        // Cell (0, 0) of stride 8 is centred on pixel (3.5, 3.5).
        assert_eq!(anchor(0, 0, 8), [3.5, 3.5]);
        assert_eq!(anchor(2, 1, 16), [23.5, 39.5]);
    }

    #[test]
    fn six_d_on_tensors_matches_the_host_is_orthonormal_and_zero_is_the_identity() {
        let d = Device::flex();
        let vs = [[0.0f32; 6], [0.3, -1.2, 2.0, 0.5, 0.1, -0.7], [-2.0, 0.0, 0.0, 0.0, -3.0, 0.2]];
        let flat: Vec<f32> = vs.iter().flatten().copied().collect();
        let m = six_d_to_matrix(Tensor::<2>::from_data(TensorData::new(flat, [3, 6]), &d));
        let v = m.into_data().try_to_vec::<f32>().unwrap();
        for (j, x) in vs.iter().enumerate() {
            let h = six_d_of(*x);
            for a in 0..3 {
                for b in 0..3 {
                    assert!((f64::from(v[j * 9 + a * 3 + b]) - h[a][b]).abs() < 1e-5, "{j} {a} {b}");
                    let dot: f64 = (0..3).map(|k| h[k][a] * h[k][b]).sum();
                    assert!((dot - f64::from(u8::from(a == b))).abs() < 1e-7);
                }
            }
            let det = h[0][0] * (h[1][1] * h[2][2] - h[1][2] * h[2][1])
                - h[0][1] * (h[1][0] * h[2][2] - h[1][2] * h[2][0])
                + h[0][2] * (h[1][0] * h[2][1] - h[1][1] * h[2][0]);
            assert!((det - 1.0).abs() < 1e-7);
        }
        let (i6, i3) = (six_d_of([0.0; 6]), rotation_of([0.0; 3]));
        assert!((0..9).all(|q| (i6[q / 3][q % 3] - i3[q / 3][q % 3]).abs() < 1e-7), "{i6:?}");
    }

    #[test]
    fn keypoint_heatmaps_decode_to_the_pose_they_were_drawn_from() {
        let object = ObjectFrame { centre_mm: [0.0, 0.0, 76.0], size_mm: [26.0, 26.0, 152.0], focal_ref: 123.0 };
        let k = [250.0f32, 250.0, 70.0, 60.0];
        let g = 32usize;
        let r = nalgebra::Rotation3::from_euler_angles(0.3, -0.9, 1.7).into_inner();
        let t = nalgebra::Vector3::new(10.0, -5.0, 420.0) - r * nalgebra::Vector3::new(0.0, 0.0, 76.0);
        // Bilinear weights on the cells round each projection: the refined peak is exact.
        let mut logits = vec![-40.0f32; KEYPOINTS * g * g];
        for (j, p) in object.keypoints().iter().enumerate() {
            let q = r * nalgebra::Vector3::from(*p) + t;
            let (u, v) = (f64::from(k[0]) * q.x / q.z + f64::from(k[2]), f64::from(k[1]) * q.y / q.z + f64::from(k[3]));
            let (cu, cv) = (keypoint_cell(u), keypoint_cell(v));
            let (c0, r0) = (cu.floor() as usize, cv.floor() as usize);
            let (fu, fv) = (cu - c0 as f64, cv - r0 as f64);
            for (dr, wr) in [(0, 1.0 - fv), (1, fv)] {
                for (dc, wc) in [(0, 1.0 - fu), (1, fu)] {
                    logits[j * g * g + (r0 + dr) * g + c0 + dc] = ((wr * wc) as f32).max(1e-12).ln();
                }
            }
        }
        let d = Device::flex();
        let out = PoseOutput {
            objectness: vec![],
            rotation: vec![],
            translation: vec![],
            keypoints: Some(Tensor::<4>::from_data(TensorData::new(logits, [1, KEYPOINTS, g, g]), &d)),
        };
        let p = PoseNet::decode_keypoints(&out, 0, k, &object.keypoints()).expect("a pose");
        let rp = nalgebra::Matrix3::from_fn(|i, j| p.r[i][j]);
        assert!(geom::frames::angle_between_deg(&rp, &r) < 0.05, "{rp} vs {r}");
        assert!((nalgebra::Vector3::from(p.t) - t).norm() < 0.5, "{:?} vs {t}", p.t);
        assert!(p.score > 0.99);
    }

    #[test]
    fn named_keypoints_replace_the_boxs_and_a_moved_pose_keeps_its_rotation() {
        let mut cfg = PoseConfig::phi0();
        cfg.object = ObjectFrame { centre_mm: [0.0, 0.0, 76.0], size_mm: [26.0, 26.0, 152.0], focal_ref: 123.0 };
        assert_eq!(cfg.keypoint_model(), cfg.object.keypoints());
        let named: Vec<[f32; 3]> = (0..KEYPOINTS).map(|i| [i as f32, 0.5, 20.0 * i as f32]).collect();
        cfg.keypoints_mm = named.clone();
        cfg.check().unwrap();
        assert_eq!(cfg.keypoint_model()[3], [3.0, 0.5, 60.0]);
        cfg.keypoints_mm.pop();
        assert!(cfg.check().unwrap_err().contains("keypoints_mm has 6 points, not 7"));
        cfg.keypoints_mm = named;
        cfg.keypoints_mm[2][1] = f32::NAN;
        assert!(cfg.check().is_err());

        let r = nalgebra::Rotation3::from_euler_angles(0.4, -1.1, 2.0).into_inner();
        let pose =
            Pose { score: 0.7, r: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])), t: [5.0, 6.0, 300.0] };
        let moved = pose.moved_to([-20.0, 14.0, 410.0], &cfg.object);
        assert_eq!((moved.r, moved.score), (pose.r, pose.score));
        let c = moved.centre(&cfg.object);
        for (a, b) in c.iter().zip([-20.0, 14.0, 410.0]) {
            assert!((a - b).abs() < 1e-9, "{c:?}");
        }
    }

    #[test]
    fn the_window_ray_turns_the_optical_axis_onto_the_windows_middle() {
        let k = [615.0f64, 615.0, 320.0, 240.0];
        for (c, f) in [([0.0, 0.0, 400.0], 1.3), ([-150.0, 90.0, 300.0], 1.0), ([200.0, -160.0, 550.0], 1.6)] {
            let win = Window::on_centre(c, 150.0, k, f);
            let kw = win.intrinsics(k, 128);
            let r = window_ray(kw, 128);
            // Orthonormal with determinant 1.
            for i in 0..3 {
                for j in 0..3 {
                    let dot: f64 = (0..3).map(|q| r[q][i] * r[q][j]).sum();
                    assert!((dot - f64::from(u8::from(i == j))).abs() < 1e-12);
                }
            }
            // Its third column is the direction of the window's centre point `c`.
            let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            for i in 0..3 {
                assert!((r[i][2] - c[i] / n).abs() < 1e-6, "{c:?} {r:?}");
            }
            // The window's side is f times the extent's size at that depth.
            assert!((win.side - f * 150.0 * 615.0 / c[2]).abs() < 1e-9);
        }
        let centred = window_ray(Window::on_centre([0.0, 0.0, 400.0], 150.0, k, 1.3).intrinsics(k, 128), 128);
        assert!((0..9).all(|q| (centred[q / 3][q % 3] - f64::from(u8::from(q % 4 == 0))).abs() < 1e-12));
    }

    #[test]
    fn rodrigues_on_tensors_matches_the_host_and_is_orthonormal() {
        let d = Device::flex();
        let rs = [[0.0f32, 0.0, 0.0], [0.3, -1.2, 2.0], [1e-5, 0.0, 0.0], [3.0, 0.1, -0.2]];
        let flat: Vec<f32> = rs.iter().flatten().copied().collect();
        let m = axis_angle_to_matrix(Tensor::<2>::from_data(TensorData::new(flat, [4, 3]), &d));
        let v = m.into_data().try_to_vec::<f32>().unwrap();
        for (j, r) in rs.iter().enumerate() {
            let h = rotation_of(*r);
            for a in 0..3 {
                for b in 0..3 {
                    assert!((f64::from(v[j * 9 + a * 3 + b]) - h[a][b]).abs() < 1e-5, "{j} {a} {b}");
                }
            }
            for a in 0..3 {
                for b in 0..3 {
                    let dot: f64 = (0..3).map(|k| h[a][k] * h[b][k]).sum();
                    assert!((dot - f64::from(u8::from(a == b))).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn phi0_is_efficientnet_b0_and_a_forward_gives_five_levels() {
        let cfg = PoseConfig::phi0();
        cfg.check().unwrap();
        let small = PoseConfig {
            input: [128, 128],
            stem: 8,
            stages: vec![
                MbStage { expand: 1, kernel: 3, stride: 2, channels: 8, repeats: 1 },
                MbStage { expand: 2, kernel: 3, stride: 2, channels: 8, repeats: 1 },
                MbStage { expand: 2, kernel: 5, stride: 2, channels: 16, repeats: 2 },
                MbStage { expand: 2, kernel: 3, stride: 2, channels: 16, repeats: 1 },
            ],
            bifpn_width: 8,
            bifpn_depth: 1,
            head_depth: 2,
            refine: 1,
            passes: 2,
            depth_pass: None,
            rotation: RotationRepr::SixD,
            keypoints: true,
            keypoints_mm: Vec::new(),
            object: ObjectFrame { centre_mm: [0.0, 0.0, 75.0], size_mm: [26.0, 26.0, 150.0], focal_ref: 123.0 },
        };
        small.check().unwrap();
        let d = Device::flex();
        let net = small.init(&d);
        let out = net.forward(Tensor::zeros([1, 3, 128, 128], &d));
        let dims: Vec<[usize; 4]> = out.translation.iter().map(Tensor::dims).collect();
        assert_eq!(dims, vec![[1, 3, 16, 16], [1, 3, 8, 8], [1, 3, 4, 4], [1, 3, 2, 2], [1, 3, 1, 1]]);
        let sizes: Vec<[usize; 4]> = small.level_sizes().iter().map(|s| [1, 3, s[0], s[1]]).collect();
        assert_eq!(sizes, dims);
        assert_eq!(out.keypoints.as_ref().map(Tensor::dims), Some([1, KEYPOINTS, 32, 32]));
        let plain = PoseConfig { keypoints: false, ..small.clone() };
        assert!(plain.init(&d).forward(Tensor::zeros([1, 3, 128, 128], &d)).keypoints.is_none());
        let p = PoseNet::decode(&out, 0, [100.0, 100.0, 64.0, 64.0], 128, &small.object);
        assert!(p.score > 0.0 && p.score < 1.0);
        let two = net.estimate(&small, &vec![128u8; 64 * 48 * 3], (64, 48), [60.0, 60.0, 32.0, 24.0], 2, &d);
        assert!(two.t.iter().all(|v| v.is_finite()));
        let bad = PoseConfig { stages: small.stages[..3].to_vec(), ..small.clone() };
        assert!(bad.check().unwrap_err().contains("stride"));
        // The closer last pass keeps the rotation and moves the centre.
        let closer = PoseConfig { depth_pass: Some(0.6), ..small.clone() };
        assert!(closer.check().is_ok());
        let three = net.estimate(&closer, &vec![128u8; 64 * 48 * 3], (64, 48), [60.0, 60.0, 32.0, 24.0], 2, &d);
        assert_eq!(three.r, two.r);
        assert!(three.t.iter().all(|v| v.is_finite()) && three.t != two.t);
        let bad = PoseConfig { depth_pass: Some(3.0), ..small.clone() };
        assert!(bad.check().unwrap_err().contains("depth_pass"));
        let bad = PoseConfig { input: [128, 96], ..small };
        assert!(bad.check().unwrap_err().contains("square"));
    }

    #[test]
    fn a_rotated_frame_and_its_rotated_pose_agree() {
        // A bright pixel at frame pixel (400, 100), principal point (320, 240), f 615.
        let (w0, h0) = (640usize, 480usize);
        let mut rgb = vec![0u8; w0 * h0 * 3];
        for dy in 0..2 {
            for dx in 0..2 {
                let i = ((100 + dy) * w0 + 400 + dx) * 3;
                rgb[i..i + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
        let angle = 0.7f64;
        let win = Window { x0: 79.5, y0: -0.5, side: 480.0 };
        let x = warp_frame(&rgb, (w0, h0), win, 240, (320.0, 240.0), angle);
        let k = win.intrinsics([615.0, 615.0, 320.0, 240.0], 240);
        // The 3D point seen at the bright block's centre (400.5, 100.5), at depth 500.
        let p = [(400.5 - 320.0) / 615.0 * 500.0, (100.5 - 240.0) / 615.0 * 500.0, 500.0];
        let ident = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let (_, q) = rotate_pose(ident, p, angle);
        let (u, v) = (f64::from(k[0]) * q[0] / q[2] + f64::from(k[2]), f64::from(k[1]) * q[1] / q[2] + f64::from(k[3]));
        // The brightest output pixel is where the rotated point projects.
        let best = (0..240 * 240).max_by(|&a, &b| x[a].total_cmp(&x[b])).unwrap();
        let (bu, bv) = ((best % 240) as f64, (best / 240) as f64);
        assert!((bu - u).abs() <= 1.0 && (bv - v).abs() <= 1.0, "{bu},{bv} vs {u},{v}");
        // Without rotation, a 2x reduction averages the 2x2 block into one pixel, at
        // ((400.5 - 79.5) / 2 - 0.5, (100.5 + 0.5) / 2 - 0.5) = (160, 50).
        let y = warp_frame(&rgb, (w0, h0), win, 240, (320.0, 240.0), 0.0);
        assert!((y[50 * 240 + 160] - 1.0).abs() < 1e-6);
        // The whole-frame window pads the 640 x 480 frame into a centred square.
        let full = Window::full((640, 480));
        assert_eq!((full.x0, full.y0, full.side), (-0.5, -80.5, 640.0));
        assert_eq!(full.intrinsics([615.0, 615.0, 319.5, 239.5], 128), [123.0, 123.0, 63.5, 63.5]);
    }
}
