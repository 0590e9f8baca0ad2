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
use super::rows::{fill_outside, RowWindow};
use super::shapes::{Conv2dShape, Conv3dShape, ConvCall, Geom, TapTable};
pub(crate) use super::simd::{lower_clamp, Requant};
use super::{reference_i8, ConvI8, KernelError, Kernels, MAX_K};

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
    if conv_rows(&ConvCall { g, input, p, rows }, out) {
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

    crate::kernel_methods! {
        fn gdp_int8(&self, cfg, q, lat, depth, vox_pix, vox_depth, out) {
            crate::gdp::gdp_int8_neon(cfg, q, lat, depth, vox_pix, vox_depth, out)
        }

        fn warp_map(&self, x, out) {
            crate::warp::warp_map_neon(x, out)
        }

        fn conv2d_i8(&self, shape, input, p, out) {
            conv2d_i8(shape, input, p, out)
        }

        fn conv3d_i8(&self, shape, input, p, out) {
            conv3d_i8(shape, input, p, out)
        }

        fn conv3d_i8_rows(&self, shape, input, p, rows, out) {
            conv3d_i8_rows(shape, input, p, rows, out)
        }

        fn add_upsampled_i8(&self, channels, fine, acc, src, q) {
            check_add(channels, fine, acc, src, q)?;
            // Rows of a multiple of 8 (the L1 and L2 adds of SLCF-S): 8 voxels per vector;
            // other large adds: one table lookup per element.
            if add::add_upsampled(fine, acc, src, q) || add_lut::add_if_large(fine, acc, src, q)
            {
                Ok(())
            } else {
                reference_i8::add_upsampled(channels, fine, acc, src, q)
            }
        }

        fn fusion1x1_i8(&self, shape, a, b, p, out) {
            fusion::fusion1x1(shape, a, b, p, out)
        }

        fn class_argmax_i8(&self, shape, input, p, labels) {
            class::class_argmax(shape, input, p, labels)
        }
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
    let rows = &ALL_ROWS;
    conv_rows(&ConvCall { g, input, p, rows }, out)
}

/// [`conv`] computing only the output rows of `rows` (the others are left as they are).
pub(crate) fn conv_rows(c: &ConvCall<'_>, out: &mut [i8]) -> bool {
    let ConvCall { g, input, p, rows } = *c;
    if chans::fits(g) && chans::conv_chans(c, out) {
        return true;
    }
    if pairs::fits(g) {
        return pairs::conv_pairs(c, out);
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
                    for (c, b) in requantized(&acc_lo, &acc_hi, &rq, ncout) {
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

/// The int8 outputs of the first `ncout` channels of a block of 8 outputs: `(c, bytes)`, channel
/// `c`'s two accumulator halves requantized with `rq[c]` and narrowed.
#[inline(always)]
fn requantized<'a>(
    acc_lo: &'a [lanes::A; NB],
    acc_hi: &'a [lanes::A; NB],
    rq: &'a [Requant; NB],
    ncout: usize,
) -> impl Iterator<Item = (usize, [i8; 8])> + 'a {
    acc_lo
        .iter()
        .zip(acc_hi)
        .zip(rq)
        .map(|((&lo, &hi), r)| lanes::narrow(lanes::requant(lo, r), lanes::requant(hi, r)))
        .enumerate()
        .take(ncout)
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
mod tests;
