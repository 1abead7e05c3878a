//! Multi-tensor AdamW: every ISA, `Par::Seq` and 1 or 2 threads give the scalar loop's bits.

use crate::support::{bits, values, with_threads};
use rigel_kernels::adamw::*;
use rigel_kernels::elementwise::CHUNK;
use rigel_kernels::isa;
use rigel_kernels::Par;

struct State {
    param: Vec<f32>,
    grad: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
    step: u64,
}

fn states() -> Vec<State> {
    [0, 1, 17, 64, CHUNK + 5, 3 * CHUNK]
        .iter()
        .enumerate()
        .map(|(k, &n)| State {
            param: values(k as u64, n),
            grad: values(k as u64 + 100, n).iter().map(|g| g * 1e-2).collect(),
            m: values(k as u64 + 200, n).iter().map(|m| m * 1e-3).collect(),
            v: values(k as u64 + 300, n).iter().map(|v| v * v * 1e-5).collect(),
            step: 1 + k as u64 % 3,
        })
        .collect()
}

fn run(states: &mut [State], f: impl FnOnce(&mut [AdamWTensor])) -> Vec<Vec<u32>> {
    let mut tensors: Vec<AdamWTensor> = states
        .iter_mut()
        .map(|s| AdamWTensor { param: &mut s.param, grad: &s.grad, m: &mut s.m, v: &mut s.v, step: s.step })
        .collect();
    f(&mut tensors);
    states.iter().flat_map(|s| [bits(&s.param), bits(&s.m), bits(&s.v)]).collect()
}

#[test]
fn every_isa_and_thread_count_gives_the_scalar_loops_bits() {
    let h = AdamWHyper { lr: 3e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01 };
    let want = run(&mut states(), |t| adamw_step_reference(h, t));
    // The update moved every parameter.
    let before = states();
    assert!(before.iter().zip(&want).all(|(s, w)| s.param.is_empty() || bits(&s.param) != *w));
    for isa in isa::supported() {
        assert_eq!(run(&mut states(), |t| adamw_step_with(isa, h, t, Par::Seq)), want, "{isa:?}");
        for threads in [1, 2] {
            let got =
                with_threads(threads, || run(&mut states(), |t| adamw_step_with(isa, h, t, Par::Rayon)));
            assert_eq!(got, want, "{isa:?} {threads} threads");
        }
    }
}
