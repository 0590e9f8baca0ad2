//! Edge-aware integer smoothing of a (nearly) dense u16 plane: a 5x5 median and a 5x5
//! binomial blur, both over the *valid* (non-zero) pixels of the window only, both leaving
//! empty pixels empty. The window is clipped at the image border.
//!
//! Restricting both filters to valid pixels means a remaining hole never drags its neighbours
//! towards 0 (which in inverted-depth space would mean "infinitely far"), and normalising the
//! blur by the weights actually used keeps it unbiased next to holes and borders.

/// Window radius of both filters (5x5).
const R: usize = 2;

/// Binomial weights `[1, 4, 6, 4, 1]` (their outer product sums to 256).
const BINOMIAL: [u32; 2 * R + 1] = [1, 4, 6, 4, 1];

/// The (up to) five rows `y - 2 ..= y + 2` of `src`, `None` outside the image.
fn window_rows(src: &[u16], w: usize, y: usize) -> [Option<&[u16]>; 2 * R + 1] {
    let mut rows = [None; 2 * R + 1];
    for (k, row) in rows.iter_mut().enumerate() {
        if let Some(yy) = (y + k).checked_sub(R) {
            *row = src.get(yy * w..(yy + 1) * w);
        }
    }
    rows
}

/// Window size of the median (5 x 5).
const WIN: usize = (2 * R + 1) * (2 * R + 1);

/// Pixels processed together by [`median5`] (one sorting network applied lane-wise).
const LANES: usize = 32;

/// Batcher's odd-even merge sort network for 32 inputs, pruned to its comparators on the first
/// [`WIN`] wires (exact: a comparator touching a wire `>= WIN` would only ever see `+inf`
/// there). Returns the comparators `(a, b)`, `a < b`, and their count.
const fn batcher<const M: usize>() -> ([(u8, u8); M], usize) {
    let n = 32;
    let mut out = [(0u8, 0u8); M];
    let mut cnt = 0;
    let mut p = 1;
    while p < n {
        let mut k = p;
        while k >= 1 {
            let mut j = k % p;
            while j + k < n {
                let mut i = 0;
                while i < k && i + j + k < n {
                    if (i + j) / (2 * p) == (i + j + k) / (2 * p) && i + j + k < WIN {
                        if cnt < M {
                            out[cnt] = ((i + j) as u8, (i + j + k) as u8);
                        }
                        cnt += 1;
                    }
                    i += 1;
                }
                j += 2 * k;
            }
            k /= 2;
        }
        p *= 2;
    }
    (out, cnt)
}

/// Number of comparators of the pruned network.
const NET_LEN: usize = batcher::<0>().1;

// Pruning must have removed the comparators of the 7 unused wires (Batcher-32 has 191).
const _: () = assert!(NET_LEN < 191);

/// The sorting network of the 25 window values.
const NETWORK: [(u8, u8); NET_LEN] = batcher::<NET_LEN>().0;

/// 5x5 median over the valid pixels of the window; `dst` empty where `src` is empty.
///
/// With an even number `n` of valid values the lower median (rank `(n - 1) / 2`) is taken, so
/// the result is always one of the input values (no rounding, bit-exact everywhere).
///
/// Implementation: [`LANES`] pixels at a time, the 25 window values of each (out-of-image = 0)
/// are sorted lane-wise by a fixed sorting network (branch-free min/max, vectorized by the
/// compiler); empty values (0) sort first, so the median of the `n` valid ones sits at rank
/// `zeros + (n - 1) / 2`. Bit-identical to the direct selection (its scalar twin in the tests).
pub(super) fn median5(src: &[u16], dst: &mut [u16], w: usize) {
    for (y, d) in dst.chunks_exact_mut(w).enumerate() {
        let rows = window_rows(src, w, y);
        for (c, dc) in d.chunks_mut(LANES).enumerate() {
            let x0 = c * LANES;
            let mut v = [[0u16; LANES]; WIN];
            for (k, vk) in v.iter_mut().enumerate() {
                let Some(Some(row)) = rows.get(k / (2 * R + 1)) else {
                    continue;
                };
                let dx = k % (2 * R + 1);
                // vk[l] = row[x0 + l + dx - R] where that column exists, else 0.
                let interior = (x0 + dx).checked_sub(R).and_then(|a| row.get(a..a + LANES));
                if let Some(seg) = interior {
                    vk.copy_from_slice(seg);
                    continue;
                }
                for (l, e) in vk.iter_mut().enumerate() {
                    if let Some(xx) = (x0 + l + dx).checked_sub(R) {
                        *e = row.get(xx).copied().unwrap_or(0);
                    }
                }
            }
            let centre = v.get(WIN / 2).copied().unwrap_or([0; LANES]);
            let mut zeros = [0u8; LANES];
            for vk in v.iter() {
                for (z, &e) in zeros.iter_mut().zip(vk.iter()) {
                    *z += u8::from(e == 0);
                }
            }
            for &(a, b) in NETWORK.iter() {
                // a < b by construction: split so both wires can be borrowed mutably.
                let (left, right) = v.split_at_mut(usize::from(b));
                let (Some(va), Some(vb)) = (left.get_mut(usize::from(a)), right.first_mut()) else {
                    continue;
                };
                for (p, q) in va.iter_mut().zip(vb.iter_mut()) {
                    let (x, y) = (*p, *q);
                    *p = x.min(y);
                    *q = x.max(y);
                }
            }
            for (l, o) in dc.iter_mut().enumerate() {
                let z = usize::from(zeros[l % LANES]);
                let rank = z + (WIN - 1 - z.min(WIN - 1)) / 2;
                let m = v.get(rank).map_or(0, |r| r[l % LANES]);
                *o = if centre[l % LANES] == 0 { 0 } else { m };
            }
        }
    }
}

/// 5x5 binomial blur normalised over the valid pixels of the window, rounded to nearest;
/// `dst` empty where `src` is empty.
pub(super) fn blur5(src: &[u16], dst: &mut [u16], w: usize) {
    for (y, d) in dst.chunks_exact_mut(w).enumerate() {
        let rows = window_rows(src, w, y);
        let Some(centre) = rows[R] else { continue };
        for (x, (dv, &c)) in d.iter_mut().zip(centre.iter()).enumerate() {
            if c == 0 {
                *dv = 0;
                continue;
            }
            let (mut sum, mut wsum) = (0u32, 0u32);
            for (row, &wy) in rows.iter().zip(BINOMIAL.iter()) {
                let Some(row) = row else { continue };
                let x0 = x.saturating_sub(R);
                let skip_w = R - (x - x0);
                for (&v, &wx) in row.iter().skip(x0).zip(BINOMIAL.iter().skip(skip_w)) {
                    if v != 0 {
                        sum += wy * wx * u32::from(v);
                        wsum += wy * wx;
                    }
                }
            }
            // wsum >= 36 (the centre is valid), sum <= 256 * 65535: no overflow, no division by 0.
            *dv = u16::try_from((sum + wsum / 2) / wsum.max(1)).unwrap_or(u16::MAX);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The scalar twin of [`median5`]: direct selection among the valid window values.
    ///
    /// With an even number `n` of valid values the lower median (rank `(n - 1) / 2`) is taken, so
    /// the result is always one of the input values (no rounding, bit-exact everywhere).
    fn median5_scalar(src: &[u16], dst: &mut [u16], w: usize) {
        for (y, d) in dst.chunks_exact_mut(w).enumerate() {
            let rows = window_rows(src, w, y);
            let Some(centre) = rows[R] else { continue };
            for (x, (dv, &c)) in d.iter_mut().zip(centre.iter()).enumerate() {
                if c == 0 {
                    *dv = 0;
                    continue;
                }
                let mut buf = [0u16; (2 * R + 1) * (2 * R + 1)];
                let mut n = 0;
                for row in rows.iter().flatten() {
                    for &v in row.iter().skip(x.saturating_sub(R)).take(x.min(R) + R + 1) {
                        if v != 0 {
                            if let Some(b) = buf.get_mut(n) {
                                *b = v;
                                n += 1;
                            }
                        }
                    }
                }
                let vals = buf.get_mut(..n).unwrap_or(&mut []);
                let k = (n.saturating_sub(1)) / 2;
                if k < vals.len() {
                    let (_, m, _) = vals.select_nth_unstable(k);
                    *dv = *m;
                } else {
                    *dv = c;
                }
            }
        }
    }

    #[test]
    // 2^19 batches through a constant comparator table, pure integer logic on a stack array
    // (hours interpreted, nothing Miri checks that the native run does not); median5 itself
    // runs under Miri in the tests below.
    #[cfg_attr(miri, ignore)]
    fn network_sorts_every_input() {
        // 0-1 principle: a comparator network sorts every input iff it sorts every 0/1 input.
        // All 2^25 0/1 inputs, bit-sliced 64 at a time (min = AND, max = OR).
        for batch in 0u64..(1 << (WIN - 6)) {
            let mut wire = [0u64; WIN];
            for (i, x) in wire.iter_mut().enumerate() {
                *x = if i < 6 {
                    (0..64u64)
                        .filter(|t| (t >> i) & 1 == 1)
                        .fold(0, |m, t| m | 1 << t)
                } else if (batch >> (i - 6)) & 1 == 1 {
                    u64::MAX
                } else {
                    0
                };
            }
            for &(a, b) in NETWORK.iter() {
                let (x, y) = (wire[a as usize], wire[b as usize]);
                wire[a as usize] = x & y;
                wire[b as usize] = x | y;
            }
            assert!(wire.windows(2).all(|p| p[0] & !p[1] == 0), "batch {batch}");
        }
    }

    #[test]
    fn median_matches_its_scalar_twin() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        // Under Miri three sizes (the 32-lane windows take seconds per row there): one pixel,
        // narrower than the window, and one full chunk plus a partial one.
        let sizes: &[(usize, usize)] = if cfg!(miri) {
            &[(1, 1), (3, 2), (33, 2)]
        } else {
            &[(1, 1), (3, 2), (31, 7), (32, 5), (33, 9), (70, 13), (5, 40)]
        };
        for &(w, h) in sizes {
            for density in [10, 60, 100] {
                let src: Vec<u16> = (0..w * h)
                    .map(|_| {
                        if rng.gen_range(0..100) < density {
                            rng.gen_range(1..=u16::MAX)
                        } else {
                            0
                        }
                    })
                    .collect();
                let mut a = vec![1u16; w * h];
                let mut b = vec![2u16; w * h];
                median5(&src, &mut a, w);
                median5_scalar(&src, &mut b, w);
                assert_eq!(a, b, "{w}x{h} density {density}");
            }
        }
    }

    #[test]
    fn median_removes_a_spike_and_keeps_holes() {
        let (w, h) = (7, 6);
        let mut src = vec![1000u16; w * h];
        src[2 * w + 3] = 9000;
        src[4 * w + 1] = 0;
        let mut dst = vec![1u16; w * h];
        median5(&src, &mut dst, w);
        assert_eq!(dst[2 * w + 3], 1000);
        assert_eq!(dst[4 * w + 1], 0);
        assert!(dst
            .iter()
            .enumerate()
            .all(|(i, &v)| v == if i == 4 * w + 1 { 0 } else { 1000 }));
    }

    #[test]
    fn median_of_a_ramp_is_the_centre() {
        let (w, h) = (9, 9);
        let src: Vec<u16> = (0..w * h)
            .map(|i| 100 + (i % w) as u16 * 10 + (i / w) as u16)
            .collect();
        let mut dst = vec![0u16; w * h];
        median5(&src, &mut dst, w);
        // Interior: a separable linear ramp is symmetric in the window, the median is the centre.
        for y in 2..h - 2 {
            for x in 2..w - 2 {
                assert_eq!(dst[y * w + x], src[y * w + x]);
            }
        }
    }

    #[test]
    fn blur_preserves_constants_next_to_holes() {
        let (w, h) = (8, 5);
        let mut src = vec![5000u16; w * h];
        src[w + 1] = 0;
        src[3 * w + 6] = 0;
        let mut dst = vec![0u16; w * h];
        blur5(&src, &mut dst, w);
        assert_eq!(dst, src);
    }

    #[test]
    fn blur_matches_the_weighted_mean() {
        let (w, h) = (5, 5);
        let src: Vec<u16> = (0..25u16).map(|i| 1000 + i * 37).collect();
        let mut dst = vec![0u16; w * h];
        blur5(&src, &mut dst, w);
        let mut s = 0u32;
        for y in 0..5 {
            for x in 0..5 {
                s += BINOMIAL[y] * BINOMIAL[x] * src[y * 5 + x] as u32;
            }
        }
        assert_eq!(dst[12] as u32, (s + 128) / 256);
    }
}
