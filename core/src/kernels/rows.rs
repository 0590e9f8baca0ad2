//! Output-row windows of the int8 3D convs: the FoV saving (issue 7, item 2).
//!
//! An int8 conv output whose whole receptive field reads the input zero point (a real zero,
//! which is also what the padding reads) is `requant(bias[c])`: a per-channel constant,
//! whatever the frame. The first encoder conv `e1` reads the GDP volume, and GDP writes the
//! zero point everywhere outside the camera frustum and wherever the Gaussian depth weight
//! has decayed to 0 (far in front of or behind the depth prior), so a large part of `e1`'s
//! rows can be skipped without changing a single output bit.
//!
//! [`RowWindow::active`] scans the input once and returns, for every output x-plane, the
//! half-open y-range of output rows (`z` columns) whose receptive field touches a non-zero-
//! point input. A window-aware kernel ([`super::Kernels::conv3d_i8_rows`]) computes those rows
//! and writes the constant to all others ([`fill_outside`]). The window is data-dependent, so
//! it is exact by construction: it never drops a row that could differ from the constant
//! (the test `window_rows_outside_are_constant` and the engine test
//! `tests/tests/row_skip.rs` prove it on random and real inputs).
//!
//! The window only needs the input, the shape and the zero point; it lives on the stack
//! (2 KiB) and takes nothing from the arena.

use super::requant::requantize_i8;
use super::shapes::{Axis, Conv3dShape, Geom};
use super::{check_len, Buffer, ConvI8, KernelError};

/// Most output x-planes a [`RowWindow`] describes; a conv with more computes every row.
pub const MAX_WINDOW_X: usize = 512;

/// Per output x-plane, the half-open range of output y rows a conv must compute; every other
/// row has an all-zero-point receptive field (see the module doc).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RowWindow {
    /// Output x-planes described (0: every row of every plane is computed).
    n0: usize,
    /// `(lo, hi)` output rows of plane `o0`; `lo >= hi` means none.
    ranges: [(u16, u16); MAX_WINDOW_X],
}

impl RowWindow {
    /// The window that computes every row (no skip).
    pub const fn all() -> Self {
        RowWindow {
            n0: 0,
            ranges: [(0, 0); MAX_WINDOW_X],
        }
    }

    /// The rows of `shape`'s output whose receptive field reads at least one input value
    /// different from `zp_in` (the conv's input zero point), computed from `input`
    /// (`[cin][x][y][z]`). A shape with more than [`MAX_WINDOW_X`] output planes or more than
    /// `u16::MAX` output rows gets [`RowWindow::all`].
    ///
    /// Errors: [`KernelError::Len`] (input length), [`KernelError::BadZeroPoint`].
    pub fn active(shape: &Conv3dShape, input: &[i8], zp_in: i32) -> Result<Self, KernelError> {
        let g = shape.geom();
        check_len(Buffer::Input, g.cin * g.in_vox(), input.len())?;
        let zp = i8::try_from(zp_in).map_err(|_| KernelError::BadZeroPoint)?;
        let [a0, a1, a2] = g.ax;
        if a0.n_out > MAX_WINDOW_X || a0.n_in > MAX_WINDOW_X || a1.n_out > usize::from(u16::MAX) {
            return Ok(Self::all());
        }
        // Active input rows per input x-plane: (lo, hi), lo >= hi when none.
        let mut act = [(0usize, 0usize); MAX_WINDOW_X];
        let (n1, n2) = (a1.n_in, a2.n_in);
        let plane = n1 * n2;
        let row_active = |ix: usize, iy: usize| {
            input
                .chunks_exact(g.in_vox().max(1))
                .any(|ch| row_differs(ch.get(ix * plane + iy * n2..).unwrap_or(&[]), n2, zp))
        };
        for (ix, a) in act.iter_mut().enumerate().take(a0.n_in) {
            if let Some(lo) = (0..n1).find(|&iy| row_active(ix, iy)) {
                let hi = (lo..n1).rev().find(|&iy| row_active(ix, iy)).unwrap_or(lo);
                *a = (lo, hi + 1);
            }
        }
        let mut w = Self::all();
        w.n0 = a0.n_out;
        for (o0, r) in w.ranges.iter_mut().enumerate().take(a0.n_out) {
            let (mut lo, mut hi) = (usize::MAX, 0);
            for k0 in 0..a0.k {
                let p = o0 * a0.stride + k0 * a0.dil;
                if p < a0.pad {
                    continue;
                }
                if let Some(&(alo, ahi)) = act.get(p - a0.pad).filter(|_| p - a0.pad < a0.n_in) {
                    if alo < ahi {
                        lo = lo.min(alo);
                        hi = hi.max(ahi);
                    }
                }
            }
            *r = if lo < hi {
                let (olo, ohi) = out_rows(&a1, lo, hi);
                (olo as u16, ohi as u16)
            } else {
                (0, 0)
            };
        }
        Ok(w)
    }

    /// Output rows `lo..hi` of plane `o0` to compute, for an output of `n1` rows.
    pub fn rows(&self, o0: usize, n1: usize) -> (usize, usize) {
        if self.n0 == 0 {
            return (0, n1);
        }
        match self.ranges.get(o0) {
            Some(&(lo, hi)) if o0 < self.n0 && lo < hi => {
                (usize::from(lo).min(n1), usize::from(hi).min(n1))
            }
            _ => (0, 0),
        }
    }

    /// Output rows computed, of `n1` rows per plane over the window's planes (all rows of
    /// `n0 * n1` for [`RowWindow::all`]).
    pub fn computed(&self, n0: usize, n1: usize) -> usize {
        (0..n0)
            .map(|o0| {
                let (lo, hi) = self.rows(o0, n1);
                hi.saturating_sub(lo)
            })
            .sum()
    }

    /// Checks that the window was made for an output of `g`'s size.
    pub(crate) fn check(&self, g: &Geom) -> Result<(), KernelError> {
        if self.n0 == 0 || self.n0 == g.ax[0].n_out {
            Ok(())
        } else {
            Err(KernelError::BadRange)
        }
    }
}

/// True when any of the `n` values at the start of `row` differs from `zp` (a short `row`
/// counts as inactive; never after the length check).
#[inline]
fn row_differs(row: &[i8], n: usize, zp: i8) -> bool {
    row.iter().take(n).fold(0u8, |a, &v| a | (v ^ zp) as u8) != 0
}

/// The output rows of axis `a` that read an input row in `lo..hi` through some tap:
/// `oy` with `oy * stride - pad + k * dil` in `lo..hi` for some `k < a.k`, as a half-open
/// range clipped to the output (a superset when the taps leave gaps, which is still exact).
fn out_rows(a: &Axis, lo: usize, hi: usize) -> (usize, usize) {
    let span = (a.k - 1) * a.dil;
    // Smallest oy whose last tap reaches lo: oy * s + span >= lo + pad.
    let first = (lo + a.pad).saturating_sub(span).div_ceil(a.stride.max(1));
    // Largest oy whose first tap is below hi: oy * s <= hi - 1 + pad.
    let last = (hi - 1 + a.pad) / a.stride.max(1);
    (first.min(a.n_out), (last + 1).min(a.n_out))
}

/// Writes `requant(bias[c])` (the output of an all-zero-point receptive field) to every output
/// row outside `rows`, for every channel; `out` is `[cout][x][y][z]` of `g`'s output.
pub(crate) fn fill_outside(g: &Geom, p: &ConvI8<'_>, rows: &RowWindow, out: &mut [i8]) {
    if rows.n0 == 0 {
        return;
    }
    let [a0, a1, a2] = g.ax;
    let (no1, no2) = (a1.n_out, a2.n_out);
    let lo_clamp = if p.relu { p.zp_out } else { -128 };
    let chan_len = g.out_vox();
    for (co, out_c) in out
        .chunks_exact_mut(chan_len.max(1))
        .enumerate()
        .take(g.cout)
    {
        let b = p.bias.get(co).copied().unwrap_or(0);
        let m = p.mult.get(co).copied().unwrap_or(0);
        let s = p.shift.get(co).copied().unwrap_or(0);
        let v = requantize_i8(b, m, s, p.zp_out, lo_clamp);
        for o0 in 0..a0.n_out {
            let (lo, hi) = rows.rows(o0, no1);
            let base = o0 * no1 * no2;
            let (lo, hi) = if lo < hi { (lo, hi) } else { (no1, no1) };
            if let Some(head) = out_c.get_mut(base..base + lo * no2) {
                head.fill(v);
            }
            if let Some(tail) = out_c.get_mut(base + hi * no2..base + no1 * no2) {
                tail.fill(v);
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::reference_i8;
    use super::super::testutil::{cases, Rng};
    use super::*;
    use crate::config::Dims3;

    /// Every row outside the window equals the constant, on random shapes (strides,
    /// dilations, paddings) and sparse inputs; the windowed reference equals the full one.
    #[test]
    fn window_rows_outside_are_constant() {
        let mut r = Rng::new(0xF0F0);
        let mut n = 0;
        while n < cases(300, 20) {
            let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 9));
            let (k, s, pad, d) = (
                r.pick(&[1, 3, 3]),
                r.pick(&[1, 1, 2]),
                r.usize_in(0, 2),
                r.pick(&[1, 2]),
            );
            let dims = Dims3 {
                x: r.usize_in(1, 9),
                y: r.usize_in(1, 12),
                z: r.usize_in(1, 10),
            };
            let Ok(sh) = Conv3dShape::new(cin, cout, dims, k, s, pad, d) else {
                continue;
            };
            let zp = r.i32_in(-128, 127);
            let x = r.sparse_i8(cin, dims, zp as i8, 3);
            let mut w = vec![0i8; sh.weight_len()];
            r.fill_i8(&mut w, -128, 127);
            let bias: Vec<i32> = (0..cout).map(|_| r.i32_in(-5000, 5000)).collect();
            let mult = vec![1 << 30; cout];
            let shift: Vec<i32> = (0..cout).map(|_| r.i32_in(4, 10)).collect();
            let p = ConvI8 {
                weights: &w,
                bias: &bias,
                mult: &mult,
                shift: &shift,
                zp_in: zp,
                zp_out: r.i32_in(-128, 127),
                relu: r.below(2) == 0,
            };
            let win = RowWindow::active(&sh, &x, zp).unwrap();
            let mut full = vec![0i8; sh.output_len()];
            reference_i8::conv3d(&sh, &x, &p, &mut full).unwrap();
            let mut got = vec![0x55i8; sh.output_len()];
            reference_i8::conv3d_rows(&sh, &x, &p, &win, &mut got).unwrap();
            assert_eq!(got, full, "{sh:?}");
            // The window is not trivially "everything" on sparse inputs.
            let g = sh.geom();
            let [a0, a1, _] = g.ax;
            let all_zp = x.iter().all(|&v| v == zp as i8);
            if all_zp {
                assert_eq!(win.computed(a0.n_out, a1.n_out), 0);
            }
            n += 1;
        }
    }

    #[test]
    fn window_of_an_all_zero_point_input_is_empty_and_all_is_full() {
        let sh = Conv3dShape::new(2, 3, Dims3 { x: 4, y: 5, z: 6 }, 3, 1, 1, 1).unwrap();
        let x = vec![-7i8; sh.input_len()];
        let w = RowWindow::active(&sh, &x, -7).unwrap();
        assert_eq!(w.computed(4, 5), 0);
        assert_eq!(w.rows(2, 5), (0, 0));
        assert_eq!(RowWindow::all().rows(2, 5), (0, 5));
        assert_eq!(RowWindow::all().computed(4, 5), 20);
        // One active input voxel at (x 1, y 3) touches output planes 0..=2, rows 2..=4.
        let mut x = x;
        x[((4 + 1) * 5 + 3) * 6 + 2] = 9;
        let w = RowWindow::active(&sh, &x, -7).unwrap();
        assert_eq!(
            (w.rows(0, 5), w.rows(2, 5), w.rows(3, 5)),
            ((2, 5), (2, 5), (0, 0))
        );
    }

    #[test]
    fn window_errors_are_typed() {
        let sh = Conv3dShape::new(2, 3, Dims3 { x: 4, y: 5, z: 6 }, 3, 1, 1, 1).unwrap();
        let x = vec![0i8; sh.input_len()];
        assert!(matches!(
            RowWindow::active(&sh, &x[1..], 0),
            Err(KernelError::Len { .. })
        ));
        assert_eq!(
            RowWindow::active(&sh, &x, 200),
            Err(KernelError::BadZeroPoint)
        );
        let other = Conv3dShape::new(2, 3, Dims3 { x: 5, y: 5, z: 6 }, 3, 1, 1, 1).unwrap();
        let w = RowWindow::active(&sh, &x, 0).unwrap();
        assert_eq!(w.check(other.geom()), Err(KernelError::BadRange));
    }
}
