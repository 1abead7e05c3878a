//! Layer tests: KV-cache decode equals the full causal forward, segments are block-diagonal, TRELLIS
//! embedding conventions, initialisers and parameter names.

use super::*;
use crate::tensor::{no_grad, AttentionSpec, Tensor};

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.shape(), b.shape());
    a.to_vec().iter().zip(b.to_vec()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn kv_cache_decode_equals_full_causal_forward() {
    let mut rng = Rng::new(11);
    let block = TransformerBlock::new(16, 4, true, &mut rng).unwrap();
    let x = Tensor::randn(&[7, 16], 1.0, &mut rng);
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
fn segments_are_block_diagonal_and_cross_attention_sees_its_context() {
    let mut rng = Rng::new(5);
    let attn = MultiHeadAttention::self_attention(8, 2, false, &mut rng).unwrap();
    let x = Tensor::randn(&[5, 8], 1.0, &mut rng);
    let spec =
        AttentionSpec { q_offsets: vec![0, 2, 5], kv_offsets: vec![0, 2, 5], causal: false, scale: None };
    let joint = attn.forward(&x, None, &spec).unwrap();
    let first = attn.forward(&x.narrow(0, 0, 2).unwrap(), None, &AttentionSpec::single(2, 2, false)).unwrap();
    let second =
        attn.forward(&x.narrow(0, 2, 3).unwrap(), None, &AttentionSpec::single(3, 3, false)).unwrap();
    assert!(max_abs_diff(&joint, &Tensor::concat(&[first, second], 0).unwrap()) < 1e-6);

    let cross = MultiHeadAttention::cross_attention(8, 6, 2, &mut rng).unwrap();
    let context = Tensor::randn(&[4, 6], 1.0, &mut rng);
    let out = cross.forward(&x, Some(&context), &AttentionSpec::single(5, 4, false)).unwrap();
    assert_eq!(out.shape(), &[5, 8]);
    assert!(cross.forward(&x, None, &AttentionSpec::single(5, 5, false)).is_err());
    let names: Vec<String> = cross.named_params().into_iter().map(|(n, _)| n).collect();
    assert_eq!(
        names,
        ["to_q.weight", "to_q.bias", "to_kv.weight", "to_kv.bias", "to_out.weight", "to_out.bias"]
    );
}

#[test]
fn qk_rms_norm_is_unit_direction_times_gamma_sqrt_d() {
    let norm = MultiHeadRmsNorm::new(2, 4);
    norm.gamma.set((1..=8).map(|v| v as f32).collect()).unwrap();
    let x = Tensor::from_vec((0..16).map(|v| v as f32 - 7.5).collect(), &[2, 2, 4]).unwrap();
    let y = norm.forward(&x).unwrap().to_vec();
    let xv = x.to_vec();
    for row in 0..4 {
        let r = &xv[row * 4..][..4];
        let len = r.iter().map(|v| v * v).sum::<f32>().sqrt();
        for c in 0..4 {
            let gamma = ((row % 2) * 4 + c + 1) as f32;
            let want = r[c] / len * gamma * 2.0;
            assert!((y[row * 4 + c] - want).abs() < 1e-5);
        }
    }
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
    let embedder = TimestepEmbedder::new(32, &mut Rng::new(2));
    assert_eq!(embedder.forward(&[0.0, 999.0]).unwrap().shape(), &[2, 32]);
    let std = {
        let w = embedder.fc1.weight.get().to_vec();
        (w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32).sqrt()
    };
    assert!((std - 0.02).abs() < 0.002, "{std}");
}

#[test]
fn initialisers_and_zero_adaln_give_identity_modulation() {
    let mut rng = Rng::new(4);
    let lin = Linear::new(30, 50, &mut rng);
    let bound = (6.0f32 / 80.0).sqrt();
    let w = lin.weight.get().to_vec();
    assert!(w.iter().all(|v| v.abs() <= bound) && w.iter().any(|v| v.abs() > 0.9 * bound));
    assert!(lin.bias.as_ref().unwrap().get().to_vec().iter().all(|&b| b == 0.0));
    let ada = AdaLnModulation::new(8, 6, &mut rng);
    let mods = ada.forward(&Tensor::randn(&[2, 8], 1.0, &mut rng)).unwrap();
    assert_eq!(mods.len(), 6);
    let x = Tensor::randn(&[2, 3, 8], 1.0, &mut rng);
    let (shift, scale) = (mods[0].unsqueeze(1).unwrap(), mods[1].unsqueeze(1).unwrap());
    assert!(modulate(&x, &shift, &scale).unwrap().bit_eq(&x));
    assert_eq!(ada.named_params()[0].0, "adaLN_modulation.1.weight");
}

#[test]
fn block_parameters_have_hierarchical_trellis_names() {
    let blocks: Vec<TransformerBlock> =
        (0..2).map(|i| TransformerBlock::new(8, 2, true, &mut Rng::new(i)).unwrap()).collect();
    let names: Vec<String> = blocks.named_params().into_iter().map(|(n, _)| n).collect();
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
    let gn = GroupNorm::new(2, 4, 1e-5);
    assert_eq!(gn.forward(&Tensor::randn(&[1, 4, 3], 1.0, &mut Rng::new(0))).unwrap().shape(), &[1, 4, 3]);
}

#[test]
fn linear_gradients_flow_to_weight_bias_and_input() {
    let mut rng = Rng::new(8);
    let lin = Linear::new(3, 2, &mut rng);
    let x = Tensor::randn(&[2, 4, 3], 1.0, &mut rng).requires_grad();
    lin.forward(&x).unwrap().sum_all().backward().unwrap();
    // d/dW of sum(x W^T + b) is the column sum of x per output row; d/db is the row count.
    let xs = x.to_vec();
    let col_sum: Vec<f32> = (0..3).map(|c| (0..8).map(|r| xs[r * 3 + c]).sum()).collect();
    let gw = lin.weight.grad().unwrap().to_vec();
    for o in 0..2 {
        for c in 0..3 {
            assert!((gw[o * 3 + c] - col_sum[c]).abs() < 1e-5);
        }
    }
    assert_eq!(lin.bias.as_ref().unwrap().grad().unwrap().to_vec(), vec![8.0, 8.0]);
    assert_eq!(x.grad().unwrap().shape(), &[2, 4, 3]);
    lin.zero_grad();
    assert!(lin.weight.grad().is_none());
}

#[test]
fn modulated_cross_block_starts_as_cross_attention_only_and_names_match_trellis() {
    let mut rng = Rng::new(21);
    let block = TransformerCrossBlock::new(8, 6, 2, true, true, &mut rng).unwrap();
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
    let names: Vec<String> = block.named_params().into_iter().map(|(n, _)| n).collect();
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

#[test]
fn safetensors_files_are_the_same_bytes_whatever_the_metadata_map_order() {
    use std::collections::HashMap;
    // Each HashMap has its own random iteration order; the file must not inherit it.
    let metadata = || (0..16).map(|i| (format!("key{i}"), format!("value {i}"))).collect::<HashMap<_, _>>();
    let tensors = vec![("w".to_string(), Tensor::from_vec(vec![1.0, 2.0, 3.0], &[3]).unwrap())];
    let dir = tempfile::tempdir().unwrap();
    let files: Vec<Vec<u8>> = (0..4)
        .map(|k| {
            let path = dir.path().join(format!("{k}.safetensors"));
            io::save_tensors(&path, &tensors, metadata()).unwrap();
            std::fs::read(&path).unwrap()
        })
        .collect();
    assert!(files.windows(2).all(|w| w[0] == w[1]));
    let (loaded, meta) = io::parse_tensors(&files[0], std::path::Path::new("0.safetensors")).unwrap();
    assert_eq!(meta, metadata());
    assert_eq!(loaded["w"].data, [1.0, 2.0, 3.0]);
    let header_len = u64::from_le_bytes(files[0][..8].try_into().unwrap());
    assert_eq!(header_len % 8, 0, "header padded to 8 bytes");
}
