//! The int8 conv with 3 taps along the fastest axis (every 3x3 and 3x3x3 conv of the network)
//! on the DSP extension: two output channels times two outputs per block, two MACs per
//! `SMLAD` (`docs/kernels.md`, "Cortex-M7 DSP kernels").
//!
//! For each output row (fixed x and y of a volume, fixed row of an image) the kernel first
//! builds a *band*: for every valid tap along the two slow axes and every pair of input
//! channels `(2i, 2i + 1)`, the input row of both channels widened to i16 with the zero point
//! subtracted, one [`pair`] per input position, padded with real zeros (pair 0) on both sides.
//! Band entry `t` of a segment is input position `t - pad`, so output `o` reads entries
//! `S o + D k` for its taps `k = 0, 1, 2` (stride `S`, dilation `D`, compile-time constants of
//! the specialized loops). The weights of two output channels are packed the same way, per
//! segment and tap: the pair of input channels of output channel `a`, then of `a + 1`. One
//! `SMLAD` of a band entry and a weight pair then adds `w0 x0 + w1 x1`: the products of two
//! input channels. Taps along the slow axes that fall in the padding have no segment (they
//! contribute `w (zp - zp) = 0`); along the fast axis the zero pairs contribute nothing.
//!
//! The sum is the reference's exact i32 sum of `w (x - zp)` over the valid taps (no partial
//! sum can overflow: at most `MAX_I8_TAPS` taps of magnitude `< 2^15`); the bias is then
//! added saturating and the result requantized by `requant::requantize_i8` itself. Bit-exact
//! with `reference_i8` by construction; the conformance suite checks it on every shape.

use super::dsp::{pair, smlad};
use crate::kernels::requant::requantize_i8;
use crate::kernels::shapes::{Axis, ConvCall, Geom, TapTable};
use crate::kernels::{ConvI8, MAX_K};

/// Words (pairs) of the band of one output row: 8 KiB on the stack.
const BAND: usize = 2048;
/// Words of the packed weights of one group of output-channel pairs: 8 KiB on the stack.
const WPACK: usize = 2048;
/// Most segments of a band (slow-axis taps times input-channel pairs).
const MAX_SEG: usize = 512;

/// True when [`conv_rows`] computes this geometry: 3 taps along the fastest axis with
/// (stride, dilation) (1, 1), (2, 1) or (1, 2), and band and weights within their buffers.
pub(super) fn fits(g: &Geom) -> bool {
    plan(g).is_some()
}

/// The sizes of one call: `(segments of a full band, band entries per segment, output-channel
/// pairs per weight group)`.
fn plan(g: &Geom) -> Option<(usize, usize, usize)> {
    let [a0, a1, a2] = g.ax;
    if a2.k != 3 || !matches!((a2.stride, a2.dil), (1, 1) | (2, 1) | (1, 2)) {
        return None;
    }
    if a0.k > MAX_K || a1.k > MAX_K || a2.n_out == 0 {
        return None;
    }
    let cp = g.cin.div_ceil(2);
    let segs = a0.k.checked_mul(a1.k)?.checked_mul(cp)?;
    let t = band_len(&a2);
    let pair_words = segs.checked_mul(6)?;
    let pairs_per_group = WPACK / pair_words.max(1);
    if segs > MAX_SEG || segs.checked_mul(t)? > BAND || pairs_per_group == 0 {
        return None;
    }
    Some((segs, t, pairs_per_group))
}

/// Band entries per segment: the outputs rounded up to a pair, each reading `S o + D k`.
fn band_len(a2: &Axis) -> usize {
    let pairs = a2.n_out.div_ceil(2) * 2;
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
        w.get(co * per_out + ci * kk + tap).map_or(0, |&v| i16::from(v))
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

/// One output row's band: its segments and, per segment, the offset of its weights within
/// one packed output-channel pair.
struct Band {
    /// `[segment][entry]` pairs.
    words: [u32; BAND],
    /// Weight offset (words) of each segment.
    w_off: [u16; MAX_SEG],
    /// Segments built.
    n: usize,
}

impl Band {
    /// Builds the band of the output row whose valid slow-axis taps are `v0` x `v1`
    /// (`(tap, input index)` pairs).
    fn build(&mut self, g: &Geom, input: &[i8], zp: i32, v0: &[(usize, usize)], v1: &[(usize, usize)]) {
        let [a0, a1, a2] = g.ax;
        let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
        let t_len = band_len(&a2);
        let cp = g.cin.div_ceil(2);
        let pad = a2.pad;
        let zp16 = zp as i16;
        let row = |c: usize, i0: usize, i1: usize| -> &[i8] {
            if c >= g.cin {
                return &[];
            }
            let start = ((c * n0 + i0) * n1 + i1) * n2;
            input.get(start..start + n2).unwrap_or(&[])
        };
        let mut n = 0;
        let mut segs = self.words.chunks_exact_mut(t_len.max(1));
        for &(k0, i0) in v0 {
            for &(k1, i1) in v1 {
                for i in 0..cp {
                    let (Some(seg), Some(off)) = (segs.next(), self.w_off.get_mut(n)) else {
                        return;
                    };
                    *off = (((k0 * a1.k + k1) * cp + i) * 6) as u16;
                    n += 1;
                    self.n = n;
                    let (r0, r1) = (row(2 * i, i0, i1), row(2 * i + 1, i0, i1));
                    // Entries before the row and after it are padding (real zeros).
                    let lo = pad.min(t_len);
                    let (head, rest) = seg.split_at_mut(lo);
                    head.fill(0);
                    let len = n2.min(rest.len());
                    let (mid, tail) = rest.split_at_mut(len);
                    tail.fill(0);
                    if r0.len() != n2 {
                        mid.fill(0);
                    } else if r1.is_empty() {
                        for (d, &x) in mid.iter_mut().zip(r0) {
                            *d = pair(i16::from(x) - zp16, 0);
                        }
                    } else {
                        for ((d, &x), &y) in mid.iter_mut().zip(r0).zip(r1) {
                            *d = pair(i16::from(x) - zp16, i16::from(y) - zp16);
                        }
                    }
                }
            }
        }
        self.n = n;
    }
}

/// The conv over a checked geometry, only the output rows of `c.rows` (others left as they
/// are); `false` (nothing written) when the shape does not [`fits`].
pub(super) fn conv_rows(c: &ConvCall<'_>, out: &mut [i8], broken: bool) -> bool {
    let ConvCall { g, input, p, rows } = *c;
    let Some((_, t_len, pairs_per_group)) = plan(g) else {
        return false;
    };
    let a2 = g.ax[2];
    match (a2.stride, a2.dil) {
        (1, 1) => run::<1, 1>(g, input, p, rows, t_len, pairs_per_group, broken, out),
        (2, 1) => run::<2, 1>(g, input, p, rows, t_len, pairs_per_group, broken, out),
        _ => run::<1, 2>(g, input, p, rows, t_len, pairs_per_group, broken, out),
    }
    true
}

/// The loop nest, specialized for the fast axis' stride `S` and dilation `D`.
#[allow(clippy::too_many_arguments)]
fn run<const S: usize, const D: usize>(
    g: &Geom,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &crate::kernels::RowWindow,
    t_len: usize,
    pairs_per_group: usize,
    broken: bool,
    out: &mut [i8],
) {
    let [a0, a1, a2] = g.ax;
    let (t0, t1) = (TapTable::new(&a0), TapTable::new(&a1));
    let (no0, no1, no2) = (a0.n_out, a1.n_out, a2.n_out);
    let out_vox = no0 * no1 * no2;
    let cp = g.cin.div_ceil(2);
    let pair_words = a0.k * a1.k * cp * 6;
    let lo = if p.relu { p.zp_out } else { -128 };
    let n_pairs = g.cout.div_ceil(2);
    let mut wpk = [0u32; WPACK];
    let mut band = Band {
        words: [0; BAND],
        w_off: [0; MAX_SEG],
        n: 0,
    };
    let mut v0 = [(0usize, 0usize); MAX_K];
    let mut v1 = [(0usize, 0usize); MAX_K];
    for q0 in (0..n_pairs).step_by(pairs_per_group.max(1)) {
        let q1 = (q0 + pairs_per_group).min(n_pairs);
        pack_weights(g, p.weights, q0..q1, broken, &mut wpk);
        for o0 in 0..no0 {
            let nv0 = t0.valid_at(o0, &mut v0);
            for o1 in rows
                .runs(o0, no1)
                .into_iter()
                .flat_map(|(lo, hi)| lo..hi)
            {
                let nv1 = t1.valid_at(o1, &mut v1);
                band.build(
                    g,
                    input,
                    p.zp_in,
                    v0.get(..nv0).unwrap_or(&[]),
                    v1.get(..nv1).unwrap_or(&[]),
                );
                let obase = (o0 * no1 + o1) * no2;
                for q in q0..q1 {
                    let w_q = wpk
                        .get((q - q0) * pair_words..(q - q0 + 1) * pair_words)
                        .unwrap_or(&[]);
                    row_pair::<S, D>(&band, t_len, w_q, no2, |z, acc| {
                        for (j, &a) in acc.iter().enumerate() {
                            let co = 2 * q + j % 2;
                            let zz = z + j / 2;
                            if co >= g.cout || zz >= no2 {
                                continue;
                            }
                            let b = p.bias.get(co).copied().unwrap_or(0);
                            let m = p.mult.get(co).copied().unwrap_or(0);
                            let s = p.shift.get(co).copied().unwrap_or(0);
                            if let Some(o) = out.get_mut(co * out_vox + obase + zz) {
                                *o = requantize_i8(a.saturating_add(b), m, s, p.zp_out, lo);
                            }
                        }
                    });
                }
            }
        }
    }
}

/// The sums of one output-channel pair (weights `w_q`) along one output row: calls
/// `store(z, [acc(z, a), acc(z, a + 1), acc(z + 1, a), acc(z + 1, a + 1)])` for every
/// even `z < n_out`.
#[inline(always)]
fn row_pair<const S: usize, const D: usize>(
    band: &Band,
    t_len: usize,
    w_q: &[u32],
    n_out: usize,
    mut store: impl FnMut(usize, [i32; 4]),
) {
    let segs = band
        .words
        .chunks_exact(t_len.max(1))
        .zip(band.w_off.iter())
        .take(band.n);
    for z in (0..n_out).step_by(2) {
        let mut acc = [0i32; 4];
        for (seg, &off) in segs.clone() {
            let off = usize::from(off);
            let (Some(x), Some(w)) = (
                seg.get(S * z..S * z + S + 2 * D + 1),
                w_q.get(off..off + 6),
            ) else {
                continue;
            };
            for k in 0..3 {
                let (x0, x1) = (x[D * k], x[S + D * k]);
                let (wa, wb) = (w[2 * k], w[2 * k + 1]);
                acc[0] = smlad(x0, wa, acc[0]);
                acc[1] = smlad(x0, wb, acc[1]);
                acc[2] = smlad(x1, wa, acc[2]);
                acc[3] = smlad(x1, wb, acc[3]);
            }
        }
        store(z, acc);
    }
}
