//! TRELLIS block tests: KV-cache decode equals the full causal forward, embedding conventions, the
//! zero adaLN identity, and the checkpoint names of the blocks.

use super::*;
use crate::nn::Module;
use crate::rng::Rng;
use crate::tensor::no_grad;

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.shape(), b.shape());
    a.to_vec().iter().zip(b.to_vec()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn kv_cache_decode_equals_full_causal_forward() {
    let block = TransformerBlock::new(&VarBuilder::seeded(11), 16, 4, true).unwrap();
    let x = Tensor::randn(&[7, 16], 1.0, &mut Rng::new(12));
    no_grad(|| {
        let full = block.forward(&x, &AttentionSpec::single(7, 7, true)).unwrap();
        for chunk in [1, 2, 3] {
            let mut cache = KvCache::new();
            let mut rows = Vec::new();
            let mut start = 0;
            while start < 7 {
                let len = chunk.min(7 - start);
                rows.push(block.forward_step(&x.narrow(0, start, len).unwrap(), &mut cache).unwrap());
                start += len;
            }
            assert_eq!(cache.len(), 7);
            let stepped = Tensor::concat(&rows, 0).unwrap();
            assert!(max_abs_diff(&full, &stepped) < 1e-5, "chunk {chunk}");
        }
    });
}

#[test]
fn ape_follows_trellis_layout() {
    // C = 128: freq_dim 21, x/y/z blocks of [sin(21), cos(21)], then 2 zero channels.
    let ape = AbsolutePositionEmbedder::new(128);
    let e = ape.forward(&[[3, 0, 63]]).to_vec();
    assert_eq!(e.len(), 128);
    let f = |j: usize| 1.0 / 10000f32.powf(j as f32 / 21.0);
    for j in 0..21 {
        assert!((e[j] - (3.0 * f(j)).sin()).abs() < 1e-6);
        assert!((e[21 + j] - (3.0 * f(j)).cos()).abs() < 1e-6);
        assert_eq!((e[42 + j], e[63 + j]), (0.0, 1.0));
        assert!((e[84 + j] - (63.0 * f(j)).sin()).abs() < 1e-6);
    }
    assert_eq!(&e[126..], &[0.0, 0.0]);
    let wide = AbsolutePositionEmbedder::new(1024).forward(&[[1, 2, 3]]).to_vec();
    assert_eq!(&wide[1020..], &[0.0; 4]);
    assert!((wide[0] - 1f32.sin()).abs() < 1e-6 && (wide[340] - 2f32.sin()).abs() < 1e-6);
}

#[test]
fn timestep_embedding_puts_cosine_first() {
    let e = timestep_sinusoid(&[0.0, 500.0], 256).to_vec();
    assert!(e[..128].iter().all(|&v| v == 1.0) && e[128..256].iter().all(|&v| v == 0.0));
    let freq = (-(10000f32.ln()) * 5.0 / 128.0).exp();
    assert!((e[256 + 5] - (500.0 * freq).cos()).abs() < 1e-5);
    assert!((e[256 + 128 + 5] - (500.0 * freq).sin()).abs() < 1e-5);
    let vb = VarBuilder::seeded(2);
    let embedder = TimestepEmbedder::new(&vb, 32).unwrap();
    assert_eq!(embedder.forward(&[0.0, 999.0]).unwrap().shape(), &[2, 32]);
    let std = {
        let w = embedder.mlp.layers[0].weight.get().to_vec();
        (w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32).sqrt()
    };
    assert!((std - 0.02).abs() < 0.002, "{std}");
    let names: Vec<String> = vb.params().named_params().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ["mlp.0.weight", "mlp.0.bias", "mlp.2.weight", "mlp.2.bias"]);
}

#[test]
fn zero_adaln_gives_identity_modulation() {
    let mut rng = Rng::new(4);
    let vb = VarBuilder::seeded(4);
    let ada = AdaLnModulation::new(&vb, 8, 6).unwrap();
    let mods = ada.forward(&Tensor::randn(&[2, 8], 1.0, &mut rng)).unwrap();
    assert_eq!(mods.len(), 6);
    let x = Tensor::randn(&[2, 3, 8], 1.0, &mut rng);
    let (shift, scale) = (mods[0].unsqueeze(1).unwrap(), mods[1].unsqueeze(1).unwrap());
    assert!(modulate(&x, &shift, &scale).unwrap().bit_eq(&x));
    assert_eq!(vb.params().named_params()[0].0, "adaLN_modulation.1.weight");
}

#[test]
fn block_parameters_have_hierarchical_trellis_names() {
    let vb = VarBuilder::seeded(0);
    for i in 0..2 {
        TransformerBlock::new(&vb.pp(i), 8, 2, true).unwrap();
    }
    let names: Vec<String> = vb.params().named_params().into_iter().map(|(n, _)| n).collect();
    assert_eq!(
        &names[..8],
        [
            "0.attn.to_qkv.weight",
            "0.attn.to_qkv.bias",
            "0.attn.q_rms_norm.gamma",
            "0.attn.k_rms_norm.gamma",
            "0.attn.to_out.weight",
            "0.attn.to_out.bias",
            "0.mlp.mlp.0.weight",
            "0.mlp.mlp.0.bias",
        ]
    );
    assert!(names.contains(&"1.mlp.mlp.2.bias".to_string()));
}

#[test]
fn modulated_cross_block_starts_as_cross_attention_only_and_names_match_trellis() {
    let mut rng = Rng::new(21);
    let vb = VarBuilder::seeded(21);
    let block = TransformerCrossBlock::new(&vb, 8, 6, 2, true, Modulation::AdaLn).unwrap();
    let x = Tensor::randn(&[5, 8], 1.0, &mut rng);
    let context = Tensor::randn(&[7, 6], 1.0, &mut rng);
    let cond = Tensor::randn(&[2, 8], 1.0, &mut rng);
    let (offsets, context_offsets) = ([0, 2, 5], [0, 3, 7]);
    let out = block.forward(&x, &offsets, &context, &context_offsets, Some(&cond)).unwrap();
    // Zero-initialised adaLN: every gate is 0, so only the cross-attention branch acts.
    let cross_spec = AttentionSpec {
        q_offsets: offsets.to_vec(),
        kv_offsets: context_offsets.to_vec(),
        causal: false,
        scale: None,
    };
    let h = block.norm2.forward(&x).unwrap();
    let want = x.add(&block.cross_attn.forward(&h, Some(&context), &cross_spec).unwrap()).unwrap();
    assert!(max_abs_diff(&out, &want) < 1e-6);
    assert!(block.forward(&x, &offsets, &context, &context_offsets, None).is_err());
    let names: Vec<String> = vb.params().named_params().into_iter().map(|(n, _)| n).collect();
    for name in
        ["norm2.weight", "self_attn.q_rms_norm.gamma", "cross_attn.to_kv.weight", "adaLN_modulation.1.bias"]
    {
        assert!(names.contains(&name.to_string()), "{name} missing from {names:?}");
    }
    assert!(!names.iter().any(|n| n.starts_with("norm1") || n.starts_with("norm3")));
    // Gradients reach the adaLN weights even though they start at zero.
    out.sum_all().backward().unwrap();
    assert!(block.modulation.as_ref().unwrap().linear.weight.grad().is_some());
}
