//! Integer morphology on u16 image planes: separable rectangular max/min filters, a diamond max
//! filter and the "fill only empty pixels" variant used by the completion.
//!
//! All filters clip the window at the image border (out-of-image pixels are ignored, i.e. the
//! neutral element of the operation), like OpenCV's default border for dilate/erode. Every
//! function takes plane slices of exactly `w * h` elements (checked by the caller, see
//! [`super::complete`]) and iterates with `zip`/`chunks_exact`, so nothing here can index out of
//! bounds; the inner loops are plain element-wise max/min over contiguous slices, which the
//! compiler vectorizes.

/// `d = s` (equal lengths): on aarch64 the vector copy of the NEON kernels (the target's
/// `memcpy` copies buffers of different alignment byte by byte; in tests its emulation),
/// elsewhere `copy_from_slice`.
#[inline(always)]
pub(super) fn copy(d: &mut [u16], s: &[u16]) {
    #[cfg(any(target_arch = "aarch64", test))]
    crate::kernels::neon::lanes::copy_u16(d, s);
    #[cfg(not(any(target_arch = "aarch64", test)))]
    d.copy_from_slice(s);
}

/// The two operators of the morphology: max (dilation in inverted-depth space) and min
/// (erosion). A type per operator, so that each filter is compiled for it and the element-wise
/// loops can take the Cortex-M7's two-lane `USUB16`/`SEL` form (`kernels::m7::dsp`).
pub(super) trait MinMax: Copy {
    /// True for max.
    const MAX: bool;
    /// The neutral element (max: 0, min: `u16::MAX`).
    const NEUTRAL: u16 = if Self::MAX { 0 } else { u16::MAX };
    /// The operator on two values.
    #[inline(always)]
    fn op(a: u16, b: u16) -> u16 {
        if Self::MAX {
            a.max(b)
        } else {
            a.min(b)
        }
    }
}

/// The max operator.
#[derive(Clone, Copy, Debug)]
pub(super) struct Max;

/// The min operator.
#[derive(Clone, Copy, Debug)]
pub(super) struct Min;

impl MinMax for Max {
    const MAX: bool = true;
}

impl MinMax for Min {
    const MAX: bool = false;
}

/// `to[x] = op(a[x], b[x])` over the common length.
#[inline(always)]
fn zip_op<O: MinMax>(to: &mut [u16], a: &[u16], b: &[u16]) {
    #[cfg(target_arch = "arm")]
    crate::kernels::m7::dsp::minmax_u16(to, a, b, O::MAX);
    #[cfg(not(target_arch = "arm"))]
    for ((t, &x), &y) in to.iter_mut().zip(a).zip(b) {
        *t = O::op(x, y);
    }
}

/// `d[x] = op(d[x], s[x])` over the common length.
#[inline(always)]
fn combine<O: MinMax>(d: &mut [u16], s: &[u16], _op: O) {
    #[cfg(target_arch = "arm")]
    crate::kernels::m7::dsp::minmax_u16_inplace(d, s, O::MAX);
    #[cfg(not(target_arch = "arm"))]
    for (dv, &sv) in d.iter_mut().zip(s.iter()) {
        *dv = O::op(*dv, sv);
    }
}

/// `d[x] = op(d[x], s[x + k])` and `d[x] = op(d[x], s[x - k])` wherever both indices exist.
#[inline(always)]
fn combine_shifted<O: MinMax>(d: &mut [u16], s: &[u16], k: usize, op: O) {
    combine(d, s.get(k..).unwrap_or(&[]), op);
    combine(d.get_mut(k..).unwrap_or(&mut []), s, op);
}

/// Longest row (plus padding) the doubling row pass and the vector fill take (two and one
/// stack buffers of this many `u16`).
const ROW_BUF: usize = 2048;

/// Horizontal pass: `dst[y][x] = op over |dx| <= r of src[y][x + dx]`.
///
/// Radii of 2 and more on rows that fit [`ROW_BUF`] go by doubling: the row, padded with the
/// neutral element, is reduced over windows of 2, 4, .., `P` (the largest power of two up to
/// the window `2r + 1`), and each output combines the two windows of `P` that cover its own
/// (`log2 P + 1` passes instead of `2r`; max and min are idempotent, so the overlap changes
/// nothing). [`rows_shifted`] is the direct form (and the twin the tests compare with).
pub(super) fn rows<O: MinMax>(src: &[u16], dst: &mut [u16], w: usize, r: usize, op: O) {
    let r = r.min(w.saturating_sub(1));
    let n = w + 2 * r;
    if r < 2 || n > ROW_BUF {
        rows_shifted(src, dst, w, r, op);
        return;
    }
    let l = 2 * r + 1;
    let p = 1usize << (usize::BITS - 1 - l.leading_zeros());
    let e = O::NEUTRAL;
    let (mut a, mut b) = ([e; ROW_BUF], [e; ROW_BUF]);
    for (s, d) in src.chunks_exact(w).zip(dst.chunks_exact_mut(w)) {
        // a = [e; r] ++ s ++ [e; r] (the padding is never written after the first fill).
        if let Some(mid) = a.get_mut(r..r + w) {
            copy(mid, s);
        }
        let mut k = 1;
        let mut in_a = true;
        while k < p {
            let (from, to) = if in_a { (&a, &mut b) } else { (&b, &mut a) };
            let m = n - k;
            zip_op::<O>(&mut to[..m], &from[..m], &from[k..n]);
            // Keep the right padding of the other buffer neutral for the next row.
            for t in to[m..n].iter_mut() {
                *t = e;
            }
            in_a = !in_a;
            k *= 2;
        }
        let m = if in_a { &a } else { &b };
        let off = l - p;
        zip_op::<O>(d, &m[..w], &m[off..off + w]);
        // The reduced buffer's left padding was overwritten: restore both paddings.
        a[..r].fill(e);
        b[..r].fill(e);
    }
}

/// [`rows`] by `2r` shifted combines of the whole row.
pub(super) fn rows_shifted<O: MinMax>(src: &[u16], dst: &mut [u16], w: usize, r: usize, op: O) {
    for (s, d) in src.chunks_exact(w).zip(dst.chunks_exact_mut(w)) {
        copy(d, s);
        for k in 1..=r.min(w.saturating_sub(1)) {
            combine_shifted(d, s, k, op);
        }
    }
}

/// Vertical pass: `dst[y][x] = op over |dy| <= r of src[y + dy][x]`.
pub(super) fn cols<O: MinMax>(src: &[u16], dst: &mut [u16], w: usize, r: usize, op: O) {
    let h = src.len() / w.max(1);
    for (y, d) in dst.chunks_exact_mut(w).enumerate() {
        let lo = y.saturating_sub(r);
        let hi = (y + r).min(h.saturating_sub(1));
        let mut first = true;
        for s in src.chunks_exact(w).skip(lo).take(hi + 1 - lo) {
            if first {
                copy(d, s);
                first = false;
            } else {
                combine(d, s, op);
            }
        }
    }
}

/// Rectangle `(2rx+1)` wide, `(2ry+1)` high: filter `src -> src` through `tmp` (rows into
/// `tmp`, columns back).
pub(super) fn rect<O: MinMax>(
    src: &mut [u16],
    tmp: &mut [u16],
    w: usize,
    rx: usize,
    ry: usize,
    op: O,
) {
    rows(src, tmp, w, rx, op);
    cols(tmp, src, w, ry, op);
}

/// Diamond max filter `dst[y][x] = max over |dx| + |dy| <= r of src[y + dy][x + dx]`.
pub(super) fn diamond_max(src: &[u16], dst: &mut [u16], w: usize, r: usize) {
    let h = src.len() / w.max(1);
    for (y, d) in dst.chunks_exact_mut(w).enumerate() {
        let lo = y.saturating_sub(r);
        let hi = (y + r).min(h.saturating_sub(1));
        d.fill(0);
        for (yy, s) in src.chunks_exact(w).enumerate().skip(lo).take(hi + 1 - lo) {
            let rx = r - yy.abs_diff(y);
            combine(d, s, Max);
            for k in 1..=rx.min(w.saturating_sub(1)) {
                combine_shifted(d, s, k, Max);
            }
        }
    }
}

/// Fills the empty (0) pixels of `img` with the `(2r+1)^2` square maximum of `img`; non-empty
/// pixels are kept. `tmp` receives the horizontal maxima (its content is clobbered).
///
/// A row with many empty pixels (at least 1 in 16) takes the vertical maximum of its window
/// of `tmp` rows for the whole row with vector combines, then keeps it where the pixel is
/// empty; a row with few takes the per-pixel column scan.
pub(super) fn fill_empty_square_max(img: &mut [u16], tmp: &mut [u16], w: usize, r: usize) {
    rows(img, tmp, w, r, Max);
    let h = img.len() / w.max(1);
    let mut col = [0u16; ROW_BUF];
    for (y, d) in img.chunks_exact_mut(w).enumerate() {
        let empty = d.iter().filter(|&&v| v == 0).count();
        if empty == 0 {
            continue;
        }
        let lo = y.saturating_sub(r);
        let hi = (y + r).min(h.saturating_sub(1));
        if w <= ROW_BUF && empty * 16 >= w {
            let m = &mut col[..w];
            m.fill(0);
            for t in tmp.chunks_exact(w).skip(lo).take(hi + 1 - lo) {
                combine(m, t, Max);
            }
            for (dv, &mv) in d.iter_mut().zip(m.iter()) {
                if *dv == 0 {
                    *dv = mv;
                }
            }
            continue;
        }
        for (x, dv) in d.iter_mut().enumerate() {
            if *dv != 0 {
                continue;
            }
            let mut m = 0u16;
            for t in tmp.iter().skip(lo * w + x).step_by(w).take(hi + 1 - lo) {
                m = Max::op(m, *t);
            }
            *dv = m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAX_OP: fn(u16, u16) -> u16 = <Max as MinMax>::op;
    const MIN_OP: fn(u16, u16) -> u16 = <Min as MinMax>::op;

    /// Naive reference: op over the window `|dx| <= rx, |dy| <= ry` (or the diamond of radius
    /// `rx`).
    fn naive(
        src: &[u16],
        w: usize,
        rx: usize,
        ry: usize,
        diamond: bool,
        op: fn(u16, u16) -> u16,
        init: u16,
    ) -> Vec<u16> {
        let h = src.len() / w;
        let mut out = vec![0; src.len()];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut m = init;
                for dy in -(ry as isize)..=ry as isize {
                    for dx in -(rx as isize)..=rx as isize {
                        if diamond && dx.abs() + dy.abs() > rx as isize {
                            continue;
                        }
                        let (yy, xx) = (y + dy, x + dx);
                        if yy >= 0 && xx >= 0 && yy < h as isize && xx < w as isize {
                            m = op(m, src[yy as usize * w + xx as usize]);
                        }
                    }
                }
                out[y as usize * w + x as usize] = m;
            }
        }
        out
    }

    fn random_plane(w: usize, h: usize, seed: u64, density: u32) -> Vec<u16> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..w * h)
            .map(|_| {
                if rng.gen_range(0..100) < density {
                    rng.gen_range(1..=u16::MAX)
                } else {
                    0
                }
            })
            .collect()
    }

    #[test]
    fn square_and_diamond_match_naive() {
        let sizes = [
            (1, 1, 1),
            (7, 5, 1),
            (13, 9, 2),
            (5, 17, 3),
            (3, 3, 7),
            (31, 20, 15),
        ];
        // Under Miri without the last (its naive windows take minutes there); the radius
        // larger than the plane is still in.
        for &(w, h, r) in &sizes[..if cfg!(miri) { 5 } else { 6 }] {
            let src = random_plane(w, h, (w * 100 + h * 10 + r) as u64, 30);
            for rx in [0, 1, r] {
                let mut a = src.clone();
                let mut tmp = vec![0; w * h];
                rect(&mut a, &mut tmp, w, rx, r, Max);
                assert_eq!(
                    a,
                    naive(&src, w, rx, r, false, MAX_OP, 0),
                    "max {w}x{h} r{rx},{r}"
                );
                let mut a = src.clone();
                rect(&mut a, &mut tmp, w, r, rx, Min);
                assert_eq!(
                    a,
                    naive(&src, w, r, rx, false, MIN_OP, u16::MAX),
                    "min {w}x{h} r{r},{rx}"
                );
            }
            let mut d = vec![7; w * h];
            diamond_max(&src, &mut d, w, r);
            assert_eq!(
                d,
                naive(&src, w, r, r, true, MAX_OP, 0),
                "diamond {w}x{h} r{r}"
            );
        }
    }

    #[test]
    fn fill_empty_keeps_valid_pixels() {
        let (w, h, r) = (23, 11, 3);
        let src = random_plane(w, h, 5, 10);
        check_fill_empty(&src, (w, h), r, "");
    }

    /// `fill_empty_square_max` of `src` (`w x h`, radius `r`) keeps every valid pixel and fills
    /// every empty one with the naive square max; `what` names the case in a failure.
    fn check_fill_empty(src: &[u16], (w, h): (usize, usize), r: usize, what: &str) {
        let full = naive(src, w, r, r, false, MAX_OP, 0);
        let mut a = src.to_vec();
        let mut tmp = vec![0; w * h];
        fill_empty_square_max(&mut a, &mut tmp, w, r);
        for i in 0..w * h {
            let want = if src[i] != 0 { src[i] } else { full[i] };
            assert_eq!(a[i], want, "{what}pixel {i}");
        }
    }

    #[test]
    fn doubling_rows_match_shifted_rows() {
        // Widths around the buffer limit, radii 0..=20 (2 and up by doubling), both ops.
        for &(w, h) in &[
            (1, 3),
            (2, 2),
            (5, 4),
            (37, 3),
            (300, 2),
            (2010, 2),
            (2048, 1),
        ] {
            let src = random_plane(w, h, (w * 7 + h) as u64, 40);
            let radii: &[usize] = if cfg!(miri) {
                &[0, 2, 5]
            } else {
                &[0, 1, 2, 3, 4, 5, 7, 8, 15, 16, 20]
            };
            for &r in radii {
                fn both<O: MinMax>(src: &[u16], w: usize, h: usize, r: usize, op: O) {
                    let mut want = vec![0; w * h];
                    rows_shifted(src, &mut want, w, r, op);
                    let mut got = vec![1; w * h];
                    rows(src, &mut got, w, r, op);
                    assert_eq!(got, want, "{w}x{h} r{r}");
                }
                both(&src, w, h, r, Max);
                both(&src, w, h, r, Min);
            }
        }
    }

    #[test]
    fn fill_empty_dense_and_sparse_rows_match_naive() {
        // Densities from nearly full to nearly empty: both row paths.
        for (density, r) in [(97u32, 3usize), (60, 2), (10, 5), (2, 15)] {
            let (w, h) = (61, 29);
            let src = random_plane(w, h, u64::from(density) * 31 + r as u64, density);
            check_fill_empty(&src, (w, h), r, &format!("density {density} r {r} "));
        }
    }
}
