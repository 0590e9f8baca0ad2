//! Output-row windows of the int8 3D convs: the FoV saving.
//!
//! The encoder of the 3D U-Net (`e1 d1 e2 d2 e3 u3`) sees only the current frame, and its input,
//! the GDP volume, is the zero point everywhere outside the camera frustum and wherever the
//! Gaussian depth weight has decayed to 0. A conv output whose whole receptive field reads such
//! constant input is itself a constant that does not depend on the frame, so most of the
//! encoder's rows outside the frustum need not be computed.
//!
//! Exactly: call a `z` column `(x, y)` of an input *inactive* when all its values equal a known
//! per-(channel, z) [`Column`] `P` (for `e1`: the zero point everywhere). An output row whose
//! taps all lie inside the volume and read only inactive columns equals a column `K` that
//! depends only on `P`, the weights and the requantization; when `P` is the zero point
//! everywhere the padding reads `P` too, so rows at the volume's border are no exception.
//! [`RowWindow::active`] scans the input once and lists, per output x-plane, the runs of rows
//! that must be computed (rows reading an active column, and border rows unless `P` is the zero
//! point); it also computes `K`, which is the inactive column of the output for the next conv.
//! A window-aware kernel ([`super::Kernels::conv3d_i8_rows`]) computes the listed rows and
//! writes `K` to all others (`fill_outside`). The window is data-dependent, so it is exact by
//! construction; the tests here, in the kernels and `tests/tests/engine_real.rs` (every
//! activation of real frames with and without the skip) prove it.
//!
//! Everything lives on the stack (a window is about 3.6 KiB) and nothing comes from the arena.

use super::requant::requantize_i8;
use super::shapes::{Conv3dShape, Geom, TapTable};
use super::{check_len, Buffer, ConvI8, KernelError};

/// Most output x-planes a [`RowWindow`] describes; a conv with more computes every row.
pub const MAX_WINDOW_X: usize = 256;
/// Most values (`channels * z`) of a [`Column`]; a conv with a larger column computes every row.
pub const MAX_COLUMN: usize = 512;
/// Runs of computed rows per x-plane: the low border, the active rows, the high border.
const RUNS: usize = 3;

/// The values `[c][z]` of one inactive `z` column of a `[c][x][y][z]` volume.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Column {
    c: usize,
    n: usize,
    v: [i8; MAX_COLUMN],
}

impl Column {
    /// The column of `c` channels of `n` values that is `zp` everywhere (GDP's output outside
    /// the frustum, `e1`'s input), or `None` when `c * n` exceeds [`MAX_COLUMN`].
    pub fn uniform(c: usize, n: usize, zp: i8) -> Option<Self> {
        if c.checked_mul(n)? > MAX_COLUMN {
            return None;
        }
        Some(Column {
            c,
            n,
            v: [zp; MAX_COLUMN],
        })
    }

    /// The column `[c][n]` of `values`, or `None` when the length is not `c * n` or exceeds
    /// [`MAX_COLUMN`].
    pub fn from_values(c: usize, n: usize, values: &[i8]) -> Option<Self> {
        let mut col = Self::uniform(c, n, 0)?;
        col.v.get_mut(..values.len())?.copy_from_slice(values);
        (values.len() == c * n).then_some(col)
    }

    /// The values, `[c][z]`.
    pub fn values(&self) -> &[i8] {
        self.v.get(..self.c * self.n).unwrap_or(&[])
    }
}

/// Which output rows `(x, y)` of an int8 3D conv must be computed, and the value `[c][z]` of
/// all the others (see the module doc).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RowWindow {
    /// Output x-planes described (0: every row of every plane is computed).
    n0: usize,
    /// Runs `(lo, hi)` of computed rows per plane, in increasing order; `lo >= hi`: unused.
    runs: [[(u16, u16); RUNS]; MAX_WINDOW_X],
    /// The value of every row outside the runs: the output's inactive column.
    out: Column,
}

impl RowWindow {
    /// The window that computes every row (no skip).
    pub const fn all() -> Self {
        RowWindow {
            n0: 0,
            runs: [[(0, 0); RUNS]; MAX_WINDOW_X],
            out: Column {
                c: 0,
                n: 0,
                v: [0; MAX_COLUMN],
            },
        }
    }

    /// The window of the conv `shape`/`p` on `input` (`[cin][x][y][z]`) whose inactive columns
    /// are those equal to `col` (`[cin][z]`): per output x-plane, the rows that read an active
    /// column, plus (unless `col` is `p.zp_in` everywhere) the rows and planes whose taps reach
    /// the padding. A shape beyond [`MAX_WINDOW_X`] planes, `u16` rows or [`MAX_COLUMN`] values
    /// gets [`RowWindow::all`].
    ///
    /// Errors: [`KernelError::Len`] for the input or a bias/multiplier/shift slice of the wrong
    /// length, [`KernelError::BadRange`] for a column of the wrong size.
    pub fn active(
        shape: &Conv3dShape,
        input: &[i8],
        p: &ConvI8<'_>,
        col: &Column,
    ) -> Result<Self, KernelError> {
        let g = shape.geom();
        check_len(Buffer::Input, g.cin * g.in_vox(), input.len())?;
        check_len(Buffer::Weights, g.cout * g.cin * g.kk(), p.weights.len())?;
        check_len(Buffer::Bias, g.cout, p.bias.len())?;
        check_len(Buffer::Multipliers, g.cout, p.mult.len())?;
        check_len(Buffer::Shifts, g.cout, p.shift.len())?;
        let [a0, a1, a2] = g.ax;
        if col.c != g.cin || col.n != a2.n_in {
            return Err(KernelError::BadRange);
        }
        if a0.n_out > MAX_WINDOW_X
            || a0.n_in > MAX_WINDOW_X
            || a1.n_out > usize::from(u16::MAX)
            || g.cout * a2.n_out > MAX_COLUMN
        {
            return Ok(Self::all());
        }
        let zp_only = col.values().iter().all(|&v| i32::from(v) == p.zp_in);
        // Active input rows per input x-plane: (lo, hi), lo >= hi when none.
        let mut act = [(0u16, 0u16); MAX_WINDOW_X];
        let (n1, n2) = (a1.n_in, a2.n_in);
        let in_vox = g.in_vox().max(1);
        let row_active = |ix: usize, iy: usize| {
            let off = (ix * n1 + iy) * n2;
            input
                .chunks_exact(in_vox)
                .zip(col.values().chunks_exact(n2.max(1)))
                .any(|(ch, pc)| differs(ch.get(off..off + n2).unwrap_or(&[]), pc))
        };
        for (ix, a) in act.iter_mut().enumerate().take(a0.n_in) {
            if let Some(lo) = (0..n1).find(|&iy| row_active(ix, iy)) {
                let hi = (lo..n1).rev().find(|&iy| row_active(ix, iy)).unwrap_or(lo);
                *a = (lo as u16, (hi + 1) as u16);
            }
        }
        let (t0, t1) = (TapTable::new(&a0), TapTable::new(&a1));
        let interior = |t: &TapTable| {
            let lo = t.taps().iter().map(|r| r.lo).max().unwrap_or(0);
            let hi = t.taps().iter().map(|r| r.hi).min().unwrap_or(0);
            (lo, hi.max(lo))
        };
        let ((x_lo, x_hi), (y_lo, y_hi)) = (interior(&t0), interior(&t1));
        let no1 = a1.n_out;
        let mut w = Self::all();
        w.n0 = a0.n_out;
        let mut v0 = [(0usize, 0usize); super::MAX_K];
        for (o0, runs) in w.runs.iter_mut().enumerate().take(a0.n_out) {
            if !zp_only && !(x_lo..x_hi).contains(&o0) {
                *runs = [(0, no1 as u16), (0, 0), (0, 0)];
                continue;
            }
            let (mut lo, mut hi) = (usize::MAX, 0);
            let nv = t0.valid_at(o0, &mut v0);
            for &(_, ix) in v0.iter().take(nv) {
                if let Some(&(alo, ahi)) = act.get(ix) {
                    if alo < ahi {
                        lo = lo.min(usize::from(alo));
                        hi = hi.max(usize::from(ahi));
                    }
                }
            }
            let mid = if lo < hi {
                out_rows(&t1, lo, hi)
            } else {
                (0, 0)
            };
            *runs = if zp_only {
                [mid, (0, 0), (0, 0)].map(to_u16)
            } else {
                merge([(0, y_lo), mid, (y_hi, no1)])
            };
        }
        w.out = out_column(g, p, col, zp_only);
        Ok(w)
    }

    /// The runs `(lo, hi)` of output rows of plane `o0` to compute, for an output of `n1` rows
    /// (empty runs have `lo >= hi`).
    pub fn runs(&self, o0: usize, n1: usize) -> [(usize, usize); RUNS] {
        if self.n0 == 0 {
            return [(0, n1), (0, 0), (0, 0)];
        }
        let r = match self.runs.get(o0) {
            Some(r) if o0 < self.n0 => *r,
            _ => [(0, 0); RUNS],
        };
        r.map(|(lo, hi)| (usize::from(lo).min(n1), usize::from(hi).min(n1)))
    }

    /// Output rows computed in plane `o0` of an output of `n1` rows per plane.
    pub fn computed_in(&self, o0: usize, n1: usize) -> usize {
        self.runs(o0, n1)
            .iter()
            .map(|&(lo, hi)| hi.saturating_sub(lo))
            .sum()
    }

    /// Output rows computed, of `n1` rows per plane over `n0` planes.
    pub fn computed(&self, n0: usize, n1: usize) -> usize {
        (0..n0).map(|o0| self.computed_in(o0, n1)).sum()
    }

    /// The value `[cout][z]` of every row outside the runs: the inactive column of the output,
    /// for the window of the next conv (`None` for [`RowWindow::all`]).
    pub fn output_column(&self) -> Option<&Column> {
        (self.n0 > 0).then_some(&self.out)
    }

    /// The window restricted to output channels `c0..c0 + n` (same rows; the skipped rows'
    /// value of those channels): for a conv split by output channels. `None` when the
    /// channels are out of range.
    pub fn channels(&self, c0: usize, n: usize) -> Option<Self> {
        let mut w = self.clone();
        if self.n0 == 0 {
            return Some(w);
        }
        if c0.checked_add(n)? > self.out.c {
            return None;
        }
        let no2 = self.out.n;
        let src = self.out.v.get(c0 * no2..(c0 + n).checked_mul(no2)?)?;
        w.out.v.get_mut(..src.len())?.copy_from_slice(src);
        w.out.c = n;
        Some(w)
    }

    /// The window of output x-planes `first..first + n` renumbered from 0 (same inactive
    /// column; planes past this window's end compute no rows): for a conv run on a slab of
    /// x-planes of its input, as the host's two-thread split does. The window that computes
    /// everything stays so. `None` when `n` is above [`MAX_WINDOW_X`] or `first + n` overflows.
    pub fn planes(&self, first: usize, n: usize) -> Option<Self> {
        if n > MAX_WINDOW_X {
            return None;
        }
        first.checked_add(n)?;
        let mut w = self.clone();
        if self.n0 == 0 {
            return Some(w);
        }
        for (j, r) in w.runs.iter_mut().enumerate() {
            *r = match self.runs.get(first + j) {
                Some(src) if j < n && first + j < self.n0 => *src,
                _ => [(0, 0); RUNS],
            };
        }
        w.n0 = n;
        Some(w)
    }

    /// Checks that the window was made for an output of `g`'s size.
    pub(crate) fn check(&self, g: &Geom) -> Result<(), KernelError> {
        let ok = self.n0 == 0
            || (self.n0 == g.ax[0].n_out && self.out.c == g.cout && self.out.n == g.ax[2].n_out);
        if ok {
            Ok(())
        } else {
            Err(KernelError::BadRange)
        }
    }
}

fn to_u16((lo, hi): (usize, usize)) -> (u16, u16) {
    (lo as u16, hi as u16)
}

/// Sorts and merges three row runs (empty ones dropped) into at most three disjoint runs.
fn merge(mut r: [(usize, usize); RUNS]) -> [(u16, u16); RUNS] {
    r.sort_unstable_by_key(|&(lo, hi)| if lo < hi { lo } else { usize::MAX });
    let mut out = [(0u16, 0u16); RUNS];
    let mut n = 0usize;
    for (lo, hi) in r {
        if lo >= hi {
            continue;
        }
        match n.checked_sub(1).and_then(|i| out.get_mut(i)) {
            Some(last) if lo <= usize::from(last.1) => {
                last.1 = last.1.max(hi as u16);
            }
            _ => {
                if let Some(o) = out.get_mut(n) {
                    *o = to_u16((lo, hi));
                    n += 1;
                }
            }
        }
    }
    out
}

/// True when the values at the start of `row` differ from `want` (a short `row` never, after
/// the length check).
#[inline]
fn differs(row: &[i8], want: &[i8]) -> bool {
    row.iter()
        .zip(want)
        .fold(0u8, |a, (&v, &w)| a | (v ^ w) as u8)
        != 0
}

/// The output rows that read an input row in `lo..hi` through some tap of the axis, as one
/// half-open range (a superset when the taps leave gaps, which is still exact).
fn out_rows(t: &TapTable, lo: usize, hi: usize) -> (usize, usize) {
    let s = t.stride().max(1);
    let (mut a, mut b) = (usize::MAX, 0);
    for r in t.taps() {
        // Output o in r.lo..r.hi reads input r.start + (o - r.lo) * s.
        if r.lo >= r.hi || hi == 0 || hi - 1 < r.start {
            continue;
        }
        let first = r.lo + lo.saturating_sub(r.start).div_ceil(s);
        let last = (r.lo + (hi - 1 - r.start) / s).min(r.hi - 1);
        if first <= last {
            a = a.min(first);
            b = b.max(last + 1);
        }
    }
    if a < b {
        (a, b)
    } else {
        (0, 0)
    }
}

/// `K[co][oz]`: the output of a row whose taps all lie inside the volume (or read the zero
/// point) and read only columns equal to `col`: the same integer sum as the kernels
/// (`sum w * (x - zp_in)` over the valid taps, then `requant(acc + bias)`).
fn out_column(g: &Geom, p: &ConvI8<'_>, col: &Column, zp_only: bool) -> Column {
    let [a0, a1, a2] = g.ax;
    let mut k = Column {
        c: g.cout,
        n: a2.n_out,
        v: [0; MAX_COLUMN],
    };
    let lo_clamp = if p.relu { p.zp_out } else { -128 };
    let t2 = TapTable::new(&a2);
    let (kk, k12) = (g.kk(), a1.k * a2.k);
    let mut vz = [(0usize, 0usize); super::MAX_K];
    for co in 0..g.cout {
        let b = p.bias.get(co).copied().unwrap_or(0);
        let m = p.mult.get(co).copied().unwrap_or(0);
        let s = p.shift.get(co).copied().unwrap_or(0);
        for oz in 0..a2.n_out {
            let mut acc = 0i32;
            if !zp_only {
                let nz = t2.valid_at(oz, &mut vz);
                for ci in 0..g.cin {
                    for &(k2, iz) in vz.iter().take(nz) {
                        let x = i32::from(col.v.get(ci * a2.n_in + iz).copied().unwrap_or(0));
                        let d = x - p.zp_in;
                        for k0 in 0..a0.k {
                            for k1 in 0..a1.k {
                                let wi = (co * g.cin + ci) * kk + k0 * k12 + k1 * a2.k + k2;
                                acc += i32::from(p.weights.get(wi).copied().unwrap_or(0)) * d;
                            }
                        }
                    }
                }
            }
            if let Some(v) = k.v.get_mut(co * a2.n_out + oz) {
                *v = requantize_i8(acc.saturating_add(b), m, s, p.zp_out, lo_clamp);
            }
        }
    }
    k
}

/// Writes the window's output column to every output row outside its runs; `out` is
/// `[cout][x][y][z]` of `g`'s output.
pub(crate) fn fill_outside(g: &Geom, rows: &RowWindow, out: &mut [i8]) {
    if rows.n0 == 0 {
        return;
    }
    let [a0, a1, a2] = g.ax;
    let (no1, no2) = (a1.n_out, a2.n_out);
    let chan_len = g.out_vox();
    for (co, out_c) in out
        .chunks_exact_mut(chan_len.max(1))
        .enumerate()
        .take(g.cout)
    {
        let k = rows.out.v.get(co * no2..(co + 1) * no2).unwrap_or(&[]);
        for o0 in 0..a0.n_out {
            let base = o0 * no1 * no2;
            let mut fill = |from: usize, to: usize| {
                let Some(dst) = out_c.get_mut(base + from * no2..base + to * no2) else {
                    return;
                };
                // Rows of 16, 8 or 4 as fixed-size stores (a copy of a run-time length is a
                // call of the target's memcpy, byte-wise for short rows).
                let done = match no2 {
                    16 => fill_rows::<16>(dst, k),
                    8 => fill_rows::<8>(dst, k),
                    4 => fill_rows::<4>(dst, k),
                    _ => false,
                };
                if !done {
                    for d in dst.chunks_exact_mut(no2.max(1)) {
                        if d.len() == k.len() {
                            d.copy_from_slice(k);
                        }
                    }
                }
            };
            // The runs are disjoint and increasing: fill the gaps between them.
            let mut y = 0;
            for (lo, hi) in rows.runs(o0, no1) {
                if lo < hi {
                    fill(y, lo);
                    y = hi;
                }
            }
            fill(y, no1);
        }
    }
}

/// `dst` (a multiple of `N` long) as copies of the `N` values `k`; `false` (nothing written)
/// when `k` is not `N` long.
#[inline(always)]
fn fill_rows<const N: usize>(dst: &mut [i8], k: &[i8]) -> bool {
    let Ok(k) = <&[i8; N]>::try_from(k) else {
        return false;
    };
    for d in dst.chunks_exact_mut(N) {
        if let Ok(d) = <&mut [i8; N]>::try_from(d) {
            *d = *k;
        }
    }
    true
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::reference_i8;
    use super::super::testutil::{cases, OwnedConv as Owned, Rng};
    use super::*;
    use crate::config::Dims3;

    /// Random conv parameters of `sh`: full-range weights, small biases, multiplier 0.5.
    fn random_owned(r: &mut Rng, sh: &Conv3dShape, zp_in: i32) -> Owned {
        let cout = sh.geom().cout;
        let mut w = vec![0i8; sh.weight_len()];
        r.fill_i8(&mut w, -128, 127);
        Owned {
            w,
            bias: (0..cout).map(|_| r.i32_in(-5000, 5000)).collect(),
            mult: vec![1 << 30; cout],
            shift: (0..cout).map(|_| r.i32_in(4, 10)).collect(),
            zp_in,
            zp_out: r.i32_in(-128, 127),
            relu: r.below(2) == 0,
        }
    }

    /// On random shapes (strides, dilations, paddings) and inputs that are a random column
    /// (or the zero point) except in a few boxes: the windowed reference conv equals the full
    /// one, and two chained windows (the second from the first's output column) too.
    #[test]
    fn windowed_convs_equal_full_convs_and_chain() {
        let mut r = Rng::new(0xF0F0);
        let mut n = 0;
        while n < cases(400, 20) {
            let Some((sh, dims)) = r.window_conv(9, Dims3 { x: 9, y: 12, z: 10 }) else {
                continue;
            };
            let (cin, cout) = (sh.geom().cin, sh.geom().cout);
            let zp = r.i32_in(-128, 127);
            let (col, x) = r.column_volume(cin, dims, zp as i8, 3);
            let q = random_owned(&mut r, &sh, zp);
            let win = RowWindow::active(&sh, &x, &q.conv(), &col).unwrap();
            let mut full = vec![0i8; sh.output_len()];
            reference_i8::conv3d(&sh, &x, &q.conv(), &mut full).unwrap();
            let mut got = vec![0x55i8; sh.output_len()];
            reference_i8::conv3d_rows(&sh, &x, &q.conv(), &win, &mut got).unwrap();
            assert_eq!(got, full, "{sh:?}");
            // Chain: a 3x3x3 conv on the output, with the output column as its inactive one.
            let od = sh.output();
            let Ok(sh2) = Conv3dShape::new(cout, r.usize_in(1, 5), od, 3, 1, 1, 1) else {
                continue;
            };
            let q2 = random_owned(&mut r, &sh2, q.zp_out);
            let col2 = win.output_column().unwrap();
            let win2 = RowWindow::active(&sh2, &full, &q2.conv(), col2).unwrap();
            let mut full2 = vec![0i8; sh2.output_len()];
            reference_i8::conv3d(&sh2, &full, &q2.conv(), &mut full2).unwrap();
            let mut got2 = vec![0x55i8; sh2.output_len()];
            reference_i8::conv3d_rows(&sh2, &full, &q2.conv(), &win2, &mut got2).unwrap();
            assert_eq!(got2, full2, "chained after {sh:?}");
            n += 1;
        }
    }

    #[test]
    fn windows_of_constant_inputs_and_borders() {
        let sh = Conv3dShape::new(2, 3, Dims3 { x: 4, y: 5, z: 6 }, 3, 1, 1, 1).unwrap();
        let q = Owned {
            w: vec![1; sh.weight_len()],
            bias: vec![0; 3],
            mult: vec![1 << 30; 3],
            shift: vec![0; 3],
            zp_in: -7,
            zp_out: 0,
            relu: false,
        };
        let x = vec![-7i8; sh.input_len()];
        let zp_col = Column::uniform(2, 6, -7).unwrap();
        let w = RowWindow::active(&sh, &x, &q.conv(), &zp_col).unwrap();
        assert_eq!(w.computed(4, 5), 0);
        assert_eq!(RowWindow::all().runs(2, 5), [(0, 5), (0, 0), (0, 0)]);
        assert_eq!(RowWindow::all().computed(4, 5), 20);
        // One active input voxel at (x 1, y 3) touches output planes 0..=2, rows 2..=4.
        let mut x1 = x.clone();
        x1[((4 + 1) * 5 + 3) * 6 + 2] = 9;
        let w = RowWindow::active(&sh, &x1, &q.conv(), &zp_col).unwrap();
        assert_eq!(w.runs(0, 5)[0], (2, 5));
        assert_eq!(w.runs(3, 5)[0], (0, 0));
        // A constant input that is not the zero point: the padding differs from it, so the
        // border planes and rows are computed and the interior (planes 1, 2; rows 1..4) not.
        let col = Column::uniform(2, 6, 3).unwrap();
        let x3 = vec![3i8; sh.input_len()];
        let w = RowWindow::active(&sh, &x3, &q.conv(), &col).unwrap();
        assert_eq!(w.runs(0, 5)[0], (0, 5));
        assert_eq!(w.runs(1, 5), [(0, 1), (4, 5), (0, 0)]);
        assert_eq!(w.computed(4, 5), 5 + 2 + 2 + 5);
        // Interior value: 2 channels x 27 taps x (3 - (-7)) = 540 (z borders: 360).
        let k = w.output_column().unwrap().values();
        assert_eq!(&k[..6], &[127, 127, 127, 127, 127, 127]);
        // A channel split keeps the rows and takes its channels' part of the column.
        let part = w.channels(1, 2).unwrap();
        assert_eq!(part.output_column().unwrap().values(), &k[6..18]);
        assert_eq!(part.runs(1, 5), w.runs(1, 5));
        assert!(w.channels(2, 2).is_none());
        // A slab of planes renumbers them and computes nothing past the window's planes.
        let slab = w.planes(1, 4).unwrap();
        assert_eq!(slab.runs(0, 5), w.runs(1, 5));
        assert_eq!(slab.runs(2, 5), w.runs(3, 5));
        assert_eq!(slab.runs(3, 5), [(0, 0); 3]);
        assert_eq!(slab.output_column(), w.output_column());
        assert_eq!(RowWindow::all().planes(3, 2), Some(RowWindow::all()));
        assert!(w.planes(0, MAX_WINDOW_X + 1).is_none());
    }

    #[test]
    fn merge_sorts_and_joins_runs() {
        assert_eq!(merge([(0, 1), (3, 6), (5, 8)]), [(0, 1), (3, 8), (0, 0)]);
        assert_eq!(merge([(0, 1), (0, 0), (7, 8)]), [(0, 1), (7, 8), (0, 0)]);
        assert_eq!(merge([(0, 2), (1, 9), (8, 9)]), [(0, 9), (0, 0), (0, 0)]);
        assert_eq!(merge([(0, 0), (0, 0), (0, 0)]), [(0, 0); 3]);
    }

    #[test]
    fn window_errors_are_typed() {
        let sh = Conv3dShape::new(2, 3, Dims3 { x: 4, y: 5, z: 6 }, 3, 1, 1, 1).unwrap();
        let mut r = Rng::new(1);
        let q = random_owned(&mut r, &sh, 0);
        let x = vec![0i8; sh.input_len()];
        let col = Column::uniform(2, 6, 0).unwrap();
        assert!(matches!(
            RowWindow::active(&sh, &x[1..], &q.conv(), &col),
            Err(KernelError::Len { .. })
        ));
        let bad = Column::uniform(3, 6, 0).unwrap();
        assert_eq!(
            RowWindow::active(&sh, &x, &q.conv(), &bad),
            Err(KernelError::BadRange)
        );
        let other = Conv3dShape::new(2, 3, Dims3 { x: 5, y: 5, z: 6 }, 3, 1, 1, 1).unwrap();
        let w = RowWindow::active(&sh, &x, &q.conv(), &col).unwrap();
        assert_eq!(w.check(other.geom()), Err(KernelError::BadRange));
        assert!(Column::uniform(MAX_COLUMN, 2, 0).is_none());
    }
}
