//! The 20-class confusion matrix and its accumulation from label volumes.
//!
//! Layout as in the official `iouEval` (`semantic-kitti-api/auxiliary/np_ioueval.py`):
//! `counts[pred][gt]`, rows = prediction, columns = ground truth. A voxel is counted when its
//! ground truth is not [`IGNORE`] and every [`Mask`] admits it, which with
//! `Mask::Exclude(invalid)` is exactly the official `get_eval_mask` (label != 255 and not
//! invalid). Aggregates over frames are sums of matrices, as the official script adds every
//! scan to one evaluator before computing any score.

use super::{Input, MetricsError, SscMetrics, CLASSES, IGNORE};
use serde::{Deserialize, Serialize};

/// A per-voxel selection applied on top of the ground truth's own 255 = ignore.
#[derive(Clone, Copy, Debug)]
pub enum Mask<'a> {
    /// Count only voxels whose entry is `true` (e.g. the camera FoV).
    Include(&'a [bool]),
    /// Count only voxels whose entry is `false` (e.g. `voxels/*.invalid`).
    Exclude(&'a [bool]),
    /// Count only voxels in the camera FoV given as a voxel-to-pixel table (`core::fov`): entries
    /// other than `NO_PIXEL` (`u32::MAX`) are in the FoV.
    IncludePixels(&'a [u32]),
    /// Count only voxels whose byte is non-zero (a 0/1 byte mask, as the trainer stores the
    /// FoV).
    IncludeNonZero(&'a [u8]),
    /// [`Mask::Exclude`] for a bit-packed mask, 1 bit per voxel, MSB first (the SemanticKITTI
    /// `.invalid` file format, 1/8 of a byte per voxel); must hold `ceil(n / 8)` bytes.
    ExcludeBits(&'a [u8]),
}

impl Mask<'_> {
    /// Checks the mask covers `n` voxels (packed bits: exactly `ceil(n / 8)` bytes).
    fn check(&self, n: usize, which: usize) -> Result<(), MetricsError> {
        let (expected, got) = match self {
            Mask::Include(m) | Mask::Exclude(m) => (n, m.len()),
            Mask::IncludePixels(t) => (n, t.len()),
            Mask::IncludeNonZero(m) => (n, m.len()),
            Mask::ExcludeBits(b) => (n.div_ceil(8), b.len()),
        };
        if expected == got {
            Ok(())
        } else {
            Err(MetricsError::BadLen {
                input: Input::Mask(which),
                expected,
                got,
            })
        }
    }

    /// True when voxel `i` is admitted; an index beyond the mask is never admitted.
    #[inline]
    pub fn admits(&self, i: usize) -> bool {
        match self {
            Mask::Include(m) => m.get(i).copied().unwrap_or(false),
            Mask::Exclude(m) => !m.get(i).copied().unwrap_or(true),
            Mask::IncludePixels(t) => t.get(i).is_some_and(|&p| p != crate::fov::NO_PIXEL),
            Mask::IncludeNonZero(m) => m.get(i).is_some_and(|&b| b != 0),
            Mask::ExcludeBits(b) => match b.get(i / 8) {
                Some(byte) => byte & (0x80 >> (i % 8)) == 0,
                None => false,
            },
        }
    }
}

/// Checks every mask of `masks` covers `n` voxels.
pub(crate) fn check_masks(masks: &[Mask<'_>], n: usize) -> Result<(), MetricsError> {
    for (k, m) in masks.iter().enumerate() {
        m.check(n, k)?;
    }
    Ok(())
}

/// True when every mask admits voxel `i`.
#[inline]
pub(crate) fn admitted(masks: &[Mask<'_>], i: usize) -> bool {
    masks.iter().all(|m| m.admits(i))
}

/// Voxel counts per (predicted class, ground-truth class): `counts[pred][gt]`.
///
/// 20 x 20 u64 counters (3.2 KB), no heap. Counters saturate at `u64::MAX` instead of
/// wrapping (unreachable in practice: 2^64 voxels).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConfusionMatrix {
    counts: [[u64; CLASSES]; CLASSES],
}

impl Default for ConfusionMatrix {
    fn default() -> Self {
        Self::new()
    }
}

impl ConfusionMatrix {
    /// An all-zero matrix.
    pub const fn new() -> Self {
        ConfusionMatrix {
            counts: [[0; CLASSES]; CLASSES],
        }
    }

    /// A matrix from explicit counts `counts[pred][gt]` (tests, deserialized reports).
    pub const fn from_counts(counts: [[u64; CLASSES]; CLASSES]) -> Self {
        ConfusionMatrix { counts }
    }

    /// The counts, `counts[pred][gt]`.
    pub const fn counts(&self) -> &[[u64; CLASSES]; CLASSES] {
        &self.counts
    }

    /// Voxels predicted `pred` whose ground truth is `gt` (0 for a class out of range).
    pub fn get(&self, pred: usize, gt: usize) -> u64 {
        self.counts
            .get(pred)
            .and_then(|r| r.get(gt))
            .copied()
            .unwrap_or(0)
    }

    /// Adds one voxel (pred, gt). A ground truth of [`IGNORE`] is skipped (returns `Ok(false)`);
    /// any other label outside `0..20` is an error (index reported as 0).
    pub fn add(&mut self, pred: u8, gt: u8) -> Result<bool, MetricsError> {
        if gt == IGNORE {
            return Ok(false);
        }
        let bad = |input, label| MetricsError::BadLabel {
            input,
            index: 0,
            label,
        };
        let row = self
            .counts
            .get_mut(pred as usize)
            .ok_or(bad(Input::Prediction, pred))?;
        let cell = row
            .get_mut(gt as usize)
            .ok_or(bad(Input::GroundTruth, gt))?;
        *cell = cell.saturating_add(1);
        Ok(true)
    }

    /// Adds every voxel `i` with `gt[i] != 255` that all `masks` admit; returns how many.
    ///
    /// `pred` and `gt` are flat label volumes of the same grid (any scale), each mask covers the
    /// same voxels. Validation happens before any counter changes: on error the matrix is
    /// unchanged. Errors: [`MetricsError::BadLen`] for a length mismatch,
    /// [`MetricsError::BadLabel`] for a prediction >= 20 or a ground truth >= 20 other than 255
    /// (only voxels that would be counted are checked, as the official script only indexes
    /// those).
    pub fn accumulate(
        &mut self,
        pred: &[u8],
        gt: &[u8],
        masks: &[Mask<'_>],
    ) -> Result<u64, MetricsError> {
        let n = pred.len();
        if gt.len() != n {
            return Err(MetricsError::BadLen {
                input: Input::GroundTruth,
                expected: n,
                got: gt.len(),
            });
        }
        check_masks(masks, n)?;
        let mut local = *self;
        let mut counted = 0u64;
        for (i, (&p, &g)) in pred.iter().zip(gt.iter()).enumerate() {
            if g == IGNORE || !admitted(masks, i) {
                continue;
            }
            local.add(p, g).map_err(|e| with_index(e, i))?;
            counted = counted.saturating_add(1);
        }
        *self = local;
        Ok(counted)
    }

    /// Adds the counts of `other` (aggregating frames).
    pub fn merge(&mut self, other: &ConfusionMatrix) {
        for (row, orow) in self.counts.iter_mut().zip(other.counts.iter()) {
            for (c, o) in row.iter_mut().zip(orow.iter()) {
                *c = c.saturating_add(*o);
            }
        }
    }

    /// Total counted voxels.
    pub fn total(&self) -> u64 {
        self.counts
            .iter()
            .flatten()
            .fold(0u64, |a, &c| a.saturating_add(c))
    }

    /// True positives of class `c`: `counts[c][c]`.
    pub fn tp(&self, c: usize) -> u64 {
        self.get(c, c)
    }

    /// False positives of class `c`: predicted `c`, ground truth another class (row sum - tp).
    pub fn fp(&self, c: usize) -> u64 {
        let row = self
            .counts
            .get(c)
            .map_or(0, |r| r.iter().fold(0u64, |a, &v| a.saturating_add(v)));
        row.saturating_sub(self.tp(c))
    }

    /// False negatives of class `c`: ground truth `c`, predicted another class (column sum - tp).
    pub fn fn_(&self, c: usize) -> u64 {
        let col = self.counts.iter().fold(0u64, |a, r| {
            a.saturating_add(r.get(c).copied().unwrap_or(0))
        });
        col.saturating_sub(self.tp(c))
    }

    /// The official SSC scores of these counts (see [`SscMetrics`]).
    pub fn ssc(&self) -> SscMetrics {
        SscMetrics::from_confusion(self)
    }
}

/// Puts the voxel index into a label error raised by [`ConfusionMatrix::add`].
pub(crate) fn with_index(e: MetricsError, i: usize) -> MetricsError {
    match e {
        MetricsError::BadLabel { input, label, .. } => MetricsError::BadLabel {
            input,
            index: i,
            label,
        },
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_counted_matrix() {
        // voxel:  0  1  2  3  4    5  6  7
        let pred = [0, 1, 1, 2, 0, 1, 2, 9];
        let gt = [0, 1, 2, 2, 1, 255, 0, 9];
        let mut cm = ConfusionMatrix::new();
        assert_eq!(cm.accumulate(&pred, &gt, &[]), Ok(7));
        let mut want = [[0u64; CLASSES]; CLASSES];
        want[0][0] = 1; // v0
        want[1][1] = 1; // v1
        want[1][2] = 1; // v2
        want[2][2] = 1; // v3
        want[0][1] = 1; // v4
        want[2][0] = 1; // v6 (v5 ignored)
        want[9][9] = 1; // v7
        assert_eq!(cm.counts(), &want);
        assert_eq!((cm.tp(1), cm.fp(1), cm.fn_(1)), (1, 1, 1));
        assert_eq!((cm.tp(2), cm.fp(2), cm.fn_(2)), (1, 1, 1));
        assert_eq!((cm.tp(0), cm.fp(0), cm.fn_(0)), (1, 1, 1));
        assert_eq!(cm.total(), 7);
    }

    #[test]
    fn masks_include_exclude_and_bits() {
        let pred = [1u8; 10];
        let gt = [1u8; 10];
        let fov = [true, true, true, false, false, true, true, true, true, true];
        let invalid = [
            false, true, false, false, false, false, false, false, false, true,
        ];
        // Same invalid set bit-packed MSB first: voxels 1 and 9.
        let bits = [0b0100_0000u8, 0b0100_0000];
        let mut a = ConfusionMatrix::new();
        let n = a.accumulate(&pred, &gt, &[Mask::Include(&fov), Mask::Exclude(&invalid)]);
        assert_eq!(n, Ok(6)); // 0, 2, 5, 6, 7, 8
        let mut b = ConfusionMatrix::new();
        let n = b.accumulate(&pred, &gt, &[Mask::Include(&fov), Mask::ExcludeBits(&bits)]);
        assert_eq!(n, Ok(6));
        assert_eq!(a, b);
        assert_eq!(a.tp(1), 6);
        // The FoV as a voxel-to-pixel table: voxels 3 and 4 have no pixel.
        let m = u32::MAX;
        let pix = [0, 7, 9, m, m, 1, 2, 3, 4, 5];
        // The FoV as 0/1 bytes (any non-zero byte admits).
        let bytes = [1u8, 2, 1, 0, 0, 1, 255, 1, 1, 1];
        let mut d = ConfusionMatrix::new();
        let n = d.accumulate(
            &pred,
            &gt,
            &[Mask::IncludeNonZero(&bytes), Mask::ExcludeBits(&bits)],
        );
        assert_eq!(n, Ok(6));
        assert_eq!(d, a);
        assert_eq!(
            d.accumulate(&pred, &gt, &[Mask::IncludeNonZero(&bytes[..9])]),
            Err(MetricsError::BadLen {
                input: Input::Mask(0),
                expected: 10,
                got: 9
            })
        );
        let mut c = ConfusionMatrix::new();
        let n = c.accumulate(
            &pred,
            &gt,
            &[Mask::IncludePixels(&pix), Mask::ExcludeBits(&bits)],
        );
        assert_eq!(n, Ok(6));
        assert_eq!(a, c);
    }

    #[test]
    fn size_and_label_errors_leave_matrix_unchanged() {
        let mut cm = ConfusionMatrix::new();
        cm.accumulate(&[3], &[3], &[]).unwrap();
        let before = cm;
        assert_eq!(
            cm.accumulate(&[0, 1], &[0], &[]),
            Err(MetricsError::BadLen {
                input: Input::GroundTruth,
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            cm.accumulate(&[0, 1], &[0, 1], &[Mask::Exclude(&[false])]),
            Err(MetricsError::BadLen {
                input: Input::Mask(0),
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            cm.accumulate(
                &[0; 9],
                &[0; 9],
                &[Mask::Include(&[true; 9]), Mask::ExcludeBits(&[0])]
            ),
            Err(MetricsError::BadLen {
                input: Input::Mask(1),
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            cm.accumulate(&[0, 20], &[0, 1], &[]),
            Err(MetricsError::BadLabel {
                input: Input::Prediction,
                index: 1,
                label: 20
            })
        );
        assert_eq!(
            cm.accumulate(&[0, 1, 1], &[0, 1, 77], &[]),
            Err(MetricsError::BadLabel {
                input: Input::GroundTruth,
                index: 2,
                label: 77
            })
        );
        assert_eq!(cm, before);
        // A bad prediction under an ignored ground truth is not looked at, as in the official code.
        assert_eq!(cm.accumulate(&[200], &[255], &[]), Ok(0));
    }

    #[test]
    fn merge_adds_and_saturates() {
        let mut a = ConfusionMatrix::new();
        a.add(1, 2).unwrap();
        let mut b = a;
        b.merge(&a);
        assert_eq!(b.get(1, 2), 2);
        let mut c = [[0u64; CLASSES]; CLASSES];
        c[0][0] = u64::MAX;
        let mut big = ConfusionMatrix::from_counts(c);
        big.merge(&ConfusionMatrix::from_counts(c));
        assert_eq!(big.get(0, 0), u64::MAX);
        assert_eq!(big.get(25, 0), 0);
    }

    #[test]
    fn empty_and_all_ignored_count_nothing() {
        let mut cm = ConfusionMatrix::new();
        assert_eq!(cm.accumulate(&[], &[], &[]), Ok(0));
        assert_eq!(cm.accumulate(&[1, 2, 3], &[255, 255, 255], &[]), Ok(0));
        assert_eq!(
            cm.accumulate(&[1, 2, 3], &[1, 2, 3], &[Mask::Include(&[false; 3])]),
            Ok(0)
        );
        assert_eq!(cm, ConfusionMatrix::new());
    }
}
