//! `velodyne/NNNNNN.bin` (f32 x y z remission, little endian) and `labels/NNNNNN.label` (u32).
use std::path::Path;

use super::{read_bytes, write_bytes, KittiError, Result};

/// One LiDAR scan: points in the velodyne frame (metres) with their remission.
///
/// Points are kept exactly as stored, non-finite ones included, so that indices line up with
/// the point labels; consumers skip non-finite points and count them ([`Scan::nonfinite`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    /// `[x, y, z, remission]` per point.
    pub points: Vec<[f32; 4]>,
}

impl Scan {
    /// Number of points (finite or not).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the scan has no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Number of points with a NaN or infinite coordinate.
    pub fn nonfinite(&self) -> usize {
        self.points.iter().filter(|p| !is_finite_point(p)).count()
    }
}

/// True when x, y and z are all finite (the remission is not looked at).
pub fn is_finite_point(p: &[f32; 4]) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

/// Reads a velodyne scan; a length that is not a multiple of 16 bytes is
/// [`KittiError::ScanLength`] with the byte length and the offset of the incomplete point.
pub fn read_scan(path: &Path) -> Result<Scan> {
    let bytes = read_bytes(path)?;
    parse_scan(&bytes, path)
}

/// Decodes the bytes of a velodyne scan (see [`read_scan`]); `path` is only used in errors.
pub fn parse_scan(bytes: &[u8], path: &Path) -> Result<Scan> {
    let len = bytes.len() as u64;
    if !len.is_multiple_of(16) {
        return Err(KittiError::ScanLength {
            path: path.into(),
            len,
            offset: len - len % 16,
        });
    }
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let points = bytes
        .chunks_exact(16)
        .map(|c| [f(&c[0..4]), f(&c[4..8]), f(&c[8..12]), f(&c[12..16])])
        .collect();
    Ok(Scan { points })
}

/// Writes a velodyne scan (used by tests and tools that make synthetic data).
pub fn write_scan(path: &Path, scan: &Scan) -> Result<()> {
    let mut bytes = Vec::with_capacity(16 * scan.len());
    for p in &scan.points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_bytes(path, &bytes)
}

/// The semantic id of a raw point label: its lower 16 bits (the upper 16 are the instance).
pub const fn semantic(label: u32) -> u16 {
    (label & 0xFFFF) as u16
}

/// Reads a point-label file (u32 per point, little endian, raw: semantic | instance << 16).
///
/// A length that is not a multiple of 4 is [`KittiError::LabelLength`]; with `points` given, a
/// different count is [`KittiError::LabelCount`].
pub fn read_labels(path: &Path, points: Option<usize>) -> Result<Vec<u32>> {
    let bytes = read_bytes(path)?;
    parse_labels(&bytes, path, points)
}

/// Decodes the bytes of a point-label file (see [`read_labels`], same checks and errors);
/// `path` is only used in errors. The byte-slice twin exists for the fuzz targets (`fuzz/`).
pub fn parse_labels(bytes: &[u8], path: &Path, points: Option<usize>) -> Result<Vec<u32>> {
    let len = bytes.len() as u64;
    if !len.is_multiple_of(4) {
        return Err(KittiError::LabelLength {
            path: path.into(),
            len,
            offset: len - len % 4,
        });
    }
    let labels: Vec<u32> = bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if let Some(n) = points {
        if n != labels.len() {
            return Err(KittiError::LabelCount {
                path: path.into(),
                labels: labels.len(),
                points: n,
            });
        }
    }
    Ok(labels)
}

/// Writes a point-label file (u32 per point, little endian).
pub fn write_labels(path: &Path, labels: &[u32]) -> Result<()> {
    let bytes: Vec<u8> = labels.iter().flat_map(|l| l.to_le_bytes()).collect();
    write_bytes(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_round_trip_and_nonfinite_count() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000000.bin");
        let s = Scan {
            points: vec![
                [1.0, 2.0, 3.0, 0.5],
                [f32::NAN, 0.0, 0.0, 0.0],
                [0.0, f32::INFINITY, 0.0, 0.0],
            ],
        };
        write_scan(&p, &s).unwrap();
        let r = read_scan(&p).unwrap();
        assert_eq!(r.len(), 3);
        assert_eq!(r.points[0], [1.0, 2.0, 3.0, 0.5]);
        assert_eq!(r.nonfinite(), 2);
    }

    #[test]
    fn scan_length_not_multiple_of_16() {
        let e = parse_scan(&[0u8; 37], Path::new("v.bin")).unwrap_err();
        assert!(
            matches!(
                e,
                KittiError::ScanLength {
                    len: 37,
                    offset: 32,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn labels_check_length_and_count() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.label");
        write_labels(&p, &[0x0001_0028, 10]).unwrap();
        let l = read_labels(&p, Some(2)).unwrap();
        assert_eq!(semantic(l[0]), 40);
        assert!(matches!(
            read_labels(&p, Some(3)),
            Err(KittiError::LabelCount {
                labels: 2,
                points: 3,
                ..
            })
        ));
        std::fs::write(&p, [0u8; 7]).unwrap();
        assert!(matches!(
            read_labels(&p, None),
            Err(KittiError::LabelLength {
                len: 7,
                offset: 4,
                ..
            })
        ));
    }
}
