//! `toolchain learn-orientation`: eq. (6) on every demonstration frame, then Markley's
//! quaternion mean of the frames that agree with the consensus.

use crate::cli::{LearnOrientationArgs, PinTip, RollFrom};
use anyhow::{Context, bail};
use nalgebra::{Matrix3, Vector3};
use planner::pipeline::Planner;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use synth::demos::{DemoTruth, DemosFile};

/// The video files a demonstration folder may hold in place of `frames/*.png`.
const VIDEO_EXTENSIONS: [&str; 5] = ["mp4", "mkv", "avi", "mov", "webm"];

/// The video folders of `demos`: `demos.json`'s, else its subfolders that hold a
/// `sole.png`, in name order.
fn video_folders(demos: &Path) -> anyhow::Result<Vec<String>> {
    let manifest = demos.join("demos.json");
    if manifest.is_file() {
        let m: DemosFile = formats::io::read_json(&manifest)?;
        return Ok(m.videos);
    }
    let mut names: Vec<String> = std::fs::read_dir(demos)
        .with_context(|| format!("reading {}", demos.display()))?
        .filter_map(Result::ok)
        .filter(|e| e.path().join("sole.png").is_file())
        .filter_map(|e| e.file_name().to_str().map(str::to_owned))
        .collect();
    names.sort();
    if names.is_empty() {
        bail!("{}: no demos.json and no folder with a sole.png", demos.display());
    }
    Ok(names)
}

/// The files in `dir` whose extension (any case) is one of `exts`, in name order.
fn files_with_extension(dir: &Path, exts: &[&str]) -> anyhow::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.extension().and_then(|x| x.to_str()).is_some_and(|x| exts.iter().any(|e| x.eq_ignore_ascii_case(e)))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// A video's frames in order: the files its `truth.json` lists, else `frames/*.png` by
/// name, else its video file decoded by `ffmpeg` into `scratch`.
fn frame_files(dir: &Path, truth: Option<&DemoTruth>, scratch: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if let Some(t) = truth {
        return Ok(t.frames.iter().map(|f| dir.join(&f.file)).collect());
    }
    if dir.join("frames").is_dir() {
        return files_with_extension(&dir.join("frames"), &["png"]);
    }
    let videos = files_with_extension(dir, &VIDEO_EXTENSIONS)?;
    let Some(video) = videos.first() else {
        bail!("{}: no frames/*.png and no video file ({})", dir.display(), VIDEO_EXTENSIONS.join(", "));
    };
    std::fs::create_dir_all(scratch).with_context(|| format!("creating {}", scratch.display()))?;
    let out = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(video)
        .args(["-vsync", "0"])
        .arg(scratch.join("%06d.png"))
        .output();
    match out {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            bail!("{}: decoding a video needs ffmpeg on the PATH (or give its frames as frames/*.png)", video.display())
        }
        Err(e) => bail!("{}: running ffmpeg: {e}", video.display()),
        Ok(o) if !o.status.success() => {
            bail!("{}: ffmpeg could not decode it: {}", video.display(), String::from_utf8_lossy(&o.stderr).trim())
        }
        Ok(_) => files_with_extension(scratch, &["png"]),
    }
}

/// A pixel is the tool's (or the hand's) where a channel differs from `sole.png` by more
/// than this: just above the sensor's noise, below where the hook loses pixels over the
/// light table (docs/experiments.md, "learn-orientation's FOREGROUND_THRESHOLD").
const FOREGROUND_THRESHOLD: u8 = 12;

/// The vision module that plans each video's sole: the bundled templates, the
/// segmentation network and Pix2Pix of the checkpoints folder `flag` names or the
/// default one (as `plan`'s); a missing model is an error.
fn vision_module(flag: Option<&Path>, camera: geom::Camera) -> anyhow::Result<Planner> {
    let checkpoints = planner::checkpoints::Checkpoints::resolve(flag)?;
    let mut planner = Planner::new(planner::bundled::templates()?, camera);
    let seg = checkpoints.model("seg")?;
    let m = planner::model::SegModel::load(&seg)
        .with_context(|| format!("loading the segmentation model from {}", seg.display()))?;
    planner.segmentation = planner::pipeline::Segmentation::Learned(std::sync::Arc::new(m));
    let p2p = checkpoints.model("pix2pix")?;
    let m = planner::reconstruct::Pix2pixModel::load(&p2p)
        .with_context(|| format!("loading the pix2pix model from {}", p2p.display()))?;
    planner.reconstruct = planner::pipeline::Reconstruct::Pix2pix(std::sync::Arc::new(m));
    Ok(planner)
}

/// R' with the frames used, rejected, and the spread.
pub fn run(a: LearnOrientationArgs) -> anyhow::Result<ExitCode> {
    if a.gate_deg.is_nan() || a.gate_deg <= 0.0 {
        bail!("--gate-deg must be positive, not {}", a.gate_deg);
    }
    if a.poses_out.is_some() && a.poses.is_some() {
        bail!("--poses-out writes the pose model's poses: it takes no --poses");
    }
    let videos = video_folders(&a.demos)?;
    let camera = formats::camera::read_camera(&a.demos.join("camera.json"), None)?;
    // Where the poses come from: the truth, a results file, or the pose model.
    enum Source {
        Truth,
        Results(Vec<formats::bop::PoseResult>),
        Model(Box<planner::pose::PoseModel>),
    }
    let pose_dir = match (&a.poses, &a.pose) {
        (Some(_), _) => None,
        (None, Some(p)) => Some(p.clone()),
        (None, None) => Some(planner::checkpoints::Checkpoints::resolve(a.checkpoints.as_deref())?.model("pose")?),
    };
    let source = match a.poses.as_deref() {
        Some("truth") => Source::Truth,
        Some(path) => Source::Results(formats::io::read_json(std::path::Path::new(path))?),
        None => {
            let pose = pose_dir.as_ref().context("the pose checkpoint")?;
            Source::Model(Box::new(
                planner::pose::PoseModel::load(pose)
                    .with_context(|| format!("the pose model {} (or give --poses truth|FILE)", pose.display()))?
                    .with_refine(a.refine.into()),
            ))
        }
    };
    let k = [camera.fx, camera.fy, camera.cx, camera.cy];
    // The TCP, the blade's tip (the bundled tool.json's; a planner test checks they agree).
    let tcp = Vector3::from(models::pose::TOOL_TCP_MM);
    let planner = vision_module(a.checkpoints.as_deref(), camera.clone())?;
    let (mut quats, mut rejected, mut results, mut skipped) = (Vec::new(), 0, Vec::new(), Vec::new());
    let scratch = tempfile::tempdir().context("a scratch folder for decoded frames")?;
    for (v, name) in videos.iter().enumerate() {
        let dir = a.demos.join(name);
        let img = formats::image::read_png(&dir.join("sole.png"))?;
        // The truth where gen-demos wrote it; a recorded demonstration has none.
        let truth: Option<DemoTruth> = match dir.join("truth.json") {
            p if p.is_file() => Some(formats::io::read_json(&p)?),
            _ => None,
        };
        let files = frame_files(&dir, truth.as_ref(), &scratch.path().join(name))?;
        // A sole the vision module cannot plan gives no burr frames: its video is skipped.
        let (width, height) = (img.width, img.height);
        let sole_rgb = img.into_rgb();
        let plan = match planner.plan_rgb(&sole_rgb, width, height) {
            Ok(plan) => plan,
            Err(e) => {
                eprintln!("warning: {} skipped, planning {}: {e}", name, dir.join("sole.png").display());
                rejected += files.len();
                skipped.push(name.clone());
                continue;
            }
        };
        let poses: Vec<(Matrix3<f64>, Vector3<f64>)> = match &source {
            Source::Truth => truth
                .as_ref()
                .with_context(|| format!("--poses truth needs {}", dir.join("truth.json").display()))?
                .frames
                .iter()
                .map(|f| (Matrix3::from_row_slice(&f.cam_r_m2c), Vector3::from(f.cam_t_m2c)))
                .collect(),
            Source::Results(list) => (0..files.len())
                .filter_map(|f| {
                    let p = list
                        .iter()
                        .filter(|p| p.scene_id as usize == v && p.im_id as usize == f)
                        .max_by(|x, y| x.score.total_cmp(&y.score))?;
                    (p.score >= a.min_score).then(|| (Matrix3::from_row_slice(&p.r), Vector3::from(p.t)))
                })
                .collect(),
            Source::Model(model) => {
                // Every frame read on the cores, in frame order; the tip pinned at the
                // depth of the sole's plane.
                use rayon::prelude::*;
                let depth = if a.pin == PinTip::Plane { planner::lfd::waypoint_depth(&plan, &camera) } else { None };
                let read: Vec<models::pose::Pose> = files
                    .par_iter()
                    .map(|path| {
                        let img = formats::image::read_png(path)?;
                        let size = (img.width as usize, img.height as usize);
                        let rgb = img.into_rgb();
                        let mut p = model.predict(&rgb, size, k).with_context(|| path.display().to_string())?;
                        if a.roll == RollFrom::Foreground {
                            let fg = planner::pose::foreground(&rgb, &sole_rgb, size, FOREGROUND_THRESHOLD)
                                .with_context(|| {
                                    format!("{} over {}", path.display(), dir.join("sole.png").display())
                                })?;
                            p = models::pose::refine_roll_on_foreground(p, &fg, k);
                            let (r, t) = p.rt();
                            if let Some(at) = depth.and_then(|d| planner::lfd::on_depth(d, &(r * tcp + t))) {
                                p = models::pose::pin_on_foreground(p, &fg, k, &at);
                            }
                        }
                        Ok(p)
                    })
                    .collect::<anyhow::Result<_>>()?;
                results.extend(read.iter().enumerate().map(|(i, p)| planner::pose::pose_result(p, v as u32, i as u32)));
                read.iter().filter(|p| f64::from(p.score) >= a.min_score).map(|p| p.rt()).collect()
            }
        };
        rejected += files.len() - poses.len();
        let (q, r) = planner::lfd::local_orientations(&plan, &poses, &camera, &tcp, a.max_dist_mm);
        quats.extend(q);
        rejected += r;
    }
    if let Some(path) = &a.poses_out {
        formats::io::write_json(path, &results)?;
    }
    let Some((q, spread, inliers)) = geom::frames::consensus_rotation(&quats, a.gate_deg) else {
        bail!("no demonstration frame could be used ({rejected} rejected)");
    };
    let outliers = inliers.iter().filter(|&&k| !k).count();
    let r = geom::frames::rotation_of(q);
    let out = json!({
        "R": [[r[(0, 0)], r[(0, 1)], r[(0, 2)]], [r[(1, 0)], r[(1, 1)], r[(1, 2)]], [r[(2, 0)], r[(2, 1)], r[(2, 2)]]],
        "q_wxyz": q,
        "frames_used": quats.len() - outliers,
        "frames_rejected": rejected + outliers,
        "frames_outliers": outliers,
        "videos_skipped": skipped,
        "spread_deg": spread,
        "poses": a.poses.clone().or_else(|| pose_dir.map(|p| p.display().to_string())),
        "frame": "local [t, n, z'] of the nearest waypoint; R_TCP = R_burr R' (eq. 7)",
    });
    formats::io::write_json(&a.out, &out)?;
    eprintln!(
        "learned R' from {} frames ({rejected} rejected by the gates of score and distance, {outliers} outliers \
         farther than {} degrees from the consensus), spread {spread:.2} degrees: {}",
        quats.len() - outliers,
        a.gate_deg,
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
