//! Engine core end to end: a small causal transformer learns to reverse token sequences, its KV-cache
//! decoder reproduces full recomputation, training is bit-identical across runs, thread counts and a
//! checkpoint resume, and model files round-trip and reject wrong shapes precisely.

use rigel::models::trellis::TransformerBlock;
use rigel::nn::io::{load_model, save_model, IoError};
use rigel::nn::{
    Embedding, Forward, Init, KvCache, LayerNorm, LayerNormConfig, Linear, Module, Param, ParamStore,
    VarBuilder,
};
use rigel::optim::checkpoint::{load_checkpoint, save_checkpoint, Progress};
use rigel::optim::{clip_grad_norm, AdamW, AdamWConfig, CosineSchedule, Ema};
use rigel::rng::Rng;
use rigel::tensor::{no_grad, AttentionSpec, IndexTensor, Tensor};

/// Digits `0..DIGITS`, then a separator; a sample is `a_1 .. a_n SEP a_n .. a_1`.
const DIGITS: usize = 8;
const SEP: usize = DIGITS;
const N: usize = 5;
const LEN: usize = 2 * N + 1;

struct Reverser {
    tokens: Embedding,
    positions: Embedding,
    blocks: Vec<TransformerBlock>,
    norm: LayerNorm,
    head: Linear,
    params: ParamStore,
}

impl Module for Reverser {
    fn named_params(&self) -> Vec<(String, Param)> {
        self.params.named_params()
    }
}

impl Reverser {
    fn new(channels: usize, seed: u64) -> Reverser {
        Reverser::build(&VarBuilder::seeded(seed), channels).unwrap()
    }

    fn build(vb: &VarBuilder, channels: usize) -> Result<Reverser, rigel::nn::BuildError> {
        let small = Init::Normal { std: 0.1 };
        Ok(Reverser {
            tokens: Embedding::with_init(&vb.pp("tokens"), DIGITS + 1, channels, small)?,
            positions: Embedding::with_init(&vb.pp("positions"), LEN, channels, small)?,
            blocks: (0..2)
                .map(|i| TransformerBlock::new(&vb.pp("blocks").pp(i), channels, 4, true))
                .collect::<Result<_, _>>()?,
            norm: LayerNorm::new(&vb.pp("norm"), channels, LayerNormConfig::affine(1e-5))?,
            head: Linear::new(&vb.pp("head"), channels, DIGITS + 1)?,
            params: vb.params(),
        })
    }

    fn embed(&self, tokens: &[usize], first_position: usize) -> Tensor {
        let positions: Vec<usize> = (first_position..first_position + tokens.len()).collect();
        let t = self.tokens.forward(&IndexTensor::from_slice(tokens)).unwrap();
        t.add(&self.positions.forward(&IndexTensor::from_slice(&positions)).unwrap()).unwrap()
    }

    /// Logits `[B*L, V]` of `batch` sequences of equal length laid end to end in `tokens`.
    fn forward(&self, tokens: &[usize], batch: usize) -> Tensor {
        let len = tokens.len() / batch;
        let mut x =
            Tensor::concat(&tokens.chunks(len).map(|s| self.embed(s, 0)).collect::<Vec<_>>(), 0).unwrap();
        let spec = AttentionSpec::batched(batch, len, len, true);
        for block in &self.blocks {
            x = block.forward(&x, &spec).unwrap();
        }
        self.head.forward(&self.norm.forward(&x).unwrap()).unwrap()
    }

    /// Logits of new tokens of one sequence, continuing from `caches`.
    fn forward_step(&self, tokens: &[usize], caches: &mut [KvCache]) -> Tensor {
        let mut x = self.embed(tokens, caches[0].len());
        for (block, cache) in self.blocks.iter().zip(caches.iter_mut()) {
            x = block.forward_step(&x, cache).unwrap();
        }
        self.head.forward(&self.norm.forward(&x).unwrap()).unwrap()
    }

    fn last_argmax(logits: &Tensor) -> usize {
        let rows = logits.shape()[0];
        *logits.narrow(0, rows - 1, 1).unwrap().argmax(1).unwrap().data.first().unwrap()
    }

    /// Greedy answer to `prompt` (digits + SEP) by recomputing the whole prefix each token.
    fn decode_full(&self, prompt: &[usize]) -> Vec<usize> {
        let mut seq = prompt.to_vec();
        while seq.len() < LEN {
            let next = Reverser::last_argmax(&self.forward(&seq, 1));
            seq.push(next);
        }
        seq[prompt.len()..].to_vec()
    }

    /// Greedy answer with the KV cache: the prompt in one step, then one token per step.
    fn decode_cached(&self, prompt: &[usize]) -> Vec<usize> {
        let mut caches: Vec<KvCache> = self.blocks.iter().map(|_| KvCache::new()).collect();
        let mut next = Reverser::last_argmax(&self.forward_step(prompt, &mut caches));
        let mut answer = vec![next];
        while prompt.len() + answer.len() < LEN {
            next = Reverser::last_argmax(&self.forward_step(&[next], &mut caches));
            answer.push(next);
        }
        answer
    }
}

fn sample(rng: &mut Rng) -> Vec<usize> {
    let digits: Vec<usize> = (0..N).map(|_| rng.below(DIGITS as u64) as usize).collect();
    let mut seq = digits.clone();
    seq.push(SEP);
    seq.extend(digits.iter().rev());
    seq
}

/// One training step on a fresh batch: next-token cross-entropy on the answer half.
fn train_step(
    model: &Reverser,
    opt: &mut AdamW,
    schedule: &CosineSchedule,
    step: u64,
    rng: &mut Rng,
    batch: usize,
) -> f32 {
    let seqs: Vec<Vec<usize>> = (0..batch).map(|_| sample(rng)).collect();
    let inputs: Vec<usize> = seqs.iter().flat_map(|s| s[..LEN - 1].iter().copied()).collect();
    let logits = model.forward(&inputs, batch);
    // Rows predicting answer tokens: positions N..LEN-1 of each input predict tokens N+1..LEN.
    let rows: Vec<usize> = (0..batch).flat_map(|b| (N..LEN - 1).map(move |p| b * (LEN - 1) + p)).collect();
    let targets: Vec<usize> = seqs.iter().flat_map(|s| s[N + 1..].iter().copied()).collect();
    let picked = logits.index_select(0, &IndexTensor::from_slice(&rows)).unwrap();
    let loss = picked.cross_entropy(&IndexTensor::from_slice(&targets)).unwrap();
    model.zero_grad();
    loss.backward().unwrap();
    clip_grad_norm(model, 1.0);
    opt.step(model, schedule.lr(step));
    loss.item().unwrap()
}

fn optimiser() -> AdamW {
    AdamW::new(AdamWConfig { weight_decay: 0.01, ..Default::default() })
}

fn weights(model: &dyn Module) -> Vec<(String, Tensor)> {
    model.named_params().into_iter().map(|(n, p)| (n, p.get())).collect()
}

fn bit_identical(a: &[(String, Tensor)], b: &[(String, Tensor)]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|((na, ta), (nb, tb))| na == nb && ta.bit_eq(tb))
}

/// A short run used by the determinism tests.
fn short_run(steps: u64) -> Vec<(String, Tensor)> {
    let model = Reverser::new(16, 1);
    let mut opt = optimiser();
    let schedule = CosineSchedule { base_lr: 3e-3, min_lr: 3e-4, warmup: 3, total: steps };
    let mut rng = Rng::new(2);
    for step in 0..steps {
        train_step(&model, &mut opt, &schedule, step, &mut rng, 8);
    }
    weights(&model)
}

/// 2 blocks, C = 32, 4 heads, 150 AdamW steps of 16 sequences: greedy decoding of 100 unseen
/// sequences must reach >= 95% token accuracy (measured: 100%, 100/100 sequences), and the KV-cache
/// decoder must emit exactly the tokens of full recomputation.
#[test]
fn transformer_learns_to_reverse_and_kv_cache_decodes_identically() {
    let model = Reverser::new(32, 7);
    let mut opt = optimiser();
    let steps = 150;
    let started = std::time::Instant::now();
    let schedule = CosineSchedule { base_lr: 3e-3, min_lr: 1e-4, warmup: 20, total: steps };
    let mut rng = Rng::new(3);
    let mut ema = Ema::new(&model, 0.9);
    let mut last = f32::NAN;
    for step in 0..steps {
        last = train_step(&model, &mut opt, &schedule, step, &mut rng, 16);
        ema.update(&model);
    }
    let trained = started.elapsed();
    let mut test_rng = Rng::new(99);
    let (mut correct_tokens, mut correct_sequences, trials) = (0, 0, 100);
    no_grad(|| {
        for _ in 0..trials {
            let seq = sample(&mut test_rng);
            let prompt = &seq[..=N];
            let full = model.decode_full(prompt);
            let cached = model.decode_cached(prompt);
            assert_eq!(full, cached, "KV-cache decode differs from recomputation for {prompt:?}");
            let hits = full.iter().zip(&seq[N + 1..]).filter(|(a, b)| a == b).count();
            correct_tokens += hits;
            correct_sequences += (hits == N) as usize;
        }
    });
    let token_accuracy = correct_tokens as f32 / (trials * N) as f32;
    eprintln!(
        "reverse: {steps} steps in {trained:.1?}, final loss {last:.4}, token accuracy {token_accuracy:.3}, \
         sequences {correct_sequences}/{trials}"
    );
    assert!(token_accuracy >= 0.95, "token accuracy {token_accuracy} (loss {last})");
}

#[test]
fn training_is_bit_identical_across_runs_and_thread_counts() {
    let reference = short_run(6);
    assert!(bit_identical(&reference, &short_run(6)));
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        assert!(bit_identical(&reference, &pool.install(|| short_run(6))), "{threads} threads");
    }
}

#[test]
fn checkpoint_resume_continues_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.safetensors");
    let schedule = CosineSchedule { base_lr: 3e-3, min_lr: 3e-4, warmup: 2, total: 8 };

    let straight = Reverser::new(16, 1);
    let (mut opt, mut rng) = (optimiser(), Rng::new(2));
    let mut ema = Ema::new(&straight, 0.8);
    for step in 0..8 {
        train_step(&straight, &mut opt, &schedule, step, &mut rng, 4);
        ema.update(&straight);
        if step == 3 {
            let progress = Progress { step: step + 1, rng: rng.clone(), extra: serde_json::Value::Null };
            save_checkpoint(&path, &straight, &opt, Some(&ema), &progress).unwrap();
        }
    }

    // The training checkpoint's weights (under `model.`) also build the model directly.
    let source = VarBuilder::from_safetensors(&path).unwrap().pp("model");
    let built = Reverser::build(&source, 16).unwrap();
    source.finish().unwrap();
    let resumed = Reverser::new(16, 42);
    let mut opt2 = optimiser();
    let state = load_checkpoint(&path, &resumed, &mut opt2).unwrap();
    // Names under the builder carry its prefix: `model.tokens.weight`.
    let (built, loaded) = (weights(&built), weights(&resumed));
    assert_eq!(built[0].0, format!("model.{}", loaded[0].0));
    assert!(built.iter().zip(&loaded).all(|((_, a), (_, b))| a.bit_eq(b)));
    assert_eq!(state.progress.step, 4);
    let (mut rng2, mut ema2) = (state.progress.rng, state.ema.unwrap());
    for step in 4..8 {
        train_step(&resumed, &mut opt2, &schedule, step, &mut rng2, 4);
        ema2.update(&resumed);
    }
    assert!(bit_identical(&weights(&straight), &weights(&resumed)));
    assert_eq!(opt, opt2);
    assert_eq!(ema, ema2);
    assert_eq!(rng, rng2);
    let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(leftovers, vec![std::ffi::OsString::from("run.safetensors")], "temp files left behind");
    assert!(load_checkpoint(&path, &Reverser::new(8, 0), &mut optimiser()).is_err());
}

/// Model and checkpoint files are committed by `rigel::fs` (the one `write_atomic`): a temporary left by a
/// killed writer of the same file is cleared.
#[test]
fn model_and_checkpoint_saves_clear_temporaries_of_killed_writers() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let model = Reverser::new(16, 5);
    for name in ["model.safetensors", "run.safetensors"] {
        std::fs::write(dir.path().join(format!(".{name}.{dead}.0.tmp")), b"partial").unwrap();
    }
    save_model(&model, &dir.path().join("model.safetensors")).unwrap();
    let progress = Progress { step: 0, rng: Rng::new(0), extra: serde_json::Value::Null };
    save_checkpoint(&dir.path().join("run.safetensors"), &model, &optimiser(), None, &progress).unwrap();
    let mut left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    left.sort();
    assert_eq!(left, ["model.safetensors", "run.safetensors"]);
}

#[test]
fn safetensors_round_trip_and_precise_shape_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    let model = Reverser::new(16, 5);
    save_model(&model, &path).unwrap();
    let copy = Reverser::new(16, 6);
    assert!(!bit_identical(&weights(&model), &weights(&copy)));
    load_model(&copy, &path).unwrap();
    assert!(bit_identical(&weights(&model), &weights(&copy)));
    // The same file builds the model directly, every tensor claimed.
    let source = VarBuilder::from_safetensors(&path).unwrap();
    let built = Reverser::build(&source, 16).unwrap();
    source.finish().unwrap();
    assert!(bit_identical(&weights(&model), &weights(&built)));
    let err = Reverser::build(&VarBuilder::from_safetensors(&path).unwrap(), 32).err().unwrap().to_string();
    assert!(err.contains("model.safetensors") && err.contains("model expects [9, 32]"), "{err}");

    let wider = Reverser::new(32, 6);
    let before = weights(&wider);
    let err = load_model(&wider, &path).unwrap_err();
    let message = err.to_string();
    assert!(matches!(err, IoError::Mismatch { .. }));
    assert!(
        message.contains("`blocks.0.attn.to_qkv.weight`: shape [48, 16] in file, model expects [96, 32]"),
        "{message}"
    );
    assert!(message.contains("`head.weight`: shape [9, 16] in file, model expects [9, 32]"), "{message}");
    assert!(bit_identical(&before, &weights(&wider)), "a failed load must not change the model");

    let missing = load_model(&copy, &dir.path().join("absent.safetensors")).unwrap_err();
    assert!(missing.to_string().contains("absent.safetensors"));
    std::fs::write(dir.path().join("junk.safetensors"), b"not a safetensors file").unwrap();
    assert!(matches!(load_model(&copy, &dir.path().join("junk.safetensors")), Err(IoError::Format { .. })));
}

/// Replays the `safetensors_load` fuzz corpus (`fuzz/corpus/safetensors_load/`): each input must parse
/// or fail with an error, and a parse must load or fail with an error, without panicking.
#[test]
fn safetensors_fuzz_corpus_replays_without_panics() {
    let corpus = concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus/safetensors_load");
    let mut entries: Vec<_> = std::fs::read_dir(corpus).unwrap().map(|e| e.unwrap().path()).collect();
    entries.sort();
    assert!(entries.len() >= 4, "corpus missing");
    let mut loaded = 0;
    for path in entries {
        let bytes = std::fs::read(&path).unwrap();
        if let Ok((stored, _)) = rigel::nn::io::parse_tensors(&bytes, &path) {
            let vb = VarBuilder::seeded(0);
            Linear::new(&vb, 2, 3).unwrap();
            loaded += rigel::nn::io::assign_checked(&vb.params(), &stored, "", true, &path).is_ok() as usize;
        }
    }
    assert_eq!(loaded, 1, "exactly the seed file of the right shapes loads");
}

/// Writes the seed files of the fuzz corpus (run with `--ignored` after changing the format).
#[test]
#[ignore]
fn write_safetensors_fuzz_seeds() {
    let corpus = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus/safetensors_load"));
    std::fs::create_dir_all(corpus).unwrap();
    let linear = |input| {
        let vb = VarBuilder::seeded(0);
        Linear::new(&vb, input, 3).unwrap();
        vb.params()
    };
    save_model(&linear(2), &corpus.join("linear_2x3")).unwrap();
    save_model(&linear(3), &corpus.join("linear_wrong_shape")).unwrap();
    let good = std::fs::read(corpus.join("linear_2x3")).unwrap();
    std::fs::write(corpus.join("truncated"), &good[..good.len() / 2]).unwrap();
    let mut bad_header = good.clone();
    bad_header[0] = 0xff;
    std::fs::write(corpus.join("bad_header_length"), bad_header).unwrap();
    std::fs::write(corpus.join("empty"), b"").unwrap();
    let f16 = br#"{"weight":{"dtype":"F16","shape":[3,2],"data_offsets":[0,12]}}"#;
    let mut file = (f16.len() as u64).to_le_bytes().to_vec();
    file.extend_from_slice(f16);
    file.extend_from_slice(&[0; 12]);
    std::fs::write(corpus.join("f16_dtype"), file).unwrap();
}

/// Forward and backward of a wide Linear and a long attention (sizes where parallel kernels split
/// work) give bit-identical outputs and gradients on 1 and 2 threads.
#[test]
fn large_kernels_are_bit_identical_on_one_and_two_threads() {
    let run = || {
        let mut rng = Rng::new(17);
        let lin = Linear::new(&VarBuilder::seeded(17), 192, 192).unwrap();
        let x = Tensor::randn(&[256, 192], 1.0, &mut rng).requires_grad();
        let qkv = lin.forward(&x).unwrap().reshape(&[256, 3, 64]).unwrap();
        let part = |i| qkv.narrow(1, i, 1).unwrap().reshape(&[256, 1, 64]).unwrap();
        let spec = AttentionSpec {
            q_offsets: vec![0, 100, 256],
            kv_offsets: vec![0, 100, 256],
            causal: true,
            scale: None,
        };
        let out = Tensor::attention(&part(0), &part(1), &part(2), &spec).unwrap();
        out.powf(2.0).mean_all().backward().unwrap();
        vec![
            ("out".to_string(), out.detach()),
            ("dx".to_string(), x.grad().unwrap()),
            ("dw".to_string(), lin.weight.grad().unwrap()),
        ]
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(run);
    let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap().install(run);
    assert!(bit_identical(&one, &two));
}
