//! Nearest-neighbour x2 upsampling of `[c][x][y][z]` volumes, and the row walker of the fused
//! "upsample + add" kernels.
//!
//! The fine grid of size `fine` maps voxel `(x, y, z)` to coarse voxel `(x/2, y/2, z/2)`; the
//! coarse grid is [`coarse_dims`]`(fine)` = `ceil(fine / 2)` per axis, so odd fine sizes work.

use super::direct::{nz, sub};
use super::{check_len, Buffer, KernelError};
use crate::config::Dims3;

/// The coarse grid that upsamples to `fine`: `ceil(fine / 2)` along each axis.
pub const fn coarse_dims(fine: Dims3) -> Dims3 {
    Dims3 {
        x: fine.x.div_ceil(2),
        y: fine.y.div_ceil(2),
        z: fine.z.div_ceil(2),
    }
}

/// Checks that `fine_len` is `channels` volumes of size `fine` (reported as `fine_buf`) and
/// `coarse_len` as many of [`coarse_dims`]`(fine)` (reported as `coarse_buf`).
pub(crate) fn check_up(
    channels: usize,
    fine: Dims3,
    (fine_buf, fine_len): (Buffer, usize),
    (coarse_buf, coarse_len): (Buffer, usize),
) -> Result<(), KernelError> {
    let n = |d: Dims3| -> Option<usize> {
        d.x.checked_mul(d.y)?
            .checked_mul(d.z)?
            .checked_mul(channels)
    };
    let fine_n = n(fine).ok_or(KernelError::BadShape)?;
    let coarse_n = n(coarse_dims(fine)).ok_or(KernelError::BadShape)?;
    if fine_n == 0 {
        return Err(KernelError::BadShape);
    }
    check_len(fine_buf, fine_n, fine_len)?;
    check_len(coarse_buf, coarse_n, coarse_len)
}

/// Calls `f(fine[c][x][y][z], coarse[c][x/2][y/2][z/2])` for every fine voxel (lengths checked
/// by [`check_up`]).
#[inline(always)]
pub(crate) fn for_each_up_pair<A, S: Copy>(
    fine: Dims3,
    acc: &mut [A],
    src: &[S],
    mut f: impl FnMut(&mut A, S),
) {
    let c = coarse_dims(fine);
    let (fine_vox, coarse_vox) = (fine.len(), c.len());
    if fine_vox == 0 || coarse_vox == 0 {
        return;
    }
    for (a_c, s_c) in acc
        .chunks_exact_mut(nz(fine_vox))
        .zip(src.chunks_exact(nz(coarse_vox)))
    {
        for (x, a_x) in a_c.chunks_exact_mut(nz(fine.y * fine.z)).enumerate() {
            let s_x = sub(s_c, (x / 2) * c.y * c.z, c.y * c.z);
            for (y, a_row) in a_x.chunks_exact_mut(nz(fine.z)).enumerate() {
                let s_row = sub(s_x, (y / 2) * c.z, c.z);
                for (pair, &s) in a_row.chunks_mut(2).zip(s_row) {
                    for a in pair {
                        f(a, s);
                    }
                }
            }
        }
    }
}

/// Nearest x2 upsample: `out[c][x][y][z] = input[c][x/2][y/2][z/2]`, `out` of size `fine`,
/// `input` of size [`coarse_dims`]`(fine)`. Works for any element type (activations of either
/// precision, u8 labels for the 1:1 output).
///
/// Errors: [`KernelError::Len`] (`Output` for `out`, `Input` for `input`),
/// [`KernelError::BadShape`] for an empty or overflowing size.
pub fn upsample2x_3d<T: Copy>(
    channels: usize,
    fine: Dims3,
    input: &[T],
    out: &mut [T],
) -> Result<(), KernelError> {
    check_up(
        channels,
        fine,
        (Buffer::Output, out.len()),
        (Buffer::Input, input.len()),
    )?;
    let c = coarse_dims(fine);
    let (fine_vox, coarse_vox) = (fine.len(), c.len());
    for (o_c, i_c) in out
        .chunks_exact_mut(nz(fine_vox))
        .zip(input.chunks_exact(nz(coarse_vox)))
    {
        for (x, o_x) in o_c.chunks_exact_mut(nz(fine.y * fine.z)).enumerate() {
            let i_x = sub(i_c, (x / 2) * c.y * c.z, c.y * c.z);
            for (y, o_row) in o_x.chunks_exact_mut(nz(fine.z)).enumerate() {
                let i_row = sub(i_x, (y / 2) * c.z, c.z);
                for (pair, &v) in o_row.chunks_mut(2).zip(i_row) {
                    pair.fill(v);
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn upsample_matches_naive_on_odd_sizes() {
        for (fx, fy, fz) in [(1, 1, 1), (2, 2, 2), (3, 5, 7), (4, 1, 6), (6, 4, 2)] {
            let fine = Dims3 {
                x: fx,
                y: fy,
                z: fz,
            };
            let c = coarse_dims(fine);
            let ch = 3;
            let input: Vec<u16> = (0..ch * c.len()).map(|i| i as u16).collect();
            let mut out = vec![0u16; ch * fine.len()];
            upsample2x_3d(ch, fine, &input, &mut out).unwrap();
            for k in 0..ch {
                for x in 0..fx {
                    for y in 0..fy {
                        for z in 0..fz {
                            let o = out[((k * fx + x) * fy + y) * fz + z];
                            let i = input[((k * c.x + x / 2) * c.y + y / 2) * c.z + z / 2];
                            assert_eq!(o, i);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn upsample_rejects_wrong_lengths() {
        let fine = Dims3 { x: 4, y: 4, z: 4 };
        let input = [0u8; 2 * 8];
        let mut out = [0u8; 2 * 64];
        assert_eq!(
            upsample2x_3d(2, fine, &input[..15], &mut out),
            Err(KernelError::Len {
                buffer: Buffer::Input,
                expected: 16,
                got: 15
            })
        );
        assert_eq!(
            upsample2x_3d(2, fine, &input, &mut out[..100]),
            Err(KernelError::Len {
                buffer: Buffer::Output,
                expected: 128,
                got: 100
            })
        );
        assert_eq!(
            upsample2x_3d(0, fine, &input[..0], &mut out[..0]),
            Err(KernelError::BadShape)
        );
    }
}
