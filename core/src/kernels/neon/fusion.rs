//! NEON int8 concat-by-fusion 1x1x1 conv (`f1`, `f2`), bit-identical to
//! [`reference_i8::fusion1x1`].
//!
//! The conv kernel's scheme on a 1x1x1 tap: 8 consecutive voxels times a block of 8 output
//! channels in 16 accumulators that start at the bias (exact whenever `|bias| + 255 sum |w|`
//! fits i32, else the reference runs), one widening multiply-accumulate by lane per input
//! channel, gemmlowp's requantization ([`lanes::requant`]). The second input is read densely,
//! gathered through the warp map (8 scalar loads; `OUTSIDE` reads the zero point, a real 0), or
//! broadcast (the learned initial state).

use super::super::direct::check_fusion;
use super::super::{reference_i8, ConvI8, FusionInput, FusionShape, KernelError, OUTSIDE};
use super::common::{check_params, lower_clamp};
use super::{bias_fold_ok, block_params, lanes, mla8, pack_block, MAX_TAPS, NB};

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
    check_fusion(shape, a.len(), &b, p.weights.len(), out.len())?;
    check_params(p, shape.cout(), shape.ca() + shape.cb())?;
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
    let cin = ca + cb;
    if cin > MAX_CIN || !vox.is_multiple_of(V) {
        return false;
    }
    if !bias_fold_ok(p, cin) {
        return false;
    }
    let zp = p.zp_in as i8; // validated by check_params
    let lo = lower_clamp(p);
    // A 1x1x1 conv packs like a conv with one tap per input channel.
    let mut wpk = [[0i16; NB]; MAX_TAPS];
    for c0 in (0..cout).step_by(NB) {
        let ncout = NB.min(cout - c0);
        pack_block(p.weights, cin, c0, cout, &mut wpk);
        let (rq, bias) = block_params(p, c0, ncout, lo);
        for v0 in (0..vox).step_by(V) {
            let mut acc_lo = bias.map(lanes::splat);
            let mut acc_hi = bias.map(lanes::splat);
            let dense = |t: &[i8], c: usize| -> [i8; V] {
                t.get(c * vox + v0..c * vox + v0 + V)
                    .and_then(|s| s.try_into().ok())
                    .unwrap_or([zp; V])
            };
            for (ci, w) in wpk.iter().enumerate().take(ca) {
                let x = lanes::x_from(&dense(a, ci), zp);
                mla8(&mut acc_lo, &mut acc_hi, x, lanes::w_from(w));
            }
            // The warp map of the chunk, read once for every channel; when it is one run of
            // consecutive source voxels (a rigid motion mostly keeps z columns together), every
            // channel takes one 8-byte load instead of 8 single ones.
            let mut ms = [OUTSIDE; V];
            let mut run = None;
            if let FusionInput::Gather { map, .. } = b {
                if let Some(m) = map.get(v0..v0 + V) {
                    ms.copy_from_slice(m);
                }
                let m0 = ms[0];
                if m0 != OUTSIDE && ms.iter().zip(0u32..).all(|(&m, k)| m == m0.wrapping_add(k)) {
                    run = Some(m0 as usize);
                }
            }
            for (j, w) in wpk.iter().skip(ca).enumerate().take(cb) {
                let bytes = match b {
                    FusionInput::Dense(t) => dense(t, j),
                    FusionInput::Broadcast(values) => [values.get(j).copied().unwrap_or(zp); V],
                    FusionInput::Gather { src, .. } => match run
                        .and_then(|m0| src.get(j * vox + m0..j * vox + m0 + V))
                        .and_then(|s| s.try_into().ok())
                    {
                        Some(g) => g,
                        None => {
                            let mut g = [zp; V];
                            for (x, &m) in g.iter_mut().zip(&ms) {
                                if m != OUTSIDE {
                                    *x = src.get(j * vox + m as usize).copied().unwrap_or(zp);
                                }
                            }
                            g
                        }
                    },
                };
                let x = lanes::x_from(&bytes, zp);
                mla8(&mut acc_lo, &mut acc_hi, x, lanes::w_from(w));
            }
            // The conv kernel's epilogue, kept inline on purpose: a shared helper taking the
            // offset as a closure made the A53 frame 9 % slower (2.53 -> 2.77 instr/MAC).
            for (c, ((&lo_c, &hi_c), r)) in acc_lo
                .iter()
                .zip(acc_hi.iter())
                .zip(rq.iter())
                .enumerate()
                .take(ncout)
            {
                let q = lanes::narrow(lanes::requant(lo_c, r), lanes::requant(hi_c, r));
                let off = (c0 + c) * vox + v0;
                if let Some(dst) = out.get_mut(off..off + V) {
                    dst.copy_from_slice(&q);
                }
            }
        }
    }
    true
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::super::testutil::{cases, too_big_for_miri, Rng};
    use super::*;

    #[test]
    fn fusion_matches_the_reference_for_every_second_input() {
        let mut r = Rng::new(910);
        for case in 0..cases(60, 6) {
            let (ca, cb) = (r.usize_in(1, 16), r.usize_in(1, 16));
            let cout = r.usize_in(1, 20);
            let vox = 8 * r.usize_in(1, 30);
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
            let bias: Vec<i32> = (0..cout)
                .map(|_| {
                    if case % 9 == 0 {
                        r.i32_any()
                    } else {
                        r.i32_in(-50_000, 50_000)
                    }
                })
                .collect();
            let mult: Vec<i32> = (0..cout).map(|_| r.i32_in(1 << 29, i32::MAX)).collect();
            let shift: Vec<i32> = (0..cout).map(|_| r.i32_in(-3, 14)).collect();
            let p = ConvI8 {
                weights: &weights,
                bias: &bias,
                mult: &mult,
                shift: &shift,
                zp_in: r.i32_in(-128, 127),
                zp_out: r.i32_in(-128, 127),
                relu: case % 2 == 0,
            };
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
}
