//! What the pose probes in `examples/` share (`mod probe;`): the commands' chain in plain
//! Rust, their command line, and a recipe's network from a weights file. Panics on bad
//! input: these are measurements, not commands.
#![allow(dead_code)]

use burn::module::Module;
use burn::tensor::Device;
use models::pose::{PoseConfig, PoseNet};
use std::path::Path;
use train::TrainError;
use train::pose::{Object, PoseRecipe, config_of};

/// The commands' pose chain in plain Rust, for the probes in `examples/`: the pose
/// checkpoint's network, the tilt reader's and, where the environment's `VERIFY` names
/// one, the verifier's (`planner::pose::MultiStart`). Panics on a bad folder (a probe).
pub struct ProbeChain {
    /// The pose network.
    pub pose: (PoseConfig, models::pose::PoseCpu),
    /// The tilt reader.
    pub tilt: (models::tilt::TiltConfig, models::tilt::TiltCpu),
    /// The verifier `$VERIFY` names, if any.
    pub verifier: Option<(models::tilt::TiltConfig, models::tilt::TiltCpu)>,
}

impl ProbeChain {
    /// Loads `pose` and `tilt` (checkpoint folders) and `$VERIFY` on `device`.
    pub fn load(pose: &Path, tilt: &Path, device: &Device) -> Self {
        let (pcfg, pnet) = models::checkpoint::load_pose(pose, device).expect("pose");
        let tilt_cpu = |d: &Path| models::checkpoint::load_tilt_cpu(d, device).expect("tilt reader or verifier");
        Self {
            pose: (pcfg, pnet.to_cpu().expect("plain pose network")),
            tilt: tilt_cpu(tilt),
            verifier: std::env::var("VERIFY").ok().map(|d| tilt_cpu(Path::new(&d))),
        }
    }
}

/// The command line the chain's probes share: `POSE_DIR TILT_DIR BOP_DIR [SPLIT [N
/// [MORE...]]]`, the chain loaded ([`ProbeChain`]). Panics on a bad one (a probe).
pub struct ProbeArgs {
    /// The chain of the first two folders.
    pub chain: ProbeChain,
    /// The BOP folder.
    pub data: std::path::PathBuf,
    /// The split (default `test`).
    pub split: String,
    /// At most this many of its images (default all).
    pub n: usize,
    /// What follows `N`.
    pub more: Vec<String>,
}

impl ProbeArgs {
    /// From the process's arguments, the chain on `device`.
    pub fn parse(device: &Device) -> Self {
        let args: Vec<String> = std::env::args().skip(1).collect();
        assert!(args.len() >= 3, "usage: POSE_DIR TILT_DIR BOP_DIR [SPLIT [N ...]]");
        Self {
            chain: ProbeChain::load(Path::new(&args[0]), Path::new(&args[1]), device),
            data: args[2].clone().into(),
            split: args.get(3).cloned().unwrap_or_else(|| "test".into()),
            n: args.get(4).and_then(|s| s.parse().ok()).unwrap_or(usize::MAX),
            more: args.iter().skip(5).cloned().collect(),
        }
    }
}

/// A recipe's network with a weights file, for the BOP folder `dir`'s object (the probes
/// in `examples/`): its config (`config_of` at the renders' focal length, 615 px, and 640
/// x 480 frames), the network on `device`, and the object.
pub fn load_probe(
    recipe: &Path,
    weights: &Path,
    dir: &Path,
    device: &Device,
) -> Result<(PoseConfig, PoseNet, Object), TrainError> {
    let r: PoseRecipe = train::recipe::read(recipe)?;
    let obj = Object::read(dir)?;
    let cfg = config_of(&r.model, &obj, 615.0, (640, 480));
    let net = cfg
        .init(device)
        .try_load_file(weights)
        .map_err(|e| TrainError::Invalid(format!("{}: {e}", weights.display())))?;
    Ok((cfg, net, obj))
}

/// The command line of the probes of a recipe's network: `RECIPE WEIGHTS BOP_DIR [N
/// [SPLIT]]`, the network loaded ([`load_probe`]) with `PASSES=K` passes where the
/// environment says so. Panics on a bad one (a probe).
pub struct NetArgs {
    /// The network's config.
    pub cfg: PoseConfig,
    /// The network.
    pub net: PoseNet,
    /// The BOP folder's object.
    pub obj: Object,
    /// The BOP folder.
    pub dir: std::path::PathBuf,
    /// At most this many images.
    pub n: usize,
    /// The split.
    pub split: String,
}

impl NetArgs {
    /// From the process's arguments, `n` and `split` by default, the network on `device`.
    pub fn parse(n: usize, split: &str, device: &Device) -> Self {
        let args: Vec<String> = std::env::args().collect();
        assert!(args.len() >= 4, "usage: RECIPE WEIGHTS BOP_DIR [N [SPLIT]]");
        let dir = std::path::PathBuf::from(&args[3]);
        let (mut cfg, net, obj) = load_probe(Path::new(&args[1]), Path::new(&args[2]), &dir, device).expect("model");
        if let Some(p) = std::env::var("PASSES").ok().and_then(|s| s.parse().ok()) {
            cfg.passes = p;
        }
        Self {
            cfg,
            net,
            obj,
            dir,
            n: args.get(4).and_then(|s| s.parse().ok()).unwrap_or(n),
            split: args.get(5).cloned().unwrap_or_else(|| split.into()),
        }
    }
}

/// The command line of the training probes: `RECIPE BOP_DIR [N_TRAIN [STEPS [LR]]]`
/// (defaults 2000, 600, 1e-3), the recipe's network configured for the folder's object.
pub struct TrainArgs {
    /// The recipe.
    pub recipe: PoseRecipe,
    /// The BOP folder.
    pub dir: std::path::PathBuf,
    /// Training frames.
    pub n_train: usize,
    /// Steps.
    pub steps: usize,
    /// Learning rate.
    pub lr: f64,
    /// The folder's object.
    pub obj: Object,
    /// The network's config (`config_of` at 615 px and 640 x 480).
    pub cfg: PoseConfig,
}

impl TrainArgs {
    /// From the process's arguments.
    pub fn parse() -> Self {
        let args: Vec<String> = std::env::args().collect();
        assert!(args.len() >= 3, "usage: RECIPE BOP_DIR [N_TRAIN [STEPS [LR]]]");
        let recipe: PoseRecipe = train::recipe::read(Path::new(&args[1])).expect("recipe");
        let dir = std::path::PathBuf::from(&args[2]);
        let obj = Object::read(&dir).expect("object");
        let cfg = config_of(&recipe.model, &obj, 615.0, (640, 480));
        let arg = |i: usize| args.get(i).and_then(|s| s.parse::<f64>().ok());
        Self {
            n_train: arg(3).map_or(2000, |v| v as usize),
            steps: arg(4).map_or(600, |v| v as usize),
            lr: arg(5).unwrap_or(1e-3),
            recipe,
            dir,
            obj,
            cfg,
        }
    }
}

/// The first `n` images of `items` with the tool at least a tenth visible (BOP19's
/// targets), each with its photo, size and true pose (model to camera, mm).
pub fn targets(
    items: &[formats::bop::SplitImage],
    n: usize,
) -> impl Iterator<Item = (&formats::bop::SplitImage, Vec<u8>, (usize, usize), nalgebra::Matrix3<f64>, nalgebra::Vector3<f64>)>
{
    items.iter().take(n).filter(|im| im.visib_fract.first().copied().flatten().unwrap_or(0.0) >= 0.1).map(|im| {
        let (rgb, size, r, t) = train::pose::read_frame(im).expect("frame");
        (im, rgb, size, nalgebra::Matrix3::from_fn(|i, j| r[i][j]), nalgebra::Vector3::from(t))
    })
}

/// Image `im` of a BOP split through a training window: the window on the tool's centre
/// at a factor drawn from 1-1.6, moved up to a tenth of its side each way (as `rng`
/// draws), resampled to `size`; with the window and the true pose (model to camera, mm).
pub fn jittered_window(
    im: &formats::bop::SplitImage,
    cfg: &PoseConfig,
    size: usize,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> (Vec<f32>, models::pose::Window, [[f64; 3]; 3], [f64; 3]) {
    use rand::RngExt;
    let img = formats::image::read_png(&im.rgb).expect("png");
    let (w0, h0) = (img.width as usize, img.height as usize);
    let m = &im.gt[0].cam_r_m2c;
    let r = [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]];
    let t = im.gt[0].cam_t_m2c;
    let cm = cfg.object.centre_mm.map(f64::from);
    let c: [f64; 3] = std::array::from_fn(|q| t[q] + (0..3).map(|j| r[q][j] * cm[j]).sum::<f64>());
    let mut win = models::pose::Window::on_centre(c, cfg.object.extent(), im.k, rng.random_range(1.0..1.6));
    win.x0 += rng.random_range(-0.1..0.1) * win.side;
    win.y0 += rng.random_range(-0.1..0.1) * win.side;
    let x = models::pose::warp_frame(&img.into_rgb(), (w0, h0), win, size, (im.k[2], im.k[3]), 0.0);
    (x, win, r, t)
}
