//! Validation scores of the trainer, on the core's confusion matrix and official scores
//! ([`slcf_core::metrics`]): the same counting and formulas as `slcf eval` and SemanticKITTI's
//! `evaluate_completion.py` — voxels with ground truth 255 are not evaluated; completion IoU
//! counts occupied (class != 0) against empty; mIoU is the mean over the 19 semantic classes
//! of `tp / (tp + fp + fn + 1e-15)`, an absent class counting 0.

use slcf_core::metrics::{ConfusionMatrix, Mask, MetricsError};

/// Classes scored (0 = empty).
pub const CLASSES: usize = slcf_core::config::NUM_CLASSES;

/// The trainer logs the report's scores (`log.jsonl`, `state.json`): one type for every
/// score the toolchain writes, computed by [`Scores::from_confusion`] without the matrix.
pub use crate::report::model::Scores;

/// Confusions of one evaluation: in the camera FoV and on the full grid.
#[derive(Clone, Debug, Default)]
pub struct EvalAcc {
    /// Voxels in the FoV.
    pub fov: ConfusionMatrix,
    /// All voxels.
    pub full: ConfusionMatrix,
}

impl EvalAcc {
    /// Adds one frame's 1:1 prediction against its 1:1 ground truth; `fov` is 1 per voxel in
    /// the camera FoV, else 0. A length mismatch or a label outside `0..20` (255 in the ground
    /// truth excepted) is an error and leaves both matrices unchanged.
    pub fn add(&mut self, pred: &[u8], gt: &[u8], fov: &[u8]) -> Result<(), MetricsError> {
        let mut f = self.fov;
        f.accumulate(pred, gt, &[Mask::IncludeNonZero(fov)])?;
        self.full.accumulate(pred, gt, &[])?;
        self.fov = f;
        Ok(())
    }

    /// The scores `(fov, full)`.
    pub fn scores(&self) -> (Scores, Scores) {
        (
            Scores::from_confusion(&self.fov, false),
            Scores::from_confusion(&self.full, false),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_prediction_scores_one_on_present_classes() {
        let gt = [0u8, 1, 1, 2, 255];
        let mut a = EvalAcc::default();
        a.add(&gt, &gt, &[1; 5]).unwrap();
        let (s, _) = a.scores();
        assert_eq!(s.iou, 1.0);
        // class_iou holds classes 1..=19.
        assert!((s.class_iou[0] - 1.0).abs() < 1e-12);
        assert!((s.class_iou[1] - 1.0).abs() < 1e-12);
        assert!((s.miou - 2.0 / 19.0).abs() < 1e-12);
    }

    #[test]
    fn completion_iou_counts_fp_and_fn_and_the_fov_masks() {
        let gt = [0u8, 1, 1, 0];
        let pred = [1u8, 1, 0, 0];
        let mut a = EvalAcc::default();
        a.add(&pred, &gt, &[0, 1, 1, 1]).unwrap();
        let (fov, full) = a.scores();
        assert!((full.iou - 1.0 / 3.0).abs() < 1e-12);
        assert!((fov.iou - 0.5).abs() < 1e-12);
    }

    #[test]
    fn bad_labels_and_lengths_are_errors_that_change_nothing() {
        let mut a = EvalAcc::default();
        a.add(&[1, 2], &[1, 2], &[1, 1]).unwrap();
        let before = a.clone();
        assert!(a.add(&[1, 20], &[1, 2], &[1, 1]).is_err());
        assert!(a.add(&[1, 2], &[1, 2], &[1]).is_err());
        assert!(a.add(&[1, 2], &[1, 2, 3], &[1, 1]).is_err());
        assert_eq!(a.fov, before.fov);
        assert_eq!(a.full, before.full);
    }
}
