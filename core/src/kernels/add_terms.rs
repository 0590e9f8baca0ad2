//! The int8 upsample-add with its two input terms from 256-entry tables: an optimized twin of
//! [`reference_i8::add_upsampled`](super::reference_i8::add_upsampled) for small stacks (the
//! Cortex-M7 kernels; the 64 KiB pair table of `add_lut` does not fit there), safe code.
//!
//! [`AddQuant::add`] rescales each centred, left-shifted input by its own fixed-point
//! multiplier, sums the two terms and requantizes the sum. Each term depends on one int8 value
//! only, so both are tables of 256 entries (2 KiB on the stack) built once per call with the
//! same expressions; each element then costs two lookups and one requantization instead of
//! three fixed-point multiplies. Exact by construction (a test compares every pair).

use super::m7::dsp::FastRq;
use super::requant::{multiply_by_quantized_multiplier, requantize_i8, AddQuant, ADD_LEFT_SHIFT};
use super::upsample::for_each_up_pair;
use super::ConvI8;
use crate::config::Dims3;

/// The input term of one add operand for every int8 value `v` (at index `v as u8`): the
/// left-shifted, rescaled `v - zp` of [`AddQuant::add`].
fn terms(zp: i32, m: i32, s: i32) -> [i32; 256] {
    let mut t = [0i32; 256];
    for v in -128i32..=127 {
        if let Some(e) = t.get_mut(usize::from(v as i8 as u8)) {
            *e = multiply_by_quantized_multiplier((v - zp) << ADD_LEFT_SHIFT, m, s);
        }
    }
    t
}

/// `acc[c][x][y][z] = add(acc[c][x][y][z], src[c][x/2][y/2][z/2])` through the term tables;
/// lengths and `q` checked by the caller (as for the reference kernel).
pub fn add_upsampled(fine: Dims3, acc: &mut [i8], src: &[i8], q: &AddQuant) {
    let ta = terms(q.zp_a, q.mult_a, q.shift_a);
    let tb = terms(q.zp_b, q.mult_b, q.shift_b);
    // The output requantization in the M7 kernels' fast exact form for the usual right
    // shifts (`FastRq`), the reference's otherwise (one loop: code size matters on the M7).
    let p = ConvI8 {
        weights: &[],
        bias: &[0],
        mult: &[q.mult_out],
        shift: &[q.shift_out],
        zp_in: 0,
        zp_out: q.zp_out,
        relu: false,
    };
    let fast = FastRq::new(&p, 0, -128);
    for_each_up_pair(fine, acc, src, |a, s| {
        let t = ta[usize::from(*a as u8)].saturating_add(tb[usize::from(s as u8)]);
        *a = match &fast {
            Some(f) => f.apply(t),
            None => requantize_i8(t, q.mult_out, q.shift_out, q.zp_out, -128),
        };
    });
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::testutil::{cases, Rng};
    use super::super::upsample::coarse_dims;
    use super::*;

    #[test]
    fn every_pair_is_the_scalar_add() {
        let mut r = Rng::new(0x7e4d);
        // 8 fine voxels per coarse one: a fine volume of 256 values and a coarse one of 32.
        let fine = Dims3 { x: 8, y: 4, z: 8 };
        let coarse = coarse_dims(fine);
        for _ in 0..cases(40, 2) {
            let Some(q) = r.add_quant((1e-3, 1.0), (1e-3, 1.0), (1e-3, 1.0)) else {
                continue;
            };
            // Every (a, b) pair of int8 values meets once over the 8 shifts of b.
            for shift in 0..8 {
                let src: Vec<i8> = (0..coarse.len())
                    .map(|i| (((i * 8 + shift) as i32) - 128) as i8)
                    .collect();
                for perm in 0..8usize {
                    let mut acc: Vec<i8> = (0..fine.len())
                        .map(|i| ((i * 37 + perm * 11) % 256) as u8 as i8)
                        .collect();
                    let mut want = acc.clone();
                    for_each_up_pair(fine, &mut want, &src, |a, s| *a = q.add(*a, s));
                    add_upsampled(fine, &mut acc, &src, &q);
                    assert_eq!(acc, want, "{q:?}");
                }
            }
        }
    }
}
