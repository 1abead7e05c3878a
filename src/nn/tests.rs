//! Layer tests: segments are block-diagonal, initialisers, the generic MLP and LayerNorm options,
//! and the parameter source (names recorded where created, seeded streams, F16/BF16 checkpoints
//! read with shape checks).

use std::collections::HashMap;

use super::io::{save_model_as, save_tensors, IoError, StorageDtype};
use super::*;
use crate::tensor::{AttentionSpec, Tensor};

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.shape(), b.shape());
    a.to_vec().iter().zip(b.to_vec()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn names(store: &ParamStore) -> Vec<String> {
    store.named_params().into_iter().map(|(n, _)| n).collect()
}

#[test]
fn segments_are_block_diagonal_and_cross_attention_sees_its_context() {
    let mut rng = Rng::new(5);
    let attn = MultiHeadAttention::self_attention(&VarBuilder::seeded(5), 8, 2, false).unwrap();
    let x = Tensor::randn(&[5, 8], 1.0, &mut rng);
    let spec =
        AttentionSpec { q_offsets: vec![0, 2, 5], kv_offsets: vec![0, 2, 5], causal: false, scale: None };
    let joint = attn.forward(&x, None, &spec).unwrap();
    let first = attn.forward(&x.narrow(0, 0, 2).unwrap(), None, &AttentionSpec::single(2, 2, false)).unwrap();
    let second =
        attn.forward(&x.narrow(0, 2, 3).unwrap(), None, &AttentionSpec::single(3, 3, false)).unwrap();
    assert!(max_abs_diff(&joint, &Tensor::concat(&[first, second], 0).unwrap()) < 1e-6);

    let vb = VarBuilder::seeded(6);
    let cross = MultiHeadAttention::cross_attention(&vb, 8, 6, 2).unwrap();
    let context = Tensor::randn(&[4, 6], 1.0, &mut rng);
    let out = cross.forward(&x, Some(&context), &AttentionSpec::single(5, 4, false)).unwrap();
    assert_eq!(out.shape(), &[5, 8]);
    assert!(cross.forward(&x, None, &AttentionSpec::single(5, 5, false)).is_err());
    assert_eq!(
        names(&vb.params()),
        ["to_q.weight", "to_q.bias", "to_kv.weight", "to_kv.bias", "to_out.weight", "to_out.bias"]
    );
}

#[test]
fn qk_rms_norm_is_unit_direction_times_gamma_sqrt_d() {
    let norm = MultiHeadRmsNorm::new(&VarBuilder::seeded(0), 2, 4).unwrap();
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
fn xavier_weights_and_zero_biases() {
    let lin = Linear::new(&VarBuilder::seeded(4), 30, 50).unwrap();
    let bound = (6.0f32 / 80.0).sqrt();
    let w = lin.weight.get().to_vec();
    assert!(w.iter().all(|v| v.abs() <= bound) && w.iter().any(|v| v.abs() > 0.9 * bound));
    assert!(lin.bias.as_ref().unwrap().get().to_vec().iter().all(|&b| b == 0.0));
    let gn = GroupNorm::new(&VarBuilder::seeded(0), 2, 4, 1e-5).unwrap();
    assert_eq!(gn.forward(&Tensor::randn(&[1, 4, 3], 1.0, &mut Rng::new(0))).unwrap().shape(), &[1, 4, 3]);
}

#[test]
fn linear_gradients_flow_to_weight_bias_and_input() {
    let vb = VarBuilder::seeded(8);
    let lin = Linear::new(&vb, 3, 2).unwrap();
    let x = Tensor::randn(&[2, 4, 3], 1.0, &mut Rng::new(8)).requires_grad();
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
    vb.params().zero_grad();
    assert!(lin.weight.grad().is_none());
}

#[test]
fn mlp_composes_chosen_widths_and_activation_with_sequential_names() {
    let vb = VarBuilder::seeded(3);
    let mlp = Mlp::new(&vb.pp("head"), &[4, 6, 5, 2], Activation::Relu).unwrap();
    assert_eq!(
        names(&vb.params()),
        ["head.0.weight", "head.0.bias", "head.2.weight", "head.2.bias", "head.4.weight", "head.4.bias"]
    );
    let x = Tensor::randn(&[3, 4], 1.0, &mut Rng::new(1));
    let by_hand = mlp.layers[1].forward(&mlp.layers[0].forward(&x).unwrap().relu()).unwrap().relu();
    let by_hand = mlp.layers[2].forward(&by_hand).unwrap();
    assert!(mlp.forward(&x).unwrap().bit_eq(&by_hand));
    let silu = Mlp { layers: mlp.layers, activation: Activation::Silu };
    assert!(!silu.forward(&x).unwrap().bit_eq(&by_hand), "the activation is the one chosen");
    assert!(Mlp::new(&vb.pp("bad"), &[4], Activation::Gelu).is_err());
}

#[test]
fn layer_norm_options_decide_its_parameters() {
    let vb = VarBuilder::seeded(0);
    let plain = LayerNorm::new(&vb.pp("plain"), 4, LayerNormConfig::plain(1e-6)).unwrap();
    let affine = LayerNorm::new(&vb.pp("affine"), 4, LayerNormConfig::affine(1e-5)).unwrap();
    assert!(plain.weight.is_none() && plain.bias.is_none());
    assert_eq!(names(&vb.params()), ["affine.weight", "affine.bias"]);
    let x = Tensor::randn(&[2, 4], 1.0, &mut Rng::new(2));
    // Unit weight and zero bias: both normalise alike up to eps.
    assert!(max_abs_diff(&plain.forward(&x).unwrap(), &affine.forward(&x).unwrap()) < 1e-4);
}

#[test]
fn seeded_values_depend_on_name_not_build_order_and_names_are_unique() {
    let (a, b) = (VarBuilder::seeded(9), VarBuilder::seeded(9));
    let a1 = a.pp("x").get("w", &[3, 2], Init::XavierUniform).unwrap();
    let a2 = a.pp("y").get("w", &[3, 2], Init::XavierUniform).unwrap();
    let b2 = b.pp("y").get("w", &[3, 2], Init::XavierUniform).unwrap();
    let b1 = b.pp("x").get("w", &[3, 2], Init::XavierUniform).unwrap();
    assert!(a1.get().bit_eq(&b1.get()) && a2.get().bit_eq(&b2.get()));
    assert!(!a1.get().bit_eq(&a2.get()), "different names draw different values");
    let other_seed = VarBuilder::seeded(10).pp("x").get("w", &[3, 2], Init::XavierUniform).unwrap();
    assert!(!a1.get().bit_eq(&other_seed.get()));
    let again = a.pp("x").get("w", &[3, 2], Init::Zeros);
    assert!(matches!(again, Err(BuildError::Io(IoError::DuplicateName(n))) if n == "x.w"));
    assert_eq!(names(&a.params()), ["x.w", "y.w"]);
}

/// A model saved as F16 or BF16 and rebuilt from the file holds each value rounded to that format.
#[test]
fn checkpoints_in_f16_and_bf16_load_converted() {
    let dir = tempfile::tempdir().unwrap();
    let vb = VarBuilder::seeded(1);
    let mlp = Mlp::new(&vb.pp("mlp"), &[5, 7, 3], Activation::GeluTanh).unwrap();
    mlp.layers[0].bias.as_ref().unwrap().set((0..7).map(|i| 0.1 * i as f32 + 1e-3).collect()).unwrap();
    type Rounding = fn(f32) -> f32;
    let formats: [(StorageDtype, Rounding); 3] = [
        (StorageDtype::F32, |v| v),
        (StorageDtype::F16, |v| half::f16_to_f32(half::f32_to_f16(v))),
        (StorageDtype::Bf16, |v| half::bf16_to_f32(half::f32_to_bf16(v))),
    ];
    for (dtype, round) in formats {
        let path = dir.path().join(format!("{dtype:?}.safetensors"));
        save_model_as(&vb.params(), &path, dtype).unwrap();
        let bytes = std::fs::metadata(&path).unwrap().len();
        let loaded = VarBuilder::from_safetensors(&path).unwrap();
        let copy = Mlp::new(&loaded.pp("mlp"), &[5, 7, 3], Activation::GeluTanh).unwrap();
        loaded.finish().unwrap();
        for (original, read) in mlp.layers.iter().zip(&copy.layers) {
            let want: Vec<f32> = original.weight.get().to_vec().into_iter().map(round).collect();
            assert_eq!(read.weight.get().to_vec(), want, "{dtype:?} ({bytes} bytes)");
        }
        if dtype != StorageDtype::F32 {
            let bias = copy.layers[0].bias.as_ref().unwrap().get().to_vec();
            assert_ne!(bias, mlp.layers[0].bias.as_ref().unwrap().get().to_vec(), "{dtype:?} rounds");
        }
    }
}

#[test]
fn file_source_reports_missing_misshapen_and_unused_tensors_by_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("lin.safetensors");
    let tensors =
        vec![("lin.weight".to_string(), Tensor::zeros(&[3, 2])), ("extra".to_string(), Tensor::zeros(&[1]))];
    save_tensors(&path, &tensors, HashMap::new()).unwrap();
    let message = |e: BuildError| e.to_string();
    let vb = VarBuilder::from_safetensors(&path).unwrap();
    let wrong = message(Linear::new(&vb.pp("lin"), 3, 3).err().unwrap());
    assert!(wrong.contains("lin.safetensors"), "{wrong}");
    assert!(wrong.contains("`lin.weight`: shape [3, 2] in file, model expects [3, 3]"), "{wrong}");
    let vb = VarBuilder::from_safetensors(&path).unwrap();
    let missing = message(Linear::new(&vb.pp("lin"), 2, 3).err().unwrap());
    assert!(missing.contains("missing tensor `lin.bias` (model expects shape [3])"), "{missing}");
    let vb = VarBuilder::from_safetensors(&path).unwrap();
    Linear::with_init(&vb.pp("lin"), 2, 3, Init::Zeros, None).unwrap();
    let unused = vb.finish().err().unwrap().to_string();
    assert!(unused.contains("unexpected tensor `extra` (shape [1])"), "{unused}");
    assert!(vb.pp("lin").finish().is_ok(), "only tensors under the builder's prefix count");
    let absent = VarBuilder::from_safetensors(&dir.path().join("absent.safetensors")).err().unwrap();
    assert!(absent.to_string().contains("absent.safetensors"));
}

#[test]
fn linear_output_rows_are_the_rows_of_the_full_output() {
    let lin = Linear::new(&VarBuilder::seeded(2), 5, 9).unwrap();
    let x = Tensor::randn(&[2, 3, 5], 1.0, &mut Rng::new(3));
    let full = lin.forward(&x).unwrap();
    let rows = lin.forward_rows(&x, 3, 4).unwrap();
    assert_eq!(rows.shape(), &[2, 3, 4]);
    assert!(max_abs_diff(&rows, &full.narrow(2, 3, 4).unwrap()) < 1e-6);
    assert!(lin.forward_rows(&x, 6, 4).is_err(), "rows past the outputs");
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
