//! The NEON int8 conv over channel-interleaved rows, for convs with 8, 16, 24 or 32 input
//! channels and 3 taps along the fastest axis (SLCF-S's 3D convs `e1` .. `hd` and the 2D
//! convs `c1`, `c2`, `c3`).
//!
//! The general kernel ([`super::conv_rows`]) widens every activation to i16 and multiplies it
//! by one weight lane (`smlal` by element: 4 MACs per instruction). Here the products are
//! int8 x int8 -> int16 on whole vectors (`smull`/`smlal2`: 8 MACs per instruction), which
//! needs both operands of a product in the same lane: the reduction axis must be the vector
//! axis. So, per output row `(o0, o1)`, the `kx * ky` input rows it reads are copied once
//! into small buffers in channel-interleaved order (`[z][ci]`, z padded with the zero point;
//! byte transposes: `zip` + `st4` for the L1 rows, `trn1`/`trn2` otherwise), and the weights
//! once per call in the order the row loops read them. For one output `(z, co)` and one input
//! row, the `3 * cin` activations it reads are then contiguous (per z tap with a dilation),
//! as are its weights: 16 of them are one `smull` + one `smlal2` into 8 i16 lanes (two
//! products per lane: `|x w| <= 128 * 127`, so the sum fits i16 when no weight is -128),
//! folded into 4 i32 lanes by `sadalp`; a remainder of 8 is one `smull` + `sadalp`. Blocks of
//! 4 outputs along z x 4 output channels keep 16 accumulators; `addp` sums their lanes and the
//! result is requantized with gemmlowp's sequence on vectors of 4 channels. Rows longer than
//! a row slot (the 2D convs') go in tiles of outputs along z. The row cache keeps the rows of
//! the previous output row: with a y stride of 1 only one new row per x tap is built (with a
//! y dilation of 2, rows of one parity in turn). Each output row is one call of an assembly
//! row loop on aarch64 (8 / 16 channels, z stride 1 or 2, undilated; 24 / 32 channels, z
//! stride 1 or 2, any dilation, each z tap a row of the loop; the compiler spilled and
//! shuffled the 16 accumulators); their lane code ([`Fast`]'s `*_lanes`) is the twin tested
//! against the reference on other hosts; the assembly is compared with the scalar reference
//! on the target itself, bit for bit on random shapes, by the bare-metal `kernels-a53` binary
//! under QEMU (`tests/tests/kernels_a53.rs`), and on whole real frames by
//! `tests/tests/firmware_qemu.rs`. Other shapes are declined.
//!
//! Exactness: the raw activations are multiplied, so the zero-point term is folded into the
//! bias, `bias' = bias - zp_in * sum(w)`, and rows in the x/y padding are buffers of the zero
//! point (they add `w * zp`, which `bias'` removes, i.e. `w (zp - zp) = 0` as in the
//! reference). Every partial sum is bounded by `|bias| + 256 sum |w|`; when that fits i32 (and
//! no weight is -128) the result is the reference's exact sum, else the kernel declines.

use super::super::rows::RowWindow;
use super::super::shapes::{ConvCall, Geom};
use super::super::ConvI8;
use super::{lanes, lower_clamp, Requant};

#[cfg(target_arch = "aarch64")]
mod asm;
mod interleave;
use interleave::interleave;
#[cfg(not(target_arch = "aarch64"))]
mod twins;
#[cfg(target_arch = "aarch64")]
use asm::{rows16_s1, rows16_s2, rows24, rows32, rows32_s1, rows8_s1, rows8_s2};

/// Output channels per block.
const CB: usize = 4;
/// Outputs along z per block.
const ZB: usize = 4;
/// Most input rows one output row reads (`kx * ky`).
const MAX_ROWS: usize = 9;
/// Most bytes of one interleaved, z-padded input row: `(n_z + 2 pad) * cin`.
const MAX_ROW: usize = 640;
/// Most weight bytes (`cout * kx * ky * 3 * cin`; the packed spans are on the stack).
const MAX_W: usize = 27648;
/// Most output channels.
const MAX_COUT: usize = 64;

/// True when [`conv_chans`] handles `g`: 8, 16, 24 or 32 input channels, z stride 1 or 2
/// (8 and 16 channels undilated), `cout` a multiple of 4, 3 z taps, at most 3 x 3 taps in x and y, the weights within their bound and tiles of
/// at least 4 outputs along z (rows longer than a row slot, the 2D convs', go in tiles).
pub(super) fn fits(g: &Geom) -> bool {
    let [a0, a1, a2] = g.ax;
    // 8 and 16 channels: the shapes of the fast paths only (`Fast`).
    let fast = a2.dil == 1 && matches!(a2.stride, 1 | 2);
    (matches!(g.cin, 24 | 32) || (matches!(g.cin, 8 | 16) && fast))
        && g.cout.is_multiple_of(CB)
        && g.cout <= MAX_COUT
        && a2.k == 3
        && a0.k * a1.k <= MAX_ROWS
        && g.cout * a0.k * a1.k * 3 * g.cin <= MAX_W
        && tile(g) >= ZB
}

/// Bytes a block may read past its input span (the stride-2, 8-channel loop loads 10 voxels
/// for the 9 it uses).
const SLACK: usize = 16;

/// Input voxels (along z) read by `t` consecutive outputs.
fn span(g: &Geom, t: usize) -> usize {
    let a2 = g.ax[2];
    t.saturating_sub(1) * a2.stride + (a2.k - 1) * a2.dil + 1
}

/// Outputs along z per tile: the largest multiple of 4, at most the row rounded up to 4,
/// whose input span (plus [`SLACK`]) fits a row slot; 0 when not even 4 do.
fn tile(g: &Geom) -> usize {
    let mut t = g.ax[2].n_out.div_ceil(ZB) * ZB;
    while t >= ZB && span(g, t) * g.cin + SLACK > MAX_ROW {
        t -= ZB;
    }
    t
}

/// The conv over a checked geometry, rows of `rows` only; `false` (nothing written) when not
/// accelerated (shape outside [`fits`], a -128 weight, or sums that could leave i32).
pub(super) fn conv_chans(c: &ConvCall<'_>, out: &mut [i8]) -> bool {
    let ConvCall { g, input, p, rows } = *c;
    if !fits(g) {
        return false;
    }
    let Some(pk) = Packed::new(g, p) else {
        return false;
    };
    let a2 = g.ax[2];
    let no2 = a2.n_out;
    let zp = p.zp_in as i8;
    let Some(fast) = Fast::new(g, &pk) else {
        return false;
    };
    let mut cache = RowCache::new(zp);
    let tz = tile(g);
    let (n2, pad) = (a2.n_in, a2.pad);
    // One tile holding the whole padded row (the 3D convs): the row-slot layout of before.
    let whole = tz >= no2 && (n2 + 2 * pad) * g.cin + SLACK <= MAX_ROW;
    let step = if whole { no2.max(1) } else { tz.max(ZB) };
    for t0 in (0..no2).step_by(step) {
        let t1 = (t0 + step).min(no2);
        if whole {
            cache.reset(-(pad as isize), n2 + 2 * pad);
        } else {
            let nvox = span(g, (t1 - t0).div_ceil(ZB) * ZB);
            cache.reset((t0 * a2.stride) as isize - pad as isize, nvox);
        }
        if !sweep(g, input, &fast, &mut cache, rows, (t0, t1), zp, out) {
            return false;
        }
    }
    true
}

/// Weights of `[co][kx][ky]` as spans of `L = 3 * cin` bytes `[kz][ci]` (span `co * kx * ky
/// + row` at `L` times that), the folded biases and the requantization constants.
struct Packed {
    w: [i8; MAX_W],
    bias: [i32; MAX_COUT],
    rq: [Requant; MAX_COUT],
}

impl Packed {
    /// Packs `p` for `g`; `None` when the kernel must decline (a -128 weight, sums that could
    /// leave i32, too many spans).
    fn new(g: &Geom, p: &ConvI8<'_>) -> Option<Self> {
        let cin = g.cin;
        let nrow = g.ax[0].k * g.ax[1].k;
        let per_out = cin * nrow * 3;
        let zp = i64::from(p.zp_in);
        let lo = lower_clamp(p);
        let l = 3 * cin;
        let mut pk = Packed {
            w: [0i8; MAX_W],
            bias: [0; MAX_COUT],
            rq: [Requant::default(); MAX_COUT],
        };
        for co in 0..g.cout {
            let wc = p.weights.get(co * per_out..(co + 1) * per_out)?;
            let (mut sum, mut abs) = (0i64, 0i64);
            for (ci, wci) in wc.chunks_exact(nrow * 3).enumerate() {
                for (r, taps) in wci.chunks_exact(3).enumerate() {
                    let span = (co * nrow + r) * l;
                    for (kz, &w) in taps.iter().enumerate() {
                        if w == i8::MIN {
                            return None;
                        }
                        *pk.w.get_mut(span + kz * cin + ci)? = w;
                        sum += i64::from(w);
                        abs += i64::from(w).abs();
                    }
                }
            }
            let b = i64::from(*p.bias.get(co)?);
            if b.abs() + 256 * abs > i64::from(i32::MAX) {
                return None;
            }
            *pk.bias.get_mut(co)? = i32::try_from(b - zp * sum).ok()?;
            let (m, s) = (*p.mult.get(co)?, *p.shift.get(co)?);
            *pk.rq.get_mut(co)? = Requant::new(m, s, p.zp_out, lo);
        }
        Some(pk)
    }
}

/// Tag of a cached row in the x/y padding (all zero point).
const PAD_ROW: (usize, usize) = (usize::MAX, usize::MAX);

/// The interleaved input rows of the current output row: one slot per `(kx, ky)` tap, reused
/// across output rows (a row read by `ky` at output row `o1` is read by `ky - 1` at `o1 + 1`
/// when the y stride is 1, so most rows are built once instead of `ky` times).
struct RowCache {
    slots: [[[i8; 16]; MAX_ROW / 16]; MAX_ROWS],
    /// `(ix, iy)` held by each slot (`PAD_ROW`: the zero point; `None`: nothing yet).
    tags: [Option<(usize, usize)>; MAX_ROWS],
    /// The slot of each tap `kx * ky_n + ky` for the current output row.
    map: [usize; MAX_ROWS],
    /// The output row of the last [`RowCache::prepare`].
    last: Option<(usize, usize)>,
    /// The input z of slot voxel 0 (negative in the padding) and the voxels per slot: the
    /// current tile's window.
    window: (isize, usize),
}

impl RowCache {
    fn new(zp: i8) -> Self {
        RowCache {
            slots: [[[zp; 16]; MAX_ROW / 16]; MAX_ROWS],
            tags: [None; MAX_ROWS],
            map: [0; MAX_ROWS],
            last: None,
            window: (0, 0),
        }
    }

    /// Starts a tile: slots hold input z `from..from + nvox` from now on (nothing cached).
    fn reset(&mut self, from: isize, nvox: usize) {
        self.tags = [None; MAX_ROWS];
        self.last = None;
        self.window = (from, nvox);
    }

    /// Makes the rows of output row `(o0, o1)` available through [`RowCache::row`]: the slots
    /// of tap row `kx` are `kx * ky_n ..`; a needed row already in one of them is kept.
    fn prepare(&mut self, g: &Geom, input: &[i8], o0: usize, o1: usize, zp: i8) {
        let [a0, a1, _] = g.ax;
        let (k0n, k1n) = (a0.k, a1.k);
        let next = self.last == Some((o0, o1.wrapping_sub(1)));
        self.last = Some((o0, o1));
        let s = a1.stride;
        if next && (s == 1 || s == 2) && a1.dil == 1 && k1n == 3 && self.shift(g, input, o0, o1, zp)
        {
            return;
        }
        for k0 in 0..k0n {
            let ix = (o0 * a0.stride + k0 * a0.dil)
                .checked_sub(a0.pad)
                .filter(|&i| i < a0.n_in);
            let group = k0 * k1n..(k0 + 1) * k1n;
            let mut want = [PAD_ROW; MAX_ROWS];
            for (k1, w) in want.iter_mut().enumerate().take(k1n) {
                let iy = (o1 * a1.stride + k1 * a1.dil)
                    .checked_sub(a1.pad)
                    .filter(|&i| i < a1.n_in);
                if let (Some(ix), Some(iy)) = (ix, iy) {
                    *w = (ix, iy);
                }
            }
            let mut kept = [false; MAX_ROWS];
            let mut found = [false; MAX_ROWS];
            for k1 in 0..k1n {
                let tag = want[k1];
                if let Some(j) = group.clone().find(|&j| self.tags[j] == Some(tag)) {
                    self.map[k0 * k1n + k1] = j;
                    kept[j] = true;
                    found[k1] = true;
                }
            }
            for k1 in 0..k1n {
                if found[k1] {
                    continue;
                }
                let tag = want[k1];
                // Built by an earlier tap of this group (two padding rows)?
                let j = match group
                    .clone()
                    .find(|&j| kept[j] && self.tags[j] == Some(tag))
                {
                    Some(j) => j,
                    None => {
                        let Some(j) = group.clone().find(|&j| !kept[j]) else {
                            continue;
                        };
                        let row = self.slots[j].as_flattened_mut();
                        match tag {
                            PAD_ROW => row.fill(zp),
                            (ix, iy) => interleave(input, g, ix, iy, self.window, zp, row),
                        }
                        self.tags[j] = Some(tag);
                        kept[j] = true;
                        j
                    }
                };
                self.map[k0 * k1n + k1] = j;
            }
        }
    }

    /// [`RowCache::prepare`] for the output row after the last one, y stride `s` of 1 or 2, 3
    /// y taps: the rows of taps `ky = s..3` become those of `ky = 0..3 - s`, and only the new
    /// rows of taps `3 - s..3` are built (into the slots taps `0..s` held). `false` (nothing
    /// changed) when a group's slots are not distinct (two padding taps sharing one): the
    /// general path then runs.
    fn shift(&mut self, g: &Geom, input: &[i8], o0: usize, o1: usize, zp: i8) -> bool {
        let [a0, a1, _] = g.ax;
        let k0n = a0.k;
        for k0 in 0..k0n {
            match self.map.get(3 * k0..3 * k0 + 3) {
                Some(&[a, b, c]) if a != b && b != c && a != c => {}
                _ => return false,
            }
        }
        let s = a1.stride;
        for k0 in 0..k0n {
            let Some(&[a, b, c]) = self.map.get(3 * k0..3 * k0 + 3) else {
                return false;
            };
            let (m, fresh) = if s == 1 {
                ([b, c, a], [a, a])
            } else {
                ([c, a, b], [a, b])
            };
            if let Some(dst) = self.map.get_mut(3 * k0..3 * k0 + 3) {
                dst.copy_from_slice(&m);
            }
            let ix = (o0 * a0.stride + k0 * a0.dil)
                .checked_sub(a0.pad)
                .filter(|&i| i < a0.n_in);
            // The new taps `3 - s..3` into the slots of the old taps `0..s`.
            for (k1, &j) in (3 - s..3).zip(&fresh) {
                let iy = (o1 * s + k1).checked_sub(a1.pad).filter(|&i| i < a1.n_in);
                let tag = match (ix, iy) {
                    (Some(ix), Some(iy)) => (ix, iy),
                    _ => PAD_ROW,
                };
                if self.tags.get(j).copied().flatten() != Some(tag) {
                    if let Some(slot) = self.slots.get_mut(j) {
                        let row = slot.as_flattened_mut();
                        match tag {
                            PAD_ROW => row.fill(zp),
                            (ix, iy) => interleave(input, g, ix, iy, self.window, zp, row),
                        }
                    }
                    if let Some(t) = self.tags.get_mut(j) {
                        *t = Some(tag);
                    }
                }
            }
        }
        true
    }

    /// The row of tap `r` (after [`RowCache::prepare`]).
    #[inline(always)]
    fn row(&self, r: usize) -> &[[i8; 16]; MAX_ROW / 16] {
        let j = self.map.get(r).copied().unwrap_or(0);
        self.slots.get(j).unwrap_or(&self.slots[0])
    }
}

/// The outputs `z in tile.0..tile.1` of every output row of `rows` (the cache already reset
/// to the tile's input window). Not inlined: its loops get the registers of a function of
/// their own, whatever the tiling around it.
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn sweep(
    g: &Geom,
    input: &[i8],
    fast: &Fast,
    cache: &mut RowCache,
    rows: &RowWindow,
    (t0, t1): (usize, usize),
    zp: i8,
    out: &mut [i8],
) -> bool {
    let [a0, a1, a2] = g.ax;
    let (no0, no1, no2) = (a0.n_out, a1.n_out, a2.n_out);
    let nrow = a0.k * a1.k;
    let chan_len = no0 * no1 * no2;
    for o0 in 0..no0 {
        // Dilation 2 along y: even output rows, then odd ones (consecutive rows of one parity
        // share two of their three input rows per x tap, which the cache keeps).
        let par = a1.dil.clamp(1, 2);
        let runs = rows.runs(o0, no1).into_iter();
        for o1 in runs.flat_map(|(lo, hi)| (0..par).flat_map(move |s| (lo + s..hi).step_by(par))) {
            cache.prepare(g, input, o0, o1, zp);
            let obase = (o0 * no1 + o1) * no2;
            if !fast.row(cache, nrow, (t0, t1), obase + t0, chan_len, out) {
                return false;
            }
        }
    }
    true
}

/// The 4 x 4 accumulators of a block, `[co][z]`.
#[cfg(not(target_arch = "aarch64"))]
type Acc = [[lanes::A; ZB]; CB];

/// Most packed weight vectors of the fast paths (`cout * kx * ky * regs`, 6 regs for 32
/// input channels).
const MAX_REGS: usize = 32 * MAX_ROWS * 6;

/// The fast paths of the commonest shapes (8 or 16 input channels, z stride 1 or 2): the
/// activations of a block's 4 outputs and one input row are loaded as whole 16-byte vectors
/// with post-increment loads (3, 5, 6 or 9 of them), the overlapping windows taken by `ext` or
/// by the high halves (`smull2`), and the weights are packed per block in the order they are
/// read: `[block][row][co][reg]`, for 8 channels `[kz0 | kz1]` and `[kz2 | kz2]`, for 16
/// `[kz0]`, `[kz1]`, `[kz2]`. A whole output row (every block) is one call of an assembly row
/// loop on aarch64 (`asm`), requantization included; [`Fast::row_lanes`] is its twin.
struct Fast {
    w: [[i8; 16]; MAX_REGS],
    rq: [RqV; MAX_COUT / CB],
    cin: usize,
    stride: usize,
    dil: usize,
    ncb: usize,
}

/// The requantization constants of a block of 4 output channels as the row loops read them:
/// the folded bias, the left shift, the multiplier, minus the right shift and the output zero
/// point (i32 lanes, one per channel), and the lower clamp (16 bytes).
#[derive(Clone, Copy, Default)]
#[repr(C, align(16))]
struct RqV([[i32; 4]; 6]);

/// The `tbl` indices of a 4 x 4 byte transpose: `[z][c]` to `[c][z]`.
#[cfg(target_arch = "aarch64")]
static TRANSPOSE4: [u8; 16] = [0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15];

/// The operands of an assembly row loop (their contract is in `asm`).
#[cfg(target_arch = "aarch64")]
struct RowArgs {
    rows: [*const i8; 3 * MAX_ROWS],
    nrow: usize,
    w: *const i8,
    rq: *const RqV,
    out: *mut i8,
    chan_len: usize,
    ncb: usize,
    nzb: usize,
    zoff: usize,
    zstep: usize,
    vstep: usize,
}

/// The first of the 2 weight vectors of input row `r` and channel `c` within a block of the
/// 8-channel loops: rows in pairs (`[pair][co][row of the pair][2]`, the loops' two-row
/// step), an odd last row after them (`[co][2]`).
fn pos8(nrow: usize, r: usize, c: usize) -> usize {
    if r + 1 < nrow || nrow.is_multiple_of(2) {
        ((r / 2) * CB + c) * 4 + (r % 2) * 2
    } else {
        (r * CB + c) * 2
    }
}

impl Fast {
    /// The packing for `g` (`None` for shapes without a fast path).
    fn new(g: &Geom, pk: &Packed) -> Option<Self> {
        let nrow = g.ax[0].k * g.ax[1].k;
        let (stride, dil) = (g.ax[2].stride, g.ax[2].dil);
        let regs = match (g.cin, stride, dil) {
            (8, 1 | 2, 1) => 2,
            (16, 1 | 2, 1) => 3,
            (24 | 32, 1 | 2, _) => 6,
            _ => return None,
        };
        if g.cout * nrow * regs > MAX_REGS {
            return None;
        }
        let mut f = Fast {
            w: [[0; 16]; MAX_REGS],
            rq: [RqV::default(); MAX_COUT / CB],
            cin: g.cin,
            stride,
            dil,
            ncb: g.cout / CB,
        };
        for co in 0..g.cout {
            let (cb, c) = (co / CB, co % CB);
            let (r, b) = (pk.rq.get(co)?, *pk.bias.get(co)?);
            let lo = (r.lo_mz + r.zp) as u8;
            let v = &mut f.rq.get_mut(cb)?.0;
            for (k, x) in [
                b,
                r.left,
                r.mult,
                -r.right,
                r.zp,
                i32::from_ne_bytes([lo; 4]),
            ]
            .into_iter()
            .enumerate()
            {
                v[k][c] = x;
            }
            for r in 0..nrow {
                let l = 3 * g.cin;
                let span = pk.w.get((co * nrow + r) * l..(co * nrow + r + 1) * l)?;
                let base = if regs == 2 {
                    cb * nrow * CB * 2 + pos8(nrow, r, c)
                } else {
                    ((cb * nrow + r) * CB + c) * regs
                };
                let dst = f.w.get_mut(base..base + regs)?;
                if regs == 2 {
                    // [kz0 | kz1], [kz2 | kz2] (the remainder is multiplied by either half).
                    dst[0].copy_from_slice(span.get(..16)?);
                    dst[1][..8].copy_from_slice(span.get(16..24)?);
                    dst[1][8..].copy_from_slice(span.get(16..24)?);
                } else if regs == 6 {
                    // [row][kz][co][2]: each z tap is a "row" of the loop (4 channels x 2;
                    // 24 channels: [ci 0..16], [ci 16..24 | ci 16..24]).
                    let cin = g.cin;
                    for k in 0..3 {
                        let at = (((cb * nrow + r) * 3 + k) * CB + c) * 2;
                        let wk = span.get(cin * k..cin * (k + 1))?;
                        let (lo, hi) = wk.split_at(16);
                        f.w.get_mut(at)?.copy_from_slice(lo);
                        let d = f.w.get_mut(at + 1)?;
                        for (j, x) in d.iter_mut().enumerate() {
                            *x = *hi.get(j % hi.len())?;
                        }
                    }
                } else {
                    for (k, d) in dst.iter_mut().enumerate() {
                        d.copy_from_slice(span.get(16 * k..16 * k + 16)?);
                    }
                }
            }
        }
        Some(f)
    }

    /// Computes, requantizes and stores outputs `t0..t1` along z of every output channel of
    /// the current output row (the cache prepared, slot voxel 0 at `t0`), at `off` within
    /// each channel plane of `chan_len`; `false` when a check fails (unreachable for a shape
    /// [`fits`] accepts).
    fn row(
        &self,
        cache: &RowCache,
        nrow: usize,
        (t0, t1): (usize, usize),
        off: usize,
        chan_len: usize,
        out: &mut [i8],
    ) -> bool {
        let n = t1.saturating_sub(t0);
        // Weight vectors per row and channel, activation vectors read per block and row, and
        // the bytes of the row past the block's first voxel that the last z tap starts at.
        let (cin, s) = (self.cin, self.stride);
        let (regs, reach) = match (cin, s) {
            (8, 1) => (2, 48),
            (8, _) => (2, 80),
            (16, 1) => (3, 96),
            (16, _) => (3, 144),
            // Taps as rows: the last tap's 4 voxels, the last one read as 32 bytes.
            _ => (6, 2 * self.dil * cin + 3 * s * cin + 32),
        };
        let zstep = ZB * self.stride * self.cin;
        let ncb = self.ncb;
        let last = (ncb * CB).saturating_sub(1) * chan_len + off + n;
        if n == 0
            || !(1..=MAX_ROWS).contains(&nrow)
            || !(1..=MAX_COUT / CB).contains(&ncb)
            || (n.div_ceil(ZB) - 1) * zstep + reach > MAX_ROW
            || ncb * nrow * CB * regs > MAX_REGS
            || last > out.len()
        {
            return false;
        }
        #[cfg(target_arch = "aarch64")]
        {
            let (full, rest) = (n / ZB, n % ZB);
            let f = match (self.cin, self.stride) {
                (8, 1) => rows8_s1,
                (8, _) => rows8_s2,
                (16, 1) => rows16_s1,
                (16, _) => rows16_s2,
                (32, 1) => rows32_s1,
                (32, _) => rows32,
                _ => rows24,
            };
            // 24 and 32 channels: each z tap of a row is a row of the loop.
            let taps = if cin >= 24 { 3 } else { 1 };
            let mut a = RowArgs {
                rows: [core::ptr::null(); 3 * MAX_ROWS],
                nrow: nrow * taps,
                w: self.w.as_ptr().cast::<i8>(),
                rq: self.rq.as_ptr(),
                out: out.as_mut_ptr().wrapping_add(off),
                chan_len,
                ncb,
                nzb: full,
                zoff: 0,
                zstep,
                vstep: s * cin,
            };
            for (r, ps) in a.rows.chunks_exact_mut(taps).enumerate().take(nrow) {
                let base = cache.row(r).as_ptr().cast::<i8>();
                for (k, p) in ps.iter_mut().enumerate() {
                    *p = base.wrapping_add(k * cin * self.dil);
                }
            }
            if full > 0 {
                // SAFETY: checked above: `nrow`, `ncb` and `full` are at least 1; every block
                // reads `16 * na` bytes from `(zb * zstep)` of a row slot of `MAX_ROW` bytes;
                // the weights and constants of `ncb` blocks are in `self`; the last byte
                // written, `(ncb * 4 - 1) * chan_len + off + 4 * full - 1`, is inside `out`.
                unsafe { f(&a) };
            }
            if rest > 0 {
                // The last, partial block into `tmp` (4 bytes per channel), then its `rest`
                // bytes into `out`.
                let mut tmp = [[0i8; ZB]; MAX_COUT];
                a.out = tmp.as_mut_ptr().cast::<i8>();
                a.chan_len = ZB;
                a.nzb = 1;
                a.zoff = full * zstep;
                // SAFETY: as above for the block at `full * zstep`; the writes are the
                // `4 * ncb * 4 <= 4 * MAX_COUT` bytes of `tmp`.
                unsafe { f(&a) };
                for (co, t) in tmp.iter().enumerate().take(ncb * CB) {
                    let at = co * chan_len + off + full * ZB;
                    for (d, &x) in out.iter_mut().skip(at).zip(t.iter().take(rest)) {
                        *d = x;
                    }
                }
            }
            true
        }
        #[cfg(not(target_arch = "aarch64"))]
        {
            self.row_lanes(cache, nrow, n, off, chan_len, out).is_some()
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
