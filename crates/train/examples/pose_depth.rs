//! Probe: the depth step of the pose chain. Per target frame, the pose the commands
//! reach before the reader moves its depth (network, starts, silhouette, the reader's
//! tilt), the reader's depth readings on it, and the ADD-S error with that pose moved
//! along its axis point's ray by exp(s), s in -0.2..0.2 step 0.005, as one CSV line
//! (also the errors of the network's pose, the refined one, the network's pose corrected
//! by the reader without the refinement, the refinement's fit, and the verifier's logits
//! on the refined pose and the chain's). On stderr: ADD-S @
//! 0.1 d of the chain, of the same without its depth step and with the true depth, and
//! the median depth errors (log) before the step and of the reader's reading.
//!   [VERIFY=checkpoints/verify] cargo run --release -p train --example pose_depth -- POSE_DIR TILT_DIR BOP_DIR [SPLIT [N]] > F.csv
mod probe;

use burn::tensor::Device;
use nalgebra::{Matrix3, Vector3};

fn main() {
    let device = Device::flex();
    let probe::ProbeArgs { chain, data, split, n, .. } = probe::ProbeArgs::parse(&device);
    let probe::ProbeChain { pose: (pcfg, pnet), tilt: (tcfg, tnet), verifier } = chain;
    let starts = planner::pose::MultiStart::default();
    let obj = train::pose::Object::read(&data).expect("object");
    let verts = obj.scoring_vertices();
    let thr = 0.1 * obj.diameter;
    let items = formats::bop::read_split(&data, &split).expect("split");
    let steps: Vec<f64> = (-40..=40).map(|i| f64::from(i) * 0.005).collect();
    println!(
        "file,vis,diam,tilt_true,tilt_own,d_true,read_a,read_q,read_q2,logit,verify,z,shipped,e_net,e_a,e_netc,score,measured,misfit,ratio,stretch,v_a,v_p,{}",
        steps.iter().map(|s| format!("e{s:.3}")).collect::<Vec<_>>().join(",")
    );
    let (mut ok, mut count) = ([0usize; 3], 0usize);
    let (mut before, mut read) = (Vec::new(), Vec::new());
    for im in items.iter().take(n) {
        let vis = im.visib_fract.first().copied().flatten().unwrap_or(0.0);
        if vis < 0.1 {
            continue;
        }
        let (rgb, size, r, t) = train::pose::read_frame(im).expect("frame");
        let (r, t) = (Matrix3::from_fn(|i, j| r[i][j]), Vector3::from(t));
        let frame = geom::tool::silhouette::Frame { rgb: &rgb, width: size.0, height: size.1 };
        let (net, a) =
            planner::pose::judge_starts(&pnet, &pcfg, (&rgb, size, im.k), starts, verifier.as_ref(), &device);
        let (ra, ta) = a.rt();
        let read_a = tnet.read(&tcfg, (&frame, im.k), (&ra, &ta));
        // The chain without its depth step.
        let rule = models::tilt::TiltRule { depth_min: f64::INFINITY, depth_reads: 0, ..Default::default() };
        let q = tnet.correct(&tcfg, a, (&rgb, size, im.k), rule);
        let shipped = tnet.correct(&tcfg, a, (&rgb, size, im.k), models::tilt::TiltRule::default());
        let (rq, tq) = q.rt();
        let rd = tnet.read(&tcfg, (&frame, im.k), (&rq, &tq));
        let read_q = rd.as_ref().and_then(|x| x.depth);
        // The pose moved along its axis point's ray by exp(d).
        let zq = models::tilt::axis_point(&tcfg, &rq, &tq).z;
        let moved = |d: f64| models::tilt::at_depth(&tcfg, &rq, &tq, zq * d.exp());
        let read_q2 = read_q.and_then(|d| tnet.read(&tcfg, (&frame, im.k), (&rq, &moved(d))).and_then(|x| x.depth));
        let err = |rr: &Matrix3<f64>, tt: &Vector3<f64>| geom::frames::add_errors(&verts, (&r, &t), (rr, tt)).1;
        let (rs, ts) = shipped.rt();
        let e_shipped = err(&rs, &ts);
        let d_true = (models::tilt::axis_point(&tcfg, &r, &t).z / zq).ln();
        let es: Vec<String> = steps.iter().map(|s| format!("{:.2}", err(&rq, &moved(*s)))).collect();
        count += 1;
        ok[0] += usize::from(e_shipped < thr);
        ok[1] += usize::from(err(&rq, &tq) < thr);
        ok[2] += usize::from(err(&rq, &moved(d_true)) < thr);
        if d_true.abs() < 0.15
            && let Some(d) = read_q
        {
            before.push(d_true.abs());
            read.push((d - d_true).abs());
        }
        let (rn, tn) = net.rt();
        let nc = tnet.correct(&tcfg, net, (&rgb, size, im.k), models::tilt::TiltRule::default());
        let (rnc, tnc) = nc.rt();
        let (_, fit) =
            models::pose::refine_on_silhouette_fit(net, (&rgb, size, im.k), geom::tool::silhouette::Tilt::Either);
        let fit = fit.map_or("nan,nan,nan,nan".to_string(), |f| {
            format!("{},{:.3},{:.4},{:.4}", f.measured, f.misfit, f.ratio, f.stretch)
        });
        let f = |x: Option<f64>| x.map_or("nan".to_string(), |v| format!("{v:.4}"));
        let judged = |p: &models::pose::Pose| f(verifier.as_ref().map(|v| planner::pose::verdict(v, &frame, im.k, p)));
        let extra = format!(
            "{:.2},{:.2},{:.2},{:.3},{fit},{},{}",
            err(&rn, &tn),
            err(&ra, &ta),
            err(&rnc, &tnc),
            net.score,
            judged(&a),
            judged(&shipped)
        );
        println!(
            "{}/{},{vis:.3},{:.2},{:.2},{:.2},{d_true:.4},{},{},{},{},{},{zq:.1},{:.2},{extra},{}",
            im.scene_id,
            im.im_id,
            obj.diameter,
            models::tilt::tilt_of(&tcfg, &r, &t).to_degrees(),
            models::tilt::tilt_of(&tcfg, &rq, &tq).to_degrees(),
            f(read_a.as_ref().and_then(|x| x.depth)),
            f(read_q),
            f(read_q2),
            f(rd.as_ref().map(|x| x.logit)),
            judged(&q),
            e_shipped,
            es.join(",")
        );
    }
    let pc = |k: usize| 100.0 * k as f64 / count.max(1) as f64;
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    eprintln!(
        "{count} frames: the chain {:.1} %, without its depth step {:.1} %, with the true depth {:.1} %; depth off before the step {:.4} (median log), the reading off {:.4}",
        pc(ok[0]),
        pc(ok[1]),
        pc(ok[2]),
        median(&mut before),
        median(&mut read)
    );
}
