//! Integer requantization of the int8 GDP: a Q31 multiplier and a right shift with gemmlowp /
//! TFLite rounding (`SaturatingRoundingDoublingHighMul` then `RoundingDivideByPOT`), so that
//! the GDP output rounds exactly like the conv epilogues.

/// `round(a * b / 2^31)` with gemmlowp's nudge (halves away from zero), saturating the single
/// overflow case `i32::MIN * i32::MIN`.
#[inline]
pub(super) fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    let ab = i64::from(a) * i64::from(b);
    let nudge = if ab >= 0 { 1i64 << 30 } else { 1 - (1i64 << 30) };
    // |ab + nudge| / 2^31 < 2^31 except for the case handled above.
    ((ab + nudge) / (1i64 << 31)) as i32
}

/// `round(x / 2^exponent)` with halves away from zero (gemmlowp `RoundingDivideByPOT`),
/// `exponent` in `0..=31`.
#[inline]
pub(super) fn rounding_divide_by_pot(x: i32, exponent: i32) -> i32 {
    let e = exponent.clamp(0, 31) as u32;
    let mask = ((1i64 << e) - 1) as i32;
    let remainder = x & mask;
    let threshold = (mask >> 1) + i32::from(x < 0);
    (x >> e) + i32::from(remainder > threshold)
}

/// `x * multiplier * 2^-31 * 2^-shift`, rounded as gemmlowp.
#[inline]
pub(super) fn multiply_by_quantized_multiplier(x: i32, multiplier: i32, shift: i32) -> i32 {
    rounding_divide_by_pot(saturating_rounding_doubling_high_mul(x, multiplier), shift)
}

/// Decomposes a real multiplier `0 < m < 1` into `(multiplier, shift)` with
/// `m ~= multiplier * 2^-31 * 2^-shift`, `multiplier` in `2^30..2^31`, `shift` in `0..=31`;
/// multipliers below `2^-32` become `(0, 0)` (a zero output). `None` for `m >= 1` or not finite.
pub(super) fn quantize_multiplier(m: f64) -> Option<(i32, i32)> {
    if !(m.is_finite() && m > 0.0 && m < 1.0) {
        return None;
    }
    let (frac, exp) = libm::frexp(m); // m = frac * 2^exp, frac in [0.5, 1)
    let mut q = libm::round(frac * f64::from(1u32 << 31)) as i64;
    let mut shift = -exp;
    if q == 1i64 << 31 {
        if shift == 0 {
            // m rounds to 1.0: the largest representable multiplier is within 2^-31 of it.
            return Some((i32::MAX, 0));
        }
        q /= 2;
        shift -= 1;
    }
    if shift > 31 {
        return Some((0, 0));
    }
    Some((i32::try_from(q).ok()?, shift))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact reference in i128: the high multiply rounds halves up (gemmlowp's nudge), the shift
    /// rounds halves away from zero.
    fn reference(x: i32, m: i32, shift: i32) -> i32 {
        let ab = x as i128 * m as i128;
        let hi = if ab >= 0 { (ab + (1 << 30)) >> 31 } else { -((-ab + (1 << 30) - 1) >> 31) };
        let hi = hi.clamp(i32::MIN as i128, i32::MAX as i128);
        let d = 1i128 << shift;
        // gemmlowp's RoundingDivideByPOT: halves away from zero.
        let r = if hi >= 0 { (hi + d / 2) / d } else { -((-hi + d / 2) / d) };
        r as i32
    }

    #[test]
    fn matches_an_exact_reference_on_edge_cases() {
        let xs = [0, 1, -1, 2, -2, 3, -3, 765 * 32767, -765 * 32767, i32::MAX, i32::MIN, 12345, -12345, 1 << 20];
        let ms = [1 << 30, (1 << 30) + 1, i32::MAX, 1_518_500_250];
        for &x in &xs {
            for &m in &ms {
                for shift in [0, 1, 2, 15, 16, 20, 31] {
                    assert_eq!(multiply_by_quantized_multiplier(x, m, shift), reference(x, m, shift), "x {x} m {m} s {shift}");
                }
            }
        }
        assert_eq!(saturating_rounding_doubling_high_mul(i32::MIN, i32::MIN), i32::MAX);
        // Ties: 3 / 2 -> 2, -3 / 2 -> -2, 5 / 4 -> 1, -6 / 4 -> -2.
        assert_eq!(rounding_divide_by_pot(3, 1), 2);
        assert_eq!(rounding_divide_by_pot(-3, 1), -2);
        assert_eq!(rounding_divide_by_pot(5, 2), 1);
        assert_eq!(rounding_divide_by_pot(-6, 2), -2);
    }

    #[test]
    fn quantize_multiplier_round_trips() {
        for m in [0.5, 0.75, 0.999_999_999_9, 1e-5, 3.1e-6, 0.3] {
            let (q, s) = quantize_multiplier(m).unwrap();
            assert!((1 << 30..=i32::MAX).contains(&q), "{m}: {q}");
            let back = q as f64 / 2f64.powi(31 + s);
            assert!((back / m - 1.0).abs() < 1e-9, "{m}: {back}");
        }
        assert_eq!(quantize_multiplier(1e-12), Some((0, 0)));
        assert_eq!(quantize_multiplier(1.0), None);
        assert_eq!(quantize_multiplier(-0.5), None);
        assert_eq!(quantize_multiplier(f64::NAN), None);
    }
}
