//! The tilt reader: a small CNN that reads how far, and which way, the tool's handle
//! tilts out of the image, from a strip of the frame cut along a pose's projected axis.
//!
//! Why it exists: the silhouette refinement (`geom::tool::silhouette`, after the pose network)
//! gets the handle's image position and direction within a couple of degrees and its
//! depth within 5 mm, but the tilt only from the foreshortening (poor near the image
//! plane, where the cosine is flat) and its sign only from perspective (the nearer end a
//! few per cent wider): the sign and the size of the tilt are most of its failures
//! (docs/experiments.md, "models::tilt"). The strip shows more than the outline: the shading and the
//! self-occlusion of the handle's rounded ends and of its neck, which differ with the
//! sign, and the shape of the hook. The pose network sees the same pixels but is never
//! taught the sign directly (its rotation comes from keypoints of the tool's box by PnP,
//! nearly collinear along the handle).
//!
//! The strip ([`strip`]): `strip[1] x strip[0]` pixels at `mm_per_px` at the depth of the
//! axis point `centre_z_mm` (model `z`), the axis running left to right from the handle's
//! end towards the blade, 2 x 2 samples a pixel; so the tool appears at one scale and
//! direction whatever its pose, and its length in the strip is its foreshortening. The
//! network: seven 3x3 convolutions with BatchNorm and ReLU (stride 2 at the second, fourth
//! and sixth), a 1x1 squeeze, then two dense layers over the flattened map, which keeps
//! where along the strip each feature is. Three outputs: the tilt in radians (positive:
//! the blade's end the farther from the camera; trained with L1), the sign's logit
//! (trained with binary cross-entropy), which decides the side, and (with `depth`; the
//! first readers had none) the log of the axis point's true depth over the pose's: the
//! strip is cut at the pose's scale, so a depth off shows as a handle too wide or too
//! narrow in it. Trained on strips cut on the true pose jittered by about the
//! refinement's errors and on the network's and the refinement's own poses of the
//! training frames (`train::tilt`). After the refinement ([`TiltCpu::correct`],
//! [`TiltRule`]): see docs/results/pose.md.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use geom::tool::silhouette::Frame;
use nalgebra::{Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// The reader's sizes (serialised in recipes and checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltConfig {
    /// The strip's width (along the axis) and height, pixels; multiples of 8.
    pub strip: [usize; 2],
    /// Millimetres a strip pixel spans at the axis point's depth.
    pub mm_per_px: f64,
    /// The model `z` (mm) of the axis point at the strip's middle.
    pub centre_z_mm: f64,
    /// Output channels of the seven convolutions.
    pub widths: [usize; 7],
    /// Channels of the 1x1 squeeze before the dense layers.
    pub squeeze: usize,
    /// Width of the hidden dense layer.
    pub hidden: usize,
    /// A third output: the log of the axis point's true depth over the pose's (the strip
    /// is cut at the pose's scale, so a wrong depth shows as the tool's width in it).
    /// Absent in the first readers' configs, which read no depth.
    #[serde(default)]
    pub depth: bool,
    /// A last output: the logit that the pose the strip is cut on is right (ADD-S within
    /// 0.1 d of the truth), to choose among the poses of several starts (the verifier,
    /// `recipes/verify-cpu.toml`). Absent in the readers' configs, which read none.
    #[serde(default)]
    pub verify: bool,
}

impl TiltConfig {
    /// The CPU preset: a 160 x 48 strip at 1.15 mm a pixel (184 x 55 mm, the tool's 152 mm
    /// and some margin) round the point 68 mm along the axis.
    pub fn cpu() -> Self {
        Self {
            strip: [160, 48],
            mm_per_px: 1.15,
            centre_z_mm: 68.0,
            widths: [12, 24, 24, 48, 48, 64, 64],
            squeeze: 16,
            hidden: 96,
            depth: true,
            verify: false,
        }
    }

    /// The network's outputs: the tilt, the sign's logit, with `depth` the depth's and with
    /// `verify` the verifier's logit, in this order.
    pub fn outputs(&self) -> usize {
        2 + usize::from(self.depth) + usize::from(self.verify)
    }

    /// The sizes' constraints a config file may break.
    pub fn check(&self) -> Result<(), String> {
        let [w, h] = self.strip;
        if w == 0 || h == 0 || w % 8 != 0 || h % 8 != 0 || w > 1024 || h > 1024 {
            return Err(format!("strip must be two multiples of 8 up to 1024, not {w} x {h}"));
        }
        if !(self.mm_per_px > 0.0 && self.mm_per_px.is_finite()) {
            return Err(format!("mm_per_px must be positive, not {}", self.mm_per_px));
        }
        if self.widths.contains(&0) || self.squeeze == 0 || self.hidden == 0 {
            return Err("widths, squeeze and hidden must be positive".into());
        }
        Ok(())
    }

    /// Builds the network with freshly initialised weights.
    pub fn init(&self, device: &Device) -> TiltNet {
        let w = self.widths;
        let ins = [3, w[0], w[1], w[2], w[3], w[4], w[5]];
        let conv = |i: usize| {
            let s = if i % 2 == 1 { 2 } else { 1 };
            Conv2dConfig::new([ins[i], w[i]], [3, 3])
                .with_stride([s, s])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device)
        };
        let cells = (self.strip[0] / 8) * (self.strip[1] / 8);
        TiltNet {
            convs: (0..7).map(conv).collect(),
            norms: w.iter().map(|&c| BatchNormConfig::new(c).init(device)).collect(),
            squeeze: Conv2dConfig::new([w[6], self.squeeze], [1, 1]).init(device),
            fc1: LinearConfig::new(self.squeeze * cells, self.hidden).init(device),
            fc2: LinearConfig::new(self.hidden, self.outputs()).init(device),
        }
    }
}

/// The tilt reader's network ([`TiltConfig::init`]).
#[derive(Module, Debug)]
pub struct TiltNet {
    /// The seven 3x3 convolutions.
    pub convs: Vec<Conv2d>,
    /// Their BatchNorms.
    pub norms: Vec<BatchNorm>,
    /// The 1x1 squeeze.
    pub squeeze: Conv2d,
    /// The hidden dense layer.
    pub fc1: Linear,
    /// The output layer: tilt (radians), the sign's logit and the depth's log ratio.
    pub fc2: Linear,
}

impl TiltNet {
    /// # Shapes
    /// `x`: `[batch, 3, strip[1], strip[0]]` in 0..1 ([`strip`]); out: `[batch, outputs]` (tilt in
    /// radians, positive with the blade's end the farther; the sign's logit, positive
    /// likewise; with `depth`, `ln(true depth / the pose's)` of the axis point).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut h = x.mul_scalar(2.0).sub_scalar(1.0);
        for (c, n) in self.convs.iter().zip(&self.norms) {
            h = relu(n.forward(c.forward(h)));
        }
        let h = relu(self.squeeze.forward(h)); // [batch, squeeze, h / 8, w / 8]
        let [b, c, hh, ww] = h.dims();
        self.fc2.forward(relu(self.fc1.forward(h.reshape([b, c * hh * ww]))))
    }

    /// The reading on the pose `(r, t)` (model to camera, mm) in `frame` with intrinsics
    /// `k`; `None` where no strip can be cut (the axis point behind the camera or the
    /// axis seen end-on).
    pub fn read(
        &self,
        cfg: &TiltConfig,
        (frame, k): (&Frame, [f64; 4]),
        (r, t): (&Matrix3<f64>, &Vector3<f64>),
        device: &Device,
    ) -> Option<TiltReading> {
        let s = strip(cfg, frame, k, r, t, Jitter::default())?;
        let [w, h] = cfg.strip;
        let x = Tensor::<4>::from_data(TensorData::new(s, [1, 3, h, w]), device);
        TiltReading::of_outputs(cfg, &self.forward(x).into_data().try_to_vec::<f32>().ok()?)
    }
}

/// How a reading corrects a refined pose ([`TiltCpu::correct`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TiltRule {
    /// Where the reading's sign disagrees with the pose's and its logit is beyond this
    /// margin, the pose is refined again with the reading's sign.
    pub margin: f64,
    /// Then the tilt's size is set to this blend of the reading's (1) and the pose's (0).
    pub blend: f64,
    /// Where the reader reads depth and finds the pose's off by more than this (the
    /// log of the ratio), the pose is moved along the axis point's ray ...
    pub depth_min: f64,
    /// ... by this share of the reading (in the log).
    pub depth_blend: f64,
    /// 0: the depth is moved on the first reading, the one on the refined pose. n > 0:
    /// it is read instead on the pose with its tilt corrected, and again on the moved
    /// pose, up to n times, each reading past `depth_min` moving it.
    pub depth_reads: usize,
}

impl Default for TiltRule {
    /// The reader's sign whatever its margin, three quarters of its size, and its depth
    /// read twice on the tilt-corrected pose, moving it past 0.05: the rule chosen on the
    /// tool renders' own test split, not on the held-out one (the sweep:
    /// docs/experiments.md, "models::tilt::TiltRule").
    fn default() -> Self {
        Self { margin: 0.0, blend: 0.75, depth_min: 0.05, depth_blend: 1.0, depth_reads: 2 }
    }
}

/// The pose `pose` (already refined on the silhouette) corrected by `read_on`'s reading
/// on a pose in the photo, as `rule` says; the pose as it was where no strip can be cut
/// (what the readers share; a probe can pass its own).
pub fn correct_with(
    cfg: &TiltConfig,
    pose: crate::pose::Pose,
    (rgb, (w, h), k): crate::pose::Photo,
    rule: TiltRule,
    read_on: impl Fn(&Frame, &Matrix3<f64>, &Vector3<f64>) -> Option<TiltReading>,
) -> crate::pose::Pose {
    let frame = Frame { rgb, width: w, height: h };
    let (r, t) = pose.rt();
    let Some(read) = read_on(&frame, &r, &t) else { return pose };
    let own = tilt_of(cfg, &r, &t);
    // The depth the reading on `(r, t)` moves the axis point to, where it moves it.
    let moved = |d: Option<f64>, r: &Matrix3<f64>, t: &Vector3<f64>| {
        d.filter(|d| d.abs() > rule.depth_min).map(|d| axis_point(cfg, r, t).z * (rule.depth_blend * d).exp())
    };
    let depth_to = if rule.depth_reads == 0 { moved(read.depth, &r, &t) } else { None };
    let pose = if (read.logit > 0.0) != (own > 0.0) && read.logit.abs() > rule.margin {
        let tilt =
            if read.logit > 0.0 { geom::tool::silhouette::Tilt::Away } else { geom::tool::silhouette::Tilt::Toward };
        crate::pose::refine_on_silhouette_tilted(pose, (rgb, (w, h), k), tilt)
    } else {
        pose
    };
    let (r, t) = pose.rt();
    let own = tilt_of(cfg, &r, &t);
    let size = rule.blend * read.tilt.abs() + (1.0 - rule.blend) * own.abs();
    let (r, t) = geom::tool::silhouette::with_tilt(&r, &t, cfg.centre_z_mm, size * own.signum()).unwrap_or((r, t));
    let mut t = depth_to.map_or(t, |z| at_depth(cfg, &r, &t, z));
    for _ in 0..rule.depth_reads {
        let Some(z) = moved(read_on(&frame, &r, &t).and_then(|x| x.depth), &r, &t) else { break };
        t = at_depth(cfg, &r, &t, z);
    }
    crate::pose::Pose::from_rt(pose.score, &r, &t)
}

/// The reader's layers in plain Rust ([`TiltNet::to_cpu`]), each BatchNorm folded into
/// the convolution before it (its running statistics, as at inference): the same
/// readings as Burn's to float rounding, without its per-operation overhead.
#[derive(Debug, Clone)]
pub struct TiltCpu {
    convs: Vec<crate::cpu::Conv>,
    squeeze: crate::cpu::Pointwise,
    fc1: crate::cpu::Linear,
    fc2: crate::cpu::Linear,
}

impl TiltNet {
    /// This reader's weights read out into [`TiltCpu`].
    pub fn to_cpu(&self) -> Result<TiltCpu, String> {
        let values = |t: Tensor<1>| crate::cpu::values(t);
        let mut convs = Vec::with_capacity(self.convs.len());
        for (c, n) in self.convs.iter().zip(&self.norms) {
            let plain = crate::cpu::Conv::from_burn(c)?;
            let [cout, cin, kh, _] = c.weight.dims();
            let (mut weight, bias) = crate::cpu::conv_params(c)?;
            let (g, b) = (values(n.gamma.val())?, values(n.beta.val())?);
            let (mean, var) = (values(n.running_mean.value())?, values(n.running_var.value())?);
            let mut folded = vec![0f32; cout];
            for co in 0..cout {
                let scale = f64::from(g[co]) / (f64::from(var[co]) + n.epsilon).sqrt();
                for v in &mut weight[co * cin * kh * kh..(co + 1) * cin * kh * kh] {
                    *v = (f64::from(*v) * scale) as f32;
                }
                folded[co] = ((f64::from(bias[co]) - f64::from(mean[co])) * scale + f64::from(b[co])) as f32;
            }
            convs.push(plain.with_weights(weight, folded)?);
        }
        Ok(TiltCpu {
            convs,
            squeeze: crate::cpu::Pointwise::from_burn(&self.squeeze)?,
            fc1: crate::cpu::Linear::from_burn(&self.fc1)?,
            fc2: crate::cpu::Linear::from_burn(&self.fc2)?,
        })
    }
}

impl TiltCpu {
    /// [`TiltNet::forward`] on one strip (planar RGB in 0..1, `3 x strip[1] x strip[0]`).
    pub fn forward(&self, strip: &[f32], [w, h]: [usize; 2]) -> Option<Vec<f32>> {
        let x = strip.iter().map(|v| v * 2.0 - 1.0).collect();
        let mut x = crate::cpu::Planes::new(3, h, w, x)?;
        // On one of rayon's threads, so that the convolutions hand on their work within
        // the pool instead of each waking it from outside.
        rayon::scope(|_| {
            for c in &self.convs {
                x = c.forward(&x).relu();
            }
        });
        let x = self.squeeze.forward(&x).relu();
        let hidden: Vec<f32> = self.fc1.forward(&x.data).into_iter().map(|v| v.max(0.0)).collect();
        Some(self.fc2.forward(&hidden))
    }

    /// [`TiltNet::read`] with this reader.
    pub fn read(
        &self,
        cfg: &TiltConfig,
        (frame, k): (&Frame, [f64; 4]),
        (r, t): (&Matrix3<f64>, &Vector3<f64>),
    ) -> Option<TiltReading> {
        let s = strip(cfg, frame, k, r, t, Jitter::default())?;
        TiltReading::of_outputs(cfg, &self.forward(&s, cfg.strip)?)
    }

    /// [`correct_with`] this reader's reading (what the commands run).
    pub fn correct(
        &self,
        cfg: &TiltConfig,
        pose: crate::pose::Pose,
        (rgb, size, k): crate::pose::Photo,
        rule: TiltRule,
    ) -> crate::pose::Pose {
        correct_with(cfg, pose, (rgb, size, k), rule, |frame, r, t| self.read(cfg, (frame, k), (r, t)))
    }
}

/// What the reader read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TiltReading {
    /// The tilt out of the image, radians (positive: the blade's end the farther).
    pub tilt: f64,
    /// The sign's logit (positive: the blade's end the farther).
    pub logit: f64,
    /// `ln(true depth / the pose's)` of the axis point, where the reader reads depth.
    pub depth: Option<f64>,
    /// The logit that the pose is right, where the network verifies (`TiltConfig::verify`).
    pub verify: Option<f64>,
}

impl TiltReading {
    /// The reading in a strip's network outputs ([`TiltNet::forward`]'s order); `None`
    /// where there are fewer than two.
    fn of_outputs(cfg: &TiltConfig, v: &[f32]) -> Option<Self> {
        let depth = if cfg.depth { v.get(2).map(|&d| f64::from(d)) } else { None };
        let verify = if cfg.verify { v.get(2 + usize::from(cfg.depth)).map(|&d| f64::from(d)) } else { None };
        Some(Self { tilt: f64::from(*v.first()?), logit: f64::from(*v.get(1)?), depth, verify })
    }
}

/// A displacement of the strip from the pose's: `dx`, `dy` pixels in the frame, `angle`
/// radians about the axis point's image, `scale` a fraction of the scale.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Jitter {
    /// Pixels along the frame's x.
    pub dx: f64,
    /// Pixels along the frame's y.
    pub dy: f64,
    /// Radians.
    pub angle: f64,
    /// Fraction (0: as the pose says).
    pub scale: f64,
}

/// The axis point (model `z` = `centre_z_mm`, the strip's middle) of the pose `(r, t)`
/// in the camera frame, mm.
pub fn axis_point(cfg: &TiltConfig, r: &Matrix3<f64>, t: &Vector3<f64>) -> Vector3<f64> {
    r * Vector3::new(0.0, 0.0, cfg.centre_z_mm) + t
}

/// The translation that moves the pose `(r, t)` along the ray through its axis point
/// (model `z` = `centre_z_mm`) until that point is `z` mm deep; `t` where it is not in
/// front of the camera.
pub fn at_depth(cfg: &TiltConfig, r: &Matrix3<f64>, t: &Vector3<f64>, z: f64) -> Vector3<f64> {
    let p = axis_point(cfg, r, t);
    if !(p.z > 1e-6 && z.is_finite() && z > 0.0) {
        return *t;
    }
    t + p * (z / p.z - 1.0)
}

/// The tilt of the pose `(r, t)`'s axis out of the image at the axis point
/// `centre_z_mm`, radians (positive: the model's `+z` end the farther from the camera).
pub fn tilt_of(cfg: &TiltConfig, r: &Matrix3<f64>, t: &Vector3<f64>) -> f64 {
    let p = axis_point(cfg, r, t);
    let a: Vector3<f64> = r.column(2).into();
    a.dot(&p.normalize()).clamp(-1.0, 1.0).asin()
}

/// Where the strip of the pose `(r, t)` lies in the frame: the image of the axis point,
/// the unit directions along the axis (towards `+z`) and across it, and frame pixels a
/// strip pixel; `None` where the axis point is closer than 50 mm (or behind the camera)
/// or the axis is seen end-on (10 mm of it under a pixel).
pub fn strip_geometry(
    cfg: &TiltConfig,
    k: [f64; 4],
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
) -> Option<(Vector2<f64>, Vector2<f64>, f64)> {
    let p0 = axis_point(cfg, r, t);
    if !p0.iter().all(|v| v.is_finite()) || p0.z < 50.0 {
        return None;
    }
    let a: Vector3<f64> = r.column(2).into();
    let proj = |p: Vector3<f64>| Vector2::new(k[0] * p.x / p.z + k[2], k[1] * p.y / p.z + k[3]);
    let p1 = p0 + a * 10.0;
    if p1.z < 1.0 {
        return None;
    }
    let d = proj(p1) - proj(p0);
    if !d.norm().is_finite() || d.norm() < 1.0 {
        return None;
    }
    Some((proj(p0), d.normalize(), k[0] / p0.z * cfg.mm_per_px))
}

/// The strip of `frame` along the pose `(r, t)`'s projected axis (see the module notes),
/// displaced by `j`: planar RGB in 0..1, `3 x strip[1] x strip[0]`, black outside the
/// frame; `None` where [`strip_geometry`] finds none.
pub fn strip(
    cfg: &TiltConfig,
    frame: &Frame,
    k: [f64; 4],
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    j: Jitter,
) -> Option<Vec<f32>> {
    let (u0, d, s) = strip_geometry(cfg, k, r, t)?;
    let u0 = u0 + Vector2::new(j.dx, j.dy);
    let ang = d.y.atan2(d.x) + j.angle;
    let (along, across) = (Vector2::new(ang.cos(), ang.sin()), Vector2::new(-ang.sin(), ang.cos()));
    let s = s * (1.0 + j.scale);
    let [w, h] = cfg.strip;
    let mut out = vec![0f32; 3 * w * h];
    const SUB: [(f64, f64); 4] = [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0; 3];
            for (ox, oy) in SUB {
                let xm = x as f64 + 0.5 + ox - w as f64 / 2.0;
                let ym = y as f64 + 0.5 + oy - h as f64 / 2.0;
                let p = u0 + along * (xm * s) + across * (ym * s);
                if let Some(c) = frame.at(p.x, p.y) {
                    (0..3).for_each(|i| acc[i] += c[i]);
                }
            }
            for (i, v) in acc.iter().enumerate() {
                out[(i * h + y) * w + x] = (*v / (4.0 * 255.0)) as f32;
            }
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(tilt_deg: f64) -> (Matrix3<f64>, Vector3<f64>) {
        // The axis along the camera's x, tilted about y by `tilt_deg`: +z farther for > 0.
        let th = tilt_deg.to_radians();
        let z = Vector3::new(th.cos(), 0.0, th.sin());
        let y = Vector3::new(0.0, 1.0, 0.0);
        let x = y.cross(&z);
        let r = Matrix3::from_columns(&[x, y, z]);
        let c = Vector3::new(0.0, 0.0, 400.0);
        (r, c - r * Vector3::new(0.0, 0.0, 68.0))
    }

    #[test]
    fn tilt_of_reads_the_sign_and_size() {
        let cfg = TiltConfig::cpu();
        for deg in [-40.0, -10.0, 0.0, 25.0] {
            let (r, t) = pose(deg);
            assert!((tilt_of(&cfg, &r, &t).to_degrees() - deg).abs() < 1e-9, "{deg}");
        }
    }

    #[test]
    fn the_strip_runs_along_the_axis_from_the_handle_to_the_blade() {
        // A frame dark left of the image's middle column and bright right of it; the axis
        // point on the middle column, the axis along +x: the strip's left half is dark.
        let (w, h) = (640, 480);
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in w / 2..w {
                rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].fill(255);
            }
        }
        let frame = Frame { rgb: &rgb, width: w, height: h };
        let cfg = TiltConfig::cpu();
        let k = [600.0, 600.0, 319.5, 239.5];
        let (r, t) = pose(0.0);
        let s = strip(&cfg, &frame, k, &r, &t, Jitter::default()).expect("a strip");
        let [sw, sh] = cfg.strip;
        let at = |x: usize| s[(sh / 2) * sw + x];
        assert!(at(10) < 0.01 && at(sw / 2 - 3) < 0.01, "left dark");
        assert!(at(sw / 2 + 3) > 0.99 && at(sw - 10) > 0.99, "right bright");
        // The axis the other way round flips it.
        let flip = Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, -1.0));
        let (r2, t2) = (r * flip, Vector3::new(0.0, 0.0, 400.0) - r * flip * Vector3::new(0.0, 0.0, 68.0));
        let s2 = strip(&cfg, &frame, k, &r2, &t2, Jitter::default()).expect("a strip");
        assert!(s2[(sh / 2) * sw + 10] > 0.99);
    }

    #[test]
    fn no_strip_end_on_or_behind() {
        let cfg = TiltConfig::cpu();
        let rgb = vec![0u8; 64 * 64 * 3];
        let frame = Frame { rgb: &rgb, width: 64, height: 64 };
        let k = [600.0, 600.0, 32.0, 32.0];
        let (r, t) = pose(90.0);
        assert!(strip(&cfg, &frame, k, &r, &t, Jitter::default()).is_none());
        let (r, _) = pose(0.0);
        assert!(strip(&cfg, &frame, k, &r, &Vector3::new(0.0, 0.0, -500.0), Jitter::default()).is_none());
    }

    #[test]
    fn forward_gives_two_to_four_outputs_a_strip() {
        let device = Device::flex();
        let cfg =
            TiltConfig { strip: [32, 16], widths: [4, 4, 4, 4, 4, 4, 4], squeeze: 2, hidden: 8, ..TiltConfig::cpu() };
        let y = cfg.init(&device).forward(Tensor::<4>::zeros([3, 3, 16, 32], &device));
        assert_eq!(y.dims(), [3, 3]);
        let no_depth = TiltConfig { depth: false, ..cfg.clone() };
        assert_eq!(no_depth.init(&device).forward(Tensor::<4>::zeros([1, 3, 16, 32], &device)).dims(), [1, 2]);
        // A verifier reads its logit last, after the depth where it reads one.
        let verifier = TiltConfig { verify: true, ..cfg.clone() };
        assert_eq!(verifier.init(&device).forward(Tensor::<4>::zeros([1, 3, 16, 32], &device)).dims(), [1, 4]);
        let r = TiltReading::of_outputs(&verifier, &[0.1, 2.0, -0.05, 3.5]).unwrap();
        assert_eq!((r.depth, r.verify), (Some(-0.05f32 as f64), Some(3.5)));
        let r = TiltReading::of_outputs(&TiltConfig { depth: false, ..verifier }, &[0.1, 2.0, 3.5]).unwrap();
        assert_eq!((r.depth, r.verify), (None, Some(3.5)));
        assert_eq!(TiltReading::of_outputs(&cfg, &[0.1, 2.0, -0.05]).unwrap().verify, None);
        assert!(TiltConfig { strip: [30, 16], ..cfg.clone() }.check().is_err());
        assert!(cfg.check().is_ok());
        // A first reader's config, which has no `depth`, reads none.
        let mut json = serde_json::to_value(&cfg).unwrap();
        json.as_object_mut().unwrap().remove("depth");
        assert!(!serde_json::from_value::<TiltConfig>(json).unwrap().depth);
    }

    #[test]
    fn at_depth_moves_the_pose_along_the_axis_points_ray() {
        let cfg = TiltConfig::cpu();
        let (r, t) = pose(25.0);
        let t = t + Vector3::new(40.0, -30.0, 0.0);
        let p = r * Vector3::new(0.0, 0.0, cfg.centre_z_mm) + t;
        let t2 = at_depth(&cfg, &r, &t, 1.2 * p.z);
        let p2 = r * Vector3::new(0.0, 0.0, cfg.centre_z_mm) + t2;
        assert!((p2.z - 1.2 * p.z).abs() < 1e-9);
        assert!(p2.normalize().cross(&p.normalize()).norm() < 1e-12, "off the ray");
        // The tilt (relative to the ray) stays.
        assert!((tilt_of(&cfg, &r, &t2) - tilt_of(&cfg, &r, &t)).abs() < 1e-12);
        // The strip of a pose moved to 1 / (1 + s) of the depth is the strip of the pose
        // scaled by 1 + s (what `train tilt` takes as the depth's target, ln(1 + s)).
        let k = [615.0, 615.0, 320.0, 240.0];
        let (u0, d0, s0) = strip_geometry(&cfg, k, &r, &t).unwrap();
        let (u1, d1, s1) = strip_geometry(&cfg, k, &r, &at_depth(&cfg, &r, &t, p.z / 1.15)).unwrap();
        assert!((u1 - u0).norm() < 1e-9 && d1.angle(&d0) < 1e-2 && (s1 / s0 - 1.15).abs() < 1e-12);
        assert_eq!(at_depth(&cfg, &r, &t, -5.0), t);
        assert_eq!(at_depth(&cfg, &r, &t, f64::NAN), t);
    }

    #[test]
    fn the_plain_reader_is_burns_with_its_batch_norms_folded() {
        use burn::module::{Param, RunningState};
        let device = Device::flex();
        let cfg = TiltConfig::cpu();
        let mut net = cfg.init(&device);
        // Running statistics and affine parameters away from their initial values.
        for (i, n) in net.norms.iter_mut().enumerate() {
            let c = n.gamma.dims()[0];
            let v = |a: f32, b: f32| -> Vec<f32> {
                (0..c).map(|j| a + b * (((i * 7 + j * 13) % 17) as f32 / 17.0)).collect()
            };
            let t = |x: Vec<f32>| Tensor::<1>::from_data(TensorData::new(x, [c]), &device);
            n.running_mean = RunningState::new(t(v(-0.2, 0.4)));
            n.running_var = RunningState::new(t(v(0.5, 1.5)));
            n.gamma = Param::from_tensor(t(v(0.7, 0.6)));
            n.beta = Param::from_tensor(t(v(-0.1, 0.2)));
        }
        let plain = net.to_cpu().expect("plain layers");
        let [w, h] = cfg.strip;
        let x: Vec<f32> = (0..3 * w * h).map(|i| ((i * 7919) % 1000) as f32 / 1000.0).collect();
        let want = net.forward(Tensor::<4>::from_data(TensorData::new(x.clone(), [1, 3, h, w]), &device));
        let want = want.into_data().try_to_vec::<f32>().expect("f32");
        let got = plain.forward(&x, cfg.strip).expect("a strip of the right size");
        assert_eq!(got.len(), cfg.outputs());
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-4 * b.abs().max(1.0), "{got:?} against {want:?}");
        }
        assert!(plain.forward(&x[1..], cfg.strip).is_none());
    }

    #[test]
    fn the_depth_is_read_again_on_the_moved_pose_as_often_as_the_rule_says() {
        let cfg = TiltConfig::cpu();
        let (r, t) = pose(20.0);
        let start = crate::pose::Pose::from_rt(1.0, &r, &t);
        let rgb = vec![0u8; 64 * 64 * 3];
        let z_after = |reads: usize, d: f64| {
            let calls = std::cell::Cell::new(0);
            // A reader that agrees with the pose's tilt and always reads the depth `d` off.
            let read = |_: &Frame, r: &Matrix3<f64>, t: &Vector3<f64>| {
                calls.set(calls.get() + 1);
                let own = tilt_of(&cfg, r, t);
                Some(TiltReading { tilt: own, logit: 5.0, depth: Some(d), verify: None })
            };
            let rule = TiltRule { depth_reads: reads, ..TiltRule::default() };
            let p = correct_with(&cfg, start, (&rgb, (64, 64), [60.0, 60.0, 32.0, 32.0]), rule, read);
            let (r, t) = p.rt();
            (axis_point(&cfg, &r, &t).z, calls.get())
        };
        let z0 = axis_point(&cfg, &r, &t).z;
        let near = |a: f64, b: f64| (a - b).abs() < 1e-6 * b;
        let (z, n) = z_after(0, 0.2);
        assert!(near(z, z0 * 0.2f64.exp()) && n == 1, "{z} {n}");
        let (z, n) = z_after(2, 0.2);
        assert!(near(z, z0 * 0.4f64.exp()) && n == 3, "{z} {n}");
        // A reading within depth_min stops the reading again, and moves nothing.
        let (z, n) = z_after(2, 0.01);
        assert!(near(z, z0) && n == 2, "{z} {n}");
    }
}
