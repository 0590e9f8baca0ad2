//! The int8 upsample-add by table lookup: an optimized twin of
//! [`reference_i8::add_upsampled`](super::reference_i8::add_upsampled), safe code.
//!
//! The TFLite-style add of `requant` maps a pair of int8 values to one int8 value through
//! three fixed-point multiplies. With both inputs in 256 values, the whole function is a
//! 256 x 256 table (64 KiB): built once per call with one requantization per entry (the two
//! input terms are 256-entry tables), then each output element is one lookup. For the L1 add
//! of SLCF-S (8 x 262,144 elements) that replaces 3 vector fixed-point multiplies per element.
//! Exact by construction: each entry is computed with the same expressions as
//! [`AddQuant::add`] (a test compares all 65,536 entries).

use super::requant::{multiply_by_quantized_multiplier, requantize_i8, AddQuant, ADD_LEFT_SHIFT};
use super::upsample::for_each_up_pair;
use crate::config::Dims3;

/// Entries of the table: every `(a, b)` pair of int8 values.
pub const LUT_LEN: usize = 1 << 16;

/// Elements below which building the table costs more than it saves.
pub const MIN_ELEMENTS: usize = 4 * LUT_LEN;

/// Table index of the pair `(a, b)`.
#[inline(always)]
fn index(a: i8, b: i8) -> usize {
    (usize::from(a as u8) << 8) | usize::from(b as u8)
}

/// Fills `lut` so that `lut[index(a, b)] == q.add(a, b)` for every pair (`q` validated).
pub fn build(q: &AddQuant, lut: &mut [i8; LUT_LEN]) {
    let term = |x: i32, zp: i32, m: i32, s: i32| {
        multiply_by_quantized_multiplier((x - zp) << ADD_LEFT_SHIFT, m, s)
    };
    let mut tb = [0i32; 256];
    for (b, t) in (-128i32..=127).zip(tb.iter_mut()) {
        *t = term(b, q.zp_b, q.mult_b, q.shift_b);
    }
    for a in -128i32..=127 {
        let ta = term(a, q.zp_a, q.mult_a, q.shift_a);
        for (b, &t) in (-128i32..=127).zip(tb.iter()) {
            if let Some(o) = lut.get_mut(index(a as i8, b as i8)) {
                *o = requantize_i8(
                    ta.saturating_add(t),
                    q.mult_out,
                    q.shift_out,
                    q.zp_out,
                    -128,
                );
            }
        }
    }
}

/// `acc[c][x][y][z] = add(acc[c][x][y][z], src[c][x/2][y/2][z/2])` through `lut` (from
/// [`build`]); lengths checked by the caller (as for the reference kernel).
pub fn add_upsampled(fine: Dims3, acc: &mut [i8], src: &[i8], lut: &[i8; LUT_LEN]) {
    for_each_up_pair(fine, acc, src, |a, s| {
        *a = lut.get(index(*a, s)).copied().unwrap_or(0);
    });
}

/// The table add when `acc` has at least [`MIN_ELEMENTS`] elements (the table, 64 KiB, lives
/// on the stack for the call): `true` when it ran. Lengths and `q` checked by the caller.
pub fn add_if_large(fine: Dims3, acc: &mut [i8], src: &[i8], q: &AddQuant) -> bool {
    if acc.len() < MIN_ELEMENTS {
        return false;
    }
    let mut lut = [0i8; LUT_LEN];
    build(q, &mut lut);
    add_upsampled(fine, acc, src, &lut);
    true
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::testutil::{cases, Rng};
    use super::*;

    #[test]
    fn every_entry_is_the_scalar_add() {
        let mut r = Rng::new(0xadd);
        let mut lut = [0i8; LUT_LEN];
        for _ in 0..cases(40, 2) {
            let Some(q) = r.add_quant((1e-3, 1.0), (1e-3, 1.0), (1e-3, 1.0)) else {
                continue;
            };
            build(&q, &mut lut);
            let step = if cfg!(miri) { 97 } else { 1 };
            for a in (-128i32..=127).step_by(step) {
                for b in (-128i32..=127).step_by(step) {
                    let (a, b) = (a as i8, b as i8);
                    assert_eq!(lut[index(a, b)], q.add(a, b), "{q:?} a {a} b {b}");
                }
            }
        }
    }
}
