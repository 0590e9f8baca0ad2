//! The argument checks of the int8 kernels, in one place: the reference kernels
//! ([`super::reference_i8`]) and every optimized twin (x86, NEON) run exactly these, in the
//! same order, before any arithmetic, so every implementation reports the same
//! [`KernelError`] for the same bad call (`docs/kernels.md`).

use super::requant::{check_multiplier, check_zero_point, AddQuant};
use super::rows::RowWindow;
use super::shapes::{FusionShape, Geom, PointwiseShape};
use super::upsample::check_up;
use super::{check_len, Buffer, ConvI8, FusionInput, KernelError, MAX_I8_TAPS, OUTSIDE};
use crate::config::Dims3;

/// The per-channel parameters of an int8 conv with `cout` outputs and `taps` taps per output
/// (the weights are checked by the caller): tap count, bias / multiplier / shift lengths,
/// zero points, then every `(multiplier, shift)` pair.
pub(crate) fn check_params(p: &ConvI8<'_>, cout: usize, taps: usize) -> Result<(), KernelError> {
    if taps > MAX_I8_TAPS {
        return Err(KernelError::TooManyTaps);
    }
    check_len(Buffer::Bias, cout, p.bias.len())?;
    check_len(Buffer::Multipliers, cout, p.mult.len())?;
    check_len(Buffer::Shifts, cout, p.shift.len())?;
    check_zero_point(p.zp_in)?;
    check_zero_point(p.zp_out)?;
    p.mult
        .iter()
        .zip(p.shift)
        .try_for_each(|(&m, &s)| check_multiplier(m, s))
}

/// The checks of an int8 2D or 3D conv over geometry `g`: input, weights, output, then
/// [`check_params`].
pub(crate) fn check_conv(
    g: &Geom,
    input: &[i8],
    p: &ConvI8<'_>,
    out: &[i8],
) -> Result<(), KernelError> {
    check_len(Buffer::Input, g.cin * g.in_vox(), input.len())?;
    check_len(Buffer::Weights, g.cout * g.cin * g.kk(), p.weights.len())?;
    check_len(Buffer::Output, g.cout * g.out_vox(), out.len())?;
    check_params(p, g.cout, g.cin * g.kk())
}

/// [`check_conv`], then the row window (made for this output size).
pub(crate) fn check_conv_rows(
    g: &Geom,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: &RowWindow,
    out: &[i8],
) -> Result<(), KernelError> {
    check_conv(g, input, p, out)?;
    rows.check(g)
}

/// The slice checks of a fusion conv (f32 and int8): first input, weights, output, then the
/// second input (dense, broadcast or gathered; every gather-map entry a source voxel or
/// [`OUTSIDE`]).
pub(crate) fn check_fusion<T>(
    shape: &FusionShape,
    a_len: usize,
    b: &FusionInput<'_, T>,
    w_len: usize,
    out_len: usize,
) -> Result<(), KernelError> {
    let (ca, cb, vox) = (shape.ca(), shape.cb(), shape.voxels());
    check_len(Buffer::Input, ca * vox, a_len)?;
    check_len(Buffer::Weights, shape.weight_len(), w_len)?;
    check_len(Buffer::Output, shape.cout() * vox, out_len)?;
    match b {
        FusionInput::Dense(t) => check_len(Buffer::SecondInput, cb * vox, t.len()),
        FusionInput::Broadcast(v) => check_len(Buffer::SecondInput, cb, v.len()),
        FusionInput::Gather { src, map } => {
            check_len(Buffer::SecondInput, cb * vox, src.len())?;
            check_len(Buffer::GatherMap, vox, map.len())?;
            match map.iter().position(|&i| i != OUTSIDE && i as usize >= vox) {
                Some(voxel) => Err(KernelError::GatherIndex { voxel }),
                None => Ok(()),
            }
        }
    }
}

/// The checks of an int8 fusion conv: [`check_fusion`], then [`check_params`].
pub(crate) fn check_fusion_i8(
    shape: &FusionShape,
    a: &[i8],
    b: &FusionInput<'_, i8>,
    p: &ConvI8<'_>,
    out: &[i8],
) -> Result<(), KernelError> {
    check_fusion(shape, a.len(), b, p.weights.len(), out.len())?;
    check_params(p, shape.cout(), shape.ca() + shape.cb())
}

/// The checks of an int8 class conv: at most 256 classes, input, weights, then
/// [`check_params`].
pub(crate) fn check_class(
    shape: &PointwiseShape,
    input: &[i8],
    p: &ConvI8<'_>,
) -> Result<(), KernelError> {
    if shape.cout() > 256 {
        return Err(KernelError::TooManyClasses);
    }
    check_len(Buffer::Input, shape.cin() * shape.voxels(), input.len())?;
    check_len(Buffer::Weights, shape.cout() * shape.cin(), p.weights.len())?;
    check_params(p, shape.cout(), shape.cin())
}

/// The checks of an int8 class conv + argmax: [`check_class`], then the labels.
pub(crate) fn check_argmax(
    shape: &PointwiseShape,
    input: &[i8],
    p: &ConvI8<'_>,
    labels: &[u8],
) -> Result<(), KernelError> {
    check_class(shape, input, p)?;
    check_len(Buffer::Labels, shape.voxels(), labels.len())
}

/// The length checks of an upsample-add of either precision: `acc_len` (`Output`) is
/// `channels` volumes of size `fine`, `src_len` (`SecondInput`) as many of the coarse size.
pub(crate) fn check_add_lens(
    channels: usize,
    fine: Dims3,
    acc_len: usize,
    src_len: usize,
) -> Result<(), KernelError> {
    let (acc, src) = ((Buffer::Output, acc_len), (Buffer::SecondInput, src_len));
    check_up(channels, fine, acc, src)
}

/// The checks of an int8 upsample-add: the fine and coarse lengths ([`check_add_lens`]), then
/// [`AddQuant::validate`].
pub(crate) fn check_add(
    channels: usize,
    fine: Dims3,
    acc: &[i8],
    src: &[i8],
    q: &AddQuant,
) -> Result<(), KernelError> {
    check_add_lens(channels, fine, acc.len(), src.len())?;
    q.validate()
}
