//! Probe: where the full pose step (network, silhouette refinement, tilt reader) still
//! fails ADD-S @ 0.1 d, and what putting one part of the truth in would give.
//!   [STARTS=6] [VERIFY=checkpoints/verify] cargo run --release -p train --example pose_fails -- POSE_DIR TILT_DIR BOP_DIR [SPLIT [N]]
mod probe;

use burn::tensor::Device;
use nalgebra::{Matrix3, Vector2, Vector3};

fn main() {
    let device = Device::flex();
    // The plain-Rust networks the commands run (the same readings as Burn's to rounding).
    let probe::ProbeArgs { chain, data, split, n, .. } = probe::ProbeArgs::parse(&device);
    let probe::ProbeChain { pose: (pcfg, pnet), tilt: (tcfg, tnet), verifier } = chain;
    let (dir, split) = (data.as_path(), split.as_str());
    let n_starts = std::env::var("STARTS").ok().and_then(|s| s.parse().ok()).unwrap_or(planner::pose::STARTS as usize);
    let starts = planner::pose::MultiStart {
        starts: models::pose::Starts { n: n_starts, ..planner::pose::MultiStart::default().starts },
        ..Default::default()
    };
    let obj = train::pose::Object::read(dir).expect("object");
    let verts = obj.scoring_vertices();
    let thr = 0.1 * obj.diameter;
    let m = Vector3::from(pcfg.object.centre_mm.map(f64::from));
    let items = formats::bop::read_split(dir, split).expect("split");
    let names =
        ["final", "true tilt", "true depth", "true tilt + depth", "true image axis", "true axis", "true rotation"];
    let mut ok = [0usize; 7];
    let mut count = 0;
    let mut fails = [0usize; 7];
    let mut by_vis = [(0usize, 0usize); 3];
    let mut ok_mirror = 0usize;
    // Depth rules: the final pose moved along its centre's ray to a depth between its own
    // and the network's.
    let blends = [0.25, 0.5, 0.75, 1.0];
    let clamps = [0.05, 0.1, 0.2, 0.3];
    let mut ok_blend = [0usize; 4];
    let mut ok_clamp = [0usize; 4];
    // The reader's depth rules (where it reads depth): (depth_min, depth_blend).
    let rules = [
        (f64::INFINITY, 1.0),
        (0.03, 1.0),
        (0.05, 1.0),
        (0.1, 1.0),
        (0.15, 1.0),
        (0.2, 1.0),
        (0.3, 1.0),
        (0.05, 0.5),
        (0.1, 0.5),
        (0.05, 0.75),
        (0.05, 1.5),
        (0.05, 2.0),
        (0.1, 2.0),
    ];
    let mut ok_rule = vec![0usize; rules.len()];
    // Reading the depth again on the moved pose, up to this many times (depth_min 0.05).
    let iters = [1usize, 2, 3, 4, 6];
    let mut ok_iter = vec![0usize; iters.len()];
    let mut ok_iter_refit = vec![0usize; iters.len()];
    for (im, rgb, size, r, t) in probe::targets(&items, n) {
        count += 1;
        let vis = im.visib_fract.first().copied().flatten().unwrap_or(0.0);
        // From the starts the commands try (STARTS=1: the first pass's best cell alone),
        // judged by the verifier VERIFY=DIR where given, as the commands' default.
        let (net, a) =
            planner::pose::judge_starts(&pnet, &pcfg, (&rgb, size, im.k), starts, verifier.as_ref(), &device);
        let refused = a == net;
        let p = tnet.correct(&tcfg, a, (&rgb, size, im.k), models::tilt::TiltRule::default());
        let (rp, tp) = p.rt();
        // The reading averaged with the one on the strip mirrored across the axis (the
        // tilt unchanged; the reader trained with such mirrors).
        let both = |frame: &geom::tool::silhouette::Frame, rr: &Matrix3<f64>, tt: &Vector3<f64>| {
            let mut s = models::tilt::strip(&tcfg, frame, im.k, rr, tt, models::tilt::Jitter::default())?;
            let a = tnet.forward(&s, tcfg.strip)?;
            let [w, h] = tcfg.strip;
            for pl in s.chunks_exact_mut(w * h) {
                for y in 0..h / 2 {
                    let (top, bottom) = pl.split_at_mut((h - 1 - y) * w);
                    top[y * w..(y + 1) * w].swap_with_slice(&mut bottom[..w]);
                }
            }
            let b = tnet.forward(&s, tcfg.strip)?;
            let v: Vec<f64> = a.iter().zip(&b).map(|(x, y)| f64::from(x + y) / 2.0).collect();
            Some(models::tilt::TiltReading { tilt: v[0], logit: v[1], depth: tcfg.depth.then(|| v[2]), verify: None })
        };
        let pm = models::tilt::correct_with(&tcfg, a, (&rgb, size, im.k), models::tilt::TiltRule::default(), both);
        let good = |rr: &Matrix3<f64>, c: &Vector3<f64>| {
            usize::from(geom::frames::add_errors(&verts, (&r, &t), (rr, &(c - rr * m))).1 < thr)
        };
        let (rm, tm) = pm.rt();
        ok_mirror += good(&rm, &(rm * m + tm));
        let (c_true, c_p) = (r * m + t, rp * m + tp);
        let truth_tilt = models::tilt::tilt_of(&tcfg, &r, &t);
        let own_tilt = models::tilt::tilt_of(&tcfg, &rp, &tp);
        let tt = geom::tool::silhouette::with_tilt(&rp, &tp, tcfg.centre_z_mm, truth_tilt).unwrap_or((rp, tp));
        let c_tt = tt.0 * m + tt.1;
        let c_depth = c_p * (c_true.z / c_p.z);
        let ctt_depth = c_tt * (c_true.z / c_tt.z);
        let az: Vector3<f64> = r.column(2).into();
        let r_axis = geom::tool::silhouette::with_axis(&rp, &az);
        // The true axis's image direction with the pose's own tilt kept.
        let r_img = geom::tool::silhouette::with_tilt(&r_axis, &tp, tcfg.centre_z_mm, own_tilt).map_or(r_axis, |x| x.0);
        let res = [
            good(&rp, &c_p),
            good(&tt.0, &c_tt),
            good(&rp, &c_depth),
            good(&tt.0, &ctt_depth),
            good(&r_img, &c_p),
            good(&r_axis, &c_p),
            good(&r, &c_p),
        ];
        if tcfg.depth {
            for (o, &(depth_min, depth_blend)) in ok_rule.iter_mut().zip(&rules) {
                let rule = models::tilt::TiltRule { depth_min, depth_blend, depth_reads: 0, ..Default::default() };
                let q = tnet.correct(&tcfg, a, (&rgb, size, im.k), rule);
                let (rq, tq) = q.rt();
                *o += good(&rq, &(rq * m + tq));
            }
        }
        if tcfg.depth {
            let frame = geom::tool::silhouette::Frame { rgb: &rgb, width: size.0, height: size.1 };
            let rule = models::tilt::TiltRule { depth_min: f64::INFINITY, depth_reads: 0, ..Default::default() };
            let q0 = tnet.correct(&tcfg, a, (&rgb, size, im.k), rule);
            for (j, &n_it) in iters.iter().enumerate() {
                let (rq, mut tq) = q0.rt();
                for _ in 0..n_it {
                    let Some(d) = tnet.read(&tcfg, (&frame, im.k), (&rq, &tq)).and_then(|x| x.depth) else {
                        break;
                    };
                    if d.abs() <= 0.05 {
                        break;
                    }
                    let z = models::tilt::axis_point(&tcfg, &rq, &tq).z * d.exp();
                    tq = models::tilt::at_depth(&tcfg, &rq, &tq, z);
                }
                ok_iter[j] += good(&rq, &(rq * m + tq));
                // And the silhouette refinement again from there, with the pose's sign.
                let moved = models::pose::Pose::from_rt(q0.score, &rq, &tq);
                let sign = if models::tilt::tilt_of(&tcfg, &rq, &tq) > 0.0 {
                    geom::tool::silhouette::Tilt::Away
                } else {
                    geom::tool::silhouette::Tilt::Toward
                };
                let f = models::pose::refine_on_silhouette_tilted(moved, (&rgb, size, im.k), sign);
                let (rf, tf) = f.rt();
                ok_iter_refit[j] += good(&rf, &(rf * m + tf));
            }
        }
        let (rn, tn) = net.rt();
        let z_net = (rn * m + tn).z;
        for (o, a) in ok_blend.iter_mut().zip(blends) {
            let z = c_p.z.powf(1.0 - a) * z_net.powf(a);
            *o += good(&rp, &(c_p * (z / c_p.z)));
        }
        for (o, f) in ok_clamp.iter_mut().zip(clamps) {
            let z = c_p.z.clamp(z_net * (1.0 - f), z_net * (1.0 + f));
            *o += good(&rp, &(c_p * (z / c_p.z)));
        }
        for (o, g) in ok.iter_mut().zip(res) {
            *o += g;
        }
        let b = if vis < 0.5 {
            0
        } else if vis < 0.9 {
            1
        } else {
            2
        };
        by_vis[b].0 += 1;
        by_vis[b].1 += res[0];
        if res[0] == 0 {
            let k = im.k;
            let proj = |q: Vector3<f64>| Vector2::new(k[0] * q.x / q.z + k[2], k[1] * q.y / q.z + k[3]);
            let dpx = (proj(c_p) - proj(c_true)).norm();
            let ang = (rp.column(2).dot(&az)).clamp(-1.0, 1.0).acos().to_degrees();
            let why = if refused {
                0
            } else if truth_tilt.abs() > 10f64.to_radians() && own_tilt * truth_tilt < 0.0 {
                1
            } else if (own_tilt.abs() - truth_tilt.abs()).to_degrees().abs() > 8.0 {
                2
            } else if dpx > 10.0 {
                3
            } else if (c_p.z - c_true.z).abs() > 10.0 {
                4
            } else if ang > 10.0 {
                5
            } else {
                6
            };
            fails[why] += 1;
            if std::env::var("VERBOSE").is_ok() {
                let frame = geom::tool::silhouette::Frame { rgb: &rgb, width: size.0, height: size.1 };
                let (ra, ta) = a.rt();
                let axis = |r: &Matrix3<f64>, t: &Vector3<f64>| models::tilt::axis_point(&tcfg, r, t).z;
                let d_true = (axis(&r, &t) / axis(&ra, &ta)).ln();
                let d_read = tnet.read(&tcfg, (&frame, im.k), (&ra, &ta)).and_then(|x| x.depth);
                eprintln!("  depth log ratio: true {d_true:.3}, read {d_read:?}");
                let (rn, tn) = net.rt();
                let c_net = rn * m + tn;
                let (ra_, ta_) = a.rt();
                eprintln!(
                    "  network: centre {:.1} px, axis {:.1} deg; refined: centre {:.1} px, axis {:.1} deg",
                    (proj(c_net) - proj(c_true)).norm(),
                    rn.column(2).dot(&az).clamp(-1.0, 1.0).acos().to_degrees(),
                    (proj(ra_ * m + ta_) - proj(c_true)).norm(),
                    ra_.column(2).dot(&az).clamp(-1.0, 1.0).acos().to_degrees(),
                );
                eprintln!(
                    "{:?} vis {vis:.2} why {why} tilt true {:.1} own {:.1} centre {dpx:.1} px dz {:.1} axis {ang:.1} net dz {:.1} refined dz {:.1} z {:.0} oracle {:?}",
                    im.rgb.file_name().unwrap_or_default(),
                    truth_tilt.to_degrees(),
                    own_tilt.to_degrees(),
                    c_p.z - c_true.z,
                    (rn * m + tn).z - c_true.z,
                    (ra * m + ta).z - c_true.z,
                    c_true.z,
                    &res[1..]
                );
            }
        }
    }
    let pc = |k: usize, n: usize| 100.0 * k as f64 / n.max(1) as f64;
    println!("{count} frames of {split} at least 10 % visible");
    println!("  reading averaged with the mirrored strip's: {:.1} %", 100.0 * ok_mirror as f64 / count.max(1) as f64);
    for (name, k) in names.iter().zip(ok) {
        println!("  ADD-S @ 0.1 d, {name:<20} {:.1} %", pc(k, count));
    }
    for (a, k) in blends.iter().zip(ok_blend) {
        println!("  depth blended {a} of the way to the network's: {:.1} %", pc(k, count));
    }
    for (f, k) in clamps.iter().zip(ok_clamp) {
        println!("  depth clamped within {f} of the network's: {:.1} %", pc(k, count));
    }
    if tcfg.depth {
        for ((dm, db), k) in rules.iter().zip(&ok_rule) {
            println!("  reader's depth past {dm} (log), {db} of it: {:.1} %", pc(*k, count));
        }
    }
    if tcfg.depth {
        for ((n, k), k2) in iters.iter().zip(&ok_iter).zip(&ok_iter_refit) {
            println!(
                "  depth read up to {n} times: {:.1} %, refined again after: {:.1} %",
                pc(*k, count),
                pc(*k2, count)
            );
        }
    }
    println!(
        "  failures: no refinement {}, tilt sign {}, |tilt| > 8 deg off {}, centre > 10 px off {}, depth > 10 mm {}, axis > 10 deg {}, other {}",
        fails[0], fails[1], fails[2], fails[3], fails[4], fails[5], fails[6]
    );
    for (name, (n, k)) in ["< 0.5", "0.5-0.9", ">= 0.9"].iter().zip(by_vis) {
        println!("  visible {name}: {k} of {n} ({:.1} %)", pc(k, n));
    }
}
