//! AVX-512 VNNI int8 kernels (`vpdpbusd`, 16 lanes of 4 u8 x s8 products): the [`Isa`] of
//! the AVX-512 VNNI level (the drivers are in `driver.rs`).
//!
//! `vpdpbusd` multiplies *unsigned* activations by signed weights. The staged activations are
//! `u = x + 128` (a bit flip of the sign bit), so a lane accumulates `sum w u`; the exact
//! reference sum is `sum w (x - zp) = sum w u - (zp + 128) sum w` over the same taps, and the
//! second term is a per-channel constant folded into the initial accumulator together with
//! the bias (exact in i32 whenever `bias_fold_ok` holds; otherwise the caller runs the
//! reference). Padding is staged as `zp + 128` (a real zero), so the constant covers every
//! tap of the y and z axes; x taps in the padding are skipped and left out of the constant.
//!
//! Every function here that uses AVX-512 is a `#[target_feature]` function, called only
//! through a [`Vnni`] token, which exists only when [`super::detect`] reports AVX-512
//! F/BW/VL + VNNI.

use core::arch::x86_64::*;

use super::super::requant::ADD_LEFT_SHIFT;
#[cfg(test)]
use super::super::shapes::Geom;
use super::super::simd::Requant;
use super::super::upsample::coarse_dims;
use super::super::ConvI8;
#[cfg(test)]
use super::super::MAX_K;
use super::detect;
use super::driver::{forward_isa, AddConsts, Block, Isa, Unit, PW_CHUNK, PW_WORDS};
use super::plan::{RowPacking, TilePlan, NB};
#[cfg(test)]
use super::plan::{MAX_SLOTS, TILE_WORDS};
use crate::config::Dims3;

/// Lanes of one vector.
const L: usize = 16;
/// Longest padded input row of a strided conv (words) the staging splits into phases.
const MAX_ROW: usize = 4096;

/// The AVX-512 VNNI level; a value exists only when the CPU (and OS) support AVX-512
/// F/BW/VL and VNNI.
#[derive(Clone, Copy, Debug)]
pub(super) struct Vnni(());

impl Vnni {
    /// The token, if this CPU supports AVX-512 F/BW/VL and VNNI.
    pub fn new() -> Option<Self> {
        detect::has(detect::AVX512 | detect::AVX512_VNNI).then_some(Vnni(()))
    }
}

impl Isa for Vnni {
    const LANES: usize = L;
    const CHANS_PER_WORD: usize = 4;
    const PACKING: RowPacking = RowPacking::Permute;
    const MAX_ROW: usize = MAX_ROW;

    fn word(ws: &[i8; 4]) -> u32 {
        u32::from_le_bytes([ws[0] as u8, ws[1] as u8, ws[2] as u8, ws[3] as u8])
    }

    fn zp_fold(zp_in: i32) -> i64 {
        i64::from(zp_in) + 128
    }

    forward_isa!(interleave_u8, [0, 1, 2, 3]);
}

/// Requantization of 16 accumulators (see `requant::requantize_i8`): [`mbqm16`], then the
/// zero point and the clamp to `[lo, 127]` (clamped before the add, so it cannot overflow).
/// Bit-identical to the scalar code for every input.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn requant16<const LEFT: bool>(x: __m512i, r: &Requant) -> __m512i {
    let q = mbqm16::<LEFT>(x, r);
    let q = _mm512_min_epi32(
        _mm512_max_epi32(q, _mm512_set1_epi32(r.lo_mz)),
        _mm512_set1_epi32(r.hi_mz),
    );
    _mm512_add_epi32(q, _mm512_set1_epi32(r.zp))
}

/// The byte mask of the first `n` lanes.
fn lane_mask(n: usize) -> __mmask16 {
    if n >= 16 {
        0xFFFF
    } else {
        ((1u32 << n) - 1) as __mmask16
    }
}

/// Stores the low `n` bytes of the 16 narrowed lanes of `q` (values in -128..=127) at
/// `out[off..off + n]`; does nothing if that range is not inside `out`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn store_bytes(q: __m512i, out: &mut [i8], off: usize, n: usize) {
    if n == 0 || n > L || off.checked_add(n).is_none_or(|e| e > out.len()) {
        return;
    }
    let b = _mm512_cvtepi32_epi8(q);
    // SAFETY: `off + n <= out.len()` was checked above, and the masked store writes exactly
    // the first `n` bytes (masked-out bytes are neither written nor faulted on).
    unsafe { _mm_mask_storeu_epi8(out.as_mut_ptr().add(off), lane_mask(n), b) }
}

/// The units of one block, two at a time (`perm`: multi-row units, gathered by a
/// two-source permute).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
fn run_units<const LEFT: bool>(
    b: &Block<'_>,
    perm: bool,
    mut units: impl Iterator<Item = Unit>,
    out: &mut [i8],
) {
    while let Some((t0, o0, n0)) = units.next() {
        match units.next() {
            Some((t1, o1, n1)) => {
                let (uo, oo, nn) = ([t0, t1], [o0, o1], [n0, n1]);
                if perm {
                    run::<2, true, LEFT>(b, uo, oo, nn, out);
                } else {
                    run::<2, false, LEFT>(b, uo, oo, nn, out);
                }
            }
            None => {
                let (uo, oo, nn) = ([t0], [o0], [n0]);
                if perm {
                    run::<1, true, LEFT>(b, uo, oo, nn, out);
                } else {
                    run::<1, false, LEFT>(b, uo, oo, nn, out);
                }
            }
        }
    }
}

/// Computes units `uoff` (tile offsets) of `b` and stores lane counts `n` at output offsets
/// `ooff` (within each channel).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
fn run<const V: usize, const PERM: bool, const LEFT: bool>(
    b: &Block<'_>,
    uoff: [usize; V],
    ooff: [usize; V],
    n: [usize; V],
    out: &mut [i8],
) {
    // Each vector load reads `2 * L` words from slot base + inner offset + unit offset.
    let max_u = uoff.iter().copied().max().unwrap_or(0);
    if !b.loads_in_bounds(max_u, 2 * L) {
        return;
    }
    let mut acc = [[_mm512_setzero_si512(); NB]; V];
    for a in acc.iter_mut() {
        for (c, v) in a.iter_mut().enumerate() {
            *v = _mm512_set1_epi32(b.init[c]);
        }
    }
    let tp = b.tile.as_ptr();
    let ninner = b.inner.len();
    // SAFETY: `idx` is 16 u32 = 64 bytes.
    let idx = unsafe { _mm512_loadu_si512(b.idx.as_ptr().cast()) };
    for &(sbase, k0) in b.taps {
        let wk = b.wblk.as_ptr().wrapping_add(k0 * ninner * NB);
        for (t, &io) in b.inner.iter().enumerate() {
            let off = sbase + io as usize;
            let mut a = [_mm512_setzero_si512(); V];
            for (av, &u) in a.iter_mut().zip(uoff.iter()) {
                // SAFETY: `loads_in_bounds` checked that every slot base + inner offset +
                // unit offset + 2 * L words is inside `tile`.
                unsafe {
                    let p = tp.add(off + u);
                    *av = if PERM {
                        _mm512_permutex2var_epi32(
                            _mm512_loadu_si512(p.cast()),
                            idx,
                            _mm512_loadu_si512(p.add(L).cast()),
                        )
                    } else {
                        _mm512_loadu_si512(p.cast())
                    };
                }
            }
            for c in 0..NB {
                // SAFETY: `loads_in_bounds` checked `(k0 + 1) * ninner * NB <= wblk.len()`
                // for the largest k0, and `t < ninner`, `c < NB`.
                let w = unsafe { *wk.add(t * NB + c) } as i32;
                let wv = _mm512_set1_epi32(w);
                for (accv, &av) in acc.iter_mut().zip(a.iter()) {
                    accv[c] = _mm512_dpbusd_epi32(accv[c], av, wv);
                }
            }
        }
    }
    for (v, accv) in acc.iter().enumerate() {
        for (c, &x) in accv.iter().enumerate().take(b.ncout) {
            let q = requant16::<LEFT>(x, &b.rq[c]);
            store_bytes(q, out, (b.c0 + c) * b.chan_len + ooff[v], n[v]);
        }
    }
}

/// Fills `dst` with the words of columns `first, first + step, ...` of four channel rows
/// (`None`: a missing channel, staged as `zp`), each byte `x + 128`. Each row slice starts at
/// column 0 of its row and may extend past the row (to the end of the input): vector loads
/// that run past the row are used only where all loaded bytes are inside the slice, and their
/// surplus bytes are dropped.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn interleave_u8(rows: [Option<&[i8]>; 4], first: usize, step: usize, dst: &mut [u32], zp: i8) {
    let n = dst.len();
    let flip = _mm_set1_epi8(-128);
    let zpv = _mm_set1_epi8(zp);
    let min_len = rows
        .iter()
        .map(|r| r.map_or(usize::MAX, |s| s.len()))
        .min()
        .unwrap_or(0);
    let mut j = 0;
    if step == 1 || step == 2 {
        // Bytes a 16-column vector reads from `first + step * j`.
        let span = 16 * step;
        while j + 16 <= n && first + step * j + span <= min_len {
            let mut c = [zpv; 4];
            for (cv, r) in c.iter_mut().zip(rows.iter()) {
                if let Some(s) = r {
                    // SAFETY: `first + step * j + span <= s.len()` (loop condition).
                    unsafe {
                        let p = s.as_ptr().add(first + step * j);
                        *cv = if step == 1 {
                            _mm_loadu_si128(p.cast())
                        } else {
                            let m = _mm_set1_epi16(0xff);
                            let a = _mm_and_si128(_mm_loadu_si128(p.cast()), m);
                            let b = _mm_and_si128(_mm_loadu_si128(p.add(16).cast()), m);
                            _mm_packus_epi16(a, b)
                        };
                    }
                }
            }
            let t0 = _mm_unpacklo_epi8(c[0], c[1]);
            let t1 = _mm_unpackhi_epi8(c[0], c[1]);
            let t2 = _mm_unpacklo_epi8(c[2], c[3]);
            let t3 = _mm_unpackhi_epi8(c[2], c[3]);
            let d = [
                _mm_unpacklo_epi16(t0, t2),
                _mm_unpackhi_epi16(t0, t2),
                _mm_unpacklo_epi16(t1, t3),
                _mm_unpackhi_epi16(t1, t3),
            ];
            for (q, dv) in d.iter().enumerate() {
                // SAFETY: `j + 16 <= n = dst.len()`, so words `j + 4q .. j + 4q + 4` exist.
                unsafe {
                    _mm_storeu_si128(
                        dst.as_mut_ptr().add(j + 4 * q).cast(),
                        _mm_xor_si128(*dv, flip),
                    );
                }
            }
            j += 16;
        }
    }
    if step == 1 || step == 2 {
        while j + 8 <= n && first + step * j + 8 * step <= min_len {
            let mut c = [zpv; 4];
            for (cv, r) in c.iter_mut().zip(rows.iter()) {
                if let Some(s) = r {
                    // SAFETY: `first + step * j + 8 * step <= s.len()` (loop condition).
                    *cv = unsafe {
                        let p = s.as_ptr().add(first + step * j);
                        if step == 1 {
                            _mm_loadl_epi64(p.cast())
                        } else {
                            let a = _mm_and_si128(_mm_loadu_si128(p.cast()), _mm_set1_epi16(0xff));
                            _mm_packus_epi16(a, a)
                        }
                    };
                }
            }
            let t0 = _mm_unpacklo_epi8(c[0], c[1]);
            let t2 = _mm_unpacklo_epi8(c[2], c[3]);
            let d = [_mm_unpacklo_epi16(t0, t2), _mm_unpackhi_epi16(t0, t2)];
            for (q, dv) in d.iter().enumerate() {
                // SAFETY: `j + 8 <= dst.len()`.
                unsafe {
                    _mm_storeu_si128(
                        dst.as_mut_ptr().add(j + 4 * q).cast(),
                        _mm_xor_si128(*dv, flip),
                    );
                }
            }
            j += 8;
        }
        while j + 4 <= n && first + step * j + 4 * step <= min_len {
            let mut c = [zpv; 4];
            for (cv, r) in c.iter_mut().zip(rows.iter()) {
                if let Some(s) = r {
                    // SAFETY: `first + step * j + 4 * step <= s.len()` (loop condition);
                    // unaligned 4- or 8-byte reads.
                    *cv = unsafe {
                        let p = s.as_ptr().add(first + step * j);
                        if step == 1 {
                            _mm_cvtsi32_si128(p.cast::<i32>().read_unaligned())
                        } else {
                            let a = _mm_and_si128(_mm_loadl_epi64(p.cast()), _mm_set1_epi16(0xff));
                            _mm_packus_epi16(a, a)
                        }
                    };
                }
            }
            let t0 = _mm_unpacklo_epi8(c[0], c[1]);
            let t2 = _mm_unpacklo_epi8(c[2], c[3]);
            let d = _mm_xor_si128(_mm_unpacklo_epi16(t0, t2), flip);
            // SAFETY: `j + 4 <= dst.len()`.
            unsafe { _mm_storeu_si128(dst.as_mut_ptr().add(j).cast(), d) };
            j += 4;
        }
    }
    for (jj, w) in dst.iter_mut().enumerate().skip(j) {
        let col = first + jj * step;
        let mut b = [0u8; 4];
        for (bt, r) in b.iter_mut().zip(rows.iter()) {
            let x = r.and_then(|s| s.get(col).copied()).unwrap_or(zp);
            *bt = (x as u8) ^ 0x80;
        }
        *w = u32::from_le_bytes(b);
    }
}

/// Stages input slice `ix` into one ring slot (`dst`, `plan.slot_words` words) for the
/// y-tile starting at output row `y0`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn stage_slice(plan: &TilePlan, input: &[i8], ix: usize, y0: usize, dst: &mut [u32], zp: i8) {
    let [a0, a1, a2] = plan.ax;
    let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
    let (s2, cz) = (a2.stride, plan.cz);
    let pad = u32::from_le_bytes([(zp as u8) ^ 0x80; 4]);
    // One padded input row in natural column order (word c = padded column c), split into
    // the column phases afterwards; `+ 2 * L` words of slack for the 32-word split loads.
    let width = cz * s2;
    let mut nat = [pad; MAX_ROW + 2 * L];
    let direct = s2 == 1;
    let even = _mm512_set_epi32(30, 28, 26, 24, 22, 20, 18, 16, 14, 12, 10, 8, 6, 4, 2, 0);
    let odd = _mm512_set_epi32(31, 29, 27, 25, 23, 21, 19, 17, 15, 13, 11, 9, 7, 5, 3, 1);
    for g in 0..plan.groups {
        for py in 0..a1.stride {
            for ry in 0..plan.ry {
                let Some(iy) = plan.input_row(y0, py, ry) else {
                    for pz in 0..s2 {
                        let off = plan.row_offset(g, py, pz, ry);
                        if let Some(row) = dst.get_mut(off..off + cz) {
                            row.fill(pad);
                        }
                    }
                    continue;
                };
                let mut rows: [Option<&[i8]>; 4] = [None; 4];
                for (t, r) in rows.iter_mut().enumerate() {
                    let ci = g * 4 + t;
                    if ci < plan.cin {
                        *r = input.get(((ci * n0 + ix) * n1 + iy) * n2..);
                    }
                }
                // Padded columns `pad .. pad + n2` hold the input; the rest is padding.
                let p2 = a2.pad.min(width);
                let valid_end = (p2 + n2).min(width);
                let row: &mut [u32] = if direct {
                    let off = plan.row_offset(g, py, 0, ry);
                    match dst.get_mut(off..off + cz) {
                        Some(r) => r,
                        None => continue,
                    }
                } else {
                    match nat.get_mut(..width) {
                        Some(r) => r,
                        None => continue,
                    }
                };
                if let Some(h) = row.get_mut(..p2) {
                    h.fill(pad);
                }
                if let Some(t) = row.get_mut(valid_end..) {
                    t.fill(pad);
                }
                if let Some(mid) = row.get_mut(p2..valid_end) {
                    interleave_u8(rows, 0, 1, mid, zp);
                }
                if direct {
                    continue;
                }
                for pz in 0..s2 {
                    let off = plan.row_offset(g, py, pz, ry);
                    let Some(prow) = dst.get_mut(off..off + cz) else {
                        continue;
                    };
                    if s2 == 2 {
                        let idx = if pz == 0 { even } else { odd };
                        let mut c = 0;
                        while c < cz {
                            let k = (cz - c).min(L);
                            let m: __mmask16 = if k == L {
                                0xFFFF
                            } else {
                                ((1u32 << k) - 1) as u16
                            };
                            // SAFETY: `2 * c + 2 * L <= 2 * cz + 2 * L <= nat.len()` (width =
                            // 2 cz <= MAX_ROW, checked by `conv`); the masked store writes words
                            // `c .. c + k` of `prow` (length cz).
                            unsafe {
                                let p = nat.as_ptr().add(2 * c);
                                let a = _mm512_loadu_si512(p.cast());
                                let b = _mm512_loadu_si512(p.add(L).cast());
                                let v = _mm512_permutex2var_epi32(a, idx, b);
                                _mm512_mask_storeu_epi32(prow.as_mut_ptr().add(c).cast(), m, v);
                            }
                            c += k;
                        }
                    } else {
                        for (c, w) in prow.iter_mut().enumerate() {
                            *w = nat.get(c * s2 + pz).copied().unwrap_or(pad);
                        }
                    }
                }
            }
        }
    }
}

/// Test support: only the staging of a whole conv (as `conv_tiles` stages it), to measure the
/// share of the staging in the conv time (what a channel-blocked activation layout would
/// save).
#[cfg(test)]
pub(super) fn stage_only(g: &Geom, input: &[i8], zp: i8) -> Option<()> {
    let plan = TilePlan::new(g, L, 4, RowPacking::Permute)?;
    let mut tile = [0u32; TILE_WORDS];
    let sw = plan.slot_words;
    let (no0, no1) = (plan.ax[0].n_out, plan.ax[1].n_out);
    let mut y0 = 0;
    while y0 < no1 {
        let rows = plan.ty.min(no1 - y0);
        let mut slot_ix = [usize::MAX; MAX_SLOTS];
        for o0 in 0..no0 {
            let mut xt = [(0usize, 0usize); MAX_K];
            let nx = plan.x_taps(o0, &mut xt);
            for &(_, ix) in xt.iter().take(nx) {
                let slot = ix % plan.nslots;
                if slot_ix[slot] != ix {
                    // SAFETY: test-only; the tests run it only where AVX-512 is present.
                    unsafe {
                        stage_slice(
                            &plan,
                            input,
                            ix,
                            y0,
                            &mut tile[slot * sw..(slot + 1) * sw],
                            zp,
                        )
                    };
                    slot_ix[slot] = ix;
                }
            }
        }
        y0 += rows;
    }
    core::hint::black_box(&tile);
    Some(())
}

/// See [`Isa::argmax_chunk`].
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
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
    let zero = _mm512_setzero_si512();
    let mut u = 0;
    while u < n {
        let nl = L.min(n - u);
        let mut best = zero;
        let mut arg = zero;
        let (mut best_lo, mut best_hi, mut arg_lo, mut arg_hi) = (zero, zero, zero, zero);
        for (co, ((&init_c, &mult_c), &e_c)) in
            init.iter().zip(p.mult.iter()).zip(e.iter()).enumerate()
        {
            let mut acc = _mm512_set1_epi32(init_c);
            for g in 0..groups {
                // SAFETY: `g * PW_CHUNK + u + L <= groups * PW_CHUNK + L <= PW_WORDS` (`u < n
                // <= PW_CHUNK`) and `co * groups + g < wcls.len()` (both checked above).
                unsafe {
                    let a = _mm512_loadu_si512(pw.as_ptr().add(g * PW_CHUNK + u).cast());
                    let w = *wcls.as_ptr().add(co * groups + g) as i32;
                    acc = _mm512_dpbusd_epi32(acc, a, _mm512_set1_epi32(w));
                }
            }
            if p.relu {
                acc = _mm512_max_epi32(acc, zero);
            }
            let cv = _mm512_set1_epi32(co as i32);
            if KEYS {
                // Keys of the even voxels (low dwords) and the odd ones, in 64 bits.
                let m = _mm512_set1_epi64(i64::from(mult_c));
                let mut klo = _mm512_mul_epi32(acc, m);
                let mut khi = _mm512_mul_epi32(_mm512_srli_epi64::<32>(acc), m);
                if e_c != 0 {
                    let sh = _mm512_set1_epi64(e_c as i64);
                    klo = _mm512_sllv_epi64(klo, sh);
                    khi = _mm512_sllv_epi64(khi, sh);
                }
                if co == 0 {
                    (best_lo, best_hi) = (klo, khi);
                } else {
                    let ml = _mm512_cmpgt_epi64_mask(klo, best_lo);
                    let mh = _mm512_cmpgt_epi64_mask(khi, best_hi);
                    best_lo = _mm512_mask_mov_epi64(best_lo, ml, klo);
                    best_hi = _mm512_mask_mov_epi64(best_hi, mh, khi);
                    arg_lo = _mm512_mask_mov_epi64(arg_lo, ml, cv);
                    arg_hi = _mm512_mask_mov_epi64(arg_hi, mh, cv);
                }
            } else if co == 0 {
                best = acc;
            } else {
                let mk = _mm512_cmpgt_epi32_mask(acc, best);
                best = _mm512_mask_mov_epi32(best, mk, acc);
                arg = _mm512_mask_mov_epi32(arg, mk, cv);
            }
        }
        let lab = if KEYS {
            // Even voxels' classes in the low dwords, odd voxels' in the high dwords.
            let lo = _mm512_and_si512(arg_lo, _mm512_set1_epi64(0xffff_ffff));
            _mm512_or_si512(lo, _mm512_slli_epi64::<32>(arg_hi))
        } else {
            arg
        };
        let dst: &mut [i8] = bytemuck::cast_slice_mut(&mut *labels);
        store_bytes(lab, dst, v0 + u, nl);
        u += L;
    }
}

/// The add of 16 lanes: `a` bytes and the coarse values already spread to the fine lanes.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn add16<const LEFT: bool>(av: __m128i, s32: __m512i, k: &AddConsts) -> __m512i {
    let a32 = _mm512_slli_epi32::<{ ADD_LEFT_SHIFT as u32 }>(_mm512_sub_epi32(
        _mm512_cvtepi8_epi32(av),
        _mm512_set1_epi32(k.zp_a),
    ));
    let b32 = _mm512_slli_epi32::<{ ADD_LEFT_SHIFT as u32 }>(_mm512_sub_epi32(
        s32,
        _mm512_set1_epi32(k.zp_b),
    ));
    let sum = _mm512_add_epi32(mbqm16::<LEFT>(a32, &k.a), mbqm16::<LEFT>(b32, &k.b));
    requant16::<LEFT>(sum, &k.out)
}

/// See [`Isa::add_rows`].
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn add_rows<const LEFT: bool>(
    channels: usize,
    fine: Dims3,
    acc: &mut [i8],
    src: &[i8],
    k: &AddConsts,
) {
    let c = coarse_dims(fine);
    let dup = _mm512_set_epi32(7, 7, 6, 6, 5, 5, 4, 4, 3, 3, 2, 2, 1, 1, 0, 0);
    // Whole vectors of `rv` fine rows (`AddConsts`).
    let (fz, cz, rv, nc_vec) = (fine.z, c.z, k.rv, k.nc_vec);
    // SAFETY: `idx` is 64 bytes.
    let idxv = unsafe { _mm512_loadu_si512(k.idx.as_ptr().cast()) };
    for ch in 0..channels {
        for x in 0..fine.x {
            let pa = (ch * fine.x + x) * fine.y * fz;
            let ps = (ch * c.x + x / 2) * c.y * cz;
            let mut y = 0;
            if rv > 0 {
                while y + rv <= fine.y {
                    let (off, soff) = (pa + y * fz, ps + (y / 2) * cz);
                    if off + L > acc.len() || soff + nc_vec > src.len() || nc_vec > L {
                        break;
                    }
                    // SAFETY: `off + 16 <= acc.len()` and `soff + nc_vec <= src.len()`
                    // (checked above); the coarse load is masked to `nc_vec` bytes.
                    let (av, sv) = unsafe {
                        (
                            _mm_loadu_si128(acc.as_ptr().add(off).cast()),
                            _mm_maskz_loadu_epi8(lane_mask(nc_vec), src.as_ptr().add(soff)),
                        )
                    };
                    let s32 = _mm512_permutexvar_epi32(idxv, _mm512_cvtepi8_epi32(sv));
                    store_bytes(add16::<LEFT>(av, s32, k), acc, off, L);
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
                    let nc = n.div_ceil(2);
                    // SAFETY: the masked loads read exactly the first `n` (`nc`) bytes at
                    // `z` (`z / 2`), inside the rows: `z + n <= fine.z` and
                    // `z / 2 + nc <= c.z = ceil(fine.z / 2)` since `z` is even.
                    let (av, sv) = unsafe {
                        (
                            _mm_maskz_loadu_epi8(lane_mask(n), a_row.as_ptr().add(z)),
                            _mm_maskz_loadu_epi8(lane_mask(nc), s_row.as_ptr().add(z / 2)),
                        )
                    };
                    let s32 = _mm512_permutexvar_epi32(dup, _mm512_cvtepi8_epi32(sv));
                    store_bytes(add16::<LEFT>(av, s32, k), a_row, z, n);
                    z += n;
                }
            }
        }
    }
}

/// `requant::multiply_by_quantized_multiplier` on 16 lanes: optional saturating left shift,
/// gemmlowp's rounding doubling high multiply (in 64 bits: `(x m + 2^30) >> 31`, exact for
/// `m >= 0`), rounding right shift with ties away from zero.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn mbqm16<const LEFT: bool>(x: __m512i, r: &Requant) -> __m512i {
    let mut x = x;
    if LEFT {
        let left = _mm512_set1_epi32(r.left);
        let hi = _mm512_cmpgt_epi32_mask(x, _mm512_set1_epi32(r.hi_lim));
        let lo = _mm512_cmpgt_epi32_mask(_mm512_set1_epi32(r.lo_lim), x);
        x = _mm512_sllv_epi32(x, left);
        x = _mm512_mask_mov_epi32(x, hi, _mm512_set1_epi32(i32::MAX));
        x = _mm512_mask_mov_epi32(x, lo, _mm512_set1_epi32(i32::MIN));
    }
    let m = _mm512_set1_epi32(r.mult);
    let nudge = _mm512_set1_epi64(1 << 30);
    let pe = _mm512_add_epi64(_mm512_mul_epi32(x, m), nudge);
    let po = _mm512_add_epi64(_mm512_mul_epi32(_mm512_srli_epi64::<32>(x), m), nudge);
    let t = _mm512_mask_blend_epi32(
        0xAAAA,
        _mm512_srli_epi64::<31>(pe),
        _mm512_slli_epi64::<1>(po),
    );
    let rem = _mm512_and_si512(t, _mm512_set1_epi32(r.mask));
    let thr = _mm512_add_epi32(_mm512_set1_epi32(r.half), _mm512_srli_epi32::<31>(t));
    let q = _mm512_srav_epi32(t, _mm512_set1_epi32(r.right));
    let up = _mm512_cmpgt_epi32_mask(rem, thr);
    _mm512_mask_add_epi32(q, up, q, _mm512_set1_epi32(1))
}
