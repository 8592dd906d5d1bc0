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
