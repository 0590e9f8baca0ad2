//! The im2col gather of the fast convolutions: per axis, where each tap reads for a target
//! coordinate ([`AxisMap`]), and the column tiles built from those tables ([`Gather`]).

use super::*;

/// Where tap `kk` of one axis reads for target coordinate `t`: `src = (t * mul + off) / div`
/// for `t` in `lo..hi` where `t * mul + off` is a multiple of `div` — the forward
/// (`mul` = stride, `div` 1) and the input gradient (`mul` 1, `div` = stride, so that a
/// strided conv's input position is read by every `div`-th tap position only) alike.
#[derive(Clone, Copy, Debug)]
pub(super) struct AxisMap {
    pub(super) lo: usize,
    pub(super) hi: usize,
    pub(super) mul: usize,
    pub(super) off: isize,
    pub(super) div: usize,
}

impl AxisMap {
    /// Source coordinate of target coordinate `t`, if any.
    #[inline]
    pub(super) fn src(&self, t: usize) -> Option<usize> {
        if t < self.lo || t >= self.hi {
            return None;
        }
        let v = (t * self.mul) as isize + self.off;
        let v = usize::try_from(v).ok()?;
        (v % self.div == 0).then_some(v / self.div)
    }

    /// The first valid target coordinate `>= t` (or `hi`).
    #[inline]
    pub(super) fn first_valid(&self, t: usize) -> usize {
        let mut t = t.max(self.lo);
        if self.div > 1 {
            while t < self.hi && self.src(t).is_none() {
                t += 1;
            }
        }
        t.min(self.hi)
    }

    /// Distance between valid target coordinates.
    #[inline]
    pub(super) fn period(&self) -> usize {
        self.div
    }
}

/// The per-axis maps of one gather direction: `maps[axis][tap]`, with the target and source
/// extents.
pub(super) struct Gather {
    pub(super) maps: [Vec<AxisMap>; 3],
    pub(super) tgt: [usize; 3],
    pub(super) src: [usize; 3],
    pub(super) chans: usize,
}

impl Gather {
    /// Forward / weight gradient: targets are output positions, sources input positions,
    /// `src = t * stride - pad + kk * dil`.
    pub(super) fn forward(g: &ConvGeom) -> Gather {
        let maps = core::array::from_fn(|a| {
            (0..g.k[a])
                .map(|kk| {
                    let step = g.stride[a] as isize;
                    let off = (kk * g.dil[a]) as isize - g.pad[a] as isize;
                    let n = g.inp[a] as isize;
                    // t * step + off in 0..n
                    let lo = if off >= 0 {
                        0
                    } else {
                        (-off + step - 1) / step
                    };
                    let hi = if n - off <= 0 {
                        0
                    } else {
                        ((n - off + step - 1) / step).min(g.out[a] as isize)
                    };
                    AxisMap {
                        lo: lo as usize,
                        hi: hi.max(lo) as usize,
                        mul: g.stride[a],
                        off,
                        div: 1,
                    }
                })
                .collect()
        });
        Gather {
            maps,
            tgt: g.out,
            src: g.inp,
            chans: g.cin,
        }
    }

    /// Input gradient: targets are input positions, sources the output positions that read
    /// them: `o = (t + pad - kk * dil) / stride` where that divides exactly and lies inside.
    pub(super) fn input_grad(g: &ConvGeom) -> Gather {
        let maps = core::array::from_fn(|a| {
            (0..g.k[a])
                .map(|kk| {
                    let off = g.pad[a] as isize - (kk * g.dil[a]) as isize;
                    let s = g.stride[a] as isize;
                    // 0 <= t + off <= (out - 1) * s
                    let lo = (-off).max(0);
                    let hi = ((g.out[a] as isize - 1) * s - off + 1).clamp(0, g.inp[a] as isize);
                    AxisMap {
                        lo: lo as usize,
                        hi: hi.max(lo) as usize,
                        mul: 1,
                        off,
                        div: g.stride[a],
                    }
                })
                .collect()
        });
        Gather {
            maps,
            tgt: g.inp,
            src: g.out,
            chans: g.cout,
        }
    }

    /// Whether every tap of the y and z axes reads `t + off` and the source planes have the
    /// target planes' size: then a row of the column buffer is, within one x plane, the
    /// source plane shifted by one constant — a copy — but for the entries a z shift pushes
    /// over a row end, which are zeroed after ([`Self::fill_planes`]).
    pub(super) fn plane_shift(&self) -> bool {
        self.src[1] == self.tgt[1]
            && self.src[2] == self.tgt[2]
            && self.maps[1..]
                .iter()
                .flatten()
                .all(|m| m.mul == 1 && m.div == 1)
    }

    /// Fills `col` (`rows x n`, row-major) with the columns of target positions
    /// `p0 .. p0 + n` gathered from `src` (`chans x` source positions).
    pub(super) fn fill(&self, src: &[f32], p0: usize, n: usize, col: &mut [f32]) {
        if self.plane_shift() {
            return self.fill_planes(src, p0, n, col);
        }
        let [t1, t2] = [self.tgt[1], self.tgt[2]];
        let [s0, s1, s2] = self.src;
        let src_len = s0 * s1 * s2;
        let taps2 = self.maps[2].len();
        let taps12 = self.maps[1].len() * taps2;
        let taps = self.maps[0].len() * taps12;
        // The tile as runs along z.
        let mut p = p0;
        while p < p0 + n {
            let tz = p % t2;
            let len = (t2 - tz).min(p0 + n - p);
            let (tx, ty) = ((p / t2) / t1, (p / t2) % t1);
            let j = p - p0;
            for (k0, m0) in self.maps[0].iter().enumerate() {
                let sx = m0.src(tx);
                for (k1, m1) in self.maps[1].iter().enumerate() {
                    let sy = m1.src(ty);
                    let tap01 = k0 * taps12 + k1 * taps2;
                    for c in 0..self.chans {
                        let row0 = c * taps + tap01;
                        let line = match (sx, sy) {
                            (Some(sx), Some(sy)) => {
                                let b = c * src_len + (sx * s1 + sy) * s2;
                                Some(&src[b..b + s2])
                            }
                            _ => None,
                        };
                        for (k2, m2) in self.maps[2].iter().enumerate() {
                            let r = (row0 + k2) * n + j;
                            let dst = &mut col[r..r + len];
                            match line {
                                Some(line) => gather_run(m2, line, tz, dst),
                                None => dst.fill(0.0),
                            }
                        }
                    }
                }
            }
            p += len;
        }
    }
}

impl Gather {
    /// [`Self::fill`] when [`Self::plane_shift`] holds: one copy per row and x plane.
    pub(super) fn fill_planes(&self, src: &[f32], p0: usize, n: usize, col: &mut [f32]) {
        let [t1, t2] = [self.tgt[1], self.tgt[2]];
        let plane = t1 * t2;
        let src_len = self.src[0] * plane;
        let taps2 = self.maps[2].len();
        let taps12 = self.maps[1].len() * taps2;
        let taps = self.maps[0].len() * taps12;
        let mut p = p0;
        while p < p0 + n {
            let tx = p / plane;
            let ja = p % plane;
            let jb = plane.min(ja + (p0 + n - p));
            let j = p - p0;
            for (k0, m0) in self.maps[0].iter().enumerate() {
                let sx = m0.src(tx);
                for (k1, m1) in self.maps[1].iter().enumerate() {
                    // Target rows whose y has a source: plane indices ya..yb.
                    let ya = (m1.lo * t2).clamp(ja, jb);
                    let yb = (m1.hi * t2).clamp(ya, jb);
                    for c in 0..self.chans {
                        let row0 = c * taps + k0 * taps12 + k1 * taps2;
                        for (k2, m2) in self.maps[2].iter().enumerate() {
                            let r = (row0 + k2) * n + j;
                            let dst = &mut col[r..r + (jb - ja)];
                            let Some(sx) = sx else {
                                dst.fill(0.0);
                                continue;
                            };
                            let line =
                                &src[c * src_len + sx * plane..c * src_len + (sx + 1) * plane];
                            let shift = m1.off * t2 as isize + m2.off;
                            // Copy where the shifted index lies inside the source plane.
                            let qa = (ya as isize).max(-shift).min(yb as isize) as usize;
                            let qb =
                                (yb as isize).min(plane as isize - shift).max(qa as isize) as usize;
                            dst[..qa - ja].fill(0.0);
                            if qb > qa {
                                let sa = (qa as isize + shift) as usize;
                                dst[qa - ja..qb - ja].copy_from_slice(&line[sa..sa + (qb - qa)]);
                            }
                            dst[qb - ja..].fill(0.0);
                            // Entries whose z has no source (the shift crossed a row end).
                            if (m2.lo > 0 || m2.hi < t2) && qb > qa {
                                for ty in qa / t2..=(qb - 1) / t2 {
                                    for tz in (0..m2.lo).chain(m2.hi..t2) {
                                        let q = ty * t2 + tz;
                                        if (qa..qb).contains(&q) {
                                            dst[q - ja] = 0.0;
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
            p += jb - ja;
        }
    }
}

/// One run along z: `dst[i] = line[src(tz0 + i)]`, 0 where there is no source.
#[inline]
fn gather_run(m: &AxisMap, line: &[f32], tz0: usize, dst: &mut [f32]) {
    let len = dst.len();
    let end = tz0 + len;
    let a = m.first_valid(tz0).min(end);
    let b = m.hi.clamp(a, end);
    if m.div == 1 && m.mul == 1 {
        // Contiguous: zeros, one copy, zeros.
        dst[..a - tz0].fill(0.0);
        if b > a {
            let s = (a as isize + m.off) as usize;
            dst[a - tz0..b - tz0].copy_from_slice(&line[s..s + (b - a)]);
        }
        dst[b - tz0..].fill(0.0);
        return;
    }
    dst.fill(0.0);
    let mut t = a;
    let per = m.period();
    while t < b {
        if let (Some(s), Some(d)) = (m.src(t), dst.get_mut(t - tz0)) {
            *d = line.get(s).copied().unwrap_or(0.0);
        }
        t += per;
    }
}
