//! Copying input rows into the row cache in channel-interleaved order (`[z][ci]`, z padded
//! with the zero point): whole padded rows by the `lanes` transposes, windows of long rows by
//! 8 x 8 byte transposes.

use super::*;

/// Copies input row `(ix, iy)` (all channels) into `row` as `[pad + z][ci]`, the z padding
/// (and anything past the row) the zero point: 8 channels x 8 values at a time by an 8x8 byte
/// transpose, a remainder of z by bytes.
pub(super) fn interleave(
    input: &[i8],
    g: &Geom,
    ix: usize,
    iy: usize,
    window: (isize, usize),
    zp: i8,
    row: &mut [i8],
) {
    let [a0, a1, a2] = g.ax;
    let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
    let (cin, pad) = (g.cin, a2.pad);
    // The SLCF-S rows (16 values of 8 channels, 8 of 16, 4 of 32) as the whole padded row: fixed sizes,
    // no index checks; everything else (and the unreachable fallback) by the window copy.
    if window == (-(pad as isize), n2 + 2 * pad) && matches!((n2, cin), (16, 8) | (8, 16) | (4, 32))
    {
        let (plane, base) = (n0 * n1 * n2, (ix * n1 + iy) * n2);
        let at = (plane, base, pad);
        let done = match (n2, cin) {
            (16, 8) => interleave_fixed(input, at, zp, row, lanes::interleave8x16),
            (4, 32) => interleave_fixed(input, at, zp, row, lanes::interleave32x4),
            _ => interleave_fixed(input, at, zp, row, lanes::interleave16x8),
        };
        if done {
            return;
        }
    }
    interleave_window(input, g, ix, iy, window, zp, row);
}

/// [`interleave`] of the input z window `from..from + nvox` (a tile of a long row): slot voxel
/// `j` holds input z `from + j`, the zero point outside the row; 8 voxels of 8 channels at a
/// time by the transpose where all 8 are inside the row, the ends by bytes.
fn interleave_window(
    input: &[i8],
    g: &Geom,
    ix: usize,
    iy: usize,
    (from, nvox): (isize, usize),
    zp: i8,
    row: &mut [i8],
) {
    let [a0, a1, a2] = g.ax;
    let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
    let cin = g.cin;
    let plane = n0 * n1 * n2;
    let base = (ix * n1 + iy) * n2;
    // Slot voxels whose input z is inside the row.
    let j_lo = usize::try_from(-from).unwrap_or(0).min(nvox);
    let j_hi = usize::try_from(n2 as isize - from).unwrap_or(0).min(nvox);
    let iz = |j: usize| (from + j as isize) as usize; // j in j_lo..j_hi: 0 <= iz < n2
                                                      // The voxels outside the row are the zero point (every byte inside is written below).
    for r in [0..j_lo * cin, j_hi.max(j_lo) * cin..nvox * cin] {
        if let Some(d) = row.get_mut(r) {
            d.fill(zp);
        }
    }
    // 16 channels (c1): 8 voxels at a time by one [`lanes::interleave16x8`].
    let mut j0 = j_lo;
    while cin == 16 && j0 + 8 <= j_hi {
        let at = base + iz(j0);
        let last = plane.checked_mul(15).and_then(|x| x.checked_add(at + 8));
        let dst = row
            .get_mut(j0 * 16..(j0 + 8) * 16)
            .and_then(|d| <&mut [[i8; 16]; 8]>::try_from(d.as_chunks_mut::<16>().0).ok());
        match (last, dst) {
            (Some(l), Some(dst)) if l <= input.len() => {
                // SAFETY: `at + c * plane + 8 <= input.len()` for every `c < 16` (checked).
                unsafe { lanes::interleave16x8(input.as_ptr().wrapping_add(at), plane, dst) };
            }
            _ => break,
        }
        j0 += 8;
    }
    for c8 in (0..cin).step_by(8) {
        let mut j = j0;
        while j + 8 <= j_hi {
            let mut v = [lanes::splat8(zp); 8];
            for (c, vc) in v.iter_mut().enumerate() {
                let at = (c8 + c) * plane + base + iz(j);
                if let Some(s) = input.get(at..at + 8).and_then(|s| s.try_into().ok()) {
                    *vc = lanes::ld8(s);
                }
            }
            for (z, vz) in transpose8(v).into_iter().enumerate() {
                let at = (j + z) * cin + c8;
                if let Some(d) = row.get_mut(at..at + 8).and_then(|d| d.try_into().ok()) {
                    lanes::st8(d, vz);
                }
            }
            j += 8;
        }
        for j in j..j_hi {
            for c in 0..8 {
                let src = input.get((c8 + c) * plane + base + iz(j)).copied();
                if let Some(d) = row.get_mut(j * cin + c8 + c) {
                    *d = src.unwrap_or(zp);
                }
            }
        }
    }
}

/// [`interleave`] for the whole padded rows of the SLCF-S convs: `N` voxels of `C` channels
/// (L1: 16 of 8, L2: 8 of 16, L3: 4 of 32), the `C` channel rows into the `N` voxels by one
/// `transpose` ([`lanes::interleave8x16`], [`lanes::interleave16x8`] or
/// [`lanes::interleave32x4`]), `pad` voxels of the zero point at each end; `false` when a
/// slice is out of range.
#[inline(always)]
fn interleave_fixed<const N: usize, const C: usize>(
    input: &[i8],
    (plane, base, pad): (usize, usize, usize),
    zp: i8,
    row: &mut [i8],
    transpose: unsafe fn(*const i8, usize, &mut [[i8; C]; N]),
) -> bool {
    let vox = row.as_chunks_mut::<C>().0;
    for j in 0..pad {
        for v in [j, pad + N + j] {
            if let Some(v) = vox.get_mut(v) {
                *v = [zp; C];
            }
        }
    }
    let last = plane
        .checked_mul(C - 1)
        .and_then(|x| x.checked_add(base + N));
    if last.is_none_or(|l| l > input.len()) {
        return false;
    }
    match vox
        .get_mut(pad..pad + N)
        .and_then(|d| <&mut [[i8; C]; N]>::try_from(d).ok())
    {
        Some(dst) => {
            // SAFETY: `base + c * plane + N <= input.len()` for every `c < C` (checked above),
            // the precondition of each of the three transposes.
            unsafe { transpose(input.as_ptr().wrapping_add(base), plane, dst) };
            true
        }
        None => false,
    }
}

/// The 8x8 byte transpose: lane `j` of result `i` is lane `i` of `v[j]` (three levels of
/// `trn1`/`trn2` on 8-, 16- and 32-bit elements).
#[inline(always)]
pub(super) fn transpose8(v: [lanes::B; 8]) -> [lanes::B; 8] {
    let (a0, a1) = lanes::trn(v[0], v[1], 8);
    let (b0, b1) = lanes::trn(v[2], v[3], 8);
    let (c0, c1) = lanes::trn(v[4], v[5], 8);
    let (d0, d1) = lanes::trn(v[6], v[7], 8);
    let (e0, e2) = lanes::trn(a0, b0, 16);
    let (e1, e3) = lanes::trn(a1, b1, 16);
    let (f0, f2) = lanes::trn(c0, d0, 16);
    let (f1, f3) = lanes::trn(c1, d1, 16);
    let (z0, z4) = lanes::trn(e0, f0, 32);
    let (z1, z5) = lanes::trn(e1, f1, 32);
    let (z2, z6) = lanes::trn(e2, f2, 32);
    let (z3, z7) = lanes::trn(e3, f3, 32);
    [z0, z1, z2, z3, z4, z5, z6, z7]
}
