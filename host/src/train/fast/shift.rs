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

use super::conv::ConvGeom;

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

/// One block: `acc[c][j] += sum_ci sum_t w[ci][t][c] * src[ci * cstride + q(j) + offs[t]]`,
/// `offs[t]` the tap's class plane plus shift ([`Plan::offsets`]), `w` `[ci][t][CB]`, and the
/// block's 16 flat indices `q(j) = p + j` for `j < 8`, `p + half + j - 8` for the other 8
/// (`half = 8`: 16 consecutive indices; the row length: two rows of 8). Does nothing when an
/// index would fall outside `src` or `w` (the callers' plans never do that; the check runs
/// once per block, not per load).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn block_body(
    offs: &[usize],
    src: &[f32],
    cstride: usize,
    cin: usize,
    w: &[f32],
    p: usize,
    half: usize,
    acc: &mut [[f32; BLOCK]; CB],
) {
    const H: usize = BLOCK / 2;
    let nt = offs.len();
    let max_off = offs.iter().copied().max().unwrap_or(0);
    let reach = half.max(H) + H;
    if cin == 0 || (cin - 1) * cstride + p + max_off + reach > src.len() || w.len() < cin * nt * CB
    {
        return;
    }
    // Accumulate in a local (registers), not through the reference.
    let mut a = *acc;
    for ci in 0..cin {
        let base = ci * cstride + p;
        let wc = ci * nt * CB;
        for (t, &off) in offs.iter().enumerate() {
            // SAFETY: `base + off + half + H <= src.len()`, `base + off + H <= src.len()` and
            // `wc + t * CB + CB <= w.len()` by the check above (`ci < cin`, `off <= max_off`,
            // `t < nt`).
            let (x0, x1, wt) = unsafe {
                (
                    &*(src.as_ptr().add(base + off) as *const [f32; H]),
                    &*(src.as_ptr().add(base + off + half) as *const [f32; H]),
                    &*(w.as_ptr().add(wc + t * CB) as *const [f32; CB]),
                )
            };
            for c in 0..CB {
                let wv = wt[c];
                for j in 0..H {
                    a[c][j] = x0[j].mul_add(wv, a[c][j]);
                }
                for j in 0..H {
                    a[c][H + j] = x1[j].mul_add(wv, a[c][H + j]);
                }
            }
        }
    }
    *acc = a;
}

/// [`block_body`] compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn block_avx2(
    offs: &[usize],
    src: &[f32],
    cstride: usize,
    cin: usize,
    w: &[f32],
    p: usize,
    half: usize,
    acc: &mut [[f32; BLOCK]; CB],
) {
    block_body(offs, src, cstride, cin, w, p, half, acc)
}

/// `block_body` for any CPU: the twin of the AVX2 kernel (same operations, same order).
#[allow(clippy::too_many_arguments)]
pub fn block_portable(
    offs: &[usize],
    src: &[f32],
    cstride: usize,
    cin: usize,
    w: &[f32],
    p: usize,
    half: usize,
    acc: &mut [[f32; BLOCK]; CB],
) {
    block_body(offs, src, cstride, cin, w, p, half, acc)
}

/// The block kernel this CPU runs best (AVX2 + FMA when present, else the portable twin).
#[allow(clippy::too_many_arguments)]
fn block(
    offs: &[usize],
    src: &[f32],
    cstride: usize,
    cin: usize,
    w: &[f32],
    p: usize,
    half: usize,
    acc: &mut [[f32; BLOCK]; CB],
    simd: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is only true when AVX2 and FMA were detected ([`has_simd`]).
        return unsafe { block_avx2(offs, src, cstride, cin, w, p, half, acc) };
    }
    let _ = simd;
    block_portable(offs, src, cstride, cin, w, p, half, acc)
}

/// Weight-gradient block: `acc[c][l] += sum_j dyt[c][8 j + l] * xs[8 j + l]`, `dyt` the
/// [`WB`] output-gradient rows of one tile side by side (`n = xs.len()` floats each, a
/// multiple of 8), `xs` one input channel's window shifted by one tap. Does nothing when the
/// lengths disagree (one check per call, not per load).
#[inline(always)]
fn dw_body(dyt: &[f32], xs: &[f32], acc: &mut [[f32; 8]; WB]) {
    let n = xs.len();
    if !n.is_multiple_of(8) || dyt.len() < WB * n {
        return;
    }
    let mut a = *acc;
    for j in (0..n).step_by(8) {
        // SAFETY: `j + 8 <= n = xs.len()` and `c * n + j + 8 <= WB * n <= dyt.len()`.
        let xv = unsafe { &*(xs.as_ptr().add(j) as *const [f32; 8]) };
        for (c, ac) in a.iter_mut().enumerate() {
            // SAFETY: `c < WB`, so `c * n + j + 8 <= WB * n <= dyt.len()` (checked above).
            let dv = unsafe { &*(dyt.as_ptr().add(c * n + j) as *const [f32; 8]) };
            for l in 0..8 {
                ac[l] = dv[l].mul_add(xv[l], ac[l]);
            }
        }
    }
    *acc = a;
}

/// [`dw_body`] compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dw_avx2(dyt: &[f32], xs: &[f32], acc: &mut [[f32; 8]; WB]) {
    dw_body(dyt, xs, acc)
}

/// `dw_body` for any CPU: the AVX2 kernel's twin (same operations, same order).
pub fn dw_portable(dyt: &[f32], xs: &[f32], acc: &mut [[f32; 8]; WB]) {
    dw_body(dyt, xs, acc)
}

/// The weight-gradient block kernel this CPU runs best.
fn dw_block(dyt: &[f32], xs: &[f32], acc: &mut [[f32; 8]; WB], simd: bool) {
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is only true when AVX2 and FMA were detected ([`has_simd`]).
        return unsafe { dw_avx2(dyt, xs, acc) };
    }
    let _ = simd;
    dw_portable(dyt, xs, acc)
}

/// Two taps' weight-gradient blocks at once: [`dw_body`] for `xs0` into `acc[0]` and for
/// `xs1` into `acc[1]`, four channels at a time so that each output-gradient load feeds two
/// fused multiply-adds (6 loads per 8 FMAs instead of 9). Every lane sums in the same order
/// with the same operations as [`dw_body`], so the result is bit for bit the same.
#[inline(always)]
fn dw2_body(dyt: &[f32], xs0: &[f32], xs1: &[f32], acc: &mut [[[f32; 8]; WB]; 2]) {
    let n = xs0.len();
    if !n.is_multiple_of(8) || xs1.len() != n || dyt.len() < WB * n {
        return;
    }
    for h in 0..WB / 4 {
        let mut a0: [[f32; 8]; 4] = core::array::from_fn(|c| acc[0][4 * h + c]);
        let mut a1: [[f32; 8]; 4] = core::array::from_fn(|c| acc[1][4 * h + c]);
        for j in (0..n).step_by(8) {
            // SAFETY: `j + 8 <= n = xs0.len() = xs1.len()`, and for `c < 4`
            // `(4 h + c) n + j + 8 <= WB n <= dyt.len()`.
            let (x0, x1) = unsafe {
                (
                    &*(xs0.as_ptr().add(j) as *const [f32; 8]),
                    &*(xs1.as_ptr().add(j) as *const [f32; 8]),
                )
            };
            for c in 0..4 {
                // SAFETY: `(4 h + c) n + j + 8 <= WB n <= dyt.len()` (the bound stated above).
                let dv = unsafe { &*(dyt.as_ptr().add((4 * h + c) * n + j) as *const [f32; 8]) };
                for l in 0..8 {
                    a0[c][l] = dv[l].mul_add(x0[l], a0[c][l]);
                    a1[c][l] = dv[l].mul_add(x1[l], a1[c][l]);
                }
            }
        }
        for c in 0..4 {
            acc[0][4 * h + c] = a0[c];
            acc[1][4 * h + c] = a1[c];
        }
    }
}

/// [`dw2_body`] compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dw2_avx2(dyt: &[f32], xs0: &[f32], xs1: &[f32], acc: &mut [[[f32; 8]; WB]; 2]) {
    dw2_body(dyt, xs0, xs1, acc)
}

/// `dw2_body` for any CPU: the AVX2 kernel's twin (same operations, same order).
pub fn dw2_portable(dyt: &[f32], xs0: &[f32], xs1: &[f32], acc: &mut [[[f32; 8]; WB]; 2]) {
    dw2_body(dyt, xs0, xs1, acc)
}

/// The two-tap weight-gradient kernel this CPU runs best.
fn dw2_block(dyt: &[f32], xs0: &[f32], xs1: &[f32], acc: &mut [[[f32; 8]; WB]; 2], simd: bool) {
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is only true when AVX2 and FMA were detected ([`has_simd`]).
        return unsafe { dw2_avx2(dyt, xs0, xs1, acc) };
    }
    let _ = simd;
    dw2_portable(dyt, xs0, xs1, acc)
}

/// Whether this CPU runs the AVX2 + FMA kernel.
pub fn has_simd() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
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
        let mut tasks: Vec<Vec<&mut [Uninit]>> =
            (0..rows.div_ceil(per)).map(|_| Vec::new()).collect();
        for yc in y.chunks_mut(g.out_len()) {
            for (i, ch) in yc.chunks_mut(per * o2).enumerate() {
                tasks[i].push(ch);
            }
        }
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
    let mut chunks: Vec<Vec<&mut [f32]>> = (0..span.div_ceil(CHUNK)).map(|_| Vec::new()).collect();
    for row in yl.chunks_mut(span) {
        for (i, ch) in row.chunks_mut(CHUNK).enumerate() {
            chunks[i].push(ch);
        }
    }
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

/// One axis and parity of a strided conv's input gradient: the class's extent along the axis
/// and its contributing taps (kernel index, output offset `o`).
type AxisTaps = (usize, Vec<(usize, isize)>);

/// One parity class of a strided conv's input gradient on the shift layout: the class's
/// grid extents, and per contributing tap its kernel index and the flat shift it reads the
/// padded output gradient at.
struct GradClass {
    par: [usize; 3],
    sub: [usize; 3],
    taps: Vec<(usize, usize)>,
}

/// Input gradient of a strided conv on the shift layout: the input positions of one parity
/// class (coordinate `par + stride u` per axis) are read through a fixed subset of the taps,
/// tap `k` from output position `u + o(k)`, `o = (par + pad - k dil) / stride` where that
/// divides exactly. On the output gradient zero-padded by `lo = max(0, -min o)` in front and
/// laid out flat, each class is therefore a stride-1 "forward" with one constant shift per
/// contributing tap and the channel axes swapped: the shift kernel computes it, and the class
/// grids are interleaved into `dx`. No tap that multiplies a zero is computed.
///
/// Writes every element of `dx` and returns `true`; returns `false` (writing nothing) for a
/// stride-1 conv (see [`input_grad_into`]).
pub fn input_grad_strided_into(
    g: &ConvGeom,
    dy: &[f32],
    w: &[f32],
    dx: &mut [Uninit],
    simd: bool,
) -> bool {
    if g.stride == [1; 3] {
        return false;
    }
    assert_eq!(
        dy.len(),
        g.cout * g.out_len(),
        "shift strided dx: dy length"
    );
    assert_eq!(w.len(), g.weight_len(), "shift strided dx: w length");
    assert_eq!(dx.len(), g.cin * g.in_len(), "shift strided dx: dx length");
    // Per axis and parity: the class extent and the contributing (tap, o).
    let axis = |a: usize, par: usize| -> AxisTaps {
        let s = g.stride[a] as isize;
        let n_sub = (g.inp[a] - par).div_ceil(g.stride[a]);
        let taps = (0..g.k[a])
            .filter_map(|kk| {
                let v = par as isize + g.pad[a] as isize - (kk * g.dil[a]) as isize;
                (v.rem_euclid(s) == 0).then(|| (kk, v.div_euclid(s)))
            })
            .collect();
        (n_sub, taps)
    };
    let per_axis: [Vec<AxisTaps>; 3] = core::array::from_fn(|a| {
        (0..g.stride[a].min(g.inp[a]))
            .map(|par| axis(a, par))
            .collect()
    });
    // The padded output-gradient layout: `lo` zeros in front, room behind for every read.
    let mut lo = [0usize; 3];
    let mut dims = [0usize; 3];
    for a in 0..3 {
        let os = per_axis[a]
            .iter()
            .flat_map(|(_, t)| t.iter().map(|&(_, o)| o));
        let (omin, omax) = os.fold((0isize, 0isize), |(m, n), o| (m.min(o), n.max(o)));
        lo[a] = (-omin) as usize;
        let reach = per_axis[a]
            .iter()
            .map(|(n, _)| *n as isize + omax)
            .max()
            .unwrap_or(0)
            .max(g.out[a] as isize);
        dims[a] = lo[a] + reach as usize;
    }
    let flat = |v: [usize; 3]| (v[0] * dims[1] + v[1]) * dims[2] + v[2];
    let len = dims[0] * dims[1] * dims[2];
    let mut classes = Vec::new();
    for (p0, (n0, t0)) in per_axis[0].iter().enumerate() {
        for (p1, (n1, t1)) in per_axis[1].iter().enumerate() {
            for (p2, (n2, t2)) in per_axis[2].iter().enumerate() {
                let mut taps = Vec::with_capacity(t0.len() * t1.len() * t2.len());
                for &(k0, o0) in t0 {
                    for &(k1, o1) in t1 {
                        for &(k2, o2) in t2 {
                            let kt = (k0 * g.k[1] + k1) * g.k[2] + k2;
                            let at = |o: isize, a: usize| (o + lo[a] as isize) as usize;
                            taps.push((kt, flat([at(o0, 0), at(o1, 1), at(o2, 2)])));
                        }
                    }
                }
                classes.push(GradClass {
                    par: [p0, p1, p2],
                    sub: [*n0, *n1, *n2],
                    taps,
                });
            }
        }
    }
    // The padded output gradient as a one-class split (stride 1, front padding `lo`).
    let pg = ConvGeom {
        cin: g.cout,
        cout: g.cin,
        inp: g.out,
        out: g.out,
        k: [1; 3],
        stride: [1; 3],
        pad: lo,
        dil: [1; 3],
    };
    let pplan = Plan {
        dims,
        plane: len + BLOCK,
        classes: 1,
        taps: vec![(0, 0)],
        span: 0,
    };
    let src = split(&pg, &pplan, dy);
    // Each class's gradient on its own grid (in parallel; each kernel call splits its work
    // further), then interleaved into `dx`.
    let subs: Vec<Pooled> = classes
        .par_iter()
        .map(|c| {
            let nt = c.taps.len();
            let sub_len: usize = c.sub.iter().product();
            let mut y = Pooled::scratch(g.cin * sub_len);
            if nt == 0 || sub_len == 0 {
                y.fill(0.0);
                return y;
            }
            // The class as a conv: `cout` channels in, `cin` out, `nt` taps (in `k`).
            let cg = ConvGeom {
                cin: g.cout,
                cout: g.cin,
                inp: g.out,
                out: c.sub,
                k: [nt, 1, 1],
                stride: [1; 3],
                pad: [0; 3],
                dil: [1; 3],
            };
            let last = flat([c.sub[0] - 1, c.sub[1] - 1, c.sub[2] - 1]);
            let plan = Plan {
                dims,
                plane: len + BLOCK,
                classes: 1,
                taps: c.taps.iter().map(|&(_, s)| (0, s)).collect(),
                span: (last + 1).div_ceil(BLOCK) * BLOCK,
            };
            // wc[ci][co][t] = w[co][ci][tap t].
            let taps = g.taps();
            let mut wc = vec![0f32; g.cin * g.cout * nt];
            for ci in 0..g.cin {
                for co in 0..g.cout {
                    for (t, &(kt, _)) in c.taps.iter().enumerate() {
                        wc[(ci * g.cout + co) * nt + t] = w[(co * g.cin + ci) * taps + kt];
                    }
                }
            }
            forward_split(
                &cg,
                &plan,
                &src,
                &wc,
                &vec![0.0; g.cin],
                false,
                as_uninit(&mut y),
                simd,
            );
            y
        })
        .collect();
    let [_, i1, i2] = g.inp;
    let [s0, s1, s2] = g.stride;
    dx.par_chunks_mut(g.in_len())
        .enumerate()
        .for_each(|(ci, plane)| {
            for (c, sub) in classes.iter().zip(&subs) {
                let [n0, n1, n2] = c.sub;
                let sub = &sub[ci * n0 * n1 * n2..(ci + 1) * n0 * n1 * n2];
                for u0 in 0..n0 {
                    for u1 in 0..n1 {
                        let row = &sub[(u0 * n1 + u1) * n2..(u0 * n1 + u1 + 1) * n2];
                        let x = c.par[0] + s0 * u0;
                        let y = c.par[1] + s1 * u1;
                        let base = (x * i1 + y) * i2 + c.par[2];
                        for (u2, &v) in row.iter().enumerate() {
                            plane[base + s2 * u2].write(v);
                        }
                    }
                }
            }
        });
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

#[cfg(test)]
mod tests {
    use super::super::conv;
    use super::*;

    use super::super::conv::tests::{lcg, rel};

    fn geoms() -> Vec<ConvGeom> {
        vec![
            ConvGeom::new(3, 5, [7, 6, 5], [3; 3], [1; 3], [1; 3], [1; 3]).unwrap(),
            ConvGeom::new(4, 6, [9, 8, 7], [3; 3], [2; 3], [1; 3], [1; 3]).unwrap(),
            ConvGeom::new(2, 3, [9, 9, 6], [3; 3], [1; 3], [2; 3], [2; 3]).unwrap(),
            ConvGeom::new(5, 4, [4, 5, 6], [1; 3], [1; 3], [0; 3], [1; 3]).unwrap(),
            ConvGeom::new(3, 4, [1, 11, 13], [1, 3, 3], [1, 2, 2], [0, 1, 1], [1; 3]).unwrap(),
            ConvGeom::new(2, 9, [8, 7, 9], [2, 3, 1], [3, 2, 2], [0, 2, 1], [2, 1, 1]).unwrap(),
            ConvGeom::new(8, 8, [12, 10, 16], [3; 3], [1; 3], [1; 3], [1; 3]).unwrap(),
        ]
    }

    /// The two-tap weight-gradient block equals two one-tap blocks bit for bit.
    #[test]
    fn two_tap_block_equals_two_one_tap_blocks() {
        let n = 64;
        let dyt = lcg(WB * n, 7);
        let (x0, x1) = (lcg(n, 8), lcg(n, 9));
        let init = |s: u64| -> [[f32; 8]; WB] {
            let v = lcg(8 * WB, s);
            core::array::from_fn(|c| core::array::from_fn(|l| v[c * 8 + l]))
        };
        for simd in [false, has_simd()] {
            let mut pair = [init(10), init(11)];
            dw2_block(&dyt, &x0, &x1, &mut pair, simd);
            let (mut a, mut b) = (init(10), init(11));
            dw_block(&dyt, &x0, &mut a, simd);
            dw_block(&dyt, &x1, &mut b, simd);
            let bits =
                |v: &[[f32; 8]; WB]| v.concat().iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&pair[0]), bits(&a), "simd {simd}");
            assert_eq!(bits(&pair[1]), bits(&b), "simd {simd}");
        }
    }

    /// The shift kernels equal the im2col ones (themselves checked against the direct
    /// definition), and the AVX2 kernel its portable twin bit for bit.
    #[test]
    fn shift_kernels_equal_the_im2col_kernels() {
        for (i, g) in geoms().into_iter().enumerate() {
            let x = lcg(g.cin * g.in_len(), 1 + i as u64);
            let w = lcg(g.weight_len(), 2 + i as u64);
            let b = lcg(g.cout, 3 + i as u64);
            let dy = lcg(g.cout * g.out_len(), 4 + i as u64);
            let mut want = vec![0f32; g.cout * g.out_len()];
            conv::forward(&g, &x, &w, &b, true, &mut want);
            let mut y = vec![0f32; want.len()];
            forward(&g, &x, &w, &b, true, &mut y);
            assert!(rel(&y, &want) < 1e-5, "geom {i} forward {}", rel(&y, &want));
            let mut y2 = vec![0f32; want.len()];
            forward_with(&g, &x, &w, &b, true, &mut y2, false);
            assert!(
                y.iter().zip(&y2).all(|(a, b)| a.to_bits() == b.to_bits()),
                "geom {i}: twin"
            );
            let (mut dw0, mut db0) = (vec![0f32; w.len()], vec![0f32; g.cout]);
            conv::weight_grad(&g, &x, &dy, &mut dw0, &mut db0);
            let (mut dw, mut db) = (vec![0f32; w.len()], vec![0f32; g.cout]);
            weight_grad(&g, &x, &dy, &mut dw, &mut db);
            assert!(rel(&dw, &dw0) < 1e-5, "geom {i} dw {}", rel(&dw, &dw0));
            assert!(rel(&db, &db0) < 1e-5, "geom {i} db");
            // The weight gradient's AVX2 kernels equal their portable twins bit for bit.
            let plan = Plan::new(&g);
            let src = split(&g, &plan, &x);
            let (mut dw2, mut db2) = (vec![0f32; w.len()], vec![0f32; g.cout]);
            weight_grad_split_with(&g, &plan, &src, &dy, &mut dw2, &mut db2, false);
            assert!(
                dw.iter().zip(&dw2).all(|(a, b)| a.to_bits() == b.to_bits()),
                "geom {i}: dw twin"
            );
            let mut dx0 = vec![0f32; x.len()];
            conv::input_grad(&g, &dy, &w, &mut dx0);
            let mut dx = vec![0f32; x.len()];
            if input_grad(&g, &dy, &w, &mut dx) {
                assert!(rel(&dx, &dx0) < 1e-5, "geom {i} dx {}", rel(&dx, &dx0));
            } else {
                assert_ne!(
                    g.stride, [1; 3],
                    "geom {i}: a stride-1 conv has a transposed form"
                );
                check_strided_input_grad(&g, &dy, &w, &dx0, &format!("geom {i}"));
            }
        }
    }

    /// The strided input gradient on the shift layout equals the im2col one, writes every
    /// element (the buffer starts as NaN), and its AVX2 run equals the portable one bit for bit.
    fn check_strided_input_grad(g: &ConvGeom, dy: &[f32], w: &[f32], want: &[f32], what: &str) {
        let mut runs = Vec::new();
        for simd in [has_simd(), false] {
            let mut dx = vec![f32::NAN; want.len()];
            assert!(input_grad_strided_into(g, dy, w, as_uninit(&mut dx), simd));
            assert!(
                rel(&dx, want) < 1e-5,
                "{what} strided dx {}",
                rel(&dx, want)
            );
            runs.push(dx);
        }
        assert!(
            runs[0]
                .iter()
                .zip(&runs[1])
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{what}: strided dx twin"
        );
    }

    /// Strided input gradients on the shift layout: strides 2 and 3 (also per axis),
    /// paddings 0..2, dilations 1 and 2, kernels 1..3, odd and even sizes, 2D as `[1, h, w]`,
    /// SLCF-S's strided shapes, and sizes where a parity class has no contributing tap.
    #[test]
    fn strided_input_grad_equals_the_im2col_one() {
        let mut gs = vec![
            ConvGeom::new(8, 16, [16, 14, 16], [3; 3], [2; 3], [1; 3], [1; 3]).unwrap(),
            ConvGeom::new(16, 32, [9, 12, 8], [3; 3], [2; 3], [1; 3], [1; 3]).unwrap(),
            ConvGeom::new(3, 16, [1, 37, 61], [1, 3, 3], [1, 2, 2], [0, 1, 1], [1; 3]).unwrap(),
            ConvGeom::new(5, 7, [1, 24, 33], [1, 3, 3], [1, 2, 2], [0, 1, 1], [1; 3]).unwrap(),
            ConvGeom::new(3, 5, [7, 9, 11], [3; 3], [3; 3], [2; 3], [1; 3]).unwrap(),
            ConvGeom::new(2, 3, [10, 9, 7], [3; 3], [2; 3], [0; 3], [2; 3]).unwrap(),
            ConvGeom::new(4, 3, [8, 7, 9], [3; 3], [2; 3], [2; 3], [2; 3]).unwrap(),
            ConvGeom::new(3, 4, [7, 8, 9], [1; 3], [2; 3], [0; 3], [1; 3]).unwrap(),
            ConvGeom::new(2, 5, [6, 7, 8], [1; 3], [3, 2, 1], [1, 0, 1], [1; 3]).unwrap(),
            ConvGeom::new(3, 2, [9, 5, 12], [2, 3, 3], [2, 3, 2], [1, 0, 2], [1, 2, 1]).unwrap(),
            ConvGeom::new(6, 9, [5, 6, 17], [3; 3], [2, 1, 2], [1; 3], [1; 3]).unwrap(),
        ];
        gs.extend(geoms().into_iter().filter(|g| g.stride != [1; 3]));
        for (i, g) in gs.into_iter().enumerate() {
            let w = lcg(g.weight_len(), 50 + i as u64);
            let dy = lcg(g.cout * g.out_len(), 60 + i as u64);
            let mut want = vec![0f32; g.cin * g.in_len()];
            conv::input_grad(&g, &dy, &w, &mut want);
            check_strided_input_grad(&g, &dy, &w, &want, &format!("strided geom {i} {g:?}"));
        }
    }
}
