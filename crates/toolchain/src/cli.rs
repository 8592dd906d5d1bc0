//! The command line, in one place.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

/// The sole deburring toolchain: synthetic data, training and evaluation.
#[derive(Debug, Parser)]
#[command(name = "toolchain", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Procedural top-view sole scenes with burrs, clamps and three lighting
    /// conditions, with COCO annotations, full masks, truth and templates.
    GenSoles(GenSolesArgs),
    /// The paper's Pix2Pix training pairs: sole masks with random white discs on their
    /// contour (occluded input A left, truth B right, pix2pix `aligned` layout).
    GenOcclusions(GenOcclusionsArgs),
    /// BlenderProc-style renders of the hand deburring tool in BOP format.
    RenderTool(RenderToolArgs),
    /// Synthetic expert demonstrations: the tool moving along a burr with a hidden true
    /// orientation.
    GenDemos(GenDemosArgs),
    /// Learns the tool orientation R' from demonstrations (eq. 6 and a quaternion mean).
    LearnOrientation(LearnOrientationArgs),
    /// Trains a model in Burn from a recipe (resumable with `--resume`).
    Train(TrainArgs),
    /// Scores the planner on a gen-soles split against its truth.
    Eval(Box<EvalArgs>),
    /// Tool poses of every image of a BOP split from the pose checkpoint, as BOP results.
    PredictPose(PredictPoseArgs),
    /// Adds a sole type: checks one photo of a deburred sole on white and stores it as
    /// the class's template.
    AddTemplate(AddTemplateArgs),
    /// Finishes a dataset generated in shards (`--shard I/N`): the COCO files of
    /// gen-soles, `pairs.jsonl` of gen-occlusions.
    MergeShards(MergeShardsArgs),
    /// What other tools made, into the toolchain's files: a reference PyTorch pix2pix
    /// generator (`torch.save(netG.state_dict())`) into a checkpoint folder, an OpenCV or
    /// ROS camera calibration into camera.json.
    #[command(subcommand)]
    Import(ImportArgs),
    /// A checkpoint's weights for other frameworks.
    Export(ExportArgs),
    /// Records the sha256 of each checkpoint folder's weights in its `config.json`
    /// (which `plan`, `eval` and `predict-pose` check at load), weights untouched: for a
    /// checkpoint made before checksums or whose weights you vouch for.
    Seal(SealArgs),
}

/// `seal`.
#[derive(Debug, Args)]
pub struct SealArgs {
    /// The checkpoint folders (each with `config.json` and `model.bpk`).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
}

/// `import`: what it reads.
#[derive(Debug, Subcommand)]
pub enum ImportArgs {
    /// A `UnetGenerator` of junyanz/pytorch-CycleGAN-and-pix2pix (BatchNorm; `unet_256`,
    /// `unet_128` or another depth and `ngf`, read from the file).
    Pix2pix(ImportPix2pixArgs),
    /// A camera calibration: OpenCV's `cv::FileStorage` YAML or XML (`camera_matrix`,
    /// `distortion_coefficients`: 4, 5 or 8) or ROS camera_info YAML, and optionally a
    /// hand-eye result (easy_handeye or easy_handeye2 YAML, metres) into camera.json.
    Camera(ImportCameraArgs),
    /// Labelled photos from a COCO instance file (CVAT, Label Studio, labelme2coco:
    /// polygons or RLE, any image size) into a training set for `train seg`: images at
    /// the network's size, `annotations/train.json` and `val.json`, camera.json.
    Coco(ImportCocoArgs),
}

/// `import coco`.
#[derive(Debug, Args)]
pub struct ImportCocoArgs {
    /// The folder the COCO file's `file_name`s are relative to (PNG or JPEG).
    #[arg(long)]
    pub images: PathBuf,
    /// The COCO instance file: one sole annotated an image, its category a sole class.
    #[arg(long)]
    pub annotations: PathBuf,
    /// The training set to write: `images/{train,val}/`, `annotations/{train,val}.json`,
    /// `camera.json`, `import.json` (each written image's source).
    #[arg(long)]
    pub out: PathBuf,
    /// The share of the images that goes to `val.json`, drawn with `--seed`.
    #[arg(long, default_value_t = 0.2)]
    pub val_frac: f64,
    /// Seeds the train/val draw.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The camera the photos are planned with, written as the set's camera.json; its
    /// size is the size each photo is brought to, scaled to fit and padded (default: the
    /// bundled sample camera, 640x480, the shipped network's input).
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Maps a category of the file to a sole class (`--category "Women's sole=women"`,
    /// repeatable); other categories map to the class of their name.
    #[arg(long = "category", value_name = "NAME=CLASS")]
    pub rename: Vec<String>,
    /// Replace a folder already at `--out`.
    #[arg(long)]
    pub overwrite: bool,
}

/// `import pix2pix`.
#[derive(Debug, Args)]
pub struct ImportPix2pixArgs {
    /// The `.pth` state_dict (`latest_net_G.pth` in the reference's checkpoints).
    #[arg(long)]
    pub pth: PathBuf,
    /// The checkpoint folder to write (model.bpk, config.json, source.json).
    #[arg(long)]
    pub out: PathBuf,
    /// The side the generator works at (default: 2^depth, 256 for unet_256).
    #[arg(long)]
    pub size: Option<usize>,
    /// Replace a checkpoint already in `--out`.
    #[arg(long)]
    pub overwrite: bool,
}

/// `import camera`.
#[derive(Debug, Args)]
pub struct ImportCameraArgs {
    /// The calibration file (OpenCV YAML/XML or ROS camera_info YAML).
    #[arg(long = "from")]
    pub from: PathBuf,
    /// A hand-eye calibration (easy_handeye's `eye_on_hand` + `transformation`, or
    /// easy_handeye2's `calibration_type` + `transform`): eye in hand gives
    /// `T_flange_cam`, eye on base `T_base_cam` and the plane distance `z_c_mm`.
    #[arg(long)]
    pub hand_eye: Option<PathBuf>,
    /// The camera.json whose extrinsics and `z_c_mm` are kept where the hand-eye result
    /// does not give them (default: the bundled sample camera, 400 mm over the plane).
    #[arg(long)]
    pub base: Option<PathBuf>,
    /// The camera.json to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace a file already at `--out`.
    #[arg(long)]
    pub overwrite: bool,
}

/// The formats `export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// safetensors, tensor names as the module paths.
    Safetensors,
}

/// `export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The format.
    pub format: ExportFormat,
    /// A checkpoint folder (`checkpoints/seg`, `checkpoints/pix2pix`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Options common to long-running commands.
#[derive(Debug, Args)]
pub struct Common {
    /// No progress bar and no summary line.
    #[arg(long, short)]
    pub quiet: bool,
}

/// What follows the pose network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PoseRefine {
    /// The pose refined on the silhouette of the tool's handle and shaft (its depth,
    /// position along the axis and tilt; `geom::tool::silhouette`).
    #[default]
    Silhouette,
    /// The same with the tool pointing away from the camera, its tip below its handle (a
    /// tool at work on a sole the camera looks down at; `learn-orientation`'s default).
    SilhouetteDown,
    /// The network's pose as it is.
    None,
}

impl From<PoseRefine> for planner::pose::Refine {
    fn from(r: PoseRefine) -> Self {
        match r {
            PoseRefine::Silhouette => Self::Silhouette,
            PoseRefine::SilhouetteDown => Self::SilhouetteDown,
            PoseRefine::None => Self::None,
        }
    }
}

/// Where `learn-orientation` reads the roll about the handle's axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum RollFrom {
    /// The hook's shape on the frame's foreground against the video's `sole.png` (the
    /// still camera's view without the tool; `geom::tool::roll`).
    #[default]
    Foreground,
    /// The pose model's own roll.
    Model,
}

/// Where `learn-orientation` puts the blade's tip, with the pose model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PinTip {
    /// On the sole: where the camera ray through the tip's image meets the plane of the
    /// waypoints (the expert is cutting the burr), the tool then turned about it to fit
    /// the whole handle to the foreground (`geom::tool::roll::pin`; needs `--roll foreground`).
    #[default]
    Plane,
    /// Where the pose model (and its refinements) put it.
    None,
}

/// The tool pose inference chain after the network, shared by `predict-pose` and
/// `eval --metric add-s --checkpoint`.
#[derive(Debug, Args)]
pub struct PoseChainArgs {
    /// What follows the network.
    #[arg(long, value_enum, default_value_t)]
    pub refine: PoseRefine,
    /// The tilt reader after the silhouette refinement (`toolchain train tilt`): a
    /// checkpoint folder, or none; default: `tilt` beside the pose checkpoint (as
    /// checkpoints/tilt beside checkpoints/pose), when there is one.
    #[arg(long)]
    pub tilt: Option<String>,
    /// With --refine silhouette: the verifier that judges the starts' refined poses beside
    /// their fit (`toolchain train tilt --recipe recipes/verify-cpu.toml`): a checkpoint
    /// folder, or none; default: `verify` beside the pose checkpoint, when there is one.
    #[arg(long)]
    pub verify: Option<String>,
    /// With --refine silhouette: where the first start's refinement fits poorly, the
    /// later passes and the refinement also run from up to this many of the first
    /// pass's best cells (30 px apart), keeping the best fit (default 6); 1 follows the best
    /// cell alone.
    #[arg(long, default_value_t = planner::pose::STARTS, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub starts: u32,
}

impl PoseChainArgs {
    /// The chain these flags name after the pose checkpoint `checkpoint`.
    pub fn resolve(&self, checkpoint: &std::path::Path) -> planner::pose::Chain {
        planner::pose::Chain::beside(
            checkpoint,
            self.refine.into(),
            (self.tilt.as_deref(), self.verify.as_deref()),
            self.starts,
        )
    }
}

/// `predict-pose`.
#[derive(Debug, Args)]
pub struct PredictPoseArgs {
    /// The pose checkpoint folder (default: `pose/` of the checkpoints folder `plan`
    /// finds: `$SOLE_CHECKPOINTS`, else the first `checkpoints/` in the working
    /// directory, beside the binary, in the source tree).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// A render-tool (BOP) dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// The split folder (train_pbr, val or test).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// The pose results (a JSON list of {scene_id, im_id, obj_id, score, R, t}).
    #[arg(long)]
    pub out: PathBuf,
    /// The same as BOP19 CSV for bop_toolkit.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// The inference chain after the network.
    #[command(flatten)]
    pub chain: PoseChainArgs,
    /// With --refine silhouette: every start's refined pose (all --starts of them, each
    /// with its fit score, and the verifier's logit where there is one), before the tilt
    /// reader: the hypotheses a verifier learns to choose among (`[verify] starts` of
    /// `train tilt`). One result per start, not per image.
    #[arg(long)]
    pub all_starts: bool,
    /// Only the first this many images of the split.
    #[arg(long)]
    pub limit: Option<usize>,
    #[command(flatten)]
    pub common: Common,
}

/// The models `train` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainModel {
    /// The segmentation + keypoint network (gen-soles data).
    Seg,
    /// The occluded-profile reconstructor (gen-occlusions pairs).
    Pix2pix,
    /// The tool pose network (render-tool BOP renders).
    Pose,
    /// The tilt reader that follows the pose network and its silhouette refinement
    /// (render-tool BOP renders).
    Tilt,
}

/// `train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Which model.
    pub model: TrainModel,
    /// The data folder (default: the recipe's `data.dir`).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The recipe (`recipes/<model>-<scale>.toml`).
    #[arg(long)]
    pub recipe: PathBuf,
    /// The inference checkpoint folder written at the end.
    #[arg(long)]
    pub out: PathBuf,
    /// Where resumable checkpoints go (`<runs>/<model>/`).
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Continue the run in `<runs>/<model>/` from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Replace a run already in `<runs>/<model>/` and a checkpoint already in `--out`.
    #[arg(long, conflicts_with = "resume")]
    pub overwrite: bool,
    /// Stop (with a checkpoint) once this many steps are done in all; `--resume` goes on.
    #[arg(long)]
    pub stop_after: Option<usize>,
    /// The Burn backend: flex (pure-Rust CPU, always built), or cuda, wgpu, tch where the
    /// binary was built with that cargo feature (`cargo build --release -p toolchain
    /// --features cuda`).
    #[arg(long, default_value = "flex")]
    pub device: String,
    #[command(flatten)]
    pub common: Common,
}

/// `gen-soles`.
#[derive(Debug, Args)]
pub struct GenSolesArgs {
    /// Output folder: new, empty, or holding this same dataset (shards, re-runs).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of scenes (split 80/10/10; a test scene gives three images).
    #[arg(long, default_value_t = 1000)]
    pub n: u64,
    /// Seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Write only shard I of N (I from 0), for job arrays; then run merge-shards.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// A camera.json (fixed camera) to use instead of the default RealSense one.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// A world recipe (recipes/world-*.toml): the appearance model and its ranges; the
    /// default world without it. The geometry and truth of a seed are the same in every world.
    #[arg(long, value_name = "FILE")]
    pub world: Option<PathBuf>,
    #[command(flatten)]
    pub common: Common,
}

/// `gen-occlusions`.
#[derive(Debug, Args)]
pub struct GenOcclusionsArgs {
    /// Output folder: new, empty, or holding this same dataset.
    #[arg(long)]
    pub out: PathBuf,
    /// Base sole masks drawn from the procedural generator (ignored with --masks).
    #[arg(long, default_value_t = 10)]
    pub n_masks: usize,
    /// Ground truths (random rotation and translation) per base mask.
    #[arg(long, default_value_t = 25)]
    pub n_gt: usize,
    /// Occluded images per ground truth.
    #[arg(long, default_value_t = 40)]
    pub per_gt: usize,
    /// Side S of the square masks; pairs are 2S x S.
    #[arg(long, default_value_t = 256)]
    pub size: u32,
    /// Disc radius range in pixels at S = 256 (scaled with --size).
    #[arg(long, default_value = "10..30", value_name = "MIN..MAX")]
    pub radius: String,
    /// Discs per occluded image.
    #[arg(long, default_value = "1..4", value_name = "MIN..MAX")]
    pub discs: String,
    /// Share of the pairs in val (exactly round(val-frac x total), seeded shuffle).
    #[arg(long, default_value_t = 0.2)]
    pub val_frac: f64,
    /// Move each disc centre off its contour pixel, in a random direction, by up to this
    /// share of its radius (0: the paper's recipe, centred on the contour; clamps in a
    /// real cell sit off the outline, see recipes/pix2pix-cpu.toml).
    #[arg(long, default_value_t = 0.0)]
    pub offset: f64,
    /// Base masks from binary PNGs (sole 255 on 0), e.g. gen-soles' masks/<split>/.
    #[arg(long)]
    pub masks: Option<PathBuf>,
    /// Seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Write only shard I of N (I from 0); then run merge-shards.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    #[command(flatten)]
    pub common: Common,
}

/// `merge-shards`.
#[derive(Debug, Args)]
pub struct MergeShardsArgs {
    /// The dataset folder the shards wrote into.
    pub dir: PathBuf,
}

/// `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// segm-iou (Table II), burrs (precision, recall, pixel IoU), path-error (Table III),
    /// or add-s (pose results on a render-tool BOP dataset).
    #[arg(long)]
    pub metric: String,
    /// Demonstrations (gen-demos) to score a learned orientation against (orientation).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// The learned orientation to score (orientation).
    #[arg(long)]
    pub orientation: Option<PathBuf>,
    /// Pose results to score with add-s: a JSON list of {scene_id, im_id, obj_id, score,
    /// R (9, row-major), t (mm)}.
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// add-s: ground-truth instances less visible than this share (scene_gt_info.json)
    /// are not targets, as bop_toolkit's `visib_gt_min`; 0 scores every one.
    #[arg(long, default_value_t = eval::VISIB_GT_MIN)]
    pub visib_gt_min: f64,
    /// add-s with --checkpoint: the pose inference chain, as predict-pose's.
    #[command(flatten)]
    pub chain: PoseChainArgs,
    /// A gen-soles dataset (a render-tool dataset for add-s; not for orientation).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The split: the images annotations/<split>.json lists.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// The folder of the trained models (`seg/`, `pix2pix/`, `pose/`); default, as
    /// `plan`'s: `$SOLE_CHECKPOINTS`, else the first `checkpoints/` in the working
    /// directory, beside the binary, in the source tree.
    #[arg(long)]
    pub checkpoints: Option<PathBuf>,
    /// The folder of the model the metric concerns, overriding `<checkpoints>/<model>`:
    /// pix2pix for recon-ap, seg for the others.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// segm-ap: write the predictions as COCO results (for pycocotools' COCOeval);
    /// recon-ap: a folder for the reconstructed masks (`<image id>.png`).
    #[arg(long)]
    pub predictions_out: Option<PathBuf>,
    /// The planner's stages and thresholds, as `plan`'s (segm-iou, segm-ap, recon-ap,
    /// burrs, path-error).
    #[command(flatten)]
    pub planner: planner::cli::PlannerArgs,
    /// Templates (default: the dataset's templates/).
    #[arg(long)]
    pub templates: Option<PathBuf>,
    /// Only images under this lighting: standard, brighter or darker.
    #[arg(long)]
    pub lighting: Option<String>,
    /// Only scenes with or without clamps: with, without.
    #[arg(long)]
    pub clamps: Option<String>,
    /// Also write {"metric", "value", "n", "by"} here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `add-template`.
#[derive(Debug, Args)]
pub struct AddTemplateArgs {
    /// The photo: one deburred sole on a white background, toe to the right (PNG).
    #[arg(long)]
    pub image: PathBuf,
    /// The class name (the template is stored as <class>.png).
    #[arg(long)]
    pub class: String,
    /// The templates folder (plan --templates DIR).
    #[arg(long)]
    pub templates: PathBuf,
}

/// `render-tool`.
#[derive(Debug, Args)]
pub struct RenderToolArgs {
    /// Output folder: new, empty, or holding this same dataset.
    #[arg(long)]
    pub out: PathBuf,
    /// Frames in all, split 80/10/10 into train_pbr, val and test.
    #[arg(long, default_value_t = 10000)]
    pub n: u64,
    /// Seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Image size WxH (the camera's intrinsics scale with it).
    #[arg(long, default_value = "640x480")]
    pub size: String,
    /// A camera.json whose intrinsics and size to use (instead of the default camera and
    /// --size).
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Write only shard I of N (whole scene folders).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    #[command(flatten)]
    pub common: Common,
}

/// `gen-demos`.
#[derive(Debug, Args)]
pub struct GenDemosArgs {
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Videos (one burr path each).
    #[arg(long, default_value_t = 3)]
    pub videos: u32,
    /// Frames a video.
    #[arg(long, default_value_t = 116)]
    pub frames: u32,
    /// Seed: the hidden orientation and everything else flow from it.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    #[command(flatten)]
    pub common: Common,
}

/// `learn-orientation`.
#[derive(Debug, Args)]
pub struct LearnOrientationArgs {
    /// Demonstrations (gen-demos layout).
    #[arg(long)]
    pub demos: PathBuf,
    /// Tool poses: `truth` (the demonstrations' true poses) or a pose-results JSON
    /// (scene_id = video index, im_id = frame); without it, the pose model of `--pose`
    /// reads every frame.
    #[arg(long)]
    pub poses: Option<String>,
    /// The pose checkpoint that reads the frames when `--poses` is not given (default:
    /// `pose/` of the checkpoints folder).
    #[arg(long)]
    pub pose: Option<PathBuf>,
    /// The vision module's trained models (`seg/`, `pix2pix/`), found as `plan`'s
    /// (`$SOLE_CHECKPOINTS`, else the first `checkpoints/` in the working directory,
    /// beside the binary, in the source tree); a missing model is an error.
    #[arg(long)]
    pub checkpoints: Option<PathBuf>,
    /// What follows the pose network: by default the silhouette refinement with the tool
    /// pointing down, away from the camera, as it does deburring a sole under it.
    #[arg(long, value_enum, default_value_t = PoseRefine::SilhouetteDown)]
    pub refine: PoseRefine,
    /// Where the roll about the handle's axis comes from, with the pose model.
    #[arg(long, value_enum, default_value_t)]
    pub roll: RollFrom,
    /// Where the blade's tip is, with the pose model.
    #[arg(long, value_enum, default_value_t)]
    pub pin: PinTip,
    /// Frames whose pose scores below this (the pose model's objectness) are rejected.
    #[arg(long, default_value_t = 0.0)]
    pub min_score: f64,
    /// Where to write R'.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the pose model's poses of every frame as BOP results (scene_id = video
    /// index, im_id = frame), which `--poses` reads back.
    #[arg(long)]
    pub poses_out: Option<PathBuf>,
    /// Frames whose TCP is farther than this from every waypoint are rejected, mm.
    #[arg(long, default_value_t = 15.0)]
    pub max_dist_mm: f64,
    /// Frames whose local orientation is farther than this from the consensus (the
    /// orientation the most frames agree with) are rejected as outliers, degrees; 180
    /// keeps every frame that passed the other gates.
    #[arg(long, default_value_t = 20.0)]
    pub gate_deg: f64,
}
