//! How fast does the pose network learn rotations that generalise? Windows on the tool's
//! centre (factor and shift jittered as in training) from `train_pbr`, the squared
//! Frobenius loss of the window-relative rotation at P5's middle cell, Adam with batches
//! of 8; the held-out loss and mean angle on other frames every 100 steps.
//!   cargo run --release -p train --example pose_general -- RECIPE BOP_DIR [train] [steps] [lr]
//! `PLAIN=1`: a plain CNN (five 3x3 stride-2 convolutions, BatchNorm, ReLU, global pooling,
//! linear) instead of the recipe's network; `AXIS=1`: only the handle's axis (the third
//! column) counts; `PLANE=1` with `AXIS=1`: only the axis's image-plane direction modulo
//! a half turn; `DUMP=1`: writes the first windows to /tmp/pg-*.png and stops.
//! Measured here (2000 training frames, 600 steps, lr 1e-3): no setting learned anything
//! that held out: the recipe's network 5.98 -> 6.05 (random 6), plain 6.13 -> 5.82, the
//! axis alone 1.82 -> 1.78 (random 2), the image-plane direction 2.01 -> 1.89; compare
//! `pose_kp`, where dense keypoint heatmaps learn in the same budget.

mod probe;

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig, PaddingConfig2d};

/// A plain CNN: five 3x3 stride-2 convolutions with BatchNorm and ReLU, global average
/// pooling, a linear layer to the 6D rotation.
#[derive(Module, Debug)]
struct Plain {
    convs: Vec<Conv2d>,
    norms: Vec<BatchNorm>,
    fc: Linear,
}

impl Plain {
    fn new(widths: &[usize], device: &Device) -> Self {
        let mut cin = 3;
        let (mut convs, mut norms) = (Vec::new(), Vec::new());
        for &w in widths {
            convs.push(
                Conv2dConfig::new([cin, w], [3, 3])
                    .with_stride([2, 2])
                    .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .init(device),
            );
            norms.push(BatchNormConfig::new(w).init(device));
            cin = w;
        }
        Self { convs, norms, fc: LinearConfig::new(cin, 6).init(device) }
    }
    fn forward(&self, x: Tensor<4>) -> Tensor<3> {
        let mut h = x;
        for (c, n) in self.convs.iter().zip(&self.norms) {
            h = burn::tensor::activation::relu(n.forward(c.forward(h)));
        }
        let [b, c, _, _] = h.dims();
        let g = burn::tensor::module::adaptive_avg_pool2d(h, [1, 1]).reshape([b, c]);
        models::pose::six_d_to_matrix(self.fc.forward(g))
    }
}
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};

fn main() {
    let probe::TrainArgs { dir, n_train, steps, lr, cfg, .. } = probe::TrainArgs::parse();
    let dir = dir.as_path();
    let size = cfg.input[0];
    let items = formats::bop::read_split(dir, "train_pbr").expect("split");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let load = |im: &formats::bop::SplitImage, rng: &mut rand_chacha::ChaCha8Rng| {
        let (x, win, r, _) = probe::jittered_window(im, &cfg, size, rng);
        let ray = models::pose::window_ray(win.intrinsics(im.k, size), size);
        let mut rel: Vec<f32> =
            (0..9).map(|q| (0..3).map(|p| ray[p][q / 3] * r[p][q % 3]).sum::<f64>() as f32).collect();
        if std::env::var("PLANE").is_ok() {
            // The image-plane direction of the handle, modulo a half turn, as the unit
            // (cos 2a, sin 2a, 0) in the third column.
            let a = f64::from(rel[5]).atan2(f64::from(rel[2]));
            rel[2] = (2.0 * a).cos() as f32;
            rel[5] = (2.0 * a).sin() as f32;
            rel[8] = 0.0;
        }
        (x, rel)
    };
    let train: Vec<(Vec<f32>, Vec<f32>)> = items.iter().take(n_train).map(|im| load(im, &mut rng)).collect();
    if std::env::var("DUMP").is_ok() {
        for (i, (x, r)) in train.iter().take(6).enumerate() {
            let plane = size * size;
            let rgb: Vec<u8> = (0..plane).flat_map(|p| [0, 1, 2].map(|c| (x[c * plane + p] * 255.0) as u8)).collect();
            formats::image::write_png(
                std::path::Path::new(&format!("/tmp/pg-{i}.png")),
                size as u32,
                size as u32,
                formats::image::Channels::Rgb,
                &rgb,
            )
            .expect("png");
            println!("{i}: z column {:?}", [r[2], r[5], r[8]]);
        }
        return;
    }
    let held: Vec<(Vec<f32>, Vec<f32>)> = items.iter().skip(n_train).take(64).map(|im| load(im, &mut rng)).collect();
    let device = Device::flex();
    let ad = device.clone().autodiff();
    ad.seed(3);
    let plain = std::env::var("PLAIN").is_ok();
    let mut net = cfg.init(&ad);
    let mut pnet = Plain::new(&[32, 64, 128, 128, 256], &ad);
    let mut opt = AdamConfig::new().init();
    let batch_of = |set: &[(Vec<f32>, Vec<f32>)], idx: &[usize], d: &Device| {
        let x: Vec<f32> = idx.iter().flat_map(|&i| set[i].0.iter().copied()).collect();
        let r: Vec<f32> = idx.iter().flat_map(|&i| set[i].1.iter().copied()).collect();
        (
            Tensor::<4>::from_data(TensorData::new(x, [idx.len(), 3, size, size]), d),
            Tensor::<3>::from_data(TensorData::new(r, [idx.len(), 3, 3]), d),
        )
    };
    let cell = |out: &models::pose::PoseOutput| {
        let r = out.rotation[2].clone();
        let [b, c, h, w] = r.dims();
        models::pose::rotation_matrices(r.slice([0..b, 0..c, h / 2..h / 2 + 1, w / 2..w / 2 + 1]).reshape([b, c]))
    };
    let axis = std::env::var("AXIS").is_ok();
    // With AXIS, only the matrices' third column (the handle's axis) counts.
    let keep = |m: Tensor<3>| {
        let [b, _, _] = m.dims();
        if axis { m.slice([0..b, 0..3, 2..3]) } else { m }
    };
    let t0 = std::time::Instant::now();
    let mut run = 0.0;
    for step in 0..=steps {
        if step % 100 == 0 {
            let inf = net.valid();
            let pinf = pnet.valid();
            let (mut loss, mut ang) = (0.0, 0.0);
            for chunk in (0..held.len()).collect::<Vec<_>>().chunks(16) {
                let (x, r) = batch_of(&held, chunk, &device);
                let pred = if plain { pinf.forward(x) } else { cell(&inf.forward(x)) };
                let d = (keep(pred) - keep(r))
                    .powi_scalar(2)
                    .sum_dim(2)
                    .sum_dim(1)
                    .into_data()
                    .try_to_vec::<f32>()
                    .expect("f32");
                for v in d {
                    loss += f64::from(v);
                    ang += (1.0 - f64::from(v) / 4.0).clamp(-1.0, 1.0).acos().to_degrees();
                }
            }
            let k = held.len() as f64;
            println!(
                "step {step}: train {:.3} held-out {:.3} ({:.1} deg) {:.0} s",
                run / 100.0,
                loss / k,
                ang / k,
                t0.elapsed().as_secs_f64()
            );
            run = 0.0;
        }
        if step == steps {
            break;
        }
        let idx: Vec<usize> = (0..8).map(|_| rng.random_range(0..train.len())).collect();
        let (x, r) = batch_of(&train, &idx, &ad);
        let pred = if plain { pnet.forward(x) } else { cell(&net.forward(x)) };
        let loss = (keep(pred) - keep(r)).powi_scalar(2).sum().div_scalar(8.0);
        run += f64::from(loss.clone().into_scalar::<f32>());
        if plain {
            let g = GradientsParams::from_grads(loss.backward(), &pnet);
            pnet = opt.step(lr, pnet, g);
        } else {
            let g = GradientsParams::from_grads(loss.backward(), &net);
            net = opt.step(lr, net, g);
        }
    }
}
