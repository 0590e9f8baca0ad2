//! aarch64 NEON int8 conv kernels (2D and 3D), bit-exact with the scalar reference.
//!
//! The kernel vectorizes over 8 consecutive outputs along the fastest axis (z, or image
//! columns) and holds a block of 8 output channels in 16 accumulator registers. For every
//! input channel and valid tap it loads the 8 input values the outputs read (a gather only at
//! the row borders, where padding taps read the zero point), widens `x - zp_in` to i16
//! (`vsubl_s8`, exact) and multiply-accumulates it by one lane of a vector of 8 packed i16
//! weights (`vmlal_laneq_s16`, i32 accumulators). Taps along x and y that fall in the padding
//! are skipped: they contribute `w (zp - zp) = 0`. The accumulator starts at the bias, which
//! is exact whenever `|bias| + 255 sum |w|` fits i32 (else the reference runs). The
//! requantization is gemmlowp's NEON sequence ([`lanes`]), bit-identical to
//! `requant::requantize_i8`.
//!
//! The vector operations are in [`lanes`]: NEON intrinsics on aarch64, a lane-by-lane
//! emulation elsewhere, so the algorithm here is tested against the reference on the
//! development host; the intrinsics themselves are checked on the target (QEMU firmware run).
//! Convs with a multiple of 8 input channels and 3 z taps take [`chans`] instead (int8 x int8
//! products over channel-interleaved rows, twice the MACs per instruction), L3 convs with
//! short rows [`pairs`]. The dot-product extension (`sdot`) is not used yet. The class conv +
//! argmax is in
//! [`class`] (same multiply-accumulate, the reference's scalar key comparison), the fusion
//! 1x1x1 conv of `f1`/`f2` in [`fusion`].
//!
//! The firmware can call [`conv3d_i8`] / [`conv2d_i8`] directly, or use [`NeonKernels`]
//! through `kernels::select()`.

mod add;
mod chans;
mod class;
mod fusion;
pub(crate) mod lanes;
mod pairs;
mod stride2;

use super::add_lut;
use super::checks::{check_add, check_conv, check_conv_rows};
use super::direct::ALL_ROWS;
use super::requant::AddQuant;
use super::rows::{fill_outside, RowWindow};
use super::shapes::{Conv2dShape, Conv3dShape, FusionShape, Geom, PointwiseShape, TapTable};
pub(crate) use super::simd::{lower_clamp, Requant};
use super::{reference_i8, ConvI8, FusionInput, KernelError, Kernels, MAX_K};
use crate::config::Dims3;

/// Most packed weight vectors of one block of 8 output channels (`cin * k^dims`).
const MAX_TAPS: usize = 1024;
/// Output channels per block.
const NB: usize = 8;

/// The NEON kernels: int8 convs accelerated, everything else the reference.
#[derive(Clone, Copy, Debug, Default)]
pub struct NeonKernels;

/// The NEON kernels as a static.
pub static NEON: NeonKernels = NeonKernels;

/// The best implementation on this target: the NEON kernels.
pub fn best() -> &'static dyn Kernels {
    &NEON
}

/// int8 3D conv, bit-identical to [`reference_i8::conv3d`] (same errors).
pub fn conv3d_i8(
    shape: &Conv3dShape,
    input: &[i8],
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> Result<(), KernelError> {
    check_conv(shape.geom(), input, p, out)?;
    if conv(shape.geom(), input, p, out) {
        Ok(())
    } else {
        reference_i8::conv3d(shape, input, p, out)
    }
}

/// int8 3D conv of the rows of `rows` only, bit-identical to [`reference_i8::conv3d_rows`]
/// (same errors; the FoV saving of [`super::rows`]).
pub fn conv3d_i8_rows(
    shape: &Conv3dShape,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &RowWindow,
    out: &mut [i8],
) -> Result<(), KernelError> {
    let g = shape.geom();
    check_conv_rows(g, input, p, rows, out)?;
    if conv_rows(g, input, p, rows, out) {
        fill_outside(g, rows, out);
        Ok(())
    } else {
        reference_i8::conv3d_rows(shape, input, p, rows, out)
    }
}

/// int8 2D conv, bit-identical to [`reference_i8::conv2d`] (same errors).
pub fn conv2d_i8(
    shape: &Conv2dShape,
    input: &[i8],
    p: &ConvI8<'_>,
    out: &mut [i8],
) -> Result<(), KernelError> {
    let g = shape.geom();
    check_conv(g, input, p, out)?;
    // 1x1, stride 1, no padding (the laterals): the pointwise kernel of the fusion convs.
    let pointwise =
        g.ax.iter()
            .all(|a| a.k == 1 && a.stride == 1 && a.pad == 0 && a.n_out == a.n_in);
    if pointwise && fusion::pointwise((g.cin, g.cout, g.out_vox()), input, p, out) {
        return Ok(());
    }
    // 3x3 / stride 2 / padding 1 on few channels (c0, the image).
    if stride2::conv(g, input, p, out) {
        return Ok(());
    }
    if conv(g, input, p, out) {
        Ok(())
    } else {
        reference_i8::conv2d(shape, input, p, out)
    }
}

impl Kernels for NeonKernels {
    fn name(&self) -> &'static str {
        "neon"
    }

    fn conv2d_i8(
        &self,
        shape: &Conv2dShape,
        input: &[i8],
        p: &ConvI8<'_>,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        conv2d_i8(shape, input, p, out)
    }

    fn conv3d_i8(
        &self,
        shape: &Conv3dShape,
        input: &[i8],
        p: &ConvI8<'_>,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        conv3d_i8(shape, input, p, out)
    }

    fn conv3d_i8_rows(
        &self,
        shape: &Conv3dShape,
        input: &[i8],
        p: &ConvI8<'_>,
        rows: &RowWindow,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        conv3d_i8_rows(shape, input, p, rows, out)
    }

    fn add_upsampled_i8(
        &self,
        channels: usize,
        fine: Dims3,
        acc: &mut [i8],
        src: &[i8],
        q: &AddQuant,
    ) -> Result<(), KernelError> {
        check_add(channels, fine, acc, src, q)?;
        // Rows of a multiple of 8 (the L1 and L2 adds of SLCF-S): 8 voxels per vector; other
        // large adds: one table lookup per element.
        if add::add_upsampled(fine, acc, src, q) || add_lut::add_if_large(fine, acc, src, q) {
            Ok(())
        } else {
            reference_i8::add_upsampled(channels, fine, acc, src, q)
        }
    }

    fn fusion1x1_i8(
        &self,
        shape: &FusionShape,
        a: &[i8],
        b: FusionInput<'_, i8>,
        p: &ConvI8<'_>,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        fusion::fusion1x1(shape, a, b, p, out)
    }

    fn class_argmax_i8(
        &self,
        shape: &PointwiseShape,
        input: &[i8],
        p: &ConvI8<'_>,
        labels: &mut [u8],
    ) -> Result<(), KernelError> {
        class::class_argmax(shape, input, p, labels)
    }
}

/// Packs the weights of output channels `c0..c0 + 8` as `[ci][tap]` vectors of 8 i16 (0 for
/// missing channels). Returns the vectors used.
fn pack_block(
    weights: &[i8],
    per_out: usize,
    c0: usize,
    cout: usize,
    wpk: &mut [[i16; NB]; MAX_TAPS],
) -> usize {
    for (t, v) in wpk.iter_mut().enumerate().take(per_out) {
        for (c, w) in v.iter_mut().enumerate() {
            let co = c0 + c;
            *w = if co < cout {
                weights.get(co * per_out + t).map_or(0, |&x| i16::from(x))
            } else {
                0
            };
        }
    }
    per_out
}

/// True when every output channel's accumulator can start at its bias: `|bias| + 255 sum |w|`
/// fits i32, so no partial sum saturates (the reference adds the bias last, saturating).
fn bias_fold_ok(p: &ConvI8<'_>, per_out: usize) -> bool {
    p.weights
        .chunks_exact(per_out.max(1))
        .zip(p.bias)
        .all(|(w, &b)| {
            let s: i64 = w.iter().map(|&x| i64::from(x).abs()).sum();
            i64::from(b).abs() + 255 * s <= i64::from(i32::MAX)
        })
}

/// The requantization constants and biases of output channels `c0..c0 + ncout` (a block;
/// unused lanes stay default / 0).
fn block_params(p: &ConvI8<'_>, c0: usize, ncout: usize, lo: i32) -> ([Requant; NB], [i32; NB]) {
    let mut rq = [Requant::default(); NB];
    let mut bias = [0i32; NB];
    for (c, (r, b)) in rq.iter_mut().zip(bias.iter_mut()).enumerate().take(ncout) {
        let co = c0 + c;
        let (m, s) = (
            p.mult.get(co).copied().unwrap_or(0),
            p.shift.get(co).copied().unwrap_or(0),
        );
        *r = Requant::new(m, s, p.zp_out, lo);
        *b = p.bias.get(co).copied().unwrap_or(0);
    }
    (rq, bias)
}

/// The conv over a checked geometry; `false` (nothing written) when not accelerated.
pub(crate) fn conv(g: &Geom, input: &[i8], p: &ConvI8<'_>, out: &mut [i8]) -> bool {
    conv_rows(g, input, p, &ALL_ROWS, out)
}

/// [`conv`] computing only the output rows of `rows` (the others are left as they are).
pub(crate) fn conv_rows(
    g: &Geom,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &RowWindow,
    out: &mut [i8],
) -> bool {
    if chans::fits(g) && chans::conv_chans(g, input, p, rows, out) {
        return true;
    }
    if pairs::fits(g) {
        return pairs::conv_pairs(g, input, p, rows, out);
    }
    let per_out = g.cin * g.kk();
    if per_out > MAX_TAPS {
        return false;
    }
    if !bias_fold_ok(p, per_out) {
        return false;
    }
    let [a0, a1, a2] = g.ax;
    let (t0, t1) = (TapTable::new(&a0), TapTable::new(&a1));
    let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
    let (no0, no1, no2) = (a0.n_out, a1.n_out, a2.n_out);
    let (k1n, k2n) = (a1.k, a2.k);
    let kk = g.kk();
    let chan_len = no0 * no1 * no2;
    let zp = p.zp_in as i8;
    let zpv = lanes::splat8(zp);
    let lo = lower_clamp(p);
    let by_table = n2 <= 16;
    // Longer rows (the 2D convs): a 32-byte window of the row per chunk, when every tap of
    // the chunk's 8 outputs falls inside it (`j * stride + k2 * dil < 32`); table index of
    // lane j at tap k2 relative to the window's start `z0 * stride - pad`.
    let w32 = !by_table && 7 * a2.stride + (k2n.max(1) - 1) * a2.dil < 32;
    let mut w32_buf = [lanes::idx(&[TBX_NONE; 8]); MAX_K];
    for (k2, ix) in w32_buf.iter_mut().enumerate().take(k2n) {
        *ix = lanes::idx(&core::array::from_fn(|j| {
            u8::try_from(j * a2.stride + k2 * a2.dil).unwrap_or(TBX_NONE)
        }));
    }
    let w32_idx = w32_buf.get(..k2n).unwrap_or(&[]);
    let mut wpk = [[0i16; NB]; MAX_TAPS];
    let mut v0 = [(0usize, 0usize); MAX_K];
    let mut v1 = [(0usize, 0usize); MAX_K];
    for c0 in (0..g.cout).step_by(NB) {
        pack_block(p.weights, per_out, c0, g.cout, &mut wpk);
        let ncout = NB.min(g.cout - c0);
        let (rq, bias) = block_params(p, c0, ncout, lo);
        for o0 in 0..no0 {
            let nv0 = t0.valid_at(o0, &mut v0);
            let runs = rows.runs(o0, no1);
            for o1 in runs.into_iter().flat_map(|(lo, hi)| lo..hi) {
                let nv1 = t1.valid_at(o1, &mut v1);
                let obase = (o0 * no1 + o1) * no2;
                let mut z0 = 0;
                while z0 < no2 {
                    let n = NB.min(no2 - z0);

                    // Rows of at most 16 values: one 16-byte table per row, one `tbx` per tap
                    // (indices out of the row keep the zero point).
                    let mut idx_buf = [lanes::idx(&[TBX_NONE; 8]); MAX_K];
                    if by_table {
                        for (k2, ix) in idx_buf.iter_mut().enumerate().take(k2n) {
                            *ix = lanes::idx(&table_indices(n2, z0, k2, &a2));
                        }
                    }
                    let idx = idx_buf.get(..k2n).unwrap_or(&[]);
                    // The chunk's 32-byte window, when it lies inside the row.
                    let window = (z0 * a2.stride)
                        .checked_sub(a2.pad)
                        .filter(|&b| w32 && b + 32 <= n2);
                    // Otherwise, how each z tap loads its 8 lanes: the same for every row of
                    // the chunk.
                    let mut plan_buf = [Load::Zp; MAX_K];
                    if !by_table && window.is_none() {
                        for (k2, pl) in plan_buf.iter_mut().enumerate().take(k2n) {
                            *pl = Load::plan(n2, z0, k2, &a2);
                        }
                    }
                    let plans = plan_buf.get(..k2n).unwrap_or(&[]);
                    let mut acc_lo = bias.map(lanes::splat);
                    let mut acc_hi = bias.map(lanes::splat);
                    for ci in 0..g.cin {
                        for &(k0, ix) in v0.iter().take(nv0) {
                            for &(k1, iy) in v1.iter().take(nv1) {
                                let start = ((ci * n0 + ix) * n1 + iy) * n2;
                                let wbase = ci * kk + (k0 * k1n + k1) * k2n;
                                let wrow = wpk.get(wbase..wbase + k2n).unwrap_or(&[]);
                                if by_table {
                                    let t = row_table(input, start, n2, zp);
                                    for (&ix, w) in idx.iter().zip(wrow) {
                                        let x = lanes::x_sub(lanes::tbx(zpv, t, ix), zpv);
                                        mla8(&mut acc_lo, &mut acc_hi, x, lanes::w_from(w));
                                    }
                                } else if let Some(b) = window {
                                    let t = input
                                        .get(start + b..start + b + 32)
                                        .and_then(|s| s.try_into().ok())
                                        .map_or_else(|| lanes::ld32(&[zp; 32]), lanes::ld32);
                                    for (&ix, w) in w32_idx.iter().zip(wrow) {
                                        let x = lanes::x_sub(lanes::tbx2(zpv, t, ix), zpv);
                                        mla8(&mut acc_lo, &mut acc_hi, x, lanes::w_from(w));
                                    }
                                } else {
                                    let row = input.get(start..start + n2).unwrap_or(&[]);
                                    for (pl, w) in plans.iter().zip(wrow) {
                                        let x = lanes::x_sub(pl.load(row, zpv, zp, &a2), zpv);
                                        mla8(&mut acc_lo, &mut acc_hi, x, lanes::w_from(w));
                                    }
                                }
                            }
                        }
                    }
                    for (c, ((&lo_c, &hi_c), r)) in acc_lo
                        .iter()
                        .zip(acc_hi.iter())
                        .zip(rq.iter())
                        .enumerate()
                        .take(ncout)
                    {
                        let b = lanes::narrow(lanes::requant(lo_c, r), lanes::requant(hi_c, r));
                        let off = (c0 + c) * chan_len + obase + z0;
                        if let Some(dst) = out.get_mut(off..off + n) {
                            dst.copy_from_slice(b.get(..n).unwrap_or(&[]));
                        }
                    }
                    z0 += n;
                }
            }
        }
    }
    true
}

/// Table index that selects nothing (the lane keeps the zero point).
const TBX_NONE: u8 = 0xFF;

/// For a row of `n` (at most 16) values as a table: lane `j` of outputs `z0..z0 + 8` at tap
/// `k2` of axis `a` reads table byte `(z0 + j) * stride + k2 * dil - pad`, or nothing (the
/// zero point) in the padding.
fn table_indices(n: usize, z0: usize, k2: usize, a: &super::shapes::Axis) -> [u8; 8] {
    core::array::from_fn(|j| {
        let pc = (z0 + j) * a.stride + k2 * a.dil;
        if pc >= a.pad && pc - a.pad < n {
            (pc - a.pad) as u8
        } else {
            TBX_NONE
        }
    })
}

/// The row of `n` (at most 16) values at `start` as a 16-byte table: one load when 16 bytes
/// are there (the bytes past the row are never indexed), else a zero-point-padded copy.
#[inline(always)]
fn row_table(input: &[i8], start: usize, n: usize, zp: i8) -> lanes::T {
    match input.get(start..start + 16).and_then(|b| b.try_into().ok()) {
        Some(b) => lanes::ld16(b),
        None => {
            let mut b = [zp; 16];
            if let (Some(src), Some(dst)) = (input.get(start..start + n), b.get_mut(..n)) {
                dst.copy_from_slice(src);
            }
            lanes::ld16(&b)
        }
    }
}

/// `acc[c] += x * w[c]` for the 8 channels of a block.
#[inline(always)]
fn mla8(lo: &mut [lanes::A; NB], hi: &mut [lanes::A; NB], x: lanes::X, w: lanes::X) {
    let ([l0, l1, l2, l3, l4, l5, l6, l7], [h0, h1, h2, h3, h4, h5, h6, h7]) = (lo, hi);
    lanes::mla_lane::<0>(l0, h0, x, w);
    lanes::mla_lane::<1>(l1, h1, x, w);
    lanes::mla_lane::<2>(l2, h2, x, w);
    lanes::mla_lane::<3>(l3, h3, x, w);
    lanes::mla_lane::<4>(l4, h4, x, w);
    lanes::mla_lane::<5>(l5, h5, x, w);
    lanes::mla_lane::<6>(l6, h6, x, w);
    lanes::mla_lane::<7>(l7, h7, x, w);
}

/// How the 8 input values read by outputs `z0..z0 + 8` at one tap of the fastest axis are
/// loaded from a row (the zero point where the tap is in the padding or past the row).
///
/// Strides 1 and 2 take vector loads: inside the row one `ld1`/`ld2`; at a row end one load
/// of the row's first or last 8 (16) bytes and a `vext` that shifts the zero point in. The
/// per-lane gather remains for other strides and rows shorter than a vector. The plan depends
/// only on the row length, the chunk and the tap, so the kernel makes it once per chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Load {
    /// Every lane reads the padding.
    Zp,
    /// `stride` 1 or 2, all lanes inside the row from element `start`.
    Inside { start: usize },
    /// The first `m` lanes read the padding; then the row from element `e` (0, or 1 for
    /// stride 2).
    Left { m: usize, e: usize },
    /// From element `start = n - span + q` to the row's end, then the padding.
    Right { q: usize },
    /// Lane `j` reads padded column `first + j * stride` (any stride, short rows).
    Gather { first: usize },
}

impl Load {
    /// The plan for a row of `n` values, outputs `z0..z0 + 8`, tap `k2` of axis `a`.
    fn plan(n: usize, z0: usize, k2: usize, a: &super::shapes::Axis) -> Self {
        // Padded column of output z0; input column = that - pad (negative: `first < pad`).
        let first = z0 * a.stride + k2 * a.dil;
        let span = 8 * a.stride;
        let vector = (1..=2).contains(&a.stride) && n >= span;
        if first >= a.pad {
            let start = first - a.pad;
            if start >= n {
                Load::Zp
            } else if vector && start + span <= n {
                Load::Inside { start }
            } else if vector {
                Load::Right {
                    q: start - (n - span),
                }
            } else {
                Load::Gather { first }
            }
        } else {
            let before = a.pad - first;
            let m = before.div_ceil(a.stride.max(1));
            if m >= 8 {
                Load::Zp
            } else if vector {
                Load::Left {
                    m,
                    e: m * a.stride - before,
                }
            } else {
                Load::Gather { first }
            }
        }
    }

    /// Executes the plan on `row` (`zpv`: the zero point in every lane).
    #[inline(always)]
    fn load(self, row: &[i8], zpv: lanes::B, zp: i8, a: &super::shapes::Axis) -> lanes::B {
        let s2 = a.stride == 2;
        let pick = |b: &[i8], odd: bool| -> Option<lanes::B> {
            if s2 {
                let (even, od) = lanes::ld8x2(b.get(..16)?.try_into().ok()?);
                Some(if odd { od } else { even })
            } else {
                Some(lanes::ld8(b.get(..8)?.try_into().ok()?))
            }
        };
        let v = match self {
            Load::Zp => Some(zpv),
            Load::Inside { start } => row.get(start..).and_then(|b| pick(b, false)),
            Load::Left { m, e } => pick(row, e == 1).map(|v| lanes::ext(zpv, v, 8 - m)),
            Load::Right { q } => {
                let span = if s2 { 16 } else { 8 };
                row.len()
                    .checked_sub(span)
                    .and_then(|base| row.get(base..))
                    .and_then(|b| pick(b, s2 && q % 2 == 1))
                    .map(|v| lanes::ext(v, zpv, q / a.stride.max(1)))
            }
            Load::Gather { first } => Some(gather(row, first, a, zp)),
        };
        v.unwrap_or(zpv)
    }
}

/// The per-lane fallback of [`Load`]: lane `j` reads padded column `first + j * stride`.
fn gather(row: &[i8], first: usize, a: &super::shapes::Axis, zp: i8) -> lanes::B {
    let mut b = [zp; 8];
    for (j, v) in b.iter_mut().enumerate() {
        let pc = first + j * a.stride;
        if pc >= a.pad {
            if let Some(&x) = row.get(pc - a.pad) {
                *v = x;
            }
        }
    }
    lanes::ld8(&b)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::requant::quantize_multiplier;
    use super::super::testutil::{cases, too_big_for_miri, Rng};
    use super::*;
    use crate::config::{Dims2, Dims3};

    fn params(r: &mut Rng, cout: usize, per_out: usize) -> (Vec<i8>, Vec<i32>, Vec<i32>, Vec<i32>) {
        let mut w = vec![0i8; cout * per_out];
        r.fill_i8(&mut w, -128, 127);
        let bias = (0..cout).map(|_| r.i32_in(-1 << 20, 1 << 20)).collect();
        let (mut m, mut s) = (vec![], vec![]);
        for _ in 0..cout {
            let (mm, ss) = match r.below(6) {
                0 => (r.i32_in(0, i32::MAX), r.i32_in(-31, 31)),
                1 => quantize_multiplier(2f64.powf(r.f64_in(0.0, 20.0))).unwrap(),
                _ => quantize_multiplier(2f64.powf(r.f64_in(-18.0, -4.0))).unwrap(),
            };
            m.push(mm);
            s.push(ss);
        }
        (w, bias, m, s)
    }

    #[test]
    fn neon_conv_algorithm_matches_reference() {
        let mut r = Rng::new(0x5EED);
        let mut n = 0;
        while n < cases(150, 12) {
            let (cin, cout) = (r.usize_in(1, 20), r.usize_in(1, 20));
            let (k, s, pad, d) = (
                r.pick(&[1, 3, 3]),
                r.pick(&[1, 1, 2, 3]),
                r.usize_in(0, 2),
                r.pick(&[1, 2]),
            );
            let two_d = r.below(3) == 0;
            let (w, bias, mult, shift) =
                params(&mut r, cout, cin * k * k * if two_d { 1 } else { k });
            let zps = [-128, 127, r.i32_in(-128, 127)];
            let p = ConvI8 {
                weights: &w,
                bias: &bias,
                mult: &mult,
                shift: &shift,
                zp_in: r.pick(&zps),
                zp_out: r.pick(&zps),
                relu: r.below(2) == 0,
            };
            if two_d {
                let Ok(sh) = Conv2dShape::new(
                    cin,
                    cout,
                    Dims2 {
                        h: r.usize_in(1, 9),
                        w: r.usize_in(1, 40),
                    },
                    k,
                    s,
                    pad,
                    d,
                ) else {
                    continue;
                };
                if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                    continue;
                }
                let mut x = vec![0i8; sh.input_len()];
                r.fill_i8(&mut x, -128, 127);
                let (mut want, mut got) =
                    (vec![0i8; sh.output_len()], vec![0x55i8; sh.output_len()]);
                reference_i8::conv2d(&sh, &x, &p, &mut want).unwrap();
                assert!(conv(sh.geom(), &x, &p, &mut got));
                assert_eq!(got, want, "{sh:?}");
            } else {
                let dims = Dims3 {
                    x: r.usize_in(1, 5),
                    y: r.usize_in(1, 7),
                    z: r.usize_in(1, 30),
                };
                let Ok(sh) = Conv3dShape::new(cin, cout, dims, k, s, pad, d) else {
                    continue;
                };
                if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                    continue;
                }
                let mut x = vec![0i8; sh.input_len()];
                r.fill_i8(&mut x, -128, 127);
                let (mut want, mut got) =
                    (vec![0i8; sh.output_len()], vec![0x55i8; sh.output_len()]);
                reference_i8::conv3d(&sh, &x, &p, &mut want).unwrap();
                assert!(conv(sh.geom(), &x, &p, &mut got));
                assert_eq!(got, want, "{sh:?}");
                let mut via = vec![0i8; sh.output_len()];
                NEON.conv3d_i8(&sh, &x, &p, &mut via).unwrap();
                assert_eq!(via, want);
            }
            n += 1;
        }
    }

    /// Long rows (the 2D convs: the 32-byte window path and its row-end fallback), every
    /// stride, dilation and padding, bit for bit against the reference.
    #[test]
    fn neon_long_rows_match_reference() {
        let mut r = Rng::new(0x1A2B);
        let mut n = 0;
        while n < cases(80, 6) {
            let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 12));
            let (k, s, pad, d) = (
                r.pick(&[1, 3, 3]),
                r.usize_in(1, 3),
                r.usize_in(0, 2),
                r.pick(&[1, 2]),
            );
            let dims = Dims2 {
                h: r.usize_in(1, 4),
                w: r.usize_in(17, 120),
            };
            let Ok(sh) = Conv2dShape::new(cin, cout, dims, k, s, pad, d) else {
                continue;
            };
            if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                continue;
            }
            let (w, bias, mult, shift) = params(&mut r, cout, sh.weights_per_out());
            let p = ConvI8 {
                weights: &w,
                bias: &bias,
                mult: &mult,
                shift: &shift,
                zp_in: r.i32_in(-128, 127),
                zp_out: r.i32_in(-128, 127),
                relu: r.below(2) == 0,
            };
            let mut x = vec![0i8; sh.input_len()];
            r.fill_i8(&mut x, -128, 127);
            let (mut want, mut got) = (vec![0i8; sh.output_len()], vec![0x55i8; sh.output_len()]);
            reference_i8::conv2d(&sh, &x, &p, &mut want).unwrap();
            assert!(conv(sh.geom(), &x, &p, &mut got));
            assert_eq!(got, want, "{sh:?}");
            n += 1;
        }
    }

    /// The edge-aware vector row loads equal the per-lane gather for every row length, output
    /// chunk, tap, stride, padding and dilation the shapes allow (row ends included).
    #[test]
    fn vector_row_loads_equal_the_gather() {
        let row: Vec<i8> = (0..40).map(|i| i as i8 - 20).collect();
        let mut n_checked = 0;
        for n in 1..=40 {
            let row = &row[..n];
            for (k, s, pad, d) in [
                (3, 1, 1, 1),
                (3, 2, 1, 1),
                (3, 1, 2, 2),
                (3, 2, 0, 1),
                (3, 1, 0, 2),
            ]
            .into_iter()
            .chain((1..=3).flat_map(|s| (0..=2).map(move |p| (3, s, p, 1))))
            {
                let Ok(sh) = Conv3dShape::new(1, 1, Dims3 { x: 1, y: 1, z: n }, k, s, pad, d)
                else {
                    continue;
                };
                let a = sh.geom().ax[2];
                for z0 in (0..a.n_out).step_by(8) {
                    for k2 in 0..a.k {
                        let first = z0 * a.stride + k2 * a.dil;
                        let want = lanes::lanes8(gather(row, first, &a, 77));
                        let got = lanes::lanes8(Load::plan(n, z0, k2, &a).load(
                            row,
                            lanes::splat8(77),
                            77,
                            &a,
                        ));
                        assert_eq!(got, want, "n {n} k{k} s{s} p{pad} d{d} z0 {z0} k2 {k2}");
                        n_checked += 1;
                    }
                }
            }
        }
        assert!(n_checked > 500);
    }

    /// The upsample-add: the table path (large adds) and the small-add fallback equal the
    /// reference.
    #[test]
    #[cfg_attr(miri, ignore)] // 2^18 elements and a 2^16-entry table: minutes interpreted
    fn neon_add_upsampled_matches_reference() {
        let mut r = Rng::new(0xADD5);
        for (ch, fine) in [
            (8, Dims3 { x: 64, y: 64, z: 8 }),
            (3, Dims3 { x: 4, y: 6, z: 2 }),
        ] {
            let q = AddQuant::from_scales(0.05, -3, 0.08, 10, 0.1, -7).unwrap();
            let mut acc = vec![0i8; ch * fine.len()];
            r.fill_i8(&mut acc, -128, 127);
            let coarse = (fine.x / 2) * (fine.y / 2) * (fine.z / 2);
            let mut src = vec![0i8; ch * coarse];
            r.fill_i8(&mut src, -128, 127);
            let mut want = acc.clone();
            reference_i8::add_upsampled(ch, fine, &mut want, &src, &q).unwrap();
            NEON.add_upsampled_i8(ch, fine, &mut acc, &src, &q).unwrap();
            assert_eq!(acc, want, "{ch} x {fine:?}");
        }
        let mut bad = vec![0i8; 5];
        let q = AddQuant::from_scales(0.05, -3, 0.08, 10, 0.1, -7).unwrap();
        assert!(NEON
            .add_upsampled_i8(1, Dims3 { x: 2, y: 2, z: 2 }, &mut bad, &[0], &q)
            .is_err());
    }

    /// The row-window conv (FoV saving) on sparse inputs equals the full reference conv.
    #[test]
    fn neon_row_window_conv_matches_reference() {
        let mut r = Rng::new(0xF11E);
        let mut n = 0;
        while n < cases(150, 12) {
            let Some((sh, dims)) = r.window_conv(12, Dims3 { x: 6, y: 9, z: 20 }) else {
                continue;
            };
            let (cin, cout) = (sh.geom().cin, sh.geom().cout);
            let (w, bias, mult, shift) = params(&mut r, cout, sh.weights_per_out());
            let zp_in = r.i32_in(-128, 127);
            let p = ConvI8 {
                weights: &w,
                bias: &bias,
                mult: &mult,
                shift: &shift,
                zp_in,
                zp_out: r.i32_in(-128, 127),
                relu: r.below(2) == 0,
            };
            let (col, x) = r.column_volume(cin, dims, zp_in as i8, 3);
            let rows = RowWindow::active(&sh, &x, &p, &col).unwrap();
            let mut want = vec![0i8; sh.output_len()];
            reference_i8::conv3d(&sh, &x, &p, &mut want).unwrap();
            let mut got = vec![0x55i8; sh.output_len()];
            NEON.conv3d_i8_rows(&sh, &x, &p, &rows, &mut got).unwrap();
            assert_eq!(got, want, "{sh:?}");
            n += 1;
        }
    }

    /// The twin of `x86::tests::tiny_edge_shapes_match_reference`: small edge-case shapes (odd
    /// channel counts and 8 +- 1, dimensions of 1, kernel sizes 1 to 3 with every stride,
    /// dilation and padding the shape checks accept), bit for bit against the reference. On
    /// x86 hosts (and under Miri) this runs the lane emulation, on aarch64 the intrinsics.
    #[test]
    fn neon_tiny_edge_shapes_match_reference() {
        let mut r = Rng::new(0x7E57);
        // Miri interprets every instruction: a smaller sample of the same distribution, without
        // the cases above its MAC budget.
        let total = cases(600, 40);
        const CH: [usize; 10] = [1, 2, 3, 5, 7, 8, 9, 15, 16, 17];
        let dim = |r: &mut Rng, hi: usize| match r.below(3) {
            0 => 1,
            _ => r.usize_in(1, hi),
        };
        let (mut tested, mut simd) = (0, 0);
        for case in 0..total {
            let (cin, cout) = (r.pick(&CH), r.pick(&CH));
            let (k, s, pad, d) = (
                r.usize_in(1, 3),
                r.usize_in(1, 3),
                r.usize_in(0, 2),
                r.usize_in(1, 3),
            );
            let two_d = case % 3 == 0;
            let (w, bias, mult, shift) =
                params(&mut r, cout, cin * k * k * if two_d { 1 } else { k });
            let zps = [-128, 127, r.i32_in(-128, 127)];
            let p = ConvI8 {
                weights: &w,
                bias: &bias,
                mult: &mult,
                shift: &shift,
                zp_in: r.pick(&zps),
                zp_out: r.pick(&zps),
                relu: r.below(2) == 0,
            };
            let (geom, x, want) = if two_d {
                let dims = Dims2 {
                    h: dim(&mut r, 6),
                    w: dim(&mut r, 40),
                };
                let Ok(sh) = Conv2dShape::new(cin, cout, dims, k, s, pad, d) else {
                    continue;
                };
                if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                    continue;
                }
                let mut x = vec![0i8; sh.input_len()];
                r.fill_i8(&mut x, -128, 127);
                let mut want = vec![0i8; sh.output_len()];
                reference_i8::conv2d(&sh, &x, &p, &mut want).unwrap();
                let mut via = vec![0x55i8; sh.output_len()];
                conv2d_i8(&sh, &x, &p, &mut via).unwrap();
                assert_eq!(via, want, "case {case} {sh:?}");
                (*sh.geom(), x, want)
            } else {
                let dims = Dims3 {
                    x: dim(&mut r, 4),
                    y: dim(&mut r, 5),
                    z: dim(&mut r, 20),
                };
                let Ok(sh) = Conv3dShape::new(cin, cout, dims, k, s, pad, d) else {
                    continue;
                };
                if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                    continue;
                }
                let mut x = vec![0i8; sh.input_len()];
                r.fill_i8(&mut x, -128, 127);
                let mut want = vec![0i8; sh.output_len()];
                reference_i8::conv3d(&sh, &x, &p, &mut want).unwrap();
                let mut via = vec![0x55i8; sh.output_len()];
                conv3d_i8(&sh, &x, &p, &mut via).unwrap();
                assert_eq!(via, want, "case {case} {sh:?}");
                (*sh.geom(), x, want)
            };
            let mut got = vec![0x55i8; want.len()];
            if conv(&geom, &x, &p, &mut got) {
                assert_eq!(got, want, "case {case} {geom:?}");
                simd += 1;
            }
            tested += 1;
        }
        assert!(tested >= cases(301, 3), "only {tested} valid shapes");
        assert!(simd * 10 >= tested * 8, "NEON ran {simd} of {tested}");
    }

    #[test]
    fn neon_conv_errors_are_the_reference_errors() {
        let sh = Conv3dShape::new(2, 2, Dims3 { x: 3, y: 3, z: 3 }, 3, 1, 1, 1).unwrap();
        let x = vec![0i8; 54];
        let w = vec![1i8; 108];
        let ok = ConvI8 {
            weights: &w,
            bias: &[0, 0],
            mult: &[1 << 30, 1 << 30],
            shift: &[3, 3],
            zp_in: 0,
            zp_out: 0,
            relu: true,
        };
        for p in [
            ConvI8 { zp_in: 128, ..ok },
            ConvI8 {
                shift: &[3, 32],
                ..ok
            },
            ConvI8 { bias: &[0], ..ok },
        ] {
            let (mut a, mut b) = (vec![0i8; 54], vec![0i8; 54]);
            assert_eq!(
                conv3d_i8(&sh, &x, &p, &mut a),
                reference_i8::conv3d(&sh, &x, &p, &mut b)
            );
        }
        // A saturating bias falls back to the reference.
        let p = ConvI8 {
            bias: &[i32::MAX, i32::MIN],
            ..ok
        };
        let (mut a, mut b) = (vec![0i8; 54], vec![0i8; 54]);
        conv3d_i8(&sh, &x, &p, &mut a).unwrap();
        reference_i8::conv3d(&sh, &x, &p, &mut b).unwrap();
        assert_eq!(a, b);
    }
}
