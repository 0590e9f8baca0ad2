//! The SemanticKITTI scene-completion scores, exactly as the official evaluator computes them.
//!
//! Source of the definitions: `semantic-kitti-api/evaluate_completion.py` with its
//! `auxiliary/np_ioueval.py` (`iouEval(n_classes=20, ignore=[])`), on a confusion matrix
//! `conf[pred][gt]` over the evaluated voxels (ground truth != 255 and not invalid):
//!
//! - per-class IoU (all 20 classes): `tp / (tp + fp + fn + 1e-15)`, with `tp = conf[c][c]`,
//!   `fp` = row sum - tp, `fn` = column sum - tp. A class absent from both prediction and ground
//!   truth gets `0 / 1e-15 = 0`, **and still counts** in the mean;
//! - mIoU: the NumPy mean of the 19 class IoUs 1..=19 (`class_jaccard[1:].mean()`), so absent
//!   classes pull it down. [`SscMetrics::miou_present`] is the clearly separate variant that
//!   averages only classes present in the prediction or the ground truth (`tp + fp + fn > 0`);
//! - precision: `sum(conf[1:,1:]) / (sum(conf[1:,:]) + eps)`, recall:
//!   `sum(conf[1:,1:]) / (sum(conf[:,1:]) + eps)`, with `eps = np.finfo(np.float32).eps`;
//! - completion IoU: `sum(conf[1:,1:]) / (sum(conf) - conf[0,0])` (occupied = any class 1..=19).
//!
//! Arithmetic is f64 as in NumPy (int64 counts converted to float64 at the division), the
//! epsilons are the official ones, and the mean reproduces NumPy's pairwise summation order, so
//! every score equals the script's value bit for bit. One deliberate difference: where the
//! script divides 0 by 0 in the completion IoU (no voxel occupied in prediction or ground truth)
//! it yields NaN; this returns 0.0, so reports stay finite and serializable.
//!
//! All scores are fractions in 0..=1 (the script prints them x100).

use super::{ConfusionMatrix, CLASSES};
use serde::{Deserialize, Serialize};

/// The epsilon of the official precision and recall: `np.finfo(np.float32).eps`.
pub const PR_EPS: f64 = f32::EPSILON as f64;
/// The epsilon of the official per-class IoU denominator (`iouEval.getIoU`).
pub const IOU_EPS: f64 = 1e-15;

/// Scene completion and semantic scene completion scores of one confusion matrix.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SscMetrics {
    /// Completion IoU: occupied (class 1..=19) vs empty, over evaluated voxels (0..=1).
    pub iou: f64,
    /// Completion precision: voxels predicted and truly occupied / voxels predicted occupied.
    pub precision: f64,
    /// Completion recall: voxels predicted and truly occupied / voxels truly occupied.
    pub recall: f64,
    /// IoU of every class, indexed by class id (0 = empty, 1..=19 semantic); official formula.
    pub class_iou: [f64; CLASSES],
    /// Official mIoU: mean of `class_iou[1..]` over all 19 classes, absent classes as 0.
    pub miou: f64,
    /// mIoU over the semantic classes present in prediction or ground truth only (0 when none).
    pub miou_present: f64,
    /// Bit `c` set when class `c` has `tp + fp + fn > 0` (is present in prediction or GT).
    pub present: u32,
    /// Number of evaluated voxels (the matrix total).
    pub evaluated: u64,
}

impl SscMetrics {
    /// The official scores of a confusion matrix `conf[pred][gt]`.
    pub fn from_confusion(cm: &ConfusionMatrix) -> SscMetrics {
        let c = cm.counts();
        let sum = |rows: core::ops::Range<usize>, cols: core::ops::Range<usize>| -> u64 {
            let mut s = 0u64;
            for r in c.get(rows).unwrap_or(&[]) {
                for &v in r.get(cols.clone()).unwrap_or(&[]) {
                    s = s.saturating_add(v);
                }
            }
            s
        };
        let occ_tp = sum(1..CLASSES, 1..CLASSES);
        let pred_occ = sum(1..CLASSES, 0..CLASSES);
        let gt_occ = sum(0..CLASSES, 1..CLASSES);
        let total = cm.total();
        let empty_tp = cm.tp(0);

        let precision = occ_tp as f64 / (pred_occ as f64 + PR_EPS);
        let recall = occ_tp as f64 / (gt_occ as f64 + PR_EPS);
        let denom = total.saturating_sub(empty_tp);
        let iou = if denom == 0 {
            0.0
        } else {
            occ_tp as f64 / denom as f64
        };

        let mut class_iou = [0.0f64; CLASSES];
        let mut present = 0u32;
        let mut present_vals = [0.0f64; CLASSES];
        let mut n_present = 0usize;
        for (k, slot) in class_iou.iter_mut().enumerate() {
            let tp = cm.tp(k);
            let union = tp.saturating_add(cm.fp(k)).saturating_add(cm.fn_(k));
            *slot = tp as f64 / (union as f64 + IOU_EPS);
            if union > 0 {
                present |= 1 << k;
                if k >= 1 {
                    if let Some(v) = present_vals.get_mut(n_present) {
                        *v = *slot;
                        n_present += 1;
                    }
                }
            }
        }
        let miou = numpy_mean(class_iou.get(1..).unwrap_or(&[]));
        let miou_present = if n_present == 0 {
            0.0
        } else {
            numpy_mean(present_vals.get(..n_present).unwrap_or(&[]))
        };
        SscMetrics {
            iou,
            precision,
            recall,
            class_iou,
            miou,
            miou_present,
            present,
            evaluated: total,
        }
    }

    /// True when class `c` occurs in the prediction or the ground truth of the evaluated voxels.
    pub fn is_present(&self, c: usize) -> bool {
        c < CLASSES && self.present & (1 << c) != 0
    }

    /// Number of semantic classes (1..=19) present; the divisor of [`SscMetrics::miou_present`].
    pub fn present_semantic(&self) -> u32 {
        (self.present & !1).count_ones()
    }
}

/// `np.mean` of a contiguous float64 array: NumPy's pairwise sum, then one division by `n`.
///
/// Reproduces `pairwise_sum` of NumPy's add reduction: below 8 values a plain running sum;
/// up to 128 values eight interleaved partial sums combined as
/// `((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))`, then the remainder; above that, the two
/// halves split at a multiple of 8, recursively. 0.0 for an empty slice (NumPy: NaN).
pub fn numpy_mean(a: &[f64]) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    pairwise_sum(a) / a.len() as f64
}

fn pairwise_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        // NumPy starts the reduction from the identity 0.0 (-0.0 + 0.0 = 0.0, as there).
        let mut s = 0.0;
        for &v in a {
            s += v;
        }
        s
    } else if n <= 128 {
        let mut r = [0.0f64; 8];
        for (slot, &v) in r.iter_mut().zip(a.iter()) {
            *slot = v;
        }
        let body = n - n % 8;
        let mut i = 8;
        while i < body {
            for (j, slot) in r.iter_mut().enumerate() {
                *slot += a.get(i + j).copied().unwrap_or(0.0);
            }
            i += 8;
        }
        let mut s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &v in a.get(body..).unwrap_or(&[]) {
            s += v;
        }
        s
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        let (lo, hi) = a.split_at(n2);
        pairwise_sum(lo) + pairwise_sum(hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cm_from(pairs: &[(u8, u8, u64)]) -> ConfusionMatrix {
        let mut c = [[0u64; CLASSES]; CLASSES];
        for &(p, g, n) in pairs {
            c[p as usize][g as usize] += n;
        }
        ConfusionMatrix::from_counts(c)
    }

    #[test]
    fn hand_computed_scores() {
        // conf[pred][gt]: empty/empty 10, road/road 6, road/empty 2 (FP), empty/road 1 (FN),
        // car/car 3, car/road 1, sidewalk/empty 1.
        let cm = cm_from(&[
            (0, 0, 10),
            (9, 9, 6),
            (9, 0, 2),
            (0, 9, 1),
            (1, 1, 3),
            (1, 9, 1),
            (11, 0, 1),
        ]);
        let m = cm.ssc();
        // Occupied: tp = 6 + 3 + 1 = 10; predicted occupied = 6+2+3+1+1 = 13; gt occupied = 6+1+3+1 = 11.
        assert_eq!(m.precision, 10.0 / (13.0 + PR_EPS));
        assert_eq!(m.recall, 10.0 / (11.0 + PR_EPS));
        // total 24, conf[0][0] = 10 -> 10 / 14.
        assert_eq!(m.iou, 10.0 / 14.0);
        // road: tp 6, fp 2 (pred road, gt empty), fn 1 + 1 (empty, car) -> 6 / 10.
        assert_eq!(m.class_iou[9], 6.0 / (10.0 + IOU_EPS));
        // car: tp 3, fp 1, fn 0 -> 3/4. sidewalk: tp 0, fp 1 -> 0.
        assert_eq!(m.class_iou[1], 3.0 / (4.0 + IOU_EPS));
        assert_eq!(m.class_iou[11], 0.0);
        // empty: tp 10, fp 1 (pred empty, gt road), fn 3 -> 10 / 14.
        assert_eq!(m.class_iou[0], 10.0 / (14.0 + IOU_EPS));
        // Official mIoU: absent classes count as zero over all 19.
        let want = (m.class_iou[1] + m.class_iou[9]) / 19.0;
        assert!((m.miou - want).abs() < 1e-15, "{} vs {}", m.miou, want);
        // Present: car, road, sidewalk -> 3 classes.
        assert_eq!(m.present_semantic(), 3);
        assert!(m.is_present(0) && m.is_present(1) && m.is_present(9) && m.is_present(11));
        assert!(!m.is_present(2) && !m.is_present(20));
        let want_p = (m.class_iou[1] + m.class_iou[9] + 0.0) / 3.0;
        assert!((m.miou_present - want_p).abs() < 1e-15);
        assert_eq!(m.evaluated, 24);
    }

    #[test]
    fn perfect_prediction() {
        let cm = cm_from(&[(0, 0, 5), (3, 3, 4)]);
        let m = cm.ssc();
        assert_eq!(m.iou, 1.0);
        assert_eq!(m.class_iou[3], 4.0 / (4.0 + IOU_EPS));
        assert_eq!(m.miou_present, m.class_iou[3]);
        assert!(m.miou < 0.06 && m.miou > 0.05); // 1/19
    }

    #[test]
    fn empty_matrix_is_all_zero_and_finite() {
        let m = ConfusionMatrix::new().ssc();
        assert_eq!(
            (m.iou, m.precision, m.recall, m.miou, m.miou_present),
            (0.0, 0.0, 0.0, 0.0, 0.0)
        );
        assert_eq!(m.present, 0);
        // Everything empty: completion IoU is 0/0 in the official script; 0 here.
        let m = cm_from(&[(0, 0, 7)]).ssc();
        assert_eq!(m.iou, 0.0);
        assert_eq!(m.class_iou[0], 7.0 / (7.0 + IOU_EPS));
        assert_eq!(m.miou, 0.0);
    }

    #[test]
    fn numpy_pairwise_order() {
        // For n >= 8 the order differs from a running sum; these values tell the two apart.
        let a: [f64; 19] =
            core::array::from_fn(|i| 0.1 * (i as f64 + 1.0) + 1e-3 / (i as f64 + 3.0));
        let mut r = [0.0f64; 8];
        r.copy_from_slice(&a[..8]);
        for j in 0..8 {
            r[j] += a[8 + j];
        }
        let mut s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        s += a[16];
        s += a[17];
        s += a[18];
        assert_eq!(numpy_mean(&a), s / 19.0);
        // `np.mean` of this array as printed by NumPy 2.4.6; a running sum gives 1.00011291361604.
        assert_eq!(numpy_mean(&a), 1.0001129136160403);
        assert_ne!(a.iter().sum::<f64>() / 19.0, numpy_mean(&a));
        assert_eq!(numpy_mean(&[1.0, 2.0]), 1.5);
        assert_eq!(numpy_mean(&[]), 0.0);
        // Above 128 values: split at a multiple of 8 and recurse; equal to the sum of halves.
        let big: [f64; 300] = core::array::from_fn(|i| i as f64);
        assert_eq!(numpy_mean(&big), 149.5);
    }
}
