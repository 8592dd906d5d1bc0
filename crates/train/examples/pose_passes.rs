//! Per-pass errors of a pose network on validation frames: where the two passes of
//! `PoseNet::estimate` go wrong. For every pass: the error of the centre (across the
//! ray and along it) and of the rotation, from the keypoints by PnP where the network
//! has a keypoint head, and each keypoint's error in window pixels with its confidence.
//!   cargo run --release -p train --example pose_passes -- RECIPE WEIGHTS.bpk BOP_DIR [N [SPLIT]]
//! `PASSES=K` runs K passes instead of the recipe's; `HEADS=1` scores the heads alone.

mod probe;

use burn::tensor::{Device, Tensor, TensorData};
use models::pose::{KEYPOINTS, PoseNet, Window, warp_frame};
use nalgebra::{Matrix3, Vector3};

fn main() {
    let device = Device::flex();
    let probe::NetArgs { cfg, net, obj: _, dir, n, split } = probe::NetArgs::parse(50, "val", &device);
    let (dir, split) = (dir.as_path(), split.as_str());
    let items = formats::bop::read_split(dir, split).expect("split");
    let size = cfg.input[0];
    let model_kp = cfg.keypoint_model();
    let mut sums = vec![[0f64; 3]; cfg.passes];
    let mut stats: Vec<Vec<[f64; 5]>> = vec![Vec::new(); cfg.passes];
    let mut kp_err = vec![[0f64; KEYPOINTS]; cfg.passes];
    let mut kp_conf = vec![[0f64; KEYPOINTS]; cfg.passes];
    let mut kp_n = vec![[0usize; KEYPOINTS]; cfg.passes];
    let mut kp_all: Vec<Vec<f64>> = vec![Vec::new(); cfg.passes];
    for im in items.iter().take(n) {
        let img = formats::image::read_png(&im.rgb).expect("png");
        let (w0, h0) = (img.width as usize, img.height as usize);
        let rgb = img.into_rgb();
        let g = &im.gt[0];
        let r = Matrix3::from_row_slice(&g.cam_r_m2c);
        let t = Vector3::from(g.cam_t_m2c);
        let c_true = r * Vector3::from(cfg.object.centre_mm.map(f64::from)) + t;
        let dxy_of = |q: &models::pose::Pose| (Vector3::from(q.centre(&cfg.object)) - c_true).norm();
        let mut win = Window::full((w0, h0));
        let mut line = String::new();
        for p in 0..cfg.passes {
            let x = warp_frame(&rgb, (w0, h0), win, size, (im.k[2], im.k[3]), 0.0);
            let out = net.forward(Tensor::<4>::from_data(TensorData::new(x, [1, 3, size, size]), &device));
            let kw = win.intrinsics(im.k, size);
            if let Some(kp) = PoseNet::keypoint_pixels(&out, 0) {
                for (j, (px, conf)) in kp.iter().enumerate() {
                    let q = r * Vector3::from(model_kp[j]) + t;
                    let (u, v) = (
                        f64::from(kw[0]) * q.x / q.z + f64::from(kw[2]),
                        f64::from(kw[1]) * q.y / q.z + f64::from(kw[3]),
                    );
                    if (0.0..size as f64).contains(&u) && (0.0..size as f64).contains(&v) {
                        let e = ((px[0] - u).powi(2) + (px[1] - v).powi(2)).sqrt();
                        kp_all[p].push(e);
                        kp_err[p][j] += e;
                        kp_conf[p][j] += conf;
                        kp_n[p][j] += 1;
                    }
                }
            }
            let heads = PoseNet::decode(&out, 0, kw, size, &cfg.object);
            let pnp = PoseNet::decode_keypoints(&out, 0, kw, &model_kp);
            // As `PoseNet::estimate`: the keypoints' rotation at the heads' centre.
            let pose = match pnp {
                Some(p) if std::env::var_os("HEADS").is_none() => p.moved_to(heads.centre(&cfg.object), &cfg.object),
                _ => heads,
            };
            if let Some(p) = pnp {
                line += &format!(" [pnp centre {:6.1}]", dxy_of(&p));
            }
            let c = Vector3::from(pose.centre(&cfg.object));
            let rp = Matrix3::from_fn(|i, j| pose.r[i][j]);
            let rot = geom::frames::angle_between_deg(&r, &rp);
            let axis = r.column(2).angle(&rp.column(2)).to_degrees();
            let rh = Matrix3::from_fn(|i, j| heads.r[i][j]);
            let axis_h = r.column(2).angle(&rh.column(2)).to_degrees();
            stats[p].push([dxy_of(&pose), 0.0, rot, axis, axis_h]);
            let (dxy, dz) = (((c - c_true).xy()).norm(), (c.z - c_true.z).abs());
            let s = &mut sums[p];
            *s = [s[0] + dxy, s[1] + dz, s[2] + rot];
            line += &format!("  pass {p}: xy {dxy:6.1} z {dz:6.1} rot {rot:5.1} score {:.2}", pose.score);
            win = Window::on_centre(heads.centre(&cfg.object), cfg.object.extent(), im.k, models::pose::WINDOW_FACTOR);
        }
        println!("z {:5.0}{line}", c_true.z);
    }
    let k = n.min(items.len()) as f64;
    for (p, s) in sums.iter().enumerate() {
        let med = |i: usize| {
            let mut v: Vec<f64> = stats[p].iter().map(|x| x[i]).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        println!(
            "pass {p}: medians: centre {:.1} mm, rotation {:.1} deg, axis {:.1} deg (heads' axis {:.1})",
            med(0),
            med(2),
            med(3),
            med(4)
        );
        println!("pass {p}: mean xy {:.1} mm, z {:.1} mm, rotation {:.1} deg", s[0] / k, s[1] / k, s[2] / k);
        let errs: Vec<String> = (0..KEYPOINTS)
            .map(|j| {
                let m = kp_n[p][j].max(1) as f64;
                format!("{:.1}px@{:.2}", kp_err[p][j] / m, kp_conf[p][j] / m)
            })
            .collect();
        println!("  keypoint error (window px) @ confidence: {}", errs.join(" "));
        let a = &mut kp_all[p];
        a.sort_by(f64::total_cmp);
        let q =
            |f: f64| a.get(((a.len() as f64 * f) as usize).min(a.len().saturating_sub(1))).copied().unwrap_or(f64::NAN);
        let within = |d: f64| a.iter().filter(|&&e| e < d).count() as f64 / a.len().max(1) as f64;
        println!(
            "  keypoint error quartiles {:.1} / {:.1} / {:.1} px, within 2 / 4 / 8 px: {:.2} / {:.2} / {:.2}",
            q(0.25),
            q(0.5),
            q(0.75),
            within(2.0),
            within(4.0),
            within(8.0)
        );
    }
}
