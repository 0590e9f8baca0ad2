//! Validation scores: a 20x20 confusion matrix over evaluated voxels, completion IoU and mIoU.
//!
//! Conventions as SemanticKITTI's `evaluate_completion.py`: voxels with ground truth 255 are not
//! evaluated; completion IoU counts occupied (class != 0) against empty; mIoU is the mean over
//! the 19 semantic classes 1..=19 of `tp / (tp + fp + fn)`, a class with an empty union
//! counting 0 (as the official evaluator's `tp / (union + 1e-15)`).

use serde::{Deserialize, Serialize};

/// Classes scored (0 = empty).
pub const CLASSES: usize = slcf_core::config::NUM_CLASSES;

/// Confusion counts `[gt][pred]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Confusion(pub Vec<[u64; CLASSES]>);

impl Default for Confusion {
    fn default() -> Self {
        Confusion(vec![[0u64; CLASSES]; CLASSES])
    }
}

/// Scores of one confusion matrix.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Completion IoU (occupied vs empty), 0..1.
    pub iou: f64,
    /// Completion precision.
    pub precision: f64,
    /// Completion recall.
    pub recall: f64,
    /// Mean IoU over classes 1..=19, 0..1.
    pub miou: f64,
    /// IoU per class 0..20.
    pub per_class: Vec<f64>,
}

impl Confusion {
    /// Adds the voxels where `mask` (if given) is non-zero and `gt != 255`.
    pub fn add(&mut self, pred: &[u8], gt: &[u8], mask: Option<&[u8]>) {
        for (i, (&p, &g)) in pred.iter().zip(gt).enumerate() {
            if g as usize >= CLASSES || p as usize >= CLASSES {
                continue;
            }
            if let Some(m) = mask {
                if m.get(i).copied().unwrap_or(0) == 0 {
                    continue;
                }
            }
            self.0[g as usize][p as usize] += 1;
        }
    }

    /// Completion IoU / precision / recall and the per-class IoU.
    pub fn scores(&self) -> Scores {
        let m = &self.0;
        let mut tp = 0u64;
        let mut fp = 0u64;
        let mut fneg = 0u64;
        for (g, row) in m.iter().enumerate() {
            for (p, &n) in row.iter().enumerate() {
                match (g != 0, p != 0) {
                    (true, true) => tp += n,
                    (false, true) => fp += n,
                    (true, false) => fneg += n,
                    _ => {}
                }
            }
        }
        let div = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        let per_class: Vec<f64> = (0..CLASSES)
            .map(|c| {
                let t = m[c][c];
                let row: u64 = m[c].iter().sum();
                let col: u64 = m.iter().map(|r| r[c]).sum();
                div(t, row + col - t)
            })
            .collect();
        let miou = per_class[1..].iter().sum::<f64>() / (CLASSES - 1) as f64;
        Scores {
            iou: div(tp, tp + fp + fneg),
            precision: div(tp, tp + fp),
            recall: div(tp, tp + fneg),
            miou,
            per_class,
        }
    }
}

/// Confusions of one evaluation: in the camera FoV and on the full grid.
#[derive(Clone, Debug, Default)]
pub struct EvalAcc {
    /// Voxels in the FoV.
    pub fov: Confusion,
    /// All voxels.
    pub full: Confusion,
}

impl EvalAcc {
    /// Adds one frame's 1:1 prediction against its 1:1 ground truth.
    pub fn add(&mut self, pred: &[u8], gt: &[u8], fov: &[u8]) {
        self.fov.add(pred, gt, Some(fov));
        self.full.add(pred, gt, None);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_prediction_scores_one_on_present_classes() {
        let gt = [0u8, 1, 1, 2, 255];
        let mut c = Confusion::default();
        c.add(&gt, &gt, None);
        let s = c.scores();
        assert_eq!(s.iou, 1.0);
        assert_eq!(s.per_class[1], 1.0);
        assert_eq!(s.per_class[2], 1.0);
        assert!((s.miou - 2.0 / 19.0).abs() < 1e-12);
    }

    #[test]
    fn completion_iou_counts_fp_and_fn() {
        let gt = [0u8, 1, 1, 0];
        let pred = [1u8, 1, 0, 0];
        let mut c = Confusion::default();
        c.add(&pred, &gt, None);
        assert!((c.scores().iou - 1.0 / 3.0).abs() < 1e-12);
        let mut masked = Confusion::default();
        masked.add(&pred, &gt, Some(&[0, 1, 1, 1]));
        assert!((masked.scores().iou - 0.5).abs() < 1e-12);
    }
}
