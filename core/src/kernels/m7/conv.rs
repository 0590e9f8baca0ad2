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

/// The sizes of one call: `(band entries per segment, outputs per band chunk, output-channel
/// pairs per weight group)`. A row whose band would not fit is cut into chunks of outputs
/// along the fast axis (an even count), each with its own band.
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
    let pair_words = segs.checked_mul(6)?;
    let pairs_per_group = WPACK / pair_words.max(1);
    if segs > MAX_SEG || pairs_per_group == 0 {
        return None;
    }
    let per_seg = BAND / segs.max(1);
    // The most outputs (even) whose band fits `per_seg` entries: S (n - 1) + 2 D + 1 <= per_seg.
    let fit = (per_seg.checked_sub(2 * a2.dil + 1)? / a2.stride + 1) & !1;
    let chunk = a2.n_out.div_ceil(2).saturating_mul(2).min(fit);
    if chunk < 2 {
        return None;
    }
    Some((band_len(chunk, &a2), chunk, pairs_per_group))
}

/// Band entries per segment for a chunk of `n` outputs (rounded up to a pair), each reading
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

/// One output row's band: every slow-axis tap's segments, in weight order.
struct Band {
    /// `[segment][entry]` pairs.
    words: [u32; BAND],
}

impl Band {
    /// Builds the band of `t_len` entries per segment, entry 0 at padded input position `t0`
    /// (`S` times the chunk's first output), of the output row whose slow-axis taps read
    /// input planes `i0[k0]` and rows `i1[k1]` (`None`: the tap is in the padding, its
    /// segments are real zeros). Segment order `[k0][k1][channel pair]`, the weights' order.
    #[allow(clippy::too_many_arguments)]
    fn build(
        &mut self,
        g: &Geom,
        input: &[i8],
        zp: i32,
        i0: &[Option<usize>],
        i1: &[Option<usize>],
        t0: usize,
        t_len: usize,
    ) {
        let [a0, a1, a2] = g.ax;
        let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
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
        // Entries before the row and after it are padding (real zeros); entry `t` is input
        // position `t0 + t - pad`.
        let head_n = pad.saturating_sub(t0).min(t_len);
        let first = t0.saturating_sub(pad);
        let mid_n = n2.saturating_sub(first).min(t_len - head_n);
        let mut segs = self.words.chunks_exact_mut(t_len.max(1));
        for &x0 in i0 {
            for &x1 in i1 {
                for i in 0..cp {
                    let Some(seg) = segs.next() else {
                        return;
                    };
                    let (Some(x0), Some(x1)) = (x0, x1) else {
                        seg.fill(0);
                        continue;
                    };
                    let (head, rest) = seg.split_at_mut(head_n);
                    head.fill(0);
                    let (mid, tail) = rest.split_at_mut(mid_n);
                    tail.fill(0);
                    let r0 = row(2 * i, x0, x1).get(first..).unwrap_or(&[]);
                    let r1 = row(2 * i + 1, x0, x1).get(first..).unwrap_or(&[]);
                    if r0.len() < mid_n {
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

/// The conv over a checked geometry, only the output rows of `c.rows` (others left as they
/// are); `false` (nothing written) when the shape does not [`fits`].
pub(super) fn conv_rows(c: &ConvCall<'_>, out: &mut [i8], broken: bool) -> bool {
    let ConvCall { g, input, p, rows } = *c;
    let Some(sizes) = plan(g) else {
        return false;
    };
    let a2 = g.ax[2];
    match (a2.stride, a2.dil) {
        (1, 1) => run::<1, 1>(g, input, p, rows, sizes, broken, out),
        (2, 1) => run::<2, 1>(g, input, p, rows, sizes, broken, out),
        _ => run::<1, 2>(g, input, p, rows, sizes, broken, out),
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
    (t_len, chunk, pairs_per_group): (usize, usize, usize),
    broken: bool,
    out: &mut [i8],
) {
    let [a0, a1, a2] = g.ax;
    let (t0, t1) = (TapTable::new(&a0), TapTable::new(&a1));
    let (no0, no1, no2) = (a0.n_out, a1.n_out, a2.n_out);
    let out_vox = no0 * no1 * no2;
    let cp = g.cin.div_ceil(2);
    let nseg = a0.k * a1.k * cp;
    let pair_words = nseg * 6;
    let lo = if p.relu { p.zp_out } else { -128 };
    let n_pairs = g.cout.div_ceil(2);
    let mut wpk = [0u32; WPACK];
    let mut band = Band { words: [0; BAND] };
    let (mut i0, mut i1) = ([None; MAX_K], [None; MAX_K]);
    for q0 in (0..n_pairs).step_by(pairs_per_group.max(1)) {
        let q1 = (q0 + pairs_per_group).min(n_pairs);
        pack_weights(g, p.weights, q0..q1, broken, &mut wpk);
        for o0 in 0..no0 {
            tap_inputs(&t0, o0, &mut i0);
            for o1 in rows.runs(o0, no1).into_iter().flat_map(|(lo, hi)| lo..hi) {
                tap_inputs(&t1, o1, &mut i1);
                let obase = (o0 * no1 + o1) * no2;
                for z0 in (0..no2).step_by(chunk.max(1)) {
                    let n = chunk.min(no2 - z0);
                    band.build(
                        g,
                        input,
                        p.zp_in,
                        i0.get(..a0.k).unwrap_or(&[]),
                        i1.get(..a1.k).unwrap_or(&[]),
                        S * z0,
                        t_len,
                    );
                    for q in q0..q1 {
                        let Some(w_q) = wpk.get((q - q0) * pair_words..(q - q0 + 1) * pair_words)
                        else {
                            continue;
                        };
                        let (ca, cb) = (2 * q, 2 * q + 1);
                        let rq = |co: usize| {
                            (
                                p.bias.get(co).copied().unwrap_or(0),
                                p.mult.get(co).copied().unwrap_or(0),
                                p.shift.get(co).copied().unwrap_or(0),
                            )
                        };
                        let (pa, pb) = (rq(ca), rq(cb));
                        let mut put = |co: usize,
                                       (b, m, s): (i32, i32, i32),
                                       z: usize,
                                       acc: i32| {
                            if co < g.cout && z < no2 {
                                if let Some(o) = out.get_mut(co * out_vox + obase + z) {
                                    *o = requantize_i8(acc.saturating_add(b), m, s, p.zp_out, lo);
                                }
                            }
                        };
                        for z in (0..n).step_by(2) {
                            let [x0a, x0b, x1a, x1b] =
                                dot_2x2::<S, D>(&band.words, S * z, t_len, w_q, nseg);
                            put(ca, pa, z0 + z, x0a);
                            put(cb, pb, z0 + z, x0b);
                            put(ca, pa, z0 + z + 1, x1a);
                            put(cb, pb, z0 + z + 1, x1b);
                        }
                    }
                }
            }
        }
    }
}

/// The sums `[acc(z, a), acc(z, a + 1), acc(z + 1, a), acc(z + 1, a + 1)]` of one
/// output-channel pair (packed weights `w`, 6 words per segment) at the output pair whose
/// first band entry is `x0` (`S z`): over `nseg` segments of `t_len` entries of `band`.
///
/// The hot loop of the M7 convs (about one instruction per MAC): 4 accumulators, 2 pointers
/// and a count in registers. Returns zeros when the slices are shorter than the loop needs
/// (never, by [`plan`]).
#[inline(never)]
fn dot_2x2<const S: usize, const D: usize>(
    band: &[u32],
    x0: usize,
    t_len: usize,
    w: &[u32],
    nseg: usize,
) -> [i32; 4] {
    // Last entry read: x0 + (nseg - 1) t_len + S + 2 D; last weight: 6 nseg - 1.
    let need_x = nseg
        .checked_sub(1)
        .and_then(|n| n.checked_mul(t_len))
        .and_then(|n| n.checked_add(x0 + S + 2 * D));
    match need_x {
        Some(last) if last < band.len() && 6 * nseg <= w.len() => {}
        _ => return [0; 4],
    }
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    let mut xp = band.as_ptr().wrapping_add(x0);
    let mut wp = w.as_ptr();
    for _ in 0..nseg {
        // SAFETY: checked above: the segment's entries xp[0..=S + 2 D] and its weights
        // wp[0..6] lie inside `band` and `w` for every one of the `nseg` segments.
        unsafe {
            let (p0, q0) = (*xp, *xp.add(S));
            let (wa, wb) = (*wp, *wp.add(1));
            a0 = smlad(p0, wa, a0);
            a1 = smlad(p0, wb, a1);
            a2 = smlad(q0, wa, a2);
            a3 = smlad(q0, wb, a3);
            let (p1, q1) = (*xp.add(D), *xp.add(S + D));
            let (wa, wb) = (*wp.add(2), *wp.add(3));
            a0 = smlad(p1, wa, a0);
            a1 = smlad(p1, wb, a1);
            a2 = smlad(q1, wa, a2);
            a3 = smlad(q1, wb, a3);
            let (p2, q2) = (*xp.add(2 * D), *xp.add(S + 2 * D));
            let (wa, wb) = (*wp.add(4), *wp.add(5));
            a0 = smlad(p2, wa, a0);
            a1 = smlad(p2, wb, a1);
            a2 = smlad(q2, wa, a2);
            a3 = smlad(q2, wb, a3);
        }
        xp = xp.wrapping_add(t_len);
        wp = wp.wrapping_add(6);
    }
    [a0, a1, a2, a3]
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::config::{LayerId, LAYERS, SLCF_T};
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
            assert!(fits(&g), "{id:?} {:?} {g:?}", plan(&g));
            let _ = LayerId::C0;
        }
    }
}
