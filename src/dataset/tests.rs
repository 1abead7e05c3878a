use super::*;
use crate::features::GeometricBackbone;
use crate::rig::tokenizer::{dequantise, TokenKind};
use crate::synth::{generate, Family, SynthOptions};

fn small_config() -> RecordConfig {
    RecordConfig { resolution: 32, samples: 300, views: 6, image_size: 64, ..RecordConfig::default() }
}

fn creature(family: Family, seed: u64) -> SourceAsset {
    let asset = generate(family, seed, &SynthOptions { resolution: 24 }).unwrap().asset;
    SourceAsset {
        id: format!("synth/{}/{seed}", family.name()),
        license: "CC0-1.0".into(),
        split: Split::Train,
        content_hash: seed,
        asset,
    }
}

fn build(source: &SourceAsset, augmentation: usize) -> Record {
    build_record(source, augmentation, &small_config(), &GeometricBackbone, "geometric").unwrap()
}

#[test]
fn a_record_holds_consistent_voxels_features_tokens_bones_and_weights() {
    let source = creature(Family::Quadruped, 4);
    let record = build(&source, 0);
    record.check_consistent().unwrap();
    let c = record.feature_width;
    assert_eq!(c, crate::features::GEOMETRIC_CHANNELS + 6 * 4);
    assert!(record.surface_coords.len() > 100 && record.bone_coords.len() > 10);
    assert!(record.surface_coords.iter().flatten().all(|&x| x < 32));
    // Tokens decode to the joints in record order: bin centres within half a bin, the same parents.
    let tokens = &record.skeleton_tokens;
    let tokenizer = Tokenizer::new(small_config().max_joints);
    for (k, joint) in record.joint_positions.iter().enumerate() {
        let q = &tokens[1 + 4 * k..5 + 4 * k];
        for axis in 0..3 {
            assert!((dequantise(q[axis]) - joint[axis]).abs() <= 0.5 / 128.0 + 1e-6);
        }
        let TokenKind::Parent(parent) = tokenizer.kind(q[3]) else { panic!("no parent token") };
        assert_eq!(record.joint_parents[k].unwrap_or(0), parent);
    }
    // Ground-truth weights are distributions over the joints.
    for row in record.sample_weights.chunks_exact(record.joints()) {
        assert!(row.iter().all(|&w| w >= 0.0));
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }
    // Every weighted joint has a non-zero feature (its coverage channel is a mean of positive values).
    let weighted: Vec<bool> = (0..record.joints())
        .map(|j| record.sample_weights.chunks_exact(record.joints()).any(|row| row[j] > 0.0))
        .collect();
    for (j, row) in record.joint_features.chunks_exact(c).enumerate() {
        if weighted[j] {
            assert!(row[4] > 0.0, "joint {j} has no feature");
        }
    }
    // The frame: longest side 1, centred.
    let (lo, hi) = record
        .vertex_positions
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), &p| (l.min(p), h.max(p)));
    assert!(((hi - lo).max_element() - 1.0).abs() < 1e-5 && (lo + hi).abs().max_element() < 1e-5);
}

#[test]
fn records_round_trip_through_safetensors_and_refuse_damaged_files() {
    let record = build(&creature(Family::Bird, 2), 1);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bird.safetensors");
    record.save(&path).unwrap();
    let loaded = Record::load(&path).unwrap();
    assert_eq!(loaded, Record { lift_timings: LiftTimings::default(), ..record });
    let bytes = std::fs::read(&path).unwrap();
    for cut in [0, 7, bytes.len() / 2, bytes.len() - 1] {
        assert!(Record::parse(&bytes[..cut], &path).is_err(), "truncated at {cut}");
    }
    let mut other = loaded.clone();
    other.sample_weights.pop();
    assert!(other.check_consistent().is_err());
}

#[test]
fn augmentations_pose_and_stretch_deterministically() {
    let source = creature(Family::Humanoid, 7);
    let (rest, posed) = (build(&source, 0), build(&source, 2));
    assert_ne!(rest.joint_positions, posed.joint_positions);
    assert_eq!(rest.joints(), posed.joints());
    posed.check_consistent().unwrap();
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| build(&source, 2))
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(
        Record { lift_timings: LiftTimings::default(), ..one },
        Record { lift_timings: LiftTimings::default(), ..two }
    );
}

#[test]
fn an_unrigged_asset_is_refused_with_its_name() {
    let mut source = creature(Family::Fish, 1);
    source.asset.skin = None;
    let err = build_record(&source, 0, &small_config(), &GeometricBackbone, "geometric").unwrap_err();
    assert!(err.to_string().starts_with("synth/fish/1:"), "{err}");
}

#[test]
fn a_forest_joins_into_one_tree_at_the_nearest_joints() {
    use crate::asset::Joint;
    let joint = |name: &str, parent, x: f32| Joint {
        name: name.into(),
        parent,
        rest_position: Vec3::new(x, 0.0, 0.0),
        rest_rotation: None,
        tail: None,
    };
    // Trees {0, 1, 2} (the largest), {3}, {4, 5}: 3 sits nearest 2, and 4 nearest 3 once 3 has joined.
    let forest = Skeleton {
        joints: vec![
            joint("a", None, 0.0),
            joint("b", Some(0), 1.0),
            joint("c", Some(1), 2.0),
            joint("d", None, 2.4),
            joint("e", None, 2.9),
            joint("f", Some(4), 3.5),
        ],
    };
    let tree = joined_into_one_tree(&forest);
    let parents: Vec<Option<usize>> = tree.joints.iter().map(|j| j.parent).collect();
    assert_eq!(parents, [None, Some(0), Some(1), Some(2), Some(3), Some(4)]);
    assert_eq!(joined_into_one_tree(&tree), tree);
}
