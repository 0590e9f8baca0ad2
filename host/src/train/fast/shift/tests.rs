//! Unit tests of `shift` (a file of their own so the module reads without them).
use super::super::conv;
use super::*;

use super::super::conv::tests::{common_geoms, lcg, rel};

fn geoms() -> Vec<ConvGeom> {
    let mut g = common_geoms();
    g.extend([
        ConvGeom::new(3, 4, [1, 11, 13], [1, 3, 3], [1, 2, 2], [0, 1, 1], [1; 3]).unwrap(),
        ConvGeom::new(2, 9, [8, 7, 9], [2, 3, 1], [3, 2, 2], [0, 2, 1], [2, 1, 1]).unwrap(),
        ConvGeom::new(8, 8, [12, 10, 16], [3; 3], [1; 3], [1; 3], [1; 3]).unwrap(),
    ]);
    g
}

/// The two-tap weight-gradient block equals two one-tap blocks bit for bit.
#[test]
fn two_tap_block_equals_two_one_tap_blocks() {
    let n = 64;
    let dyt = lcg(WB * n, 7);
    let (x0, x1) = (lcg(n, 8), lcg(n, 9));
    let init = |s: u64| -> [[f32; 8]; WB] {
        let v = lcg(8 * WB, s);
        core::array::from_fn(|c| core::array::from_fn(|l| v[c * 8 + l]))
    };
    for simd in [false, has_simd()] {
        let mut pair = [init(10), init(11)];
        dw2_block(&dyt, &x0, &x1, &mut pair, simd);
        let (mut a, mut b) = (init(10), init(11));
        dw_block(&dyt, &x0, &mut a, simd);
        dw_block(&dyt, &x1, &mut b, simd);
        let bits = |v: &[[f32; 8]; WB]| v.concat().iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&pair[0]), bits(&a), "simd {simd}");
        assert_eq!(bits(&pair[1]), bits(&b), "simd {simd}");
    }
}

/// The shift kernels equal the im2col ones (themselves checked against the direct
/// definition), and the AVX2 kernel its portable twin bit for bit.
#[test]
fn shift_kernels_equal_the_im2col_kernels() {
    for (i, g) in geoms().into_iter().enumerate() {
        let x = lcg(g.cin * g.in_len(), 1 + i as u64);
        let w = lcg(g.weight_len(), 2 + i as u64);
        let b = lcg(g.cout, 3 + i as u64);
        let dy = lcg(g.cout * g.out_len(), 4 + i as u64);
        let mut want = vec![0f32; g.cout * g.out_len()];
        conv::forward(&g, &x, &w, &b, true, &mut want);
        let mut y = vec![0f32; want.len()];
        forward(&g, &x, &w, &b, true, &mut y);
        assert!(rel(&y, &want) < 1e-5, "geom {i} forward {}", rel(&y, &want));
        let mut y2 = vec![0f32; want.len()];
        forward_with(&g, &x, &w, &b, true, &mut y2, false);
        assert!(
            y.iter().zip(&y2).all(|(a, b)| a.to_bits() == b.to_bits()),
            "geom {i}: twin"
        );
        let (mut dw0, mut db0) = (vec![0f32; w.len()], vec![0f32; g.cout]);
        conv::weight_grad(&g, &x, &dy, &mut dw0, &mut db0);
        let (mut dw, mut db) = (vec![0f32; w.len()], vec![0f32; g.cout]);
        weight_grad(&g, &x, &dy, &mut dw, &mut db);
        assert!(rel(&dw, &dw0) < 1e-5, "geom {i} dw {}", rel(&dw, &dw0));
        assert!(rel(&db, &db0) < 1e-5, "geom {i} db");
        // The weight gradient's AVX2 kernels equal their portable twins bit for bit.
        let plan = Plan::new(&g);
        let src = split(&g, &plan, &x);
        let (mut dw2, mut db2) = (vec![0f32; w.len()], vec![0f32; g.cout]);
        weight_grad_split_with(&g, &plan, &src, &dy, &mut dw2, &mut db2, false);
        assert!(
            dw.iter().zip(&dw2).all(|(a, b)| a.to_bits() == b.to_bits()),
            "geom {i}: dw twin"
        );
        let mut dx0 = vec![0f32; x.len()];
        conv::input_grad(&g, &dy, &w, &mut dx0);
        let mut dx = vec![0f32; x.len()];
        if input_grad(&g, &dy, &w, &mut dx) {
            assert!(rel(&dx, &dx0) < 1e-5, "geom {i} dx {}", rel(&dx, &dx0));
        } else {
            assert_ne!(
                g.stride, [1; 3],
                "geom {i}: a stride-1 conv has a transposed form"
            );
            check_strided_input_grad(&g, &dy, &w, &dx0, &format!("geom {i}"));
        }
    }
}

/// The strided input gradient on the shift layout equals the im2col one, writes every
/// element (the buffer starts as NaN), and its AVX2 run equals the portable one bit for bit.
fn check_strided_input_grad(g: &ConvGeom, dy: &[f32], w: &[f32], want: &[f32], what: &str) {
    let mut runs = Vec::new();
    for simd in [has_simd(), false] {
        let mut dx = vec![f32::NAN; want.len()];
        assert!(input_grad_strided_into(g, dy, w, as_uninit(&mut dx), simd));
        assert!(
            rel(&dx, want) < 1e-5,
            "{what} strided dx {}",
            rel(&dx, want)
        );
        runs.push(dx);
    }
    assert!(
        runs[0]
            .iter()
            .zip(&runs[1])
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "{what}: strided dx twin"
    );
}

/// Strided input gradients on the shift layout: strides 2 and 3 (also per axis),
/// paddings 0..2, dilations 1 and 2, kernels 1..3, odd and even sizes, 2D as `[1, h, w]`,
/// SLCF-S's strided shapes, and sizes where a parity class has no contributing tap.
#[test]
fn strided_input_grad_equals_the_im2col_one() {
    let mut gs = vec![
        ConvGeom::new(8, 16, [16, 14, 16], [3; 3], [2; 3], [1; 3], [1; 3]).unwrap(),
        ConvGeom::new(16, 32, [9, 12, 8], [3; 3], [2; 3], [1; 3], [1; 3]).unwrap(),
        ConvGeom::new(3, 16, [1, 37, 61], [1, 3, 3], [1, 2, 2], [0, 1, 1], [1; 3]).unwrap(),
        ConvGeom::new(5, 7, [1, 24, 33], [1, 3, 3], [1, 2, 2], [0, 1, 1], [1; 3]).unwrap(),
        ConvGeom::new(3, 5, [7, 9, 11], [3; 3], [3; 3], [2; 3], [1; 3]).unwrap(),
        ConvGeom::new(2, 3, [10, 9, 7], [3; 3], [2; 3], [0; 3], [2; 3]).unwrap(),
        ConvGeom::new(4, 3, [8, 7, 9], [3; 3], [2; 3], [2; 3], [2; 3]).unwrap(),
        ConvGeom::new(3, 4, [7, 8, 9], [1; 3], [2; 3], [0; 3], [1; 3]).unwrap(),
        ConvGeom::new(2, 5, [6, 7, 8], [1; 3], [3, 2, 1], [1, 0, 1], [1; 3]).unwrap(),
        ConvGeom::new(3, 2, [9, 5, 12], [2, 3, 3], [2, 3, 2], [1, 0, 2], [1, 2, 1]).unwrap(),
        ConvGeom::new(6, 9, [5, 6, 17], [3; 3], [2, 1, 2], [1; 3], [1; 3]).unwrap(),
    ];
    gs.extend(geoms().into_iter().filter(|g| g.stride != [1; 3]));
    for (i, g) in gs.into_iter().enumerate() {
        let w = lcg(g.weight_len(), 50 + i as u64);
        let dy = lcg(g.cout * g.out_len(), 60 + i as u64);
        let mut want = vec![0f32; g.cin * g.in_len()];
        conv::input_grad(&g, &dy, &w, &mut want);
        check_strided_input_grad(&g, &dy, &w, &want, &format!("strided geom {i} {g:?}"));
    }
}
