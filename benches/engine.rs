//! Training-step cost of the engine core: one pre-norm transformer block, forward + backward, over a
//! named shape table. Run: `cargo bench --bench engine -- --warm-up-time 1 --measurement-time 2`.

use criterion::{criterion_group, criterion_main, Criterion};
use rigel::nn::{Module, TransformerBlock};
use rigel::rng::Rng;
use rigel::tensor::{AttentionSpec, Tensor};

/// (name, tokens, channels, heads, segments)
const SHAPES: [(&str, usize, usize, usize, usize); 2] =
    [("tiny_128x64", 128, 64, 4, 1), ("swin_512x128_windows64", 512, 128, 4, 8)];

fn block_step(c: &mut Criterion) {
    for (name, tokens, channels, heads, segments) in SHAPES {
        let mut rng = Rng::new(0);
        let block = TransformerBlock::new(channels, heads, true, &mut rng).unwrap();
        let x = Tensor::randn(&[tokens, channels], 1.0, &mut rng);
        let spec = AttentionSpec::batched(segments, tokens / segments, tokens / segments, false);
        c.bench_function(&format!("block_fwd_bwd/{name}"), |b| {
            b.iter(|| {
                block.zero_grad();
                block.forward(&x, &spec).unwrap().powf(2.0).mean_all().backward().unwrap();
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = block_step
}
criterion_main!(benches);
