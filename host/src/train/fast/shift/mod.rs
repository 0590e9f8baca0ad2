//! Direct convolution by flat shifts: the forward and weight gradient of any conv, and the
//! input gradient of a stride-1 conv, without an im2col buffer (docs/training.md, "Fast ops").
//!
//! The input is zero-padded and split by parity (its padded coordinates modulo the stride)
//! into `stride^3` class grids, all laid out alike: `L[a] = ceil((in[a] + 2 pad[a]) /
//! stride[a])` per axis, flat `(x * L1 + y) * L2 + z`. Output position `o` is computed at
//! flat index `p(o)` of that layout, and tap `k` reads class `(k dil) mod stride` at
//! `p(o) + shift(k)`, `shift = flat((k dil) div stride)` — one constant per tap. So a run of
//! 16 consecutive flat indices is 16 consecutive floats of every tap's source: the kernel
//! (`block`) keeps 4 output channels x 16 positions in registers and adds one broadcast
//! weight times one 16-float load per input channel and tap. Flat indices that are not an
//! output position (past a row's end) are computed too and dropped, ~15 % extra work at L1.
//!
//! The input gradient of a stride-1 conv is the forward of the output gradient with the
//! kernel flipped and its channels swapped (padding `dil (k - 1) - pad`). The weight
//! gradient is, per tap, `dw[:, :, k] = dy x shifted(x)^T` over the same layout, by GEMM on
//! tiles of positions.
//!
//! The block kernel is compiled twice: with AVX2 + FMA, chosen at run time, and as its
//! portable twin ([`block_portable`]); both use fused multiply-adds in the same order, so they
//! agree bit for bit (a test checks it).

use rayon::prelude::*;

use super::conv::{tile_chunks, ConvGeom};

mod kernels;
mod strided;
#[cfg(test)]
mod tests;

use kernels::{block, dw2_block, dw_block};
pub use kernels::{block_portable, dw2_portable, dw_portable, has_simd};
pub use strided::input_grad_strided_into;

/// Positions per kernel block (two AVX2 vectors).
const BLOCK: usize = 16;
/// Output channels per kernel block.
const CB: usize = 4;
/// Positions per parallel work item of the forward (a multiple of [`BLOCK`]).
const CHUNK: usize = 1024;
/// Positions per tile of the weight gradient (a multiple of 16; its output-gradient rows,
/// `WB x WG_TILE` floats = 8 KiB, stay in L1).
const WG_TILE: usize = 256;
/// Output channels per weight-gradient block.
const WB: usize = 8;
/// Tile groups of the weight gradient, summed in a fixed order (deterministic).
const WG_GROUPS: usize = 8;

/// The shift layout of one conv.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Class grid extents (the common layout).
    pub dims: [usize; 3],
    /// Floats per class grid and channel (the layout plus slack for the last block's reads).
    pub plane: usize,
    /// Parity classes (`stride^3`, x slowest).
    pub classes: usize,
    /// Per tap (kernel order): (class, flat shift).
    pub taps: Vec<(usize, usize)>,
    /// Flat indices computed (the last output position + 1, rounded up to `BLOCK`).
    pub span: usize,
}

impl Plan {
    /// The layout of `g`.
    pub fn new(g: &ConvGeom) -> Plan {
        let dims: [usize; 3] =
            core::array::from_fn(|a| (g.inp[a] + 2 * g.pad[a]).div_ceil(g.stride[a]));
        let len = dims[0] * dims[1] * dims[2];
        let flat = |v: [usize; 3]| (v[0] * dims[1] + v[1]) * dims[2] + v[2];
        let [s0, s1, s2] = g.stride;
        let mut taps = Vec::with_capacity(g.taps());
        for k0 in 0..g.k[0] {
            for k1 in 0..g.k[1] {
                for k2 in 0..g.k[2] {
                    let d = [k0 * g.dil[0], k1 * g.dil[1], k2 * g.dil[2]];
                    let class = ((d[0] % s0) * s1 + d[1] % s1) * s2 + d[2] % s2;
                    taps.push((class, flat([d[0] / s0, d[1] / s1, d[2] / s2])));
                }
            }
        }
        let last = flat([g.out[0] - 1, g.out[1] - 1, g.out[2] - 1]);
        Plan {
            dims,
            plane: len + BLOCK,
            classes: s0 * s1 * s2,
            taps,
            span: (last + 1).div_ceil(BLOCK) * BLOCK,
        }
    }

    /// Per tap: its offset from a channel's start in the split input (class plane + shift).
    pub fn offsets(&self) -> Vec<usize> {
        self.taps
            .iter()
            .map(|&(class, shift)| class * self.plane + shift)
            .collect()
    }

    /// Flat index of output position `(a, b, c)`.
    fn flat(&self, a: usize, b: usize, c: usize) -> usize {
        (a * self.dims[1] + b) * self.dims[2] + c
    }
}

/// The zero-padded, parity-split input: `[channel][class][plane]`, in a pooled buffer. Every
/// element is written (the padding and each plane's slack as zeros), so the buffer needs no
/// zeroing pass of its own.
pub fn split(g: &ConvGeom, plan: &Plan, x: &[f32]) -> Pooled {
    let [i0, i1, i2] = g.inp;
    let [_, s1, s2] = g.stride;
    let [l0, l1, l2] = plan.dims;
    let len = l0 * l1 * l2;
    let cstride = plan.classes * plan.plane;
    let mut buf = Pooled::scratch(g.cin * cstride);
    // The input coordinate of padded class-grid coordinate `u` of parity `p` on axis `a`.
    let coord = |a: usize, u: usize, p: usize| (u * g.stride[a] + p).checked_sub(g.pad[a]);
    // One task per channel; each class row is zeros or one input row's values of its parity.
    buf.par_chunks_mut(cstride)
        .enumerate()
        .for_each(|(ci, dst)| {
            let src = &x[ci * i0 * i1 * i2..(ci + 1) * i0 * i1 * i2];
            for (class, plane) in dst.chunks_mut(plan.plane).enumerate() {
                let (p0, p1, p2) = (class / (s1 * s2), class / s2 % s1, class % s2);
                let (grid, slack) = plane.split_at_mut(len);
                slack.fill(0.0);
                for (r, out) in grid.chunks_mut(l2).enumerate() {
                    let (u0, u1) = (r / l1, r % l1);
                    let (Some(ix), Some(iy)) = (coord(0, u0, p0), coord(1, u1, p1)) else {
                        out.fill(0.0);
                        continue;
                    };
                    if ix >= i0 || iy >= i1 {
                        out.fill(0.0);
                        continue;
                    }
                    let row = &src[(ix * i1 + iy) * i2..(ix * i1 + iy + 1) * i2];
                    if s2 == 1 {
                        // padded z = iz + pad: [pad zeros][row][zeros]
                        let pad = g.pad[2].min(l2);
                        let end = (pad + i2).min(l2);
                        out[..pad].fill(0.0);
                        out[pad..end].copy_from_slice(&row[..end - pad]);
                        out[end..].fill(0.0);
                        continue;
                    }
                    // The first iz with (iz + pad) % s2 == p2, then every s2-th, at
                    // consecutive class z from `start`; zeros around them.
                    let iz0 = (p2 + s2 - g.pad[2] % s2) % s2;
                    let start = ((iz0 + g.pad[2]) / s2).min(l2);
                    let cnt = i2.saturating_sub(iz0).div_ceil(s2).min(l2 - start);
                    out[..start].fill(0.0);
                    let vals = row.iter().skip(iz0).step_by(s2);
                    for (o, &v) in out[start..start + cnt].iter_mut().zip(vals) {
                        *o = v;
                    }
                    out[start + cnt..].fill(0.0);
                }
            }
        });
    buf
}

/// A reusable f32 buffer: large temporaries of the shift kernels come from a small global
/// pool instead of fresh pages (which the kernel would zero and fault in on every call).
pub struct Pooled(Vec<f32>);

static POOL: std::sync::Mutex<Vec<Vec<f32>>> = std::sync::Mutex::new(Vec::new());

/// Buffers the pool keeps: the split inputs that the convs keep from forward to backward (one
/// per shift-layout layer and frame) must all find their buffer again in the next step.
const POOL_CAP: usize = 48;

impl core::fmt::Debug for Pooled {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Pooled({} floats)", self.0.len())
    }
}

impl Pooled {
    /// A buffer of `n` floats whose contents are unspecified (stale values of an earlier
    /// use): for outputs every element of which is written.
    pub fn scratch(n: usize) -> Pooled {
        let mut v = Self::take(n);
        if v.len() > n {
            v.truncate(n);
        } else {
            v.resize(n, 0.0);
        }
        Pooled(v)
    }

    /// A zeroed buffer of `n` floats.
    pub fn zeroed(n: usize) -> Pooled {
        let mut v = Self::take(n);
        v.clear();
        v.resize(n, 0.0);
        Pooled(v)
    }

    /// The smallest pooled vector holding `n` floats, or a new one.
    fn take(n: usize) -> Vec<f32> {
        let reuse = POOL.lock().ok().and_then(|mut p| {
            let i = p
                .iter()
                .enumerate()
                .filter(|(_, v)| v.capacity() >= n)
                .min_by_key(|(_, v)| v.capacity())
                .map(|(i, _)| i)?;
            Some(p.swap_remove(i))
        });
        reuse.unwrap_or_default()
    }
}

impl Drop for Pooled {
    fn drop(&mut self) {
        if let Ok(mut p) = POOL.lock() {
            if p.len() < POOL_CAP {
                p.push(core::mem::take(&mut self.0));
            }
        }
    }
}

impl core::ops::Deref for Pooled {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.0
    }
}

impl core::ops::DerefMut for Pooled {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.0
    }
}

/// Forward: `y = relu?(conv(x, w) + b)` for any geometry, `simd` choosing the kernel
/// ([`has_simd`]; `false` runs the portable twin).
pub fn forward_with(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    b: &[f32],
    relu: bool,
    y: &mut [f32],
    simd: bool,
) {
    assert_eq!(x.len(), g.cin * g.in_len(), "shift forward: x length");
    let plan = Plan::new(g);
    let src = split(g, &plan, x);
    forward_split(g, &plan, &src, w, b, relu, as_uninit(y), simd);
}

/// Possibly uninitialized floats: the outputs that a kernel writes in full.
pub type Uninit = core::mem::MaybeUninit<f32>;

/// `v` as [`Uninit`] floats, for a kernel that only writes it.
pub fn as_uninit(v: &mut [f32]) -> &mut [Uninit] {
    // SAFETY: `MaybeUninit<f32>` has the layout of `f32`, and the kernels only ever store
    // initialized values through the result, so `v` stays valid.
    unsafe { &mut *(v as *mut [f32] as *mut [Uninit]) }
}

/// [`forward_with`] on an input already split by [`split`] for `plan` (`Plan::new(g)`).
/// Writes every element of `y` (it may start uninitialized); panics on mismatched lengths.
#[allow(clippy::too_many_arguments)]
pub fn forward_split(
    g: &ConvGeom,
    plan: &Plan,
    src: &[f32],
    w: &[f32],
    b: &[f32],
    relu: bool,
    y: &mut [Uninit],
    simd: bool,
) {
    let cstride = plan.classes * plan.plane;
    assert_eq!(src.len(), g.cin * cstride, "shift forward: split length");
    assert_eq!(w.len(), g.weight_len(), "shift forward: w length");
    assert_eq!(b.len(), g.cout, "shift forward: b length");
    assert_eq!(y.len(), g.cout * g.out_len(), "shift forward: y length");
    let offs = plan.offsets();
    let nt = plan.taps.len();
    let blocks = g.cout.div_ceil(CB);
    // wr[block][ci][t][c] (zero for the channels past cout).
    let mut wr = vec![0f32; blocks * g.cin * nt * CB];
    for co in 0..g.cout {
        for ci in 0..g.cin {
            for t in 0..nt {
                wr[((co / CB * g.cin + ci) * nt + t) * CB + co % CB] =
                    w[(co * g.cin + ci) * nt + t];
            }
        }
    }
    let [o0, o1, o2] = g.out;
    let nb = o2.div_ceil(BLOCK);
    let rows = o0 * o1;
    // Rows of at most 8 two by two (one block: the L2 grid's z = 8 of 10), else one row per
    // run of blocks (the L1 grid: z = 16 of 18), where that computes fewer positions than
    // the flat span.
    let pair = o2 <= BLOCK / 2 && o1 % 2 == 0 && rows * BLOCK / 2 <= plan.span;
    if pair || rows * nb * BLOCK <= plan.span {
        // Each output row's blocks start at its first flat index and go straight into `y`
        // with bias and ReLU: no flat-layout buffer, and no flat index past a row's end is
        // computed. Each value is the same sum as the flat order's.
        let (rpu, per) = if pair {
            (2, (CHUNK / (BLOCK / 2)).max(2) / 2 * 2)
        } else {
            (1, (CHUNK / (nb * BLOCK)).max(1))
        };
        // One task per `per` output rows of every channel.
        let tasks = tile_chunks(y, g.out_len(), per * o2);
        let pitch = plan.dims[2];
        tasks
            .into_par_iter()
            .enumerate()
            .for_each(|(ti, mut outs)| {
                let r0 = ti * per;
                let nr = per.min(rows - r0);
                for bi in 0..blocks {
                    let wb = &wr[bi * g.cin * nt * CB..(bi + 1) * g.cin * nt * CB];
                    for r in (0..nr).step_by(rpu) {
                        let f = plan.flat((r0 + r) / o1, (r0 + r) % o1, 0);
                        for k in 0..nb {
                            let mut acc = [[0f32; BLOCK]; CB];
                            let (p, half) = if pair {
                                (f, pitch)
                            } else {
                                (f + k * BLOCK, BLOCK / 2)
                            };
                            block(&offs, src, cstride, g.cin, wb, p, half, &mut acc, simd);
                            // (start in `out`, lanes of `acc`) per row this block computed.
                            let parts: [(usize, &[usize]); 2] = if pair {
                                [(r * o2, &[0, o2]), ((r + 1) * o2, &[BLOCK / 2, o2])]
                            } else {
                                let m = BLOCK.min(o2 - k * BLOCK);
                                [(r * o2 + k * BLOCK, &[0, m]), (0, &[0, 0])]
                            };
                            for (c, a) in acc.iter().enumerate() {
                                let co = bi * CB + c;
                                let Some(out) = outs.get_mut(co) else {
                                    continue;
                                };
                                let bias = b[co];
                                for &(at, lanes) in &parts {
                                    let (l0, m) = (lanes[0], lanes[1]);
                                    let d = &mut out[at..at + m];
                                    for (d, &v) in d.iter_mut().zip(&a[l0..l0 + m]) {
                                        let v = v + bias;
                                        d.write(if relu { v.max(0.0) } else { v });
                                    }
                                }
                            }
                        }
                    }
                }
            });
        return;
    }
    // Flat-layout output [co][span], computed chunk by chunk.
    let span = plan.span;
    // Every element is written below.
    let mut yl = Pooled::scratch(blocks * CB * span);
    let chunks = tile_chunks(&mut yl, span, CHUNK);
    chunks
        .into_par_iter()
        .enumerate()
        .for_each(|(ci_, mut rows)| {
            let p0 = ci_ * CHUNK;
            let n = CHUNK.min(span - p0);
            for bi in 0..blocks {
                let wb = &wr[bi * g.cin * nt * CB..(bi + 1) * g.cin * nt * CB];
                for j0 in (0..n).step_by(BLOCK) {
                    let mut acc = [[0f32; BLOCK]; CB];
                    block(
                        &offs,
                        src,
                        cstride,
                        g.cin,
                        wb,
                        p0 + j0,
                        BLOCK / 2,
                        &mut acc,
                        simd,
                    );
                    for (c, a) in acc.iter().enumerate() {
                        if let Some(row) = rows.get_mut(bi * CB + c) {
                            let m = BLOCK.min(n - j0);
                            row[j0..j0 + m].copy_from_slice(&a[..m]);
                        }
                    }
                }
            }
        });
    // Output positions out of the flat layout, with bias and ReLU: every element of `y`.
    y.par_chunks_mut(g.out_len())
        .enumerate()
        .for_each(|(co, yo)| {
            let src = &yl[co * span..(co + 1) * span];
            let bias = b[co];
            for a in 0..o0 {
                for bb in 0..o1 {
                    let f = plan.flat(a, bb, 0);
                    let d = &mut yo[(a * o1 + bb) * o2..(a * o1 + bb + 1) * o2];
                    for (d, &v) in d.iter_mut().zip(&src[f..f + o2]) {
                        let v = v + bias;
                        d.write(if relu { v.max(0.0) } else { v });
                    }
                }
            }
        });
}

/// [`forward_with`] on the best kernel of this CPU.
pub fn forward(g: &ConvGeom, x: &[f32], w: &[f32], b: &[f32], relu: bool, y: &mut [f32]) {
    forward_with(g, x, w, b, relu, y, has_simd())
}

/// The geometry whose forward is `g`'s input gradient, when `g` has stride 1: output
/// gradient in, channels swapped, padding `dil (k - 1) - pad` (`None` when that is negative
/// or the stride is not 1).
pub fn transposed(g: &ConvGeom) -> Option<ConvGeom> {
    if g.stride != [1; 3] {
        return None;
    }
    let mut pad = [0; 3];
    for (a, p) in pad.iter_mut().enumerate() {
        *p = (g.dil[a] * (g.k[a] - 1)).checked_sub(g.pad[a])?;
    }
    let t = ConvGeom::new(g.cout, g.cin, g.out, g.k, [1; 3], pad, g.dil).ok()?;
    (t.out == g.inp).then_some(t)
}

/// Input gradient of a stride-1 conv ([`transposed`] must be `Some`): `dx = conv(dy,
/// flip(w)^T)`. Returns `false` (and leaves `dx`) when the geometry does not qualify.
pub fn input_grad(g: &ConvGeom, dy: &[f32], w: &[f32], dx: &mut [f32]) -> bool {
    input_grad_into(g, dy, w, as_uninit(dx))
}

/// [`input_grad`] into a buffer that may start uninitialized: when it returns `true`, every
/// element of `dx` was written.
pub fn input_grad_into(g: &ConvGeom, dy: &[f32], w: &[f32], dx: &mut [Uninit]) -> bool {
    let Some(t) = transposed(g) else {
        return false;
    };
    let taps = g.taps();
    // wt[ci][co][taps - 1 - k] = w[co][ci][k]
    let mut wt = vec![0f32; w.len()];
    for co in 0..g.cout {
        for ci in 0..g.cin {
            for k in 0..taps {
                wt[(ci * g.cout + co) * taps + (taps - 1 - k)] = w[(co * g.cin + ci) * taps + k];
            }
        }
    }
    assert_eq!(dy.len(), t.cin * t.in_len(), "shift input_grad: dy length");
    let plan = Plan::new(&t);
    let src = split(&t, &plan, dy);
    forward_split(
        &t,
        &plan,
        &src,
        &wt,
        &vec![0.0; g.cin],
        false,
        dx,
        has_simd(),
    );
    true
}

/// Weight and bias gradients of any conv: per tap, `dw[:, :, t] = dy x shifted(x)^T` over the
/// flat layout (GEMM on tiles of positions), `db = sum dy`. `dy` already through the ReLU.
pub fn weight_grad(g: &ConvGeom, x: &[f32], dy: &[f32], dw: &mut [f32], db: &mut [f32]) {
    assert_eq!(x.len(), g.cin * g.in_len(), "shift weight_grad: x length");
    let plan = Plan::new(g);
    let src = split(g, &plan, x);
    weight_grad_split(g, &plan, &src, dy, dw, db)
}

/// [`weight_grad`] on the input already split by [`split`] for `plan` (`Plan::new(g)`): the
/// forward's split, kept for the backward.
pub fn weight_grad_split(
    g: &ConvGeom,
    plan: &Plan,
    src: &[f32],
    dy: &[f32],
    dw: &mut [f32],
    db: &mut [f32],
) {
    weight_grad_split_with(g, plan, src, dy, dw, db, has_simd())
}

/// [`weight_grad_split`] with the kernel chosen by `simd` (`false`: the portable twins).
pub fn weight_grad_split_with(
    g: &ConvGeom,
    plan: &Plan,
    src: &[f32],
    dy: &[f32],
    dw: &mut [f32],
    db: &mut [f32],
    simd: bool,
) {
    let cstride = plan.classes * plan.plane;
    assert_eq!(
        src.len(),
        g.cin * cstride,
        "shift weight_grad: split length"
    );
    assert_eq!(
        dy.len(),
        g.cout * g.out_len(),
        "shift weight_grad: dy length"
    );
    assert_eq!(dw.len(), g.weight_len(), "shift weight_grad: dw length");
    assert_eq!(db.len(), g.cout, "shift weight_grad: db length");
    let span = plan.span;
    let nt = plan.taps.len();
    // dy in the flat layout, zero where no output position is (every element written).
    let [o0, o1, o2] = g.out;
    let l2 = plan.dims[2];
    let mut dyl = Pooled::scratch(g.cout * span);
    dyl.par_chunks_mut(span).enumerate().for_each(|(co, d)| {
        let s = &dy[co * g.out_len()..(co + 1) * g.out_len()];
        for (r, seg) in d.chunks_mut(l2).enumerate() {
            let (a, bb) = (r / plan.dims[1], r % plan.dims[1]);
            seg.fill(0.0);
            if a < o0 && bb < o1 {
                let m = o2.min(seg.len());
                seg[..m].copy_from_slice(&s[(a * o1 + bb) * o2..(a * o1 + bb) * o2 + m]);
            }
        }
    });
    let offs = plan.offsets();
    let cblocks = g.cout.div_ceil(WB);
    let tiles = span.div_ceil(WG_TILE);
    let groups = WG_GROUPS.min(tiles);
    let slots = cblocks * g.cin * nt;
    // Per group: 8-lane accumulators per (channel block, input channel, tap), over tiles of
    // WG_TILE positions whose output-gradient rows are first copied side by side (they stay in
    // L1 for all input channels and taps, and rows `span` apart cannot alias in the cache).
    let partial: Vec<Vec<[[f32; 8]; WB]>> = (0..groups)
        .into_par_iter()
        .map(|gi| {
            let mut acc = vec![[[0f32; 8]; WB]; slots];
            let mut dyt = vec![0f32; WB * WG_TILE];
            for ti in gi * tiles / groups..(gi + 1) * tiles / groups {
                let p0 = ti * WG_TILE;
                let n = WG_TILE.min(span - p0);
                for cb in 0..cblocks {
                    for c in 0..WB {
                        let row = &mut dyt[c * n..(c + 1) * n];
                        match dyl.get((cb * WB + c) * span + p0..(cb * WB + c) * span + p0 + n) {
                            Some(s) if cb * WB + c < g.cout => row.copy_from_slice(s),
                            _ => row.fill(0.0),
                        }
                    }
                    let dyt = &dyt[..WB * n];
                    for ci in 0..g.cin {
                        let slots = &mut acc[(cb * g.cin + ci) * nt..(cb * g.cin + ci + 1) * nt];
                        // Taps two by two (sharing the output-gradient loads), then the last.
                        let mut pairs = slots.chunks_exact_mut(2);
                        for (i, pair) in (&mut pairs).enumerate() {
                            let (a0, a1) = (
                                ci * cstride + offs[2 * i] + p0,
                                ci * cstride + offs[2 * i + 1] + p0,
                            );
                            if let Ok(pair) = <&mut [_; 2]>::try_from(pair) {
                                dw2_block(dyt, &src[a0..a0 + n], &src[a1..a1 + n], pair, simd);
                            }
                        }
                        if let [slot] = pairs.into_remainder() {
                            let at = ci * cstride + offs[nt - 1] + p0;
                            dw_block(dyt, &src[at..at + n], slot, simd);
                        }
                    }
                }
            }
            acc
        })
        .collect();
    for co in 0..g.cout {
        let (cb, c) = (co / WB, co % WB);
        for ci in 0..g.cin {
            for t in 0..nt {
                let slot = (cb * g.cin + ci) * nt + t;
                let v: f64 = partial
                    .iter()
                    .map(|acc| acc[slot][c].iter().map(|&l| l as f64).sum::<f64>())
                    .sum();
                dw[(co * g.cin + ci) * nt + t] = v as f32;
            }
        }
    }
    for (co, d) in db.iter_mut().enumerate() {
        *d = super::conv::sum(&dy[co * g.out_len()..(co + 1) * g.out_len()]);
    }
}
