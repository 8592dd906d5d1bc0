//! `toolchain train seg|pix2pix|pose --data DIR --recipe recipes/<model>-cpu.toml --out checkpoints/<model>`.

use crate::cli::{TrainArgs, TrainModel};
use anyhow::Context;
use burn::tensor::Device;
use indicatif::ProgressBar;
use std::process::ExitCode;

/// A progress bar with ETA, the current loss and the learning rate.
struct Bar(ProgressBar);

impl train::Progress for Bar {
    fn start(&self, done: usize, total: usize) {
        self.0.set_length(total as u64);
        self.0.set_position(done as u64);
        self.0.reset_eta();
    }
    fn step(&self, done: usize, loss: f64, lr: f64) {
        self.0.set_position(done as u64);
        self.0.set_message(format!("loss {loss:.4} lr {lr:.2e}"));
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

/// The device `--device` names, if this build has its backend.
fn device(name: &str) -> anyhow::Result<Device> {
    Ok(match name {
        "flex" => Device::flex(),
        #[cfg(feature = "cuda")]
        "cuda" => Device::cuda(0usize),
        #[cfg(feature = "wgpu")]
        "wgpu" => Device::wgpu(Default::default()),
        // libtorch's CPU build (scripts/setup-tch.sh); burn-tch is deprecated upstream, kept
        // as it trains the seg network 3x faster than flex here (scripts/bench-train.sh).
        #[cfg(feature = "tch")]
        #[allow(deprecated)]
        "tch" => Device::libtorch(),
        other => anyhow::bail!(
            "--device {other}: not in this build (flex always is; cuda, wgpu and tch come with the cargo features of the same names)"
        ),
    })
}

pub fn run(a: TrainArgs) -> anyhow::Result<ExitCode> {
    let device = device(&a.device)?;
    // A finished checkpoint is not replaced unless asked, as a run in runs/ is not.
    if a.out.join("config.json").exists() && !a.overwrite {
        anyhow::bail!(
            "{}: holds a trained checkpoint already; choose another --out, or replace it with --overwrite",
            a.out.display()
        );
    }
    let bar = Bar(crate::progress::bar(1, "training", a.common.quiet));
    let job = train::Job {
        recipe_path: a.recipe.clone(),
        data: a.data.clone(),
        out: a.out.clone(),
        runs: a.runs.clone(),
        resume: a.resume,
        overwrite: a.overwrite,
        stop_after: a.stop_after,
    };
    let (name, s) = match a.model {
        TrainModel::Seg => ("seg", train::seg::train(&job, &device, &bar)),
        TrainModel::Pix2pix => ("pix2pix", train::pix2pix::train(&job, &device, &bar)),
        TrainModel::Pose => ("pose", train::pose::train(&job, &device, &bar)),
        TrainModel::Tilt => ("tilt", train::tilt::train(&job, &device, &bar)),
    };
    let s = s.with_context(|| format!("train {name} ({})", a.recipe.display()))?;
    if !a.common.quiet {
        let last = s.log.last();
        let loss = last.and_then(|l| l.losses.get("total")).and_then(serde_json::Value::as_f64).unwrap_or(f64::NAN);
        let ips = last.map_or(0.0, |l| l.images_per_s);
        if s.finished {
            eprintln!(
                "trained {name}: {} steps, loss {loss:.4}, {ips:.2} images/s; wrote {}",
                s.steps,
                a.out.display()
            );
        } else {
            eprintln!("stopped at step {} (loss {loss:.4}, {ips:.2} images/s); continue with --resume", s.steps);
        }
    }
    Ok(ExitCode::SUCCESS)
}
