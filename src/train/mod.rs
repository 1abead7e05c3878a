//! The one trainer every model uses. A model supplies a [`Task`] (the loss of a micro-batch as named
//! terms, optionally its own validation metrics) and a [`Dataset`] of indexable examples; the trainer
//! owns the rest: seeded data order, micro-batch gradient accumulation, clipping, the learning-rate
//! schedule, an [`Optimizer`] over [`ParamGroups`], EMA, validation every K steps, a progress bar, a
//! JSON-lines metrics log ([`log`]), atomic checkpoints with bit-identical resume, SIGINT/SIGTERM
//! handling (finish the step, checkpoint, return) and a loss-curve PNG ([`plot`]).
//!
//! Determinism: step `s` trains on data positions `s B .. (s + 1) B` of an endless stream whose
//! epoch `e` is a permutation of the dataset drawn from the run's RNG split by `e`; micro-batch `i` of
//! step `s` gets the RNG split by `(s, i)`, validation batch `j` the one split by `j`. Nothing depends
//! on wall time or the thread count, so a run stopped at any step and resumed from its checkpoint ends
//! with the same bits as one that ran through.
//!
//! Files in the run directory: `checkpoint.safetensors` (weights, optimiser, EMA, RNG, step, data
//! position), `metrics.jsonl`, `loss.png`.

pub mod log;
pub mod plot;

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rigel_kernels::signal::StopGuard;
pub use rigel_kernels::signal::StopSignal;
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::nn::io::IoError;
use crate::nn::Module;
use crate::optim::checkpoint::{load_checkpoint, save_checkpoint, CheckpointError, Progress};
use crate::optim::{clip_grad_norm, grad_norm, CosineSchedule, Ema, Optimizer, ParamGroups};
use crate::rng::Rng;
use crate::tensor::{no_grad, Tensor, TensorError};
use log::MetricsLog;

/// Errors a task or dataset reports; the trainer passes them on with the step.
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const METRICS_FILE: &str = "metrics.jsonl";
pub const LOSS_CURVE_FILE: &str = "loss.png";

/// RNG streams split off the run's stream.
const DATA_STREAM: u64 = 0;
const TRAIN_STREAM: u64 = 1;
const VALIDATION_STREAM: u64 = 2;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("bad training configuration: {0}")]
    Config(String),
    #[error("{path}: {detail}")]
    Mismatch { path: PathBuf, detail: String },
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    File(#[from] IoError),
    #[error(transparent)]
    Write(#[from] crate::fs::WriteError),
    #[error("{path}: cannot write the loss curve: {detail}")]
    Plot { path: PathBuf, detail: String },
    #[error("step {step}: {source}")]
    Task { step: u64, source: BoxError },
    #[error("step {step}: {source}")]
    Tensor { step: u64, source: TensorError },
    #[error("step {step}: loss term `{term}` is {detail}")]
    BadTerm { step: u64, term: String, detail: String },
    #[error("step {step}: {what} is {value}; the step was not applied")]
    NonFinite { step: u64, what: String, value: f32 },
}

/// How a run trains. `steps` counts optimiser steps; `schedule` gives the learning rate of each.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub seed: u64,
    pub steps: u64,
    /// Examples per optimiser step.
    pub batch_size: usize,
    /// Micro-batches each step's batch is split into, their gradients accumulated (1: none).
    pub micro_batches: usize,
    pub schedule: CosineSchedule,
    /// Clips the global gradient norm of the trainable parameters.
    pub clip_grad_norm: Option<f32>,
    pub ema_decay: Option<f32>,
    /// A `train` line in the metrics log every this many steps (and at the last step).
    pub log_every: u64,
    /// Validation every this many steps (and at the last step), when a validation set is given.
    pub validate_every: Option<u64>,
    /// A checkpoint every this many steps; one is always written when a run stops.
    pub checkpoint_every: Option<u64>,
    /// Draws a progress bar on stderr (only when it is a terminal).
    pub progress: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 0,
            steps: 1000,
            batch_size: 32,
            micro_batches: 1,
            schedule: CosineSchedule { base_lr: 1e-3, min_lr: 1e-4, warmup: 100, total: 1000 },
            clip_grad_norm: Some(1.0),
            ema_decay: None,
            log_every: 10,
            validate_every: None,
            checkpoint_every: Some(1000),
            progress: true,
        }
    }
}

impl TrainConfig {
    fn check(&self) -> Result<(), TrainError> {
        let bad = |detail: &str| Err(TrainError::Config(detail.to_string()));
        if self.batch_size == 0 {
            return bad("batch_size is 0");
        }
        if self.micro_batches == 0 || self.micro_batches > self.batch_size {
            return bad("micro_batches must be between 1 and batch_size");
        }
        if self.log_every == 0 || self.validate_every == Some(0) || self.checkpoint_every == Some(0) {
            return bad("log_every, validate_every and checkpoint_every must be at least 1");
        }
        if self.ema_decay.is_some_and(|d| !(0.0..1.0).contains(&d)) {
            return bad("ema_decay must be in [0, 1)");
        }
        Ok(())
    }
}

/// Examples by index; what the trainer draws batches from.
pub trait Dataset {
    type Example;

    fn len(&self) -> usize;

    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn get(&self, index: usize) -> Result<Self::Example, BoxError>;
}

impl<T: Clone> Dataset for [T] {
    type Example = T;

    fn len(&self) -> usize {
        <[T]>::len(self)
    }

    fn get(&self, index: usize) -> Result<T, BoxError> {
        Ok(self[index].clone())
    }
}

/// Named scalar loss terms; the trainer differentiates their sum (weight them inside the task).
#[derive(Clone, Default)]
pub struct LossTerms(Vec<(String, Tensor)>);

impl LossTerms {
    pub fn new() -> LossTerms {
        LossTerms::default()
    }

    pub fn with(mut self, name: &str, value: Tensor) -> LossTerms {
        self.0.push((name.to_string(), value));
        self
    }

    /// The terms' values in order.
    pub fn values(&self) -> Result<Vec<(String, f64)>, TensorError> {
        self.0.iter().map(|(n, t)| Ok((n.clone(), t.item()? as f64))).collect()
    }
}

/// What a model trains on: the loss of one micro-batch, and validation metrics.
///
/// `Sync` with `Sync` examples, as validation runs under [`crate::tensor::no_grad`], whose work may move to
/// another thread.
pub trait Task: Sync {
    type Example: Sync;

    /// The loss terms of `examples` (one micro-batch, a mean over it); `rng` is this micro-batch's
    /// own stream (dropout, noise).
    fn loss(&self, examples: &[Self::Example], rng: &mut Rng) -> Result<LossTerms, BoxError>;

    /// Metrics of one validation batch, which the trainer averages over the validation set weighted
    /// by batch size (run without recording gradients). Default: the loss terms and their sum `loss`.
    fn validate(&self, examples: &[Self::Example], rng: &mut Rng) -> Result<Vec<(String, f64)>, BoxError> {
        let values = self.loss(examples, rng)?.values()?;
        let total = values.iter().map(|(_, v)| v).sum();
        Ok(std::iter::once(("loss".to_string(), total)).chain(values).collect())
    }
}

/// How [`Trainer::fit`] ended; a checkpoint of the final step is on disk in every case.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// All `steps` steps are done.
    Finished,
    /// Stopped at the step asked for ([`Trainer::fit_until`]).
    Paused { step: u64 },
    /// A signal arrived; the step in progress was finished.
    Interrupted { step: u64, signal: StopSignal },
}

/// What one step measured.
struct StepStats {
    lr: f32,
    grad_norm: f32,
    loss: f64,
    terms: Vec<(String, f64)>,
}

/// The trainer's part of the checkpoint's `extra`.
#[derive(Serialize, Deserialize)]
struct DataPosition {
    /// Examples consumed so far (the next one's data position).
    position: u64,
    seed: u64,
    batch_size: usize,
}

pub struct Trainer<O: Optimizer> {
    config: TrainConfig,
    dir: PathBuf,
    groups: ParamGroups,
    optimizer: O,
    ema: Option<Ema>,
    /// The run's stream: only ever split, so it is the same at every step.
    rng: Rng,
    step: u64,
    position: u64,
    /// The permutation of the current epoch: `(epoch, dataset length, order)`.
    order: Option<(u64, usize, Vec<usize>)>,
    log: MetricsLog,
}

impl<O: Optimizer> Trainer<O> {
    /// Starts a run in `dir`, or resumes it when `dir` holds a checkpoint: weights, optimiser state,
    /// EMA, step and data position come from it, and the metrics log is cut back to its step.
    pub fn start(
        config: TrainConfig,
        dir: &Path,
        groups: ParamGroups,
        mut optimizer: O,
    ) -> Result<Trainer<O>, TrainError> {
        config.check()?;
        std::fs::create_dir_all(dir).map_err(|source| TrainError::Io { path: dir.to_path_buf(), source })?;
        let checkpoint = dir.join(CHECKPOINT_FILE);
        let log_path = dir.join(METRICS_FILE);
        let (rng, ema, step, position, log) = if checkpoint.exists() {
            let resumed = load_checkpoint(&checkpoint, &groups, &mut optimizer)?;
            let mismatch = |detail: String| TrainError::Mismatch { path: checkpoint.clone(), detail };
            let data: DataPosition = serde_json::from_value(resumed.progress.extra)
                .map_err(|e| mismatch(format!("no trainer data position: {e}")))?;
            if (data.seed, data.batch_size) != (config.seed, config.batch_size) {
                return Err(mismatch(format!(
                    "written with seed {} and batch size {}, the configuration has {} and {}",
                    data.seed, data.batch_size, config.seed, config.batch_size
                )));
            }
            let (want, have) = (config.ema_decay, resumed.ema.as_ref().map(|e| e.decay));
            if want != have {
                return Err(mismatch(format!("EMA decay {have:?} in the checkpoint, {want:?} configured")));
            }
            let step = resumed.progress.step;
            let log = MetricsLog::resume(&log_path, step)?;
            (resumed.progress.rng, resumed.ema, step, data.position, log)
        } else {
            let ema = config.ema_decay.map(|d| Ema::new(&groups.trainable(), d));
            (Rng::new(config.seed), ema, 0, 0, MetricsLog::create(&log_path)?)
        };
        Ok(Trainer {
            config,
            dir: dir.to_path_buf(),
            groups,
            optimizer,
            ema,
            rng,
            step,
            position,
            order: None,
            log,
        })
    }

    /// Optimiser steps done.
    pub fn step(&self) -> u64 {
        self.step
    }

    pub fn groups(&self) -> &ParamGroups {
        &self.groups
    }

    pub fn optimizer(&self) -> &O {
        &self.optimizer
    }

    pub fn ema(&self) -> Option<&Ema> {
        self.ema.as_ref()
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Trains to the configured number of steps.
    pub fn fit<T, D>(&mut self, task: &T, train: &D, validation: Option<&D>) -> Result<Outcome, TrainError>
    where
        T: Task,
        D: Dataset<Example = T::Example> + ?Sized,
    {
        self.fit_until(task, train, validation, self.config.steps)
    }

    /// Trains up to step `stop` (at most the configured steps), then writes a checkpoint and the loss
    /// curve. SIGINT or SIGTERM ends it early the same way after the step in progress.
    pub fn fit_until<T, D>(
        &mut self,
        task: &T,
        train: &D,
        validation: Option<&D>,
        stop: u64,
    ) -> Result<Outcome, TrainError>
    where
        T: Task,
        D: Dataset<Example = T::Example> + ?Sized,
    {
        if train.is_empty() {
            return Err(TrainError::Config("the training set is empty".to_string()));
        }
        let stop = stop.min(self.config.steps);
        let signals = StopGuard::install();
        let bar = self.progress_bar();
        let mut since = (Instant::now(), self.step);
        let mut outcome =
            if stop == self.config.steps { Outcome::Finished } else { Outcome::Paused { step: stop } };
        while self.step < stop {
            let stats = self.train_step(task, train)?;
            let (step, last) = (self.step, self.step == self.config.steps);
            bar.set_position(step);
            bar.set_message(describe(&stats));
            if step % self.config.log_every == 0 || last {
                let steps_per_s = (step - since.1) as f64 / since.0.elapsed().as_secs_f64().max(1e-9);
                since = (Instant::now(), step);
                self.log.write(&json!({
                    "kind": "train",
                    "step": step,
                    "epoch": self.position as f64 / train.len() as f64,
                    "lr": stats.lr,
                    "grad_norm": stats.grad_norm,
                    "loss": stats.loss,
                    "terms": pairs(&stats.terms),
                    "steps_per_s": steps_per_s,
                }))?;
            }
            if let Some(data) =
                validation.filter(|_| last || self.config.validate_every.is_some_and(|k| step % k == 0))
            {
                self.validate(task, data)?;
            }
            if let Some(signal) = signals.received().filter(|_| self.step < stop) {
                outcome = Outcome::Interrupted { step, signal };
                break;
            }
            if self.step < stop && self.config.checkpoint_every.is_some_and(|k| step % k == 0) {
                self.save()?;
            }
        }
        bar.finish_and_clear();
        self.save()?;
        plot::write_loss_curve(&self.dir.join(METRICS_FILE), &self.dir.join(LOSS_CURVE_FILE))?;
        Ok(outcome)
    }

    fn progress_bar(&self) -> ProgressBar {
        let target =
            if self.config.progress { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() };
        let bar = ProgressBar::with_draw_target(Some(self.config.steps), target);
        let template = "{elapsed_precise} [{bar:30}] step {pos}/{len} {per_sec} ETA {eta} {msg}";
        bar.set_style(ProgressStyle::with_template(template).unwrap_or(ProgressStyle::default_bar()));
        bar.set_position(self.step);
        bar.reset_eta();
        bar
    }

    /// The dataset index at data position `position`.
    fn example_index(&mut self, position: u64, len: usize) -> usize {
        let epoch = position / len as u64;
        if !matches!(&self.order, Some((e, n, _)) if *e == epoch && *n == len) {
            let mut order: Vec<usize> = (0..len).collect();
            self.rng.split(DATA_STREAM).split(epoch).shuffle(&mut order);
            self.order = Some((epoch, len, order));
        }
        let (_, _, order) = self.order.as_ref().expect("set above");
        order[(position % len as u64) as usize]
    }

    fn train_step<T, D>(&mut self, task: &T, train: &D) -> Result<StepStats, TrainError>
    where
        T: Task,
        D: Dataset<Example = T::Example> + ?Sized,
    {
        let step = self.step + 1;
        let batch = self.config.batch_size;
        let examples = (0..batch as u64)
            .map(|k| {
                let index = self.example_index(self.position + k, train.len());
                train.get(index).map_err(|source| TrainError::Task { step, source })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let lr = self.config.schedule.lr(self.step);
        self.optimizer.set_lr(lr);
        self.groups.zero_grad();
        let step_rng = self.rng.split(TRAIN_STREAM).split(self.step);
        let micro = self.config.micro_batches;
        let mut terms: Vec<(String, f64)> = Vec::new();
        for i in 0..micro {
            let part = &examples[i * batch / micro..(i + 1) * batch / micro];
            let weight = part.len() as f32 / batch as f32;
            let loss = task
                .loss(part, &mut step_rng.split(i as u64))
                .map_err(|source| TrainError::Task { step, source })?;
            let total = sum_terms(&loss, &mut terms, weight as f64, step)?;
            total.scale(weight).backward().map_err(|source| TrainError::Tensor { step, source })?;
        }
        let loss = terms.iter().map(|(_, v)| v).sum::<f64>();
        if !loss.is_finite() {
            return Err(TrainError::NonFinite { step, what: "the loss".to_string(), value: loss as f32 });
        }
        let trainable = self.groups.trainable();
        let grad_norm = match self.config.clip_grad_norm {
            Some(max) => clip_grad_norm(&trainable, max),
            None => grad_norm(&trainable),
        };
        if !grad_norm.is_finite() {
            return Err(TrainError::NonFinite {
                step,
                what: "the gradient norm".to_string(),
                value: grad_norm,
            });
        }
        self.optimizer.step(&self.groups);
        if let Some(ema) = &mut self.ema {
            ema.update(&self.groups.trainable());
        }
        self.step = step;
        self.position += batch as u64;
        Ok(StepStats { lr, grad_norm, loss, terms })
    }

    /// Validates on `data` (with the EMA weights too, when there are), and logs a `val` line.
    fn validate<T, D>(&mut self, task: &T, data: &D) -> Result<(), TrainError>
    where
        T: Task,
        D: Dataset<Example = T::Example> + ?Sized,
    {
        let metrics = self.validation_metrics(task, data)?;
        let mut line = json!({ "kind": "val", "step": self.step, "metrics": pairs(&metrics) });
        if let Some(ema) = &self.ema {
            let trainable = self.groups.trainable();
            let live: Vec<Vec<f32>> =
                trainable.named_params().iter().map(|(_, p)| p.get().to_vec()).collect();
            ema.copy_to(&trainable);
            let averaged = self.validation_metrics(task, data);
            for ((_, p), values) in trainable.named_params().into_iter().zip(live) {
                p.set(values).expect("the parameter's own values");
            }
            line["ema_metrics"] = pairs(&averaged?);
        }
        self.log.write(&line)
    }

    fn validation_metrics<T, D>(&self, task: &T, data: &D) -> Result<Vec<(String, f64)>, TrainError>
    where
        T: Task,
        D: Dataset<Example = T::Example> + ?Sized,
    {
        let task_error = |source| TrainError::Task { step: self.step, source };
        let mut sums: Vec<(String, f64)> = Vec::new();
        let batch = self.config.batch_size;
        for (j, start) in (0..data.len()).step_by(batch).enumerate() {
            let examples = (start..(start + batch).min(data.len()))
                .map(|i| data.get(i))
                .collect::<Result<Vec<_>, _>>()
                .map_err(task_error)?;
            let mut rng = self.rng.split(VALIDATION_STREAM).split(j as u64);
            let metrics = no_grad(|| task.validate(&examples, &mut rng)).map_err(task_error)?;
            accumulate(&mut sums, &metrics, examples.len() as f64);
        }
        let count = data.len().max(1) as f64;
        Ok(sums.into_iter().map(|(n, v)| (n, v / count)).collect())
    }

    fn save(&self) -> Result<(), TrainError> {
        let data = DataPosition {
            position: self.position,
            seed: self.config.seed,
            batch_size: self.config.batch_size,
        };
        let progress = Progress {
            step: self.step,
            rng: self.rng.clone(),
            extra: serde_json::to_value(data).expect("data position serialises"),
        };
        let path = self.dir.join(CHECKPOINT_FILE);
        save_checkpoint(&path, &self.groups, &self.optimizer, self.ema.as_ref(), &progress)?;
        Ok(())
    }
}

/// Checks a micro-batch's terms (scalar, uniquely named, not `loss`), adds `weight` times their
/// values to `sums`, and returns their sum to differentiate.
fn sum_terms(
    loss: &LossTerms,
    sums: &mut Vec<(String, f64)>,
    weight: f64,
    step: u64,
) -> Result<Tensor, TrainError> {
    let bad = |term: &str, detail: String| TrainError::BadTerm { step, term: term.to_string(), detail };
    let mut total: Option<Tensor> = None;
    for (k, (name, value)) in loss.0.iter().enumerate() {
        if value.numel() != 1 {
            return Err(bad(name, format!("of shape {:?}, not a scalar", value.shape())));
        }
        if name == "loss" || loss.0[..k].iter().any(|(n, _)| n == name) {
            return Err(bad(name, "named twice (`loss` is the sum of the terms)".to_string()));
        }
        total = Some(match total {
            Some(t) => t.add(value).map_err(|source| TrainError::Tensor { step, source })?,
            None => value.clone(),
        });
    }
    let total = total.ok_or_else(|| bad("", "missing: the task returned no terms".to_string()))?;
    let values = loss.values().map_err(|source| TrainError::Tensor { step, source })?;
    accumulate(sums, &values, weight);
    Ok(total)
}

/// Adds `weight` times each named value to `sums`, keeping first-seen order.
fn accumulate(sums: &mut Vec<(String, f64)>, values: &[(String, f64)], weight: f64) {
    for (name, value) in values {
        match sums.iter_mut().find(|(n, _)| n == name) {
            Some((_, sum)) => *sum += weight * value,
            None => sums.push((name.clone(), weight * value)),
        }
    }
}

fn pairs(values: &[(String, f64)]) -> serde_json::Value {
    values.iter().map(|(n, v)| (n.clone(), json!(v))).collect::<serde_json::Map<_, _>>().into()
}

/// The progress bar's message: loss, terms and learning rate.
fn describe(stats: &StepStats) -> String {
    let terms: String = stats.terms.iter().map(|(n, v)| format!(" {n} {v:.4}")).collect();
    format!("loss {:.4}{terms} lr {:.2e}", stats.loss, stats.lr)
}
