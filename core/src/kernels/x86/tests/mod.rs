//! Bit-exactness tests of the x86 kernels against the scalar reference, for every level this
//! CPU supports (AVX2 and AVX-512 VNNI on the development machine), plus checks that the
//! SIMD path (not the reference fallback) is what ran.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::super::conformance::layer_input;
use super::super::requant::{quantize_multiplier, AddQuant};
use super::super::shapes::{Conv2dShape, Conv3dShape, FusionShape, PointwiseShape};
use super::super::testutil::{cases, too_big_for_miri, two_channel_conv, OwnedConv as Params, Rng};
use super::super::{
    reference_i8, Buffer, Column, ConvI8, FusionInput, KernelError, Kernels, RowWindow, OUTSIDE,
};
use super::{avx2, avx512_vnni, X86Kernels};
use crate::config::{Dims2, Dims3, LayerId, LAYERS, SLCF_S, SLCF_T};

mod network;
mod speed;

/// The levels this CPU supports.
fn levels() -> Vec<&'static X86Kernels> {
    let v: Vec<_> = [avx512_vnni(), avx2()].into_iter().flatten().collect();
    if v.is_empty() {
        eprintln!("no AVX2 on this CPU: x86 kernel tests are vacuous");
    }
    v
}

/// Random parameters: weights over the full i8 range, zero points with extra weight on
/// -128 and 127, multipliers from realistic (< 1) to large (left shifts) and raw random
/// `(mult, shift)` pairs, biases moderate (so the SIMD path runs) unless `wild`.
fn random_params(r: &mut Rng, cout: usize, per_out: usize, wild: bool) -> Params {
    let mut w = vec![0i8; cout * per_out];
    r.fill_i8(&mut w, -128, 127);
    let bias = (0..cout)
        .map(|_| {
            if wild && r.below(3) == 0 {
                r.i32_any()
            } else {
                r.i32_in(-1 << 20, 1 << 20)
            }
        })
        .collect();
    let (mut mult, mut shift) = (vec![], vec![]);
    for _ in 0..cout {
        let (m, s) = match r.below(12) {
            0 => (r.i32_in(0, i32::MAX), r.i32_in(-31, 31)),
            1 => (0, 0),
            2 => quantize_multiplier(2f64.powf(r.f64_in(0.0, 20.0))).unwrap(),
            _ => quantize_multiplier(2f64.powf(r.f64_in(-18.0, -4.0))).unwrap(),
        };
        mult.push(m);
        shift.push(s);
    }
    let zp = |r: &mut Rng| match r.below(5) {
        0 => -128,
        1 => 127,
        _ => r.i32_in(-128, 127),
    };
    Params {
        w,
        bias,
        mult,
        shift,
        zp_in: zp(r),
        zp_out: zp(r),
        relu: r.below(2) == 0,
    }
}

fn rand_i8(r: &mut Rng, n: usize) -> Vec<i8> {
    let mut v = vec![0i8; n];
    r.fill_i8(&mut v, -128, 127);
    v
}

/// Runs a 3D conv through the reference and every level; returns how many levels ran SIMD.
fn check_conv3d(shape: &Conv3dShape, x: &[i8], q: &Params, what: &str) -> usize {
    let mut want = vec![0i8; shape.output_len()];
    reference_i8::conv3d(shape, x, &q.conv(), &mut want).unwrap();
    let mut simd = 0;
    for k in levels() {
        let mut got = vec![0x55i8; shape.output_len()];
        let done = k
            .conv_i8(shape.geom(), x, &q.conv(), &mut got, |o| {
                reference_i8::conv3d(shape, x, &q.conv(), o)
            })
            .unwrap();
        if got != want {
            let i = got.iter().zip(&want).position(|(a, b)| a != b).unwrap();
            panic!(
                "{} {what}: first difference at {i} of {}: {} vs {}",
                k.name(),
                want.len(),
                got[i],
                want[i]
            );
        }
        simd += usize::from(done);
        // The trait method gives the same bits.
        let mut via_trait = vec![0i8; shape.output_len()];
        k.conv3d_i8(shape, x, &q.conv(), &mut via_trait).unwrap();
        assert_eq!(via_trait, want, "{} {what} (trait)", k.name());
    }
    simd
}

fn check_conv2d(shape: &Conv2dShape, x: &[i8], q: &Params, what: &str) -> usize {
    let mut want = vec![0i8; shape.output_len()];
    reference_i8::conv2d(shape, x, &q.conv(), &mut want).unwrap();
    let mut simd = 0;
    for k in levels() {
        let mut got = vec![0x55i8; shape.output_len()];
        let done = k
            .conv_i8(shape.geom(), x, &q.conv(), &mut got, |o| {
                reference_i8::conv2d(shape, x, &q.conv(), o)
            })
            .unwrap();
        assert!(got == want, "{} {what}", k.name());
        simd += usize::from(done);
    }
    simd
}

#[test]
fn conv3d_matches_reference_on_random_shapes() {
    let mut r = Rng::new(701);
    let (mut tested, mut simd) = (0, 0);
    for case in 0..cases(300, 24) {
        let (cin, cout) = if case % 10 == 0 {
            (r.usize_in(1, 33), r.usize_in(1, 33))
        } else {
            (r.usize_in(1, 12), r.usize_in(1, 12))
        };
        let k = r.pick(&[1, 2, 3, 3, 3]);
        let s = r.pick(&[1, 1, 2, 3]);
        let p = r.usize_in(0, 2);
        let d = r.pick(&[1, 1, 2]);
        let dims = Dims3 {
            x: r.usize_in(1, 7),
            y: r.usize_in(1, 11),
            z: r.usize_in(1, 37),
        };
        let Ok(shape) = Conv3dShape::new(cin, cout, dims, k, s, p, d) else {
            continue;
        };
        if too_big_for_miri(shape.output_len() * shape.weights_per_out()) {
            continue;
        }
        let x = rand_i8(&mut r, shape.input_len());
        let q = random_params(&mut r, cout, shape.weights_per_out(), case % 7 == 0);
        let what = format!("case {case}: {cin}->{cout} {dims:?} k{k} s{s} p{p} d{d}");
        simd += check_conv3d(&shape, &x, &q, &what);
        tested += 1;
    }
    // Nearly every case must have run SIMD (the wild-bias cases may fall back).
    let n = levels().len();
    assert!(tested > 0);
    assert!(
        simd * 10 >= tested * n * 8,
        "SIMD ran {simd} of {} times",
        tested * n
    );
}

#[test]
fn conv2d_matches_reference_on_random_shapes() {
    let mut r = Rng::new(702);
    let (mut tested, mut simd) = (0, 0);
    for case in 0..cases(200, 24) {
        let (cin, cout) = (r.usize_in(1, 33), r.usize_in(1, 33));
        let k = r.pick(&[1, 3, 3]);
        let s = r.pick(&[1, 2, 2, 3]);
        let p = r.usize_in(0, 2);
        let d = r.pick(&[1, 1, 2]);
        let dims = Dims2 {
            h: r.usize_in(1, 20),
            w: r.usize_in(1, 90),
        };
        let Ok(shape) = Conv2dShape::new(cin, cout, dims, k, s, p, d) else {
            continue;
        };
        if too_big_for_miri(shape.output_len() * shape.weights_per_out()) {
            continue;
        }
        let x = rand_i8(&mut r, shape.input_len());
        let q = random_params(&mut r, cout, shape.weights_per_out(), false);
        let what = format!("case {case}: {cin}->{cout} {dims:?} k{k} s{s} p{p} d{d}");
        simd += check_conv2d(&shape, &x, &q, &what);
        tested += 1;
    }
    assert!(tested > 0);
    assert_eq!(simd, tested * levels().len());
}

/// Every optimized kernel on many small edge-case shapes, bit for bit against the reference:
/// odd channel counts (and 8, 16 +- 1 around the register blocks), dimensions of 1 voxel,
/// kernel sizes 1 to 3 with every stride, dilation and padding the shape checks accept, and
/// per-voxel kernels on 1 to 40 voxels (the vector tails). Small enough to run under Miri and
/// AddressSanitizer (`tools/miri.sh`, `tools/asan.sh`), which catch a tile, weight, row or
/// tail access out of bounds that the bit-exact comparison alone could miss.
#[test]
fn tiny_edge_shapes_match_reference() {
    let mut r = Rng::new(709);
    // Miri interprets every instruction: a smaller sample of the same distribution, without
    // the cases above its MAC budget.
    let (conv_cases, vox_cases) = (cases(600, 40), cases(160, 12));
    const CH: [usize; 10] = [1, 2, 3, 5, 7, 8, 9, 15, 16, 17];
    let dim = |r: &mut Rng, hi: usize| match r.below(3) {
        0 => 1,
        _ => r.usize_in(1, hi),
    };
    let (mut tested, mut simd) = (0, 0);
    for case in 0..conv_cases {
        let (cin, cout) = (r.pick(&CH), r.pick(&CH));
        let (k, s, p, d) = (
            r.usize_in(1, 3),
            r.usize_in(1, 3),
            r.usize_in(0, 2),
            r.usize_in(1, 3),
        );
        let wild = case % 11 == 0;
        let what = format!("case {case}: {cin}->{cout} k{k} s{s} p{p} d{d}");
        if case % 3 == 0 {
            let dims = Dims2 {
                h: dim(&mut r, 6),
                w: dim(&mut r, 40),
            };
            let Ok(shape) = Conv2dShape::new(cin, cout, dims, k, s, p, d) else {
                continue;
            };
            if too_big_for_miri(shape.output_len() * shape.weights_per_out()) {
                continue;
            }
            let x = rand_i8(&mut r, shape.input_len());
            let q = random_params(&mut r, cout, shape.weights_per_out(), wild);
            simd += check_conv2d(&shape, &x, &q, &format!("{what} {dims:?}"));
        } else {
            let dims = Dims3 {
                x: dim(&mut r, 4),
                y: dim(&mut r, 5),
                z: dim(&mut r, 20),
            };
            let Ok(shape) = Conv3dShape::new(cin, cout, dims, k, s, p, d) else {
                continue;
            };
            if too_big_for_miri(shape.output_len() * shape.weights_per_out()) {
                continue;
            }
            let x = rand_i8(&mut r, shape.input_len());
            let q = random_params(&mut r, cout, shape.weights_per_out(), wild);
            simd += check_conv3d(&shape, &x, &q, &format!("{what} {dims:?}"));
        }
        tested += 1;
    }
    let n = levels().len();
    assert!(tested >= cases(301, 3), "only {tested} valid shapes");
    assert!(
        simd * 10 >= tested * n * 8,
        "SIMD ran {simd} of {} times",
        tested * n
    );
    for case in 0..vox_cases {
        let vox = if case % 4 == 0 { 1 } else { r.usize_in(1, 40) };
        let (ca, cb, cout) = (r.pick(&CH), r.pick(&CH), r.pick(&CH));
        let shape = FusionShape::new(ca, cb, cout, vox).unwrap();
        if too_big_for_miri(2 * cout * vox * (ca + cb)) {
            continue;
        }
        let a = rand_i8(&mut r, ca * vox);
        let src = rand_i8(&mut r, cb * vox);
        let bc = rand_i8(&mut r, cb);
        let map: Vec<u32> = (0..vox)
            .map(|_| match r.below(3) {
                0 => OUTSIDE,
                _ => r.below(vox as u64) as u32,
            })
            .collect();
        let q = random_params(&mut r, cout, ca + cb, false);
        for b in [
            FusionInput::Dense(&src[..]),
            FusionInput::Gather {
                src: &src,
                map: &map,
            },
            FusionInput::Broadcast(&bc[..]),
        ] {
            let mut want = vec![0i8; cout * vox];
            reference_i8::fusion1x1(&shape, &a, b, &q.conv(), &mut want).unwrap();
            for k in levels() {
                let mut got = vec![0x55i8; cout * vox];
                assert!(k.fusion_i8(&shape, &a, b, &q.conv(), &mut got).unwrap());
                assert!(got == want, "{} fusion case {case} {b:?}", k.name());
            }
        }
        let classes = r.usize_in(2, 19);
        let cshape = PointwiseShape::new(ca, classes, vox).unwrap();
        let cq = random_params(&mut r, classes, ca, false);
        let mut want = vec![0u8; vox];
        reference_i8::class_argmax(&cshape, &a, &cq.conv(), &mut want).unwrap();
        for k in levels() {
            let mut got = vec![0xAAu8; vox];
            k.class_i8(&cshape, &a, &cq.conv(), &mut got).unwrap();
            assert_eq!(got, want, "{} class case {case}", k.name());
        }
        let fine = Dims3 {
            x: dim(&mut r, 3),
            y: dim(&mut r, 3),
            z: dim(&mut r, 19),
        };
        let ch = r.usize_in(1, 3);
        check_random_add(&mut r, ch, fine, case);
    }
}

/// A random `AddQuant` from scales and random operands of `ch` channels on `fine`: every x86
/// level must run its optimized add and match the reference bit for bit.
fn check_random_add(r: &mut Rng, ch: usize, fine: Dims3, case: usize) {
    let coarse = super::super::upsample::coarse_dims(fine);
    let aq = AddQuant::from_scales(
        r.f64_in(0.005, 0.2),
        r.i32_in(-128, 127),
        r.f64_in(0.005, 0.2),
        r.i32_in(-128, 127),
        r.f64_in(0.005, 0.3),
        r.i32_in(-128, 127),
    )
    .unwrap();
    let acc0 = rand_i8(r, ch * fine.len());
    let usrc = rand_i8(r, ch * coarse.len());
    let mut want = acc0.clone();
    reference_i8::add_upsampled(ch, fine, &mut want, &usrc, &aq).unwrap();
    for k in levels() {
        let mut got = acc0.clone();
        assert!(k.add_i8(ch, fine, &mut got, &usrc, &aq).unwrap());
        assert_eq!(got, want, "{} add case {case} {fine:?} {aq:?}", k.name());
    }
}

/// The row-window conv (FoV saving) of every level on a sparse input: equal to the full
/// reference conv; returns how many levels ran SIMD.
fn check_rows(shape: &Conv3dShape, x: &[i8], col: &Column, q: &Params, what: &str) -> usize {
    let mut want = vec![0i8; shape.output_len()];
    reference_i8::conv3d(shape, x, &q.conv(), &mut want).unwrap();
    let rows = RowWindow::active(shape, x, &q.conv(), col).unwrap();
    let mut simd = 0;
    for k in levels() {
        let mut got = vec![0x55i8; shape.output_len()];
        let done = k
            .conv_i8_rows(shape.geom(), x, &q.conv(), &rows, &mut got, |o| {
                reference_i8::conv3d_rows(shape, x, &q.conv(), &rows, o)
            })
            .unwrap();
        assert!(got == want, "{} {what} (row window)", k.name());
        let mut via_trait = vec![0x55i8; shape.output_len()];
        k.conv3d_i8_rows(shape, x, &q.conv(), &rows, &mut via_trait)
            .unwrap();
        assert!(via_trait == want, "{} {what} (row window, trait)", k.name());
        simd += usize::from(done);
    }
    simd
}

#[test]
fn row_window_convs_match_the_full_reference() {
    let mut r = Rng::new(709);
    let (mut tested, mut simd) = (0, 0);
    for case in 0..cases(300, 24) {
        let Some((shape, dims)) = r.window_conv(12, Dims3 { x: 9, y: 13, z: 20 }) else {
            continue;
        };
        let (cin, cout) = (shape.geom().cin, shape.geom().cout);
        let q = random_params(&mut r, cout, shape.weights_per_out(), false);
        let (col, x) = r.column_volume(cin, dims, q.zp_in as i8, 3);
        let what = format!("case {case}: {shape:?}");
        simd += check_rows(&shape, &x, &col, &q, &what);
        tested += 1;
    }
    assert!(tested > 0);
    assert!(
        simd * 10 >= tested * levels().len() * 8,
        "SIMD ran {simd} times"
    );
}

#[test]
fn fusion_matches_reference_for_all_second_inputs() {
    let mut r = Rng::new(704);
    for case in 0..cases(120, 12) {
        let (ca, cb, cout) = (r.usize_in(1, 17), r.usize_in(1, 17), r.usize_in(1, 33));
        let vox = if case % 4 == 0 {
            r.usize_in(200, 1500)
        } else {
            r.usize_in(1, 150)
        };
        let shape = FusionShape::new(ca, cb, cout, vox).unwrap();
        if too_big_for_miri(2 * cout * vox * (ca + cb)) {
            continue;
        }
        let a = rand_i8(&mut r, ca * vox);
        let src = rand_i8(&mut r, cb * vox);
        let bc = rand_i8(&mut r, cb);
        let base = r.usize_in(0, vox);
        let map: Vec<u32> = (0..vox)
            .map(|v| match r.below(4) {
                0 => OUTSIDE,
                1 => r.below(vox as u64) as u32,
                _ => ((base + v) % vox) as u32, // contiguous runs, as a warp gives
            })
            .collect();
        let q = random_params(&mut r, cout, ca + cb, case % 9 == 0);
        let inputs = [
            FusionInput::Dense(&src[..]),
            FusionInput::Gather {
                src: &src,
                map: &map,
            },
            FusionInput::Broadcast(&bc[..]),
        ];
        for b in inputs {
            let mut want = vec![0i8; cout * vox];
            reference_i8::fusion1x1(&shape, &a, b, &q.conv(), &mut want).unwrap();
            for k in levels() {
                let mut got = vec![0x55i8; cout * vox];
                let done = k.fusion_i8(&shape, &a, b, &q.conv(), &mut got).unwrap();
                assert!(got == want, "{} case {case} {b:?}", k.name());
                assert!(done || case % 9 == 0, "{} case {case} fell back", k.name());
            }
        }
    }
}

#[test]
fn class_argmax_matches_reference() {
    let mut r = Rng::new(705);
    for case in 0..cases(150, 12) {
        let (cin, classes) = (r.usize_in(1, 33), r.usize_in(2, 40));
        let vox = r.usize_in(1, 700);
        let shape = PointwiseShape::new(cin, classes, vox).unwrap();
        if too_big_for_miri(2 * classes * vox * cin) {
            continue;
        }
        let x = rand_i8(&mut r, cin * vox);
        let mut q = random_params(&mut r, classes, cin, false);
        match case % 4 {
            0 => {
                // One shared multiplier: the accumulator comparison.
                let (m, s) = (q.mult[0].max(1 << 30), q.shift[0]);
                q.mult.iter_mut().for_each(|v| *v = m);
                q.shift.iter_mut().for_each(|v| *v = s);
            }
            1 => {
                // Realistic per-class multipliers close to each other, and an exact tie.
                for (m, s) in q.mult.iter_mut().zip(q.shift.iter_mut()) {
                    (*m, *s) = quantize_multiplier(2f64.powf(r.f64_in(-12.0, -9.0))).unwrap();
                }
                let (lo, hi) = (r.usize_in(0, classes - 2), classes - 1);
                let row = q.w[lo * cin..(lo + 1) * cin].to_vec();
                q.w[hi * cin..].copy_from_slice(&row);
                q.bias[hi] = q.bias[lo];
                q.mult[hi] = q.mult[lo];
                q.shift[hi] = q.shift[lo];
            }
            _ => {}
        }
        let mut want = vec![0u8; vox];
        reference_i8::class_argmax(&shape, &x, &q.conv(), &mut want).unwrap();
        for k in levels() {
            let mut got = vec![0xAAu8; vox];
            let done = k.class_i8(&shape, &x, &q.conv(), &mut got).unwrap();
            assert_eq!(got, want, "{} case {case}", k.name());
            if case % 4 < 2 {
                assert!(done, "{} case {case} fell back", k.name());
            }
        }
    }
}

#[test]
fn large_adds_take_the_table_and_match_reference() {
    let fine = Dims3 {
        x: 32,
        y: 32,
        z: 32,
    };
    let ch = 8;
    if super::super::testutil::too_big_for_miri(ch * fine.len() * 64) {
        return;
    }
    let mut r = Rng::new(707);
    assert!(ch * fine.len() >= super::super::add_lut::MIN_ELEMENTS);
    for case in 0..cases(4, 1) {
        check_random_add(&mut r, ch, fine, case);
    }
}

#[test]
fn add_upsampled_matches_reference() {
    let mut r = Rng::new(706);
    for case in 0..cases(80, 16) {
        let fine = Dims3 {
            x: r.usize_in(1, 6),
            y: r.usize_in(1, 6),
            z: r.usize_in(1, 40),
        };
        let c = super::super::upsample::coarse_dims(fine);
        let ch = r.usize_in(1, 4);
        let q = if case % 5 == 0 {
            // Raw validated parameters, left shifts included.
            AddQuant {
                zp_a: r.i32_in(-128, 127),
                mult_a: r.i32_in(0, i32::MAX),
                shift_a: r.i32_in(-2, 31),
                zp_b: r.i32_in(-128, 127),
                mult_b: r.i32_in(0, i32::MAX),
                shift_b: r.i32_in(-2, 31),
                mult_out: r.i32_in(0, i32::MAX),
                shift_out: r.i32_in(-31, 31),
                zp_out: r.i32_in(-128, 127),
            }
        } else {
            AddQuant::from_scales(
                r.f64_in(0.005, 0.2),
                r.i32_in(-128, 127),
                r.f64_in(0.005, 0.2),
                r.i32_in(-128, 127),
                r.f64_in(0.005, 0.3),
                r.i32_in(-128, 127),
            )
            .unwrap()
        };
        let acc0 = rand_i8(&mut r, ch * fine.len());
        let src = rand_i8(&mut r, ch * c.len());
        let mut want = acc0.clone();
        reference_i8::add_upsampled(ch, fine, &mut want, &src, &q).unwrap();
        for k in levels() {
            let mut got = acc0.clone();
            let done = k.add_i8(ch, fine, &mut got, &src, &q).unwrap();
            assert_eq!(got, want, "{} case {case} {fine:?} {q:?}", k.name());
            if case % 5 != 0 {
                assert!(done, "{} case {case} fell back", k.name());
            }
        }
    }
}

#[test]
fn bad_arguments_give_the_reference_errors() {
    let shape = Conv3dShape::new(2, 2, Dims3 { x: 3, y: 3, z: 3 }, 3, 1, 1, 1).unwrap();
    let x = vec![0i8; 54];
    let w = vec![1i8; 108];
    let ok = two_channel_conv(&w);
    let bad = [
        ConvI8 { zp_in: 128, ..ok },
        ConvI8 { zp_out: -129, ..ok },
        ConvI8 {
            shift: &[3, 32],
            ..ok
        },
        ConvI8 {
            mult: &[-1, 1],
            ..ok
        },
        ConvI8 { mult: &[1], ..ok },
        ConvI8 { bias: &[0], ..ok },
        ConvI8 {
            weights: &w[1..],
            ..ok
        },
    ];
    for k in levels() {
        for p in &bad {
            let mut a = vec![0i8; 54];
            let mut b = vec![0i8; 54];
            assert_eq!(
                k.conv3d_i8(&shape, &x, p, &mut a),
                reference_i8::conv3d(&shape, &x, p, &mut b)
            );
            assert!(k.conv3d_i8(&shape, &x, p, &mut a).is_err());
        }
        let mut short = vec![0i8; 53];
        assert_eq!(
            k.conv3d_i8(&shape, &x, &ok, &mut short),
            Err(KernelError::Len {
                buffer: Buffer::Output,
                expected: 54,
                got: 53
            })
        );
        assert_eq!(
            k.conv3d_i8(&shape, &x[1..], &ok, &mut [0i8; 54]),
            Err(KernelError::Len {
                buffer: Buffer::Input,
                expected: 54,
                got: 53
            })
        );
        let fs = FusionShape::new(2, 2, 2, 4).unwrap();
        let fw = vec![1i8; 8];
        let fp = ConvI8 { weights: &fw, ..ok };
        let map = [0u32, 1, 7, OUTSIDE];
        let src = [0i8; 8];
        assert_eq!(
            k.fusion1x1_i8(
                &fs,
                &[0; 8],
                FusionInput::Gather {
                    src: &src,
                    map: &map
                },
                &fp,
                &mut [0; 8]
            ),
            Err(KernelError::GatherIndex { voxel: 2 })
        );
        let ps = PointwiseShape::new(2, 257, 1).unwrap();
        assert_eq!(
            k.class_argmax_i8(&ps, &[0, 0], &ok, &mut [0]),
            Err(KernelError::TooManyClasses)
        );
        let aq = AddQuant::from_scales(0.1, 0, 0.1, 0, 0.1, 0).unwrap();
        let fine = Dims3 { x: 2, y: 2, z: 2 };
        assert_eq!(
            k.add_upsampled_i8(1, fine, &mut [0; 7], &[0], &aq),
            reference_i8::add_upsampled(1, fine, &mut [0; 7], &[0], &aq)
        );
    }
}

#[test]
fn extreme_biases_fall_back_and_stay_exact() {
    // Under Miri 4 input channels (64 take minutes there): the accumulator still saturates
    // the requantization, whose multiplier is the largest with a 31-bit left shift.
    let cin = if cfg!(miri) { 4 } else { 64 };
    let shape = Conv3dShape::new(cin, 1, Dims3 { x: 3, y: 3, z: 3 }, 3, 1, 1, 1).unwrap();
    let x = vec![127i8; shape.input_len()];
    let w = vec![-128i8; shape.weight_len()];
    for (bias, zp_in) in [(i32::MAX, -128), (i32::MIN, -128), (0, -128), (0, 127)] {
        let p = ConvI8 {
            weights: &w,
            bias: &[bias],
            mult: &[i32::MAX],
            shift: &[-31],
            zp_in,
            zp_out: 0,
            relu: false,
        };
        let mut want = vec![0i8; 27];
        reference_i8::conv3d(&shape, &x, &p, &mut want).unwrap();
        for k in levels() {
            let mut got = vec![0i8; 27];
            k.conv3d_i8(&shape, &x, &p, &mut got).unwrap();
            assert_eq!(got, want, "{} {bias} {zp_in}", k.name());
        }
    }
}
