//! Criterion benches of the kernels over a named shape table: square SGEMM 256..2048, the skinny shapes
//! the models use, attention at L = 1024 and 4096 (D = 64, H = 8), and the sparse-conv gathered GEMM.
//! Quick run: `cargo bench -p rigel-kernels --bench kernels -- --warm-up-time 1 --measurement-time 2 gemm/256`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rigel_kernels::attention::{attention_forward, AttentionShape};
use rigel_kernels::gathered::gathered_gemm;
use rigel_kernels::gemm::{sgemm, Accum, MatMut, MatRef};
use rigel_kernels::Par;

/// `(name, m, n, k)`.
const GEMM_SHAPES: &[(&str, usize, usize, usize)] = &[
    ("256", 256, 256, 256),
    ("512", 512, 512, 512),
    ("1024", 1024, 1024, 1024),
    ("2048", 2048, 2048, 2048),
    ("20000x64x64", 20000, 64, 64),
    ("4096x1024x1024", 4096, 1024, 1024),
];
/// `(tokens, head dim)` at 8 heads.
const ATTENTION_SHAPES: &[(usize, usize)] = &[(1024, 64), (4096, 64)];
/// `(rows, channels)`.
const GATHERED_SHAPES: &[(usize, usize)] = &[(20000, 64)];

fn data(len: usize, seed: u32) -> Vec<f32> {
    (0..len).map(|i| ((i as u32).wrapping_mul(2_654_435_761) ^ seed) as f32 / u32::MAX as f32 - 0.5).collect()
}

fn gemm(c: &mut Criterion) {
    let mut group = c.benchmark_group("gemm");
    group.sample_size(10);
    for &(name, m, n, k) in GEMM_SHAPES {
        let (a, b, mut out) = (data(m * k, 1), data(k * n, 2), vec![0.0; m * n]);
        group.throughput(Throughput::Elements((2 * m * n * k) as u64));
        group.bench_function(BenchmarkId::from_parameter(name), |bench| {
            bench.iter(|| {
                let (a, b) = (MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n));
                sgemm(Accum::Replace, a, b, MatMut::row_major(&mut out, m, n), Par::Rayon)
            })
        });
    }
    group.finish();
}

fn attention(c: &mut Criterion) {
    let mut group = c.benchmark_group("attention");
    group.sample_size(10);
    let heads = 8;
    for &(len, dim) in ATTENTION_SHAPES {
        let offsets = [0, len];
        let shape = AttentionShape {
            heads,
            head_dim: dim,
            value_dim: dim,
            q_offsets: &offsets,
            kv_offsets: &offsets,
            causal: false,
            scale: 1.0 / (dim as f32).sqrt(),
        };
        let n = len * heads * dim;
        let (q, k, v) = (data(n, 3), data(n, 4), data(n, 5));
        let (mut out, mut lse) = (vec![0.0; n], vec![0.0; len * heads]);
        group.throughput(Throughput::Elements((4 * heads * len * len * dim) as u64));
        group.bench_function(BenchmarkId::from_parameter(format!("L{len}_D{dim}_H{heads}")), |bench| {
            bench.iter(|| attention_forward(&shape, &q, &k, &v, &mut out, &mut lse, Par::Rayon))
        });
    }
    group.finish();
}

fn gathered(c: &mut Criterion) {
    let mut group = c.benchmark_group("gathered_gemm");
    group.sample_size(10);
    for &(rows, ch) in GATHERED_SHAPES {
        let (x, w, mut y) = (data(rows * ch, 6), data(ch * ch, 7), vec![0.0; rows * ch]);
        let pairs: Vec<(u32, u32)> = (0..rows).map(|o| (((o * 7919) % rows) as u32, o as u32)).collect();
        group.throughput(Throughput::Elements((2 * rows * ch * ch) as u64));
        group.bench_function(BenchmarkId::from_parameter(format!("{rows}x{ch}")), |bench| {
            bench.iter(|| gathered_gemm(&x, ch, &w, ch, &pairs, &mut y, Par::Rayon))
        });
    }
    group.finish();
}

criterion_group!(benches, gemm, attention, gathered);
criterion_main!(benches);
