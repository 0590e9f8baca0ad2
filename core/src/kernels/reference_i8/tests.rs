//! Unit tests of `reference_i8` (a file of their own so the module reads without them).
use super::super::requant::quantize_multiplier;
use super::super::testutil::{
    cases, materialized, mbqm_exact, report_speed, requant_exact, too_big_for_miri,
    two_channel_conv, OwnedConv as Params, Rng,
};
use super::*;
use crate::config::Dims2;

fn out_size(n: usize, k: usize, s: usize, p: usize, d: usize) -> usize {
    (0..)
        .take_while(|o| o * s + d * (k - 1) < n + 2 * p)
        .count()
}

/// Random conv parameters: weights in `[-127, 127]`, moderate biases, mostly realistic
/// multipliers (< 1), some >= 1 (left shifts), a few zero.
fn random_params(r: &mut Rng, cout: usize, per_out: usize) -> Params {
    let mut w = vec![0i8; cout * per_out];
    r.fill_i8(&mut w, -127, 127);
    let bias = (0..cout).map(|_| r.i32_in(-1 << 20, 1 << 20)).collect();
    let (mut mult, mut shift) = (vec![], vec![]);
    for _ in 0..cout {
        // Mostly realistic multipliers (< 1), some >= 1 (left shifts), a few zero.
        let real = match r.below(10) {
            0 => 2f64.powf(r.f64_in(0.0, 2.0)),
            1 => 0.0,
            _ => 2f64.powf(r.f64_in(-16.0, -4.0)),
        };
        let (m, s) = quantize_multiplier(real).unwrap();
        mult.push(m);
        shift.push(s);
    }
    Params {
        w,
        bias,
        mult,
        shift,
        zp_in: r.i32_in(-128, 127),
        zp_out: r.i32_in(-128, 127),
        relu: r.below(2) == 0,
    }
}

/// The input (`input` values) and parameters of a conv case with `output` outputs of `per_out`
/// weights each, drawn in that order; `None`, drawing nothing, when the case is too big for
/// Miri.
fn draw_case(
    r: &mut Rng,
    (input, output): (usize, usize),
    cout: usize,
    per_out: usize,
) -> Option<(Vec<i8>, Params)> {
    if too_big_for_miri(output * per_out) {
        return None;
    }
    let x = rand_i8(r, input);
    Some((x, random_params(r, cout, per_out)))
}

fn rand_i8(r: &mut Rng, n: usize) -> Vec<i8> {
    let mut v = vec![0i8; n];
    r.fill_i8(&mut v, -128, 127);
    v
}

/// Pure-integer naive 3D conv: i64 accumulation of `w * (x - zp)` over valid taps.
fn naive_acc3d(
    (cin, cout): (usize, usize),
    n: [usize; 3],
    (k, s, p, d): (usize, usize, usize, usize),
    x: &[i8],
    q: &Params,
) -> Vec<i64> {
    let o: Vec<usize> = n.iter().map(|&n| out_size(n, k, s, p, d)).collect();
    let mut out = vec![0i64; cout * o[0] * o[1] * o[2]];
    let at = |i: usize, t: usize, m: usize| -> Option<usize> {
        let c = (i * s + t * d) as isize - p as isize;
        (c >= 0 && (c as usize) < m).then_some(c as usize)
    };
    for co in 0..cout {
        for ox in 0..o[0] {
            for oy in 0..o[1] {
                for oz in 0..o[2] {
                    let mut sum = q.bias[co] as i64;
                    for ci in 0..cin {
                        for kx in 0..k {
                            for ky in 0..k {
                                for kz in 0..k {
                                    let (Some(ix), Some(iy), Some(iz)) =
                                        (at(ox, kx, n[0]), at(oy, ky, n[1]), at(oz, kz, n[2]))
                                    else {
                                        continue;
                                    };
                                    let xv = x[((ci * n[0] + ix) * n[1] + iy) * n[2] + iz] as i64;
                                    let wv =
                                        q.w[(((co * cin + ci) * k + kx) * k + ky) * k + kz] as i64;
                                    sum += wv * (xv - q.zp_in as i64);
                                }
                            }
                        }
                    }
                    out[((co * o[0] + ox) * o[1] + oy) * o[2] + oz] = sum;
                }
            }
        }
    }
    out
}

fn requant_all(q: &Params, acc: &[i64], cout: usize) -> Vec<i8> {
    let per = acc.len() / cout;
    acc.iter()
        .enumerate()
        .map(|(i, &a)| q.requant(i / per, a))
        .collect()
}

#[test]
fn conv3d_matches_pure_integer_naive() {
    let mut r = Rng::new(20);
    let mut tested = 0;
    for case in 0..cases(400, 24) {
        let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 9));
        let mut n = [r.usize_in(1, 9), r.usize_in(1, 9), r.usize_in(1, 9)];
        if case % 25 == 0 {
            n[2] = r.usize_in(120, 300);
        }
        let (k, s, p, d) = r.kspd();
        let dims = Dims3 {
            x: n[0],
            y: n[1],
            z: n[2],
        };
        let Ok(shape) = Conv3dShape::new(cin, cout, dims, k, s, p, d) else {
            assert!(n.iter().any(|&n| out_size(n, k, s, p, d) == 0));
            continue;
        };
        let lens = (shape.input_len(), shape.output_len());
        let Some((x, q)) = draw_case(&mut r, lens, cout, shape.weights_per_out()) else {
            continue;
        };
        let mut out = vec![0i8; shape.output_len()];
        conv3d(&shape, &x, &q.conv(), &mut out).unwrap();
        let want = requant_all(&q, &naive_acc3d((cin, cout), n, (k, s, p, d), &x, &q), cout);
        assert_eq!(out, want, "case {case} {shape:?}");
        tested += 1;
    }
    assert!(tested > cases(250, 1), "{tested}");
}

#[test]
fn conv2d_matches_pure_integer_naive() {
    let mut r = Rng::new(21);
    for case in 0..cases(300, 24) {
        let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 9));
        let h = r.usize_in(1, 15);
        let wd = if case % 10 == 0 {
            r.usize_in(129, 300)
        } else {
            r.usize_in(1, 15)
        };
        let (k, s, p, d) = r.kspd();
        let Ok(shape) = Conv2dShape::new(cin, cout, Dims2 { h, w: wd }, k, s, p, d) else {
            continue;
        };
        let lens = (shape.input_len(), shape.output_len());
        let Some((x, q)) = draw_case(&mut r, lens, cout, shape.weights_per_out()) else {
            continue;
        };
        let mut out = vec![0i8; shape.output_len()];
        conv2d(&shape, &x, &q.conv(), &mut out).unwrap();
        // Naive 2D, written directly.
        let (oh, ow) = (shape.output().h, shape.output().w);
        assert_eq!(
            (oh, ow),
            (out_size(h, k, s, p, d), out_size(wd, k, s, p, d))
        );
        for co in 0..cout {
            for orow in 0..oh {
                for oc in 0..ow {
                    let mut acc = q.bias[co] as i64;
                    for ci in 0..cin {
                        for kr in 0..k {
                            for kc in 0..k {
                                let ir = (orow * s + kr * d) as isize - p as isize;
                                let ic = (oc * s + kc * d) as isize - p as isize;
                                if ir < 0 || ic < 0 || ir as usize >= h || ic as usize >= wd {
                                    continue;
                                }
                                let xv = x[(ci * h + ir as usize) * wd + ic as usize] as i64;
                                let wv = q.w[((co * cin + ci) * k + kr) * k + kc] as i64;
                                acc += wv * (xv - q.zp_in as i64);
                            }
                        }
                    }
                    assert_eq!(
                        out[(co * oh + orow) * ow + oc],
                        q.requant(co, acc),
                        "case {case}"
                    );
                }
            }
        }
    }
}

#[test]
fn pointwise_fast_path_is_bit_identical_to_the_generic_nest() {
    let mut r = Rng::new(22);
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
        let x = rand_i8(&mut r, shape.input_len());
        let q = random_params(&mut r, cout, cin);
        let m = I8Mac::new(&q.conv());
        let mut fast = vec![0i8; shape.output_len()];
        let mut slow = vec![1i8; shape.output_len()];
        direct::conv(&m, shape.geom(), &x, &q.w, &mut fast);
        direct::conv_generic(&m, shape.geom(), &x, &q.w, &direct::ALL_ROWS, &mut slow);
        assert_eq!(fast, slow);
    }
}

/// Quantizes `v` with `(scale, zp)`, clamped to int8.
fn quant(v: f64, scale: f64, zp: i32) -> i8 {
    ((v / scale).round() as i64 + zp as i64).clamp(-128, 127) as i8
}

#[test]
fn dequantized_int8_conv_approximates_the_float_conv() {
    let mut r = Rng::new(23);
    for case in 0..cases(60, 12) {
        let (cin, cout) = (r.usize_in(1, 9), r.usize_in(1, 9));
        let n = [r.usize_in(2, 8), r.usize_in(2, 8), r.usize_in(2, 8)];
        let (k, s, p, d) = (3, r.pick(&[1, 2]), r.pick(&[1, 2]), r.pick(&[1, 2]));
        let Ok(shape) = Conv3dShape::new(
            cin,
            cout,
            Dims3 {
                x: n[0],
                y: n[1],
                z: n[2],
            },
            k,
            s,
            p,
            d,
        ) else {
            continue;
        };
        let per = shape.weights_per_out();
        if too_big_for_miri(shape.output_len() * per) {
            continue;
        }
        // Float operands; the input inside the representable range of (s_in, zp_in).
        let (s_in, zp_in) = (r.f64_in(0.002, 0.05), r.i32_in(-60, 60));
        let (x_lo, x_hi) = (
            s_in * (-127.5 - zp_in as f64),
            s_in * (126.5 - zp_in as f64),
        );
        let xf: Vec<f64> = (0..shape.input_len())
            .map(|_| r.f64_in(x_lo, x_hi))
            .collect();
        let wf: Vec<f64> = (0..shape.weight_len())
            .map(|_| r.f64_in(-0.5, 0.5))
            .collect();
        let bf: Vec<f64> = (0..cout).map(|_| r.f64_in(-1.0, 1.0)).collect();
        let xq: Vec<i8> = xf.iter().map(|&v| quant(v, s_in, zp_in)).collect();
        let xd: Vec<f64> = xq
            .iter()
            .map(|&q| s_in * (q as i32 - zp_in) as f64)
            .collect();
        let s_w: Vec<f64> = (0..cout)
            .map(|c| {
                wf[c * per..(c + 1) * per]
                    .iter()
                    .fold(0.0f64, |m, w| m.max(w.abs()))
                    / 127.0
            })
            .collect();
        let wq: Vec<i8> = wf
            .iter()
            .enumerate()
            .map(|(i, &w)| quant(w, s_w[i / per], 0))
            .collect();
        let wd: Vec<f64> = wq
            .iter()
            .enumerate()
            .map(|(i, &q)| s_w[i / per] * q as f64)
            .collect();
        let bq: Vec<i32> = (0..cout)
            .map(|c| (bf[c] / (s_in * s_w[c])).round() as i32)
            .collect();
        let bd: Vec<f64> = (0..cout).map(|c| bq[c] as f64 * s_in * s_w[c]).collect();
        // Float convs (f64) on the raw and on the dequantized operands, and the error
        // bound propagated from the operand quantization.
        let o = shape.output();
        let ov = o.x * o.y * o.z;
        let (mut y_raw, mut y_deq, mut bound) = (
            vec![0.0; cout * ov],
            vec![0.0; cout * ov],
            vec![0.0; cout * ov],
        );
        for co in 0..cout {
            for (ox, oy, oz) in
                (0..o.x).flat_map(|a| (0..o.y).flat_map(move |b| (0..o.z).map(move |c| (a, b, c))))
            {
                let i = ((co * o.x + ox) * o.y + oy) * o.z + oz;
                y_raw[i] = bf[co];
                y_deq[i] = bd[co];
                bound[i] = (bf[co] - bd[co]).abs();
                for ci in 0..cin {
                    for t in 0..k * k * k {
                        let (kx, ky, kz) = (t / 9, t / 3 % 3, t % 3);
                        let c = |o: usize, kt: usize, m: usize| {
                            let v = (o * s + kt * d) as isize - p as isize;
                            (v >= 0 && (v as usize) < m).then_some(v as usize)
                        };
                        let (Some(ix), Some(iy), Some(iz)) =
                            (c(ox, kx, n[0]), c(oy, ky, n[1]), c(oz, kz, n[2]))
                        else {
                            continue;
                        };
                        let xi = ((ci * n[0] + ix) * n[1] + iy) * n[2] + iz;
                        let wi = co * per + ci * 27 + t;
                        y_raw[i] += wf[wi] * xf[xi];
                        y_deq[i] += wd[wi] * xd[xi];
                        bound[i] += wf[wi].abs() * (xf[xi] - xd[xi]).abs()
                            + xd[xi].abs() * (wf[wi] - wd[wi]).abs();
                    }
                }
            }
        }
        let peak = y_deq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let (s_out, zp_out) = (peak.max(1e-3) / 100.0, r.i32_in(-30, 30));
        let relu = case % 2 == 0;
        let (mut mult, mut shift) = (vec![], vec![]);
        for &sw in &s_w {
            let (m, sh) = quantize_multiplier(s_in * sw / s_out).unwrap();
            mult.push(m);
            shift.push(sh);
        }
        let params = ConvI8 {
            weights: &wq,
            bias: &bq,
            mult: &mult,
            shift: &shift,
            zp_in,
            zp_out,
            relu,
        };
        let mut out = vec![0i8; shape.output_len()];
        conv3d(&shape, &xq, &params, &mut out).unwrap();
        let lo = if relu { zp_out } else { -128 } as f64;
        for (i, &q) in out.iter().enumerate() {
            let co = i / ov;
            // (a) Against the float conv of the dequantized operands: only the
            // requantization rounding (double rounding) and the Q31 multiplier error.
            let ideal = (y_deq[i] / s_out + zp_out as f64).clamp(lo, 127.0);
            let tol = 0.5 + 0.5 * 2f64.powi(-shift[co].max(0)) + 1e-6 * (1.0 + ideal.abs());
            assert!(
                (q as f64 - ideal).abs() <= tol,
                "case {case} at {i}: {q} vs {ideal}"
            );
            // (b) Against the raw float conv: plus the propagated operand error.
            let real = s_out * (q as i32 - zp_out) as f64;
            let raw = y_raw[i].clamp(s_out * (lo - zp_out as f64), s_out * (127 - zp_out) as f64);
            assert!(
                (real - raw).abs() <= s_out * tol + bound[i] * (1.0 + 1e-9),
                "case {case} at {i}: {real} vs {raw}"
            );
        }
    }
}

#[test]
fn fusion_matches_naive_for_dense_gathered_and_broadcast_inputs() {
    let mut r = Rng::new(24);
    for case in 0..cases(60, 12) {
        let (ca, cb, cout, vox) = r.fusion_dims(case);
        let shape = FusionShape::new(ca, cb, cout, vox).unwrap();
        if too_big_for_miri(4 * cout * vox * (ca + cb)) {
            continue;
        }
        let a = rand_i8(&mut r, ca * vox);
        let src = rand_i8(&mut r, cb * vox);
        let bc = rand_i8(&mut r, cb);
        let map = r.gather_map(vox);
        let q = random_params(&mut r, cout, ca + cb);
        let zp = q.zp_in as i8;
        let (gathered, broadcast) = materialized(&src, &bc, &map, vox, zp);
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
            let mut out = vec![0i8; cout * vox];
            fusion1x1(&shape, &a, b, &q.conv(), &mut out).unwrap();
            for co in 0..cout {
                for v in 0..vox {
                    let mut acc = q.bias[co] as i64;
                    for i in 0..ca + cb {
                        let x = if i < ca {
                            a[i * vox + v]
                        } else {
                            dense_b[(i - ca) * vox + v]
                        };
                        acc += q.w[co * (ca + cb) + i] as i64 * (x as i64 - q.zp_in as i64);
                    }
                    assert_eq!(out[co * vox + v], q.requant(co, acc), "case {case} {b:?}");
                }
            }
            let cat: Vec<i8> = a.iter().chain(dense_b.iter()).copied().collect();
            let s3 =
                Conv3dShape::new(ca + cb, cout, Dims3 { x: 1, y: vox, z: 1 }, 1, 1, 0, 1).unwrap();
            let mut want = vec![0i8; cout * vox];
            conv3d(&s3, &cat, &q.conv(), &mut want).unwrap();
            assert_eq!(out, want, "case {case}");
        }
    }
}

#[test]
fn add_upsampled_matches_the_exact_tflite_add() {
    let mut r = Rng::new(25);
    // Under Miri the long-row case is one row (4x4 rows of 300 take a minute there).
    let long = if cfg!(miri) { (1, 1, 300) } else { (4, 4, 300) };
    for (fx, fy, fz) in [(1, 1, 1), (2, 2, 2), (5, 3, 7), (8, 6, 4), long] {
        let fine = Dims3 {
            x: fx,
            y: fy,
            z: fz,
        };
        let c = super::super::upsample::coarse_dims(fine);
        let ch = 2;
        let q = AddQuant::from_scales(
            r.f64_in(0.01, 0.1),
            r.i32_in(-128, 127),
            r.f64_in(0.01, 0.1),
            r.i32_in(-128, 127),
            r.f64_in(0.01, 0.2),
            r.i32_in(-128, 127),
        )
        .unwrap();
        let mut acc = rand_i8(&mut r, ch * fine.len());
        let src = rand_i8(&mut r, ch * c.len());
        let before = acc.clone();
        add_upsampled(ch, fine, &mut acc, &src, &q).unwrap();
        for k in 0..ch {
            for x in 0..fx {
                for y in 0..fy {
                    for z in 0..fz {
                        let i = ((k * fx + x) * fy + y) * fz + z;
                        let j = ((k * c.x + x / 2) * c.y + y / 2) * c.z + z / 2;
                        let sa = mbqm_exact((before[i] as i32 - q.zp_a) << 20, q.mult_a, q.shift_a);
                        let sb = mbqm_exact((src[j] as i32 - q.zp_b) << 20, q.mult_b, q.shift_b);
                        let want = requant_exact(
                            (sa + sb) as i64,
                            q.mult_out,
                            q.shift_out,
                            q.zp_out,
                            false,
                        );
                        assert_eq!(acc[i], want);
                    }
                }
            }
        }
        let bad = AddQuant { zp_b: -129, ..q };
        assert_eq!(
            add_upsampled(ch, fine, &mut acc, &src, &bad),
            Err(KernelError::BadZeroPoint)
        );
        assert_eq!(
            add_upsampled(ch, fine, &mut acc[1..], &src, &q),
            Err(KernelError::Len {
                buffer: Buffer::Output,
                expected: ch * fine.len(),
                got: ch * fine.len() - 1
            })
        );
    }
}

/// Naive argmax of the real logits by pairwise exact comparison:
/// `acc_a m_a 2^-s_a > acc_b m_b 2^-s_b` <=> `acc_a m_a 2^s_b > acc_b m_b 2^s_a` (i128).
fn naive_argmax(acc: &[i64], mult: &[i32], shift: &[i32]) -> usize {
    let mut best = 0;
    for c in 1..acc.len() {
        let lhs = (acc[c] as i128 * mult[c] as i128) << (shift[best] + 31) as u32;
        let rhs = (acc[best] as i128 * mult[best] as i128) << (shift[c] + 31) as u32;
        if lhs > rhs {
            best = c;
        }
    }
    best
}

#[test]
fn class_argmax_compares_dequantized_logits_exactly() {
    let mut r = Rng::new(26);
    for case in 0..cases(80, 12) {
        let (cin, classes) = (r.usize_in(1, 9), r.usize_in(2, 25));
        let vox = r.usize_in(1, 500);
        let shape = PointwiseShape::new(cin, classes, vox).unwrap();
        if too_big_for_miri(3 * classes * vox * cin) {
            continue;
        }
        let x = rand_i8(&mut r, cin * vox);
        let mut q = random_params(&mut r, classes, cin);
        if case % 4 == 0 {
            // One shared multiplier: the fast path.
            let (m, s) = (q.mult[0].max(1 << 30), q.shift[0]);
            q.mult.iter_mut().for_each(|v| *v = m);
            q.shift.iter_mut().for_each(|v| *v = s);
        }
        if case % 4 == 1 {
            // Exact ties: a duplicated class (weights, bias and multiplier).
            let (lo, hi) = (r.usize_in(0, classes - 2), classes - 1);
            let row = q.w[lo * cin..(lo + 1) * cin].to_vec();
            q.w[hi * cin..].copy_from_slice(&row);
            q.bias[hi] = q.bias[lo];
            q.mult[hi] = q.mult[lo];
            q.shift[hi] = q.shift[lo];
        }
        let mut labels = vec![255u8; vox];
        class_argmax(&shape, &x, &q.conv(), &mut labels).unwrap();
        let mut keyed = vec![255u8; vox];
        argmax_keys(&shape, &x, &q.conv(), &mut keyed);
        assert_eq!(
            labels, keyed,
            "case {case}: fast path and exact keys disagree"
        );
        let mut logits = vec![0i32; classes * vox];
        class_logits(&shape, &x, &q.conv(), 0..vox, &mut logits).unwrap();
        for v in 0..vox {
            let acc: Vec<i64> = (0..classes)
                .map(|c| {
                    let mut a = q.bias[c] as i64;
                    for i in 0..cin {
                        a += q.w[c * cin + i] as i64 * (x[i * vox + v] as i64 - q.zp_in as i64);
                    }
                    if q.relu {
                        a.max(0)
                    } else {
                        a
                    }
                })
                .collect();
            for c in 0..classes {
                assert_eq!(logits[c * vox + v] as i64, acc[c]);
            }
            assert_eq!(
                labels[v] as usize,
                naive_argmax(&acc, &q.mult, &q.shift),
                "case {case} v {v}"
            );
            if case % 4 == 1 {
                assert_ne!(labels[v] as usize, classes - 1);
            }
        }
    }
}

#[test]
fn class_argmax_differs_from_raw_accumulator_argmax_when_scales_differ() {
    // Class 0 has the larger accumulator but a 4x smaller scale: the real logit of class 1
    // is larger.
    let shape = PointwiseShape::new(1, 2, 1).unwrap();
    let (m, s) = quantize_multiplier(0.01).unwrap();
    let mult = [m, m];
    let shift = [s + 2, s];
    let p = ConvI8 {
        weights: &[100, 30],
        bias: &[0, 0],
        mult: &mult,
        shift: &shift,
        zp_in: 0,
        zp_out: 0,
        relu: false,
    };
    let mut labels = [9u8];
    class_argmax(&shape, &[1], &p, &mut labels).unwrap();
    assert_eq!(labels, [1]);
}

#[test]
fn int8_kernels_reject_bad_parameters() {
    let shape = Conv3dShape::new(2, 2, Dims3 { x: 3, y: 3, z: 3 }, 3, 1, 1, 1).unwrap();
    let x = vec![0i8; 54];
    let w = vec![1i8; 108];
    let mut out = vec![0i8; 54];
    let ok = two_channel_conv(&w);
    assert!(conv3d(&shape, &x, &ok, &mut out).is_ok());
    let e = |p: ConvI8<'_>, out: &mut [i8]| conv3d(&shape, &x, &p, out);
    assert_eq!(
        e(ConvI8 { zp_in: 128, ..ok }, &mut out),
        Err(KernelError::BadZeroPoint)
    );
    assert_eq!(
        e(ConvI8 { zp_out: -129, ..ok }, &mut out),
        Err(KernelError::BadZeroPoint)
    );
    assert_eq!(
        e(
            ConvI8 {
                shift: &[3, 32],
                ..ok
            },
            &mut out
        ),
        Err(KernelError::BadShift)
    );
    assert_eq!(
        e(
            ConvI8 {
                mult: &[-1, 1],
                ..ok
            },
            &mut out
        ),
        Err(KernelError::BadMultiplier)
    );
    assert_eq!(
        e(ConvI8 { mult: &[1], ..ok }, &mut out),
        Err(KernelError::Len {
            buffer: Buffer::Multipliers,
            expected: 2,
            got: 1
        })
    );
    assert_eq!(
        e(
            ConvI8 {
                shift: &[1, 2, 3],
                ..ok
            },
            &mut out
        ),
        Err(KernelError::Len {
            buffer: Buffer::Shifts,
            expected: 2,
            got: 3
        })
    );
    assert_eq!(
        e(ConvI8 { bias: &[0], ..ok }, &mut out),
        Err(KernelError::Len {
            buffer: Buffer::Bias,
            expected: 2,
            got: 1
        })
    );
    assert_eq!(
        e(ok, &mut out[..53]),
        Err(KernelError::Len {
            buffer: Buffer::Output,
            expected: 54,
            got: 53
        })
    );
    // More taps than the accumulator bound allows.
    let big = PointwiseShape::new(crate::kernels::MAX_I8_TAPS + 1, 1, 1).unwrap();
    let bw = vec![0i8; crate::kernels::MAX_I8_TAPS + 1];
    let p = ConvI8 {
        weights: &bw,
        mult: &[1 << 30],
        shift: &[0],
        bias: &[0],
        ..ok
    };
    assert_eq!(
        class_argmax(&big, &bw, &p, &mut [0u8]),
        Err(KernelError::TooManyTaps)
    );
}

#[test]
fn extreme_operands_saturate_instead_of_overflowing() {
    // Largest accumulator magnitude: w = -128, x - zp = 255 over many taps, plus a bias
    // at i32::MAX: the saturating bias add and the requantization clamp.
    // Under Miri 4 input channels (64 take minutes there): the accumulator still saturates
    // the requantization, whose multiplier is the largest with a 31-bit left shift.
    let cin = if cfg!(miri) { 4 } else { 64 };
    let shape = Conv3dShape::new(cin, 1, Dims3 { x: 3, y: 3, z: 3 }, 3, 1, 1, 1).unwrap();
    let x = vec![127i8; shape.input_len()];
    let w = vec![-128i8; shape.weight_len()];
    let mut out = vec![0i8; 27];
    for (bias, zp_in, want) in [
        (i32::MAX, -128, 127i8),
        (i32::MIN, -128, -128),
        (0, -128, -128),
        (0, 127, 0),
    ] {
        let p = ConvI8 {
            weights: &w,
            bias: &[bias],
            mult: &[i32::MAX],
            shift: &[-31],
            zp_in,
            zp_out: 0,
            relu: false,
        };
        conv3d(&shape, &x, &p, &mut out).unwrap();
        assert!(out.iter().all(|&o| o == want), "{bias} {zp_in} {out:?}");
    }
}

/// Rough single-thread speed of the reference int8 conv3d 8->8 3^3 at 128x128x16.
/// `cargo test --release -p slcf-core speed_i8 -- --ignored --nocapture`.
#[test]
#[ignore]
fn speed_i8_conv3d_8x8_l1() {
    let mut r = Rng::new(27);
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
    let x = rand_i8(&mut r, shape.input_len());
    let q = random_params(&mut r, 8, shape.weights_per_out());
    let mut out = vec![0i8; shape.output_len()];
    let macs = (shape.output_len() * shape.weights_per_out()) as f64;
    report_speed("i8 conv3d 8->8 3^3 128x128x16", macs, 3, || {
        conv3d(&shape, &x, &q.conv(), &mut out).unwrap();
    });
}
