//! Predictions in the SemanticKITTI submission layout, for the official evaluator.
//!
//! `DIR/PRECISION/sequences/SS/predictions/NNNNNN.label`: one uint16 (little endian) raw
//! SemanticKITTI id per voxel of the 1:1 grid (256 x 256 x 32 = 2,097,152 voxels, 4 MiB), in
//! the flat order `(x * 256 + y) * 32 + z`, classes mapped back by `learning_map_inv`. A
//! prediction at 1:k (L1 is 1:2) is first upsampled to 1:1 by nearest neighbour (x k).
//! `semantic-kitti-api/evaluate_completion.py --dataset D --predictions DIR/PRECISION` reads it.

use super::write_file;
use super::ReportError;
use slcf_core::classes::learning_map_inv;
use slcf_core::config::NUM_CLASSES;
use slcf_core::grid::{upsample_nearest, Grid};
use std::path::{Path, PathBuf};

fn check_name(what: &'static str, value: &str, digits: Option<usize>) -> Result<(), ReportError> {
    let bad = |why| {
        Err(ReportError::BadName {
            what,
            value: value.to_string(),
            why,
        })
    };
    match digits {
        Some(n) if value.len() != n || !value.bytes().all(|b| b.is_ascii_digit()) => {
            bad(if n == 2 {
                "a sequence is two digits"
            } else {
                "a frame is six digits"
            })
        }
        None if value.is_empty()
            || !value
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_') =>
        {
            bad("letters, digits, '-' and '_' only")
        }
        _ => Ok(()),
    }
}

/// The submission path of a frame: `dir/precision/sequences/SS/predictions/NNNNNN.label`.
///
/// `precision` must be a plain name (letters, digits, '-', '_'), `sequence` two digits and
/// `frame` six digits, so that no input can escape `dir`.
pub fn submission_path(
    dir: &Path,
    precision: &str,
    sequence: &str,
    frame: &str,
) -> Result<PathBuf, ReportError> {
    check_name("precision", precision, None)?;
    check_name("sequence", sequence, Some(2))?;
    check_name("frame", frame, Some(6))?;
    Ok(dir
        .join(precision)
        .join("sequences")
        .join(sequence)
        .join("predictions")
        .join(format!("{frame}.label")))
}

/// Encodes a 1:1 label volume as submission bytes: `learning_map_inv` of each class as u16 LE.
/// Errors on a label outside 0..20 (e.g. 255), naming its voxel.
pub fn encode_labels(labels: &[u8]) -> Result<Vec<u8>, ReportError> {
    let mut out = Vec::with_capacity(labels.len() * 2);
    for (index, &label) in labels.iter().enumerate() {
        if label as usize >= NUM_CLASSES {
            return Err(ReportError::BadLabel { index, label });
        }
        out.extend_from_slice(&learning_map_inv(label).to_le_bytes());
    }
    Ok(out)
}

/// Writes one frame's prediction (`labels` on the 1:`scale` grid) as a submission file,
/// creating the folders; returns the file's path.
pub fn write_submission(
    dir: &Path,
    precision: &str,
    sequence: &str,
    frame: &str,
    labels: &[u8],
    scale: usize,
) -> Result<PathBuf, ReportError> {
    let path = submission_path(dir, precision, sequence, frame)?;
    let coarse = Grid::new(scale).map_err(|e| ReportError::BadVolume {
        what: "prediction",
        why: format!("{e:?}"),
    })?;
    if labels.len() != coarse.len() {
        return Err(ReportError::BadVolume {
            what: "prediction",
            why: format!(
                "{} labels, the 1:{scale} grid has {}",
                labels.len(),
                coarse.len()
            ),
        });
    }
    let full = Grid::full();
    let bytes = if scale == 1 {
        encode_labels(labels)?
    } else {
        let mut fine = vec![0u8; full.len()];
        upsample_nearest(&coarse, labels, &full, &mut fine).map_err(|e| {
            ReportError::BadVolume {
                what: "prediction",
                why: format!("{e:?}"),
            }
        })?;
        encode_labels(&fine)?
    };
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|source| ReportError::Io {
            path: parent.to_path_buf(),
            source,
        })?;
    }
    write_file(&path, &bytes)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_checked() {
        let d = Path::new("/tmp/x");
        assert!(submission_path(d, "int8", "09", "000005").is_ok());
        assert!(submission_path(d, "../x", "09", "000005").is_err());
        assert!(submission_path(d, "int8", "9", "000005").is_err());
        assert!(submission_path(d, "int8", "09", "00005a").is_err());
        assert!(submission_path(d, "", "09", "000005").is_err());
    }

    #[test]
    fn encoding_maps_back_to_raw_ids() {
        let b = encode_labels(&[0, 1, 9, 19]).unwrap();
        assert_eq!(b, [0, 0, 10, 0, 40, 0, 81, 0]);
        assert!(matches!(
            encode_labels(&[0, 255]),
            Err(ReportError::BadLabel {
                index: 1,
                label: 255
            })
        ));
    }
}
