//! The int8 GDP voxel loop for 8 lateral channels with NEON (the lane emulation in tests),
//! bit-identical to the scalar loop of [`super::gdp_int8_scalar`].
//!
//! For one in-FoV voxel with a non-zero weight the 8 channels of each lateral map are
//! gathered with lane loads (one channel plane apart), summed in i16 with the three zero
//! points subtracted (`|sum| <= 765`, exact), multiplied by the Q0.15 weight into i32
//! (`< 2^25`, exact), requantized with the conv epilogue's gemmlowp sequence
//! ([`lanes::requant_v`], the same function as `requantize_i8` with lower clamp -128) and
//! scattered to the 8 output channel planes with lane stores. Every constant is hoisted into
//! a register before the loop (the lane stores are assembly that may write memory: whatever
//! the loop kept in memory would be reloaded after each of them).

use super::{weight_q15, GdpError, GdpQuant, Shapes, NO_PIXEL};
use crate::kernels::neon::{lanes, Requant};

/// Channels of the vector loop.
pub(super) const C: usize = 8;

/// The voxel loop (`out` already filled with the output zero point, the shapes and `q`
/// checked, `sh.c == C`): same writes and same error as the scalar loop.
pub(super) fn run8(
    sh: &Shapes,
    q: &GdpQuant<'_>,
    lat: [&[i8]; 3],
    depth: &[u16],
    vox_pix: &[u32],
    vox_depth: &[u16],
    out: &mut [i8],
) -> Result<(), GdpError> {
    let rq = lanes::RequantV::new(&Requant::new(q.multiplier, q.shift, q.out_zp, -128));
    // |lat_zp| <= 128 (validated): 3 * zp fits i16.
    let zp3 = (3 * q.lat_zp) as i16;
    let n = sh.n_vox;
    let planes = [0, 1, 2].map(|s| lat[s].len() / C);
    // Per map: (h - 1, w - 1, log2 stride, w).
    let dims = sh
        .lat
        .map(|(h, w, s)| (h.saturating_sub(1), w.saturating_sub(1), s, w));
    let (img_w, img_len) = (sh.img_w.max(1), sh.img_len);
    for (v, (&p, &zv)) in vox_pix.iter().zip(vox_depth).enumerate() {
        if p == NO_PIXEL {
            continue;
        }
        let p = p as usize;
        if p >= img_len {
            return Err(GdpError::PixelOutOfRange { voxel: v });
        }
        let wq = weight_q15(q.lut, zv, depth.get(p).copied().unwrap_or(0));
        // A zero weight writes out_zp, already there (see the scalar loop).
        if wq == 0 {
            continue;
        }
        let (row, col) = (p / img_w, p % img_w);
        let off = dims.map(|(hm, wm, s, w)| (row >> s).min(hm) * w + (col >> s).min(wm));
        let (Some(a), Some(b), Some(c)) = (
            lanes::gather8(lat[0], off[0], planes[0]),
            lanes::gather8(lat[1], off[1], planes[1]),
            lanes::gather8(lat[2], off[2], planes[2]),
        ) else {
            // Unreachable (the shapes were checked): the scalar loop's reads of 0.
            super::voxel_scalar(q, lat, planes, off, wq, out, n, v);
            continue;
        };
        let x = lanes::sum3(a, b, c, zp3);
        let (lo, hi) = lanes::mull_n(x, wq.min(32767) as i16);
        let y = lanes::narrow8(
            lanes::requant_v::<true>(lo, &rq),
            lanes::requant_v::<true>(hi, &rq),
        );
        if !lanes::scatter8(out, v, n, y) {
            super::voxel_scalar(q, lat, planes, off, wq, out, n, v);
        }
    }
    Ok(())
}
