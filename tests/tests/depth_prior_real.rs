//! The depth prior on real KITTI frames: LiDAR projected into the crop, 10% of the LiDAR pixels
//! held out (seeded), the rest completed by `depth_prior::complete`; the completion must predict
//! the held-out depths (MAE <= 0.8 m for held-out pixels within 40 m).

use slcf_core::camera::Camera;
use slcf_core::config::SLCF_S;
use slcf_core::depth_prior;
use slcf_core::sparse_depth::project_scan;
use slcf_host::kitti::Dataset;
use std::time::Instant;

// A seeded generator, so the held-out set is the same on every run.
use slcf_tests::SplitMix64 as SplitMix;

#[test]
fn completion_predicts_held_out_lidar_depth() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let data = Dataset::open(&root).unwrap();
    let img = SLCF_S.image();
    for (name, frame, seed) in [("00", 0u32, 1u64), ("09", 0, 2)] {
        let seq = data.sequence(name).unwrap();
        let calib = seq.calib().unwrap();
        let cam = Camera::new(&calib.p2(), &calib.tr).unwrap();
        let scan = seq.scan(frame).unwrap();
        let mut sparse = vec![0u16; img.len()];
        project_scan(
            &cam,
            scan.points.as_flattened(),
            usize::from(SLCF_S.img_div),
            &mut sparse,
        )
        .unwrap();

        let mut rng = SplitMix(seed);
        let mut input = sparse.clone();
        let mut held = Vec::new();
        for (i, d) in input.iter_mut().enumerate() {
            if *d != 0 && rng.next_u64() < u64::MAX / 10 {
                held.push(i);
                *d = 0;
            }
        }
        let lidar = sparse.iter().filter(|&&d| d != 0).count();
        assert!(
            lidar > 10_000 && held.len() > lidar / 12,
            "{name}/{frame}: {lidar} LiDAR pixels, {} held out",
            held.len()
        );

        let mut out = vec![0u16; img.len()];
        let mut scratch = vec![0u16; img.len()];
        let t = Instant::now();
        let st = depth_prior::complete(&input, img.w, img.h, &mut out, &mut scratch).unwrap();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        assert_eq!(st.input_valid as usize, lidar - held.len());

        let (mut abs, mut within, mut n) = (0.0f64, 0usize, 0usize);
        for &i in &held {
            let truth = f64::from(sparse[i]) / 256.0;
            if truth > 40.0 {
                continue;
            }
            assert_ne!(
                out[i], 0,
                "{name}/{frame}: held-out pixel {i} left without depth"
            );
            let e = (f64::from(out[i]) / 256.0 - truth).abs();
            abs += e;
            within += usize::from(e <= 1.0);
            n += 1;
        }
        let mae = abs / n as f64;
        let frac = within as f64 / n as f64;
        let dense = st.output_valid as f64 / img.len() as f64;
        println!(
            "depth prior {name}/{frame:06}: {lidar} LiDAR pixels, {n} held out within 40 m: MAE {mae:.3} m, \
             within 1 m {:.1}%, dense {:.2}%, complete() {ms:.1} ms (this build's profile)",
            100.0 * frac,
            100.0 * dense
        );
        assert!(mae <= 0.8, "{name}/{frame}: MAE {mae:.3} m > 0.8 m");
        assert!(
            frac >= 0.85,
            "{name}/{frame}: only {:.1}% within 1 m",
            100.0 * frac
        );
        assert!(
            dense >= 0.99,
            "{name}/{frame}: only {:.2}% of the pixels have depth",
            100.0 * dense
        );
    }
}
