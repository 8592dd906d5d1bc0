//! `toolchain import pix2pix --pth F --out DIR` and `toolchain export safetensors
//! --checkpoint DIR --out F`.

use crate::cli::{ExportArgs, ImportArgs, ImportCameraArgs, ImportPix2pixArgs};
use anyhow::{Context, bail};
use burn::tensor::Device;
use std::process::ExitCode;

pub fn import(a: ImportArgs) -> anyhow::Result<ExitCode> {
    match a {
        ImportArgs::Pix2pix(a) => import_pix2pix(a),
        ImportArgs::Camera(a) => import_camera(a),
        ImportArgs::Coco(a) => super::import_coco::run(a),
    }
}

fn import_pix2pix(a: ImportPix2pixArgs) -> anyhow::Result<ExitCode> {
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

/// The optical axis' tilt from straight down past which `import camera` warns, degrees.
const MAX_TILT_DEG: f64 = 2.0;

/// `import camera`: the calibration's intrinsics and distortion, the hand-eye result's
/// extrinsics (or the base file's), checked as `plan` reads them, written atomically.
fn import_camera(a: ImportCameraArgs) -> anyhow::Result<ExitCode> {
    use formats::calibration::{Extrinsics, camera_file, read_hand_eye, read_intrinsics};
    if a.out.exists() && !a.overwrite {
        bail!("{}: a file is already there; --overwrite replaces it", a.out.display());
    }
    let intr = read_intrinsics(&a.from)?;
    let hand_eye = a.hand_eye.as_deref().map(read_hand_eye).transpose()?;
    let (base, base_name) = match &a.base {
        Some(p) => (formats::io::read_json::<formats::camera::CameraFile>(p)?, p.display().to_string()),
        None => {
            (formats::camera::CameraFile::from_camera(&geom::Camera::default()), "the bundled sample camera".into())
        }
    };
    let (file, how) = camera_file(&intr, hand_eye.as_ref(), &base)
        .map_err(|m| anyhow::anyhow!("{}: {m}", a.hand_eye.as_deref().unwrap_or(&a.from).display()))?;
    // The file as plan reads it (a flange camera with the identity flange pose).
    let flange = file.t_flange_cam.is_some().then(geom::types::Matrix4::identity);
    file.to_camera(&a.out, flange.as_ref())?;
    formats::io::write_json(&a.out, &file)?;
    let [[fx, _, cx], [_, fy, cy], _] = file.k;
    eprintln!(
        "{}: {} {}x{}, fx {fx} fy {fy} cx {cx} cy {cy}, {} distortion coefficients",
        a.from.display(),
        intr.source,
        file.width,
        file.height,
        intr.dist.len()
    );
    match how {
        Extrinsics::FromBase => {
            eprintln!("no --hand-eye: the extrinsics and z_c_mm {} come from {base_name}", file.z_c_mm)
        }
        Extrinsics::Fixed { z_c_mm, tilt_deg } => {
            eprintln!(
                "fixed camera (T_base_cam from the hand-eye result): z_c_mm {z_c_mm:.1}, optical axis {tilt_deg:.1} degrees off straight down"
            );
            if tilt_deg > MAX_TILT_DEG {
                eprintln!(
                    "warning: the planner takes the working plane as square to the optical axis; at {tilt_deg:.1} degrees a point at the image's edge lands off by about {:.1} mm",
                    z_c_mm * tilt_deg.to_radians().tan() * (f64::from(file.width) / 2.0 / fx)
                );
            }
        }
        Extrinsics::Flange => eprintln!(
            "camera on the flange (T_flange_cam from the hand-eye result): plan needs --flange-pose; z_c_mm {} comes from {base_name}",
            file.z_c_mm
        ),
    }
    eprintln!("wrote {}", a.out.display());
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
