//! One planner configuration for every entry point: `plan`, `toolchain eval` and a cell's
//! `--config plan.toml` read the same [`PlannerConfig`], its defaults in one place
//! ([`PlannerConfig::default`]), its ranges checked once ([`PlannerConfig::check`]). The
//! models it names are loaded by the caller, from the checkpoints folder
//! ([`crate::checkpoints`]).

use crate::PlanError;
use crate::path::Order;
use crate::pipeline::{MaskStage, PIX2PIX_MIN_FILL_MM2, Planner, RIM_EVIDENCE, Reconstruct};
use crate::segment::Segmenter;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which segmenter finds the sole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum SegmenterKind {
    /// The segmentation + keypoint network of `<checkpoints>/seg`.
    Model,
    /// Otsu's global threshold.
    Otsu,
    /// Local mean threshold.
    Adaptive,
    /// Fixed grey level 127.
    Simple,
    /// The true visible masks (`toolchain eval` only: a perfect segmenter).
    Truth,
}

/// How the profile hidden by clamps is restored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum ReconstructKind {
    /// The Pix2Pix generator of `<checkpoints>/pix2pix`.
    Pix2pix,
    /// A closing with a disc of 25 mm.
    Closing,
    /// No reconstruction.
    None,
}

/// The planner's settings, as a cell's `plan.toml` gives them (every key optional).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// The segmenter.
    pub segmenter: SegmenterKind,
    /// The reconstruction of the occluded profile.
    pub reconstruct: ReconstructKind,
    /// The refinements of the segmented mask, in the order they run.
    pub mask_stages: Vec<MaskStage>,
    /// Waypoint order.
    pub order: Order,
    /// Least height of a burr above the fitted outline, pixels.
    pub min_burr_px: f64,
    /// A burr's rim must be this many times the background's median gradient; 0 keeps
    /// every burr.
    pub rim_evidence: f64,
    /// With Pix2Pix, run the network only where the closing fills this many mm^2; 0 runs
    /// it on every photo.
    pub pix2pix_min_fill_mm2: f64,
    /// The least IoU of the fitted template with the mask to plan from.
    pub min_template_iou: f64,
    /// Waypoint spacing along the path, mm.
    pub step_mm: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            segmenter: SegmenterKind::Model,
            reconstruct: ReconstructKind::Pix2pix,
            mask_stages: MaskStage::DEFAULT.to_vec(),
            order: Order::Contour,
            min_burr_px: 2.0,
            rim_evidence: RIM_EVIDENCE,
            pix2pix_min_fill_mm2: PIX2PIX_MIN_FILL_MM2,
            min_template_iou: 0.9,
            step_mm: 1.0,
        }
    }
}

impl PlannerConfig {
    /// A configuration file (TOML, every key optional: the rest keep their defaults).
    pub fn read(path: &Path) -> Result<Self, PlanError> {
        let bad = |msg: String| PlanError::File(format!("{}: {msg}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let cfg: Self = toml::from_str(&text).map_err(|e| bad(e.message().replace('\n', " ")))?;
        cfg.check().map_err(|e| bad(e.to_string()))?;
        Ok(cfg)
    }

    /// Refuses a setting out of its range, by the command-line flag that sets it.
    pub fn check(&self) -> Result<(), PlanError> {
        let bad = |msg: String| Err(PlanError::File(msg));
        if self.step_mm.is_nan() || self.step_mm <= 0.0 {
            return bad(format!("--step-mm must be positive, got {}", self.step_mm));
        }
        if !(0.0..=1.0).contains(&self.min_template_iou) {
            return bad(format!("--min-template-iou must be between 0 and 1, got {}", self.min_template_iou));
        }
        if self.min_burr_px.is_nan() || self.min_burr_px <= 0.0 {
            return bad(format!("--min-burr-px must be positive, got {}", self.min_burr_px));
        }
        if self.rim_evidence.is_nan() || self.rim_evidence < 0.0 {
            return bad(format!("--rim-evidence must be 0 or more, got {}", self.rim_evidence));
        }
        if self.pix2pix_min_fill_mm2.is_nan() || self.pix2pix_min_fill_mm2 < 0.0 {
            return bad(format!("--pix2pix-min-fill must be 0 or more, got {}", self.pix2pix_min_fill_mm2));
        }
        if let Some(dup) = self.mask_stages.iter().enumerate().find(|(i, s)| self.mask_stages[..*i].contains(s)) {
            return bad(format!("mask_stages names {:?} twice", dup.1));
        }
        Ok(())
    }

    /// The classic segmenter this configuration names (Otsu under a model or the truth,
    /// which replace it).
    pub fn classic_segmenter(&self) -> Segmenter {
        let name = match self.segmenter {
            SegmenterKind::Adaptive => "adaptive",
            SegmenterKind::Simple => "simple",
            SegmenterKind::Model | SegmenterKind::Otsu | SegmenterKind::Truth => "otsu",
        };
        Segmenter::from_name(name).unwrap_or(Segmenter::Otsu)
    }

    /// Sets `planner`'s stages and thresholds from this configuration. The models (a
    /// learned `planner.segmentation`, a Pix2Pix `planner.reconstruct`) are the caller's
    /// to load.
    pub fn apply(&self, planner: &mut Planner) {
        if self.segmenter != SegmenterKind::Model {
            planner.segmentation = crate::pipeline::Segmentation::Classic(self.classic_segmenter());
        }
        match self.reconstruct {
            ReconstructKind::None => planner.reconstruct = Reconstruct::None,
            ReconstructKind::Closing | ReconstructKind::Pix2pix => {}
        }
        planner.mask_stages = self.mask_stages.clone();
        planner.order = self.order;
        planner.step_mm = self.step_mm;
        planner.matching.min_iou = self.min_template_iou;
        planner.burrs.min_height_px = self.min_burr_px;
        planner.burrs.low_px = planner.burrs.low_px.min(self.min_burr_px / 2.0);
        planner.rim_evidence = (self.rim_evidence > 0.0).then_some(self.rim_evidence);
        planner.pix2pix_min_fill_mm2 = self.pix2pix_min_fill_mm2;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_sets_what_it_names_and_refuses_the_rest() {
        let dir = std::env::temp_dir().join(format!("sole-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("plan.toml");
        std::fs::write(&p, "segmenter = \"otsu\"\nmask_stages = [\"watershed\"]\nstep_mm = 2.0\n").unwrap();
        let cfg = PlannerConfig::read(&p).unwrap();
        let want = PlannerConfig {
            segmenter: SegmenterKind::Otsu,
            mask_stages: vec![MaskStage::Watershed],
            step_mm: 2.0,
            ..PlannerConfig::default()
        };
        assert_eq!(cfg, want);
        for (text, needle) in [
            ("stepmm = 2.0\n", "unknown field"),
            ("step_mm = -1.0\n", "--step-mm must be positive"),
            ("mask_stages = [\"shadow-band\", \"shadow-band\"]\n", "twice"),
            ("reconstruct = \"magic\"\n", "unknown variant"),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = PlannerConfig::read(&p).unwrap_err().to_string();
            assert!(e.contains("plan.toml") && e.contains(needle), "{text}: {e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_defaults_are_the_planners() {
        let mut p = Planner::new(Vec::new(), geom::Camera::default());
        let before = format!("{:?}", (&p.mask_stages, p.order, p.step_mm, p.rim_evidence, p.pix2pix_min_fill_mm2));
        PlannerConfig::default().apply(&mut p);
        let after = format!("{:?}", (&p.mask_stages, p.order, p.step_mm, p.rim_evidence, p.pix2pix_min_fill_mm2));
        assert_eq!(before, after);
        assert_eq!(p.matching.min_iou, 0.9);
    }
}
