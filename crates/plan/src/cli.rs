//! The command line.

use clap::{ArgGroup, Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// Plans the deburring path of the sole in one top-view photo: ordered 6D tool poses in
/// the robot base frame.
///
/// `-h` gives a line an option, `--help` the whole of each.
#[derive(Debug, Parser)]
#[command(name = "plan", version, about, subcommand_negates_reqs = true, args_conflicts_with_subcommands = true)]
#[command(group(ArgGroup::new("input").required(true).multiple(true).args(["image", "images", "demo"])))]
pub struct Cli {
    /// `plan serve`: the planner as an HTTP service.
    #[command(subcommand)]
    pub command: Option<Command>,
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
    /// The camera, the models, the stages and the output's form (shared with `plan serve`).
    #[command(flatten)]
    pub setup: Setup,
    /// Write the plan here (default: standard output; a folder for a batch).
    ///
    /// For a batch, the folder of the plans and `summary.csv` (required). A symlink is
    /// followed; a FIFO or device is written through.
    #[arg(long, help_heading = "Output")]
    pub out: Option<PathBuf>,
    /// Draw the mask, template, burrs, path and frames here (a folder for a batch).
    #[arg(long, help_heading = "Output")]
    pub overlay: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long, short, help_heading = "Output")]
    pub quiet: bool,
}

/// What a plan is made with and how it is written: `plan` and `plan serve` alike.
#[derive(Debug, Args)]
pub struct Setup {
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
    /// The stages and their thresholds (shared with `toolchain eval`).
    #[command(flatten)]
    pub planner: planner::cli::PlannerArgs,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Json, help_heading = "Output")]
    pub format: Format,
    /// Give the waypoints as flange poses instead of TCP poses.
    ///
    /// T_base_flange = T_base_tcp T_flange_tcp^-1, with the tool of `--tool`.
    #[arg(long, help_heading = "Output")]
    pub flange: bool,
    /// tool.json with T_flange_tcp (default: the bundled tool's).
    #[arg(long, help_heading = "Output")]
    pub tool: Option<PathBuf>,
}

/// `plan`'s subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve plans over HTTP to a cell controller: models loaded once, `POST /plan` with a
    /// photo, `GET /health`.
    ///
    /// `POST /plan` takes a PNG or JPEG body and answers what `plan --out` writes (JSON,
    /// CSV or ROS YAML by `--format`, or `?format=`), `?name=` naming the photo in the plan
    /// and in messages, `?flange_pose=` 16 numbers (row-major 4x4, mm) for a camera on the
    /// flange. A bad photo (400), a body over `--max-body` (413) or a refused sole (422)
    /// answers `{"error": "<plan's one-line message>"}` and the service goes on. SIGTERM
    /// or Ctrl-C stops it once the requests in flight are answered.
    Serve(ServeArgs),
}

/// `plan serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// The address to listen on (`0.0.0.0:7878` for every interface; port 0 picks one).
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub listen: String,
    /// The largest request body accepted, bytes.
    #[arg(long, default_value_t = 32 << 20)]
    pub max_body: usize,
    /// The camera, the models, the stages and the output's form.
    #[command(flatten)]
    pub setup: Setup,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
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
