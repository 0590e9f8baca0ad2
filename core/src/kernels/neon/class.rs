//! NEON int8 class conv (1x1x1) + per-voxel argmax, bit-identical to
//! [`reference_i8::class_argmax`].
//!
//! The accumulators `sum w (x - zp)` of 8 consecutive voxels and a block of 8 classes are
//! built with the conv kernel's widening multiply-accumulate by lane ([`lanes::mla_lane`]),
//! from 0 (exact: `cin * 255 * 128 < 2^31` for the channel counts accepted here). The rest is
//! the reference's arithmetic: the saturating bias add, the optional ReLU, and the comparison
//! of the dequantization-consistent keys `(acc * mult) << (S - shift)` (or of the
//! accumulators when every class shares one positive multiplier), ties to the smallest class;
//! vectorized over the 8 voxels in i64 when every key provably fits, else per voxel in i128.

use super::super::reference_i8::{self, check_class, uniform_multiplier};
use super::super::{check_len, Buffer, ConvI8, KernelError, PointwiseShape};
use super::{lanes, mla8, NB};

/// Voxels per vector.
const V: usize = 8;
/// Most input channels the kernel takes (the stack tables' size).
const MAX_CIN: usize = 64;
/// Most classes the kernel takes.
const MAX_CLASSES: usize = 32;

/// The class argmax; same results and errors as the reference, which it falls back to for
/// shapes outside its tables (more than [`MAX_CIN`] inputs or [`MAX_CLASSES`] classes, a voxel
/// count that is not a multiple of 8).
pub fn class_argmax(
    shape: &PointwiseShape,
    input: &[i8],
    p: &ConvI8<'_>,
    labels: &mut [u8],
) -> Result<(), KernelError> {
    check_class(shape, input, p)?;
    check_len(Buffer::Labels, shape.voxels(), labels.len())?;
    let (cin, cls, vox) = (shape.cin(), shape.cout(), shape.voxels());
    if cin == 0 || cin > MAX_CIN || cls == 0 || cls > MAX_CLASSES || !vox.is_multiple_of(V) {
        return reference_i8::class_argmax(shape, input, p, labels);
    }
    // Packed weights: block b, input channel ci -> the i16 weights of classes 8b..8b+8.
    let blocks = cls.div_ceil(NB);
    let mut wpk = [[[0i16; NB]; MAX_CIN]; MAX_CLASSES / NB];
    for (co, w_co) in p.weights.chunks_exact(cin).enumerate().take(cls) {
        for (ci, &w) in w_co.iter().enumerate() {
            if let Some(slot) = wpk
                .get_mut(co / NB)
                .and_then(|b| b.get_mut(ci))
                .and_then(|v| v.get_mut(co % NB))
            {
                *slot = i16::from(w);
            }
        }
    }
    let uniform = uniform_multiplier(p);
    let s_max = p.shift.iter().copied().max().unwrap_or(0);
    // Per class: its multiplier and the left shift of its key (shifts are validated in
    // -31..=31: e in 0..=62, |key| < 2^124).
    let mut km = [(0i128, 0u32); MAX_CLASSES];
    for (co, k) in km.iter_mut().enumerate().take(cls) {
        let m = p.mult.get(co).copied().unwrap_or(0);
        let e = (s_max - p.shift.get(co).copied().unwrap_or(s_max)) as u32;
        *k = (i128::from(m), e);
    }
    // The keys fit i64 (one multiply and shift on the target instead of 128-bit arithmetic)
    // when every class's largest possible key does: |logit| <= |bias| + 255 sum |w|.
    let keys64 = km
        .iter()
        .zip(p.weights.chunks_exact(cin))
        .zip(p.bias)
        .take(cls)
        .all(|((&(m, e), w), &b)| {
            let bound =
                i128::from(b).abs() + 255 * w.iter().map(|&x| i128::from(x).abs()).sum::<i128>();
            e < 63
                && (bound * m)
                    .checked_shl(e)
                    .is_some_and(|k| k >> e == bound * m && k < 1i128 << 62)
        });
    let km64 = km.map(|(m, e)| (m as i64, e));
    let zp = p.zp_in as i8; // validated to -128..=127 by check_class
    let mut acc = [[0i32; V]; MAX_CLASSES];
    let mut xs = [lanes::x_from(&[0; V], 0); MAX_CIN];
    for (chunk, lab) in labels.chunks_exact_mut(V).enumerate() {
        let v0 = chunk * V;
        for (ci, x) in xs.iter_mut().enumerate().take(cin) {
            let bytes: [i8; V] = input
                .get(ci * vox + v0..ci * vox + v0 + V)
                .and_then(|s| s.try_into().ok())
                .unwrap_or([zp; V]);
            *x = lanes::x_from(&bytes, zp);
        }
        // Vectorized argmax over the 8 voxels when the keys fit i64 (or, with one shared
        // multiplier, on the logits themselves), compared lane by lane, classes in increasing
        // order (ties keep the smaller class, as the reference); else the reference's scalar
        // i128 keys per voxel.
        let vector = uniform || keys64;
        let (mut best, mut arg) = ([lanes::splat64(i64::MIN); 4], [lanes::splat64(0); 4]);
        let (mut best32, mut arg32) = ([lanes::splat(i32::MIN); 2], [lanes::splat(0); 2]);
        for (b, wb) in wpk.iter().enumerate().take(blocks) {
            let mut lo = [lanes::splat(0); NB];
            let mut hi = [lanes::splat(0); NB];
            for (x, w) in xs.iter().zip(wb.iter()).take(cin) {
                mla8(&mut lo, &mut hi, *x, lanes::w_from(w));
            }
            for (k, (&l, &h)) in lo.iter().zip(hi.iter()).enumerate() {
                let co = b * NB + k;
                if co >= cls {
                    break;
                }
                if !vector {
                    if let Some(a) = acc.get_mut(co) {
                        a[..4].copy_from_slice(&lanes::lanes(l));
                        a[4..].copy_from_slice(&lanes::lanes(h));
                    }
                    continue;
                }
                let bias = p.bias.get(co).copied().unwrap_or(0);
                let halves = [
                    lanes::bias_relu(l, bias, p.relu),
                    lanes::bias_relu(h, bias, p.relu),
                ];
                if uniform {
                    for ((bv, av), x) in best32.iter_mut().zip(arg32.iter_mut()).zip(halves) {
                        lanes::max_arg32(bv, av, x, co as i32);
                    }
                } else {
                    let (m, e) = km64[co];
                    for (q, x) in halves.into_iter().enumerate() {
                        let (k0, k1) = lanes::keys(x, m as i32, i64::from(e));
                        if let (Some(b0), Some(a0)) = (best.get_mut(2 * q), arg.get_mut(2 * q)) {
                            lanes::max_arg(b0, a0, k0, co as i64);
                        }
                        if let (Some(b1), Some(a1)) =
                            (best.get_mut(2 * q + 1), arg.get_mut(2 * q + 1))
                        {
                            lanes::max_arg(b1, a1, k1, co as i64);
                        }
                    }
                }
            }
        }
        if vector {
            let mut a8 = [0i64; V];
            if uniform {
                for (q, a) in arg32.iter().enumerate() {
                    for (j, &v) in lanes::lanes(*a).iter().enumerate() {
                        if let Some(d) = a8.get_mut(4 * q + j) {
                            *d = i64::from(v);
                        }
                    }
                }
            } else {
                for (q, a) in arg.iter().enumerate() {
                    for (j, &v) in lanes::lanes64(*a).iter().enumerate() {
                        if let Some(d) = a8.get_mut(2 * q + j) {
                            *d = v;
                        }
                    }
                }
            }
            for (o, &a) in lab.iter_mut().zip(&a8) {
                *o = a as u8;
            }
            continue;
        }
        for (j, out) in lab.iter_mut().enumerate() {
            let logit = |co: usize| -> i32 {
                let a = acc[co][j].saturating_add(p.bias.get(co).copied().unwrap_or(0));
                if p.relu && a < 0 {
                    0
                } else {
                    a
                }
            };
            let key = |co: usize| -> i128 {
                let (m, e) = km[co];
                (i128::from(logit(co)) * m) << e
            };
            let mut arg = 0u8;
            let mut best = key(0);
            for co in 1..cls {
                let k = key(co);
                if k > best {
                    best = k;
                    arg = co as u8;
                }
            }
            *out = arg;
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::super::testutil::{cases, too_big_for_miri, Rng};
    use super::*;

    #[test]
    fn class_argmax_matches_the_reference() {
        let mut r = Rng::new(909);
        for case in 0..cases(60, 6) {
            let cin = r.usize_in(1, 16);
            let cls = r.usize_in(1, 24);
            let vox = 8 * r.usize_in(1, 40);
            if too_big_for_miri(cin * cls * vox) {
                continue;
            }
            let shape = PointwiseShape::new(cin, cls, vox).unwrap();
            let input: Vec<i8> = (0..cin * vox).map(|_| r.next_u64() as i8).collect();
            let weights: Vec<i8> = (0..cin * cls).map(|_| r.next_u64() as i8).collect();
            let bias: Vec<i32> = (0..cls)
                .map(|_| {
                    if case % 7 == 0 {
                        r.i32_any()
                    } else {
                        r.i32_in(-40_000, 40_000)
                    }
                })
                .collect();
            let same = case % 3 == 0;
            let m0 = r.i32_in(1 << 29, i32::MAX);
            let s0 = r.i32_in(-2, 12);
            let mult: Vec<i32> = (0..cls)
                .map(|_| {
                    if same {
                        m0
                    } else {
                        r.i32_in(1 << 29, i32::MAX)
                    }
                })
                .collect();
            let shift: Vec<i32> = (0..cls)
                .map(|_| if same { s0 } else { r.i32_in(-2, 12) })
                .collect();
            let p = ConvI8 {
                weights: &weights,
                bias: &bias,
                mult: &mult,
                shift: &shift,
                zp_in: r.i32_in(-128, 127),
                zp_out: 0,
                relu: case % 2 == 0,
            };
            let mut want = vec![0u8; vox];
            reference_i8::class_argmax(&shape, &input, &p, &mut want).unwrap();
            let mut got = vec![0xAA; vox];
            class_argmax(&shape, &input, &p, &mut got).unwrap();
            assert_eq!(got, want, "case {case}: cin {cin} cls {cls} vox {vox}");
        }
    }

    #[test]
    fn bad_lengths_give_the_reference_errors() {
        let shape = PointwiseShape::new(2, 3, 8).unwrap();
        let (w, b, m, s) = ([1i8; 6], [0i32; 3], [1 << 30; 3], [0i32; 3]);
        let p = ConvI8 {
            weights: &w,
            bias: &b,
            mult: &m,
            shift: &s,
            zp_in: 0,
            zp_out: 0,
            relu: false,
        };
        for (inp, lab) in [(15usize, 8usize), (16, 7)] {
            let input = vec![0i8; inp];
            let mut l1 = vec![0u8; lab];
            let mut l2 = vec![0u8; lab];
            assert_eq!(
                class_argmax(&shape, &input, &p, &mut l1),
                reference_i8::class_argmax(&shape, &input, &p, &mut l2)
            );
        }
    }
}
