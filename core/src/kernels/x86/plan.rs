//! The tile plan of the SIMD int8 convs: which input the kernels stage, where, and in which
//! order the packed weights are read. Pure safe arithmetic; no SIMD here.
//!
//! ## The idea
//!
//! The SIMD dot-product instructions (`vpdpbusd`, `vpmaddwd`) reduce over the bytes (words) of
//! one 32-bit lane, so the reduction axis must be innermost in memory; the activations are
//! channel-major `[c][x][y][z]`. The kernels therefore *stage* the input, one x slice at a
//! time, into a stack tile where each 32-bit word holds `cpd` consecutive input channels of
//! one voxel (4 u8 for VNNI, 2 i16 for AVX2), with the padding written out as real zeros
//! (the input zero point). Convolution is then, per output lane, a sum over the words of the
//! taps times broadcast packed weights, with no branch and no border case in the inner loop.
//!
//! Strides are removed at staging time: rows (y) and columns (z) are split into `s` phases
//! (polyphase decomposition), so that a tap `(k1, k2)` of consecutive outputs reads
//! *consecutive* words of one phase plane. Small rows (`no2 < lanes`) are packed several to a
//! vector (`rows_per_unit`), gathered by one two-source permute from a fixed index pattern.
//! Slices along x live in a ring of `span0 = (k0 - 1) d0 + 1` slots, each staged once per
//! y-tile. Taps along x that fall in the padding are skipped; the kernels add their exact
//! contribution through the per-slice initial accumulator instead.
//!
//! Tile layout (words): `[slot][group][row phase][col phase][row][col]`, a phase plane having
//! `ry` rows of `cz` words.

use super::super::rows::RowWindow;
use super::super::shapes::{Axis, Geom};
use super::super::MAX_K;

/// Words of the stack tile (96 KiB).
pub(crate) const TILE_WORDS: usize = 24 * 1024;
/// Words of the packed-weight buffer (64 KiB).
pub(crate) const WPK_WORDS: usize = 16 * 1024;
/// Most `(group, k1, k2)` taps per x tap.
pub(crate) const MAX_INNER: usize = 1024;
/// Output channels per register block.
pub(crate) const NB: usize = 8;
/// Most output channels of an accelerated conv (bounds the per-channel tables).
pub(crate) const MAX_COUT: usize = 256;
/// Most ring slots along x (`(k0 - 1) * d0 + 1`).
pub(crate) const MAX_SLOTS: usize = 16;

/// How a flavor packs rows narrower than a vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum RowPacking {
    /// Any number of rows per vector, gathered by a two-source permute over `2 * lanes` words
    /// (AVX-512 `vpermt2d`).
    Permute,
    /// Two rows of exactly `lanes / 2` outputs per vector, from two half-width loads (AVX2).
    Halves,
}

/// The staged-tile plan of one conv (see the module doc).
#[derive(Clone, Debug)]
pub(crate) struct TilePlan {
    /// Input channels.
    pub cin: usize,
    /// Channel groups (`ceil(cin / cpd)`).
    pub groups: usize,
    /// The three axes (x, y, z; a 2D conv has a trivial x).
    pub ax: [Axis; 3],
    /// Ring slots along x.
    pub nslots: usize,
    /// Output rows per y-tile.
    pub ty: usize,
    /// Rows of one phase plane.
    pub ry: usize,
    /// Words per phase-plane row.
    pub cz: usize,
    /// Words of one phase plane (`ry * cz`).
    pub plane: usize,
    /// Words of one slot.
    pub slot_words: usize,
    /// Lanes of one vector.
    pub lanes: usize,
    /// Output rows per vector (1: a vector is a chunk of one row).
    pub rows_per_unit: usize,
    /// Offset of every `(group, k1, k2)` tap inside a slot, in weight order.
    pub inner: [u32; MAX_INNER],
    /// Number of valid entries of `inner`.
    pub ninner: usize,
}

impl TilePlan {
    /// The plan for `g` with vectors of `lanes` words and `cpd` channels per word, or `None`
    /// when the conv does not fit the tile (the caller then runs the reference kernel).
    pub fn new(g: &Geom, lanes: usize, cpd: usize, packing: RowPacking) -> Option<Self> {
        let [a0, a1, a2] = g.ax;
        if g.cout > MAX_COUT || lanes == 0 || cpd == 0 {
            return None;
        }
        let groups = g.cin.div_ceil(cpd);
        let nslots = a0.dil.checked_mul(a0.k - 1)?.checked_add(1)?;
        if nslots > MAX_SLOTS {
            return None;
        }
        let extra = |a: &Axis| a.dil.checked_mul(a.k - 1).map(|e| e / a.stride);
        let cz = a2.n_out.checked_add(extra(&a2)?)?;
        let (no2, cz_l) = (a2.n_out, cz);
        let rows_per_unit = if no2 >= lanes {
            1
        } else {
            match packing {
                RowPacking::Permute => {
                    let by_lanes = lanes / no2;
                    let by_span = (2 * lanes - no2) / cz_l + 1;
                    by_lanes.min(by_span).max(1)
                }
                RowPacking::Halves if 2 * no2 == lanes && cz_l >= no2 => 2,
                RowPacking::Halves => 1,
            }
        };
        let ninner = groups.checked_mul(a1.k)?.checked_mul(a2.k)?;
        if ninner > MAX_INNER {
            return None;
        }
        let phases = a1.stride.checked_mul(a2.stride)?;
        let words_for = |ty: usize| -> Option<usize> {
            let ry = ty.checked_add(extra(&a1)?)?;
            nslots
                .checked_mul(groups)?
                .checked_mul(phases)?
                .checked_mul(ry)?
                .checked_mul(cz)?
                .checked_add(2 * lanes)
        };
        let fits = |ty: usize| words_for(ty).is_some_and(|w| w <= TILE_WORDS);
        let no1 = a1.n_out;
        let ty = if fits(no1) {
            no1
        } else {
            // Largest fitting tile height (binary search: words_for is increasing in ty).
            let (mut lo, mut hi) = (0usize, no1);
            while lo < hi {
                let mid = (lo + hi).div_ceil(2);
                if fits(mid) {
                    lo = mid;
                } else {
                    hi = mid - 1;
                }
            }
            if lo >= rows_per_unit {
                lo - lo % rows_per_unit
            } else {
                lo
            }
        };
        if ty == 0 {
            return None;
        }
        let ry = ty + extra(&a1)?;
        let plane = ry * cz;
        let slot_words = groups * phases * plane;
        let mut inner = [0u32; MAX_INNER];
        let mut n = 0;
        for gi in 0..groups {
            for k1 in 0..a1.k {
                for k2 in 0..a2.k {
                    let (t1, t2) = (k1 * a1.dil, k2 * a2.dil);
                    let (py, o1) = (t1 % a1.stride, t1 / a1.stride);
                    let (pz, o2) = (t2 % a2.stride, t2 / a2.stride);
                    let off = ((gi * a1.stride + py) * a2.stride + pz) * plane + o1 * cz + o2;
                    *inner.get_mut(n)? = u32::try_from(off).ok()?;
                    n += 1;
                }
            }
        }
        Some(TilePlan {
            cin: g.cin,
            groups,
            ax: g.ax,
            nslots,
            ty,
            ry,
            cz,
            plane,
            slot_words,
            lanes,
            rows_per_unit,
            inner,
            ninner,
        })
    }

    /// The inner tap offsets.
    pub fn inner(&self) -> &[u32] {
        self.inner.get(..self.ninner).unwrap_or(&[])
    }

    /// Number of x taps (`k0`).
    pub fn k0(&self) -> usize {
        self.ax[0].k
    }

    /// The valid x taps of output slice `o0`: `(k0, input slice)` pairs in `list`; returns how
    /// many.
    pub fn x_taps(&self, o0: usize, list: &mut [(usize, usize); MAX_K]) -> usize {
        let a = &self.ax[0];
        let mut n = 0;
        for k0 in 0..a.k {
            let p = o0 * a.stride + k0 * a.dil; // padded coordinate
            if p >= a.pad && p - a.pad < a.n_in {
                if let Some(slot) = list.get_mut(n) {
                    *slot = (k0, p - a.pad);
                    n += 1;
                }
            }
        }
        n
    }

    /// Input row read by phase row `(py, ry)` of the y-tile starting at output row `y0`, or
    /// `None` in the padding.
    pub fn input_row(&self, y0: usize, py: usize, ry: usize) -> Option<usize> {
        let a = &self.ax[1];
        let p = (y0 + ry) * a.stride + py;
        if p >= a.pad && p - a.pad < a.n_in {
            Some(p - a.pad)
        } else {
            None
        }
    }

    /// For column phase `pz`: the words `lo..hi` of a phase row read input columns
    /// `first, first + s2, ...`; the others are padding. Returns `(lo, hi, first)`.
    pub fn col_range(&self, pz: usize) -> (usize, usize, usize) {
        let a = &self.ax[2];
        let s = a.stride;
        // Word c reads padded column c * s + pz, input column c * s + pz - pad.
        let lo = a.pad.saturating_sub(pz).div_ceil(s);
        let hi = (a.n_in + a.pad).saturating_sub(pz).div_ceil(s).min(self.cz);
        let lo = lo.min(hi);
        let first = (lo * s + pz).saturating_sub(a.pad);
        (lo, hi, first)
    }

    /// Start of the phase-plane row `(g, py, pz, ry)` inside a slot.
    pub fn row_offset(&self, g: usize, py: usize, pz: usize, ry: usize) -> usize {
        ((g * self.ax[1].stride + py) * self.ax[2].stride + pz) * self.plane + ry * self.cz
    }

    /// The vectors ("units", see [`Units`]) of rows `first..end` of an output y-tile (offsets
    /// relative to the tile's first row).
    pub fn units_in(&self, first: usize, end: usize) -> Units {
        Units {
            rows: end,
            no2: self.ax[2].n_out,
            cz: self.cz,
            lanes: self.lanes,
            r: self.rows_per_unit,
            y: first,
            z0: 0,
        }
    }

    /// The runs of rows of output plane `o0` that `win` asks for inside the y-tile of `n` rows
    /// from output row `y0`, relative to `y0` (empty runs have `lo >= hi`); `None` when there
    /// are none.
    pub fn tile_runs(
        &self,
        win: &RowWindow,
        o0: usize,
        y0: usize,
        n: usize,
    ) -> Option<[(usize, usize); 3]> {
        let runs = win.runs(o0, self.ax[1].n_out).map(|(lo, hi)| {
            let (a, b) = (lo.max(y0), hi.min(y0 + n));
            if a < b {
                (a - y0, b - y0)
            } else {
                (0, 0)
            }
        });
        runs.iter().any(|&(a, b)| a < b).then_some(runs)
    }

    /// The permute pattern of a multi-row vector: lane `j` reads word `idx[j]` of the
    /// `2 * lanes` words at the vector's offset (unused lanes read word 0).
    pub fn permute_pattern(&self) -> [u32; 16] {
        let mut idx = [0u32; 16];
        let no2 = self.ax[2].n_out;
        if self.rows_per_unit > 1 {
            for (j, v) in idx.iter_mut().enumerate().take(self.rows_per_unit * no2) {
                *v = ((j / no2) * self.cz + j % no2) as u32;
            }
        } else {
            for (j, v) in idx.iter_mut().enumerate() {
                *v = j as u32;
            }
        }
        idx
    }
}

/// Iterator over the vectors of an output y-tile: `(tile offset, output offset, lanes)`; the
/// tile offset is relative to the tile's first phase row, the output offset to the start of
/// the tile's first output row in the channel's slice. Every unit's first lane is a valid
/// output, so its tile offset lies inside the phase plane.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Units {
    rows: usize,
    no2: usize,
    cz: usize,
    lanes: usize,
    r: usize,
    y: usize,
    z0: usize,
}

impl Iterator for Units {
    type Item = (usize, usize, usize);

    fn next(&mut self) -> Option<(usize, usize, usize)> {
        if self.y >= self.rows || self.no2 == 0 {
            return None;
        }
        if self.r <= 1 {
            let n = self.lanes.min(self.no2 - self.z0);
            let u = (self.y * self.cz + self.z0, self.y * self.no2 + self.z0, n);
            self.z0 += n;
            if self.z0 >= self.no2 {
                self.z0 = 0;
                self.y += 1;
            }
            Some(u)
        } else {
            let nr = self.r.min(self.rows - self.y);
            let u = (self.y * self.cz, self.y * self.no2, nr * self.no2);
            self.y += nr;
            Some(u)
        }
    }
}

/// Per output channel constants of an int8 conv: the requantization split into right and left
/// shifts, and the sums of the weights for the zero-point correction.
#[derive(Clone, Debug)]
pub(crate) struct ChannelConsts {
    /// `sum |w|` per output channel (for the no-overflow check).
    pub abs_sum: [i64; MAX_COUT],
    /// `sum w` per output channel and x tap (for the correction of skipped and +128 terms).
    pub sum_k0: [[i32; MAX_K]; MAX_COUT],
}

/// Packs the weights `[cout][cin][k0][k12]` of a conv (`k12 = k1 * k2` taps per x tap) for a
/// flavor with `cpd` channels per word, in the order `[block][k0][group][k12][c]`
/// (`c` < [`NB`]), zero for channels beyond `cin`/`cout`, and fills `consts`. Returns the
/// words used, or `None` when they exceed [`WPK_WORDS`] (or `cout` exceeds [`MAX_COUT`]).
///
/// `word(ws)` builds one 32-bit word from `cpd` weights (missing channels are 0).
#[allow(clippy::too_many_arguments)]
pub(crate) fn pack_weights(
    cin: usize,
    cpd: usize,
    k0n: usize,
    k12: usize,
    cout: usize,
    weights: &[i8],
    wpk: &mut [u32; WPK_WORDS],
    consts: &mut ChannelConsts,
    word: impl Fn(&[i8; 4]) -> u32,
) -> Option<usize> {
    let kk = k0n.checked_mul(k12)?;
    let groups = cin.div_ceil(cpd.max(1));
    let nblk = cout.div_ceil(NB);
    let total = nblk.checked_mul(kk)?.checked_mul(groups)?.checked_mul(NB)?;
    if total > WPK_WORDS || cout > MAX_COUT || k0n > MAX_K || cpd > 4 {
        return None;
    }
    for co in 0..cout {
        let w_co = weights.get(co * cin * kk..(co + 1) * cin * kk)?;
        *consts.abs_sum.get_mut(co)? = w_co.iter().map(|&w| i64::from(w).abs()).sum();
        let sums = consts.sum_k0.get_mut(co)?;
        for (k0, s) in sums.iter_mut().enumerate().take(k0n) {
            *s = (0..cin)
                .flat_map(|ci| {
                    let base = (ci * k0n + k0) * k12;
                    w_co.get(base..base + k12).unwrap_or(&[]).iter()
                })
                .map(|&w| i32::from(w))
                .sum();
        }
    }
    let mut i = 0;
    for blk in 0..nblk {
        for k0 in 0..k0n {
            for g in 0..groups {
                for k12i in 0..k12 {
                    for c in 0..NB {
                        let co = blk * NB + c;
                        let mut ws = [0i8; 4];
                        if co < cout {
                            for (t, w) in ws.iter_mut().enumerate().take(cpd) {
                                let ci = g * cpd + t;
                                if ci < cin {
                                    let idx = ((co * cin + ci) * k0n + k0) * k12 + k12i;
                                    *w = *weights.get(idx)?;
                                }
                            }
                        }
                        *wpk.get_mut(i)? = word(&ws);
                        i += 1;
                    }
                }
            }
        }
    }
    Some(i)
}

impl ChannelConsts {
    /// All zero.
    pub fn new() -> Self {
        ChannelConsts {
            abs_sum: [0; MAX_COUT],
            sum_k0: [[0; MAX_K]; MAX_COUT],
        }
    }
}

/// True when `bias + sum w (x - zp)` cannot leave i32 for any input: then the accumulator
/// may start at the bias (no saturating add needed) and every partial sum is exact.
pub(crate) fn bias_fold_ok(bias: &[i32], abs_sum: &[i64]) -> bool {
    bias.iter()
        .zip(abs_sum)
        .all(|(&b, &s)| i64::from(b).abs() + 255 * s <= i64::from(i32::MAX))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::super::shapes::Conv3dShape;
    use super::*;
    use crate::config::Dims3;

    #[test]
    fn slcf_l1_conv_fits_one_tile() {
        let s = Conv3dShape::new(
            8,
            8,
            Dims3 {
                x: 128,
                y: 128,
                z: 16,
            },
            3,
            1,
            1,
            1,
        )
        .unwrap();
        let p = TilePlan::new(s.geom(), 16, 4, RowPacking::Permute).unwrap();
        assert_eq!(
            (p.ty, p.ry, p.cz, p.nslots, p.rows_per_unit),
            (128, 130, 18, 3, 1)
        );
        let s = Conv3dShape::new(16, 16, Dims3 { x: 64, y: 64, z: 8 }, 3, 1, 1, 1).unwrap();
        let p = TilePlan::new(s.geom(), 16, 4, RowPacking::Permute).unwrap();
        assert_eq!((p.cz, p.rows_per_unit), (10, 2));
        let s = Conv3dShape::new(16, 32, Dims3 { x: 64, y: 64, z: 8 }, 3, 2, 1, 1).unwrap();
        let p = TilePlan::new(s.geom(), 16, 4, RowPacking::Permute).unwrap();
        assert_eq!((p.cz, p.ry, p.rows_per_unit), (5, 33, 4));
    }

    #[test]
    fn col_range_marks_exactly_the_valid_columns() {
        for n in 1..20 {
            for k in 1..=3 {
                for s in 1..=3 {
                    for pad in 0..=2 {
                        for d in 1..=2 {
                            let Ok(sh) =
                                Conv3dShape::new(1, 1, Dims3 { x: 1, y: 1, z: n }, k, s, pad, d)
                            else {
                                continue;
                            };
                            let Some(p) = TilePlan::new(sh.geom(), 16, 4, RowPacking::Permute)
                            else {
                                continue;
                            };
                            for pz in 0..s {
                                let (lo, hi, first) = p.col_range(pz);
                                for c in 0..p.cz {
                                    let col = (c * s + pz) as isize - pad as isize;
                                    let valid = col >= 0 && (col as usize) < n;
                                    assert_eq!(
                                        valid,
                                        (lo..hi).contains(&c),
                                        "n{n} k{k} s{s} p{pad}"
                                    );
                                    if valid {
                                        assert_eq!(col as usize, first + (c - lo) * s);
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}
