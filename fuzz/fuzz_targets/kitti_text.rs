//! The KITTI text parsers (`calib.txt`, `poses.txt`, `times.txt`) on arbitrary text: the
//! input as UTF-8 when it is, else its lossy conversion. Every parser must return a value or a
//! `KittiError`, and the error's message must render.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use slcf_host::kitti::poses::{parse_poses, parse_times};
use slcf_host::kitti::Calib;

fn non_empty_lines(text: &str) -> usize {
    text.lines().filter(|l| !l.trim().is_empty()).count()
}

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let text: &str = &text;
    let path = Path::new("fuzz/calib.txt");
    match Calib::parse(text, path) {
        Ok(c) => {
            std::hint::black_box(c.p2());
        }
        Err(e) => {
            assert!(e.to_string().contains("calib.txt"), "{e}");
        }
    }
    match parse_poses(text, Path::new("poses.txt")) {
        // One pose per non-empty line, nothing dropped.
        Ok(p) => assert_eq!(p.len(), non_empty_lines(text)),
        Err(e) => {
            let _ = e.to_string();
        }
    }
    match parse_times(text, Path::new("times.txt")) {
        Ok(t) => assert_eq!(t.len(), non_empty_lines(text)),
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
