//! The portable lane-by-lane emulation of the lane operations (hosts other than aarch64):
//! the same names and bit-exact semantics as the intrinsics, so the NEON kernels' algorithm
//! is tested on any host.

use super::super::Requant;

/// 8 lanes of i16.
pub type X = [i16; 8];
/// 4 lanes of i32.
pub type A = [i32; 4];

/// `x[j] = bytes[j] - zp`.
#[inline(always)]
pub fn x_from(bytes: &[i8; 8], zp: i8) -> X {
    bytes.map(|b| i16::from(b) - i16::from(zp))
}

/// Loads 8 i16 weights.
#[inline(always)]
pub fn w_from(w: &[i16; 8]) -> X {
    *w
}

/// 8 lanes of i8.
pub type B = [i8; 8];

/// All 8 byte lanes `v`.
#[inline(always)]
pub fn splat8(v: i8) -> B {
    [v; 8]
}

/// Loads 8 bytes.
#[inline(always)]
pub fn ld8(b: &[i8; 8]) -> B {
    *b
}

/// Loads 16 bytes deinterleaved: (even lanes, odd lanes).
#[inline(always)]
pub fn ld8x2(b: &[i8; 16]) -> (B, B) {
    (
        core::array::from_fn(|j| b[2 * j]),
        core::array::from_fn(|j| b[2 * j + 1]),
    )
}

/// `a[n..8]` followed by `b[0..n]` (`vext`), for `n` in `0..=8`.
#[inline(always)]
pub fn ext(a: B, b: B, n: usize) -> B {
    let n = n.min(8);
    core::array::from_fn(|j| if j + n < 8 { a[j + n] } else { b[j + n - 8] })
}

/// `x[j] = b[j] - zp[j]`.
#[inline(always)]
pub fn x_sub(b: B, zp: B) -> X {
    core::array::from_fn(|j| i16::from(b[j]) - i16::from(zp[j]))
}

/// 2 lanes of i64 (class argmax keys).
pub type K = [i64; 2];

/// All lanes `v` (i64).
#[inline(always)]
pub fn splat64(v: i64) -> K {
    [v; 2]
}

/// 16 lanes of i8 (a lookup table of [`tbx`]).
pub type T = [i8; 16];
/// 8 lanes of u8 (table indices).
pub type I = [u8; 8];

/// The table `a ++ b`.
#[inline(always)]
pub fn table(a: B, b: B) -> T {
    core::array::from_fn(|j| if j < 8 { a[j] } else { b[j - 8] })
}

/// Loads a 16-byte table.
#[inline(always)]
pub fn ld16(b: &[i8; 16]) -> T {
    *b
}

/// Loads 8 table indices.
#[inline(always)]
pub fn idx(i: &[u8; 8]) -> I {
    *i
}

/// Lane `j` is `t[i[j]]` when `i[j] < 16`, else `fill[j]`.
#[inline(always)]
pub fn tbx(fill: B, t: T, i: I) -> B {
    core::array::from_fn(|j| t.get(usize::from(i[j])).copied().unwrap_or(fill[j]))
}

/// 32 lanes of i8 (a two-register lookup table of [`tbx2`]).
pub type T2 = [i8; 32];

/// Loads a 32-byte table.
#[inline(always)]
pub fn ld32(b: &[i8; 32]) -> T2 {
    *b
}

/// Lane `j` is `t[i[j]]` when `i[j] < 32`, else `fill[j]`.
#[inline(always)]
pub fn tbx2(fill: B, t: T2, i: I) -> B {
    core::array::from_fn(|j| t.get(usize::from(i[j])).copied().unwrap_or(fill[j]))
}

/// The 8 lanes of `b` (tests).
#[cfg(test)]
pub fn lanes8(b: B) -> [i8; 8] {
    b
}

/// `lo(a) * lo(b)`, 8 widening i8 products.
#[inline(always)]
pub fn smull_lo(a: T, b: T) -> X {
    core::array::from_fn(|j| i16::from(a[j]) * i16::from(b[j]))
}

/// `acc + hi(a) * hi(b)` (wrapping, as `smlal2`).
#[inline(always)]
pub fn smlal_hi(acc: X, a: T, b: T) -> X {
    core::array::from_fn(|j| acc[j].wrapping_add(i16::from(a[8 + j]) * i16::from(b[8 + j])))
}

/// `acc[j] += x[2j] + x[2j + 1]` (wrapping, as `sadalp`).
#[inline(always)]
pub fn sadalp(acc: A, x: X) -> A {
    core::array::from_fn(|j| acc[j].wrapping_add(i32::from(x[2 * j]) + i32::from(x[2 * j + 1])))
}

/// `[a0 + a1, a2 + a3, b0 + b1, b2 + b3]` (wrapping, as `addp`).
#[inline(always)]
pub fn addp(a: A, b: A) -> A {
    [
        a[0].wrapping_add(a[1]),
        a[2].wrapping_add(a[3]),
        b[0].wrapping_add(b[1]),
        b[2].wrapping_add(b[3]),
    ]
}

/// Transposes 2x2 blocks of `bits`-bit elements of the pair (`trn1`, `trn2`): element
/// `2i` of the first result is `a`'s element `2i`, element `2i + 1` is `b`'s element `2i`;
/// the second result takes the odd elements.
#[inline(always)]
pub fn trn(a: B, b: B, bits: u32) -> (B, B) {
    let w = (bits / 8).clamp(1, 4) as usize;
    let pick = |odd: usize| -> B {
        core::array::from_fn(|j| {
            let (e, byte) = (j / w, j % w);
            let src = if e % 2 == 0 { &a } else { &b };
            src[((e & !1) + odd) * w + byte]
        })
    };
    (pick(0), pick(1))
}

/// The 32 x 4 byte transpose `dst[z][c] = src[c * plane + z]`, as the NEON sequence:
/// 4 channels per vector (32-bit lanes), the 4 x 4 byte transposes, then the 32- and
/// 64-bit zips.
///
/// # Safety
///
/// `src + c * plane` must have 4 readable bytes for every `c < 32`.
#[inline(always)]
pub unsafe fn interleave32x4(src: *const i8, plane: usize, dst: &mut [[i8; 32]; 4]) {
    let v: [[i8; 16]; 8] = core::array::from_fn(|g| {
        // SAFETY: byte `j % 4 < 4` of channel `4 g + j / 4 < 32`: the caller guarantees the
        // reads.
        core::array::from_fn(|j| unsafe { *src.add((4 * g + j / 4) * plane + j % 4) })
    });
    // tbl: byte 4 z + c of t[g] is byte 4 c + z of v[g].
    let t: [[i8; 16]; 8] = v.map(|v| core::array::from_fn(|j| v[4 * (j % 4) + j / 4]));
    let s32 = |a: &[i8; 16], i: usize| -> [i8; 4] { core::array::from_fn(|b| a[4 * i + b]) };
    // zip1 / zip2 .4s of (t[2k], t[2k + 1]): p[k] (lanes 0, 1), q[k] (lanes 2, 3).
    let zip4 = |a: &[i8; 16], b: &[i8; 16], h: usize| -> [[i8; 4]; 4] {
        [
            s32(a, 2 * h),
            s32(b, 2 * h),
            s32(a, 2 * h + 1),
            s32(b, 2 * h + 1),
        ]
    };
    let d = dst.as_flattened_mut();
    for (h, zs) in [[0, 1], [2, 3]].iter().enumerate() {
        let pq: [[[i8; 4]; 4]; 4] = core::array::from_fn(|k| zip4(&t[2 * k], &t[2 * k + 1], h));
        for (lo_hi, &z) in zs.iter().enumerate() {
            // zip1 / zip2 .2d of (pq[0], pq[1]) and (pq[2], pq[3]).
            for half in 0..2 {
                let (a, b) = (&pq[2 * half], &pq[2 * half + 1]);
                let lanes = [
                    a[2 * lo_hi],
                    a[2 * lo_hi + 1],
                    b[2 * lo_hi],
                    b[2 * lo_hi + 1],
                ];
                for (l, w) in lanes.iter().enumerate() {
                    for (bi, &x) in w.iter().enumerate() {
                        d[32 * z + 16 * half + 4 * l + bi] = x;
                    }
                }
            }
        }
    }
}

/// The 16 x 8 byte transpose `dst[z][c] = src[c * plane + z]`, as the NEON sequence:
/// `zip1` of the channel pairs, `zip1` / `zip2` of 16-bit elements of pair pairs, then
/// `st4` of 32-bit elements.
///
/// # Safety
///
/// `src + c * plane` must have 8 readable bytes for every `c < 16`.
#[inline(always)]
pub unsafe fn interleave16x8(src: *const i8, plane: usize, dst: &mut [[i8; 16]; 8]) {
    // SAFETY: the caller guarantees the reads.
    let rows: [[i8; 8]; 16] =
        core::array::from_fn(|c| core::array::from_fn(|z| unsafe { *src.add(c * plane + z) }));
    let ch: [&[i8; 8]; 16] = core::array::from_fn(|c| &rows[c]);
    let p: [[i8; 16]; 8] =
        core::array::from_fn(|k| core::array::from_fn(|j| ch[2 * k + j % 2][j / 2]));
    // 16-bit zips: halfword `j` of zip(a, b, h) is halfword `4 h + j / 2` of a or b.
    let q: [[i8; 16]; 8] = core::array::from_fn(|k| {
        let (h, g) = (k / 4, k % 4);
        let (a, b) = (&p[2 * g], &p[2 * g + 1]);
        core::array::from_fn(|j| {
            let (hw, byte) = (j / 2, j % 2);
            let src = if hw % 2 == 0 { a } else { b };
            src[2 * (4 * h + hw / 2) + byte]
        })
    });
    let d = dst.as_flattened_mut();
    for h in 0..2 {
        for i in 0..4 {
            for g in 0..4 {
                for b in 0..4 {
                    d[64 * h + 4 * (4 * i + g) + b] = q[4 * h + g][4 * i + b];
                }
            }
        }
    }
}

/// The 8 x 16 byte transpose `dst[z][c] = src[c * plane + z]`, as the NEON sequence:
/// `zip1` / `zip2` of the channel pairs, then `st4` of 16-bit elements (element `i` of
/// the 4 vectors, in turn).
///
/// # Safety
///
/// `src + c * plane` must have 16 readable bytes for every `c < 8`.
#[inline(always)]
pub unsafe fn interleave8x16(src: *const i8, plane: usize, dst: &mut [[i8; 8]; 16]) {
    // SAFETY: the caller guarantees the reads.
    let rows: [[i8; 16]; 8] =
        core::array::from_fn(|c| core::array::from_fn(|z| unsafe { *src.add(c * plane + z) }));
    let ch: [&[i8; 16]; 8] = core::array::from_fn(|c| &rows[c]);
    let zip = |a: &[i8; 16], b: &[i8; 16], h: usize| -> [i8; 16] {
        core::array::from_fn(|j| {
            if j % 2 == 0 {
                a[8 * h + j / 2]
            } else {
                b[8 * h + j / 2]
            }
        })
    };
    let v: [[i8; 16]; 8] = core::array::from_fn(|k| {
        let (h, p) = (k / 4, k % 4);
        zip(ch[2 * p], ch[2 * p + 1], h)
    });
    let d = dst.as_flattened_mut();
    for g in 0..2 {
        for i in 0..8 {
            for j in 0..4 {
                for b in 0..2 {
                    d[64 * g + 2 * (4 * i + j) + b] = v[4 * g + j][2 * i + b];
                }
            }
        }
    }
}

/// Stores 8 bytes.
#[inline(always)]
pub fn st8(dst: &mut [i8; 8], b: B) {
    *dst = b;
}

/// `hi(a) * hi(b)`, 8 widening i8 products.
#[inline(always)]
pub fn smull_hi(a: T, b: T) -> X {
    core::array::from_fn(|j| i16::from(a[8 + j]) * i16::from(b[8 + j]))
}

/// Bytes 8..16 of `a` followed by bytes 0..8 of `b`.
#[inline(always)]
pub fn ext8(a: T, b: T) -> T {
    core::array::from_fn(|j| if j < 8 { a[8 + j] } else { b[j - 8] })
}

/// Loads `N` consecutive 16-byte vectors.
#[inline(always)]
pub fn ld16n<const N: usize>(s: &[[i8; 16]; N]) -> [T; N] {
    *s
}

/// All lanes `v`.
#[inline(always)]
pub fn splat(v: i32) -> A {
    [v; 4]
}

/// `(lo, hi) += x * w[C]`.
#[inline(always)]
pub fn mla_lane<const C: i32>(lo: &mut A, hi: &mut A, x: X, w: X) {
    let wc = i32::from(w[C as usize]);
    for j in 0..4 {
        lo[j] = lo[j].wrapping_add(i32::from(x[j]) * wc);
        hi[j] = hi[j].wrapping_add(i32::from(x[j + 4]) * wc);
    }
}

/// `vqrdmulhq_s32`: `sat((2 a b + 2^31) >> 32)`.
pub fn qrdmulh(a: i32, b: i32) -> i32 {
    ((2 * i64::from(a) * i64::from(b) + (1 << 31)) >> 32).clamp(i32::MIN.into(), i32::MAX.into())
        as i32
}

/// `vrshlq_s32` by `-e` (`e` in 0..=31): `(x + 2^(e-1)) >> e` without overflow.
pub fn rshr(x: i32, e: i32) -> i32 {
    if e == 0 {
        x
    } else {
        ((i64::from(x) + (1i64 << (e - 1))) >> e) as i32
    }
}

/// As the NEON implementation, lane by lane.
#[inline(always)]
pub fn requant(x: A, r: &Requant) -> A {
    x.map(|v| {
        let v = (i64::from(v) << r.left).clamp(i32::MIN.into(), i32::MAX.into()) as i32;
        let v = qrdmulh(v, r.mult);
        let fixup = (v & -r.right) >> 31;
        let v = rshr(v.saturating_add(fixup), r.right);
        v.max(r.lo_mz).min(r.hi_mz) + r.zp
    })
}

/// The 8 values of `(lo, hi)` as bytes.
#[inline(always)]
pub fn narrow(lo: A, hi: A) -> [i8; 8] {
    let mut out = [0i8; 8];
    for j in 0..4 {
        out[j] = lo[j].clamp(-128, 127) as i8;
        out[j + 4] = hi[j].clamp(-128, 127) as i8;
    }
    out
}

/// `s[start + j * stride]` for `j` in `0..8`; `None` when the last index is outside `s`.
#[inline(always)]
pub fn gather8(s: &[i8], start: usize, stride: usize) -> Option<B> {
    if !super::strided8_fits(s.len(), start, stride) {
        return None;
    }
    Some(core::array::from_fn(|j| {
        s.get(start + j * stride).copied().unwrap_or(0)
    }))
}

/// Writes lane `j` of `v` to `d[start + j * stride]` for `j` in `0..8`; `false` (nothing
/// written) when the last index is outside `d`.
#[inline(always)]
pub fn scatter8(d: &mut [i8], start: usize, stride: usize, v: B) -> bool {
    if !super::strided8_fits(d.len(), start, stride) {
        return false;
    }
    for (j, &x) in v.iter().enumerate() {
        if let Some(o) = d.get_mut(start + j * stride) {
            *o = x;
        }
    }
    true
}

/// `a + b + c - k` in i16 lanes (wrapping, as the vector ops).
#[inline(always)]
pub fn sum3(a: B, b: B, c: B, k: i16) -> X {
    core::array::from_fn(|j| (i16::from(a[j]) + i16::from(b[j]) + i16::from(c[j])).wrapping_sub(k))
}

/// `x * w` widened to i32: (lanes 0-3, lanes 4-7).
#[inline(always)]
pub fn mull_n(x: X, w: i16) -> (A, A) {
    let m = |j: usize| i32::from(x[j]) * i32::from(w);
    ([m(0), m(1), m(2), m(3)], [m(4), m(5), m(6), m(7)])
}

/// The 8 values of `(lo, hi)` as a byte vector (saturating).
#[inline(always)]
pub fn narrow8(lo: A, hi: A) -> B {
    narrow(lo, hi)
}

/// 4 lanes of f32 (the warp map's coordinates).
pub type F = [f32; 4];
/// 4 lanes of u32 (warp map indices and lane masks).
pub type U = [u32; 4];

/// All lanes `v`.
#[inline(always)]
pub fn fsplat(v: f32) -> F {
    [v; 4]
}

/// Loads 4 f32.
#[inline(always)]
pub fn fld(v: &[f32; 4]) -> F {
    *v
}

/// `a * b + c` rounded twice.
#[inline(always)]
pub fn fmul_add(a: F, b: F, c: F) -> F {
    core::array::from_fn(|j| a[j] * b[j] + c[j])
}

/// `a + b`.
#[inline(always)]
pub fn fadd(a: F, b: F) -> F {
    core::array::from_fn(|j| a[j] + b[j])
}

/// `(a - b) / c`.
#[inline(always)]
pub fn fsub_div(a: F, b: F, c: F) -> F {
    core::array::from_fn(|j| (a[j] - b[j]) / c[j])
}

/// All-ones lanes where `0 <= t < dim` (false for NaN), zeros elsewhere.
#[inline(always)]
pub fn in_range(t: F, dim: F) -> U {
    core::array::from_fn(|j| {
        if t[j] >= 0.0 && t[j] < dim[j] {
            u32::MAX
        } else {
            0
        }
    })
}

/// `t` truncated toward zero to u32 (saturating, NaN to 0, as `fcvtzu`).
#[inline(always)]
pub fn to_u32(t: F) -> U {
    t.map(|x| x as u32)
}

/// All lanes `v`.
#[inline(always)]
pub fn usplat(v: u32) -> U {
    [v; 4]
}

/// `a & b`.
#[inline(always)]
pub fn uand(a: U, b: U) -> U {
    core::array::from_fn(|j| a[j] & b[j])
}

/// `a * k + b` (wrapping).
#[inline(always)]
pub fn umul_add(a: U, k: u32, b: U) -> U {
    core::array::from_fn(|j| a[j].wrapping_mul(k).wrapping_add(b[j]))
}

/// `a` where `mask` is all-ones, else `b` (bitwise select).
#[inline(always)]
pub fn select(mask: U, a: U, b: U) -> U {
    core::array::from_fn(|j| (a[j] & mask[j]) | (b[j] & !mask[j]))
}

/// `acc - mask` (wrapping).
#[inline(always)]
pub fn count(acc: U, mask: U) -> U {
    core::array::from_fn(|j| acc[j].wrapping_sub(mask[j]))
}

/// The sum of the 4 lanes (wrapping).
#[inline(always)]
pub fn usum(a: U) -> u32 {
    a.iter().fold(0u32, |s, &x| s.wrapping_add(x))
}

/// Stores 4 u32.
#[inline(always)]
pub fn ust(dst: &mut [u32; 4], v: U) {
    *dst = v;
}

/// The constants of [`requant`], made once before a loop.
#[derive(Clone, Copy)]
pub struct RequantV(Requant);

impl RequantV {
    /// The constants of `r`.
    #[inline(always)]
    pub fn new(r: &Requant) -> RequantV {
        RequantV(*r)
    }
}

/// [`requant`] with the constants of `r`; `LEFT`: apply the left shift.
#[inline(always)]
pub fn requant_v<const LEFT: bool>(x: A, r: &RequantV) -> A {
    let m = mbqm_v::<LEFT>(x, r);
    m.map(|v| v.max(r.0.lo_mz).min(r.0.hi_mz) + r.0.zp)
}

/// `x * mult * 2^-31 * 2^-shift` with gemmlowp's rounding, lane by lane (as the NEON
/// sequence).
#[inline(always)]
pub fn mbqm_v<const LEFT: bool>(x: A, r: &RequantV) -> A {
    let r = &r.0;
    x.map(|v| {
        let left = if LEFT { r.left } else { 0 };
        let v = (i64::from(v) << left).clamp(i32::MIN.into(), i32::MAX.into()) as i32;
        let v = qrdmulh(v, r.mult);
        let fixup = (v & -r.right) >> 31;
        rshr(v.saturating_add(fixup), r.right)
    })
}

/// `(b - zp) << 20` widened to i32: (lanes 0-3, lanes 4-7).
#[inline(always)]
pub fn widen_shl20(b: B, zp: B) -> (A, A) {
    let x = |j: usize| (i32::from(b[j]) - i32::from(zp[j])) << 20;
    ([x(0), x(1), x(2), x(3)], [x(4), x(5), x(6), x(7)])
}

/// `[a0, a0, a1, a1]`, `[a2, a2, a3, a3]`.
#[inline(always)]
pub fn zip_dup(a: A) -> (A, A) {
    ([a[0], a[0], a[1], a[1]], [a[2], a[2], a[3], a[3]])
}

/// `a + b`, saturating.
#[inline(always)]
pub fn qadd(a: A, b: A) -> A {
    core::array::from_fn(|j| a[j].saturating_add(b[j]))
}

/// The 4 bytes `b` in lanes 0-3, zeros above.
#[inline(always)]
pub fn from4(b: &[i8; 4]) -> B {
    [b[0], b[1], b[2], b[3], 0, 0, 0, 0]
}

/// `acc += lo(x) * w[C]` (lanes 0-3 of `x`).
#[inline(always)]
pub fn mla_lo<const C: i32>(acc: &mut A, x: X, w: X) {
    let wc = i32::from(w[C as usize]);
    for j in 0..4 {
        acc[j] = acc[j].wrapping_add(i32::from(x[j]) * wc);
    }
}

/// `acc += hi(x) * w[C]` (lanes 4-7 of `x`).
#[inline(always)]
pub fn mla_hi<const C: i32>(acc: &mut A, x: X, w: X) {
    let wc = i32::from(w[C as usize]);
    for j in 0..4 {
        acc[j] = acc[j].wrapping_add(i32::from(x[j + 4]) * wc);
    }
}

/// The keys `(a[j] * m) << e` of lanes 0-1 and 2-3 (wrapping like the vector shift).
#[inline(always)]
pub fn keys_v(a: A, m: A, e: K) -> (K, K) {
    let k = |x: i32| (i64::from(x) * i64::from(m[0])).wrapping_shl(e[0] as u32);
    ([k(a[0]), k(a[1])], [k(a[2]), k(a[3])])
}

/// `max(a, 0)`.
#[inline(always)]
pub fn relu(a: A) -> A {
    a.map(|x| x.max(0))
}

/// Where `k > best`: `best = k` and `arg = c` (ties keep the earlier class).
#[inline(always)]
pub fn max_arg_v(best: &mut K, arg: &mut K, k: K, c: K) {
    for j in 0..2 {
        if k[j] > best[j] {
            best[j] = k[j];
            arg[j] = c[j];
        }
    }
}

/// The low (`hi` false) or high 4 bytes of `a` followed by those of `b`.
#[inline(always)]
pub fn zip32(a: B, b: B, hi: bool) -> B {
    let o = if hi { 4 } else { 0 };
    core::array::from_fn(|j| if j < 4 { a[o + j] } else { b[o + j - 4] })
}

/// The low byte of each i64 lane of `a0..a3`, in order.
#[inline(always)]
pub fn pack_args(a: [K; 4]) -> [u8; 8] {
    core::array::from_fn(|j| a[j / 2][j % 2] as u8)
}

/// `dst[..n] = src[..n]` for `n` the shorter length.
#[inline(always)]
pub fn copy_bytes(dst: &mut [u8], src: &[u8]) {
    let n = dst.len().min(src.len());
    if let (Some(d), Some(s)) = (dst.get_mut(..n), src.get(..n)) {
        d.copy_from_slice(s);
    }
}
