//! `plan`: one top-view photo of a sole in, the ordered 6D tool poses that deburr it out
//! (the paper's vision module, with the learned segmenter when a checkpoint is there).
//! `main` parses the command line and prints the error chain on failure.

mod cli;
mod overlay;
mod serve;

use anyhow::{Context, bail};
use clap::Parser;
use cli::{Cli, Command, Format, Setup};
use nalgebra::{Matrix3, Matrix4};
use planner::config::{ReconstructKind, SegmenterKind};
use planner::pipeline::Planner;
use planner::template;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

fn main() -> ExitCode {
    tune_malloc();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// glibc's allocator as `plan` wants it: transparent huge pages for its heap, which grows
/// in 64 MiB steps, takes buffers up to 32 MiB from the heap, and never hands freed
/// memory back. The networks' activations are tens of MB that each photo touches afresh;
/// in 4 KiB pages a process's first pix2pix pass takes 8368 page faults, 25-30 ms of it
/// (measured with `perf stat -e page-faults` on two passes on one thread: 9272 faults and
/// the first pass 78-90 ms, so tuned 240-670 faults and 42-64 ms; the second pass 45-53
/// against 29-34 ms). Set before the allocator starts, by environment, so `plan`
/// runs itself again once with `GLIBC_TUNABLES` set; where it is already set (by the user,
/// or by this), nothing changes, and where the exec fails `plan` goes on untuned.
fn tune_malloc() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::os::unix::process::CommandExt;
        const TUNABLES: &str = "glibc.malloc.hugetlb=1:glibc.malloc.mmap_threshold=33554432:\
                                glibc.malloc.trim_threshold=4294967296:glibc.malloc.top_pad=67108864";
        if std::env::var_os("GLIBC_TUNABLES").is_some() {
            return;
        }
        let Ok(exe) = std::env::current_exe() else { return };
        let mut args = std::env::args_os();
        let mut cmd = std::process::Command::new(exe);
        if let Some(arg0) = args.next() {
            cmd.arg0(arg0);
        }
        // Only returns on failure.
        let _ = cmd.args(args).env("GLIBC_TUNABLES", TUNABLES).exec();
    }
}

/// A rigid transform from `{"T": [[4x4]]}` (mm), checked.
fn read_matrix4(path: &Path) -> anyhow::Result<Matrix4<f64>> {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        #[serde(rename = "T")]
        t: [[f64; 4]; 4],
    }
    let f: File = formats::io::read_json(path)?;
    rigid(Matrix4::from_fn(|i, j| f.t[i][j])).with_context(|| format!("{}: \"T\"", path.display()))
}

/// `m`, checked to be a rigid transform within a cell's reach (a translation of at most
/// [`geom::camera::MAX_DISTANCE_MM`]: past it the plan's numbers overflow).
fn rigid(m: Matrix4<f64>) -> anyhow::Result<Matrix4<f64>> {
    if m.iter().any(|v| !v.is_finite()) {
        bail!("not a rigid transform: it holds a non-finite number");
    }
    let t = m.fixed_view::<3, 1>(0, 3).norm();
    if t > geom::camera::MAX_DISTANCE_MM {
        bail!("its translation is {t:e} mm, past {} mm", geom::camera::MAX_DISTANCE_MM);
    }
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    if (r.transpose() * r - Matrix3::identity()).abs().max() > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
        bail!("not a rigid transform: its rotation is not orthonormal with determinant 1");
    }
    if (m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]) != (0.0, 0.0, 0.0, 1.0) {
        bail!("not a rigid transform: the last row must be [0, 0, 0, 1]");
    }
    Ok(m)
}

/// Rewrites every waypoint as the flange's pose: T_base_flange = T_base_tcp T_flange_tcp^-1.
fn to_flange_poses(file: &mut formats::plan::PlanFile, tool: Option<&Path>) -> anyhow::Result<()> {
    #[derive(serde::Deserialize)]
    struct Tool {
        #[serde(rename = "T_flange_tcp")]
        t: [[f64; 4]; 4],
    }
    let t: Tool = match tool {
        Some(p) => formats::io::read_json(p)?,
        None => serde_json::from_str(planner::bundled::TOOL_JSON)?,
    };
    let flange_tcp = rigid(Matrix4::from_fn(|i, j| t.t[i][j])).context("T_flange_tcp")?;
    let tcp_flange = flange_tcp.try_inverse().context("T_flange_tcp is not invertible")?;
    for w in file.burrs.iter_mut().flat_map(|b| b.waypoints.iter_mut()) {
        let [qw, qx, qy, qz] = w.q_wxyz;
        let rot = geom::frames::rotation_of([qw, qx, qy, qz]);
        let mut base_tcp = Matrix4::identity();
        base_tcp.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
        base_tcp[(0, 3)] = w.p_mm[0];
        base_tcp[(1, 3)] = w.p_mm[1];
        base_tcp[(2, 3)] = w.p_mm[2];
        let base_flange = base_tcp * tcp_flange;
        let r = base_flange.fixed_view::<3, 3>(0, 0).into_owned();
        let round = |v: f64, d: i32| (v * 10f64.powi(d)).round() / 10f64.powi(d);
        w.p_mm = [round(base_flange[(0, 3)], 4), round(base_flange[(1, 3)], 4), round(base_flange[(2, 3)], 4)];
        w.q_wxyz = geom::frames::quaternion_wxyz(&r).map(|q| round(q, 7));
    }
    Ok(())
}

/// R' from `{"R": [[...], [...], [...]]}`, checked to be a rotation.
fn read_orientation(path: &Path) -> anyhow::Result<Matrix3<f64>> {
    #[derive(serde::Deserialize)]
    struct File {
        #[serde(rename = "R")]
        r: [[f64; 3]; 3],
    }
    let f: File = formats::io::read_json(path)?;
    let m = Matrix3::from_fn(|i, j| f.r[i][j]);
    if (m.transpose() * m - Matrix3::identity()).abs().max() > 1e-6 || (m.determinant() - 1.0).abs() > 1e-6 {
        bail!("{}: \"R\" is not a rotation matrix (orthonormal, determinant 1)", path.display());
    }
    Ok(m)
}

/// What one photo's plan came to: a row of a batch's `summary.csv`.
struct Outcome {
    class: String,
    mirrored: bool,
    score: f64,
    template_iou: f64,
    burrs: usize,
    waypoints: usize,
    segment_ms: f64,
    match_ms: f64,
    total_ms: f64,
}

fn run(mut cli: Cli) -> anyhow::Result<()> {
    let t_load = Instant::now();
    if let Some(Command::Serve(s)) = cli.command.take() {
        return serve::run(s);
    }
    if cli.demo {
        let name = "datasets/samples/sole/scene.png";
        let camera = camera(&cli.setup)?;
        let (planner, img) =
            rayon::join(|| setup(&cli.setup, camera.clone()), || decode(name, planner::bundled::DEMO_SCENE, &camera));
        let (planner, img) = (planner?, img?);
        let load = t_load.elapsed().as_secs_f64() * 1e3;
        let (out, overlay) = (PathBuf::from("plan.json"), PathBuf::from("overlay.png"));
        plan_one(&cli, &planner, name, img, Some(&out), Some(&overlay), load)?;
        return Ok(());
    }
    if cli.images.is_some() || cli.image.len() > 1 {
        return batch(&cli, t_load);
    }
    let p = cli.image.first().context("--image is required")?;
    let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
    let name = p.display().to_string();
    // The photo is decoded while the models load.
    let camera = camera(&cli.setup)?;
    let (planner, img) = rayon::join(|| setup(&cli.setup, camera.clone()), || decode(&name, &bytes, &camera));
    let (planner, img) = (planner?, img?);
    let load = t_load.elapsed().as_secs_f64() * 1e3;
    plan_one(&cli, &planner, &name, img, cli.out.as_deref(), cli.overlay.as_deref(), load)?;
    Ok(())
}

/// The photos of a batch: every `--image`, then the PNG and JPEG files of `--images`
/// in name order.
fn batch_photos(cli: &Cli) -> anyhow::Result<Vec<PathBuf>> {
    let mut photos = cli.image.clone();
    if let Some(dir) = &cli.images {
        let entries = std::fs::read_dir(dir).with_context(|| format!("reading the folder {}", dir.display()))?;
        let mut found = Vec::new();
        for e in entries {
            let path = e.with_context(|| format!("reading the folder {}", dir.display()))?.path();
            let ext = path.extension().map(|x| x.to_string_lossy().to_ascii_lowercase());
            // Not only the readable files: a dangling link or an unreadable photo gets its
            // row in the summary, where it says why it was not planned.
            if !path.is_dir() && matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
                found.push(path);
            }
        }
        if found.is_empty() {
            bail!("{}: no PNG or JPEG photos in it", dir.display());
        }
        found.sort();
        photos.extend(found);
    }
    Ok(photos)
}

/// Plans a batch across cores: one plan a photo in the `--out` folder and
/// `summary.csv` beside them. A photo that fails leaves no plan (a stale one of an
/// earlier run is removed) and its row gives the error.
fn batch(cli: &Cli, t_load: Instant) -> anyhow::Result<()> {
    use rayon::prelude::*;
    let photos = batch_photos(cli)?;
    let out_dir = cli.out.clone().context("a batch needs --out DIR: the folder for the plans and summary.csv")?;
    // Each photo with the name its outputs take.
    let named: Vec<(&PathBuf, String)> = photos
        .iter()
        .map(|p| (p, p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()))
        .collect();
    let mut seen = std::collections::HashMap::new();
    for (p, stem) in &named {
        if let Some(other) = seen.insert(stem, p) {
            bail!("{} and {} would both write {stem}.{}", other.display(), p.display(), cli.setup.format.extension());
        }
    }
    for d in std::iter::once(&out_dir).chain(cli.overlay.as_ref()) {
        std::fs::create_dir_all(d).with_context(|| format!("creating the folder {}", d.display()))?;
    }
    let planner = setup(&cli.setup, camera(&cli.setup)?)?;
    let load = t_load.elapsed().as_secs_f64() * 1e3;
    let t0 = Instant::now();
    let outcomes: Vec<(String, anyhow::Result<Outcome>)> = named
        .par_iter()
        .map(|(p, stem)| {
            let name = p.display().to_string();
            let out = out_dir.join(format!("{stem}.{}", cli.setup.format.extension()));
            let overlay = cli.overlay.as_ref().map(|d| d.join(format!("{stem}.png")));
            let r = std::fs::read(p)
                .with_context(|| format!("reading {name}"))
                .and_then(|bytes| decode(&name, &bytes, &planner.camera))
                .and_then(|img| plan_one(cli, &planner, &name, img, Some(&out), overlay.as_deref(), load));
            if let Err(e) = &r {
                eprintln!("error: {e:#}");
                for stale in std::iter::once(&out).chain(overlay.as_ref()) {
                    let _ = std::fs::remove_file(stale);
                }
            }
            (name, r)
        })
        .collect();
    let secs = t0.elapsed().as_secs_f64();
    let mut csv = String::from(
        "image,status,class,mirrored,score,template_iou,burrs,waypoints,segment_ms,match_ms,total_ms,error\n",
    );
    for (name, r) in &outcomes {
        let line = match r {
            Ok(o) => format!(
                "{},ok,{},{},{:.4},{:.4},{},{},{:.3},{:.3},{:.3},\n",
                csv_field(name),
                csv_field(&o.class),
                o.mirrored,
                o.score,
                o.template_iou,
                o.burrs,
                o.waypoints,
                o.segment_ms,
                o.match_ms,
                o.total_ms
            ),
            Err(e) => format!("{},error,,,,,,,,,,{}\n", csv_field(name), csv_field(&format!("{e:#}"))),
        };
        csv += &line;
    }
    let summary = out_dir.join("summary.csv");
    formats::io::write_atomic(&summary, csv.as_bytes())?;
    let failed = outcomes.iter().filter(|(_, r)| r.is_err()).count();
    let n = outcomes.len();
    if !cli.quiet {
        eprintln!(
            "planned {} of {n} photos in {secs:.2} s ({:.1} ms a photo, {} threads); wrote {}",
            n - failed,
            secs * 1e3 / n as f64,
            rayon::current_num_threads(),
            summary.display()
        );
    }
    if failed > 0 {
        bail!("{failed} of {n} photos failed (their rows in {} say why)", summary.display());
    }
    Ok(())
}

/// A CSV field, quoted when it holds a comma, a quote or a line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_owned() }
}

/// The `what` model of checkpoint folder `dir`, shared, when `wanted`.
fn load_if<T>(
    wanted: bool,
    what: &str,
    dir: &Path,
    load: impl FnOnce(&Path) -> Result<T, planner::PlanError>,
) -> anyhow::Result<Option<std::sync::Arc<T>>> {
    if !wanted {
        return Ok(None);
    }
    let m = load(dir).with_context(|| format!("loading the {what} model from {}", dir.display()))?;
    Ok(Some(std::sync::Arc::new(m)))
}

/// The camera: `--camera` (with `--flange-pose`), else the bundled one.
fn camera(cli: &Setup) -> anyhow::Result<geom::Camera> {
    let flange_pose = cli.flange_pose.as_deref().map(read_matrix4).transpose()?;
    Ok(match &cli.camera {
        Some(p) => formats::camera::read_camera(p, flange_pose.as_ref())?,
        None => geom::Camera::default(),
    })
}

/// The planner the command line asks for: templates, camera, models, order, R'. The
/// templates and the two networks are read at once, on both cores (each is a few
/// milliseconds of decoding or of reading weights).
fn setup(cli: &Setup, camera: geom::Camera) -> anyhow::Result<Planner> {
    let cfg = cli.planner.config()?;
    if cfg.segmenter == SegmenterKind::Truth {
        bail!("--segmenter truth plans from a dataset's true masks: it is for `toolchain eval`");
    }
    // The learned stages are the defaults; a model they need and cannot find is an
    // error naming the path, never a classic stage in its place.
    let checkpoints = planner::checkpoints::Checkpoints::resolve(cli.checkpoints.as_deref())?;
    let fixed_orientation = cli.orientation.as_deref() == Some(Path::new("fixed"));
    let orientation = match &cli.orientation {
        Some(_) if fixed_orientation => None,
        Some(p) => Some(p.clone()),
        None => Some(checkpoints.model("orientation.json")?),
    };
    let want_seg = cfg.segmenter == SegmenterKind::Model;
    let want_p2p = cfg.reconstruct == ReconstructKind::Pix2pix;
    let seg_dir = if want_seg { checkpoints.model("seg")? } else { PathBuf::new() };
    let p2p_dir = if want_p2p { checkpoints.model("pix2pix")? } else { PathBuf::new() };
    let load_templates = || match &cli.templates {
        Some(dir) => template::load_dir(dir).with_context(|| format!("loading templates from {}", dir.display())),
        None => planner::bundled::templates().context("loading the bundled templates"),
    };
    let load_seg = || load_if(want_seg, "segmentation", &seg_dir, planner::model::SegModel::load);
    let load_p2p = || load_if(want_p2p, "pix2pix", &p2p_dir, planner::reconstruct::Pix2pixModel::load);
    let (templates, (seg, p2p)) = rayon::join(load_templates, || rayon::join(load_seg, load_p2p));
    let (templates, seg, p2p) = (templates?, seg?, p2p?);

    let mut planner = Planner::new(templates, camera);
    cfg.apply(&mut planner);
    if let Some(m) = seg {
        planner.segmentation = planner::pipeline::Segmentation::Learned(m);
    }
    if let Some(m) = p2p {
        planner.reconstruct = planner::pipeline::Reconstruct::Pix2pix(m);
    }
    // R' (eq. 7): --orientation, else the learned <checkpoints>/orientation.json; the
    // fixed default only where `--orientation fixed` asks for it.
    if let Some(p) = &orientation {
        planner.tool_rotation =
            read_orientation(p).context("the tool's orientation R' (--orientation FILE, or fixed for the default)")?;
    }
    Ok(planner)
}

/// The photo in `bytes` (PNG or JPEG, called `name` in messages) as 8-bit RGB. Its size
/// is read from the header and checked against the camera's before anything is decoded:
/// a small file can claim a huge image.
fn decode(name: &str, bytes: &[u8], camera: &geom::Camera) -> anyhow::Result<image::RgbImage> {
    let unreadable = || format!("{name}: not a readable PNG or JPEG");
    let reader = || image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format();
    let (w, h) = reader().context("reading a photo from memory")?.into_dimensions().with_context(unreadable)?;
    if (camera.width, camera.height) != (w, h) {
        bail!("{name} is {w}x{h} but the camera is {}x{}", camera.width, camera.height);
    }
    Ok(reader().context("reading a photo from memory")?.decode().with_context(unreadable)?.to_rgb8())
}

/// The plan of one photo (`img`, called `name` in messages; `decode` checked its size) as
/// `plan` writes it: flange poses where `--flange` asks, every number finite, the text in
/// `format`; `load` is the models' loading time to record, ms.
fn plan_file(
    setup: &Setup,
    planner: &Planner,
    name: &str,
    img: &image::RgbImage,
    format: Format,
    load: f64,
) -> anyhow::Result<(planner::pipeline::Plan, formats::plan::PlanFile, String)> {
    let (w, h) = img.dimensions();
    let plan = planner.plan_rgb(img.as_raw(), w, h).with_context(|| format!("planning {name}"))?;
    let mut file = plan.to_file(name, &planner.library);
    if setup.flange {
        to_flange_poses(&mut file, setup.tool.as_deref())?;
    }
    file.timings_ms.load = (load * 1000.0).round() / 1000.0;
    if let Some(place) = file.first_non_finite() {
        bail!("planning {name}: {place} is not a finite number (check the camera, flange pose and tool files)");
    }
    let text = match format {
        Format::Json => serde_json::to_string_pretty(&file)? + "\n",
        Format::Csv => file.to_csv(),
        Format::RosYaml => file.to_ros_yaml(),
    };
    Ok((plan, file, text))
}

/// Plans one photo (`img`, called `name` in messages) and writes its plan to `out`
/// (standard output without) and the overlay to `overlay`.
fn plan_one(
    cli: &Cli,
    planner: &Planner,
    name: &str,
    img: image::RgbImage,
    out: Option<&Path>,
    overlay: Option<&Path>,
    load: f64,
) -> anyhow::Result<Outcome> {
    let (w, h) = img.dimensions();
    let (plan, file, text) = plan_file(&cli.setup, planner, name, &img, cli.setup.format, load)?;
    match out {
        Some(p) => formats::io::write_atomic(p, text.as_bytes())?,
        // A reader that stops early (`| head`) is not an error; a full disk is.
        None => formats::io::write_stdout(text.as_bytes()).context("writing the plan to standard output")?,
    }
    if let Some(p) = overlay {
        // The plan's pixels are the undistorted photo's (a camera with distortion).
        let photo = planner.undistort(img.as_raw(), 3, (w, h))?;
        let pic = overlay::draw(&photo, w, h, &plan);
        formats::image::write_png(p, w, h, formats::image::Channels::Rgb, &pic)?;
    }
    let n: usize = file.burrs.iter().map(|b| b.waypoints.len()).sum();
    if !cli.quiet {
        eprintln!(
            "{name}: {} sole ({} {:.3}, template IoU {:.3}), {} burrs, {n} waypoints; segment {:.1} ms ({}), match {:.1} ms, total {:.1} ms{}",
            file.sole.class,
            if plan.score.is_some() { "model score" } else { "score" },
            file.sole.score,
            plan.matched.score.iou(),
            file.burrs.len(),
            file.timings_ms.segment,
            if plan.score.is_some() { "model" } else { "classic" },
            file.timings_ms.match_,
            file.timings_ms.total,
            out.map_or(String::new(), |p| format!("; wrote {}", p.display()))
        );
    }
    Ok(Outcome {
        class: file.sole.class.clone(),
        mirrored: file.sole.mirrored,
        score: file.sole.score,
        template_iou: plan.matched.score.iou(),
        burrs: file.burrs.len(),
        waypoints: n,
        segment_ms: file.timings_ms.segment,
        match_ms: file.timings_ms.match_,
        total_ms: file.timings_ms.total,
    })
}
