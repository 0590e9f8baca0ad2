//! The KITTI binary readers on arbitrary bytes: velodyne scans, point labels, packed voxel
//! files (`.bin`/`.invalid`/`.occluded`), voxel `.label` files and the 8-bit RGB PNG reader.
//!
//! The first byte picks the reader and, for the voxel readers, whether the rest of the input is
//! used as is (almost always a size error) or tiled to the exact file size (the accepting path).
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use slcf_host::kitti::image::parse_png;
use slcf_host::kitti::scan::{is_finite_point, parse_labels, parse_scan, semantic};
use slcf_host::kitti::voxels::{parse_packed, parse_voxel_labels, LABEL_BYTES, PACKED_BYTES};

fn tiled(data: &[u8], len: usize) -> Vec<u8> {
    if data.is_empty() {
        return vec![0u8; len];
    }
    let mut v = Vec::with_capacity(len);
    while v.len() < len {
        let n = data.len().min(len - v.len());
        v.extend_from_slice(&data[..n]);
    }
    v
}

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    match sel % 8 {
        0 => match parse_scan(rest, Path::new("v.bin")) {
            Ok(s) => {
                assert_eq!(s.len() * 16, rest.len());
                std::hint::black_box(s.points.iter().filter(|p| is_finite_point(p)).count());
                std::hint::black_box(s.nonfinite());
            }
            Err(e) => assert!(!rest.len().is_multiple_of(16), "{e}"),
        },
        1 => {
            let points = rest
                .first()
                .map(|&b| usize::from(b) * 4 + rest.len() / 4 % 2);
            for pts in [None, points] {
                match parse_labels(rest, Path::new("l.label"), pts) {
                    Ok(l) => {
                        assert_eq!(l.len() * 4, rest.len());
                        std::hint::black_box(l.iter().map(|&v| semantic(v)).max());
                    }
                    Err(e) => {
                        let _ = e.to_string();
                    }
                }
            }
        }
        2 | 3 => {
            let path = if sel % 8 == 2 {
                Path::new("0.invalid")
            } else {
                Path::new("0.occluded")
            };
            let r = parse_packed(rest, path);
            assert_eq!(r.is_ok(), rest.len() == PACKED_BYTES);
            let full = tiled(rest, PACKED_BYTES);
            match parse_packed(&full, Path::new("0.bin")) {
                Ok(b) => assert_eq!(b.len(), PACKED_BYTES),
                Err(e) => panic!("exact-size packed file rejected: {e}"),
            }
        }
        4 => {
            let r = parse_voxel_labels(rest, Path::new("0.label"));
            assert_eq!(r.is_ok(), rest.len() == LABEL_BYTES);
            // The exact size is 4 MiB: only every 64th input pays for the tiling.
            if rest.first().is_some_and(|&b| b % 64 == 0) {
                let full = tiled(rest, LABEL_BYTES);
                match parse_voxel_labels(&full, Path::new("0.label")) {
                    Ok(l) => assert_eq!(l[0], u16::from_le_bytes([full[0], full[1]])),
                    Err(e) => panic!("exact-size label file rejected: {e}"),
                }
            }
        }
        _ => match parse_png(rest, Path::new("i.png")) {
            Ok(img) => {
                assert_eq!(img.rgb.len(), 3 * img.width * img.height);
                let (w, h) = (img.width.min(7), img.height.min(5));
                match img.crop_top_left(w, h) {
                    Ok(c) => assert_eq!(c.rgb.len(), 3 * w * h),
                    Err(e) => panic!("in-bounds crop rejected: {e}"),
                }
                assert!(img.crop_top_left(img.width + 1, 1).is_err());
            }
            Err(e) => {
                let _ = e.to_string();
            }
        },
    }
});
