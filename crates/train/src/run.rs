//! The run folder `runs/<model>/`: resumable checkpoints (weights and optimiser state)
//! and the training log, outside the committed `checkpoints/`.
//!
//! A checkpoint is a folder `step-<N>/` holding `model.bpk` and `optim.bpk`, made under
//! a temporary name and renamed whole; `latest.json` is then replaced atomically to name
//! it, and older checkpoint folders are removed. A kill at any moment leaves either the
//! old or the new checkpoint complete, never a mix.

use crate::TrainError;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The format version of run folders and checkpoints.
pub const VERSION: u32 = 1;

/// `latest.json`: which checkpoint is current.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Latest {
    /// The model trained (`seg`, `pix2pix`, `pose`).
    pub model: String,
    /// [`VERSION`].
    pub version: u32,
    /// Optimiser steps done.
    pub step: usize,
    /// The checkpoint folder, relative to the run folder.
    pub dir: String,
    /// The recipe the run was started with, as TOML: a resume with another recipe is refused.
    pub recipe: String,
    /// Loss sums of the steps after the last log line (a run stopped between log lines),
    /// so the resumed log is the uninterrupted one.
    #[serde(default)]
    pub pending: Pending,
}

/// Loss sums since the last log line.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Pending {
    /// (name, sum) per loss.
    pub sums: Vec<(String, f64)>,
    /// Steps summed.
    pub steps: usize,
    /// Seconds they took.
    pub secs: f64,
}

/// The losses of the steps since the last log line, their count and time: what a log
/// line averages, and what a checkpoint carries over a stop ([`Pending`]).
#[derive(Debug)]
pub struct Ledger {
    sums: Vec<(String, f64)>,
    steps: usize,
    start: Instant,
    carried_secs: f64,
}

impl Ledger {
    /// Starts from what a checkpoint carried (nothing for a fresh run).
    pub fn new(p: &Pending) -> Self {
        Self { sums: p.sums.clone(), steps: p.steps, start: Instant::now(), carried_secs: p.secs }
    }

    /// Adds step `done`'s losses, by name (the same names in the same order every step).
    /// A loss that is not finite stops the run: the weights it would save are broken, so
    /// the last checkpoint in `runs/` stays the current one and nothing else is written.
    pub fn add(&mut self, done: usize, vals: &[(&str, f64)]) -> Result<(), TrainError> {
        if let Some((name, v)) = vals.iter().find(|(_, v)| !v.is_finite()) {
            return Err(TrainError::Invalid(format!(
                "step {done}: the {name} loss is {v}; training stopped, the last checkpoint in runs/ is kept (a lower lr, or --resume from it)"
            )));
        }
        if self.sums.is_empty() {
            self.sums = vals.iter().map(|(n, _)| ((*n).to_owned(), 0.0)).collect();
        }
        for (s, v) in self.sums.iter_mut().zip(vals) {
            s.1 += v.1;
        }
        self.steps += 1;
        Ok(())
    }

    /// The log line of the steps since the last one (their mean losses and throughput at
    /// `batch` images a step), with the validation scores `val` computes (its time not
    /// counted), and a fresh start.
    pub fn line<E>(
        &mut self,
        step: usize,
        lr: f64,
        batch: usize,
        val: impl FnOnce() -> Result<Option<serde_json::Map<String, serde_json::Value>>, E>,
    ) -> Result<LogLine, E> {
        let secs = self.start.elapsed().as_secs_f64() + self.carried_secs;
        self.carried_secs = 0.0;
        let mut losses = serde_json::Map::new();
        for (n, s) in &self.sums {
            losses.insert(n.clone(), serde_json::json!(s / self.steps as f64));
        }
        let images_per_s = (self.steps * batch) as f64 / secs.max(1e-9);
        let val = val()?;
        self.sums.iter_mut().for_each(|s| s.1 = 0.0);
        self.start = Instant::now();
        self.steps = 0;
        Ok(LogLine { step, lr, losses, images_per_s, val })
    }

    /// What a checkpoint written now carries over a stop.
    pub fn pending(&self) -> Pending {
        Pending {
            sums: if self.steps == 0 { Vec::new() } else { self.sums.clone() },
            steps: self.steps,
            secs: self.start.elapsed().as_secs_f64() + self.carried_secs,
        }
    }
}

/// One line of `log.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    /// Steps done when the line was written.
    pub step: usize,
    /// Learning rate of the last step.
    pub lr: f64,
    /// Mean losses over the steps since the previous line, by name.
    pub losses: serde_json::Map<String, serde_json::Value>,
    /// Training throughput since the previous line.
    pub images_per_s: f64,
    /// Validation scores, on checkpoint lines.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val: Option<serde_json::Map<String, serde_json::Value>>,
}

/// Where a run continues: its step, its log so far and the losses pending since the last
/// log line (all empty for a fresh run).
#[derive(Debug, Clone, Default)]
pub struct Resumed {
    /// Steps done.
    pub step: usize,
    /// The log lines so far.
    pub log: Vec<LogLine>,
    /// The losses since the last log line.
    pub pending: Pending,
}

/// The training loop every single-network trainer shares: begun afresh or resumed
/// ([`Trainer::begin`]), each step ended by [`Trainer::step`] (Adam's step, the losses
/// logged, validation and checkpoints on the schedule's cadence).
pub struct Trainer<'a> {
    /// The run folder.
    pub run: Run,
    /// Adam's state.
    pub optim: ModuleOptimizer,
    /// The log lines so far.
    pub log: Vec<LogLine>,
    /// Steps done already when this invocation began.
    pub start: usize,
    /// The last step of this invocation ([`end_step`]).
    pub end: usize,
    /// The schedule's steps.
    pub total: usize,
    ledger: Ledger,
    sched: &'a crate::recipe::Schedule,
    recipe_toml: String,
    progress: &'a dyn crate::Progress,
}

/// A recipe the training loop begins from ([`run_recipe!`] implements it).
pub trait RunRecipe: Serialize {
    /// The model's name: its run folder's and its checkpoint's.
    const MODEL: &'static str;
    /// The seed, Adam, the schedule and the checkpoint to start from (`init`).
    fn run(&self) -> (u64, &crate::recipe::Optim, &crate::recipe::Schedule, Option<&Path>);
}

/// A network config the training loop builds afresh or loads from a recipe's `init`
/// checkpoint ([`trainable!`] implements it).
pub trait Trainable {
    /// The network.
    type Net: Module;
    /// Freshly initialised weights.
    fn fresh(&self, device: &Device) -> Self::Net;
    /// The weights of the checkpoint `dir`, or what keeps them from being this network's.
    fn from_init(&self, dir: &Path, device: &Device) -> Result<Self::Net, String>;
}

/// `fresh` with the weights of the checkpoint folder `dir` (a recipe's `init`), loaded
/// into its parameters on the autodiff device as leaves (no `to_device`, which would make
/// them outputs of a graph; as [`Run::load`]).
pub fn init_weights<M: Module>(fresh: M, dir: &Path) -> Result<M, String> {
    let p = dir.join("model.bpk");
    fresh.try_load_file(&p).map_err(|e| format!("init: {}: {e}", p.display()))
}

/// `run_recipe!(Recipe, "model")`: [`RunRecipe`] for a recipe with `seed`, `optim`,
/// `schedule` and `init` fields.
macro_rules! run_recipe {
    ($recipe:ty, $model:literal) => {
        impl crate::run::RunRecipe for $recipe {
            const MODEL: &'static str = $model;
            fn run(&self) -> (u64, &crate::recipe::Optim, &crate::recipe::Schedule, Option<&std::path::Path>) {
                (self.seed, &self.optim, &self.schedule, self.init.as_deref())
            }
        }
    };
}

/// `trainable!(Config, Net, init_from)`: [`Trainable`] for a config whose `init` builds
/// the network, `init_from(dir, &config, device)` loading a checkpoint's.
macro_rules! trainable {
    ($cfg:ty, $net:ty, $init_from:path) => {
        impl crate::run::Trainable for $cfg {
            type Net = $net;
            fn fresh(&self, device: &burn::tensor::Device) -> $net {
                self.init(device)
            }
            fn from_init(&self, dir: &std::path::Path, device: &burn::tensor::Device) -> Result<$net, String> {
                $init_from(dir, self, device)
            }
        }
    };
}

impl<'a> Trainer<'a> {
    /// The autodiff device seeded with the recipe's seed, the network of `cfg` (fresh, or
    /// from the recipe's `init` checkpoint: an error there names the recipe) and the loop
    /// in `<runs>/<model>` with Adam as the recipe says, begun afresh or resumed
    /// ([`Run::begin`]).
    pub fn begin<R: RunRecipe, C: Trainable>(
        job: &crate::Job,
        recipe: &'a R,
        cfg: &C,
        device: &Device,
        progress: &'a dyn crate::Progress,
    ) -> Result<(Device, C::Net, Self), TrainError> {
        let recipe_toml = toml::to_string(recipe).map_err(|e| TrainError::Invalid(e.to_string()))?;
        let (seed, optim, sched, init) = recipe.run();
        let ad = device.clone().autodiff();
        ad.seed(seed);
        let run = Run::new(&job.runs, R::MODEL);
        let model = match init {
            Some(dir) => cfg.from_init(dir, &ad).map_err(|e| TrainError::Recipe(job.recipe_path.clone(), e))?,
            None => cfg.fresh(&ad),
        };
        let (model, optim, resumed) = run.begin(job, &recipe_toml, (model, optim.adam()), &ad)?;
        let end = end_step(job, resumed.step, sched.steps)?;
        progress.start(resumed.step, sched.steps);
        let trainer = Self {
            run,
            optim,
            log: resumed.log,
            start: resumed.step,
            end,
            total: sched.steps,
            ledger: Ledger::new(&resumed.pending),
            sched,
            recipe_toml,
            progress,
        };
        Ok((ad, model, trainer))
    }

    /// Ends step `step` (0-based): `model` stepped down the gradient of `loss` at `lr`,
    /// the step's losses `vals` (the total first) added and reported, then what
    /// [`Run::after_step`] does, `val` scoring the stepped model where a line asks.
    pub fn step<M: Module>(
        &mut self,
        (step, lr): (usize, f64),
        (model, loss): (M, burn::tensor::Tensor<1>),
        vals: &[(&'static str, f64)],
        val: impl FnOnce(&M) -> Result<serde_json::Map<String, serde_json::Value>, TrainError>,
    ) -> Result<M, TrainError> {
        let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &model);
        let model = self.optim.step(lr, model, grads);
        let done = step + 1;
        self.ledger.add(done, vals)?;
        self.progress.step(done, vals[0].1, lr);
        self.run.after_step(
            (done, self.end, self.total),
            (lr, self.sched),
            (&mut self.ledger, &mut self.log),
            (&model, &self.optim, &self.recipe_toml),
            || val(&model),
        )?;
        Ok(model)
    }

    /// The log, and whether the schedule is done (then the trainer writes the
    /// inference checkpoint).
    pub fn finish(self) -> (Vec<LogLine>, bool) {
        self.progress.finish();
        (self.log, self.end == self.total)
    }
}

/// A step's losses as the log names them: `("total", loss)` first, then `parts`.
pub fn named(
    loss: &burn::tensor::Tensor<1>,
    parts: &[(&'static str, burn::tensor::Tensor<1>)],
) -> Vec<(&'static str, f64)> {
    std::iter::once(("total", crate::scalar(loss))).chain(parts.iter().map(|(n, t)| (*n, crate::scalar(t)))).collect()
}

/// The last step of this invocation: the recipe's `total`, or `--stop-after` when it is
/// lower; a `--stop-after` at or below the step a run resumes from is an error, not a
/// run that does nothing.
pub fn end_step(job: &crate::Job, start: usize, total: usize) -> Result<usize, TrainError> {
    match job.stop_after {
        Some(s) if s <= start && start < total => Err(TrainError::Invalid(format!(
            "--stop-after {s}: the run in {} is at step {start} already",
            job.runs.display()
        ))),
        Some(s) => Ok(s.min(total).max(start)),
        None => Ok(total),
    }
}

/// A run folder.
#[derive(Debug, Clone)]
pub struct Run {
    dir: PathBuf,
    model: String,
}

impl Run {
    /// The run folder of `model` under `root` (normally `runs/`).
    pub fn new(root: &Path, model: &str) -> Self {
        Self { dir: root.join(model), model: model.to_owned() }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn log_path(&self) -> PathBuf {
        self.dir.join("log.jsonl")
    }

    /// Starts afresh: refuses a folder that holds a checkpoint unless `overwrite`.
    pub fn start(&self, overwrite: bool) -> Result<(), TrainError> {
        if self.dir.join("latest.json").exists() && !overwrite {
            return Err(TrainError::Invalid(format!(
                "{}: a run is already there; continue it with --resume or start again with --overwrite",
                self.dir.display()
            )));
        }
        if self.dir.exists() {
            std::fs::remove_dir_all(&self.dir).map_err(|e| TrainError::Io(self.dir.clone(), e))?;
        }
        std::fs::create_dir_all(&self.dir).map_err(|e| TrainError::Io(self.dir.clone(), e))
    }

    /// The current checkpoint, checked against the model and recipe.
    pub fn latest(&self, recipe_toml: &str) -> Result<Latest, TrainError> {
        let p = self.dir.join("latest.json");
        if !p.exists() {
            return Err(TrainError::Invalid(format!("{}: no checkpoint to resume from", self.dir.display())));
        }
        let latest: Latest = formats::io::read_json(&p)?;
        if latest.model != self.model || latest.version != VERSION {
            return Err(TrainError::Invalid(format!(
                "{}: a checkpoint of {} version {}, not of {} version {VERSION}",
                p.display(),
                latest.model,
                latest.version,
                self.model
            )));
        }
        if latest.recipe != recipe_toml {
            return Err(TrainError::Invalid(format!(
                "{}: the run was started with another recipe; resume it with the same one",
                p.display()
            )));
        }
        Ok(latest)
    }

    /// What follows step `done` of a run whose invocation ends at `end` and whose
    /// schedule at `total`: a log line on the schedule's cadence and at the end of the
    /// schedule (with the scores `val` computes, on lines that fall on a checkpoint or
    /// the end, where the schedule asks for validation), and a checkpoint of `model` and
    /// `optim` every `checkpoint_every` steps and at `end`. Log lines fall on the cadence
    /// only, so a run stopped and resumed logs what an uninterrupted one does.
    pub fn after_step<M: Module>(
        &self,
        (done, end, total): (usize, usize, usize),
        (lr, sched): (f64, &crate::recipe::Schedule),
        (ledger, log): (&mut Ledger, &mut Vec<LogLine>),
        (model, optim, recipe_toml): (&M, &ModuleOptimizer, &str),
        val: impl FnOnce() -> Result<serde_json::Map<String, serde_json::Value>, TrainError>,
    ) -> Result<(), TrainError> {
        let checkpoint = done % sched.checkpoint_every == 0 || done == end;
        if done % sched.log_every == 0 || done == total {
            let validate = (checkpoint || done == total) && sched.val_images > 0;
            let line = ledger.line(done, lr, sched.batch, || validate.then(val).transpose())?;
            self.append_log(&line)?;
            log.push(line);
        }
        if checkpoint {
            self.save(done, model, optim, recipe_toml, ledger.pending())?;
        }
        Ok(())
    }

    /// Writes a checkpoint of `step` (weights and optimiser state) and makes it current.
    pub fn save<M: Module>(
        &self,
        step: usize,
        model: &M,
        optim: &ModuleOptimizer,
        recipe_toml: &str,
        pending: Pending,
    ) -> Result<(), TrainError> {
        self.save_with(step, recipe_toml, pending, |tmp| {
            model.clone().save_file(tmp.join("model.bpk")).map_err(|e| TrainError::Record(tmp.join("model.bpk"), e))?;
            optim.save(tmp.join("optim.bpk")).map_err(|e| TrainError::Record(tmp.join("optim.bpk"), e))
        })
    }

    /// Writes a checkpoint of `step` whose files `write` puts into the folder it is given
    /// (several networks and optimisers), and makes it current.
    pub fn save_with(
        &self,
        step: usize,
        recipe_toml: &str,
        pending: Pending,
        write: impl FnOnce(&Path) -> Result<(), TrainError>,
    ) -> Result<(), TrainError> {
        let name = format!("step-{step:07}");
        let tmp = self.dir.join(format!("{name}.tmp-{}", std::process::id()));
        let fin = self.dir.join(&name);
        std::fs::create_dir_all(&tmp).map_err(|e| TrainError::Io(tmp.clone(), e))?;
        write(&tmp)?;
        if fin.exists() {
            std::fs::remove_dir_all(&fin).map_err(|e| TrainError::Io(fin.clone(), e))?;
        }
        std::fs::rename(&tmp, &fin).map_err(|e| TrainError::Io(fin.clone(), e))?;
        let latest = Latest {
            model: self.model.clone(),
            version: VERSION,
            step,
            dir: name.clone(),
            recipe: recipe_toml.into(),
            pending,
        };
        formats::io::write_json(&self.dir.join("latest.json"), &latest)?;
        // Older checkpoints go once the new one is current.
        let entries = std::fs::read_dir(&self.dir).map_err(|e| TrainError::Io(self.dir.clone(), e))?;
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.starts_with("step-") && n != name {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
        Ok(())
    }

    /// Starts the run afresh or, with `job.resume`, loads its current checkpoint into
    /// `model` and `optim`; gives them back with where training continues: the step,
    /// the log so far and the losses pending since the last log line.
    pub fn begin<M: Module>(
        &self,
        job: &crate::Job,
        recipe_toml: &str,
        (model, optim): (M, ModuleOptimizer),
        device: &Device,
    ) -> Result<(M, ModuleOptimizer, Resumed), TrainError> {
        if !job.resume {
            self.start(job.overwrite)?;
            return Ok((model, optim, Resumed::default()));
        }
        let latest = self.latest(recipe_toml)?;
        let (model, optim) = self.load(&latest, model, optim, device)?;
        let log = self.log_until(latest.step)?;
        Ok((model, optim, Resumed { step: latest.step, log, pending: latest.pending }))
    }

    /// Loads the current checkpoint into `model` and `optim`.
    pub fn load<M: Module>(
        &self,
        latest: &Latest,
        model: M,
        optim: ModuleOptimizer,
        device: &Device,
    ) -> Result<(M, ModuleOptimizer), TrainError> {
        let d = self.dir.join(&latest.dir);
        // The record's tensors land on each parameter's device (the autodiff one), as
        // leaves: no `to_device` here, which would make them outputs of a graph.
        let _ = device;
        let model = model.try_load_file(d.join("model.bpk")).map_err(|e| TrainError::Record(d.join("model.bpk"), e))?;
        let optim = optim.load(d.join("optim.bpk")).map_err(|e| TrainError::Record(d.join("optim.bpk"), e))?;
        Ok((model, optim))
    }

    /// The log lines up to and including `step` (a resumed run drops what followed its
    /// checkpoint and rewrites the file so).
    pub fn log_until(&self, step: usize) -> Result<Vec<LogLine>, TrainError> {
        let p = self.log_path();
        let text = match std::fs::read_to_string(&p) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(TrainError::Io(p, e)),
        };
        let mut lines = Vec::new();
        for (i, l) in text.lines().enumerate() {
            // A kill can cut the last line short: it is after the checkpoint anyway.
            let Ok(line) = serde_json::from_str::<LogLine>(l) else {
                if i + 1 == text.lines().count() {
                    break;
                }
                return Err(TrainError::Invalid(format!("{}: line {} is not a log line", p.display(), i + 1)));
            };
            if line.step <= step {
                lines.push(line);
            }
        }
        let mut out = String::new();
        for l in &lines {
            out.push_str(&serde_json::to_string(l).map_err(|e| TrainError::Invalid(e.to_string()))?);
            out.push('\n');
        }
        formats::io::write_atomic(&p, out.as_bytes())?;
        Ok(lines)
    }

    /// Appends a log line (flushed, so `tail -f` follows it).
    pub fn append_log(&self, line: &LogLine) -> Result<(), TrainError> {
        let p = self.log_path();
        let mut f =
            std::fs::OpenOptions::new().create(true).append(true).open(&p).map_err(|e| TrainError::Io(p.clone(), e))?;
        let s = serde_json::to_string(line).map_err(|e| TrainError::Invalid(e.to_string()))?;
        writeln!(f, "{s}").map_err(|e| TrainError::Io(p, e))
    }
}
