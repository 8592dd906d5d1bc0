//! The command line.

use clap::{ArgGroup, Parser, ValueEnum};
use std::path::PathBuf;

/// Plans the deburring path of the sole in one top-view photo: ordered 6D tool poses in
/// the robot base frame.
///
/// `-h` gives a line an option, `--help` the whole of each.
#[derive(Debug, Parser)]
#[command(name = "plan", version, about)]
#[command(group(ArgGroup::new("input").required(true).multiple(true).args(["image", "images", "demo"])))]
pub struct Cli {
    /// A photo (PNG or JPEG) to plan; more than once, a batch.
    ///
    /// A top view of one sole on the working plane. Given more than once, a batch (see
    /// `--images`).
    #[arg(long, help_heading = "Input")]
    pub image: Vec<PathBuf>,
    /// A folder of photos to plan as a batch; --out is then a folder.
    ///
    /// Its `*.png`, `*.jpg` and `*.jpeg` files are planned across cores: `--out` is then a
    /// folder that gets `<name>.json` (or `.csv`, `.yaml`) for every photo and
    /// `summary.csv`, and `--overlay` a folder for `<name>.png`. A photo that fails does
    /// not stop the others; its row in the summary says why, and `plan` exits non-zero.
    #[arg(long, conflicts_with = "demo", help_heading = "Input")]
    pub images: Option<PathBuf>,
    /// Plan the bundled sample scene; writes plan.json and overlay.png here.
    #[arg(long, conflicts_with = "image", help_heading = "Input")]
    pub demo: bool,
    /// camera.json (default: the bundled camera gen-soles uses).
    #[arg(long, help_heading = "Input")]
    pub camera: Option<PathBuf>,
    /// The flange's pose when the photo was taken, for a camera on the flange.
    ///
    /// JSON `{"T": [[4x4]]}`, mm, the flange in the base frame, for a camera.json that
    /// gives T_flange_cam.
    #[arg(long, help_heading = "Input")]
    pub flange_pose: Option<PathBuf>,
    /// The trained models' folder (default: $SOLE_CHECKPOINTS, then checkpoints/).
    ///
    /// It holds `seg/`, `pix2pix/` and `orientation.json`. Default: `$SOLE_CHECKPOINTS`,
    /// else the first `checkpoints/` in the working directory, beside the binary, in the
    /// source tree it was built from.
    #[arg(long, help_heading = "Models")]
    pub checkpoints: Option<PathBuf>,
    /// The segmenter: the learned model (default) or a classic threshold.
    ///
    /// The model is that of `<checkpoints>/seg`, and an error where it is missing.
    #[arg(long, value_enum, help_heading = "Models")]
    pub segmenter: Option<SegmenterArg>,
    /// Restore the profile hidden by clamps: Pix2Pix (default), a closing or none.
    ///
    /// The Pix2Pix generator is that of `<checkpoints>/pix2pix` (an error where it is
    /// missing); the closing is a morphological closing with a disc of 25 mm.
    #[arg(long, value_enum, help_heading = "Models")]
    pub reconstruct: Option<ReconstructArg>,
    /// The tool's orientation R': a JSON file, or `fixed` (default: the learned one).
    ///
    /// JSON with "R": the tool's 3x3 rotation R' in the local frame [t, n, z'], as
    /// learn-orientation writes it (default: `<checkpoints>/orientation.json`, an error
    /// where it is missing), or `fixed`: half a turn about t, so the tool's z points
    /// down into the plane.
    #[arg(long, help_heading = "Models")]
    pub orientation: Option<PathBuf>,
    /// A folder of `<class>.png` template photos (default: the bundled classes).
    #[arg(long, help_heading = "Models")]
    pub templates: Option<PathBuf>,
    /// Move the outline to the sole's colour edge (watershed) or keep it (none).
    ///
    /// Move the segmented outline to the strongest colour edge within 10 px inside and
    /// 5 px outside it (a marker-controlled watershed: a soft shadow a threshold takes
    /// for sole is cut off at the sole's sharp edge), then set each outline pixel by
    /// the side its colour is nearer; or keep the segmentation as it is.
    #[arg(long, value_enum, default_value = "watershed", help_heading = "Stages")]
    pub edges: EdgesArg,
    /// Trim the band of drop shadow a fitted shadow model finds, or keep it.
    ///
    /// After the edges, cut off a band of the sole's drop shadow the mask keeps (a brown
    /// sole on wood, a grey one on a grey bench: no edge parts them) where a fitted
    /// shadow model says it is shadow; or keep the mask as it is.
    #[arg(long, value_enum, default_value = "trim", help_heading = "Stages")]
    pub shadow_band: BandArg,
    /// Trim the band along the outline of the plane's colour, or keep it.
    ///
    /// Last, cut off a band along the outline whose colour is the plane's (a shadow keeps
    /// the plane's chromaticity, a little off the sole's, where no edge and no shadow
    /// model parts them); or keep the mask as it is.
    #[arg(long, value_enum, default_value = "trim", help_heading = "Stages")]
    pub colour_band: BandArg,
    /// Least height of a burr above the fitted outline, pixels.
    ///
    /// Smaller bumps are segmentation noise at the default.
    #[arg(long, default_value_t = 2.0, help_heading = "Stages")]
    pub min_burr_px: f64,
    /// Drop a burr whose rim is a weaker edge than this (0 keeps every burr).
    ///
    /// Drop a burr whose outer rim is a weaker edge than this many times the
    /// background's median gradient (a bulge of the outline into a faint shadow); 0
    /// keeps every burr.
    #[arg(long, default_value_t = planner::pipeline::RIM_EVIDENCE, help_heading = "Stages")]
    pub rim_evidence: f64,
    /// Run Pix2Pix only where the closing fills this many mm^2 (0: always).
    ///
    /// With Pix2Pix, run the network only when the closing fills at least this many mm^2
    /// of the mask (a clamp's bite; a sole in full view has nothing for it to restore);
    /// 0 runs it on every photo.
    #[arg(long, default_value_t = planner::pipeline::PIX2PIX_MIN_FILL_MM2, help_heading = "Stages")]
    pub pix2pix_min_fill: f64,
    /// The least IoU of the fitted template with the mask to plan from.
    ///
    /// Below it the sole is of a type the templates lack, and `plan` refuses it.
    #[arg(long, default_value_t = 0.9, help_heading = "Stages")]
    pub min_template_iou: f64,
    /// Waypoint order: along the contour (default) or the paper's Alg. 2.
    #[arg(long, value_enum, default_value_t = OrderArg::Contour, help_heading = "Stages")]
    pub order: OrderArg,
    /// Waypoint spacing along the path, mm.
    #[arg(long, default_value_t = 1.0, help_heading = "Stages")]
    pub step_mm: f64,
    /// Write the plan here (default: standard output; a folder for a batch).
    ///
    /// For a batch, the folder of the plans and `summary.csv` (required). A symlink is
    /// followed; a FIFO or device is written through.
    #[arg(long, help_heading = "Output")]
    pub out: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Json, help_heading = "Output")]
    pub format: Format,
    /// Draw the mask, template, burrs, path and frames here (a folder for a batch).
    #[arg(long, help_heading = "Output")]
    pub overlay: Option<PathBuf>,
    /// Give the waypoints as flange poses instead of TCP poses.
    ///
    /// T_base_flange = T_base_tcp T_flange_tcp^-1, with the tool of `--tool`.
    #[arg(long, help_heading = "Output")]
    pub flange: bool,
    /// tool.json with T_flange_tcp (default: the bundled tool's).
    #[arg(long, help_heading = "Output")]
    pub tool: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long, short, help_heading = "Output")]
    pub quiet: bool,
}

/// `--segmenter`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SegmenterArg {
    /// The segmentation + keypoint network of `<checkpoints>/seg`.
    Model,
    /// Otsu's global threshold.
    Otsu,
    /// Local mean threshold.
    Adaptive,
    /// Fixed grey level 127.
    Simple,
}

/// `--format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// plan.json as DESIGN.md gives it.
    Json,
    /// One row a waypoint.
    Csv,
    /// A geometry_msgs/PoseArray in metres, frame base_link.
    RosYaml,
}

/// `--order`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum OrderArg {
    /// Clockwise along the fitted contour.
    Contour,
    /// Alg. 2 of the paper.
    Alg2,
}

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

/// `--reconstruct`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ReconstructArg {
    /// The pix2pix generator of `<checkpoints>/pix2pix`.
    Pix2pix,
    /// Closing with a disc of 25 mm.
    Closing,
    /// No reconstruction.
    None,
}

impl Format {
    /// The file extension of a plan in this format.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Json => "json",
            Self::Csv => "csv",
            Self::RosYaml => "yaml",
        }
    }
}
