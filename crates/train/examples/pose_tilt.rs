//! Probe: can a small CNN read the handle's tilt out of the image (its sign above all,
//! which the silhouette shows only by perspective) from a strip of the frame cut along
//! the pose's projected axis? Strips from the truth with jitter on `train_pbr`; scored on
//! SPLIT with the network + silhouette pose's own strips, against the refinement's sign.
//!   cargo run --release -p train --example pose_tilt -- RECIPE WEIGHTS.bpk TRAIN_BOP HELD_BOP [steps]
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::{log_sigmoid, relu};
use burn::tensor::{Device, Tensor, TensorData};
use geom::silhouette::{Frame, Lathe, Tilt};
use nalgebra::{Matrix3, Vector2, Vector3};
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use std::path::Path;

const CW: usize = 160;
const CH: usize = 48;
const MM: f64 = 1.15;
const ZC: f64 = 68.0;

#[derive(Module, Debug)]
struct Net {
    convs: Vec<Conv2d>,
    norms: Vec<BatchNorm>,
    squeeze: Conv2d,
    fc1: Linear,
    fc2: Linear,
}

fn conv(cin: usize, cout: usize, stride: usize, d: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(d)
}

const SPEC: [(usize, usize, usize); 7] =
    [(3, 12, 1), (12, 24, 2), (24, 24, 1), (24, 48, 2), (48, 48, 1), (48, 64, 2), (64, 64, 1)];

impl Net {
    fn new(d: &Device) -> Self {
        Self {
            convs: SPEC.iter().map(|&(a, b, s)| conv(a, b, s, d)).collect(),
            norms: SPEC.iter().map(|&(_, b, _)| BatchNormConfig::new(b).init(d)).collect(),
            squeeze: Conv2dConfig::new([64, 16], [1, 1]).init(d),
            fc1: LinearConfig::new(16 * (CW / 8) * (CH / 8), 96).init(d),
            fc2: LinearConfig::new(96, 2).init(d),
        }
    }
    /// `[B, 2]`: the tilt (radians, + the blade end the farther) and the sign's logit.
    fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut h = x;
        for (c, n) in self.convs.iter().zip(&self.norms) {
            h = relu(n.forward(c.forward(h)));
        }
        let h = relu(self.squeeze.forward(h));
        let b = h.dims()[0];
        self.fc2.forward(relu(self.fc1.forward(h.reshape([b, 16 * (CW / 8) * (CH / 8)]))))
    }
}

/// The strip along the pose's axis (blade end to the right), `CH x CW` RGB bytes, 2x2
/// samples a pixel; jitter `(dx, dy, dangle, dscale)` in pixels, radians, fraction.
fn strip(
    frame: &Frame,
    k: [f64; 4],
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    j: (f64, f64, f64, f64),
) -> Option<(Vec<u8>, f64)> {
    let p0 = r * Vector3::new(0.0, 0.0, ZC) + t;
    if p0.z < 50.0 {
        return None;
    }
    let a: Vector3<f64> = r.column(2).into();
    let proj = |p: Vector3<f64>| Vector2::new(k[0] * p.x / p.z + k[2], k[1] * p.y / p.z + k[3]);
    let u0 = proj(p0) + Vector2::new(j.0, j.1);
    let d = proj(p0 + a * 10.0) - proj(p0);
    if d.norm() < 1.0 {
        return None;
    }
    let ang = d.y.atan2(d.x) + j.2;
    let (dn, nn) = (Vector2::new(ang.cos(), ang.sin()), Vector2::new(-ang.sin(), ang.cos()));
    let s = k[0] / p0.z * (1.0 + j.3) * MM;
    let mut out = vec![0u8; CW * CH * 3];
    for y in 0..CH {
        for x in 0..CW {
            let mut acc = [0.0; 3];
            for (ox, oy) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)] {
                let (xm, ym) = (x as f64 + 0.5 + ox - CW as f64 / 2.0, y as f64 + 0.5 + oy - CH as f64 / 2.0);
                let p = u0 + dn * (xm * s) + nn * (ym * s);
                if let Some(c) = frame.at(p.x, p.y) {
                    (0..3).for_each(|i| acc[i] += c[i] / 4.0);
                }
            }
            (0..3).for_each(|i| out[(y * CW + x) * 3 + i] = acc[i].round().clamp(0.0, 255.0) as u8);
        }
    }
    let tilt = a.dot(&p0.normalize()).clamp(-1.0, 1.0).asin();
    Some((out, tilt))
}

fn to_input(strips: &[&Vec<u8>], flip: &[bool]) -> Vec<f32> {
    let mut v = Vec::with_capacity(strips.len() * 3 * CW * CH);
    for (s, &f) in strips.iter().zip(flip) {
        for c in 0..3 {
            for y in 0..CH {
                let yy = if f { CH - 1 - y } else { y };
                v.extend((0..CW).map(|x| f32::from(s[(yy * CW + x) * 3 + c]) / 127.5 - 1.0));
            }
        }
    }
    v
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (train_dir, held_dir) = (Path::new(&args[3]), Path::new(&args[4]));
    let steps: usize = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(3000);
    let n_train: usize = args.get(6).and_then(|s| s.parse().ok()).unwrap_or(8000);
    let device = Device::flex();
    let (cfg, pnet, obj) =
        train::pose::load_probe(Path::new(&args[1]), Path::new(&args[2]), held_dir, &device).expect("model");
    let t0 = std::time::Instant::now();
    let items = formats::bop::read_split(train_dir, "train_pbr").expect("split");
    let data: Vec<(Vec<u8>, f64)> = items
        .par_iter()
        .take(n_train)
        .enumerate()
        .flat_map_iter(|(i, im)| {
            let mut out = vec![];
            if im.visib_fract.first().copied().flatten().unwrap_or(0.0) < 0.3 {
                return out;
            }
            let (rgb, size, r, t) = train::pose::read_frame(im).expect("frame");
            let (r, t) = (Matrix3::from_fn(|i, j| r[i][j]), Vector3::from(t));
            let frame = Frame { rgb: &rgb, width: size.0, height: size.1 };
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
            for _ in 0..2 {
                let j = (
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3f64..3.0).to_radians(),
                    rng.random_range(-0.04..0.04),
                );
                out.extend(strip(&frame, im.k, &r, &t, j));
            }
            out
        })
        .collect();
    println!("{} training strips in {:.0} s", data.len(), t0.elapsed().as_secs_f64());
    // Held out: the network + silhouette pose's strips.
    let held_items = formats::bop::read_split(held_dir, "test").expect("split");
    let lathe = Lathe { profile: &models::pose::TOOL_LATHE, beyond_mm: models::pose::TOOL_BEYOND_MM };
    let verts = obj.scoring_vertices();
    struct Held {
        strip: Vec<u8>,
        truth: f64,
        refined: f64,
        rt: (Matrix3<f64>, Vector3<f64>),
        rn: (Matrix3<f64>, Vector3<f64>),
        rgb: Vec<u8>,
        size: (usize, usize),
        k: [f64; 4],
    }
    let mut held = vec![];
    for im in &held_items {
        if im.visib_fract.first().copied().flatten().unwrap_or(0.0) < 0.1 {
            continue;
        }
        let (rgb, size, r, t) = train::pose::read_frame(im).expect("frame");
        let (r, t) = (Matrix3::from_fn(|i, j| r[i][j]), Vector3::from(t));
        let p = pnet.estimate(&cfg, &rgb, size, im.k, cfg.passes, &device);
        let (rp, tp) = (Matrix3::from_fn(|i, j| p.r[i][j]), Vector3::from(p.t));
        let frame = Frame { rgb: &rgb, width: size.0, height: size.1 };
        let (rn, tn) = geom::silhouette::refine_pose(&frame, &lathe, &rp, &tp, im.k, 50.0, Tilt::Either)
            .map_or((rp, tp), |f| (f.r, f.t));
        let truth = {
            let a: Vector3<f64> = r.column(2).into();
            a.dot(&(r * Vector3::new(0.0, 0.0, ZC) + t).normalize()).asin()
        };
        let Some((s, refined)) = strip(&frame, im.k, &rn, &tn, (0.0, 0.0, 0.0, 0.0)) else {
            held.push(None);
            continue;
        };
        held.push(Some(Held { strip: s, truth, refined, rt: (r, t), rn: (rn, tn), rgb, size, k: im.k }));
    }
    println!("{} held-out frames in {:.0} s", held.len(), t0.elapsed().as_secs_f64());
    let ad = device.clone().autodiff();
    ad.seed(3);
    let mut net = Net::new(&ad);
    let mut opt = AdamConfig::new().init();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let bs = 32;
    let mut run = 0.0;
    let score = |net: &Net, report: bool| -> Vec<f64> {
        let inf = net.valid();
        let hs: Vec<&Held> = held.iter().flatten().collect();
        let mut pred = vec![];
        for chunk in hs.chunks(32) {
            let s: Vec<&Vec<u8>> = chunk.iter().map(|h| &h.strip).collect();
            let x = to_input(&s, &vec![false; s.len()]);
            let o = inf.forward(Tensor::<4>::from_data(TensorData::new(x, [s.len(), 3, CH, CW]), &device));
            let v = o.into_data().try_to_vec::<f32>().expect("f32");
            pred.extend(v.chunks(2).map(|c| (f64::from(c[0]), f64::from(c[1]))));
        }
        let (mut n, mut net_ok, mut ref_ok, mut mae_net, mut mae_ref) = (0, 0, 0, 0.0, 0.0);
        for (h, p) in hs.iter().zip(&pred) {
            mae_net += (p.0 - h.truth).abs().to_degrees();
            mae_ref += (h.refined - h.truth).abs().to_degrees();
            if h.truth.abs() > 10f64.to_radians() {
                n += 1;
                net_ok += usize::from((p.1 > 0.0) == (h.truth > 0.0));
                ref_ok += usize::from((h.refined > 0.0) == (h.truth > 0.0));
            }
        }
        println!(
            "  held out: sign right on {net_ok} (net) / {ref_ok} (refined) of {n} tilted > 10 deg; |tilt error| mean {:.1} / {:.1} deg",
            mae_net / hs.len() as f64,
            mae_ref / hs.len() as f64
        );
        if report {
            // ADD-S with the refinement re-run on the net's sign where it disagrees.
            let thr = 0.1 * obj.diameter;
            let (mut a0, mut a1, mut conf_ok, mut conf_n) = (0, 0, 0, 0);
            let mut i = 0;
            let count = held.len();
            for h in &held {
                let Some(h) = h else { continue };
                let p = pred[i];
                i += 1;
                let ok = |rr: &Matrix3<f64>, tt: &Vector3<f64>| {
                    geom::frames::add_errors(&verts, (&h.rt.0, &h.rt.1), (rr, tt)).1 < thr
                };
                a0 += usize::from(ok(&h.rn.0, &h.rn.1));
                let mut pose = h.rn;
                if (p.1 > 0.0) != (h.refined > 0.0) && p.1.abs() > 1.0 {
                    let frame = Frame { rgb: &h.rgb, width: h.size.0, height: h.size.1 };
                    let tilt = if p.1 > 0.0 { Tilt::Away } else { Tilt::Toward };
                    if let Some(f) = geom::silhouette::refine_pose(&frame, &lathe, &h.rn.0, &h.rn.1, h.k, 50.0, tilt) {
                        pose = (f.r, f.t);
                    }
                    conf_n += 1;
                    conf_ok += usize::from((p.1 > 0.0) == (h.truth > 0.0));
                }
                a1 += usize::from(ok(&pose.0, &pose.1));
            }
            println!(
                "  ADD-S on {count}: refined {:.1} %, with the net's sign where it disagrees (|logit| > 1) {:.1} % ({conf_ok} of {conf_n} flips right)",
                100.0 * a0 as f64 / count as f64,
                100.0 * a1 as f64 / count as f64
            );
        }
        pred.iter().map(|p| p.0).collect()
    };
    for step in 0..=steps {
        if step % 500 == 0 {
            println!("step {step}: loss {:.4} ({:.0} s)", run / 500.0, t0.elapsed().as_secs_f64());
            score(&net, step == steps || step % 1500 == 0 && step > 0);
            run = 0.0;
        }
        if step == steps {
            break;
        }
        let idx: Vec<usize> = (0..bs).map(|_| rng.random_range(0..data.len())).collect();
        let flip: Vec<bool> = (0..bs).map(|_| rng.random_bool(0.5)).collect();
        let s: Vec<&Vec<u8>> = idx.iter().map(|&i| &data[i].0).collect();
        let x = to_input(&s, &flip);
        let tilt: Vec<f32> = idx.iter().map(|&i| data[i].1 as f32).collect();
        let sign: Vec<f32> = idx.iter().map(|&i| if data[i].1 > 0.0 { 1.0 } else { 0.0 }).collect();
        let lr = if step < steps * 2 / 3 { 1e-3 } else { 2e-4 };
        let o = net.forward(Tensor::<4>::from_data(TensorData::new(x, [bs, 3, CH, CW]), &ad));
        let th = o.clone().slice([0..bs, 0..1]).reshape([bs]);
        let lg = o.slice([0..bs, 1..2]).reshape([bs]);
        let tt = Tensor::<1>::from_data(TensorData::new(tilt, [bs]), &ad);
        let ss = Tensor::<1>::from_data(TensorData::new(sign, [bs]), &ad);
        let l1 = (th - tt).abs().mean();
        let bce =
            (log_sigmoid(lg.clone()) * ss.clone() + log_sigmoid(lg.neg()) * ss.neg().add_scalar(1.0)).mean().neg();
        let loss = l1 * 2.0 + bce;
        run += f64::from(loss.clone().into_scalar::<f32>());
        let gr = GradientsParams::from_grads(loss.backward(), &net);
        net = opt.step(lr, net, gr);
    }
}
