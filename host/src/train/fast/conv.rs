//! Convolution kernels of the fast training ops: forward, input gradient and weight/bias
//! gradient of a 2D or 3D convolution on f32 slices in burn's channel-first layout
//! (`[c][x][y][z]`, z fastest; a 2D conv is a 3D one with `z = 1`), as tiled im2col + GEMM
//! (docs/training.md, "Fast ops").
//!
//! Every pass works on tiles of `tile` consecutive target positions (output positions for
//! the forward and the weight gradient, input positions for the input gradient): the tile's
//! columns are gathered into a small buffer that stays in cache (`rows x tile` floats, rows =
//! `channels x taps`) and multiplied with the weights by the `gemm` crate; tiles run in
//! parallel on rayon's pool. The input gradient is a gather too — for each input position and
//! tap, the output position that read it through that tap, if any — so no pass scatters and
//! every tile owns its output: strides, dilations and paddings all go through the same two
//! per-axis tables (`AxisMap`). A pointwise conv (1x1x1, stride 1, no padding) skips the
//! gather and multiplies the activation itself.
//!
//! These are plain safe Rust but for the one `gemm` call ([`matmul`]), whose strides and
//! extents are checked against the slices before it runs. Their reference is burn's own conv
//! (`slcf train --ops burn`); `host/tests/fast_ops.rs` compares the two.

use rayon::prelude::*;

/// Floats of one tile's column buffer the tile size aims at (`rows x tile`): 96 Ki floats =
/// 384 KiB, inside this machine's 512 KiB L2 next to the GEMM's packed panels.
/// (Unit tests use tiny tiles, so that tiles cross rows and planes.)
const COL_FLOATS: usize = if cfg!(test) { 512 } else { 96 * 1024 };

/// Shape and geometry of one convolution, per axis `[x, y, z]` (a 2D conv: `z` size 1, kernel
/// 1, stride 1, padding 0, dilation 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Input extent per axis (voxels / pixels).
    pub inp: [usize; 3],
    /// Output extent per axis.
    pub out: [usize; 3],
    /// Kernel extent per axis.
    pub k: [usize; 3],
    /// Stride per axis.
    pub stride: [usize; 3],
    /// Zero padding per axis (both sides).
    pub pad: [usize; 3],
    /// Dilation per axis.
    pub dil: [usize; 3],
}

/// Why a [`ConvGeom`] cannot be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GeomError {
    /// A size, kernel extent, stride or dilation is 0.
    Zero,
    /// The dilated kernel is larger than the padded input along this axis.
    KernelTooLarge(usize),
}

impl ConvGeom {
    /// The geometry of a conv with these input extents, kernel, stride, padding and dilation;
    /// the output extents follow (`(in + 2 pad - dil (k - 1) - 1) / stride + 1`, as burn).
    pub fn new(
        cin: usize,
        cout: usize,
        inp: [usize; 3],
        k: [usize; 3],
        stride: [usize; 3],
        pad: [usize; 3],
        dil: [usize; 3],
    ) -> Result<Self, GeomError> {
        if cin == 0 || cout == 0 {
            return Err(GeomError::Zero);
        }
        let mut out = [0; 3];
        for a in 0..3 {
            if inp[a] == 0 || k[a] == 0 || stride[a] == 0 || dil[a] == 0 {
                return Err(GeomError::Zero);
            }
            let span = dil[a] * (k[a] - 1) + 1;
            let padded = inp[a] + 2 * pad[a];
            if span > padded {
                return Err(GeomError::KernelTooLarge(a));
            }
            out[a] = (padded - span) / stride[a] + 1;
        }
        Ok(ConvGeom {
            cin,
            cout,
            inp,
            out,
            k,
            stride,
            pad,
            dil,
        })
    }

    /// Kernel taps (`kx * ky * kz`).
    pub fn taps(&self) -> usize {
        self.k.iter().product()
    }

    /// Input positions (`x * y * z`).
    pub fn in_len(&self) -> usize {
        self.inp.iter().product()
    }

    /// Output positions.
    pub fn out_len(&self) -> usize {
        self.out.iter().product()
    }

    /// Weights (`cout * cin * taps`).
    pub fn weight_len(&self) -> usize {
        self.cout * self.cin * self.taps()
    }

    /// Multiply-accumulates of one forward pass.
    pub fn macs(&self) -> u64 {
        (self.out_len() * self.weight_len()) as u64
    }

    /// 1x1x1, stride 1, no padding: the columns are the input itself.
    pub fn is_pointwise(&self) -> bool {
        self.k == [1; 3] && self.stride == [1; 3] && self.pad == [0; 3]
    }
}

/// The geometry of layer `id` of `cfg` as the fast ops run it (a 2D layer as `[1, h, w]`).
pub fn layer_geom(
    cfg: &slcf_core::config::Config,
    id: slcf_core::config::LayerId,
) -> Result<ConvGeom, GeomError> {
    use slcf_core::config::LayerId as L;
    let spec = cfg.conv(id);
    let g3 = |level: usize| {
        let d = cfg.grid(level);
        [d.x, d.y, d.z]
    };
    let two = |d: slcf_core::config::Dims2| [1, d.h, d.w];
    let inp = match id {
        L::C0 => two(cfg.image()),
        L::C1 => two(cfg.enc_dims(0)),
        L::C2 => two(cfg.enc_dims(1)),
        L::C3 => two(cfg.enc_dims(2)),
        L::Lat1 => two(cfg.lateral_dims(0)),
        L::Lat2 => two(cfg.lateral_dims(1)),
        L::Lat3 => two(cfg.lateral_dims(2)),
        L::E1 | L::D1 | L::F1 | L::Hd | L::Cls => g3(0),
        L::E2 | L::D2 | L::F2 | L::U2 => g3(1),
        L::E3 | L::U3 => g3(2),
    };
    let (k, s, p, d) = (spec.k, spec.stride, spec.pad, spec.dil);
    if spec.dims == 2 {
        ConvGeom::new(
            spec.cin,
            spec.cout,
            inp,
            [1, k, k],
            [1, s, s],
            [0, p, p],
            [1, d, d],
        )
    } else {
        ConvGeom::new(spec.cin, spec.cout, inp, [k; 3], [s; 3], [p; 3], [d; 3])
    }
}

/// Where tap `kk` of one axis reads for target coordinate `t`: `src = (t * mul + off) / div`
/// for `t` in `lo..hi` where `t * mul + off` is a multiple of `div` — the forward
/// (`mul` = stride, `div` 1) and the input gradient (`mul` 1, `div` = stride, so that a
/// strided conv's input position is read by every `div`-th tap position only) alike.
#[derive(Clone, Copy, Debug)]
struct AxisMap {
    lo: usize,
    hi: usize,
    mul: usize,
    off: isize,
    div: usize,
}

impl AxisMap {
    /// Source coordinate of target coordinate `t`, if any.
    #[inline]
    fn src(&self, t: usize) -> Option<usize> {
        if t < self.lo || t >= self.hi {
            return None;
        }
        let v = (t * self.mul) as isize + self.off;
        let v = usize::try_from(v).ok()?;
        (v % self.div == 0).then_some(v / self.div)
    }

    /// The first valid target coordinate `>= t` (or `hi`).
    #[inline]
    fn first_valid(&self, t: usize) -> usize {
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
    fn period(&self) -> usize {
        self.div
    }
}

/// The per-axis maps of one gather direction: `maps[axis][tap]`, with the target and source
/// extents.
struct Gather {
    maps: [Vec<AxisMap>; 3],
    tgt: [usize; 3],
    src: [usize; 3],
    chans: usize,
}

impl Gather {
    /// Forward / weight gradient: targets are output positions, sources input positions,
    /// `src = t * stride - pad + kk * dil`.
    fn forward(g: &ConvGeom) -> Gather {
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
    fn input_grad(g: &ConvGeom) -> Gather {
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
    fn plane_shift(&self) -> bool {
        self.src[1] == self.tgt[1]
            && self.src[2] == self.tgt[2]
            && self.maps[1..]
                .iter()
                .flatten()
                .all(|m| m.mul == 1 && m.div == 1)
    }

    /// Fills `col` (`rows x n`, row-major) with the columns of target positions
    /// `p0 .. p0 + n` gathered from `src` (`chans x` source positions).
    fn fill(&self, src: &[f32], p0: usize, n: usize, col: &mut [f32]) {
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
    fn fill_planes(&self, src: &[f32], p0: usize, n: usize, col: &mut [f32]) {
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

/// Sum of `v`: f32 partial sums over 8 lanes and blocks of 1024 (vectorized), added in f64.
pub fn sum(v: &[f32]) -> f32 {
    let mut total = 0f64;
    for block in v.chunks(1024) {
        let mut lanes = [0f32; 8];
        let mut it = block.chunks_exact(8);
        for c in &mut it {
            for (l, &x) in lanes.iter_mut().zip(c) {
                *l += x;
            }
        }
        let tail: f32 = it.remainder().iter().sum();
        total += lanes.iter().map(|&l| l as f64).sum::<f64>() + tail as f64;
    }
    total as f32
}

/// Tile size (positions) for a column buffer of `rows` rows, a multiple of 16.
fn tile_for(rows: usize, positions: usize) -> usize {
    let t = (COL_FLOATS / rows.max(1)).clamp(16, 8192) / 16 * 16;
    t.min(positions.max(1))
}

/// `dst = lhs x rhs` (or `dst += lhs x rhs` with `acc`) for an `m x k` times `k x n` product,
/// every operand given by a slice and its row / column strides in elements. The extents are
/// checked against the slices, so the unchecked GEMM below never reads or writes outside them.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    (dst_rs, dst_cs): (usize, usize),
    acc: bool,
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rows: usize, cols: usize, rs: usize, cs: usize| (rows - 1) * rs + (cols - 1) * cs;
    assert!(
        last(m, n, dst_rs, dst_cs) < dst.len(),
        "matmul: dst too short"
    );
    if k == 0 {
        if !acc {
            for i in 0..m {
                for j in 0..n {
                    dst[i * dst_rs + j * dst_cs] = 0.0;
                }
            }
        }
        return;
    }
    assert!(
        last(m, k, lhs_rs, lhs_cs) < lhs.len(),
        "matmul: lhs too short"
    );
    assert!(
        last(k, n, rhs_rs, rhs_cs) < rhs.len(),
        "matmul: rhs too short"
    );
    // SAFETY: the asserts above prove that every index the product touches,
    // `i * rs + j * cs` for `i < rows`, `j < cols`, lies inside its slice; `dst` is borrowed
    // mutably, so nothing else aliases it.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dst_cs as isize,
            dst_rs as isize,
            acc,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Splits `rows` rows of `len` floats in `buf` into per-tile chunks of `tile` floats: entry
/// `i` holds tile `i`'s chunk of every row, so that tiles can be written in parallel.
pub(super) fn tile_chunks<T>(buf: &mut [T], len: usize, tile: usize) -> Vec<Vec<&mut [T]>> {
    let tiles = len.div_ceil(tile);
    let mut out: Vec<Vec<&mut [T]>> = (0..tiles).map(|_| Vec::new()).collect();
    for row in buf.chunks_mut(len) {
        for (i, ch) in row.chunks_mut(tile).enumerate() {
            out[i].push(ch);
        }
    }
    out
}

/// Per-thread scratch buffers (column tile, product tile), grown on demand and reused by every
/// tile and call on that thread, so that no pass allocates or zeroes them again.
fn with_scratch<R>(col: usize, acc: usize, f: impl FnOnce(&mut [f32], &mut [f32]) -> R) -> R {
    thread_local! {
        static SCRATCH: core::cell::RefCell<(Vec<f32>, Vec<f32>)> =
            const { core::cell::RefCell::new((Vec::new(), Vec::new())) };
    }
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        let (a, b) = &mut *s;
        if a.len() < col {
            a.resize(col, 0.0);
        }
        if b.len() < acc {
            b.resize(acc, 0.0);
        }
        f(&mut a[..col], &mut b[..acc])
    })
}

/// Groups the weight gradient's tiles are summed in: a fixed number, reduced in a fixed
/// order, so that the gradient does not depend on the thread count or on rayon's scheduling
/// (training resumes exactly).
const WEIGHT_GRAD_GROUPS: usize = 8;

/// Forward: `y = conv(x, w) + b`, then ReLU when `relu`. `x`: `cin x in_len`, `w`:
/// `cout x cin x taps`, `b`: `cout`, `y`: `cout x out_len`.
pub fn forward(g: &ConvGeom, x: &[f32], w: &[f32], b: &[f32], relu: bool, y: &mut [f32]) {
    let (p, r) = (g.out_len(), g.cin * g.taps());
    assert_eq!(x.len(), g.cin * g.in_len(), "conv forward: x length");
    assert_eq!(w.len(), g.weight_len(), "conv forward: w length");
    assert_eq!(b.len(), g.cout, "conv forward: b length");
    assert_eq!(y.len(), g.cout * p, "conv forward: y length");
    let gather = Gather::forward(g);
    let pointwise = g.is_pointwise();
    let tile = tile_for(r, p);
    let epilogue = |chunks: Vec<&mut [f32]>, acc: &[f32], n: usize| {
        for (co, ch) in chunks.into_iter().enumerate() {
            let bias = b[co];
            for (d, &v) in ch.iter_mut().zip(&acc[co * n..(co + 1) * n]) {
                let v = v + bias;
                *d = if relu { v.max(0.0) } else { v };
            }
        }
    };
    tile_chunks(y, p, tile)
        .into_par_iter()
        .enumerate()
        .for_each(|(ti, chunks)| {
            let p0 = ti * tile;
            let n = tile.min(p - p0);
            let cols = if pointwise { 0 } else { r * n };
            with_scratch(cols, g.cout * n, |col, acc| {
                if pointwise {
                    matmul(
                        (g.cout, n, r),
                        acc,
                        (n, 1),
                        false,
                        w,
                        (r, 1),
                        &x[p0..],
                        (p, 1),
                    );
                } else {
                    gather.fill(x, p0, n, col);
                    matmul((g.cout, n, r), acc, (n, 1), false, w, (r, 1), col, (n, 1));
                }
                epilogue(chunks, acc, n);
            });
        });
}

/// A pointwise conv's forward on its input given as channel parts, `x = cat(parts)` along
/// the channel axis without building it: `y = relu?(sum_i W[:, part i] x_i + b)`, the parts'
/// products accumulated in order. `g` is the whole conv (`cin` = the parts' channels).
pub fn forward_parts(
    g: &ConvGeom,
    parts: &[&[f32]],
    w: &[f32],
    b: &[f32],
    relu: bool,
    y: &mut [f32],
) {
    let p = g.out_len();
    assert!(g.is_pointwise(), "conv forward_parts: pointwise only");
    assert_eq!(
        parts.iter().map(|x| x.len()).sum::<usize>(),
        g.cin * p,
        "conv forward_parts: x length"
    );
    assert!(
        parts.iter().all(|x| x.len() % p == 0),
        "conv forward_parts: part length"
    );
    assert_eq!(w.len(), g.weight_len(), "conv forward_parts: w length");
    assert_eq!(b.len(), g.cout, "conv forward_parts: b length");
    assert_eq!(y.len(), g.cout * p, "conv forward_parts: y length");
    let r = g.cin;
    let tile = tile_for(r, p);
    tile_chunks(y, p, tile)
        .into_par_iter()
        .enumerate()
        .for_each(|(ti, chunks)| {
            let p0 = ti * tile;
            let n = tile.min(p - p0);
            with_scratch(0, g.cout * n, |_, acc| {
                let mut c0 = 0;
                for (i, x) in parts.iter().enumerate() {
                    let c = x.len() / p;
                    let lhs = &w[c0..];
                    matmul(
                        (g.cout, n, c),
                        acc,
                        (n, 1),
                        i > 0,
                        lhs,
                        (r, 1),
                        &x[p0..],
                        (p, 1),
                    );
                    c0 += c;
                }
                for (co, ch) in chunks.into_iter().enumerate() {
                    let bias = b[co];
                    for (d, &v) in ch.iter_mut().zip(&acc[co * n..(co + 1) * n]) {
                        let v = v + bias;
                        *d = if relu { v.max(0.0) } else { v };
                    }
                }
            });
        });
}

/// The gradients of [`forward_parts`] for part `x` (channels `c0..c0 + c` of the input):
/// its input gradient (when `dx` is given) and its columns of the weight gradient (when `dw`
/// is given, `cout x c`), from `dy` already through the ReLU.
pub fn part_grads(
    g: &ConvGeom,
    (c0, x): (usize, &[f32]),
    dy: &[f32],
    w: &[f32],
    dx: Option<&mut [f32]>,
    dw: Option<&mut [f32]>,
) {
    let p = g.out_len();
    let c = x.len() / p.max(1);
    let Ok(gp) = ConvGeom::new(c, g.cout, g.inp, g.k, g.stride, g.pad, g.dil) else {
        return;
    };
    assert!(c0 + c <= g.cin, "conv part_grads: channels");
    // This part's weights, `cout x c`.
    let wp: Vec<f32> = (0..g.cout)
        .flat_map(|co| w[co * g.cin + c0..co * g.cin + c0 + c].iter().copied())
        .collect();
    if let Some(dx) = dx {
        input_grad(&gp, dy, &wp, dx);
    }
    if let Some(dw) = dw {
        let mut db = vec![0f32; g.cout];
        weight_grad(&gp, x, dy, dw, &mut db);
    }
}

/// The output gradient seen through the ReLU: `dy` where `y > 0`, 0 elsewhere (`y` is the
/// forward's output, after the ReLU).
pub fn relu_mask(dy: &[f32], y: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; dy.len()];
    out.par_chunks_mut(1 << 14)
        .zip(dy.par_chunks(1 << 14).zip(y.par_chunks(1 << 14)))
        .for_each(|(o, (d, y))| {
            for ((o, &d), &y) in o.iter_mut().zip(d).zip(y) {
                *o = if y > 0.0 { d } else { 0.0 };
            }
        });
    out
}

/// [`relu_mask`] in place: `dy = 0` where `y <= 0`.
pub fn relu_mask_in_place(dy: &mut [f32], y: &[f32]) {
    dy.par_chunks_mut(1 << 14)
        .zip(y.par_chunks(1 << 14))
        .for_each(|(d, y)| {
            for (d, &y) in d.iter_mut().zip(y) {
                if y <= 0.0 {
                    *d = 0.0;
                }
            }
        });
}

/// Input gradient: `dx = conv^T(dy, w)`. `dy`: `cout x out_len` (already through the ReLU),
/// `dx`: `cin x in_len`.
pub fn input_grad(g: &ConvGeom, dy: &[f32], w: &[f32], dx: &mut [f32]) {
    let (q, taps) = (g.in_len(), g.taps());
    assert_eq!(dy.len(), g.cout * g.out_len(), "conv input_grad: dy length");
    assert_eq!(w.len(), g.weight_len(), "conv input_grad: w length");
    assert_eq!(dx.len(), g.cin * q, "conv input_grad: dx length");
    let r = g.cout * taps;
    // w2[ci][co][tap] = w[co][ci][tap]: the lhs with the gathered rows' (co, tap) order.
    let mut w2 = vec![0f32; g.cin * r];
    for co in 0..g.cout {
        for ci in 0..g.cin {
            let s = (co * g.cin + ci) * taps;
            let d = ci * r + co * taps;
            w2[d..d + taps].copy_from_slice(&w[s..s + taps]);
        }
    }
    if g.stride != [1; 3] {
        return input_grad_strided(g, dy, w, dx);
    }
    let gather = Gather::input_grad(g);
    let pointwise = g.is_pointwise();
    let tile = tile_for(r, q);
    tile_chunks(dx, q, tile)
        .into_par_iter()
        .enumerate()
        .for_each(|(ti, chunks)| {
            let p0 = ti * tile;
            let n = tile.min(q - p0);
            let cols = if pointwise { 0 } else { r * n };
            with_scratch(cols, g.cin * n, |col, acc| {
                if pointwise {
                    matmul(
                        (g.cin, n, r),
                        acc,
                        (n, 1),
                        false,
                        &w2,
                        (r, 1),
                        &dy[p0..],
                        (q, 1),
                    );
                } else {
                    gather.fill(dy, p0, n, col);
                    matmul((g.cin, n, r), acc, (n, 1), false, &w2, (r, 1), col, (n, 1));
                }
                for (ci, ch) in chunks.into_iter().enumerate() {
                    ch.copy_from_slice(&acc[ci * n..(ci + 1) * n]);
                }
            });
        });
}

/// [`input_grad`] of a strided conv, split by the parity of the input position (its
/// coordinates modulo the stride): the input positions of one parity class form a grid
/// `stride` times coarser, each read through a fixed subset of the taps, and on that grid the
/// output position each tap reads from moves one step per step — a stride-1 gather with
/// only the taps that contribute, where the plain gather would multiply zeros for the other
/// `1 - 1/stride` of each axis's taps.
fn input_grad_strided(g: &ConvGeom, dy: &[f32], w: &[f32], dx: &mut [f32]) {
    let taps = g.taps();
    let [i0, i1, i2] = g.inp;
    let q = g.in_len();
    // Per axis and parity: the contributing taps and their maps on the class grid.
    let axis = |a: usize, par: usize| -> (Vec<usize>, Vec<AxisMap>, usize) {
        let s = g.stride[a];
        let n_sub = (g.inp[a] - par).div_ceil(s);
        let mut kks = Vec::new();
        let mut maps = Vec::new();
        for kk in 0..g.k[a] {
            let off = par as isize + g.pad[a] as isize - (kk * g.dil[a]) as isize;
            if off.rem_euclid(s as isize) != 0 {
                continue;
            }
            let o = off.div_euclid(s as isize); // source = u + o
            let lo = (-o).max(0);
            let hi = (g.out[a] as isize - o).clamp(0, n_sub as isize);
            kks.push(kk);
            maps.push(AxisMap {
                lo: lo.min(n_sub as isize) as usize,
                hi: hi.max(lo.min(n_sub as isize)) as usize,
                mul: 1,
                off: o,
                div: 1,
            });
        }
        (kks, maps, n_sub)
    };
    let mut classes = Vec::new();
    for p0 in 0..g.stride[0].min(i0) {
        for p1 in 0..g.stride[1].min(i1) {
            for p2 in 0..g.stride[2].min(i2) {
                classes.push([p0, p1, p2]);
            }
        }
    }
    // Each class's gradient on its own grid, then interleaved into dx.
    let subs: Vec<([usize; 3], [usize; 3], Vec<f32>)> = classes
        .into_iter()
        .map(|par| {
            let (k0, m0, n0) = axis(0, par[0]);
            let (k1, m1, n1) = axis(1, par[1]);
            let (k2, m2, n2) = axis(2, par[2]);
            let dims = [n0, n1, n2];
            let len = n0 * n1 * n2;
            let mut sub = vec![0f32; g.cin * len];
            let rows_per = k0.len() * k1.len() * k2.len();
            if rows_per == 0 || len == 0 {
                return (par, dims, sub);
            }
            let r = g.cout * rows_per;
            // lhs[ci][(co, tap)] over the contributing taps only.
            let mut w2 = vec![0f32; g.cin * r];
            for co in 0..g.cout {
                for ci in 0..g.cin {
                    let mut j = 0;
                    for &a in &k0 {
                        for &b in &k1 {
                            for &c in &k2 {
                                let t = (a * g.k[1] + b) * g.k[2] + c;
                                w2[ci * r + co * rows_per + j] = w[(co * g.cin + ci) * taps + t];
                                j += 1;
                            }
                        }
                    }
                }
            }
            let gather = Gather {
                maps: [m0, m1, m2],
                tgt: dims,
                src: g.out,
                chans: g.cout,
            };
            let tile = tile_for(r, len);
            tile_chunks(&mut sub, len, tile)
                .into_par_iter()
                .enumerate()
                .for_each(|(ti, chunks)| {
                    let t0 = ti * tile;
                    let n = tile.min(len - t0);
                    with_scratch(r * n, g.cin * n, |col, acc| {
                        gather.fill(dy, t0, n, col);
                        matmul((g.cin, n, r), acc, (n, 1), false, &w2, (r, 1), col, (n, 1));
                        for (ci, ch) in chunks.into_iter().enumerate() {
                            ch.copy_from_slice(&acc[ci * n..(ci + 1) * n]);
                        }
                    });
                });
            (par, dims, sub)
        })
        .collect();
    let [s0, s1, s2] = g.stride;
    dx.par_chunks_mut(q).enumerate().for_each(|(ci, plane)| {
        for (par, [n0, n1, n2], sub) in &subs {
            let sub = &sub[ci * n0 * n1 * n2..(ci + 1) * n0 * n1 * n2];
            for u0 in 0..*n0 {
                for u1 in 0..*n1 {
                    let src = &sub[(u0 * n1 + u1) * n2..(u0 * n1 + u1 + 1) * n2];
                    let x = par[0] + s0 * u0;
                    let y = par[1] + s1 * u1;
                    let base = (x * i1 + y) * i2 + par[2];
                    for (u2, &v) in src.iter().enumerate() {
                        plane[base + s2 * u2] = v;
                    }
                }
            }
        }
    });
}

/// Weight and bias gradients: `dw = dy x cols(x)^T`, `db = sum over positions of dy`. `dy`:
/// `cout x out_len` (already through the ReLU), `x`: the forward's input; `dw`: `cout x cin x
/// taps`, `db`: `cout` (both overwritten).
pub fn weight_grad(g: &ConvGeom, x: &[f32], dy: &[f32], dw: &mut [f32], db: &mut [f32]) {
    let (p, r) = (g.out_len(), g.cin * g.taps());
    assert_eq!(x.len(), g.cin * g.in_len(), "conv weight_grad: x length");
    assert_eq!(dy.len(), g.cout * p, "conv weight_grad: dy length");
    assert_eq!(dw.len(), g.weight_len(), "conv weight_grad: dw length");
    assert_eq!(db.len(), g.cout, "conv weight_grad: db length");
    let gather = Gather::forward(g);
    let pointwise = g.is_pointwise();
    let tile = tile_for(r, p);
    let tiles = p.div_ceil(tile);
    let groups = WEIGHT_GRAD_GROUPS.min(tiles);
    let partial: Vec<(Vec<f32>, Vec<f64>)> = (0..groups)
        .into_par_iter()
        .map(|gi| {
            let mut dwl = vec![0f32; g.cout * r];
            let mut dbl = vec![0f64; g.cout];
            for ti in gi * tiles / groups..(gi + 1) * tiles / groups {
                let p0 = ti * tile;
                let n = tile.min(p - p0);
                let lhs = &dy[p0..];
                if pointwise {
                    // rhs[j][ci] = x[ci][p0 + j]
                    matmul(
                        (g.cout, r, n),
                        &mut dwl,
                        (r, 1),
                        true,
                        lhs,
                        (p, 1),
                        &x[p0..],
                        (1, p),
                    );
                } else {
                    with_scratch(r * n, 0, |col, _| {
                        gather.fill(x, p0, n, col);
                        matmul(
                            (g.cout, r, n),
                            &mut dwl,
                            (r, 1),
                            true,
                            lhs,
                            (p, 1),
                            col,
                            (1, n),
                        );
                    });
                }
                for (co, d) in dbl.iter_mut().enumerate() {
                    *d += sum(&dy[co * p + p0..co * p + p0 + n]) as f64;
                }
            }
            (dwl, dbl)
        })
        .collect();
    let mut sum = (vec![0f32; g.cout * r], vec![0f64; g.cout]);
    for (a, b) in &partial {
        sum.0.iter_mut().zip(a).for_each(|(s, v)| *s += v);
        sum.1.iter_mut().zip(b).for_each(|(s, v)| *s += v);
    }
    let sum = (sum.0, sum.1.iter().map(|&v| v as f32).collect::<Vec<f32>>());
    dw.copy_from_slice(&sum.0);
    db.copy_from_slice(&sum.1);
}

#[cfg(test)]
pub(crate) mod tests;
