//! NEON int8 upsample-add (`E2 += up2(U3)`, `E1 += up2(U2)`), bit-identical to
//! [`reference_i8::add_upsampled`](super::super::reference_i8::add_upsampled).
//!
//! TFLite's add ([`AddQuant::add`]) on 8 fine voxels of a z row at a time: both inputs
//! widened to i32 as `(x - zp) << 20` (exact: `|x - zp| <= 255`), each rescaled by its Q31
//! multiplier and shift ([`lanes::mbqm_v`], gemmlowp's `MultiplyByQuantizedMultiplier`), the
//! 4 coarse terms duplicated pairwise onto the 8 fine lanes (nearest x2 along z), summed with
//! saturation and requantized to int8 ([`lanes::requant_v`]). Rows whose length is not a
//! multiple of 8 take the other paths.

use super::super::direct::{nz, sub};
use super::super::requant::AddQuant;
use super::super::upsample::coarse_dims;
use super::{lanes, Requant};
use crate::config::Dims3;

/// Fine voxels per vector.
const V: usize = 8;

/// The add over `fine` (lengths and `q` checked by the caller): `false`, with nothing written,
/// when the rows are not a multiple of [`V`] long.
pub(super) fn add_upsampled(fine: Dims3, acc: &mut [i8], src: &[i8], q: &AddQuant) -> bool {
    if fine.z == 0 || !fine.z.is_multiple_of(V) {
        return false;
    }
    // The saturating left shifts only where a shift is negative (the adds of SLCF-S have
    // none: both input multipliers are below 1).
    if q.shift_a < 0 || q.shift_b < 0 || q.shift_out < 0 {
        run::<true>(fine, acc, src, q)
    } else {
        run::<false>(fine, acc, src, q)
    }
}

/// The constants of the add, in vectors.
#[derive(Clone, Copy)]
struct Consts {
    ra: lanes::RequantV,
    rb: lanes::RequantV,
    ro: lanes::RequantV,
    za: lanes::B,
    zb: lanes::B,
}

/// [`add_upsampled`]; `LEFT`: apply the left shifts. The two fine rows `y = 2k, 2k + 1` of a
/// coarse row are done together (its terms computed once).
#[inline(always)]
fn run<const LEFT: bool>(fine: Dims3, acc: &mut [i8], src: &[i8], q: &AddQuant) -> bool {
    let c = coarse_dims(fine);
    let (fine_vox, coarse_vox) = (fine.len(), c.len());
    if fine_vox == 0 || coarse_vox == 0 {
        return false;
    }
    let term = |m: i32, s: i32| lanes::RequantV::new(&Requant::new(m, s, 0, -128));
    let k = Consts {
        ra: term(q.mult_a, q.shift_a),
        rb: term(q.mult_b, q.shift_b),
        ro: lanes::RequantV::new(&Requant::new(q.mult_out, q.shift_out, q.zp_out, -128)),
        // Zero points validated to -128..=127.
        za: lanes::splat8(q.zp_a as i8),
        zb: lanes::splat8(q.zp_b as i8),
    };
    let fz = fine.z;
    for (a_c, s_c) in acc
        .chunks_exact_mut(nz(fine_vox))
        .zip(src.chunks_exact(nz(coarse_vox)))
    {
        for (x, a_x) in a_c.chunks_exact_mut(nz(fine.y * fz)).enumerate() {
            let s_x = sub(s_c, (x / 2) * c.y * c.z, c.y * c.z);
            let mut pairs = a_x.chunks_exact_mut(nz(2 * fz));
            for (yc, pair) in (&mut pairs).enumerate() {
                let (r0, r1) = pair.split_at_mut(fz);
                let s_row = sub(s_x, yc * c.z, c.z);
                let chunks = r0
                    .chunks_exact_mut(V)
                    .zip(r1.chunks_exact_mut(V))
                    .zip(s_row.chunks_exact(V / 2));
                for ((a0, a1), s4) in chunks {
                    let Ok(s4) = <&[i8; 4]>::try_from(s4) else {
                        continue;
                    };
                    let tb = b_terms::<LEFT>(s4, &k);
                    if let Ok(a0) = <&mut [i8; V]>::try_from(a0) {
                        add8::<LEFT>(a0, tb, &k);
                    }
                    if let Ok(a1) = <&mut [i8; V]>::try_from(a1) {
                        add8::<LEFT>(a1, tb, &k);
                    }
                }
            }
            // An odd last row.
            let rest = pairs.into_remainder();
            let s_row = sub(s_x, (fine.y / 2) * c.z, c.z);
            for (a0, s4) in rest.chunks_exact_mut(V).zip(s_row.chunks_exact(V / 2)) {
                if let (Ok(a0), Ok(s4)) = (<&mut [i8; V]>::try_from(a0), <&[i8; 4]>::try_from(s4)) {
                    add8::<LEFT>(a0, b_terms::<LEFT>(s4, &k), &k);
                }
            }
        }
    }
    true
}

/// The rescaled terms of 4 coarse values, each duplicated onto its 2 fine lanes.
#[inline(always)]
fn b_terms<const LEFT: bool>(s4: &[i8; 4], k: &Consts) -> (lanes::A, lanes::A) {
    let (b4, _) = lanes::widen_shl20(lanes::from4(s4), k.zb);
    lanes::zip_dup(lanes::mbqm_v::<LEFT>(b4, &k.rb))
}

/// `a8 = add(a8, b)` for 8 fine voxels with the coarse terms `tb`.
#[inline(always)]
fn add8<const LEFT: bool>(a8: &mut [i8; V], tb: (lanes::A, lanes::A), k: &Consts) {
    let (a_lo, a_hi) = lanes::widen_shl20(lanes::ld8(a8), k.za);
    let lo = lanes::qadd(lanes::mbqm_v::<LEFT>(a_lo, &k.ra), tb.0);
    let hi = lanes::qadd(lanes::mbqm_v::<LEFT>(a_hi, &k.ra), tb.1);
    let out = lanes::narrow8(
        lanes::requant_v::<LEFT>(lo, &k.ro),
        lanes::requant_v::<LEFT>(hi, &k.ro),
    );
    lanes::st8(a8, out);
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::super::reference_i8;
    use super::super::super::testutil::{cases, too_big_for_miri, Rng};
    use super::*;

    #[test]
    fn add_matches_the_reference() {
        let mut r = Rng::new(0xadd8);
        for case in 0..cases(60, 6) {
            let fine = Dims3 {
                x: r.usize_in(1, 9),
                y: r.usize_in(1, 9),
                z: 8 * r.usize_in(1, 3),
            };
            let ch = r.usize_in(1, 4);
            if too_big_for_miri(ch * fine.len()) {
                continue;
            }
            // Scale ratios far apart in both directions (left and right shifts).
            let Some(mut q) = r.add_quant((1e-3, 2.0), (1e-3, 2.0), (1e-4, 4.0)) else {
                continue;
            };
            // Every third case, left shifts (the `LEFT` path, saturating large terms).
            if case % 3 == 0 {
                q.shift_a = r.i32_in(-3, 2);
                q.shift_b = r.i32_in(-3, 2);
                q.shift_out = r.i32_in(-6, 12);
                q.validate().unwrap();
            }
            let mut acc = vec![0i8; ch * fine.len()];
            r.fill_i8(&mut acc, -128, 127);
            let mut src = vec![0i8; ch * coarse_dims(fine).len()];
            r.fill_i8(&mut src, -128, 127);
            let mut want = acc.clone();
            reference_i8::add_upsampled(ch, fine, &mut want, &src, &q).unwrap();
            assert!(add_upsampled(fine, &mut acc, &src, &q), "case {case}");
            assert_eq!(acc, want, "case {case}: {fine:?} {q:?}");
        }
    }

    #[test]
    fn pairs_across_the_value_range_match_the_scalar_add() {
        // One channel of 256 x 2 x 16 fine voxels: a and b each take all 256 values.
        let fine = Dims3 {
            x: 256,
            y: 2,
            z: 16,
        };
        let mut r = Rng::new(0xadd9);
        for _ in 0..cases(8, 1) {
            let Some(q) = r.add_quant((1e-3, 1.0), (1e-3, 1.0), (1e-3, 1.0)) else {
                continue;
            };
            let mut acc = vec![0i8; fine.len()];
            let c = coarse_dims(fine);
            let mut src = vec![0i8; c.len()];
            for (i, s) in src.iter_mut().enumerate() {
                let (cx, cz) = (i / (c.y * c.z), i % c.z);
                *s = ((cx * 8 + cz) % 256) as u8 as i8;
            }
            for (i, a) in acc.iter_mut().enumerate() {
                let (x, z) = (i / (fine.y * fine.z), i % fine.z);
                *a = ((x + 97 * z) % 256) as u8 as i8;
            }
            let want: Vec<i8> = acc
                .iter()
                .enumerate()
                .map(|(i, &a)| {
                    let (x, y, z) = (i / (fine.y * fine.z), (i / fine.z) % fine.y, i % fine.z);
                    q.add(a, src[((x / 2) * c.y + y / 2) * c.z + z / 2])
                })
                .collect();
            assert!(add_upsampled(fine, &mut acc, &src, &q));
            assert_eq!(acc, want, "{q:?}");
        }
    }

    #[test]
    fn rows_not_a_multiple_of_8_are_declined() {
        let q = AddQuant::from_scales(0.05, -3, 0.08, 10, 0.1, -7).unwrap();
        let fine = Dims3 { x: 2, y: 2, z: 6 };
        let mut acc = vec![5i8; fine.len()];
        let src = vec![1i8; coarse_dims(fine).len()];
        assert!(!add_upsampled(fine, &mut acc, &src, &q));
        assert!(acc.iter().all(|&v| v == 5));
    }
}
