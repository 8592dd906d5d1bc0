use geom::{Camera, threshold};
use planner::pipeline::Planner;
use planner::template::Template;
use synth::soles::{GenSoles, canonical_soles, render_scene, render_template};

#[test]
fn explore() {
    let cfg = GenSoles { n: 100, seed: 77, camera: Camera::default() };
    let soles = canonical_soles();
    let templates: Vec<Template> = synth::classes::classes()
        .iter()
        .enumerate()
        .map(|(c, k)| {
            let rgb = render_template(&cfg, &soles, c);
            Template::from_grey(k.name, &threshold::rgb_to_grey(&rgb), 640, 480).unwrap()
        })
        .collect();
    let planner = Planner::new(templates, Camera::default());
    let mut ious = Vec::new();
    let (mut tp, mut nt, mut np) = (0, 0, 0);
    let mut class_ok = 0;
    let mut evals = 0;
    let mut tm = 0.0;
    let mut n = 0;
    for i in 0..60 {
        let s = render_scene(&cfg, &soles, i);
        if !s.geometry.clamps.is_empty() {
            continue;
        }
        let t0 = std::time::Instant::now();
        let plan = planner.plan_mask(s.full.clone()).unwrap();
        let _ = t0;
        tm += plan.timings.match_;
        n += 1;
        evals += plan.matched.evaluations;
        let iou = plan.nominal.iou(&s.nominal);
        ious.push(iou);
        if plan.class == synth::classes::classes()[s.geometry.class_index].name {
            class_ok += 1;
        }
        let truth: Vec<geom::Mask> =
            s.geometry.burrs.iter().map(|b| geom::raster::fill_polygon(&b.region_px, 640, 480)).collect();
        let pred: Vec<geom::Mask> = plan
            .burrs
            .iter()
            .map(|b| {
                let mut m = geom::Mask::new(640, 480);
                for &(x, y) in &b.found.pixels {
                    m.set(x, y, true);
                }
                m
            })
            .collect();
        for (k, t) in truth.iter().enumerate() {
            if s.geometry.burrs[k].height_mm < 2.0 {
                continue;
            }
            nt += 1;
            if pred.iter().any(|p| p.iou(t) >= 0.3) {
                tp += 1;
            }
        }
        for p in &pred {
            np += 1;
            let _ = p;
        }
        if iou < 0.99 || plan.burrs.len() != s.geometry.burrs.len() {
            eprintln!("BAD mirrored {} side {:?}", plan.matched.mirrored, s.geometry.side);
        }
        eprintln!(
            "scene {i}: class ok {} iou {iou:.4} poa {:.4} burrs truth {} found {} heights {:?} evals {}",
            plan.class == synth::classes::classes()[s.geometry.class_index].name,
            plan.matched.score.poa(),
            s.geometry.burrs.len(),
            plan.burrs.len(),
            plan.burrs.iter().map(|b| (b.found.height_px * 10.0).round() / 10.0).collect::<Vec<_>>(),
            plan.matched.evaluations
        );
    }
    ious.sort_by(|a, b| a.total_cmp(b));
    eprintln!(
        "n {n} class {class_ok} iou median {:.4} min {:.4} mean evals {} mean ms {:.2} recall>=2mm {tp}/{nt} predicted {np}",
        ious[ious.len() / 2],
        ious[0],
        evals / n,
        tm / n as f64
    );
}

#[test]
fn micro() {
    let cfg = GenSoles { n: 100, seed: 77, camera: Camera::default() };
    let soles = canonical_soles();
    let s = render_scene(&cfg, &soles, 0);
    let o = planner::poa::Overlap::new(&s.full);
    let poly = geom::polygon::resample_closed(&s.geometry.nominal_px, 330).unwrap();
    let mut buf = planner::poa::Scratch::default();
    let t0 = std::time::Instant::now();
    let mut acc = 0;
    for _ in 0..2000 {
        acc += o.score(&poly, &mut buf).inter;
    }
    eprintln!("score: {:.2} us ({acc})", t0.elapsed().as_secs_f64() * 1e6 / 2000.0);
    let t0 = std::time::Instant::now();
    for _ in 0..20 {
        let _ = planner::poa::Overlap::new(&s.full);
    }
    eprintln!("overlap new: {:.2} us", t0.elapsed().as_secs_f64() * 1e6 / 20.0);
    let t0 = std::time::Instant::now();
    for _ in 0..20 {
        let _ = geom::contour::outer_contour(&s.full);
    }
    eprintln!("outer contour: {:.2} us", t0.elapsed().as_secs_f64() * 1e6 / 20.0);
}

#[test]
fn micro_match() {
    let cfg = GenSoles { n: 100, seed: 77, camera: Camera::default() };
    let soles = canonical_soles();
    let templates: Vec<Template> = synth::classes::classes()
        .iter()
        .enumerate()
        .map(|(c, k)| {
            let rgb = render_template(&cfg, &soles, c);
            Template::from_grey(k.name, &threshold::rgb_to_grey(&rgb), 640, 480).unwrap()
        })
        .collect();
    let s = render_scene(&cfg, &soles, 0);
    let m = planner::matching::MatchConfig::default();
    let lib = planner::matching::Library::new(templates);
    let t0 = std::time::Instant::now();
    for _ in 0..50 {
        let _ = planner::matching::match_templates(&s.full, &lib, &m).unwrap();
    }
    eprintln!("match: {:.2} ms", t0.elapsed().as_secs_f64() * 1e3 / 50.0);
}
