//! Inference checkpoints: `checkpoints/<model>/config.json` (which model, which format
//! version, its sizes) beside `model.bpk` (Burn's burnpack weights).

use burn::module::Module;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The format version of inference checkpoints.
pub const VERSION: u32 = 1;

/// What can be wrong with a checkpoint folder.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file is missing or unreadable.
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// `config.json` is malformed or names another model or version.
    #[error("{0}: {1}")]
    Invalid(PathBuf, String),
    /// The weights do not fit the configured network.
    #[error("{0}: {1}")]
    Weights(PathBuf, String),
}

/// `config.json` of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta<C> {
    /// `seg`, `pix2pix`, `pose` or `tilt`.
    pub model: String,
    /// [`VERSION`].
    pub version: u32,
    /// The network's sizes.
    pub config: C,
}

/// Reads `dir/config.json` for `model`, refusing another model's or version's.
pub fn read_meta<C: for<'de> Deserialize<'de>>(dir: &Path, model: &str) -> Result<Meta<C>, CheckpointError> {
    let p = dir.join("config.json");
    let text = std::fs::read_to_string(&p).map_err(|e| CheckpointError::Io(p.clone(), e))?;
    let head: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| CheckpointError::Invalid(p.clone(), e.to_string()))?;
    let found = head.get("model").and_then(|m| m.as_str()).unwrap_or("?");
    let version = head.get("version").and_then(serde_json::Value::as_u64).unwrap_or(0);
    if found != model || version != u64::from(VERSION) {
        return Err(CheckpointError::Invalid(
            p,
            format!("a checkpoint of {found} version {version}, not of {model} version {VERSION}"),
        ));
    }
    serde_json::from_str(&text).map_err(|e| CheckpointError::Invalid(p, e.to_string()))
}

/// Writes `dir/model.bpk` (under a temporary name, then renamed) and then
/// `dir/config.json` naming `model`: a kill leaves no folder whose config promises
/// weights that are not there.
pub fn save<M: Module, C: Serialize>(dir: &Path, model: &str, config: &C, module: &M) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(|e| CheckpointError::Io(dir.to_path_buf(), e))?;
    let tmp = dir.join(format!("model.bpk.tmp-{}", std::process::id()));
    module.clone().save_file(&tmp).map_err(|e| CheckpointError::Weights(tmp.clone(), e.to_string()))?;
    let fin = dir.join("model.bpk");
    std::fs::rename(&tmp, &fin).map_err(|e| CheckpointError::Io(fin, e))?;
    let meta = Meta { model: model.to_owned(), version: VERSION, config };
    let p = dir.join("config.json");
    formats::io::write_json(&p, &meta).map_err(|e| CheckpointError::Invalid(p, e.to_string()))
}

/// Loads `dir/model.bpk` into `module` (built from the checkpoint's config).
pub fn load_weights<M: Module>(dir: &Path, module: M, device: &Device) -> Result<M, CheckpointError> {
    let p = dir.join("model.bpk");
    if !p.exists() {
        return Err(CheckpointError::Io(p, std::io::Error::new(std::io::ErrorKind::NotFound, "no weights")));
    }
    let m = module.try_load_file(&p).map_err(|e| CheckpointError::Weights(p.clone(), e.to_string()))?;
    let m = m.to_device(device);
    read_weights(&m);
    Ok(m)
}

/// The segmentation network of a checkpoint folder, ready for inference.
pub fn load_seg(dir: &Path, device: &Device) -> Result<(crate::seg::SegConfig, crate::seg::SegNet), CheckpointError> {
    let meta: Meta<crate::seg::SegConfig> = read_meta(dir, "seg")?;
    meta.config.check().map_err(|e| CheckpointError::Invalid(dir.join("config.json"), e))?;
    let net = load_weights(dir, meta.config.init(device), device)?;
    Ok((meta.config, net))
}

/// The pix2pix generator of a checkpoint folder, ready for inference (eval mode: the
/// BatchNorm running statistics, no dropout).
pub fn load_pix2pix(
    dir: &Path,
    device: &Device,
) -> Result<(crate::pix2pix::UnetConfig, crate::pix2pix::UnetGenerator), CheckpointError> {
    let meta: Meta<crate::pix2pix::UnetConfig> = read_meta(dir, "pix2pix")?;
    meta.config.check().map_err(|e| CheckpointError::Invalid(dir.join("config.json"), e))?;
    let net = load_weights(dir, meta.config.init(device), device)?;
    Ok((meta.config, net))
}

/// The tool pose network of a checkpoint folder, ready for inference.
pub fn load_pose(
    dir: &Path,
    device: &Device,
) -> Result<(crate::pose::PoseConfig, crate::pose::PoseNet), CheckpointError> {
    let meta: Meta<crate::pose::PoseConfig> = read_meta(dir, "pose")?;
    meta.config.check().map_err(|e| CheckpointError::Invalid(dir.join("config.json"), e))?;
    let net = load_weights(dir, meta.config.init(device), device)?;
    Ok((meta.config, net))
}

/// The tilt reader of a checkpoint folder, ready for inference (eval mode: the
/// BatchNorm running statistics).
pub fn load_tilt(
    dir: &Path,
    device: &Device,
) -> Result<(crate::tilt::TiltConfig, crate::tilt::TiltNet), CheckpointError> {
    let meta: Meta<crate::tilt::TiltConfig> = read_meta(dir, "tilt")?;
    meta.config.check().map_err(|e| CheckpointError::Invalid(dir.join("config.json"), e))?;
    let net = load_weights(dir, meta.config.init(device), device)?;
    Ok((meta.config, net))
}

/// [`load_tilt`] with the network's layers read out into plain Rust
/// (`crate::tilt::TiltCpu`, what the commands run): a reader, or a verifier.
pub fn load_tilt_cpu(
    dir: &Path,
    device: &Device,
) -> Result<(crate::tilt::TiltConfig, crate::tilt::TiltCpu), CheckpointError> {
    let (cfg, net) = load_tilt(dir, device)?;
    let cpu = net.to_cpu().map_err(|e| CheckpointError::Weights(dir.join("model.bpk"), e))?;
    Ok((cfg, cpu))
}

/// Reads every weight of `module` now: burnpack weights are read from the file on their
/// first use, which would otherwise fall into the first forward pass (with a clamped sole
/// in view, `plan`'s Pix2Pix pass, 13.6 MB).
fn read_weights<M: Module>(module: &M) {
    struct Touch;
    impl burn::module::ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<burn::tensor::Tensor<D>>) {
            let t = param.val();
            if t.shape().num_elements() > 0 {
                // One value's copy; reading it loads the whole tensor.
                let _ = t.flatten::<1>(0, D - 1).narrow(0, 0, 1).into_data();
            }
        }
    }
    module.visit(&mut Touch);
}
