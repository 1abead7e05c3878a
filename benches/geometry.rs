//! Geometry and rendering benchmarks on the largest shared asset (an MPFB human, 26.8k triangles) and
//! a 50k-triangle sphere: voxelisation, sampling, BVH build and queries, bone rasterisation, rendering.
//! Run: `cargo bench --bench geometry -- --warm-up-time 1 --measurement-time 2`; the render timings also come
//! from `rigel bench render --json` (same asset, camera and sphere).

use criterion::{criterion_group, criterion_main, Criterion};
use glam::{Vec2, Vec3};
use rigel::asset::{self, RiggedAsset};
use rigel::geometry::{rasterize_bones, sample_surface, skeleton_bones, uv_sphere, voxelize_surface, Bvh};
use rigel::render::{hammersley_cameras, RenderMesh, RenderOptions, Renderer};
use rigel::rng::Rng;
use std::hint::black_box;
use std::path::Path;

const LARGEST: &str = "mpfb/mpfb_game_engine_female_child_averagemuscle_averageweight.glb";

fn largest_asset() -> RiggedAsset {
    let beside = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/rigged"));
    let above = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/rigged"));
    let data = if beside.is_dir() { beside } else { above };
    let mut asset = asset::load(data.join(LARGEST)).expect("shared data");
    asset.normalize();
    asset
}

fn random_points(count: usize, seed: u64, extent: f32) -> Vec<Vec3> {
    let mut rng = Rng::new(seed);
    (0..count)
        .map(|_| (Vec3::new(rng.uniform(), rng.uniform(), rng.uniform()) * 2.0 - 1.0) * extent)
        .collect()
}

fn geometry(c: &mut Criterion) {
    let asset = largest_asset();
    let (positions, triangles) = (&asset.mesh.positions, &asset.mesh.triangles);
    let mut group = c.benchmark_group("human_26.8k_tris");
    group.bench_function("voxelize_64", |b| b.iter(|| voxelize_surface(positions, triangles, 64).unwrap()));
    group.bench_function("voxelize_256", |b| b.iter(|| voxelize_surface(positions, triangles, 256).unwrap()));
    group.bench_function("sample_100k", |b| {
        b.iter(|| sample_surface(positions, triangles, 100_000, 1).unwrap())
    });
    group.bench_function("bvh_build", |b| b.iter(|| Bvh::build(positions, triangles).unwrap()));
    let bvh = Bvh::build(positions, triangles).unwrap();
    let queries = random_points(10_000, 2, 0.6);
    group.bench_function("closest_point_10k", |b| {
        b.iter(|| queries.iter().map(|&q| bvh.closest_point(q).distance).sum::<f32>())
    });
    let directions = random_points(10_000, 3, 1.0);
    group.bench_function("ray_first_hit_10k", |b| {
        b.iter(|| {
            queries
                .iter()
                .zip(&directions)
                .filter(|(&o, &d)| bvh.ray_first_hit(o, d, f32::INFINITY).is_some())
                .count()
        })
    });
    group.bench_function("winding_number_1k", |b| {
        b.iter(|| queries[..1000].iter().map(|&q| bvh.winding_number(q)).sum::<f32>())
    });
    let bones = skeleton_bones(asset.skeleton.as_ref().unwrap());
    group.bench_function("rasterize_bones_64", |b| b.iter(|| rasterize_bones(&bones, 64).unwrap()));
    let mesh = RenderMesh { positions, triangles, normals: None, colors: None }.prepare().unwrap();
    let cameras = hammersley_cameras(4, Vec2::new(0.3, 0.6), 512).unwrap();
    // Views rendered into reused buffers, as multiview feature lifting does.
    let mut renderer = Renderer::default();
    group.bench_function("render_512", |b| {
        b.iter(|| renderer.render(&mesh, black_box(&cameras[1]), &RenderOptions::default()).unwrap().width)
    });
    group.finish();

    let (positions, triangles) = uv_sphere(Vec3::ZERO, 0.45, 160, 158);
    assert!(triangles.len() >= 50_000);
    let mut group = c.benchmark_group("sphere_50k_tris");
    let mesh =
        RenderMesh { positions: &positions, triangles: &triangles, normals: Some(&positions), colors: None }
            .prepare()
            .unwrap();
    group.bench_function("render_512", |b| {
        b.iter(|| renderer.render(&mesh, black_box(&cameras[2]), &RenderOptions::default()).unwrap().width)
    });
    group.finish();
}

criterion_group!(benches, geometry);
criterion_main!(benches);
