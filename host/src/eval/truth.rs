//! The ground truth an evaluation scores against, on the 1:1 grid (20 classes, 255 = unknown).
//!
//! - **official**: when any evaluated frame has `voxels/NNNNNN.label` (SemanticKITTI ships them
//!   for every fifth frame), only the frames with one are scored: `voxel_class` of the raw ids,
//!   255 on the voxels of the frame's `.invalid` (when present);
//! - **accumulated-GT** otherwise (as in kitti-mini): [`crate::gt::build`] accumulates the
//!   labelled scans of the frame and the following ones present, with the real `.invalid` where
//!   the frame has one and the computed one elsewhere. Every frame is scored.

use slcf_core::bits;
use slcf_core::classes::{voxel_class, IGNORE};
use slcf_core::grid::FULL_LEN;

use super::EvalError;
use crate::gt::{self, GtOptions, InvalidSource};
use crate::kitti::{Sequence, VoxelKind};
use crate::report::GtKind;

/// Which ground truth a sequence is scored against, decided once over the frames evaluated.
pub fn kind_for(seq: &Sequence, frames: &[u32]) -> GtKind {
    if frames
        .iter()
        .any(|&f| seq.voxel_path(f, VoxelKind::Label).is_file())
    {
        GtKind::Official
    } else {
        GtKind::Accumulated
    }
}

/// The ground truth of one frame.
#[derive(Clone, Debug)]
pub struct FrameTruth {
    /// Class per 1:1 voxel (0 empty, 1..=19, 255 unknown or invalid).
    pub classes: Vec<u8>,
    /// Where the invalid mask came from: `Some(Real)` = the frame's `.invalid`, `Some(Computed)`
    /// = computed from the accumulated scans, `None` = no invalid mask applied.
    pub invalid: Option<InvalidSource>,
    /// Labelled scans accumulated (accumulated-GT), 0 for the official labels.
    pub scans: usize,
}

/// The ground truth of `frame` under `kind`; `None` when the frame is not scored (official
/// kind, frame without `voxels/NNNNNN.label`).
pub fn load(seq: &Sequence, frame: u32, kind: GtKind) -> Result<Option<FrameTruth>, EvalError> {
    match kind {
        GtKind::Official => {
            let Some(raw) = seq.voxel_labels(frame)? else {
                return Ok(None);
            };
            let invalid = seq.voxel_packed(frame, VoxelKind::Invalid)?;
            let mut classes: Vec<u8> = raw.iter().map(|&r| voxel_class(r)).collect();
            if let Some(bits_) = &invalid {
                for (i, c) in classes.iter_mut().enumerate().take(FULL_LEN) {
                    if bits::get(bits_, i).unwrap_or(false) {
                        *c = IGNORE;
                    }
                }
            }
            Ok(Some(FrameTruth {
                classes,
                invalid: invalid.map(|_| InvalidSource::Real),
                scans: 0,
            }))
        }
        GtKind::Accumulated => {
            let g = gt::build(seq, frame, &GtOptions::default(), &mut |_| {})?;
            let (invalid, source) = g.invalid();
            Ok(Some(FrameTruth {
                classes: g.classes_with(&invalid),
                invalid: Some(source),
                scans: g.frames_used.len(),
            }))
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::kitti::voxels::{write_packed, write_voxel_labels, PACKED_BYTES};
    use crate::kitti::Dataset;

    #[test]
    fn official_labels_are_mapped_and_invalid_is_unknown() {
        let dir = tempfile::tempdir().unwrap();
        let s = dir.path().join("dataset/sequences/08");
        std::fs::create_dir_all(s.join("velodyne")).unwrap();
        std::fs::create_dir_all(s.join("voxels")).unwrap();
        for f in ["000000", "000001"] {
            std::fs::write(s.join("velodyne").join(format!("{f}.bin")), []).unwrap();
        }
        let mut raw = vec![0u16; FULL_LEN];
        raw[0] = 40; // road -> 9
        raw[1] = 10; // car -> 1
        raw[2] = 1; // outlier -> 0 -> unknown (255) by the voxel rule
        write_voxel_labels(&s.join("voxels/000000.label"), &raw).unwrap();
        let mut inv = vec![0u8; PACKED_BYTES];
        inv[0] = 0x40; // voxel 1
        write_packed(&s.join("voxels/000000.invalid"), &inv).unwrap();
        let ds = Dataset::open(dir.path()).unwrap();
        let seq = ds.sequence("08").unwrap();
        assert_eq!(kind_for(seq, &[0, 1]), GtKind::Official);
        assert_eq!(kind_for(seq, &[1]), GtKind::Accumulated);
        let t = load(seq, 0, GtKind::Official).unwrap().unwrap();
        assert_eq!(&t.classes[..4], &[9, IGNORE, IGNORE, 0]);
        assert_eq!(t.invalid, Some(InvalidSource::Real));
        assert!(
            load(seq, 1, GtKind::Official).unwrap().is_none(),
            "frame without .label is not scored"
        );
    }
}
