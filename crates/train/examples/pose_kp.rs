//! How fast does a small fully convolutional network learn the tool's keypoints as dense
//! heatmaps? Windows on the tool's centre from `train_pbr` (factor and shift jittered),
//! the handle's end and the blade's tip as Gaussian soft labels on a stride-4 grid,
//! softmax cross-entropy over the grid; the held-out pixel error every 100 steps.
//!   cargo run --release -p train --example pose_kp -- RECIPE BOP_DIR [train] [steps] [lr]
//! Measured here (2000 training frames, 600 steps of 8, lr 1e-3, 128-px windows, argmax
//! on the grid): held-out error of the handle's end 87 -> 20 px and of the blade's tip
//! 66 -> 14 px in 170 s, where direct rotation regression learned nothing
//! (`pose_general`).

mod probe;

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::{log_softmax, relu};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};

const K: usize = 2;
const KEYPOINTS: [[f64; 3]; K] = [[0.0, 0.0, 0.0], [8.7239, 0.0, 140.654]];

#[derive(Module, Debug)]
struct Fcn {
    convs: Vec<Conv2d>,
    norms: Vec<BatchNorm>,
    up: Conv2d,
    up_norm: BatchNorm,
    head: Conv2d,
}

fn conv(cin: usize, cout: usize, stride: usize, d: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(d)
}

impl Fcn {
    fn new(d: &Device) -> Self {
        let spec = [(3, 32, 2), (32, 64, 2), (64, 64, 1), (64, 128, 2), (128, 128, 1), (128, 128, 2), (128, 128, 1)];
        Self {
            convs: spec.iter().map(|&(a, b, s)| conv(a, b, s, d)).collect(),
            norms: spec.iter().map(|&(_, b, _)| BatchNormConfig::new(b).init(d)).collect(),
            up: conv(128 + 64, 64, 1, d),
            up_norm: BatchNormConfig::new(64).init(d),
            head: Conv2dConfig::new([64, K], [1, 1]).init(d),
        }
    }
    /// Log-probabilities `[B, K, H/4 * W/4]`.
    fn forward(&self, x: Tensor<4>) -> Tensor<3> {
        let mut h = x;
        let mut skip = None;
        for (i, (c, n)) in self.convs.iter().zip(&self.norms).enumerate() {
            h = relu(n.forward(c.forward(h)));
            if i == 2 {
                skip = Some(h.clone());
            }
        }
        let s = skip.expect("stride 4");
        let [b, _, hh, ww] = s.dims();
        let u = interpolate(h, InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([hh, ww]));
        let f = relu(self.up_norm.forward(self.up.forward(Tensor::cat(vec![u, s], 1))));
        log_softmax(self.head.forward(f).reshape([b, K, hh * ww]), 2)
    }
}

fn main() {
    let probe::TrainArgs { dir, n_train, steps, lr, cfg, .. } = probe::TrainArgs::parse();
    let dir = dir.as_path();
    let size = cfg.input[0];
    let g = size / 4;
    let items = formats::bop::read_split(dir, "train_pbr").expect("split");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    // Pixels (window input resolution) of the keypoints.
    let load = |im: &formats::bop::SplitImage, rng: &mut rand_chacha::ChaCha8Rng| {
        let (x, win, r, t) = probe::jittered_window(im, &cfg, size, rng);
        let cam =
            |p: [f64; 3]| -> [f64; 3] { std::array::from_fn(|q| t[q] + (0..3).map(|j| r[q][j] * p[j]).sum::<f64>()) };
        let kw = win.intrinsics(im.k, size).map(f64::from);
        let kp: Vec<[f64; 2]> = KEYPOINTS
            .iter()
            .map(|p| {
                let q = cam(*p);
                [kw[0] * q[0] / q[2] + kw[2], kw[1] * q[1] / q[2] + kw[3]]
            })
            .collect();
        (x, kp)
    };
    let train: Vec<_> = items.iter().take(n_train).map(|im| load(im, &mut rng)).collect();
    let held: Vec<_> = items.iter().skip(n_train).take(64).map(|im| load(im, &mut rng)).collect();
    // Soft labels: a Gaussian of sigma 1 cell round each keypoint's cell position.
    let labels = |kp: &[[f64; 2]]| -> Vec<f32> {
        let mut v = Vec::with_capacity(K * g * g);
        for p in kp {
            let (cx, cy) = ((p[0] - 1.5) / 4.0, (p[1] - 1.5) / 4.0);
            let mut w: Vec<f64> = (0..g * g)
                .map(|i| {
                    let (x, y) = ((i % g) as f64, (i / g) as f64);
                    (-((x - cx).powi(2) + (y - cy).powi(2)) / 2.0).exp()
                })
                .collect();
            let s: f64 = w.iter().sum::<f64>().max(1e-12);
            w.iter_mut().for_each(|x| *x /= s);
            v.extend(w.iter().map(|&x| x as f32));
        }
        v
    };
    let device = Device::flex();
    let ad = device.clone().autodiff();
    ad.seed(3);
    let mut net = Fcn::new(&ad);
    let mut opt = AdamConfig::new().init();
    let t0 = std::time::Instant::now();
    let mut run = 0.0;
    for step in 0..=steps {
        if step % 100 == 0 {
            let inf = net.valid();
            let mut err = [0.0; K];
            for chunk in held.chunks(16) {
                let x: Vec<f32> = chunk.iter().flat_map(|s| s.0.iter().copied()).collect();
                let lp = inf.forward(Tensor::<4>::from_data(TensorData::new(x, [chunk.len(), 3, size, size]), &device));
                let v = lp.into_data().try_to_vec::<f32>().expect("f32");
                for (b, s) in chunk.iter().enumerate() {
                    for k in 0..K {
                        let row = &v[(b * K + k) * g * g..(b * K + k + 1) * g * g];
                        let i = (0..g * g).max_by(|&a, &c| row[a].total_cmp(&row[c])).expect("a grid");
                        let (u, vv) = ((i % g) as f64 * 4.0 + 1.5, (i / g) as f64 * 4.0 + 1.5);
                        err[k] += ((u - s.1[k][0]).powi(2) + (vv - s.1[k][1]).powi(2)).sqrt();
                    }
                }
            }
            let n = held.len() as f64;
            println!(
                "step {step}: train {:.3} held-out px error end {:.1} tip {:.1} ({:.0} s)",
                run / 100.0,
                err[0] / n,
                err[1] / n,
                t0.elapsed().as_secs_f64()
            );
            run = 0.0;
        }
        if step == steps {
            break;
        }
        let idx: Vec<usize> = (0..8).map(|_| rng.random_range(0..train.len())).collect();
        let x: Vec<f32> = idx.iter().flat_map(|&i| train[i].0.iter().copied()).collect();
        let y: Vec<f32> = idx.iter().flat_map(|&i| labels(&train[i].1)).collect();
        let lp = net.forward(Tensor::<4>::from_data(TensorData::new(x, [8, 3, size, size]), &ad));
        let y = Tensor::<3>::from_data(TensorData::new(y, [8, K, g * g]), &ad);
        let loss = (lp * y).sum().neg().div_scalar((8 * K) as f32);
        run += f64::from(loss.clone().into_scalar::<f32>());
        let gr = GradientsParams::from_grads(loss.backward(), &net);
        net = opt.step(lr, net, gr);
    }
}
