//! NEON int8 concat-by-fusion 1x1x1 conv (`f1`, `f2`), bit-identical to
//! [`reference_i8::fusion1x1`].
//!
//! The conv kernel's scheme on a 1x1x1 tap: 8 consecutive voxels times a block of 8 output
//! channels in 16 accumulators that start at the bias (exact whenever `|bias| + 255 sum |w|`
//! fits i32, else the reference runs), one widening multiply-accumulate by lane per input
//! channel, gemmlowp's requantization ([`lanes::requant`]). The second input is read densely,
//! gathered through the warp map (8 scalar loads; `OUTSIDE` reads the zero point, a real 0), or
//! broadcast (the learned initial state).

use super::super::checks::check_fusion_i8;
use super::super::{reference_i8, ConvI8, FusionInput, FusionShape, KernelError, OUTSIDE};
use super::{
    bias_fold_ok, block_params, lanes, lower_clamp, mla8, pack_block, Requant, MAX_TAPS, NB,
};

/// Voxels per vector.
const V: usize = 8;
/// Most input channels (`ca + cb`) the kernel takes.
const MAX_CIN: usize = 128;

/// The fusion conv; same results and errors as the reference, which it falls back to outside
/// its tables (more than [`MAX_CIN`] inputs, a voxel count that is not a multiple of 8, a bias
/// too large to start the accumulators with).
pub fn fusion1x1(
    shape: &FusionShape,
    a: &[i8],
    b: FusionInput<'_, i8>,
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> Result<(), KernelError> {
    check_fusion_i8(shape, a, &b, p, out)?;
    if !run(shape, a, &b, p, out) {
        return reference_i8::fusion1x1(shape, a, b, p, out);
    }
    Ok(())
}

/// The vector path; `false` (nothing written) when the shape or the biases do not fit it.
fn run(
    shape: &FusionShape,
    a: &[i8],
    b: &FusionInput<'_, i8>,
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> bool {
    let (ca, cb, cout, vox) = (shape.ca(), shape.cb(), shape.cout(), shape.voxels());
    run_dims((ca, cb, cout, vox), a, b, p, out)
}

/// A pointwise (1x1, stride 1, no padding) conv of `cin` channels of `vox` pixels to `cout`
/// (the 2D laterals): [`run_dims`] with no second input. Lengths and parameters checked by
/// the caller (`check_conv`); `false` (nothing written) when it does not fit.
pub(super) fn pointwise(
    (cin, cout, vox): (usize, usize, usize),
    input: &[i8],
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> bool {
    if input.len() != cin * vox || out.len() != cout * vox || p.weights.len() != cin * cout {
        return false;
    }
    run_dims((cin, 0, cout, vox), input, &FusionInput::Dense(&[]), p, out)
}

/// The vector path over `(ca, cb, cout, voxels)`; a last chunk of fewer than 8 voxels is
/// loaded through a zero-point-padded copy and stored in part.
fn run_dims(
    (ca, cb, cout, vox): (usize, usize, usize, usize),
    a: &[i8],
    b: &FusionInput<'_, i8>,
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> bool {
    let cin = ca + cb;
    if cin == 0 || cin > MAX_CIN || vox == 0 {
        return false;
    }
    if !bias_fold_ok(p, cin) {
        return false;
    }
    let zp = p.zp_in as i8; // validated by check_fusion_i8
    let lo = lower_clamp(p);
    // A 1x1x1 conv packs like a conv with one tap per input channel.
    let mut wpk = [[0i16; NB]; MAX_TAPS];
    for c0 in (0..cout).step_by(NB) {
        let ncout = NB.min(cout - c0);
        pack_block(p.weights, cin, c0, cout, &mut wpk);
        let (rq, mut bias) = block_params(p, c0, ncout, lo);
        // A broadcast second input adds the same `sum_j w[j] (values[j] - zp)` to every voxel:
        // folded into the bias once (exact: the partial sums are within the fold bound).
        if let FusionInput::Broadcast(values) = b {
            for (j, w) in wpk.iter().skip(ca).enumerate().take(cb) {
                let x = i32::from(values.get(j).copied().unwrap_or(zp)) - i32::from(zp);
                for (bk, &wk) in bias.iter_mut().zip(w.iter()) {
                    *bk += i32::from(wk) * x;
                }
            }
        }
        let blk = Block {
            wpk: &wpk,
            ca,
            cb,
            vox,
            c0,
            ncout,
            zp,
            bias,
            rq,
        };
        if rq.iter().any(|r| r.left != 0) {
            block::<true>(&blk, a, b, out);
        } else {
            block::<false>(&blk, a, b, out);
        }
    }
    true
}

/// One block of output channels `c0..c0 + ncout`: packed weights (`ca` then `cb` vectors),
/// the biases (with a broadcast input folded in) and the requantization.
struct Block<'w> {
    wpk: &'w [[i16; NB]; MAX_TAPS],
    ca: usize,
    cb: usize,
    vox: usize,
    c0: usize,
    ncout: usize,
    zp: i8,
    bias: [i32; NB],
    rq: [Requant; NB],
}

/// The constants of a block's voxel loop, in vectors.
struct Hoisted<'w> {
    zpv: lanes::B,
    zero: lanes::X,
    biasv: [lanes::A; NB],
    rqv: [lanes::RequantV; NB],
    wa: &'w [[i16; NB]],
    wb: &'w [[i16; NB]],
}

/// The voxel loop of one block; `LEFT`: some requantization shifts left. Whole chunks of 8
/// first, then a partial last one (`PART`: its loads go through a zero-point-padded copy;
/// one copy of that code for both `LEFT`, with the left shifts, to keep the firmware within
/// its code budget).
#[inline(always)]
fn block<const LEFT: bool>(k: &Block<'_>, a: &[i8], b: &FusionInput<'_, i8>, out: &mut [i8]) {
    let (ca, cb, vox) = (k.ca, k.cb, k.vox);
    let zpv = lanes::splat8(k.zp);
    let (wa, wrest) = k.wpk.split_at(ca.min(MAX_TAPS));
    let h = Hoisted {
        zpv,
        zero: lanes::x_sub(zpv, zpv),
        biasv: k.bias.map(lanes::splat),
        rqv: k.rq.map(|r| lanes::RequantV::new(&r)),
        wa,
        wb: wrest.get(..cb).unwrap_or(&[]),
    };
    let whole = vox - vox % V;
    for v0 in (0..whole).step_by(V) {
        chunk::<LEFT, false>(k, &h, a, b, out, v0, V);
    }
    if whole < vox {
        chunk::<true, true>(k, &h, a, b, out, whole, vox - whole);
    }
}

/// The `n` voxels from `v0` (8, or fewer with `PART`) of one block.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn chunk<const LEFT: bool, const PART: bool>(
    k: &Block<'_>,
    h: &Hoisted<'_>,
    a: &[i8],
    b: &FusionInput<'_, i8>,
    out: &mut [i8],
    v0: usize,
    n: usize,
) {
    let vox = k.vox;
    let row = |t: &[i8], c: usize| -> lanes::X {
        let base = c * vox + v0;
        if PART {
            let mut g = [k.zp; V];
            if let Some(s) = t.get(base..base + n) {
                if let Some(d) = g.get_mut(..n) {
                    d.copy_from_slice(s);
                }
            }
            return lanes::x_from(&g, k.zp);
        }
        match t
            .get(base..base + V)
            .and_then(|s| <&[i8; V]>::try_from(s).ok())
        {
            Some(r) => lanes::x_sub(lanes::ld8(r), h.zpv),
            None => h.zero,
        }
    };
    let (mut acc_lo, mut acc_hi) = (h.biasv, h.biasv);
    for (ci, w) in h.wa.iter().enumerate() {
        mla8(&mut acc_lo, &mut acc_hi, row(a, ci), lanes::w_from(w));
    }
    match b {
        FusionInput::Dense(t) => {
            for (j, w) in h.wb.iter().enumerate() {
                mla8(&mut acc_lo, &mut acc_hi, row(t, j), lanes::w_from(w));
            }
        }
        // Folded into the bias.
        FusionInput::Broadcast(_) => {}
        FusionInput::Gather { src, map } => {
            // The warp map of the chunk, read once for every channel; when it is one run of
            // consecutive source voxels (a rigid motion mostly keeps z columns together),
            // every channel takes one 8-byte load instead of 8 single ones.
            let mut ms = [OUTSIDE; V];
            if PART {
                if let (Some(m), Some(d)) = (map.get(v0..v0 + n), ms.get_mut(..n)) {
                    d.copy_from_slice(m);
                }
            } else if let Some(m) = map.get(v0..v0 + V) {
                ms.copy_from_slice(m);
            }
            let m0 = ms[0];
            let run = !PART
                && m0 != OUTSIDE
                && ms.iter().zip(0u32..).all(|(&m, i)| m == m0.wrapping_add(i));
            if run {
                let m0 = m0 as usize;
                for (j, w) in h.wb.iter().enumerate() {
                    let x = match src
                        .get(j * vox + m0..j * vox + m0 + V)
                        .and_then(|s| <&[i8; V]>::try_from(s).ok())
                    {
                        Some(r) => lanes::x_sub(lanes::ld8(r), h.zpv),
                        None => h.zero,
                    };
                    mla8(&mut acc_lo, &mut acc_hi, x, lanes::w_from(w));
                }
            } else {
                for (j, w) in h.wb.iter().enumerate() {
                    let mut g = [k.zp; V];
                    for (x, &m) in g.iter_mut().zip(&ms) {
                        if m != OUTSIDE {
                            *x = src.get(j * vox + m as usize).copied().unwrap_or(k.zp);
                        }
                    }
                    mla8(
                        &mut acc_lo,
                        &mut acc_hi,
                        lanes::x_from(&g, k.zp),
                        lanes::w_from(w),
                    );
                }
            }
        }
    }
    for c in 0..NB {
        if c >= k.ncout {
            break;
        }
        let q = lanes::narrow(
            lanes::requant_v::<LEFT>(acc_lo[c], &h.rqv[c]),
            lanes::requant_v::<LEFT>(acc_hi[c], &h.rqv[c]),
        );
        let off = (k.c0 + c) * vox + v0;
        if PART {
            if let (Some(dst), Some(q)) = (out.get_mut(off..off + n), q.get(..n)) {
                dst.copy_from_slice(q);
            }
        } else if let Some(dst) = out.get_mut(off..off + V) {
            dst.copy_from_slice(&q);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::super::testutil::{cases, too_big_for_miri, Rng, RqVecs};
    use super::*;

    #[test]
    fn fusion_matches_the_reference_for_every_second_input() {
        let mut r = Rng::new(910);
        for case in 0..cases(60, 6) {
            let (ca, cb) = (r.usize_in(1, 16), r.usize_in(1, 16));
            let cout = r.usize_in(1, 20);
            // Mostly whole chunks of 8, every third case a partial last one.
            let vox = 8 * r.usize_in(1, 30) - if case % 3 == 0 { r.usize_in(1, 7) } else { 0 };
            if too_big_for_miri((ca + cb) * cout * vox) {
                continue;
            }
            let shape = FusionShape::new(ca, cb, cout, vox).unwrap();
            let a: Vec<i8> = (0..ca * vox).map(|_| r.next_u64() as i8).collect();
            let bt: Vec<i8> = (0..cb * vox).map(|_| r.next_u64() as i8).collect();
            // Random entries, or (every other case) a shifted identity like a rigid warp's,
            // with some runs broken, so both the run and the per-lane path are taken.
            let shift_by = r.below(9) as u32;
            let map: Vec<u32> = (0..vox as u32)
                .map(|v| {
                    if case % 2 == 1 && r.below(10) != 0 {
                        if v + shift_by < vox as u32 {
                            v + shift_by
                        } else {
                            OUTSIDE
                        }
                    } else if r.below(4) == 0 {
                        OUTSIDE
                    } else {
                        r.below(vox as u64) as u32
                    }
                })
                .collect();
            let weights: Vec<i8> = (0..(ca + cb) * cout).map(|_| r.next_u64() as i8).collect();
            let bias = |r: &mut Rng| {
                if case % 9 == 0 {
                    r.i32_any()
                } else {
                    r.i32_in(-50_000, 50_000)
                }
            };
            let rq = RqVecs::random(&mut r, cout, bias, (-3, 14));
            let zp = (r.i32_in(-128, 127), r.i32_in(-128, 127));
            let p = rq.conv(&weights, zp.0, zp.1, case % 2 == 0);
            let inputs = [
                FusionInput::Dense(&bt[..]),
                FusionInput::Gather {
                    src: &bt,
                    map: &map,
                },
                FusionInput::Broadcast(&bt[..cb]),
            ];
            for b in inputs {
                let mut want = vec![0i8; cout * vox];
                reference_i8::fusion1x1(&shape, &a, b, &p, &mut want).unwrap();
                let mut got = vec![0x55i8; cout * vox];
                fusion1x1(&shape, &a, b, &p, &mut got).unwrap();
                assert_eq!(
                    got, want,
                    "case {case}: ca {ca} cb {cb} cout {cout} vox {vox}"
                );
            }
        }
    }

    #[test]
    fn bad_inputs_give_the_reference_errors() {
        let shape = FusionShape::new(1, 1, 1, 8).unwrap();
        let (w, b, m, s) = ([1i8; 2], [0i32; 1], [1 << 30; 1], [0i32; 1]);
        let p = ConvI8 {
            weights: &w,
            bias: &b,
            mult: &m,
            shift: &s,
            zp_in: 0,
            zp_out: 0,
            relu: false,
        };
        let a = [0i8; 8];
        let src = [0i8; 8];
        let bad_map = [0u32, 1, 2, 3, 4, 5, 6, 8];
        let mut o1 = [0i8; 8];
        let mut o2 = [0i8; 8];
        let gather = FusionInput::Gather {
            src: &src,
            map: &bad_map,
        };
        assert_eq!(
            fusion1x1(&shape, &a, gather, &p, &mut o1),
            reference_i8::fusion1x1(&shape, &a, gather, &p, &mut o2)
        );
        assert!(fusion1x1(&shape, &a[..7], FusionInput::Dense(&src), &p, &mut o1).is_err());
    }
    #[test]
    fn pointwise_matches_the_reference_1x1_conv() {
        use super::super::super::Conv2dShape;
        use crate::config::Dims2;
        let mut r = Rng::new(913);
        for case in 0..cases(40, 4) {
            let (cin, cout) = (r.usize_in(1, 32), r.usize_in(1, 20));
            let (h, w) = (r.usize_in(1, 9), r.usize_in(1, 40));
            if too_big_for_miri(cin * cout * h * w) {
                continue;
            }
            let shape = Conv2dShape::new(cin, cout, Dims2 { h, w }, 1, 1, 0, 1).unwrap();
            let input: Vec<i8> = (0..cin * h * w).map(|_| r.next_u64() as i8).collect();
            let weights: Vec<i8> = (0..cin * cout).map(|_| r.next_u64() as i8).collect();
            let rq = RqVecs::random(&mut r, cout, |r| r.i32_in(-50_000, 50_000), (-3, 14));
            let zp = (r.i32_in(-128, 127), r.i32_in(-128, 127));
            let p = rq.conv(&weights, zp.0, zp.1, case % 2 == 0);
            let mut want = vec![0i8; cout * h * w];
            reference_i8::conv2d(&shape, &input, &p, &mut want).unwrap();
            let mut got = vec![0x55i8; cout * h * w];
            assert!(pointwise((cin, cout, h * w), &input, &p, &mut got));
            assert_eq!(got, want, "case {case}: {cin}->{cout} {h}x{w}");
            let mut via = vec![0x55i8; cout * h * w];
            super::super::conv2d_i8(&shape, &input, &p, &mut via).unwrap();
            assert_eq!(via, want, "case {case} through conv2d_i8");
        }
    }
}
