//! GDP on a real KITTI frame: the real voxel-to-pixel and voxel-depth tables of L1, the real
//! depth prior, seeded random int8 lateral maps at the real lateral sizes. The int8 GDP,
//! dequantized, must agree with the f32 GDP (fed the same, exactly dequantized laterals) with
//! SQNR >= 35 dB, and voxels outside the FoV must be exactly zero in both.

use slcf_core::camera::Camera;
use slcf_core::config::{Config, SLCF_S, SLCF_T};
use slcf_core::depth_prior;
use slcf_core::fov::voxel_pixel_table;
use slcf_core::gdp::{self, GdpQuant, NO_PIXEL};
use slcf_core::grid::Grid;
use slcf_core::sparse_depth::project_scan;
use slcf_host::kitti::Dataset;

// Seeded lateral maps.
use slcf_tests::SplitMix64 as SplitMix;

fn check(cfg: &Config, cam: &Camera, points: &[f32]) {
    let name = if cfg.img_div == 1 { "SLCF-S" } else { "SLCF-T" };
    let img = cfg.image();
    let div = usize::from(cfg.img_div);
    let mut sparse = vec![0u16; img.len()];
    project_scan(cam, points, div, &mut sparse).unwrap();
    let mut prior = vec![0u16; img.len()];
    let mut scratch = vec![0u16; img.len()];
    depth_prior::complete(&sparse, img.w, img.h, &mut prior, &mut scratch).unwrap();

    let grid = Grid::new(usize::from(cfg.l1_scale)).unwrap();
    let n = grid.len();
    assert_eq!(n, cfg.grid(0).len());
    let mut pix = vec![0u32; n];
    let mut vd = vec![0u16; n];
    let inside = voxel_pixel_table(cam, &grid, div, &mut pix, &mut vd).unwrap();
    let frac = inside as f64 / n as f64;
    assert!((0.6..0.75).contains(&frac), "{name}: FoV fraction {frac}");

    // Laterals: int8 uniform over the whole range, one shared (scale, zero point).
    let (lat_scale, lat_zp) = (0.04f32, -5i32);
    let c = usize::from(cfg.lat);
    let mut rng = SplitMix(42);
    let lat_q: Vec<Vec<i8>> = (0..3)
        .map(|s| {
            (0..c * cfg.lateral_dims(s).len())
                .map(|_| (rng.next_u64() >> 56) as u8 as i8)
                .collect()
        })
        .collect();
    let lat_f: Vec<Vec<f32>> = lat_q
        .iter()
        .map(|l| {
            l.iter()
                .map(|&q| (i32::from(q) - lat_zp) as f32 * lat_scale)
                .collect()
        })
        .collect();

    let mut out_f = vec![f32::NAN; c * n];
    gdp::gdp_f32(
        cfg,
        [&lat_f[0], &lat_f[1], &lat_f[2]],
        &prior,
        &pix,
        &vd,
        &mut out_f,
    )
    .unwrap();

    // Output quantization as a calibration would pick it: min/max of the float output.
    let (lo, hi) = out_f
        .iter()
        .fold((0f32, 0f32), |(a, b), &x| (a.min(x), b.max(x)));
    let out_scale = (hi - lo) / 255.0;
    let out_zp = ((-128.0 - lo / out_scale).round() as i32).clamp(-128, 127);
    let mut lut = vec![0u16; gdp::lut_len(cfg.sigma_m).unwrap()];
    gdp::build_lut(cfg.sigma_m, cfg.no_prior_weight, &mut lut).unwrap();
    let (multiplier, shift) = gdp::multiplier_for(lat_scale, out_scale).unwrap();
    let q = GdpQuant {
        lut: &lut,
        lat_zp,
        out_zp,
        multiplier,
        shift,
    };
    let mut out_q = vec![0i8; c * n];
    gdp::gdp_int8(
        cfg,
        &q,
        [&lat_q[0], &lat_q[1], &lat_q[2]],
        &prior,
        &pix,
        &vd,
        &mut out_q,
    )
    .unwrap();

    let (mut sig, mut noise) = (0f64, 0f64);
    for (i, (&f, &qv)) in out_f.iter().zip(&out_q).enumerate() {
        let deq = (i32::from(qv) - out_zp) as f32 * out_scale;
        if pix[i % n] == NO_PIXEL {
            assert_eq!(
                f.to_bits(),
                0,
                "{name}: f32 output of outside voxel {} channel {}",
                i % n,
                i / n
            );
            assert_eq!(
                i32::from(qv),
                out_zp,
                "{name}: int8 output of outside voxel {} channel {}",
                i % n,
                i / n
            );
            assert_eq!(deq, 0.0);
        }
        sig += f64::from(f) * f64::from(f);
        noise += f64::from(f - deq) * f64::from(f - deq);
    }
    let sqnr = 10.0 * (sig / noise).log10();
    println!(
        "gdp {name}: {inside} of {n} L1 voxels in the FoV ({:.1}%), out scale {out_scale:.5} zp {out_zp}, SQNR {sqnr:.2} dB",
        100.0 * frac
    );
    assert!(sqnr >= 35.0, "{name}: SQNR {sqnr:.2} dB < 35 dB");
}

#[test]
fn int8_gdp_matches_f32_on_a_real_frame() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let data = Dataset::open(&root).unwrap();
    let seq = data.sequence("00").unwrap();
    let calib = seq.calib().unwrap();
    let cam = Camera::new(&calib.p2(), &calib.tr).unwrap();
    let scan = seq.scan(0).unwrap();
    for cfg in [SLCF_S, SLCF_T] {
        check(&cfg, &cam, scan.points.as_flattened());
    }
}
