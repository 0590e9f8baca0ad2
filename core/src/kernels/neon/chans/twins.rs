//! The lane-by-lane twins of the assembly row loops (hosts other than aarch64): the algorithm
//! the row loops of `asm` implement, tested against the reference on any host.

use super::*;

impl Fast {
    /// The lane-by-lane twin of the assembly row loops: per block of output channels and of
    /// 4 outputs along z, the accumulators of [`Fast::rows8_lanes`] / [`Fast::rows16_lanes`],
    /// then the loops' epilogue ([`requant_block`]).
    pub(super) fn row_lanes(
        &self,
        cache: &RowCache,
        nrow: usize,
        n: usize,
        off: usize,
        chan_len: usize,
        out: &mut [i8],
    ) -> Option<()> {
        let zvec = ZB * self.stride * self.cin / 16;
        for cb in 0..self.ncb {
            for zb in 0..n.div_ceil(ZB) {
                let at = zb * zvec;
                let acc = match (self.cin, self.stride) {
                    (8, 1) => self.rows8_lanes::<3>(cache, nrow, cb, at),
                    (8, _) => self.rows8_lanes::<5>(cache, nrow, cb, at),
                    (16, 1) => self.rows16_lanes::<6>(cache, nrow, cb, at),
                    (16, _) => self.rows16_lanes::<9>(cache, nrow, cb, at),
                    _ => self.taps_lanes(cache, nrow, cb, zb * zvec * 16),
                }?;
                let q = requant_block(&acc, self.rq.get(cb)?);
                for (c, qc) in q.iter().enumerate() {
                    let at = (cb * CB + c) * chan_len + off + zb * ZB;
                    let valid = ZB.min(n - zb * ZB);
                    out.get_mut(at..at + valid)?
                        .copy_from_slice(qc.get(..valid)?);
                }
            }
        }
        Some(())
    }

    /// The lane-by-lane twin of [`Fast::rows8`] (the algorithm the assembly loop implements,
    /// tested against the reference on any host).
    #[inline(always)]
    fn rows8_lanes<const NA: usize>(
        &self,
        cache: &RowCache,
        nrow: usize,
        cb: usize,
        at: usize,
    ) -> Option<Acc> {
        let mut acc = [[lanes::splat(0); ZB]; CB];
        // The windows of one row: `[kz0 | kz1]` per output, the `kz2` voxel and its half.
        let windows = |r: usize| -> Option<([lanes::T; ZB], [lanes::T; ZB], [bool; ZB])> {
            let a = cache.row(r).get(at..at + NA)?;
            let v = lanes::ld16n(<&[[i8; 16]; NA]>::try_from(a).ok()?);
            Some(if NA == 3 {
                (
                    [v[0], lanes::ext8(v[0], v[1]), v[1], lanes::ext8(v[1], v[2])],
                    [v[1], v[1], v[2], v[2]],
                    [false, true, false, true],
                )
            } else {
                (
                    [v[0], v[1], v[2], v[3]],
                    [v[1], v[2], v[3], v[NA - 1]],
                    [false; ZB],
                )
            })
        };
        let mut r = 0;
        while r < nrow {
            // Two rows at a time: their `kz2` products share one i16 vector (4 products per
            // `sadalp` lane pair, each at most 128 * 127: within i16).
            let step = if r + 1 < nrow { 2 } else { 1 };
            let win = [windows(r)?, windows((r + 1).min(nrow - 1))?];
            for (c, accs) in acc.iter_mut().enumerate() {
                for z in 0..ZB {
                    let mut u = [0i16; 8];
                    for (i, (q, rem, hi)) in win.iter().enumerate().take(step) {
                        let at = cb * nrow * CB * 2 + pos8(nrow, r + i, c);
                        let wc = <&[[i8; 16]; 2]>::try_from(self.w.get(at..at + 2)?).ok()?;
                        let [wq, wr] = lanes::ld16n(wc);
                        let t = lanes::smlal_hi(lanes::smull_lo(q[z], wq), q[z], wq);
                        accs[z] = lanes::sadalp(accs[z], t);
                        let p = if hi[z] {
                            lanes::smull_hi(rem[z], wr)
                        } else {
                            lanes::smull_lo(rem[z], wr)
                        };
                        for (uj, pj) in u.iter_mut().zip(p) {
                            *uj = uj.wrapping_add(pj);
                        }
                    }
                    accs[z] = lanes::sadalp(accs[z], u);
                }
            }
            r += step;
        }
        Some(acc)
    }

    /// The lane-by-lane twin of [`Fast::rows16`] (the algorithm the assembly loop implements,
    /// tested against the reference on any host).
    #[inline(always)]
    fn rows16_lanes<const NA: usize>(
        &self,
        cache: &RowCache,
        nrow: usize,
        cb: usize,
        at: usize,
    ) -> Option<Acc> {
        let s = if NA == 6 { 1 } else { 2 };
        let mut acc = [[lanes::splat(0); ZB]; CB];
        for r in 0..nrow {
            let a = cache.row(r).get(at..at + NA)?;
            let a = <&[[i8; 16]; NA]>::try_from(a).ok()?;
            let base = (cb * nrow + r) * CB * 3;
            let w = self.w.get(base..base + 12)?;
            let w = <&[[i8; 16]; 12]>::try_from(w).ok()?;
            let v = lanes::ld16n(a);
            for (c, accs) in acc.iter_mut().enumerate() {
                let wc = <&[[i8; 16]; 3]>::try_from(w.get(3 * c..3 * c + 3)?).ok()?;
                let wv = lanes::ld16n(wc);
                for (z, a) in accs.iter_mut().enumerate() {
                    for (k, &wk) in wv.iter().enumerate() {
                        let x = v.get(s * z + k).copied().unwrap_or(v[0]);
                        *a = lanes::sadalp(*a, lanes::smlal_hi(lanes::smull_lo(x, wk), x, wk));
                    }
                }
            }
        }
        Some(acc)
    }

    /// The twin of the 24- and 32-channel loops (z stride 1 or 2, any dilation): per input
    /// row and z tap (a row of the loop), the voxels of the block's 4 outputs as 32 bytes
    /// each (24 channels: the first 24), `smull` + `smlal2` on the first 16 channels and
    /// `smull` + `smlal2` (24: `smull`) on the rest, 2 `sadalp`, per output and channel; `at`:
    /// the block's first byte in the rows.
    #[inline(always)]
    fn taps_lanes(&self, cache: &RowCache, nrow: usize, cb: usize, at: usize) -> Option<Acc> {
        let (cin, s) = (self.cin, self.stride);
        let mut acc = [[lanes::splat(0); ZB]; CB];
        for r in 0..nrow {
            let row = cache.row(r).as_flattened();
            for k in 0..3 {
                let base = ((cb * nrow + r) * 3 + k) * CB * 2;
                let w = <&[[i8; 16]; 8]>::try_from(self.w.get(base..base + 8)?).ok()?;
                let wv = lanes::ld16n(w);
                for z in 0..ZB {
                    let a0 = at + k * self.dil * cin + z * s * cin;
                    let a = <&[i8; 32]>::try_from(row.get(a0..a0 + 32)?).ok()?;
                    let [x0, x1] =
                        lanes::ld16n(&[a[..16].try_into().ok()?, a[16..].try_into().ok()?]);
                    for (c, accs) in acc.iter_mut().enumerate() {
                        let (w0, w1) = (wv[2 * c], wv[2 * c + 1]);
                        let t = lanes::smlal_hi(lanes::smull_lo(x0, w0), x0, w0);
                        let u = if cin == 24 {
                            lanes::smull_lo(x1, w1)
                        } else {
                            lanes::smlal_hi(lanes::smull_lo(x1, w1), x1, w1)
                        };
                        accs[z] = lanes::sadalp(lanes::sadalp(accs[z], t), u);
                    }
                }
            }
        }
        Some(acc)
    }
}

/// The epilogue of the assembly row loops, lane by lane: the 4 x 4 accumulators' lanes summed
/// by `addp` into one vector of the 4 channels per output z, `sqadd` of the folded bias,
/// `sqshl`, `sqrdmulh`, the sign fixup, `srshl`, `sqadd` of the zero point, the saturating
/// narrows to bytes and the lower clamp; `[c][z]`.
fn requant_block(acc: &Acc, rq: &RqV) -> [[i8; ZB]; CB] {
    let [bias, left, mult, shift, zp, lo] = rq.0;
    let s: [lanes::A; ZB] = core::array::from_fn(|z| {
        lanes::addp(
            lanes::addp(acc[0][z], acc[1][z]),
            lanes::addp(acc[2][z], acc[3][z]),
        )
    });
    core::array::from_fn(|c| {
        core::array::from_fn(|z| {
            let x = s[z][c].saturating_add(bias[c]);
            let x = (i64::from(x) << left[c]).clamp(i32::MIN.into(), i32::MAX.into()) as i32;
            let x = lanes::qrdmulh(x, mult[c]);
            let x = lanes::rshr(x.saturating_add((x & shift[c]) >> 31), -shift[c]);
            let lo = lo[c].to_ne_bytes()[0] as i8;
            (x.saturating_add(zp[c]).clamp(-128, 127) as i8).max(lo)
        })
    })
}
