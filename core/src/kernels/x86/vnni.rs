//! AVX-512 VNNI int8 kernels (`vpdpbusd`, 16 lanes of 4 u8 x s8 products).
//!
//! `vpdpbusd` multiplies *unsigned* activations by signed weights. The staged activations are
//! `u = x + 128` (a bit flip of the sign bit), so a lane accumulates `sum w u`; the exact
//! reference sum is `sum w (x - zp) = sum w u - (zp + 128) sum w` over the same taps, and the
//! second term is a per-channel constant folded into the initial accumulator together with
//! the bias (exact in i32 whenever [`bias_fold_ok`] holds; otherwise the caller runs the
//! reference). Padding is staged as `zp + 128` (a real zero), so the constant covers every
//! tap of the y and z axes; x taps in the padding are skipped and left out of the constant.
//!
//! Every function here that uses AVX-512 is a `#[target_feature]` function; the entry points
//! are only called when [`super::detect`] reports AVX-512 F/BW/VL + VNNI.

use core::arch::x86_64::*;

use super::super::requant::{multiply_by_quantized_multiplier, AddQuant, ADD_LEFT_SHIFT};
use super::super::rows::RowWindow;
use super::super::shapes::Geom;
use super::super::simd::{lower_clamp, Requant};
use super::super::upsample::coarse_dims;
use super::super::{ConvI8, MAX_K, OUTSIDE};
use super::channels::{fill_row, Chan, Channels, Runs};
use super::plan::{
    bias_fold_ok, pack_weights, ChannelConsts, RowPacking, TilePlan, MAX_COUT, MAX_SLOTS, NB,
    TILE_WORDS, WPK_WORDS,
};
use crate::config::Dims3;

/// Lanes of one vector.
const L: usize = 16;
/// Voxels per chunk of the per-voxel kernels.
const PW_CHUNK: usize = 128;
/// Longest padded input row of a strided conv (words) the staging splits into phases.
const MAX_ROW: usize = 4096;
/// Words of the per-voxel staging buffer (32 KiB + slack).
const PW_WORDS: usize = 64 * PW_CHUNK + 2 * L;
const _: () = assert!(PW_CHUNK <= super::channels::MAX_RUNS);

/// The u8 word of four weights (little-endian bytes).
fn word_u8(ws: &[i8; 4]) -> u32 {
    u32::from_le_bytes([ws[0] as u8, ws[1] as u8, ws[2] as u8, ws[3] as u8])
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

/// Dot products of up to `V` vectors ("units") of one block of [`NB`] output channels, and
/// their requantized stores.
struct Block<'a> {
    /// The staged tile (or per-voxel staging buffer).
    tile: &'a [u32],
    /// The block's packed weights `[k0][inner][c]`.
    wblk: &'a [u32],
    /// `(slot base, k0)` of the valid x taps.
    taps: &'a [(usize, usize)],
    /// Offsets of the inner taps within a slot.
    inner: &'a [u32],
    /// Two-source permute pattern (multi-row units).
    idx: &'a [u32; 16],
    /// Initial accumulators (bias minus the zero-point constant).
    init: &'a [i32; NB],
    /// Requantization of the block's channels.
    rq: &'a [Requant; NB],
    /// Output channels of the block that exist.
    ncout: usize,
    /// First output channel of the block.
    c0: usize,
    /// Output elements per channel.
    chan_len: usize,
}

impl Block<'_> {
    /// True when every load of units starting at `uoff` stays inside the tile and the packed
    /// weights: each vector load reads `2 * L` words from slot base + inner offset + unit
    /// offset, and x tap `k0` reads weights `k0 * inner.len() * NB ..` of `wblk`.
    fn loads_in_bounds(&self, uoff: &[usize]) -> bool {
        let max_inner = self.inner.iter().copied().max().unwrap_or(0) as usize;
        let max_tap = self.taps.iter().map(|t| t.0).max().unwrap_or(0);
        let max_k0 = self.taps.iter().map(|t| t.1).max().unwrap_or(0);
        let max_u = uoff.iter().copied().max().unwrap_or(0);
        let wneed = (max_k0 + 1) * self.inner.len() * NB;
        max_tap + max_inner + max_u + 2 * L <= self.tile.len() && wneed <= self.wblk.len()
    }

    /// Computes units `uoff` (tile offsets) and stores lane counts `n` at output offsets
    /// `ooff` (within each channel).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
    fn run<const V: usize, const PERM: bool, const LEFT: bool>(
        &self,
        uoff: [usize; V],
        ooff: [usize; V],
        n: [usize; V],
        out: &mut [i8],
    ) {
        if !self.loads_in_bounds(&uoff) {
            return;
        }
        let mut acc = [[_mm512_setzero_si512(); NB]; V];
        for a in acc.iter_mut() {
            for (c, v) in a.iter_mut().enumerate() {
                *v = _mm512_set1_epi32(self.init[c]);
            }
        }
        let tp = self.tile.as_ptr();
        let ninner = self.inner.len();
        // SAFETY: `idx` is 16 u32 = 64 bytes.
        let idx = unsafe { _mm512_loadu_si512(self.idx.as_ptr().cast()) };
        for &(sbase, k0) in self.taps {
            let wk = self.wblk.as_ptr().wrapping_add(k0 * ninner * NB);
            for (t, &io) in self.inner.iter().enumerate() {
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
            for (c, &x) in accv.iter().enumerate().take(self.ncout) {
                let q = requant16::<LEFT>(x, &self.rq[c]);
                store_bytes(q, out, (self.c0 + c) * self.chan_len + ooff[v], n[v]);
            }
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

/// Requantization constants of all output channels.
fn requant_table(p: &ConvI8<'_>, cout: usize) -> [Requant; MAX_COUT] {
    let lo = lower_clamp(p);
    let mut rq = [Requant::default(); MAX_COUT];
    for (co, r) in rq.iter_mut().enumerate().take(cout) {
        let (m, s) = (
            p.mult.get(co).copied().unwrap_or(0),
            p.shift.get(co).copied().unwrap_or(0),
        );
        *r = Requant::new(m, s, p.zp_out, lo);
    }
    rq
}

/// The block-local copy of the requantization constants.
fn block_requant(rq: &[Requant; MAX_COUT], c0: usize) -> [Requant; NB] {
    let mut b = [Requant::default(); NB];
    for (c, r) in b.iter_mut().enumerate() {
        *r = rq.get(c0 + c).copied().unwrap_or_default();
    }
    b
}

/// int8 2D/3D conv over a checked geometry (the caller ran the reference checks). Returns
/// `false`, writing nothing, when the shape or parameters are outside what this kernel
/// accelerates (then the caller runs the reference).
pub(crate) fn conv(
    g: &Geom,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &RowWindow,
    out: &mut [i8],
) -> bool {
    if g.is_pointwise() {
        let ch = Channels {
            a: input,
            ca: g.cin,
            b: None,
            cb: 0,
            voxels: g.out_vox(),
        };
        return pointwise(&ch, g.cout, p, out);
    }
    let Some(plan) = TilePlan::new(g, L, 4, RowPacking::Permute) else {
        return false;
    };
    if plan.cz * plan.ax[2].stride > MAX_ROW {
        return false;
    }
    let mut wpk = [0u32; WPK_WORDS];
    let mut consts = ChannelConsts::new();
    let [a0, a1, a2] = g.ax;
    let Some(used) = pack_weights(
        g.cin,
        4,
        a0.k,
        a1.k * a2.k,
        g.cout,
        p.weights,
        &mut wpk,
        &mut consts,
        word_u8,
    ) else {
        return false;
    };
    if !bias_fold_ok(p.bias, consts.abs_sum.get(..g.cout).unwrap_or(&[])) {
        return false;
    }
    let mut tile = [0u32; TILE_WORDS];
    let wpk = wpk.get(..used).unwrap_or(&[]);
    if p.shift.iter().any(|&s| s < 0) {
        // SAFETY: only called when the CPU has AVX-512 F/BW/VL + VNNI (module contract).
        unsafe { conv_tiles::<true>(&plan, g, input, p, rows, wpk, &consts, &mut tile, out) }
    } else {
        // SAFETY: as above.
        unsafe { conv_tiles::<false>(&plan, g, input, p, rows, wpk, &consts, &mut tile, out) }
    }
    true
}

#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
fn conv_tiles<const LEFT: bool>(
    plan: &TilePlan,
    g: &Geom,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &RowWindow,
    wpk: &[u32],
    consts: &ChannelConsts,
    tile: &mut [u32; TILE_WORDS],
    out: &mut [i8],
) {
    let [_, a1, a2] = plan.ax;
    let (no0, no1, no2) = (plan.ax[0].n_out, a1.n_out, a2.n_out);
    let cout = g.cout;
    let zpu = i64::from(p.zp_in) + 128;
    let rq = requant_table(p, cout);
    let idx = plan.permute_pattern();
    let perm = plan.rows_per_unit > 1;
    let per_blk = plan.k0() * plan.ninner * NB;
    let nblk = cout.div_ceil(NB);
    let chan_len = no0 * no1 * no2;
    let sw = plan.slot_words;
    let mut slot_ix = [usize::MAX; MAX_SLOTS];
    let mut y0 = 0;
    while y0 < no1 {
        let n_rows = plan.ty.min(no1 - y0);
        slot_ix.fill(usize::MAX);
        for o0 in 0..no0 {
            let Some(runs) = plan.tile_runs(rows, o0, y0, n_rows) else {
                continue;
            };
            let mut xt = [(0usize, 0usize); MAX_K];
            let nx = plan.x_taps(o0, &mut xt);
            let mut taps = [(0usize, 0usize); MAX_K];
            for (t, &(k0, ix)) in taps.iter_mut().zip(xt.iter().take(nx)) {
                let slot = ix % plan.nslots;
                if let Some(s) = slot_ix.get_mut(slot) {
                    if *s != ix {
                        if let Some(dst) = tile.get_mut(slot * sw..(slot + 1) * sw) {
                            stage_slice(plan, input, ix, y0, dst, p.zp_in as i8);
                        }
                        *s = ix;
                    }
                }
                *t = (slot * sw, k0);
            }
            let taps = taps.get(..nx).unwrap_or(&[]);
            for blk in 0..nblk {
                let c0 = blk * NB;
                let mut init = [0i32; NB];
                for (c, v) in init.iter_mut().enumerate() {
                    let co = c0 + c;
                    if co < cout {
                        let s: i64 = taps
                            .iter()
                            .map(|&(_, k0)| {
                                i64::from(
                                    consts
                                        .sum_k0
                                        .get(co)
                                        .and_then(|r| r.get(k0))
                                        .copied()
                                        .unwrap_or(0),
                                )
                            })
                            .sum();
                        let b = i64::from(p.bias.get(co).copied().unwrap_or(0));
                        // In i32 range: |bias| + 255 sum |w| <= i32::MAX (bias_fold_ok).
                        *v = (b - zpu * s) as i32;
                    }
                }
                let rqb = block_requant(&rq, c0);
                let blk_w = wpk.get(blk * per_blk..(blk + 1) * per_blk).unwrap_or(&[]);
                let b = Block {
                    tile: &tile[..],
                    wblk: blk_w,
                    taps,
                    inner: plan.inner(),
                    idx: &idx,
                    init: &init,
                    rq: &rqb,
                    ncout: NB.min(cout - c0),
                    c0,
                    chan_len,
                };
                let obase = (o0 * no1 + y0) * no2;
                let mut units = runs.iter().flat_map(|&(a, b)| plan.units_in(a, b));
                while let Some((t0, o0u, n0)) = units.next() {
                    match units.next() {
                        Some((t1, o1u, n1)) => {
                            let (uo, oo, nn) = ([t0, t1], [obase + o0u, obase + o1u], [n0, n1]);
                            if perm {
                                b.run::<2, true, LEFT>(uo, oo, nn, out);
                            } else {
                                b.run::<2, false, LEFT>(uo, oo, nn, out);
                            }
                        }
                        None => {
                            let (uo, oo, nn) = ([t0], [obase + o0u], [n0]);
                            if perm {
                                b.run::<1, true, LEFT>(uo, oo, nn, out);
                            } else {
                                b.run::<1, false, LEFT>(uo, oo, nn, out);
                            }
                        }
                    }
                }
            }
        }
        y0 += n_rows;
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

/// Stages voxels `v0..v0 + n` of every channel group into `pw` (`[group][chunk]` words).
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn stage_voxels(ch: &Channels<'_>, groups: usize, v0: usize, n: usize, pw: &mut [u32], zp: i8) {
    let mut tmp = [[0i8; PW_CHUNK]; 4];
    let mut runs = Runs::new();
    let mut scanned = false;
    for g in 0..groups {
        // A group of gathered channels only (the hidden state of a fusion conv): staged run
        // by run straight from the source rows, with the vector interleave.
        let gathered = |t: usize| ch.chan(g * 4 + t);
        let pure = (0..4).all(|t| matches!(gathered(t), Chan::Gather(..) | Chan::None))
            && (0..4).any(|t| matches!(gathered(t), Chan::Gather(..)));
        if pure {
            if !scanned {
                if let Chan::Gather(_, map) = (0..4)
                    .map(gathered)
                    .find(|c| matches!(c, Chan::Gather(..)))
                    .unwrap_or(Chan::None)
                {
                    runs.scan(map.get(v0..v0 + n).unwrap_or(&[]));
                }
                scanned = true;
            }
            let Some(dst_g) = pw.get_mut(g * PW_CHUNK..g * PW_CHUNK + n) else {
                continue;
            };
            for (start, len, first) in runs.iter() {
                let mut rows: [Option<&[i8]>; 4] = [None; 4];
                if first != OUTSIDE {
                    for (t, r) in rows.iter_mut().enumerate() {
                        if let Chan::Gather(src, _) = gathered(t) {
                            *r = src.get(first as usize..);
                        }
                    }
                }
                if let Some(d) = dst_g.get_mut(start..start + len) {
                    interleave_u8(rows, 0, 1, d, zp);
                }
            }
            continue;
        }
        let mut kinds = [Chan::None; 4];
        for (t, k) in kinds.iter_mut().enumerate() {
            *k = ch.chan(g * 4 + t);
        }
        let mut rows: [Option<&[i8]>; 4] = [None; 4];
        for ((r, k), tb) in rows.iter_mut().zip(kinds.iter()).zip(tmp.iter_mut()) {
            *r = match *k {
                Chan::Dense(s) => s.get(v0..),
                Chan::None => None,
                Chan::Gather(src, map) => {
                    if !scanned {
                        runs.scan(map.get(v0..v0 + n).unwrap_or(&[]));
                        scanned = true;
                    }
                    let t = tb.get_mut(..n).unwrap_or(&mut []);
                    runs.fill(src, zp, t);
                    Some(&*t)
                }
                other => {
                    let t = tb.get_mut(..n).unwrap_or(&mut []);
                    fill_row(other, v0, zp, t);
                    Some(&*t)
                }
            };
        }
        if let Some(dst) = pw.get_mut(g * PW_CHUNK..g * PW_CHUNK + n) {
            interleave_u8(rows, 0, 1, dst, zp);
        }
    }
}

/// Per-voxel conv `concat(channels) -> cout` (1x1x1 convs, the fusion conv). Returns `false`
/// when not accelerated.
pub(crate) fn pointwise(ch: &Channels<'_>, cout: usize, p: &ConvI8<'_>, out: &mut [i8]) -> bool {
    let cin = ch.cin();
    let groups = cin.div_ceil(4);
    if groups * PW_CHUNK + 2 * L > PW_WORDS {
        return false;
    }
    let mut wpk = [0u32; WPK_WORDS];
    let mut consts = ChannelConsts::new();
    let Some(used) = pack_weights(
        cin,
        4,
        1,
        1,
        cout,
        p.weights,
        &mut wpk,
        &mut consts,
        word_u8,
    ) else {
        return false;
    };
    if !bias_fold_ok(p.bias, consts.abs_sum.get(..cout).unwrap_or(&[])) {
        return false;
    }
    let wpk = wpk.get(..used).unwrap_or(&[]);
    if p.shift.iter().any(|&s| s < 0) {
        // SAFETY: only called when the CPU has AVX-512 F/BW/VL + VNNI (module contract).
        unsafe { pointwise_chunks::<true>(ch, cout, p, wpk, &consts, out) }
    } else {
        // SAFETY: as above.
        unsafe { pointwise_chunks::<false>(ch, cout, p, wpk, &consts, out) }
    }
    true
}

#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
fn pointwise_chunks<const LEFT: bool>(
    ch: &Channels<'_>,
    cout: usize,
    p: &ConvI8<'_>,
    wpk: &[u32],
    consts: &ChannelConsts,
    out: &mut [i8],
) {
    let groups = ch.cin().div_ceil(4);
    let vox = ch.voxels;
    let zpu = i64::from(p.zp_in) + 128;
    let rq = requant_table(p, cout);
    let mut inner = [0u32; 64];
    for (g, v) in inner.iter_mut().enumerate().take(groups) {
        *v = (g * PW_CHUNK) as u32;
    }
    let inner = inner.get(..groups).unwrap_or(&[]);
    let idx = [0u32; 16];
    let per_blk = groups * NB;
    let nblk = cout.div_ceil(NB);
    let mut init_all = [0i32; MAX_COUT];
    for (co, v) in init_all.iter_mut().enumerate().take(cout) {
        let s = i64::from(consts.sum_k0.get(co).map_or(0, |r| r[0]));
        *v = (i64::from(p.bias.get(co).copied().unwrap_or(0)) - zpu * s) as i32;
    }
    let mut pw = [0u32; PW_WORDS];
    let taps = [(0usize, 0usize)];
    let mut v0 = 0;
    while v0 < vox {
        let n = PW_CHUNK.min(vox - v0);
        stage_voxels(ch, groups, v0, n, &mut pw, p.zp_in as i8);
        for blk in 0..nblk {
            let c0 = blk * NB;
            let mut init = [0i32; NB];
            for (c, v) in init.iter_mut().enumerate() {
                *v = init_all.get(c0 + c).copied().unwrap_or(0);
            }
            let rqb = block_requant(&rq, c0);
            let b = Block {
                tile: &pw[..],
                wblk: wpk.get(blk * per_blk..(blk + 1) * per_blk).unwrap_or(&[]),
                taps: &taps,
                inner,
                idx: &idx,
                init: &init,
                rq: &rqb,
                ncout: NB.min(cout - c0),
                c0,
                chan_len: vox,
            };
            let mut u = 0;
            while u < n {
                let n0 = L.min(n - u);
                if u + L < n {
                    let n1 = L.min(n - u - L);
                    b.run::<2, false, LEFT>([u, u + L], [v0 + u, v0 + u + L], [n0, n1], out);
                    u += 2 * L;
                } else {
                    b.run::<1, false, LEFT>([u], [v0 + u], [n0], out);
                    u += L;
                }
            }
        }
        v0 += n;
    }
}

/// Class 1x1x1 conv + argmax (see `reference_i8::class_argmax` for the exact comparison).
/// Returns `false` when not accelerated (more weights than the staging buffers hold, a bias
/// that could saturate, or argmax keys that do not fit i64).
pub(crate) fn class_argmax(
    input: &[i8],
    cin: usize,
    classes: usize,
    vox: usize,
    p: &ConvI8<'_>,
    labels: &mut [u8],
) -> bool {
    let groups = cin.div_ceil(4);
    if groups * PW_CHUNK + 2 * L > PW_WORDS || classes > MAX_COUT || classes * groups > WPK_WORDS {
        return false;
    }
    // Weights `[class][group]`.
    let mut wcls = [0u32; WPK_WORDS];
    let mut abs_sum = [0i64; MAX_COUT];
    let mut sum = [0i64; MAX_COUT];
    for (co, (a_s, s_s)) in abs_sum
        .iter_mut()
        .zip(sum.iter_mut())
        .enumerate()
        .take(classes)
    {
        let Some(w) = p.weights.get(co * cin..(co + 1) * cin) else {
            return false;
        };
        *a_s = w.iter().map(|&x| i64::from(x).abs()).sum();
        *s_s = w.iter().map(|&x| i64::from(x)).sum();
        for g in 0..groups {
            let mut ws = [0i8; 4];
            for (t, v) in ws.iter_mut().enumerate() {
                *v = w.get(g * 4 + t).copied().unwrap_or(0);
            }
            if let Some(d) = wcls.get_mut(co * groups + g) {
                *d = word_u8(&ws);
            }
        }
    }
    if !bias_fold_ok(p.bias, abs_sum.get(..classes).unwrap_or(&[])) {
        return false;
    }
    let zpu = i64::from(p.zp_in) + 128;
    let mut init = [0i32; MAX_COUT];
    for ((v, &s), &b) in init.iter_mut().zip(sum.iter()).zip(p.bias).take(classes) {
        // In i32 range: |bias| + 255 sum |w| <= i32::MAX (bias_fold_ok).
        *v = (i64::from(b) - zpu * s) as i32;
    }
    let uniform = super::super::reference_i8::uniform_multiplier(p);
    let s_max = p.shift.iter().copied().max().unwrap_or(0);
    let mut e = [0u64; MAX_COUT];
    if !uniform {
        for (co, (ev, &asum)) in e.iter_mut().zip(abs_sum.iter()).enumerate().take(classes) {
            let shift = p.shift.get(co).copied().unwrap_or(0);
            let mult = i128::from(p.mult.get(co).copied().unwrap_or(0));
            // 0..=62 (validated shifts). |acc| <= |bias| + 255 sum |w| < 2^31, so
            // |acc * mult| < 2^62; the key must stay below 2^62 after the shift.
            let ex = (s_max - shift) as u32;
            let a = i128::from(p.bias.get(co).copied().unwrap_or(0)).abs() + 255 * i128::from(asum);
            if ex > 62 || a * mult >= (1i128 << 62) >> ex {
                return false;
            }
            *ev = u64::from(ex);
        }
    }
    let init = init.get(..classes).unwrap_or(&[]);
    let wcls = wcls.get(..classes * groups).unwrap_or(&[]);
    let e = e.get(..classes).unwrap_or(&[]);
    let ch = Channels {
        a: input,
        ca: cin,
        b: None,
        cb: 0,
        voxels: vox,
    };
    // SAFETY: only called when the CPU has AVX-512 F/BW/VL + VNNI (module contract).
    unsafe {
        if uniform {
            argmax_chunks::<false>(&ch, groups, wcls, init, p, e, labels);
        } else {
            argmax_chunks::<true>(&ch, groups, wcls, init, p, e, labels);
        }
    }
    true
}

#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
fn argmax_chunks<const KEYS: bool>(
    ch: &Channels<'_>,
    groups: usize,
    wcls: &[u32],
    init: &[i32],
    p: &ConvI8<'_>,
    e: &[u64],
    labels: &mut [u8],
) {
    let vox = ch.voxels;
    let classes = init.len();
    if wcls.len() < classes * groups || e.len() < classes || p.mult.len() < classes {
        return;
    }
    let mut pw = [0u32; PW_WORDS];
    let zero = _mm512_setzero_si512();
    let mut v0 = 0;
    while v0 < vox {
        let n = PW_CHUNK.min(vox - v0);
        stage_voxels(ch, groups, v0, n, &mut pw, p.zp_in as i8);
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
                    // SAFETY: `g * PW_CHUNK + u + L <= groups * PW_CHUNK + L <= PW_WORDS`
                    // (checked by the caller), and `co * groups + g < wcls.len()` (checked
                    // above).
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
        v0 += n;
    }
}

/// int8 `acc = add(acc, up2(src))` (TFLite Add, see [`AddQuant::add`]) over validated
/// lengths. Returns `false` when the rescaled inputs could overflow their i32 sum (then the
/// saturating scalar path is needed).
pub(crate) fn add_upsampled(
    channels: usize,
    fine: Dims3,
    acc: &mut [i8],
    src: &[i8],
    q: &AddQuant,
) -> bool {
    // Largest magnitude of each rescaled input over all 256 int8 values.
    let term = |zp: i32, m: i32, s: i32| {
        (-128..=127)
            .map(|x: i32| {
                let v = (x - zp) << ADD_LEFT_SHIFT;
                i64::from(multiply_by_quantized_multiplier(v, m, s)).abs()
            })
            .max()
            .unwrap_or(0)
    };
    let big = term(q.zp_a, q.mult_a, q.shift_a) + term(q.zp_b, q.mult_b, q.shift_b);
    if big > i64::from(i32::MAX) {
        return false;
    }
    // SAFETY: only called when the CPU has AVX-512 F/BW/VL + VNNI (module contract).
    unsafe {
        if q.shift_a < 0 || q.shift_b < 0 || q.shift_out < 0 {
            add_rows::<true>(channels, fine, acc, src, q);
        } else {
            add_rows::<false>(channels, fine, acc, src, q);
        }
    }
    true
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

/// The constants of an int8 add.
struct AddConsts {
    a: Requant,
    b: Requant,
    out: Requant,
    zp_a: i32,
    zp_b: i32,
}

#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn add_rows<const LEFT: bool>(
    channels: usize,
    fine: Dims3,
    acc: &mut [i8],
    src: &[i8],
    q: &AddQuant,
) {
    let c = coarse_dims(fine);
    let k = AddConsts {
        a: Requant::new(q.mult_a, q.shift_a, 0, 0),
        b: Requant::new(q.mult_b, q.shift_b, 0, 0),
        out: Requant::new(q.mult_out, q.shift_out, q.zp_out, -128),
        zp_a: q.zp_a,
        zp_b: q.zp_b,
    };
    let dup = _mm512_set_epi32(7, 7, 6, 6, 5, 5, 4, 4, 3, 3, 2, 2, 1, 1, 0, 0);
    // Whole vectors of `rv` fine rows (pairs of rows share a coarse row): lane j is fine
    // (row j / z, column j % z) and reads coarse (row (j / z) / 2, column (j % z) / 2).
    let (fz, cz) = (fine.z, c.z);
    let rv = if fz.is_multiple_of(2)
        && L.is_multiple_of(fz)
        && (L / fz == 1 || (L / fz).is_multiple_of(2))
    {
        L / fz
    } else {
        0
    };
    let mut idx = [0u32; 16];
    if rv > 0 {
        for (j, v) in idx.iter_mut().enumerate() {
            *v = (((j / fz) / 2) * cz + (j % fz) / 2) as u32;
        }
    }
    // SAFETY: `idx` is 64 bytes.
    let idxv = unsafe { _mm512_loadu_si512(idx.as_ptr().cast()) };
    let nc_vec = (rv / 2).max(1) * cz;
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
                    store_bytes(add16::<LEFT>(av, s32, &k), acc, off, L);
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
                    store_bytes(add16::<LEFT>(av, s32, &k), a_row, z, n);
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
