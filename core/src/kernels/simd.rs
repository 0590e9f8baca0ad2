//! What the SIMD int8 kernels of every instruction set (x86 AVX2 / AVX-512 VNNI, aarch64
//! NEON) share: the per-channel requantization constants their vector requantizations
//! broadcast, split the way gemmlowp's vector code needs them (`docs/kernels.md`).

use super::ConvI8;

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

/// The valid-taps-free lower clamp: -128, or `zp_out` with ReLU.
pub(crate) fn lower_clamp(p: &ConvI8<'_>) -> i32 {
    if p.relu {
        p.zp_out
    } else {
        -128
    }
}
