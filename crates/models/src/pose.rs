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
//! Where it departs, and why (the measurements behind each: docs/experiments.md,
//! "models::pose"):
//! - One object: one objectness logit and one anchor a cell (no box to regress: the pose
//!   is the output); a frame's pose is read at the cell with the highest objectness.
//! - GroupNorm instead of BatchNorm in the backbone and the BiFPN too: CPU batches are a
//!   few frames, and the network must behave the same in training and at inference.
//! - The "centre" is the middle of the model's bounding box (`centre_mm`), not the
//!   model's origin at the end of the handle: the middle lies on the tool and in the
//!   image more often. `t = c - R centre_mm`.
//! - The network reads a square window of the frame resampled to `input`, with the
//!   window's own intrinsics, in passes ([`PoseNet::estimate`]): the whole frame (a
//!   square round it, padded black) to find the tool, then windows on the centre the
//!   last pass's translation head found, sized by its depth ([`Window::on_centre`]), so
//!   that the tool fills the input whatever its pose. [`PoseCpu::first_pass`] also
//!   offers the first pass's next best cells ([`Starts`]) for [`PoseCpu::follow`] to
//!   start from (`planner::pose::MultiStart`). A whole 640 x 480 frame at full
//!   resolution is too slow to train on 2 cores, and too coarse resized.
//! - Tz is predicted as a virtual depth at the reference focal length `focal_ref` (the
//!   whole-frame window's), since a window's focal length varies with its size:
//!   `Tz = 400 exp(z) fx / focal_ref` mm.
//! - An optional keypoint head (`keypoints`, the CPU recipe's): heatmaps at stride 4 of
//!   seven points (`keypoints_mm`, or the object's box: [`ObjectFrame::keypoints`]), the
//!   rotation from them by PnP ([`PoseNet::decode_keypoints`], `geom::pnp`), the centre
//!   from the translation head. On 2 cores direct regression of the rotation learns
//!   nothing in the time there is, heatmaps of keypoints do; the reference's heads stay
//!   and give the pose where PnP fails.
//! - [`PoseConfig::depth_pass`] (not used by the shipped recipes): one more pass on a
//!   closer window for the centre's depth, the rotation kept from the pass before.
//! - After the network, [`refine_on_silhouette`] (the default of `predict-pose`, `eval
//!   --metric add-s` and `learn-orientation`) refines the pose on the full frame's edges
//!   of the handle and shaft, a body of revolution of known profile ([`TOOL_LATHE`],
//!   `geom::tool::silhouette`): their widths give the depth the small windows cannot, the
//!   profile's ends the position along the axis, the foreshortening and perspective the
//!   tilt; the roll stays the network's. The tilt reader (`crate::tilt`) then corrects
//!   the tilt's sign and size, which the silhouette reads worst.
//! - Rotations are predicted relative to the ray through the window's middle
//!   ([`window_ray`], allocentric as in CDPN and GDR-Net): a window does not show where
//!   in the frame it was cut, so an egocentric rotation could not be read from it.

mod decode;
mod net;
mod plain;
mod tool;
mod window;
use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d};
use burn::tensor::activation::{relu, sigmoid, silu};
use burn::tensor::module::{adaptive_avg_pool2d, interpolate, max_pool2d};
use burn::tensor::ops::{InterpolateMode, InterpolateOptions, MaxPoolOptions};
use burn::tensor::{Device, Tensor, TensorData};
pub use decode::*;
pub use net::*;
pub use plain::{PoseCpu, PoseCpuOutput};
use serde::{Deserialize, Serialize};
pub use tool::*;
pub use window::*;

#[cfg(test)]
impl PoseConfig {
    /// A small network for the tests: `input` a side, these stages, the BiFPN's width
    /// and depth, the reference focal length; two passes, 6D rotations, keypoints.
    pub(crate) fn small(
        input: usize,
        stages: Vec<MbStage>,
        (bifpn_width, bifpn_depth): (usize, usize),
        focal_ref: f32,
    ) -> Self {
        Self {
            input: [input, input],
            stem: 8,
            stages,
            bifpn_width,
            bifpn_depth,
            head_depth: 2,
            refine: 1,
            passes: 2,
            depth_pass: None,
            rotation: RotationRepr::SixD,
            keypoints: true,
            keypoints_mm: Vec::new(),
            object: ObjectFrame { centre_mm: [0.0, 0.0, 75.0], size_mm: [26.0, 26.0, 150.0], focal_ref },
        }
    }
}

/// `h` through `blocks` in turn, the outputs of the blocks `taps` and `tap2` kept: the
/// features the BiFPN and the keypoint head read.
fn tapped<B, X: Clone>(
    blocks: &[B],
    (taps, tap2): (&[usize], Option<usize>),
    mut h: X,
    forward: impl Fn(&B, X) -> X,
) -> (Vec<X>, Option<X>) {
    let (mut c, mut c2) = (Vec::with_capacity(taps.len()), None);
    for (i, b) in blocks.iter().enumerate() {
        h = forward(b, h);
        if taps.contains(&i) {
            c.push(h.clone());
        }
        if tap2 == Some(i) {
            c2 = Some(h.clone());
        }
    }
    (c, c2)
}

/// P3-P7 from C3-C5 (`c`): the laterals 0-2 of C3, C4 and C5, then P6 (C5's lateral 3,
/// pooled) and P7 (P6 pooled).
fn pyramid<X>(c: &[X], lateral: impl Fn(usize, &X) -> X, pool: impl Fn(&X) -> X) -> Vec<X> {
    let p6 = pool(&lateral(3, &c[2]));
    let p7 = pool(&p6);
    vec![lateral(0, &c[0]), lateral(1, &c[1]), lateral(2, &c[2]), p6, p7]
}

/// A photo as the pose chain reads it: interleaved RGB, its `(w, h)` and the camera's
/// intrinsics `[fx, fy, cx, cy]`.
pub type Photo<'a> = (&'a [u8], (usize, usize), [f64; 4]);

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

#[cfg(test)]
mod tests {
    use super::*;

    /// The host's rotations `host` of `xs`, asserted equal to the tensor version
    /// `to_matrix`'s (to float rounding).
    fn on_tensors<const N: usize>(
        xs: &[[f32; N]],
        to_matrix: fn(Tensor<2>) -> Tensor<3>,
        host: fn([f32; N]) -> [[f64; 3]; 3],
        d: &Device,
    ) -> Vec<[[f64; 3]; 3]> {
        let flat: Vec<f32> = xs.iter().flatten().copied().collect();
        let m = to_matrix(Tensor::<2>::from_data(TensorData::new(flat, [xs.len(), N]), d));
        let v = m.into_data().try_to_vec::<f32>().unwrap();
        let hs: Vec<[[f64; 3]; 3]> = xs.iter().map(|x| host(*x)).collect();
        for (j, h) in hs.iter().enumerate() {
            for q in 0..9 {
                assert!((f64::from(v[j * 9 + q]) - h[q / 3][q % 3]).abs() < 1e-5, "{j} {q}");
            }
        }
        hs
    }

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
        for h in on_tensors(&vs, six_d_to_matrix, six_d_of, &d) {
            for a in 0..3 {
                for b in 0..3 {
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
        for h in on_tensors(&rs, axis_angle_to_matrix, rotation_of, &d) {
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
        let stage = |expand, kernel, channels, repeats| MbStage { expand, kernel, stride: 2, channels, repeats };
        let stages = vec![stage(1, 3, 8, 1), stage(2, 3, 8, 1), stage(2, 5, 16, 2), stage(2, 3, 16, 1)];
        let small = PoseConfig::small(128, stages, (8, 1), 123.0);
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
        let two = net.estimate(&small, (&vec![128u8; 64 * 48 * 3], (64, 48), [60.0, 60.0, 32.0, 24.0]), 2, &d);
        assert!(two.t.iter().all(|v| v.is_finite()));
        let bad = PoseConfig { stages: small.stages[..3].to_vec(), ..small.clone() };
        assert!(bad.check().unwrap_err().contains("stride"));
        // The closer last pass keeps the rotation and moves the centre.
        let closer = PoseConfig { depth_pass: Some(0.6), ..small.clone() };
        assert!(closer.check().is_ok());
        let three = net.estimate(&closer, (&vec![128u8; 64 * 48 * 3], (64, 48), [60.0, 60.0, 32.0, 24.0]), 2, &d);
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
