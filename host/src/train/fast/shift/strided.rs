//! The input gradient of a strided conv on the shift layout: one stride-1 "forward" per parity
//! class of the input, the class grids interleaved into the gradient.

use rayon::prelude::*;

use super::*;

/// One axis and parity of a strided conv's input gradient: the class's extent along the axis
/// and its contributing taps (kernel index, output offset `o`).
type AxisTaps = (usize, Vec<(usize, isize)>);

/// One parity class of a strided conv's input gradient on the shift layout: the class's
/// grid extents, and per contributing tap its kernel index and the flat shift it reads the
/// padded output gradient at.
struct GradClass {
    par: [usize; 3],
    sub: [usize; 3],
    taps: Vec<(usize, usize)>,
}

/// Input gradient of a strided conv on the shift layout: the input positions of one parity
/// class (coordinate `par + stride u` per axis) are read through a fixed subset of the taps,
/// tap `k` from output position `u + o(k)`, `o = (par + pad - k dil) / stride` where that
/// divides exactly. On the output gradient zero-padded by `lo = max(0, -min o)` in front and
/// laid out flat, each class is therefore a stride-1 "forward" with one constant shift per
/// contributing tap and the channel axes swapped: the shift kernel computes it, and the class
/// grids are interleaved into `dx`. No tap that multiplies a zero is computed.
///
/// Writes every element of `dx` and returns `true`; returns `false` (writing nothing) for a
/// stride-1 conv (see [`input_grad_into`]).
pub fn input_grad_strided_into(
    g: &ConvGeom,
    dy: &[f32],
    w: &[f32],
    dx: &mut [Uninit],
    simd: bool,
) -> bool {
    if g.stride == [1; 3] {
        return false;
    }
    assert_eq!(
        dy.len(),
        g.cout * g.out_len(),
        "shift strided dx: dy length"
    );
    assert_eq!(w.len(), g.weight_len(), "shift strided dx: w length");
    assert_eq!(dx.len(), g.cin * g.in_len(), "shift strided dx: dx length");
    // Per axis and parity: the class extent and the contributing (tap, o).
    let axis = |a: usize, par: usize| -> AxisTaps {
        let s = g.stride[a] as isize;
        let n_sub = (g.inp[a] - par).div_ceil(g.stride[a]);
        let taps = (0..g.k[a])
            .filter_map(|kk| {
                let v = par as isize + g.pad[a] as isize - (kk * g.dil[a]) as isize;
                (v.rem_euclid(s) == 0).then(|| (kk, v.div_euclid(s)))
            })
            .collect();
        (n_sub, taps)
    };
    let per_axis: [Vec<AxisTaps>; 3] = core::array::from_fn(|a| {
        (0..g.stride[a].min(g.inp[a]))
            .map(|par| axis(a, par))
            .collect()
    });
    // The padded output-gradient layout: `lo` zeros in front, room behind for every read.
    let mut lo = [0usize; 3];
    let mut dims = [0usize; 3];
    for a in 0..3 {
        let os = per_axis[a]
            .iter()
            .flat_map(|(_, t)| t.iter().map(|&(_, o)| o));
        let (omin, omax) = os.fold((0isize, 0isize), |(m, n), o| (m.min(o), n.max(o)));
        lo[a] = (-omin) as usize;
        let reach = per_axis[a]
            .iter()
            .map(|(n, _)| *n as isize + omax)
            .max()
            .unwrap_or(0)
            .max(g.out[a] as isize);
        dims[a] = lo[a] + reach as usize;
    }
    let flat = |v: [usize; 3]| (v[0] * dims[1] + v[1]) * dims[2] + v[2];
    let len = dims[0] * dims[1] * dims[2];
    let mut classes = Vec::new();
    for (p0, (n0, t0)) in per_axis[0].iter().enumerate() {
        for (p1, (n1, t1)) in per_axis[1].iter().enumerate() {
            for (p2, (n2, t2)) in per_axis[2].iter().enumerate() {
                let mut taps = Vec::with_capacity(t0.len() * t1.len() * t2.len());
                for &(k0, o0) in t0 {
                    for &(k1, o1) in t1 {
                        for &(k2, o2) in t2 {
                            let kt = (k0 * g.k[1] + k1) * g.k[2] + k2;
                            let at = |o: isize, a: usize| (o + lo[a] as isize) as usize;
                            taps.push((kt, flat([at(o0, 0), at(o1, 1), at(o2, 2)])));
                        }
                    }
                }
                classes.push(GradClass {
                    par: [p0, p1, p2],
                    sub: [*n0, *n1, *n2],
                    taps,
                });
            }
        }
    }
    // The padded output gradient as a one-class split (stride 1, front padding `lo`).
    let pg = ConvGeom {
        cin: g.cout,
        cout: g.cin,
        inp: g.out,
        out: g.out,
        k: [1; 3],
        stride: [1; 3],
        pad: lo,
        dil: [1; 3],
    };
    let pplan = Plan {
        dims,
        plane: len + BLOCK,
        classes: 1,
        taps: vec![(0, 0)],
        span: 0,
    };
    let src = split(&pg, &pplan, dy);
    // Each class's gradient on its own grid (in parallel; each kernel call splits its work
    // further), then interleaved into `dx`.
    let subs: Vec<Pooled> = classes
        .par_iter()
        .map(|c| {
            let nt = c.taps.len();
            let sub_len: usize = c.sub.iter().product();
            let mut y = Pooled::scratch(g.cin * sub_len);
            if nt == 0 || sub_len == 0 {
                y.fill(0.0);
                return y;
            }
            // The class as a conv: `cout` channels in, `cin` out, `nt` taps (in `k`).
            let cg = ConvGeom {
                cin: g.cout,
                cout: g.cin,
                inp: g.out,
                out: c.sub,
                k: [nt, 1, 1],
                stride: [1; 3],
                pad: [0; 3],
                dil: [1; 3],
            };
            let last = flat([c.sub[0] - 1, c.sub[1] - 1, c.sub[2] - 1]);
            let plan = Plan {
                dims,
                plane: len + BLOCK,
                classes: 1,
                taps: c.taps.iter().map(|&(_, s)| (0, s)).collect(),
                span: (last + 1).div_ceil(BLOCK) * BLOCK,
            };
            // wc[ci][co][t] = w[co][ci][tap t].
            let taps = g.taps();
            let mut wc = vec![0f32; g.cin * g.cout * nt];
            for ci in 0..g.cin {
                for co in 0..g.cout {
                    for (t, &(kt, _)) in c.taps.iter().enumerate() {
                        wc[(ci * g.cout + co) * nt + t] = w[(co * g.cin + ci) * taps + kt];
                    }
                }
            }
            forward_split(
                &cg,
                &plan,
                &src,
                &wc,
                &vec![0.0; g.cin],
                false,
                as_uninit(&mut y),
                simd,
            );
            y
        })
        .collect();
    let [_, i1, i2] = g.inp;
    let [s0, s1, s2] = g.stride;
    dx.par_chunks_mut(g.in_len())
        .enumerate()
        .for_each(|(ci, plane)| {
            for (c, sub) in classes.iter().zip(&subs) {
                let [n0, n1, n2] = c.sub;
                let sub = &sub[ci * n0 * n1 * n2..(ci + 1) * n0 * n1 * n2];
                for u0 in 0..n0 {
                    for u1 in 0..n1 {
                        let row = &sub[(u0 * n1 + u1) * n2..(u0 * n1 + u1 + 1) * n2];
                        let x = c.par[0] + s0 * u0;
                        let y = c.par[1] + s1 * u1;
                        let base = (x * i1 + y) * i2 + c.par[2];
                        for (u2, &v) in row.iter().enumerate() {
                            plane[base + s2 * u2].write(v);
                        }
                    }
                }
            }
        });
    true
}
