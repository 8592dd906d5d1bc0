//! Probe: the pose step from several starts (`planner::pose::MultiStart`). The first pass
//! reads the whole frame and the later passes follow its best cell; this follows each of
//! the first pass's best cells SEP_PX apart (up to K) through the later passes, the
//! silhouette refinement and the tilt reader, and says how often any of them passes
//! ADD-S @ 0.1 d, and the one each choice rule picks. DEPTHS=0.75,1.33 also refines each
//! start's pose moved along its centre's ray to those multiples of its depth (measured,
//! not kept); EXTRA_PASSES=2 gives the starts after the first one later pass instead of
//! the config's two (measured, not kept). DUMP=1 prints a line a start:
//! `H im_id vis start ok score misfit measured agree_mask verdict` (`agree_mask`: the
//! starts whose final pose is within 0.1 d of this one's, ADD-S between them; `verdict`:
//! the logit of the verifier VERIFY=DIR on it, 0 without one). With VERIFY, the choice by
//! the fit score plus a few weights of the verifier's logit is printed too.
//!   cargo run --release -p train --example pose_hyp -- POSE_DIR TILT_DIR BOP_DIR [SPLIT [N [K [SEP_PX]]]]
mod probe;

use burn::tensor::Device;
use models::pose::Starts;
use nalgebra::Vector3;

fn main() {
    let device = Device::flex();
    // VERIFY=DIR: a verifier (`recipes/verify-cpu.toml`) whose logit on each start's pose
    // joins the fit score in the choice, at the weights printed.
    let probe::ProbeArgs { chain, data, split, n, more } = probe::ProbeArgs::parse(&device);
    let probe::ProbeChain { pose: (pcfg, pnet), tilt: (tcfg, tnet), verifier } = chain;
    let (dir, split) = (data.as_path(), split.as_str());
    let kmax: usize = more.first().and_then(|s| s.parse().ok()).unwrap_or(4);
    let sep: f64 = more.get(1).and_then(|s| s.parse().ok()).unwrap_or(30.0);
    let dump = std::env::var("DUMP").is_ok();
    // EXTRA_PASSES: the passes of the starts after the first (default the config's).
    let extra_passes: Option<usize> = std::env::var("EXTRA_PASSES").ok().and_then(|v| v.parse().ok());
    let depths: Vec<f64> =
        std::env::var("DEPTHS").map_or(Vec::new(), |v| v.split(',').filter_map(|x| x.parse().ok()).collect());
    // VERIFY_ON=refined: the verdict on each start's refined pose, before the reader (as
    // the commands judge them).
    let on_refined = std::env::var("VERIFY_ON").is_ok_and(|v| v == "refined");
    let weights = [0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 1e6];
    let mut by_verify = vec![0usize; weights.len()];
    // The first start kept alone where its score (with the verifier's term) is at least
    // one of these, as `MultiStart::accept`: (weight, accept) -> passes, frames with more starts.
    let accepts = [1.0, 2.0, 3.0, 4.0, f64::INFINITY];
    let mut by_accept = vec![(0usize, 0usize); weights.len() * accepts.len()];
    let obj = train::pose::Object::read(dir).expect("object");
    let verts = obj.scoring_vertices();
    let thr = 0.1 * obj.diameter;
    let items = formats::bop::read_split(dir, split).expect("split");
    let m = Vector3::from(pcfg.object.centre_mm.map(f64::from));
    let (mut count, mut any) = (0usize, 0usize);
    let mut alone = vec![0usize; kmax * (1 + depths.len())];
    // Choice rules: the fit score alone, and the starts' final poses voting (the most
    // others within 0.1 d; ties to the better fit score).
    let (mut by_fit, mut by_vote) = (0usize, 0usize);
    for (im, rgb, size, r, t) in probe::targets(&items, n) {
        count += 1;
        let vis = im.visib_fract.first().copied().flatten().unwrap_or(0.0);
        let k = im.k;
        let first = pnet.first_pass(&pcfg, (&rgb, size, k), Starts { n: kmax, sep_px: sep }, &device);
        let good = |p: &models::pose::Pose| {
            let (rr, tt) = p.rt();
            geom::frames::add_errors(&verts, (&r, &t), (&rr, &tt)).1 < thr
        };
        let mut fins = Vec::new();
        let mut refined = Vec::new();
        let mut fits = Vec::new();
        for (si, c) in first.starts.iter().enumerate() {
            let passes = if si == 0 { pcfg.passes } else { extra_passes.unwrap_or(pcfg.passes) };
            let p = pnet.follow(&pcfg, (&rgb, size, k), passes, *c, &device);
            // With DEPTHS, the same pose also moved along its centre's ray to these
            // multiples of its depth.
            let (rp, tp) = p.rt();
            let centre = rp * m + tp;
            for f in std::iter::once(1.0).chain(depths.iter().copied()) {
                let p = models::pose::Pose::from_rt(p.score, &rp, &(centre * f - rp * m));
                let (a, f) =
                    models::pose::refine_on_silhouette_fit(p, (&rgb, size, k), geom::tool::silhouette::Tilt::Either);
                fins.push(tnet.correct(&tcfg, a, (&rgb, size, k), models::tilt::TiltRule::default()));
                refined.push(a);
                fits.push((planner::pose::fit_score(a.score, f.as_ref()), a.score, f));
            }
        }
        let ok: Vec<bool> = fins.iter().map(good).collect();
        ok.iter().zip(alone.iter_mut()).for_each(|(&o, a)| *a += usize::from(o));
        any += usize::from(ok.iter().any(|&o| o));
        let mask = |i: usize| {
            let (ri, ti) = fins[i].rt();
            fins.iter().enumerate().fold(0u64, |acc, (j, q)| {
                let (rq, tq) = q.rt();
                acc | (u64::from(geom::frames::add_errors(&verts, (&ri, &ti), (&rq, &tq)).1 < thr) << j)
            })
        };
        let masks: Vec<u64> = (0..fins.len()).map(mask).collect();
        let best = |key: &dyn Fn(usize) -> (f64, f64)| {
            (0..fins.len())
                .fold(0, |b, i| if key(i).partial_cmp(&key(b)) == Some(std::cmp::Ordering::Greater) { i } else { b })
        };
        by_fit += usize::from(ok[best(&|i| (fits[i].0, 0.0))]);
        let verdicts: Vec<f64> = match &verifier {
            Some(v) => {
                let frame = geom::tool::silhouette::Frame { rgb: &rgb, width: size.0, height: size.1 };
                let judged = if on_refined { &refined } else { &fins };
                judged.iter().map(|p| planner::pose::verdict(v, &frame, k, p)).collect()
            }
            None => vec![0.0; fins.len()],
        };
        for (w, n) in weights.iter().zip(by_verify.iter_mut()) {
            // Unrefined starts (fit score minus infinity) stay last.
            let key = |i: usize| (fits[i].0.max(-1e3) + w * verdicts[i], fits[i].0);
            *n += usize::from(ok[best(&key)]);
        }
        for (wi, w) in weights.iter().enumerate() {
            let key = |i: usize| (fits[i].0.max(-1e3) + w * verdicts[i], fits[i].0);
            for (ai, a) in accepts.iter().enumerate() {
                let alone = key(0).0 >= *a;
                let pick = if alone { 0 } else { best(&key) };
                let e = &mut by_accept[wi * accepts.len() + ai];
                e.0 += usize::from(ok[pick]);
                e.1 += usize::from(!alone);
            }
        }
        by_vote += usize::from(ok[best(&|i| (f64::from(masks[i].count_ones()), fits[i].0))]);
        if dump {
            for (i, (o, (_, score, f))) in ok.iter().zip(&fits).enumerate() {
                println!(
                    "H {} {vis:.3} {i} {} {score:.4} {:.3} {} {} {:.3}",
                    im.im_id,
                    u8::from(*o),
                    f.map_or(99.0, |f| f.misfit.min(99.0)),
                    f.map_or(0, |f| f.measured),
                    masks[i],
                    verdicts[i]
                );
            }
        }
    }
    let pc = |k: usize| 100.0 * k as f64 / count.max(1) as f64;
    println!("{count} frames of {split} at least 10 % visible, up to {kmax} starts {sep} px apart");
    for (i, k) in alone.iter().enumerate() {
        println!("  start {i} alone: {:.1} %", pc(*k));
    }
    println!("  any start: {:.1} %", pc(any));
    println!("  picked by planner::pose::fit_score: {:.1} %", pc(by_fit));
    println!("  picked by the final poses' votes: {:.1} %", pc(by_vote));
    if verifier.is_some() {
        for (w, n) in weights.iter().zip(&by_verify) {
            println!("  picked by fit_score + {w} x the verifier's logit: {:.1} %", pc(*n));
        }
        for (wi, w) in weights.iter().enumerate() {
            for (ai, a) in accepts.iter().enumerate() {
                let (k, more) = by_accept[wi * accepts.len() + ai];
                println!(
                    "  weight {w}, the first alone at {a} or more: {:.1} % ({:.1} % of frames with more starts)",
                    pc(k),
                    pc(more)
                );
            }
        }
    }
}
