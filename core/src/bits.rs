//! Bit-packed voxel grids (`voxels/*.bin|invalid|occluded`): 1 bit per voxel, MSB first.
//!
//! Bit 7 (0x80) of byte 0 is voxel 0, bit 0 of byte 0 is voxel 7, bit 7 of byte 1 is voxel 8,
//! and so on in flat-index order. Padding bits of a last partial byte are written as 0 and
//! ignored on reading. Everything works on caller buffers.

/// Errors of the bit-packing helpers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BitsError {
    /// The packed buffer does not hold `ceil(voxels / 8)` bytes.
    BadLen {
        /// Required packed length in bytes.
        expected: usize,
        /// Length given.
        got: usize,
    },
}

/// Bytes needed to pack `voxels` bits.
pub const fn packed_len(voxels: usize) -> usize {
    voxels.div_ceil(8)
}

fn check(voxels: usize, packed: usize) -> Result<(), BitsError> {
    let expected = packed_len(voxels);
    if packed != expected {
        return Err(BitsError::BadLen {
            expected,
            got: packed,
        });
    }
    Ok(())
}

/// Packs one byte per voxel (0 = clear, nonzero = set) into bits, MSB first.
/// `dst.len()` must be `src.len().div_ceil(8)`.
pub fn pack(src: &[u8], dst: &mut [u8]) -> Result<(), BitsError> {
    check(src.len(), dst.len())?;
    for (byte, chunk) in dst.iter_mut().zip(src.chunks(8)) {
        let mut b = 0u8;
        for (j, &v) in chunk.iter().enumerate() {
            if v != 0 {
                b |= 0x80 >> j;
            }
        }
        *byte = b;
    }
    Ok(())
}

/// Unpacks bits (MSB first) into one byte per voxel, each 0 or 1.
/// `src.len()` must be `dst.len().div_ceil(8)`.
pub fn unpack(src: &[u8], dst: &mut [u8]) -> Result<(), BitsError> {
    check(dst.len(), src.len())?;
    for (&byte, chunk) in src.iter().zip(dst.chunks_mut(8)) {
        for (j, v) in chunk.iter_mut().enumerate() {
            *v = (byte >> (7 - j)) & 1;
        }
    }
    Ok(())
}

/// Bit `i` of a packed buffer (MSB first), or `None` when `i` is beyond the buffer.
pub fn get(bits: &[u8], i: usize) -> Option<bool> {
    let b = bits.get(i / 8)?;
    Some((b >> (7 - (i % 8))) & 1 == 1)
}

/// Sets or clears bit `i` of a packed buffer (MSB first); `None` when `i` is beyond the buffer.
pub fn set(bits: &mut [u8], i: usize, value: bool) -> Option<()> {
    let b = bits.get_mut(i / 8)?;
    let mask = 0x80u8 >> (i % 8);
    if value {
        *b |= mask;
    } else {
        *b &= !mask;
    }
    Some(())
}

/// Number of set bits among the first `voxels` bits (padding bits are not counted).
pub fn count_ones(bits: &[u8], voxels: usize) -> Result<usize, BitsError> {
    check(voxels, bits.len())?;
    let full = voxels / 8;
    let mut n: usize = bits
        .iter()
        .take(full)
        .map(|b| b.count_ones() as usize)
        .sum();
    let rem = voxels % 8;
    if rem != 0 {
        if let Some(&last) = bits.get(full) {
            let mask = !(0xFFu8 >> rem);
            n += (last & mask).count_ones() as usize;
        }
    }
    Ok(n)
}

#[cfg(test)]
// Tests fail by panicking; unwrap on known-good fixtures is the point there.
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn msb_first_order() {
        let mut src = [0u8; 16];
        src[0] = 1;
        src[9] = 7;
        src[15] = 255;
        let mut dst = [0u8; 2];
        pack(&src, &mut dst).unwrap();
        assert_eq!(dst, [0x80, 0x41]);
        assert_eq!(get(&dst, 0), Some(true));
        assert_eq!(get(&dst, 1), Some(false));
        assert_eq!(get(&dst, 9), Some(true));
        assert_eq!(get(&dst, 15), Some(true));
        assert_eq!(get(&dst, 16), None);
    }

    #[test]
    fn pack_unpack_round_trip_with_partial_byte() {
        let src: [u8; 21] = core::array::from_fn(|i| ((i * 7 + 3) % 5 == 0) as u8 * (i as u8 + 1));
        let mut packed = [0u8; 3];
        pack(&src, &mut packed).unwrap();
        assert_eq!(packed[2] & 0x07, 0, "padding bits are zero");
        let mut back = [9u8; 21];
        unpack(&packed, &mut back).unwrap();
        for i in 0..21 {
            assert_eq!(back[i], (src[i] != 0) as u8, "voxel {i}");
            assert_eq!(get(&packed, i), Some(src[i] != 0));
        }
        let ones = src.iter().filter(|&&v| v != 0).count();
        assert_eq!(count_ones(&packed, 21), Ok(ones));
        // Padding bits set in the input are ignored by count_ones.
        packed[2] |= 0x07;
        assert_eq!(count_ones(&packed, 21), Ok(ones));
    }

    #[test]
    fn wrong_lengths_are_errors() {
        assert_eq!(
            pack(&[0; 9], &mut [0; 1]),
            Err(BitsError::BadLen {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            pack(&[0; 8], &mut [0; 2]),
            Err(BitsError::BadLen {
                expected: 1,
                got: 2
            })
        );
        assert_eq!(
            unpack(&[0; 1], &mut [0; 9]),
            Err(BitsError::BadLen {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            count_ones(&[0; 1], 9),
            Err(BitsError::BadLen {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(pack(&[], &mut []), Ok(()));
    }

    #[test]
    fn set_bits() {
        let mut b = [0u8; 2];
        set(&mut b, 3, true).unwrap();
        set(&mut b, 15, true).unwrap();
        assert_eq!(b, [0x10, 0x01]);
        set(&mut b, 3, false).unwrap();
        assert_eq!(b, [0x00, 0x01]);
        assert_eq!(set(&mut b, 16, true), None);
    }
}
