//! The NEON int8 3D conv for outputs of at most 4 values along z (SLCF-S's L3 convs `d2`, `e3`,
//! `u3`): two output rows per 8-lane vector.
//!
//! The general kernel ([`super::conv_rows`]) vectorizes 8 outputs along z, so a row of 4 fills
//! half a vector and every load goes through the per-lane gather. Here lanes 0-3 are row `o1`
//! and lanes 4-7 row `o1 + 1`. For every input channel and valid `(kx, ky)` tap, the two input
//! rows the pair reads (at most 8 values each) are loaded once into a 16-byte table (`ld1` x 2,
//! row `a` in bytes 0-7, row `b` in 8-15); each z tap then picks its 8 lanes with one `tbx`
//! from a precomputed index vector whose out-of-range entries (the z padding) keep the zero
//! point; a row in the y padding (or the missing second row of an odd run) is loaded as the
//! zero point. The multiply-accumulate, bias
//! start, requantization and the bit-exactness argument are those of the general kernel; the
//! two output rows are adjacent in memory, so one 8-byte store writes both.

use super::super::shapes::{ConvCall, Geom};
use super::{
    bias_fold_ok, block_params, lanes, lower_clamp, mla8, pack_block, requantized, MAX_TAPS, NB,
};

/// Index vector entry that selects nothing (the lane keeps the zero point).
const NONE: u8 = 0xFF;

/// True when [`conv_pairs`] handles `g`: at most 4 outputs and 8 inputs along z, z stride at
/// most 2.
pub(super) fn fits(g: &Geom) -> bool {
    let a2 = g.ax[2];
    a2.n_out <= 4 && a2.n_in <= 8 && a2.stride <= 2
}

/// The conv over a checked geometry that [`fits`], rows of `rows` only; `false` (nothing
/// written) when not accelerated.
pub(super) fn conv_pairs(c: &ConvCall<'_>, out: &mut [i8]) -> bool {
    let ConvCall { g, input, p, rows } = *c;
    let per_out = g.cin * g.kk();
    if !fits(g) || per_out > MAX_TAPS || !bias_fold_ok(p, per_out) {
        return false;
    }
    let [a0, a1, a2] = g.ax;
    let (n0, n1, n2) = (a0.n_in, a1.n_in, a2.n_in);
    let (no0, no1, no2) = (a0.n_out, a1.n_out, a2.n_out);
    let (k0n, k1n, k2n) = (a0.k, a1.k, a2.k);
    let kk = g.kk();
    let chan_len = no0 * no1 * no2;
    let zp = p.zp_in as i8;
    let zpv = lanes::splat8(zp);
    let lo = lower_clamp(p);
    // Per z tap: lane j (< 4) reads z = j * s + k2 * d - pad of row a (table byte z), lane
    // 4 + j the same z of row b (byte 8 + z); NONE outside the row or past the outputs.
    let mut idx = [[NONE; 8]; super::MAX_K];
    for (k2, ix) in idx.iter_mut().enumerate().take(k2n) {
        for j in 0..no2 {
            let z = j * a2.stride + k2 * a2.dil;
            if z >= a2.pad && z - a2.pad < n2 {
                ix[j] = (z - a2.pad) as u8;
                ix[4 + j] = (8 + z - a2.pad) as u8;
            }
        }
    }
    let idx = idx.map(|i| lanes::idx(&i));
    let idx = idx.get(..k2n).unwrap_or(&[]);
    // Input row `iy` of padded row `py`, when inside the volume.
    let in_row = |py: usize| (py >= a1.pad && py - a1.pad < n1).then(|| py - a1.pad);
    let mut wpk = [[0i16; NB]; MAX_TAPS];
    for c0 in (0..g.cout).step_by(NB) {
        pack_block(p.weights, per_out, c0, g.cout, &mut wpk);
        let ncout = NB.min(g.cout - c0);
        let (rq, bias) = block_params(p, c0, ncout, lo);
        for o0 in 0..no0 {
            for (y_lo, y_hi) in rows.runs(o0, no1) {
                let mut o1 = y_lo;
                while o1 < y_hi {
                    let pair = o1 + 1 < y_hi;
                    let mut acc_lo = bias.map(lanes::splat);
                    let mut acc_hi = bias.map(lanes::splat);
                    for ci in 0..g.cin {
                        for k0 in 0..k0n {
                            let px = o0 * a0.stride + k0 * a0.dil;
                            if px < a0.pad || px - a0.pad >= n0 {
                                continue;
                            }
                            let plane = (ci * n0 + px - a0.pad) * n1;
                            for k1 in 0..k1n {
                                let py = o1 * a1.stride + k1 * a1.dil;
                                let ra = in_row(py);
                                let rb = if pair { in_row(py + a1.stride) } else { None };
                                if ra.is_none() && rb.is_none() {
                                    continue;
                                }
                                let row8 = |r: Option<usize>| {
                                    r.and_then(|iy| {
                                        let s = (plane + iy) * n2;
                                        input.get(s..s + 8).and_then(|b| b.try_into().ok())
                                    })
                                    .map_or_else(|| row_padded(input, plane, r, n2, zp), lanes::ld8)
                                };
                                let t = lanes::table(row8(ra), row8(rb));
                                let wbase = ci * kk + (k0 * k1n + k1) * k2n;
                                let wrow = wpk.get(wbase..wbase + k2n).unwrap_or(&[]);
                                for (&ix, w) in idx.iter().zip(wrow) {
                                    let b = lanes::tbx(zpv, t, ix);
                                    let x = lanes::x_sub(b, zpv);
                                    mla8(&mut acc_lo, &mut acc_hi, x, lanes::w_from(w));
                                }
                            }
                        }
                    }
                    let n_rows = if pair { 2 } else { 1 };
                    for (c, b) in requantized(&acc_lo, &acc_hi, &rq, ncout) {
                        let base = (c0 + c) * chan_len + (o0 * no1 + o1) * no2;
                        for h in 0..n_rows {
                            let off = base + h * no2;
                            if let Some(dst) = out.get_mut(off..off + no2) {
                                dst.copy_from_slice(b.get(4 * h..4 * h + no2).unwrap_or(&[]));
                            }
                        }
                    }
                    o1 += n_rows;
                }
            }
        }
    }
    true
}

/// The row `(plane, iy)` of `n2` values padded with the zero point to 8 bytes (the slow path
/// for rows whose 8-byte load would run past the input; `None`: all zero point).
fn row_padded(input: &[i8], plane: usize, r: Option<usize>, n2: usize, zp: i8) -> lanes::B {
    let mut b = [zp; 8];
    if let Some(iy) = r {
        let s = (plane + iy) * n2;
        if let (Some(src), Some(dst)) = (input.get(s..s + n2), b.get_mut(..n2)) {
            dst.copy_from_slice(src);
        }
    }
    lanes::ld8(&b)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::super::testutil::{cases, Rng, RqVecs};
    use super::super::super::{reference_i8, RowWindow};
    use super::*;
    use crate::config::Dims3;

    /// Every shape the pair kernel takes (z of 1 to 8 with every kernel, stride, padding and
    /// dilation that gives at most 4 outputs, odd and even y, row windows), bit for bit
    /// against the reference.
    #[test]
    fn pair_conv_matches_reference() {
        let mut r = Rng::new(0x9A1);
        let (mut n, mut ran) = (0, 0);
        while n < cases(400, 20) {
            let Some((sh, dims)) = r.window_conv(12, Dims3 { x: 5, y: 9, z: 8 }) else {
                continue;
            };
            if !fits(sh.geom()) {
                continue;
            }
            let (cin, cout) = (sh.geom().cin, sh.geom().cout);
            let mut w = vec![0i8; sh.weight_len()];
            r.fill_i8(&mut w, -128, 127);
            let bias: Vec<i32> = (0..cout).map(|_| r.i32_in(-1 << 18, 1 << 18)).collect();
            let mult = vec![1 << 30; cout];
            let shift: Vec<i32> = (0..cout).map(|_| r.i32_in(6, 12)).collect();
            let any = r.i32_in(-128, 127);
            let zp_in = r.pick(&[-128, 127, any]);
            let rq = RqVecs { bias, mult, shift };
            let p = rq.conv(&w, zp_in, r.i32_in(-128, 127), r.below(2) == 0);
            let (col, x) = r.column_volume(cin, dims, zp_in as i8, 3);
            let rows = if r.below(2) == 0 {
                RowWindow::all()
            } else {
                RowWindow::active(&sh, &x, &p, &col).unwrap()
            };
            let mut want = vec![0i8; sh.output_len()];
            reference_i8::conv3d_rows(&sh, &x, &p, &rows, &mut want).unwrap();
            let mut fresh = vec![0x55i8; sh.output_len()];
            let call = ConvCall {
                g: sh.geom(),
                input: &x,
                p: &p,
                rows: &rows,
            };
            assert!(conv_pairs(&call, &mut fresh));
            super::super::super::rows::fill_outside(sh.geom(), &rows, &mut fresh);
            assert_eq!(fresh, want, "{sh:?}");
            ran += 1;
            n += 1;
        }
        assert!(ran > 100);
    }
}
