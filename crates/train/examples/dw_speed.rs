//! Times the pose network's layer kinds (forward and backward) at one size: depthwise,
//! dense and pointwise convolutions, GroupNorm, swish, squeeze-excitation pooling.
use burn::nn::conv::Conv2dConfig;
use burn::nn::{GroupNormConfig, PaddingConfig2d};
use burn::tensor::activation::silu;
use burn::tensor::{Device, Distribution, Tensor};
use std::time::Instant;

fn time<F: FnMut()>(name: &str, mut f: F) {
    f();
    let t = Instant::now();
    for _ in 0..3 {
        f();
    }
    println!("{name}: {:.1} ms", t.elapsed().as_secs_f64() * 1e3 / 3.0);
}

fn main() {
    let d = Device::flex().autodiff();
    let (b, c, h, w) = (8, 64, 60, 80);
    let x = Tensor::<4>::random([b, c, h, w], Distribution::Default, &d).require_grad();
    let dw =
        Conv2dConfig::new([c, c], [3, 3]).with_groups(c).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(&d);
    let dense = Conv2dConfig::new([c, c], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(&d);
    let pw = Conv2dConfig::new([c, c], [1, 1]).init(&d);
    let gn = GroupNormConfig::new(8, c).init(&d);
    println!("[{b}, {c}, {h}, {w}], forward + backward");
    time("depthwise 3x3", || {
        let _ = dw.forward(x.clone()).sum().backward();
    });
    time("dense 3x3", || {
        let _ = dense.forward(x.clone()).sum().backward();
    });
    time("pointwise 1x1", || {
        let _ = pw.forward(x.clone()).sum().backward();
    });
    time("groupnorm", || {
        let _ = gn.forward(x.clone()).sum().backward();
    });
    time("swish", || {
        let _ = silu(x.clone()).sum().backward();
    });
    time("se pool + mul", || {
        let s = burn::tensor::module::adaptive_avg_pool2d(x.clone(), [1, 1]);
        let _ = (x.clone() * s).sum().backward();
    });
    let i = Device::flex();
    let xi = Tensor::<4>::random([1, c, h, w], Distribution::Default, &i);
    let dwi =
        Conv2dConfig::new([c, c], [3, 3]).with_groups(c).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(&i);
    let gni = GroupNormConfig::new(8, c).init(&i);
    time("inference depthwise, batch 1", || {
        let _ = dwi.forward(xi.clone()).into_data();
    });
    time("inference groupnorm, batch 1", || {
        let _ = gni.forward(xi.clone()).into_data();
    });
}
