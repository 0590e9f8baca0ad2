//! NEON int8 class conv (1x1x1) + per-voxel argmax, bit-identical to
//! [`reference_i8::class_argmax`].
//!
//! The reference's arithmetic: logits `bias + sum w (x - zp)` (the bias starts the
//! accumulators where no partial sum can saturate), the optional ReLU, and the comparison of
//! the dequantization-consistent keys `(logit * mult) << (S - shift)`, ties to the smallest
//! class, here in i64 lanes when every key provably fits. The vector path ([`fast`]) takes 8
//! input channels (SLCF-S's `hd`); every other shape or parameter set runs the reference.

use super::super::checks::check_argmax;
use super::super::reference_i8;
use super::super::{ConvI8, KernelError, PointwiseShape};
use super::{bias_fold_ok, lanes, NB};

/// Voxels per vector.
const V: usize = 8;
/// Most input channels the kernel takes (the stack tables' size).
const MAX_CIN: usize = 64;
/// Most classes the kernel takes.
const MAX_CLASSES: usize = 32;

/// The class argmax; same results and errors as the reference, which it runs for everything
/// [`fast`] does not take (more than [`MAX_CIN`] inputs or [`MAX_CLASSES`] classes, a voxel
/// count that is not a multiple of 8, another channel count than 8, keys beyond i64).
pub fn class_argmax(
    shape: &PointwiseShape,
    input: &[i8],
    p: &ConvI8<'_>,
    labels: &mut [u8],
) -> Result<(), KernelError> {
    check_argmax(shape, input, p, labels)?;
    let (cin, cls, vox) = (shape.cin(), shape.cout(), shape.voxels());
    if cin == 0 || cin > MAX_CIN || cls == 0 || cls > MAX_CLASSES || !vox.is_multiple_of(V) {
        return reference_i8::class_argmax(shape, input, p, labels);
    }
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
    if keys64 && fast(shape, input, p, &km64, labels) {
        return Ok(());
    }
    // Other shapes and parameters: the reference (the firmware's code budget has no room
    // for a second vector path; SLCF-S takes the one above).
    reference_i8::class_argmax(shape, input, p, labels)
}

/// Input channels of the fast path (SLCF-S's `hd -> cls`).
const FAST_CIN: usize = 8;

/// Per class: its bias, multiplier and key shift as vectors, and its index.
#[derive(Clone, Copy)]
struct ClassV {
    bias: lanes::A,
    m: lanes::A,
    e: lanes::K,
    c: lanes::K,
}

/// The fast path: 8 input channels, keys that fit i64 and biases that can start the
/// accumulators (`|bias| + 255 sum |w|` fits i32, so the reference's saturating bias add is a
/// plain add). Per 8 voxels the channels are loaded once; per 4 of them the 8 input channels
/// sit in 4 vectors (two channels each); the
/// class blocks of 8 (a last one of 4) accumulate by lane, then the keys and the lane-wise
/// argmax stay in registers. Blocks are padded with copies of the last class: a copy's key
/// equals the original's, so it never wins the strict comparison (and would name the same
/// class). `false` (nothing written) when the shape or parameters do not fit.
fn fast(
    shape: &PointwiseShape,
    input: &[i8],
    p: &ConvI8<'_>,
    km64: &[(i64, u32); MAX_CLASSES],
    labels: &mut [u8],
) -> bool {
    let (cin, cls, vox) = (shape.cin(), shape.cout(), shape.voxels());
    if cin != FAST_CIN || cls == 0 || cls > MAX_CLASSES || !bias_fold_ok(p, cin) {
        return false;
    }
    // Blocks of 8 classes, the last one of 4 when at most 4 are left.
    let full = cls / NB + usize::from(cls % NB > 4);
    let tail = cls % NB != 0 && cls % NB <= 4;
    let zero = ClassV {
        bias: lanes::splat(0),
        m: lanes::splat(0),
        e: lanes::splat64(0),
        c: lanes::splat64(0),
    };
    let mut cv = [zero; MAX_CLASSES];
    let mut wpk = [[[0i16; NB]; FAST_CIN]; MAX_CLASSES / NB];
    for (slot, v) in cv.iter_mut().enumerate() {
        let co = slot.min(cls - 1);
        let (m, e) = km64[co];
        *v = ClassV {
            bias: lanes::splat(p.bias.get(co).copied().unwrap_or(0)),
            m: lanes::splat(m as i32),
            e: lanes::splat64(i64::from(e)),
            c: lanes::splat64(co as i64),
        };
        let w = p.weights.get(co * cin..co * cin + cin).unwrap_or(&[]);
        for (ci, &x) in w.iter().enumerate() {
            if let Some(d) = wpk
                .get_mut(slot / NB)
                .and_then(|b| b.get_mut(ci))
                .and_then(|b| b.get_mut(slot % NB))
            {
                *d = i16::from(x);
            }
        }
    }
    let zp = p.zp_in as i8; // validated to -128..=127 by check_argmax
    let zpv = lanes::splat8(zp);
    let chans: [&[i8]; FAST_CIN] =
        core::array::from_fn(|c| input.get(c * vox..c * vox + vox).unwrap_or(&[]));
    for (chunk, lab) in labels.chunks_exact_mut(V).enumerate() {
        let v0 = chunk * V;
        // 8 voxels of each channel; vector i of a step holds channels 2i and 2i + 1 of 4
        // voxels (voxels 0-3, then 4-7).
        let rows: [lanes::B; FAST_CIN] = core::array::from_fn(|c| {
            match chans[c]
                .get(v0..v0 + V)
                .and_then(|s| <&[i8; V]>::try_from(s).ok())
            {
                Some(r) => lanes::ld8(r),
                None => zpv,
            }
        });
        let half = |hi: bool| -> [lanes::X; FAST_CIN / 2] {
            core::array::from_fn(|i| {
                lanes::x_sub(lanes::zip32(rows[2 * i], rows[2 * i + 1], hi), zpv)
            })
        };
        let (a_lo, a_hi) = (
            step(&half(false), &wpk, &cv, full, tail, p.relu),
            step(&half(true), &wpk, &cv, full, tail, p.relu),
        );
        lab.copy_from_slice(&lanes::pack_args([a_lo[0], a_lo[1], a_hi[0], a_hi[1]]));
    }
    #[cfg(test)]
    FAST_RUNS.fetch_add(1, core::sync::atomic::Ordering::Relaxed);
    true
}

/// Calls of [`fast`] that ran (tests check the path is taken).
#[cfg(test)]
static FAST_RUNS: core::sync::atomic::AtomicUsize = core::sync::atomic::AtomicUsize::new(0);

/// The argmax of 4 voxels over `full` blocks of 8 classes and, with `tail`, one of 4.
#[inline(always)]
fn step(
    xs: &[lanes::X; FAST_CIN / 2],
    wpk: &[[[i16; NB]; FAST_CIN]; MAX_CLASSES / NB],
    cv: &[ClassV; MAX_CLASSES],
    full: usize,
    tail: bool,
    relu: bool,
) -> [lanes::K; 2] {
    let mut best = [lanes::splat64(i64::MIN); 2];
    let mut arg = [lanes::splat64(0); 2];
    for b in 0..full {
        if let (Some(wb), Some(Ok(cb))) = (
            wpk.get(b),
            cv.get(b * NB..b * NB + NB).map(<&[ClassV; NB]>::try_from),
        ) {
            block::<NB>(xs, wb, cb, relu, &mut best, &mut arg);
        }
    }
    if tail {
        if let (Some(wb), Some(Ok(cb))) = (
            wpk.get(full),
            cv.get(full * NB..full * NB + NB)
                .map(<&[ClassV; NB]>::try_from),
        ) {
            block::<4>(xs, wb, cb, relu, &mut best, &mut arg);
        }
    }
    arg
}

/// One block of the first `N` (4 or 8) classes of `cb` for 4 voxels: accumulators from the
/// biases, the products by lane (vector `i` holds channels `2i` and `2i + 1`), and the running
/// argmax `(best, arg)`.
#[inline(always)]
fn block<const N: usize>(
    xs: &[lanes::X; FAST_CIN / 2],
    wb: &[[i16; NB]; FAST_CIN],
    cb: &[ClassV; NB],
    relu: bool,
    best: &mut [lanes::K; 2],
    arg: &mut [lanes::K; 2],
) {
    let mut acc: [lanes::A; NB] = core::array::from_fn(|k| cb[k].bias);
    for (i, x) in xs.iter().enumerate() {
        let (w0, w1) = (lanes::w_from(&wb[2 * i]), lanes::w_from(&wb[2 * i + 1]));
        mla_pair::<N>(&mut acc, *x, w0, w1);
    }
    for (a, v) in acc.iter().zip(cb.iter()).take(N) {
        let a = if relu { lanes::relu(*a) } else { *a };
        let (k0, k1) = lanes::keys_v(a, v.m, v.e);
        let [b0, b1] = best;
        let [g0, g1] = arg;
        lanes::max_arg_v(b0, g0, k0, v.c);
        lanes::max_arg_v(b1, g1, k1, v.c);
    }
}

/// `acc[k] += lo(x) * w0[k] + hi(x) * w1[k]` for the first `N` (4 or 8) classes.
#[inline(always)]
fn mla_pair<const N: usize>(acc: &mut [lanes::A; NB], x: lanes::X, w0: lanes::X, w1: lanes::X) {
    let [a0, a1, a2, a3, a4, a5, a6, a7] = acc;
    lanes::mla_lo::<0>(a0, x, w0);
    lanes::mla_hi::<0>(a0, x, w1);
    lanes::mla_lo::<1>(a1, x, w0);
    lanes::mla_hi::<1>(a1, x, w1);
    lanes::mla_lo::<2>(a2, x, w0);
    lanes::mla_hi::<2>(a2, x, w1);
    lanes::mla_lo::<3>(a3, x, w0);
    lanes::mla_hi::<3>(a3, x, w1);
    if N > 4 {
        lanes::mla_lo::<4>(a4, x, w0);
        lanes::mla_hi::<4>(a4, x, w1);
        lanes::mla_lo::<5>(a5, x, w0);
        lanes::mla_hi::<5>(a5, x, w1);
        lanes::mla_lo::<6>(a6, x, w0);
        lanes::mla_hi::<6>(a6, x, w1);
        lanes::mla_lo::<7>(a7, x, w0);
        lanes::mla_hi::<7>(a7, x, w1);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::super::testutil::{cases, too_big_for_miri, Rng, RqVecs};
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
    #[test]
    fn eight_input_channels_take_the_fast_path_and_match_the_reference() {
        let mut r = Rng::new(911);
        let runs = FAST_RUNS.load(core::sync::atomic::Ordering::Relaxed);
        let mut fast_cases = 0;
        for case in 0..cases(60, 6) {
            let (cin, cls) = (FAST_CIN, r.usize_in(1, 32));
            let vox = 8 * r.usize_in(1, 40);
            let shape = PointwiseShape::new(cin, cls, vox).unwrap();
            let input: Vec<i8> = (0..cin * vox).map(|_| r.next_u64() as i8).collect();
            let weights: Vec<i8> = (0..cin * cls).map(|_| r.next_u64() as i8).collect();
            // Mostly biases that fold; every 9th case one that does not (the general path).
            let bias = |r: &mut Rng| {
                if case % 9 == 0 {
                    r.i32_any()
                } else {
                    r.i32_in(-400_000, 400_000)
                }
            };
            // Mostly shifts whose keys fit i64 (the fast path); every 4th case a wide range.
            let shifts = if case % 4 == 0 { (-2, 12) } else { (5, 9) };
            let rq = RqVecs::random(&mut r, cls, bias, shifts);
            let p = rq.conv(&weights, r.i32_in(-128, 127), 0, case % 2 == 0);
            let mut want = vec![0u8; vox];
            reference_i8::class_argmax(&shape, &input, &p, &mut want).unwrap();
            let mut got = vec![0xAA; vox];
            class_argmax(&shape, &input, &p, &mut got).unwrap();
            assert_eq!(got, want, "case {case}: cls {cls} vox {vox}");
            fast_cases += usize::from(case % 9 != 0 && case % 4 != 0);
        }
        let ran = FAST_RUNS.load(core::sync::atomic::Ordering::Relaxed) - runs;
        assert!(ran >= fast_cases, "{ran} fast runs, {fast_cases} expected");
    }

    #[test]
    fn fast_path_breaks_ties_toward_the_smaller_class() {
        // Every class has the same weights, bias and multiplier: all keys tie, class 0 wins;
        // with the last class's bias raised it wins everywhere.
        let (cin, cls, vox) = (FAST_CIN, 20, 64);
        let shape = PointwiseShape::new(cin, cls, vox).unwrap();
        let mut r = Rng::new(912);
        let input: Vec<i8> = (0..cin * vox).map(|_| r.next_u64() as i8).collect();
        let weights = vec![3i8; cin * cls];
        let (mult, shift) = (vec![1 << 30; cls], vec![2i32; cls]);
        for last in [100, 101] {
            let mut bias = vec![100i32; cls];
            bias[cls - 1] = last;
            let p = ConvI8 {
                weights: &weights,
                bias: &bias,
                mult: &mult,
                shift: &shift,
                zp_in: 5,
                zp_out: 0,
                relu: false,
            };
            let mut got = vec![0xAA; vox];
            class_argmax(&shape, &input, &p, &mut got).unwrap();
            let want = if last == 100 { 0 } else { cls - 1 };
            assert!(got.iter().all(|&l| l as usize == want), "{last}");
        }
    }
}
