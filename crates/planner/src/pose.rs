//! The tool pose model at inference: a frame in, the tool's 6D pose in the camera frame
//! out (Sec. V-1), for `predict-pose`, `eval --metric add-s` and learning from
//! demonstration.

use crate::PlanError;
use burn::tensor::Device;
use formats::bop::{PoseResult, SplitImage};
use geom::mask::Mask;
use models::pose::{Pose, PoseConfig, PoseCpu};
use models::tilt::{TiltConfig, TiltCpu, TiltRule};
use std::path::Path;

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
}

impl PoseModel {
    /// Loads `dir/config.json` and `dir/model.bpk`.
    pub fn load(dir: &Path) -> Result<Self, PlanError> {
        let device = Device::flex();
        let (config, net) = models::checkpoint::load_pose(dir, &device).map_err(|e| PlanError::File(e.to_string()))?;
        let net = net.to_cpu().map_err(|e| PlanError::File(format!("{}: {e}", dir.display())))?;
        Ok(Self { config, net, device, refine: Refine::default(), tilt: None })
    }

    /// The same model with the tilt reader of the checkpoint folder `dir` after the
    /// silhouette refinement (`models::tilt`: the tilt's sign and size read from a strip
    /// along the handle; with [`Refine::Silhouette`] only, since
    /// [`Refine::SilhouetteDown`] fixes the sign itself).
    pub fn with_tilt_reader(self, dir: &Path) -> Result<Self, PlanError> {
        let (cfg, net) =
            models::checkpoint::load_tilt(dir, &self.device).map_err(|e| PlanError::File(e.to_string()))?;
        let net = net.to_cpu().map_err(|e| PlanError::File(format!("{}: {e}", dir.display())))?;
        Ok(Self { tilt: Some((cfg, net)), ..self })
    }

    /// The same model with another refinement after the network.
    pub fn with_refine(self, refine: Refine) -> Self {
        Self { refine, ..self }
    }

    /// The network's sizes.
    pub fn config(&self) -> &PoseConfig {
        &self.config
    }

    /// The pose in an interleaved RGB frame of `w x h` pixels with intrinsics
    /// `[fx, fy, cx, cy]`: the network's, refined as [`PoseModel::with_refine`] says.
    pub fn predict(&self, rgb: &[u8], (w, h): (usize, usize), k: [f64; 4]) -> Result<Pose, PlanError> {
        if rgb.len() != w * h * 3 || w == 0 || h == 0 {
            return Err(PlanError::File(format!("a frame of {} bytes is not {w}x{h} RGB", rgb.len())));
        }
        let pose = self.net.estimate(&self.config, rgb, (w, h), k, self.config.passes, &self.device);
        Ok(match self.refine {
            Refine::Silhouette => {
                let pose = models::pose::refine_on_silhouette(pose, rgb, (w, h), k);
                match &self.tilt {
                    Some((cfg, net)) => net.correct(cfg, pose, rgb, (w, h), k, TiltRule::default()),
                    None => pose,
                }
            }
            Refine::SilhouetteDown => {
                models::pose::refine_on_silhouette_tilted(pose, rgb, (w, h), k, geom::silhouette::Tilt::Away)
            }
            Refine::None => pose,
        })
    }

    /// The pose result of one image of a BOP split (object 1, the tool).
    pub fn predict_image(&self, im: &SplitImage) -> Result<PoseResult, PlanError> {
        let img = formats::image::read_png(&im.rgb).map_err(|e| PlanError::File(e.to_string()))?;
        let size = (img.width as usize, img.height as usize);
        let p = self.predict(&img.into_rgb(), size, im.k)?;
        Ok(pose_result(&p, im.scene_id, im.im_id))
    }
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
}
