//! Semantic scene completion metrics: confusion matrices, IoU / mIoU as the official
//! SemanticKITTI evaluator defines them, temporal consistency, and label agreement.
//!
//! Everything here is fixed-size (`[[u64; 20]; 20]` counters) and heap-free, so the same code
//! scores frames on the host and on a target. The layers:
//!
//! - [`confusion`]: [`ConfusionMatrix`], accumulated from a prediction, a ground truth (255 =
//!   ignored) and optional voxel masks ([`Mask`]: the camera FoV, `.invalid`, ...);
//! - [`ssc`]: [`SscMetrics`], the scores of `semantic-kitti-api/evaluate_completion.py`
//!   (completion IoU, precision, recall, per-class IoU, mIoU) reproduced to the last bit;
//! - [`consistency`]: temporal consistency (SLCF-Net, Table III): the prediction of frame t
//!   scored against the prediction of frame t-1 pulled into t's grid through a warp map;
//! - [`agreement`]: label agreement of one prediction against a reference prediction (int8 or
//!   f16 against f32), over all voxels, occupied voxels and per class.
//!
//! Label conventions (docs/conventions.md "Classes"): classes `0..20`, 0 = empty, 1..=19 semantic, and
//! [`IGNORE`] (255) = unknown in a ground truth. Predictions never carry 255.

pub mod agreement;
pub mod confusion;
pub mod consistency;
pub mod ssc;

pub use agreement::Agreement;
pub use confusion::{ConfusionMatrix, Mask};
pub use consistency::{accumulate_consistency, warp_labels};
pub use ssc::SscMetrics;

use crate::config::NUM_CLASSES;

/// Ground-truth label of an unknown voxel, excluded from every metric (`classes::IGNORE`).
pub use crate::classes::IGNORE;

/// Number of classes the metrics count (20: empty + 19 semantic), the side of a confusion matrix.
pub const CLASSES: usize = NUM_CLASSES;

/// Number of semantic classes (1..=19) that mIoU averages.
pub const SEMANTIC_CLASSES: usize = CLASSES - 1;

/// Which input of a metrics call an error is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Input {
    /// The predicted labels (of frame t for consistency).
    Prediction,
    /// The ground-truth labels.
    GroundTruth,
    /// A voxel mask (the n-th of the mask list).
    Mask(usize),
    /// The warp map (consistency).
    Warp,
    /// The previous frame's prediction (consistency).
    Previous,
    /// The reference prediction (agreement).
    Reference,
}

/// Errors of the metrics: every input is validated before any counter changes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MetricsError {
    /// An input does not have one entry per voxel of the prediction.
    BadLen {
        /// The input with the wrong length.
        input: Input,
        /// Required length (the prediction's length).
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A label is not a class `0..20` (or, in a ground truth, not [`IGNORE`] either).
    BadLabel {
        /// The input holding the label.
        input: Input,
        /// Flat voxel index of the first bad label.
        index: usize,
        /// The label found.
        label: u8,
    },
    /// A warp-map entry is neither a voxel of the previous volume nor `u32::MAX` (outside).
    BadWarp {
        /// Flat index of the current voxel.
        index: usize,
        /// The warp-map entry found.
        target: u32,
    },
}

impl core::fmt::Display for MetricsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            MetricsError::BadLen {
                input,
                expected,
                got,
            } => {
                write!(
                    f,
                    "{input:?} has {got} entries, expected {expected} (one per voxel)"
                )
            }
            MetricsError::BadLabel {
                input,
                index,
                label,
            } => {
                write!(
                    f,
                    "{input:?} has label {label} at voxel {index}, not a class 0..20"
                )
            }
            MetricsError::BadWarp { index, target } => {
                write!(
                    f,
                    "warp map entry {target} at voxel {index} is outside the previous volume"
                )
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for MetricsError {}
