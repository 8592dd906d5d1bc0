//! Which part of the pose network's error costs ADD-S: the held-out frames' ADD-S @ 0.1 d
//! with the network's pose, and with one part of it replaced by the truth (the rotation,
//! the centre, or only the centre's depth along its ray).
//!   cargo run --release -p train --example pose_oracle -- RECIPE WEIGHTS.bpk BOP_DIR [N [SPLIT]]
//! `PASSES=K` runs K passes of `PoseNet::estimate` instead of the recipe's; `DEPTH_PASS=F`
//! adds its closer last pass at window factor F (0: none); `TTA=F1,F2,..` takes the centre as
//! the mean of the translation heads' on windows of those factors round the estimate.
mod probe;

use burn::tensor::Device;
use models::pose::PoseNet;
use nalgebra::{Matrix3, Vector3};

fn main() {
    let device = Device::flex();
    let probe::NetArgs { mut cfg, net, obj, dir, n, split } = probe::NetArgs::parse(200, "test", &device);
    let (dir, split) = (dir.as_path(), split.as_str());
    // `DEPTH_PASS=F` adds (or replaces) the closer last pass at window factor F; 0 drops it.
    if let Some(f) = std::env::var("DEPTH_PASS").ok().and_then(|s| s.parse::<f64>().ok()) {
        cfg.depth_pass = (f > 0.0).then_some(f);
    }
    let items = formats::bop::read_split(dir, split).expect("split");
    let verts = obj.scoring_vertices();
    let m = Vector3::from(cfg.object.centre_mm.map(f64::from));
    let names = ["network", "true rotation", "true centre", "true depth of the centre", "true image-plane centre"];
    let mut ok = [0usize; 5];
    let mut count = 0usize;
    let (mut dz, mut dc) = (Vec::new(), Vec::new());
    for im in items.iter().take(n) {
        let Some(vis) = im.visib_fract.first().copied().flatten() else { continue };
        if vis < 0.1 {
            continue;
        }
        count += 1;
        let img = formats::image::read_png(&im.rgb).expect("png");
        let size = (img.width as usize, img.height as usize);
        let rgb = img.into_rgb();
        let g = &im.gt[0];
        let (r, t) = (Matrix3::from_row_slice(&g.cam_r_m2c), Vector3::from(g.cam_t_m2c));
        let mut p = net.estimate(&cfg, (&rgb, size, im.k), cfg.passes, &device);
        // `TTA=F1,F2,..`: the centre as the mean of the translation heads' over windows of
        // these factors round the estimated centre (test-time augmentation).
        if let Ok(list) = std::env::var("TTA") {
            let c0 = p.centre(&cfg.object);
            let s = cfg.input[0];
            let mut acc = [0.0f64; 3];
            let fs: Vec<f64> = list.split(',').filter_map(|x| x.parse().ok()).collect();
            for &f in &fs {
                let win = models::pose::Window::on_centre(c0, cfg.object.extent(), im.k, f);
                let x = models::pose::warp_frame(&rgb, size, win, s, (im.k[2], im.k[3]), 0.0);
                let out = net.forward(burn::tensor::Tensor::<4>::from_data(
                    burn::tensor::TensorData::new(x, [1, 3, s, s]),
                    &device,
                ));
                let c = PoseNet::decode(&out, 0, win.intrinsics(im.k, s), s, &cfg.object).centre(&cfg.object);
                for i in 0..3 {
                    acc[i] += c[i] / fs.len() as f64;
                }
            }
            p = p.moved_to(acc, &cfg.object);
        }
        let rp = Matrix3::from_fn(|i, j| p.r[i][j]);
        let tp = Vector3::from(p.t);
        let (c_true, c_pred) = (r * m + t, rp * m + tp);
        dz.push((c_pred.z - c_true.z).abs());
        dc.push((c_pred - c_true).norm());
        // The predicted centre slid along its ray to the true depth, and the true centre's
        // ray at the predicted depth.
        let c_depth = c_pred * (c_true.z / c_pred.z);
        let c_plane = c_true * (c_pred.z / c_true.z);
        let cands =
            [(rp, tp), (r, c_pred - r * m), (rp, c_true - rp * m), (rp, c_depth - rp * m), (rp, c_plane - rp * m)];
        for (k, (rr, tt)) in cands.iter().enumerate() {
            let (_, adds) = geom::frames::add_errors(&verts, (&r, &t), (rr, tt));
            ok[k] += usize::from(adds < 0.1 * obj.diameter);
        }
    }
    println!("{count} frames with the tool at least 10 % visible (of the first {n} of {split})");
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    println!("  centre error median {:.1} mm, of its depth {:.1} mm", median(&mut dc), median(&mut dz));
    for (name, k) in names.iter().zip(ok) {
        println!("  ADD-S @ 0.1 d, {name:<26} {:.1} %", 100.0 * k as f64 / count.max(1) as f64);
    }
}
