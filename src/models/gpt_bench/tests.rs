//! The benchmark GPT: weight names as documented, the same loss as its PyTorch twin before and after an
//! AdamW step on the twin's weights, a step that lowers the loss, and activation checkpointing that
//! keeps gradients bit-identical while the graph kept for the backward shrinks.

use super::*;
use crate::nn::Module;
use std::time::Instant;

/// The benchmark's architecture at test size.
fn small(cross: bool) -> GptConfig {
    GptConfig {
        vocab: 37,
        context: 12,
        layers: 3,
        width: 16,
        heads: 2,
        mlp_ratio: 4,
        condition_tokens: cross.then_some(9),
        batch: 2,
        ln_eps: 1e-5,
        checkpoint_blocks: false,
    }
}

#[test]
fn weight_names_follow_the_documented_layout() {
    let step = TrainStep::new(&small(true), 0).unwrap();
    let names: Vec<String> = step.params.named_params().into_iter().map(|(n, _)| n).collect();
    assert_eq!(&names[..4], ["wte.weight", "wpe.weight", "blocks.0.ln_1.weight", "blocks.0.ln_1.bias"]);
    for name in [
        "blocks.0.attn.to_qkv.weight",
        "blocks.1.ln_cross.bias",
        "blocks.2.cross_attn.to_kv.weight",
        "blocks.2.mlp.2.bias",
        "ln_f.weight",
        "head.bias",
    ] {
        assert!(names.contains(&name.to_string()), "{name} missing from {names:?}");
    }
    let plain = TrainStep::new(&small(false), 0).unwrap();
    assert!(plain.params.param_count() < step.params.param_count());
    assert!(GptConfig::gpt().forward_flops() * 2.0 < GptConfig::gpt_cross().forward_flops());
}

#[test]
fn train_steps_lower_the_loss_on_a_fixed_batch() {
    for cross in [false, true] {
        let mut step = TrainStep::new(&small(cross), 1).unwrap();
        let batch = Batch::synthetic(&step.model.config, 2);
        let (first, _) = step.run(&batch).unwrap();
        assert!((first - (37f32).ln()).abs() < 0.3, "initial loss {first} near ln(vocab)");
        let last = (0..20).map(|_| step.run(&batch).unwrap().0).last().unwrap();
        assert!(last < first - 0.5, "cross {cross}: {first} -> {last}");
    }
}

#[test]
fn checkpointed_blocks_give_identical_gradients_and_keep_less_for_the_backward() {
    for cross in [false, true] {
        let batch = Batch::synthetic(&small(cross), 3);
        let run = |checkpoint_blocks: bool| {
            let step = TrainStep::new(&GptConfig { checkpoint_blocks, ..small(cross) }, 4).unwrap();
            let loss = step.loss(&batch).unwrap();
            let retained = loss.retained_bytes();
            loss.backward().unwrap();
            let grads: Vec<(String, Tensor)> =
                step.params.named_params().into_iter().map(|(n, p)| (n, p.grad().unwrap())).collect();
            (loss.item().unwrap(), retained, grads)
        };
        let (loss, kept, grads) = run(false);
        let (loss_ckpt, kept_ckpt, grads_ckpt) = run(true);
        assert_eq!(loss.to_bits(), loss_ckpt.to_bits());
        for ((name, g), (_, g_ckpt)) in grads.iter().zip(&grads_ckpt) {
            assert!(g.bit_eq(g_ckpt), "cross {cross}: gradient of {name} differs");
        }
        assert!(
            kept_ckpt * 2 < kept,
            "cross {cross}: kept {kept_ckpt} bytes with checkpoints, {kept} without"
        );
    }
}

/// `benches/fixtures/gpt_twin_{plain,cross}.safetensors` (made by `benches/gpt_twin.py fixture`) hold
/// seeded torch weights under Rigel's names, a batch, and torch's loss before and after one AdamW step:
/// Rigel, built from the file, must agree within 1e-4 on both.
#[test]
fn twin_fixture_matches_pytorch() {
    for kind in ["plain", "cross"] {
        let path = std::path::PathBuf::from(format!(
            "{}/benches/fixtures/gpt_twin_{kind}.safetensors",
            env!("CARGO_MANIFEST_DIR")
        ));
        let (mut tensors, meta) = crate::nn::io::load_tensors(&path).unwrap();
        let config: GptConfig = serde_json::from_str(&meta["config"]).unwrap();
        let mut ids = |name: &str| {
            IndexTensor::from_slice(
                &tensors.remove(name).unwrap().data.iter().map(|&v| v as usize).collect::<Vec<_>>(),
            )
        };
        let (tokens, targets) = (ids("batch.tokens"), ids("batch.targets"));
        let condition =
            tensors.remove("batch.condition").map(|t| Tensor::from_vec(t.data, &t.shape).unwrap());
        let batch = Batch { tokens, targets, condition };
        let vb = VarBuilder::from_tensors(tensors, &path);
        let mut step = TrainStep::with_builder(&vb, &config).unwrap();
        vb.finish().unwrap();
        let (loss, _) = step.run(&batch).unwrap();
        let after = step.loss(&batch).unwrap().item().unwrap();
        let torch = |key: &str| meta[key].parse::<f32>().unwrap();
        assert!((loss - torch("loss")).abs() < 1e-4, "{kind}: {loss} vs torch {}", torch("loss"));
        assert!(
            (after - torch("loss_after_step")).abs() < 1e-4,
            "{kind}: after a step {after} vs torch {}",
            torch("loss_after_step")
        );
    }
}

/// Training steps of both variants, with and without checkpointed blocks, give bit-identical losses
/// and weights on 1 and 2 threads (the backward runs in `no_grad`'s pool of the same width).
#[test]
fn train_steps_are_bit_identical_on_one_and_two_threads() {
    let run = |checkpoint_blocks: bool, cross: bool| {
        let config = GptConfig { checkpoint_blocks, ..small(cross) };
        let mut step = TrainStep::new(&config, 7).unwrap();
        let batch = Batch::synthetic(&config, 8);
        let losses: Vec<u32> = (0..3).map(|_| step.run(&batch).unwrap().0.to_bits()).collect();
        let weights: Vec<Tensor> = step.params.named_params().into_iter().map(|(_, p)| p.get()).collect();
        (losses, weights)
    };
    for cross in [false, true] {
        let (losses, weights) = run(false, cross);
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            for checkpoint_blocks in [false, true] {
                let (l, w) = pool.install(|| run(checkpoint_blocks, cross));
                assert_eq!(l, losses, "{threads} threads, checkpoint {checkpoint_blocks}, cross {cross}");
                assert!(w.iter().zip(&weights).all(|(a, b)| a.bit_eq(b)));
            }
        }
    }
}

/// The benchmark sizes' graph memory with and without checkpointed blocks (run with `--ignored
/// --nocapture`; too slow for every test run).
#[test]
#[ignore]
fn report_benchmark_graph_bytes() {
    for config in [GptConfig::gpt(), GptConfig::gpt_cross()] {
        let batch = Batch::synthetic(&config, 1);
        for checkpoint_blocks in [false, true] {
            let config = GptConfig { checkpoint_blocks, ..config.clone() };
            let mut step = TrainStep::new(&config, 0).unwrap();
            let kept = step.loss(&batch).unwrap().retained_bytes();
            let start = Instant::now();
            step.run(&batch).unwrap();
            let cross = config.condition_tokens.is_some();
            eprintln!(
                "cross {cross} checkpoint {checkpoint_blocks}: {kept} bytes kept, step {:?}",
                start.elapsed()
            );
        }
    }
}
