use super::train::{SkinExample, SkinTask};
use super::*;
use crate::dataset::{build_record, RecordConfig, SourceAsset, Split};
use crate::features::GeometricBackbone;
use crate::nn::Module;
use crate::optim::{AdamW, AdamWConfig, CosineSchedule, ParamGroups};
use crate::rng::Rng;
use crate::synth::{generate, Family, SynthOptions};
use crate::train::{Task, TrainConfig, Trainer};
use std::sync::Arc;

fn example(family: Family, seed: u64) -> Arc<SkinExample> {
    let asset = generate(family, seed, &SynthOptions { resolution: 24 }).unwrap().asset;
    let source = SourceAsset {
        id: format!("synth/{seed}"),
        license: String::new(),
        split: Split::Train,
        content_hash: 0,
        asset,
    };
    let config =
        RecordConfig { resolution: 32, samples: 128, views: 6, image_size: 64, ..RecordConfig::default() };
    let record = build_record(&source, 0, &config, &GeometricBackbone, "geometric").unwrap();
    SkinExample::from_record(&record).unwrap()
}

fn decoder(feature_width: usize, seed: u64) -> (SkinDecoder, crate::nn::ParamStore) {
    let vb = VarBuilder::seeded(seed);
    (SkinDecoder::new(&vb, SkinDecoderConfig::tiny(feature_width)).unwrap(), vb.params())
}

#[test]
fn weights_are_distributions_and_do_not_depend_on_the_point_chunking() {
    let ex = example(Family::Quadruped, 2);
    let (model, _) = decoder(ex.context.surface_features.shape()[1], 1);
    let (surface, bones) = model.encode_context(&ex.context).unwrap();
    let all = model.log_weights(&ex.samples, &ex.normals, &surface, &bones).unwrap();
    let (n, b) = (all.shape()[0], all.shape()[1]);
    assert_eq!(b, ex.context.bone_heads.shape()[0]);
    for row in all.exp().to_vec().chunks_exact(b) {
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5 && row.iter().all(|w| *w >= 0.0));
    }
    let split = 97;
    let part = |start: usize, len: usize| {
        let (p, q) = (ex.samples.narrow(0, start, len).unwrap(), ex.normals.narrow(0, start, len).unwrap());
        model.log_weights(&p, &q, &surface, &bones).unwrap().to_vec()
    };
    let chunked: Vec<f32> = [part(0, split), part(split, n - split)].concat();
    assert!(all.to_vec().iter().zip(&chunked).all(|(a, c)| a.to_bits() == c.to_bits()));
}

/// One asset: the decoder learns its weights (rigel3d.md §14 smoke test: per-point L1 below 0.01).
#[test]
fn overfits_one_asset_to_a_per_point_l1_below_a_hundredth() {
    let ex = example(Family::Bird, 5);
    let (model, params) = decoder(ex.context.surface_features.shape()[1], 3);
    let task = SkinTask { model, points_per_step: 128 };
    let groups = ParamGroups::new(params.named_params(), &[]).unwrap();
    let l1 = |task: &SkinTask| task.validate(std::slice::from_ref(&ex), &mut Rng::new(0)).unwrap()[1].1;
    let start = l1(&task);
    let config = TrainConfig {
        steps: 1000,
        batch_size: 1,
        schedule: CosineSchedule { base_lr: 1e-2, min_lr: 1e-4, warmup: 20, total: 1000 },
        checkpoint_every: None,
        progress: false,
        ..TrainConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let optimizer = AdamW::new(AdamWConfig { weight_decay: 0.0, ..AdamWConfig::default() });
    let mut trainer = Trainer::start(config, dir.path(), groups, optimizer).unwrap();
    trainer.fit(&task, &[ex.clone()][..], None).unwrap();
    let end = l1(&task);
    assert!(end < 0.01, "per-point L1 {start} -> {end}");
}
