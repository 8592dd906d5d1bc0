//! Times the pose network of a recipe on random input: a training step (forward,
//! backward, Adam) at the recipe's batch, and inference of one frame.
//!   cargo run --release -p train --example pose_speed -- recipes/pose-cpu.toml

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor};
use std::time::Instant;

fn main() {
    let path = std::env::args().nth(1).unwrap_or_else(|| "recipes/pose-cpu.toml".into());
    let text = std::fs::read_to_string(&path).expect("recipe");
    let recipe: train::pose::PoseRecipe = toml::from_str(&text).expect("parses");
    let m = &recipe.model;
    let obj = train::pose::Object {
        centre: [0.0, 0.0, 75.0],
        size: [26.0, 26.0, 150.0],
        diameter: 150.0,
        vertices: vec![[0.0; 3]],
    };
    let cfg = train::pose::config_of(m, &obj, 615.0, (640, 480));
    let batch: usize = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(recipe.schedule.batch);
    let device = Device::flex();
    let ad = device.clone().autodiff();
    let mut net = cfg.init(&ad);
    println!("{path}: {} parameters, input {:?}, batch {batch}", net.num_params(), cfg.input);
    let mut opt = AdamConfig::new().init();
    let [w, h] = cfg.input;
    let mut times = Vec::new();
    for i in 0..5 {
        let x = Tensor::<4>::random([batch, 3, h, w], burn::tensor::Distribution::Uniform(0.0, 1.0), &ad);
        let t0 = Instant::now();
        let out = net.forward(x);
        let mut loss = out.objectness[0].clone().mean();
        for l in 0..5 {
            loss = loss
                + out.rotation[l].clone().mean()
                + out.translation[l].clone().mean()
                + out.objectness[l].clone().mean();
        }
        let g = GradientsParams::from_grads(loss.backward(), &net);
        net = opt.step(1e-4, net, g);
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        if i >= 2 {
            times.push(dt);
        }
    }
    println!("train step: {:.0} ms ({:.1} frames/s)", mean(&times), batch as f64 * 1e3 / mean(&times));
    let inf = net.valid();
    let pass = ms_per_call(|| {
        let x = Tensor::<4>::random([1, 3, h, w], burn::tensor::Distribution::Uniform(0.0, 1.0), &device);
        let out = inf.forward(x);
        let _ = models::pose::PoseNet::decode(&out, 0, [307.5, 307.5, 160.0, 120.0], cfg.input[0], &cfg.object);
    });
    println!("inference: {pass:.1} ms a pass");
    let frame = vec![100u8; 640 * 480 * 3];
    let k = [615.0, 615.0, 320.0, 240.0];
    let est = ms_per_call(|| {
        let _ = inf.estimate(&cfg, (&frame, (640, 480), k), cfg.passes, &device);
    });
    println!("estimate ({} passes, resampling included): {est:.1} ms a frame", cfg.passes);
    // The same network in plain Rust (models::pose::PoseCpu), as the commands run it.
    let plain = inf.to_cpu().expect("plain layers");
    let pass = ms_per_call(|| {
        let _ = plain.forward(models::cpu::Planes::new(3, h, w, vec![0.5f32; 3 * h * w]).expect("shape"));
    });
    println!("plain inference: {pass:.1} ms a pass");
    let est = ms_per_call(|| {
        let _ = plain.estimate(&cfg, (&frame, (640, 480), k), cfg.passes, &device);
    });
    println!("plain estimate ({} passes): {est:.1} ms a frame", cfg.passes);
}

/// The mean time of `f` over 4 calls after 2 to warm up, ms (the input's set-up
/// included where `f` makes it).
fn ms_per_call(mut f: impl FnMut()) -> f64 {
    let mut times = Vec::new();
    for i in 0..6 {
        let t0 = Instant::now();
        f();
        if i >= 2 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    mean(&times)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}
