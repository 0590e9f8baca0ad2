//! Flavor-independent pieces of the SIMD int8 kernels: the argument checks (identical to the
//! reference kernels', in the same order, so both report the same error), the per-channel
//! requantization constants, and the channel sources of the per-voxel kernels.

use super::super::requant::{check_multiplier, check_zero_point};
use super::super::shapes::Geom;
use super::super::{check_len, Buffer, ConvI8, FusionInput, KernelError, MAX_I8_TAPS, OUTSIDE};

/// The per-channel parameter checks of `reference_i8` (same order, same errors).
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

/// The checks of `reference_i8::conv3d` / `conv2d`.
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

/// Requantization constants of one output channel, as 32-bit scalars the kernels broadcast:
/// `q = clamp(mbqm(acc, mult, shift) + zp, lo, 127)` with `shift` split into a right shift
/// and a (saturating) left shift, one of them 0.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C)]
pub(crate) struct Requant {
    /// Q31 multiplier.
    pub mult: i32,
    /// Right shift `max(shift, 0)` (0..=31).
    pub right: i32,
    /// Left shift `max(-shift, 0)` (0..=31).
    pub left: i32,
    /// `i32::MAX >> left`: larger accumulators saturate on the left shift.
    pub hi_lim: i32,
    /// `i32::MIN >> left`.
    pub lo_lim: i32,
    /// `2^right - 1`.
    pub mask: i32,
    /// `mask >> 1`.
    pub half: i32,
    /// `lo - zp` (lower clamp before adding the zero point).
    pub lo_mz: i32,
    /// `127 - zp`.
    pub hi_mz: i32,
    /// Output zero point.
    pub zp: i32,
}

impl Requant {
    /// The constants of channel `(mult, shift)` (validated) for output zero point `zp` and
    /// lower clamp `lo`.
    pub fn new(mult: i32, shift: i32, zp: i32, lo: i32) -> Self {
        let right = shift.clamp(0, 31);
        let left = (-shift).clamp(0, 31);
        let mask = ((1i64 << right) - 1) as i32;
        Requant {
            mult,
            right,
            left,
            hi_lim: i32::MAX >> left,
            lo_lim: i32::MIN >> left,
            mask,
            half: mask >> 1,
            lo_mz: lo - zp,
            hi_mz: 127 - zp,
            zp,
        }
    }
}

/// One input channel of a per-voxel kernel.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Chan<'a> {
    /// A dense row of `voxels` values.
    Dense(&'a [i8]),
    /// `src[map[v]]`, or the zero point where `map[v] == OUTSIDE` (a real zero).
    Gather(&'a [i8], &'a [u32]),
    /// One value for every voxel.
    Const(i8),
    /// No such channel (beyond `cin`; its weights are 0).
    None,
}

/// The input channels of a per-voxel kernel: `a` (`ca` dense channels) followed by the
/// second input of a fusion conv.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Channels<'a> {
    /// First input, `[ca][voxels]`.
    pub a: &'a [i8],
    /// Its channel count.
    pub ca: usize,
    /// Second input (`cb` channels), if any.
    pub b: Option<FusionInput<'a, i8>>,
    /// Its channel count.
    pub cb: usize,
    /// Voxels per channel.
    pub voxels: usize,
}

impl<'a> Channels<'a> {
    /// Channel `c` of the concatenation.
    pub fn chan(&self, c: usize) -> Chan<'a> {
        let v = self.voxels;
        if c < self.ca {
            return self
                .a
                .get(c * v..(c + 1) * v)
                .map_or(Chan::None, Chan::Dense);
        }
        let j = c - self.ca;
        if j >= self.cb {
            return Chan::None;
        }
        match self.b {
            Some(FusionInput::Dense(t)) => t.get(j * v..(j + 1) * v).map_or(Chan::None, Chan::Dense),
            Some(FusionInput::Gather { src, map }) => src
                .get(j * v..(j + 1) * v)
                .map_or(Chan::None, |s| Chan::Gather(s, map)),
            Some(FusionInput::Broadcast(vals)) => vals.get(j).map_or(Chan::None, |&x| Chan::Const(x)),
            None => Chan::None,
        }
    }

    /// Total channels.
    pub fn cin(&self) -> usize {
        self.ca + self.cb
    }
}

/// Fills `row` with voxels `v0..v0 + row.len()` of a non-dense channel (`zp` for padding and
/// [`OUTSIDE`]). Contiguous runs of the gather map are copied as slices.
pub(crate) fn fill_row(ch: Chan<'_>, v0: usize, zp: i8, row: &mut [i8]) {
    match ch {
        Chan::Dense(s) => {
            let n = row.len();
            match s.get(v0..v0 + n) {
                Some(src) => row.copy_from_slice(src),
                None => row.fill(zp),
            }
        }
        Chan::Gather(src, map) => {
            let map = map.get(v0..v0 + row.len()).unwrap_or(&[]);
            for (r, &i) in row.iter_mut().zip(map) {
                *r = if i == OUTSIDE {
                    zp
                } else {
                    src.get(i as usize).copied().unwrap_or(zp)
                };
            }
        }
        Chan::Const(x) => row.fill(x),
        Chan::None => row.fill(zp),
    }
}

/// The valid-taps-free lower clamp: -128, or `zp_out` with ReLU.
pub(crate) fn lower_clamp(p: &ConvI8<'_>) -> i32 {
    if p.relu {
        p.zp_out
    } else {
        -128
    }
}
