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
            Some(FusionInput::Dense(t)) => {
                t.get(j * v..(j + 1) * v).map_or(Chan::None, Chan::Dense)
            }
            Some(FusionInput::Gather { src, map }) => src
                .get(j * v..(j + 1) * v)
                .map_or(Chan::None, |s| Chan::Gather(s, map)),
            Some(FusionInput::Broadcast(vals)) => {
                vals.get(j).map_or(Chan::None, |&x| Chan::Const(x))
            }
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
            let mut runs = Runs::new();
            runs.scan(map.get(v0..v0 + row.len()).unwrap_or(&[]));
            runs.fill(src, zp, row);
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

/// Most runs of a gather-map chunk.
pub(crate) const MAX_RUNS: usize = 128;

/// A gather-map chunk as runs of consecutive source voxels (or of [`OUTSIDE`]): a warp maps
/// rows of voxels to rows, so one scan of the map serves every channel with slice copies.
#[derive(Clone, Debug)]
pub(crate) struct Runs {
    /// `(first output voxel, length, first source voxel or OUTSIDE)`.
    runs: [(u32, u32, u32); MAX_RUNS],
    n: usize,
    /// Voxels covered.
    len: usize,
}

impl Runs {
    /// No runs.
    pub fn new() -> Self {
        Runs {
            runs: [(0, 0, 0); MAX_RUNS],
            n: 0,
            len: 0,
        }
    }

    /// Splits `map` (at most [`MAX_RUNS`] entries) into runs.
    pub fn scan(&mut self, map: &[u32]) {
        self.n = 0;
        self.len = map.len().min(MAX_RUNS);
        let mut v = 0;
        while v < self.len {
            let first = map.get(v).copied().unwrap_or(OUTSIDE);
            let mut len = 1;
            while v + len < self.len {
                let expect = if first == OUTSIDE {
                    OUTSIDE
                } else {
                    first.wrapping_add(len as u32)
                };
                if map.get(v + len) != Some(&expect) {
                    break;
                }
                len += 1;
            }
            if let Some(r) = self.runs.get_mut(self.n) {
                *r = (v as u32, len as u32, first);
                self.n += 1;
            }
            v += len;
        }
    }

    /// The runs: `(first output voxel, length, first source voxel or OUTSIDE)`.
    pub fn iter(&self) -> impl Iterator<Item = (usize, usize, u32)> + '_ {
        self.runs
            .get(..self.n)
            .unwrap_or(&[])
            .iter()
            .map(|&(s, l, f)| (s as usize, l as usize, f))
    }

    /// `row[v] = src[map[v]]` (or `zp` for OUTSIDE / out of range) from the scanned runs.
    pub fn fill(&self, src: &[i8], zp: i8, row: &mut [i8]) {
        for &(start, len, first) in self.runs.get(..self.n).unwrap_or(&[]) {
            let (start, len) = (start as usize, len as usize);
            let Some(dst) = row.get_mut(start..start + len) else {
                continue;
            };
            let s = first as usize;
            match src.get(s..s.saturating_add(len)) {
                Some(from) if first != OUTSIDE => dst.copy_from_slice(from),
                _ => {
                    for (k, d) in dst.iter_mut().enumerate() {
                        *d = if first == OUTSIDE {
                            zp
                        } else {
                            src.get(s + k).copied().unwrap_or(zp)
                        };
                    }
                }
            }
        }
    }
}
