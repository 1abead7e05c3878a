//! The FMA ceiling probe: every ISA's chains give the plain twin's bits.

use rigel_kernels::isa;
use rigel_kernels::peak::*;

#[test]
fn probe_matches_reference_bit_for_bit_on_every_isa() {
    for isa in isa::supported() {
        for iterations in [0, 1, 7, 1000] {
            let fast = fma_peak_with(isa, iterations);
            let lanes = fast.len() / ACCUMULATORS;
            assert_eq!(fast.len(), ACCUMULATORS * lanes, "{isa:?}");
            let reference = fma_peak_reference(lanes, iterations);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&reference), "{isa:?}, {iterations} iterations");
            assert!(fast.iter().all(|x| x.is_finite()), "{isa:?}");
        }
    }
}
