//! Training-step cost of the engine core: one pre-norm transformer block, forward + backward, over a
//! named shape table; the submanifold convolution (forward, dX, dW) on a sphere shell voxelised at 64^3
//! with 32 and 64 channels; the dense conv3d 32 -> 32 at 64^3.
//! Run: `cargo bench --bench engine -- --warm-up-time 1 --measurement-time 2`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rigel::models::trellis::TransformerBlock;
use rigel::nn::{Module, VarBuilder};
use rigel::rng::Rng;
use rigel::tensor::{AttentionSpec, Tensor};

/// (name, tokens, channels, heads, segments)
const SHAPES: [(&str, usize, usize, usize, usize); 2] =
    [("tiny_128x64", 128, 64, 4, 1), ("swin_512x128_windows64", 512, 128, 4, 8)];

fn block_step(c: &mut Criterion) {
    for (name, tokens, channels, heads, segments) in SHAPES {
        let mut rng = Rng::new(0);
        let vb = VarBuilder::seeded(0);
        let block = TransformerBlock::new(&vb, channels, heads, true).unwrap();
        let params = vb.params();
        let x = Tensor::randn(&[tokens, channels], 1.0, &mut rng);
        let spec = AttentionSpec::batched(segments, tokens / segments, tokens / segments, false);
        c.bench_function(&format!("block_fwd_bwd/{name}"), |b| {
            b.iter(|| {
                params.zero_grad();
                block.forward(&x, &spec).unwrap().powf(2.0).mean_all().backward().unwrap();
            })
        });
    }
}

/// Voxels of a `res^3` grid within half a cell of a sphere of radius `0.4 res` (a closed surface shell).
fn sphere_shell(res: i32) -> Vec<[i32; 4]> {
    let (centre, radius) = (res as f32 / 2.0, 0.4 * res as f32);
    let mut coords = Vec::new();
    for x in 0..res {
        for y in 0..res {
            for z in 0..res {
                let d = [x, y, z].map(|v| v as f32 + 0.5 - centre);
                if ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - radius).abs() <= 0.5 {
                    coords.push([0, x, y, z]);
                }
            }
        }
    }
    coords
}

fn sparse_conv(c: &mut Criterion) {
    use rigel::sparse::conv::{input_grad, weight_grad};
    use rigel::sparse::{submanifold_conv, SparseTensor};
    let coords = sphere_shell(64);
    let n = coords.len();
    let mut group = c.benchmark_group("sparse_conv_sphere64");
    for channels in [32, 64] {
        let mut rng = Rng::new(1);
        let feats = Tensor::randn(&[n, channels], 1.0, &mut rng);
        let weight = Tensor::randn(&[27, channels, channels], 0.1, &mut rng);
        let grad = Tensor::randn(&[n, channels], 1.0, &mut rng).values().into_owned();
        let x = SparseTensor::new(coords.clone(), feats, 1).unwrap();
        let map = x.coord_set().kernel_map(3).unwrap();
        group.throughput(Throughput::Elements((2 * map.total_pairs(n) * channels * channels) as u64));
        group.bench_function(format!("forward/N{n}_C{channels}"), |b| {
            b.iter(|| submanifold_conv(&x, &weight, None).unwrap())
        });
        let (xv, wv) = (x.feats().values(), weight.values());
        group.bench_function(format!("input_grad/N{n}_C{channels}"), |b| {
            b.iter(|| input_grad(&map, &wv, channels, channels, &grad))
        });
        group.bench_function(format!("weight_grad/N{n}_C{channels}"), |b| {
            b.iter(|| weight_grad(&map, &xv, channels, &grad, channels))
        });
    }
    group.finish();
}

fn dense_conv3d(c: &mut Criterion) {
    let (res, channels) = (64, 32);
    let mut rng = Rng::new(2);
    let x = Tensor::randn(&[1, res, res, res, channels], 1.0, &mut rng);
    let weight = Tensor::randn(&[27, channels, channels], 0.1, &mut rng);
    let mut group = c.benchmark_group("conv3d");
    group.throughput(Throughput::Elements((2 * 27 * res * res * res * channels * channels) as u64));
    group.bench_function(format!("forward/{res}^3_C{channels}"), |b| {
        b.iter(|| rigel::sparse::dense::conv3d(&x, &weight, None).unwrap())
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = block_step, sparse_conv, dense_conv3d
}
criterion_main!(benches);
