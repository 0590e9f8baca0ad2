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

mod gather;
mod geom;

use gather::{AxisMap, Gather};
pub use geom::{layer_geom, ConvGeom, GeomError};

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
