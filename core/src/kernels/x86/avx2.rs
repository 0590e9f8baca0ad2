//! AVX2 int8 kernels (`vpmaddwd`, 8 lanes of 2 i16 x i16 products).
//!
//! AVX2 has no exact 8-bit dot product (`vpmaddubsw` saturates its i16 pair sums), so the
//! staged words hold two input channels as i16 `x - zp_in` (the padding is 0, a real zero)
//! and the weights as i16; `vpmaddwd` sums two exact products (`|w (x - zp)| <= 32640`) into
//! i32. The accumulator starts at the bias (exact when [`bias_fold_ok`] holds; otherwise the
//! caller runs the reference) and needs no zero-point correction.
//!
//! Every function here that uses AVX2 is a `#[target_feature]` function; the entry points are
//! only called when [`super::detect`] reports AVX2.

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
const L: usize = 8;
/// Voxels per chunk of the per-voxel kernels.
const PW_CHUNK: usize = 128;
/// Words of the per-voxel staging buffer (64 KiB + slack): up to 128 channels.
const PW_WORDS: usize = 64 * PW_CHUNK + 2 * L;
const _: () = assert!(PW_CHUNK <= super::channels::MAX_RUNS);

/// The i16-pair word of two weights.
fn word_i16(ws: &[i8; 4]) -> u32 {
    u32::from(ws[0] as i16 as u16) | (u32::from(ws[1] as i16 as u16) << 16)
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
        // SAFETY: the slice has 4 bytes; unaligned read.
        (None, Some(s)) if n <= 4 => {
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

/// One block of [`NB`] output channels (see `vnni::Block`).
struct Block<'a> {
    tile: &'a [u32],
    wblk: &'a [u32],
    taps: &'a [(usize, usize)],
    inner: &'a [u32],
    /// Words between the two halves of a two-row unit.
    half_off: usize,
    init: &'a [i32; NB],
    rq: &'a [Requant; NB],
    ncout: usize,
    c0: usize,
    chan_len: usize,
}

impl Block<'_> {
    /// True when every load of a unit at `uoff` stays inside the tile and the weights: a
    /// vector load reads `L` words (halves: 4 words at `+0` and at `+half_off`).
    fn loads_in_bounds(&self, uoff: usize) -> bool {
        let max_inner = self.inner.iter().copied().max().unwrap_or(0) as usize;
        let max_tap = self.taps.iter().map(|t| t.0).max().unwrap_or(0);
        let max_k0 = self.taps.iter().map(|t| t.1).max().unwrap_or(0);
        let wneed = (max_k0 + 1) * self.inner.len() * NB;
        max_tap + max_inner + uoff + L + self.half_off <= self.tile.len()
            && wneed <= self.wblk.len()
    }

    /// Computes one unit at tile offset `uoff` and stores `n` lanes at output offset `ooff`.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn run<const HALVES: bool, const LEFT: bool>(
        &self,
        uoff: usize,
        ooff: usize,
        n: usize,
        out: &mut [i8],
    ) {
        if !self.loads_in_bounds(uoff) {
            return;
        }
        let mut acc = [_mm256_setzero_si256(); NB];
        for (c, v) in acc.iter_mut().enumerate() {
            *v = _mm256_set1_epi32(self.init[c]);
        }
        let tp = self.tile.as_ptr();
        let ninner = self.inner.len();
        for &(sbase, k0) in self.taps {
            let wk = self.wblk.as_ptr().wrapping_add(k0 * ninner * NB);
            for (t, &io) in self.inner.iter().enumerate() {
                let off = sbase + io as usize + uoff;
                // SAFETY: `loads_in_bounds` checked `off + L + half_off <= tile.len()`.
                let a = unsafe {
                    let p = tp.add(off);
                    if HALVES {
                        _mm256_inserti128_si256::<1>(
                            _mm256_castsi128_si256(_mm_loadu_si128(p.cast())),
                            _mm_loadu_si128(p.add(self.half_off).cast()),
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
        for (c, &x) in acc.iter().enumerate().take(self.ncout) {
            let q = requant8::<LEFT>(x, &self.rq[c]);
            store_bytes(q, out, (self.c0 + c) * self.chan_len + ooff, n);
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

fn block_requant(rq: &[Requant; MAX_COUT], c0: usize) -> [Requant; NB] {
    let mut b = [Requant::default(); NB];
    for (c, r) in b.iter_mut().enumerate() {
        *r = rq.get(c0 + c).copied().unwrap_or_default();
    }
    b
}

fn block_init(p: &ConvI8<'_>, c0: usize, cout: usize) -> [i32; NB] {
    let mut init = [0i32; NB];
    for (c, v) in init.iter_mut().enumerate() {
        if c0 + c < cout {
            *v = p.bias.get(c0 + c).copied().unwrap_or(0);
        }
    }
    init
}

/// int8 2D/3D conv over a checked geometry; `false` (nothing written) when not accelerated.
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
    let Some(plan) = TilePlan::new(g, L, 2, RowPacking::Halves) else {
        return false;
    };
    let mut wpk = [0u32; WPK_WORDS];
    let mut consts = ChannelConsts::new();
    let [a0, a1, a2] = g.ax;
    let Some(used) = pack_weights(
        g.cin,
        2,
        a0.k,
        a1.k * a2.k,
        g.cout,
        p.weights,
        &mut wpk,
        &mut consts,
        word_i16,
    ) else {
        return false;
    };
    if !bias_fold_ok(p.bias, consts.abs_sum.get(..g.cout).unwrap_or(&[])) {
        return false;
    }
    let mut tile = [0u32; TILE_WORDS];
    let wpk = wpk.get(..used).unwrap_or(&[]);
    if p.shift.iter().any(|&s| s < 0) {
        // SAFETY: only called when the CPU has AVX2 (module contract).
        unsafe { conv_tiles::<true>(&plan, g, input, p, rows, wpk, &mut tile, out) }
    } else {
        // SAFETY: as above.
        unsafe { conv_tiles::<false>(&plan, g, input, p, rows, wpk, &mut tile, out) }
    }
    true
}

#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
fn conv_tiles<const LEFT: bool>(
    plan: &TilePlan,
    g: &Geom,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &RowWindow,
    wpk: &[u32],
    tile: &mut [u32; TILE_WORDS],
    out: &mut [i8],
) {
    let [_, a1, a2] = plan.ax;
    let (no0, no1, no2) = (plan.ax[0].n_out, a1.n_out, a2.n_out);
    let cout = g.cout;
    let rq = requant_table(p, cout);
    let halves = plan.rows_per_unit > 1;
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
                let init = block_init(p, c0, cout);
                let rqb = block_requant(&rq, c0);
                let b = Block {
                    tile: &tile[..],
                    wblk: wpk.get(blk * per_blk..(blk + 1) * per_blk).unwrap_or(&[]),
                    taps,
                    inner: plan.inner(),
                    half_off: if halves { plan.cz } else { 0 },
                    init: &init,
                    rq: &rqb,
                    ncout: NB.min(cout - c0),
                    c0,
                    chan_len,
                };
                let obase = (o0 * no1 + y0) * no2;
                for (toff, ooff, n) in runs.iter().flat_map(|&(a, b)| plan.units_in(a, b)) {
                    if halves {
                        b.run::<true, LEFT>(toff, obase + ooff, n, out);
                    } else {
                        b.run::<false, LEFT>(toff, obase + ooff, n, out);
                    }
                }
            }
        }
        y0 += n_rows;
    }
}

/// Stages voxels `v0..v0 + n` of every channel pair into `pw` (`[group][chunk]` words).
#[target_feature(enable = "avx2")]
fn stage_voxels(ch: &Channels<'_>, groups: usize, v0: usize, n: usize, pw: &mut [u32], zp: i8) {
    let mut tmp = [[0i8; PW_CHUNK]; 2];
    let mut runs = Runs::new();
    let mut scanned = false;
    for g in 0..groups {
        // A group of gathered channels only (the hidden state of a fusion conv): staged run
        // by run straight from the source rows, with the vector interleave.
        let gathered = |t: usize| ch.chan(g * 2 + t);
        let pure = (0..2).all(|t| matches!(gathered(t), Chan::Gather(..) | Chan::None))
            && (0..2).any(|t| matches!(gathered(t), Chan::Gather(..)));
        if pure {
            if !scanned {
                if let Chan::Gather(_, map) = (0..2)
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
                let mut rows: [Option<&[i8]>; 2] = [None; 2];
                if first != OUTSIDE {
                    for (t, r) in rows.iter_mut().enumerate() {
                        if let Chan::Gather(src, _) = gathered(t) {
                            *r = src.get(first as usize..);
                        }
                    }
                }
                if let Some(d) = dst_g.get_mut(start..start + len) {
                    interleave_i16(rows, 0, 1, d, zp);
                }
            }
            continue;
        }
        let mut rows: [Option<&[i8]>; 2] = [None; 2];
        for (t, (r, tb)) in rows.iter_mut().zip(tmp.iter_mut()).enumerate() {
            *r = match ch.chan(g * 2 + t) {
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
            interleave_i16(rows, 0, 1, dst, zp);
        }
    }
}

/// Per-voxel conv `concat(channels) -> cout`; `false` when not accelerated.
pub(crate) fn pointwise(ch: &Channels<'_>, cout: usize, p: &ConvI8<'_>, out: &mut [i8]) -> bool {
    let cin = ch.cin();
    let groups = cin.div_ceil(2);
    if groups * PW_CHUNK + 2 * L > PW_WORDS {
        return false;
    }
    let mut wpk = [0u32; WPK_WORDS];
    let mut consts = ChannelConsts::new();
    let Some(used) = pack_weights(
        cin,
        2,
        1,
        1,
        cout,
        p.weights,
        &mut wpk,
        &mut consts,
        word_i16,
    ) else {
        return false;
    };
    if !bias_fold_ok(p.bias, consts.abs_sum.get(..cout).unwrap_or(&[])) {
        return false;
    }
    let wpk = wpk.get(..used).unwrap_or(&[]);
    if p.shift.iter().any(|&s| s < 0) {
        // SAFETY: only called when the CPU has AVX2 (module contract).
        unsafe { pointwise_chunks::<true>(ch, cout, p, wpk, out) }
    } else {
        // SAFETY: as above.
        unsafe { pointwise_chunks::<false>(ch, cout, p, wpk, out) }
    }
    true
}

#[target_feature(enable = "avx2")]
fn pointwise_chunks<const LEFT: bool>(
    ch: &Channels<'_>,
    cout: usize,
    p: &ConvI8<'_>,
    wpk: &[u32],
    out: &mut [i8],
) {
    let groups = ch.cin().div_ceil(2);
    let vox = ch.voxels;
    let rq = requant_table(p, cout);
    let mut inner = [0u32; 64];
    for (g, v) in inner.iter_mut().enumerate().take(groups) {
        *v = (g * PW_CHUNK) as u32;
    }
    let inner = inner.get(..groups).unwrap_or(&[]);
    let per_blk = groups * NB;
    let nblk = cout.div_ceil(NB);
    let mut pw = [0u32; PW_WORDS];
    let taps = [(0usize, 0usize)];
    let mut v0 = 0;
    while v0 < vox {
        let n = PW_CHUNK.min(vox - v0);
        stage_voxels(ch, groups, v0, n, &mut pw, p.zp_in as i8);
        for blk in 0..nblk {
            let c0 = blk * NB;
            let init = block_init(p, c0, cout);
            let rqb = block_requant(&rq, c0);
            let b = Block {
                tile: &pw[..],
                wblk: wpk.get(blk * per_blk..(blk + 1) * per_blk).unwrap_or(&[]),
                taps: &taps,
                inner,
                half_off: 0,
                init: &init,
                rq: &rqb,
                ncout: NB.min(cout - c0),
                c0,
                chan_len: vox,
            };
            let mut u = 0;
            while u < n {
                b.run::<false, LEFT>(u, v0 + u, L.min(n - u), out);
                u += L;
            }
        }
        v0 += n;
    }
}

/// Class 1x1x1 conv + argmax (see `vnni::class_argmax`); `false` when not accelerated.
pub(crate) fn class_argmax(
    input: &[i8],
    cin: usize,
    classes: usize,
    vox: usize,
    p: &ConvI8<'_>,
    labels: &mut [u8],
) -> bool {
    let groups = cin.div_ceil(2);
    if groups * PW_CHUNK + 2 * L > PW_WORDS || classes > MAX_COUT || classes * groups > WPK_WORDS {
        return false;
    }
    let mut wcls = [0u32; WPK_WORDS];
    let mut abs_sum = [0i64; MAX_COUT];
    for (co, a_s) in abs_sum.iter_mut().enumerate().take(classes) {
        let Some(w) = p.weights.get(co * cin..(co + 1) * cin) else {
            return false;
        };
        *a_s = w.iter().map(|&x| i64::from(x).abs()).sum();
        for g in 0..groups {
            let ws = [
                w.get(2 * g).copied().unwrap_or(0),
                w.get(2 * g + 1).copied().unwrap_or(0),
                0,
                0,
            ];
            if let Some(d) = wcls.get_mut(co * groups + g) {
                *d = word_i16(&ws);
            }
        }
    }
    if !bias_fold_ok(p.bias, abs_sum.get(..classes).unwrap_or(&[])) {
        return false;
    }
    let uniform = super::super::reference_i8::uniform_multiplier(p);
    let s_max = p.shift.iter().copied().max().unwrap_or(0);
    let mut e = [0u64; MAX_COUT];
    if !uniform {
        for (co, (ev, &asum)) in e.iter_mut().zip(abs_sum.iter()).enumerate().take(classes) {
            let ex = (s_max - p.shift.get(co).copied().unwrap_or(0)) as u32;
            let mult = i128::from(p.mult.get(co).copied().unwrap_or(0));
            let a = i128::from(p.bias.get(co).copied().unwrap_or(0)).abs() + 255 * i128::from(asum);
            if ex > 62 || (a * mult) >= (1i128 << 62) >> ex {
                return false;
            }
            *ev = u64::from(ex);
        }
    }
    let ch = Channels {
        a: input,
        ca: cin,
        b: None,
        cb: 0,
        voxels: vox,
    };
    let wcls = wcls.get(..classes * groups).unwrap_or(&[]);
    let e = e.get(..classes).unwrap_or(&[]);
    // SAFETY: only called when the CPU has AVX2 (module contract).
    unsafe {
        if uniform {
            argmax_chunks::<false>(&ch, groups, classes, wcls, p, e, labels);
        } else {
            argmax_chunks::<true>(&ch, groups, classes, wcls, p, e, labels);
        }
    }
    true
}

#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
fn argmax_chunks<const KEYS: bool>(
    ch: &Channels<'_>,
    groups: usize,
    classes: usize,
    wcls: &[u32],
    p: &ConvI8<'_>,
    e: &[u64],
    labels: &mut [u8],
) {
    let vox = ch.voxels;
    if wcls.len() < classes * groups
        || e.len() < classes
        || p.mult.len() < classes
        || p.bias.len() < classes
    {
        return;
    }
    let mut pw = [0u32; PW_WORDS];
    let zero = _mm256_setzero_si256();
    let mut v0 = 0;
    while v0 < vox {
        let n = PW_CHUNK.min(vox - v0);
        stage_voxels(ch, groups, v0, n, &mut pw, p.zp_in as i8);
        let mut u = 0;
        while u < n {
            let nl = L.min(n - u);
            let (mut best, mut arg) = (zero, zero);
            let (mut best_lo, mut best_hi, mut arg_lo, mut arg_hi) = (zero, zero, zero, zero);
            for (co, ((&bias_c, &mult_c), &e_c)) in p
                .bias
                .iter()
                .zip(p.mult.iter())
                .zip(e.iter())
                .enumerate()
                .take(classes)
            {
                let mut acc = _mm256_set1_epi32(bias_c);
                for g in 0..groups {
                    // SAFETY: `g * PW_CHUNK + u + L <= PW_WORDS` (groups checked by the
                    // caller, `u < PW_CHUNK`) and `co * groups + g < wcls.len()` (above).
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
        v0 += n;
    }
}

/// int8 `acc = add(acc, up2(src))` over validated lengths (see `vnni::add_upsampled`).
pub(crate) fn add_upsampled(
    channels: usize,
    fine: Dims3,
    acc: &mut [i8],
    src: &[i8],
    q: &AddQuant,
) -> bool {
    let term = |zp: i32, m: i32, s: i32| {
        (-128..=127)
            .map(|x: i32| {
                i64::from(multiply_by_quantized_multiplier(
                    (x - zp) << ADD_LEFT_SHIFT,
                    m,
                    s,
                ))
                .abs()
            })
            .max()
            .unwrap_or(0)
    };
    if term(q.zp_a, q.mult_a, q.shift_a) + term(q.zp_b, q.mult_b, q.shift_b) > i64::from(i32::MAX) {
        return false;
    }
    // SAFETY: only called when the CPU has AVX2 (module contract).
    unsafe {
        if q.shift_a < 0 || q.shift_b < 0 || q.shift_out < 0 {
            add_rows::<true>(channels, fine, acc, src, q);
        } else {
            add_rows::<false>(channels, fine, acc, src, q);
        }
    }
    true
}

/// The constants of an int8 add.
struct AddConsts {
    a: Requant,
    b: Requant,
    out: Requant,
    zp_a: i32,
    zp_b: i32,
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

#[target_feature(enable = "avx2")]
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
    let dup = _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3);
    // Whole vectors of `rv` fine rows (see `vnni::add_rows`).
    let (fz, cz) = (fine.z, c.z);
    let rv = if fz.is_multiple_of(2)
        && L.is_multiple_of(fz)
        && (L / fz == 1 || (L / fz).is_multiple_of(2))
    {
        L / fz
    } else {
        0
    };
    let mut idx = [0i32; 8];
    if rv > 0 {
        for (j, v) in idx.iter_mut().enumerate() {
            *v = (((j / fz) / 2) * cz + (j % fz) / 2) as i32;
        }
    }
    // SAFETY: `idx` is 32 bytes.
    let idxv = unsafe { _mm256_loadu_si256(idx.as_ptr().cast()) };
    let nc_vec = (rv / 2).max(1) * cz;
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
                    store_bytes(add8::<LEFT>(av, s32, &k), acc, off, L);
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
                    store_bytes(add8::<LEFT>(av, s32, &k), a_row, z, n);
                    z += n;
                }
            }
        }
    }
}
