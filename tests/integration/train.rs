//! The trainer end to end on a small model (embedding + linear, layer norm, dropout, linear head) and
//! toy regression data: a run stopped mid-way (in process, or by SIGTERM to a child process) and
//! resumed from its checkpoint ends with the bits of an uninterrupted run, whatever the thread count;
//! gradient accumulation matches the whole batch; parameter groups, data order, the metrics log and
//! the error paths behave as documented.

use std::path::Path;
use std::sync::Mutex;

use rigel::nn::{
    Embedding, Forward, LayerNorm, LayerNormConfig, Linear, Module, Param, ParamStore, VarBuilder,
};
use rigel::optim::{AdamW, AdamWConfig, CosineSchedule, GroupRule, ParamGroups};
use rigel::rng::Rng;
use rigel::tensor::{IndexTensor, Tensor};
use rigel::train::log::read_log;
use rigel::train::{
    BoxError, LossTerms, Outcome, StopSignal, Task, TrainConfig, TrainError, Trainer, CHECKPOINT_FILE,
    LOSS_CURVE_FILE, METRICS_FILE,
};
use serde_json::Value;

const TOKENS: usize = 6;

#[derive(Clone, Debug)]
struct Example {
    id: usize,
    token: usize,
    x: [f32; 4],
    y: f32,
}

fn dataset(count: usize, seed: u64) -> Vec<Example> {
    let mut rng = Rng::new(seed);
    (0..count)
        .map(|id| {
            let token = rng.below(TOKENS as u64) as usize;
            let x = [rng.normal(), rng.normal(), rng.normal(), rng.normal()];
            let y = (x[0] + 0.5 * token as f32).sin() + 0.5 * x[1];
            Example { id, token, x, y }
        })
        .collect()
}

struct Toy {
    emb: Embedding,
    proj: Linear,
    norm: LayerNorm,
    head: Linear,
    params: ParamStore,
}

impl Module for Toy {
    fn named_params(&self) -> Vec<(String, Param)> {
        self.params.named_params()
    }
}

impl Toy {
    fn new(seed: u64) -> Toy {
        let vb = VarBuilder::seeded(seed);
        Toy {
            emb: Embedding::new(&vb.pp("emb"), TOKENS, 8).unwrap(),
            proj: Linear::new(&vb.pp("proj"), 4, 8).unwrap(),
            norm: LayerNorm::new(&vb.pp("norm"), 8, LayerNormConfig::affine(1e-5)).unwrap(),
            head: Linear::new(&vb.pp("head"), 8, 1).unwrap(),
            params: vb.params(),
        }
    }
}

/// Mean squared error plus a small activation penalty, with dropout `p` on the hidden features.
struct Regression {
    model: Toy,
    dropout: f32,
    /// Example ids in the order the trainer handed them out for training (validation runs without
    /// gradient recording).
    seen: Mutex<Vec<usize>>,
    /// Sleep per micro-batch, so a child process is still running when the signal comes.
    delay: std::time::Duration,
    /// Returns a NaN loss at this call.
    nan_at: Option<usize>,
}

impl Regression {
    fn new(seed: u64, dropout: f32) -> Regression {
        Regression {
            model: Toy::new(seed),
            dropout,
            seen: Mutex::new(Vec::new()),
            delay: std::time::Duration::ZERO,
            nan_at: None,
        }
    }
}

impl Task for Regression {
    type Example = Example;

    fn loss(&self, examples: &[Example], rng: &mut Rng) -> Result<LossTerms, BoxError> {
        std::thread::sleep(self.delay);
        let calls = {
            let mut seen = self.seen.lock().unwrap();
            if rigel::tensor::is_grad_enabled() {
                seen.extend(examples.iter().map(|e| e.id));
            }
            seen.len() / examples.len().max(1)
        };
        let n = examples.len();
        let tokens = IndexTensor::from_slice(&examples.iter().map(|e| e.token).collect::<Vec<_>>());
        let x = Tensor::from_vec(examples.iter().flat_map(|e| e.x).collect(), &[n, 4])?;
        let y = Tensor::from_vec(examples.iter().map(|e| e.y).collect(), &[n, 1])?;
        let m = &self.model;
        let h = m.emb.forward(&tokens)?.add(&m.proj.forward(&x)?)?;
        let h = m.norm.forward(&h)?.tanh().dropout(self.dropout, rng)?;
        let mut mse = m.head.forward(&h)?.mse(&y)?;
        if self.nan_at == Some(calls) {
            mse = mse.scale(f32::NAN);
        }
        Ok(LossTerms::new().with("mse", mse).with("l2", h.powf(2.0).mean_all().scale(1e-3)))
    }
}

fn config(steps: u64) -> TrainConfig {
    TrainConfig {
        seed: 11,
        steps,
        batch_size: 8,
        micro_batches: 2,
        schedule: CosineSchedule { base_lr: 1e-2, min_lr: 1e-3, warmup: 3, total: steps },
        clip_grad_norm: Some(1.0),
        ema_decay: Some(0.9),
        log_every: 1,
        validate_every: Some(4),
        checkpoint_every: Some(5),
        progress: false,
    }
}

fn adamw() -> AdamW {
    AdamW::new(AdamWConfig { weight_decay: 0.05, ..Default::default() })
}

fn trainer(task: &Regression, config: TrainConfig, dir: &Path) -> Result<Trainer<AdamW>, TrainError> {
    let groups = ParamGroups::new(task.model.named_params(), &[GroupRule::no_decay()]).unwrap();
    Trainer::start(config, dir, groups, adamw())
}

fn weights(model: &dyn Module) -> Vec<(String, Vec<u32>)> {
    model
        .named_params()
        .into_iter()
        .map(|(n, p)| (n, p.get().to_vec().iter().map(|v| v.to_bits()).collect()))
        .collect()
}

/// The metrics log without its wall-clock field.
fn log_without_timing(dir: &Path) -> Vec<Value> {
    let mut lines = read_log(&dir.join(METRICS_FILE)).unwrap();
    for line in &mut lines {
        line.as_object_mut().unwrap().remove("steps_per_s");
    }
    lines
}

/// A whole run in `dir` from a fresh model: its weights, EMA, optimiser, and log.
fn full_run(config: TrainConfig, dir: &Path, dropout: f32) -> (Vec<(String, Vec<u32>)>, Trainer<AdamW>) {
    let (train, val) = (dataset(40, 1), dataset(12, 2));
    let task = Regression::new(3, dropout);
    let mut t = trainer(&task, config, dir).unwrap();
    assert_eq!(t.fit(&task, &train[..], Some(&val[..])).unwrap(), Outcome::Finished);
    (weights(&task.model), t)
}

#[test]
fn a_resumed_run_ends_with_the_bits_of_an_uninterrupted_one() {
    let (straight_dir, resumed_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (train, val) = (dataset(40, 1), dataset(12, 2));
    let (want, straight) = full_run(config(12), straight_dir.path(), 0.1);

    // Stop after step 7 with the last checkpoint at step 5, as a kill would leave it: the log runs
    // two steps past the checkpoint and ends in a partial line.
    {
        let task = Regression::new(3, 0.1);
        let mut t = trainer(&task, config(12), resumed_dir.path()).unwrap();
        assert_eq!(t.fit_until(&task, &train[..], Some(&val[..]), 5).unwrap(), Outcome::Paused { step: 5 });
        let mut log = std::fs::read_to_string(resumed_dir.path().join(METRICS_FILE)).unwrap();
        let after: Vec<String> = std::fs::read_to_string(straight_dir.path().join(METRICS_FILE))
            .unwrap()
            .lines()
            .filter(|l| serde_json::from_str::<Value>(l).unwrap()["step"].as_u64().unwrap() > 5)
            .take(3)
            .map(|l| format!("{l}\n"))
            .collect();
        log.extend(after);
        log.push_str(r#"{"kind":"train","st"#);
        std::fs::write(resumed_dir.path().join(METRICS_FILE), log).unwrap();
    }

    let task = Regression::new(99, 0.1); // other initial weights: the checkpoint replaces them
    let mut t = trainer(&task, config(12), resumed_dir.path()).unwrap();
    assert_eq!(t.step(), 5);
    assert_eq!(t.fit(&task, &train[..], Some(&val[..])).unwrap(), Outcome::Finished);
    assert_eq!(weights(&task.model), want);
    assert_eq!(t.ema(), straight.ema());
    assert_eq!(t.optimizer(), straight.optimizer());
    assert_eq!(log_without_timing(resumed_dir.path()), log_without_timing(straight_dir.path()));
    let png = image::open(resumed_dir.path().join(LOSS_CURVE_FILE)).unwrap();
    assert_eq!((png.width(), png.height()), (800, 480));
    let leftovers = std::fs::read_dir(resumed_dir.path()).unwrap().count();
    assert_eq!(leftovers, 3, "checkpoint, metrics log and loss curve, no temp files");
}

#[test]
fn training_is_bit_identical_on_one_and_two_threads() {
    let run = |threads: usize| {
        let dir = tempfile::tempdir().unwrap();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let (weights, _) = pool.install(|| full_run(config(6), dir.path(), 0.1));
        (weights, log_without_timing(dir.path()))
    };
    assert_eq!(run(1), run(2));
}

/// Two micro-batches of 4 accumulate the gradient of the batch of 8 (no dropout, no clipping, so
/// only rounding differs); a batch of 4 differs by far more.
#[test]
fn two_micro_batches_match_one_batch_of_twice_the_size() {
    let values = |micro_batches: usize, batch_size: usize| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = TrainConfig { micro_batches, batch_size, clip_grad_norm: None, ..config(3) };
        let task = Regression::new(3, 0.0);
        let mut t = trainer(&task, cfg, dir.path()).unwrap();
        t.fit(&task, &dataset(40, 1)[..], None).unwrap();
        let losses: Vec<f64> =
            log_without_timing(dir.path()).iter().map(|l| l["loss"].as_f64().unwrap()).collect();
        let w: Vec<f32> = task.model.named_params().iter().flat_map(|(_, p)| p.get().to_vec()).collect();
        (w, losses)
    };
    let (whole, whole_losses) = values(1, 8);
    let (accumulated, accumulated_losses) = values(2, 8);
    let (half, _) = values(1, 4);
    let max_diff = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    assert!(max_diff(&whole, &accumulated) < 1e-5, "{}", max_diff(&whole, &accumulated));
    assert!(max_diff(&whole, &half) > 1e-3, "{}", max_diff(&whole, &half));
    for (a, b) in whole_losses.iter().zip(&accumulated_losses) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}

/// A frozen group keeps its bits, the others train; each epoch hands out every example once, in a
/// new order; the log has a train line per `log_every` steps and the last, a val line per
/// validation, with the documented keys.
#[test]
fn groups_data_order_and_the_metrics_log() {
    let dir = tempfile::tempdir().unwrap();
    let (train, val) = (dataset(40, 1), dataset(12, 2));
    let task = Regression::new(3, 0.1);
    let before = weights(&task.model);
    let rules = [
        GroupRule::glob("frozen", "proj.*").frozen(),
        GroupRule::no_decay(),
        GroupRule::glob("head", "head.*").lr_scale(2.0),
    ];
    let groups = ParamGroups::new(task.model.named_params(), &rules).unwrap();
    let cfg = TrainConfig { log_every: 3, micro_batches: 1, ..config(13) };
    let mut t = Trainer::start(cfg, dir.path(), groups, adamw()).unwrap();
    t.fit(&task, &train[..], Some(&val[..])).unwrap();

    for ((name, old), (_, new)) in before.iter().zip(weights(&task.model)) {
        assert_eq!(name.starts_with("proj."), *old == new, "{name}");
    }
    assert!(t.optimizer().state.keys().all(|n| !n.starts_with("proj.")));

    let seen = task.seen.lock().unwrap().clone();
    assert_eq!(seen.len(), 13 * 8);
    let epochs: Vec<Vec<usize>> = seen.chunks(40).map(<[usize]>::to_vec).collect();
    for epoch in &epochs[..2] {
        let mut sorted = epoch.clone();
        sorted.sort();
        assert_eq!(sorted, (0..40).collect::<Vec<_>>());
    }
    assert_ne!(epochs[0], epochs[1]);

    let lines = read_log(&dir.path().join(METRICS_FILE)).unwrap();
    let steps = |kind: &str| -> Vec<u64> {
        lines.iter().filter(|l| l["kind"] == kind).map(|l| l["step"].as_u64().unwrap()).collect()
    };
    assert_eq!(steps("train"), [3, 6, 9, 12, 13]);
    assert_eq!(steps("val"), [4, 8, 12, 13]);
    let keys = |v: &Value| -> Vec<String> {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    };
    let train_line = lines.iter().find(|l| l["kind"] == "train").unwrap();
    assert_eq!(
        keys(train_line),
        ["epoch", "grad_norm", "kind", "loss", "lr", "step", "steps_per_s", "terms"]
    );
    assert_eq!(keys(&train_line["terms"]), ["l2", "mse"]);
    let loss = train_line["loss"].as_f64().unwrap();
    let terms = train_line["terms"]["l2"].as_f64().unwrap() + train_line["terms"]["mse"].as_f64().unwrap();
    assert!((loss - terms).abs() < 1e-12);
    assert_eq!(train_line["epoch"].as_f64().unwrap(), 24.0 / 40.0);
    let val_line = lines.iter().find(|l| l["kind"] == "val").unwrap();
    assert_eq!(keys(val_line), ["ema_metrics", "kind", "metrics", "step"]);
    assert_eq!(keys(&val_line["metrics"]), ["l2", "loss", "mse"]);
    assert_ne!(val_line["metrics"], val_line["ema_metrics"], "EMA weights validate separately");
}

#[test]
fn a_non_finite_loss_or_a_foreign_checkpoint_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut task = Regression::new(3, 0.0);
    task.nan_at = Some(5); // the first micro-batch of step 3
    let mut t = trainer(&task, config(6), dir.path()).unwrap();
    let err = t.fit(&task, &dataset(40, 1)[..], None).unwrap_err();
    assert!(matches!(err, TrainError::NonFinite { step: 3, .. }), "{err}");
    assert_eq!(t.step(), 2);

    let (_, _) = full_run(config(2), dir.path(), 0.0);
    let other_seed = TrainConfig { seed: 12, ..config(2) };
    let err = trainer(&Regression::new(3, 0.0), other_seed, dir.path()).err().unwrap().to_string();
    assert!(err.contains(CHECKPOINT_FILE) && err.contains("seed 11"), "{err}");
    let bad = TrainConfig { micro_batches: 9, ..config(2) };
    assert!(matches!(trainer(&Regression::new(3, 0.0), bad, dir.path()), Err(TrainError::Config(_))));
}

const CHILD_DIR: &str = "RIGEL_TRAIN_CHILD_DIR";
const CHILD_STEPS: u64 = 400;

/// SIGTERM to a process in the middle of training: it finishes the step, writes a checkpoint and
/// exits 0; resuming from that checkpoint ends with the bits of an uninterrupted run.
#[cfg(unix)]
#[test]
fn sigterm_finishes_the_step_checkpoints_and_exits_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["train::sigterm_child", "--exact", "--ignored", "--test-threads=1"])
        .env(CHILD_DIR, dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let log = dir.path().join(METRICS_FILE);
    let started = std::time::Instant::now();
    while read_log(&log).map_or(0, |l| l.len()) < 3 {
        assert!(started.elapsed().as_secs() < 120, "the child logged nothing");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let kill = std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    assert!(status.success(), "child: {status}");

    let lines = read_log(&log).unwrap();
    let last = lines.last().unwrap()["step"].as_u64().unwrap();
    assert!((3..CHILD_STEPS).contains(&last), "stopped at step {last}");
    let task = Regression::new(50, 0.1);
    let mut t = trainer(&task, child_config(), dir.path()).unwrap();
    assert_eq!(t.step(), last, "the checkpoint is of the last finished step");
    t.fit(&task, &dataset(40, 1)[..], None).unwrap();
    let reference = tempfile::tempdir().unwrap();
    let task_ref = Regression::new(3, 0.1);
    trainer(&task_ref, child_config(), reference.path())
        .unwrap()
        .fit(&task_ref, &dataset(40, 1)[..], None)
        .unwrap();
    assert_eq!(weights(&task.model), weights(&task_ref.model));
}

fn child_config() -> TrainConfig {
    TrainConfig { validate_every: None, checkpoint_every: None, ..config(CHILD_STEPS) }
}

/// The child process of the SIGTERM test (does nothing unless that test starts it).
#[test]
#[ignore = "started by sigterm_finishes_the_step_checkpoints_and_exits_cleanly"]
fn sigterm_child() {
    let Some(dir) = std::env::var_os(CHILD_DIR) else { return };
    let mut task = Regression::new(3, 0.1);
    task.delay = std::time::Duration::from_millis(5);
    let outcome =
        trainer(&task, child_config(), Path::new(&dir)).unwrap().fit(&task, &dataset(40, 1)[..], None);
    assert!(matches!(outcome, Ok(Outcome::Interrupted { signal: StopSignal::Terminate, .. })));
}
