//! The 1x1(x1) int8 convs on the DSP extension: the laterals (2D pointwise), the fusion convs
//! `f1`/`f2` (two inputs, the second dense, gathered through the warp map or broadcast) and
//! the class conv fused with the argmax (`docs/kernels.md`, "Cortex-M7 DSP kernels").
//!
//! Per voxel the input channels are widened to i16 with the zero point subtracted and packed
//! two by two into [`pair`]s (a gathered voxel outside the source volume, a real zero, packs
//! 0); the weights of each output channel are packed the same way once per call. One `SMLAD`
//! then adds two channels' products; two voxels share every weight load. The bias is added
//! saturating and the sum requantized exactly as the reference does, so the bits are the
//! reference's. The class argmax compares the reference's keys `(acc mult) 2^(S - shift)`
//! exactly in 64-bit arithmetic ([`key_gt`]) instead of i128.

use super::dsp::{pair, smlad};
use crate::kernels::reference_i8::uniform_multiplier;
use super::conv::Rq;
use crate::kernels::{ConvI8, FusionInput, OUTSIDE};

/// Most input-channel pairs of a voxel.
const MAX_CP: usize = 32;
/// Words of the packed weights (`cout * ceil(cin / 2)`): 8 KiB on the stack.
const WPACK: usize = 2048;

/// Where the channels of one voxel come from: the first input `[ca][vox]` and the second.
#[derive(Clone, Copy)]
pub(super) struct Inputs<'a> {
    /// First input `[ca][vox]`.
    pub a: &'a [i8],
    /// Its channels.
    pub ca: usize,
    /// The second input (`cb` channels; `Dense(&[])` with `cb = 0` for a plain pointwise conv).
    pub b: FusionInput<'a, i8>,
    /// Its channels.
    pub cb: usize,
    /// Voxels per channel.
    pub vox: usize,
    /// The zero point of both inputs.
    pub zp: i32,
}

/// Voxels whose channel pairs are built at once (channel by channel, along the planes).
const BLOCK: usize = 16;

impl Inputs<'_> {
    /// The pairs of voxels `v0..v0 + n` (`n <= BLOCK`) as `x[j * cp + i]` = channels
    /// `(2 i, 2 i + 1)` of voxel `v0 + j`, built one input plane at a time (lengths checked by
    /// the caller's kernel checks; an index outside a slice reads a real zero).
    fn block(&self, v0: usize, n: usize, x: &mut [u32; BLOCK * MAX_CP]) {
        let cp = self.cin().div_ceil(2);
        let zp = self.zp as i16;
        let mut lo = [0i16; BLOCK];
        let mut hi = [0i16; BLOCK];
        for i in 0..cp {
            self.plane(2 * i, v0, n, zp, &mut lo);
            self.plane(2 * i + 1, v0, n, zp, &mut hi);
            for (j, (&l, &h)) in lo.iter().zip(hi.iter()).enumerate().take(n) {
                if let Some(d) = x.get_mut(j * cp + i) {
                    *d = pair(l, h);
                }
            }
        }
    }

    /// Channel `c` of voxels `v0..v0 + n`, widened with the zero point subtracted, into `d`.
    #[inline(always)]
    fn plane(&self, c: usize, v0: usize, n: usize, zp: i16, d: &mut [i16; BLOCK]) {
        let dense = |t: &[i8], ch: usize, d: &mut [i16; BLOCK]| match t.get(ch * self.vox + v0..) {
            Some(src) if src.len() >= n => {
                for (o, &q) in d.iter_mut().zip(src).take(n) {
                    *o = i16::from(q) - zp;
                }
            }
            _ => d.fill(0),
        };
        if c < self.ca {
            return dense(self.a, c, d);
        }
        let j = c - self.ca;
        if j >= self.cb {
            d.fill(0);
            return;
        }
        match self.b {
            FusionInput::Dense(t) => dense(t, j, d),
            FusionInput::Broadcast(t) => d.fill(t.get(j).map_or(0, |&q| i16::from(q) - zp)),
            FusionInput::Gather { src, map } => {
                let plane = src.get(j * self.vox..(j + 1) * self.vox).unwrap_or(&[]);
                let m = map.get(v0..).unwrap_or(&[]);
                for (o, &i) in d.iter_mut().zip(m).take(n) {
                    *o = if i == OUTSIDE {
                        0
                    } else {
                        plane.get(i as usize).map_or(0, |&q| i16::from(q) - zp)
                    };
                }
            }
        }
    }

    /// Input channels.
    fn cin(&self) -> usize {
        self.ca + self.cb
    }
}

/// The packed weights `[cout][ceil(cin / 2)]` of `w` (`[cout][cin]`) into `out`; `broken`
/// swaps the lanes of output channel 0 (the deliberately wrong variant).
fn pack(w: &[i8], cin: usize, cout: usize, broken: bool, out: &mut [u32]) {
    let cp = cin.div_ceil(2);
    let wt = |co: usize, ci: usize| -> i16 {
        if ci >= cin {
            return 0;
        }
        w.get(co * cin + ci).map_or(0, |&v| i16::from(v))
    };
    for (j, o) in out.iter_mut().enumerate().take(cout * cp) {
        let (co, i) = (j / cp.max(1), j % cp.max(1));
        *o = if broken && co == 0 {
            pair(wt(co, 2 * i + 1), wt(co, 2 * i))
        } else {
            pair(wt(co, 2 * i), wt(co, 2 * i + 1))
        };
    }
}

/// Most output channels (classes) of a call: the per-channel constants live on the stack.
const MAX_COUT: usize = 64;

/// True when the call fits the stack buffers.
fn fits(cin: usize, cout: usize) -> bool {
    let cp = cin.div_ceil(2);
    cp <= MAX_CP && cout <= MAX_COUT && cout.checked_mul(cp).is_some_and(|n| n <= WPACK)
}

/// The dot products of two voxels' pairs with one output channel's packed weights.
#[inline(always)]
fn dot2(x0: &[u32], x1: &[u32], w: &[u32]) -> (i32, i32) {
    let (mut a0, mut a1) = (0i32, 0i32);
    for ((&p0, &p1), &wv) in x0.iter().zip(x1).zip(w) {
        a0 = smlad(p0, wv, a0);
        a1 = smlad(p1, wv, a1);
    }
    (a0, a1)
}

/// The voxels two at a time: calls `each(v, pairs of v, pairs of v + 1)` (the second is
/// voxel `v` again at an odd end; `each` ignores it).
#[inline(always)]
fn voxel_pairs(inp: &Inputs<'_>, mut each: impl FnMut(usize, &[u32], &[u32])) {
    let cp = inp.cin().div_ceil(2);
    let mut x = [0u32; BLOCK * MAX_CP];
    for v0 in (0..inp.vox).step_by(BLOCK) {
        let n = BLOCK.min(inp.vox - v0);
        inp.block(v0, n, &mut x);
        for j in (0..n).step_by(2) {
            let j1 = if j + 1 < n { j + 1 } else { j };
            let x0 = x.get(j * cp..(j + 1) * cp).unwrap_or(&[]);
            let x1 = x.get(j1 * cp..(j1 + 1) * cp).unwrap_or(&[]);
            each(v0 + j, x0, x1);
        }
    }
}

/// The pointwise or fusion conv `out[co][v] = requant(bias + sum w (x - zp))` over the
/// channels of `inp` (arguments checked by the caller); `false` (nothing written) when it
/// does not fit the buffers.
pub(super) fn conv(inp: &Inputs<'_>, p: &ConvI8<'_>, broken: bool, out: &mut [i8]) -> bool {
    let (cin, vox) = (inp.cin(), inp.vox);
    let cout = p.bias.len();
    if !fits(cin, cout) {
        return false;
    }
    let cp = cin.div_ceil(2);
    let mut wpk = [0u32; WPACK];
    pack(p.weights, cin, cout, broken, &mut wpk);
    let lo = if p.relu { p.zp_out } else { -128 };
    let mut rq = [Rq::new(p, 0, lo); MAX_COUT];
    for (co, r) in rq.iter_mut().enumerate().take(cout) {
        *r = Rq::new(p, co, lo);
    }
    voxel_pairs(inp, |v, x0, x1| {
        for ((co, w), r) in wpk.chunks_exact(cp.max(1)).take(cout).enumerate().zip(&rq) {
            let (s0, s1) = dot2(x0, x1, w);
            if let Some(o) = out.get_mut(co * vox + v..(co * vox + v + 2).min((co + 1) * vox)) {
                let mut it = o.iter_mut();
                if let Some(d) = it.next() {
                    *d = r.apply(s0);
                }
                if let Some(d) = it.next() {
                    *d = r.apply(s1);
                }
            }
        }
    });
    true
}

/// `p1 2^e1 > p2 2^e2` exactly, for `|p1|, |p2| < 2^62` and `e1, e2 <= 62`: the reference's
/// i128 key comparison in 64-bit arithmetic.
#[inline(always)]
pub(super) fn key_gt(p1: i64, e1: u32, p2: i64, e2: u32) -> bool {
    if e1 == e2 {
        return p1 > p2;
    }
    // Shift the side with the larger exponent by the difference d; if its magnitude reaches
    // 2^62 after the shift it dominates (the other side is below 2^62), so its sign decides.
    let scaled_gt = |p: i64, d: u32, q: i64| -> bool {
        if p == 0 {
            return 0 > q;
        }
        if d >= 62 || (p.unsigned_abs() >> (62 - d)) != 0 {
            return p > 0;
        }
        (p << d) > q
    };
    if e1 > e2 {
        scaled_gt(p1, e1 - e2, p2)
    } else {
        // p1 > p2 2^d  <=>  !(p2 2^d >= p1)  <=>  !(p2 2^d > p1 || p2 2^d == p1)
        let d = e2 - e1;
        let p2_scaled_gt = scaled_gt(p2, d, p1);
        let equal = d < 62 && (p2.unsigned_abs() >> (62 - d)) == 0 && (p2 << d) == p1;
        !(p2_scaled_gt || equal)
    }
}

/// The class conv fused with the argmax (ties to the smallest class, the reference's keys;
/// arguments checked by the caller); `false` when it does not fit the buffers.
pub(super) fn class_argmax(
    inp: &Inputs<'_>,
    p: &ConvI8<'_>,
    broken: bool,
    labels: &mut [u8],
) -> bool {
    let (cin, vox) = (inp.cin(), inp.vox);
    let cout = p.bias.len();
    if !fits(cin, cout) || cout > 256 {
        return false;
    }
    let cp = cin.div_ceil(2);
    let mut wpk = [0u32; WPACK];
    pack(p.weights, cin, cout, broken, &mut wpk);
    let uniform = uniform_multiplier(p);
    let s_max = p.shift.iter().copied().max().unwrap_or(0);
    let logit = |co: usize, s: i32| -> i32 {
        let v = s.saturating_add(p.bias.get(co).copied().unwrap_or(0));
        if p.relu && v < 0 {
            0
        } else {
            v
        }
    };
    // Per class: the key's multiplier and exponent, and the key's scale as an f32
    // (`mult 2^e`, exact up to the rounding of `mult`) for the fast comparison.
    let mut me = [(0i64, 0u32); 256];
    let mut scale = [0f32; 256];
    for (co, (m_e, sc)) in me.iter_mut().zip(scale.iter_mut()).enumerate().take(cout) {
        let m = p.mult.get(co).copied().unwrap_or(0);
        let e = (s_max - p.shift.get(co).copied().unwrap_or(0)).clamp(0, 62) as u32;
        *m_e = (i64::from(m), e);
        *sc = m as f32 * f32::from_bits((e + 127) << 23);
    }
    let mut logits = [[0i32; 2]; MAX_COUT];
    voxel_pairs(inp, |v, x0, x1| {
        for ((co, w), l) in wpk
            .chunks_exact(cp.max(1))
            .take(cout)
            .enumerate()
            .zip(logits.iter_mut())
        {
            let (s0, s1) = dot2(x0, x1, w);
            *l = [logit(co, s0), logit(co, s1)];
        }
        let ls = logits.get(..cout).unwrap_or(&[]);
        let mut arg = [0u8; 2];
        for (j, a) in arg.iter_mut().enumerate() {
            *a = if uniform {
                argmax_plain(ls, j)
            } else {
                argmax_keys(ls, j, &me, &scale)
            };
        }
        if let Some(d) = labels.get_mut(v) {
            *d = arg[0];
        }
        if v + 1 < vox {
            if let Some(d) = labels.get_mut(v + 1) {
                *d = arg[1];
            }
        }
    });
    true
}

/// The first class with the largest logit `ls[c][j]` (all classes share one multiplier).
#[inline(always)]
fn argmax_plain(ls: &[[i32; 2]], j: usize) -> u8 {
    let (mut best, mut arg) = (i32::MIN, 0u8);
    for (c, l) in ls.iter().enumerate() {
        let l = l[j];
        if c == 0 || l > best {
            best = l;
            arg = c as u8;
        }
    }
    arg
}

/// The first class with the largest key `ls[c][j] mult[c] 2^e[c]` (`me`), compared in f32
/// (`scale`) where the estimates are far enough apart and exactly otherwise
/// ([`gt_filtered`]).
#[inline(always)]
fn argmax_keys(ls: &[[i32; 2]], j: usize, me: &[(i64, u32); 256], scale: &[f32; 256]) -> u8 {
    let mut best = (0f32, 0i32, 0usize);
    for (c, ((l, &sc), _)) in ls.iter().zip(scale.iter()).zip(me.iter()).enumerate() {
        let l = l[j];
        let kf = l as f32 * sc;
        if c == 0 || gt_filtered(kf, l, c, &best, me) {
            best = (kf, l, c);
        }
    }
    best.2 as u8
}

/// Whether the key of logit `l` of class `c` (f32 estimate `kf`) beats the best `(f32
/// estimate, logit, class)` `b`: decided in f32 when the two estimates differ by more than
/// their error bound, else exactly by [`key_gt`] on the i64 products (`me`: each class's
/// multiplier and exponent).
///
/// Each estimate is within a relative `2^-22` of its key (three f32 roundings of at most
/// `2^-24` each: the logit, the multiplier, the product; `2^e` is exact), so a difference
/// beyond `2^-18 (|kf| + |b|)` has the sign of the exact difference.
#[inline(always)]
fn gt_filtered(kf: f32, l: i32, c: usize, b: &(f32, i32, usize), me: &[(i64, u32); 256]) -> bool {
    let d = kf - b.0;
    let tol = (kf.abs() + b.0.abs()) * (1.0 / 262_144.0);
    if d > tol {
        true
    } else if d < -tol {
        false
    } else {
        let (m1, e1) = me.get(c).copied().unwrap_or((0, 0));
        let (m2, e2) = me.get(b.2).copied().unwrap_or((0, 0));
        key_gt(i64::from(l) * m1, e1, i64::from(b.1) * m2, e2)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::kernels::conformance::Rng;

    fn key(p: i64, e: u32) -> i128 {
        i128::from(p) << e
    }

    #[test]
    fn key_comparison_equals_the_i128_keys() {
        let mut r = Rng::new(0x6b65);
        let edges = [
            0i64,
            1,
            -1,
            3,
            (1 << 61) - 1,
            -(1 << 61) + 1,
            (1 << 62) - 1,
            -(1 << 62) + 1,
        ];
        for i in 0..200_000u32 {
            let draw = |r: &mut Rng| -> i64 {
                match r.below(4) {
                    0 => edges[r.index(edges.len())],
                    1 => r.i32_any() as i64,
                    2 => (r.next_u64() as i64) >> (2 + r.below(62) as u32),
                    _ => r.i32_in(-4, 4) as i64,
                }
            };
            let (p1, p2) = (draw(&mut r), draw(&mut r));
            let e1 = r.below(63) as u32;
            let e2 = if i % 3 == 0 {
                e1
            } else {
                (e1 + r.below(4) as u32).min(62)
            };
            let (p2, e2) = if i % 2 == 0 {
                (p2, e2)
            } else {
                (p1 >> 1, (e1 + 1).min(62))
            };
            assert_eq!(
                key_gt(p1, e1, p2, e2),
                key(p1, e1) > key(p2, e2),
                "{p1} {e1} {p2} {e2}"
            );
            assert_eq!(
                key_gt(p2, e2, p1, e1),
                key(p2, e2) > key(p1, e1),
                "{p2} {e2} {p1} {e1}"
            );
        }
    }
}
