//! Recipes: `recipes/<model>-<scale>.toml`, the whole training config in one file.
//!
//! Every table refuses unknown keys, so a typo is an error naming the file and the key
//! rather than a default silently used.

use crate::TrainError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Adam (the optimiser every recipe uses) and its schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Optim {
    /// Peak learning rate.
    pub lr: f64,
    /// Adam's beta1.
    #[serde(default = "default_beta1")]
    pub beta1: f32,
    /// Adam's beta2.
    #[serde(default = "default_beta2")]
    pub beta2: f32,
    /// Adam's epsilon (PyTorch's 1e-8 unless the recipe says otherwise).
    #[serde(default = "default_eps")]
    pub epsilon: f32,
    /// L2 weight decay.
    #[serde(default)]
    pub weight_decay: f32,
    /// Linear warm-up steps from 0 to `lr`.
    #[serde(default)]
    pub warmup_steps: usize,
    /// After warm-up: `constant`, `cosine` (to `min_lr` at the last step) or `linear`
    /// (pix2pix's decay to 0 over the second half).
    #[serde(default = "default_decay")]
    pub decay: Decay,
    /// The floor of the cosine schedule.
    #[serde(default)]
    pub min_lr: f64,
}

/// Learning-rate decay after warm-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Decay {
    /// Constant.
    Constant,
    /// Cosine to `min_lr`.
    Cosine,
    /// Constant for the first half, then linear to 0 (pix2pix's `linear` policy).
    Linear,
}

fn default_beta1() -> f32 {
    0.9
}
fn default_beta2() -> f32 {
    0.999
}
fn default_eps() -> f32 {
    1e-8
}
fn default_decay() -> Decay {
    Decay::Cosine
}

impl Optim {
    /// Adam with these settings (a fresh state).
    pub fn adam(&self) -> burn::optim::ModuleOptimizer {
        burn::optim::AdamConfig::new()
            .with_beta_1(self.beta1)
            .with_beta_2(self.beta2)
            .with_epsilon(self.epsilon)
            .with_weight_decay(
                (self.weight_decay > 0.0).then(|| burn::optim::decay::WeightDecayConfig::new(self.weight_decay)),
            )
            .init()
    }

    /// The learning rate at `step` (0-based) of `total`.
    pub fn lr_at(&self, step: usize, total: usize) -> f64 {
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = total.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).clamp(0.0, 1.0);
        match self.decay {
            Decay::Constant => self.lr,
            Decay::Cosine => self.min_lr + (self.lr - self.min_lr) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()),
            Decay::Linear => {
                if t < 0.5 {
                    self.lr
                } else {
                    self.lr * (1.0 - t) * 2.0
                }
            }
        }
    }
}

/// Steps, batch and the checkpoint cadence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    /// Optimiser steps in all.
    pub steps: usize,
    /// Images per step.
    pub batch: usize,
    /// A resumable checkpoint in `runs/` every this many steps (and at the end).
    pub checkpoint_every: usize,
    /// A log line every this many steps.
    #[serde(default = "default_log_every")]
    pub log_every: usize,
    /// Validation images scored at every checkpoint (0: none).
    #[serde(default)]
    pub val_images: usize,
}

fn default_log_every() -> usize {
    10
}

/// Where a recipe's data is: a folder (gen-soles for seg, gen-occlusions or any pix2pix
/// `aligned` folder for pix2pix; `--data` overrides it) and its two splits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSpec {
    /// The folder.
    pub dir: String,
    /// The training split.
    #[serde(default = "train_split")]
    pub train: String,
    /// The validation split.
    #[serde(default = "val_split")]
    pub val: String,
    /// More gen-soles folders whose training splits join this one's (seg only: worlds
    /// mixed in one run); validation stays on `dir`'s.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub also: Vec<String>,
}

impl DataSpec {
    /// Refuses `also` for a trainer that reads one folder.
    pub fn only_one(&self, recipe: &Path) -> Result<(), crate::TrainError> {
        if self.also.is_empty() {
            Ok(())
        } else {
            Err(crate::TrainError::Invalid(format!("{}: data.also: only seg training mixes folders", recipe.display())))
        }
    }
}
fn train_split() -> String {
    "train".into()
}
fn val_split() -> String {
    "val".into()
}

/// Reads a recipe of type `R` from a TOML file; errors name the file and the key. Every
/// value's range is checked before any training ([`check_ranges`]).
pub fn read<R: for<'de> Deserialize<'de>>(path: &Path) -> Result<R, TrainError> {
    let text = std::fs::read_to_string(path).map_err(|e| TrainError::Io(path.to_path_buf(), e))?;
    let recipe = parse(path, &text)?;
    if let Ok(tree) = toml::from_str::<toml::Table>(&text) {
        check_ranges(&tree).map_err(|msg| TrainError::Recipe(path.to_path_buf(), msg))?;
    }
    Ok(recipe)
}

/// Keys whose numbers are coordinates, of either sign.
const SIGNED_KEYS: [&str; 1] = ["keypoints_mm"];

/// Tables whose integers are sizes of a network (widths, depths, kernels): at least 1.
const SIZE_TABLES: [&str; 3] = ["model", "generator", "discriminator"];

/// The ranges every recipe keeps: every number finite and, but for coordinates, not
/// negative; the schedule's counts (steps, batch, checkpoint_every, log_every) and the
/// network's sizes at least 1; Adam's betas below 1 and its epsilon positive. The error
/// names the key (`schedule.batch`).
pub fn check_ranges(tree: &toml::Table) -> Result<(), String> {
    fn walk(v: &toml::Value, key: &str, table: &str, signed: bool) -> Result<(), String> {
        match v {
            toml::Value::Float(f) if !f.is_finite() => Err(format!("{key} = {f}: must be a finite number")),
            toml::Value::Float(f) if *f < 0.0 && !signed => Err(format!("{key} = {f}: must not be negative")),
            toml::Value::Integer(i) if *i < 0 && !signed => Err(format!("{key} = {i}: must not be negative")),
            toml::Value::Integer(0) if SIZE_TABLES.contains(&table) => {
                Err(format!("{key} = 0: a network size must be at least 1"))
            }
            toml::Value::Array(a) => {
                a.iter().enumerate().try_for_each(|(i, x)| walk(x, &format!("{key}[{i}]"), table, signed))
            }
            toml::Value::Table(t) => t.iter().try_for_each(|(k, x)| {
                walk(x, &format!("{key}.{k}"), table, signed || SIGNED_KEYS.contains(&k.as_str()))
            }),
            _ => Ok(()),
        }
    }
    for (k, v) in tree {
        walk(v, k, k, SIGNED_KEYS.contains(&k.as_str()))?;
    }
    let num = |table: &str, key: &str| {
        tree.get(table).and_then(|t| t.get(key)).and_then(|v| match v {
            toml::Value::Integer(i) => Some(*i as f64),
            toml::Value::Float(f) => Some(*f),
            _ => None,
        })
    };
    for key in ["steps", "batch", "checkpoint_every", "log_every"] {
        if num("schedule", key) == Some(0.0) {
            return Err(format!("schedule.{key} = 0: must be at least 1"));
        }
    }
    for key in ["beta1", "beta2"] {
        if num("optim", key).is_some_and(|b| b >= 1.0) {
            return Err(format!("optim.{key} must be below 1"));
        }
    }
    if num("optim", "epsilon") == Some(0.0) {
        return Err("optim.epsilon = 0: must be positive".into());
    }
    if let (Some(lr), Some(min)) = (num("optim", "lr"), num("optim", "min_lr"))
        && min > lr
    {
        return Err(format!("optim.min_lr = {min} is above optim.lr = {lr}"));
    }
    Ok(())
}

/// The recipe parsed; errors name the line and the key.
fn parse<R: for<'de> Deserialize<'de>>(path: &Path, text: &str) -> Result<R, TrainError> {
    toml::from_str(text).map_err(|e| {
        // One line: where, and what (toml's own message spans several).
        let at = e.span().map_or(String::new(), |s| {
            let before = &text[..s.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            let text_of_line = text.lines().nth(line - 1).unwrap_or("").trim();
            format!("line {line}, column {col} ({text_of_line}): ")
        });
        TrainError::Recipe(path.to_path_buf(), format!("{at}{}", e.message().replace('\n', " ")))
    })
}

/// The data folder a recipe names, relative to the working directory, unless `--data`
/// overrides it.
pub fn data_dir(recipe_data: &str, cli: Option<&Path>) -> PathBuf {
    cli.map_or_else(|| PathBuf::from(recipe_data), Path::to_path_buf)
}

/// Every committed recipe `recipes/<model>-*.toml`, parsed (for the tests that check
/// them all).
#[cfg(test)]
pub(crate) fn committed<R: for<'de> Deserialize<'de>>(model: &str) -> Vec<R> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("recipes/")
        .map(|e| e.expect("an entry").path())
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(&format!("{model}-"))))
        .collect();
    paths.sort();
    assert!(paths.len() >= 2, "recipes/{model}-*.toml: a CPU and a paper scale at least");
    paths.iter().map(|p| read(p).unwrap_or_else(|e| panic!("{e}"))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn optim(decay: Decay) -> Optim {
        Optim {
            lr: 1.0,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            weight_decay: 0.0,
            warmup_steps: 10,
            decay,
            min_lr: 0.0,
        }
    }

    #[test]
    fn schedules_start_warm_and_end_where_they_say() {
        let o = optim(Decay::Cosine);
        assert!((o.lr_at(0, 110) - 0.1).abs() < 1e-12);
        assert!((o.lr_at(9, 110) - 1.0).abs() < 1e-12);
        assert!((o.lr_at(60, 110) - 0.5).abs() < 1e-12);
        assert!(o.lr_at(110, 110).abs() < 1e-12);
        let l = optim(Decay::Linear);
        assert!((l.lr_at(40, 110) - 1.0).abs() < 1e-12);
        assert!((l.lr_at(85, 110) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn out_of_range_values_are_named_by_key() {
        let check = |text: &str| check_ranges(&toml::from_str::<toml::Table>(text).expect("toml"));
        let good = "[optim]\nlr = 1e-3\n[schedule]\nsteps = 3\nbatch = 1\ncheckpoint_every = 1\n[model]\nwidths = [8, 16]\nkeypoints_mm = [[-1.0, 0.0, 2.0]]\n";
        assert_eq!(check(good), Ok(()));
        for (bad, key) in [
            ("[optim]\nlr = nan\n", "optim.lr"),
            ("[optim]\nlr = inf\n", "optim.lr"),
            ("[optim]\nlr = -1e-3\n", "optim.lr"),
            ("[schedule]\nbatch = 0\n", "schedule.batch"),
            ("[schedule]\nsteps = 0\n", "schedule.steps"),
            ("[schedule]\ncheckpoint_every = 0\n", "schedule.checkpoint_every"),
            ("[model]\nwidths = [8, 0]\n", "model.widths[1]"),
            ("[augment]\nnoise = -0.1\n", "augment.noise"),
            ("[optim]\nlr = 1e-3\nbeta1 = 1.0\n", "optim.beta1"),
        ] {
            let e = check(bad).expect_err(bad);
            assert!(e.contains(key), "{bad}: {e}");
        }
        // Learning rate 0 is allowed: a wiring check of `init` keeps the weights as they are.
        assert_eq!(check("[optim]\nlr = 0.0\n"), Ok(()));
    }

    #[test]
    fn an_unknown_key_is_named() {
        #[derive(Debug, Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct R {
            schedule: Schedule,
        }
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("r.toml");
        std::fs::write(&p, "[schedule]\nsteps = 3\nbatch = 1\ncheckpoint_every = 1\nbatchsize = 2\n").expect("w");
        let e = read::<R>(&p).expect_err("unknown key").to_string();
        assert!(e.contains("r.toml") && e.contains("batchsize"), "{e}");
        std::fs::write(&p, "[schedule]\nsteps = \"3\"\nbatch = 1\ncheckpoint_every = 1\n").expect("w");
        let e = read::<R>(&p).expect_err("wrong type").to_string();
        assert!(e.contains("steps"), "{e}");
    }
}
