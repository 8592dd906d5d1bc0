//! The tool pose model at inference: a frame in, the tool's 6D pose in the camera frame
//! out (Sec. V-1), for `predict-pose`, `eval --metric add-s` and learning from
//! demonstration.

use crate::PlanError;
use burn::tensor::Device;
use formats::bop::{PoseResult, SplitImage};
use geom::mask::Mask;
use models::pose::{Pose, PoseConfig, PoseCpu, Starts};
use models::tilt::{TiltConfig, TiltCpu, TiltRule};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// What follows the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Refine {
    /// The pose refined on the tool's silhouette (`models::pose::refine_on_silhouette`).
    #[default]
    Silhouette,
    /// The same with the tool pointing away from the camera, its tip below its handle (a
    /// tool at work on a sole the camera looks down at: the demonstrations).
    SilhouetteDown,
    /// The network's pose as it is.
    None,
}

/// Where the later passes start ([`PoseModel::with_starts`]). The first pass reads the
/// whole frame and the later ones follow its best cell; where that cell is not on the
/// tool, or a neighbouring start converges better, nothing after it recovers. So where
/// the silhouette refinement of the first start fits poorly ([`fit_score`] under
/// `accept`), the later passes and the refinement also run from the next best cells
/// `starts.sep_px` apart, and the best fit is kept (then the tilt reader reads it;
/// chosen on the tool renders' own test split: docs/experiments.md,
/// "planner::pose::MultiStart"). With a verifier ([`PoseModel::with_verifier`]) its
/// logit on each start's refined pose joins the fit score ([`Verified`]), and six starts
/// are tried ([`STARTS`]). [`Refine::Silhouette`] only.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultiStart {
    /// How many starts, how far apart.
    pub starts: Starts,
    /// The first start's fit is kept alone where its [`fit_score`] is at least this.
    pub accept: f64,
    /// Where a verifier judges the starts ([`PoseModel::with_verifier`]): the weight of its
    /// logit on each start's refined pose beside the fit score, and the `accept` of the
    /// sum.
    pub verified: Verified,
}

/// [`MultiStart::verified`]: each start's refined pose scored `fit_score + weight *
/// logit`, the first kept alone where that is at least `accept` (chosen as
/// [`MultiStart`]'s settings are).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verified {
    /// The logit's weight.
    pub weight: f64,
    /// The first start's score at which the others are not tried.
    pub accept: f64,
}

impl Default for MultiStart {
    fn default() -> Self {
        Self {
            starts: Starts { n: STARTS as usize, sep_px: 30.0 },
            accept: 1.0,
            verified: Verified { weight: 1.0, accept: 2.0 },
        }
    }
}

/// How many starts [`MultiStart::default`] tries (`--starts`' default), chosen with the
/// verifier as [`MultiStart`]'s settings are.
pub const STARTS: u32 = 6;

/// How well a refined pose fits the frame, to choose among starts: the stations that
/// found a pair of edges over 20, less twice their mean misfit in pixels (at most 9), plus
/// the network's objectness at the last pass; minus infinity where nothing was refined
/// (its terms chosen as [`MultiStart`]'s settings are).
pub fn fit_score(score: f32, fit: Option<&geom::tool::silhouette::Refined>) -> f64 {
    fit.map_or(f64::NEG_INFINITY, |f| f.measured as f64 / 20.0 - 2.0 * f.misfit.min(9.0) + f64::from(score))
}

/// The network `net`'s pose in the interleaved RGB frame `rgb` of `size` pixels with
/// intrinsics `k`, and the same refined on the silhouette, from the starts `starts` says
/// ([`MultiStart`]; one start where the config has one pass or a depth pass): the pair of
/// the start whose refinement fits best.
pub fn refine_from_starts(
    net: &PoseCpu,
    cfg: &PoseConfig,
    frame: (&[u8], (usize, usize), [f64; 4]),
    starts: MultiStart,
    device: &Device,
) -> (Pose, Pose) {
    judge_starts(net, cfg, frame, starts, None, device)
}

/// A verifier ([`PoseModel::with_verifier`]): a tilt checkpoint whose config has `verify`,
/// in plain Rust.
pub type Verifier = (TiltConfig, TiltCpu);

/// The `verifier`'s logit that `pose` is right in `frame` (intrinsics `k`); 0 where it
/// cannot cut a strip on it (seen end-on), so that the fit score alone decides.
pub fn verdict((cfg, net): &Verifier, frame: &geom::tool::silhouette::Frame, k: [f64; 4], pose: &Pose) -> f64 {
    let (r, t) = pose.rt();
    net.read(cfg, (frame, k), (&r, &t)).and_then(|x| x.verify).unwrap_or(0.0)
}

/// [`refine_from_starts`] where `verifier` (if any) adds its logit ([`verdict`]) on each
/// start's refined pose to the fit score, as [`MultiStart::verified`] weighs it.
pub fn judge_starts(
    net: &PoseCpu,
    cfg: &PoseConfig,
    (rgb, size, k): (&[u8], (usize, usize), [f64; 4]),
    starts: MultiStart,
    verifier: Option<&Verifier>,
    device: &Device,
) -> (Pose, Pose) {
    if starts.starts.n <= 1 || !follows(cfg) {
        let pose = net.estimate(cfg, (rgb, size, k), cfg.passes, device);
        return (pose, models::pose::refine_on_silhouette(pose, (rgb, size, k)));
    }
    let accept = if verifier.is_some() { starts.verified.accept } else { starts.accept };
    let judge = verifier.map(|v| (v, starts.verified.weight));
    let first = net.first_pass(cfg, (rgb, size, k), starts.starts, device);
    let fit = |c: &[f64; 3]| refine_start(net, cfg, (rgb, size, k), *c, judge, device);
    let best = fit(&first.starts[0]);
    if best.0 >= accept {
        return (best.1, best.2);
    }
    let others: Vec<(f64, Pose, Pose)> = first.starts[1..].par_iter().map(fit).collect();
    // The earlier start on a tie.
    let best = others.into_iter().fold(best, |b, x| if x.0 > b.0 { x } else { b });
    (best.1, best.2)
}

/// Whether the config's network has later passes to start from several places (two
/// passes or more, no depth pass).
fn follows(cfg: &PoseConfig) -> bool {
    cfg.passes >= 2 && cfg.depth_pass.is_none()
}

/// One start `c` of the later passes (`models::pose::PoseCpu::follow`) and its silhouette
/// refinement, scored by [`fit_score`] plus the verifier's logit times its weight:
/// (score, the network's pose, the refined one).
fn refine_start(
    net: &PoseCpu,
    cfg: &PoseConfig,
    (rgb, size, k): (&[u8], (usize, usize), [f64; 4]),
    c: [f64; 3],
    judge: Option<(&Verifier, f64)>,
    device: &Device,
) -> (f64, Pose, Pose) {
    let p = net.follow(cfg, (rgb, size, k), cfg.passes, c, device);
    let (a, f) = models::pose::refine_on_silhouette_fit(p, (rgb, size, k), geom::tool::silhouette::Tilt::Either);
    let frame = geom::tool::silhouette::Frame { rgb, width: size.0, height: size.1 };
    let logit = judge.map_or(0.0, |(v, weight)| weight * verdict(v, &frame, k, &a));
    (fit_score(a.score, f.as_ref()) + logit, p, a)
}

/// Every start [`MultiStart`] gives the frame, each run to its refined pose whatever the
/// first one scores, with its score as [`judge_starts`] weighs it: the hypotheses a verifier
/// chooses among (`predict-pose --all-starts`), in the first pass's order. Empty where the
/// config has one pass or a depth pass.
pub fn all_starts(
    net: &PoseCpu,
    cfg: &PoseConfig,
    frame: (&[u8], (usize, usize), [f64; 4]),
    starts: MultiStart,
    verifier: Option<&Verifier>,
    device: &Device,
) -> Vec<(f64, Pose)> {
    if !follows(cfg) {
        return Vec::new();
    }
    let (rgb, size, k) = frame;
    let first = net.first_pass(cfg, (rgb, size, k), starts.starts, device);
    let judge = verifier.map(|v| (v, starts.verified.weight));
    first.starts.par_iter().map(|c| refine_start(net, cfg, frame, *c, judge, device)).map(|(s, _, a)| (s, a)).collect()
}

/// The score a start's pose result gets where nothing was refined (its [`fit_score`] is
/// minus infinity, which JSON cannot hold).
pub const NO_FIT: f64 = -1e9;

/// A loaded pose checkpoint.
#[derive(Debug)]
pub struct PoseModel {
    config: PoseConfig,
    /// The network's layers in plain Rust (`models::pose::PoseCpu`: the same outputs as
    /// Burn's forward pass to float rounding, in about a third of the time a frame).
    net: PoseCpu,
    device: Device,
    refine: Refine,
    /// The tilt reader, in plain Rust too (`models::tilt::TiltCpu`).
    tilt: Option<(TiltConfig, TiltCpu)>,
    /// The verifier that judges the starts ([`PoseModel::with_verifier`]).
    verifier: Option<Verifier>,
    starts: MultiStart,
}

/// What follows the pose network, as the commands name it (`predict-pose`, `eval
/// --metric add-s`): the refinement, the tilt reader's and the verifier's checkpoint
/// folders, and how many of the first pass's cells to start from ([`MultiStart`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Chain {
    /// The refinement after the network.
    pub refine: Refine,
    /// The tilt reader's folder, if any.
    pub tilt: Option<PathBuf>,
    /// The verifier's folder, if any.
    pub verify: Option<PathBuf>,
    /// The starts (1: the first pass's best cell alone).
    pub starts: u32,
}

impl Chain {
    /// The chain after the pose checkpoint `checkpoint` whose `--tilt` and `--verify`
    /// say `tilt` and `verify`: `none`, a folder, or (not given) `tilt/` and `verify/`
    /// beside the checkpoint where they hold a `config.json`.
    pub fn beside(
        checkpoint: &Path,
        refine: Refine,
        (tilt, verify): (Option<&str>, Option<&str>),
        starts: u32,
    ) -> Self {
        let folder = |flag: Option<&str>, name: &str| match flag {
            Some("none") => None,
            Some(dir) => Some(PathBuf::from(dir)),
            None => {
                let beside = checkpoint.parent().map_or_else(|| PathBuf::from(name), |p| p.join(name));
                beside.join("config.json").is_file().then_some(beside)
            }
        };
        Self { refine, tilt: folder(tilt, "tilt"), verify: folder(verify, "verify"), starts }
    }
}

impl PoseModel {
    /// Loads `dir/config.json` and `dir/model.bpk`.
    pub fn load(dir: &Path) -> Result<Self, PlanError> {
        let device = Device::flex();
        let (config, net) = models::checkpoint::load_pose(dir, &device).map_err(|e| PlanError::File(e.to_string()))?;
        let net = net.to_cpu().map_err(|e| PlanError::File(format!("{}: {e}", dir.display())))?;
        Ok(Self {
            config,
            net,
            device,
            refine: Refine::default(),
            tilt: None,
            verifier: None,
            starts: MultiStart::default(),
        })
    }

    /// The checkpoint `dir` with `chain` after it; an error names the folder that fails.
    pub fn load_chain(dir: &Path, chain: &Chain) -> Result<Self, PlanError> {
        let named = |what: &str, d: &Path, e: PlanError| PlanError::File(format!("loading {what}{}: {e}", d.display()));
        let mut model =
            Self::load(dir).map_err(|e| named("", dir, e))?.with_refine(chain.refine).with_starts(MultiStart {
                starts: Starts { n: chain.starts as usize, ..MultiStart::default().starts },
                ..Default::default()
            });
        if let Some(d) = &chain.tilt {
            model = model.with_tilt_reader(d).map_err(|e| named("the tilt reader ", d, e))?;
        }
        if let Some(d) = &chain.verify {
            model = model.with_verifier(d).map_err(|e| named("the verifier ", d, e))?;
        }
        Ok(model)
    }

    /// The same model with the tilt reader of the checkpoint folder `dir` after the
    /// silhouette refinement (`models::tilt`: the tilt's sign and size read from a strip
    /// along the handle; with [`Refine::Silhouette`] only, since
    /// [`Refine::SilhouetteDown`] fixes the sign itself).
    pub fn with_tilt_reader(self, dir: &Path) -> Result<Self, PlanError> {
        let tilt = models::checkpoint::load_tilt_cpu(dir, &self.device).map_err(|e| PlanError::File(e.to_string()))?;
        Ok(Self { tilt: Some(tilt), ..self })
    }

    /// The same model with the verifier of the checkpoint folder `dir` (a tilt checkpoint
    /// whose config has `verify`: `recipes/verify-cpu.toml`) judging the starts' refined
    /// poses beside their fit scores ([`MultiStart::verified`]; [`Refine::Silhouette`]
    /// only). An error naming `dir` where its network does not verify.
    pub fn with_verifier(self, dir: &Path) -> Result<Self, PlanError> {
        let verifier =
            models::checkpoint::load_tilt_cpu(dir, &self.device).map_err(|e| PlanError::File(e.to_string()))?;
        if !verifier.0.verify {
            return Err(PlanError::File(format!(
                "{}: a tilt reader that does not verify (no `verify` in its config)",
                dir.display()
            )));
        }
        Ok(Self { verifier: Some(verifier), ..self })
    }

    /// The same model with another refinement after the network.
    pub fn with_refine(self, refine: Refine) -> Self {
        Self { refine, ..self }
    }

    /// The same model trying `starts` ([`MultiStart`]; `n` 1: the first pass's best cell alone).
    pub fn with_starts(self, starts: MultiStart) -> Self {
        Self { starts, ..self }
    }

    /// The network's sizes.
    pub fn config(&self) -> &PoseConfig {
        &self.config
    }

    /// The pose in an interleaved RGB frame of `w x h` pixels with intrinsics
    /// `[fx, fy, cx, cy]`: the network's, refined as [`PoseModel::with_refine`] says.
    pub fn predict(&self, rgb: &[u8], (w, h): (usize, usize), k: [f64; 4]) -> Result<Pose, PlanError> {
        check_frame(rgb, (w, h))?;
        let estimate = || self.net.estimate(&self.config, (rgb, (w, h), k), self.config.passes, &self.device);
        Ok(match self.refine {
            Refine::Silhouette => {
                let pose = self.refined(rgb, (w, h), k);
                match &self.tilt {
                    Some((cfg, net)) => net.correct(cfg, pose, (rgb, (w, h), k), TiltRule::default()),
                    None => pose,
                }
            }
            Refine::SilhouetteDown => models::pose::refine_on_silhouette_tilted(
                estimate(),
                (rgb, (w, h), k),
                geom::tool::silhouette::Tilt::Away,
            ),
            Refine::None => estimate(),
        })
    }

    /// The network's pose refined on the silhouette, from the starts [`MultiStart`] says.
    fn refined(&self, rgb: &[u8], size: (usize, usize), k: [f64; 4]) -> Pose {
        judge_starts(&self.net, &self.config, (rgb, size, k), self.starts, self.verifier.as_ref(), &self.device).1
    }

    /// [`all_starts`] in an interleaved RGB frame (the verifier, if any, judging), for
    /// [`Refine::Silhouette`]; an error where the network has one pass or a depth pass.
    pub fn all_starts(&self, rgb: &[u8], size: (usize, usize), k: [f64; 4]) -> Result<Vec<(f64, Pose)>, PlanError> {
        check_frame(rgb, size)?;
        if !follows(&self.config) {
            return Err(PlanError::File("a pose network with one pass or a depth pass has no starts".into()));
        }
        Ok(all_starts(&self.net, &self.config, (rgb, size, k), self.starts, self.verifier.as_ref(), &self.device))
    }

    /// The pose results of every start in one image of a BOP split ([`PoseModel::all_starts`];
    /// each result's score the start's, [`NO_FIT`] where the refinement found nothing).
    pub fn all_starts_image(&self, im: &SplitImage) -> Result<Vec<PoseResult>, PlanError> {
        let (rgb, size) = read_rgb(im)?;
        let starts = self.all_starts(&rgb, size, im.k)?;
        Ok(starts
            .iter()
            .map(|(score, p)| PoseResult { score: score.max(NO_FIT), ..pose_result(p, im.scene_id, im.im_id) })
            .collect())
    }

    /// The pose result of one image of a BOP split (object 1, the tool).
    pub fn predict_image(&self, im: &SplitImage) -> Result<PoseResult, PlanError> {
        let (rgb, size) = read_rgb(im)?;
        let p = self.predict(&rgb, size, im.k)?;
        Ok(pose_result(&p, im.scene_id, im.im_id))
    }
}

/// An error where `rgb` is not an interleaved RGB frame of `w x h` pixels.
fn check_frame(rgb: &[u8], (w, h): (usize, usize)) -> Result<(), PlanError> {
    if rgb.len() != w * h * 3 || w == 0 || h == 0 {
        return Err(PlanError::File(format!("a frame of {} bytes is not {w}x{h} RGB", rgb.len())));
    }
    Ok(())
}

/// The interleaved RGB of a BOP split image and its size.
fn read_rgb(im: &SplitImage) -> Result<(Vec<u8>, (usize, usize)), PlanError> {
    let img = formats::image::read_png(&im.rgb).map_err(|e| PlanError::File(e.to_string()))?;
    let size = (img.width as usize, img.height as usize);
    Ok((img.into_rgb(), size))
}

/// A pose as the BOP result of object 1 (the tool) in image `im_id` of scene `scene_id`.
pub fn pose_result(p: &Pose, scene_id: u32, im_id: u32) -> PoseResult {
    PoseResult {
        scene_id,
        im_id,
        obj_id: 1,
        score: f64::from(p.score),
        r: std::array::from_fn(|j| p.r[j / 3][j % 3]),
        t: p.t,
    }
}

/// The foreground of a frame filmed over a known background (the same still camera, the
/// scene without the tool): the pixels where any channel differs by more than
/// `threshold`. Both interleaved RGB of `w x h`.
pub fn foreground(rgb: &[u8], background: &[u8], (w, h): (usize, usize), threshold: u8) -> Result<Mask, PlanError> {
    if rgb.len() != w * h * 3 || background.len() != rgb.len() {
        return Err(PlanError::File(format!(
            "a frame of {} bytes and a background of {} are not both {w}x{h} RGB",
            rgb.len(),
            background.len()
        )));
    }
    let data = rgb
        .chunks_exact(3)
        .zip(background.chunks_exact(3))
        .map(|(a, b)| u8::from(a.iter().zip(b).any(|(x, y)| x.abs_diff(*y) > threshold)));
    Mask::from_raw(w as u32, h as u32, data.collect()).map_err(|e| PlanError::File(e.to_string()))
}

/// BOP19 CSV (`scene_id,im_id,obj_id,score,R,t,time`, R and t space-separated, time in
/// seconds) of pose results with their run times.
pub fn bop19_csv(results: &[(PoseResult, f64)]) -> String {
    let mut s = String::from("scene_id,im_id,obj_id,score,R,t,time\n");
    let join = |v: &[f64]| v.iter().map(|x| format!("{x:.6}")).collect::<Vec<_>>().join(" ");
    for (r, time) in results {
        s.push_str(&format!(
            "{},{},{},{:.6},{},{},{:.6}\n",
            r.scene_id,
            r.im_id,
            r.obj_id,
            r.score,
            join(&r.r),
            join(&r.t),
            time
        ));
    }
    s
}

/// Writes `results` as the DESIGN.md JSON list to `path` (atomically).
pub fn write_results(path: &Path, results: &[PoseResult]) -> Result<(), PlanError> {
    formats::io::write_json(path, &results).map_err(|e| PlanError::File(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fit_scores_higher_with_more_stations_a_smaller_misfit_and_a_surer_network() {
        let fit = |measured: usize, misfit: f64| geom::tool::silhouette::Refined {
            r: nalgebra::Matrix3::identity(),
            t: nalgebra::Vector3::new(0.0, 0.0, 400.0),
            ratio: 1.0,
            shift_mm: 0.0,
            stretch: 1.0,
            measured,
            misfit,
        };
        let s = |m: usize, e: f64, score: f32| fit_score(score, Some(&fit(m, e)));
        assert!((s(40, 0.5, 0.5) - (2.0 - 1.0 + 0.5)).abs() < 1e-6, "{}", s(40, 0.5, 0.5));
        assert!(s(60, 0.5, 0.5) > s(40, 0.5, 0.5));
        assert!(s(40, 0.4, 0.5) > s(40, 0.5, 0.5));
        assert!(s(40, 0.5, 0.6) > s(40, 0.5, 0.5));
        // A wild misfit counts as 9 px; no refinement loses to any.
        assert_eq!(s(40, 50.0, 0.5), s(40, 9.0, 0.5));
        assert!(fit_score(0.9, None) < s(6, 9.0, 0.0));
    }

    #[test]
    fn bop19_csv_has_the_header_and_nine_plus_three_numbers() {
        let r = PoseResult {
            scene_id: 2,
            im_id: 7,
            obj_id: 1,
            score: 0.5,
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            t: [1.0, 2.0, 300.0],
        };
        let csv = bop19_csv(&[(r, 0.012)]);
        let line = csv.lines().nth(1).unwrap();
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 7);
        assert_eq!((f[0], f[1], f[2]), ("2", "7", "1"));
        assert_eq!(f[4].split(' ').count(), 9);
        assert_eq!(f[5].split(' ').count(), 3);
    }

    /// `--tilt`/`--verify`: `none` is none, a folder is that folder, and by default the
    /// folder beside the checkpoint is taken only where it holds a config.
    #[test]
    fn the_chain_takes_the_folders_beside_the_checkpoint_that_hold_a_config() {
        let dir = tempfile::tempdir().unwrap();
        let ck = dir.path().join("pose");
        std::fs::create_dir_all(dir.path().join("tilt")).unwrap();
        std::fs::write(dir.path().join("tilt/config.json"), "{}").unwrap();
        std::fs::create_dir_all(dir.path().join("verify")).unwrap();
        let c = Chain::beside(&ck, Refine::None, (None, None), 3);
        assert_eq!((c.tilt, c.verify, c.starts), (Some(dir.path().join("tilt")), None, 3));
        let c = Chain::beside(&ck, Refine::None, (Some("none"), Some("/v")), 1);
        assert_eq!((c.tilt, c.verify), (None, Some(PathBuf::from("/v"))));
    }
}
