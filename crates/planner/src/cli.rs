//! The planner's flags, one clap argument group that `plan` and `toolchain eval` both
//! flatten into their command lines: `--config plan.toml`, then each flag over it, then
//! [`PlannerConfig`]'s defaults.

use crate::PlanError;
use crate::config::{PlannerConfig, ReconstructKind, SegmenterKind};
use crate::path::Order;
use crate::pipeline::MaskStage;
use clap::{Args, ValueEnum};
use std::path::PathBuf;

/// `--edges`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EdgesArg {
    /// Marker-controlled watershed on the colour gradient.
    Watershed,
    /// The segmentation as it is.
    None,
}

/// `--shadow-band` and `--colour-band`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BandArg {
    /// Trim the band where the shadow model (or the colour) says so.
    Trim,
    /// Keep the mask as it is.
    Keep,
}

/// The planner's stages and thresholds on the command line.
#[derive(Debug, Clone, Default, Args)]
pub struct PlannerArgs {
    /// A planner configuration (TOML: segmenter, reconstruct, mask_stages, order,
    /// min_burr_px, rim_evidence, pix2pix_min_fill_mm2, min_template_iou, step_mm); the
    /// flags below override it.
    #[arg(long, help_heading = "Stages")]
    pub config: Option<PathBuf>,
    /// The segmenter: the learned model (default) or a classic threshold.
    ///
    /// The model is that of `<checkpoints>/seg`, and an error where it is missing;
    /// `truth` (eval only) plans from the true visible masks.
    #[arg(long, value_enum, help_heading = "Models")]
    pub segmenter: Option<SegmenterKind>,
    /// Restore the profile hidden by clamps: Pix2Pix (default), a closing or none.
    ///
    /// The Pix2Pix generator is that of `<checkpoints>/pix2pix` (an error where it is
    /// missing); the closing is a morphological closing with a disc of 25 mm.
    #[arg(long, value_enum, help_heading = "Models")]
    pub reconstruct: Option<ReconstructKind>,
    /// Move the outline to the sole's colour edge (watershed, default) or keep it.
    ///
    /// Move the segmented outline to the strongest colour edge within 10 px inside and
    /// 5 px outside it (a marker-controlled watershed: a soft shadow a threshold takes
    /// for sole is cut off at the sole's sharp edge), then set each outline pixel by
    /// the side its colour is nearer; or keep the segmentation as it is.
    #[arg(long, value_enum, help_heading = "Stages")]
    pub edges: Option<EdgesArg>,
    /// Trim the band of drop shadow a fitted shadow model finds, or keep it (default).
    ///
    /// After the edges, cut off a band of the sole's drop shadow the mask keeps (a brown
    /// sole on wood, a grey one on a grey bench: no edge parts them) where a fitted
    /// shadow model says it is shadow; or keep the mask as it is.
    #[arg(long, value_enum, help_heading = "Stages")]
    pub shadow_band: Option<BandArg>,
    /// Trim the band along the outline of the plane's colour, or keep it (default).
    ///
    /// Last, cut off a band along the outline whose colour is the plane's (a shadow keeps
    /// the plane's chromaticity, a little off the sole's, where no edge and no shadow
    /// model parts them); or keep the mask as it is.
    #[arg(long, value_enum, help_heading = "Stages")]
    pub colour_band: Option<BandArg>,
    /// Waypoint order: along the contour (default) or the paper's Alg. 2.
    #[arg(long, value_enum, help_heading = "Stages")]
    pub order: Option<Order>,
    /// Least height of a burr above the fitted outline, pixels (default 2).
    ///
    /// Smaller bumps are segmentation noise at the default.
    #[arg(long, help_heading = "Stages")]
    pub min_burr_px: Option<f64>,
    /// Drop a burr whose rim is a weaker edge than this (default 2; 0 keeps every burr).
    ///
    /// Drop a burr whose outer rim is a weaker edge than this many times the
    /// background's median gradient (a bulge of the outline into a faint shadow); 0
    /// keeps every burr.
    #[arg(long, help_heading = "Stages")]
    pub rim_evidence: Option<f64>,
    /// Run Pix2Pix only where the closing fills this many mm^2 (default 40; 0: always).
    ///
    /// With Pix2Pix, run the network only when the closing fills at least this many mm^2
    /// of the mask (a clamp's bite; a sole in full view has nothing for it to restore);
    /// 0 runs it on every photo.
    #[arg(long, help_heading = "Stages")]
    pub pix2pix_min_fill: Option<f64>,
    /// The least IoU of the fitted template with the mask to plan from (default 0.9).
    ///
    /// Below it the sole is of a type the templates lack, and the photo is refused.
    #[arg(long, help_heading = "Stages")]
    pub min_template_iou: Option<f64>,
    /// Waypoint spacing along the path, mm (default 1).
    #[arg(long, help_heading = "Stages")]
    pub step_mm: Option<f64>,
}

impl PlannerArgs {
    /// The configuration: `--config`'s file (or the defaults), each flag given over it,
    /// checked.
    pub fn config(&self) -> Result<PlannerConfig, PlanError> {
        let mut c = match &self.config {
            Some(p) => PlannerConfig::read(p)?,
            None => PlannerConfig::default(),
        };
        let mut set = |stage: MaskStage, on: Option<bool>| match on {
            Some(true) if !c.mask_stages.contains(&stage) => {
                // Where the default order puts it among the stages kept.
                let rank = |s: &MaskStage| MaskStage::ALL.iter().position(|a| a == s);
                let at = c.mask_stages.iter().position(|s| rank(s) > rank(&stage)).unwrap_or(c.mask_stages.len());
                c.mask_stages.insert(at, stage);
            }
            Some(false) => c.mask_stages.retain(|s| *s != stage),
            _ => {}
        };
        set(MaskStage::Watershed, self.edges.map(|e| e == EdgesArg::Watershed));
        set(MaskStage::ShadowBand, self.shadow_band.map(|b| b == BandArg::Trim));
        set(MaskStage::ColourBand, self.colour_band.map(|b| b == BandArg::Trim));
        if let Some(v) = self.segmenter {
            c.segmenter = v;
        }
        if let Some(v) = self.reconstruct {
            c.reconstruct = v;
        }
        if let Some(v) = self.order {
            c.order = v;
        }
        for (field, flag) in [
            (&mut c.min_burr_px, self.min_burr_px),
            (&mut c.rim_evidence, self.rim_evidence),
            (&mut c.pix2pix_min_fill_mm2, self.pix2pix_min_fill),
            (&mut c.min_template_iou, self.min_template_iou),
            (&mut c.step_mm, self.step_mm),
        ] {
            if let Some(v) = flag {
                *field = v;
            }
        }
        c.check()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_edit_the_stage_list_and_override_the_defaults() {
        let none = PlannerArgs::default().config().unwrap();
        assert_eq!(none, PlannerConfig::default());
        assert_eq!(none.mask_stages, vec![MaskStage::Watershed]);
        let trim = PlannerArgs { colour_band: Some(BandArg::Trim), ..Default::default() }.config().unwrap();
        assert_eq!(trim.mask_stages, vec![MaskStage::Watershed, MaskStage::ColourBand]);
        let both =
            PlannerArgs { colour_band: Some(BandArg::Trim), shadow_band: Some(BandArg::Trim), ..Default::default() };
        let all = both.config().unwrap().mask_stages;
        assert_eq!(all, MaskStage::ALL.to_vec(), "a stage named goes to its place in the order");
        let bare = PlannerArgs {
            edges: Some(EdgesArg::None),
            shadow_band: Some(BandArg::Keep),
            colour_band: Some(BandArg::Keep),
            step_mm: Some(2.5),
            ..Default::default()
        }
        .config()
        .unwrap();
        assert!(bare.mask_stages.is_empty());
        assert_eq!(bare.step_mm, 2.5);
        let e = PlannerArgs { min_template_iou: Some(1.5), ..Default::default() }.config().unwrap_err();
        assert!(e.to_string().contains("--min-template-iou must be between 0 and 1"), "{e}");
    }
}
