//! The int8 conv with 3 taps along the fastest axis (every 3x3 and 3x3x3 conv of the network)
//! on the DSP extension: two output channels times two outputs per block, two MACs per
//! `SMLAD` (`docs/kernels.md`, "Cortex-M7 DSP kernels").
//!
//! The input is first widened into *segments*: the row of two input channels `(2i, 2i + 1)`
//! along the fastest axis, zero point subtracted, one [`pair`] per input position, with real
//! zeros (pair 0) for the padding on both sides. Segment entry `t` is input position
//! `t - pad`, so output `o` reads entries `S o + D k` for its taps `k = 0, 1, 2` (stride `S`,
//! dilation `D`: compile-time constants of the dot loop [`dot_rows`], the one part compiled
//! per stride and dilation, which keeps the M7 code small). The weights of two output
//! channels are packed per segment and tap, channel `a`'s pair then `a + 1`'s, so one `SMLAD`
//! of an entry and a weight pair adds the products of two input channels.
//!
//! A 3D conv keeps a *slab*: the segments of the padded input rows of the (up to 3) input
//! planes an output x-plane reads, `[plane slot][padded row][channel pair][entry]`; the `cp`
//! segments of one (x tap, y tap) are then contiguous, neighbouring output rows share the slab,
//! and the plane slots form a ring, so consecutive output planes share the input planes
//! already widened. A conv whose slab does not fit (the image convs) builds a *band* per output row
//! (and chunk of it): every slow-axis tap's segments in weight order, zeros for taps in the
//! padding. Padding taps along the x axis have no segments at all in the slab path.
//!
//! The sum is the reference's exact i32 sum of `w (x - zp)` over the valid taps (no partial
//! sum can overflow: at most `MAX_I8_TAPS` taps of magnitude `< 2^15`); the bias is then
//! added saturating and the result requantized in [`FastRq`]'s exact form (a call with a
//! channel outside it takes the reference). Bit-exact with `reference_i8` by construction; the
//! conformance suite checks it on every shape.

pub(super) use super::dsp::FastRq;
use super::dsp::{interleave_rows, pair, requant_pairs, segments_2x2};
use crate::kernels::shapes::{Axis, ConvCall, Geom, TapTable};
use crate::kernels::{ConvI8, RowWindow, MAX_K};

/// Words (pairs) of the slab or band: 16 KiB on the stack.
const BAND: usize = 4096;
/// Words of the packed weights of one group of output-channel pairs: 8 KiB on the stack.
const WPACK: usize = 2048;
/// Most output pairs of one chunk (the accumulators of a row, 2 KiB on the stack).
const MAX_PAIRS: usize = 128;
/// Most (x tap, y tap) groups of one output row.
const MAX_GROUPS: usize = MAX_K * MAX_K;

/// The sizes of one call.
#[derive(Clone, Copy, Debug)]
struct Plan {
    /// Entries per segment.
    t_len: usize,
    /// Outputs per chunk of a row (even; the whole row on the slab path).
    chunk: usize,
    /// Output-channel pairs per weight group.
    pairs_per_group: usize,
    /// `Some(padded input rows)` on the slab path.
    slab_rows: Option<usize>,
}

/// The sizes of a call of `g`, or `None` when [`conv_rows`] does not take it: it needs 3 taps
/// along the fastest axis with (stride, dilation) (1, 1), (2, 1) or (1, 2), and band and
/// weights within their buffers.
fn plan(g: &Geom) -> Option<Plan> {
    let [a0, a1, a2] = g.ax;
    if a2.k != 3 || !matches!((a2.stride, a2.dil), (1, 1) | (2, 1) | (1, 2)) {
        return None;
    }
    if a0.k > MAX_K || a1.k > MAX_K || a2.n_out == 0 || a1.n_out == 0 {
        return None;
    }
    let cp = g.cin.div_ceil(2);
    let segs = a0.k.checked_mul(a1.k)?.checked_mul(cp)?;
    let pair_words = segs.checked_mul(6)?;
    let pairs_per_group = WPACK / pair_words.max(1);
    if pairs_per_group == 0 {
        return None;
    }
    let full = a2.n_out.div_ceil(2).checked_mul(2)?;
    // The slab: every padded input row of the plane taps, whole rows. The last row read is
    // (n_out1 - 1) S1 + (k1 - 1) D1 <= n_in1 + 2 pad1 - 1, so the padded rows cover it.
    let rows = a1.n_in.checked_add(2 * a1.pad)?;
    let t_full = band_len(full, &a2);
    let slab =
        a0.k.checked_mul(rows)?
            .checked_mul(cp)?
            .checked_mul(t_full)?;
    if a0.k > 1 && slab <= BAND && full / 2 <= MAX_PAIRS {
        return Some(Plan {
            t_len: t_full,
            chunk: full,
            pairs_per_group,
            slab_rows: Some(rows),
        });
    }
    let per_seg = BAND / segs.max(1);
    // The most outputs (even) whose band fits `per_seg` entries: S (n - 1) + 2 D + 1 <= per_seg.
    let fit = (per_seg.checked_sub(2 * a2.dil + 1)? / a2.stride + 1) & !1;
    let chunk = full.min(fit).min(2 * MAX_PAIRS);
    if chunk < 2 {
        return None;
    }
    Some(Plan {
        t_len: band_len(chunk, &a2),
        chunk,
        pairs_per_group,
        slab_rows: None,
    })
}

/// Entries per segment for a chunk of `n` outputs (rounded up to a pair), each reading
/// `S o + D k`.
fn band_len(n: usize, a2: &Axis) -> usize {
    let pairs = n.div_ceil(2) * 2;
    a2.stride * (pairs - 1) + 2 * a2.dil + 1
}

/// Packs the weights of output channels `2 q, 2 q + 1` (`q` in `pairs`) as
/// `[pair q][k0][k1][channel pair][z tap][channel a, a + 1]` words. A missing channel (odd
/// `cin` or `cout`) packs weight 0. `broken` swaps the lanes of channel `a`'s pairs: the
/// deliberately wrong variant the conformance run on the target must catch.
fn pack_weights(g: &Geom, w: &[i8], pairs: core::ops::Range<usize>, broken: bool, out: &mut [u32]) {
    let [a0, a1, _] = g.ax;
    let kk = a0.k * a1.k * 3;
    let per_out = g.cin * kk;
    let cp = g.cin.div_ceil(2);
    let wt = |co: usize, ci: usize, tap: usize| -> i16 {
        if co >= g.cout || ci >= g.cin {
            return 0;
        }
        w.get(co * per_out + ci * kk + tap)
            .map_or(0, |&v| i16::from(v))
    };
    let mut words = out.iter_mut();
    for q in pairs {
        let (a, b) = (2 * q, 2 * q + 1);
        for k01 in 0..a0.k * a1.k {
            for i in 0..cp {
                for kz in 0..3 {
                    let tap = k01 * 3 + kz;
                    let (c0, c1) = (2 * i, 2 * i + 1);
                    let wa = if broken {
                        pair(wt(a, c1, tap), wt(a, c0, tap))
                    } else {
                        pair(wt(a, c0, tap), wt(a, c1, tap))
                    };
                    let wb = pair(wt(b, c0, tap), wt(b, c1, tap));
                    for v in [wa, wb] {
                        if let Some(o) = words.next() {
                            *o = v;
                        }
                    }
                }
            }
        }
    }
}

/// Writes the segment of input channels `(2 i, 2 i + 1)` at plane `i0`, row `i1` into `seg`:
/// entry `t` is input position `t0 + t - pad` (real zeros outside the row).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn segment(
    g: &Geom,
    input: &[i8],
    zp: i16,
    i: usize,
    i0: usize,
    i1: usize,
    t0: usize,
    clear: bool,
    seg: &mut [u32],
) {
    let [a0, a1, a2] = g.ax;
    let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
    let row = |c: usize| -> &[i8] {
        if c >= g.cin {
            return &[];
        }
        let start = ((c * n0 + i0) * n1 + i1) * n2;
        input.get(start..start + n2).unwrap_or(&[])
    };
    let t_len = seg.len();
    let head_n = a2.pad.saturating_sub(t0).min(t_len);
    let first = t0.saturating_sub(a2.pad);
    let mid_n = n2.saturating_sub(first).min(t_len - head_n);
    let (head, rest) = seg.split_at_mut(head_n);
    let (mid, tail) = rest.split_at_mut(mid_n);
    if clear {
        head.fill(0);
        tail.fill(0);
    }
    let r0 = row(2 * i).get(first..).unwrap_or(&[]);
    let r1 = row(2 * i + 1).get(first..).unwrap_or(&[]);
    if r0.len() < mid_n {
        mid.fill(0);
    } else if r1.is_empty() {
        for (d, &x) in mid.iter_mut().zip(r0) {
            *d = pair(i16::from(x) - zp, 0);
        }
    } else {
        interleave_rows(mid, r0, r1, zp);
    }
}

/// The input index of every tap of an axis at output `o` (`None`: padding).
fn tap_inputs(t: &TapTable, o: usize, out: &mut [Option<usize>; MAX_K]) {
    let mut v = [(0usize, 0usize); MAX_K];
    let n = t.valid_at(o, &mut v);
    *out = [None; MAX_K];
    for &(kt, i) in v.iter().take(n) {
        if let Some(slot) = out.get_mut(kt) {
            *slot = Some(i);
        }
    }
}

/// `cp`-segment runs the dot loop walks: `(first entry, first weight word, segments)`.
type Group = (usize, usize, usize);

/// The conv over a checked geometry, only the output rows of `c.rows` (others left as they
/// are); `false` (nothing written) when [`plan`] declines the shape or a channel is outside
/// the fast requantization.
pub(super) fn conv_rows(c: &ConvCall<'_>, out: &mut [i8], broken: bool) -> bool {
    let ConvCall { g, input, p, rows } = *c;
    let Some(pl) = plan(g) else {
        return false;
    };
    // Every output channel must take the fast requantization (every conv of a trained model
    // does); otherwise the reference runs the whole call.
    let lo = if p.relu { p.zp_out } else { -128 };
    if !(0..g.cout).all(|co| FastRq::new(p, co, lo).is_some()) {
        return false;
    }
    run(g, input, p, rows, pl, broken, out);
    true
}

/// The loop nest (one copy: only the dot loop [`dot_rows`] is specialized per stride and
/// dilation of the fast axis, which keeps the M7 code small).
fn run(
    g: &Geom,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &RowWindow,
    pl: Plan,
    broken: bool,
    out: &mut [i8],
) {
    let [a0, a1, a2] = g.ax;
    let (t0, t1) = (TapTable::new(&a0), TapTable::new(&a1));
    let (no0, no1, no2) = (a0.n_out, a1.n_out, a2.n_out);
    let out_vox = no0 * no1 * no2;
    let cp = g.cin.div_ceil(2);
    let t_len = pl.t_len;
    let pair_words = a0.k * a1.k * cp * 6;
    let lo = if p.relu { p.zp_out } else { -128 };
    let zp = p.zp_in as i16;
    let n_pairs = g.cout.div_ceil(2);
    let mut wpk = [0u32; WPACK];
    let mut buf = [0u32; BAND];
    let mut accs = [[0i32; 4]; MAX_PAIRS];
    let mut groups: [Group; MAX_GROUPS] = [(0, 0, 0); MAX_GROUPS];
    let (mut i0, mut i1) = ([None; MAX_K], [None; MAX_K]);
    let mut dst = RowOut {
        s: a2.stride,
        d: a2.dil,
        out,
        p,
        cout: g.cout,
        out_vox,
        lo,
    };
    let mut slab = pl.slab_rows.map(|n_rows| Slab::new(&a0, n_rows));
    for q0 in (0..n_pairs).step_by(pl.pairs_per_group.max(1)) {
        let q1 = (q0 + pl.pairs_per_group).min(n_pairs);
        pack_weights(g, p.weights, q0..q1, broken, &mut wpk);
        for o0 in 0..no0 {
            tap_inputs(&t0, o0, &mut i0);
            let runs = rows.runs(o0, no1);
            if let Some(slab) = slab.as_mut() {
                let Some(needed) = slab.rows_needed(&a1, &runs) else {
                    continue;
                };
                slab.fill(g, input, zp, &i0, needed, t_len, &mut buf);
                for o1 in runs.into_iter().flat_map(|(lo, hi)| lo..hi) {
                    let n = slab.groups(g, &i0, o1, t_len, &mut groups);
                    let gs = groups.get(..n).unwrap_or(&[]);
                    let obase = (o0 * no1 + o1) * no2;
                    compute(
                        &buf,
                        gs,
                        &wpk,
                        (q0, q1),
                        pair_words,
                        t_len,
                        (obase, no2),
                        &mut accs,
                        &mut dst,
                    );
                }
            } else {
                for o1 in runs.into_iter().flat_map(|(lo, hi)| lo..hi) {
                    tap_inputs(&t1, o1, &mut i1);
                    let obase = (o0 * no1 + o1) * no2;
                    for z0 in (0..no2).step_by(pl.chunk.max(1)) {
                        let n = pl.chunk.min(no2 - z0);
                        // The band: every (x tap, y tap, channel pair) segment in weight order.
                        let mut segs = buf.chunks_exact_mut(t_len.max(1));
                        for &x0 in i0.iter().take(a0.k) {
                            for &x1 in i1.iter().take(a1.k) {
                                for i in 0..cp {
                                    let Some(seg) = segs.next() else { break };
                                    match (x0, x1) {
                                        (Some(x0), Some(x1)) => segment(
                                            g,
                                            input,
                                            zp,
                                            i,
                                            x0,
                                            x1,
                                            a2.stride * z0,
                                            true,
                                            seg,
                                        ),
                                        _ => seg.fill(0),
                                    }
                                }
                            }
                        }
                        let gs = [(0, 0, a0.k * a1.k * cp)];
                        compute(
                            &buf,
                            &gs,
                            &wpk,
                            (q0, q1),
                            pair_words,
                            t_len,
                            (obase + z0, n),
                            &mut accs,
                            &mut dst,
                        );
                    }
                }
            }
        }
    }
}

/// The slab of a 3D conv: `[slot][padded row][channel pair][entry]` in the caller's buffer,
/// one slot per input plane an output plane reads. The slots are a ring (slot = input plane
/// mod 3) when the 3 plane taps of an output plane fall in distinct slots (x dilation 1 or 2):
/// consecutive output planes then share the input planes already widened. Otherwise there is
/// one slot per plane tap, rebuilt for every output plane.
struct Slab {
    /// Slots as a ring.
    ring: bool,
    /// Padded input rows of a slot.
    n_rows: usize,
    /// Per slot: the input plane it holds plus one (0: none) and the padded rows built.
    tags: [(usize, usize, usize); MAX_K],
}

impl Slab {
    fn new(a0: &Axis, n_rows: usize) -> Self {
        Slab {
            ring: a0.k == 3 && !a0.dil.is_multiple_of(3),
            n_rows,
            tags: [(0, 0, 0); MAX_K],
        }
    }

    /// The slot of plane tap `k0` reading input plane `x0`.
    fn slot(&self, k0: usize, x0: usize, k: usize) -> usize {
        if self.ring {
            x0 % k
        } else {
            k0
        }
    }

    /// The padded input rows `[lo, hi)` the output rows of `runs` read, or `None` for none.
    fn rows_needed(&self, a1: &Axis, runs: &[(usize, usize)]) -> Option<(usize, usize)> {
        let (lo, hi) =
            runs.iter()
                .filter(|r| r.0 < r.1)
                .fold((usize::MAX, 0), |(l, h), &(a, b)| {
                    (
                        l.min(a * a1.stride),
                        h.max((b - 1) * a1.stride + (a1.k - 1) * a1.dil + 1),
                    )
                });
        (lo < hi).then_some((lo, hi.min(self.n_rows)))
    }

    /// Widens the padded rows `r_lo..r_hi` of the input planes `i0` (per plane tap; `None`:
    /// padding) into their slots of `buf`, only those a slot does not hold already (all of them
    /// when the rows it holds do not touch the needed ones).
    #[allow(clippy::too_many_arguments)]
    fn fill(
        &mut self,
        g: &Geom,
        input: &[i8],
        zp: i16,
        i0: &[Option<usize>; MAX_K],
        (r_lo, r_hi): (usize, usize),
        t_len: usize,
        buf: &mut [u32],
    ) {
        let [a0, a1, _] = g.ax;
        let cp = g.cin.div_ceil(2);
        for (k0, x0) in i0.iter().enumerate().take(a0.k) {
            let Some(x0) = *x0 else { continue };
            let slot = self.slot(k0, x0, a0.k);
            let (ring, n_rows) = (self.ring, self.n_rows);
            let Some(tag) = self.tags.get_mut(slot) else {
                continue;
            };
            let (lo, hi) = if ring && tag.0 == x0 + 1 && tag.1 <= r_hi && r_lo <= tag.2 {
                (tag.1, tag.2)
            } else {
                (0, 0)
            };
            for r in (r_lo..r_hi).filter(|r| !(lo..hi).contains(r)) {
                // The buffer starts zeroed and the slab writes only the input entries of real
                // rows, so padding entries and padding rows stay real zeros without being
                // cleared again.
                let Some(y) = r.checked_sub(a1.pad).filter(|&y| y < a1.n_in) else {
                    continue;
                };
                let base = (slot * n_rows + r) * cp * t_len;
                for i in 0..cp {
                    if let Some(seg) = buf.get_mut(base + i * t_len..base + (i + 1) * t_len) {
                        segment(g, input, zp, i, x0, y, 0, false, seg);
                    }
                }
            }
            *tag = if lo < hi {
                (x0 + 1, lo.min(r_lo), hi.max(r_hi))
            } else {
                (x0 + 1, r_lo, r_hi)
            };
        }
    }

    /// The segment runs of output row `o1` into `groups`; returns how many. Consecutive
    /// (x tap, y tap) runs that follow each other in both the slab and the weights (y dilation
    /// 1) are one run.
    fn groups(
        &self,
        g: &Geom,
        i0: &[Option<usize>; MAX_K],
        o1: usize,
        t_len: usize,
        groups: &mut [Group; MAX_GROUPS],
    ) -> usize {
        let [a0, a1, _] = g.ax;
        let cp = g.cin.div_ceil(2);
        let plane_words = self.n_rows * cp * t_len;
        let mut n: usize = 0;
        for (k0, x0) in i0.iter().enumerate().take(a0.k) {
            let Some(x0) = *x0 else { continue };
            let slot = self.slot(k0, x0, a0.k);
            for k1 in 0..a1.k {
                let r = o1 * a1.stride + k1 * a1.dil;
                let (x, wo) = (
                    slot * plane_words + r * cp * t_len,
                    (k0 * a1.k + k1) * cp * 6,
                );
                match n.checked_sub(1).and_then(|m| groups.get_mut(m)) {
                    Some(prev) if prev.0 + prev.2 * t_len == x && prev.1 + prev.2 * 6 == wo => {
                        prev.2 += cp;
                    }
                    _ => {
                        if let Some(gr) = groups.get_mut(n) {
                            *gr = (x, wo, cp);
                            n += 1;
                        }
                    }
                }
            }
        }
        n
    }
}

/// Where one row chunk's outputs go: `out[co][obase + z0 + ..n]` for the output channels.
struct RowOut<'o, 'p> {
    /// Stride and dilation of the fast axis (which [`dot_rows`] to run).
    s: usize,
    d: usize,
    out: &'o mut [i8],
    p: &'p ConvI8<'p>,
    cout: usize,
    out_vox: usize,
    lo: i32,
}

impl RowOut<'_, '_> {
    /// Requantizes and writes the sums `acc` of output-channel pair `q` for the outputs
    /// `start..start + n` (`start = obase + z0`; outputs past `n` and channels past `cout`
    /// are dropped).
    fn write(&mut self, q: usize, start: usize, n: usize, acc: &[[i32; 4]]) {
        for (j, co) in [2 * q, 2 * q + 1].into_iter().enumerate() {
            if co >= self.cout {
                continue;
            }
            let Some(rq) = FastRq::new(self.p, co, self.lo) else {
                continue;
            };
            let at = co * self.out_vox + start;
            let Some(row) = self.out.get_mut(at..at + n) else {
                continue;
            };
            requant_pairs(row, acc, j, &rq);
        }
    }
}

/// Runs [`dot_rows`] for every output-channel pair `q0..q1` over the outputs `z0..z0 + n` of
/// one row (entries of `buf` relative to output `z0`) and writes them through `dst` at
/// `start = obase + z0`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn compute(
    buf: &[u32],
    groups: &[Group],
    wpk: &[u32],
    (q0, q1): (usize, usize),
    pair_words: usize,
    t_len: usize,
    (start, n): (usize, usize),
    accs: &mut [[i32; 4]; MAX_PAIRS],
    dst: &mut RowOut<'_, '_>,
) {
    let np = n.div_ceil(2).min(MAX_PAIRS);
    for q in q0..q1 {
        let Some(w_q) = wpk.get((q - q0) * pair_words..(q - q0 + 1) * pair_words) else {
            continue;
        };
        let Some(acc) = accs.get_mut(..np) else {
            continue;
        };
        match (dst.s, dst.d) {
            (2, 1) => dot_rows::<2, 1>(buf, groups, w_q, t_len, acc),
            (1, 2) => dot_rows::<1, 2>(buf, groups, w_q, t_len, acc),
            _ => dot_rows::<1, 1>(buf, groups, w_q, t_len, acc),
        }
        dst.write(q, start, n, acc);
    }
}

/// The sums of one output-channel pair (packed weights `w`, 6 words per segment) at every
/// output pair `j` of `acc` (outputs `2 j, 2 j + 1`, first entry `2 S j` of each segment):
/// `[acc(z, a), acc(z, a + 1), acc(z + 1, a), acc(z + 1, a + 1)]`, over the `groups`
/// (`(first entry, first weight, segments)`, consecutive segments `t_len` entries apart).
///
/// The hot loop of the M7 convs (about one instruction per MAC): 4 accumulators, 2 pointers
/// and a count in registers. Every group's reads are checked against the slices first; a
/// group that would read outside them (never, by [`plan`]) is left out.
#[inline(never)]
fn dot_rows<const S: usize, const D: usize>(
    buf: &[u32],
    groups: &[Group],
    w: &[u32],
    t_len: usize,
    acc: &mut [[i32; 4]],
) {
    let np = acc.len();
    let reach = S * 2 * np.saturating_sub(1) + S + 2 * D;
    let ok = |&(x, wo, n): &Group| -> bool {
        let last_x = n.checked_sub(1).map(|m| x + m * t_len + reach);
        n > 0 && last_x.is_some_and(|l| l < buf.len()) && wo + 6 * n <= w.len()
    };
    // The bounds of every group, checked once per call (they always hold, by [`plan`]; a
    // group that failed would be left out).
    let all_ok = groups.iter().all(ok);
    for (j, a) in acc.iter_mut().enumerate() {
        let mut sums = [0i32; 4];
        for g in groups {
            if !all_ok && !ok(g) {
                continue;
            }
            let (x, wo, n) = *g;
            let xp = buf.as_ptr().wrapping_add(x + 2 * S * j);
            let wp = w.as_ptr().wrapping_add(wo);
            // SAFETY: `ok` checked that the group's last segment's entries up to
            // `2 S j + S + 2 D` (j < np) and its weights up to `wo + 6 n` lie inside `buf` and
            // `w` (every earlier segment lies before them), and n >= 1.
            sums = unsafe { segments_2x2::<S, D>(xp, wp, n, t_len, sums) };
        }
        *a = sums;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::config::{LAYERS, SLCF_T};
    use crate::kernels::conformance::layer_input;
    use crate::kernels::{Conv2dShape, Conv3dShape};

    /// Every 3-tap layer of SLCF-T (the M7's configuration) takes this kernel.
    #[test]
    fn every_slcf_t_three_tap_layer_fits() {
        for id in LAYERS {
            let spec = SLCF_T.conv(id);
            if spec.k != 3 {
                continue;
            }
            let g = match layer_input(&SLCF_T, id) {
                Ok(d) => *Conv2dShape::from_spec(&spec, d).unwrap().geom(),
                Err(d) => *Conv3dShape::from_spec(&spec, d).unwrap().geom(),
            };
            assert!(plan(&g).is_some(), "{id:?} {g:?}");
        }
    }
}
