//! The NEON-intrinsic implementation of the lane operations (aarch64): the operations the
//! compiler schedules well as intrinsics, and `asm!` for the loads, stores and transposes it
//! would otherwise split into byte accesses or spill.

use core::arch::aarch64::*;

use super::super::Requant;

/// 8 lanes of i16.
pub type X = int16x8_t;
/// 4 lanes of i32.
pub type A = int32x4_t;

/// `x[j] = bytes[j] - zp` (exact in i16).
#[inline(always)]
pub fn x_from(bytes: &[i8; 8], zp: i8) -> X {
    // SAFETY: register-only NEON operations.
    unsafe { vsubl_s8(ld8(bytes), vdup_n_s8(zp)) }
}

/// Loads 8 i16 weights (one `ld1 .8h`, see [`ld8`]).
#[inline(always)]
pub fn w_from(w: &[i16; 8]) -> X {
    let v: X;
    // SAFETY: `w` is 16 readable bytes, 2-byte aligned as `ld1 .8h` needs; the asm only
    // reads them.
    unsafe {
        core::arch::asm!(
            "ld1 {{{v:v}.8h}}, [{p}]",
            v = out(vreg) v,
            p = in(reg) w.as_ptr(),
            options(pure, readonly, nostack, preserves_flags)
        );
    }
    v
}

/// 8 lanes of i8.
pub type B = int8x8_t;

/// All 8 byte lanes `v`.
#[inline(always)]
pub fn splat8(v: i8) -> B {
    // SAFETY: register-only NEON operation.
    unsafe { vdup_n_s8(v) }
}

/// Loads 8 bytes from any address.
///
/// An explicit `ld1 .8b` (byte elements: no alignment requirement, even with alignment
/// checking on): `aarch64-unknown-none` compiles with `+strict-align`, under which LLVM
/// splits the intrinsics' unaligned vector loads into eight byte loads and shifts.
#[inline(always)]
pub fn ld8(b: &[i8; 8]) -> B {
    let v: B;
    // SAFETY: `b` is 8 readable bytes; the asm only reads them.
    unsafe {
        core::arch::asm!(
            "ld1 {{{v:v}.8b}}, [{p}]",
            v = out(vreg) v,
            p = in(reg) b.as_ptr(),
            options(pure, readonly, nostack, preserves_flags)
        );
    }
    v
}

/// Loads 16 bytes deinterleaved: (even lanes, odd lanes), with one `ld2 .8b` (see
/// [`ld8`]; `ld2` needs two consecutive registers, hence the fixed `v30`/`v31`).
#[inline(always)]
pub fn ld8x2(b: &[i8; 16]) -> (B, B) {
    let (even, odd): (B, B);
    // SAFETY: `b` is 16 readable bytes; the asm only reads them and writes v30/v31, which
    // it declares as outputs.
    unsafe {
        core::arch::asm!(
            "ld2 {{v30.8b, v31.8b}}, [{p}]",
            p = in(reg) b.as_ptr(),
            out("v30") even,
            out("v31") odd,
            options(pure, readonly, nostack, preserves_flags)
        );
    }
    (even, odd)
}

/// `a[n..8]` followed by `b[0..n]` (`vext`), for `n` in `0..=8`.
#[inline(always)]
pub fn ext(a: B, b: B, n: usize) -> B {
    // SAFETY: register-only NEON operations with literal lane counts.
    unsafe {
        match n {
            0 => a,
            1 => vext_s8::<1>(a, b),
            2 => vext_s8::<2>(a, b),
            3 => vext_s8::<3>(a, b),
            4 => vext_s8::<4>(a, b),
            5 => vext_s8::<5>(a, b),
            6 => vext_s8::<6>(a, b),
            7 => vext_s8::<7>(a, b),
            _ => b,
        }
    }
}

/// `x[j] = b[j] - zp[j]` (exact in i16).
#[inline(always)]
pub fn x_sub(b: B, zp: B) -> X {
    // SAFETY: register-only NEON operation.
    unsafe { vsubl_s8(b, zp) }
}

/// 2 lanes of i64 (class argmax keys).
pub type K = int64x2_t;

/// All lanes `v` (i64).
#[inline(always)]
pub fn splat64(v: i64) -> K {
    // SAFETY: register-only NEON operation.
    unsafe { vdupq_n_s64(v) }
}

/// 16 lanes of i8 (a lookup table of [`tbx`]).
pub type T = int8x16_t;
/// 8 lanes of u8 (table indices).
pub type I = uint8x8_t;

/// The table `a ++ b`.
#[inline(always)]
pub fn table(a: B, b: B) -> T {
    // SAFETY: register-only NEON operation.
    unsafe { vcombine_s8(a, b) }
}

/// Loads a 16-byte table from any address (one `ld1 .16b`, see [`ld8`]).
#[inline(always)]
pub fn ld16(b: &[i8; 16]) -> T {
    let v: T;
    // SAFETY: `b` is 16 readable bytes; the asm only reads them.
    unsafe {
        core::arch::asm!(
            "ld1 {{{v:v}.16b}}, [{p}]",
            v = out(vreg) v,
            p = in(reg) b.as_ptr(),
            options(pure, readonly, nostack, preserves_flags)
        );
    }
    v
}

/// Loads 8 table indices.
#[inline(always)]
pub fn idx(i: &[u8; 8]) -> I {
    // SAFETY: `i` is 8 readable bytes (u8 elements need no alignment).
    unsafe { vld1_u8(i.as_ptr()) }
}

/// Lane `j` is `t[i[j]]` when `i[j] < 16`, else `fill[j]` (`tbx`).
#[inline(always)]
pub fn tbx(fill: B, t: T, i: I) -> B {
    // SAFETY: register-only NEON operation.
    unsafe { vqtbx1_s8(fill, t, i) }
}

/// 32 lanes of i8 (a two-register lookup table of [`tbx2`]).
pub type T2 = int8x16x2_t;

/// Loads a 32-byte table from any address (two `ld1 .16b`).
#[inline(always)]
pub fn ld32(b: &[i8; 32]) -> T2 {
    let (lo, hi) = b.split_at(16);
    match (lo.try_into(), hi.try_into()) {
        (Ok(lo), Ok(hi)) => int8x16x2_t(ld16(lo), ld16(hi)),
        // Unreachable (two halves of 16): a zero table.
        _ => int8x16x2_t(ld16(&[0; 16]), ld16(&[0; 16])),
    }
}

/// Lane `j` is `t[i[j]]` when `i[j] < 32`, else `fill[j]` (`tbx` with two table registers).
#[inline(always)]
pub fn tbx2(fill: B, t: T2, i: I) -> B {
    // SAFETY: register-only NEON operation.
    unsafe { vqtbx2_s8(fill, t, i) }
}

/// The 8 lanes of `b` (tests).
#[cfg(test)]
pub fn lanes8(b: B) -> [i8; 8] {
    let mut out = [0i8; 8];
    // SAFETY: `out` is 8 writable bytes.
    unsafe { vst1_s8(out.as_mut_ptr(), b) };
    out
}

/// Transposes 2x2 blocks of `bits`-bit elements of the pair (`trn1`, `trn2`): `bits` is
/// 8, 16 or 32.
#[inline(always)]
pub fn trn(a: B, b: B, bits: u32) -> (B, B) {
    // SAFETY: register-only NEON operations (reinterpretations and transposes).
    unsafe {
        match bits {
            8 => (vtrn1_s8(a, b), vtrn2_s8(a, b)),
            16 => {
                let (a, b) = (vreinterpret_s16_s8(a), vreinterpret_s16_s8(b));
                (
                    vreinterpret_s8_s16(vtrn1_s16(a, b)),
                    vreinterpret_s8_s16(vtrn2_s16(a, b)),
                )
            }
            _ => {
                let (a, b) = (vreinterpret_s32_s8(a), vreinterpret_s32_s8(b));
                (
                    vreinterpret_s8_s32(vtrn1_s32(a, b)),
                    vreinterpret_s8_s32(vtrn2_s32(a, b)),
                )
            }
        }
    }
}

/// The 32 x 4 byte transpose `dst[z][c] = src[c * plane + z]` (32 channel rows of 4
/// values, `plane` bytes apart, into 4 voxels of 32 channels): 32 lane loads of 4 bytes
/// (post-incremented by `plane`), a 4 x 4 byte transpose of each 4 channels (`tbl`), and
/// `zip1`/`zip2` of 32- and 64-bit elements.
///
/// # Safety
///
/// `src + c * plane` must have 4 readable bytes for every `c < 32`.
#[inline(always)]
pub unsafe fn interleave32x4(src: *const i8, plane: usize, dst: &mut [[i8; 32]; 4]) {
    // SAFETY: the caller guarantees the 32 reads; `dst` is 128 writable bytes; the asm
    // touches only them and declares the registers it uses.
    unsafe {
        core::arch::asm!(
            ld1_lanes!(0, 1, 2, 3, 4, 5, 6; 7),
            "ld1 {{v16.16b}}, [{idx}]",
            tbl_each!(0, 1, 2, 3, 4, 5, 6, 7),
            "zip1 v16.4s, v0.4s, v1.4s",
            "zip1 v17.4s, v2.4s, v3.4s",
            "zip1 v18.4s, v4.4s, v5.4s",
            "zip1 v19.4s, v6.4s, v7.4s",
            "zip2 v20.4s, v0.4s, v1.4s",
            "zip2 v21.4s, v2.4s, v3.4s",
            "zip2 v22.4s, v4.4s, v5.4s",
            "zip2 v23.4s, v6.4s, v7.4s",
            "zip1 v24.2d, v16.2d, v17.2d",
            "zip1 v25.2d, v18.2d, v19.2d",
            "zip2 v26.2d, v16.2d, v17.2d",
            "zip2 v27.2d, v18.2d, v19.2d",
            "zip1 v28.2d, v20.2d, v21.2d",
            "zip1 v29.2d, v22.2d, v23.2d",
            "zip2 v30.2d, v20.2d, v21.2d",
            "zip2 v31.2d, v22.2d, v23.2d",
            "st1 {{v24.16b, v25.16b, v26.16b, v27.16b}}, [{d}], #64",
            "st1 {{v28.16b, v29.16b, v30.16b, v31.16b}}, [{d}]",
            p = inout(reg) src => _,
            pl = in(reg) plane,
            idx = in(reg) TRANSPOSE4.as_ptr(),
            d = inout(reg) dst.as_mut_ptr() => _,
            out("v0") _, out("v1") _, out("v2") _, out("v3") _,
            out("v4") _, out("v5") _, out("v6") _, out("v7") _,
            out("v16") _, out("v17") _, out("v18") _, out("v19") _,
            out("v20") _, out("v21") _, out("v22") _, out("v23") _,
            out("v24") _, out("v25") _, out("v26") _, out("v27") _,
            out("v28") _, out("v29") _, out("v30") _, out("v31") _,
            options(nostack, preserves_flags)
        );
    }
}

/// The `tbl` indices of a 4 x 4 byte transpose.
static TRANSPOSE4: [u8; 16] = [0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15];

/// The 16 x 8 byte transpose `dst[z][c] = src[c * plane + z]` (16 channel rows of 8
/// values, `plane` bytes apart, into 8 voxels of 16 channels): 16 loads post-incremented
/// by `plane`, `zip1` of channel pairs, `zip1`/`zip2` of 16-bit elements of pair pairs,
/// then two `st4` of 32-bit elements.
///
/// # Safety
///
/// `src + c * plane` must have 8 readable bytes for every `c < 16`.
#[inline(always)]
pub unsafe fn interleave16x8(src: *const i8, plane: usize, dst: &mut [[i8; 16]; 8]) {
    // SAFETY: the caller guarantees the 16 reads; `dst` is 128 writable bytes; the asm
    // touches only them and declares the registers it uses.
    unsafe {
        core::arch::asm!(
            ld1_rows!("8b"; 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14; 15),
            "zip1 v0.16b, v0.16b, v1.16b",
            "zip1 v2.16b, v2.16b, v3.16b",
            "zip1 v4.16b, v4.16b, v5.16b",
            "zip1 v6.16b, v6.16b, v7.16b",
            "zip1 v8.16b, v8.16b, v9.16b",
            "zip1 v10.16b, v10.16b, v11.16b",
            "zip1 v12.16b, v12.16b, v13.16b",
            "zip1 v14.16b, v14.16b, v15.16b",
            "zip1 v16.8h, v0.8h, v2.8h",
            "zip1 v17.8h, v4.8h, v6.8h",
            "zip1 v18.8h, v8.8h, v10.8h",
            "zip1 v19.8h, v12.8h, v14.8h",
            "zip2 v20.8h, v0.8h, v2.8h",
            "zip2 v21.8h, v4.8h, v6.8h",
            "zip2 v22.8h, v8.8h, v10.8h",
            "zip2 v23.8h, v12.8h, v14.8h",
            "st4 {{v16.4s, v17.4s, v18.4s, v19.4s}}, [{d}], #64",
            "st4 {{v20.4s, v21.4s, v22.4s, v23.4s}}, [{d}]",
            p = inout(reg) src => _,
            pl = in(reg) plane,
            d = inout(reg) dst.as_mut_ptr() => _,
            out("v0") _, out("v1") _, out("v2") _, out("v3") _,
            out("v4") _, out("v5") _, out("v6") _, out("v7") _,
            out("v8") _, out("v9") _, out("v10") _, out("v11") _,
            out("v12") _, out("v13") _, out("v14") _, out("v15") _,
            out("v16") _, out("v17") _, out("v18") _, out("v19") _,
            out("v20") _, out("v21") _, out("v22") _, out("v23") _,
            options(nostack, preserves_flags)
        );
    }
}

/// The 8 x 16 byte transpose `dst[z][c] = src[c * plane + z]` (8 channel rows of 16
/// values, `plane` bytes apart, into 16 voxels of 8 channels): 8 loads post-incremented
/// by `plane`, `zip1`/`zip2` of channel pairs, then two `st4` of 16-bit elements (`st4`
/// interleaves the 4 pair vectors).
///
/// # Safety
///
/// `src + c * plane` must have 16 readable bytes for every `c < 8`.
#[inline(always)]
pub unsafe fn interleave8x16(src: *const i8, plane: usize, dst: &mut [[i8; 8]; 16]) {
    // SAFETY: the caller guarantees the 8 reads; `dst` is 128 writable bytes; the asm
    // touches only them and declares the registers it uses.
    unsafe {
        core::arch::asm!(
            ld1_rows!("16b"; 0, 1, 2, 3, 4, 5, 6; 7),
            "zip1 v16.16b, v0.16b, v1.16b",
            "zip1 v17.16b, v2.16b, v3.16b",
            "zip1 v18.16b, v4.16b, v5.16b",
            "zip1 v19.16b, v6.16b, v7.16b",
            "zip2 v20.16b, v0.16b, v1.16b",
            "zip2 v21.16b, v2.16b, v3.16b",
            "zip2 v22.16b, v4.16b, v5.16b",
            "zip2 v23.16b, v6.16b, v7.16b",
            "st4 {{v16.8h, v17.8h, v18.8h, v19.8h}}, [{d}], #64",
            "st4 {{v20.8h, v21.8h, v22.8h, v23.8h}}, [{d}]",
            p = inout(reg) src => _,
            pl = in(reg) plane,
            d = inout(reg) dst.as_mut_ptr() => _,
            out("v0") _, out("v1") _, out("v2") _, out("v3") _,
            out("v4") _, out("v5") _, out("v6") _, out("v7") _,
            out("v16") _, out("v17") _, out("v18") _, out("v19") _,
            out("v20") _, out("v21") _, out("v22") _, out("v23") _,
            options(nostack, preserves_flags)
        );
    }
}

/// Stores 8 bytes to any address (one `st1 .8b`, see [`ld8`]).
#[inline(always)]
pub fn st8(dst: &mut [i8; 8], b: B) {
    // SAFETY: `dst` is 8 writable bytes; the asm writes only them.
    unsafe {
        core::arch::asm!(
            "st1 {{{v:v}.8b}}, [{p}]",
            v = in(vreg) b,
            p = in(reg) dst.as_mut_ptr(),
            options(nostack, preserves_flags)
        );
    }
}

/// All lanes `v`.
#[inline(always)]
pub fn splat(v: i32) -> A {
    // SAFETY: register-only NEON operation.
    unsafe { vdupq_n_s32(v) }
}

/// `(lo, hi) += x * w[C]` (widening multiply-accumulate by lane `C`).
#[inline(always)]
pub fn mla_lane<const C: i32>(lo: &mut A, hi: &mut A, x: X, w: X) {
    // SAFETY: register-only NEON operations; `C` is in 0..8 (callers use literals).
    unsafe {
        *lo = vmlal_laneq_s16::<C>(*lo, vget_low_s16(x), w);
        *hi = vmlal_high_laneq_s16::<C>(*hi, x, w);
    }
}

/// Requantizes 4 accumulators (see the module doc) to i32 lanes in `[lo, 127]`.
#[inline(always)]
pub fn requant(x: A, r: &Requant) -> A {
    // SAFETY: register-only NEON operations.
    unsafe {
        let x = vqshlq_s32(x, vdupq_n_s32(r.left));
        let x = vqrdmulhq_s32(x, vdupq_n_s32(r.mult));
        let shift = vdupq_n_s32(-r.right);
        let fixup = vshrq_n_s32::<31>(vandq_s32(x, shift));
        let x = vrshlq_s32(vqaddq_s32(x, fixup), shift);
        let x = vminq_s32(vmaxq_s32(x, vdupq_n_s32(r.lo_mz)), vdupq_n_s32(r.hi_mz));
        vaddq_s32(x, vdupq_n_s32(r.zp))
    }
}

/// The 8 values of `(lo, hi)` (in -128..=127) as bytes.
#[inline(always)]
pub fn narrow(lo: A, hi: A) -> [i8; 8] {
    let mut out = [0i8; 8];
    // SAFETY: `out` is 8 writable bytes; the lanes are in i8 range (saturating narrows
    // are exact).
    unsafe {
        let h = vcombine_s16(vqmovn_s32(lo), vqmovn_s32(hi));
        vst1_s8(out.as_mut_ptr(), vqmovn_s16(h));
    }
    out
}

/// `s[start + j * stride]` for `j` in `0..8` (8 lane loads `ld1 {v.b}[j]` with a
/// post-increment by `stride`); `None` when the last index is outside `s`.
#[inline(always)]
pub fn gather8(s: &[i8], start: usize, stride: usize) -> Option<B> {
    if !super::strided8_fits(s.len(), start, stride) {
        return None;
    }
    let v: B;
    // SAFETY: the 8 addresses `start + j * stride` (j < 8) are inside `s` (checked above);
    // the asm only reads them. Every byte of the 8-byte output is written by a lane load.
    unsafe {
        core::arch::asm!(
            "ld1 {{{v:v}.b}}[0], [{p}], {st}",
            "ld1 {{{v:v}.b}}[1], [{p}], {st}",
            "ld1 {{{v:v}.b}}[2], [{p}], {st}",
            "ld1 {{{v:v}.b}}[3], [{p}], {st}",
            "ld1 {{{v:v}.b}}[4], [{p}], {st}",
            "ld1 {{{v:v}.b}}[5], [{p}], {st}",
            "ld1 {{{v:v}.b}}[6], [{p}], {st}",
            "ld1 {{{v:v}.b}}[7], [{p}]",
            v = out(vreg) v,
            p = inout(reg) s.as_ptr().add(start) => _,
            st = in(reg) stride,
            options(pure, readonly, nostack, preserves_flags)
        );
    }
    Some(v)
}

/// Writes lane `j` of `v` to `d[start + j * stride]` for `j` in `0..8` (8 lane stores with
/// a post-increment); `false` (nothing written) when the last index is outside `d`.
#[inline(always)]
pub fn scatter8(d: &mut [i8], start: usize, stride: usize, v: B) -> bool {
    if !super::strided8_fits(d.len(), start, stride) {
        return false;
    }
    // SAFETY: the 8 addresses `start + j * stride` (j < 8) are inside `d` (checked above);
    // the asm writes only them.
    unsafe {
        core::arch::asm!(
            "st1 {{{v:v}.b}}[0], [{p}], {st}",
            "st1 {{{v:v}.b}}[1], [{p}], {st}",
            "st1 {{{v:v}.b}}[2], [{p}], {st}",
            "st1 {{{v:v}.b}}[3], [{p}], {st}",
            "st1 {{{v:v}.b}}[4], [{p}], {st}",
            "st1 {{{v:v}.b}}[5], [{p}], {st}",
            "st1 {{{v:v}.b}}[6], [{p}], {st}",
            "st1 {{{v:v}.b}}[7], [{p}]",
            v = in(vreg) v,
            p = inout(reg) d.as_mut_ptr().add(start) => _,
            st = in(reg) stride,
            options(nostack, preserves_flags)
        );
    }
    true
}

/// `a + b + c - k` in i16 lanes (`saddl`, `saddw`, `sub`; exact).
#[inline(always)]
pub fn sum3(a: B, b: B, c: B, k: i16) -> X {
    // SAFETY: register-only NEON operations.
    unsafe { vsubq_s16(vaddw_s8(vaddl_s8(a, b), c), vdupq_n_s16(k)) }
}

/// `x * w` widened to i32: (lanes 0-3, lanes 4-7) (`smull`, `smull2` by a scalar).
#[inline(always)]
pub fn mull_n(x: X, w: i16) -> (A, A) {
    // SAFETY: register-only NEON operations.
    unsafe { (vmull_n_s16(vget_low_s16(x), w), vmull_high_n_s16(x, w)) }
}

/// The 8 values of `(lo, hi)` (in -128..=127) as a byte vector (saturating narrows,
/// exact).
#[inline(always)]
pub fn narrow8(lo: A, hi: A) -> B {
    // SAFETY: register-only NEON operations.
    unsafe { vqmovn_s16(vcombine_s16(vqmovn_s32(lo), vqmovn_s32(hi))) }
}

/// 4 lanes of f32 (the warp map's coordinates).
pub type F = float32x4_t;
/// 4 lanes of u32 (warp map indices and lane masks).
pub type U = uint32x4_t;

/// All lanes `v`.
#[inline(always)]
pub fn fsplat(v: f32) -> F {
    // SAFETY: register-only NEON operation.
    unsafe { vdupq_n_f32(v) }
}

/// Loads 4 f32.
#[inline(always)]
pub fn fld(v: &[f32; 4]) -> F {
    // SAFETY: `v` is 16 readable bytes.
    unsafe { vld1q_f32(v.as_ptr()) }
}

/// `a * b + c` as two IEEE operations (`fmul`, `fadd`: rounded twice, no fusion).
#[inline(always)]
pub fn fmul_add(a: F, b: F, c: F) -> F {
    // SAFETY: register-only NEON operations.
    unsafe { vaddq_f32(vmulq_f32(a, b), c) }
}

/// `a + b`.
#[inline(always)]
pub fn fadd(a: F, b: F) -> F {
    // SAFETY: register-only NEON operation.
    unsafe { vaddq_f32(a, b) }
}

/// `(a - b) / c` (`fsub`, `fdiv`, IEEE).
#[inline(always)]
pub fn fsub_div(a: F, b: F, c: F) -> F {
    // SAFETY: register-only NEON operations.
    unsafe { vdivq_f32(vsubq_f32(a, b), c) }
}

/// All-ones lanes where `0 <= t < dim` (false for NaN), zeros elsewhere.
#[inline(always)]
pub fn in_range(t: F, dim: F) -> U {
    // SAFETY: register-only NEON operations.
    unsafe { vandq_u32(vcgeq_f32(t, vdupq_n_f32(0.0)), vcltq_f32(t, dim)) }
}

/// `t` truncated toward zero to u32 (`fcvtzu`: saturating, NaN to 0).
#[inline(always)]
pub fn to_u32(t: F) -> U {
    // SAFETY: register-only NEON operation.
    unsafe { vcvtq_u32_f32(t) }
}

/// All lanes `v`.
#[inline(always)]
pub fn usplat(v: u32) -> U {
    // SAFETY: register-only NEON operation.
    unsafe { vdupq_n_u32(v) }
}

/// `a & b`.
#[inline(always)]
pub fn uand(a: U, b: U) -> U {
    // SAFETY: register-only NEON operation.
    unsafe { vandq_u32(a, b) }
}

/// `a * k + b` (wrapping).
#[inline(always)]
pub fn umul_add(a: U, k: u32, b: U) -> U {
    // SAFETY: register-only NEON operation.
    unsafe { vmlaq_u32(b, a, vdupq_n_u32(k)) }
}

/// `a` where `mask` is all-ones, else `b` (`bsl`; masks from [`in_range`]).
#[inline(always)]
pub fn select(mask: U, a: U, b: U) -> U {
    // SAFETY: register-only NEON operation.
    unsafe { vbslq_u32(mask, a, b) }
}

/// `acc - mask` (counts the all-ones lanes of masks, wrapping).
#[inline(always)]
pub fn count(acc: U, mask: U) -> U {
    // SAFETY: register-only NEON operation.
    unsafe { vsubq_u32(acc, mask) }
}

/// The sum of the 4 lanes (wrapping).
#[inline(always)]
pub fn usum(a: U) -> u32 {
    // SAFETY: register-only NEON operation.
    unsafe { vaddvq_u32(a) }
}

/// Stores 4 u32.
#[inline(always)]
pub fn ust(dst: &mut [u32; 4], v: U) {
    // SAFETY: `dst` is 16 writable bytes, 4-byte aligned.
    unsafe { vst1q_u32(dst.as_mut_ptr(), v) }
}

/// The constants of [`requant`] as vectors, made once before a loop.
#[derive(Clone, Copy)]
pub struct RequantV {
    left: A,
    mult: A,
    shift: A,
    lo: A,
    hi: A,
    zp: A,
}

impl RequantV {
    /// The vectors of `r`.
    #[inline(always)]
    pub fn new(r: &Requant) -> RequantV {
        RequantV {
            left: splat(r.left),
            mult: splat(r.mult),
            shift: splat(-r.right),
            lo: splat(r.lo_mz),
            hi: splat(r.hi_mz),
            zp: splat(r.zp),
        }
    }
}

/// [`requant`] with the constants already in vectors; `LEFT`: apply the left shift (a
/// caller without one skips it).
#[inline(always)]
pub fn requant_v<const LEFT: bool>(x: A, r: &RequantV) -> A {
    // SAFETY: register-only NEON operations.
    unsafe {
        let x = if LEFT { vqshlq_s32(x, r.left) } else { x };
        let x = vqrdmulhq_s32(x, r.mult);
        let fixup = vshrq_n_s32::<31>(vandq_s32(x, r.shift));
        let x = vrshlq_s32(vqaddq_s32(x, fixup), r.shift);
        vaddq_s32(vminq_s32(vmaxq_s32(x, r.lo), r.hi), r.zp)
    }
}

/// `x * mult * 2^-31 * 2^-shift` with gemmlowp's rounding: [`requant_v`] without the
/// clamp and the zero point (`multiply_by_quantized_multiplier`, lane by lane).
#[inline(always)]
pub fn mbqm_v<const LEFT: bool>(x: A, r: &RequantV) -> A {
    // SAFETY: register-only NEON operations.
    unsafe {
        let x = if LEFT { vqshlq_s32(x, r.left) } else { x };
        let x = vqrdmulhq_s32(x, r.mult);
        let fixup = vshrq_n_s32::<31>(vandq_s32(x, r.shift));
        vrshlq_s32(vqaddq_s32(x, fixup), r.shift)
    }
}

/// `(b - zp) << 20` widened to i32: (lanes 0-3, lanes 4-7); exact (`|b - zp| <= 255`:
/// `ssubl`, `shl #4` in i16, `sshll #16`).
#[inline(always)]
pub fn widen_shl20(b: B, zp: B) -> (A, A) {
    // SAFETY: register-only NEON operations.
    unsafe {
        let x = vshlq_n_s16::<4>(vsubl_s8(b, zp));
        (
            vshll_n_s16::<16>(vget_low_s16(x)),
            vshll_high_n_s16::<16>(x),
        )
    }
}

/// `[a0, a0, a1, a1]`, `[a2, a2, a3, a3]` (`zip1`, `zip2`).
#[inline(always)]
pub fn zip_dup(a: A) -> (A, A) {
    // SAFETY: register-only NEON operations.
    unsafe { (vzip1q_s32(a, a), vzip2q_s32(a, a)) }
}

/// `a + b`, saturating.
#[inline(always)]
pub fn qadd(a: A, b: A) -> A {
    // SAFETY: register-only NEON operation.
    unsafe { vqaddq_s32(a, b) }
}

/// The 4 bytes `b` in lanes 0-3, zeros above (one 32-bit load).
#[inline(always)]
pub fn from4(b: &[i8; 4]) -> B {
    let w = u32::from_le_bytes(b.map(|x| x as u8));
    // SAFETY: register-only NEON operations.
    unsafe { vreinterpret_s8_u32(vset_lane_u32::<0>(w, vdup_n_u32(0))) }
}

/// `acc += lo(x) * w[C]` (lanes 0-3 of `x`; `smlal` by lane).
#[inline(always)]
pub fn mla_lo<const C: i32>(acc: &mut A, x: X, w: X) {
    // SAFETY: register-only NEON operation; `C` is in 0..8 (callers use literals).
    unsafe { *acc = vmlal_laneq_s16::<C>(*acc, vget_low_s16(x), w) }
}

/// `acc += hi(x) * w[C]` (lanes 4-7 of `x`; `smlal2` by lane).
#[inline(always)]
pub fn mla_hi<const C: i32>(acc: &mut A, x: X, w: X) {
    // SAFETY: register-only NEON operation; `C` is in 0..8 (callers use literals).
    unsafe { *acc = vmlal_high_laneq_s16::<C>(*acc, x, w) }
}

/// The keys `(a[j] * m) << e` of lanes 0-1 and 2-3, `m` and `e` already in vectors
/// (every lane the same; exact when they fit i64).
#[inline(always)]
pub fn keys_v(a: A, m: A, e: K) -> (K, K) {
    // SAFETY: register-only NEON operations.
    unsafe {
        (
            vshlq_s64(vmull_s32(vget_low_s32(a), vget_low_s32(m)), e),
            vshlq_s64(vmull_high_s32(a, m), e),
        )
    }
}

/// `max(a, 0)`.
#[inline(always)]
pub fn relu(a: A) -> A {
    // SAFETY: register-only NEON operation.
    unsafe { vmaxq_s32(a, vdupq_n_s32(0)) }
}

/// Where `k > best`: `best = k` and `arg = c` (ties keep the earlier class), `c` a vector.
#[inline(always)]
pub fn max_arg_v(best: &mut K, arg: &mut K, k: K, c: K) {
    // SAFETY: register-only NEON operations.
    unsafe {
        let gt = vcgtq_s64(k, *best);
        *best = vbslq_s64(gt, k, *best);
        *arg = vbslq_s64(gt, c, *arg);
    }
}

/// The low (`hi` false) or high 4 bytes of `a` followed by those of `b` (`zip1`/`zip2` of
/// 32-bit elements).
#[inline(always)]
pub fn zip32(a: B, b: B, hi: bool) -> B {
    // SAFETY: register-only NEON operations (reinterpretations and zips).
    unsafe {
        let (a, b) = (vreinterpret_s32_s8(a), vreinterpret_s32_s8(b));
        vreinterpret_s8_s32(if hi { vzip2_s32(a, b) } else { vzip1_s32(a, b) })
    }
}

/// The low byte of each i64 lane of `a0..a3`, in order (`xtn` narrows).
#[inline(always)]
pub fn pack_args(a: [K; 4]) -> [u8; 8] {
    // SAFETY: register-only NEON operations.
    let w = unsafe {
        let lo = vcombine_s32(vmovn_s64(a[0]), vmovn_s64(a[1]));
        let hi = vcombine_s32(vmovn_s64(a[2]), vmovn_s64(a[3]));
        let h = vcombine_s16(vmovn_s32(lo), vmovn_s32(hi));
        vget_lane_u64::<0>(vreinterpret_u64_s8(vmovn_s16(h)))
    };
    w.to_le_bytes()
}

/// `dst[..n] = src[..n]` for `n` the shorter length: 32 bytes per `ld1` / `st1` pair
/// (byte elements: any alignment, unlike the target's `memcpy`, which copies misaligned
/// buffers byte by byte), the rest by `copy_from_slice`.
#[inline(always)]
pub fn copy_bytes(dst: &mut [u8], src: &[u8]) {
    let n = dst.len().min(src.len());
    let (Some(d), Some(s)) = (dst.get_mut(..n), src.get(..n)) else {
        return;
    };
    let mut dc = d.chunks_exact_mut(32);
    let mut sc = s.chunks_exact(32);
    for (d32, s32) in (&mut dc).zip(&mut sc) {
        // SAFETY: `s32` and `d32` are 32 readable / writable bytes; the asm reads the
        // first and writes the second only, and declares the two registers it uses.
        unsafe {
            core::arch::asm!(
                "ld1 {{v0.16b, v1.16b}}, [{s}]",
                "st1 {{v0.16b, v1.16b}}, [{d}]",
                s = in(reg) s32.as_ptr(),
                d = in(reg) d32.as_mut_ptr(),
                out("v0") _,
                out("v1") _,
                options(nostack, preserves_flags)
            );
        }
    }
    dc.into_remainder().copy_from_slice(sc.remainder());
}
