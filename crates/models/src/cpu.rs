//! Plain-Rust f32 inference of the layers the planner's segmentation network is made of
//! (batch 1, NCHW), for the lean `plan` path.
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
//! The values differ from Burn's in the last bits (another summation order); the network
//! built from these layers ([`crate::seg::SegCpu`]) is checked against Burn's forward
//! pass on the committed checkpoint.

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
        let weight = values(conv.weight.val())?;
        let bias = match &conv.bias {
            Some(b) => values(b.val())?,
            None => vec![0.0; cout],
        };
        Self::new([cin, cout], kh, conv.stride[0], pad, weight, bias)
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
        x.data.par_chunks_mut(per_group).enumerate().for_each(|(g, data)| {
            let n = data.len() as f64;
            let mean = data.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
            let var = data.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / n;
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
        });
        x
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

/// A tensor's values as f32.
fn values<const D: usize>(t: burn::tensor::Tensor<D>) -> Result<Vec<f32>, String> {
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
