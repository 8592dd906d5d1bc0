//! The command line.

use clap::{Parser, ValueEnum};
use std::path::PathBuf;

/// Plans the deburring path of the sole in one top-view photo: ordered 6D tool poses in
/// the robot base frame.
#[derive(Debug, Parser)]
#[command(name = "plan", version, about)]
pub struct Cli {
    /// The photo (PNG or JPEG), top view of one sole on the working plane. Given more
    /// than once, a batch (see `--images`).
    #[arg(long, required_unless_present_any = ["demo", "images"])]
    pub image: Vec<PathBuf>,
    /// A folder of photos (`*.png`, `*.jpg`, `*.jpeg`) to plan as a batch across cores:
    /// `--out` is then a folder that gets `<name>.json` (or `.csv`, `.yaml`) for every
    /// photo and `summary.csv`, and `--overlay` a folder for `<name>.png`. A photo that
    /// fails does not stop the others; its row in the summary says why, and `plan`
    /// exits non-zero.
    #[arg(long, conflicts_with = "demo")]
    pub images: Option<PathBuf>,
    /// Plan the bundled sample scene; writes plan.json and overlay.png here.
    #[arg(long, conflicts_with = "image")]
    pub demo: bool,
    /// The segmenter: the learned model (default when `<checkpoints>/seg` holds one) or
    /// a classic threshold (the default otherwise: Otsu).
    #[arg(long, value_enum)]
    pub segmenter: Option<SegmenterArg>,
    /// The folder of the trained models (`seg/`, ...); default: `checkpoints/` in the
    /// working directory, else the one of the source tree the binary was built from.
    #[arg(long)]
    pub checkpoints: Option<PathBuf>,
    /// Restore the profile hidden by clamps before the match: the Pix2Pix generator of
    /// `<checkpoints>/pix2pix` (the default where it is there), a morphological closing
    /// (the default otherwise) or none.
    #[arg(long, value_enum)]
    pub reconstruct: Option<ReconstructArg>,
    /// Move the segmented outline to the strongest colour edge within 10 px inside and
    /// 5 px outside it (a marker-controlled watershed: a soft shadow a threshold takes
    /// for sole is cut off at the sole's sharp edge), then set each outline pixel by
    /// the side its colour is nearer; or keep the segmentation as it is.
    #[arg(long, value_enum, default_value = "watershed")]
    pub edges: EdgesArg,
    /// After the edges, cut off a band of the sole's drop shadow the mask keeps (a brown
    /// sole on wood, a grey one on a grey bench: no edge parts them) where a fitted
    /// shadow model says it is shadow; or keep the mask as it is.
    #[arg(long, value_enum, default_value = "trim")]
    pub shadow_band: BandArg,
    /// Last, cut off a band along the outline whose colour is the plane's (a shadow keeps
    /// the plane's chromaticity, a little off the sole's, where no edge and no shadow
    /// model parts them); or keep the mask as it is.
    #[arg(long, value_enum, default_value = "trim")]
    pub colour_band: BandArg,
    /// A folder of `<class>.png` template photos (default: the bundled gen-soles classes).
    #[arg(long)]
    pub templates: Option<PathBuf>,
    /// camera.json (default: the bundled camera gen-soles uses).
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// The flange's pose in the base frame when the photo was taken (JSON
    /// `{"T": [[4x4]]}`, mm), for a camera.json that gives T_flange_cam.
    #[arg(long)]
    pub flange_pose: Option<PathBuf>,
    /// Give the waypoints as flange poses (T_base_flange = T_base_tcp T_flange_tcp^-1)
    /// instead of TCP poses.
    #[arg(long)]
    pub flange: bool,
    /// tool.json with T_flange_tcp (default: the bundled tool's).
    #[arg(long)]
    pub tool: Option<PathBuf>,
    /// Write the plan here (default: standard output); for a batch, the folder of the
    /// plans and `summary.csv` (required).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Json)]
    pub format: Format,
    /// Draw the mask, the fitted template, the burrs, the path and some frames here (for
    /// a batch, a folder).
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Waypoint order: along the contour (default) or the paper's Alg. 2.
    #[arg(long, value_enum, default_value_t = OrderArg::Contour)]
    pub order: OrderArg,
    /// Least height of a burr above the fitted outline, pixels (smaller bumps are
    /// segmentation noise at the default).
    #[arg(long, default_value_t = 2.0)]
    pub min_burr_px: f64,
    /// Drop a burr whose outer rim is a weaker edge than this many times the
    /// background's median gradient (a bulge of the outline into a faint shadow); 0
    /// keeps every burr.
    #[arg(long, default_value_t = planner::pipeline::RIM_EVIDENCE)]
    pub rim_evidence: f64,
    /// With Pix2Pix, run the network only when the closing fills at least this many mm^2
    /// of the mask (a clamp's bite; a sole in full view has nothing for it to restore);
    /// 0 runs it on every photo.
    #[arg(long, default_value_t = planner::pipeline::PIX2PIX_MIN_FILL_MM2)]
    pub pix2pix_min_fill: f64,
    /// The least IoU of the fitted template with the sole's mask to plan from: below
    /// it the sole is of a type the templates lack, and `plan` refuses it.
    #[arg(long, default_value_t = 0.9)]
    pub min_template_iou: f64,
    /// Waypoint spacing along the path, mm.
    #[arg(long, default_value_t = 1.0)]
    pub step_mm: f64,
    /// JSON with "R": the tool's 3x3 rotation R' in the local frame [t, n, z'], as
    /// learn-orientation writes it (default: <checkpoints>/orientation.json when it exists,
    /// else half a turn about t, so the tool's z points down into the plane).
    #[arg(long)]
    pub orientation: Option<PathBuf>,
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
