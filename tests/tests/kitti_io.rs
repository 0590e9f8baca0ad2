//! SemanticKITTI reader on the real kitti-mini files, and every bad input with its typed error.
//!
//! Bad files are written into temporary dataset folders; nothing is written under the data.
use std::path::{Path, PathBuf};

use slcf_host::kitti::image::{read_png, write_png, BitDepth, ColorType};
use slcf_host::kitti::poses::read_poses;
use slcf_host::kitti::scan::{read_scan, write_labels, write_scan};
use slcf_host::kitti::voxels::{read_packed, read_voxel_labels, PACKED_BYTES};
use slcf_host::kitti::{Calib, Dataset, KittiError, Scan, VoxelKind};
use slcf_host::voxelize::{voxelize_frame, voxelize_scan};

const SEQS: [&str; 6] = ["00", "02", "03", "05", "07", "09"];

#[test]
fn real_dataset_reads_every_file() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let ds = Dataset::open(&root).unwrap();
    let names: Vec<&str> = ds.sequences().iter().map(|s| s.name()).collect();
    for s in SEQS {
        assert!(names.contains(&s), "{names:?}");
    }
    for seq in ds.sequences() {
        assert_eq!(
            seq.frames(),
            &(0..10).collect::<Vec<u32>>()[..],
            "seq {}",
            seq.name()
        );
        let calib = seq.calib().unwrap();
        // P2's focal length (~707-721 px) and Tr's rotation (velodyne x -> camera z).
        assert!((700.0..730.0).contains(&calib.p[2][0]), "{:?}", calib.p[2]);
        assert!(calib.tr[8] > 0.99, "Tr row 3 col 1 = {}", calib.tr[8]);
        let poses = seq.poses().unwrap();
        let times = seq.times().unwrap();
        assert_eq!(poses.len(), times.len(), "seq {}", seq.name());
        assert!(poses.len() >= 10);
        assert_eq!(poses[0][0], 1.0);
        for f in [0u32, 9] {
            let scan = seq.scan(f).unwrap();
            assert!(scan.len() > 100_000, "{}", scan.len());
            let labels = seq.labels(f, scan.len()).unwrap().unwrap();
            assert_eq!(labels.len(), scan.len());
            let img = seq.image(f).unwrap();
            assert!(
                img.width >= 1220 && img.height >= 370,
                "{}x{}",
                img.width,
                img.height
            );
            let net = img.network_input(1).unwrap();
            assert_eq!(
                (net.width, net.height, net.rgb.len()),
                (1220, 370, 1220 * 370 * 3)
            );
            let half = img.network_input(2).unwrap();
            assert_eq!((half.width, half.height), (610, 185));
        }
        for f in [0u32, 5] {
            for k in [VoxelKind::Bin, VoxelKind::Invalid, VoxelKind::Occluded] {
                let v = seq.voxel_packed(f, k).unwrap().unwrap();
                assert_eq!(v.len(), PACKED_BYTES);
            }
            assert_eq!(
                seq.voxel_labels(f).unwrap(),
                None,
                "kitti-mini has no voxel .label"
            );
        }
        assert_eq!(seq.voxel_packed(1, VoxelKind::Bin).unwrap(), None);
    }
}

/// A temporary dataset with one sequence `00` holding frame 0 (a small scan and its labels).
fn temp_dataset() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("dataset/sequences/00");
    for sub in ["velodyne", "labels", "voxels", "image_2"] {
        std::fs::create_dir_all(seq.join(sub)).unwrap();
    }
    let scan = Scan {
        points: vec![[10.05, 0.05, 0.05, 0.1], [20.05, 0.05, 0.05, 0.2]],
    };
    write_scan(&seq.join("velodyne/000000.bin"), &scan).unwrap();
    write_labels(&seq.join("labels/000000.label"), &[40, 48]).unwrap();
    (dir, seq)
}

#[test]
fn velodyne_length_not_multiple_of_16() {
    let (dir, seq) = temp_dataset();
    let p = seq.join("velodyne/000001.bin");
    std::fs::write(&p, vec![0u8; 16 * 3 + 5]).unwrap();
    let e = read_scan(&p).unwrap_err();
    assert!(
        matches!(
            e,
            KittiError::ScanLength {
                len: 53,
                offset: 48,
                ..
            }
        ),
        "{e}"
    );
    assert!(
        e.to_string().contains("000001.bin") && e.to_string().contains("53 bytes"),
        "{e}"
    );
    // Through the dataset as well.
    let ds = Dataset::open(dir.path()).unwrap();
    let e = ds.sequence("00").unwrap().scan(1).unwrap_err();
    assert!(matches!(e, KittiError::ScanLength { .. }), "{e}");
}

#[test]
fn calib_without_tr() {
    let (_dir, seq) = temp_dataset();
    let p = seq.join("calib.txt");
    let m = "1 0 0 0 0 1 0 0 0 0 1 0";
    std::fs::write(&p, format!("P0: {m}\nP1: {m}\nP2: {m}\nP3: {m}\n")).unwrap();
    let e = Calib::read(&p).unwrap_err();
    assert!(
        matches!(e, KittiError::MissingCalibKey { key: "Tr", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("calib.txt"), "{e}");
    std::fs::write(
        &p,
        format!("P0: {m}\nP1: {m}\nP2: {m}\nP3: {m}\nTr: 1 0 0\n"),
    )
    .unwrap();
    let e = Calib::read(&p).unwrap_err();
    assert!(
        matches!(
            e,
            KittiError::CalibCount {
                line: 5,
                found: 3,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn poses_line_with_11_numbers() {
    let (_dir, seq) = temp_dataset();
    let p = seq.join("poses.txt");
    std::fs::write(
        &p,
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n",
    )
    .unwrap();
    let e = read_poses(&p).unwrap_err();
    assert!(
        matches!(
            e,
            KittiError::PoseCount {
                line: 3,
                found: 11,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("poses.txt:3"), "{e}");
}

#[test]
fn missing_frame_and_missing_root() {
    let (dir, _seq) = temp_dataset();
    let ds = Dataset::open(dir.path()).unwrap();
    let seq = ds.sequence("00").unwrap();
    let e = seq.scan(7).unwrap_err();
    assert!(
        matches!(e, KittiError::MissingFrame { frame: 7, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("000007.bin"), "{e}");
    assert!(voxelize_frame(seq, 7, true).is_err());
    let empty = tempfile::tempdir().unwrap();
    assert!(matches!(
        Dataset::open(empty.path()),
        Err(KittiError::NoSequences { .. })
    ));
    assert!(matches!(
        ds.sequence("08"),
        Err(KittiError::MissingSequence { .. })
    ));
}

#[test]
fn voxel_files_of_wrong_size() {
    let (_dir, seq) = temp_dataset();
    for (name, len) in [
        ("000000.bin", PACKED_BYTES - 1),
        ("000000.invalid", PACKED_BYTES + 8),
    ] {
        let p = seq.join("voxels").join(name);
        std::fs::write(&p, vec![0u8; len]).unwrap();
        let e = read_packed(&p).unwrap_err();
        assert!(
            matches!(e, KittiError::VoxelSize { len: l, expected: 262_144, .. } if l == len as u64),
            "{e}"
        );
        assert!(e.to_string().contains(name), "{e}");
    }
    let p = seq.join("voxels/000000.label");
    std::fs::write(&p, vec![0u8; 100]).unwrap();
    let e = read_voxel_labels(&p).unwrap_err();
    assert!(
        matches!(
            e,
            KittiError::VoxelSize {
                len: 100,
                expected: 4_194_304,
                ..
            }
        ),
        "{e}"
    );
}

fn png_error(path: &Path) -> KittiError {
    read_png(path).unwrap_err()
}

#[test]
fn png_that_is_not_rgb() {
    let (_dir, seq) = temp_dataset();
    let p = seq.join("image_2/000000.png");
    write_png(&p, 4, 2, ColorType::Rgba, BitDepth::Eight, &[7u8; 32]).unwrap();
    let e = png_error(&p);
    assert!(
        matches!(e, KittiError::PngFormat { ref color, bits: 8, .. } if color == "Rgba"),
        "{e}"
    );
    assert!(e.to_string().contains("000000.png"), "{e}");
    write_png(&p, 4, 2, ColorType::Grayscale, BitDepth::Eight, &[7u8; 8]).unwrap();
    assert!(
        matches!(png_error(&p), KittiError::PngFormat { ref color, .. } if color == "Grayscale")
    );
    write_png(&p, 4, 2, ColorType::Rgb, BitDepth::Sixteen, &[7u8; 48]).unwrap();
    assert!(matches!(
        png_error(&p),
        KittiError::PngFormat { bits: 16, .. }
    ));
    write_png(&p, 4, 2, ColorType::Rgb, BitDepth::Eight, &[7u8; 24]).unwrap();
    let img = read_png(&p).unwrap();
    assert_eq!((img.width, img.height), (4, 2));
    assert!(matches!(
        img.network_input(1),
        Err(KittiError::ImageTooSmall { .. })
    ));
}

#[test]
fn nan_and_inf_points_are_skipped_and_counted() {
    let (dir, seq) = temp_dataset();
    let scan = Scan {
        points: vec![
            [10.05, 0.05, 0.05, 0.1],
            [f32::NAN, 0.0, 0.0, 0.0],
            [0.0, f32::INFINITY, 0.0, 0.0],
            [0.0, 0.0, f32::NEG_INFINITY, 0.0],
            [30.05, 0.05, 0.05, f32::NAN], // a NaN remission is not looked at
        ],
    };
    write_scan(&seq.join("velodyne/000000.bin"), &scan).unwrap();
    write_labels(&seq.join("labels/000000.label"), &[40, 40, 40, 40, 50]).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let (packed, st) = voxelize_frame(ds.sequence("00").unwrap(), 0, true).unwrap();
    assert_eq!(st.points, 5);
    assert_eq!(st.nonfinite, 3);
    assert_eq!(st.voxelized, 2);
    assert_eq!(packed.iter().map(|b| b.count_ones()).sum::<u32>(), 2);
    assert_eq!(ds.sequence("00").unwrap().scan(0).unwrap().nonfinite(), 3);
    let (_, st) = voxelize_scan(&scan, None).unwrap();
    assert_eq!(st.nonfinite, 3);
}

#[test]
fn label_count_mismatch_is_typed() {
    let (dir, seq) = temp_dataset();
    write_labels(&seq.join("labels/000000.label"), &[40, 48, 50]).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let e = ds.sequence("00").unwrap().labels(0, 2).unwrap_err();
    assert!(
        matches!(
            e,
            KittiError::LabelCount {
                labels: 3,
                points: 2,
                ..
            }
        ),
        "{e}"
    );
}
