//! Weights from and for other frameworks: a generator trained by the reference PyTorch
//! pix2pix (`torch.save(netG.state_dict())`) into [`UnetGenerator`], and any of our
//! networks out to safetensors. Behind the `interop` feature: the planner does not need
//! a pickle reader.

use crate::checkpoint::CheckpointError;
use crate::pix2pix::{UnetConfig, UnetGenerator, pytorch_key_map};
use burn::module::Module;
use burn::store::{ModuleSnapshot, ModuleStore, PytorchStore, SafetensorsStore};
use burn::tensor::Device;
use std::path::Path;

/// Reads a reference pix2pix generator's `state_dict`: the sizes from its tensors (`ngf`
/// and the channels from the outermost convolutions, the depth from how deep the
/// `UnetSkipConnectionBlock`s nest), the weights through the reference's key names.
/// `size` is the side it works at (`2^depth` when `None`: 256 for `unet_256`). A
/// `module.` (DataParallel) prefix is dropped.
pub fn import_pix2pix(
    pth: &Path,
    size: Option<usize>,
    device: &Device,
) -> Result<(UnetConfig, UnetGenerator), CheckpointError> {
    let bad = |m: String| CheckpointError::Invalid(pth.to_path_buf(), m);
    if !pth.exists() {
        return Err(CheckpointError::Io(
            pth.to_path_buf(),
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        ));
    }
    let mut store = PytorchStore::from_file(pth).map_indices_contiguous(false).with_key_remapping(r"^module\.", "");
    let shapes: std::collections::BTreeMap<String, Vec<usize>> = store
        .get_all_tensors()
        .map_err(|e| bad(format!("not a PyTorch state_dict: {e}")))?
        .iter()
        .map(|(k, t)| (k.clone(), t.shape.to_vec()))
        .collect();
    let shape = |k: &str| shapes.get(k).cloned();
    let first = shape("model.model.0.weight").ok_or_else(|| {
        bad(format!(
            "not a pix2pix UnetGenerator state_dict (no model.model.0.weight among its {} tensors{})",
            shapes.len(),
            shapes.keys().next().map_or(String::new(), |k| format!(", the first being {k}"))
        ))
    })?;
    let last = shape("model.model.3.weight")
        .ok_or_else(|| bad("no model.model.3.weight (the outermost up-convolution)".into()))?;
    if first.len() != 4 || last.len() != 4 {
        return Err(bad("the outermost convolutions are not 4-D".into()));
    }
    // Level i's down convolution sits at index 1 of its Sequential; the chain ends where
    // the next level's is missing.
    let mut depth = 1;
    let mut seq = String::from("model.model.1.model");
    while shapes.contains_key(&format!("{seq}.1.weight")) {
        depth += 1;
        seq.push_str(".3.model");
    }
    let cfg = UnetConfig {
        input_nc: first[1],
        output_nc: last[1],
        ngf: first[0],
        depth,
        size: size.unwrap_or(1 << depth.min(12)),
        dropout: true,
    };
    cfg.check().map_err(|e| bad(format!("sizes read from the file ({cfg:?}): {e}")))?;
    let map = pytorch_key_map(depth);
    for (k, _) in &map {
        let optional_bias = k.ends_with(".bias") && !shapes.contains_key(k);
        if !shapes.contains_key(k) && !optional_bias {
            return Err(bad(format!("{k} is missing: not a BatchNorm UnetGenerator of depth {depth}")));
        }
    }
    for (k, v) in &map {
        store = store.with_key_remapping(format!("^{}$", regex::escape(k)), v.clone());
    }
    let mut net = cfg.init(device);
    let result = net.load_from(&mut store).map_err(|e| bad(e.to_string()))?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(CheckpointError::Weights(
            pth.to_path_buf(),
            format!(
                "{} tensor(s) do not fit (first: {}), {} missing (first: {})",
                result.errors.len(),
                result.errors.first().map_or(String::new(), ToString::to_string),
                result.missing.len(),
                result.missing.first().map_or("", |m| m.0.as_str())
            ),
        ));
    }
    // Only the BatchNorm counters may be left over.
    if let Some(u) = result.unused.iter().find(|u| !u.ends_with("num_batches_tracked")) {
        return Err(bad(format!("{u} has no place in a UnetGenerator of depth {depth}")));
    }
    Ok((cfg, net))
}

/// Writes a module's weights as safetensors (tensor names are the module paths, e.g.
/// `levels.0.down.weight`; BatchNorm's as PyTorch names them, `weight`, `bias`,
/// `running_mean`, `running_var`).
pub fn export_safetensors<M: Module>(module: &M, out: &Path) -> Result<(), CheckpointError> {
    let mut store = SafetensorsStore::from_file(out).with_to_adapter(burn::store::BurnToPyTorchAdapter).overwrite(true);
    module.save_into(&mut store).map_err(|e| CheckpointError::Weights(out.to_path_buf(), e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Tensor, TensorData};

    fn f32s(p: &Path) -> Vec<f32> {
        std::fs::read(p)
            .expect("fixture")
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    #[test]
    fn a_reference_generator_gives_pytorchs_output() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/pix2pix");
        let d = Device::flex();
        let (cfg, net) = import_pix2pix(&dir.join("netG.pth"), None, &d).expect("imports");
        assert_eq!((cfg.ngf, cfg.depth, cfg.size, cfg.input_nc, cfg.output_nc), (2, 6, 64, 1, 1));
        let x = Tensor::<4>::from_data(TensorData::new(f32s(&dir.join("input.f32")), [1, 1, 64, 64]), &d);
        let y = net.forward(x).into_data().try_to_vec::<f32>().expect("f32");
        let want = f32s(&dir.join("expected.f32"));
        let worst = y.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        eprintln!("largest difference from PyTorch: {worst:e}");
        assert!(worst < 1e-5, "largest difference from PyTorch {worst}");
    }

    #[test]
    fn a_file_that_is_no_generator_is_named() {
        let d = Device::flex();
        let p = std::env::temp_dir().join(format!("not-a-pth-{}.pth", std::process::id()));
        std::fs::write(&p, b"hello").expect("write");
        let e = import_pix2pix(&p, None, &d).unwrap_err().to_string();
        assert!(e.contains(&p.display().to_string()), "{e}");
        std::fs::remove_file(&p).ok();
    }
}
