//! The 1x1(x1) int8 convs on the DSP extension: the laterals (2D pointwise), the fusion convs
//! `f1`/`f2` (two inputs, the second dense, gathered through the warp map or broadcast) and
//! the class conv fused with the argmax (`docs/kernels.md`, "Cortex-M7 DSP kernels").
//!
//! The input channels of a block of 16 voxels are widened to i16 with the zero point
//! subtracted and packed two by two into [`pair`]s, plane by plane (a gathered voxel outside
//! the source volume, a real zero, packs 0); the weights of each output channel are packed the
//! same way once per call. One `SMLAD` then adds two channels' products. The number of channel
//! pairs of the dot products is a compile-time constant (2, 4 or 8; a count in between is
//! padded with zero pairs; more channels take the reference), so they are straight-line code.
//! The bias is added saturating and the sum requantized exactly as the reference does
//! ([`FastRq`]; a channel outside its shift range sends the call to the reference), so the
//! bits are the reference's.
//!
//! The class argmax compares the reference's keys `(acc mult_c) 2^(S - shift_c)`. Up to the
//! common factor `2^e_min` (`e_c = S - shift_c`) a key is `(l_c << d_c) mult_c` with
//! `d_c = e_c - e_min`: one 32 x 32 -> 64-bit multiply, exact whenever `|l_c| 2^d_c` fits i32
//! and the product stays below 2^62, which the kernel checks per class from the bound
//! `|l_c| <= |bias_c| + 255 sum |w_c|` before it starts. A model outside that bound takes
//! the reference.

use super::conv::FastRq;
use super::dsp::{pair, smlad};
use crate::kernels::{ConvI8, FusionInput, OUTSIDE};

/// Voxels whose channel pairs are built at once (channel by channel, along the planes).
const BLOCK: usize = 16;
/// Most output channels (classes) of a call: the packed weights and per-channel constants
/// live on the stack.
const MAX_COUT: usize = 64;
/// Most input-channel pairs.
const MAX_CP: usize = 8;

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

impl<'a> Inputs<'a> {
    /// One input `[c][vox]` (a plain pointwise conv or the class conv).
    pub(super) fn single(a: &'a [i8], c: usize, vox: usize, zp: i32) -> Self {
        Inputs {
            a,
            ca: c,
            b: FusionInput::Dense(&[]),
            cb: 0,
            vox,
            zp,
        }
    }

    /// The pairs of voxels `v0..v0 + n` (`n <= BLOCK`): `x[j CP + i]` = channels
    /// `(2 i, 2 i + 1)` of voxel `v0 + j` (zero pairs past the input channels), built one
    /// input plane at a time (lengths checked by the caller's kernel checks; an index outside
    /// a slice reads a real zero).
    fn block<const CP: usize>(&self, v0: usize, n: usize, x: &mut [u32; BLOCK * MAX_CP]) {
        let zp = self.zp as i16;
        let mut lo = [0i16; BLOCK];
        let mut hi = [0i16; BLOCK];
        for i in 0..CP {
            self.plane(2 * i, v0, n, zp, &mut lo);
            self.plane(2 * i + 1, v0, n, zp, &mut hi);
            for (j, (&l, &h)) in lo.iter().zip(hi.iter()).enumerate().take(n.min(BLOCK)) {
                if let Some(xj) = x.get_mut(j * CP + i) {
                    *xj = pair(l, h);
                }
            }
        }
    }

    /// Channel `c` of voxels `v0..v0 + n`, widened with the zero point subtracted, into `d`.
    /// One copy for every pair count (called once per channel and block: code size matters
    /// more than the call on the M7).
    #[inline(never)]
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

/// The packed weights `[cout][cp]` of `w` (`[cout][cin]`, zero pairs past `cin`); `broken`
/// swaps the lanes of output channel 0 (the deliberately wrong variant).
fn pack(
    w: &[i8],
    cin: usize,
    cout: usize,
    cp: usize,
    broken: bool,
    out: &mut [u32; MAX_COUT * MAX_CP],
) {
    let wt = |co: usize, ci: usize| -> i16 {
        if ci >= cin {
            return 0;
        }
        w.get(co * cin + ci).map_or(0, |&v| i16::from(v))
    };
    for (k, o) in out.iter_mut().enumerate().take(cout * cp) {
        let (co, i) = (k / cp.max(1), k % cp.max(1));
        *o = if broken && co == 0 {
            pair(wt(co, 2 * i + 1), wt(co, 2 * i))
        } else {
            pair(wt(co, 2 * i), wt(co, 2 * i + 1))
        };
    }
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

/// The `CP`-pair rows of a flat buffer.
#[inline(always)]
fn rows<const CP: usize>(buf: &[u32]) -> impl Iterator<Item = &[u32; CP]> {
    buf.chunks_exact(CP)
        .filter_map(|c| <&[u32; CP]>::try_from(c).ok())
}

/// Runs `f::<CP>(.., cp)` with the smallest supported pair count `CP >= ceil(cin / 2)`;
/// `false` (the caller takes the reference) when `cin` needs more than [`MAX_CP`] pairs or
/// `cout` exceeds [`MAX_COUT`].
macro_rules! with_cp {
    ($cin:expr, $cout:expr, $f:ident($($arg:expr),*)) => {{
        let cp = $cin.div_ceil(2);
        if $cout > MAX_COUT || $cout == 0 || cp > MAX_CP {
            false
        } else if cp <= 2 {
            $f::<2>($($arg),*)
        } else if cp <= 4 {
            $f::<4>($($arg),*)
        } else {
            $f::<8>($($arg),*)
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
    let mut wpk = [0u32; MAX_COUT * MAX_CP];
    pack(p.weights, cin, cout, CP, broken, &mut wpk);
    let lo = if p.relu { p.zp_out } else { -128 };
    // Every output channel must take the fast requantization; otherwise the reference runs.
    let mut rq = [FastRq::default(); MAX_COUT];
    for (co, r) in rq.iter_mut().enumerate().take(cout) {
        match FastRq::new(p, co, lo) {
            Some(q) => *r = q,
            None => return false,
        }
    }
    let mut x = [0u32; BLOCK * MAX_CP];
    for v0 in (0..vox).step_by(BLOCK) {
        let n = BLOCK.min(vox - v0);
        inp.block::<CP>(v0, n, &mut x);
        for (co, (w, r)) in rows::<CP>(&wpk).zip(rq.iter()).enumerate().take(cout) {
            let Some(row) = out.get_mut(co * vox + v0..co * vox + v0 + n) else {
                continue;
            };
            for (o, xj) in row.iter_mut().zip(rows::<CP>(&x)) {
                *o = r.apply(dot::<CP>(xj, w));
            }
        }
    }
    true
}

/// The class conv fused with the argmax (ties to the smallest class, the reference's keys;
/// arguments checked by the caller); `false` when it does not fit the buffers or its keys
/// could leave the exact 64-bit form (see the module docs).
pub(super) fn class_argmax(
    inp: &Inputs<'_>,
    p: &ConvI8<'_>,
    broken: bool,
    labels: &mut [u8],
) -> bool {
    with_cp!(inp.cin(), p.bias.len(), class_cp(inp, p, broken, labels))
}

/// Per class `(m_c, d_c)`, and per class its bias.
type ClassKeys = ([(i32, u32); MAX_COUT], [i32; MAX_COUT]);

/// Per class `(m_c, d_c)` and its bias, or `None` when some class's key could leave the
/// exact form `(l << d_c) m_c` (module docs).
fn class_keys(p: &ConvI8<'_>, cin: usize, cout: usize) -> Option<ClassKeys> {
    let s_max = p.shift.iter().copied().max()?;
    let e = |co: usize| (s_max - p.shift.get(co).copied().unwrap_or(0)).clamp(0, 62) as u32;
    let e_min = (0..cout).map(e).min()?;
    let mut keys = [(0i32, 0u32); MAX_COUT];
    let mut bias = [0i32; MAX_COUT];
    for (co, (k, b)) in keys.iter_mut().zip(bias.iter_mut()).enumerate().take(cout) {
        let m = i64::from(p.mult.get(co).copied().unwrap_or(0));
        *b = p.bias.get(co).copied().unwrap_or(0);
        let d = e(co) - e_min;
        let sum_w: i64 = p
            .weights
            .get(co * cin..(co + 1) * cin)
            .unwrap_or(&[])
            .iter()
            .map(|&w| i64::from(w).abs())
            .sum();
        let bound = i64::from(*b).abs() + 255 * sum_w;
        if d >= 31
            || (bound << d) >= (1i64 << 31)
            || (m << d).checked_mul(bound.max(1))? >= (1i64 << 62)
        {
            return None;
        }
        *k = (m as i32, d);
    }
    Some((keys, bias))
}

fn class_cp<const CP: usize>(
    inp: &Inputs<'_>,
    p: &ConvI8<'_>,
    broken: bool,
    labels: &mut [u8],
) -> bool {
    let (cin, vox) = (inp.cin(), inp.vox);
    let cout = p.bias.len();
    let Some((keys, bias)) = class_keys(p, cin, cout) else {
        return false;
    };
    let mut wpk = [0u32; MAX_COUT * MAX_CP];
    pack(p.weights, cin, cout, CP, broken, &mut wpk);
    let relu = p.relu;
    let mut x = [0u32; BLOCK * MAX_CP];
    let (mut l0, mut l1) = ([0i32; MAX_COUT], [0i32; MAX_COUT]);
    for v0 in (0..vox).step_by(BLOCK) {
        let n = BLOCK.min(vox - v0);
        inp.block::<CP>(v0, n, &mut x);
        let Some(lab) = labels.get_mut(v0..v0 + n) else {
            continue;
        };
        // Two voxels per pass over the classes: they share every weight and bias load.
        let mut xs = rows::<CP>(&x).take(n);
        for d in lab.chunks_mut(2) {
            let (Some(x0), x1) = (xs.next(), xs.next()) else {
                break;
            };
            let x1 = x1.unwrap_or(x0);
            let (a0, a1) =
                argmax2::<CP>(x0, x1, &wpk, &bias, &keys, cout, relu, (&mut l0, &mut l1));
            let mut it = d.iter_mut();
            if let Some(o) = it.next() {
                *o = a0;
            }
            if let Some(o) = it.next() {
                *o = a1;
            }
        }
    }
    true
}

/// The argmax labels of two voxels (pairs `x0`, `x1`) over the keys `(l << d_c) m_c`
/// (`keys[c] = (m_c, d_c)`; first class on ties): the logits of both voxels first (one pass
/// over the weights, two `SMLAD` per pair), then one short compare loop per voxel (`l0`,
/// `l1`: scratch).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn argmax2<const CP: usize>(
    x0: &[u32; CP],
    x1: &[u32; CP],
    wpk: &[u32; MAX_COUT * MAX_CP],
    bias: &[i32; MAX_COUT],
    keys: &[(i32, u32); MAX_COUT],
    cout: usize,
    relu: bool,
    (l0, l1): (&mut [i32; MAX_COUT], &mut [i32; MAX_COUT]),
) -> (u8, u8) {
    let n = cout.clamp(1, MAX_COUT);
    for ((w, &b), (a0, a1)) in rows::<CP>(wpk)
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
        for v in l0.iter_mut().chain(l1.iter_mut()) {
            *v = (*v).max(0);
        }
    }
    (argmax(l0, keys, n), argmax(l1, keys, n))
}

/// The first class `c < n` with the largest key `(l[c] << d[c]) m[c]` (`keys[c] = (m[c],
/// d[c])`; the shifted logit fits i32 by [`class_keys`]).
#[inline(always)]
fn argmax(l: &[i32; MAX_COUT], keys: &[(i32, u32); MAX_COUT], n: usize) -> u8 {
    let key = |v: i32, (m, d): (i32, u32)| i64::from(v << (d & 31)) * i64::from(m);
    let mut best = key(l[0], keys[0]);
    let mut arg = 0u8;
    for (c, (&v, &md)) in l.iter().zip(keys.iter()).enumerate().take(n).skip(1) {
        let k = key(v, md);
        if k > best {
            best = k;
            arg = c as u8;
        }
    }
    arg
}
