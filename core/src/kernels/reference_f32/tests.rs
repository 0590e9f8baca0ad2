//! Unit tests of `reference_f32` (a file of their own so the module reads without them).
use super::super::testutil::{cases, materialized, report_speed, too_big_for_miri, Rng};
use super::super::OUTSIDE;
use super::*;
use crate::config::Dims2;

/// Output size by counting window positions (independent of `conv_out`).
fn out_size(n: usize, k: usize, s: usize, p: usize, d: usize) -> usize {
    (0..)
        .take_while(|o| o * s + d * (k - 1) < n + 2 * p)
        .count()
}

struct Naive {
    out: Vec<f64>,
    abs: Vec<f64>,
    taps: usize,
}

impl Naive {
    fn check(&self, got: &[f32], relu: bool, what: &str) {
        assert_eq!(got.len(), self.out.len(), "{what}");
        for (i, ((&g, &r), &a)) in got.iter().zip(&self.out).zip(&self.abs).enumerate() {
            let r = if relu { r.max(0.0) } else { r };
            let tol = (self.taps + 2) as f64 * f32::EPSILON as f64 * a;
            assert!(
                (g as f64 - r).abs() <= tol,
                "{what} at {i}: {g} vs {r} (tol {tol})"
            );
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn naive_conv3d(
    cin: usize,
    cout: usize,
    n: [usize; 3],
    k: usize,
    s: usize,
    p: usize,
    d: usize,
    x: &[f32],
    w: &[f32],
    b: &[f32],
) -> Naive {
    let o: Vec<usize> = n.iter().map(|&n| out_size(n, k, s, p, d)).collect();
    let mut out = vec![0.0; cout * o[0] * o[1] * o[2]];
    let mut abs = vec![0.0; out.len()];
    let at = |i: usize, t: usize, m: usize| -> Option<usize> {
        let c = (i * s + t * d) as isize - p as isize;
        (c >= 0 && (c as usize) < m).then_some(c as usize)
    };
    for co in 0..cout {
        for ox in 0..o[0] {
            for oy in 0..o[1] {
                for oz in 0..o[2] {
                    let mut sum = b[co] as f64;
                    let mut sa = sum.abs();
                    for ci in 0..cin {
                        for kx in 0..k {
                            for ky in 0..k {
                                for kz in 0..k {
                                    let (Some(ix), Some(iy), Some(iz)) =
                                        (at(ox, kx, n[0]), at(oy, ky, n[1]), at(oz, kz, n[2]))
                                    else {
                                        continue;
                                    };
                                    let xv = x[((ci * n[0] + ix) * n[1] + iy) * n[2] + iz];
                                    let wv = w[(((co * cin + ci) * k + kx) * k + ky) * k + kz];
                                    sum += xv as f64 * wv as f64;
                                    sa += (xv as f64 * wv as f64).abs();
                                }
                            }
                        }
                    }
                    let i = ((co * o[0] + ox) * o[1] + oy) * o[2] + oz;
                    out[i] = sum;
                    abs[i] = sa;
                }
            }
        }
    }
    Naive {
        out,
        abs,
        taps: cin * k * k * k + 1,
    }
}

#[allow(clippy::too_many_arguments)]
fn naive_conv2d(
    cin: usize,
    cout: usize,
    (h, wd): (usize, usize),
    k: usize,
    s: usize,
    p: usize,
    d: usize,
    x: &[f32],
    w: &[f32],
    b: &[f32],
) -> Naive {
    let (oh, ow) = (out_size(h, k, s, p, d), out_size(wd, k, s, p, d));
    let mut out = vec![0.0; cout * oh * ow];
    let mut abs = vec![0.0; out.len()];
    for co in 0..cout {
        for r in 0..oh {
            for c in 0..ow {
                let mut sum = b[co] as f64;
                let mut sa = sum.abs();
                for ci in 0..cin {
                    for kr in 0..k {
                        for kc in 0..k {
                            let ir = (r * s + kr * d) as isize - p as isize;
                            let ic = (c * s + kc * d) as isize - p as isize;
                            if ir < 0 || ic < 0 || ir as usize >= h || ic as usize >= wd {
                                continue;
                            }
                            let xv = x[(ci * h + ir as usize) * wd + ic as usize] as f64;
                            let wv = w[((co * cin + ci) * k + kr) * k + kc] as f64;
                            sum += xv * wv;
                            sa += (xv * wv).abs();
                        }
                    }
                }
                out[(co * oh + r) * ow + c] = sum;
                abs[(co * oh + r) * ow + c] = sa;
            }
        }
    }
    Naive {
        out,
        abs,
        taps: cin * k * k + 1,
    }
}

fn rand_vec(r: &mut Rng, n: usize) -> Vec<f32> {
    let mut v = vec![0.0; n];
    r.fill_f32(&mut v);
    v
}

#[test]
fn conv3d_matches_naive_on_random_shapes() {
    let mut r = Rng::new(10);
    let mut tested = 0;
    for case in 0..cases(400, 24) {
        let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 9));
        let mut n = [r.usize_in(1, 9), r.usize_in(1, 9), r.usize_in(1, 9)];
        if case % 25 == 0 {
            n[2] = r.usize_in(120, 300); // rows longer than the accumulator chunk
        }
        let (k, s, p, d) = r.kspd();
        let relu = r.below(2) == 0;
        let dims = Dims3 {
            x: n[0],
            y: n[1],
            z: n[2],
        };
        let shape = match Conv3dShape::new(cin, cout, dims, k, s, p, d) {
            Ok(sh) => sh,
            Err(e) => {
                assert_eq!(e, KernelError::BadShape);
                assert!(n.iter().any(|&n| out_size(n, k, s, p, d) == 0));
                continue;
            }
        };
        if too_big_for_miri(shape.output_len() * shape.weights_per_out()) {
            continue;
        }
        let x = rand_vec(&mut r, shape.input_len());
        let w = rand_vec(&mut r, shape.weight_len());
        let b = rand_vec(&mut r, cout);
        let mut out = vec![f32::NAN; shape.output_len()];
        conv3d(
            &shape,
            &x,
            &ConvF32 {
                weights: &w,
                bias: &b,
                relu,
            },
            &mut out,
        )
        .unwrap();
        let naive = naive_conv3d(cin, cout, n, k, s, p, d, &x, &w, &b);
        naive.check(&out, relu, &format!("case {case} {shape:?}"));
        tested += 1;
    }
    assert!(tested > cases(250, 1), "{tested}");
}

#[test]
fn conv2d_matches_naive_on_random_shapes() {
    let mut r = Rng::new(11);
    let mut tested = 0;
    for case in 0..cases(400, 24) {
        let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 9));
        let h = r.usize_in(1, 17);
        let wd = if case % 10 == 0 {
            r.usize_in(129, 400)
        } else {
            r.usize_in(1, 17)
        };
        let (k, s, p, d) = r.kspd();
        let relu = r.below(2) == 0;
        let shape = match Conv2dShape::new(cin, cout, Dims2 { h, w: wd }, k, s, p, d) {
            Ok(sh) => sh,
            Err(e) => {
                assert_eq!(e, KernelError::BadShape);
                assert!(out_size(h, k, s, p, d) == 0 || out_size(wd, k, s, p, d) == 0);
                continue;
            }
        };
        if too_big_for_miri(shape.output_len() * shape.weights_per_out()) {
            continue;
        }
        let x = rand_vec(&mut r, shape.input_len());
        let w = rand_vec(&mut r, shape.weight_len());
        let b = rand_vec(&mut r, cout);
        let mut out = vec![f32::NAN; shape.output_len()];
        conv2d(
            &shape,
            &x,
            &ConvF32 {
                weights: &w,
                bias: &b,
                relu,
            },
            &mut out,
        )
        .unwrap();
        let naive = naive_conv2d(cin, cout, (h, wd), k, s, p, d, &x, &w, &b);
        naive.check(&out, relu, &format!("case {case} {shape:?}"));
        tested += 1;
    }
    assert!(tested > cases(300, 1), "{tested}");
}

#[test]
fn pointwise_fast_path_is_bit_identical_to_the_generic_nest() {
    let mut r = Rng::new(12);
    for _ in 0..cases(50, 10) {
        let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 9));
        let dims = Dims3 {
            x: r.usize_in(1, 6),
            y: r.usize_in(1, 6),
            z: r.usize_in(1, 200),
        };
        let shape = Conv3dShape::new(cin, cout, dims, 1, 1, 0, 1).unwrap();
        if too_big_for_miri(shape.output_len() * cin) {
            continue;
        }
        assert!(shape.geom().is_pointwise());
        let x = rand_vec(&mut r, shape.input_len());
        let w = rand_vec(&mut r, shape.weight_len());
        let b = rand_vec(&mut r, cout);
        let m = F32Mac {
            bias: &b,
            relu: true,
        };
        let mut fast = vec![0.0; shape.output_len()];
        let mut slow = vec![1.0; shape.output_len()];
        direct::conv(&m, shape.geom(), &x, &w, &mut fast);
        direct::conv_generic(&m, shape.geom(), &x, &w, &direct::ALL_ROWS, &mut slow);
        assert_eq!(fast, slow);
    }
}

#[test]
fn fusion_matches_naive_for_dense_gathered_and_broadcast_inputs() {
    let mut r = Rng::new(13);
    for case in 0..cases(60, 12) {
        let (ca, cb, cout, vox) = r.fusion_dims(case);
        let shape = FusionShape::new(ca, cb, cout, vox).unwrap();
        if too_big_for_miri(4 * cout * vox * (ca + cb)) {
            continue;
        }
        let a = rand_vec(&mut r, ca * vox);
        let src = rand_vec(&mut r, cb * vox);
        let bc = rand_vec(&mut r, cb);
        let map = r.gather_map(vox);
        let w = rand_vec(&mut r, shape.weight_len());
        let bias = rand_vec(&mut r, cout);
        let relu = case % 2 == 0;
        let p = ConvF32 {
            weights: &w,
            bias: &bias,
            relu,
        };
        // The three variants of b, materialized.
        let (gathered, broadcast) = materialized(&src, &bc, &map, vox, 0.0);
        let variants = [
            (FusionInput::Dense(&src[..]), &src),
            (
                FusionInput::Gather {
                    src: &src,
                    map: &map,
                },
                &gathered,
            ),
            (FusionInput::Broadcast(&bc[..]), &broadcast),
        ];
        for (b, dense_b) in variants {
            let mut out = vec![f32::NAN; cout * vox];
            fusion1x1(&shape, &a, b, &p, &mut out).unwrap();
            // Naive: plain loops, f64.
            let mut naive = Naive {
                out: vec![0.0; cout * vox],
                abs: vec![0.0; cout * vox],
                taps: ca + cb + 1,
            };
            for co in 0..cout {
                for v in 0..vox {
                    let mut s = bias[co] as f64;
                    let mut sa = s.abs();
                    for i in 0..ca + cb {
                        let x = if i < ca {
                            a[i * vox + v]
                        } else {
                            dense_b[(i - ca) * vox + v]
                        };
                        let t = w[co * (ca + cb) + i] as f64 * x as f64;
                        s += t;
                        sa += t.abs();
                    }
                    naive.out[co * vox + v] = s;
                    naive.abs[co * vox + v] = sa;
                }
            }
            naive.check(&out, relu, &format!("case {case} {b:?}"));
            // Bit-identical to the 1x1x1 conv over the materialized concatenation.
            let cat: Vec<f32> = a.iter().chain(dense_b.iter()).copied().collect();
            let s3 =
                Conv3dShape::new(ca + cb, cout, Dims3 { x: 1, y: 1, z: vox }, 1, 1, 0, 1).unwrap();
            let mut want = vec![0.0; cout * vox];
            conv3d(&s3, &cat, &p, &mut want).unwrap();
            assert_eq!(out, want, "case {case}");
        }
    }
}

#[test]
fn fusion_rejects_bad_inputs() {
    let shape = FusionShape::new(2, 3, 4, 10).unwrap();
    let (a, src, w, b) = ([0.0f32; 20], [0.0f32; 30], [0.0f32; 20], [0.0f32; 4]);
    let mut out = [0.0f32; 40];
    let p = ConvF32 {
        weights: &w,
        bias: &b,
        relu: false,
    };
    let mut map = [0u32; 10];
    map[7] = 10;
    assert_eq!(
        fusion1x1(
            &shape,
            &a,
            FusionInput::Gather {
                src: &src,
                map: &map
            },
            &p,
            &mut out
        ),
        Err(KernelError::GatherIndex { voxel: 7 })
    );
    map[7] = OUTSIDE;
    assert!(fusion1x1(
        &shape,
        &a,
        FusionInput::Gather {
            src: &src,
            map: &map
        },
        &p,
        &mut out
    )
    .is_ok());
    assert_eq!(
        fusion1x1(
            &shape,
            &a,
            FusionInput::Gather {
                src: &src,
                map: &map[..9]
            },
            &p,
            &mut out
        ),
        Err(KernelError::Len {
            buffer: Buffer::GatherMap,
            expected: 10,
            got: 9
        })
    );
    assert_eq!(
        fusion1x1(&shape, &a, FusionInput::Broadcast(&src[..2]), &p, &mut out),
        Err(KernelError::Len {
            buffer: Buffer::SecondInput,
            expected: 3,
            got: 2
        })
    );
    assert_eq!(
        fusion1x1(&shape, &a, FusionInput::Dense(&src[..29]), &p, &mut out),
        Err(KernelError::Len {
            buffer: Buffer::SecondInput,
            expected: 30,
            got: 29
        })
    );
    assert_eq!(
        fusion1x1(&shape, &a[..19], FusionInput::Dense(&src), &p, &mut out),
        Err(KernelError::Len {
            buffer: Buffer::Input,
            expected: 20,
            got: 19
        })
    );
    let p2 = ConvF32 {
        weights: &w[..19],
        bias: &b,
        relu: false,
    };
    assert_eq!(
        fusion1x1(&shape, &a, FusionInput::Dense(&src), &p2, &mut out),
        Err(KernelError::Len {
            buffer: Buffer::Weights,
            expected: 20,
            got: 19
        })
    );
    let p3 = ConvF32 {
        weights: &w,
        bias: &b[..3],
        relu: false,
    };
    assert_eq!(
        fusion1x1(&shape, &a, FusionInput::Dense(&src), &p3, &mut out),
        Err(KernelError::Len {
            buffer: Buffer::Bias,
            expected: 4,
            got: 3
        })
    );
}

#[test]
fn conv_rejects_wrong_lengths() {
    let shape = Conv3dShape::new(2, 3, Dims3 { x: 4, y: 4, z: 4 }, 3, 2, 1, 1).unwrap();
    let (x, w, b) = (vec![0.0f32; 128], vec![0.0f32; 162], vec![0.0f32; 3]);
    let mut out = vec![0.0f32; 24];
    let p = ConvF32 {
        weights: &w,
        bias: &b,
        relu: false,
    };
    assert!(conv3d(&shape, &x, &p, &mut out).is_ok());
    let e = |buffer, expected, got| {
        Err(KernelError::Len {
            buffer,
            expected,
            got,
        })
    };
    assert_eq!(
        conv3d(&shape, &x[..127], &p, &mut out),
        e(Buffer::Input, 128, 127)
    );
    assert_eq!(
        conv3d(&shape, &x, &p, &mut out[..23]),
        e(Buffer::Output, 24, 23)
    );
    let p2 = ConvF32 {
        weights: &w[..161],
        ..p
    };
    assert_eq!(
        conv3d(&shape, &x, &p2, &mut out),
        e(Buffer::Weights, 162, 161)
    );
    let p3 = ConvF32 { bias: &b[..2], ..p };
    assert_eq!(conv3d(&shape, &x, &p3, &mut out), e(Buffer::Bias, 3, 2));
    let s2 = Conv2dShape::new(2, 3, Dims2 { h: 5, w: 6 }, 3, 1, 1, 1).unwrap();
    assert_eq!(
        conv2d(&s2, &x[..60], &p, &mut out),
        e(Buffer::Weights, 54, 162)
    );
}

#[test]
fn add_upsampled_matches_naive() {
    let mut r = Rng::new(14);
    // Under Miri the long-row case is one row (4x4 rows of 300 take a minute there).
    let long = if cfg!(miri) { (1, 1, 300) } else { (4, 4, 300) };
    for (fx, fy, fz) in [(1, 1, 1), (2, 2, 2), (5, 3, 7), (8, 6, 4), long] {
        let fine = Dims3 {
            x: fx,
            y: fy,
            z: fz,
        };
        let c = super::super::upsample::coarse_dims(fine);
        let ch = 3;
        let mut acc = rand_vec(&mut r, ch * fine.len());
        let src = rand_vec(&mut r, ch * c.len());
        let before = acc.clone();
        add_upsampled(ch, fine, &mut acc, &src).unwrap();
        for k in 0..ch {
            for x in 0..fx {
                for y in 0..fy {
                    for z in 0..fz {
                        let i = ((k * fx + x) * fy + y) * fz + z;
                        let j = ((k * c.x + x / 2) * c.y + y / 2) * c.z + z / 2;
                        assert_eq!(acc[i], before[i] + src[j]);
                    }
                }
            }
        }
        assert_eq!(
            add_upsampled(ch, fine, &mut acc, &src[1..]),
            Err(KernelError::Len {
                buffer: Buffer::SecondInput,
                expected: src.len(),
                got: src.len() - 1
            })
        );
    }
}

#[test]
fn class_argmax_matches_logits_and_naive() {
    let mut r = Rng::new(15);
    for case in 0..cases(40, 10) {
        let (cin, classes) = (r.usize_in(1, 9), r.usize_in(2, 25));
        let vox = r.usize_in(1, 600);
        let shape = PointwiseShape::new(cin, classes, vox).unwrap();
        if too_big_for_miri(3 * classes * vox * cin) {
            continue;
        }
        let x = rand_vec(&mut r, cin * vox);
        let mut w = rand_vec(&mut r, classes * cin);
        let mut b = rand_vec(&mut r, classes);
        // Two duplicated classes: exact ties, the smaller index must win.
        let (lo, hi) = (r.usize_in(0, classes - 2), classes - 1);
        let row: Vec<f32> = w[lo * cin..(lo + 1) * cin].to_vec();
        w[hi * cin..].copy_from_slice(&row);
        b[hi] = b[lo];
        let relu = case % 3 == 0;
        let p = ConvF32 {
            weights: &w,
            bias: &b,
            relu,
        };
        let mut labels = vec![255u8; vox];
        class_argmax(&shape, &x, &p, &mut labels).unwrap();
        let mut logits = vec![0.0f32; classes * vox];
        class_logits(&shape, &x, &p, 0..vox, &mut logits).unwrap();
        for v in 0..vox {
            // First maximum of the stored logits (same arithmetic): exact agreement.
            let mut best = 0;
            for c in 1..classes {
                if logits[c * vox + v] > logits[best * vox + v] {
                    best = c;
                }
            }
            assert_eq!(labels[v] as usize, best, "case {case} voxel {v}");
            assert_ne!(labels[v] as usize, hi);
            // Against float64: the winner is within the float tolerance of the true max.
            let f = |c: usize| {
                let s = b[c] as f64
                    + (0..cin)
                        .map(|i| w[c * cin + i] as f64 * x[i * vox + v] as f64)
                        .sum::<f64>();
                if relu {
                    s.max(0.0)
                } else {
                    s
                }
            };
            let max = (0..classes).map(f).fold(f64::MIN, f64::max);
            let abs = (0..classes)
                .map(|c| {
                    b[c].abs() as f64
                        + (0..cin)
                            .map(|i| (w[c * cin + i] * x[i * vox + v]).abs() as f64)
                            .sum::<f64>()
                })
                .fold(0.0, f64::max);
            let tol = 2.0 * (cin + 3) as f64 * f32::EPSILON as f64 * abs;
            assert!(max - f(best) <= tol, "case {case} voxel {v}");
        }
        // A sub-range of the logits.
        let (s, e) = (vox / 3, vox - vox / 4);
        let mut part = vec![0.0f32; classes * (e - s)];
        class_logits(&shape, &x, &p, s..e, &mut part).unwrap();
        for c in 0..classes {
            assert_eq!(
                &part[c * (e - s)..(c + 1) * (e - s)],
                &logits[c * vox + s..c * vox + e]
            );
        }
    }
}

#[test]
fn class_kernels_reject_bad_arguments() {
    let shape = PointwiseShape::new(2, 3, 10).unwrap();
    let (x, w, b) = ([0.0f32; 20], [0.0f32; 6], [0.0f32; 3]);
    let p = ConvF32 {
        weights: &w,
        bias: &b,
        relu: false,
    };
    let mut labels = [0u8; 10];
    assert_eq!(
        class_argmax(&shape, &x, &p, &mut labels[..9]),
        Err(KernelError::Len {
            buffer: Buffer::Labels,
            expected: 10,
            got: 9
        })
    );
    let mut lg = [0.0f32; 30];
    assert_eq!(
        class_logits(&shape, &x, &p, 5..11, &mut lg[..18]),
        Err(KernelError::BadRange)
    );
    #[allow(clippy::reversed_empty_ranges)]
    let rev = 6..5;
    assert_eq!(
        class_logits(&shape, &x, &p, rev, &mut lg[..0]),
        Err(KernelError::BadRange)
    );
    assert_eq!(
        class_logits(&shape, &x, &p, 2..5, &mut lg[..8]),
        Err(KernelError::Len {
            buffer: Buffer::Logits,
            expected: 9,
            got: 8
        })
    );
    let big = PointwiseShape::new(1, 257, 1).unwrap();
    let (w, b) = (vec![0.0f32; 257], vec![0.0f32; 257]);
    let p = ConvF32 {
        weights: &w,
        bias: &b,
        relu: false,
    };
    assert_eq!(
        class_argmax(&big, &x[..1], &p, &mut labels[..1]),
        Err(KernelError::TooManyClasses)
    );
}

/// Rough single-thread speed of the reference f32 conv3d 8->8 3^3 at 128x128x16 (SLCF-S
/// e1/hd). `cargo test --release -p slcf-core speed_f32 -- --ignored --nocapture`.
#[test]
#[ignore]
fn speed_f32_conv3d_8x8_l1() {
    let mut r = Rng::new(16);
    let shape = Conv3dShape::new(
        8,
        8,
        Dims3 {
            x: 128,
            y: 128,
            z: 16,
        },
        3,
        1,
        1,
        1,
    )
    .unwrap();
    let x = rand_vec(&mut r, shape.input_len());
    let w = rand_vec(&mut r, shape.weight_len());
    let b = rand_vec(&mut r, 8);
    let mut out = vec![0.0; shape.output_len()];
    let p = ConvF32 {
        weights: &w,
        bias: &b,
        relu: true,
    };
    let macs = (shape.output_len() * shape.weights_per_out()) as f64;
    report_speed("f32 conv3d 8->8 3^3 128x128x16", macs, 3, || {
        conv3d(&shape, &x, &p, &mut out).unwrap();
    });
}
