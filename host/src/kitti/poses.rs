//! `poses.txt` (camera-0 pose of every frame, 3x4 row-major, 12 numbers a line) and `times.txt`.
use std::path::Path;

use super::{parse_numbers, read_text, KittiError, Result};

/// Reads `poses.txt`: one camera-0-to-world pose per non-empty line, 3x4 row-major, metres.
pub fn read_poses(path: &Path) -> Result<Vec<[f64; 12]>> {
    parse_poses(&read_text(path)?, path)
}

/// Parses the text of a `poses.txt`; a line without exactly 12 numbers is an error naming the
/// file and the 1-based line. Empty lines are skipped (a trailing newline is common).
pub fn parse_poses(text: &str, path: &Path) -> Result<Vec<[f64; 12]>> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        if raw.trim().is_empty() {
            continue;
        }
        let nums = parse_numbers(path, i + 1, raw)?;
        let m: [f64; 12] = nums
            .as_slice()
            .try_into()
            .map_err(|_| KittiError::PoseCount {
                path: path.to_path_buf(),
                line: i + 1,
                found: nums.len(),
            })?;
        out.push(m);
    }
    Ok(out)
}

/// Reads `times.txt`: one timestamp (seconds since the start of the sequence) per line.
pub fn read_times(path: &Path) -> Result<Vec<f64>> {
    parse_times(&read_text(path)?, path)
}

/// Parses the text of a `times.txt`; a line without exactly one number is an error.
pub fn parse_times(text: &str, path: &Path) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        if raw.trim().is_empty() {
            continue;
        }
        let nums = parse_numbers(path, i + 1, raw)?;
        match nums.as_slice() {
            [t] => out.push(*t),
            _ => {
                return Err(KittiError::TimeCount {
                    path: path.to_path_buf(),
                    line: i + 1,
                    found: nums.len(),
                })
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_parse_and_count_lines() {
        let t = "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0.5 0 1 0 0 0 0 1 2\n";
        let p = parse_poses(t, Path::new("poses.txt")).unwrap();
        assert_eq!(p.len(), 2);
        assert_eq!(p[1][3], 0.5);
        assert_eq!(p[1][11], 2.0);
    }

    #[test]
    fn pose_line_with_11_numbers_is_an_error() {
        let t = "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n";
        let e = parse_poses(t, Path::new("poses.txt")).unwrap_err();
        assert!(
            matches!(
                e,
                KittiError::PoseCount {
                    line: 2,
                    found: 11,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().starts_with("poses.txt:2:"));
    }

    #[test]
    fn times_parse() {
        let t = parse_times("0.000000e+00\n1.037359e-01\n", Path::new("t")).unwrap();
        assert_eq!(t, vec![0.0, 0.1037359]);
        let e = parse_times("0 1\n", Path::new("t")).unwrap_err();
        assert!(matches!(
            e,
            KittiError::TimeCount {
                line: 1,
                found: 2,
                ..
            }
        ));
    }
}
