//! Plain-Rust f32 inference of the layers the planner's segmentation network and the
//! tool pose network are made of (batch 1, NCHW), for the lean `plan` path.
//!
//! Burn's CPU backend runs every convolution as im2col + GEMM. For the segmentation
//! network's small-channel 3x3 convolutions (8 to 32 channels over 20 000 cells) the
//! im2col copies and the NHWC conversion cost more than the arithmetic: about half of
//! the network's time here. [`Conv`] is a direct convolution instead: the zero-padded
//! input is split into its `stride x stride` phases, so that every kernel tap of every
//! output cell reads one contiguous run of a phase plane, and each output channel is
//! accumulated over runs of [`CHUNK`] cells held in registers. Work is split over
//! (block of cells, output channel) across rayon's threads; each output value is summed
//! in one fixed order (input channel, then tap, with fused multiply-adds), so the result
//! does not depend on the number of threads.
//!
//! The pose network's layers are many and small (1x1 and depthwise convolutions over
//! maps of 1 to 64 x 64 cells), where Burn spends more time dispatching each operation
//! than computing it: [`Pointwise`] and [`Depthwise`] are plain loops over whole planes,
//! split over output channels only where a layer is large enough to pay for it
//! ([`PARALLEL_MACS`]).
//!
//! The values differ from Burn's in the last bits (another summation order); the networks
//! built from these layers ([`crate::seg::SegCpu`], [`crate::pose::PoseCpu`]) are checked
//! against Burn's forward passes.

use rayon::prelude::*;

/// Cells a kernel accumulates at once: eight AVX vectors, so that eight independent
/// fused multiply-add chains hide the instruction's latency (four chains ran 20 % slower).
pub const CHUNK: usize = 64;
/// Cells of a work item: a few chunks, so that one item's reads stay in the L1 cache.
const BLOCK: usize = 256;

/// A batch-1 activation: `c` planes of `h x w` values, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Planes {
    /// Channels.
    pub c: usize,
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
    /// `c * h * w` values, plane after plane.
    pub data: Vec<f32>,
}

impl Planes {
    /// `data` as `c` planes of `h x w` (`None` when the length does not fit).
    pub fn new(c: usize, h: usize, w: usize, data: Vec<f32>) -> Option<Self> {
        (data.len() == c * h * w).then_some(Self { c, h, w, data })
    }

    /// Channel `i`.
    pub fn plane(&self, i: usize) -> &[f32] {
        &self.data[i * self.h * self.w..(i + 1) * self.h * self.w]
    }

    /// The channels of `parts` one after the other (all of one size).
    pub fn cat(parts: &[&Planes]) -> Planes {
        let (h, w) = (parts[0].h, parts[0].w);
        debug_assert!(parts.iter().all(|p| p.h == h && p.w == w));
        let c = parts.iter().map(|p| p.c).sum();
        let mut data = Vec::with_capacity(c * h * w);
        for p in parts {
            data.extend_from_slice(&p.data);
        }
        Planes { c, h, w, data }
    }

    /// `self + other` (same shape).
    pub fn plus(mut self, other: &Planes) -> Planes {
        for (a, b) in self.data.iter_mut().zip(&other.data) {
            *a += b;
        }
        self
    }

    /// `max(x, 0)` in place.
    pub fn relu(mut self) -> Planes {
        for v in &mut self.data {
            *v = v.max(0.0);
        }
        self
    }

    /// Swish, `x sigmoid(x)`, in place ([`exp_f32`]'s exponential).
    pub fn silu(mut self) -> Planes {
        pulp::Arch::new().dispatch(Silu(&mut self.data));
        self
    }

    /// The mean of each channel.
    pub fn channel_means(&self) -> Vec<f32> {
        let n = (self.h * self.w).max(1);
        (0..self.c).map(|i| self.plane(i).iter().sum::<f32>() / n as f32).collect()
    }

    /// Channel `i` multiplied by `gains[i]`, in place.
    pub fn scale_channels(mut self, gains: &[f32]) -> Planes {
        let n = self.h * self.w;
        if n > 0 {
            for (plane, &g) in self.data.chunks_exact_mut(n).zip(gains) {
                plane.iter_mut().for_each(|v| *v *= g);
            }
        }
        self
    }

    /// `sum_i weights[i] parts[i]` (all of one shape).
    pub fn weighted_sum(parts: &[&Planes], weights: &[f32]) -> Planes {
        let first = parts[0];
        debug_assert!(parts.iter().all(|p| (p.c, p.h, p.w) == (first.c, first.h, first.w)));
        let mut data: Vec<f32> = first.data.iter().map(|&v| v * weights[0]).collect();
        for (p, &wt) in parts.iter().zip(weights).skip(1) {
            for (a, &b) in data.iter_mut().zip(&p.data) {
                *a += b * wt;
            }
        }
        Planes { c: first.c, h: first.h, w: first.w, data }
    }

    /// A 3x3 max pool with stride 2 and padding 1 (padding never wins), as Burn's:
    /// `ceil(n / 2)` cells each way.
    pub fn max_pool3_s2(&self) -> Planes {
        let (oh, ow) = (self.h.div_ceil(2), self.w.div_ceil(2));
        let mut data = Vec::with_capacity(self.c * oh * ow);
        for i in 0..self.c {
            let plane = self.plane(i);
            for oy in 0..oh {
                let ys = (2 * oy).saturating_sub(1)..(2 * oy + 2).min(self.h);
                for ox in 0..ow {
                    let xs = (2 * ox).saturating_sub(1)..(2 * ox + 2).min(self.w);
                    let mut m = f32::NEG_INFINITY;
                    for y in ys.clone() {
                        for &v in &plane[y * self.w + xs.start..y * self.w + xs.end] {
                            m = m.max(v);
                        }
                    }
                    data.push(m);
                }
            }
        }
        Planes { c: self.c, h: oh, w: ow, data }
    }
}

/// A layer of at least this many multiply-adds splits its output channels over rayon's
/// threads; smaller ones run on the calling thread, where a task's hand-off would cost
/// more than the work.
pub const PARALLEL_MACS: usize = 1 << 18;

/// A 1x1 convolution (stride 1, no padding), as a small matrix product: blocks of
/// [`POINT_OUTS`] output channels by [`POINT_CELLS`] cells are summed in registers over
/// the input channels, so that each input value loaded serves several outputs and no
/// partial sum goes back to memory (a plane at a time ran at a third of the speed on the
/// pose network's 4 x 4 to 16 x 16 maps, where its loops are a few cells long).
#[derive(Debug, Clone)]
pub struct Pointwise {
    cin: usize,
    cout: usize,
    /// `[cout / POINT_OUTS][cin][POINT_OUTS]`, `cout` padded with zero rows.
    packed: Vec<f32>,
    bias: Vec<f32>,
}

/// Output channels of [`Pointwise`]'s register block.
pub const POINT_OUTS: usize = 4;
/// Cells of [`Pointwise`]'s register block: with [`POINT_OUTS`], eight AVX registers.
pub const POINT_CELLS: usize = 16;

impl Pointwise {
    /// A 1x1 convolution with weights `[cout][cin]` and `cout` biases.
    pub fn new([cin, cout]: [usize; 2], weight: &[f32], bias: Vec<f32>) -> Result<Self, String> {
        if cin == 0 || cout == 0 || weight.len() != cin * cout || bias.len() != cout {
            return Err(format!(
                "a {cin} -> {cout} 1x1 convolution needs {} weights and {cout} biases, not {} and {}",
                cin * cout,
                weight.len(),
                bias.len()
            ));
        }
        let blocks = cout.div_ceil(POINT_OUTS);
        let mut packed = vec![0f32; blocks * cin * POINT_OUTS];
        for co in 0..cout {
            for ci in 0..cin {
                packed[((co / POINT_OUTS) * cin + ci) * POINT_OUTS + co % POINT_OUTS] = weight[co * cin + ci];
            }
        }
        Ok(Self { cin, cout, packed, bias })
    }

    /// Burn's `Conv2d` with a 1x1 kernel, stride 1, no padding, one group.
    pub fn from_burn(conv: &burn::nn::conv::Conv2d) -> Result<Self, String> {
        use burn::nn::PaddingConfig2d;
        let [cout, cin, kh, kw] = conv.weight.dims();
        let unpadded = matches!(conv.padding, PaddingConfig2d::Valid | PaddingConfig2d::Explicit(0, 0, 0, 0));
        if [kh, kw] != [1, 1] || conv.stride != [1, 1] || conv.groups != 1 || !unpadded {
            return Err(format!(
                "a {kh}x{kw} kernel, stride {:?}, {} groups, padding {:?}: not a 1x1 convolution",
                conv.stride, conv.groups, conv.padding
            ));
        }
        let (weight, bias) = conv_params(conv)?;
        Self::new([cin, cout], &weight, bias)
    }

    /// The convolution of `x` (which must have `cin` channels).
    pub fn forward(&self, x: &Planes) -> Planes {
        assert_eq!(x.c, self.cin, "1x1 convolution input channels");
        let n = x.h * x.w;
        if n == 0 {
            return Planes { c: self.cout, h: x.h, w: x.w, data: Vec::new() };
        }
        // The cells padded to whole blocks (a copy only where they are not).
        let pitch = n.div_ceil(POINT_CELLS) * POINT_CELLS;
        let padded;
        let src: &[f32] = if pitch == n {
            &x.data
        } else {
            let mut p = vec![0f32; self.cin * pitch];
            for (dst, plane) in p.chunks_exact_mut(pitch).zip(x.data.chunks_exact(n)) {
                dst[..n].copy_from_slice(plane);
            }
            padded = p;
            &padded
        };
        let blocks = self.cout.div_ceil(POINT_OUTS);
        let mut out = vec![0f32; blocks * POINT_OUTS * pitch];
        let arch = pulp::Arch::new();
        let run = |(b, dst): (usize, &mut [f32])| {
            let w = &self.packed[b * self.cin * POINT_OUTS..(b + 1) * self.cin * POINT_OUTS];
            let bias: [f32; POINT_OUTS] =
                std::array::from_fn(|j| self.bias.get(b * POINT_OUTS + j).copied().unwrap_or(0.0));
            arch.dispatch(PointBlock { dst, src, w, bias, pitch });
        };
        if self.cin * self.cout * n >= PARALLEL_MACS {
            out.par_chunks_mut(POINT_OUTS * pitch).enumerate().for_each(run);
        } else {
            out.chunks_mut(POINT_OUTS * pitch).enumerate().for_each(run);
        }
        let data = if pitch == n {
            out.truncate(self.cout * n);
            out
        } else {
            out.chunks_exact(pitch).take(self.cout).flat_map(|row| &row[..n]).copied().collect()
        };
        Planes { c: self.cout, h: x.h, w: x.w, data }
    }
}

/// [`POINT_OUTS`] output planes (`dst`, `pitch` apart) of a 1x1 convolution over the
/// planes of `src` (`pitch` apart), compiled for the CPU's vector instructions.
struct PointBlock<'a> {
    dst: &'a mut [f32],
    src: &'a [f32],
    /// `[cin][POINT_OUTS]`.
    w: &'a [f32],
    bias: [f32; POINT_OUTS],
    pitch: usize,
}

impl pulp::WithSimd for PointBlock<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let Self { dst, src, w, bias, pitch } = self;
        for c0 in (0..pitch).step_by(POINT_CELLS) {
            let mut acc = [[0f32; POINT_CELLS]; POINT_OUTS];
            for (a, &b) in acc.iter_mut().zip(&bias) {
                *a = [b; POINT_CELLS];
            }
            for (plane, wc) in src.chunks_exact(pitch).zip(w.chunks_exact(POINT_OUTS)) {
                let xs: &[f32; POINT_CELLS] = plane[c0..c0 + POINT_CELLS].try_into().expect("a block of cells");
                for (a, &wt) in acc.iter_mut().zip(wc) {
                    for (v, &x) in a.iter_mut().zip(xs) {
                        *v = x.mul_add(wt, *v);
                    }
                }
            }
            for (j, a) in acc.iter().enumerate() {
                dst[j * pitch + c0..j * pitch + c0 + POINT_CELLS].copy_from_slice(a);
            }
        }
    }
}

/// A depthwise convolution (one group a channel): a square kernel, a stride and the
/// same zero padding on every side.
#[derive(Debug, Clone)]
pub struct Depthwise {
    c: usize,
    k: usize,
    stride: usize,
    pad: usize,
    /// `[c][k][k]`.
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Depthwise {
    /// Burn's `Conv2d` with as many groups as channels in and out (square kernel, one
    /// stride both ways, symmetric explicit or no padding, dilation 1).
    pub fn from_burn(conv: &burn::nn::conv::Conv2d) -> Result<Self, String> {
        use burn::nn::PaddingConfig2d;
        let [cout, cin_per_group, kh, kw] = conv.weight.dims();
        let pad = match conv.padding {
            PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => t,
            PaddingConfig2d::Valid => 0,
            ref p => return Err(format!("padding {p:?} is not supported")),
        };
        if cin_per_group != 1
            || conv.groups != cout
            || kh != kw
            || conv.stride[0] != conv.stride[1]
            || conv.stride[0] == 0
            || conv.dilation != [1, 1]
        {
            return Err(format!(
                "{} groups of {cin_per_group} channel(s) to {cout}, a {kh}x{kw} kernel, stride {:?}, dilation {:?}: \
                 not a depthwise convolution",
                conv.groups, conv.stride, conv.dilation
            ));
        }
        let (weight, bias) = conv_params(conv)?;
        Ok(Self { c: cout, k: kh, stride: conv.stride[0], pad, weight, bias })
    }

    /// The convolution of `x` (which must have `c` channels).
    pub fn forward(&self, x: &Planes) -> Planes {
        assert_eq!(x.c, self.c, "depthwise convolution channels");
        if x.h == 0 || x.w == 0 {
            return Planes { c: self.c, h: 0, w: 0, data: Vec::new() };
        }
        let (k, s, p) = (self.k, self.stride, self.pad);
        let (hp, wp) = (x.h + 2 * p, x.w + 2 * p);
        if hp < k || wp < k {
            return Planes { c: self.c, h: 0, w: 0, data: Vec::new() };
        }
        let (oh, ow) = ((hp - k) / s + 1, (wp - k) / s + 1);
        // The padded plane split into its `s` column phases (phase b holds padded columns
        // s j + b), each row `pitch` wide, so that a tap reads a contiguous run of
        // DW_CELLS cells; the rows are long enough for the last block of cells.
        let pitch = ow.div_ceil(DW_CELLS) * DW_CELLS + (k - 1) / s + 1;
        let mut data = vec![0f32; self.c * oh * ow];
        let arch = pulp::Arch::new();
        let run = |(c, out): (usize, &mut [f32])| {
            let mut src = vec![0f32; s * hp * pitch];
            for (y, row) in x.plane(c).chunks_exact(x.w).enumerate() {
                for b in 0..s {
                    // Padded column s j + b is input column s j + b - p.
                    let j0 = p.saturating_sub(b).div_ceil(s);
                    let first = s * j0 + b - p;
                    if first >= x.w {
                        continue;
                    }
                    let line = &mut src[(b * hp + y + p) * pitch + j0..];
                    if s == 1 {
                        line[..x.w].copy_from_slice(row);
                    } else {
                        for (d, &v) in line.iter_mut().zip(row[first..].iter().step_by(s)) {
                            *d = v;
                        }
                    }
                }
            }
            let w = &self.weight[c * k * k..(c + 1) * k * k];
            arch.dispatch(DepthwiseTaps { out, src: &src, w, bias: self.bias[c], k, s, rows: hp, pitch, ow });
        };
        if self.c * oh * ow * k * k >= PARALLEL_MACS {
            data.par_chunks_mut(oh * ow).enumerate().for_each(run);
        } else {
            data.chunks_mut(oh * ow).enumerate().for_each(run);
        }
        Planes { c: self.c, h: oh, w: ow, data }
    }
}

/// Output cells of [`Depthwise`]'s register block (one AVX register).
const DW_CELLS: usize = 8;

/// One channel of a depthwise convolution on its padded, phase-split plane `src`,
/// compiled for the CPU's vector instructions.
struct DepthwiseTaps<'a> {
    out: &'a mut [f32],
    src: &'a [f32],
    w: &'a [f32],
    bias: f32,
    k: usize,
    s: usize,
    /// Rows of a phase.
    rows: usize,
    pitch: usize,
    ow: usize,
}

impl pulp::WithSimd for DepthwiseTaps<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        // The network's kernels with their sizes known to the compiler (the taps
        // unrolled), any other through the same code.
        match (self.k, self.s) {
            (3, 1) => depthwise_taps(self, 3, 1),
            (3, 2) => depthwise_taps(self, 3, 2),
            (5, 1) => depthwise_taps(self, 5, 1),
            (5, 2) => depthwise_taps(self, 5, 2),
            (k, s) => depthwise_taps(self, k, s),
        }
    }
}

#[inline(always)]
fn depthwise_taps(t: DepthwiseTaps, k: usize, s: usize) {
    let DepthwiseTaps { out, src, w, bias, rows, pitch, ow, .. } = t;
    for (oy, row) in out.chunks_exact_mut(ow).enumerate() {
        for c0 in (0..ow).step_by(DW_CELLS) {
            let mut acc = [bias; DW_CELLS];
            for ky in 0..k {
                for kx in 0..k {
                    let at = ((kx % s) * rows + oy * s + ky) * pitch + kx / s + c0;
                    let run: &[f32; DW_CELLS] = src[at..at + DW_CELLS].try_into().expect("a block of cells");
                    let wt = w[ky * k + kx];
                    for (a, &v) in acc.iter_mut().zip(run) {
                        *a = v.mul_add(wt, *a);
                    }
                }
            }
            let n = DW_CELLS.min(ow - c0);
            row[c0..c0 + n].copy_from_slice(&acc[..n]);
        }
    }
}

/// A 2-D convolution: groups 1, dilation 1, a square kernel, the same zero padding on
/// every side.
#[derive(Debug, Clone)]
pub struct Conv {
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    pad: usize,
    /// `[cout][cin][k][k]`.
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Conv {
    /// A convolution with weights `[cout][cin][k][k]` and `cout` biases.
    pub fn new(
        [cin, cout]: [usize; 2],
        k: usize,
        stride: usize,
        pad: usize,
        weight: Vec<f32>,
        bias: Vec<f32>,
    ) -> Result<Self, String> {
        if cin == 0 || cout == 0 || k == 0 || stride == 0 {
            return Err(format!("a convolution of {cin} -> {cout} channels, kernel {k}, stride {stride}"));
        }
        if weight.len() != cout * cin * k * k || bias.len() != cout {
            return Err(format!(
                "a {cin} -> {cout} convolution with a {k}x{k} kernel needs {} weights and {cout} biases, not {} and {}",
                cout * cin * k * k,
                weight.len(),
                bias.len()
            ));
        }
        Ok(Self { cin, cout, k, stride, pad, weight, bias })
    }

    /// Burn's `Conv2d` (square kernel, symmetric explicit or no padding, groups and
    /// dilation 1), its weights read out.
    pub fn from_burn(conv: &burn::nn::conv::Conv2d) -> Result<Self, String> {
        use burn::nn::PaddingConfig2d;
        let [cout, cin, kh, kw] = conv.weight.dims();
        let pad = match conv.padding {
            PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => t,
            PaddingConfig2d::Valid => 0,
            ref p => return Err(format!("padding {p:?} is not supported")),
        };
        if kh != kw || conv.stride[0] != conv.stride[1] || conv.groups != 1 || conv.dilation != [1, 1] {
            return Err(format!(
                "a {kh}x{kw} kernel, stride {:?}, {} groups, dilation {:?}: not supported",
                conv.stride, conv.groups, conv.dilation
            ));
        }
        let (weight, bias) = conv_params(conv)?;
        Self::new([cin, cout], kh, conv.stride[0], pad, weight, bias)
    }

    /// The same convolution with other weights and biases (a norm folded into it).
    pub fn with_weights(self, weight: Vec<f32>, bias: Vec<f32>) -> Result<Self, String> {
        Self::new([self.cin, self.cout], self.k, self.stride, self.pad, weight, bias)
    }

    /// The convolution of `x` (which must have `cin` channels).
    pub fn forward(&self, x: &Planes) -> Planes {
        let (k, s, p) = (self.k, self.stride, self.pad);
        assert_eq!(x.c, self.cin, "convolution input channels");
        let (hp, wp) = (x.h + 2 * p, x.w + 2 * p);
        if hp < k || wp < k {
            return Planes { c: self.cout, h: 0, w: 0, data: Vec::new() };
        }
        let (oh, ow) = ((hp - k) / s + 1, (wp - k) / s + 1);
        // Output cells are computed on a grid of `oh` rows of `pitch` (the phase planes'
        // width); the cells past `ow` in each row are wasted work, cropped at the end.
        let pitch = wp.div_ceil(s);
        let grid = oh * pitch;
        let block = BLOCK.min(grid.div_ceil(CHUNK) * CHUNK);
        let blocks = grid.div_ceil(block);
        // The farthest a tap reaches into a phase plane, rows and columns alike.
        let reach = (k - 1) / s;
        let plane_len = (blocks * block + reach * pitch + reach).max(hp.div_ceil(s) * pitch);
        let phases = s * s;

        // The padded input split into its phases: phase (a, b) of channel c holds padded
        // pixel (s i + a, s j + b) at i * pitch + j.
        let mut src = vec![0f32; self.cin * phases * plane_len];
        src.par_chunks_mut(phases * plane_len).enumerate().for_each(|(c, dst)| {
            let plane = x.plane(c);
            for (y, row) in plane.chunks_exact(x.w).enumerate() {
                let (a, i) = ((y + p) % s, (y + p) / s);
                for b in 0..s {
                    // Padded column s j + b is input column s j + b - p.
                    let j0 = p.saturating_sub(b).div_ceil(s);
                    let first = s * j0 + b - p;
                    if first >= x.w {
                        continue;
                    }
                    let line = &mut dst[(a * s + b) * plane_len + i * pitch + j0..];
                    for (d, &v) in line.iter_mut().zip(row[first..].iter().step_by(s)) {
                        *d = v;
                    }
                }
            }
        });
        // Each tap of each input channel: where its run starts in `src`.
        let mut offsets = Vec::with_capacity(self.cin * k * k);
        for c in 0..self.cin {
            for ky in 0..k {
                for kx in 0..k {
                    let phase = (ky % s) * s + kx % s;
                    offsets.push((c * phases + phase) * plane_len + (ky / s) * pitch + kx / s);
                }
            }
        }

        let taps = self.cin * k * k;
        let mut out_blocks = vec![0f32; blocks * self.cout * block];
        let arch = pulp::Arch::new();
        out_blocks.par_chunks_mut(block).enumerate().for_each(|(t, dst)| {
            let (b, co) = (t / self.cout, t % self.cout);
            let w = &self.weight[co * taps..(co + 1) * taps];
            let start = b * block;
            arch.dispatch(Accumulate { dst, src: &src, w, offsets: &offsets, start, bias: self.bias[co] });
        });

        // Crop the grid to the output: row oy is grid cells oy * pitch .. + ow, in at most
        // a few blocks.
        let mut data = vec![0f32; self.cout * oh * ow];
        data.par_chunks_mut(oh * ow).enumerate().for_each(|(co, plane)| {
            for (oy, row) in plane.chunks_exact_mut(ow).enumerate() {
                let mut x0 = 0;
                while x0 < ow {
                    let g = oy * pitch + x0;
                    let (b, off) = (g / block, g % block);
                    let n = (ow - x0).min(block - off);
                    let from = (b * self.cout + co) * block + off;
                    row[x0..x0 + n].copy_from_slice(&out_blocks[from..from + n]);
                    x0 += n;
                }
            }
        });
        Planes { c: self.cout, h: oh, w: ow, data }
    }
}

/// `dst[i] = bias + sum over taps t of w[t] * src[offsets[t] + start + i]`, a chunk of
/// cells at a time with the chunk's sums in registers; compiled for the CPU's vector
/// instructions by [`pulp::Arch::dispatch`] (the fused multiply-add is one instruction
/// there).
struct Accumulate<'a> {
    dst: &'a mut [f32],
    src: &'a [f32],
    w: &'a [f32],
    offsets: &'a [usize],
    start: usize,
    bias: f32,
}

impl pulp::WithSimd for Accumulate<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        accumulate(self.dst, self.src, self.w, self.offsets, self.start, self.bias);
    }
}

#[inline(always)]
fn accumulate(dst: &mut [f32], src: &[f32], w: &[f32], offsets: &[usize], start: usize, bias: f32) {
    for (ci, out) in dst.chunks_exact_mut(CHUNK).enumerate() {
        let at = start + ci * CHUNK;
        let mut acc = [0f32; CHUNK];
        for (&wt, &off) in w.iter().zip(offsets) {
            let run: &[f32; CHUNK] = src[off + at..off + at + CHUNK].try_into().expect("a chunk");
            for (a, &v) in acc.iter_mut().zip(run) {
                *a = v.mul_add(wt, *a);
            }
        }
        for (o, a) in out.iter_mut().zip(acc) {
            *o = a + bias;
        }
    }
}

/// Group normalisation with a per-channel affine, as Burn's `GroupNorm` (statistics over
/// each group's channels and pixels, the biased variance).
#[derive(Debug, Clone)]
pub struct GroupNorm {
    groups: usize,
    epsilon: f64,
    gamma: Vec<f32>,
    beta: Vec<f32>,
}

impl GroupNorm {
    /// Burn's `GroupNorm`, its parameters read out (ones and zeros without affine).
    pub fn from_burn(norm: &burn::nn::GroupNorm) -> Result<Self, String> {
        let c = norm.num_channels;
        let gamma = match &norm.gamma {
            Some(g) if norm.affine => values(g.val())?,
            _ => vec![1.0; c],
        };
        let beta = match &norm.beta {
            Some(b) if norm.affine => values(b.val())?,
            _ => vec![0.0; c],
        };
        if norm.num_groups == 0 || !c.is_multiple_of(norm.num_groups) || gamma.len() != c || beta.len() != c {
            return Err(format!("a group norm of {c} channels in {} groups", norm.num_groups));
        }
        Ok(Self { groups: norm.num_groups, epsilon: norm.epsilon, gamma, beta })
    }

    /// The normalised `x`, with a ReLU after it when `relu`.
    pub fn forward(&self, mut x: Planes, relu: bool) -> Planes {
        let plane = x.h * x.w;
        let per_group = x.c / self.groups * plane;
        if per_group == 0 {
            return x;
        }
        let norm = |(g, data): (usize, &mut [f32])| {
            let n = data.len() as f64;
            let mean = lane_sum(data, |v| v) / n;
            let var = lane_sum(data, |v| (v - mean) * (v - mean)) / n;
            let inv = 1.0 / (var + self.epsilon).sqrt();
            let cpg = data.len() / plane;
            for (i, ch) in data.chunks_exact_mut(plane).enumerate() {
                let c = g * cpg + i;
                let scale = (inv * f64::from(self.gamma[c])) as f32;
                let shift = (f64::from(self.beta[c]) - mean * inv * f64::from(self.gamma[c])) as f32;
                for v in ch {
                    let y = *v * scale + shift;
                    *v = if relu { y.max(0.0) } else { y };
                }
            }
        };
        if x.data.len() >= PARALLEL_MACS {
            x.data.par_chunks_mut(per_group).enumerate().for_each(norm);
        } else {
            x.data.chunks_mut(per_group).enumerate().for_each(norm);
        }
        x
    }
}

/// `sum f(v)` over `data` in f64, in eight interleaved partial sums (independent chains
/// of additions, which the CPU overlaps; one chain ran the pose network's group norms at
/// an eighth of the speed).
#[inline]
fn lane_sum(data: &[f32], f: impl Fn(f64) -> f64) -> f64 {
    let mut acc = [0f64; 8];
    let chunks = data.chunks_exact(8);
    let tail: f64 = chunks.remainder().iter().map(|&v| f(f64::from(v))).sum();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += f(f64::from(v));
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `e^x` to about 2e-7 relative for `x` in -87..88 (clamped there): Cephes' `expf`
/// (`2^n e^r`, `|r| <= ln 2 / 2`, a polynomial in `r`), in operations that vectorise, where
/// the library's `expf` is a call a value.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    // Adding 1.5 * 2^23 rounds `x log2 e` to the nearest integer `n`, which the low bits
    // of the sum then hold.
    const SHIFT: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let t = x.mul_add(std::f32::consts::LOG2_E, SHIFT);
    let n = t - SHIFT;
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let p = 1.987_569_1e-4_f32;
    let p = p.mul_add(r, 1.398_199_9e-3);
    let p = p.mul_add(r, 8.333_452e-3);
    let p = p.mul_add(r, 4.166_579_6e-2);
    let p = p.mul_add(r, 1.666_666_5e-1);
    let p = p.mul_add(r, 0.5);
    let e = p.mul_add(r * r, r + 1.0);
    e * f32::from_bits(t.to_bits().wrapping_sub(SHIFT.to_bits()).wrapping_add(127) << 23)
}

/// Swish in place, compiled for the CPU's vector instructions.
struct Silu<'a>(&'a mut [f32]);

impl pulp::WithSimd for Silu<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        for v in self.0.iter_mut() {
            *v /= 1.0 + exp_f32(-*v);
        }
    }
}

/// A dense layer `y = x W + b`, `W` as `[inputs][outputs]` (Burn's `Linear` layout).
#[derive(Debug, Clone)]
pub struct Linear {
    inputs: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Linear {
    /// Burn's `Linear`, its weights read out.
    pub fn from_burn(linear: &burn::nn::Linear) -> Result<Self, String> {
        let [inputs, outputs] = linear.weight.dims();
        let weight = values(linear.weight.val())?;
        let bias = match &linear.bias {
            Some(b) => values(b.val())?,
            None => vec![0.0; outputs],
        };
        if bias.len() != outputs {
            return Err(format!("a linear layer of {outputs} outputs with {} biases", bias.len()));
        }
        Ok(Self { inputs, weight, bias })
    }

    /// `x W + b` for `x` of `inputs` values.
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut y = self.bias.clone();
        for (i, &v) in x.iter().enumerate().take(self.inputs) {
            let row = &self.weight[i * y.len()..(i + 1) * y.len()];
            for (o, &w) in y.iter_mut().zip(row) {
                *o += v * w;
            }
        }
        y
    }
}

/// Nearest-neighbour resampling to `h x w`, as Burn's (source index `floor(o * in / out)`).
pub fn resize_nearest(x: &Planes, h: usize, w: usize) -> Planes {
    let map = |inn: usize, out: usize| -> Vec<usize> {
        let ratio = inn as f64 / out as f64;
        (0..out).map(|o| ((o as f64 * ratio).floor() as usize).min(inn - 1)).collect()
    };
    let (ys, xs) = (map(x.h, h), map(x.w, w));
    let mut data = Vec::with_capacity(x.c * h * w);
    for c in 0..x.c {
        let plane = x.plane(c);
        for &y in &ys {
            let row = &plane[y * x.w..(y + 1) * x.w];
            data.extend(xs.iter().map(|&i| row[i]));
        }
    }
    Planes { c: x.c, h, w, data }
}

/// Bilinear resampling to `h x w` with half-pixel centres (`align_corners` false), as
/// Burn's: the same coordinates and the same expression, so the same values.
pub fn resize_bilinear(x: &Planes, h: usize, w: usize) -> Planes {
    // Per output index: the low and high source index and the high one's weight.
    let taps = |inn: usize, out: usize| -> Vec<(usize, usize, f32)> {
        let ratio = inn as f64 / out as f64;
        (0..out)
            .map(|o| {
                let t = (o as f64 + 0.5) * ratio - 0.5;
                let low = t.floor().max(0.0) as usize;
                (low, (low + 1).min(inn - 1), (t - low as f64).max(0.0) as f32)
            })
            .collect()
    };
    let (ys, xs) = (taps(x.h, h), taps(x.w, w));
    let mut data = vec![0f32; x.c * h * w];
    data.par_chunks_mut(h * w).enumerate().for_each(|(c, out)| {
        let plane = x.plane(c);
        for (row, &(y0, y1, fy)) in out.chunks_exact_mut(w).zip(&ys) {
            let (r0, r1) = (&plane[y0 * x.w..(y0 + 1) * x.w], &plane[y1 * x.w..(y1 + 1) * x.w]);
            for (v, &(x0, x1, fx)) in row.iter_mut().zip(&xs) {
                let one = 1.0f32;
                *v = r0[x0] * (one - fx) * (one - fy)
                    + r0[x1] * fx * (one - fy)
                    + r1[x0] * (one - fx) * fy
                    + r1[x1] * fx * fy;
            }
        }
    });
    Planes { c: x.c, h, w, data }
}

/// A Burn convolution's weights and biases (zeros without them) as f32.
pub(crate) fn conv_params(conv: &burn::nn::conv::Conv2d) -> Result<(Vec<f32>, Vec<f32>), String> {
    let weight = values(conv.weight.val())?;
    let bias = match &conv.bias {
        Some(b) => values(b.val())?,
        None => vec![0.0; conv.weight.dims()[0]],
    };
    Ok((weight, bias))
}

/// A tensor's values as f32.
pub(crate) fn values<const D: usize>(t: burn::tensor::Tensor<D>) -> Result<Vec<f32>, String> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().map_err(|e| format!("weights: {e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::PaddingConfig2d;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::{Device, Tensor, TensorData};

    /// A fixed pseudo-random sequence in [-1, 1).
    fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    fn burn_planes(t: Tensor<4>) -> Planes {
        let [_, c, h, w] = t.dims();
        Planes::new(c, h, w, t.into_data().try_to_vec::<f32>().expect("f32")).expect("shape")
    }

    fn max_diff(a: &Planes, b: &Planes) -> f32 {
        assert_eq!((a.c, a.h, a.w), (b.c, b.h, b.w));
        a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn the_direct_convolution_is_burns_for_every_kernel_stride_and_odd_size() {
        let device = Device::flex();
        for (i, &(cin, cout, k, stride, pad, h, w)) in [
            (3, 8, 3, 2, 1, 33, 47),
            (8, 8, 3, 1, 1, 17, 9),
            (25, 12, 3, 1, 1, 20, 40),
            (12, 4, 3, 1, 1, 5, 3),
            (16, 24, 1, 1, 0, 7, 11),
            (5, 3, 4, 2, 1, 16, 12),
            (2, 2, 3, 1, 0, 3, 4),
        ]
        .iter()
        .enumerate()
        {
            let conv = Conv2dConfig::new([cin, cout], [k, k])
                .with_stride([stride, stride])
                .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
                .init(&device);
            let x = noise(cin * h * w, i as u64 + 1);
            let input = Tensor::<4>::from_data(TensorData::new(x.clone(), [1, cin, h, w]), &device);
            let want = burn_planes(conv.forward(input));
            let got = Conv::from_burn(&conv).expect("supported").forward(&Planes::new(cin, h, w, x).expect("shape"));
            let err = max_diff(&got, &want);
            assert!(err < 1e-5, "case {i}: max difference {err}");
        }
    }

    #[test]
    fn the_pointwise_depthwise_and_pooling_layers_are_burns() {
        let device = Device::flex();
        for (i, &(c, k, stride, h, w)) in
            [(8, 3, 1, 9, 13), (6, 5, 2, 17, 10), (4, 3, 2, 1, 1), (24, 3, 1, 64, 64), (5, 5, 1, 2, 3)]
                .iter()
                .enumerate()
        {
            let x = noise(c * h * w, 20 + i as u64);
            let input = Tensor::<4>::from_data(TensorData::new(x.clone(), [1, c, h, w]), &device);
            let planes = Planes::new(c, h, w, x).expect("shape");
            let p = k / 2;
            let dw = Conv2dConfig::new([c, c], [k, k])
                .with_stride([stride, stride])
                .with_groups(c)
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .init(&device);
            let want = burn_planes(dw.forward(input.clone()));
            let got = Depthwise::from_burn(&dw).expect("depthwise").forward(&planes);
            assert!(max_diff(&got, &want) < 1e-5, "depthwise case {i}");
            let pw = Conv2dConfig::new([c, 7], [1, 1]).init(&device);
            let want = burn_planes(pw.forward(input.clone()));
            let got = Pointwise::from_burn(&pw).expect("pointwise").forward(&planes);
            assert!(max_diff(&got, &want) < 1e-5, "pointwise case {i}");
            use burn::tensor::module::max_pool2d;
            use burn::tensor::ops::MaxPoolOptions;
            let opts = MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]);
            let want = burn_planes(max_pool2d(input, opts));
            assert_eq!(planes.max_pool3_s2(), want, "max pool case {i}");
        }
        // A 3x3 kernel is no 1x1 convolution, nor a full one a depthwise one.
        let full = Conv2dConfig::new([4, 4], [3, 3]).init(&device);
        assert!(Pointwise::from_burn(&full).is_err() && Depthwise::from_burn(&full).is_err());
    }

    #[test]
    fn the_vectorised_exponential_is_the_librarys_to_a_few_ulps() {
        for i in -8700..8799 {
            let x = i as f32 / 100.0 + 0.003;
            let (got, want) = (exp_f32(x), x.exp());
            assert!(((got - want) / want).abs() < 5e-7, "exp({x}) = {got}, not {want}");
        }
        assert!(exp_f32(-1e9) > 0.0 && exp_f32(1e9).is_finite());
    }

    #[test]
    fn the_convolution_does_not_depend_on_the_thread_count() {
        let conv = Conv::new([6, 5], 3, 1, 1, noise(5 * 6 * 9, 3), noise(5, 4)).expect("conv");
        let x = Planes::new(6, 30, 50, noise(6 * 30 * 50, 5)).expect("shape");
        let all = conv.forward(&x);
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool").install(|| conv.forward(&x));
        assert_eq!(all, one);
    }

    #[test]
    fn group_norm_and_resampling_are_burns() {
        let device = Device::flex();
        let (c, h, w) = (8, 9, 13);
        let x = noise(c * h * w, 7);
        let input = Tensor::<4>::from_data(TensorData::new(x.clone(), [1, c, h, w]), &device);
        let planes = Planes::new(c, h, w, x).expect("shape");
        // Non-trivial affine parameters.
        let mut norm = burn::nn::GroupNormConfig::new(4, c).init(&device);
        norm.gamma =
            Some(burn::module::Param::from_tensor(Tensor::from_data(TensorData::new(noise(c, 8), [c]), &device)));
        norm.beta =
            Some(burn::module::Param::from_tensor(Tensor::from_data(TensorData::new(noise(c, 9), [c]), &device)));
        let want = burn_planes(burn::tensor::activation::relu(norm.forward(input.clone())));
        let got = GroupNorm::from_burn(&norm).expect("norm").forward(planes.clone(), true);
        assert!(max_diff(&got, &want) < 1e-5);

        use burn::tensor::module::interpolate;
        use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
        for (mode, size) in [(InterpolateMode::Bilinear, [20, 31]), (InterpolateMode::Nearest, [4, 26])] {
            let opts = InterpolateOptions::new(mode.clone()).with_align_corners(false).with_output_size(size);
            let want = burn_planes(interpolate(input.clone(), opts));
            let got = match mode {
                InterpolateMode::Bilinear => resize_bilinear(&planes, size[0], size[1]),
                _ => resize_nearest(&planes, size[0], size[1]),
            };
            assert_eq!(got, want, "{mode:?}");
        }
    }
}
