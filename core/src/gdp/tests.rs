//! Unit tests of `gdp` (a file of their own so the module reads without them).
use super::*;
use crate::config::{MIRI_TINY, SLCF_S, SLCF_T};

/// SLCF-T, or under Miri (minutes per SLCF-T world there) the tiny configuration.
fn small() -> Config {
    if cfg!(miri) {
        MIRI_TINY
    } else {
        SLCF_T
    }
}

/// A small world: all voxels look at pixel `p_of(v)` or are outside.
struct World {
    cfg: Config,
    lat: [Vec<f32>; 3],
    depth: Vec<u16>,
    pix: Vec<u32>,
    vd: Vec<u16>,
}

fn world(cfg: Config, lat_value: impl Fn(usize, usize, usize) -> f32) -> World {
    let img = cfg.image();
    let n = cfg.grid(0).len();
    let c = cfg.lat as usize;
    let lat = [0, 1, 2].map(|s| {
        let d = cfg.lateral_dims(s);
        (0..c * d.len())
            .map(|i| lat_value(s, i / d.len(), i % d.len()))
            .collect::<Vec<_>>()
    });
    let depth: Vec<u16> = (0..img.len())
        .map(|p| {
            if p % 11 == 0 {
                0
            } else {
                1000 + (p % 5000) as u16
            }
        })
        .collect();
    // Under Miri 1 voxel in 8 sees a pixel (natively 2 in 3): GDP's time goes to those.
    let outside = |v: usize| {
        if cfg!(miri) {
            v % 8 != 1
        } else {
            v.is_multiple_of(3)
        }
    };
    let pix: Vec<u32> = (0..n)
        .map(|v| {
            if outside(v) {
                NO_PIXEL
            } else {
                ((v * 7919) % img.len()) as u32
            }
        })
        .collect();
    let vd: Vec<u16> = (0..n)
        .map(|v| {
            if outside(v) {
                0
            } else {
                500 + (v % 6000) as u16
            }
        })
        .collect();
    World {
        cfg,
        lat,
        depth,
        pix,
        vd,
    }
}

fn run_f32(w: &World) -> Vec<f32> {
    let mut out = vec![f32::NAN; w.cfg.lat as usize * w.pix.len()];
    gdp_f32(
        &w.cfg,
        [&w.lat[0], &w.lat[1], &w.lat[2]],
        &w.depth,
        &w.pix,
        &w.vd,
        &mut out,
    )
    .unwrap();
    out
}

#[test]
fn constant_lateral_maps_give_three_times_the_weighted_value() {
    let w = world(small(), |_, c, _| 0.5 + c as f32);
    let out = run_f32(&w);
    let n = w.pix.len();
    for v in 0..n {
        for c in 0..w.cfg.lat as usize {
            let got = out[c * n + v];
            if w.pix[v] == NO_PIXEL {
                assert_eq!(got.to_bits(), 0, "outside FoV is exactly +0");
            } else {
                let wt = weight_f32(&w.cfg, w.vd[v], w.depth[w.pix[v] as usize]);
                assert_eq!(got, wt * (3.0 * (0.5 + c as f32)), "voxel {v} channel {c}");
            }
        }
    }
}

#[test]
fn weight_is_one_at_the_prior_and_no_prior_weight_without() {
    let mut cfg = SLCF_T;
    assert_eq!(weight_f32(&cfg, 2560, 2560), 1.0);
    cfg.no_prior_weight = 0.25;
    assert_eq!(weight_f32(&cfg, 2560, 0), 0.25);
    // 819 units = 3.199 m, about one sigma.
    let one_sigma = weight_f32(&cfg, 2560 + 819, 2560) as f64;
    let want = (-(819.0f64 / 256.0).powi(2) / (2.0 * 3.2f64 * 3.2)).exp();
    assert!((one_sigma - want).abs() < 1e-6, "{one_sigma} vs {want}");
    assert_eq!(
        weight_f32(&cfg, 2560 - 819, 2560),
        weight_f32(&cfg, 2560 + 819, 2560)
    );
}

#[test]
// Twelve GDP passes over SLCF-S's full image and 1:2 grid (hours interpreted); the same
// gather code runs under Miri in the other tests of this module.
#[cfg_attr(miri, ignore)]
fn gather_uses_floor_of_the_pixel_over_the_stride() {
    // Lateral value encodes its own (row, col): check the gathered coordinates.
    let cfg = SLCF_S;
    let img = cfg.image();
    let dims = [0, 1, 2].map(|s| cfg.lateral_dims(s));
    let mut w = world(cfg, |_, _, _| 0.0);
    // Only one scale non-zero at a time, so the sum identifies the gathered cell.
    let n = w.pix.len();
    let v = 1usize;
    for (row, col) in [(0usize, 0usize), (5, 7), (369, 1219), (100, 613)] {
        w.pix[v] = (row * img.w + col) as u32;
        w.vd[v] = 1000;
        w.depth[row * img.w + col] = 1000;
        for s in 0..3 {
            for (t, l) in w.lat.iter_mut().enumerate() {
                let d = dims[t];
                for (i, x) in l.iter_mut().enumerate() {
                    let j = i % d.len();
                    *x = if t == s {
                        ((j / d.w) * 1000 + j % d.w) as f32
                    } else {
                        0.0
                    };
                }
            }
            let out = run_f32(&w);
            let st = Config::lateral_stride(s);
            let (r, c) = ((row / st).min(dims[s].h - 1), (col / st).min(dims[s].w - 1));
            assert_eq!(
                out[v],
                (r * 1000 + c) as f32,
                "pixel ({row},{col}) scale {s}"
            );
            assert_eq!(out[n + v], (r * 1000 + c) as f32, "channel 1");
        }
    }
}

fn quantized(
    w: &World,
    lat_scale: f32,
    lat_zp: i32,
    out_scale: f32,
    out_zp: i32,
) -> (Vec<i8>, Vec<f32>) {
    let lut_v = {
        let mut t = vec![0; lut_len(w.cfg.sigma_m).unwrap()];
        build_lut(w.cfg.sigma_m, w.cfg.no_prior_weight, &mut t).unwrap();
        t
    };
    let (multiplier, shift) = multiplier_for(lat_scale, out_scale).unwrap();
    let q = GdpQuant {
        lut: &lut_v,
        lat_zp,
        out_zp,
        multiplier,
        shift,
    };
    let lq = [0, 1, 2].map(|s| {
        w.lat[s]
            .iter()
            .map(|&x| ((x / lat_scale).round() as i32 + lat_zp).clamp(-128, 127) as i8)
            .collect::<Vec<_>>()
    });
    let mut out = vec![0i8; w.cfg.lat as usize * w.pix.len()];
    gdp_int8(
        &w.cfg,
        &q,
        [&lq[0], &lq[1], &lq[2]],
        &w.depth,
        &w.pix,
        &w.vd,
        &mut out,
    )
    .unwrap();
    let deq = out
        .iter()
        .map(|&v| (v as i32 - out_zp) as f32 * out_scale)
        .collect();
    (out, deq)
}

#[test]
fn int8_matches_f32_on_a_synthetic_world() {
    // Laterals on the int8 grid exactly, so only the LUT and output rounding differ.
    let (ls, zp) = (0.05f32, 3);
    let mut w = world(small(), |s, c, i| {
        ((((i * 31 + c * 7 + s * 13) % 255) as i32 - 127 - zp) as f32) * ls
    });
    for l in w.lat.iter_mut() {
        for x in l.iter_mut() {
            *x = ((*x / ls)
                .round()
                .clamp(-128.0 - zp as f32, 127.0 - zp as f32))
                * ls;
        }
    }
    let f = run_f32(&w);
    let max = f.iter().fold(0f32, |m, &x| m.max(x.abs()));
    let (os, ozp) = (max / 127.0, -2);
    let (q, deq) = quantized(&w, ls, zp, os, ozp);
    let n = w.pix.len();
    let (mut sig, mut err) = (0f64, 0f64);
    for i in 0..f.len() {
        if w.pix[i % n] == NO_PIXEL {
            assert_eq!(q[i] as i32, ozp);
        }
        sig += (f[i] as f64).powi(2);
        err += ((f[i] - deq[i]) as f64).powi(2);
        // Output rounding (half a step) plus the LUT's weight error (< 0.4 % of 3 * 128 steps).
        assert!(
            (f[i] - deq[i]).abs() <= 0.5 * os + 0.004 * 3.0 * 128.0 * ls + 1e-4,
            "{i}: {} vs {}",
            f[i],
            deq[i]
        );
    }
    let sqnr = 10.0 * (sig / err).log10();
    assert!(sqnr > 35.0, "{sqnr}");
}

#[test]
fn bad_sizes_and_parameters_are_errors() {
    let w = world(small(), |_, _, _| 1.0);
    let lat = [&w.lat[0][..], &w.lat[1][..], &w.lat[2][..]];
    let n = w.pix.len();
    let c = w.cfg.lat as usize;
    let mut out = vec![0f32; c * n];
    let short = &w.lat[1][1..];
    assert!(matches!(
        gdp_f32(
            &w.cfg,
            [lat[0], short, lat[2]],
            &w.depth,
            &w.pix,
            &w.vd,
            &mut out
        ),
        Err(GdpError::BadLateral { scale: 1, .. })
    ));
    assert!(matches!(
        gdp_f32(&w.cfg, lat, &w.depth[1..], &w.pix, &w.vd, &mut out),
        Err(GdpError::BadDepth { .. })
    ));
    assert!(matches!(
        gdp_f32(&w.cfg, lat, &w.depth, &w.pix[1..], &w.vd, &mut out),
        Err(GdpError::BadTable { .. })
    ));
    assert!(matches!(
        gdp_f32(&w.cfg, lat, &w.depth, &w.pix, &w.vd[1..], &mut out),
        Err(GdpError::BadTable { .. })
    ));
    assert!(matches!(
        gdp_f32(&w.cfg, lat, &w.depth, &w.pix, &w.vd, &mut out[1..]),
        Err(GdpError::BadOutput { .. })
    ));
    let mut pix = w.pix.clone();
    pix[5] = w.depth.len() as u32;
    assert_eq!(
        gdp_f32(&w.cfg, lat, &w.depth, &pix, &w.vd, &mut out),
        Err(GdpError::PixelOutOfRange { voxel: 5 })
    );
    let mut bad = w.cfg;
    bad.sigma_m = -1.0;
    assert_eq!(
        gdp_f32(&bad, lat, &w.depth, &w.pix, &w.vd, &mut out),
        Err(GdpError::BadConfig)
    );
    let mut t = vec![0; lut_len(3.2).unwrap()];
    build_lut(3.2, 1.0, &mut t).unwrap();
    let ok = GdpQuant {
        lut: &t,
        lat_zp: 0,
        out_zp: 0,
        multiplier: 1 << 30,
        shift: 10,
    };
    ok.validate().unwrap();
    for q in [
        GdpQuant { lat_zp: 128, ..ok },
        GdpQuant { out_zp: -129, ..ok },
        GdpQuant {
            multiplier: -5,
            ..ok
        },
        GdpQuant { shift: 32, ..ok },
        GdpQuant { lut: &t[..1], ..ok },
    ] {
        assert!(q.validate().is_err(), "{q:?}");
    }
    assert_eq!(multiplier_for(0.0, 1.0), Err(GdpError::BadQuant));
    assert_eq!(multiplier_for(1.0, f32::INFINITY), Err(GdpError::BadQuant));
    let (m, sh) = multiplier_for(0.05, 0.1).unwrap();
    let back = m as f64 * 2f64.powi(-31 - sh);
    assert!((back / (0.5 / 32767.0) - 1.0).abs() < 1e-9, "{back}");
}
#[test]
// One SLCF-S world (262,144 voxels) per case: minutes interpreted.
#[cfg_attr(miri, ignore)]
fn vector_body_matches_the_scalar_loop() {
    use crate::kernels::testutil::Rng;
    let mut r = Rng::new(0x6d9);
    let mut w = world(SLCF_S, |_, _, _| 0.0);
    // Some voxels right at their pixel's prior (large weights), some without a prior.
    for v in (0..w.pix.len()).step_by(5) {
        if let Some(&p) = w.pix.get(v) {
            if p != NO_PIXEL {
                w.vd[v] = w.depth[p as usize];
            }
        }
    }
    let mut lut_v = vec![0; lut_len(w.cfg.sigma_m).unwrap()];
    build_lut(w.cfg.sigma_m, 0.75, &mut lut_v).unwrap();
    let n = w.pix.len();
    for case in 0..4 {
        let lq: Vec<Vec<i8>> = w
            .lat
            .iter()
            .map(|l| l.iter().map(|_| r.next_u64() as i8).collect())
            .collect();
        let lat = [&lq[0][..], &lq[1][..], &lq[2][..]];
        // Right shifts, and (case 3) a left shift that saturates large sums.
        let (multiplier, shift) = match case {
            0 => multiplier_for(0.05, 0.1).unwrap(),
            1 => multiplier_for(0.3, 0.02).unwrap(),
            2 => (r.i32_in(1 << 30, i32::MAX), r.i32_in(4, 12)),
            _ => (r.i32_in(1 << 30, i32::MAX), -3),
        };
        let q = GdpQuant {
            lut: &lut_v,
            lat_zp: r.i32_in(-128, 127),
            out_zp: r.i32_in(-128, 127),
            multiplier,
            shift,
        };
        let mut want = vec![0i8; 8 * n];
        gdp_int8_scalar(&w.cfg, &q, lat, &w.depth, &w.pix, &w.vd, &mut want).unwrap();
        let mut got = vec![0x55i8; 8 * n];
        let io = (lat, &w.depth[..], &w.pix[..], &w.vd[..]);
        gdp_int8_impl(&w.cfg, &q, io, &mut got, true).unwrap();
        assert!(got == want, "case {case}");
        // A bad pixel index: the same error, after the same writes.
        let mut pix = w.pix.clone();
        let bad = n / 2 + case;
        pix[bad] = w.depth.len() as u32;
        let mut want_bad = vec![1i8; 8 * n];
        let e1 = gdp_int8_scalar(&w.cfg, &q, lat, &w.depth, &pix, &w.vd, &mut want_bad);
        let mut got_bad = vec![2i8; 8 * n];
        let io = (lat, &w.depth[..], &pix[..], &w.vd[..]);
        let e2 = gdp_int8_impl(&w.cfg, &q, io, &mut got_bad, true);
        assert_eq!(e1, Err(GdpError::PixelOutOfRange { voxel: bad }));
        assert_eq!(e2, e1);
        assert!(got_bad == want_bad, "case {case} (bad pixel)");
        let moved = want.iter().filter(|&&x| x as i32 != q.out_zp).count();
        assert!(
            moved > n / 10,
            "case {case}: only {moved} values differ from the zp"
        );
    }
}
