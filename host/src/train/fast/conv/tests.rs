//! Unit tests of `conv` (a file of their own so the module reads without them).
use super::*;

/// Direct 7-loop conv: the definition the tiled kernels must equal.
fn naive(g: &ConvGeom, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
    let mut y = vec![0f32; g.cout * g.out_len()];
    let [o0, o1, o2] = g.out;
    let [i0, i1, i2] = g.inp;
    for co in 0..g.cout {
        for a in 0..o0 {
            for bb in 0..o1 {
                for c in 0..o2 {
                    let mut s = b[co] as f64;
                    for ci in 0..g.cin {
                        for k0 in 0..g.k[0] {
                            for k1 in 0..g.k[1] {
                                for k2 in 0..g.k[2] {
                                    let ix = (a * g.stride[0] + k0 * g.dil[0]) as isize
                                        - g.pad[0] as isize;
                                    let iy = (bb * g.stride[1] + k1 * g.dil[1]) as isize
                                        - g.pad[1] as isize;
                                    let iz = (c * g.stride[2] + k2 * g.dil[2]) as isize
                                        - g.pad[2] as isize;
                                    if ix < 0
                                        || iy < 0
                                        || iz < 0
                                        || ix >= i0 as isize
                                        || iy >= i1 as isize
                                        || iz >= i2 as isize
                                    {
                                        continue;
                                    }
                                    let xi = ((ci * i0 + ix as usize) * i1 + iy as usize) * i2
                                        + iz as usize;
                                    let wi = (((co * g.cin + ci) * g.k[0] + k0) * g.k[1] + k1)
                                        * g.k[2]
                                        + k2;
                                    s += x[xi] as f64 * w[wi] as f64;
                                }
                            }
                        }
                    }
                    y[((co * o0 + a) * o1 + bb) * o2 + c] = s as f32;
                }
            }
        }
    }
    y
}

/// Deterministic values in [-0.5, 0.5) (an LCG), for the kernel tests.
pub(crate) fn lcg(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect()
}

/// Relative L2 distance `||a - b|| / ||b||`.
pub(crate) fn rel(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den.max(1e-30)).sqrt()
}

/// The geometries both the im2col and the shift tests start with: stride 1 and 2, dilation 2,
/// pointwise.
pub(crate) fn common_geoms() -> Vec<ConvGeom> {
    vec![
        ConvGeom::new(3, 5, [7, 6, 5], [3; 3], [1; 3], [1; 3], [1; 3]).unwrap(),
        ConvGeom::new(4, 6, [9, 8, 7], [3; 3], [2; 3], [1; 3], [1; 3]).unwrap(),
        ConvGeom::new(2, 3, [9, 9, 6], [3; 3], [1; 3], [2; 3], [2; 3]).unwrap(),
        ConvGeom::new(5, 4, [4, 5, 6], [1; 3], [1; 3], [0; 3], [1; 3]).unwrap(),
    ]
}

fn geoms() -> Vec<ConvGeom> {
    let mut g = common_geoms();
    g.extend([
        ConvGeom::new(3, 4, [11, 13, 1], [3, 3, 1], [2, 2, 1], [1, 1, 0], [1; 3]).unwrap(),
        ConvGeom::new(2, 2, [8, 7, 9], [2, 3, 1], [3, 2, 2], [0, 2, 1], [2, 1, 1]).unwrap(),
    ]);
    g
}

#[test]
fn forward_equals_the_direct_convolution() {
    for (i, g) in geoms().into_iter().enumerate() {
        let x = lcg(g.cin * g.in_len(), 1 + i as u64);
        let w = lcg(g.weight_len(), 2 + i as u64);
        let b = lcg(g.cout, 3 + i as u64);
        let want = naive(&g, &x, &w, &b);
        let mut y = vec![0f32; want.len()];
        forward(&g, &x, &w, &b, false, &mut y);
        assert!(rel(&y, &want) < 1e-5, "geom {i}: {}", rel(&y, &want));
        forward(&g, &x, &w, &b, true, &mut y);
        let relu: Vec<f32> = want.iter().map(|v| v.max(0.0)).collect();
        assert!(rel(&y, &relu) < 1e-5, "geom {i} relu");
    }
}

/// The gradients are the adjoints of the forward: `<conv(x, w), dy> = <x, dx> = <w, dw>`
/// (bias 0), for random `x`, `w`, `dy`.
#[test]
fn channel_parts_equal_the_concatenated_input() {
    let g = ConvGeom::new(7, 5, [6, 5, 9], [1; 3], [1; 3], [0; 3], [1; 3]).unwrap();
    let p = g.out_len();
    let x = lcg(g.cin * p, 41);
    let w = lcg(g.weight_len(), 42);
    let b = lcg(g.cout, 43);
    let dy = lcg(g.cout * p, 44);
    let mut want = vec![0f32; g.cout * p];
    forward(&g, &x, &w, &b, true, &mut want);
    let (xa, xb) = x.split_at(3 * p);
    let mut y = vec![0f32; want.len()];
    forward_parts(&g, &[xa, xb], &w, &b, true, &mut y);
    assert!(rel(&y, &want) < 1e-6, "forward {}", rel(&y, &want));
    let mut dx0 = vec![0f32; x.len()];
    input_grad(&g, &dy, &w, &mut dx0);
    let (mut dw0, mut db0) = (vec![0f32; w.len()], vec![0f32; g.cout]);
    weight_grad(&g, &x, &dy, &mut dw0, &mut db0);
    let mut dw = vec![0f32; w.len()];
    for (c0, part) in [(0, xa), (3, xb)] {
        let c = part.len() / p;
        let mut dx = vec![0f32; part.len()];
        let mut dwp = vec![0f32; g.cout * c];
        part_grads(&g, (c0, part), &dy, &w, Some(&mut dx), Some(&mut dwp));
        assert!(rel(&dx, &dx0[c0 * p..(c0 + c) * p]) < 1e-6, "dx part {c0}");
        for co in 0..g.cout {
            dw[co * g.cin + c0..co * g.cin + c0 + c].copy_from_slice(&dwp[co * c..(co + 1) * c]);
        }
    }
    assert!(rel(&dw, &dw0) < 1e-6, "dw {}", rel(&dw, &dw0));
}

#[test]
fn gradients_are_the_adjoints_of_the_forward() {
    for (i, g) in geoms().into_iter().enumerate() {
        let x = lcg(g.cin * g.in_len(), 10 + i as u64);
        let w = lcg(g.weight_len(), 20 + i as u64);
        let dy = lcg(g.cout * g.out_len(), 30 + i as u64);
        let y = naive(&g, &x, &w, &vec![0.0; g.cout]);
        let ydy: f64 = y.iter().zip(&dy).map(|(a, b)| (*a * *b) as f64).sum();
        let mut dx = vec![0f32; x.len()];
        input_grad(&g, &dy, &w, &mut dx);
        let xdx: f64 = x.iter().zip(&dx).map(|(a, b)| (*a * *b) as f64).sum();
        let mut dw = vec![0f32; w.len()];
        let mut db = vec![0f32; g.cout];
        weight_grad(&g, &x, &dy, &mut dw, &mut db);
        let wdw: f64 = w.iter().zip(&dw).map(|(a, b)| (*a * *b) as f64).sum();
        let scale = ydy.abs().max(1.0);
        assert!((ydy - xdx).abs() / scale < 1e-4, "geom {i}: {ydy} vs {xdx}");
        assert!((ydy - wdw).abs() / scale < 1e-4, "geom {i}: {ydy} vs {wdw}");
        for co in 0..g.cout {
            let s: f32 = dy[co * g.out_len()..(co + 1) * g.out_len()].iter().sum();
            assert!((s - db[co]).abs() < 1e-3, "geom {i} db");
        }
    }
}

#[test]
fn bad_geometries_are_typed_errors() {
    assert_eq!(
        ConvGeom::new(1, 1, [2, 2, 2], [5, 1, 1], [1; 3], [0; 3], [1; 3]),
        Err(GeomError::KernelTooLarge(0))
    );
    assert_eq!(
        ConvGeom::new(1, 1, [2, 2, 2], [1; 3], [0, 1, 1], [0; 3], [1; 3]),
        Err(GeomError::Zero)
    );
}
