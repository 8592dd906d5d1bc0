//! Probe: how the tilt reader (`checkpoints/tilt`) is best put after the pose network and
//! its silhouette refinement. ADD-S @ 0.1 d on SPLIT (frames >= 10 % visible) for rules
//! of using its sign (re-refine with the sign forced where it disagrees with a margin) and
//! its size (the tilt set to a blend of the reader's and the refinement's).
//!   cargo run --release -p train --example tilt_rules -- POSE_DIR TILT_DIR BOP_DIR [SPLIT [N]]
use burn::tensor::Device;
use geom::tool::silhouette::{Frame, Tilt};
use models::pose::Pose;
use nalgebra::{Matrix3, Vector3};
use std::path::Path;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = Path::new(&args[3]);
    let split = args.get(4).map_or("test", String::as_str);
    let n: usize = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(usize::MAX);
    let device = Device::flex();
    let (pcfg, pnet) = models::checkpoint::load_pose(Path::new(&args[1]), &device).expect("pose");
    let (tcfg, tnet) = models::checkpoint::load_tilt(Path::new(&args[2]), &device).expect("tilt");
    let obj = train::pose::Object::read(dir).expect("object");
    let verts = obj.scoring_vertices();
    let thr = 0.1 * obj.diameter;
    let items = formats::bop::read_split(dir, split).expect("split");
    let margins = [0.0, 1.0, 2.0, 3.0];
    let alphas = [0.0, 0.25, 0.5, 0.75, 1.0];
    let mut ok_base = 0;
    let mut ok_sign = [0usize; 4];
    let mut ok_blend = [[0usize; 5]; 4];
    let mut ok_iter = 0;
    let mut ok_net_sign = 0;
    let mut count = 0;
    let mut ms = (0.0, 0.0);
    let mut off: Vec<(f64, f64, f64)> = vec![];
    let mut signs = (0usize, 0usize, 0usize, 0usize);
    let t0 = std::time::Instant::now();
    for im in items.iter().take(n) {
        if im.visib_fract.first().copied().flatten().unwrap_or(0.0) < 0.1 {
            continue;
        }
        count += 1;
        let (rgb, size, r, t) = train::pose::read_frame(im).expect("frame");
        let (r, t) = (Matrix3::from_fn(|i, j| r[i][j]), Vector3::from(t));
        let ok = |p: &Pose| {
            let (rr, tt) = p.rt();
            usize::from(geom::frames::add_errors(&verts, (&r, &t), (&rr, &tt)).1 < thr)
        };
        let t1 = std::time::Instant::now();
        let net = pnet.estimate(&pcfg, (&rgb, size, im.k), pcfg.passes, &device);
        let a = models::pose::refine_on_silhouette(net, (&rgb, size, im.k));
        let t2 = std::time::Instant::now();
        let read = |frame: &Frame, r: &Matrix3<f64>, t: &Vector3<f64>| tnet.read(&tcfg, (frame, im.k), (r, t), &device);
        let _ = models::tilt::correct_with(&tcfg, a, (&rgb, size, im.k), models::tilt::TiltRule::default(), read);
        ms.0 += (t2 - t1).as_secs_f64() * 1e3;
        ms.1 += t2.elapsed().as_secs_f64() * 1e3;
        ok_base += ok(&a);
        let frame = Frame { rgb: &rgb, width: size.0, height: size.1 };
        let (ra, ta) = a.rt();
        let Some(read) = tnet.read(&tcfg, (&frame, im.k), (&ra, &ta), &device) else {
            ok_sign.iter_mut().for_each(|o| *o += ok(&a));
            ok_blend.iter_mut().flatten().for_each(|o| *o += ok(&a));
            ok_iter += ok(&a);
            ok_net_sign += ok(&a);
            continue;
        };
        let own = models::tilt::tilt_of(&tcfg, &ra, &ta);
        // How far the refined pose's strip is from the truth's, and the reader's sign.
        if let (Some(g0), Some(g1)) =
            (models::tilt::strip_geometry(&tcfg, im.k, &r, &t), models::tilt::strip_geometry(&tcfg, im.k, &ra, &ta))
        {
            let truth = models::tilt::tilt_of(&tcfg, &r, &t);
            off.push(((g1.0 - g0.0).norm(), g1.1.angle(&g0.1).to_degrees(), (g1.2 / g0.2 - 1.0).abs()));
            if truth.abs() > 10f64.to_radians() {
                signs.0 += 1;
                signs.1 += usize::from((read.logit > 0.0) == (truth > 0.0));
                let within = (g1.0 - g0.0).norm() <= 5.0
                    && g1.1.angle(&g0.1).to_degrees() <= 3.0
                    && (g1.2 / g0.2 - 1.0).abs() <= 0.04;
                signs.2 += usize::from(within);
                signs.3 += usize::from(within && (read.logit > 0.0) == (truth > 0.0));
            }
        }
        let forced = |p: Pose, logit: f64| {
            let tilt = if logit > 0.0 { Tilt::Away } else { Tilt::Toward };
            models::pose::refine_on_silhouette_tilted(p, (&rgb, size, im.k), tilt)
        };
        // The network's own pose refined with the reader's sign, whatever the margin.
        ok_net_sign += ok(&forced(net, read.logit));
        for (mi, &m) in margins.iter().enumerate() {
            let b = if (read.logit > 0.0) != (own > 0.0) && read.logit.abs() > m { forced(a, read.logit) } else { a };
            ok_sign[mi] += ok(&b);
            let (rb, tb) = b.rt();
            let tb_tilt = models::tilt::tilt_of(&tcfg, &rb, &tb);
            for (ai, &al) in alphas.iter().enumerate() {
                let mag = al * read.tilt.abs() + (1.0 - al) * tb_tilt.abs();
                let p = geom::tool::silhouette::with_tilt(&rb, &tb, tcfg.centre_z_mm, mag * tb_tilt.signum())
                    .map_or(b, |(rr, tt)| Pose::from_rt(b.score, &rr, &tt));
                ok_blend[mi][ai] += ok(&p);
            }
            if mi == 1 {
                // Read again on the re-refined pose.
                let (rb, tb) = b.rt();
                let c = match tnet.read(&tcfg, (&frame, im.k), (&rb, &tb), &device) {
                    Some(r2) if (r2.logit > 0.0) != (tb_tilt > 0.0) && r2.logit.abs() > m => forced(b, r2.logit),
                    _ => b,
                };
                ok_iter += ok(&c);
            }
        }
    }
    let pc = |k: usize| 100.0 * k as f64 / count.max(1) as f64;
    println!("{count} frames of {split} at least 10 % visible ({:.0} s)", t0.elapsed().as_secs_f64());
    println!(
        "  refined: {:.1} %; ms a frame: network + refinement {:.1}, the reader's correction {:.1}",
        pc(ok_base),
        ms.0 / count.max(1) as f64,
        ms.1 / count.max(1) as f64
    );
    let q = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let at = |f: f64| v.get(((v.len() as f64 - 1.0) * f) as usize).copied().unwrap_or(f64::NAN);
        format!("median {:.2}, 90 % {:.2}", at(0.5), at(0.9))
    };
    println!(
        "  the refined strip against the truth's: point {} px, direction {} deg, scale {}",
        q(off.iter().map(|o| o.0).collect()),
        q(off.iter().map(|o| o.1).collect()),
        q(off.iter().map(|o| o.2).collect())
    );
    println!(
        "  the reader's sign right on {} of {} tilted over 10 deg; {} of the {} whose strip is within 5 px, 3 degrees and 4 % of the truth's",
        signs.1, signs.0, signs.3, signs.2
    );
    println!("  the network's pose refined with the reader's sign: {:.1} %", pc(ok_net_sign));
    for (mi, m) in margins.iter().enumerate() {
        let blends: Vec<String> =
            alphas.iter().zip(ok_blend[mi]).map(|(al, k)| format!("{al}: {:.1}", pc(k))).collect();
        println!("  sign flipped where |logit| > {m}: {:.1} %; tilt blend {}", pc(ok_sign[mi]), blends.join(", "));
    }
    println!("  margin 1 and read again: {:.1} %", pc(ok_iter));
}
