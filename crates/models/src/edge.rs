//! The learned edge refinement: a small full-resolution network that decides, pixel by
//! pixel, the few pixels on either side of a segmented outline.
//!
//! The segmentation network reads the photo at half resolution, and the watershed that
//! follows (`geom::watershed`) puts the outline on the strongest colour edge near it.
//! Where the sole's drop shadow has the sole's own colour (a grey sole on a light grey
//! plane, a brown one on wood) there is no edge between the two: the strongest one is
//! the shadow's outer, soft edge, and the mask keeps a band of shadow 3-9 px wide on the
//! side away from the light (`checkpoints/seg`'s masks under IoU 0.975 are all of this
//! kind). What still tells them apart is the shape of the light across the outline: the
//! shadow is a blurred, darkened copy of the plane (its grain, its ramp of a few pixels),
//! the sole is flat up to a sharp edge with its tread inside. A gradient rule does not
//! see that; a network trained on such outlines can.
//!
//! Why this shape:
//! - Full resolution, because the quantity decided is one or two pixels of boundary;
//!   no normalisation layers, so that a window of any size gives the values the training
//!   patches gave (GroupNorm's statistics would depend on the window).
//! - A stack of 3x3 convolutions whose dilations grow (1, 2, 4, 8, then 1: a context
//!   aggregation module, Yu and Koltun 2016): the receptive field reaches 2 `reach` + 1
//!   pixels (35) with a few thousand weights, wide enough to see the sole's flat inside,
//!   the shadow's ramp and the plane beyond it at once.
//! - Four inputs: the photo's RGB and the mask to refine, so that the network corrects
//!   an outline instead of segmenting from nothing (which blob is the sole, where the
//!   clamps are); and its output is a residual on the mask's own logit
//!   ([`EdgeConfig::input_logit`]), so that it starts from the outline it is given.
//! - It decides only the pixels within [`EdgeConfig::band_px`] of the input outline
//!   ([`band`]), and runs only on the window round them; the rest of the mask is kept.

use crate::cpu;
use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use geom::Mask;
use serde::{Deserialize, Serialize};

/// The network's sizes (serialised in recipes and checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdgeConfig {
    /// Channels of every hidden layer.
    pub width: usize,
    /// Dilations of the hidden 3x3 convolutions after the first one.
    pub dilations: Vec<usize>,
    /// Pixels within this distance of the input outline (either side) are decided by the
    /// network; the others keep the input's label.
    pub band_px: f64,
    /// The logit above which a pixel is sole.
    #[serde(default)]
    pub threshold: f32,
    /// The input mask's own logit: the network's output is added to this times the mask
    /// (+1 sole, -1 not), so that an untrained network keeps the outline it is given and
    /// training learns where to move it.
    pub input_logit: f32,
}

impl EdgeConfig {
    /// Input planes: R, G, B and the mask to refine.
    pub const INPUTS: usize = 4;

    /// The CPU preset.
    pub fn cpu() -> Self {
        Self { width: 8, dilations: vec![1, 2, 4, 8, 1], band_px: 12.0, threshold: 0.0, input_logit: 3.0 }
    }

    /// The sizes' constraints a config file may break.
    pub fn check(&self) -> Result<(), String> {
        if !(1..=64).contains(&self.width) {
            return Err(format!("width must be 1 to 64, not {}", self.width));
        }
        if self.dilations.len() > 12 || self.dilations.iter().any(|d| !(1..=32).contains(d)) {
            return Err(format!("dilations must be at most 12 values of 1 to 32, not {:?}", self.dilations));
        }
        if !(self.input_logit.is_finite() && (0.0..=20.0).contains(&self.input_logit)) {
            return Err(format!("input_logit must be 0 to 20, not {}", self.input_logit));
        }
        if !(self.band_px > 0.0 && self.band_px <= 64.0) {
            return Err(format!("band_px must be above 0 and at most 64, not {}", self.band_px));
        }
        Ok(())
    }

    /// How far from a pixel the network reads to decide it (the receptive field's
    /// radius), pixels.
    pub fn reach(&self) -> usize {
        1 + self.dilations.iter().sum::<usize>()
    }

    /// Builds the network with freshly initialised weights.
    pub fn init(&self, device: &Device) -> EdgeNet {
        let conv = |cin: usize, cout: usize, k: usize, d: usize| {
            let p = d * (k / 2);
            Conv2dConfig::new([cin, cout], [k, k])
                .with_dilation([d, d])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .init(device)
        };
        EdgeNet {
            first: conv(Self::INPUTS, self.width, 3, 1),
            hidden: self.dilations.iter().map(|&d| conv(self.width, self.width, 3, d)).collect(),
            out: conv(self.width, 1, 1, 1),
            input_logit: self.input_logit,
        }
    }
}

/// The network (see the module documentation).
#[derive(Module, Debug)]
pub struct EdgeNet {
    first: Conv2d,
    hidden: Vec<Conv2d>,
    out: Conv2d,
    #[module(skip)]
    input_logit: f32,
}

impl EdgeNet {
    /// Mask logits `[B, 1, H, W]` of `[B, 4, H, W]` inputs ([`input_planes`]).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, _, h, w] = x.dims();
        let prior = x.clone().narrow(1, 3, 1).mul_scalar(self.input_logit);
        let mut y = relu(self.first.forward(x));
        for c in &self.hidden {
            y = relu(c.forward(y));
        }
        let out = self.out.forward(y);
        debug_assert_eq!(out.dims(), [b, 1, h, w]);
        out + prior
    }

    /// The same network as plain-Rust layers ([`cpu`]), for inference.
    pub fn to_cpu(&self) -> Result<EdgeCpu, String> {
        Ok(EdgeCpu {
            first: cpu::Conv::from_burn(&self.first)?,
            hidden: self.hidden.iter().map(cpu::Conv::from_burn).collect::<Result<_, _>>()?,
            out: cpu::Conv::from_burn(&self.out)?,
            input_logit: self.input_logit,
        })
    }
}

/// [`EdgeNet`] as plain-Rust layers.
#[derive(Debug, Clone)]
pub struct EdgeCpu {
    first: cpu::Conv,
    hidden: Vec<cpu::Conv>,
    out: cpu::Conv,
    input_logit: f32,
}

impl EdgeCpu {
    /// [`EdgeNet::forward`] of one `[4, H, W]` input.
    pub fn forward(&self, x: &cpu::Planes) -> cpu::Planes {
        let mut y = self.first.forward(x).relu();
        for c in &self.hidden {
            y = c.forward(&y).relu();
        }
        self.with_prior(self.out.forward(&y), x)
    }

    /// The output plus the input mask's logit.
    fn with_prior(&self, mut out: cpu::Planes, x: &cpu::Planes) -> cpu::Planes {
        for (o, &m) in out.data.iter_mut().zip(x.plane(3)) {
            *o += self.input_logit * m;
        }
        out
    }

    /// [`EdgeCpu::forward`] where `needed` (one flag a pixel of `x`) is set; elsewhere
    /// the output is whatever the skipped work leaves (0 or a true value). Each layer
    /// computes only the blocks of cells within its successors' reach of a needed pixel,
    /// which skips most of a sole's inside.
    pub fn forward_on(&self, x: &cpu::Planes, needed: &[bool]) -> cpu::Planes {
        let (w, h) = (x.w as u32, x.h as u32);
        // Backwards from the output: the cells each layer's output must hold.
        let mut regions = vec![needed.to_vec()];
        let reaches: Vec<usize> = self.hidden.iter().map(cpu::Conv::reach).collect();
        for &r in reaches.iter().rev() {
            let next = regions.last().expect("a region");
            let m = Mask::from_raw(w, h, next.iter().map(|&b| u8::from(b)).collect());
            let grown = m.map(|m| geom::morph::dilate_square(&m, r as u32));
            regions
                .push(grown.map_or_else(|_| vec![true; next.len()], |g| g.as_raw().iter().map(|&v| v != 0).collect()));
        }
        regions.reverse();
        // regions[0]: the first layer's output; regions[i + 1]: hidden layer i's.
        let mut y = self.first.forward_where(x, Some(&regions[0])).relu();
        for (c, region) in self.hidden.iter().zip(&regions[1..]) {
            y = c.forward_where(&y, Some(region)).relu();
        }
        self.with_prior(self.out.forward_where(&y, Some(needed)), x)
    }

    /// Refines `mask` on the interleaved 8-bit RGB `rgb` of its size: the pixels of the
    /// [`band`] round its outline take the network's label, the others keep theirs. A
    /// mask of another size than the image, or an empty one, comes back unchanged.
    pub fn refine(&self, config: &EdgeConfig, rgb: &[u8], mask: &Mask) -> Mask {
        let (w, h) = (mask.width() as usize, mask.height() as usize);
        let Some(win) = window(mask, config) else { return mask.clone() };
        if rgb.len() != w * h * 3 {
            return mask.clone();
        }
        let x = cpu::Planes::new(EdgeConfig::INPUTS, win.h, win.w, input_planes(rgb, mask, win))
            .expect("the window's four planes");
        let inside = band(&crop(mask, win), win.w, win.h, config.band_px);
        let logits = self.forward_on(&x, &inside);
        let mut out = mask.clone();
        let dst = out.as_raw_mut();
        for (i, (&b, &l)) in inside.iter().zip(logits.plane(0)).enumerate() {
            if b {
                let (x, y) = (win.x0 + i % win.w, win.y0 + i / win.w);
                dst[y * w + x] = u8::from(l > config.threshold);
            }
        }
        out
    }
}

/// A rectangle of the image, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Left column.
    pub x0: usize,
    /// Top row.
    pub y0: usize,
    /// Width.
    pub w: usize,
    /// Height.
    pub h: usize,
}

/// The window the network runs on: the mask's bounding box grown by the band and the
/// receptive field, inside the image; `None` for an empty mask.
pub fn window(mask: &Mask, config: &EdgeConfig) -> Option<Window> {
    let [bx0, by0, bx1, by1] = mask.bounds()?;
    let pad = config.band_px.ceil() as usize + config.reach();
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let (x0, y0) = ((bx0 as usize).saturating_sub(pad), (by0 as usize).saturating_sub(pad));
    let (x1, y1) = ((bx1 as usize + pad + 1).min(w), (by1 as usize + pad + 1).min(h));
    Some(Window { x0, y0, w: x1 - x0, h: y1 - y0 })
}

/// The window `win` of `mask`, row-major 0/1.
pub fn crop(mask: &Mask, win: Window) -> Vec<u8> {
    let w = mask.width() as usize;
    let mut out = Vec::with_capacity(win.w * win.h);
    for y in win.y0..win.y0 + win.h {
        out.extend_from_slice(&mask.as_raw()[y * w + win.x0..y * w + win.x0 + win.w]);
    }
    out
}

/// The network's input for window `win` of the interleaved RGB photo `rgb` and its
/// `mask` (both the full image's size): planar `[4, h, w]`, the colour scaled from
/// [0, 255] to [-2, 2] (as the segmentation network centres its input) and the mask as
/// -1 / 1.
pub fn input_planes(rgb: &[u8], mask: &Mask, win: Window) -> Vec<f32> {
    let w = mask.width() as usize;
    let n = win.w * win.h;
    let mut out = vec![0f32; EdgeConfig::INPUTS * n];
    let m = mask.as_raw();
    for y in 0..win.h {
        for x in 0..win.w {
            let (i, j) = (y * win.w + x, (y + win.y0) * w + x + win.x0);
            for c in 0..3 {
                out[c * n + i] = (f32::from(rgb[j * 3 + c]) / 255.0 - 0.5) * 4.0;
            }
            out[3 * n + i] = if m[j] != 0 { 1.0 } else { -1.0 };
        }
    }
    out
}

/// The pixels of a `w x h` 0/1 mask within `r` pixels of a pixel of the other label (the
/// band the network decides), row-major.
pub fn band(mask: &[u8], w: usize, h: usize, r: f64) -> Vec<bool> {
    let fg = Mask::from_raw(w as u32, h as u32, mask.to_vec()).unwrap_or_else(|_| Mask::new(w as u32, h as u32));
    let bg = Mask::from_raw(w as u32, h as u32, mask.iter().map(|&v| u8::from(v == 0)).collect())
        .unwrap_or_else(|_| Mask::new(w as u32, h as u32));
    let to_fg = geom::morph::distance_sq_to_foreground(&fg);
    let to_bg = geom::morph::distance_sq_to_foreground(&bg);
    let r2 = r * r;
    mask.iter().zip(to_fg.iter().zip(&to_bg)).map(|(&m, (&f, &b))| if m != 0 { b <= r2 } else { f <= r2 }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn disc(w: u32, h: u32, cx: f64, cy: f64, r: f64) -> Mask {
        let mut m = Mask::new(w, h);
        m.fill_disc(geom::Point::new(cx, cy), r);
        m
    }

    #[test]
    fn the_band_is_the_pixels_near_the_other_label() {
        let m = disc(60, 50, 30.0, 25.0, 12.0);
        let b = band(m.as_raw(), 60, 50, 3.0);
        // The centre and a far corner are outside the band, the outline's pixels in it.
        assert!(!b[25 * 60 + 30] && !b[0]);
        assert!(b[25 * 60 + 30 + 12] && b[25 * 60 + 30 + 13]);
        // Every band pixel is within 3 px of a pixel of the other label, by brute force.
        for y in 0..50i64 {
            for x in 0..60i64 {
                let here = m.get(x, y);
                let mut near = false;
                for dy in -3..=3i64 {
                    for dx in -3..=3i64 {
                        if dx * dx + dy * dy <= 9 && (0..60).contains(&(x + dx)) && (0..50).contains(&(y + dy)) {
                            near |= m.get(x + dx, y + dy) != here;
                        }
                    }
                }
                assert_eq!(b[(y * 60 + x) as usize], near, "({x}, {y})");
            }
        }
    }

    #[test]
    fn the_plain_rust_network_is_burns_on_a_window() {
        let device = Device::flex();
        let cfg = EdgeConfig { width: 5, dilations: vec![1, 2, 4, 1], band_px: 4.0, threshold: 0.0, input_logit: 2.0 };
        cfg.check().expect("valid");
        let net = cfg.init(&device);
        let (w, h) = (37u32, 29u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let m = disc(w, h, 18.0, 14.0, 8.0);
        let win = Window { x0: 3, y0: 2, w: 30, h: 25 };
        let x = input_planes(&rgb, &m, win);
        let want = net
            .forward(Tensor::<4>::from_data(TensorData::new(x.clone(), [1, 4, win.h, win.w]), &device))
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32");
        let got = net.to_cpu().expect("cpu").forward(&cpu::Planes::new(4, win.h, win.w, x.clone()).expect("planes"));
        assert_eq!(got.plane(0).len(), want.len());
        let err = got.plane(0).iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(err < 1e-4, "max difference {err}");
        // Computed only round the band, the band's values are the same to the bit.
        let cpu = net.to_cpu().expect("cpu");
        let planes = cpu::Planes::new(4, win.h, win.w, x).expect("planes");
        let needed = band(&crop(&m, win), win.w, win.h, 2.0);
        assert!(needed.iter().any(|b| *b) && needed.iter().any(|b| !*b));
        let (all, some) = (cpu.forward(&planes), cpu.forward_on(&planes, &needed));
        for (i, &n) in needed.iter().enumerate() {
            assert!(!n || all.plane(0)[i].to_bits() == some.plane(0)[i].to_bits(), "pixel {i}");
        }
    }

    #[test]
    fn refine_changes_only_the_band() {
        let device = Device::flex();
        let cfg = EdgeConfig { width: 4, dilations: vec![1, 2], band_px: 2.0, threshold: 0.0, input_logit: 3.0 };
        let net = cfg.init(&device).to_cpu().expect("cpu");
        let (w, h) = (48u32, 40u32);
        let rgb = vec![128u8; (w * h * 3) as usize];
        let m = disc(w, h, 24.0, 20.0, 10.0);
        let out = net.refine(&cfg, &rgb, &m);
        let b = band(m.as_raw(), w as usize, h as usize, 2.0);
        for (i, ((&a, &o), &inb)) in m.as_raw().iter().zip(out.as_raw()).zip(&b).enumerate() {
            assert!(inb || a == o, "pixel {i} outside the band changed");
        }
        // A wrong-sized image leaves the mask as it was.
        assert_eq!(net.refine(&cfg, &rgb[..30], &m), m);
        assert!(EdgeConfig { width: 0, ..cfg.clone() }.check().is_err());
        assert!(EdgeConfig { band_px: f64::NAN, ..cfg }.check().is_err());
    }
}
