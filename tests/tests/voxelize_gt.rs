//! The voxelizer and the accumulated ground truth on the real kitti-mini data.
//!
//! Run in release (tracing visibility is heavy): `cargo test --release -p slcf-tests --test
//! voxelize_gt -- --nocapture` prints the figures (agreement fractions, class histograms).
//! Ground truth here is "accumulated-GT" (scans N..=9 only), never official.
use std::time::Instant;

use slcf_core::classes::name;
use slcf_host::gt::{build, class_histogram, GroundTruth, GtOptions};
use slcf_host::kitti::voxels::{read_packed, read_voxel_labels};
use slcf_host::kitti::{Dataset, VoxelKind};
use slcf_host::voxelize::voxelize_frame;

const SEQS: [&str; 6] = ["00", "02", "03", "05", "07", "09"];

/// REFERENCE.md: labelled voxels (classes 1-19, frame 0, scans 0-9, real .invalid applied) and
/// `.invalid` voxels per sequence, and the class histograms.
const REF: [(&str, usize, usize, &str); 6] = [
    ("00", 33101, 531780, "building 9682, road 7005, vegetation 6357, sidewalk 4380, parking 2255, car 1631, trunk 769, motorcyclist 494, fence 395, pole 121, traffic-sign 12"),
    ("02", 62746, 261415, "vegetation 24656, terrain 13130, road 12644, sidewalk 8708, fence 1655, trunk 960, car 742, pole 173, traffic-sign 78"),
    ("03", 39445, 566051, "vegetation 18861, building 6235, road 5603, sidewalk 3854, parking 1543, fence 1351, car 892, terrain 767, trunk 272, pole 67"),
    ("05", 40665, 486667, "road 11862, vegetation 8172, sidewalk 6940, terrain 5031, fence 2999, building 2334, other-ground 1860, parking 431, truck 360, car 256, pole 153, trunk 144, traffic-sign 123"),
    ("07", 27716, 928123, "road 8209, vegetation 5597, sidewalk 4572, building 3119, car 2817, truck 1702, fence 916, person 472, pole 173, bicycle 111, terrain 19, traffic-sign 9"),
    ("09", 40925, 987144, "vegetation 18295, road 10272, terrain 4985, sidewalk 2364, building 2012, fence 987, other-vehicle 731, trunk 479, parking 408, car 301, pole 91"),
];

fn dataset() -> Option<Dataset> {
    let root = slcf_tests::kitti_root()?;
    Some(Dataset::open(&root).unwrap())
}

#[test]
fn voxelize_reproduces_official_bin_on_all_12_frames() {
    let Some(ds) = dataset() else { return };
    let tmp = tempfile::tempdir().unwrap();
    for s in SEQS {
        let seq = ds.sequence(s).unwrap();
        for f in [0u32, 5] {
            // The library call ...
            let real = read_packed(&seq.voxel_path(f, VoxelKind::Bin)).unwrap();
            let (mine, st) = voxelize_frame(seq, f, true).unwrap();
            let diff: u32 = mine
                .iter()
                .zip(&real)
                .map(|(a, b)| (a ^ b).count_ones())
                .sum();
            let set: u32 = real.iter().map(|b| b.count_ones()).sum();
            println!("seq {s} frame {f}: {set} voxels set, {diff} bits differ, {st:?}");
            assert_eq!(diff, 0, "seq {s} frame {f}");
            // ... and the CLI, byte for byte.
            let out = tmp.path().join(format!("{s}_{f}.bin"));
            let args = slcf_host::cli::voxelize::Args {
                at: slcf_host::cli::frame_args::FrameArgs {
                    data: ds.root().to_path_buf(),
                    seq: s.to_string(),
                    frame: f,
                },
                out: out.clone(),
                no_labels: false,
            };
            let cli = slcf_host::cli::Cli {
                command: slcf_host::cli::Command::Voxelize(args),
            };
            slcf_host::cli::run(cli).unwrap();
            assert_eq!(
                std::fs::read(&out).unwrap(),
                real,
                "CLI output, seq {s} frame {f}"
            );
        }
    }
}

#[test]
fn voxelize_without_labels_sets_more_voxels() {
    let Some(ds) = dataset() else { return };
    let seq = ds.sequence("00").unwrap();
    let (with, _) = voxelize_frame(seq, 0, true).unwrap();
    let (without, _) = voxelize_frame(seq, 0, false).unwrap();
    let ones = |v: &[u8]| v.iter().map(|b| b.count_ones()).sum::<u32>();
    println!(
        "seq 00 frame 0: {} voxels with labels, {} without",
        ones(&with),
        ones(&without)
    );
    assert!(ones(&without) > ones(&with));
    // Every voxel set with labels is set without them.
    assert!(with.iter().zip(&without).all(|(a, b)| a & !b == 0));
}

fn count_inside(gt: &GroundTruth, invalid: &[u8]) -> usize {
    gt.occupied
        .iter()
        .zip(invalid)
        .filter(|(&o, &i)| o != 0 && i != 0)
        .count()
}

fn parse_ref_hist(s: &str) -> Vec<(String, usize)> {
    s.split(", ")
        .map(|kv| {
            let (k, v) = kv.rsplit_once(' ').unwrap();
            (k.to_string(), v.parse().unwrap())
        })
        .collect()
}

#[test]
fn accumulated_voxels_lie_outside_real_invalid_and_histograms_are_plausible() {
    let Some(ds) = dataset() else { return };
    let wrong_tr = ds.sequence("03").unwrap().calib().unwrap().tr;
    for (s, ref_labelled, ref_invalid, ref_hist) in REF {
        let seq = ds.sequence(s).unwrap();
        let t0 = Instant::now();
        let gt = build(seq, 0, &GtOptions::default(), &mut |_| {}).unwrap();
        let real = gt.real_invalid.clone().unwrap();
        assert_eq!(gt.frames_used, (0..10).collect::<Vec<u32>>());
        let occupied = gt.occupied.iter().filter(|&&o| o != 0).count();
        let inside = count_inside(&gt, &real);
        let real_n = real.iter().filter(|&&v| v != 0).count();
        println!(
            "seq {s} frame 0: {occupied} occupied voxels from {} scans, {inside} inside the real \
             .invalid ({real_n} invalid voxels; REFERENCE {ref_invalid}); {:.2} s",
            gt.frames_used.len(),
            t0.elapsed().as_secs_f64()
        );
        assert_eq!(real_n, ref_invalid, "seq {s}: .invalid count");
        // One vegetation voxel of seq 02 (flat 861831: x 105, y 52, z 7, 21 m ahead, 15 m to
        // the right) lies inside the real `.invalid`: 1 of 63,204 with the true `Tr` against
        // hundreds with a wrong one. The count is pinned, so any other voxel inside fails.
        let known: &[usize] = if s == "02" { &[861831] } else { &[] };
        let inside_idx: Vec<usize> = (0..real.len())
            .filter(|&i| gt.occupied[i] != 0 && real[i] != 0)
            .collect();
        assert_eq!(inside_idx.len(), inside);
        assert_eq!(
            inside_idx, known,
            "seq {s}: accumulated voxels inside the real .invalid"
        );

        // Histogram of classes 1-19 with the real invalid applied, against REFERENCE.md.
        let hist = class_histogram(&gt.classes());
        let labelled: usize = hist[1..20].iter().sum();
        let mut mine: Vec<(usize, usize)> =
            (1..20).map(|c| (c, hist[c])).filter(|x| x.1 > 0).collect();
        mine.sort_by_key(|a| std::cmp::Reverse(a.1));
        let mine_s: Vec<String> = mine
            .iter()
            .map(|(c, n)| format!("{} {n}", name(*c as u8)))
            .collect();
        println!("  ours      ({labelled} labelled): {}", mine_s.join(", "));
        println!("  REFERENCE ({ref_labelled} labelled): {ref_hist}");
        let road = hist[9];
        let sidewalk = hist[11];
        assert!(
            road > 1000 && sidewalk > 1000,
            "seq {s}: road {road}, sidewalk {sidewalk}"
        );
        for (cls, n) in parse_ref_hist(ref_hist) {
            let c = (1..20u8).find(|&c| name(c) == cls).unwrap();
            let ours = hist[c as usize];
            let tol = (n / 50).max(5);
            assert!(
                ours.abs_diff(n) <= tol,
                "seq {s} {cls}: ours {ours}, REFERENCE {n}"
            );
        }
        assert!(
            labelled.abs_diff(ref_labelled) <= ref_labelled / 100,
            "seq {s}: {labelled}"
        );

        // A wrong Tr (another drive's, then a perturbed one) puts accumulated voxels inside.
        if s != "03" {
            let bad = build(
                seq,
                0,
                &GtOptions {
                    tr_override: Some(wrong_tr),
                    ..GtOptions::default()
                },
                &mut |_| {},
            )
            .unwrap();
            let bad_inside = count_inside(&bad, &real);
            println!(
                "  with seq 03's Tr: {bad_inside} accumulated voxels inside the real .invalid"
            );
            assert!(
                bad_inside > 100,
                "seq {s}: wrong Tr not detected ({bad_inside})"
            );
        }
    }
}

#[test]
fn perturbed_tr_fails_the_invalid_check() {
    let Some(ds) = dataset() else { return };
    let seq = ds.sequence("05").unwrap();
    let mut tr = seq.calib().unwrap().tr;
    // Rotate Tr by 1 degree about the camera's y axis (yaw of the LiDAR).
    let (s, c) = (1f64.to_radians().sin(), 1f64.to_radians().cos());
    let rot = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]];
    let old = tr;
    for r in 0..3 {
        for col in 0..4 {
            tr[r * 4 + col] = (0..3).map(|k| rot[r][k] * old[k * 4 + col]).sum();
        }
    }
    let good = build(seq, 0, &GtOptions::default(), &mut |_| {}).unwrap();
    let real = good.real_invalid.clone().unwrap();
    let bad = build(
        seq,
        0,
        &GtOptions {
            tr_override: Some(tr),
            ..GtOptions::default()
        },
        &mut |_| {},
    )
    .unwrap();
    let (g, b) = (count_inside(&good, &real), count_inside(&bad, &real));
    println!(
        "seq 05 frame 0: inside the real .invalid: {g} with the true Tr, {b} with Tr yawed 1 deg"
    );
    assert_eq!(g, 0);
    assert!(b > 100, "{b}");
}

#[test]
fn computed_invalid_agrees_with_real() {
    let Some(ds) = dataset() else { return };
    let mut worst = 1.0f64;
    for s in SEQS {
        let seq = ds.sequence(s).unwrap();
        for f in [0u32, 5] {
            let gt = build(seq, f, &GtOptions::default(), &mut |_| {}).unwrap();
            let real = gt.real_invalid.clone().unwrap();
            let t0 = Instant::now();
            let mine = gt.computed_invalid();
            let dt = t0.elapsed().as_secs_f64();
            let n = real.len() as f64;
            let agree = real.iter().zip(&mine).filter(|(a, b)| a == b).count() as f64 / n;
            let real_valid = real.iter().filter(|&&r| r == 0).count();
            let both_valid = real
                .iter()
                .zip(&mine)
                .filter(|(&r, &m)| r == 0 && m == 0)
                .count();
            let mine_n = mine.iter().filter(|&&v| v != 0).count();
            let real_n = real.iter().filter(|&&v| v != 0).count();
            println!(
                "seq {s} frame {f}: {} scans; agreement {agree:.4}; of real-valid voxels {:.4} \
                 valid in ours; invalid voxels: ours {mine_n}, real {real_n}; trace {dt:.2} s",
                gt.frames_used.len(),
                both_valid as f64 / real_valid as f64,
            );
            worst = worst.min(agree);
            // Accumulated occupied voxels are never invalid in the computed mask.
            assert!(gt
                .occupied
                .iter()
                .zip(&mine)
                .all(|(&o, &m)| o == 0 || m == 0));
        }
    }
    println!("worst agreement {worst:.4}");
    // Issue 2 asks for >= 0.9. Not reachable on kitti-mini: the real `.invalid` files were
    // generated from the scans of the whole future window (tens of frames), and only scans
    // 0-9 exist here. Measured in session 2 on seq 00/05 frame 0: with the 10 scans 0.80/0.83;
    // with sensor positions from poses.txt over 30 or 70 frames (occupancy still from 10 scans)
    // 0.81-0.86, never 0.9. This floor guards the figure against regressions; it is not the
    // issue's target (reported as blocked in the closing note).
    assert!(worst >= 0.78, "worst agreement {worst}");
}

#[test]
fn gt_cli_writes_label_and_invalid() {
    let Some(ds) = dataset() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("000003.label");
    let t0 = Instant::now();
    let args = slcf_host::cli::gt::Args {
        at: slcf_host::cli::frame_args::FrameArgs {
            data: ds.root().to_path_buf(),
            seq: "00".into(),
            frame: 3,
        },
        horizon: slcf_host::gt::DEFAULT_HORIZON,
        out: out.clone(),
    };
    slcf_host::cli::run(slcf_host::cli::Cli {
        command: slcf_host::cli::Command::Gt(args),
    })
    .unwrap();
    println!(
        "slcf gt (frame 3, computed .invalid, scans 3..=9): {:.2} s",
        t0.elapsed().as_secs_f64()
    );
    let labels = read_voxel_labels(&out).unwrap();
    let inv = read_packed(&out.with_extension("invalid")).unwrap();
    let seq = ds.sequence("00").unwrap();
    let gt = build(seq, 3, &GtOptions::default(), &mut |_| {}).unwrap();
    assert_eq!(labels, gt.raw);
    assert_eq!(gt.frames_used, (3..10).collect::<Vec<u32>>());
    assert!(gt.real_invalid.is_none());
    assert_eq!(
        inv,
        slcf_host::voxelize::pack(&gt.computed_invalid()).unwrap()
    );
    // Raw ids as SemanticKITTI writes them: road (40) is present.
    assert!(labels.iter().filter(|&&l| l == 40).count() > 1000);
    // A horizon of 2 uses frames 3..=5 only.
    let short = build(
        seq,
        3,
        &GtOptions {
            horizon: 2,
            ..GtOptions::default()
        },
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(short.frames_used, vec![3, 4, 5]);
    assert!(short.labelled_voxels() < gt.labelled_voxels());
}
