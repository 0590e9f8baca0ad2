//! Integer-only requantization, gemmlowp/TFLite style (`docs/kernels.md`).
//!
//! A positive real multiplier `M` (e.g. `s_in * s_w / s_out`) is represented as a Q31 integer
//! `mult` in `[2^30, 2^31)` and a **right** shift `shift`:
//! `M ~= mult * 2^-31 * 2^-shift`. This crate's `shift` is the negation of TFLite's (TFLite:
//! positive = left); it is what the model file stores as `L.s`. Applying it to an i32
//! accumulator is gemmlowp's double rounding: [`saturating_rounding_doubling_high_mul`] (round
//! half towards +inf, as gemmlowp) followed by [`rounding_divide_by_pot`] (round half away
//! from zero); a negative shift is a saturating left shift before the high multiply, as TFLite.
//!
//! All functions are bit-exact on every target (no float except in the host-side
//! [`quantize_multiplier`] and [`AddQuant::from_scales`]).

use super::KernelError;

/// Left shift applied to both inputs of an int8 add before rescaling (TFLite's Add).
pub const ADD_LEFT_SHIFT: i32 = 20;

/// `round(a * b / 2^31)` saturated to i32, gemmlowp's `SaturatingRoundingDoublingHighMul`.
///
/// Ties round towards +inf (gemmlowp's nudge then truncating division); the one overflowing
/// case `a = b = i32::MIN` returns `i32::MAX`.
pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    // gemmlowp adds the nudge 2^30 (ab >= 0) or 1 - 2^30 (ab < 0) and divides by 2^31
    // truncating. For ab < 0 truncation is a ceiling, and ceil((ab + 1 - 2^30) / 2^31) =
    // floor((ab + 2^30) / 2^31): both cases are one arithmetic shift (a few instructions on a
    // 32-bit core, no 64-bit division). |ab| < 2^62: no overflow, the result fits i32.
    let ab = a as i64 * b as i64;
    ((ab + (1 << 30)) >> 31) as i32
}

/// `x / 2^exp` rounded to nearest, ties away from zero, gemmlowp's `RoundingDivideByPOT`.
///
/// Exact for every `exp >= 0` (gemmlowp defines `0..=31`; larger exponents give 0, or -1 for
/// `i32::MIN / 2^32`); a negative `exp` is treated as 0. Exponents up to 31 (every validated
/// shift) take 32-bit arithmetic, larger ones 64-bit: the same values.
pub fn rounding_divide_by_pot(x: i32, exp: i32) -> i32 {
    if (0..=31).contains(&exp) {
        let mask = ((1u32 << exp) - 1) as i32;
        let remainder = x & mask;
        let threshold = (mask >> 1) + i32::from(x < 0);
        return (x >> exp) + i32::from(remainder > threshold);
    }
    let e = exp.clamp(0, 62) as u32;
    let x = x as i64;
    let mask = (1i64 << e) - 1;
    let remainder = x & mask;
    let threshold = (mask >> 1) + i64::from(x < 0);
    ((x >> e) + i64::from(remainder > threshold)) as i32
}

/// `acc * mult * 2^-31 * 2^-shift` with gemmlowp's rounding (TFLite's
/// `MultiplyByQuantizedMultiplier` with the shift negated).
///
/// `shift > 0` is a right shift after the high multiply; `shift < 0` a left shift of `acc`
/// before it, saturating to i32 (TFLite leaves that overflow undefined).
pub fn multiply_by_quantized_multiplier(acc: i32, mult: i32, shift: i32) -> i32 {
    if shift >= 0 {
        rounding_divide_by_pot(saturating_rounding_doubling_high_mul(acc, mult), shift)
    } else {
        let left = shift.unsigned_abs().min(32);
        let shifted = ((acc as i64) << left).clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        saturating_rounding_doubling_high_mul(shifted, mult)
    }
}

/// Host-side: the Q31 multiplier and right shift of a real multiplier, as TFLite's
/// `QuantizeMultiplier` (with our shift sign).
///
/// Returns `(mult, shift)` with `mult` in `[2^30, 2^31)` and `shift` in `-31..=31` such that
/// `real ~= mult * 2^(-31 - shift)` (relative error at most 2^-31); `(0, 0)` for `real == 0`
/// and for reals below about 2^-32, whose products round to 0 anyway (as TFLite).
/// Errors with [`KernelError::BadMultiplier`] for a negative, NaN or infinite real, or one at
/// least 2^31. Uses `libm`, so it also runs without `std`.
pub fn quantize_multiplier(real: f64) -> Result<(i32, i32), KernelError> {
    if real == 0.0 {
        return Ok((0, 0));
    }
    if !real.is_finite() || real < 0.0 {
        return Err(KernelError::BadMultiplier);
    }
    let (frac, mut exp) = libm::frexp(real); // real = frac * 2^exp, frac in [0.5, 1)
    let mut q = libm::round(frac * (1u64 << 31) as f64) as i64;
    if q == 1 << 31 {
        q /= 2;
        exp += 1;
    }
    if exp < -31 {
        return Ok((0, 0));
    }
    if exp > 31 {
        return Err(KernelError::BadMultiplier);
    }
    Ok((q as i32, -exp))
}

/// Checks an int8 zero point (`-128..=127`).
pub fn check_zero_point(zp: i32) -> Result<(), KernelError> {
    if (-128..=127).contains(&zp) {
        Ok(())
    } else {
        Err(KernelError::BadZeroPoint)
    }
}

/// Checks one quantized multiplier: `mult >= 0`, `shift` in `-31..=31`.
pub fn check_multiplier(mult: i32, shift: i32) -> Result<(), KernelError> {
    if mult < 0 {
        return Err(KernelError::BadMultiplier);
    }
    if !(-31..=31).contains(&shift) {
        return Err(KernelError::BadShift);
    }
    Ok(())
}

/// Requantizes an i32 accumulator to int8: `clamp(mbqm(acc) + zp_out, lo, 127)`.
///
/// `lo` is -128, or `zp_out` for a ReLU (the real zero); `lo <= 127`.
#[inline(always)]
pub fn requantize_i8(acc: i32, mult: i32, shift: i32, zp_out: i32, lo: i32) -> i8 {
    multiply_by_quantized_multiplier(acc, mult, shift)
        .saturating_add(zp_out)
        .max(lo)
        .min(127) as i8 // not `clamp`: no `lo <= 127` assertion (a panic path) in the binary
}

/// Integer parameters of an int8 add `out = a + b` with three different (scale, zero point)
/// pairs, TFLite's Add: both inputs are centred, shifted left by [`ADD_LEFT_SHIFT`], rescaled
/// to a common scale `2 * max(s_a, s_b)` by their multipliers (below 1), summed, and rescaled
/// to the output by `mult_out`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AddQuant {
    /// Zero point of `a`.
    pub zp_a: i32,
    /// Q31 multiplier of `a` (`s_a / (2 max(s_a, s_b))`).
    pub mult_a: i32,
    /// Right shift of `a`.
    pub shift_a: i32,
    /// Zero point of `b`.
    pub zp_b: i32,
    /// Q31 multiplier of `b`.
    pub mult_b: i32,
    /// Right shift of `b`.
    pub shift_b: i32,
    /// Q31 output multiplier (`2 max(s_a, s_b) / (2^20 s_out)`).
    pub mult_out: i32,
    /// Right shift of the output.
    pub shift_out: i32,
    /// Output zero point.
    pub zp_out: i32,
}

impl AddQuant {
    /// Host-side: the integer parameters from the three scales (positive, finite) and zero
    /// points.
    pub fn from_scales(
        s_a: f64,
        zp_a: i32,
        s_b: f64,
        zp_b: i32,
        s_out: f64,
        zp_out: i32,
    ) -> Result<Self, KernelError> {
        let ok = |s: f64| s.is_finite() && s > 0.0;
        if !(ok(s_a) && ok(s_b) && ok(s_out)) {
            return Err(KernelError::BadMultiplier);
        }
        let twice_max = 2.0 * if s_a > s_b { s_a } else { s_b };
        let (mult_a, shift_a) = quantize_multiplier(s_a / twice_max)?;
        let (mult_b, shift_b) = quantize_multiplier(s_b / twice_max)?;
        let real_out = twice_max / ((1u32 << ADD_LEFT_SHIFT) as f64 * s_out);
        let (mult_out, shift_out) = quantize_multiplier(real_out)?;
        let q = AddQuant {
            zp_a,
            mult_a,
            shift_a,
            zp_b,
            mult_b,
            shift_b,
            mult_out,
            shift_out,
            zp_out,
        };
        q.validate()?;
        Ok(q)
    }

    /// Checks the zero points and multipliers (done by the kernels before use).
    pub fn validate(&self) -> Result<(), KernelError> {
        check_zero_point(self.zp_a)?;
        check_zero_point(self.zp_b)?;
        check_zero_point(self.zp_out)?;
        check_multiplier(self.mult_a, self.shift_a)?;
        check_multiplier(self.mult_b, self.shift_b)?;
        check_multiplier(self.mult_out, self.shift_out)
    }

    /// The int8 sum of one pair (parameters validated: no overflow before saturation).
    #[inline(always)]
    pub fn add(&self, a: i8, b: i8) -> i8 {
        let a = (a as i32 - self.zp_a) << ADD_LEFT_SHIFT;
        let b = (b as i32 - self.zp_b) << ADD_LEFT_SHIFT;
        let a = multiply_by_quantized_multiplier(a, self.mult_a, self.shift_a);
        let b = multiply_by_quantized_multiplier(b, self.mult_b, self.shift_b);
        requantize_i8(
            a.saturating_add(b),
            self.mult_out,
            self.shift_out,
            self.zp_out,
            -128,
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::testutil::{cases, mbqm_exact, rdbpot_exact, srdhm_exact, Rng};
    use super::*;

    const EDGES: [i32; 16] = [
        i32::MIN,
        i32::MIN + 1,
        -(1 << 30) - 1,
        -(1 << 30),
        -65536,
        -3,
        -2,
        -1,
        0,
        1,
        2,
        3,
        65535,
        1 << 30,
        (1 << 30) + 1,
        i32::MAX,
    ];

    #[test]
    fn high_mul_matches_exact_reference() {
        assert_eq!(
            saturating_rounding_doubling_high_mul(i32::MIN, i32::MIN),
            i32::MAX
        );
        assert_eq!(
            saturating_rounding_doubling_high_mul(i32::MIN, i32::MAX),
            i32::MIN + 1
        );
        // Ties: a * b = +-2^30 is exactly +-0.5 after the division by 2^31.
        assert_eq!(saturating_rounding_doubling_high_mul(1 << 15, 1 << 15), 1);
        assert_eq!(
            saturating_rounding_doubling_high_mul(-(1 << 15), 1 << 15),
            0
        );
        // +-1.5: towards +inf.
        assert_eq!(saturating_rounding_doubling_high_mul(3 << 15, 1 << 15), 2);
        assert_eq!(
            saturating_rounding_doubling_high_mul(-(3 << 15), 1 << 15),
            -1
        );
        for &a in &EDGES {
            for &b in &EDGES {
                assert_eq!(
                    saturating_rounding_doubling_high_mul(a, b),
                    srdhm_exact(a, b),
                    "{a} {b}"
                );
            }
        }
        let mut r = Rng::new(1);
        // Random samples: fewer under Miri (the edge products above are all kept).
        for _ in 0..cases(200_000, 2_000) {
            let (a, b) = (r.i32_any(), r.i32_any());
            assert_eq!(
                saturating_rounding_doubling_high_mul(a, b),
                srdhm_exact(a, b),
                "{a} {b}"
            );
        }
    }

    #[test]
    fn divide_by_pot_matches_exact_reference() {
        // Ties at .5, both signs: away from zero.
        assert_eq!(rounding_divide_by_pot(3, 1), 2);
        assert_eq!(rounding_divide_by_pot(-3, 1), -2);
        assert_eq!(rounding_divide_by_pot(5, 1), 3);
        assert_eq!(rounding_divide_by_pot(-5, 1), -3);
        assert_eq!(rounding_divide_by_pot(-4, 3), -1);
        assert_eq!(rounding_divide_by_pot(-3, 3), 0);
        assert_eq!(rounding_divide_by_pot(i32::MIN, 31), -1);
        assert_eq!(rounding_divide_by_pot(i32::MAX, 31), 1);
        assert_eq!(rounding_divide_by_pot(i32::MIN, 32), -1);
        assert_eq!(rounding_divide_by_pot(i32::MAX, 32), 0);
        assert_eq!(rounding_divide_by_pot(7, -4), 7);
        let mut r = Rng::new(2);
        for e in 0..=40 {
            for &x in &EDGES {
                assert_eq!(rounding_divide_by_pot(x, e), rdbpot_exact(x, e), "{x} {e}");
            }
            if (1..=31).contains(&e) {
                // Exact ties (2m + 1) * 2^(e-1) of both signs.
                for m in [0i64, 1, 2, 17, 1000] {
                    let t = (2 * m + 1) << (e - 1);
                    if t <= i32::MAX as i64 {
                        let t = t as i32;
                        assert_eq!(rounding_divide_by_pot(t, e), (m + 1) as i32);
                        assert_eq!(rounding_divide_by_pot(-t, e), -(m as i32) - 1);
                    }
                }
            }
            for _ in 0..cases(5000, 50) {
                let x = r.i32_any() >> r.below(32);
                assert_eq!(rounding_divide_by_pot(x, e), rdbpot_exact(x, e), "{x} {e}");
            }
        }
    }

    #[test]
    fn multiply_by_quantized_multiplier_matches_exact_reference() {
        let mut r = Rng::new(3);
        let mults = [
            0,
            1,
            1 << 30,
            (1 << 30) + 1,
            1518500250,
            i32::MAX - 1,
            i32::MAX,
        ];
        for shift in -31..=31 {
            for &m in &mults {
                for &x in &EDGES {
                    assert_eq!(
                        multiply_by_quantized_multiplier(x, m, shift),
                        mbqm_exact(x, m, shift),
                        "{x} {m} {shift}"
                    );
                }
            }
            for _ in 0..cases(3000, 30) {
                let m = (1 << 30) + (r.next_u64() as i32 & 0x3fff_ffff);
                let x = r.i32_any() >> r.below(32);
                let got = multiply_by_quantized_multiplier(x, m, shift);
                assert_eq!(got, mbqm_exact(x, m, shift), "{x} {m} {shift}");
                // Without saturation (of the left shift or the result), double rounding stays
                // within one unit of the exact product.
                let exact = x as f64 * m as f64 / 2f64.powi(31 + shift);
                let pre = x as f64 * 2f64.powi((-shift).max(0));
                if exact.abs() < 2e9 && pre.abs() < 2f64.powi(31) {
                    assert!(
                        (got as f64 - exact).abs() <= 1.0,
                        "{x} {m} {shift} {got} {exact}"
                    );
                }
            }
        }
        // Saturating left shift.
        assert_eq!(
            multiply_by_quantized_multiplier(i32::MAX, 1 << 30, -4),
            i32::MAX / 2 + 1
        );
        assert_eq!(
            multiply_by_quantized_multiplier(i32::MIN, i32::MAX, -31),
            i32::MIN + 1
        );
    }

    #[test]
    fn quantize_multiplier_round_trips() {
        assert_eq!(quantize_multiplier(0.0), Ok((0, 0)));
        assert_eq!(quantize_multiplier(0.5), Ok((1 << 30, 0)));
        assert_eq!(quantize_multiplier(0.25), Ok((1 << 30, 1)));
        assert_eq!(quantize_multiplier(1.0), Ok((1 << 30, -1)));
        assert_eq!(quantize_multiplier(3.0), Ok((3 << 29, -2)));
        // Rounds up to 2^31: renormalized.
        assert_eq!(quantize_multiplier(1.0 - 1e-12), Ok((1 << 30, -1)));
        assert_eq!(quantize_multiplier(1e-12), Ok((0, 0)));
        assert_eq!(quantize_multiplier(-0.5), Err(KernelError::BadMultiplier));
        assert_eq!(
            quantize_multiplier(f64::NAN),
            Err(KernelError::BadMultiplier)
        );
        assert_eq!(
            quantize_multiplier(f64::INFINITY),
            Err(KernelError::BadMultiplier)
        );
        assert_eq!(
            quantize_multiplier(2f64.powi(31)),
            Err(KernelError::BadMultiplier)
        );
        assert!(quantize_multiplier(2f64.powi(31) * 0.99).is_ok());
        let mut r = Rng::new(4);
        for _ in 0..10_000 {
            let real = 2f64.powf(r.f64_in(-31.0, 30.9));
            let (m, s) = quantize_multiplier(real).unwrap();
            assert!((1 << 30..=i32::MAX).contains(&m), "{real} {m}");
            assert!((-31..=31).contains(&s));
            let back = m as f64 * 2f64.powi(-31 - s);
            assert!(
                ((back - real) / real).abs() <= 2f64.powi(-31),
                "{real} {back}"
            );
        }
    }

    #[test]
    fn requantize_clamps_with_negative_zero_points() {
        let (m, s) = quantize_multiplier(0.1).unwrap();
        for zp in [-128, -100, -1, 0, 5, 127] {
            for acc in [-100_000, -1285, -15, -5, 0, 4, 5, 6, 1285, 100_000] {
                let exact = (acc as f64 * 0.1).round() as i64 + zp as i64;
                let want = exact.clamp(-128, 127) as i8;
                assert_eq!(requantize_i8(acc, m, s, zp, -128), want, "{acc} {zp}");
                let relu = exact.clamp(zp as i64, 127) as i8;
                assert_eq!(requantize_i8(acc, m, s, zp, zp), relu, "{acc} {zp}");
            }
        }
    }

    #[test]
    fn add_quant_matches_float_within_a_step() {
        let mut r = Rng::new(5);
        for _ in 0..300 {
            let s_a = 2f64.powf(r.f64_in(-8.0, 0.0));
            let s_b = 2f64.powf(r.f64_in(-8.0, 0.0));
            let s_o = 2f64.powf(r.f64_in(-7.0, 1.0));
            let (za, zb, zo) = (
                r.i32_in(-128, 127),
                r.i32_in(-128, 127),
                r.i32_in(-128, 127),
            );
            let q = AddQuant::from_scales(s_a, za, s_b, zb, s_o, zo).unwrap();
            for _ in 0..50 {
                let (a, b) = (r.i32_in(-128, 127) as i8, r.i32_in(-128, 127) as i8);
                let real = s_a * (a as i32 - za) as f64 + s_b * (b as i32 - zb) as f64;
                let ideal = (real / s_o + zo as f64).clamp(-128.0, 127.0);
                let got = q.add(a, b) as f64;
                // Input rescale (2^20 headroom), output double rounding: one step.
                assert!((got - ideal).abs() <= 1.0, "{got} {ideal} {q:?} {a} {b}");
            }
        }
        assert_eq!(
            AddQuant::from_scales(0.1, 200, 0.1, 0, 0.1, 0),
            Err(KernelError::BadZeroPoint)
        );
        assert_eq!(
            AddQuant::from_scales(0.0, 0, 0.1, 0, 0.1, 0),
            Err(KernelError::BadMultiplier)
        );
    }
}
