//! `toolchain import pix2pix --pth F --out DIR` and `toolchain export safetensors
//! --checkpoint DIR --out F`.

use crate::cli::{ExportArgs, ImportArgs, ImportModel};
use anyhow::{Context, bail};
use burn::tensor::Device;
use std::process::ExitCode;

pub fn import(a: ImportArgs) -> anyhow::Result<ExitCode> {
    let ImportModel::Pix2pix = a.model;
    if a.out.join("model.bpk").exists() && !a.overwrite {
        bail!("{}: a checkpoint is already there; --overwrite replaces it", a.out.display());
    }
    let device = Device::flex();
    let (cfg, net) = models::interop::import_pix2pix(&a.pth, a.size, &device)
        .with_context(|| format!("importing {}", a.pth.display()))?;
    models::checkpoint::save(&a.out, "pix2pix", &cfg, &net).with_context(|| format!("writing {}", a.out.display()))?;
    let bytes = std::fs::read(&a.pth).with_context(|| format!("reading {}", a.pth.display()))?;
    let source = serde_json::json!({
        "imported_from": a.pth.display().to_string(),
        "fnv1a64": format!("{:016x}", synth::occlusions::fnv1a64(&bytes)),
        "format": "PyTorch state_dict of a pix2pix UnetGenerator (junyanz/pytorch-CycleGAN-and-pix2pix)",
    });
    formats::io::write_json(&a.out.join("source.json"), &source)?;
    eprintln!(
        "imported a pix2pix generator (ngf {}, depth {}, {} -> {} channels, size {}, {} parameters) into {}",
        cfg.ngf,
        cfg.depth,
        cfg.input_nc,
        cfg.output_nc,
        cfg.size,
        cfg.parameters(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

pub fn export(a: ExportArgs) -> anyhow::Result<ExitCode> {
    let device = Device::flex();
    let cfg_path = a.checkpoint.join("config.json");
    let head: serde_json::Value = formats::io::read_json(&cfg_path)?;
    let model = head.get("model").and_then(serde_json::Value::as_str).unwrap_or("?").to_owned();
    let ctx = || format!("exporting {}", a.checkpoint.display());
    let tmp = a.out.with_extension(format!("tmp-{}", std::process::id()));
    match model.as_str() {
        "seg" => {
            let (_, net) = models::checkpoint::load_seg(&a.checkpoint, &device).with_context(ctx)?;
            models::interop::export_safetensors(&net, &tmp).with_context(ctx)?;
        }
        "pix2pix" => {
            let (_, net) = models::checkpoint::load_pix2pix(&a.checkpoint, &device).with_context(ctx)?;
            models::interop::export_safetensors(&net, &tmp).with_context(ctx)?;
        }
        other => bail!("{}: a checkpoint of {other:?}, not of seg or pix2pix", cfg_path.display()),
    }
    std::fs::rename(&tmp, &a.out).with_context(|| format!("writing {}", a.out.display()))?;
    eprintln!("wrote the {model} weights to {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}
