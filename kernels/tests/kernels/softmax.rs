//! Softmax and log-softmax rows: every ISA against the reference and an f64 computation.

use crate::support::{values, Tolerance};
use rigel_kernels::isa;
use rigel_kernels::softmax::*;

fn exact_rows(x: &[f32], cols: usize, log: bool) -> Vec<f64> {
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks_exact(cols) {
        let max = row.iter().fold(f64::NEG_INFINITY, |m, &v| m.max(v as f64));
        let sum: f64 = row.iter().map(|&v| (v as f64 - max).exp()).sum();
        out.extend(row.iter().map(|&v| {
            if log {
                v as f64 - max - sum.ln()
            } else {
                (v as f64 - max).exp() / sum
            }
        }));
    }
    out
}

#[test]
fn rows_match_reference_on_every_isa() {
    for isa in isa::supported() {
        for cols in (1..=40).chain([63, 64, 65, 257, 1000, 16389]) {
            for (rows, magnitude) in [(3, 1.0), (2, 30.0)] {
                let x: Vec<f32> = values(cols as u64, rows * cols).iter().map(|v| v * magnitude).collect();
                for log in [false, true] {
                    let (mut fast, mut reference) = (vec![0.0; x.len()], vec![0.0; x.len()]);
                    if log {
                        log_softmax_rows_with(isa, &x, &mut fast, cols);
                        log_softmax_rows_reference(&x, &mut reference, cols);
                    } else {
                        softmax_rows_with(isa, &x, &mut fast, cols);
                        softmax_rows_reference(&x, &mut reference, cols);
                    }
                    let exact = exact_rows(&x, cols, log);
                    // Probabilities: relative error; log-probabilities: absolute beyond magnitude 1.
                    let scale: Vec<f64> =
                        exact.iter().map(|e| if log { e.abs().max(1.0) } else { e.abs() }).collect();
                    let what = format!("{isa:?} cols {cols} x{magnitude} log {log}");
                    Tolerance::APPROX_EXP.check(&what, &exact, &reference, &fast, &scale);
                }
            }
        }
    }
}

#[test]
fn large_inputs_do_not_overflow() {
    for isa in isa::supported() {
        let x = [1000.0, 999.0, -1000.0, 0.0, 1000.0];
        let mut out = [0.0; 5];
        softmax_rows_with(isa, &x, &mut out, 5);
        assert!(out.iter().all(|v| v.is_finite()), "{isa:?} {out:?}");
        assert!((out.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        log_softmax_rows_with(isa, &x, &mut out, 5);
        assert!(out.iter().all(|v| v.is_finite()) && (out[0] - out[4]).abs() == 0.0);
    }
}

#[test]
fn fully_masked_rows_give_the_empty_distribution_not_nan() {
    // Row 0 is all -inf (lengths chosen to cover vector tails); row 1 is partly masked and stays normal.
    for isa in isa::supported() {
        for cols in [1, 5, 16, 17, 40] {
            let mut x = vec![f32::NEG_INFINITY; 2 * cols];
            x[cols] = 0.5;
            for log in [false, true] {
                let (mut fast, mut reference) = (vec![f32::NAN; x.len()], vec![f32::NAN; x.len()]);
                if log {
                    log_softmax_rows_with(isa, &x, &mut fast, cols);
                    log_softmax_rows_reference(&x, &mut reference, cols);
                } else {
                    softmax_rows_with(isa, &x, &mut fast, cols);
                    softmax_rows_reference(&x, &mut reference, cols);
                }
                let empty = if log { f32::NEG_INFINITY } else { 0.0 };
                for out in [&fast, &reference] {
                    let what = format!("{isa:?} cols {cols} log {log}: {out:?}");
                    assert!(out.iter().all(|v| !v.is_nan()), "{what}");
                    assert!(out[..cols].iter().all(|&v| v == empty), "{what}");
                    assert_eq!(out[cols], if log { 0.0 } else { 1.0 }, "{what}");
                    assert!(out[cols + 1..].iter().all(|&v| v == empty), "{what}");
                }
            }
        }
    }
}

#[test]
fn backward_rows_match_reference_and_f64_on_every_isa_and_thread_count() {
    for cols in (1..=33).chain([64, 1000, 16389]) {
        let rows = 3;
        let x: Vec<f32> = values(cols as u64, rows * cols).iter().map(|v| 3.0 * v).collect();
        let dy = values(cols as u64 + 1, rows * cols);
        for log in [false, true] {
            let mut y = vec![0.0; x.len()];
            if log {
                log_softmax_rows_reference(&x, &mut y, cols);
            } else {
                softmax_rows_reference(&x, &mut y, cols);
            }
            // Exact: the formula in f64 from the same y.
            let mut exact = Vec::with_capacity(x.len());
            for (yr, gr) in y.chunks(cols).zip(dy.chunks(cols)) {
                let sum: f64 = if log {
                    gr.iter().map(|&g| g as f64).sum()
                } else {
                    gr.iter().zip(yr).map(|(&g, &v)| g as f64 * v as f64).sum()
                };
                exact.extend(yr.iter().zip(gr).map(|(&v, &g)| {
                    if log {
                        g as f64 - (v as f64).exp() * sum
                    } else {
                        v as f64 * (g as f64 - sum)
                    }
                }));
            }
            let mut reference = vec![0.0; x.len()];
            softmax_backward_rows_reference(&y, &dy, &mut reference, cols, log);
            // Each element mixes its row's sum: errors relative to the row's largest term.
            let scale: Vec<f64> =
                y.chunks(cols)
                    .zip(dy.chunks(cols))
                    .flat_map(|(yr, gr)| {
                        let m = yr.iter().zip(gr).fold(1e-30f64, |m, (&v, &g)| {
                            m.max((v as f64).abs().max(1.0) * (g as f64).abs())
                        });
                        std::iter::repeat_n(m, cols)
                    })
                    .collect();
            for isa in isa::supported() {
                let run = || {
                    let mut fast = vec![0.0; x.len()];
                    softmax_backward_rows_with(isa, &y, &dy, &mut fast, cols, log);
                    fast
                };
                let fast = crate::support::with_threads(2, run);
                let what = format!("{isa:?} cols {cols} log {log}");
                Tolerance::APPROX_EXP.check(&what, &exact, &reference, &fast, &scale);
                assert_eq!(
                    crate::support::bits(&fast),
                    crate::support::bits(&crate::support::with_threads(1, run)),
                    "{what}"
                );
            }
        }
    }
}
