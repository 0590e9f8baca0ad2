//! Temporal consistency (SLCF-Net, Table III): how well the prediction of frame t agrees with
//! the prediction of frame t-1 where the two volumes overlap.
//!
//! The previous prediction is pulled into frame t's grid through the warp map (`warp[i]` = flat
//! index of the previous-frame voxel nearest to current voxel `i`, or `u32::MAX` outside the
//! previous volume; `core::warp`, docs/contracts.md) and then plays the role of the ground
//! truth: the pair's confusion matrix is `conf[pred_t][warped pred_{t-1}]` over the overlap
//! (voxels whose warp entry is inside), optionally restricted further by [`Mask`]s (e.g. the
//! FoV of frame t). Its completion IoU and mIoU ([`SscMetrics`](super::SscMetrics)) are the
//! consistency IoU / mIoU; over a sequence, matrices of all consecutive pairs are summed.

use super::confusion::{admitted, check_masks, with_index};
use super::{ConfusionMatrix, Input, Mask, MetricsError, IGNORE};

/// Warp-map entry of a current voxel that falls outside the previous volume (`warp::OUTSIDE`).
pub use crate::warp::OUTSIDE;

/// Adds the overlap of frame t with frame t-1 to `cm`; returns the number of voxels counted.
///
/// `current`: prediction of frame t (classes 0..20); `previous`: prediction of frame t-1 on the
/// same grid; `warp`: one entry per voxel of `current`. A previous label of 255 is skipped like
/// an unknown ground truth. Validation happens before any counter changes. Errors:
/// [`MetricsError::BadLen`] (warp or a mask not one entry per current voxel),
/// [`MetricsError::BadWarp`] (an entry that is not `OUTSIDE` and not below `previous.len()`),
/// [`MetricsError::BadLabel`] (a label >= 20 among the counted voxels; for `Input::Previous`
/// the index is the voxel's index in `previous`).
pub fn accumulate_consistency(
    cm: &mut ConfusionMatrix,
    current: &[u8],
    previous: &[u8],
    warp: &[u32],
    masks: &[Mask<'_>],
) -> Result<u64, MetricsError> {
    let n = current.len();
    if warp.len() != n {
        return Err(MetricsError::BadLen {
            input: Input::Warp,
            expected: n,
            got: warp.len(),
        });
    }
    check_masks(masks, n)?;
    let mut local = *cm;
    let mut counted = 0u64;
    for (i, (&p, &w)) in current.iter().zip(warp.iter()).enumerate() {
        if w == OUTSIDE {
            continue;
        }
        let prev = *previous.get(w as usize).ok_or(MetricsError::BadWarp {
            index: i,
            target: w,
        })?;
        if prev == IGNORE || !admitted(masks, i) {
            continue;
        }
        // A bad previous label is reported at its index in `previous`.
        local.add(p, prev).map_err(|e| match with_index(e, i) {
            MetricsError::BadLabel {
                input: Input::GroundTruth,
                label,
                ..
            } => MetricsError::BadLabel {
                input: Input::Previous,
                index: w as usize,
                label,
            },
            other => other,
        })?;
        counted = counted.saturating_add(1);
    }
    *cm = local;
    Ok(counted)
}

/// Writes the previous labels pulled into the current grid: `out[i] = previous[warp[i]]`, or
/// [`IGNORE`] where `warp[i]` is `OUTSIDE` (for pictures of the pair and for the consistency
/// loss target). Errors: `out` not one entry per warp entry, or a warp entry out of range.
pub fn warp_labels(previous: &[u8], warp: &[u32], out: &mut [u8]) -> Result<(), MetricsError> {
    if out.len() != warp.len() {
        return Err(MetricsError::BadLen {
            input: Input::Prediction,
            expected: warp.len(),
            got: out.len(),
        });
    }
    if let Some((index, &target)) = warp
        .iter()
        .enumerate()
        .find(|(_, &w)| w != OUTSIDE && w as usize >= previous.len())
    {
        return Err(MetricsError::BadWarp { index, target });
    }
    for (o, &w) in out.iter_mut().zip(warp.iter()) {
        *o = if w == OUTSIDE {
            IGNORE
        } else {
            previous.get(w as usize).copied().unwrap_or(IGNORE)
        };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlap_only_with_previous_as_truth() {
        // Previous volume of 4 voxels; current of 5 voxels, the grid moved by one voxel.
        let previous = [0u8, 9, 9, 1];
        let current = [9u8, 9, 1, 1, 0];
        let warp = [1, 2, 3, OUTSIDE, OUTSIDE];
        let mut cm = ConfusionMatrix::new();
        assert_eq!(
            accumulate_consistency(&mut cm, &current, &previous, &warp, &[]),
            Ok(3)
        );
        // Pairs (pred_t, prev): (9,9), (9,9), (1,1): perfect agreement on the overlap.
        assert_eq!(cm.get(9, 9), 2);
        assert_eq!(cm.get(1, 1), 1);
        assert_eq!(cm.total(), 3);
        let m = cm.ssc();
        assert_eq!(m.iou, 1.0);
        // A disagreement: current voxel 0 now predicts empty where previous said road.
        let current2 = [0u8, 9, 1, 1, 0];
        let mut cm2 = ConfusionMatrix::new();
        accumulate_consistency(&mut cm2, &current2, &previous, &warp, &[]).unwrap();
        assert_eq!(cm2.get(0, 9), 1);
        // Occupied tp = 2, total 3, empty-empty 0 -> IoU 2/3; road IoU 1/2.
        let m2 = cm2.ssc();
        assert_eq!(m2.iou, 2.0 / 3.0);
        assert_eq!(m2.class_iou[9], 1.0 / (2.0 + 1e-15));
    }

    #[test]
    fn masks_and_errors() {
        let previous = [1u8, 2];
        let current = [1u8, 2];
        let mut cm = ConfusionMatrix::new();
        let fov = [false, true];
        assert_eq!(
            accumulate_consistency(
                &mut cm,
                &current,
                &previous,
                &[0, 1],
                &[Mask::Include(&fov)]
            ),
            Ok(1)
        );
        let before = cm;
        assert_eq!(
            accumulate_consistency(&mut cm, &current, &previous, &[0], &[]),
            Err(MetricsError::BadLen {
                input: Input::Warp,
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            accumulate_consistency(&mut cm, &current, &previous, &[0, 2], &[]),
            Err(MetricsError::BadWarp {
                index: 1,
                target: 2
            })
        );
        assert_eq!(
            accumulate_consistency(&mut cm, &current, &[1, 30], &[0, 1], &[]),
            Err(MetricsError::BadLabel {
                input: Input::Previous,
                index: 1,
                label: 30
            })
        );
        assert_eq!(
            accumulate_consistency(&mut cm, &[1, 21], &previous, &[0, 1], &[]),
            Err(MetricsError::BadLabel {
                input: Input::Prediction,
                index: 1,
                label: 21
            })
        );
        assert_eq!(cm, before);
        // No overlap at all: nothing counted.
        assert_eq!(
            accumulate_consistency(&mut cm, &current, &previous, &[OUTSIDE, OUTSIDE], &[]),
            Ok(0)
        );
    }

    #[test]
    fn warp_labels_pulls_and_marks_outside() {
        let mut out = [0u8; 3];
        warp_labels(&[5, 6], &[1, OUTSIDE, 0], &mut out).unwrap();
        assert_eq!(out, [6, IGNORE, 5]);
        assert_eq!(
            warp_labels(&[5], &[1, 0, 0], &mut out),
            Err(MetricsError::BadWarp {
                index: 0,
                target: 1
            })
        );
        assert!(warp_labels(&[5], &[0], &mut out).is_err());
    }
}
