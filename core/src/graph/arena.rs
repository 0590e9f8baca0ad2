//! Carving disjoint typed views out of the engine's one arena, without `unsafe`.
//!
//! The memory plan (`crate::plan`) assigns every buffer a byte range; buffers that are live at
//! the same step never overlap. An operation borrows its inputs and outputs at once through
//! [`carve`], which checks disjointness and bounds and hands back `&mut [u8]` views in the
//! order asked; [`as_f32`] / [`as_i8`] (bytemuck) turn them into typed slices, checking
//! alignment (the plan aligns every buffer to 64 bytes inside a 64-aligned arena).

use core::ops::Range;

/// Why a view of the arena could not be made. These indicate a plan bug, never bad input; they
/// are still errors rather than panics so that no input can make the engine abort.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArenaError {
    /// A range ends past the arena.
    OutOfBounds,
    /// Two ranges asked for at once overlap.
    Overlap,
    /// A range is not aligned for its element type.
    Misaligned,
}

/// Splits `buf` into `N` disjoint mutable views, one per range, in the order of `ranges`.
pub fn carve<'b, const N: usize>(
    buf: &'b mut [u8],
    ranges: [Range<usize>; N],
) -> Result<[&'b mut [u8]; N], ArenaError> {
    // Order the requests by start, check they are disjoint and in bounds.
    let mut order = [0usize; N];
    for (i, o) in order.iter_mut().enumerate() {
        *o = i;
    }
    order.sort_unstable_by_key(|&i| ranges.get(i).map_or(0, |r| r.start));
    let mut end = 0usize;
    for &i in &order {
        let r = ranges.get(i).ok_or(ArenaError::OutOfBounds)?;
        if r.start > r.end || r.end > buf.len() {
            return Err(ArenaError::OutOfBounds);
        }
        if r.is_empty() {
            continue; // an empty view overlaps nothing
        }
        if r.start < end {
            return Err(ArenaError::Overlap);
        }
        end = r.end;
    }
    let mut out: [Option<&'b mut [u8]>; N] = [const { None }; N];
    let mut rest: &'b mut [u8] = buf;
    let mut base = 0usize;
    for &i in &order {
        let r = ranges.get(i).ok_or(ArenaError::OutOfBounds)?;
        if r.is_empty() {
            if let Some(slot) = out.get_mut(i) {
                *slot = Some(&mut []);
            }
            continue;
        }
        let (_, tail) = core::mem::take(&mut rest).split_at_mut(r.start - base);
        let (mine, tail) = tail.split_at_mut(r.end - r.start);
        if let Some(slot) = out.get_mut(i) {
            *slot = Some(mine);
        }
        rest = tail;
        base = r.end;
    }
    let mut err = false;
    let views = out.map(|o| match o {
        Some(v) => v,
        None => {
            err = true;
            &mut []
        }
    });
    if err {
        return Err(ArenaError::OutOfBounds);
    }
    Ok(views)
}

/// Views bytes as f32 (4-byte aligned, length a multiple of 4).
pub fn as_f32(b: &mut [u8]) -> Result<&mut [f32], ArenaError> {
    if b.is_empty() {
        return Ok(&mut []);
    }
    bytemuck::try_cast_slice_mut(b).map_err(|_| ArenaError::Misaligned)
}

/// Views bytes as i8.
pub fn as_i8(b: &mut [u8]) -> &mut [i8] {
    bytemuck::cast_slice_mut(b)
}

/// Views bytes as u16 (2-byte aligned).
pub fn as_u16(b: &mut [u8]) -> Result<&mut [u16], ArenaError> {
    if b.is_empty() {
        return Ok(&mut []);
    }
    bytemuck::try_cast_slice_mut(b).map_err(|_| ArenaError::Misaligned)
}

/// Views bytes as u32 (4-byte aligned).
pub fn as_u32(b: &mut [u8]) -> Result<&mut [u32], ArenaError> {
    if b.is_empty() {
        return Ok(&mut []);
    }
    bytemuck::try_cast_slice_mut(b).map_err(|_| ArenaError::Misaligned)
}

/// Returns the sub-slice of `arena` starting at the first 64-byte aligned address.
pub fn align64(arena: &mut [u8]) -> &mut [u8] {
    let off = arena.as_ptr().align_offset(64).min(arena.len());
    arena.get_mut(off..).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn carve_returns_views_in_request_order() {
        let mut b = [0u8; 32];
        let [x, y, z] = carve(&mut b, [20..24, 0..4, 8..16]).unwrap();
        x[0] = 1;
        y[0] = 2;
        z[0] = 3;
        assert_eq!(b[20], 1);
        assert_eq!(b[0], 2);
        assert_eq!(b[8], 3);
    }

    #[test]
    fn carve_rejects_overlap_and_out_of_bounds() {
        let mut b = [0u8; 32];
        assert_eq!(
            carve(&mut b, [0..8, 4..12]).err(),
            Some(ArenaError::Overlap)
        );
        assert_eq!(
            carve(&mut b, [0..8, 30..40]).err(),
            Some(ArenaError::OutOfBounds)
        );
        // Empty views never overlap, wherever they start.
        let [x, e] = carve(&mut b, [0..8, 4..4]).unwrap();
        assert_eq!((x.len(), e.len()), (8, 0));
    }
}
