//! Probe: the network's pose refined on the handle's silhouette (`geom::tool::silhouette`),
//! against the network alone, and with parts of the truth put in (the depth, the axis).
//! Prints ADD-S @ 0.1 d and where the error is.
//!   cargo run --release -p train --example pose_width -- RECIPE WEIGHTS.bpk BOP_DIR [N [SPLIT]]
mod probe;

use burn::tensor::Device;
use geom::tool::silhouette::{Frame, Lathe};
use nalgebra::{Matrix3, Vector2, Vector3};

fn main() {
    let device = Device::flex();
    let probe::NetArgs { cfg, net, obj, dir, n, split } = probe::NetArgs::parse(200, "test", &device);
    let (dir, split) = (dir.as_path(), split.as_str());
    let items = formats::bop::read_split(dir, split).expect("split");
    let verts = obj.scoring_vertices();
    let m = Vector3::from(cfg.object.centre_mm.map(f64::from));
    let lathe = Lathe { profile: models::pose::TOOL_LATHE, beyond_mm: models::pose::TOOL_BEYOND_MM };
    let names = ["network", "refined", "network, true depth", "refined, true axis", "refined, true rotation"];
    let (mut count, mut ok, mut refused) = (0usize, [0usize; 5], 0usize);
    let (mut dz0, mut dz1, mut ax0, mut ax1, mut tilt, mut inimg, mut ms) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut signs = (0usize, 0usize, 0usize);
    let mut fails = [0usize; 6];
    let mut mag = vec![];
    for im in items.iter().take(n) {
        let Some(vis) = im.visib_fract.first().copied().flatten() else { continue };
        if vis < 0.1 {
            continue;
        }
        count += 1;
        let (rgb, size, r, t) = train::pose::read_frame(im).expect("frame");
        let (r, t) = (Matrix3::from_fn(|i, j| r[i][j]), Vector3::from(t));
        let p = net.estimate(&cfg, (&rgb, size, im.k), cfg.passes, &device);
        let rp = Matrix3::from_fn(|i, j| p.r[i][j]);
        let tp = Vector3::from(p.t);
        let frame = Frame { rgb: &rgb, width: size.0, height: size.1 };
        let t1 = std::time::Instant::now();
        let mut fit = geom::tool::silhouette::refine_pose(
            &frame,
            &lathe,
            &rp,
            &tp,
            im.k,
            50.0,
            geom::tool::silhouette::Tilt::Either,
        );
        for _ in 1..std::env::var("ITERS").ok().and_then(|s| s.parse().ok()).unwrap_or(1) {
            if let Some(f) = fit {
                fit = geom::tool::silhouette::refine_pose(
                    &frame,
                    &lathe,
                    &f.r,
                    &f.t,
                    im.k,
                    50.0,
                    geom::tool::silhouette::Tilt::Either,
                )
                .or(Some(f));
            }
        }
        ms.push(t1.elapsed().as_secs_f64() * 1e3);
        if let Some(f) = &fit
            && (!f.t.x.is_finite() || !f.r[(0, 0)].is_finite())
        {
            eprintln!("NaN at {:?}: start r {rp} t {tp} fit {f:?}", im.rgb);
        }
        if !tp.x.is_finite() || !rp[(0, 0)].is_finite() {
            eprintln!("network NaN at {:?}: r {rp} t {tp}", im.rgb);
        }
        let (rn, tn) = match &fit {
            Some(f) => (f.r, f.t),
            None => {
                refused += 1;
                (rp, tp)
            }
        };
        let (c_true, c_pred, c_new) = (r * m + t, rp * m + tp, rn * m + tn);
        dz0.push((c_pred.z - c_true.z).abs());
        dz1.push((c_new.z - c_true.z).abs());
        let az: Vector3<f64> = r.column(2).into();
        let ang = |a: Vector3<f64>, b: Vector3<f64>| a.dot(&b).clamp(-1.0, 1.0).acos().to_degrees();
        ax0.push(ang(rp.column(2).into(), az));
        ax1.push(ang(rn.column(2).into(), az));
        let k = im.k;
        let proj = |p: Vector3<f64>| Vector2::new(k[0] * p.x / p.z + k[2], k[1] * p.y / p.z + k[3]);
        let dir_tilt = |a: Vector3<f64>, c: Vector3<f64>| {
            let d = proj(c + a * 10.0) - proj(c);
            (d.y.atan2(d.x), a.dot(&c.normalize()).asin())
        };
        let (d1, t1) = dir_tilt(rn.column(2).into(), c_new);
        let (d0, t0) = dir_tilt(az, c_true);
        let mut dd = (d1 - d0).to_degrees().abs() % 360.0;
        if dd > 180.0 {
            dd = 360.0 - dd;
        }
        inimg.push(dd);
        tilt.push((t1 - t0).to_degrees().abs());
        if t0.abs() > 10f64.to_radians() {
            signs.0 += 1;
            signs.1 += usize::from(t1 * t0 < 0.0);
            let (_, tp0) = dir_tilt(rp.column(2).into(), c_pred);
            signs.2 += usize::from(tp0 * t0 < 0.0);
        }
        mag.push((t1.abs() - t0.abs()).to_degrees().abs());
        let c_depth = c_pred * (c_true.z / c_pred.z);
        let r_axis = geom::tool::silhouette::with_axis(&rn, &az);
        let cands = [(rp, c_pred), (rn, c_new), (rp, c_depth), (r_axis, c_new), (r, c_new)];
        for (j, (rr, c)) in cands.iter().enumerate() {
            let (_, adds) = geom::frames::add_errors(&verts, (&r, &t), (rr, &(c - rr * m)));
            ok[j] += usize::from(adds < 0.1 * obj.diameter);
            if j == 1 && adds >= 0.1 * obj.diameter {
                let why = if fit.is_none() {
                    0
                } else if t0.abs() > 10f64.to_radians() && t1 * t0 < 0.0 {
                    1
                } else if (t1.abs() - t0.abs()).to_degrees().abs() > 8.0 {
                    2
                } else if (c_new.z - c_true.z).abs() > 10.0 {
                    3
                } else if dd > 5.0 {
                    4
                } else {
                    5
                };
                fails[why] += 1;
                if why == 2 {
                    eprintln!(
                        "  |tilt| true {:.1} refined {:.1} network {:.1}",
                        t0.to_degrees(),
                        t1.to_degrees(),
                        dir_tilt(rp.column(2).into(), c_pred).1.to_degrees()
                    );
                }
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    println!("{count} frames at least 10 % visible (first {n} of {split}); no refinement on {refused}");
    println!("  centre depth error median: network {:.1} mm, refined {:.1} mm", median(&mut dz0), median(&mut dz1));
    println!(
        "  axis error median: network {:.1} deg, refined {:.1} deg (in the image {:.1}, tilt {:.1})",
        median(&mut ax0),
        median(&mut ax1),
        median(&mut inimg),
        median(&mut tilt)
    );
    println!(
        "  refinement {:.1} ms median; tilt sign wrong {} (network {}) of {} tilted over 10 deg; |tilt| error median {:.1}",
        median(&mut ms),
        signs.1,
        signs.2,
        signs.0,
        median(&mut mag)
    );
    println!(
        "  failures: no refinement {}, tilt sign {}, |tilt| > 8 deg off {}, depth > 10 mm off {}, image direction > 5 deg {}, other {}",
        fails[0], fails[1], fails[2], fails[3], fails[4], fails[5]
    );
    for (name, k) in names.iter().zip(ok) {
        println!("  ADD-S @ 0.1 d, {name:<24} {:.1} %", 100.0 * k as f64 / count.max(1) as f64);
    }
}
