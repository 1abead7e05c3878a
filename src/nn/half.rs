//! IEEE binary16 (f16) and bfloat16 (bf16) storage formats, converted to and from f32 bit by bit:
//! widening is exact; narrowing rounds to nearest, ties to even (as `torch.Tensor.half()` and
//! `.bfloat16()` do), overflows to infinity and keeps NaNs quiet NaNs. Checkpoints use these to store
//! parameters in half the bytes; the engine itself computes in f32 only.

/// The f32 value of the f16 bit pattern `h` (exact: every f16 is an f32).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h as u32) & 0x8000) << 16;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match (exp, mant) {
        (0, 0) => sign,
        // Subnormal: the value is `mant * 2^-24`, exact in f32 as a normal number.
        (0, _) => {
            let shift = mant.leading_zeros() - 21; // moves the top set bit to bit 10
            let mant = (mant << shift) & 0x3ff;
            sign | ((127 - 15 + 1 - shift) << 23) | (mant << 13)
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, _) => sign | 0x7fc0_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

/// The f16 nearest to `x`, ties to even; beyond the largest finite f16 (65504) by half an ulp or more
/// it is infinity.
pub fn f32_to_f16(x: f32) -> u16 {
    let bits = x.to_bits();
    let sign = ((bits >> 16) & 0x8000) as u16;
    let abs = bits & 0x7fff_ffff;
    if abs > 0x7f80_0000 {
        return sign | 0x7e00 | ((abs >> 13) & 0x3ff) as u16;
    }
    let exp = (abs >> 23) as i32 - 127 + 15;
    if exp >= 0x1f {
        return sign | 0x7c00;
    }
    // The f32 significand with its implicit bit, and how many low bits the f16 drops: 13 for normal
    // results, 14 to 24 as the result becomes subnormal (below that it rounds to 0).
    let (mant, drop) = if exp > 0 {
        (abs & 0x7f_ffff, 13)
    } else {
        if exp < -10 {
            return sign;
        }
        ((abs & 0x7f_ffff) | 0x80_0000, (14 - exp) as u32)
    };
    let kept = mant >> drop;
    let rest = mant & ((1 << drop) - 1);
    let half = 1 << (drop - 1);
    let round_up = rest > half || (rest == half && kept & 1 == 1);
    // A carry out of the significand correctly bumps the exponent (up to infinity at the top).
    let base = if exp > 0 { ((exp as u32) << 10) | kept } else { kept };
    sign | (base + round_up as u32) as u16
}

/// The f32 value of the bf16 bit pattern `b` (the top half of an f32).
pub fn bf16_to_f32(b: u16) -> f32 {
    f32::from_bits((b as u32) << 16)
}

/// The bf16 nearest to `x`, ties to even; NaNs stay quiet NaNs.
pub fn f32_to_bf16(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        return ((bits >> 16) | 0x40) as u16;
    }
    let round = 0x7fff + ((bits >> 16) & 1);
    (bits.wrapping_add(round) >> 16) as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The value of a binary floating-point pattern with `exp_bits` and `mant_bits`, from its definition.
    fn reference(bits: u16, exp_bits: u32, mant_bits: u32) -> f64 {
        let sign = if bits >> 15 == 1 { -1.0 } else { 1.0 };
        let exp = ((bits as u32) >> mant_bits) & ((1 << exp_bits) - 1);
        let mant = (bits as u32 & ((1 << mant_bits) - 1)) as f64 / (1u32 << mant_bits) as f64;
        let bias = (1i32 << (exp_bits - 1)) - 1;
        match exp {
            0 => sign * mant * 2f64.powi(1 - bias),
            e if e == (1 << exp_bits) - 1 => {
                if mant == 0.0 {
                    sign * f64::INFINITY
                } else {
                    f64::NAN
                }
            }
            e => sign * (1.0 + mant) * 2f64.powi(e as i32 - bias),
        }
    }

    /// Checks widening of all 65536 patterns against the definition, and narrowing of each finite
    /// value, of the midpoints to its neighbours (ties to even) and of the f32s just either side.
    fn check_format(to_f32: fn(u16) -> f32, from_f32: fn(f32) -> u16, exp_bits: u32, mant_bits: u32) {
        for bits in 0..=u16::MAX {
            let want = reference(bits, exp_bits, mant_bits);
            let got = to_f32(bits);
            if want.is_nan() {
                assert!(got.is_nan() && to_f32(from_f32(got)).is_nan(), "{bits:#06x} NaN");
                continue;
            }
            assert_eq!(got as f64, want, "{bits:#06x} widens wrong");
            assert_eq!(got.is_sign_negative(), bits >> 15 == 1, "{bits:#06x} sign");
            assert_eq!(from_f32(got), bits, "{bits:#06x} does not round-trip");
            let next = bits.wrapping_add(1);
            let next_value = reference(next, exp_bits, mant_bits);
            // Overflow past the largest finite value is checked by the callers.
            if next & 0x7fff == 0 || !next_value.is_finite() {
                continue;
            }
            // The midpoint needs one more significand bit than the format: exact in f32.
            let mid = ((want + next_value) / 2.0) as f32;
            assert_eq!(mid as f64, (want + next_value) / 2.0);
            let even = if bits & 1 == 0 { bits } else { next };
            assert_eq!(from_f32(mid), even, "{bits:#06x}: tie not to even");
            // The f32 one ulp from the midpoint toward `target` (same sign as the midpoint).
            let toward = |target: f32| {
                f32::from_bits(if mid.abs() < target.abs() { mid.to_bits() + 1 } else { mid.to_bits() - 1 })
            };
            assert_eq!(from_f32(toward(got)), bits, "{bits:#06x}: just below the midpoint");
            assert_eq!(from_f32(toward(next_value as f32)), next, "{bits:#06x}: just above the midpoint");
        }
    }

    #[test]
    fn f16_conversions_match_the_definition_for_every_bit_pattern() {
        check_format(f16_to_f32, f32_to_f16, 5, 10);
        assert_eq!(f32_to_f16(65504.0), 0x7bff);
        assert_eq!(f32_to_f16(65520.0), 0x7c00, "half an ulp above the largest f16 overflows");
        assert_eq!(f32_to_f16(1e-8), 0, "below half the smallest subnormal rounds to zero");
        assert_eq!(f32_to_f16(-f32::INFINITY), 0xfc00);
    }

    #[test]
    fn bf16_conversions_match_the_definition_for_every_bit_pattern() {
        check_format(bf16_to_f32, f32_to_bf16, 8, 7);
        assert_eq!(f32_to_bf16(f32::MAX), 0x7f80, "rounds past the largest bf16 to infinity");
        assert!(bf16_to_f32(f32_to_bf16(f32::NAN)).is_nan());
    }
}
