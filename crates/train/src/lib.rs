//! Training infrastructure shared by the models (recipes, data loading ahead of the
//! step, resumable checkpoints in `runs/`, JSON-lines logs and loss curves) and the
//! training loops themselves. Everything here runs on an autodiff device; the models
//! crate it trains stays free of it.

#[macro_use]
pub mod run;
pub mod data;
pub mod pix2pix;
pub mod plot;
pub mod pose;
pub mod recipe;
pub mod seg;
pub mod tilt;

use std::path::{Path, PathBuf};

/// What a training command was asked.
#[derive(Debug, Clone)]
pub struct Job {
    /// The recipe file.
    pub recipe_path: PathBuf,
    /// Overrides the recipe's data folder.
    pub data: Option<PathBuf>,
    /// The checkpoint folder to write (`checkpoints/<model>`).
    pub out: PathBuf,
    /// The run folder root (`runs/`).
    pub runs: PathBuf,
    /// Continue the run in `runs/<model>/`.
    pub resume: bool,
    /// Replace a run that is there.
    pub overwrite: bool,
    /// Stop after this many steps in all (for tests and for splitting a run across
    /// sessions); the schedule still spans the recipe's steps.
    pub stop_after: Option<usize>,
}

/// The outcome of a training command.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Steps done in all.
    pub steps: usize,
    /// Whether the recipe's schedule is complete (the checkpoint folder is written then).
    pub finished: bool,
    /// The log.
    pub log: Vec<run::LogLine>,
}

/// What stops a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file could not be read or written.
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// A recipe does not parse: unknown key, wrong type, missing field.
    #[error("{0}: {1}")]
    Recipe(PathBuf, String),
    /// Weights or optimiser state could not be saved or loaded.
    #[error("{0}: {1}")]
    Record(PathBuf, burn::store::RecordError),
    /// A dataset file is malformed.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// A checkpoint folder is wrong.
    #[error(transparent)]
    Checkpoint(#[from] models::checkpoint::CheckpointError),
    /// Anything else wrong with the request or the data.
    #[error("{0}")]
    Invalid(String),
}

/// Progress reporting, implemented by the binary (a progress bar) or by tests (nothing).
pub trait Progress {
    /// Training runs from step `done` to `total`.
    fn start(&self, done: usize, total: usize);
    /// A step finished with this loss and learning rate.
    fn step(&self, done: usize, loss: f64, lr: f64);
    /// Training stopped.
    fn finish(&self);
}

/// No progress output.
#[derive(Debug, Default, Clone, Copy)]
pub struct Quiet;

impl Progress for Quiet {
    fn start(&self, _: usize, _: usize) {}
    fn step(&self, _: usize, _: f64, _: f64) {}
    fn finish(&self) {}
}

/// Writes the inference checkpoint folder of a finished run: the weights and config
/// ([`models::checkpoint::save`]), the recipe it was trained with, the log and the loss
/// curve.
pub fn write_checkpoint<M: burn::module::Module, C: serde::Serialize>(
    out: &Path,
    model: &str,
    config: &C,
    net: &M,
    recipe: &Path,
    log: &[run::LogLine],
) -> Result<(), TrainError> {
    models::checkpoint::save(out, model, config, net)?;
    let text = std::fs::read(recipe).map_err(|e| TrainError::Io(recipe.to_path_buf(), e))?;
    formats::io::write_atomic(&out.join("recipe.toml"), &text)?;
    write_log_and_curve(out, log)
}

/// The value of a one-element loss tensor (NaN if it cannot be read).
pub(crate) fn scalar(t: &burn::tensor::Tensor<1>) -> f64 {
    t.to_data().try_to_vec::<f32>().ok().and_then(|v| v.first().copied()).map_or(f64::NAN, f64::from)
}

/// Writes `log.jsonl` and `loss.png` of a finished run into a checkpoint folder.
pub fn write_log_and_curve(out: &Path, log: &[run::LogLine]) -> Result<(), TrainError> {
    let mut text = String::new();
    for l in log {
        text.push_str(&serde_json::to_string(l).map_err(|e| TrainError::Invalid(e.to_string()))?);
        text.push('\n');
    }
    formats::io::write_atomic(&out.join("log.jsonl"), text.as_bytes())?;
    let png = plot::loss_curve(log, 800, 400);
    formats::io::write_atomic(&out.join("loss.png"), &png)?;
    Ok(())
}
