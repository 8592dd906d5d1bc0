//! Times single layers at the sizes the segmentation network uses.
use burn::nn::conv::Conv2dConfig;
use burn::nn::{GroupNormConfig, PaddingConfig2d};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor};
use std::time::Instant;

fn time<F: FnMut()>(name: &str, mut f: F) {
    f();
    let t = Instant::now();
    for _ in 0..5 {
        f();
    }
    println!("{name}: {:.1} ms", t.elapsed().as_secs_f64() * 200.0);
}

fn main() {
    let d = Device::flex();
    for (cin, cout, h, w, s) in [
        (3, 12, 480, 640, 2),
        (12, 12, 240, 320, 1),
        (12, 24, 240, 320, 2),
        (24, 24, 120, 160, 1),
        (8, 8, 480, 640, 1),
        (8, 1, 480, 640, 1),
        (48, 48, 60, 80, 1),
        (32, 32, 120, 160, 1),
    ] {
        let c = Conv2dConfig::new([cin, cout], [3, 3])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&d);
        let x = Tensor::<4>::ones([1, cin, h, w], &d);
        time(&format!("conv3 {cin}->{cout} s{s} at {h}x{w}"), || {
            let _ = c.forward(x.clone()).into_data();
        });
    }
    let g = GroupNormConfig::new(4, 12).init(&d);
    let x = Tensor::<4>::ones([1, 12, 240, 320], &d);
    time("groupnorm 12 at 240x320", || {
        let _ = g.forward(x.clone()).into_data();
    });
    let x = Tensor::<4>::ones([1, 5, 120, 160], &d);
    time("bilinear 5ch 120x160 -> 480x640", || {
        let _ = interpolate(
            x.clone(),
            InterpolateOptions::new(InterpolateMode::Bilinear).with_align_corners(false).with_output_size([480, 640]),
        )
        .into_data();
    });
    let x = Tensor::<4>::ones([1, 8, 480, 640], &d);
    time("relu 8ch 480x640", || {
        let _ = burn::tensor::activation::relu(x.clone()).into_data();
    });
    let a = Tensor::<4>::ones([1, 3, 480, 640], &d);
    let b = Tensor::<4>::ones([1, 5, 480, 640], &d);
    time("cat 3+5 at 480x640", || {
        let _ = Tensor::cat(vec![a.clone(), b.clone()], 1).into_data();
    });
}
