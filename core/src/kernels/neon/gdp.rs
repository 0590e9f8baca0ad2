//! The per-voxel vector body of the int8 GDP ([`crate::gdp::gdp_int8`]) for 8 lateral
//! channels, bit-identical to its scalar loop.
//!
//! For one in-FoV voxel with a non-zero weight the 8 channels of each lateral map are
//! gathered with lane loads (channel planes apart), summed in i16 with the three zero points
//! subtracted (`|sum| <= 765`, exact), multiplied by the Q0.15 weight into i32 (`< 2^25`,
//! exact), requantized with the conv epilogue's gemmlowp sequence ([`lanes::requant`], the
//! same function as `requantize_i8` with lower clamp -128) and scattered to the 8 output
//! channel planes with lane stores.

use super::{lanes, Requant};

/// The constants of the vector body: the requantization and three times the lateral zero
/// point.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Gdp8 {
    rq: Requant,
    zp3: i16,
}

impl Gdp8 {
    /// For a validated multiplier / shift, output zero point and lateral zero point.
    pub(crate) fn new(mult: i32, shift: i32, out_zp: i32, lat_zp: i32) -> Gdp8 {
        Gdp8 {
            rq: Requant::new(mult, shift, out_zp, -128),
            // |lat_zp| <= 128 (validated): 3 * zp fits i16.
            zp3: (3 * lat_zp) as i16,
        }
    }

    /// Writes the 8 channels of voxel `v` (`out[ch * n + v]`) from the lateral cells at
    /// `off[s]` of each map (`lat[s][ch * plane[s] + off[s]]`) and weight `wq` (Q0.15, at most
    /// 32767). `false`, with nothing written, when an index is out of range (the caller then
    /// runs the scalar loop, which reports nothing either: the shapes were checked).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn voxel(
        &self,
        lat: [&[i8]; 3],
        plane: [usize; 3],
        off: [usize; 3],
        wq: u16,
        out: &mut [i8],
        n: usize,
        v: usize,
    ) -> bool {
        let (Some(a), Some(b), Some(c)) = (
            lanes::gather8(lat[0], off[0], plane[0]),
            lanes::gather8(lat[1], off[1], plane[1]),
            lanes::gather8(lat[2], off[2], plane[2]),
        ) else {
            return false;
        };
        let x = lanes::sum3(a, b, c, self.zp3);
        let (lo, hi) = lanes::mull_n(x, wq.min(32767) as i16);
        let q = lanes::narrow8(lanes::requant(lo, &self.rq), lanes::requant(hi, &self.rq));
        lanes::scatter8(out, v, n, q)
    }
}
