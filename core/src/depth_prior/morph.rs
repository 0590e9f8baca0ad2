//! Integer morphology on u16 image planes: separable rectangular max/min filters, a diamond max
//! filter and the "fill only empty pixels" variant used by the completion.
//!
//! All filters clip the window at the image border (out-of-image pixels are ignored, i.e. the
//! neutral element of the operation), like OpenCV's default border for dilate/erode. Every
//! function takes plane slices of exactly `w * h` elements (checked by the caller, see
//! [`super::complete`]) and iterates with `zip`/`chunks_exact`, so nothing here can index out of
//! bounds; the inner loops are plain element-wise max/min over contiguous slices, which the
//! compiler vectorizes.

/// `d[x] = op(d[x], s[x + k])` and `d[x] = op(d[x], s[x - k])` wherever both indices exist.
#[inline(always)]
fn combine_shifted<F: Fn(u16, u16) -> u16 + Copy>(d: &mut [u16], s: &[u16], k: usize, op: F) {
    for (dv, &sv) in d.iter_mut().zip(s.iter().skip(k)) {
        *dv = op(*dv, sv);
    }
    for (dv, &sv) in d.iter_mut().skip(k).zip(s.iter()) {
        *dv = op(*dv, sv);
    }
}

/// `d[x] = op(d[x], s[x])` for every `x`.
#[inline(always)]
fn combine<F: Fn(u16, u16) -> u16 + Copy>(d: &mut [u16], s: &[u16], op: F) {
    for (dv, &sv) in d.iter_mut().zip(s.iter()) {
        *dv = op(*dv, sv);
    }
}

/// Maximum of two values (the dilation operator in inverted-depth space).
#[inline(always)]
pub(super) fn max_op(a: u16, b: u16) -> u16 {
    a.max(b)
}

/// Minimum of two values (the erosion operator).
#[inline(always)]
pub(super) fn min_op(a: u16, b: u16) -> u16 {
    a.min(b)
}

/// Horizontal pass: `dst[y][x] = op over |dx| <= r of src[y][x + dx]`.
pub(super) fn rows<F: Fn(u16, u16) -> u16 + Copy>(
    src: &[u16],
    dst: &mut [u16],
    w: usize,
    r: usize,
    op: F,
) {
    for (s, d) in src.chunks_exact(w).zip(dst.chunks_exact_mut(w)) {
        d.copy_from_slice(s);
        for k in 1..=r.min(w.saturating_sub(1)) {
            combine_shifted(d, s, k, op);
        }
    }
}

/// Vertical pass: `dst[y][x] = op over |dy| <= r of src[y + dy][x]`.
pub(super) fn cols<F: Fn(u16, u16) -> u16 + Copy>(
    src: &[u16],
    dst: &mut [u16],
    w: usize,
    r: usize,
    op: F,
) {
    let h = src.len() / w.max(1);
    for (y, d) in dst.chunks_exact_mut(w).enumerate() {
        let lo = y.saturating_sub(r);
        let hi = (y + r).min(h.saturating_sub(1));
        let mut first = true;
        for s in src.chunks_exact(w).skip(lo).take(hi + 1 - lo) {
            if first {
                d.copy_from_slice(s);
                first = false;
            } else {
                combine(d, s, op);
            }
        }
    }
}

/// Rectangle `(2rx+1)` wide, `(2ry+1)` high: filter `src -> src` through `tmp` (rows into
/// `tmp`, columns back).
pub(super) fn rect<F: Fn(u16, u16) -> u16 + Copy>(
    src: &mut [u16],
    tmp: &mut [u16],
    w: usize,
    rx: usize,
    ry: usize,
    op: F,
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
            combine(d, s, max_op);
            for k in 1..=rx.min(w.saturating_sub(1)) {
                combine_shifted(d, s, k, max_op);
            }
        }
    }
}

/// Fills the empty (0) pixels of `img` with the `(2r+1)^2` square maximum of `img`; non-empty
/// pixels are kept. `tmp` receives the horizontal maxima (its content is clobbered).
pub(super) fn fill_empty_square_max(img: &mut [u16], tmp: &mut [u16], w: usize, r: usize) {
    rows(img, tmp, w, r, max_op);
    let h = img.len() / w.max(1);
    for (y, d) in img.chunks_exact_mut(w).enumerate() {
        if !d.contains(&0) {
            continue;
        }
        let lo = y.saturating_sub(r);
        let hi = (y + r).min(h.saturating_sub(1));
        for (x, dv) in d.iter_mut().enumerate() {
            if *dv != 0 {
                continue;
            }
            let mut m = 0u16;
            for t in tmp.iter().skip(lo * w + x).step_by(w).take(hi + 1 - lo) {
                m = m.max(*t);
            }
            *dv = m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
                rect(&mut a, &mut tmp, w, rx, r, max_op);
                assert_eq!(
                    a,
                    naive(&src, w, rx, r, false, max_op, 0),
                    "max {w}x{h} r{rx},{r}"
                );
                let mut a = src.clone();
                rect(&mut a, &mut tmp, w, r, rx, min_op);
                assert_eq!(
                    a,
                    naive(&src, w, r, rx, false, min_op, u16::MAX),
                    "min {w}x{h} r{r},{rx}"
                );
            }
            let mut d = vec![7; w * h];
            diamond_max(&src, &mut d, w, r);
            assert_eq!(
                d,
                naive(&src, w, r, r, true, max_op, 0),
                "diamond {w}x{h} r{r}"
            );
        }
    }

    #[test]
    fn fill_empty_keeps_valid_pixels() {
        let (w, h, r) = (23, 11, 3);
        let src = random_plane(w, h, 5, 10);
        let full = naive(&src, w, r, r, false, max_op, 0);
        let mut a = src.clone();
        let mut tmp = vec![0; w * h];
        fill_empty_square_max(&mut a, &mut tmp, w, r);
        for i in 0..w * h {
            let want = if src[i] != 0 { src[i] } else { full[i] };
            assert_eq!(a[i], want, "pixel {i}");
        }
    }
}
