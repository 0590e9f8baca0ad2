//! The drivers of the x86 int8 kernels, written once for both instruction-set levels over the
//! small [`Isa`] trait (the tract-linalg split: the loops, tables and fallbacks here, the
//! vector code in `avx2.rs` / `vnni.rs`; `docs/kernels.md`).
//!
//! A driver decides whether a call is accelerated (shape and bias bounds, `false` otherwise:
//! the caller runs the reference), packs the weights, builds the per-channel constants and
//! walks the tiles, chunks and blocks; an [`Isa`] stages inputs into 32-bit words and computes
//! the vectors. The two levels differ only in what the trait states:
//!
//! | | AVX2 | AVX-512 VNNI |
//! |---|---|---|
//! | lanes (i32) | 8 | 16 |
//! | channels per staged word | 2 (i16 `x - zp`) | 4 (u8 `x + 128`) |
//! | rows narrower than a vector | two half-width loads | two-source permute |
//! | zero-point term folded into the bias | none | `(zp + 128) sum w` |
//!
//! The drivers are safe code; an [`Isa`] value exists only when its CPU features are present
//! (its constructor runs the detection), which is what makes the `#[target_feature]` calls
//! behind its methods sound.

use super::super::requant::{multiply_by_quantized_multiplier, AddQuant, ADD_LEFT_SHIFT};
use super::super::rows::RowWindow;
use super::super::shapes::{ConvCall, Geom};
use super::super::simd::{lower_clamp, Requant};
use super::super::upsample::coarse_dims;
use super::super::{reference_i8, ConvI8, MAX_K, OUTSIDE};
use super::channels::{fill_row, Chan, Channels, Runs, MAX_RUNS};
use super::plan::{
    bias_fold_ok, pack_weights, ChannelConsts, RowPacking, TilePlan, MAX_COUT, MAX_SLOTS, NB,
    TILE_WORDS, WPK_WORDS,
};
use crate::config::Dims3;

/// Voxels per chunk of the per-voxel kernels.
pub(super) const PW_CHUNK: usize = 128;
/// Most lanes of a level (AVX-512: 16 i32).
const MAX_LANES: usize = 16;
/// Words of the per-voxel staging buffer: up to 64 channel groups of a chunk, plus the slack
/// of one two-vector load.
pub(super) const PW_WORDS: usize = 64 * PW_CHUNK + 2 * MAX_LANES;
const _: () = assert!(PW_CHUNK <= MAX_RUNS);

/// One vector of outputs: `(tile offset, output offset within the channel, lanes)`.
pub(super) type Unit = (usize, usize, usize);

/// What an x86 instruction-set level provides to the drivers. Implemented by zero-sized
/// tokens that can only be constructed when the CPU (and OS) support the level.
pub(super) trait Isa: Copy {
    /// i32 lanes of one vector.
    const LANES: usize;
    /// Input channels per staged 32-bit word.
    const CHANS_PER_WORD: usize;
    /// How rows narrower than a vector are packed.
    const PACKING: RowPacking;
    /// Longest padded input row (words, times the z stride) the staging takes.
    const MAX_ROW: usize;

    /// The packed weight word of (up to) [`Self::CHANS_PER_WORD`] weights.
    fn word(ws: &[i8; 4]) -> u32;

    /// The constant `z` with `sum w (x - zp_in) = (staged dot product) - z sum w`, folded into
    /// the initial accumulators (0 when the staged values are `x - zp_in` themselves).
    fn zp_fold(zp_in: i32) -> i64;

    /// Stages input slice `ix` into one ring slot (`dst`, `plan.slot_words` words) for the
    /// y-tile starting at output row `y0`, the padding as the zero point `zp`.
    fn stage_slice(
        self,
        plan: &TilePlan,
        input: &[i8],
        ix: usize,
        y0: usize,
        dst: &mut [u32],
        zp: i8,
    );

    /// Fills `dst` with the staged words of columns `0..dst.len()` of
    /// [`Self::CHANS_PER_WORD`] channel rows (`None`: a missing channel, staged as a real
    /// zero; a row may extend past the columns used).
    fn interleave(self, rows: &[Option<&[i8]>], dst: &mut [u32], zp: i8);

    /// Computes and stores the vectors `units` of block `b` (`multi_row`: the units pack
    /// several rows, see [`Self::PACKING`]; `LEFT`: some channel has a left shift).
    fn run_units<const LEFT: bool>(
        self,
        b: &Block<'_>,
        multi_row: bool,
        units: impl Iterator<Item = Unit>,
        out: &mut [i8],
    );

    /// The class argmax of voxels `v0..v0 + n` (`at = (groups, n, v0)`) from the staged chunk
    /// `pw` (`groups` words per voxel, [`PW_CHUNK`] apart), weights `wcls` `[class][group]`, initial accumulators
    /// `init` (one per class) and key exponents `e` (`KEYS`: compare the i64 keys
    /// `(acc * mult) << e` instead of the accumulators).
    #[allow(clippy::too_many_arguments)]
    fn argmax_chunk<const KEYS: bool>(
        self,
        pw: &[u32; PW_WORDS],
        at: (usize, usize, usize),
        wcls: &[u32],
        init: &[i32],
        p: &ConvI8<'_>,
        e: &[u64],
        labels: &mut [u8],
    );

    /// `acc = add(acc, up2(src))` over validated lengths, when no i32 sum can overflow.
    fn add_rows<const LEFT: bool>(
        self,
        channels: usize,
        fine: Dims3,
        acc: &mut [i8],
        src: &[i8],
        k: &AddConsts,
    );
}

/// The methods of an [`Isa`] implementation that forward to the level module's
/// `#[target_feature]` functions of the same names (`stage_slice`, `interleave_ROWS` as
/// `$interleave` over `$rows` channel rows, `run_units`, `argmax_chunk`, `add_rows`). Invoked
/// inside `impl Isa for Token`, where a `Token` value exists only when its CPU features are
/// present.
macro_rules! forward_isa {
    ($interleave:ident, $rows:expr) => {
        fn stage_slice(
            self,
            plan: &TilePlan,
            input: &[i8],
            ix: usize,
            y0: usize,
            dst: &mut [u32],
            zp: i8,
        ) {
            // SAFETY: `self` exists only when the CPU has the level's features (its `new`).
            unsafe { stage_slice(plan, input, ix, y0, dst, zp) }
        }

        fn interleave(self, rows: &[Option<&[i8]>], dst: &mut [u32], zp: i8) {
            let rows = $rows.map(|t: usize| rows.get(t).copied().flatten());
            // SAFETY: as above.
            unsafe { $interleave(rows, 0, 1, dst, zp) }
        }

        fn run_units<const LEFT: bool>(
            self,
            b: &Block<'_>,
            multi_row: bool,
            units: impl Iterator<Item = Unit>,
            out: &mut [i8],
        ) {
            // SAFETY: as above.
            unsafe { run_units::<LEFT>(b, multi_row, units, out) }
        }

        fn argmax_chunk<const KEYS: bool>(
            self,
            pw: &[u32; PW_WORDS],
            at: (usize, usize, usize),
            wcls: &[u32],
            init: &[i32],
            p: &ConvI8<'_>,
            e: &[u64],
            labels: &mut [u8],
        ) {
            // SAFETY: as above.
            unsafe { argmax_chunk::<KEYS>(pw, at, wcls, init, p, e, labels) }
        }

        fn add_rows<const LEFT: bool>(
            self,
            channels: usize,
            fine: Dims3,
            acc: &mut [i8],
            src: &[i8],
            k: &AddConsts,
        ) {
            // SAFETY: as above.
            unsafe { add_rows::<LEFT>(channels, fine, acc, src, k) }
        }
    };
}
pub(super) use forward_isa;

/// Dot products of the vectors ("units") of one block of [`NB`] output channels, and their
/// requantized stores.
pub(super) struct Block<'a> {
    /// The staged tile (or per-voxel staging buffer).
    pub tile: &'a [u32],
    /// The block's packed weights `[k0][inner][c]`.
    pub wblk: &'a [u32],
    /// `(slot base, k0)` of the valid x taps.
    pub taps: &'a [(usize, usize)],
    /// Offsets of the inner taps within a slot.
    pub inner: &'a [u32],
    /// Words between the two halves of a two-row unit ([`RowPacking::Halves`]).
    pub half_off: usize,
    /// Two-source permute pattern of multi-row units ([`RowPacking::Permute`]).
    pub idx: &'a [u32; 16],
    /// Initial accumulators (bias minus the folded zero-point term).
    pub init: &'a [i32; NB],
    /// Requantization of the block's channels.
    pub rq: &'a [Requant; NB],
    /// Output channels of the block that exist.
    pub ncout: usize,
    /// First output channel of the block.
    pub c0: usize,
    /// Output elements per channel.
    pub chan_len: usize,
}

impl Block<'_> {
    /// True when every load of a unit at tile offsets up to `max_uoff` stays inside the tile
    /// and the packed weights: a unit's vector load reads `span` words from slot base + inner
    /// offset + unit offset, and x tap `k0` reads weights `k0 * inner.len() * NB ..` of `wblk`.
    pub fn loads_in_bounds(&self, max_uoff: usize, span: usize) -> bool {
        let max_inner = self.inner.iter().copied().max().unwrap_or(0) as usize;
        let max_tap = self.taps.iter().map(|t| t.0).max().unwrap_or(0);
        let max_k0 = self.taps.iter().map(|t| t.1).max().unwrap_or(0);
        let wneed = (max_k0 + 1) * self.inner.len() * NB;
        max_tap + max_inner + max_uoff + span <= self.tile.len() && wneed <= self.wblk.len()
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

/// True when some channel's requantization shifts left (the kernels' `LEFT` variant).
fn any_left(p: &ConvI8<'_>) -> bool {
    p.shift.iter().any(|&s| s < 0)
}

/// int8 2D/3D conv over a checked geometry (the caller ran the reference checks). Returns
/// `false`, writing nothing, when the shape or parameters are outside what the kernel
/// accelerates (then the caller runs the reference).
pub(super) fn conv<I: Isa>(isa: I, c: &ConvCall<'_>, out: &mut [i8]) -> bool {
    let ConvCall { g, input, p, rows } = *c;
    if g.is_pointwise() {
        let ch = Channels {
            a: input,
            ca: g.cin,
            b: None,
            cb: 0,
            voxels: g.out_vox(),
        };
        return pointwise(isa, &ch, g.cout, p, out);
    }
    let Some(plan) = TilePlan::new(g, I::LANES, I::CHANS_PER_WORD, I::PACKING) else {
        return false;
    };
    if plan.cz * plan.ax[2].stride > I::MAX_ROW {
        return false;
    }
    let mut wpk = [0u32; WPK_WORDS];
    let mut consts = ChannelConsts::new();
    let [a0, a1, a2] = g.ax;
    let Some(used) = pack_weights(
        g.cin,
        I::CHANS_PER_WORD,
        a0.k,
        a1.k * a2.k,
        g.cout,
        p.weights,
        &mut wpk,
        &mut consts,
        I::word,
    ) else {
        return false;
    };
    if !bias_fold_ok(p.bias, consts.abs_sum.get(..g.cout).unwrap_or(&[])) {
        return false;
    }
    let mut tile = [0u32; TILE_WORDS];
    let wpk = wpk.get(..used).unwrap_or(&[]);
    let k = TileConv {
        plan: &plan,
        g,
        input,
        p,
        rows,
        wpk,
        consts: &consts,
    };
    if any_left(p) {
        conv_tiles::<I, true>(isa, &k, &mut tile, out);
    } else {
        conv_tiles::<I, false>(isa, &k, &mut tile, out);
    }
    true
}

/// The read-only arguments of [`conv_tiles`].
struct TileConv<'a> {
    plan: &'a TilePlan,
    g: &'a Geom,
    input: &'a [i8],
    p: &'a ConvI8<'a>,
    rows: &'a RowWindow,
    wpk: &'a [u32],
    consts: &'a ChannelConsts,
}

/// The tiles of a conv: per output y-tile and x plane, stage the x slices of the valid taps
/// (a ring of slots, each staged once per y-tile), then every block of [`NB`] channels over
/// the units of the rows `rows` asks for.
fn conv_tiles<I: Isa, const LEFT: bool>(
    isa: I,
    k: &TileConv<'_>,
    tile: &mut [u32; TILE_WORDS],
    out: &mut [i8],
) {
    let (plan, p) = (k.plan, k.p);
    let [_, a1, a2] = plan.ax;
    let (no0, no1, no2) = (plan.ax[0].n_out, a1.n_out, a2.n_out);
    let cout = k.g.cout;
    let zpu = I::zp_fold(p.zp_in);
    let rq = requant_table(p, cout);
    let idx = plan.permute_pattern();
    let multi_row = plan.rows_per_unit > 1;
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
            let Some(runs) = plan.tile_runs(k.rows, o0, y0, n_rows) else {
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
                            isa.stage_slice(plan, k.input, ix, y0, dst, p.zp_in as i8);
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
                                    k.consts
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
                let b = Block {
                    tile: &tile[..],
                    wblk: k.wpk.get(blk * per_blk..(blk + 1) * per_blk).unwrap_or(&[]),
                    taps,
                    inner: plan.inner(),
                    half_off: if multi_row { plan.cz } else { 0 },
                    idx: &idx,
                    init: &init,
                    rq: &rqb,
                    ncout: NB.min(cout - c0),
                    c0,
                    chan_len,
                };
                let obase = (o0 * no1 + y0) * no2;
                let units = runs
                    .iter()
                    .flat_map(|&(a, b)| plan.units_in(a, b))
                    .map(|(t, o, n)| (t, obase + o, n));
                isa.run_units::<LEFT>(&b, multi_row, units, out);
            }
        }
        y0 += n_rows;
    }
}

/// Stages voxels `v0..v0 + n` of every channel group into `pw` (`[group][chunk]` words).
fn stage_voxels<I: Isa>(
    isa: I,
    ch: &Channels<'_>,
    groups: usize,
    (v0, n): (usize, usize),
    pw: &mut [u32],
    zp: i8,
) {
    let w = I::CHANS_PER_WORD;
    let mut tmp = [[0i8; PW_CHUNK]; 4];
    let mut runs = Runs::new();
    let mut scanned = false;
    for g in 0..groups {
        // A group of gathered channels only (the hidden state of a fusion conv): staged run
        // by run straight from the source rows, with the vector interleave.
        let gathered = |t: usize| ch.chan(g * w + t);
        let pure = (0..w).all(|t| matches!(gathered(t), Chan::Gather(..) | Chan::None))
            && (0..w).any(|t| matches!(gathered(t), Chan::Gather(..)));
        if pure {
            if !scanned {
                if let Chan::Gather(_, map) = (0..w)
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
                    for (t, r) in rows.iter_mut().enumerate().take(w) {
                        if let Chan::Gather(src, _) = gathered(t) {
                            *r = src.get(first as usize..);
                        }
                    }
                }
                if let Some(d) = dst_g.get_mut(start..start + len) {
                    isa.interleave(rows.get(..w).unwrap_or(&[]), d, zp);
                }
            }
            continue;
        }
        let mut rows: [Option<&[i8]>; 4] = [None; 4];
        for (t, (r, tb)) in rows.iter_mut().zip(tmp.iter_mut()).enumerate().take(w) {
            *r = match ch.chan(g * w + t) {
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
            isa.interleave(rows.get(..w).unwrap_or(&[]), dst, zp);
        }
    }
}

/// Per-voxel conv `concat(channels) -> cout` (1x1x1 convs, the fusion conv). Returns `false`
/// when not accelerated.
pub(super) fn pointwise<I: Isa>(
    isa: I,
    ch: &Channels<'_>,
    cout: usize,
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> bool {
    let cin = ch.cin();
    let groups = cin.div_ceil(I::CHANS_PER_WORD);
    if groups * PW_CHUNK + 2 * I::LANES > PW_WORDS {
        return false;
    }
    let mut wpk = [0u32; WPK_WORDS];
    let mut consts = ChannelConsts::new();
    let Some(used) = pack_weights(
        cin,
        I::CHANS_PER_WORD,
        1,
        1,
        cout,
        p.weights,
        &mut wpk,
        &mut consts,
        I::word,
    ) else {
        return false;
    };
    if !bias_fold_ok(p.bias, consts.abs_sum.get(..cout).unwrap_or(&[])) {
        return false;
    }
    let wpk = wpk.get(..used).unwrap_or(&[]);
    if any_left(p) {
        pointwise_chunks::<I, true>(isa, ch, cout, p, wpk, &consts, out);
    } else {
        pointwise_chunks::<I, false>(isa, ch, cout, p, wpk, &consts, out);
    }
    true
}

fn pointwise_chunks<I: Isa, const LEFT: bool>(
    isa: I,
    ch: &Channels<'_>,
    cout: usize,
    p: &ConvI8<'_>,
    wpk: &[u32],
    consts: &ChannelConsts,
    out: &mut [i8],
) {
    let l = I::LANES;
    let groups = ch.cin().div_ceil(I::CHANS_PER_WORD);
    let vox = ch.voxels;
    let zpu = I::zp_fold(p.zp_in);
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
        // In i32 range: |bias| + 255 sum |w| <= i32::MAX (bias_fold_ok).
        *v = (i64::from(p.bias.get(co).copied().unwrap_or(0)) - zpu * s) as i32;
    }
    let mut pw = [0u32; PW_WORDS];
    let taps = [(0usize, 0usize)];
    let mut v0 = 0;
    while v0 < vox {
        let n = PW_CHUNK.min(vox - v0);
        stage_voxels(isa, ch, groups, (v0, n), &mut pw, p.zp_in as i8);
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
                half_off: 0,
                idx: &idx,
                init: &init,
                rq: &rqb,
                ncout: NB.min(cout - c0),
                c0,
                chan_len: vox,
            };
            let units = (0..n).step_by(l).map(|u| (u, v0 + u, l.min(n - u)));
            isa.run_units::<LEFT>(&b, false, units, out);
        }
        v0 += n;
    }
}

/// Class 1x1x1 conv + argmax (see `reference_i8::class_argmax` for the exact comparison).
/// Returns `false` when not accelerated (more weights than the staging buffers hold, a bias
/// that could saturate, or argmax keys that do not fit i64).
pub(super) fn class_argmax<I: Isa>(
    isa: I,
    input: &[i8],
    (cin, classes, vox): (usize, usize, usize),
    p: &ConvI8<'_>,
    labels: &mut [u8],
) -> bool {
    let cpw = I::CHANS_PER_WORD;
    let groups = cin.div_ceil(cpw);
    if groups * PW_CHUNK + 2 * I::LANES > PW_WORDS
        || classes > MAX_COUT
        || classes * groups > WPK_WORDS
    {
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
            for (t, v) in ws.iter_mut().enumerate().take(cpw) {
                *v = w.get(g * cpw + t).copied().unwrap_or(0);
            }
            if let Some(d) = wcls.get_mut(co * groups + g) {
                *d = I::word(&ws);
            }
        }
    }
    if !bias_fold_ok(p.bias, abs_sum.get(..classes).unwrap_or(&[])) {
        return false;
    }
    let zpu = I::zp_fold(p.zp_in);
    let mut init = [0i32; MAX_COUT];
    for ((v, &s), &b) in init.iter_mut().zip(sum.iter()).zip(p.bias).take(classes) {
        // In i32 range: |bias| + 255 sum |w| <= i32::MAX (bias_fold_ok).
        *v = (i64::from(b) - zpu * s) as i32;
    }
    let uniform = reference_i8::uniform_multiplier(p);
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
    let k = Argmax {
        ch: Channels {
            a: input,
            ca: cin,
            b: None,
            cb: 0,
            voxels: vox,
        },
        groups,
        wcls: wcls.get(..classes * groups).unwrap_or(&[]),
        init: init.get(..classes).unwrap_or(&[]),
        p,
        e: e.get(..classes).unwrap_or(&[]),
    };
    if uniform {
        argmax_chunks::<I, false>(isa, &k, labels);
    } else {
        argmax_chunks::<I, true>(isa, &k, labels);
    }
    true
}

/// The arguments of [`argmax_chunks`].
struct Argmax<'a> {
    ch: Channels<'a>,
    groups: usize,
    wcls: &'a [u32],
    init: &'a [i32],
    p: &'a ConvI8<'a>,
    e: &'a [u64],
}

fn argmax_chunks<I: Isa, const KEYS: bool>(isa: I, k: &Argmax<'_>, labels: &mut [u8]) {
    let vox = k.ch.voxels;
    let classes = k.init.len();
    if k.wcls.len() < classes * k.groups || k.e.len() < classes || k.p.mult.len() < classes {
        return;
    }
    let mut pw = [0u32; PW_WORDS];
    let mut v0 = 0;
    while v0 < vox {
        let n = PW_CHUNK.min(vox - v0);
        stage_voxels(isa, &k.ch, k.groups, (v0, n), &mut pw, k.p.zp_in as i8);
        let at = (k.groups, n, v0);
        isa.argmax_chunk::<KEYS>(&pw, at, k.wcls, k.init, k.p, k.e, labels);
        v0 += n;
    }
}

/// The constants of an int8 add: both inputs' rescaling (no zero point, no clamp) and the
/// output requantization.
pub(super) struct AddConsts {
    /// Rescaling of the accumulator input.
    pub a: Requant,
    /// Rescaling of the upsampled input.
    pub b: Requant,
    /// Requantization of the sum.
    pub out: Requant,
    /// Zero point of `a`.
    pub zp_a: i32,
    /// Zero point of `b`.
    pub zp_b: i32,
    /// Fine z rows per whole vector (pairs of rows share a coarse row), 0 when rows do not
    /// tile a vector.
    pub rv: usize,
    /// The coarse word of each lane of a whole vector: lane `j` is fine (row `j / z`,
    /// column `j % z`) and reads coarse (row `(j / z) / 2`, column `(j % z) / 2`).
    pub idx: [u32; 16],
    /// Coarse bytes a whole vector reads.
    pub nc_vec: usize,
}

impl AddConsts {
    /// The constants of `q` on fine grid `fine` for vectors of `lanes` i32.
    fn new(q: &AddQuant, fine: Dims3, lanes: usize) -> Self {
        let (fz, cz) = (fine.z, coarse_dims(fine).z);
        let rv = if fz.is_multiple_of(2)
            && lanes.is_multiple_of(fz)
            && (lanes / fz == 1 || (lanes / fz).is_multiple_of(2))
        {
            lanes / fz
        } else {
            0
        };
        let mut idx = [0u32; 16];
        if rv > 0 {
            for (j, v) in idx.iter_mut().enumerate() {
                *v = (((j / fz) / 2) * cz + (j % fz) / 2) as u32;
            }
        }
        AddConsts {
            a: Requant::new(q.mult_a, q.shift_a, 0, 0),
            b: Requant::new(q.mult_b, q.shift_b, 0, 0),
            out: Requant::new(q.mult_out, q.shift_out, q.zp_out, -128),
            zp_a: q.zp_a,
            zp_b: q.zp_b,
            rv,
            idx,
            nc_vec: (rv / 2).max(1) * cz,
        }
    }
}

/// int8 `acc = add(acc, up2(src))` (TFLite Add, see [`AddQuant::add`]) over validated
/// lengths. Returns `false` when the rescaled inputs could overflow their i32 sum (then the
/// saturating scalar path is needed).
pub(super) fn add_upsampled<I: Isa>(
    isa: I,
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
    let k = AddConsts::new(q, fine, I::LANES);
    if q.shift_a < 0 || q.shift_b < 0 || q.shift_out < 0 {
        isa.add_rows::<true>(channels, fine, acc, src, &k);
    } else {
        isa.add_rows::<false>(channels, fine, acc, src, &k);
    }
    true
}
