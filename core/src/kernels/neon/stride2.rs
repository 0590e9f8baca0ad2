//! NEON int8 2D conv 3x3, stride 2, padding 1 with few input channels (SLCF-S's `c0`: the
//! RGB image, 3 -> 16), bit-identical to [`reference_i8::conv2d`](super::super::reference_i8::conv2d).
//!
//! Per output row and input channel, the three input rows the row reads are copied once into
//! stack buffers with one zero point in front and zero points behind (the padding reads the
//! zero point: a real zero after `x - zp`). For 8 outputs `ox0..ox0 + 8` of a tap row, the
//! columns `2 ox - 1 + kx` are the even (`kx` 0), odd (`kx` 1) lanes of one `ld2` at padded
//! column `2 ox0`, and the even lanes of one at `2 ox0 + 2` (`kx` 2); each of the 9 taps of
//! each input channel is one widening multiply-accumulate by lane into a block of 8 output
//! channels ([`mla8`]), from the bias; gemmlowp's requantization ([`lanes::requant_v`]).

use super::super::shapes::Geom;
use super::super::ConvI8;
use super::lower_clamp;
use super::{bias_fold_ok, block_params, lanes, mla8, pack_block, MAX_TAPS, NB};

/// Most input channels taken.
const MAX_CIN: usize = 4;
/// Longest padded input row taken.
const ROW: usize = 4096;
/// Outputs per vector.
const V: usize = 8;

/// The conv when the geometry is a 3x3 / stride 2 / padding 1 / dilation 1 image conv with at
/// most [`MAX_CIN`] input channels (lengths and parameters checked by the caller): `false`,
/// with nothing written, otherwise.
pub(super) fn conv(g: &Geom, input: &[i8], p: &ConvI8<'_>, out: &mut [i8]) -> bool {
    let [t, ay, ax] = g.ax;
    let fits =
        |a: &super::super::shapes::Axis| a.k == 3 && a.stride == 2 && a.pad == 1 && a.dil == 1;
    if t.n_in != 1 || t.k != 1 || !fits(&ay) || !fits(&ax) || g.cin == 0 || g.cin > MAX_CIN {
        return false;
    }
    let (cin, cout) = (g.cin, g.cout);
    let (h, w, oh, ow) = (ay.n_in, ax.n_in, ay.n_out, ax.n_out);
    // Padded columns read: up to 2 * (ow rounded up to 8) + 2 + 16.
    let need = 2 * ow.div_ceil(V) * V + 18;
    if need > ROW || w + 1 > ROW || !bias_fold_ok(p, cin * 9) {
        return false;
    }
    if input.len() != cin * h * w || out.len() != cout * oh * ow {
        return false;
    }
    let zp = p.zp_in as i8; // validated by check_conv
    let zpv = lanes::splat8(zp);
    let lo = lower_clamp(p);
    let mut wpk = [[0i16; NB]; MAX_TAPS];
    // Per input channel, the three padded input rows of the current output row.
    let mut rows = [[[zp; ROW]; 3]; MAX_CIN];
    let mut valid = [[false; 3]; MAX_CIN];
    for c0 in (0..cout).step_by(NB) {
        let ncout = NB.min(cout - c0);
        pack_block(p.weights, cin * 9, c0, cout, &mut wpk);
        let (rq, bias) = block_params(p, c0, ncout, lo);
        let rqv = rq.map(|r| lanes::RequantV::new(&r));
        let biasv = bias.map(lanes::splat);
        for oy in 0..oh {
            for (ci, (rc, vc)) in rows.iter_mut().zip(valid.iter_mut()).enumerate().take(cin) {
                for (ky, (r, v)) in rc.iter_mut().zip(vc.iter_mut()).enumerate() {
                    // Input row 2 oy - 1 + ky; outside the image the taps contribute 0.
                    let iy = (2 * oy + ky).wrapping_sub(1);
                    *v = iy < h;
                    if let (true, Some(src), Some(dst)) = (
                        iy < h,
                        input.get((ci * h + iy) * w..(ci * h + iy) * w + w),
                        r.get_mut(1..1 + w),
                    ) {
                        lanes::copy_i8(dst, src);
                    }
                }
            }
            let args = (&rows, &valid, cin, &wpk, biasv, &rqv, zpv);
            for ox0 in (0..ow).step_by(V) {
                let n = V.min(ow - ox0);
                let q = chunk(args, ox0);
                for (c, qc) in q.iter().enumerate().take(ncout) {
                    let off = ((c0 + c) * oh + oy) * ow + ox0;
                    // Whole vectors as one 8-byte store (a copy of a run-time length is a
                    // call of the target's byte-wise memcpy).
                    if n == V {
                        if let Some(Ok(dst)) =
                            out.get_mut(off..off + V).map(<&mut [i8; V]>::try_from)
                        {
                            *dst = *qc;
                        }
                    } else if let (Some(dst), Some(qc)) = (out.get_mut(off..off + n), qc.get(..n)) {
                        dst.copy_from_slice(qc);
                    }
                }
            }
        }
    }
    true
}

/// The padded rows, their validity, the input channels, the packed weights, the bias and
/// requantization vectors of a block, the input zero point.
type Args<'a> = (
    &'a [[[i8; ROW]; 3]; MAX_CIN],
    &'a [[bool; 3]; MAX_CIN],
    usize,
    &'a [[i16; NB]; MAX_TAPS],
    [lanes::A; NB],
    &'a [lanes::RequantV; NB],
    lanes::B,
);

/// The 8 outputs from `ox0` of the block's 8 channels (lanes past the row are garbage).
#[inline(always)]
fn chunk((rows, valid, cin, wpk, biasv, rqv, zpv): Args<'_>, ox0: usize) -> [[i8; V]; NB] {
    let (mut acc_lo, mut acc_hi) = (biasv, biasv);
    for ci in 0..cin {
        for ky in 0..3 {
            if !valid[ci][ky] {
                continue;
            }
            let r = &rows[ci][ky];
            let (Some(Ok(a)), Some(Ok(b))) = (
                r.get(2 * ox0..2 * ox0 + 16).map(<&[i8; 16]>::try_from),
                r.get(2 * ox0 + 2..2 * ox0 + 18).map(<&[i8; 16]>::try_from),
            ) else {
                continue;
            };
            let (e0, o0) = lanes::ld8x2(a);
            let (e2, _) = lanes::ld8x2(b);
            let t = (ci * 3 + ky) * 3;
            for (kx, x) in [e0, o0, e2].into_iter().enumerate() {
                if let Some(wv) = wpk.get(t + kx) {
                    mla8(
                        &mut acc_lo,
                        &mut acc_hi,
                        lanes::x_sub(x, zpv),
                        lanes::w_from(wv),
                    );
                }
            }
        }
    }
    core::array::from_fn(|c| {
        lanes::narrow(
            lanes::requant_v::<true>(acc_lo[c], &rqv[c]),
            lanes::requant_v::<true>(acc_hi[c], &rqv[c]),
        )
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::super::testutil::{cases, too_big_for_miri, Rng, RqVecs};
    use super::super::super::{reference_i8, Conv2dShape};
    use super::*;
    use crate::config::Dims2;

    #[test]
    fn stride2_conv_matches_the_reference() {
        let mut r = Rng::new(914);
        for case in 0..cases(40, 4) {
            let (cin, cout) = (r.usize_in(1, 4), r.usize_in(1, 20));
            let (h, w) = (r.usize_in(1, 12), r.usize_in(1, 70));
            if too_big_for_miri(cin * cout * h * w * 9 / 4) {
                continue;
            }
            let shape = Conv2dShape::new(cin, cout, Dims2 { h, w }, 3, 2, 1, 1).unwrap();
            let input: Vec<i8> = (0..cin * h * w).map(|_| r.next_u64() as i8).collect();
            let weights: Vec<i8> = (0..cin * 9 * cout).map(|_| r.next_u64() as i8).collect();
            let rq = RqVecs::random(&mut r, cout, |r| r.i32_in(-50_000, 50_000), (-3, 14));
            let zp = (r.i32_in(-128, 127), r.i32_in(-128, 127));
            let p = rq.conv(&weights, zp.0, zp.1, case % 2 == 0);
            let o = shape.output();
            let mut want = vec![0i8; cout * o.h * o.w];
            reference_i8::conv2d(&shape, &input, &p, &mut want).unwrap();
            let mut got = vec![0x55i8; want.len()];
            assert!(conv(shape.geom(), &input, &p, &mut got), "case {case}");
            assert_eq!(got, want, "case {case}: {cin}->{cout} {h}x{w}");
            let mut via = vec![0x55i8; want.len()];
            super::super::conv2d_i8(&shape, &input, &p, &mut via).unwrap();
            assert_eq!(via, want, "case {case} through conv2d_i8");
        }
    }
}
