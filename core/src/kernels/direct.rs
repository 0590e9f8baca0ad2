//! The loop nests shared by the f32 and int8 reference kernels, generic over the arithmetic.
//!
//! A [`Mac`] supplies the element types and the three inner operations (accumulate a strided
//! row, accumulate a gathered row, store with the epilogue); the loop nests here do the
//! geometry. Accumulation happens in a stack row of [`CHUNK`] elements along the fastest axis
//! (z of a volume, columns of an image), one output channel at a time; the input rows a chunk
//! needs stay in L1 across the output channels. All slices are validated by the callers; the
//! sub-slicing here uses `get` and degrades to an empty slice instead of panicking.

use super::rows::RowWindow;
use super::shapes::{FusionShape, Geom, TapTable};
use super::{FusionInput, CHUNK, MAX_K};

/// The window of every row (the plain conv).
pub(crate) static ALL_ROWS: RowWindow = RowWindow::all();

/// Output channels accumulated together by the generic conv loop nest.
pub(crate) const COB: usize = 8;

/// The arithmetic of one precision.
pub(crate) trait Mac {
    /// Activation element.
    type In: Copy;
    /// Weight element.
    type W: Copy;
    /// Accumulator element.
    type Acc: Copy + Default;
    /// Output element.
    type Out;

    /// Accumulator start value for output channel `co` (f32: the bias; int8: 0).
    fn init(&self, co: usize) -> Self::Acc;
    /// `acc[t] += w * x[t * stride]` for every `t` in `acc` (int8: `w * (x - zp_in)`).
    fn axpy(&self, acc: &mut [Self::Acc], x: &[Self::In], stride: usize, w: Self::W);
    /// `acc[t] += w * src[map[t]]`, a real zero where `map[t]` is out of `src`.
    fn gather_axpy(&self, acc: &mut [Self::Acc], src: &[Self::In], map: &[u32], w: Self::W);
    /// `acc[t] += w * x` for every `t` (one broadcast value).
    fn axpy_const(&self, acc: &mut [Self::Acc], x: Self::In, w: Self::W);
    /// Writes `out[t] = epilogue(co, acc[t])`.
    fn store(&self, co: usize, out: &mut [Self::Out], acc: &[Self::Acc]);
}

/// `n`, or 1 if `n` is 0. Every size passed to `chunks*`, `step_by` or a division is at least 1
/// by the shape invariants; `nz` makes that visible to the compiler, which then drops the
/// zero checks (and their panic paths) from the binary.
#[inline(always)]
pub(crate) fn nz(n: usize) -> usize {
    n.max(1)
}

/// `s[start..start + len]`, or an empty slice if out of range (never, after validation).
#[inline(always)]
pub(crate) fn sub<T>(s: &[T], start: usize, len: usize) -> &[T] {
    start
        .checked_add(len)
        .and_then(|end| s.get(start..end))
        .unwrap_or(&[])
}

/// Mutable [`sub`].
#[inline(always)]
pub(crate) fn sub_mut<T>(s: &mut [T], start: usize, len: usize) -> &mut [T] {
    match start.checked_add(len) {
        Some(end) if end <= s.len() => s.get_mut(start..end).unwrap_or(&mut []),
        _ => &mut [],
    }
}

/// Direct convolution over a validated geometry: `input` is `[cin][ax0][ax1][ax2]`, `weights`
/// `[cout][cin][k0][k1][k2]`, `out` `[cout][out0][out1][out2]`.
pub(crate) fn conv<M: Mac>(m: &M, g: &Geom, input: &[M::In], weights: &[M::W], out: &mut [M::Out]) {
    if g.is_pointwise() {
        pointwise(m, g.cin, g.out_vox(), input, weights, out);
        return;
    }
    conv_generic(m, g, input, weights, &ALL_ROWS, out);
}

/// The generic direct-conv loop nest (any kernel size, stride, padding, dilation).
///
/// For each output row chunk (fixed `o0`, `o1`, up to [`CHUNK`] outputs along axis 2) and each
/// block of up to [`COB`] output channels, every valid input row and tap is located once and
/// accumulated into all channels of the block, so the bookkeeping is amortized over the block.
/// Only the output rows of `rows` are written (the others are left as they are).
pub(crate) fn conv_generic<M: Mac>(
    m: &M,
    g: &Geom,
    input: &[M::In],
    weights: &[M::W],
    rows: &RowWindow,
    out: &mut [M::Out],
) {
    let [a0, a1, a2] = g.ax;
    let (t0, t1, t2) = (TapTable::new(&a0), TapTable::new(&a1), TapTable::new(&a2));
    let (in_vox, out_vox, kk) = (g.in_vox(), g.out_vox(), g.kk());
    let per_out = g.cin * kk;
    let row_len = a2.n_in;
    let mut acc = [[M::Acc::default(); CHUNK]; COB];
    let mut v0 = [(0usize, 0usize); MAX_K];
    let mut v1 = [(0usize, 0usize); MAX_K];
    for o0 in 0..a0.n_out {
        let n0 = t0.valid_at(o0, &mut v0);
        let v0 = v0.get(..n0).unwrap_or(&[]);
        let runs = rows.runs(o0, a1.n_out);
        for o1 in runs.into_iter().flat_map(|(lo, hi)| lo..hi) {
            let n1 = t1.valid_at(o1, &mut v1);
            let v1 = v1.get(..n1).unwrap_or(&[]);
            let row_base = (o0 * a1.n_out + o1) * a2.n_out;
            for z0 in (0..a2.n_out).step_by(CHUNK) {
                let n = CHUNK.min(a2.n_out - z0);
                let z1 = z0 + n;
                let blocks = weights
                    .chunks(nz(COB * per_out))
                    .zip(out.chunks_mut(nz(COB * out_vox)));
                for (blk, (w_blk, out_blk)) in blocks.enumerate() {
                    let nco = w_blk.len() / nz(per_out);
                    let acc = acc.get_mut(..nco).unwrap_or(&mut []);
                    for (j, a) in acc.iter_mut().enumerate() {
                        a.fill(m.init(blk * COB + j));
                    }
                    for (ci, in_c) in input.chunks_exact(nz(in_vox)).enumerate() {
                        for &(k0, i0) in v0 {
                            for &(k1, i1) in v1 {
                                let row = sub(in_c, (i0 * a1.n_in + i1) * row_len, row_len);
                                let w_tap = ci * kk + (k0 * a1.k + k1) * a2.k;
                                for (k2, t) in t2.taps().iter().enumerate() {
                                    let lo = t.lo.max(z0);
                                    let hi = t.hi.min(z1);
                                    if lo >= hi {
                                        continue;
                                    }
                                    let start = t.start + (lo - t.lo) * a2.stride;
                                    let x = row.get(start..).unwrap_or(&[]);
                                    let w_co = w_blk.iter().skip(w_tap + k2).step_by(nz(per_out));
                                    for (a, &w) in acc.iter_mut().zip(w_co) {
                                        let a = a.get_mut(lo - z0..hi - z0).unwrap_or(&mut []);
                                        m.axpy(a, x, a2.stride, w);
                                    }
                                }
                            }
                        }
                    }
                    for (j, (a, out_c)) in acc
                        .iter()
                        .zip(out_blk.chunks_exact_mut(nz(out_vox)))
                        .enumerate()
                    {
                        let a = a.get(..n).unwrap_or(&[]);
                        m.store(blk * COB + j, sub_mut(out_c, row_base + z0, n), a);
                    }
                }
            }
        }
    }
}

/// Per-voxel matrix product: `input` `[cin][vox]`, `weights` `[cout][cin]`, `out` `[cout][vox]`.
pub(crate) fn pointwise<M: Mac>(
    m: &M,
    cin: usize,
    vox: usize,
    input: &[M::In],
    weights: &[M::W],
    out: &mut [M::Out],
) {
    let mut acc = [M::Acc::default(); CHUNK];
    let mut v0 = 0;
    while v0 < vox {
        let n = CHUNK.min(vox - v0);
        for (co, (w_co, out_c)) in weights
            .chunks_exact(nz(cin))
            .zip(out.chunks_exact_mut(nz(vox)))
            .enumerate()
        {
            let acc = acc.get_mut(..n).unwrap_or(&mut []);
            pointwise_chunk(m, co, v0, vox, input, w_co, acc);
            m.store(co, sub_mut(out_c, v0, n), acc);
        }
        v0 += n;
    }
}

/// Accumulates output channel `co` of a per-voxel product for voxels `v0..v0 + acc.len()`.
#[inline(always)]
pub(crate) fn pointwise_chunk<M: Mac>(
    m: &M,
    co: usize,
    v0: usize,
    vox: usize,
    input: &[M::In],
    w_co: &[M::W],
    acc: &mut [M::Acc],
) {
    acc.fill(m.init(co));
    for (&w, in_c) in w_co.iter().zip(input.chunks_exact(nz(vox))) {
        m.axpy(acc, sub(in_c, v0, acc.len()), 1, w);
    }
}

/// Concat-by-fusion 1x1x1 conv: `a` `[ca][vox]`, the second input per [`FusionInput`]
/// (a `Gather` source on the same grid), `weights` `[cout][ca + cb]`.
pub(crate) fn fusion<M: Mac>(
    m: &M,
    shape: &FusionShape,
    a: &[M::In],
    b: FusionInput<'_, M::In>,
    weights: &[M::W],
    out: &mut [M::Out],
) {
    let (ca, cb, vox) = (shape.ca(), shape.cb(), shape.voxels());
    let mut acc = [M::Acc::default(); CHUNK];
    let mut v0 = 0;
    while v0 < vox {
        let n = CHUNK.min(vox - v0);
        for (co, (w_co, out_c)) in weights
            .chunks_exact(nz(ca + cb))
            .zip(out.chunks_exact_mut(nz(vox)))
            .enumerate()
        {
            let acc = acc.get_mut(..n).unwrap_or(&mut []);
            let (w_a, w_b) = w_co.split_at(ca.min(w_co.len()));
            pointwise_chunk(m, co, v0, vox, a, w_a, acc);
            match b {
                FusionInput::Dense(bt) => {
                    for (&w, b_c) in w_b.iter().zip(bt.chunks_exact(nz(vox))) {
                        m.axpy(acc, sub(b_c, v0, n), 1, w);
                    }
                }
                FusionInput::Gather { src, map } => {
                    let map = sub(map, v0, n);
                    for (&w, s_c) in w_b.iter().zip(src.chunks_exact(nz(vox))) {
                        m.gather_axpy(acc, s_c, map, w);
                    }
                }
                FusionInput::Broadcast(values) => {
                    for (&w, &x) in w_b.iter().zip(values) {
                        m.axpy_const(acc, x, w);
                    }
                }
            }
            m.store(co, sub_mut(out_c, v0, n), acc);
        }
        v0 += n;
    }
}
