//! AVX2 int8 kernels (`vpmaddwd`, 8 lanes of 2 i16 x i16 products): the [`Isa`] of the
//! AVX2 level (the drivers are in `driver.rs`).
//!
//! AVX2 has no exact 8-bit dot product (`vpmaddubsw` saturates its i16 pair sums), so the
//! staged words hold two input channels as i16 `x - zp_in` (the padding is 0, a real zero)
//! and the weights as i16; `vpmaddwd` sums two exact products (`|w (x - zp)| <= 32640`) into
//! i32. The accumulator starts at the bias (exact when `bias_fold_ok` holds; otherwise the
//! caller runs the reference) and needs no zero-point correction.
//!
//! Every function here that uses AVX2 is a `#[target_feature]` function, called only through
//! an [`Avx2`] token, which exists only when [`super::detect`] reports AVX2.

use core::arch::x86_64::*;

use super::super::requant::ADD_LEFT_SHIFT;
use super::super::simd::Requant;
use super::super::upsample::coarse_dims;
use super::super::ConvI8;
use super::detect;
use super::driver::{forward_isa, AddConsts, Block, Isa, Unit, PW_CHUNK, PW_WORDS};
use super::plan::{RowPacking, TilePlan, NB};
use crate::config::Dims3;

/// Lanes of one vector.
const L: usize = 8;

/// The AVX2 level; a value exists only when the CPU (and OS) support AVX2.
#[derive(Clone, Copy, Debug)]
pub(super) struct Avx2(());

impl Avx2 {
    /// The token, if this CPU supports AVX2.
    pub fn new() -> Option<Self> {
        detect::has(detect::AVX2).then_some(Avx2(()))
    }
}

impl Isa for Avx2 {
    const LANES: usize = L;
    const CHANS_PER_WORD: usize = 2;
    const PACKING: RowPacking = RowPacking::Halves;
    const MAX_ROW: usize = usize::MAX;

    fn word(ws: &[i8; 4]) -> u32 {
        u32::from(ws[0] as i16 as u16) | (u32::from(ws[1] as i16 as u16) << 16)
    }

    fn zp_fold(_zp_in: i32) -> i64 {
        0
    }

    forward_isa!(interleave_i16, [0, 1]);
}

/// `requant::multiply_by_quantized_multiplier` on 8 lanes (see `vnni::mbqm16`).
#[inline]
#[target_feature(enable = "avx2")]
fn mbqm8<const LEFT: bool>(x: __m256i, r: &Requant) -> __m256i {
    let mut x = x;
    if LEFT {
        let hi = _mm256_cmpgt_epi32(x, _mm256_set1_epi32(r.hi_lim));
        let lo = _mm256_cmpgt_epi32(_mm256_set1_epi32(r.lo_lim), x);
        x = _mm256_sllv_epi32(x, _mm256_set1_epi32(r.left));
        x = _mm256_blendv_epi8(x, _mm256_set1_epi32(i32::MAX), hi);
        x = _mm256_blendv_epi8(x, _mm256_set1_epi32(i32::MIN), lo);
    }
    let m = _mm256_set1_epi32(r.mult);
    let nudge = _mm256_set1_epi64x(1 << 30);
    // (x m + 2^30) >> 31 per lane in 64 bits; only bits 31..62 are kept, so logical shifts
    // give the arithmetic result.
    let pe = _mm256_add_epi64(_mm256_mul_epi32(x, m), nudge);
    let po = _mm256_add_epi64(_mm256_mul_epi32(_mm256_srli_epi64::<32>(x), m), nudge);
    let t =
        _mm256_blend_epi32::<0b1010_1010>(_mm256_srli_epi64::<31>(pe), _mm256_slli_epi64::<1>(po));
    let rem = _mm256_and_si256(t, _mm256_set1_epi32(r.mask));
    let thr = _mm256_add_epi32(_mm256_set1_epi32(r.half), _mm256_srli_epi32::<31>(t));
    let q = _mm256_srav_epi32(t, _mm256_set1_epi32(r.right));
    // cmpgt is all ones (-1) where the remainder rounds up.
    _mm256_sub_epi32(q, _mm256_cmpgt_epi32(rem, thr))
}

/// [`mbqm8`], zero point and clamp (see `vnni::requant16`).
#[inline]
#[target_feature(enable = "avx2")]
fn requant8<const LEFT: bool>(x: __m256i, r: &Requant) -> __m256i {
    let q = mbqm8::<LEFT>(x, r);
    let q = _mm256_min_epi32(
        _mm256_max_epi32(q, _mm256_set1_epi32(r.lo_mz)),
        _mm256_set1_epi32(r.hi_mz),
    );
    _mm256_add_epi32(q, _mm256_set1_epi32(r.zp))
}

/// Stores the first `n` (<= 8) of the 8 lanes of `q` (values in -128..=127) as bytes at
/// `out[off..off + n]`; does nothing if that range is not inside `out`.
#[inline]
#[target_feature(enable = "avx2")]
fn store_bytes(q: __m256i, out: &mut [i8], off: usize, n: usize) {
    let Some(dst) = off.checked_add(n).and_then(|e| out.get_mut(off..e)) else {
        return;
    };
    let p16 = _mm256_packs_epi32(q, q);
    let p8 = _mm256_packs_epi16(p16, p16);
    let b = _mm_unpacklo_epi32(
        _mm256_castsi256_si128(p8),
        _mm256_extracti128_si256::<1>(p8),
    );
    if n == L {
        // SAFETY: `dst` has exactly 8 bytes.
        unsafe { _mm_storel_epi64(dst.as_mut_ptr().cast(), b) };
    } else {
        let mut tmp = [0i8; 16];
        // SAFETY: `tmp` has 16 bytes.
        unsafe { _mm_storeu_si128(tmp.as_mut_ptr().cast(), b) };
        let k = dst.len();
        dst.copy_from_slice(tmp.get(..k).unwrap_or(&[]));
    }
}

/// Loads bytes `src[off..off + n]` (`n <= 8`) into the low bytes of a vector; the other
/// bytes are unspecified (further bytes of `src`, or 0).
#[inline]
#[target_feature(enable = "avx2")]
fn load_bytes(src: &[i8], off: usize, n: usize) -> __m128i {
    let avail = |k: usize| off.checked_add(k).and_then(|e| src.get(off..e));
    match (avail(8), avail(4)) {
        // SAFETY: the slice has 8 bytes.
        (Some(s), _) => unsafe { _mm_loadl_epi64(s.as_ptr().cast()) },
        (None, Some(s)) if n <= 4 => {
            // SAFETY: the slice has 4 bytes; unaligned read.
            _mm_cvtsi32_si128(unsafe { s.as_ptr().cast::<i32>().read_unaligned() })
        }
        _ => {
            let mut tmp = [0i8; 16];
            let part = off
                .checked_add(n.min(8))
                .and_then(|e| src.get(off..e))
                .unwrap_or(&[]);
            if let Some(t) = tmp.get_mut(..part.len()) {
                t.copy_from_slice(part);
            }
            // SAFETY: `tmp` has 16 bytes.
            unsafe { _mm_loadu_si128(tmp.as_ptr().cast()) }
        }
    }
}

/// Fills `dst` with the i16-pair words `(x0 - zp, x1 - zp)` of columns `first, first + step,
/// ...` of two channel rows (`None`: a missing channel, staged as 0). Row slices start at
/// column 0 of their row and may extend past it (see `vnni::interleave_u8`).
#[target_feature(enable = "avx2")]
fn interleave_i16(rows: [Option<&[i8]>; 2], first: usize, step: usize, dst: &mut [u32], zp: i8) {
    let n = dst.len();
    let zpv = _mm_set1_epi16(i16::from(zp));
    let min_len = rows
        .iter()
        .map(|r| r.map_or(usize::MAX, |s| s.len()))
        .min()
        .unwrap_or(0);
    let mut j = 0;
    if step == 1 || step == 2 {
        let span = 8 * step;
        while j + 8 <= n && first + step * j + span <= min_len {
            let mut c = [_mm_setzero_si128(); 2];
            for (cv, r) in c.iter_mut().zip(rows.iter()) {
                if let Some(s) = r {
                    // SAFETY: `first + step * j + span <= s.len()` (loop condition).
                    let bytes = unsafe {
                        let p = s.as_ptr().add(first + step * j);
                        if step == 1 {
                            _mm_loadl_epi64(p.cast())
                        } else {
                            let a = _mm_and_si128(_mm_loadu_si128(p.cast()), _mm_set1_epi16(0xff));
                            _mm_packus_epi16(a, a)
                        }
                    };
                    *cv = _mm_sub_epi16(_mm_cvtepi8_epi16(bytes), zpv);
                }
            }
            let d = [
                _mm_unpacklo_epi16(c[0], c[1]),
                _mm_unpackhi_epi16(c[0], c[1]),
            ];
            for (q, dv) in d.iter().enumerate() {
                // SAFETY: `j + 8 <= dst.len()`.
                unsafe { _mm_storeu_si128(dst.as_mut_ptr().add(j + 4 * q).cast(), *dv) };
            }
            j += 8;
        }
    }
    if step == 1 || step == 2 {
        while j + 4 <= n && first + step * j + 4 * step <= min_len {
            let mut c = [_mm_setzero_si128(); 2];
            for (cv, r) in c.iter_mut().zip(rows.iter()) {
                if let Some(s) = r {
                    // SAFETY: `first + step * j + 4 * step <= s.len()` (loop condition);
                    // unaligned 4- or 8-byte reads.
                    let bytes = unsafe {
                        let p = s.as_ptr().add(first + step * j);
                        if step == 1 {
                            _mm_cvtsi32_si128(p.cast::<i32>().read_unaligned())
                        } else {
                            let a = _mm_and_si128(_mm_loadl_epi64(p.cast()), _mm_set1_epi16(0xff));
                            _mm_packus_epi16(a, a)
                        }
                    };
                    *cv = _mm_sub_epi16(_mm_cvtepi8_epi16(bytes), zpv);
                }
            }
            // SAFETY: `j + 4 <= dst.len()`.
            unsafe {
                _mm_storeu_si128(
                    dst.as_mut_ptr().add(j).cast(),
                    _mm_unpacklo_epi16(c[0], c[1]),
                )
            };
            j += 4;
        }
    }
    for (jj, w) in dst.iter_mut().enumerate().skip(j) {
        let col = first + jj * step;
        let v = |r: Option<&[i8]>| {
            r.and_then(|s| s.get(col))
                .map_or(0, |&x| (i16::from(x) - i16::from(zp)) as u16)
        };
        *w = u32::from(v(rows[0])) | (u32::from(v(rows[1])) << 16);
    }
}

/// Stages input slice `ix` into one ring slot (see `vnni::stage_slice`).
#[target_feature(enable = "avx2")]
fn stage_slice(plan: &TilePlan, input: &[i8], ix: usize, y0: usize, dst: &mut [u32], zp: i8) {
    let [a0, a1, a2] = plan.ax;
    let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
    for g in 0..plan.groups {
        for py in 0..a1.stride {
            for ry in 0..plan.ry {
                let rows = plan.input_row(y0, py, ry).map(|iy| {
                    let mut rows: [Option<&[i8]>; 2] = [None; 2];
                    for (t, r) in rows.iter_mut().enumerate() {
                        let ci = g * 2 + t;
                        if ci < plan.cin {
                            *r = input.get(((ci * n0 + ix) * n1 + iy) * n2..);
                        }
                    }
                    rows
                });
                for pz in 0..a2.stride {
                    let off = plan.row_offset(g, py, pz, ry);
                    let Some(row) = dst.get_mut(off..off + plan.cz) else {
                        continue;
                    };
                    let (lo, hi, first) = plan.col_range(pz);
                    match (rows, row.get_mut(lo..hi)) {
                        (Some(rows), Some(mid)) => {
                            interleave_i16(rows, first, a2.stride, mid, zp);
                            for (i, w) in row.iter_mut().enumerate() {
                                if i < lo || i >= hi {
                                    *w = 0;
                                }
                            }
                        }
                        _ => row.fill(0),
                    }
                }
            }
        }
    }
}

/// The units of one block: one vector each (`halves`: two rows of 4 outputs).
#[target_feature(enable = "avx2")]
fn run_units<const LEFT: bool>(
    b: &Block<'_>,
    halves: bool,
    units: impl Iterator<Item = Unit>,
    out: &mut [i8],
) {
    for (toff, ooff, n) in units {
        if halves {
            run::<true, LEFT>(b, toff, ooff, n, out);
        } else {
            run::<false, LEFT>(b, toff, ooff, n, out);
        }
    }
}

/// Computes one unit of `b` at tile offset `uoff` and stores `n` lanes at output offset
/// `ooff`.
#[inline]
#[target_feature(enable = "avx2")]
fn run<const HALVES: bool, const LEFT: bool>(
    b: &Block<'_>,
    uoff: usize,
    ooff: usize,
    n: usize,
    out: &mut [i8],
) {
    // A vector load reads `L` words (halves: 4 words at `+0` and at `+half_off`).
    if !b.loads_in_bounds(uoff, L + b.half_off) {
        return;
    }
    let mut acc = [_mm256_setzero_si256(); NB];
    for (c, v) in acc.iter_mut().enumerate() {
        *v = _mm256_set1_epi32(b.init[c]);
    }
    let tp = b.tile.as_ptr();
    let ninner = b.inner.len();
    for &(sbase, k0) in b.taps {
        let wk = b.wblk.as_ptr().wrapping_add(k0 * ninner * NB);
        for (t, &io) in b.inner.iter().enumerate() {
            let off = sbase + io as usize + uoff;
            // SAFETY: `loads_in_bounds` checked `off + L + half_off <= tile.len()`.
            let a = unsafe {
                let p = tp.add(off);
                if HALVES {
                    _mm256_inserti128_si256::<1>(
                        _mm256_castsi128_si256(_mm_loadu_si128(p.cast())),
                        _mm_loadu_si128(p.add(b.half_off).cast()),
                    )
                } else {
                    _mm256_loadu_si256(p.cast())
                }
            };
            for (c, accv) in acc.iter_mut().enumerate() {
                // SAFETY: `loads_in_bounds` checked `(k0 + 1) * ninner * NB <= wblk.len()`.
                let w = unsafe { *wk.add(t * NB + c) } as i32;
                *accv = _mm256_add_epi32(*accv, _mm256_madd_epi16(a, _mm256_set1_epi32(w)));
            }
        }
    }
    for (c, &x) in acc.iter().enumerate().take(b.ncout) {
        let q = requant8::<LEFT>(x, &b.rq[c]);
        store_bytes(q, out, (b.c0 + c) * b.chan_len + ooff, n);
    }
}

/// See [`Isa::argmax_chunk`].
#[target_feature(enable = "avx2")]
fn argmax_chunk<const KEYS: bool>(
    pw: &[u32; PW_WORDS],
    (groups, n, v0): (usize, usize, usize),
    wcls: &[u32],
    init: &[i32],
    p: &ConvI8<'_>,
    e: &[u64],
    labels: &mut [u8],
) {
    let classes = init.len();
    if n > PW_CHUNK
        || groups * PW_CHUNK + L > PW_WORDS
        || wcls.len() < classes * groups
        || e.len() < classes
        || p.mult.len() < classes
    {
        return;
    }
    let zero = _mm256_setzero_si256();
    let mut u = 0;
    while u < n {
        let nl = L.min(n - u);
        let (mut best, mut arg) = (zero, zero);
        let (mut best_lo, mut best_hi, mut arg_lo, mut arg_hi) = (zero, zero, zero, zero);
        for (co, ((&init_c, &mult_c), &e_c)) in
            init.iter().zip(p.mult.iter()).zip(e.iter()).enumerate()
        {
            let mut acc = _mm256_set1_epi32(init_c);
            for g in 0..groups {
                // SAFETY: `g * PW_CHUNK + u + L <= groups * PW_CHUNK + L <= PW_WORDS` (`u < n
                // <= PW_CHUNK`) and `co * groups + g < wcls.len()` (both checked above).
                unsafe {
                    let a = _mm256_loadu_si256(pw.as_ptr().add(g * PW_CHUNK + u).cast());
                    let w = *wcls.as_ptr().add(co * groups + g) as i32;
                    acc = _mm256_add_epi32(acc, _mm256_madd_epi16(a, _mm256_set1_epi32(w)));
                }
            }
            if p.relu {
                acc = _mm256_max_epi32(acc, zero);
            }
            let cv = _mm256_set1_epi32(co as i32);
            if KEYS {
                let m = _mm256_set1_epi64x(i64::from(mult_c));
                let sh = _mm256_set1_epi64x(e_c as i64);
                let lo = _mm256_cvtepi32_epi64(_mm256_castsi256_si128(acc));
                let hi = _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(acc));
                let klo = _mm256_sllv_epi64(_mm256_mul_epi32(lo, m), sh);
                let khi = _mm256_sllv_epi64(_mm256_mul_epi32(hi, m), sh);
                if co == 0 {
                    (best_lo, best_hi) = (klo, khi);
                } else {
                    let ml = _mm256_cmpgt_epi64(klo, best_lo);
                    let mh = _mm256_cmpgt_epi64(khi, best_hi);
                    best_lo = _mm256_blendv_epi8(best_lo, klo, ml);
                    best_hi = _mm256_blendv_epi8(best_hi, khi, mh);
                    arg_lo = _mm256_blendv_epi8(arg_lo, cv, ml);
                    arg_hi = _mm256_blendv_epi8(arg_hi, cv, mh);
                }
            } else if co == 0 {
                best = acc;
            } else {
                let mk = _mm256_cmpgt_epi32(acc, best);
                best = _mm256_blendv_epi8(best, acc, mk);
                arg = _mm256_blendv_epi8(arg, cv, mk);
            }
        }
        let lab = if KEYS {
            // The class index is in the low dword of each qword: gather dwords 0, 2, 4, 6.
            let pick = _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6);
            let lo = _mm256_permutevar8x32_epi32(arg_lo, pick);
            let hi = _mm256_permutevar8x32_epi32(arg_hi, pick);
            _mm256_permute2x128_si256::<0x20>(lo, hi)
        } else {
            arg
        };
        let dst: &mut [i8] = bytemuck::cast_slice_mut(&mut *labels);
        store_bytes(lab, dst, v0 + u, nl);
        u += L;
    }
}

/// The add of 8 lanes: `a` bytes and the coarse values already spread to the fine lanes.
#[inline]
#[target_feature(enable = "avx2")]
fn add8<const LEFT: bool>(av: __m128i, s32: __m256i, k: &AddConsts) -> __m256i {
    let a32 = _mm256_slli_epi32::<ADD_LEFT_SHIFT>(_mm256_sub_epi32(
        _mm256_cvtepi8_epi32(av),
        _mm256_set1_epi32(k.zp_a),
    ));
    let b32 = _mm256_slli_epi32::<ADD_LEFT_SHIFT>(_mm256_sub_epi32(s32, _mm256_set1_epi32(k.zp_b)));
    let sum = _mm256_add_epi32(mbqm8::<LEFT>(a32, &k.a), mbqm8::<LEFT>(b32, &k.b));
    requant8::<LEFT>(sum, &k.out)
}

/// See [`Isa::add_rows`].
#[target_feature(enable = "avx2")]
fn add_rows<const LEFT: bool>(
    channels: usize,
    fine: Dims3,
    acc: &mut [i8],
    src: &[i8],
    k: &AddConsts,
) {
    let c = coarse_dims(fine);
    let dup = _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3);
    // Whole vectors of `rv` fine rows (`AddConsts`).
    let (fz, cz, rv, nc_vec) = (fine.z, c.z, k.rv, k.nc_vec);
    // SAFETY: `idx` is 64 bytes; the first 32 are loaded.
    let idxv = unsafe { _mm256_loadu_si256(k.idx.as_ptr().cast()) };
    for ch in 0..channels {
        for x in 0..fine.x {
            let pa = (ch * fine.x + x) * fine.y * fz;
            let ps = (ch * c.x + x / 2) * c.y * cz;
            let mut y = 0;
            if rv > 0 {
                while y + rv <= fine.y && pa + y * fz + L <= acc.len() {
                    let (off, soff) = (pa + y * fz, ps + (y / 2) * cz);
                    let av = load_bytes(acc, off, L);
                    let sv = load_bytes(src, soff, nc_vec);
                    let s32 = _mm256_permutevar8x32_epi32(_mm256_cvtepi8_epi32(sv), idxv);
                    store_bytes(add8::<LEFT>(av, s32, k), acc, off, L);
                    y += rv;
                }
            }
            for y in y..fine.y {
                let a_off = pa + y * fz;
                let s_off = ps + (y / 2) * cz;
                let (Some(a_row), Some(s_row)) =
                    (acc.get_mut(a_off..a_off + fz), src.get(s_off..s_off + cz))
                else {
                    continue;
                };
                let mut z = 0;
                while z < fz {
                    let n = L.min(fz - z);
                    let av = load_bytes(a_row, z, n);
                    let sv = load_bytes(s_row, z / 2, n.div_ceil(2));
                    let s32 = _mm256_permutevar8x32_epi32(_mm256_cvtepi8_epi32(sv), dup);
                    store_bytes(add8::<LEFT>(av, s32, k), a_row, z, n);
                    z += n;
                }
            }
        }
    }
}
