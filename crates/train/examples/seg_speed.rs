//! Times the segmentation network: inference with Burn and as the planner runs it
//! (`SegNet::to_cpu`, direct convolutions), and a training step (forward, backward,
//! Adam) at a batch size, for the CPU preset or a config file's `[model]` (a recipe;
//! the size is the network's input: 256 x 320 for a half-resolution network, the photo's
//! 512 x 640 padded with a `full_head`).
//! `cargo run --release -p train --example seg_speed -- [batch] [height] [width]
//! [recipe.toml]`.
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor};
use models::seg::SegConfig;
use std::time::Instant;

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let b = args.first().copied().unwrap_or(4);
    let h = args.get(1).copied().unwrap_or(480);
    let w = args.get(2).copied().unwrap_or(640);
    let classes = vec!["a".into(), "b".into(), "c".into()];
    let cfg = match std::env::args().skip(1).find(|a| a.ends_with(".toml")) {
        Some(path) => {
            let text = std::fs::read_to_string(&path).expect("the recipe");
            let recipe: toml::Value = toml::from_str(&text).expect("a TOML recipe");
            let m = &recipe["model"];
            let int = |k: &str| m[k].as_integer().expect("an integer") as usize;
            let widths: Vec<usize> = m["widths"]
                .as_array()
                .expect("widths")
                .iter()
                .map(|v| v.as_integer().expect("a width") as usize)
                .collect();
            SegConfig {
                widths: widths.try_into().expect("five widths"),
                fpn: int("fpn"),
                refine: int("refine"),
                input_downsample: m.get("input_downsample").map_or(1, |v| v.as_integer().expect("an integer") as usize),
                full_head: m.get("full_head").map_or(0, |v| v.as_integer().expect("an integer") as usize),
                ..SegConfig::cpu(classes)
            }
        }
        None => SegConfig::cpu(classes),
    };
    println!("widths {:?}, fpn {}, refine {}, full_head {}", cfg.widths, cfg.fpn, cfg.refine, cfg.full_head);
    let device = Device::flex();
    let net = cfg.init(&device);
    let x = Tensor::<4>::zeros([1, 3, h, w], &device);
    for _ in 0..2 {
        let _ = net.forward(x.clone()).mask.into_data();
    }
    let t = Instant::now();
    for _ in 0..5 {
        let _ = net.forward(x.clone()).mask.into_data();
    }
    println!("inference {h}x{w}: {:.1} ms", t.elapsed().as_secs_f64() * 200.0);
    let cpu = net.to_cpu().expect("the CPU preset's layers");
    let planes = || models::cpu::Planes::new(3, h, w, vec![0.0; 3 * h * w]).expect("shape");
    let _ = cpu.forward(planes());
    let t = Instant::now();
    for _ in 0..5 {
        let _ = cpu.forward(planes());
    }
    println!("inference {h}x{w} as plain-Rust layers (plan's): {:.1} ms", t.elapsed().as_secs_f64() * 200.0);
    let ad = device.autodiff();
    let mut net = cfg.init(&ad);
    let mut opt = AdamConfig::new().init();
    let x = Tensor::<4>::ones([b, 3, h, w], &ad).mul_scalar(0.3);
    let mut times = Vec::new();
    for i in 0..5 {
        let t = Instant::now();
        let out = net.forward(x.clone());
        let loss = out.mask.mean() + out.class.mean() + out.keypoints.mean() + out.coarse.mean();
        let g = GradientsParams::from_grads(loss.backward(), &net);
        net = opt.step(1e-3, net, g);
        let _ = loss.into_data();
        if i >= 2 {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!("train step b{b} {h}x{w}: {:.0} ms ({:.2} images/s)", mean * 1e3, b as f64 / mean);
}
