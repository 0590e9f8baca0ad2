//! The 1x1(x1) int8 convs on the DSP extension: the laterals (2D pointwise), the fusion convs
//! `f1`/`f2` (two inputs, the second dense, gathered through the warp map or broadcast) and
//! the class conv fused with the argmax (`docs/kernels.md`, "Cortex-M7 DSP kernels").
//!
//! The input channels of a block of 16 voxels are widened to i16 with the zero point
//! subtracted and packed two by two into [`pair`]s, plane by plane (a gathered voxel outside
//! the source volume, a real zero, packs 0); the weights of each output channel are packed the
//! same way once per call. One `SMLAD` then adds two channels' products. The number of channel
//! pairs is a compile-time constant of the loops (1, 2, 4, 8, 16 or 32; a count in between is
//! padded with zero pairs), so the per-voxel dot products are straight-line code. The bias is
//! added saturating and the sum requantized exactly as the reference does ([`Rq`]), so the
//! bits are the reference's. The class argmax compares the reference's keys
//! `(acc mult) 2^(S - shift)`: in f32 when the estimates are far apart, else exactly in 64-bit
//! arithmetic ([`key_gt`]) instead of i128.

use super::conv::Rq;
use super::dsp::{pair, smlad};
use crate::kernels::reference_i8::uniform_multiplier;
use crate::kernels::{ConvI8, FusionInput, OUTSIDE};

/// Voxels whose channel pairs are built at once (channel by channel, along the planes).
const BLOCK: usize = 16;
/// Most output channels (classes) of a call: the packed weights and per-channel constants
/// live on the stack.
const MAX_COUT: usize = 64;
/// Most input-channel pairs.
const MAX_CP: usize = 32;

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

impl Inputs<'_> {
    /// The pairs of voxels `v0..v0 + n` (`n <= BLOCK`): `x[j][i]` = channels `(2 i, 2 i + 1)`
    /// of voxel `v0 + j` (zero pairs past the input channels), built one input plane at a
    /// time (lengths checked by the caller's kernel checks; an index outside a slice reads a
    /// real zero).
    fn block<const CP: usize>(&self, v0: usize, n: usize, x: &mut [[u32; CP]; BLOCK]) {
        let zp = self.zp as i16;
        let mut lo = [0i16; BLOCK];
        let mut hi = [0i16; BLOCK];
        for i in 0..CP {
            self.plane(2 * i, v0, n, zp, &mut lo);
            self.plane(2 * i + 1, v0, n, zp, &mut hi);
            for ((xj, &l), &h) in x.iter_mut().zip(lo.iter()).zip(hi.iter()).take(n) {
                xj[i] = pair(l, h);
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

/// The packed weights `[cout][CP]` of `w` (`[cout][cin]`, zero pairs past `cin`); `broken`
/// swaps the lanes of output channel 0 (the deliberately wrong variant).
fn pack<const CP: usize>(w: &[i8], cin: usize, cout: usize, broken: bool) -> [[u32; CP]; MAX_COUT] {
    let wt = |co: usize, ci: usize| -> i16 {
        if ci >= cin {
            return 0;
        }
        w.get(co * cin + ci).map_or(0, |&v| i16::from(v))
    };
    let mut out = [[0u32; CP]; MAX_COUT];
    for (co, row) in out.iter_mut().enumerate().take(cout) {
        for (i, o) in row.iter_mut().enumerate() {
            *o = if broken && co == 0 {
                pair(wt(co, 2 * i + 1), wt(co, 2 * i))
            } else {
                pair(wt(co, 2 * i), wt(co, 2 * i + 1))
            };
        }
    }
    out
}

/// The dot product of one voxel's pairs with one output channel's packed weights.
#[inline(always)]
fn dot<const CP: usize>(x: &[u32; CP], w: &[u32; CP]) -> i32 {
    let mut a = 0i32;
    for i in 0..CP {
        a = smlad(x[i], w[i], a);
    }
    a
}

/// The integer logit of class `co < MAX_COUT` for one voxel's pairs `x`: `bias + sum w (x -
/// zp)` (saturating bias add), with ReLU `max(0, .)`.
#[inline(always)]
fn class_logit<const CP: usize>(
    x: &[u32; CP],
    wpk: &[[u32; CP]; MAX_COUT],
    bias: &[i32; MAX_COUT],
    co: usize,
    relu: bool,
) -> i32 {
    let (w, b) = match (wpk.get(co), bias.get(co)) {
        (Some(w), Some(&b)) => (w, b),
        _ => return 0,
    };
    let v = dot::<CP>(x, w).saturating_add(b);
    if relu && v < 0 {
        0
    } else {
        v
    }
}

/// Runs `body::<CP>` with the smallest supported pair count `CP >= ceil(cin / 2)`; `false`
/// when `cin` needs more than [`MAX_CP`] pairs or `cout` exceeds [`MAX_COUT`].
macro_rules! with_cp {
    ($cin:expr, $cout:expr, $f:ident($($arg:expr),*)) => {{
        let cp = $cin.div_ceil(2);
        if $cout > MAX_COUT || cp > MAX_CP {
            false
        } else if cp <= 1 {
            $f::<1>($($arg),*)
        } else if cp <= 2 {
            $f::<2>($($arg),*)
        } else if cp <= 4 {
            $f::<4>($($arg),*)
        } else if cp <= 8 {
            $f::<8>($($arg),*)
        } else if cp <= 16 {
            $f::<16>($($arg),*)
        } else {
            $f::<32>($($arg),*)
        }
    }};
}

/// The pointwise or fusion conv `out[co][v] = requant(bias + sum w (x - zp))` over the
/// channels of `inp` (arguments checked by the caller); `false` (nothing written) when it
/// does not fit the buffers.
pub(super) fn conv(inp: &Inputs<'_>, p: &ConvI8<'_>, broken: bool, out: &mut [i8]) -> bool {
    with_cp!(inp.cin(), p.bias.len(), conv_cp(inp, p, broken, out))
}

fn conv_cp<const CP: usize>(
    inp: &Inputs<'_>,
    p: &ConvI8<'_>,
    broken: bool,
    out: &mut [i8],
) -> bool {
    let (cin, vox) = (inp.cin(), inp.vox);
    let cout = p.bias.len();
    let wpk = pack::<CP>(p.weights, cin, cout, broken);
    let lo = if p.relu { p.zp_out } else { -128 };
    let mut rq = [Rq::new(p, 0, lo); MAX_COUT];
    for (co, r) in rq.iter_mut().enumerate().take(cout) {
        *r = Rq::new(p, co, lo);
    }
    let mut x = [[0u32; CP]; BLOCK];
    for v0 in (0..vox).step_by(BLOCK) {
        let n = BLOCK.min(vox - v0);
        inp.block::<CP>(v0, n, &mut x);
        for (co, (w, r)) in wpk.iter().zip(rq.iter()).enumerate().take(cout) {
            let Some(row) = out.get_mut(co * vox + v0..co * vox + v0 + n) else {
                continue;
            };
            if r.fast() {
                let f = r.to_fast();
                for (o, xj) in row.iter_mut().zip(x.iter()) {
                    *o = f.apply(dot::<CP>(xj, w));
                }
            } else {
                for (o, xj) in row.iter_mut().zip(x.iter()) {
                    *o = r.apply(dot::<CP>(xj, w));
                }
            }
        }
    }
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
    with_cp!(inp.cin(), p.bias.len(), class_cp(inp, p, broken, labels))
}

fn class_cp<const CP: usize>(
    inp: &Inputs<'_>,
    p: &ConvI8<'_>,
    broken: bool,
    labels: &mut [u8],
) -> bool {
    let (cin, vox) = (inp.cin(), inp.vox);
    let cout = p.bias.len();
    if cout == 0 {
        return false;
    }
    let wpk = pack::<CP>(p.weights, cin, cout, broken);
    let uniform = uniform_multiplier(p);
    let s_max = p.shift.iter().copied().max().unwrap_or(0);
    // Per class: the bias, the key's multiplier and exponent, and the key's scale as an f32
    // (`mult 2^e`, exact up to the rounding of `mult`) for the fast comparison.
    let mut bias = [0i32; MAX_COUT];
    let mut me = [(0i64, 0u32); MAX_COUT];
    let mut scale = [0f32; MAX_COUT];
    for (co, ((b, m_e), sc)) in bias
        .iter_mut()
        .zip(me.iter_mut())
        .zip(scale.iter_mut())
        .enumerate()
        .take(cout)
    {
        *b = p.bias.get(co).copied().unwrap_or(0);
        let m = p.mult.get(co).copied().unwrap_or(0);
        let e = (s_max - p.shift.get(co).copied().unwrap_or(0)).clamp(0, 62) as u32;
        *m_e = (i64::from(m), e);
        *sc = m as f32 * f32::from_bits((e + 127) << 23);
    }
    let relu = p.relu;
    // Exact i64 keys when they cannot overflow: the key of class c is `l m_c 2^e_c`, i.e. up
    // to the common factor `2^e_min` the product `l M_c` with `M_c = m_c 2^(e_c - e_min)`;
    // with `|l| <= |bias| + 255 sum |w|` (saturation only lowers it) every product below
    // 2^62 fits, and comparing the products is comparing the keys.
    let e_min = me.iter().take(cout).map(|&(_, e)| e).min().unwrap_or(0);
    // Per class `(m_c, d_c)`: the key is `(l << d_c) m_c`, one 32 x 32 -> 64-bit multiply,
    // when `|l| 2^d_c` also fits i32.
    let mut big = [(0i32, 0u32); MAX_COUT];
    let mut fits64 = !uniform;
    for (co, (b, &(m, e))) in big.iter_mut().zip(me.iter()).enumerate().take(cout) {
        let d = e - e_min;
        let sum_w: i64 = p
            .weights
            .get(co * cin..(co + 1) * cin)
            .unwrap_or(&[])
            .iter()
            .map(|&w| i64::from(w).abs())
            .sum();
        let bound = i64::from(bias[co]).abs() + 255 * sum_w;
        let scaled = if d < 31 { Some(m << d) } else { None };
        let shifted_ok = d < 31 && (bound << d) < (1i64 << 31);
        match scaled.and_then(|sm| sm.checked_mul(bound.max(1))) {
            Some(prod) if prod < (1i64 << 62) && shifted_ok => *b = (m as i32, d),
            _ => fits64 = false,
        }
    }
    let mut x = [[0u32; CP]; BLOCK];
    let (mut l0, mut l1) = ([0i32; MAX_COUT], [0i32; MAX_COUT]);
    for v0 in (0..vox).step_by(BLOCK) {
        let n = BLOCK.min(vox - v0);
        inp.block::<CP>(v0, n, &mut x);
        let Some(lab) = labels.get_mut(v0..v0 + n) else {
            continue;
        };
        if fits64 {
            // Two voxels per pass over the classes: they share every weight, bias and
            // multiplier load.
            let mut labs = lab.chunks_exact_mut(2);
            let mut xs = x.get(..n).unwrap_or(&[]).chunks_exact(2);
            for (d, xx) in (&mut labs).zip(&mut xs) {
                if let ([d0, d1], [x0, x1]) = (d, xx) {
                    let (a0, a1) = argmax2_i64::<CP>(
                        x0,
                        x1,
                        &wpk,
                        &bias,
                        &big,
                        cout,
                        relu,
                        (&mut l0, &mut l1),
                    );
                    *d0 = a0;
                    *d1 = a1;
                }
            }
            if let (Some(d), Some(x0)) = (labs.into_remainder().first_mut(), xs.remainder().first())
            {
                *d = argmax2_i64::<CP>(x0, x0, &wpk, &bias, &big, cout, relu, (&mut l0, &mut l1)).0;
            }
            continue;
        }
        for (d, xj) in lab.iter_mut().zip(x.iter()) {
            // Class 0 starts the search; later classes replace it only when strictly larger.
            let logit = |co: usize| -> i32 { class_logit::<CP>(xj, &wpk, &bias, co, relu) };
            let l0 = logit(0);
            let mut arg = 0usize;
            if uniform {
                let mut best = l0;
                for co in 1..cout.min(MAX_COUT) {
                    let l = logit(co);
                    if l > best {
                        best = l;
                        arg = co;
                    }
                }
            } else {
                let mut best = (l0 as f32 * scale[0], l0, 0usize);
                for co in 1..cout.min(MAX_COUT) {
                    let l = logit(co);
                    let kf = l as f32 * scale[co];
                    if gt_filtered(kf, l, co, &best, &me) {
                        best = (kf, l, co);
                    }
                }
                arg = best.2;
            }
            *d = arg as u8;
        }
    }
    true
}

/// The argmax labels of two voxels (pairs `x0`, `x1`) over the exact i64 keys
/// `(l << d[c]) m[c]` (`big[c] = (m[c], d[c])`)
/// (first class on ties): the logits of both voxels first (one pass over the weights, two
/// `SMLAD` per pair), then one short compare loop per voxel (`l0`, `l1`: scratch).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn argmax2_i64<const CP: usize>(
    x0: &[u32; CP],
    x1: &[u32; CP],
    wpk: &[[u32; CP]; MAX_COUT],
    bias: &[i32; MAX_COUT],
    big: &[(i32, u32); MAX_COUT],
    cout: usize,
    relu: bool,
    (l0, l1): (&mut [i32; MAX_COUT], &mut [i32; MAX_COUT]),
) -> (u8, u8) {
    let n = cout.clamp(1, MAX_COUT);
    for ((w, &b), (a0, a1)) in wpk
        .iter()
        .zip(bias.iter())
        .zip(l0.iter_mut().zip(l1.iter_mut()))
        .take(n)
    {
        let (mut s0, mut s1) = (0i32, 0i32);
        for i in 0..CP {
            s0 = smlad(x0[i], w[i], s0);
            s1 = smlad(x1[i], w[i], s1);
        }
        *a0 = s0.saturating_add(b);
        *a1 = s1.saturating_add(b);
    }
    if relu {
        for v in l0.iter_mut().chain(l1.iter_mut()).take(2 * MAX_COUT) {
            *v = (*v).max(0);
        }
    }
    (argmax_i64(l0, big, n), argmax_i64(l1, big, n))
}

/// The first class `c < n` with the largest key `(l[c] << d[c]) m[c]` (`big[c] = (m[c],
/// d[c])`; the shifted logit fits i32 by the caller's bound).
#[inline(always)]
fn argmax_i64(l: &[i32; MAX_COUT], big: &[(i32, u32); MAX_COUT], n: usize) -> u8 {
    let key = |v: i32, (m, d): (i32, u32)| i64::from(v << (d & 31)) * i64::from(m);
    let mut best = key(l[0], big[0]);
    let mut arg = 0u8;
    for (c, (&v, &md)) in l.iter().zip(big.iter()).enumerate().take(n).skip(1) {
        let k = key(v, md);
        if k > best {
            best = k;
            arg = c as u8;
        }
    }
    arg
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
fn gt_filtered(
    kf: f32,
    l: i32,
    c: usize,
    b: &(f32, i32, usize),
    me: &[(i64, u32); MAX_COUT],
) -> bool {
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
