//! Inference checkpoints: `checkpoints/<model>/config.json` (which model, which format
//! version, its sizes, the sha256 of its weights) beside `model.bpk` (Burn's burnpack
//! weights). A checkpoint is loaded only when its weights match the checksum and every
//! weight is finite: random bytes or NaNs that still parse would plan something else.

use crate::pix2pix::{UnetConfig, UnetGenerator};
use crate::pose::{PoseConfig, PoseNet};
use crate::seg::{SegConfig, SegNet};
use crate::tilt::{TiltConfig, TiltNet};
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
    /// The weights do not fit the configured network, hold a non-finite value, or do
    /// not match the manifest's checksum.
    #[error("{0}: {1}")]
    Weights(PathBuf, String),
}

/// The weights file of a checkpoint folder.
pub const WEIGHTS: &str = "model.bpk";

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
    /// The sha256 of each weights file, by file name (`model.bpk`): written by `save`
    /// and [`seal`], checked at load.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub sha256: std::collections::BTreeMap<String, String>,
}

/// The sha256 of `bytes`, lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes the checksum of `dir/model.bpk` into `dir/config.json` (atomically), leaving
/// the weights as they are: `toolchain seal DIR` for a checkpoint made before checksums
/// or copied in by hand. The folder must be a checkpoint (its `config.json` names a
/// model of [`VERSION`]) whose weights then load and are finite; where they do not, the
/// manifest is put back as it was. Returns the checksum.
pub fn seal(dir: &Path) -> Result<String, CheckpointError> {
    let p = dir.join("config.json");
    let before = std::fs::read(&p).map_err(|e| CheckpointError::Io(p.clone(), e))?;
    let hex = write_seal(dir)?;
    if let Err(e) = load_any(dir) {
        formats::io::write_atomic(&p, &before).map_err(|e| CheckpointError::Invalid(p, e.to_string()))?;
        return Err(e);
    }
    Ok(hex)
}

/// Loads the checkpoint of `dir`, whichever model its manifest names.
fn load_any(dir: &Path) -> Result<(), CheckpointError> {
    let device = Device::flex();
    let head: Meta<serde_json::Value> = read_meta_any(dir)?;
    match head.model.as_str() {
        "seg" => load_seg(dir, &device).map(drop),
        "pix2pix" => load_pix2pix(dir, &device).map(drop),
        "pose" => load_pose(dir, &device).map(drop),
        "tilt" => load_tilt(dir, &device).map(drop),
        other => Err(CheckpointError::Invalid(dir.join("config.json"), format!("unknown model {other:?}"))),
    }
}

/// `dir/config.json` of any model.
fn read_meta_any(dir: &Path) -> Result<Meta<serde_json::Value>, CheckpointError> {
    let p = dir.join("config.json");
    let text = std::fs::read_to_string(&p).map_err(|e| CheckpointError::Io(p.clone(), e))?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::Invalid(p, e.to_string()))
}

/// The checksum written, unchecked: the manifest read as its model's config type and
/// written back as `save` writes it, with the checksum.
fn write_seal(dir: &Path) -> Result<String, CheckpointError> {
    let p = dir.join("config.json");
    let head = read_meta_any(dir).map_err(|_| {
        CheckpointError::Invalid(p.clone(), format!("not a checkpoint manifest (model, version {VERSION}, config)"))
    })?;
    if head.version != VERSION {
        return Err(CheckpointError::Invalid(
            p,
            format!("a checkpoint of format version {}, not {VERSION}", head.version),
        ));
    }
    let w = dir.join(WEIGHTS);
    let bytes = std::fs::read(&w).map_err(|e| CheckpointError::Io(w.clone(), e))?;
    let hex = sha256_hex(&bytes);
    fn reseal<C: Serialize + for<'de> Deserialize<'de>>(
        dir: &Path,
        model: &str,
        hex: &str,
    ) -> Result<(), CheckpointError> {
        let mut meta: Meta<C> = read_meta(dir, model)?;
        meta.sha256 = std::iter::once((WEIGHTS.to_owned(), hex.to_owned())).collect();
        let p = dir.join("config.json");
        formats::io::write_json(&p, &meta).map_err(|e| CheckpointError::Invalid(p, e.to_string()))
    }
    match head.model.as_str() {
        "seg" => reseal::<crate::seg::SegConfig>(dir, "seg", &hex),
        "pix2pix" => reseal::<crate::pix2pix::UnetConfig>(dir, "pix2pix", &hex),
        "pose" => reseal::<crate::pose::PoseConfig>(dir, "pose", &hex),
        "tilt" => reseal::<crate::tilt::TiltConfig>(dir, "tilt", &hex),
        other => Err(CheckpointError::Invalid(p, format!("unknown model {other:?}"))),
    }?;
    Ok(hex)
}

/// Checks `dir/model.bpk` against the checksum `dir/config.json` records.
fn verify_checksum(dir: &Path) -> Result<(), CheckpointError> {
    let p = dir.join("config.json");
    let text = std::fs::read_to_string(&p).map_err(|e| CheckpointError::Io(p.clone(), e))?;
    let head: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| CheckpointError::Invalid(p.clone(), e.to_string()))?;
    let Some(want) = head.get("sha256").and_then(|m| m.get(WEIGHTS)).and_then(serde_json::Value::as_str) else {
        return Err(CheckpointError::Invalid(
            p,
            format!(
                "no sha256 of {WEIGHTS}: seal the folder with `toolchain seal {}` if its weights are the ones you trained",
                dir.display()
            ),
        ));
    };
    let w = dir.join(WEIGHTS);
    let bytes = std::fs::read(&w).map_err(|e| CheckpointError::Io(w.clone(), e))?;
    let got = sha256_hex(&bytes);
    if got != want {
        return Err(CheckpointError::Weights(
            w,
            format!(
                "sha256 {got} is not the {want} that config.json records: the weights are damaged or not this checkpoint's"
            ),
        ));
    }
    Ok(())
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
    let bytes = std::fs::read(&tmp).map_err(|e| CheckpointError::Io(tmp.clone(), e))?;
    let fin = dir.join(WEIGHTS);
    std::fs::rename(&tmp, &fin).map_err(|e| CheckpointError::Io(fin, e))?;
    let sha256 = std::iter::once((WEIGHTS.to_owned(), sha256_hex(&bytes))).collect();
    let meta = Meta { model: model.to_owned(), version: VERSION, config, sha256 };
    let p = dir.join("config.json");
    formats::io::write_json(&p, &meta).map_err(|e| CheckpointError::Invalid(p, e.to_string()))
}

/// Loads `dir/model.bpk` into `module` (built from the checkpoint's config), after
/// checking it against the manifest's sha256; every weight must be finite.
pub fn load_weights<M: Module>(dir: &Path, module: M, device: &Device) -> Result<M, CheckpointError> {
    let p = dir.join(WEIGHTS);
    if !p.exists() {
        return Err(CheckpointError::Io(p, std::io::Error::new(std::io::ErrorKind::NotFound, "no weights")));
    }
    verify_checksum(dir)?;
    let m = module.try_load_file(&p).map_err(|e| CheckpointError::Weights(p.clone(), e.to_string()))?;
    let m = m.to_device(device);
    if let Some(name) = read_weights(&m) {
        return Err(CheckpointError::Weights(p, format!("{name} holds a non-finite weight (NaN or infinity)")));
    }
    Ok(m)
}

/// A checkpoint's config and network, or what is wrong with the folder.
pub type Loaded<C, N> = Result<(C, N), CheckpointError>;

/// The network of the `model` checkpoint folder `dir` whose config passes `check`, built
/// by `init` and loaded from its weights.
fn load_net<C: for<'de> Deserialize<'de>, N: Module>(
    (dir, model): (&Path, &str),
    device: &Device,
    check: fn(&C) -> Result<(), String>,
    init: fn(&C, &Device) -> N,
) -> Loaded<C, N> {
    let meta: Meta<C> = read_meta(dir, model)?;
    check(&meta.config).map_err(|e| CheckpointError::Invalid(dir.join("config.json"), e))?;
    let net = load_weights(dir, init(&meta.config, device), device)?;
    Ok((meta.config, net))
}

/// The segmentation network of a checkpoint folder, ready for inference.
pub fn load_seg(dir: &Path, device: &Device) -> Loaded<SegConfig, SegNet> {
    load_net((dir, "seg"), device, SegConfig::check, SegConfig::init)
}

/// The pix2pix generator of a checkpoint folder, ready for inference (eval mode: the
/// BatchNorm running statistics, no dropout).
pub fn load_pix2pix(dir: &Path, device: &Device) -> Loaded<UnetConfig, UnetGenerator> {
    load_net((dir, "pix2pix"), device, UnetConfig::check, UnetConfig::init)
}

/// The tool pose network of a checkpoint folder, ready for inference.
pub fn load_pose(dir: &Path, device: &Device) -> Loaded<PoseConfig, PoseNet> {
    load_net((dir, "pose"), device, PoseConfig::check, PoseConfig::init)
}

/// The tilt reader of a checkpoint folder, ready for inference (eval mode: the
/// BatchNorm running statistics).
pub fn load_tilt(dir: &Path, device: &Device) -> Loaded<TiltConfig, TiltNet> {
    load_net((dir, "tilt"), device, TiltConfig::check, TiltConfig::init)
}

/// [`load_tilt`] with the network's layers read out into plain Rust
/// (`crate::tilt::TiltCpu`, what the commands run): a reader, or a verifier.
pub fn load_tilt_cpu(dir: &Path, device: &Device) -> Loaded<TiltConfig, crate::tilt::TiltCpu> {
    let (cfg, net) = load_tilt(dir, device)?;
    let cpu = net.to_cpu().map_err(|e| CheckpointError::Weights(dir.join("model.bpk"), e))?;
    Ok((cfg, cpu))
}

/// Reads every weight of `module` now (burnpack weights are otherwise read from the file
/// on their first use, which would fall into the first forward pass: with a clamped sole
/// in view, `plan`'s Pix2Pix pass, 13.6 MB) and checks that each is finite. Returns the
/// first parameter that is not, by its module path.
fn read_weights<M: Module>(module: &M) -> Option<String> {
    #[derive(Default)]
    struct Check {
        path: Vec<String>,
        bad: Option<String>,
    }
    impl burn::module::ModuleVisitor for Check {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<burn::tensor::Tensor<D>>) {
            if self.bad.is_some() {
                return;
            }
            let data = param.val().into_data();
            let finite = match data.as_slice::<f32>() {
                Ok(v) => v.iter().all(|x| x.is_finite()),
                Err(_) => data.iter::<f64>().all(f64::is_finite),
            };
            if !finite {
                self.bad = Some(self.path.join("."));
            }
        }
    }
    let mut check = Check::default();
    module.visit(&mut check);
    check.bad
}

/// `module` with every float weight NaN: what a diverged run would save (for the tests of
/// the checks that refuse such weights).
pub fn nan_weights<M: Module>(module: M) -> M {
    struct Nan;
    impl burn::module::ModuleMapper for Nan {
        fn map_float<const D: usize>(
            &mut self,
            param: burn::module::Param<burn::tensor::Tensor<D>>,
        ) -> burn::module::Param<burn::tensor::Tensor<D>> {
            param.map(|t| t.zeros_like().add_scalar(f32::NAN))
        }
    }
    module.map(&mut Nan)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> crate::pix2pix::UnetConfig {
        crate::pix2pix::UnetConfig { input_nc: 1, output_nc: 1, ngf: 2, depth: 6, size: 64, dropout: true }
    }

    fn saved(dir: &Path) -> Device {
        let device = Device::flex();
        save(dir, "pix2pix", &tiny(), &tiny().init(&device)).unwrap();
        device
    }

    #[test]
    fn saved_weights_carry_their_checksum_and_load() {
        let dir = tempfile::tempdir().unwrap();
        let device = saved(dir.path());
        let meta: Meta<crate::pix2pix::UnetConfig> = read_meta(dir.path(), "pix2pix").unwrap();
        let bytes = std::fs::read(dir.path().join(WEIGHTS)).unwrap();
        assert_eq!(meta.sha256.get(WEIGHTS), Some(&sha256_hex(&bytes)));
        load_pix2pix(dir.path(), &device).unwrap();
        // sha256 of "abc", the standard's test vector.
        assert_eq!(sha256_hex(b"abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }

    #[test]
    fn damaged_unsealed_or_non_finite_weights_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let device = saved(dir.path());
        let w = dir.path().join(WEIGHTS);
        let good = std::fs::read(&w).unwrap();
        // One byte changed: the checksum no longer matches.
        let mut bad = good.clone();
        let k = bad.len() - 7;
        bad[k] ^= 0x55;
        std::fs::write(&w, &bad).unwrap();
        let e = load_pix2pix(dir.path(), &device).unwrap_err().to_string();
        assert!(e.contains("model.bpk") && e.contains("sha256"), "{e}");
        // No checksum in the manifest: refused, and `seal` adds it without touching the weights.
        std::fs::write(&w, &good).unwrap();
        let cfg = dir.path().join("config.json");
        let mut head: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cfg).unwrap()).unwrap();
        head.as_object_mut().unwrap().remove("sha256");
        std::fs::write(&cfg, head.to_string()).unwrap();
        let e = load_pix2pix(dir.path(), &device).unwrap_err().to_string();
        assert!(e.contains("no sha256") && e.contains("toolchain seal"), "{e}");
        assert_eq!(seal(dir.path()).unwrap(), sha256_hex(&good));
        assert_eq!(std::fs::read(&w).unwrap(), good);
        load_pix2pix(dir.path(), &device).unwrap();
        // NaN weights, saved and sealed as they are: refused by the finiteness check.
        let nan = nan_weights(tiny().init(&device));
        save(dir.path(), "pix2pix", &tiny(), &nan).unwrap();
        let e = load_pix2pix(dir.path(), &device).unwrap_err().to_string();
        assert!(e.contains("non-finite"), "{e}");
        // A folder that is not a checkpoint is not sealed.
        std::fs::write(&cfg, r#"{"name": "x"}"#).unwrap();
        assert!(seal(dir.path()).unwrap_err().to_string().contains("not a checkpoint manifest"));
    }
}
