//! The direct convolution ([`models::cpu::Conv`]) on the segmentation network's shapes
//! (and two of Pix2Pix's) beside Burn's `Conv2d` on its CPU backend (im2col + GEMM): the
//! best of 40 runs of each and the multiply-adds a second.
//! `RAYON_NUM_THREADS=1` times one core.
//!
//!     cargo run --release -p models --example conv_bench

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::tensor::{Device, Tensor, TensorData};
use models::cpu::{Conv, Planes};
use std::time::Instant;

fn main() -> Result<(), String> {
    // (in, out, kernel, stride, input height, width)
    let shapes = [(25, 12, 3, 1, 128, 160), (8, 8, 3, 1, 128, 160), (3, 8, 3, 2, 256, 320), (128, 128, 3, 1, 8, 10)];
    let more = [(16, 32, 4, 2, 128, 128), (64, 128, 4, 2, 32, 32)];
    for (cin, cout, k, s, h, w) in shapes.into_iter().chain(more) {
        let n = cout * cin * k * k;
        let weights = (0..n).map(|i| (i % 7) as f32 * 0.01).collect();
        let conv = Conv::new([cin, cout], k, s, (k - 1).div_ceil(2), weights, vec![0.1; cout])?;
        let x = Planes::new(cin, h, w, (0..cin * h * w).map(|i| (i % 13) as f32 * 0.1).collect()).ok_or("shape")?;
        let mut best = f64::MAX;
        for _ in 0..40 {
            let t = Instant::now();
            std::hint::black_box(conv.forward(&x));
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
        }
        let device = Device::flex();
        let p = (k - 1).div_ceil(2);
        let burn_conv = Conv2dConfig::new([cin, cout], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .init(&device);
        let input = Tensor::<4>::from_data(TensorData::new(x.data.clone(), [1, cin, h, w]), &device);
        let mut burn_best = f64::MAX;
        for _ in 0..40 {
            let t = Instant::now();
            std::hint::black_box(burn_conv.forward(input.clone()).into_data());
            burn_best = burn_best.min(t.elapsed().as_secs_f64() * 1e3);
        }
        let out = conv.forward(&x);
        let macs = (out.h * out.w * cout * cin * k * k) as f64 / 1e6;
        println!(
            "{cin:>3} -> {cout:>3}, {k}x{k} stride {s}, {h}x{w}: direct {best:.3} ms ({:.1} GMAC/s), Burn {burn_best:.3} ms ({:.1})",
            macs / best,
            macs / burn_best
        );
    }
    Ok(())
}
