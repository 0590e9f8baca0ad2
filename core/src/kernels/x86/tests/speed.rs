//! Speed measurements of the x86 kernels (ignored by default; run with `--ignored
//! --nocapture`).

use super::*;

/// Share of the input staging in the VNNI conv time at the SLCF-S 3D layer shapes (the time a
/// channel-blocked activation layout would save). `cargo test --release -p slcf-core
/// staging_share -- --ignored --nocapture`.
#[test]
#[ignore]
fn staging_share_of_vnni_conv_time() {
    let Some(k) = avx512_vnni() else {
        return;
    };
    let cfg = SLCF_S;
    let mut r = Rng::new(708);
    for id in [
        LayerId::E1,
        LayerId::D1,
        LayerId::E2,
        LayerId::U2,
        LayerId::E3,
        LayerId::C0,
        LayerId::C1,
    ] {
        let spec = cfg.conv(id);
        let mut q = random_params(&mut r, spec.cout, spec.weights_per_out(), false);
        for (m, s) in q.mult.iter_mut().zip(q.shift.iter_mut()) {
            (*m, *s) = quantize_multiplier(2f64.powf(-10.0)).unwrap();
        }
        let (g, x, out_len) = match layer_input(&cfg, id) {
            Ok(d) => {
                let s = Conv2dShape::from_spec(&spec, d).unwrap();
                (*s.geom(), rand_i8(&mut r, s.input_len()), s.output_len())
            }
            Err(d) => {
                let s = Conv3dShape::from_spec(&spec, d).unwrap();
                (*s.geom(), rand_i8(&mut r, s.input_len()), s.output_len())
            }
        };
        let mut out = vec![0i8; out_len];
        let time = |f: &mut dyn FnMut()| {
            f();
            let t0 = crate::kernels::testutil::thread_cpu_seconds().unwrap_or(0.0);
            // schedstat advances in scheduler ticks: time enough runs for many ticks.
            for _ in 0..60 {
                f();
            }
            (crate::kernels::testutil::thread_cpu_seconds().unwrap_or(0.0) - t0) / 60.0
        };
        let total = time(&mut || {
            k.conv_i8(&g, &x, &q.conv(), &mut out, |_| Ok(())).unwrap();
        });
        let stage = time(&mut || {
            crate::kernels::x86::vnni::stage_only(&g, &x, q.zp_in as i8).unwrap();
        });
        println!(
            "{:>4}: conv {:7.3} ms, staging {:6.3} ms ({:4.1}%), {:6.1} GMAC/s",
            id.name(),
            total * 1e3,
            stage * 1e3,
            100.0 * stage / total,
            cfg.layer_macs(id) as f64 / total / 1e9
        );
    }
}

/// The machine's int8 VNNI peak on one core, measured: 24 independent chains of 512-bit
/// `vpdpbusd` (64 multiply-accumulates each; enough chains to cover its latency on every
/// port), timed by the thread's CPU time. The reference for "x % of the VNNI peak" in the
/// speed figures. `cargo test --release -p slcf-core vnni_peak -- --ignored --nocapture`.
#[test]
#[ignore]
fn vnni_peak_gmacs() {
    if avx512_vnni().is_none() {
        crate::test_skip("no AVX-512 VNNI on this CPU");
        return;
    }
    const ITERS: u64 = 20_000_000;
    const CHAINS: u64 = 24;
    // SAFETY: AVX-512 VNNI is present (checked above).
    let run = || unsafe { peak_loop(ITERS) };
    run();
    let t0 = crate::kernels::testutil::thread_cpu_seconds().unwrap_or(0.0);
    let sink = run();
    let dt = crate::kernels::testutil::thread_cpu_seconds().unwrap_or(0.0) - t0;
    let macs = (ITERS * CHAINS * 64) as f64;
    println!(
        "VNNI peak, one core: {:.1} GMAC/s (sink {sink})",
        macs / dt / 1e9
    );
    assert!(dt > 0.0);
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
unsafe fn peak_loop(iters: u64) -> i32 {
    use core::arch::x86_64::*;
    let a = core::hint::black_box(_mm512_set1_epi8(3));
    let b = core::hint::black_box(_mm512_set1_epi8(-2));
    let mut acc = [_mm512_setzero_si512(); 24];
    for _ in 0..iters {
        // Independent chains: each accumulator depends only on itself.
        for r in acc.iter_mut() {
            *r = _mm512_dpbusd_epi32(*r, a, b);
        }
    }
    let mut s = _mm512_setzero_si512();
    for r in acc {
        s = _mm512_add_epi32(s, r);
    }
    _mm512_reduce_add_epi32(s)
}
