//! Unit tests of `neon` (a file of their own so the module reads without them).
use super::super::requant::{quantize_multiplier, AddQuant};
use super::super::testutil::{cases, too_big_for_miri, two_channel_conv, Rng, RqVecs};
use super::*;
use crate::config::{Dims2, Dims3};

fn params(r: &mut Rng, cout: usize, per_out: usize) -> (Vec<i8>, Vec<i32>, Vec<i32>, Vec<i32>) {
    let mut w = vec![0i8; cout * per_out];
    r.fill_i8(&mut w, -128, 127);
    let bias = (0..cout).map(|_| r.i32_in(-1 << 20, 1 << 20)).collect();
    let (mut m, mut s) = (vec![], vec![]);
    for _ in 0..cout {
        let (mm, ss) = match r.below(6) {
            0 => (r.i32_in(0, i32::MAX), r.i32_in(-31, 31)),
            1 => quantize_multiplier(2f64.powf(r.f64_in(0.0, 20.0))).unwrap(),
            _ => quantize_multiplier(2f64.powf(r.f64_in(-18.0, -4.0))).unwrap(),
        };
        m.push(mm);
        s.push(ss);
    }
    (w, bias, m, s)
}

#[test]
fn neon_conv_algorithm_matches_reference() {
    let mut r = Rng::new(0x5EED);
    let mut n = 0;
    while n < cases(150, 12) {
        let (cin, cout) = (r.usize_in(1, 20), r.usize_in(1, 20));
        let (k, s, pad, d) = (
            r.pick(&[1, 3, 3]),
            r.pick(&[1, 1, 2, 3]),
            r.usize_in(0, 2),
            r.pick(&[1, 2]),
        );
        let two_d = r.below(3) == 0;
        let (w, bias, mult, shift) = params(&mut r, cout, cin * k * k * if two_d { 1 } else { k });
        let zps = [-128, 127, r.i32_in(-128, 127)];
        let p = ConvI8 {
            weights: &w,
            bias: &bias,
            mult: &mult,
            shift: &shift,
            zp_in: r.pick(&zps),
            zp_out: r.pick(&zps),
            relu: r.below(2) == 0,
        };
        if two_d {
            let Ok(sh) = Conv2dShape::new(
                cin,
                cout,
                Dims2 {
                    h: r.usize_in(1, 9),
                    w: r.usize_in(1, 40),
                },
                k,
                s,
                pad,
                d,
            ) else {
                continue;
            };
            if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                continue;
            }
            let mut x = vec![0i8; sh.input_len()];
            r.fill_i8(&mut x, -128, 127);
            let (mut want, mut got) = (vec![0i8; sh.output_len()], vec![0x55i8; sh.output_len()]);
            reference_i8::conv2d(&sh, &x, &p, &mut want).unwrap();
            assert!(conv(sh.geom(), &x, &p, &mut got));
            assert_eq!(got, want, "{sh:?}");
        } else {
            let dims = Dims3 {
                x: r.usize_in(1, 5),
                y: r.usize_in(1, 7),
                z: r.usize_in(1, 30),
            };
            let Ok(sh) = Conv3dShape::new(cin, cout, dims, k, s, pad, d) else {
                continue;
            };
            if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                continue;
            }
            let mut x = vec![0i8; sh.input_len()];
            r.fill_i8(&mut x, -128, 127);
            let (mut want, mut got) = (vec![0i8; sh.output_len()], vec![0x55i8; sh.output_len()]);
            reference_i8::conv3d(&sh, &x, &p, &mut want).unwrap();
            assert!(conv(sh.geom(), &x, &p, &mut got));
            assert_eq!(got, want, "{sh:?}");
            let mut via = vec![0i8; sh.output_len()];
            NEON.conv3d_i8(&sh, &x, &p, &mut via).unwrap();
            assert_eq!(via, want);
        }
        n += 1;
    }
}

/// Long rows (the 2D convs: the 32-byte window path and its row-end fallback), every
/// stride, dilation and padding, bit for bit against the reference.
#[test]
fn neon_long_rows_match_reference() {
    let mut r = Rng::new(0x1A2B);
    let mut n = 0;
    while n < cases(80, 6) {
        let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 12));
        let (k, s, pad, d) = (
            r.pick(&[1, 3, 3]),
            r.usize_in(1, 3),
            r.usize_in(0, 2),
            r.pick(&[1, 2]),
        );
        let dims = Dims2 {
            h: r.usize_in(1, 4),
            w: r.usize_in(17, 120),
        };
        let Ok(sh) = Conv2dShape::new(cin, cout, dims, k, s, pad, d) else {
            continue;
        };
        if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
            continue;
        }
        let (w, bias, mult, shift) = params(&mut r, cout, sh.weights_per_out());
        let p = ConvI8 {
            weights: &w,
            bias: &bias,
            mult: &mult,
            shift: &shift,
            zp_in: r.i32_in(-128, 127),
            zp_out: r.i32_in(-128, 127),
            relu: r.below(2) == 0,
        };
        let mut x = vec![0i8; sh.input_len()];
        r.fill_i8(&mut x, -128, 127);
        let (mut want, mut got) = (vec![0i8; sh.output_len()], vec![0x55i8; sh.output_len()]);
        reference_i8::conv2d(&sh, &x, &p, &mut want).unwrap();
        assert!(conv(sh.geom(), &x, &p, &mut got));
        assert_eq!(got, want, "{sh:?}");
        n += 1;
    }
}

/// The edge-aware vector row loads equal the per-lane gather for every row length, output
/// chunk, tap, stride, padding and dilation the shapes allow (row ends included).
#[test]
fn vector_row_loads_equal_the_gather() {
    let row: Vec<i8> = (0..40).map(|i| i as i8 - 20).collect();
    let mut n_checked = 0;
    for n in 1..=40 {
        let row = &row[..n];
        for (k, s, pad, d) in [
            (3, 1, 1, 1),
            (3, 2, 1, 1),
            (3, 1, 2, 2),
            (3, 2, 0, 1),
            (3, 1, 0, 2),
        ]
        .into_iter()
        .chain((1..=3).flat_map(|s| (0..=2).map(move |p| (3, s, p, 1))))
        {
            let Ok(sh) = Conv3dShape::new(1, 1, Dims3 { x: 1, y: 1, z: n }, k, s, pad, d) else {
                continue;
            };
            let a = sh.geom().ax[2];
            for z0 in (0..a.n_out).step_by(8) {
                for k2 in 0..a.k {
                    let first = z0 * a.stride + k2 * a.dil;
                    let want = lanes::lanes8(gather(row, first, &a, 77));
                    let got = lanes::lanes8(Load::plan(n, z0, k2, &a).load(
                        row,
                        lanes::splat8(77),
                        77,
                        &a,
                    ));
                    assert_eq!(got, want, "n {n} k{k} s{s} p{pad} d{d} z0 {z0} k2 {k2}");
                    n_checked += 1;
                }
            }
        }
    }
    assert!(n_checked > 500);
}

/// The upsample-add: the table path (large adds) and the small-add fallback equal the
/// reference.
#[test]
#[cfg_attr(miri, ignore)] // 2^18 elements and a 2^16-entry table: minutes interpreted
fn neon_add_upsampled_matches_reference() {
    let mut r = Rng::new(0xADD5);
    for (ch, fine) in [
        (8, Dims3 { x: 64, y: 64, z: 8 }),
        (3, Dims3 { x: 4, y: 6, z: 2 }),
    ] {
        let q = AddQuant::from_scales(0.05, -3, 0.08, 10, 0.1, -7).unwrap();
        let mut acc = vec![0i8; ch * fine.len()];
        r.fill_i8(&mut acc, -128, 127);
        let coarse = (fine.x / 2) * (fine.y / 2) * (fine.z / 2);
        let mut src = vec![0i8; ch * coarse];
        r.fill_i8(&mut src, -128, 127);
        let mut want = acc.clone();
        reference_i8::add_upsampled(ch, fine, &mut want, &src, &q).unwrap();
        NEON.add_upsampled_i8(ch, fine, &mut acc, &src, &q).unwrap();
        assert_eq!(acc, want, "{ch} x {fine:?}");
    }
    let mut bad = vec![0i8; 5];
    let q = AddQuant::from_scales(0.05, -3, 0.08, 10, 0.1, -7).unwrap();
    assert!(NEON
        .add_upsampled_i8(1, Dims3 { x: 2, y: 2, z: 2 }, &mut bad, &[0], &q)
        .is_err());
}

/// The row-window conv (FoV saving) on sparse inputs equals the full reference conv.
#[test]
fn neon_row_window_conv_matches_reference() {
    let mut r = Rng::new(0xF11E);
    let mut n = 0;
    while n < cases(150, 12) {
        let Some((sh, dims)) = r.window_conv(12, Dims3 { x: 6, y: 9, z: 20 }) else {
            continue;
        };
        let (cin, cout) = (sh.geom().cin, sh.geom().cout);
        let (w, bias, mult, shift) = params(&mut r, cout, sh.weights_per_out());
        let zp_in = r.i32_in(-128, 127);
        let rq = RqVecs { bias, mult, shift };
        let p = rq.conv(&w, zp_in, r.i32_in(-128, 127), r.below(2) == 0);
        let (col, x) = r.column_volume(cin, dims, zp_in as i8, 3);
        let rows = RowWindow::active(&sh, &x, &p, &col).unwrap();
        let mut want = vec![0i8; sh.output_len()];
        reference_i8::conv3d(&sh, &x, &p, &mut want).unwrap();
        let mut got = vec![0x55i8; sh.output_len()];
        NEON.conv3d_i8_rows(&sh, &x, &p, &rows, &mut got).unwrap();
        assert_eq!(got, want, "{sh:?}");
        n += 1;
    }
}

/// The twin of `x86::tests::tiny_edge_shapes_match_reference`: small edge-case shapes (odd
/// channel counts and 8 +- 1, dimensions of 1, kernel sizes 1 to 3 with every stride,
/// dilation and padding the shape checks accept), bit for bit against the reference. On
/// x86 hosts (and under Miri) this runs the lane emulation, on aarch64 the intrinsics.
#[test]
fn neon_tiny_edge_shapes_match_reference() {
    let mut r = Rng::new(0x7E57);
    // Miri interprets every instruction: a smaller sample of the same distribution, without
    // the cases above its MAC budget.
    let total = cases(600, 40);
    const CH: [usize; 10] = [1, 2, 3, 5, 7, 8, 9, 15, 16, 17];
    let dim = |r: &mut Rng, hi: usize| match r.below(3) {
        0 => 1,
        _ => r.usize_in(1, hi),
    };
    let (mut tested, mut simd) = (0, 0);
    for case in 0..total {
        let (cin, cout) = (r.pick(&CH), r.pick(&CH));
        let (k, s, pad, d) = (
            r.usize_in(1, 3),
            r.usize_in(1, 3),
            r.usize_in(0, 2),
            r.usize_in(1, 3),
        );
        let two_d = case % 3 == 0;
        let (w, bias, mult, shift) = params(&mut r, cout, cin * k * k * if two_d { 1 } else { k });
        let zps = [-128, 127, r.i32_in(-128, 127)];
        let p = ConvI8 {
            weights: &w,
            bias: &bias,
            mult: &mult,
            shift: &shift,
            zp_in: r.pick(&zps),
            zp_out: r.pick(&zps),
            relu: r.below(2) == 0,
        };
        let (geom, x, want) = if two_d {
            let dims = Dims2 {
                h: dim(&mut r, 6),
                w: dim(&mut r, 40),
            };
            let Ok(sh) = Conv2dShape::new(cin, cout, dims, k, s, pad, d) else {
                continue;
            };
            if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                continue;
            }
            let mut x = vec![0i8; sh.input_len()];
            r.fill_i8(&mut x, -128, 127);
            let mut want = vec![0i8; sh.output_len()];
            reference_i8::conv2d(&sh, &x, &p, &mut want).unwrap();
            let mut via = vec![0x55i8; sh.output_len()];
            conv2d_i8(&sh, &x, &p, &mut via).unwrap();
            assert_eq!(via, want, "case {case} {sh:?}");
            (*sh.geom(), x, want)
        } else {
            let dims = Dims3 {
                x: dim(&mut r, 4),
                y: dim(&mut r, 5),
                z: dim(&mut r, 20),
            };
            let Ok(sh) = Conv3dShape::new(cin, cout, dims, k, s, pad, d) else {
                continue;
            };
            if too_big_for_miri(sh.output_len() * sh.weights_per_out()) {
                continue;
            }
            let mut x = vec![0i8; sh.input_len()];
            r.fill_i8(&mut x, -128, 127);
            let mut want = vec![0i8; sh.output_len()];
            reference_i8::conv3d(&sh, &x, &p, &mut want).unwrap();
            let mut via = vec![0x55i8; sh.output_len()];
            conv3d_i8(&sh, &x, &p, &mut via).unwrap();
            assert_eq!(via, want, "case {case} {sh:?}");
            (*sh.geom(), x, want)
        };
        let mut got = vec![0x55i8; want.len()];
        if conv(&geom, &x, &p, &mut got) {
            assert_eq!(got, want, "case {case} {geom:?}");
            simd += 1;
        }
        tested += 1;
    }
    assert!(tested >= cases(301, 3), "only {tested} valid shapes");
    assert!(simd * 10 >= tested * 8, "NEON ran {simd} of {tested}");
}

#[test]
fn neon_conv_errors_are_the_reference_errors() {
    let sh = Conv3dShape::new(2, 2, Dims3 { x: 3, y: 3, z: 3 }, 3, 1, 1, 1).unwrap();
    let x = vec![0i8; 54];
    let w = vec![1i8; 108];
    let ok = two_channel_conv(&w);
    for p in [
        ConvI8 { zp_in: 128, ..ok },
        ConvI8 {
            shift: &[3, 32],
            ..ok
        },
        ConvI8 { bias: &[0], ..ok },
    ] {
        let (mut a, mut b) = (vec![0i8; 54], vec![0i8; 54]);
        assert_eq!(
            conv3d_i8(&sh, &x, &p, &mut a),
            reference_i8::conv3d(&sh, &x, &p, &mut b)
        );
    }
    // A saturating bias falls back to the reference.
    let p = ConvI8 {
        bias: &[i32::MAX, i32::MIN],
        ..ok
    };
    let (mut a, mut b) = (vec![0i8; 54], vec![0i8; 54]);
    conv3d_i8(&sh, &x, &p, &mut a).unwrap();
    reference_i8::conv3d(&sh, &x, &p, &mut b).unwrap();
    assert_eq!(a, b);
}
