//! The edge network ([`models::edge`]) as `plan` runs it: the plain-Rust layers on a
//! window the size of a sole's (the best of 20 runs), the band, and the network computed
//! only round the band (as `refine` runs it).
//! `RAYON_NUM_THREADS=1` times one core.
//!
//!     cargo run --release -p models --example edge_bench [WIDTH HEIGHT]

use burn::tensor::Device;
use models::cpu::Planes;
use models::edge::EdgeConfig;
use std::time::Instant;

fn best_of(n: usize, mut f: impl FnMut()) -> f64 {
    let mut best = f64::MAX;
    for _ in 0..n {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    best
}

fn main() -> Result<(), String> {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let (w, h) = (args.first().copied().unwrap_or(360), args.get(1).copied().unwrap_or(290));
    let cfg = EdgeConfig::cpu();
    let net = cfg.init(&Device::flex()).to_cpu()?;
    let n = w * h;
    let x = Planes::new(
        EdgeConfig::INPUTS,
        h,
        w,
        (0..EdgeConfig::INPUTS * n).map(|i| (i % 13) as f32 * 0.1 - 0.6).collect(),
    )
    .ok_or("shape")?;
    let ms = best_of(20, || {
        std::hint::black_box(net.forward(&x));
    });
    let macs = n as f64 * (cfg.width * 9 * (EdgeConfig::INPUTS + cfg.width * cfg.dilations.len()) + cfg.width) as f64;
    println!("edge network {}x{h} window: {ms:.2} ms ({:.1} GMAC/s)", w, macs / ms / 1e6);
    let mask: Vec<u8> = (0..n)
        .map(|i| u8::from(((i % w) as f64 - w as f64 / 2.0).hypot((i / w) as f64 - h as f64 / 2.0) < 100.0))
        .collect();
    let band = best_of(20, || {
        std::hint::black_box(models::edge::band(&mask, w, h, cfg.band_px));
    });
    println!("band of the window: {band:.2} ms");
    let needed = models::edge::band(&mask, w, h, cfg.band_px);
    let on = best_of(20, || {
        std::hint::black_box(net.forward_on(&x, &needed));
    });
    println!("edge network on the band of a disc of radius 100 px only: {on:.2} ms");
    Ok(())
}
