//! Scalar int8 reference kernels with integer-only requantization (`docs/kernels.md`): the
//! engine's int8 path and the bit-exact twin of every optimized int8 kernel.
//!
//! Arithmetic of a conv output of channel `c` (see [`ConvI8`] for the real-valued model):
//!
//! 1. `acc = sum over valid taps of w * (x - zp_in)` in i32. Padding taps are skipped, which is
//!    the same as padding the input with `zp_in` (a real zero). The zero point is **not**
//!    folded here: an optimized kernel may precompute `zp_in * sum(w)` per channel, but must
//!    then correct the border voxels, where fewer taps are valid. With at most
//!    [`super::MAX_I8_TAPS`] taps and zero points in `-128..=127` the sum is below 2^30 in magnitude:
//!    no overflow.
//! 2. `acc = acc.saturating_add(bias[c])`.
//! 3. `q = mbqm(acc, mult[c], shift[c]) + zp_out` ([`super::requant`]), clamped to
//!    `[-128, 127]`, or to `[zp_out, 127]` with ReLU (ReLU is a clamp at the real zero).
//!
//! All results are bit-exact on every target.

use core::ops::Range;

use super::checks::{
    check_add, check_argmax, check_class, check_conv, check_conv_rows, check_fusion_i8,
};
use super::direct::{self, nz, sub_mut, Mac};
use super::requant::{requantize_i8, AddQuant};
use super::rows::{fill_outside, RowWindow};
use super::shapes::{Conv2dShape, Conv3dShape, FusionShape, Geom, PointwiseShape};
use super::upsample::for_each_up_pair;
use super::{check_len, Buffer, ConvI8, FusionInput, KernelError, CHUNK};
use crate::config::Dims3;

/// The int8 arithmetic of the generic loop nests.
struct I8Mac<'a> {
    bias: &'a [i32],
    mult: &'a [i32],
    shift: &'a [i32],
    zp_in: i32,
    zp_out: i32,
    /// Lower clamp: -128, or `zp_out` with ReLU.
    lo: i32,
    /// ReLU requested (used by the class kernels on the integer logits).
    relu: bool,
}

impl<'a> I8Mac<'a> {
    fn new(p: &ConvI8<'a>) -> Self {
        I8Mac {
            bias: p.bias,
            mult: p.mult,
            shift: p.shift,
            zp_in: p.zp_in,
            zp_out: p.zp_out,
            lo: if p.relu { p.zp_out } else { -128 },
            relu: p.relu,
        }
    }
}

impl Mac for I8Mac<'_> {
    type In = i8;
    type W = i8;
    type Acc = i32;
    type Out = i8;

    #[inline(always)]
    fn init(&self, _co: usize) -> i32 {
        0
    }

    #[inline(always)]
    fn axpy(&self, acc: &mut [i32], x: &[i8], stride: usize, w: i8) {
        // |w * (x - zp)| <= 128 * 255 < 2^15: the product is exact in i16 (pmullw / SMULBB
        // class instructions), widened to i32 for the sum.
        let (w, zp) = (w as i16, self.zp_in as i16);
        if stride == 1 {
            for (a, &v) in acc.iter_mut().zip(x) {
                *a += (w * (v as i16 - zp)) as i32;
            }
        } else {
            for (a, &v) in acc.iter_mut().zip(x.iter().step_by(nz(stride))) {
                *a += (w * (v as i16 - zp)) as i32;
            }
        }
    }

    #[inline(always)]
    fn gather_axpy(&self, acc: &mut [i32], src: &[i8], map: &[u32], w: i8) {
        let (w, zp) = (w as i32, self.zp_in);
        for (a, &i) in acc.iter_mut().zip(map) {
            *a += w * src.get(i as usize).map_or(0, |&v| v as i32 - zp);
        }
    }

    #[inline(always)]
    fn axpy_const(&self, acc: &mut [i32], x: i8, w: i8) {
        let p = w as i32 * (x as i32 - self.zp_in);
        for a in acc {
            *a += p;
        }
    }

    #[inline(always)]
    fn store(&self, co: usize, out: &mut [i8], acc: &[i32]) {
        let b = self.bias.get(co).copied().unwrap_or(0);
        let m = self.mult.get(co).copied().unwrap_or(0);
        let s = self.shift.get(co).copied().unwrap_or(0);
        for (o, &a) in out.iter_mut().zip(acc) {
            *o = requantize_i8(a.saturating_add(b), m, s, self.zp_out, self.lo);
        }
    }
}

fn conv(g: &Geom, input: &[i8], p: &ConvI8<'_>, out: &mut [i8]) -> Result<(), KernelError> {
    check_conv(g, input, p, out)?;
    direct::conv(&I8Mac::new(p), g, input, p.weights, out);
    Ok(())
}

/// int8 3D conv over `[cin][x][y][z]` into `[cout][x'][y'][z']`, weights
/// `[cout][cin][kx][ky][kz]` (see the module doc for the arithmetic). A 1x1x1 stride-1
/// unpadded conv takes the per-voxel fast path (same bits).
///
/// Errors: [`KernelError::Len`], [`KernelError::BadZeroPoint`], [`KernelError::BadMultiplier`]
/// (negative), [`KernelError::BadShift`], [`KernelError::TooManyTaps`].
pub fn conv3d(
    shape: &Conv3dShape,
    input: &[i8],
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> Result<(), KernelError> {
    conv(shape.geom(), input, p, out)
}

/// [`conv3d`] computing only the output rows of `rows` and writing `requant(bias[c])` to all
/// others: the same bits as [`conv3d`] when `rows` is [`RowWindow::active`] of this `input`
/// (see [`super::rows`]). A 1x1x1 unpadded conv ignores the window (it computes every row).
///
/// Errors: those of [`conv3d`], then [`KernelError::BadRange`] for a window made for another
/// output size.
pub fn conv3d_rows(
    shape: &Conv3dShape,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &RowWindow,
    out: &mut [i8],
) -> Result<(), KernelError> {
    let g = shape.geom();
    check_conv_rows(g, input, p, rows, out)?;
    if g.is_pointwise() {
        direct::conv(&I8Mac::new(p), g, input, p.weights, out);
    } else {
        direct::conv_generic(&I8Mac::new(p), g, input, p.weights, rows, out);
        fill_outside(g, rows, out);
    }
    Ok(())
}

/// int8 2D conv over `[cin][row][col]`, weights `[cout][cin][kh][kw]`; otherwise as [`conv3d`].
pub fn conv2d(
    shape: &Conv2dShape,
    input: &[i8],
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> Result<(), KernelError> {
    conv(shape.geom(), input, p, out)
}

/// int8 concat-by-fusion 1x1x1 conv (see [`super::reference_f32::fusion1x1`]). Both inputs
/// share one (scale, zero point) `p.zp_in` (`docs/contracts.md`); a gathered
/// [`super::OUTSIDE`] voxel is a real zero, i.e. contributes `w * (zp_in - zp_in) = 0`.
/// Bit-identical to [`conv3d`] 1x1x1 over the materialized concatenation.
///
/// Errors: as [`conv3d`], and [`KernelError::GatherIndex`].
pub fn fusion1x1(
    shape: &FusionShape,
    a: &[i8],
    b: FusionInput<'_, i8>,
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> Result<(), KernelError> {
    check_fusion_i8(shape, a, &b, p, out)?;
    direct::fusion(&I8Mac::new(p), shape, a, b, p.weights, out);
    Ok(())
}

/// int8 in-place fused upsample + add, TFLite Add arithmetic ([`AddQuant`]):
/// `acc[c][x][y][z] = add(acc[c][x][y][z], src[c][x/2][y/2][z/2])`; `acc` enters with
/// `(s_a, zp_a)` and leaves with `(s_out, zp_out)`; `src` has `(s_b, zp_b)`.
///
/// Errors: [`KernelError::Len`] (`Output` for `acc`, `SecondInput` for `src`),
/// [`KernelError::BadShape`], and the parameter errors of [`AddQuant::validate`].
pub fn add_upsampled(
    channels: usize,
    fine: Dims3,
    acc: &mut [i8],
    src: &[i8],
    q: &AddQuant,
) -> Result<(), KernelError> {
    check_add(channels, fine, acc, src, q)?;
    for_each_up_pair(fine, acc, src, |a, s| *a = q.add(*a, s));
    Ok(())
}

/// The integer logits of class `co` for voxels `v0..v0 + acc.len()`: `bias + sum w (x - zp)`
/// (saturating bias add), with ReLU `max(0, .)`.
#[inline(always)]
fn class_acc(
    m: &I8Mac<'_>,
    co: usize,
    v0: usize,
    vox: usize,
    input: &[i8],
    w_co: &[i8],
    acc: &mut [i32],
) {
    direct::pointwise_chunk(m, co, v0, vox, input, w_co, acc);
    let b = m.bias.get(co).copied().unwrap_or(0);
    for a in acc.iter_mut() {
        let v = a.saturating_add(b);
        *a = if m.relu && v < 0 { 0 } else { v };
    }
}

/// int8 class 1x1x1 conv fused with the per-voxel argmax.
///
/// The per-class requantization multipliers differ (per-channel weight scales), so argmax of
/// the requantized int8 logits, or of the raw accumulators, is not the argmax of the real
/// logits. This kernel compares the dequantization-consistent values exactly: the real logit
/// of class `c` is `acc[c] * mult[c] * 2^(-31 - shift[c]) * s_out`, so with
/// `S = max_c shift[c]` the i128 key `(acc[c] * mult[c]) << (S - shift[c])` is the real logit
/// times one positive constant (`|key| < 2^124`: no overflow). Argmax of the keys, ties to the
/// smallest class index. When every class has the same `(mult, shift)` with `mult > 0` the
/// keys order like the accumulators and those are compared directly (same result). `zp_out`
/// is not used (it does not change the order); `p.relu` clamps the logits at 0 first.
///
/// Errors: [`KernelError::TooManyClasses`] above 256 classes, and those of [`conv3d`].
pub fn class_argmax(
    shape: &PointwiseShape,
    input: &[i8],
    p: &ConvI8<'_>,
    labels: &mut [u8],
) -> Result<(), KernelError> {
    check_argmax(shape, input, p, labels)?;
    if uniform_multiplier(p) {
        argmax_uniform(shape, input, p, labels);
    } else {
        argmax_keys(shape, input, p, labels);
    }
    Ok(())
}

/// True when every class shares one positive `(mult, shift)`: the keys then order like the
/// accumulators, which the class argmax compares directly.
pub(crate) fn uniform_multiplier(p: &ConvI8<'_>) -> bool {
    match (p.mult.first(), p.shift.first()) {
        (Some(&m0), Some(&s0)) => {
            m0 > 0 && p.mult.iter().all(|&m| m == m0) && p.shift.iter().all(|&s| s == s0)
        }
        _ => false,
    }
}

/// Argmax on the accumulators (all classes share one positive multiplier).
fn argmax_uniform(shape: &PointwiseShape, input: &[i8], p: &ConvI8<'_>, labels: &mut [u8]) {
    let (cin, vox) = (shape.cin(), shape.voxels());
    let m = I8Mac::new(p);
    let mut acc = [0i32; CHUNK];
    let mut best = [0i32; CHUNK];
    let mut arg = [0u8; CHUNK];
    for (v0, lab) in (0..vox).step_by(CHUNK).zip(labels.chunks_mut(CHUNK)) {
        let n = lab.len();
        let (acc, best, arg) = (&mut acc[..n], &mut best[..n], &mut arg[..n]);
        for (co, w_co) in p.weights.chunks_exact(nz(cin)).enumerate() {
            class_acc(&m, co, v0, vox, input, w_co, acc);
            if co == 0 {
                best.copy_from_slice(acc);
                arg.fill(0);
            } else {
                for ((b, l), &a) in best.iter_mut().zip(arg.iter_mut()).zip(acc.iter()) {
                    if a > *b {
                        *b = a;
                        *l = co as u8;
                    }
                }
            }
        }
        lab.copy_from_slice(arg);
    }
}

/// Argmax on the exact i128 keys (general per-class multipliers).
fn argmax_keys(shape: &PointwiseShape, input: &[i8], p: &ConvI8<'_>, labels: &mut [u8]) {
    let (cin, vox) = (shape.cin(), shape.voxels());
    let m = I8Mac::new(p);
    let s_max = p.shift.iter().copied().max().unwrap_or(0);
    let mut acc = [0i32; CHUNK];
    let mut best = [0i128; CHUNK];
    let mut arg = [0u8; CHUNK];
    for (v0, lab) in (0..vox).step_by(CHUNK).zip(labels.chunks_mut(CHUNK)) {
        let n = lab.len();
        let (acc, best, arg) = (&mut acc[..n], &mut best[..n], &mut arg[..n]);
        for (co, ((w_co, &mult), &shift)) in p
            .weights
            .chunks_exact(nz(cin))
            .zip(p.mult)
            .zip(p.shift)
            .enumerate()
        {
            class_acc(&m, co, v0, vox, input, w_co, acc);
            // Shifts are validated in -31..=31: e in 0..=62.
            let e = (s_max - shift) as u32;
            let key = |a: i32| (a as i128 * mult as i128) << e;
            if co == 0 {
                for (b, &a) in best.iter_mut().zip(acc.iter()) {
                    *b = key(a);
                }
                arg.fill(0);
            } else {
                for ((b, l), &a) in best.iter_mut().zip(arg.iter_mut()).zip(acc.iter()) {
                    let k = key(a);
                    if k > *b {
                        *b = k;
                        *l = co as u8;
                    }
                }
            }
        }
        lab.copy_from_slice(arg);
    }
}

/// The integer logits of the class conv for the voxels `range`, written
/// `[class][v - range.start]`: `bias[c] + sum w (x - zp_in)` (saturating; ReLU: `max(0, .)`),
/// in units of `s_in * s_w[c]` (for tests against the float reference).
///
/// Errors: [`KernelError::BadRange`], [`KernelError::Len`], and those of [`class_argmax`].
pub fn class_logits(
    shape: &PointwiseShape,
    input: &[i8],
    p: &ConvI8<'_>,
    range: Range<usize>,
    logits: &mut [i32],
) -> Result<(), KernelError> {
    check_class(shape, input, p)?;
    let (cin, vox) = (shape.cin(), shape.voxels());
    if range.start > range.end || range.end > vox {
        return Err(KernelError::BadRange);
    }
    let len = range.end - range.start;
    check_len(Buffer::Logits, shape.cout() * len, logits.len())?;
    let m = I8Mac::new(p);
    for (co, w_co) in p.weights.chunks_exact(nz(cin)).enumerate() {
        for v0 in range.clone().step_by(CHUNK) {
            let n = CHUNK.min(range.end - v0);
            let dst = sub_mut(logits, co * len + (v0 - range.start), n);
            class_acc(&m, co, v0, vox, input, w_co, dst);
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests;
