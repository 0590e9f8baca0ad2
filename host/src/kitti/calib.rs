//! `calib.txt`: the projection matrices `P0`..`P3` and the LiDAR-to-camera-0 transform `Tr`.
use std::path::Path;

use super::{parse_numbers, read_text, KittiError, Result};

/// The calibration of one sequence: 3x4 row-major matrices in f64, as written in `calib.txt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calib {
    /// `P0`..`P3`: camera projections (rectified camera 0 to image of camera i), pixels.
    pub p: [[f64; 12]; 4],
    /// `Tr`: velodyne to camera-0 rigid transform (rotation and translation in metres).
    pub tr: [f64; 12],
}

/// The matrix names `calib.txt` must contain, in the order of [`Calib::p`] then `Tr`.
const KEYS: [&str; 5] = ["P0", "P1", "P2", "P3", "Tr"];

impl Calib {
    /// Reads and parses `calib.txt`.
    pub fn read(path: &Path) -> Result<Calib> {
        Calib::parse(&read_text(path)?, path)
    }

    /// Parses the text of a `calib.txt`; `path` is only used in errors.
    ///
    /// Lines are `KEY: 12 numbers`. Empty lines and unknown keys (e.g. `R0_rect` of other KITTI
    /// layouts) are skipped; a known key with a count other than 12, a non-number, or a missing
    /// `P0`..`P3`/`Tr` is an error naming the file and line.
    pub fn parse(text: &str, path: &Path) -> Result<Calib> {
        let mut found: [Option<[f64; 12]>; 5] = [None; 5];
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            if raw.trim().is_empty() {
                continue;
            }
            let Some((key, rest)) = raw.split_once(':') else {
                return Err(KittiError::CalibSyntax {
                    path: path.to_path_buf(),
                    line,
                });
            };
            let key = key.trim();
            let Some(slot) = KEYS.iter().position(|k| *k == key) else {
                continue;
            };
            let nums = parse_numbers(path, line, rest)?;
            let m: [f64; 12] = nums
                .as_slice()
                .try_into()
                .map_err(|_| KittiError::CalibCount {
                    path: path.to_path_buf(),
                    line,
                    key: key.to_string(),
                    found: nums.len(),
                })?;
            if let Some(s) = found.get_mut(slot) {
                *s = Some(m);
            }
        }
        let mut get = |slot: usize| -> Result<[f64; 12]> {
            found
                .get_mut(slot)
                .and_then(|s| s.take())
                .ok_or_else(|| KittiError::MissingCalibKey {
                    path: path.to_path_buf(),
                    key: KEYS.get(slot).copied().unwrap_or("?"),
                })
        };
        Ok(Calib {
            p: [get(0)?, get(1)?, get(2)?, get(3)?],
            tr: get(4)?,
        })
    }

    /// `P2`, the projection into the left colour camera (`image_2`).
    pub fn p2(&self) -> [f64; 12] {
        self.p[2]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: &str = "1 0 0 0 0 1 0 0 0 0 1 0";

    fn text(tr: Option<&str>) -> String {
        let mut s = String::new();
        for k in ["P0", "P1", "P2", "P3"] {
            s.push_str(&format!("{k}: {M}\n"));
        }
        if let Some(tr) = tr {
            s.push_str(&format!("Tr: {tr}\n"));
        }
        s
    }

    #[test]
    fn parses_all_matrices() {
        let c = Calib::parse(
            &text(Some("0 -1 0 0.5 0 0 -1 0 1 0 0 -0.25")),
            Path::new("c"),
        )
        .unwrap();
        assert_eq!(c.tr[3], 0.5);
        assert_eq!(c.tr[11], -0.25);
        assert_eq!(c.p2()[0], 1.0);
    }

    #[test]
    fn missing_tr_is_an_error() {
        let e = Calib::parse(&text(None), Path::new("calib.txt")).unwrap_err();
        assert!(
            matches!(e, KittiError::MissingCalibKey { key: "Tr", .. }),
            "{e}"
        );
        assert!(e.to_string().contains("calib.txt"));
    }

    #[test]
    fn wrong_count_names_the_line() {
        let e = Calib::parse(&text(Some("1 2 3")), Path::new("calib.txt")).unwrap_err();
        match e {
            KittiError::CalibCount {
                line,
                found,
                ref key,
                ..
            } => {
                assert_eq!((line, found, key.as_str()), (5, 3, "Tr"));
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn bad_number_names_the_token() {
        let t = text(Some("1 0 0 0 0 1 0 0 0 0 1 x"));
        let e = Calib::parse(&t, Path::new("c")).unwrap_err();
        assert!(matches!(e, KittiError::BadNumber { line: 5, ref token, .. } if token == "x"));
    }
}
