//! Rig benchmarks: the skeleton tokenizer over every real deform skeleton, the skeleton and skinning
//! metrics and their solvers at the 96-joint limit, and bone heat on one real asset.
//! Run briefly: `cargo bench --bench rig -- --warm-up-time 1 --measurement-time 2`.

use criterion::{criterion_group, criterion_main, Criterion};
use glam::Vec3;
use rigel::asset::{load_with, ImportOptions, Skeleton};
use rigel::geometry::Bvh;
use rigel::rig::assignment::{hungarian, uniform_transport};
use rigel::rig::heat::{bone_heat, HeatOptions};
use rigel::rig::metrics::{skeleton_distances, SkeletonPoints};
use rigel::rig::tokenizer::Tokenizer;
use std::path::{Path, PathBuf};

fn data() -> PathBuf {
    let beside = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/rigged"));
    let above = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/rigged"));
    if beside.is_dir() { beside } else { above }.to_path_buf()
}

fn real_skeletons() -> Vec<Skeleton> {
    let manifest = std::fs::read_to_string(data().join("manifest.jsonl")).expect("shared data manifest");
    let options = ImportOptions { deform_only: true, ..ImportOptions::default() };
    manifest
        .lines()
        .filter_map(|line| {
            let row: serde_json::Value = serde_json::from_str(line).ok()?;
            let mut asset = load_with(data().join(row["path"].as_str()?), &options).ok()?.asset;
            asset.normalize();
            asset.skeleton
        })
        .collect()
}

fn points(n: usize, seed: u32) -> Vec<Vec3> {
    (0..n as u32)
        .map(|i| {
            let h =
                |k: u32| ((i.wrapping_mul(2654435761) ^ seed.wrapping_mul(k)) % 1000) as f32 / 1000.0 - 0.5;
            Vec3::new(h(17), h(31), h(57))
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let skeletons = real_skeletons();
    let tokenizer = Tokenizer::new(128);
    let encoded: Vec<Vec<u32>> =
        skeletons.iter().filter_map(|s| tokenizer.encode(s).ok()).map(|e| e.tokens).collect();
    c.bench_function("tokenizer encode all real skeletons", |b| {
        b.iter(|| skeletons.iter().filter_map(|s| tokenizer.encode(s).ok()).count())
    });
    c.bench_function("tokenizer decode all real skeletons", |b| {
        b.iter(|| encoded.iter().filter_map(|t| tokenizer.decode(t).ok()).count())
    });
    let (a, g) = (SkeletonPoints::from_skeleton(&skeletons[0]), SkeletonPoints::from_skeleton(&skeletons[1]));
    c.bench_function("j2j j2b b2b on two real skeletons", |b| b.iter(|| skeleton_distances(&a, &g)));
    let (p, q) = (points(96, 1), points(96, 2));
    let cost: Vec<f64> = p.iter().flat_map(|x| q.iter().map(move |y| x.distance(*y) as f64)).collect();
    c.bench_function("hungarian 96x96", |b| b.iter(|| hungarian(&cost, 96, 96)));
    let cost_rect: Vec<f64> = cost[..95 * 96].to_vec();
    c.bench_function("exact transport 95x96", |b| b.iter(|| uniform_transport(&cost_rect, 95, 96)));
    let options = ImportOptions { deform_only: true, ..ImportOptions::default() };
    let asset = load_with(data().join("0ad/skeletal__horse.glb"), &options).expect("horse").asset;
    let bvh = Bvh::build(&asset.mesh.positions, &asset.mesh.triangles).expect("mesh");
    let skeleton = asset.skeleton.clone().expect("rig");
    let mut group = c.benchmark_group("heat");
    group.sample_size(10);
    group.bench_function("bone heat on the 0 A.D. horse", |b| {
        b.iter(|| bone_heat(&asset.mesh, &skeleton, &bvh, &HeatOptions::default()).map(|r| r.1.unconverged))
    });
    group.finish();
}

criterion_group!(rig, benches);
criterion_main!(rig);
